"""`tiltrotor margins` benchmark (issue 33): the whole command (18 operating points: flights to
the steady states, linearisation, disk and delay margins) timed in a fresh process, wall and
CPU seconds (the process and its workers), the design cached beforehand. With ``--reference
SRC`` (another checkout's ``src``, e.g. the main branch's) that checkout's command runs in the
same benchmark, alternating, and the figures of both are compared: the largest relative
difference of every number both give (and the keys only one of them gives, and the lists
whose lengths differ).
``--params hardware`` times the vehicle with actuator dynamics (issue 31) instead of the paper's
(its own controller, as the command chooses it).

Usage: python benchmarks/margins.py [--params NAME] [--reference SRC] [--repeats N] [--json]
       [--out results/bench_margins.json]
"""

from __future__ import annotations

import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

from _common import bench_main

OURS = Path(__file__).resolve().parents[1] / "src"
_CLI = "import sys; from tiltrotor.cli import main; sys.exit(main(sys.argv[1:]))"


def _reference_cache() -> str:
    """The reference checkout's cache: beside ours, not in it (another revision may name an
    entry as ours does and store it in another form; sharing one directory, each would find
    the other's entries damaged and rebuild them inside the timing)."""
    ours = os.environ.get("TILTROTOR_CACHE") or str(Path.home() / ".cache" / "tiltrotor")
    return ours.rstrip(os.sep) + "-reference"


def _command(src: Path, args: list[str], cache: str | None = None) -> tuple[str, float, float]:
    """Run ``tiltrotor ARGS`` with the package at ``src`` (and the cache directory ``cache``,
    default ours): (stdout, wall [s], CPU [s] of the process and its children)."""
    env = dict(os.environ, PYTHONPATH=str(src))
    if cache is not None:
        env["TILTROTOR_CACHE"] = cache
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", _CLI, *args], env=env, capture_output=True, text=True, check=True
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return out.stdout, wall, cpu


def _differences(a, b, path=(), out=None, uneven=None) -> dict:
    """The largest relative difference per number (keyed by its path without list indices)
    of the keys both give; the paths of lists of another length in the two go to ``uneven``
    (a set), not compared. The operating points are paired by name (a point only one gives:
    ``points/NAME`` in ``uneven``)."""
    out = {} if out is None else out
    if isinstance(a, dict):
        for k in a.keys() & b.keys():
            _differences(a[k], b[k], (*path, k), out, uneven)
    elif path == ("points",) and isinstance(b, list):  # the operating points by name
        ours, theirs = _by_name(a), _by_name(b)
        if uneven is not None:
            uneven.update(f"points/{k}" for k in ours.keys() ^ theirs.keys())
        for k in ours.keys() & theirs.keys():
            _differences(ours[k], theirs[k], path, out, uneven)
    elif isinstance(a, list):
        if not isinstance(b, list) or len(a) != len(b):
            if uneven is not None:
                uneven.add("/".join(path))
            return out
        for u, v in zip(a, b, strict=True):
            _differences(u, v, path, out, uneven)
    elif isinstance(a, float | int) and not isinstance(a, bool):
        same = a == b or (math.isnan(a) and math.isnan(b))
        r = 0.0 if same else abs(a - b) / max(abs(a), abs(b))
        key = "/".join(path)
        out[key] = max(out.get(key, 0.0), r)
    return out


def _by_name(points: list) -> dict:
    """The operating points of a ``margins --json`` by their names."""
    return {
        str(p["point"]["name"] if isinstance(p.get("point"), dict) else p.get("point")): p
        for p in points
    }


def _only_in_one(a, b, path=(), out=None) -> set:
    """The paths of the dict keys that only one of ``a`` and ``b`` has (a figure added or
    removed between the checkouts)."""
    out = set() if out is None else out
    if isinstance(a, dict) and isinstance(b, dict):
        out |= {"/".join((*path, k)) for k in a.keys() ^ b.keys()}
        for k in a.keys() & b.keys():
            _only_in_one(a[k], b[k], (*path, k), out)
    elif isinstance(a, list) and isinstance(b, list):
        for u, v in zip(a, b, strict=False):
            _only_in_one(u, v, path, out)
    return out


def _arguments(ap) -> None:
    ap.add_argument("--reference", type=Path, default=None, help="another checkout's src")
    ap.add_argument("--repeats", type=int, default=1, help="timed runs of each (alternating)")
    ap.add_argument("--params", default=None, help="the vehicle (default: the paper's)")


def run(args) -> dict:
    checkouts = {"ours": OURS} | ({"reference": args.reference} if args.reference else {})
    vehicle = ["--params", args.params] if args.params else []
    caches = {"ours": None, "reference": _reference_cache()}
    for name, src in checkouts.items():  # the design built and cached outside the timing
        _command(src, ["design", "--json", *vehicle], caches[name])
    times = {k: [] for k in checkouts}
    loads = {k: [] for k in checkouts}  # the 1-minute load average before each run
    figures = {}
    for _ in range(args.repeats):
        for name, src in checkouts.items():
            loads[name].append(os.getloadavg()[0])
            stdout, wall, cpu = _command(src, ["margins", "--json", *vehicle], caches[name])
            times[name].append((wall, cpu))
            figures[name] = json.loads(stdout)
    out = {
        "params": args.params or "paper",
        "points": len(figures["ours"]["points"]),
        "wall_seconds": min(w for w, _ in times["ours"]),
        "wall_seconds_all": [w for w, _ in times["ours"]],
        "cpu_seconds": min(c for _, c in times["ours"]),
        "cpu_seconds_all": [c for _, c in times["ours"]],
        "load_average_all": loads["ours"],
    }
    if args.reference:
        uneven: set = set()
        diff = _differences(figures["reference"], figures["ours"], uneven=uneven)
        worst = sorted(diff.items(), key=lambda kv: -kv[1])[:8]
        out |= {
            "reference_wall_seconds": min(w for w, _ in times["reference"]),
            "reference_wall_seconds_all": [w for w, _ in times["reference"]],
            "reference_cpu_seconds": min(c for _, c in times["reference"]),
            "reference_cpu_seconds_all": [c for _, c in times["reference"]],
            "reference_load_average_all": loads["reference"],
            "max_relative_difference": max(diff.values()),
            "largest_relative_differences": dict(worst),
            "lists_of_another_length": sorted(uneven),
            "keys_only_in_one": sorted(_only_in_one(figures["reference"], figures["ours"])),
        }
        out["speedup"] = out["reference_wall_seconds"] / out["wall_seconds"]
    return out | {
        "repeats": args.repeats,
        "load_average": os.getloadavg()[0],
        "cores": os.cpu_count(),
        "machine": f"{platform.machine()} {platform.processor()}".strip(),
        "python": platform.python_version(),
    }


if __name__ == "__main__":
    bench_main(run, "margins", __doc__, arguments=_arguments)
