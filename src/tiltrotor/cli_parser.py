"""The argument parser of the command-line interface (:mod:`tiltrotor.cli`): every command,
its arguments and their help."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Mapping

__all__ = ["build_parser"]

#: A command's handler: the parsed arguments -> the exit code.
Handler = Callable[[argparse.Namespace], int]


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


def build_parser(
    handlers: Mapping[str, Handler], description: str | None = None
) -> argparse.ArgumentParser:
    """The ``tiltrotor`` argument parser.

    Parameters
    ----------
    handlers : mapping
        Command name (``"run"``, ``"export-c"``, ...) -> its handler, ``handler(args) -> int``
        (the exit code), set as ``args.func``; every command must have one.
    description : str, optional
        The text of ``tiltrotor --help``.

    Returns
    -------
    argparse.ArgumentParser
    """
    ap = argparse.ArgumentParser(prog="tiltrotor", description=description)
    debug_help = "on an error, the full traceback (the exit code is the same)"
    ap.add_argument("--debug", action="store_true", help=debug_help)
    sub = ap.add_subparsers(dest="command", required=True)

    def command(name: str, help: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help)
        p.set_defaults(func=handlers[name])
        return p

    p = command("trim", help="hover trim of the plant")
    p.add_argument("--params", default=None, help="plant parameter TOML (default: paper)")
    p.add_argument("--psi", type=float, default=0.0, help="yaw of the trim [rad]")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = command("openloop", help="open-loop plant run from trim with a load kick")
    p.add_argument("--params", default=None)
    p.add_argument("--duration", type=float, default=3.0, help="[s]")
    p.add_argument("--swing", type=float, default=0.5, help="initial dgamma_1 [rad/s]")
    p.add_argument("--dt", type=float, default=1e-3, help="RK4 step [s]")
    p.add_argument("--out", default="results/openloop", help="directory of openloop.nc")
    p = command("hover", help="inner loop alone: step responses on the full plant")
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None)
    p.add_argument("--duration", type=float, default=4.0)
    p.add_argument("--out", default="results/hover")

    p = command("design", help="compute (or load from cache) and summarise the design")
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

    p = command("run", help="fly a scenario: results file, figures, metrics")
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

    p = command("describe", help="a scenario's duration, peaks, waypoint times, gusts")
    p.add_argument("scenario", nargs="?", default=None, help="TOML or shipped name (paper)")
    p.add_argument("--params", default=None, help="plant TOML, for the rope (default: paper)")
    p.add_argument("--plot", default=None, help="also draw the path and speed to this file")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = command("export-c", help="the designed cascade as a dependency-free C99 library")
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

    p = command("plot", help="regenerate every figure from a results file")
    p.add_argument(
        "results",
        help="results.nc written by 'tiltrotor run', or the JSON of 'tiltrotor margins --out'",
    )
    p.add_argument("--out", default=None, help="directory (default: next to the results)")

    p = command("envelope", help="recoveries from errors, gusts and plant mismatch")
    p.add_argument("scenario", nargs="?", default=None, help="base scenario (default: paper)")
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None)
    p.add_argument("--quick", action="store_true", help="the largest cases only, coarse ROA grid")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default="results/envelope")

    p = command("identify-w", help="fit the tube's W from the loop's own residuals")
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

    p = command("margins", help="linearised stability margins of the whole cascade")
    p.add_argument("scenario", nargs="?", default=None, help="simulation settings (default: paper)")
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None)
    p.add_argument("--quick", action="store_true", help="fewer operating points")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--out",
        default=None,
        help="also write the JSON to this file, and its figure beside it (STEM.png, STEM.pdf)",
    )

    p = command("robustness", help="perturbed plants and the literal eq. (33) variant")
    p.add_argument("scenario", nargs="?", default=None)
    p.add_argument("--params", default=None)
    p.add_argument("--controller", default=None)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--out", default="results")
    p.add_argument("--quiet", action="store_true")

    p = command(
        "actuator-sweeps",
        help="where the controller stops flying: servo lag and slew, rotor lag, unmodelled delay",
    )
    p.add_argument("--params", default=None, help="vehicle TOML or shipped name (hardware)")
    p.add_argument("--controller", default=None)
    p.add_argument(
        "--families",
        default="servo_tau,servo_slew,rotor_lag,delay,gyro_delay",
        help="comma-separated: servo_tau, servo_slew, rotor_lag, delay, gyro_delay (the delay "
        "behind PX4's 40 Hz gyro filter, params/sensor-chains.toml)",
    )
    p.add_argument("--scenarios", default="paper,figure8,delivery", help="shipped scenarios")
    p.add_argument("--duration", type=float, default=None, help="shorten each scenario [s]")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="also write the JSON to this file")

    p = command("animate", help="3-D animation of a results file (MP4 or GIF)")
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

    p = command("export-mjcf", help="the vehicle as MuJoCo MJCF (physical force model)")
    p.add_argument("--params", default=None, help="vehicle TOML (default: the paper's)")
    p.add_argument("--out", required=True, help="MJCF file to write, e.g. vehicle.xml")
    p.add_argument("--dt", type=float, default=1e-3, help="MuJoCo RK4 timestep [s]")

    p = command("report", help="self-contained interactive HTML report of a results file")
    _results_argument(p)
    p.add_argument("--out", default=None, help="HTML file (default: report.html next to RESULTS)")

    p = command("campaign", help="many flights under sampled uncertainty, on Dask")
    _campaign_options(p, "comma-separated controller names (default: the campaign's)")

    p = command("campaign-report", help="summary table and figures of a campaign store")
    p.add_argument("store", help="the campaign's Parquet store directory")
    p.add_argument("--out", default=None, help="directory (default: STORE/_report)")
    p.add_argument("--html", action="store_true", help="also a self-contained report.html")

    p = command("compare", help="a campaign flown by several controllers, side by side")
    _campaign_options(p, "!comma-separated controller names, e.g. tube,lqr,nominal")
    for p in sub.choices.values():  # also after the command; SUPPRESS keeps a --debug before it
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=debug_help)
    return ap


def vehicle_defaults(args: argparse.Namespace) -> None:
    """Fill ``--controller`` from ``--params`` when only the vehicle is named: a vehicle whose
    tilt servos take angles flies the shipped controller for them
    (:func:`tiltrotor.control.config.vehicle_controller`), as the library does."""
    if getattr(args, "controller", "") is None and getattr(args, "params", None) is not None:
        from .control.config import vehicle_controller
        from .model import load_parameters

        args.controller = vehicle_controller(load_parameters(args.params))


def print_sources(args) -> None:
    """``--debug``: which keys of --controller and --params their files set; every other key
    is the shipped file's (the one source of defaults)."""
    from ._config import ConfigError
    from .control.config import controller_table, default_controller_path
    from .model.params import default_parameter_path, load_parameters, parameter_table

    vehicle = None
    if getattr(args, "params", None):
        try:
            vehicle = load_parameters(args.params)
        except (ConfigError, OSError):
            pass  # the command itself reports the file
    for option, table, shipped in (
        ("--controller", lambda p: controller_table(p, vehicle), default_controller_path()),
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
