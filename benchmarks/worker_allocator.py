"""Campaign worker allocator benchmark: the same flights (the montecarlo campaign's first FLIGHTS,
50 s each) flown in a 1-worker LocalCluster whose nanny sets Dask's default
``MALLOC_TRIM_THRESHOLD_`` (``trim``) and in the campaign's own cluster, which unsets it
(``keep``), alternating ``--repeat`` times. Per flight, inside the worker: wall time, the
flying thread's CPU time, its system (kernel) share and its minor page faults
(``getrusage(RUSAGE_THREAD)``), the real-time factor of the loops and the time outside them. Each cluster flies one flight first (the controller
built, the libraries loaded) and then the FLIGHTS measured.

glibc's malloc fixes its mmap threshold at 128 KiB once a trim threshold is set, so every
flight's logs (each above it) come from fresh pages: the page faults per flight are the
mechanism, the kernel time their cost (the wall time moves more between clusters here).

Usage: python benchmarks/worker_allocator.py [--json] [--repeat N]
(FLIGHTS env var: flights per cluster, default 100)
"""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path

import numpy as np
from _common import bench_main

FLIGHTS = int(os.environ.get("FLIGHTS", "100"))
HERE = str(Path(__file__).resolve().parent)
TRIM = "MALLOC_TRIM_THRESHOLD_"


def _fly(n: int) -> dict:
    """In the worker: one flight to warm up, then the first ``n`` flights, measured."""
    import resource
    import time

    sys.path.insert(0, HERE)
    from campaign import _flights

    _flights(1)
    r0 = resource.getrusage(resource.RUSAGE_THREAD)
    c0, w0 = time.thread_time(), time.perf_counter()
    rows, duration = _flights(n)
    c1, w1 = time.thread_time(), time.perf_counter()
    r1 = resource.getrusage(resource.RUSAGE_THREAD)
    loops = sum(duration / r["real_time_factor"] for r in rows)
    return {
        "wall_ms": (w1 - w0) / n * 1e3,
        "cpu_ms": (c1 - c0) / n * 1e3,
        "page_faults": (r1.ru_minflt - r0.ru_minflt) / n,
        "system_cpu_ms": (r1.ru_stime - r0.ru_stime) / n * 1e3,
        "loop_real_time_factor": n * duration / loops,
        "outside_loop_ms": (sum(r["wall_seconds"] for r in rows) - loops) / n * 1e3,
    }


def _one(kind: str) -> dict:
    import dask
    from dask.distributed import Client, LocalCluster

    from tiltrotor.campaign.runner import _cluster, _shut_down

    if kind == "keep":  # the campaign's own cluster, as `tiltrotor campaign --workers 1` makes it
        client, cluster = _cluster(1, None)
    else:  # Dask's defaults but the profiler (which the campaign's cluster also turns off)
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(
                n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
            )
        client = Client(cluster)
    try:
        return client.submit(_fly, FLIGHTS, pure=False).result()
    finally:
        _shut_down(client, cluster, [], quiet=True)
        # the nanny writes its variables into this process's environment, which the next
        # cluster's worker would inherit
        os.environ.pop(TRIM, None)


def run(args) -> dict:
    if TRIM in os.environ:
        raise SystemExit(f"{TRIM} is set in this environment: unset it to compare")
    measured: dict[str, list] = {"trim": [], "keep": []}
    for _ in range(args.repeat):
        for kind in measured:
            measured[kind].append(_one(kind))
    out = {
        "machine": platform.processor() or platform.machine(),
        "machine_cores": os.cpu_count(),
        "python": platform.python_version(),
        "flights_per_cluster": FLIGHTS,
        "repeats": args.repeat,
    }
    for kind, rows in measured.items():
        for key in rows[0]:
            values = [r[key] for r in rows]
            out[f"{kind}_{key}_median"] = float(np.median(values))
            out[f"{kind}_{key}_range"] = [float(min(values)), float(max(values))]
    pairs = [
        k["wall_ms"] / t["wall_ms"] for k, t in zip(measured["keep"], measured["trim"], strict=True)
    ]
    out["keep_over_trim_wall_per_pair"] = pairs
    out["keep_over_trim_wall_median"] = float(np.median(pairs))
    return out


def _arguments(ap) -> None:
    ap.add_argument("--repeat", type=int, default=3, help="cluster pairs, alternating")


if __name__ == "__main__":
    bench_main(run, "worker_allocator", __doc__, arguments=_arguments)
