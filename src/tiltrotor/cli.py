"""Command-line interface: a thin layer over the library."""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import traceback
from pathlib import Path

import numpy as np

from ._paths import (
    EXPORT_MARKER,
    check_export_dir,
    check_writable_dir,
    check_writable_file,
    refuse_overwrite,
    same_file,
)
from .cli_output import dumps as _dumps
from .cli_output import json_safe as _json_safe
from .cli_parser import build_parser, print_sources, vehicle_defaults

__all__ = [
    "main",
    "EXIT_CHECK_FAILED",
    "EXIT_BAD_INPUT",
    "EXIT_LOST_CONTROL",
    "EXIT_DESIGN_FAILED",
    "EXIT_INTERRUPTED",
    "EXIT_TERMINATED",
    "ExportCheckError",
]

EXIT_CHECK_FAILED = 1  # `envelope`: a required case did not recover (also: stdout closed)
EXIT_BAD_INPUT = 2  # a configuration, parameter, argument or input file is wrong
EXIT_LOST_CONTROL = 3  # the flight stopped early: lost control or over its time budget
EXIT_DESIGN_FAILED = 4  # a design (LMIs, terminal set) or a build (C compiler, make check) failed
EXIT_INTERRUPTED = 130  # Ctrl-C (SIGINT): the results so far are written
EXIT_TERMINATED = 143  # SIGTERM (a job scheduler, `timeout`): handled like Ctrl-C


class ExportCheckError(RuntimeError):
    """``export-c --check``: the exported library did not build or its ``make check`` failed."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be, so that every loop keeps what it has."""


_SIGTERM = {"received": False}


def _on_sigterm(signum, frame) -> None:
    if _SIGTERM["received"]:
        return  # a repeated SIGTERM while the results are being written: finish writing them
    _SIGTERM["received"] = True
    raise Terminated()


def _interrupted_exit() -> int:
    return EXIT_TERMINATED if _SIGTERM["received"] else EXIT_INTERRUPTED


def _interrupt_word() -> str:
    return " by SIGTERM" if _SIGTERM["received"] else ""


def _cmd_trim(args) -> int:
    from .model import TRIM_KEYS, load_plant

    if not math.isfinite(args.psi):
        raise ValueError(f"--psi: must be a finite yaw in rad, got {args.psi}")
    plant = load_plant(args.params)
    tr = plant.trim(psi=args.psi)
    values = tr.as_dict()
    if args.json:
        print(_dumps(values))
        return 0
    units = {"f_R": "N", "f_L": "N", "tau_alpha_R": "N m", "tau_alpha_L": "N m"}
    print(f"Hover trim (psi = {args.psi:g} rad), residual max|G - B u| = {tr.residual:.2e}")
    print(f"{'unknown':<12} {'value':>16}  unit")
    for k in TRIM_KEYS:
        print(f"{k:<12} {values[k]:>16.9g}  {units.get(k, 'rad')}")
    return 0


def _cmd_openloop(args) -> int:
    from .cli_output import openloop_table
    from .control.config import load_controller_config
    from .model import layout, load_plant
    from .sim.results import run_dataset

    Ts = load_controller_config().inner.Ts  # the input is held over the inner period
    _bounded_duration(args.duration, "--duration")
    if not (math.isfinite(args.dt) and 0 < args.dt <= Ts):
        raise ValueError(f"--dt: must be in (0, {Ts:g}] s, got {args.dt:g}")
    if not math.isfinite(args.swing):
        raise ValueError(f"--swing: must be finite, got {args.swing}")
    out = Path(args.out)
    refuse_overwrite(_config_inputs(args), {"--out (openloop.nc)": out / "openloop.nc"})
    plant = load_plant(args.params)
    tr = plant.trim()
    x0 = tr.x.copy()
    x0[layout.rate(layout.GAMMA_1)] = args.swing  # initial load swing rate dgamma_1 [rad/s]
    sim = plant.simulator(dt=args.dt)
    check_writable_dir(out, "--out")
    t, X = sim.simulate(x0, tr.u, duration=args.duration, T=Ts, stop=True)
    lost = t.size < int(round(args.duration / Ts)) + 1  # stopped early: non-finite state
    print(openloop_table(t, X, args.swing))
    meta = {
        "status": "diverged" if lost else "completed",
        "swing_rate": args.swing,
        "plant_dt": args.dt,
        "parameters": _dumps(plant.params.to_dict()),
    }
    run_dataset(t, X, tr.u, "openloop", meta).to_netcdf(out / "openloop.nc", engine="netcdf4")
    print(f"results: {out / 'openloop.nc'}")
    if lost:
        print(
            f"tiltrotor: lost control at t = {t[-1] + Ts:.3f} s: the open-loop state became "
            "non-finite (the vehicle tumbled)",
            file=sys.stderr,
        )
        return EXIT_LOST_CONTROL
    return 0


def _cmd_run(args) -> int:
    """Fly a scenario (the paper's by default), write results, figures and metrics."""

    from .cli_output import metrics_table
    from .control.config import load_controller_config
    from .model import load_parameters
    from .scenario.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.shortened(args.duration)
    params = load_parameters(args.params)
    config = load_controller_config(args.controller, params)
    out = Path(args.out)
    _check_run_outputs(args, scenario, out)
    # the loops (and the controllers, SciPy) imported once the inputs passed: a refused input
    # exits in a second
    from .sim.closed_loop import IncompleteRun, run_closed_loop

    try:
        res = run_closed_loop(scenario, config, params, progress=not args.quiet, loop=args.loop)
    except IncompleteRun as exc:
        path = exc.results.save(out / "results.nc")
        _write_metrics(exc.results.meta["metrics"], out, args.metrics_json)
        code = _exit_code(exc)
        word = _interrupt_word() if code in (EXIT_INTERRUPTED, EXIT_TERMINATED) else ""
        print(f"tiltrotor: {exc}{word} (results so far: {path})", file=sys.stderr)
        return code
    path = res.save(out / "results.nc")
    metrics = res.meta["metrics"]
    _write_metrics(metrics, out, args.metrics_json)
    figs = []
    if not args.no_figures:
        from .plots.figures import plot_all

        figs = plot_all(res, out / "figures")
    if not args.quiet:
        print(metrics_table(metrics))
        print(f"\nresults: {path}")
        print(f"metrics: {out / 'metrics.json'}")
        if figs:
            estimation = " and the estimation error" if scenario.estimator.type != "none" else ""
            print(
                f"figures: {out / 'figures'} ({len(figs)} files: Fig. 2-6, the tube{estimation}, PNG+PDF)"
            )
    return 0


def _check_run_outputs(args, scenario, out: Path) -> None:
    """`run`, before it flies (so that a bad path throws nothing away): its outputs overwrite no
    input and no other output, and can be written."""
    outputs = {
        "--out (results.nc)": out / "results.nc",
        "--out (metrics.json)": out / "metrics.json",
        "--metrics-json": args.metrics_json,
    }
    if args.metrics_json and same_file(args.metrics_json, out / "metrics.json"):
        del outputs["--out (metrics.json)"]  # the same metrics twice: one file
    if not args.no_figures:
        from .plots.figures import figure_paths

        flown_estimate = scenario.estimator.type != "none"
        outputs["--out (figures)"] = figure_paths(out / "figures", estimate=flown_estimate)
    refuse_overwrite(_config_inputs(args, scenario), outputs)
    check_writable_dir(out, "--out")
    check_writable_file(out / "results.nc", "--out")
    if args.metrics_json:
        check_writable_file(Path(args.metrics_json), "--metrics-json")


def _cmd_describe(args) -> int:
    """What a scenario asks of the vehicle: duration, peaks, waypoint times, disturbances."""
    from .control.config import load_controller_config
    from .model import load_parameters
    from .scenario.describe import describe_scenario, format_description
    from .scenario.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    scenario.check_timing(load_controller_config().inner.Ts)  # what `run` refuses, refused here
    if args.plot:
        refuse_overwrite(_config_inputs(args, scenario), {"--plot": args.plot})
        check_writable_file(Path(args.plot), "--plot")
    desc = describe_scenario(scenario, load_parameters(args.params))
    print(_dumps(desc) if args.json else format_description(desc))
    if args.plot:
        from .plots.trajectory import plot_trajectory

        print(f"figure: {plot_trajectory(scenario, args.plot)}", file=sys.stderr)
    return 0


def _cmd_export_c(args) -> int:
    """Export the cascade as C; with ``--check`` build it and print ``make check``'s JSON."""
    from .control.config import load_controller_config
    from .model import load_parameters
    from .native.export import LIBRARY_FILES, run_check
    from .native.export_ekf import EKF_FILES
    from .sim.replay import export_with_replay, replay_source

    if args.flight and (args.scenario is not None or args.duration is not None):
        given = "SCENARIO" if args.scenario is not None else "--duration"
        raise ValueError(
            f"{given}: cannot act with --flight (the flight replays its own scenario and "
            "length); give --flight or a SCENARIO, not both"
        )
    params = load_parameters(args.params)
    config = load_controller_config(args.controller, params)
    out = Path(args.out)
    flight, scenario = replay_source(args.flight, args.scenario, args.duration)
    names = [*LIBRARY_FILES, *EKF_FILES, "Makefile", "harness.c", "README.md", "check/flight.txt"]
    inputs = {**_config_inputs(args, scenario), "--flight": _input_file(args.flight)}
    refuse_overwrite(inputs, {"--out": [out / n for n in names] + [out / EXPORT_MARKER]})
    check_export_dir(out, "--out", args.force)
    check_writable_dir(out, "--out")
    steps, delay = export_with_replay(out, scenario, config, params, flight)
    extra = f"; a measurement delay of {delay} inner steps compensated" if delay else ""
    print(f"exported: {out} ({steps} replay steps in check/flight.txt{extra})")
    if args.check:
        try:
            report, _ = run_check(out)
        except (RuntimeError, IndexError, ValueError) as exc:  # IndexError: no JSON line
            raise ExportCheckError(f"--check: {out}: {exc}") from exc
        print(_dumps(report))
    return 0


def _cmd_export_mjcf(args) -> int:
    """The vehicle as MuJoCo MJCF (physical force model), joints in our q order."""
    from .model import load_parameters
    from .model.mjcf import write_mjcf

    params = load_parameters(args.params)
    out = Path(args.out)
    refuse_overwrite(_config_inputs(args), {"--out": out})
    check_writable_file(out, "--out")
    write_mjcf(params, out, timestep=args.dt)
    note = "" if params.forces == "physical" else " (the file says paper: MJCF is physical)"
    print(f"wrote {out}: physical force model{note}; qpos = q[[0, 1, 2, 5, 4, 3, 6, 7, 9, 8]]")
    if not params.ideal_actuators:  # the lag and the servo law live in MujocoPlant's callbacks
        print(
            "note: the file's actuators are ideal (thrust and servo-torque motors); the vehicle's "
            "rotor lag and position servos fly through tiltrotor.sim.mujoco_plant.MujocoPlant"
        )
    return 0


def _input_file(value) -> Path | None:
    """A command-line input that names a file (shipped names such as ``paper`` do not)."""
    return Path(value) if value is not None and Path(value).is_file() else None


def _config_inputs(args, scenario=None) -> dict:
    """The configuration files a command reads: --params, --controller, the scenario and the
    CSV file of its trajectory."""
    inputs = {
        "--params": _input_file(getattr(args, "params", None)),
        "--controller": _input_file(getattr(args, "controller", None)),
        "SCENARIO": _input_file(getattr(args, "scenario", None)),
    }
    csv = getattr(getattr(scenario, "trajectory", None), "file", None)
    if csv:
        inputs["trajectory.file"] = Path(csv)
    return inputs


def _bounded_duration(value: float, option: str) -> float:
    """A flight length [s] in (0, MAX_DURATION] (the bound of a scenario's duration)."""
    from .scenario.scenario import MAX_DURATION

    if not (math.isfinite(value) and 0 < value <= MAX_DURATION):
        raise ValueError(f"{option}: must be in (0, {MAX_DURATION:g}] s, got {value:g}")
    return value


def _write_metrics(metrics: dict, out: Path, extra: str | None) -> None:
    text = _dumps(metrics, indent=2)
    (out / "metrics.json").write_text(text)
    if extra:
        Path(extra).write_text(text)


def _cmd_plot(args) -> int:

    from .plots.estimate_error import has_estimate
    from .plots.figures import figure_paths, plot_all
    from .sim.results import Results

    out = Path(args.out) if args.out else Path(args.results).parent / "figures"
    if Path(args.results).suffix == ".json":  # `tiltrotor margins --out`'s results
        return _plot_margins(Path(args.results), out)
    res = Results.load(args.results)
    refuse_overwrite(
        {"RESULTS": args.results}, {"--out": figure_paths(out, estimate=has_estimate(res))}
    )
    check_writable_dir(out, "--out")
    paths = plot_all(res, out)
    print(f"{len(paths)} figures written to {out}")
    return 0


def _plot_margins(results: Path, out: Path) -> int:
    from .plots.margin_figures import load_margins_results, margin_figure_paths, plot_margins

    data = load_margins_results(results)
    refuse_overwrite({"RESULTS": results}, {"--out": margin_figure_paths(out, results.stem)})
    check_writable_dir(out, "--out")
    paths = plot_margins(data, out, results.stem)
    print(f"{len(paths)} figures written to {out}")
    return 0


def _cmd_robustness(args) -> int:
    from .analysis.robustness import robustness_table
    from .cli_output import robustness_text

    out = Path(args.out)
    if args.duration is not None:
        _bounded_duration(args.duration, "--duration")
    refuse_overwrite(_config_inputs(args), {"--out (robustness.json)": out / "robustness.json"})
    check_writable_dir(out, "--out")
    rows = robustness_table(
        args.scenario, args.controller, args.params, duration=args.duration, quiet=args.quiet
    )
    (out / "robustness.json").write_text(_dumps(rows, indent=2))
    print(robustness_text(rows))
    print(f"(written to {out / 'robustness.json'})")
    return 0


def _cmd_actuator_sweeps(args) -> int:
    from .analysis.actuator_sweeps import run_actuator_sweeps
    from .cli_output import sweeps_text

    if args.duration is not None:
        _bounded_duration(args.duration, "--duration")
    families = tuple(f for f in args.families.split(",") if f)
    scenarios = tuple(s for s in args.scenarios.split(",") if s)
    results = run_actuator_sweeps(  # a bad name is a ValueError: exit 2, one line
        args.params, args.controller, families, scenarios, duration=args.duration
    )
    if args.out:
        refuse_overwrite(_config_inputs(args), {"--out": Path(args.out)})
        Path(args.out).write_text(_dumps(results, indent=2))
    print(_dumps(results) if args.json else sweeps_text(results))
    return 0


def _cmd_hover(args) -> int:
    """Inner loop alone on the full plant: smooth steps in z, yaw, roll and pitch (x, y free)."""

    from .analysis.hover import hover_run
    from .control.config import load_controller_config
    from .control.inner import design_inner
    from .model import load_plant
    from .plots.hover_figures import plot_hover

    _bounded_duration(args.duration, "--duration")  # the bound of `run`
    out = Path(args.out)
    outputs = {"--out (hover.nc)": out / "hover.nc"}
    outputs["--out (figures)"] = [out / "hover_steps.png", out / "hover_steps.pdf"]
    refuse_overwrite(_config_inputs(args), outputs)
    check_writable_dir(out, "--out")
    plant = load_plant(args.params)
    tr = plant.trim()
    design = design_inner(load_controller_config(args.controller, plant.params).inner)
    steps = [
        (0, 0.5, 1.5, 0.5),
        (3, 0.5, 1.5, np.deg2rad(30)),
        (1, 0.5, 1.0, 0.05),
        (2, 0.5, 1.0, 0.05),
    ]
    res = hover_run(plant, tr, design, steps, duration=args.duration)
    figs = plot_hover(res.save(out / "hover.nc"), out)
    err = np.abs(res.y[res.t >= 3.0] - res.r[res.t >= 3.0]).max(axis=0)
    print("steps: z +0.5 m, psi +30 deg, phi +0.05 rad, theta +0.05 rad (together)")
    print(f"max |e| after 3 s [z, phi, theta, psi]: {np.round(err, 6).tolist()}")
    print(f"figures: {', '.join(map(str, figs))}")
    return 0


def _cmd_design(args) -> int:
    from .build.progress import budget
    from .cli_output import design_text
    from .control.config import load_controller_config
    from .control.design import get_design, tightened_bounds
    from .model import load_parameters

    params = load_parameters(args.params)
    cfg = load_controller_config(args.controller, params)
    with budget(args.timeout):  # the design and the compiled step the summary evaluates
        design, cached = get_design(params, cfg, use_cache=not args.no_cache)
        summary = design.summary()
        summary.update(tightened_bounds(design))
    summary["cached"] = cached
    print(_dumps(summary) if args.json else design_text(design, summary, cached))
    return 0


def _cmd_envelope(args) -> int:
    """Recoveries from initial errors, gusts and plant mismatch; table, JSON, CSV, ROA figure."""
    from .analysis.envelope import run_envelope
    from .cli_output import envelope_text, write_envelope_csv
    from .control.config import load_controller_config
    from .control.design import get_design
    from .model import load_parameters
    from .plots.envelope_figures import plot_roa
    from .scenario.scenario import load_scenario

    out = Path(args.out)
    base = load_scenario(args.scenario)
    names = ("envelope.json", "envelope.csv", "roa.png", "roa.pdf")
    refuse_overwrite(_config_inputs(args, base), {"--out": [out / n for n in names]})
    check_writable_dir(out, "--out")
    params = load_parameters(args.params)
    config = load_controller_config(args.controller, params)
    design, _ = get_design(params, config)
    env = run_envelope(base, config, params, design, quick=args.quick, progress=not args.json)
    (out / "envelope.json").write_text(_dumps(env, indent=2))
    write_envelope_csv(_json_safe(env["cases"]), out / "envelope.csv")
    figs = plot_roa(env, out)
    written = [out / "envelope.json", out / "envelope.csv", figs[0]]
    print(_dumps(env) if args.json else envelope_text(env, written))
    return 0 if env["all_recovered"] else EXIT_CHECK_FAILED


def _cmd_identify_w(args) -> int:
    """Fit W from the loop's own residuals over flights across the envelope (issue 21)."""
    from .analysis.identify import run_identification
    from .cli_output import identification_text
    from .control.config import default_controller_path, load_controller_config
    from .model import load_parameters

    if not 0.0 < args.coverage <= 1.0:  # before any flight
        raise ValueError(f"--coverage: expected a fraction in (0, 1], got {args.coverage}")
    if args.store and not Path(args.store).is_dir():
        raise ValueError(f"STORE {args.store}: no such campaign store directory")
    params = load_parameters(args.params)
    config = load_controller_config(args.controller, params)
    source = Path(args.controller) if args.controller else default_controller_path()
    if args.out:  # before any flight, so a bad path throws nothing away
        refuse_overwrite({"--controller": source}, {"--out": args.out})
        check_writable_file(Path(args.out), "--out")
    report = run_identification(
        config,
        params,
        store=args.store,
        with_envelope=args.with_envelope,
        quick=args.quick,
        coverage=args.coverage,
        try_scales=args.design,
        find_best_coverage=args.best_coverage,
        source=source,
        out=args.out,
        params_name=args.params,
        progress=not args.json,
    )
    print(_dumps(report) if args.json else identification_text(report))
    if not args.json and args.out and not report["designs"][0]["designed"]:
        print("tiltrotor: warning: the tube design with the written W fails", file=sys.stderr)
    return 0


def _cmd_margins(args) -> int:
    """Linearised margins of the whole cascade at its operating points (issue 20)."""
    from .analysis.margins import run_margins
    from .cli_output import margins_text
    from .control.config import load_controller_config
    from .control.design import get_design
    from .model import load_parameters
    from .plots.margin_figures import margin_figure_paths, plot_margins
    from .scenario.scenario import load_scenario

    base = load_scenario(args.scenario)
    params = load_parameters(args.params)
    config = load_controller_config(args.controller, params)
    if args.out:  # before the linearisations, so a bad path throws nothing away
        out = Path(args.out)
        figs = margin_figure_paths(out.parent, out.stem)
        refuse_overwrite(_config_inputs(args, base), {"--out": [out, *figs]})
        check_writable_file(out, "--out")
    design, _ = get_design(params, config)
    res = run_margins(base, config, params, design, quick=args.quick, progress=not args.json)
    if args.out:
        out.write_text(_dumps(res, indent=2))
        plot_margins(res, out.parent, out.stem)  # the figure beside its results
    print(_dumps(res) if args.json else margins_text(res))
    return 0


def _plan(args, controllers=None):
    from .campaign import Plan, check_cluster_options, load_campaign

    campaign, base_dir = load_campaign(args.campaign)
    if controllers is None and args.controllers:
        controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if args.runs is not None and args.runs < 1:
        raise ValueError(f"--runs: must be >= 1, got {args.runs}")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers: must be >= 1, got {args.workers}")
    check_cluster_options(args.workers, args.scheduler, args.connect_timeout)
    plan = Plan(campaign, base_dir, runs=args.runs, controllers=controllers)
    store = Path(args.store or Path("results") / f"campaign-{Path(args.campaign).stem}")
    inputs = {"CAMPAIGN": _input_file(args.campaign), **plan.input_files()}
    refuse_overwrite(inputs, {"--store": store})
    if store.exists() and not store.is_dir():
        raise ValueError(f"--store: {store} is a file, not a campaign store directory")
    return plan, store


def _execute_campaign(args, plan, store):
    from .campaign import CampaignInterrupted, run_campaign

    n = plan.n_runs * len(plan.controller_names)
    print(
        f"campaign {args.campaign}: {plan.n_runs} runs x {len(plan.controller_names)} "
        f"controllers ({', '.join(plan.controller_names)}) = {n} flights -> {store}"
    )
    try:
        return run_campaign(
            plan,
            store,
            workers=args.workers,
            scheduler=args.scheduler,
            connect_timeout=args.connect_timeout,
            resume=args.resume,
            progress=not args.quiet,
        )
    except CampaignInterrupted as exc:
        text = str(exc).replace("interrupted:", f"interrupted{_interrupt_word()}:", 1)
        print(f"tiltrotor: {text}", file=sys.stderr)
        return None


def _cmd_campaign(args) -> int:
    """Run a campaign on Dask; print its summary."""
    from .campaign import consistency_table, markdown_table, summary_table

    plan, store = _plan(args)
    df = _execute_campaign(args, plan, store)
    if df is None:
        return _interrupted_exit()
    print(markdown_table(summary_table(df)))
    consistency = consistency_table(df)
    if len(consistency):  # the runs' estimator logged its NEES
        print(markdown_table(consistency))
    print(f"store: {store} ({len(df)} rows; `tiltrotor campaign-report {store}`)")
    return 0


def _cmd_campaign_report(args) -> int:
    from .campaign import REPORT_DIR, markdown_table, read_store
    from .plots.campaign_figures import REPORT_FILES, campaign_report

    store = Path(args.store)
    df = read_store(store)  # validated before anything is written
    target = Path(args.out) if args.out else store / REPORT_DIR
    if same_file(target, store):
        raise ValueError(
            f"--out: {target} is the campaign store STORE; the report goes to a directory of "
            f"its own (default: STORE/{REPORT_DIR})"
        )
    names = [*REPORT_FILES, "report.html"]
    refuse_overwrite({"STORE": store}, {"--out": [target / n for n in names]})
    check_writable_dir(target, "--out")
    out = campaign_report(df, target)
    print(markdown_table(out["summary"]))
    files = list(out["files"])
    if args.html:
        from .plots.report import campaign_html

        files.append(campaign_html(df, target / "report.html"))
    for f in files:
        print(f"wrote {f}")
    return 0


def _cmd_compare(args) -> int:
    """Fly a campaign with several controllers; the side-by-side table."""
    from .campaign import REPORT_DIR, chance_table, compare_table, markdown_table

    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    plan, store = _plan(args, controllers)
    if args.store is None:
        store = store.with_name(store.name + "-compare-" + "-".join(controllers))
    df = _execute_campaign(args, plan, store)
    if df is None:
        return _interrupted_exit()
    table, chance = compare_table(df), chance_table(df)
    text = f"{markdown_table(table)}\n\nper-step violations (95 % Clopper-Pearson):\n"
    text += markdown_table(chance)
    print(text)
    out = store / REPORT_DIR
    out.mkdir(exist_ok=True)
    table.to_csv(out / "compare.csv", index=False)
    chance.to_csv(out / "chance.csv", index=False)
    (out / "compare.md").write_text(text + "\n")
    print(f"wrote {out / 'compare.csv'}, {out / 'chance.csv'} and {out / 'compare.md'}")
    return 0


def _cmd_animate(args) -> int:
    """Render a results file as MP4 or GIF (never simulates)."""
    from .plots.animation import animate
    from .sim.results import Results

    res = Results.load(args.results)
    out = Path(args.out) if args.out else Path(args.results).with_name("flight.mp4")
    refuse_overwrite({"RESULTS": args.results}, {"--out": out})
    check_writable_file(out, "--out")
    if args.renderer == "mujoco":
        from .plots.mujoco_video import mujoco_animate, mujoco_renderer_problem

        problem = mujoco_renderer_problem()
        if problem is None:
            info = mujoco_animate(res, out, fps=args.fps, speed=args.speed)
            print(f"wrote {info['path']} ({info['frames']} MuJoCo frames at {info['fps']:g} fps)")
            return 0
        print(f"MuJoCo rendering unavailable ({problem}): rendering with matplotlib")
    info = animate(
        res, out, fps=args.fps, speed=args.speed, follow=args.follow, progress=not args.quiet
    )
    print(f"wrote {info['path']} ({info['frames']} frames at {info['fps']:g} fps)")
    return 0


def _cmd_report(args) -> int:
    """The self-contained HTML report of a results file."""
    from .plots.report import run_report
    from .sim.results import Results

    out = Path(args.out) if args.out else Path(args.results).with_name("report.html")
    res = Results.load(args.results)
    refuse_overwrite({"RESULTS": args.results}, {"--out": out})
    check_writable_file(out, "--out")
    print(f"wrote {run_report(res, out)}")
    return 0


#: Every command's handler (``tiltrotor COMMAND``), the parser's ``args.func``.
_HANDLERS = {
    "trim": _cmd_trim,
    "openloop": _cmd_openloop,
    "hover": _cmd_hover,
    "design": _cmd_design,
    "run": _cmd_run,
    "describe": _cmd_describe,
    "export-c": _cmd_export_c,
    "plot": _cmd_plot,
    "envelope": _cmd_envelope,
    "identify-w": _cmd_identify_w,
    "margins": _cmd_margins,
    "robustness": _cmd_robustness,
    "actuator-sweeps": _cmd_actuator_sweeps,
    "animate": _cmd_animate,
    "export-mjcf": _cmd_export_mjcf,
    "report": _cmd_report,
    "campaign": _cmd_campaign,
    "campaign-report": _cmd_campaign_report,
    "compare": _cmd_compare,
}


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """The package's own warnings (a damaged cache entry being rebuilt, a run drawn up to its
    last finite sample) as one line each."""
    print(f"tiltrotor: warning: {' '.join(str(message).split())}", file=file or sys.stderr)


#: What failed a design or a build (exit 4): module -> exception classes. An exception of a
#: class whose module was never imported cannot have been raised, so none is imported here.
_DESIGN_FAILURES = {
    "tiltrotor.control.lmi._common": ("LMIDesignError",),
    "tiltrotor.control.polytope": ("SetComputationError",),
    "tiltrotor.build.compiler": ("CompileError",),  # and its subclass LibraryLoadError
    "tiltrotor.build.progress": ("BudgetExceeded",),  # design --timeout
}


def _loaded_classes(table: dict) -> tuple[type, ...]:
    found = (
        getattr(sys.modules.get(mod), name, None) for mod, names in table.items() for name in names
    )
    return tuple(c for c in found if isinstance(c, type))


def _causes(exc: BaseException):
    """``exc`` and what it was raised from or while handling (a wrapped error)."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        yield exc
        exc = exc.__cause__ or exc.__context__


def _exit_code(exc: BaseException) -> int | None:
    """The exit code of an exception a command raised (None: an internal error, a traceback).

    A design or build failure anywhere in the chain of causes is 4, also when it was wrapped
    into a ValueError or a RuntimeError; an incomplete flight is 3 (130/143 when interrupted);
    bad input (ConfigError, ParameterError, ConformanceError and every ValueError, an OSError
    on a file, a vehicle that cannot hover) is 2."""
    design = (*_loaded_classes(_DESIGN_FAILURES), ExportCheckError)
    if any(isinstance(e, design) for e in _causes(exc)):
        return EXIT_DESIGN_FAILED
    incomplete = _loaded_classes({"tiltrotor.sim.closed_loop": ("IncompleteRun",)})
    if incomplete and isinstance(exc, incomplete):
        interrupted = _loaded_classes({"tiltrotor.sim.closed_loop": ("RunInterrupted",)})
        plugin = _loaded_classes({"tiltrotor.sim.closed_loop": ("PluginFailed",)})
        if isinstance(exc, plugin):  # a plug-in's output: bad input, the run kept
            return EXIT_BAD_INPUT
        return _interrupted_exit() if isinstance(exc, interrupted) else EXIT_LOST_CONTROL
    bad = (ValueError, OSError, *_loaded_classes({"tiltrotor.model.plant": ("TrimError",)}))
    return EXIT_BAD_INPUT if isinstance(exc, bad) else None


def main(argv: list[str] | None = None) -> int:
    args = build_parser(_HANDLERS, __doc__).parse_args(argv)
    debug = bool(getattr(args, "debug", False))
    if debug:
        print_sources(args)
    np.set_printoptions(precision=6, suppress=True)
    import warnings

    from .build.cache import CacheWarning

    shown = warnings.showwarning

    def showwarning(message, category, *rest, **kw):
        ours = issubclass(category, CacheWarning) or category.__module__.startswith("tiltrotor.")
        writer = _one_line_warning if ours else shown
        writer(message, category, *rest, **kw)

    warnings.showwarning = showwarning
    # SIGTERM (a job scheduler, `timeout`) is handled like Ctrl-C: what ran so far is kept
    _SIGTERM["received"] = False
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if main_thread else None
    try:
        vehicle_defaults(args)
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if debug:
            traceback.print_exc()
        print(f"tiltrotor: interrupted{_interrupt_word()}", file=sys.stderr)
        return _interrupted_exit()
    except BrokenPipeError:
        # stdout closed by the reader (`| head`): nothing more to say, and nobody to say it to
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_CHECK_FAILED
    except Exception as exc:
        code = _exit_code(exc)
        if code is None:
            raise  # not bad input, a design or a flight: a bug, with its traceback
        if debug:
            traceback.print_exc()
        # one line: the messages name the field, file or argument
        text = " ".join(str(exc).split())
        if code in (EXIT_BAD_INPUT, EXIT_DESIGN_FAILED):
            print(f"tiltrotor: error: {text}", file=sys.stderr)
        else:  # an incomplete flight, as `run` reports it
            print(f"tiltrotor: {text}{_interrupt_word()}", file=sys.stderr)
        return code
    finally:
        warnings.showwarning = shown
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
