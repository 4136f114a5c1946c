"""``tiltrotor export-c``: the designed cascade as a self-contained C99 library.

The directory holds the same C the Python runtime compiles (:mod:`tiltrotor.native.library`):
the hand-written glue and QP solver, the generated outer and inner functions with the design's
offline data as ``static const`` arrays, and ``tr_config.h``. Next to it: a ``Makefile``, the
replay ``harness.c`` and ``check/flight.txt``, a recorded flight (states and references in) with
the commands of the Python controller (:class:`~tiltrotor.control.cascade.CascadeController`,
the reference) for those inputs; ``make check`` compares and prints one JSON line.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from importlib import resources
from pathlib import Path

import numpy as np

from ..control.cascade import CascadeController
from ..control.config import ControllerConfig
from ..control.design import ControllerDesign
from ..model.layout import NU, NX, REF_SIZE
from ..model.params import PlantParameters
from .library import NativeCascade

__all__ = ["export_c", "replay_rows", "run_check", "write_if_changed", "FLIGHT_FORMAT"]

#: First line of ``check/flight.txt``: magic, version, steps, inner steps per outer step.
FLIGHT_FORMAT = "tiltrotor-flight 1"
LIBRARY_FILES = (
    "tiltrotor.h",
    "tiltrotor.c",
    "tr_abi.h",
    "tr_abi.c",
    "tr_qp.h",
    "tr_qp.c",
    "tr_config.h",
    "tr_gen_outer.c",
    "tr_gen_outer.h",
    "tr_gen_inner.c",
    "tr_gen_inner.h",
)


#: Generated when the controller compensates a measurement delay (``inner.predict_steps``).
PREDICTOR_FILES = ("tr_gen_plant.c", "tr_gen_plant.h")


def replay_rows(
    params: PlantParameters,
    design: ControllerDesign,
    config: ControllerConfig,
    states: np.ndarray,
    references: np.ndarray,
) -> np.ndarray:
    """The Python controller's commands for recorded inputs.

    Parameters
    ----------
    states : ndarray (n, 20)
        What the controller measures at each inner step.
    references : ndarray (n, 4, 5)
        The reference at each inner step.

    Returns
    -------
    ndarray (n, 46)
        Per step: x (20), the reference row-major (20), the input u (4) and, on outer steps,
        the attitude command [phi_d, theta_d] (zeros elsewhere).
    """
    ctrl = CascadeController(params, design, config)
    ctrl.reset(design.trim)
    n = states.shape[0]
    # the columns of a row: x | the reference | u | the attitude command (2)
    o_ref, o_u = NX, NX + REF_SIZE
    o_cmd = o_u + NU
    rows = np.zeros((n, o_cmd + 2))
    Ts = config.inner.Ts
    for k in range(n):
        u, info = ctrl.step(k * Ts, states[k], references[k])
        rows[k, :o_ref] = states[k]
        rows[k, o_ref:o_u] = references[k].ravel()
        rows[k, o_u:o_cmd] = u
        if "outer" in info:
            rows[k, o_cmd:] = info["outer"]["cmd"]
    return rows


def export_c(
    out: str | Path,
    params: PlantParameters,
    design: ControllerDesign,
    config: ControllerConfig,
    states: np.ndarray,
    references: np.ndarray,
) -> Path:
    """Write the library, its Makefile, the harness and the replay data into ``out``.

    Parameters
    ----------
    out : path
        Directory (created; files of an earlier export are overwritten).
    params, design, config
        The nominal model, its design and the controller configuration.
    states, references : ndarray (n, 20), (n, 4, 5)
        The recorded flight to replay (:func:`replay_rows`).
    """
    out = Path(out)
    (out / "check").mkdir(parents=True, exist_ok=True)
    native = NativeCascade(params, design, config)
    predictor = tuple(n for n in PREDICTOR_FILES if n in native.sources.files)  # if configured
    for name in LIBRARY_FILES + predictor:
        write_if_changed(out / name, native.sources.files[name])
    extras = resources.files("tiltrotor") / "native" / "csrc" / "export"
    for name in ("Makefile", "harness.c", "README.md"):
        write_if_changed(out / name, (extras / name).read_text())
    rows = replay_rows(params, design, config, states, references)
    with open(out / "check" / "flight.txt", "w") as fh:
        fh.write(f"{FLIGHT_FORMAT} {rows.shape[0]} {config.inner_steps_per_outer}\n")
        np.savetxt(fh, rows, fmt="%.17g")
    meta = {
        "design_key": design.key,
        "steps": int(rows.shape[0]),
        "inner_period_s": config.inner.Ts,
        "outer_period_s": config.outer.Ts,
        "dims": {k: v for k, v in native.dims.items() if k.startswith("TR_")},
    }
    (out / "check" / "export.json").write_text(json.dumps(meta, indent=2))
    return out


def write_if_changed(path: Path, text: str) -> None:
    """Leave an identical file alone, so that make rebuilds only what an export changed."""
    if not (path.is_file() and path.read_text() == text):
        path.write_text(text)


def run_check(out: str | Path, make: str | None = None) -> tuple[dict, str]:
    """``make -C out check``; returns (its JSON line, everything the build printed).

    Raises
    ------
    RuntimeError
        If the build or the check fails (with the compiler's or harness's output).
    """
    make = make or shutil.which("make")
    if make is None:
        raise RuntimeError("make not found")
    proc = subprocess.run([make, "-C", str(out), "check"], capture_output=True, text=True)
    log = proc.stdout + proc.stderr
    if proc.returncode != 0:
        raise RuntimeError(f"make check failed:\n{log[-3000:]}")
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")][-1]
    return json.loads(line), log
