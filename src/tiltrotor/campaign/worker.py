"""What a campaign's worker process does: fly a task's flights, each into its row (a failure
is a status, never an exception), with the controllers, parsed tables and compiled libraries it
keeps between its flights, and warm itself up before its first flight (:func:`warm_up`)."""

from __future__ import annotations

import gc
import json
import math
import time
from typing import Any

from .._config import ConfigError, from_table
from ..control.baselines import resolve_factory
from ..control.config import ControllerConfig
from ..control.design import ControllerDesign
from ..model.params import ParameterError, PlantParameters
from ..scenario.scenario import Scenario
from ..sim.closed_loop import LostControl, RunInterrupted, RunTimeout, run_closed_loop
from ..sim.criteria import recovery_metrics
from .plan import RunTask

__all__ = ["execute", "execute_batch", "row_metrics", "warm_up"]

_WORKER_CONTROLLERS: dict = {}  # built controllers of this worker process, reused after reset
#: parsed tables of this worker process (frozen dataclasses), by their JSON: every task of a
#: campaign carries the same vehicle table and few controller tables
_WORKER_TABLES: dict = {}


def _controller(task: RunTask, config_json: str, params, design, config):
    """The worker's controller for the task (its configuration table as ``config_json``), and
    whether it was built now."""
    key = (task.factory, task.design_key, config_json)
    ctl = _WORKER_CONTROLLERS.get(key)
    if ctl is not None:
        return ctl, False
    ctl = resolve_factory(task.factory)(params, design, config)
    _WORKER_CONTROLLERS[key] = ctl
    return ctl, True


def _parsed(kind, table: dict, text: str | None = None):
    """``kind`` (PlantParameters or ControllerConfig) read from ``table`` (whose sorted JSON is
    ``text``, if known), once per process."""
    key = (kind.__name__, text if text is not None else json.dumps(table, sort_keys=True))
    value = _WORKER_TABLES.get(key)
    if value is None:
        value = kind.from_dict(table) if kind is PlantParameters else from_table(kind, table)
        _WORKER_TABLES[key] = value
    return value


def execute(task: RunTask, design: ControllerDesign, params_table: dict, metric_names) -> dict:
    """Fly one task; always returns its row (a failure is a status, never an exception)."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {
        "run": task.run,
        "controller": task.controller,
        "grid_point": task.grid_point,
        "seed": task.seed,
        **task.values,
    }
    if task.draws:  # campaign.feasible_starts
        row["draws"] = task.draws
    status, message, results = "completed", "", None
    try:
        params = _parsed(PlantParameters, params_table)
        scenario = from_table(Scenario, task.scenario)
        config_json = json.dumps(task.config, sort_keys=True)
        config = _parsed(ControllerConfig, task.config, config_json)
        ctl, built = _controller(task, config_json, params, design, config)
        # setup counts too; a budget spent in setup is the smallest one run_closed_loop takes
        # (> 0): the loop stops at its first check, a timeout with the flight until then
        budget = max(task.timeout - (time.perf_counter() - t0), math.ulp(0.0))
        results = run_closed_loop(
            scenario, config, params, controller=ctl, design=design, timeout=budget
        )
        if built:
            # the worker's modules, design, controller and compiled library (built by this first
            # flight) live as long as it does: frozen, the collector's full collections stop
            # walking them (115k objects: 7 ms of each 50 s flight, 0.1 ms frozen); they are
            # still freed by their reference counts
            gc.freeze()
        # the compiled loop checks the budget between chunks: a flight shorter than one chunk
        # completes even when it overran; it is still a run over its budget
        spent = time.perf_counter() - t0
        if spent > task.timeout:
            status = "timeout"
            message = f"timeout: {spent:.3g} s of wall time, over the {task.timeout:g} s budget"
    except RunInterrupted:
        raise
    except (LostControl, RunTimeout) as exc:
        results = exc.results
        status, message = results.meta["status"], str(exc)
        if isinstance(exc, RunTimeout):  # the task's budget, setup included (not the loop's)
            spent = time.perf_counter() - t0
            message = (
                f"timeout: {spent:.3g} s of wall time, over the {task.timeout:g} s budget "
                f"(stopped at t = {float(results.arrays['t'][-1]):.3f} s)"
            )
    except (ConfigError, ParameterError) as exc:
        status, message = "invalid", str(exc)
    except Exception as exc:  # noqa: BLE001 - a campaign records every failure as a row
        status, message = "error", f"{type(exc).__name__}: {exc}"
    metrics = dict.fromkeys(metric_names, math.nan)
    if results is not None:
        metrics.update(row_metrics(results))
        if task.trajectory:
            try:
                results.save(task.trajectory)
            except OSError as exc:
                message = (message + "; " if message else "") + f"trajectory not saved: {exc}"
    row.update({k: float(metrics[k]) for k in metric_names})
    row["status"] = status
    row["message"] = message[:500]
    # which closed loop flew it: "compiled" or "python" (plug-ins); "" when nothing flew
    row["loop"] = results.meta.get("loop", "") if results is not None else ""
    row["wall_seconds"] = time.perf_counter() - t0
    return row


def execute_batch(tasks: list[RunTask], designs: dict, params_table: dict, metric_names) -> list:
    """Fly ``tasks`` one after another (one Dask task, :data:`~.plan.FLIGHTS_PER_TASK` at most);
    their rows, in order. ``designs`` by design key."""
    return [execute(t, designs[t.design_key], params_table, metric_names) for t in tasks]


def row_metrics(results) -> dict:
    """A row's metrics: the run's (:meth:`Results.compute_metrics`) and the recovery metrics
    (:func:`tiltrotor.sim.criteria.recovery_metrics`), as floats."""
    m = {k: v for k, v in results.metrics.items() if k != "status"}
    m.update(recovery_metrics(results.arrays, results.meta))
    return {k: float(v) for k, v in m.items()}


def warm_up(tasks: list[RunTask], designs: dict, params_table: dict, metric_names) -> float:
    """On a worker before its first flight: fly each of ``tasks`` (short flights, one per
    controller and design the campaign flies; their rows are dropped), which builds and keeps
    the controllers, loads the compiled libraries and imports what a flight imports on first
    use: about 2 s of a fresh worker's work that its first flight did before (10 ms a flight
    over 200 flights of 50 s, each 70-100 ms of loop here). ``designs`` by design key. Returns
    the seconds it took."""
    t0 = time.perf_counter()
    for task in tasks:
        execute(task, designs[task.design_key], params_table, metric_names)
    return time.perf_counter() - t0
