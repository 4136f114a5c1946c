"""Command-line interface: a thin layer over the library."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import traceback
from pathlib import Path

import numpy as np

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
    from .model import Q_NAMES, load_plant

    _bounded_duration(args.duration, "--duration")
    if not (math.isfinite(args.dt) and 0 < args.dt <= 0.012):
        raise ValueError(f"--dt: must be in (0, 0.012] s, got {args.dt:g}")
    if not math.isfinite(args.swing):
        raise ValueError(f"--swing: must be finite, got {args.swing}")
    out = Path(args.out)
    _refuse_overwrite(_config_inputs(args), {"--out (openloop.nc)": out / "openloop.nc"})
    plant = load_plant(args.params)
    tr = plant.trim()
    x0 = tr.x.copy()
    x0[10 + 8] = args.swing  # initial load swing rate dgamma_1 [rad/s]
    sim = plant.simulator(dt=args.dt)
    _check_writable_dir(out, "--out")
    t, X = sim.simulate(x0, tr.u, duration=args.duration, T=0.012, stop=True)
    lost = t.size < int(round(args.duration / 0.012)) + 1  # stopped early: non-finite state
    print(f"Open-loop run at the trim inputs, load kicked with dgamma_1 = {args.swing} rad/s")
    print(f"{'t [s]':>6} " + " ".join(f"{n:>9}" for n in Q_NAMES))
    for k in range(0, len(t), max(1, len(t) // 10)):
        print(f"{t[k]:6.2f} " + " ".join(f"{v:9.4f}" for v in X[k, :10]))
    print("(no controller: the vehicle drifts away from hover, as an unstable open loop should)")
    from .sim.results import run_dataset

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
            f"tiltrotor: lost control at t = {t[-1] + 0.012:.3f} s: the open-loop state became "
            "non-finite (the vehicle tumbled)",
            file=sys.stderr,
        )
        return EXIT_LOST_CONTROL
    return 0


def _cmd_run(args) -> int:
    """Fly a scenario (the paper's by default), write results, figures and metrics."""

    from .control.config import load_controller_config
    from .model import load_parameters
    from .plots.figures import plot_all
    from .scenario.scenario import load_scenario
    from .sim.closed_loop import IncompleteRun, run_closed_loop

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.shortened(args.duration)
    config = load_controller_config(args.controller)
    params = load_parameters(args.params)
    out = Path(args.out)
    outputs = {
        "--out (results.nc)": out / "results.nc",
        "--out (metrics.json)": out / "metrics.json",
        "--metrics-json": args.metrics_json,
    }
    if args.metrics_json and _same_file(args.metrics_json, out / "metrics.json"):
        del outputs["--out (metrics.json)"]  # the same metrics twice: one file
    if not args.no_figures:
        from .plots.figures import figure_paths

        outputs["--out (figures)"] = figure_paths(out / "figures")
    _refuse_overwrite(_config_inputs(args, scenario), outputs)
    _check_writable_dir(out, "--out")  # before the run, so a bad path throws nothing away
    _check_writable_file(out / "results.nc", "--out")
    if args.metrics_json:
        _check_writable_file(Path(args.metrics_json), "--metrics-json")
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
    figs = [] if args.no_figures else plot_all(res, out / "figures")
    if not args.quiet:
        _print_metrics(metrics)
        print(f"\nresults: {path}")
        print(f"metrics: {out / 'metrics.json'}")
        if figs:
            print(f"figures: {out / 'figures'} ({len(figs)} files: Fig. 2-6 and the tube, PNG+PDF)")
    return 0


def _cmd_describe(args) -> int:
    """What a scenario asks of the vehicle: duration, peaks, waypoint times, disturbances."""
    from .control.config import load_controller_config
    from .model import load_parameters
    from .scenario.describe import describe_scenario, format_description
    from .scenario.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    scenario.check_timing(load_controller_config().inner.Ts)  # what `run` refuses, refused here
    if args.plot:
        _refuse_overwrite(_config_inputs(args, scenario), {"--plot": args.plot})
        _check_writable_file(Path(args.plot), "--plot")
    desc = describe_scenario(scenario, load_parameters(args.params))
    print(_dumps(desc) if args.json else format_description(desc))
    if args.plot:
        from .plots.trajectory import plot_trajectory

        print(f"figure: {plot_trajectory(scenario, args.plot)}", file=sys.stderr)
    return 0


def _cmd_export_c(args) -> int:
    """Export the cascade as C; with ``--check`` build it and print ``make check``'s JSON."""
    from ._config import ConfigError, from_table
    from ._paths import EXPORT_MARKER, check_export_dir
    from .control.config import load_controller_config
    from .control.design import get_design
    from .model import load_parameters
    from .native.export import LIBRARY_FILES, export_c, run_check
    from .scenario.scenario import Scenario, load_scenario
    from .sim.closed_loop import IncompleteRun, Sensor, compensated, run_closed_loop
    from .sim.results import Results

    if args.flight and (args.scenario is not None or args.duration is not None):
        given = "SCENARIO" if args.scenario is not None else "--duration"
        raise ValueError(
            f"{given}: cannot act with --flight (the flight replays its own scenario and "
            "length); give --flight or a SCENARIO, not both"
        )
    config = load_controller_config(args.controller)
    params = load_parameters(args.params)
    out = Path(args.out)
    if args.flight:
        res = Results.load(args.flight)
        scenario = from_table(Scenario, res.meta["scenario"])
    else:
        scenario = load_scenario(args.scenario)
        if args.duration is not None:
            scenario = scenario.shortened(args.duration)
    names = [*LIBRARY_FILES, "Makefile", "harness.c", "README.md", "check/flight.txt"]
    inputs = {**_config_inputs(args, scenario), "--flight": _input_file(args.flight)}
    _refuse_overwrite(inputs, {"--out": [out / n for n in names] + [out / EXPORT_MARKER]})
    check_export_dir(out, "--out", args.force)
    _check_writable_dir(out, "--out")
    design = get_design(params, config)[0]
    # the library exported is the one that flew: with the delay the scenario's sensor reports
    # compensated as run_closed_loop compensates it
    config = compensated(config, Sensor.for_scenario(scenario).delay)
    if not args.flight:
        try:
            res = run_closed_loop(scenario, config, params, design=design)
        except IncompleteRun as exc:
            res = exc.results  # a lost flight replays as far as it went
    if res["t"].size < 2:
        raise ConfigError("--flight: the results hold no step to replay")
    reference = scenario.reference()
    t = res["t"][:-1]
    refs = np.array([reference(float(tk)) for tk in t])
    export_c(out, params, design, config, res["x"][:-1], refs)
    delay = config.inner.predict_steps
    extra = f"; a measurement delay of {delay} inner steps compensated" if delay else ""
    print(f"exported: {out} ({t.size} replay steps in check/flight.txt{extra})")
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
    _refuse_overwrite(_config_inputs(args), {"--out": out})
    _check_writable_file(out, "--out")
    write_mjcf(params, out, timestep=args.dt)
    note = "" if params.forces == "physical" else " (the file says paper: MJCF is physical)"
    print(f"wrote {out}: physical force model{note}; qpos = q[[0, 1, 2, 5, 4, 3, 6, 7, 9, 8]]")
    return 0


def _json_safe(obj):
    """NaN and infinities become null: the output is strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _dumps(obj, **kw) -> str:
    return json.dumps(_json_safe(obj), allow_nan=False, **kw)


def _check_writable_dir(path: Path, option: str) -> None:
    from ._paths import check_writable_dir

    check_writable_dir(path, option)


def _check_writable_file(path: Path, option: str) -> None:
    from ._paths import check_writable_file

    check_writable_file(path, option)


def _same_file(a, b) -> bool:
    from ._paths import same_file

    return same_file(a, b)


def _refuse_overwrite(inputs: dict, outputs: dict) -> None:
    """Every command, before it writes: no output is one of its inputs or another output."""
    from ._paths import refuse_overwrite

    refuse_overwrite(inputs, outputs)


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


def _print_metrics(metrics: dict) -> None:
    print(f"{'metric':<24} {'value':>14}")
    for k, v in metrics.items():
        print(f"{k:<24} {v:>14.6g}" if isinstance(v, float) else f"{k:<24} {v!s:>14}")


def _cmd_plot(args) -> int:

    from .plots.figures import figure_paths, plot_all
    from .sim.results import Results

    out = Path(args.out) if args.out else Path(args.results).parent / "figures"
    res = Results.load(args.results)
    _refuse_overwrite({"RESULTS": args.results}, {"--out": figure_paths(out)})
    _check_writable_dir(out, "--out")
    paths = plot_all(res, out)
    print(f"{len(paths)} figures written to {out}")
    return 0


def _cmd_robustness(args) -> int:

    from .analysis.robustness import robustness_table

    out = Path(args.out)
    if args.duration is not None:
        _bounded_duration(args.duration, "--duration")
    _refuse_overwrite(_config_inputs(args), {"--out (robustness.json)": out / "robustness.json"})
    _check_writable_dir(out, "--out")
    rows = robustness_table(
        args.scenario, args.controller, args.params, duration=args.duration, quiet=args.quiet
    )
    (out / "robustness.json").write_text(_dumps(rows, indent=2))
    keys = (
        "case",
        "stable",
        "rms_xy",
        "rms_z",
        "rms_psi",
        "max_gamma_dev",
        "saturation_seconds",
        "qp_fallbacks",
        "qp_soft_steps",
        "E_violations",
        "V_violations",
    )
    print(" ".join(f"{k:>14}" for k in keys))
    for r in rows:
        print(
            " ".join(f"{r[k]:>14.4g}" if isinstance(r[k], float) else f"{r[k]!s:>14}" for k in keys)
        )
    print(f"(written to {out / 'robustness.json'})")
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
    _refuse_overwrite(_config_inputs(args), outputs)
    _check_writable_dir(out, "--out")
    plant = load_plant(args.params)
    tr = plant.trim()
    design = design_inner(load_controller_config(args.controller).inner)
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
    from .control.config import load_controller_config
    from .control.design import get_design, tightened_bounds
    from .model import load_parameters

    params = load_parameters(args.params)
    cfg = load_controller_config(args.controller)
    with budget(args.timeout):  # the design and the compiled step the summary evaluates
        design, cached = get_design(params, cfg, use_cache=not args.no_cache)
        summary = design.summary()
        summary.update(tightened_bounds(design))
    summary["cached"] = cached
    if args.json:
        print(_dumps(summary))
        return 0
    print(f"Design {design.key} ({'from cache' if cached else f'{design.seconds:.1f} s'})")
    inner = summary.pop("inner")
    print("Outer tube MPC")
    for k in (
        "trace_P",
        "lmi_certificate_margin",
        "spectral_radius_max",
        "terminal_halfspaces",
        "terminal_seconds",
        "terminal_certified",
        "terminal_worst_slack",
        "lmi_seconds",
    ):
        print(f"  {k:<26} {summary[k]}")
    print("  tightened |E| per step (x, y, gamma_1, gamma_2):")
    for i, row in enumerate(summary["E_per_step"]):
        print(f"    i={i}: " + "  ".join(f"{v:8.4f}" for v in row))
    print("  tightened |V| per step (Upsilon_1, Upsilon_2):")
    for i, row in enumerate(summary["V_per_step"]):
        print(f"    i={i}: " + "  ".join(f"{v:8.4f}" for v in row))
    print("Inner mixed H2/Hinf")
    for k in (
        "h2",
        "h2_bound",
        "hinf",
        "hinf_bound",
        "pole_radius",
        "lmi_seconds",
        "certificate_ok",
    ):
        print(f"  {k:<26} {inner[k]}")
    return 0


def _cmd_envelope(args) -> int:
    """Recoveries from initial errors, gusts and plant mismatch; table, JSON, CSV, ROA figure."""
    import csv

    from .analysis.envelope import run_envelope
    from .control.config import load_controller_config
    from .control.design import get_design
    from .model import load_parameters
    from .plots.envelope_figures import plot_roa
    from .scenario.scenario import load_scenario

    out = Path(args.out)
    base = load_scenario(args.scenario)
    names = ("envelope.json", "envelope.csv", "roa.png", "roa.pdf")
    _refuse_overwrite(_config_inputs(args, base), {"--out": [out / n for n in names]})
    _check_writable_dir(out, "--out")
    config = load_controller_config(args.controller)
    params = load_parameters(args.params)
    design, _ = get_design(params, config)
    env = run_envelope(base, config, params, design, quick=args.quick, progress=not args.json)
    (out / "envelope.json").write_text(_dumps(env, indent=2))
    keys = [
        "name",
        "kind",
        "value",
        "required",
        "recovered",
        "max_error",
        "settle_time",
        "status",
        "saturation_seconds",
        "fallbacks",
        "soft_steps",
        "max_gamma_dev",
        "rms_xy",
        "message",
    ]
    with open(out / "envelope.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(_json_safe(env["cases"]))
    figs = plot_roa(env, out)
    if args.json:
        print(_dumps(env))
    else:
        print(
            f"{'case':<28} {'kind':<9} {'ok':<4} {'max err':>8} {'settle':>7} {'fb':>4} "
            f"{'soft':>4}  status"
        )
        for r in env["cases"]:
            mark = (
                ("yes" if r["recovered"] else "NO")
                if r["required"]
                else ("yes" if r["recovered"] else "-")
            )
            print(
                f"{r['name']:<28} {r['kind']:<9} {mark:<4} {r['max_error']:8.3f} "
                f"{r['settle_time']:7.2f} {r['fallbacks']:4d} {r['soft_steps']:4d}  "
                f"{r['status']} {r['message']}"
            )
        fe = env["feasible_extent"]
        print(
            f"X_N half-widths: dx {fe['dx']:.3f} m, dy {fe['dy']:.3f} m, "
            f"dgamma_1 {fe['dgamma_1']:.3f} rad, dgamma_2 {fe['dgamma_2']:.3f} rad"
        )
        print(f"all required cases recovered: {env['all_recovered']}")
        print(f"written: {out / 'envelope.json'}, {out / 'envelope.csv'}, {figs[0]}")
    return 0 if env["all_recovered"] else EXIT_CHECK_FAILED


def _cmd_identify_w(args) -> int:
    """Fit W from the loop's own residuals over flights across the envelope (issue 21)."""
    from .analysis.identify import (
        ERROR_NAMES,
        best_coverage,
        design_with,
        fly_residuals,
        identification_flights,
        identify_w,
        store_residuals,
        write_controller,
    )
    from .control.config import default_controller_path, load_controller_config
    from .control.design import get_design
    from .model import load_parameters

    if not 0.0 < args.coverage <= 1.0:  # before any flight
        raise ValueError(f"--coverage: expected a fraction in (0, 1], got {args.coverage}")
    if args.store and not Path(args.store).is_dir():
        raise ValueError(f"STORE {args.store}: no such campaign store directory")
    config = load_controller_config(args.controller)
    params = load_parameters(args.params)
    source = Path(args.controller) if args.controller else default_controller_path()
    if args.out:  # before any flight, so a bad path throws nothing away
        _refuse_overwrite({"--controller": source}, {"--out": args.out})
        _check_writable_file(Path(args.out), "--out")
    sets = store_residuals(args.store) if args.store else []
    if not args.store or args.with_envelope:
        design, _ = get_design(params, config)
        flights = identification_flights(quick=args.quick)
        sets += fly_residuals(flights, config, params, design, progress=not args.json)
    ident = identify_w(sets, args.coverage, config.outer.W)
    out = {"identification": ident.to_dict()}
    if args.design or args.out:  # a written W is always tried: the file says whether it designs
        scales = (1.0, 0.5, 0.25, 0.1) if args.design else (1.0,)
        out["designs"] = design_with(params, config, ident.W, scales)
    if args.best_coverage:
        out["best_coverage"] = best_coverage(sets, params, config)
    if args.out:
        flights = ("the quick set" if args.quick else "the full set") if not args.store else ""
        what = ", ".join(
            p
            for p in (
                f"campaign store {args.store}" if args.store else "",
                f"the shipped scenarios and the envelope's recoveries ({flights})"
                if not args.store or args.with_envelope
                else "",
                f"parameters {args.params or 'paper'}",
            )
            if p
        )
        first = out["designs"][0]
        designs = (
            "the tube design with it exists"
            if first["designed"]
            else f"the tube design with it FAILS ({first['message']})"
        )
        write_controller(source, ident, args.out, flights=what, design=designs)
        out["written"] = str(args.out)
    if args.json:
        print(_dumps(out))
        return 0
    print(
        f"W from {ident.n_steps} outer steps of {len(ident.flights)} flights, coverage "
        f"{ident.coverage:g} per component ({100 * ident.joint_coverage:.2f} % of the steps "
        f"inside on every component; the configured W: {100 * ident.shipped_inside:.2f} %)"
    )
    print(f"{'component':<10} {'W before':>9} {'W':>9} {'max |w|':>9} {'p99':>9} {'in before':>9}")
    for j, name in enumerate(ERROR_NAMES):
        c = ident.per_component[name]
        print(
            f"{name:<10} {ident.shipped_W[j]:9.4g} {ident.W[j]:9.4g} {c['max']:9.4g} "
            f"{c['p99']:9.4g} {100 * c['inside_shipped']:8.1f}%"
        )
    for row in out.get("designs", []):
        what = (
            f"designed ({row['terminal_halfspaces']} terminal half-spaces)"
            if row["designed"]
            else f"no design: {row['message']}"
        )
        print(f"tube design with {row['scale']:g} x W: {what}")
        if "tightening" in row:
            t = row["tightening"]
            left = ", ".join(f"{v:.3g}" for v in (*t["E_left"], *t["V_left"]))
            note = " (empty: no tube MPC with these gains)" if t["empty"] else ""
            print(f"  E and V left by the tightening [x, y, g1, g2 | V1, V2]: {left}{note}")
    if "best_coverage" in out:
        b = out["best_coverage"]
        if b["coverage"] is None:
            print(f"no quantile from {b['upper']:g} up has a W that designs")
        else:
            above = f"; {b['upper']:.4g} does not" if b["upper"] is not None else ""
            print(
                f"largest per-component quantile whose W designs: {b['coverage']:.4g} "
                f"({100 * b['joint_coverage']:.1f} % of the steps inside on every component)"
                f"{above}"
            )
    if args.out:
        print(f"written: {args.out} (and {args.out}.json)")
        if not out["designs"][0]["designed"]:
            print("tiltrotor: warning: the tube design with the written W fails", file=sys.stderr)
    return 0


def _cmd_margins(args) -> int:
    """Linearised margins of the whole cascade at its operating points (issue 20)."""
    from .analysis.margins import INPUT_NAMES, run_margins
    from .control.config import load_controller_config
    from .control.design import get_design
    from .model import load_parameters
    from .scenario.scenario import load_scenario

    base = load_scenario(args.scenario)
    config = load_controller_config(args.controller)
    params = load_parameters(args.params)
    if args.out:  # before the linearisations, so a bad path throws nothing away
        _refuse_overwrite(_config_inputs(args, base), {"--out": args.out})
        _check_writable_file(Path(args.out), "--out")
    design, _ = get_design(params, config)
    res = run_margins(base, config, params, design, quick=args.quick, progress=not args.json)
    if args.out:
        Path(args.out).write_text(_dumps(res, indent=2))
    if args.json:
        print(_dumps(res))
        return 0
    short = {"f_R": "f_R", "f_L": "f_L", "tau_alpha_R": "tau_R", "tau_alpha_L": "tau_L"}
    head = " ".join(f"{short[n] + ' dB/deg/ms':>17}" for n in INPUT_NAMES)
    print(f"{'operating point':<30} {'rho':>6} {'sensor ms':>9} {head}  ok")
    for r in res["points"]:
        loops = " ".join(
            f"{v['gain_db']:5.1f}/{v['phase_deg']:4.0f}/{v['delay_margin'] * 1e3:5.1f}"
            for v in r["loops"].values()
        )
        mark = "yes" if r["meets_targets"] else "NO"
        print(
            f"{r['point']['name']:<30} {r['spectral_radius']:6.3f} "
            f"{r['sensor_delay_margin'] * 1e3:9.1f} {loops}  {mark}"
        )
    for r in res["points"]:
        groups = r.get("sensor_delay_margin_by_group")
        if groups:
            parts = ", ".join(f"{g} {v * 1e3:.0f}" for g, v in groups.items())
            print(f"{r['point']['name']}: sensor delay margin [ms] with one group delayed: {parts}")
    t = res["targets"]
    print(
        f"targets: delay margin >= {t['delay_margin'] * 1e3:g} ms; disk margins loop at a time >= "
        f"{t['hover_gain_db']:g} dB / {t['hover_phase_deg']:g} deg at hover, {t['gain_db']:g} dB"
        f" / {t['phase_deg']:g} deg elsewhere; rho: closed-loop spectral radius per outer period"
    )
    print(f"all points meet the targets: {res['all_meet_targets']}")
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
    _refuse_overwrite(inputs, {"--store": store})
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
    from .campaign import markdown_table, summary_table

    plan, store = _plan(args)
    df = _execute_campaign(args, plan, store)
    if df is None:
        return _interrupted_exit()
    print(markdown_table(summary_table(df)))
    print(f"store: {store} ({len(df)} rows; `tiltrotor campaign-report {store}`)")
    return 0


def _cmd_campaign_report(args) -> int:
    from .campaign import REPORT_DIR, markdown_table, read_store
    from .plots.campaign_figures import REPORT_FILES, campaign_report

    store = Path(args.store)
    df = read_store(store)  # validated before anything is written
    target = Path(args.out) if args.out else store / REPORT_DIR
    if _same_file(target, store):
        raise ValueError(
            f"--out: {target} is the campaign store STORE; the report goes to a directory of "
            f"its own (default: STORE/{REPORT_DIR})"
        )
    names = [*REPORT_FILES, "report.html"]
    _refuse_overwrite({"STORE": store}, {"--out": [target / n for n in names]})
    _check_writable_dir(target, "--out")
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
    from .campaign import REPORT_DIR, compare_table, markdown_table

    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    plan, store = _plan(args, controllers)
    if args.store is None:
        store = store.with_name(store.name + "-compare-" + "-".join(controllers))
    df = _execute_campaign(args, plan, store)
    if df is None:
        return _interrupted_exit()
    table = compare_table(df)
    text = markdown_table(table)
    print(text)
    out = store / REPORT_DIR
    out.mkdir(exist_ok=True)
    table.to_csv(out / "compare.csv", index=False)
    (out / "compare.md").write_text(text + "\n")
    print(f"wrote {out / 'compare.csv'} and {out / 'compare.md'}")
    return 0


def _cmd_animate(args) -> int:
    """Render a results file as MP4 or GIF (never simulates)."""
    from .plots.animation import animate
    from .sim.results import Results

    res = Results.load(args.results)
    out = Path(args.out) if args.out else Path(args.results).with_name("flight.mp4")
    _refuse_overwrite({"RESULTS": args.results}, {"--out": out})
    _check_writable_file(out, "--out")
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
    _refuse_overwrite({"RESULTS": args.results}, {"--out": out})
    _check_writable_file(out, "--out")
    print(f"wrote {run_report(res, out)}")
    return 0


def _campaign_options(p, controllers_help: str) -> None:
    p.add_argument("campaign", help="campaign TOML or shipped name (montecarlo, envelope)")
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo draws per grid point")
    p.add_argument(
        "--workers", type=int, default=None, help="LocalCluster workers (default: cores)"
    )
    p.add_argument(
        "--scheduler", default=None, help="address of a Dask scheduler (tcp://host:8786)"
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=5.0,
        help="seconds to wait for the --scheduler to answer (default: 5)",
    )
    p.add_argument("--store", default=None, help="Parquet store directory")
    p.add_argument("--resume", action="store_true", help="continue the store, skip stored runs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--controllers",
        default=None,
        required=controllers_help.startswith("!"),
        help=controllers_help.lstrip("!"),
    )


def _results_argument(p) -> None:
    p.add_argument("results", help="results.nc written by 'tiltrotor run'")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tiltrotor", description=__doc__)
    debug_help = "on an error, the full traceback (the exit code is the same)"
    ap.add_argument("--debug", action="store_true", help=debug_help)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("trim", help="hover trim of the plant")
    p.add_argument("--params", default=None, help="plant parameter TOML (default: paper)")
    p.add_argument("--psi", type=float, default=0.0, help="yaw of the trim [rad]")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_trim)

    p = sub.add_parser("openloop", help="open-loop plant run from trim with a load kick")
    p.add_argument("--params", default=None)
    p.add_argument("--duration", type=float, default=3.0, help="[s]")
    p.add_argument("--swing", type=float, default=0.5, help="initial dgamma_1 [rad/s]")
    p.add_argument("--dt", type=float, default=1e-3, help="RK4 step [s]")
    p.add_argument("--out", default="results/openloop", help="directory of openloop.nc")
    p.set_defaults(func=_cmd_openloop)
    p = sub.add_parser("hover", help="inner loop alone: step responses on the full plant")
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None)
    p.add_argument("--duration", type=float, default=4.0)
    p.add_argument("--out", default="results/hover")
    p.set_defaults(func=_cmd_hover)

    p = sub.add_parser("design", help="compute (or load from cache) and summarise the design")
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None)
    p.add_argument("--no-cache", action="store_true", help="recompute and do not write the cache")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="stop the design after this many seconds of wall time (exit 4)",
    )
    p.set_defaults(func=_cmd_design)

    p = sub.add_parser("run", help="fly a scenario: results file, figures, metrics")
    p.add_argument(
        "scenario", nargs="?", default=None, help="scenario TOML or shipped name (default: paper)"
    )
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None, help="controller TOML (default: shipped)")
    p.add_argument("--out", default="results", help="output directory")
    p.add_argument("--duration", type=float, default=None, help="shorten the scenario [s]")
    p.add_argument("--metrics-json", default=None, help="also write the metrics to this file")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar or tables")
    p.add_argument(
        "--loop",
        choices=("auto", "compiled", "python"),
        default="auto",
        help="closed loop: compiled when every component allows (auto), or the Python reference",
    )
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("describe", help="a scenario's duration, peaks, waypoint times, gusts")
    p.add_argument("scenario", nargs="?", default=None, help="TOML or shipped name (paper)")
    p.add_argument("--params", default=None, help="plant TOML, for the rope (default: paper)")
    p.add_argument("--plot", default=None, help="also draw the path and speed to this file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_describe)

    p = sub.add_parser("export-c", help="the designed cascade as a dependency-free C99 library")
    p.add_argument("--controller", default=None, help="controller TOML (default: shipped)")
    p.add_argument("--params", default=None, help="vehicle TOML (default: the paper's)")
    p.add_argument("--out", required=True, help="directory to write")
    p.add_argument(
        "--flight", default=None, help="results file whose states and references are replayed"
    )
    p.add_argument(
        "scenario", nargs="?", default=None, help="else: the scenario flown for the replay"
    )
    p.add_argument("--duration", type=float, default=None, help="shorten that scenario [s]")
    p.add_argument("--check", action="store_true", help="then build and run `make check`")
    p.add_argument(
        "--force",
        action="store_true",
        help="write into a non-empty directory that is not an earlier export",
    )
    p.set_defaults(func=_cmd_export_c)

    p = sub.add_parser("plot", help="regenerate every figure from a results file")
    _results_argument(p)
    p.add_argument("--out", default=None, help="directory (default: next to the results)")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("envelope", help="recoveries from errors, gusts and plant mismatch")
    p.add_argument("scenario", nargs="?", default=None, help="base scenario (default: paper)")
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None)
    p.add_argument("--quick", action="store_true", help="the largest cases only, coarse ROA grid")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default="results/envelope")
    p.set_defaults(func=_cmd_envelope)

    p = sub.add_parser("identify-w", help="fit the tube's W from the loop's own residuals")
    p.add_argument(
        "store", nargs="?", default=None, help="a campaign store with trajectories (optional)"
    )
    p.add_argument("--coverage", type=float, default=0.999, help="per-component quantile")
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None)
    p.add_argument("--quick", action="store_true", help="the envelope's quick set of recoveries")
    p.add_argument(
        "--with-envelope",
        action="store_true",
        help="with STORE: also the shipped scenarios and the recoveries",
    )
    p.add_argument(
        "--design", action="store_true", help="try the tube design with 1, 0.5, 0.25, 0.1 x W"
    )
    p.add_argument(
        "--best-coverage",
        action="store_true",
        help="find the largest per-component quantile whose W still designs (bisection)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="write a controller TOML with the fitted W")
    p.set_defaults(func=_cmd_identify_w)

    p = sub.add_parser("margins", help="linearised stability margins of the whole cascade")
    p.add_argument("scenario", nargs="?", default=None, help="simulation settings (default: paper)")
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None)
    p.add_argument("--quick", action="store_true", help="fewer operating points")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="also write the JSON to this file")
    p.set_defaults(func=_cmd_margins)

    p = sub.add_parser("robustness", help="perturbed plants and the literal eq. (33) variant")
    p.add_argument("scenario", nargs="?", default=None)
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--out", default="results")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_robustness)

    p = sub.add_parser("animate", help="3-D animation of a results file (MP4 or GIF)")
    _results_argument(p)
    p.add_argument("--out", default=None, help="flight.mp4 or x.gif (default: next to RESULTS)")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second")
    p.add_argument("--speed", type=float, default=1.0, help="flight seconds per video second")
    p.add_argument("--follow", action="store_true", help="chase camera")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--renderer",
        choices=("matplotlib", "mujoco"),
        default="matplotlib",
        help="mujoco: MuJoCo's offscreen renderer (MUJOCO_GL=egl or osmesa) where available",
    )
    p.set_defaults(func=_cmd_animate)

    p = sub.add_parser("export-mjcf", help="the vehicle as MuJoCo MJCF (physical force model)")
    p.add_argument("--params", default=None, help="vehicle TOML (default: the paper's)")
    p.add_argument("--out", required=True, help="MJCF file to write, e.g. vehicle.xml")
    p.add_argument("--dt", type=float, default=1e-3, help="MuJoCo RK4 timestep [s]")
    p.set_defaults(func=_cmd_export_mjcf)

    p = sub.add_parser("report", help="self-contained interactive HTML report of a results file")
    _results_argument(p)
    p.add_argument("--out", default=None, help="HTML file (default: report.html next to RESULTS)")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("campaign", help="many flights under sampled uncertainty, on Dask")
    _campaign_options(p, "comma-separated controller names (default: the campaign's)")
    p.set_defaults(func=_cmd_campaign)

    p = sub.add_parser("campaign-report", help="summary table and figures of a campaign store")
    p.add_argument("store", help="the campaign's Parquet store directory")
    p.add_argument("--out", default=None, help="directory (default: STORE/_report)")
    p.add_argument("--html", action="store_true", help="also a self-contained report.html")
    p.set_defaults(func=_cmd_campaign_report)

    p = sub.add_parser("compare", help="a campaign flown by several controllers, side by side")
    _campaign_options(p, "!comma-separated controller names, e.g. tube,lqr,nominal")
    p.set_defaults(func=_cmd_compare)
    for p in sub.choices.values():  # also after the command; SUPPRESS keeps a --debug before it
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=debug_help)
    return ap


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


def _print_sources(args) -> None:
    """``--debug``: which keys of --controller and --params their files set; every other key
    is the shipped file's (the one source of defaults)."""
    from ._config import ConfigError
    from .control.config import controller_table, default_controller_path
    from .model.params import default_parameter_path, parameter_table

    for option, table, shipped in (
        ("--controller", controller_table, default_controller_path()),
        ("--params", parameter_table, default_parameter_path()),
    ):
        path = getattr(args, option[2:], None)
        if not path:
            continue
        try:
            keys = table(path)[1]
        except (ConfigError, OSError):
            continue  # the command itself reports the file
        said = ", ".join(keys) if keys else "no key"
        print(
            f"tiltrotor: {option} {path} sets {said}; every other key: {shipped}", file=sys.stderr
        )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    debug = bool(getattr(args, "debug", False))
    if debug:
        _print_sources(args)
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
