"""Running a campaign: the designs prepared, the Dask cluster (local or a scheduler) given the
compiled libraries and the designs and its workers warmed up, the window of tasks (a few
flights each: :func:`task_size`, flown by :mod:`.worker`), Ctrl-C and SIGTERM, and the rows
stored as they finish."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from distributed import WorkerPlugin

from .._config import ConfigError, from_table, to_table
from ..control.baselines import resolve_factory
from ..control.config import ControllerConfig
from ..control.design import ControllerDesign, get_design
from ..scenario.scenario import Scenario
from ..sim.closed_loop import IncompleteRun, RunInterrupted, run_closed_loop
from ..sim.starts import starts_in_feasible_set
from .plan import (
    FLIGHTS_PER_TASK,
    FLUSH_ROWS,
    FLUSH_SECONDS,
    MAX_WORKERS_PER_CORE,
    TRAJECTORIES,
    WINDOW_PER_WORKER,
    Plan,
    RunTask,
)
from .store import Store, check_disk_space, check_store, read_store, store_columns
from .worker import execute, execute_batch, row_metrics, warm_up

__all__ = ["execute", "prepare", "run_campaign", "build_controller", "succeeded"]


def succeeded(row: dict, success: dict[str, float]) -> bool:
    """A run succeeds when it completed, stayed finite and keeps every metric bound of
    ``[campaign.success]`` (``metric <= bound``)."""
    ok = row["status"] == "completed" and row.get("no_nan") == 1.0
    return bool(ok and all(row[k] <= b for k, b in success.items()))


# ---------------------------------------------------------------------------------------------
# Execution
# ---------------------------------------------------------------------------------------------


class CampaignInterrupted(RuntimeError):
    """Ctrl-C: the rows finished so far are stored (``done`` of ``total``)."""

    def __init__(self, done: int, total: int):
        super().__init__(f"interrupted: {done} of {total} rows stored (resume with --resume)")
        self.done, self.total = done, total


def _config_key(controller: str, config: ControllerConfig) -> tuple[str, str]:
    return controller, json.dumps(to_table(config), sort_keys=True)


@dataclass(frozen=True)
class Prepared:
    """What :func:`prepare` made before the runs."""

    designs: dict  # design key -> ControllerDesign
    design_keys: dict  # (controller, configuration JSON) -> design key
    artifacts: dict  # the compiled libraries (tiltrotor.build.compiler.loaded_artifacts)
    metric_names: list
    #: a stored trajectory's bytes per second of flight [B/s], uncompressed (an upper bound:
    #: the NetCDF files are zlib-compressed), measured on the warm-up flight
    trajectory_rate: float = 0.0
    #: (run, controller) of one run per controller configuration: the workers' warm-up flights
    #: (:meth:`warm_tasks`)
    warm_runs: tuple = ()

    def design_key(self, plan: Plan, controller: str, values: dict) -> str:
        """The design run ``values`` of ``controller`` flies with."""
        return self.design_keys[_config_key(controller, plan.config_table(controller, values))]

    def warm_tasks(self, plan: Plan) -> list[RunTask]:
        """The tasks a worker flies before its first flight (:func:`~.worker.warm_up`): one
        per controller configuration, its run's controller and design on the base scenario
        shortened to two outer steps (this process's own warm-up flight, :func:`prepare`)."""
        tasks = []
        for i, name in self.warm_runs:
            task = plan.task(i, name, self.design_key(plan, name, plan.values(i)), None)
            scenario = json.loads(json.dumps(plan.base_scenario))
            scenario["simulation"]["duration"] = 2 * task.config["outer"]["Ts"]
            tasks.append(dataclasses.replace(task, scenario=scenario, trajectory=""))
        return tasks


def prepare(plan: Plan, log=print) -> Prepared:
    """Before any run, in this process: every controller's design (computed or from the cache)
    and a short warm-up flight of each, which compiles what the runs load."""
    from ..build.compiler import loaded_artifacts

    designs: dict[str, ControllerDesign] = {}
    keys: dict[tuple[str, str], str] = {}
    metric_names: list[str] = []
    rate = 0.0
    configs = {}
    # controller values change with the grid point only, and only along controller axes
    gridded = any(p.startswith("controller.") for p, _ in plan.axes)
    for i in range(plan.n_grid if gridded else 1):
        values = plan.values(i)  # run i flies grid point i
        for name in plan.controller_names:
            cfg = plan.config_table(name, values)
            configs.setdefault(_config_key(name, cfg), (i, cfg))
    for (name, cfg_key), (_, cfg) in configs.items():
        t0 = time.perf_counter()
        design, cached = get_design(plan.params, cfg)
        if not cached:
            log(f"designed {name} in {time.perf_counter() - t0:.1f} s")
        designs[design.key] = design
        keys[(name, cfg_key)] = design.key
        warm = from_table(Scenario, plan.base_scenario).shortened(2 * cfg.outer.Ts)
        ctl = build_controller(name, plan.specs[name].factory, plan.params, design, cfg)
        try:
            res = run_closed_loop(warm, cfg, plan.params, controller=ctl, design=design)
        except IncompleteRun as exc:
            if isinstance(exc, RunInterrupted):
                raise
            res = exc.results
        if not metric_names:
            metric_names = list(row_metrics(res))
        t = np.asarray(res.arrays["t"], dtype=float)
        flown = float(t[-1] - t[0]) if t.size > 1 else 0.0
        if flown > 0:
            nbytes = sum(np.asarray(a).nbytes for a in res.arrays.values())
            rate = max(rate, nbytes / flown)
    warm = tuple((i, name) for (name, _), (i, _) in configs.items())
    return Prepared(designs, keys, loaded_artifacts(), metric_names, rate, warm)


def build_controller(name: str, factory: str, params, design, config):
    """``factory(params, design, config)``, checked: a campaign file's ``factory`` names code
    that runs (like a Python configuration file); what it names must build a controller
    (:func:`tiltrotor.interfaces.check_controller`), else a ConfigError (or, for what is not
    a controller, a ConformanceError) names the field."""
    from ..control.baselines import is_built_in
    from ..interfaces import ConformanceError, check_controller

    field_ = f"controllers.{name}.factory"
    try:
        make = resolve_factory(factory)
    except ConfigError as exc:
        raise ConfigError(f"{field_}: {exc}") from None
    try:
        ctl = make(params, design, config)
    except TypeError as exc:
        raise ConfigError(
            f"{field_}: {factory!r} is not a controller factory: calling it as "
            f"factory(params, design, config) failed ({exc})"
        ) from None
    try:
        if not is_built_in(ctl):
            check_controller(ctl, design.trim)
    except ConformanceError as exc:  # the same kind of error, naming the field
        raise ConformanceError(
            f"{field_}: {factory!r} did not build a controller ({type(ctl).__name__}: {exc})"
        ) from None
    return ctl


class _Artifacts(WorkerPlugin):
    """Dask worker plugin: writes the compiled libraries into each worker's cache on start (a
    worker on another machine then loads them instead of compiling)."""

    name = "tiltrotor-artifacts"

    def __init__(self, bundle: dict):
        self.bundle = bundle

    def setup(self, worker=None):
        from ..build.compiler import install_artifacts

        install_artifacts(self.bundle)


class _SchedulerGone(logging.Filter):
    """Drops a local worker's report that its scheduler went away: the scheduler of a
    LocalCluster is this process's own and goes away only when this process closes it (after
    Ctrl-C or SIGTERM too, where the command prints its one line). A heartbeat that fell in
    the close printed 31 lines of traceback beside that line (a fresh CI run)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("Failed to communicate with scheduler")


class _QuietWorker(WorkerPlugin):
    """Dask worker plugin of the local workers only: the worker process ignores SIGINT, and
    does not report its scheduler's going away (:class:`_SchedulerGone`).

    A terminal sends Ctrl-C to its whole foreground process group, the LocalCluster's worker
    processes too; there each would end its event loop with a KeyboardInterrupt traceback. The
    main process stops them instead (it cancels their tasks and closes the cluster). From the
    process's start until this setup runs, SIGINT is blocked (:func:`_cluster`); SIGTERM keeps
    its default (the process ends at once, without a word): the nanny stops a worker with it.
    Not given to the workers of a ``--scheduler``: their own process decides.
    """

    name = "tiltrotor-quiet-worker"

    def setup(self, worker=None):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():  # a worker's event loop
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        logging.getLogger("distributed.worker").addFilter(_SchedulerGone())


def _spawn_without_sigint() -> None:
    """Block SIGINT in the calling thread (not the main thread): the threads it starts inherit
    the mask, and so do the processes they spawn, across ``exec``, until
    :class:`_QuietWorker` makes them ignore it. The main thread still receives Ctrl-C.

    multiprocessing's resource tracker is started first: starting it unblocks SIGINT in the
    thread that starts it, which would otherwise be the one that spawns the first worker."""
    import signal
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")


def check_cluster_options(
    workers: int | None, scheduler: str | None, connect_timeout: float = 5.0
) -> None:
    """At once, before any design or flight: the worker count, the form of the scheduler
    address (``tcp://HOST:PORT``) and the connection timeout [s]."""
    cores = os.cpu_count() or 1
    if workers is not None and workers > MAX_WORKERS_PER_CORE * max(cores, 2):
        raise ConfigError(
            f"--workers: {workers} local worker processes on {cores} cores (at most "
            f"{MAX_WORKERS_PER_CORE * max(cores, 2)}; a larger cluster: --scheduler)"
        )
    if not (math.isfinite(connect_timeout) and connect_timeout > 0):
        raise ConfigError(f"--connect-timeout: must be a positive number, got {connect_timeout}")
    if scheduler is None:
        return
    import re

    from distributed.comm.addressing import parse_address, parse_host_port

    bad = ConfigError(
        f"--scheduler: {scheduler!r} is not a scheduler address (expected SCHEME://HOST:PORT, "
        "e.g. tcp://127.0.0.1:8786)"
    )
    if not re.fullmatch(r"[A-Za-z]+://[^\s/]+", scheduler):
        raise bad
    try:
        scheme, loc = parse_address(scheduler, strict=True)
        if scheme not in _SCHEMES:
            raise bad
        if scheme != "inproc":
            host, port = parse_host_port(loc)
            if not host or not 0 < int(port) < 65536:
                raise bad
    except (ValueError, TypeError):
        raise bad from None


def _cluster(workers: int | None, scheduler: str | None, connect_timeout: float = 5.0):
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler:
        check_cluster_options(None, scheduler, connect_timeout)
        try:
            return Client(scheduler, timeout=connect_timeout), None
        except (OSError, TimeoutError) as exc:
            raise ConfigError(
                f"--scheduler: no Dask scheduler answered at {scheduler} within "
                f"{connect_timeout:g} s ({type(exc).__name__}); start one (`dask scheduler`) "
                "or wait longer with --connect-timeout"
            ) from None
    import importlib.util
    import logging

    n = workers or os.cpu_count() or 1
    dashboard = ":0" if importlib.util.find_spec("bokeh") else None

    def start():  # in a helper thread (see _uninterrupted)
        _spawn_without_sigint()  # Ctrl-C is the main process's to handle, not the workers'
        # without Dask's statistical profiler (the dashboard's profile page), which stopped
        # the flying thread every 10 ms to read its stack: 1-2 ms of a 50 s flight's 17 ms of
        # Python work outside its loop; and with glibc's own malloc thresholds: the nanny's
        # MALLOC_TRIM_THRESHOLD_ also fixes the mmap threshold at 128 KiB, so every flight's
        # logs were fresh pages (about 1,600 page faults and 4 ms of kernel time of a 50 s
        # flight's 80-110 ms: benchmarks/worker_allocator.py). None unsets a variable there;
        # one in this process's environment is the user's, and the workers inherit it.
        settings = {
            "distributed.worker.profile.enabled": False,
            "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
        }
        with dask.config.set(settings):
            cluster = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=dashboard,
                silence_logs=logging.ERROR,
                plugins=(_QuietWorker(),),
            )
        return Client(cluster), cluster

    return _uninterrupted(start, lambda made: _shut_down(made[0], made[1], [], quiet=True))


def _uninterrupted(make, undo, name: str = "tiltrotor-cluster-start"):
    """``make()`` run to its end even when Ctrl-C (or the CLI's SIGTERM) arrives meanwhile: a
    cluster interrupted half-started leaves worker processes that keep the interpreter from
    exiting, a part of the store written but not counted is misreported. It runs in a helper
    thread (``name``); an interruption is re-raised once it is done, after
    ``undo(result)`` (and rather than an error of ``make``)."""
    import threading

    box: dict = {}
    done = threading.Event()  # not Thread.join: an interrupted join can report a live thread dead

    def target():
        try:
            box["value"] = make()
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            box["error"] = exc
        finally:
            done.set()

    threading.Thread(target=target, name=name, daemon=True).start()
    interrupted = None
    while not done.is_set():
        try:
            done.wait(0.1)
        except KeyboardInterrupt as exc:  # wait for the start to finish, then stop it
            interrupted = exc
    if interrupted is not None:  # also when the start failed meanwhile (maybe because of it)
        if "value" in box:
            undo(box["value"])
        raise interrupted
    if "error" in box:
        raise box["error"]
    return box["value"]


def run_campaign(
    plan: Plan,
    store: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    connect_timeout: float = 5.0,
    resume: bool = False,
    progress: bool = True,
    log=print,
):
    """Run every (run, controller) of ``plan`` not yet in ``store`` on Dask; returns the store
    as a DataFrame (:func:`read_store`).

    Tasks are submitted in a window of :data:`WINDOW_PER_WORKER` per worker and the rows stored
    as they finish: a campaign of a million flights starts at once, in flat memory, and Ctrl-C
    stops it within seconds with every finished row kept.

    Parameters
    ----------
    workers : int, optional
        LocalCluster workers (one thread each; default: the number of cores).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``) instead of a LocalCluster.
    connect_timeout : float
        Seconds to wait for that scheduler.
    resume : bool
        Continue a store that holds this campaign, skipping its rows.

    Returns
    -------
    pandas.DataFrame
        The store; ``attrs["timing"]`` holds the seconds of each phase of this call
        (``prepare_seconds``, ``cluster_start_seconds``, ``warm_up_seconds``,
        ``execute_seconds``: the flights, from the first task submitted to the last row
        stored), ``rows_run`` and ``workers``.

    Raises
    ------
    CampaignInterrupted
        On Ctrl-C (or SIGTERM in the CLI), after storing the rows finished so far.
    """
    check_cluster_options(workers, scheduler, connect_timeout)  # at once
    store = Path(store)
    check_store(store, plan, resume)  # and before the designs, which may take minutes
    t_start = time.perf_counter()
    prepared = prepare(plan, log)
    existing = Store.open(store, plan, prepared.metric_names, resume, check_only=True)
    flights = _Flights(plan, store, prepared, existing)
    if not flights.n_todo:
        log(f"{store}: all {flights.total} rows already stored")
        return read_store(store)
    flights.check_disk_space()
    t_prepared = time.perf_counter()
    client = cluster = None
    t_cluster = time.perf_counter()
    interrupted = False
    try:
        client, cluster = _cluster(workers, scheduler, connect_timeout)  # then the store
        t_cluster = time.perf_counter()
        flights.open_store(resume)
        n_workers = flights.connect(client, log)
        flights.warm_up()
        t_warm = time.perf_counter()
        flights.fly(progress)
        t_end = time.perf_counter()
        flights.target.compact()  # one file per campaign rather than one per batch
    except KeyboardInterrupt:
        interrupted = True
        if flights.target is not None:
            flights.flush()  # the rows that finished before the interruption
        raise CampaignInterrupted(flights.stored, flights.total) from None
    finally:
        if flights.bar is not None:
            flights.bar.close()
        if client is not None:
            _shut_down(client, cluster, list(flights.futures.values()), quiet=interrupted)
    df = read_store(store)
    df.attrs["timing"] = {
        "prepare_seconds": t_prepared - t_start,
        "cluster_start_seconds": t_cluster - t_prepared,
        # the workers given the libraries and designs and warmed up, then the flights
        "warm_up_seconds": t_warm - t_cluster,
        "execute_seconds": t_end - t_warm,
        "rows_run": flights.n_todo,
        "workers": n_workers,
    }
    return df


class _Flights:
    """The flights of one :func:`run_campaign`: the rows still to run, the window of tasks in
    flight on the cluster, the finished rows not yet stored, the store they go to and the
    progress bar (what an interruption stores and closes).

    Parameters
    ----------
    plan : Plan
    store : Path
        The store's directory.
    prepared : Prepared
        The designs, artifacts and metric names (:func:`prepare`).
    existing : Store or None
        The store already on disk (its rows are skipped), None for a new one.
    """

    def __init__(self, plan: Plan, store: Path, prepared: Prepared, existing: Store | None):
        self.plan, self.path, self.prepared, self.existing = plan, store, prepared, existing
        done = existing.done() if existing is not None else set()
        names = plan.controller_names
        self.total = plan.n_runs * len(names)
        n_done = sum(1 for i, c in done if i < plan.n_runs and c in names)
        self.n_todo = self.total - n_done
        self.stored = n_done  # rows in the store, these included
        self.todo = ((i, c) for i in range(plan.n_runs) for c in names if (i, c) not in done)
        self.keys: dict[tuple[int, str], str] = {}  # design keys by (grid point, controller)
        self.pending: dict[str, list[tuple[int, str]]] = {}  # (run, controller)s by task key
        self.unsubmitted = self.n_todo  # rows not yet in a task
        self.submitted = 0  # tasks submitted
        self.futures: dict[str, Any] = {}  # in flight, by task key
        self.buffer: list[dict] = []  # finished rows not yet stored
        self.target: Store | None = None  # the store, once opened
        self.bar = None
        # set by connect: the client, the scattered designs, the window, the finishing tasks
        self.client = self.remote = self.params_table = self.running = None
        self.window = 0
        feasible = plan.campaign.campaign.feasible_starts
        self.starts = FeasibleStarts(plan, prepared) if feasible else None

    def check_disk_space(self) -> None:
        """Refuse a campaign whose rows (and trajectories, if kept: one file per row) would
        not fit on the store's disk (:func:`~tiltrotor.campaign.store.check_disk_space`)."""
        plan, existing, metric_names = self.plan, self.existing, self.prepared.metric_names
        keep = plan.campaign.campaign.trajectories
        check_disk_space(
            self.path,
            existing.columns if existing is not None else store_columns(plan, metric_names),
            plan.controller_names,
            self.n_todo,
            self.prepared.trajectory_rate * plan.base_scenario["simulation"]["duration"]
            if keep
            else 0.0,
        )

    def open_store(self, resume: bool) -> None:
        """Open the store (the existing one, else a new one) and its trajectory folder."""
        plan = self.plan
        self.target = self.existing or Store.open(
            self.path, plan, self.prepared.metric_names, resume
        )
        if plan.campaign.campaign.trajectories:
            (self.path / TRAJECTORIES).mkdir(exist_ok=True)

    def connect(self, client, log) -> int:
        """Give the cluster of ``client`` the compiled artifacts and the designs; returns its
        number of workers."""
        from dask.distributed import as_completed

        self.client = client
        n_workers = len(client.scheduler_info()["workers"])
        log(f"dask: {n_workers} workers, dashboard {client.dashboard_link}")
        client.register_plugin(_Artifacts(self.prepared.artifacts))
        self.remote = {
            k: client.scatter(d, broadcast=True) for k, d in self.prepared.designs.items()
        }
        self.params_table = self.plan.params.to_dict()
        self.window = WINDOW_PER_WORKER * max(n_workers, 1)
        self.running = as_completed(with_results=True, raise_errors=False)
        return n_workers

    def warm_up(self) -> None:
        """Warm every worker of the cluster up (:func:`~.worker.warm_up`), all at once, and
        wait for them: each worker's first flight then flies as its others do. A worker that
        joins later warms up in its first flight instead."""
        from dask.distributed import wait

        tasks = self.prepared.warm_tasks(self.plan)
        args = (tasks, self.remote, self.params_table, self.prepared.metric_names)
        for n, address in enumerate(self.client.scheduler_info()["workers"]):
            # another worker takes it if this one leaves meanwhile (a restriction would wait)
            fut = self.client.submit(
                warm_up,
                *args,
                key=f"warm-up-{n}-{uuid.uuid4().hex[:6]}",
                workers=[address],
                allow_other_workers=True,
                pure=False,
            )
            self.futures[fut.key] = fut  # cancelled with the flights on an interruption
        wait(list(self.futures.values()))  # a warm-up that failed: its worker's first flight
        self.futures.clear()

    def submit_next(self) -> bool:
        """Submit the next rows still to run as one task (:func:`task_size` of them); False
        when none is left."""
        plan, prepared = self.plan, self.prepared
        size = task_size(self.unsubmitted, self.window, self.submitted)
        tasks = []
        for i, c in self.todo:
            # a controller's configuration is its grid point's (samples never set one): its
            # design key found once per point (0.5 ms of this process's work per task)
            point = (plan.grid_point(i), c)
            key = self.keys.get(point)
            if key is None:
                key = self.keys[point] = prepared.design_key(plan, c, plan.values(i))
            draw = self.starts.draw(i, c, key) if self.starts is not None else -1
            tasks.append(plan.task(i, c, key, self.path, draw))
            if len(tasks) == size:
                break
        if not tasks:
            return False
        first = tasks[0]
        fut = self.client.submit(
            execute_batch,
            tasks,
            {k: self.remote[k] for k in {t.design_key for t in tasks}},
            self.params_table,
            prepared.metric_names,
            key=f"run-{first.run}-{first.controller}-{uuid.uuid4().hex[:6]}",
            priority=-first.run,
            pure=False,
        )
        self.pending[fut.key] = [(t.run, t.controller) for t in tasks]
        self.unsubmitted -= len(tasks)
        self.submitted += 1
        self.futures[fut.key] = fut
        self.running.add(fut)
        return True

    def fly(self, progress: bool) -> None:
        """Fill the window, then store the rows as they finish (the first at once, then in
        parts of :data:`FLUSH_ROWS` rows or every :data:`FLUSH_SECONDS`), submitting one task
        for each finished one, until every row is stored."""
        for _ in range(self.window):
            if not self.submit_next():
                break
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, initial=self.stored, unit="run", desc="campaign")
        last_flush = -math.inf  # the first rows at once, then every FLUSH_SECONDS
        for batch in self.running.batches():
            rows = sum(self.collect(fut, result) for fut, result in batch)
            if self.bar is not None:
                self.bar.update(rows)
            if len(self.buffer) >= FLUSH_ROWS or time.monotonic() - last_flush >= FLUSH_SECONDS:
                self.flush()
                last_flush = time.monotonic()
        self.flush()

    def collect(self, fut, result) -> int:
        """Buffer the rows of a finished task, each judged by the campaign's success criteria
        (lost rows if it returned none), and submit the next task; returns how many rows."""
        plan = self.plan
        ids = self.pending.pop(fut.key)
        self.futures.pop(fut.key, None)
        if not (isinstance(result, list) and len(result) == len(ids)):
            # the worker died running it (Dask retried it) or it was cancelled
            names = self.prepared.metric_names
            result = [_lost_row(plan, i, c, names, result) for i, c in ids]
        for row in result:
            row["success"] = succeeded(row, plan.campaign.campaign.success)
            self.buffer.append(row)
        self.submit_next()
        return len(result)

    def flush(self) -> None:
        """Write the finished rows as one part (taken first: an interruption before the write
        loses them to --resume, never stores them twice) and count them, both to their end
        when Ctrl-C arrives meanwhile (then re-raised): a Ctrl-C between the two once made
        the command report "0 of 1000000 rows stored" beside a stored row."""
        rows = self.buffer[:]
        del self.buffer[:]

        def write():
            self.target.append(rows)
            self.stored += len(rows)

        _uninterrupted(write, lambda _: None, "tiltrotor-store")


class FeasibleStarts:
    """``campaign.feasible_starts``: the first draw of each run's samples that starts inside
    the feasible set X_N of the controller flown (:func:`~tiltrotor.sim.starts.starts_in_feasible_set`),
    checked in the submitting process on a controller built once per design. A controller
    without a QP takes the first draw; a draw the scenario rejects is flown (its row says
    ``invalid``); after ``campaign.max_draws`` draws outside the last one flies."""

    def __init__(self, plan: Plan, prepared: Prepared):
        self.plan, self.prepared = plan, prepared
        self.controllers: dict[tuple[str, str], Any] = {}

    def draw(self, i: int, controller: str, design_key: str) -> int:
        """The draw run i of ``controller`` flies (0 its own samples)."""
        plan = self.plan
        design = self.prepared.designs[design_key]
        ctl = self.controllers.get((controller, design_key))
        if ctl is None:
            cfg = plan.config_table(controller, plan.values(i))
            ctl = build_controller(
                controller, plan.specs[controller].factory, plan.params, design, cfg
            )
            self.controllers[(controller, design_key)] = ctl
        last = plan.campaign.campaign.max_draws - 1
        for draw in range(last):
            try:
                scenario = from_table(Scenario, plan.scenario_table(i, plan.values(i, draw)))
            except ConfigError:
                return draw
            if starts_in_feasible_set(scenario, ctl, design) is not False:
                return draw
        return last


def _shut_down(client, cluster, futures, quiet: bool) -> None:
    """Cancel what is still running and close the client and the local cluster within
    seconds; after an interruption, the closing workers' connection errors are not printed
    (nor later: the loggers stay silenced, since the event loop may report a closed stream
    after the close returned, as the process ends)."""
    import logging

    levels = {}
    if quiet:
        # every logger of theirs: Dask's configuration sets levels of its own on some children
        # (tornado.application: error), which a parent's level does not override
        roots = ("distributed", "tornado", "asyncio")
        names = [n for n in list(logging.root.manager.loggerDict) if n.split(".")[0] in roots]
        for name in {*roots, *names}:
            logger = logging.getLogger(name)
            levels[name] = logger.level
            logger.setLevel(logging.CRITICAL + 1)
    try:
        if futures:
            try:
                client.cancel(futures, force=True)
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        try:
            client.close(timeout=3)
        except Exception:  # noqa: BLE001
            pass
        if cluster is not None:
            try:
                cluster.close(timeout=5)
            except Exception:  # noqa: BLE001
                pass
    finally:
        if not quiet:
            for name, level in levels.items():
                logging.getLogger(name).setLevel(level)


def task_size(unsubmitted: int, window: int, submitted: int) -> int:
    """Flights in the next task: :data:`FLIGHTS_PER_TASK`, or fewer at both ends. After
    ``submitted`` tasks, the k-th window of tasks (``window`` of them) flies k flights each, so
    the first rows are stored as soon as single flights finish; once fewer than
    FLIGHTS_PER_TASK rows are left per task of the window, a task takes its share of the
    ``unsubmitted`` rows, so the last are single flights and the workers finish together. At
    least 1."""
    w = max(window, 1)
    return max(1, min(FLIGHTS_PER_TASK, unsubmitted // w, 1 + submitted // w))


def _lost_row(plan: Plan, i: int, c: str, metric_names, exc) -> dict:
    row = {
        "run": i,
        "controller": c,
        "grid_point": plan.grid_point(i),
        "seed": plan.run_seed(i),
        **plan.values(i),
        **dict.fromkeys(metric_names, math.nan),
    }
    row.update(status="error", message=f"{type(exc).__name__}: {exc}"[:500], wall_seconds=math.nan)
    return row
