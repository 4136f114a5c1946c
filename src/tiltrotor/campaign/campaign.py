"""Campaigns: many flights of one scenario under sampled uncertainty, on Dask distributed.

A campaign (``campaigns/*.toml``) names a base scenario, one or more controllers
(:mod:`tiltrotor.control.baselines`) and a sampling plan: a grid over named parameter paths
and/or Monte Carlo draws. Paths are

``plant.SECTION.KEY[.INDEX]``
    a scale factor on the flown vehicle's parameter (``plant.mass.load``, a factor of 1 is the
    nominal value; the controllers keep the nominal model);
``scenario.TABLE.KEY[.INDEX]``
    a value of the scenario (``scenario.initial.position.0`` [m],
    ``scenario.disturbance.0.amplitude`` [N]);
``controller.SECTION.KEY[.INDEX]``
    a value of the controller configuration (grids only: every value is a design).

Run ``i`` (one per grid point and Monte-Carlo draw; every controller flies it) flies grid point
``i mod n_grid`` and draws its values
from ``SeedSequence(seed, spawn_key=(i,))`` (the i-th child of ``SeedSequence(seed).spawn``) and
its scenario seed (wind turbulence, sensor noise) from the same sequence: a run's flight depends
on its index only, never on the worker count, the order or an interruption.

Results go to a Parquet store, a directory that ``pandas.read_parquet(store)`` opens: one row
per (run, controller), written by the main process as results arrive (one file per batch,
written atomically), with ``_campaign.json`` describing the campaign. ``resume`` skips the rows
already stored.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from distributed import WorkerPlugin

from .._config import ConfigError, from_table, get_path, read_toml, set_path, spec, to_table
from ..control.baselines import ControllerSpec, builtin_controllers, configure, resolve_factory
from ..control.config import ControllerConfig, load_controller_config
from ..control.design import ControllerDesign, get_design
from ..model.params import ParameterError, PlantParameters, load_parameters
from ..scenario.scenario import Scenario, load_scenario
from ..sim.closed_loop import (
    IncompleteRun,
    LostControl,
    RunInterrupted,
    RunTimeout,
    run_closed_loop,
)
from ..sim.criteria import recovery_metrics

__all__ = [
    "Campaign",
    "Plan",
    "load_campaign",
    "shipped_campaigns",
    "run_campaign",
    "read_store",
    "CampaignInterrupted",
    "TIMING_COLUMNS",
    "MAX_FLIGHTS",
    "WINDOW_PER_WORKER",
    "check_cluster_options",
]

#: Row columns that measure the machine, not the flight (excluded from determinism checks).
TIMING_COLUMNS = (
    "wall_seconds",
    "real_time_factor",
    "outer_step_us_median",
    "outer_step_us_max",
    "inner_step_us_median",
    "inner_step_us_max",
)
#: Columns every row has before the sampled parameters and the metrics.
KEY_COLUMNS = ("run", "controller", "grid_point", "seed")
STATUS_COLUMNS = ("status", "message", "success", "wall_seconds", "loop")
MANIFEST = "_campaign.json"
_SOURCES_KEY = b"tiltrotor_compacted_from"
TRAJECTORIES = "_trajectories"  # a leading "_": Parquet readers skip it
REPORT_DIR = "_report"
_PATH_ROOTS = ("plant", "scenario", "controller")
#: Default bound on a campaign's flights (runs x controllers): a typo such as
#: ``linspace = [0, 1, 1e9]`` is refused at once instead of planned for hours. A campaign that
#: means more sets ``campaign.max_flights``.
MAX_FLIGHTS = 10_000_000
#: Tasks in flight per worker: the campaign submits them in this window and stores rows as they
#: finish, so memory stays flat and Ctrl-C stops within seconds whatever the campaign's size.
WINDOW_PER_WORKER = 4
#: Finished rows are written as one Parquet part at least this often [s] (or every
#: FLUSH_ROWS rows): a kill loses at most this much work, and a long campaign leaves parts of
#: many rows, not one file per flight.
FLUSH_SECONDS = 2.0
FLUSH_ROWS = 1000
#: Free space a campaign asks of its store's file system, as a multiple of its rows' estimated
#: size (:func:`check_disk_space`): the final compaction holds every part and the merged file.
DISK_SAFETY = 2.0
#: Local worker processes at most per core (a larger cluster: --scheduler).
MAX_WORKERS_PER_CORE = 4


# ---------------------------------------------------------------------------------------------
# The campaign file
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Uniform:
    """Uniform on [low, high]."""

    path: str = spec()
    low: float = spec()
    high: float = spec()
    type: str = spec("uniform", choices=("uniform",))

    def validate(self, prefix: str) -> None:
        if not self.high >= self.low:
            raise ConfigError(f"{prefix}.high: must be >= low = {self.low}, got {self.high}")

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.low, self.high))


@dataclass(frozen=True)
class Normal:
    """Normal with ``mean`` and standard deviation ``std``."""

    path: str = spec()
    mean: float = spec()
    std: float = spec(ge=0)
    type: str = spec("normal", choices=("normal",))

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.normal(self.mean, self.std))


@dataclass(frozen=True)
class LogNormal:
    """Log-normal: ``median * exp(sigma * N(0, 1))`` (positive; for scale factors)."""

    path: str = spec()
    median: float = spec(gt=0)
    sigma: float = spec(ge=0)
    type: str = spec("lognormal", choices=("lognormal",))

    def draw(self, rng: np.random.Generator) -> float:
        return float(self.median * math.exp(self.sigma * rng.standard_normal()))


SAMPLE_TYPES = {"uniform": Uniform, "normal": Normal, "lognormal": LogNormal}


@dataclass(frozen=True)
class GridAxis:
    """One grid axis: explicit ``values`` or ``linspace = [start, stop, num]``."""

    path: str = spec()
    values: tuple[float, ...] = spec(())
    linspace: tuple[float, ...] = spec((), len=3)

    def validate(self, prefix: str) -> None:
        if bool(self.values) == bool(self.linspace):
            raise ConfigError(f"{prefix}: give exactly one of 'values' and 'linspace'")
        if self.linspace and (self.linspace[2] < 1 or not float(self.linspace[2]).is_integer()):
            raise ConfigError(f"{prefix}.linspace: num must be a positive integer")

    def points(self) -> np.ndarray:
        if self.values:
            return np.array(self.values, dtype=float)
        a, b, n = self.linspace
        return np.linspace(a, b, int(n))


@dataclass(frozen=True)
class CampaignSettings:
    scenario: str = spec(
        "paper", doc="a shipped scenario name or a TOML path (relative to the file)"
    )
    controllers: tuple[str, ...] = spec(("tube",), min_len=1)
    params: str = spec("", doc="plant TOML of the nominal vehicle (default: the paper's)")
    runs: int = spec(1, ge=1, doc="Monte-Carlo draws per grid point")
    seed: int = spec(0, ge=0)
    duration: float = spec(0.0, ge=0, doc="s; 0 keeps the scenario's")
    timeout: float = spec(600.0, gt=0, doc="s of wall time per run")
    trajectories: bool = spec(False, doc="also store every run as NetCDF")
    max_flights: int = spec(MAX_FLIGHTS, ge=1, doc="refuse a plan of more flights than this")
    success: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Campaign:
    """A campaign file (see ``campaigns/montecarlo.toml``)."""

    campaign: CampaignSettings = spec()
    scenario: dict[str, Any] = field(default_factory=dict)
    sample: tuple[Uniform | Normal | LogNormal, ...] = spec(
        (), variants=SAMPLE_TYPES, default_variant="uniform"
    )
    grid: tuple[GridAxis, ...] = spec(())
    controllers: dict[str, ControllerSpec] = field(default_factory=dict)

    def validate(self, prefix: str) -> None:
        seen = set()
        for kind, entries in (("sample", self.sample), ("grid", self.grid)):
            for j, e in enumerate(entries):
                root = e.path.split(".")[0]
                if root not in _PATH_ROOTS or "." not in e.path:
                    raise ConfigError(
                        f"{kind}[{j}].path: {e.path!r} must start with one of "
                        f"{', '.join(r + '.' for r in _PATH_ROOTS)}"
                    )
                if kind == "sample" and root == "controller":
                    raise ConfigError(
                        f"sample[{j}].path: {e.path!r}: controller parameters can only be "
                        "gridded (every value needs its own design)"
                    )
                if e.path in seen:
                    raise ConfigError(f"{kind}[{j}].path: {e.path!r} is sampled twice")
                seen.add(e.path)
        for key in self.campaign.success:
            if key in KEY_COLUMNS + STATUS_COLUMNS:
                raise ConfigError(f"campaign.success.{key}: not a metric")


def campaigns_dir() -> Path:
    return Path(str(resources.files("tiltrotor") / "campaigns"))


def shipped_campaigns() -> list[str]:
    """Names of the campaigns that ship with the package (``tiltrotor campaign NAME``)."""
    return sorted(p.stem for p in campaigns_dir().glob("*.toml"))


def load_campaign(path: str | Path) -> tuple[Campaign, Path]:
    """Load and validate a campaign file or a shipped name; returns it and its directory."""
    p = Path(path)
    if not p.is_file() and str(path) in shipped_campaigns():
        p = campaigns_dir() / f"{path}.toml"
    return from_table(Campaign, read_toml(p)), p.resolve().parent


# ---------------------------------------------------------------------------------------------
# The plan: what run i flies
# ---------------------------------------------------------------------------------------------


def _merge(base: dict, over: dict) -> dict:
    """Deep merge of tables (``over`` wins; lists and values are replaced, and so is a tagged
    table whose ``type`` changes, e.g. a square trajectory made a hover)."""
    out = dict(base)
    for k, v in over.items():
        old = out.get(k)
        same_kind = isinstance(old, dict) and v.get("type", old.get("type")) == old.get("type")
        out[k] = _merge(old, v) if isinstance(v, dict) and same_kind else v
    return out


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one flight (plain data)."""

    run: int
    controller: str
    factory: str
    grid_point: int
    seed: int
    values: dict[str, float]
    scenario: dict
    config: dict
    design_key: str
    timeout: float
    trajectory: str  # NetCDF path, or "" for none


class Plan:
    """A campaign resolved against its base scenario, vehicle and controllers.

    Parameters
    ----------
    campaign : Campaign
    base_dir : Path
        Directory relative paths of the campaign file refer to.
    runs : int, optional
        Overrides ``campaign.runs`` (Monte-Carlo draws per grid point).
    controllers : sequence of str, optional
        Overrides ``campaign.controllers``.
    """

    def __init__(self, campaign: Campaign, base_dir: Path, runs=None, controllers=None):
        self.campaign = campaign
        st = campaign.campaign
        self.runs = int(runs) if runs is not None else st.runs
        if self.runs < 1:
            raise ConfigError(f"--runs: must be >= 1, got {self.runs}")
        if controllers is not None and not list(controllers):
            raise ConfigError("--controllers: no controller named (e.g. --controllers tube,lqr)")
        self.controller_names = tuple(controllers) if controllers is not None else st.controllers
        self._check_size()
        twice = sorted({c for c in self.controller_names if self.controller_names.count(c) > 1})
        if twice:
            raise ConfigError(f"campaign.controllers: {', '.join(twice)} listed twice")
        scen = Path(st.scenario)
        if not scen.is_absolute() and (base_dir / scen).is_file():
            scen = base_dir / scen  # a file next to the campaign; otherwise a shipped name
        self._scenario_file = scen if scen.is_file() else None
        base = load_scenario(scen if scen.is_file() else st.scenario).to_dict()
        if st.duration > 0:
            base["simulation"]["duration"] = st.duration
        # validated, with every default filled in (so that each path names an existing entry)
        self.base_scenario = to_table(from_table(Scenario, _merge(base, campaign.scenario)))
        ppath = Path(st.params) if st.params else None
        if ppath is not None and not ppath.is_absolute():
            ppath = base_dir / ppath
        self._params_file = ppath
        self.params: PlantParameters = load_parameters(ppath)
        self.base_config = load_controller_config()
        specs = {**builtin_controllers(), **campaign.controllers}
        self.specs: dict[str, ControllerSpec] = {}
        for name in self.controller_names:
            if name not in specs:
                raise ConfigError(
                    f"campaign.controllers: unknown controller {name!r} (known: "
                    f"{', '.join(sorted(specs))}; define others in [controllers.NAME])"
                )
            self.specs[name] = specs[name]
        self.axes = [(a.path, a.points()) for a in campaign.grid]
        self.n_grid = int(np.prod([len(p) for _, p in self.axes])) if self.axes else 1
        self.n_runs = self.n_grid * self.runs
        self.columns = [a.path for a in campaign.grid] + [s.path for s in campaign.sample]
        self._seeds_scenario = not any(c == "scenario.simulation.seed" for c in self.columns)
        self._check_paths()

    def _check_size(self) -> None:
        """Refuse more flights than ``campaign.max_flights``, before the grid is built."""
        st = self.campaign.campaign
        sizes = [len(a.values) if a.values else int(a.linspace[2]) for a in self.campaign.grid]
        n_grid = math.prod(sizes)
        flights = n_grid * self.runs * len(self.controller_names)
        if flights > st.max_flights:
            axes = " x ".join(
                f"{n} ({a.path})" for n, a in zip(sizes, self.campaign.grid, strict=True)
            )
            raise ConfigError(
                f"campaign: {flights} flights (grid {axes or '1'}, {self.runs} runs, "
                f"{len(self.controller_names)} controllers) exceed campaign.max_flights = "
                f"{st.max_flights}; shrink the plan or raise campaign.max_flights"
            )

    def input_files(self) -> dict[str, Path]:
        """The files the plan reads besides the campaign file (scenario and vehicle)."""
        out = {}
        if self._scenario_file is not None:
            out["campaign.scenario"] = self._scenario_file
        if self._params_file is not None:
            out["campaign.params"] = self._params_file
        return out

    def _check_paths(self) -> None:
        """Every sampled path must name an existing entry (a typo fails before any flight).
        The check sets each entry to its own base value; sampled values that the vehicle,
        scenario or controller rejects are rows with status ``invalid`` instead."""
        nominal: dict[str, float] = {}
        controller_table = to_table(self.base_config)
        for path in self.columns:
            root, _, rest = path.partition(".")
            if root == "plant":
                _check_plant_path(self.params, rest)
                nominal[path] = 1.0
            elif root == "scenario":
                nominal[path] = get_path(self.base_scenario, rest, "scenario.")
            else:
                nominal[path] = get_path(controller_table, rest, "controller.")
        self.scenario_table(0, nominal)
        for name in self.controller_names:
            self.config_table(name, nominal)

    # -- sampling ---------------------------------------------------------------------------
    def sequence(self, i: int) -> np.random.SeedSequence:
        """Run i's randomness: the i-th child of ``SeedSequence(seed).spawn``."""
        return np.random.SeedSequence(self.campaign.campaign.seed, spawn_key=(i,))

    def grid_point(self, i: int) -> int:
        """Run i flies grid point ``i mod n_grid`` (its draw ``i div n_grid``): an index keeps
        its meaning when ``runs`` grows on resume."""
        return i % self.n_grid

    def values(self, i: int) -> dict[str, float]:
        """The sampled parameter values of run i, by path (grid axes first, in file order)."""
        out: dict[str, float] = {}
        if self.axes:
            idx = np.unravel_index(self.grid_point(i), [len(p) for _, p in self.axes])
            for (path, pts), j in zip(self.axes, idx, strict=True):
                out[path] = float(pts[j])
        rng = np.random.default_rng(self.sequence(i))
        for s in self.campaign.sample:
            out[s.path] = s.draw(rng)
        return out

    def run_seed(self, i: int) -> int:
        """The scenario seed of run i (wind, noise), from its own sequence."""
        if not self._seeds_scenario:
            return int(self.values(i)["scenario.simulation.seed"])
        return int(self.sequence(i).generate_state(1, np.uint32)[0])

    # -- building ---------------------------------------------------------------------------
    def scenario_table(self, i: int, values: dict[str, float]) -> dict:
        """Run i's scenario as a table (validated by the worker that flies it: an invalid
        sample is that run's row, not the campaign's end)."""
        table = json.loads(json.dumps(self.base_scenario))
        if self._seeds_scenario:
            table["simulation"]["seed"] = self.run_seed(i)
        plant = dict(table.get("plant", {}))
        for path, v in values.items():
            root, _, rest = path.partition(".")
            if root == "scenario":
                value: Any = int(v) if rest == "simulation.seed" else v
                set_path(table, rest, value, "scenario.")
            elif root == "plant":
                plant[rest] = plant.get(rest, 1.0) * v
        table["plant"] = plant
        return table

    def config_table(self, controller: str, values: dict[str, float]) -> ControllerConfig:
        """The controller configuration of ``controller`` at these values."""
        spec_ = self.specs[controller]
        cfg = configure(self.base_config, spec_.config, f"controllers.{controller}.config.")
        over = {p.partition(".")[2]: v for p, v in values.items() if p.startswith("controller.")}
        return configure(cfg, over, "controller.")

    def task(self, i: int, controller: str, design_key: str, store: Path | None) -> RunTask:
        values = self.values(i)
        st = self.campaign.campaign
        traj = ""
        if st.trajectories and store is not None:
            traj = str(store / TRAJECTORIES / f"run-{i:06d}-{controller}.nc")
        return RunTask(
            run=i,
            controller=controller,
            factory=self.specs[controller].factory,
            grid_point=self.grid_point(i),
            seed=self.run_seed(i),
            values=values,
            scenario=self.scenario_table(i, values),
            config=to_table(self.config_table(controller, values)),
            design_key=design_key,
            timeout=st.timeout,
            trajectory=traj,
        )

    def description(self) -> dict:
        """What identifies the campaign in its store (``runs`` may grow on resume; the bound
        ``max_flights`` changes no flight)."""
        table = to_table(self.campaign)
        table["campaign"].pop("runs")
        table["campaign"].pop("max_flights")
        return {
            "campaign": table,
            "base_scenario": self.base_scenario,
            "parameters": self.params.to_dict(),
            "controllers": {n: to_table(s) for n, s in self.specs.items()},
        }


def _check_plant_path(params: PlantParameters, key: str) -> None:
    try:
        params.scaled({key: 1.0})
    except ParameterError as exc:
        raise ConfigError(f"plant.{exc}") from None
    except (ValueError, TypeError):  # e.g. a text entry: "source.paper"
        raise ConfigError(
            f"plant.{key}: not a numeric parameter (a scale factor needs one)"
        ) from None


# ---------------------------------------------------------------------------------------------
# One flight (on a worker)
# ---------------------------------------------------------------------------------------------

_WORKER_CONTROLLERS: dict = {}  # built controllers of this worker process, reused after reset


def _controller(task: RunTask, params, design, config):
    key = (task.factory, task.design_key, json.dumps(task.config, sort_keys=True))
    ctl = _WORKER_CONTROLLERS.get(key)
    if ctl is None:
        ctl = resolve_factory(task.factory)(params, design, config)
        _WORKER_CONTROLLERS[key] = ctl
    return ctl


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
    status, message, results = "completed", "", None
    try:
        params = PlantParameters.from_dict(params_table)
        scenario = from_table(Scenario, task.scenario)
        config = from_table(ControllerConfig, task.config)
        ctl = _controller(task, params, design, config)
        # setup counts too; a budget spent in setup is the smallest one run_closed_loop takes
        # (> 0): the loop stops at its first check, a timeout with the flight until then
        budget = max(task.timeout - (time.perf_counter() - t0), math.ulp(0.0))
        results = run_closed_loop(
            scenario, config, params, controller=ctl, design=design, timeout=budget
        )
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
        metrics.update(_row_metrics(results))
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


def _row_metrics(results) -> dict:
    """A row's metrics: the run's (:meth:`Results.compute_metrics`) and the recovery metrics
    (:func:`tiltrotor.sim.criteria.recovery_metrics`), as floats."""
    m = {k: v for k, v in results.metrics.items() if k != "status"}
    m.update(recovery_metrics(results.arrays, results.meta))
    return {k: float(v) for k, v in m.items()}


def succeeded(row: dict, success: dict[str, float]) -> bool:
    """A run succeeds when it completed, stayed finite and keeps every metric bound of
    ``[campaign.success]`` (``metric <= bound``)."""
    ok = row["status"] == "completed" and row.get("no_nan") == 1.0
    return bool(ok and all(row[k] <= b for k, b in success.items()))


# ---------------------------------------------------------------------------------------------
# The store
# ---------------------------------------------------------------------------------------------


class Store:
    """A directory of Parquet files plus ``_campaign.json``."""

    def __init__(self, path: Path, columns: list[str]):
        self.path = path
        self.columns = columns

    @classmethod
    def open(
        cls, path: str | Path, plan: Plan, metric_names, resume: bool, check_only: bool = False
    ) -> Store | None:
        """Open (``resume``) or create the store of ``plan``; with ``check_only`` only the checks
        run and nothing is written (returns None for a store still to be created)."""
        path = Path(path)
        desc = plan.description()
        digest = _digest(desc)
        columns = store_columns(plan, metric_names)
        for key in plan.campaign.campaign.success:
            if key not in metric_names:
                raise ConfigError(
                    f"campaign.success.{key}: not a metric (metrics: {', '.join(metric_names)})"
                )
        old = cls._held(path, digest, resume)
        if old is not None:
            store = cls(path, old["columns"])
            store.repair()
            return store
        if check_only:
            return None
        path.mkdir(parents=True, exist_ok=True)
        from ..sim.results import git_revision, package_versions

        record = {
            "digest": digest,
            "description": desc,
            "columns": columns,
            "parameter_columns": plan.columns,
            "metric_columns": list(metric_names),
            "timing_columns": list(TIMING_COLUMNS),
            "success": dict(plan.campaign.campaign.success),
            "grid": {p: pts.tolist() for p, pts in plan.axes},
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "versions": package_versions(),
            "git_revision": git_revision(),
        }
        tmp = path / f".{MANIFEST}.{uuid.uuid4().hex}.tmp"
        tmp.write_text(json.dumps(record, indent=1, allow_nan=False))
        os.replace(tmp, path / MANIFEST)
        return cls(path, columns)

    @staticmethod
    def _held(path: Path, digest: str, resume: bool) -> dict | None:
        """The manifest of the campaign ``path`` holds (``resume`` and the same ``digest``), or
        None for an absent or empty directory; anything else is a ConfigError."""
        if (path / MANIFEST).exists():
            if not resume:
                raise ConfigError(
                    f"--store: {path} already holds a campaign (use --resume to continue it, "
                    "or another --store)"
                )
            old = read_manifest(path)
            if old.get("digest") != digest:
                raise ConfigError(
                    f"--store: {path} holds another campaign (its campaign file, scenario, "
                    "vehicle or controllers differ); use another --store"
                )
            return old
        if path.exists() and not path.is_dir():
            raise ConfigError(f"--store: {path} is a file, not a campaign store directory")
        if path.exists() and any(path.iterdir()):
            raise ConfigError(f"--store: {path} exists and is not a campaign store")
        return None

    def schema(self):
        import pyarrow as pa

        types = {
            "run": pa.int64(),
            "controller": pa.string(),
            "grid_point": pa.int64(),
            "seed": pa.int64(),
            "status": pa.string(),
            "message": pa.string(),
            "success": pa.bool_(),
            "loop": pa.string(),
        }
        return pa.schema([(c, types.get(c, pa.float64())) for c in self.columns])

    def done(self) -> set[tuple[int, str]]:
        df = read_store(self.path)
        return set(zip(df["run"].tolist(), df["controller"].tolist(), strict=True))

    def append(self, rows: list[dict]) -> None:
        """Write ``rows`` as one new Parquet file (atomically: a kill leaves it whole or
        absent)."""
        import pyarrow as pa

        if not rows:
            return
        table = pa.Table.from_pylist(
            [{c: r.get(c) for c in self.columns} for r in rows], schema=self.schema()
        )
        self._write(table)

    def _write(self, table, sources=()) -> Path:
        import pyarrow.parquet as pq

        name = f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
        if sources:
            meta = {_SOURCES_KEY: json.dumps(sorted(sources)).encode()}
            table = table.replace_schema_metadata({**(table.schema.metadata or {}), **meta})
        tmp = self.path / f".{name}.tmp"
        try:
            pq.write_table(table, tmp)
            os.replace(tmp, self.path / name)
        except BaseException:  # Ctrl-C while writing: no half file left behind
            tmp.unlink(missing_ok=True)
            raise
        return self.path / name

    def compact(self) -> None:
        """Merge the part files into one: the new file lists its sources, which are deleted
        after it is in place (a kill in between is repaired by :meth:`repair`)."""
        import pyarrow.parquet as pq

        parts = sorted(self.path.glob("part-*.parquet"))
        if len(parts) < 2:
            return
        table = pq.ParquetDataset(parts).read()
        self._write(table, [p.name for p in parts])
        for p in parts:
            p.unlink(missing_ok=True)

    def repair(self) -> None:
        """Delete the parts a compacted file already holds (left by a kill during
        :meth:`compact`)."""
        live = set(_live_parts(self.path))
        for p in self.path.glob("part-*.parquet"):
            if p not in live:
                p.unlink(missing_ok=True)


def _digest(description: dict) -> str:
    return hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()


def store_columns(plan: Plan, metric_names) -> list[str]:
    """The columns of ``plan``'s rows, in their order in the store."""
    return list(KEY_COLUMNS) + plan.columns + list(STATUS_COLUMNS) + list(metric_names)


def check_store(store: str | Path, plan: Plan, resume: bool) -> None:
    """At once, before any design or flight: ``store`` is a directory this process can write
    or can create (nothing is created yet: a campaign that fails before its first row leaves
    no store; a path under a file, in ``/proc``, on a read-only file system or without write
    permission is refused) that holds nothing or, with ``resume``, this campaign. A ConfigError
    (or a PathError) names ``--store``."""
    from .._paths import PathError, check_writable_dir

    store = Path(store)
    if store.exists() and not store.is_dir():
        raise ConfigError(f"--store: {store} is a file, not a campaign store directory")
    Store._held(store, _digest(plan.description()), resume)
    if store.exists():
        check_writable_dir(store, "--store")
        if plan.campaign.campaign.trajectories and (store / TRAJECTORIES).exists():
            check_writable_dir(store / TRAJECTORIES, "--store")
        return
    parent = store.absolute().parent
    while not parent.exists() and not parent.is_symlink():
        parent = parent.parent
    try:
        if not parent.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR))
        with tempfile.TemporaryFile(dir=parent):  # what creating the store needs, unnamed
            pass
    except OSError as exc:
        raise PathError(f"--store: cannot write to {store} ({exc.strerror or exc})") from None


def parquet_bytes(columns: list[str], controllers, rows: int) -> float:
    """Bytes ``rows`` rows take as Parquet parts of at most :data:`FLUSH_ROWS` rows: each row's
    values and each part's own (footer, column statistics), measured by writing rows of the
    store's schema in memory. The values are random (incompressible: an upper bound on the
    data; a real row, with counts and zeros, compresses further). It counts the fewest parts;
    a campaign of slow flights writes more (one per :data:`FLUSH_SECONDS`), each adding its
    footer."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = Store(Path("."), columns).schema()
    text = {"controller": max(controllers, key=len), "status": "completed", "loop": "compiled"}
    rng = np.random.default_rng(0)

    def size(n: int) -> int:
        arrays = []
        for f in schema:
            if pa.types.is_floating(f.type):
                arrays.append(pa.array(rng.random(n), f.type))
            elif pa.types.is_integer(f.type):
                arrays.append(pa.array(rng.integers(0, 2**62, n), f.type))
            elif pa.types.is_boolean(f.type):
                arrays.append(pa.array(rng.random(n) < 0.5, f.type))
            else:
                arrays.append(pa.array([text.get(f.name, "")] * n, f.type))
        sink = pa.BufferOutputStream()
        pq.write_table(pa.Table.from_arrays(arrays, schema=schema), sink)
        return sink.getvalue().size

    one, full = size(1), size(FLUSH_ROWS)
    per_row = (full - one) / (FLUSH_ROWS - 1)
    per_part = one - per_row
    return rows * per_row + math.ceil(rows / FLUSH_ROWS) * per_part


def _free_bytes(path: Path) -> int:
    """Free bytes of the file system ``path`` is (or will be created) on."""
    import shutil

    path = Path(path).absolute()
    while not path.exists():
        path = path.parent
    return shutil.disk_usage(path).free


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.3g} {unit}"
        n /= 1000
    raise AssertionError  # unreachable


def check_disk_space(
    store: Path, columns: list[str], controllers, rows: int, trajectory_bytes: float = 0.0
) -> None:
    """Refuse, before the first flight, a campaign whose rows cannot fit the free space of the
    store's file system: :func:`parquet_bytes` times :data:`DISK_SAFETY` (the final compaction
    writes the merged file before it deletes the parts), plus ``trajectory_bytes`` [B] per row
    when the campaign keeps trajectories (one NetCDF file each). A ConfigError names
    ``--store``, the space needed and the space free."""
    rows_bytes = parquet_bytes(columns, controllers, rows)
    need = DISK_SAFETY * rows_bytes + rows * trajectory_bytes
    free = _free_bytes(store)
    if need > free:
        traj = f" and {_size(trajectory_bytes)} per trajectory" if trajectory_bytes else ""
        raise ConfigError(
            f"--store: {store} has {_size(free)} free; the {rows} rows to run need about "
            f"{_size(need)} ({_size(rows_bytes / rows)} per row, {DISK_SAFETY:g} times for the "
            f"final compaction{traj}); free some space or choose another --store"
        )


#: What every manifest holds (``_campaign.json``), and every row.
MANIFEST_KEYS = ("digest", "description", "columns", "parameter_columns", "metric_columns")
ROW_COLUMNS = ("run", "controller", "grid_point", "status", "success")
_REPAIR = "move it out of the store, then `tiltrotor campaign ... --resume` flies its rows again"


def read_manifest(path: str | Path) -> dict:
    """The validated ``_campaign.json`` of the store ``path``; a ConfigError (one line) names
    the file and what is wrong with it."""
    path = Path(path)
    manifest = path / MANIFEST
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{path}: a file, not a campaign store (a directory)")
    if not manifest.exists():
        raise ConfigError(f"{path}: not a campaign store (no {MANIFEST})")
    again = "restore it, or run the campaign again into a new --store"
    try:
        meta = json.loads(manifest.read_bytes().decode("utf-8"))
    except IsADirectoryError:
        raise ConfigError(f"{manifest}: a directory, not the store's description") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{manifest}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset "
            f"{exc.start}): the store's description is damaged; {again}"
        ) from None
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f"{manifest}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno}): "
            f"the store's description is damaged; {again}"
        ) from None
    except OSError as exc:
        raise ConfigError(f"{manifest}: cannot read ({exc.strerror or exc})") from None
    if not isinstance(meta, dict):
        raise ConfigError(f"{manifest}: expected a JSON object, got {type(meta).__name__}; {again}")
    for key in MANIFEST_KEYS:
        if key not in meta:
            raise ConfigError(
                f"{manifest}: no {key!r} entry (damaged or not written by tiltrotor); {again}"
            )
    if not isinstance(meta["columns"], list) or not all(
        isinstance(c, str) for c in meta["columns"]
    ):
        raise ConfigError(f"{manifest}: 'columns' must be a list of names; {again}")
    desc = meta["description"]
    if not isinstance(desc, dict) or not isinstance(desc.get("controllers"), dict):
        raise ConfigError(f"{manifest}: no 'description.controllers' entry; {again}")
    return meta


def _part_schema(part: Path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(part)
    except (pa.ArrowException, OSError) as exc:
        raise ConfigError(
            f"{part}: not a readable Parquet file ({' '.join(str(exc).split())[:120]}); {_REPAIR}"
        ) from None
    missing = [c for c in ROW_COLUMNS if c not in schema.names]
    if missing:
        raise ConfigError(f"{part}: no column {missing[0]!r} (not a part of this store); {_REPAIR}")
    return schema


def _live_parts(path: Path) -> list[Path]:
    """The part files, without those a compacted file already holds (a kill during
    :meth:`Store.compact` leaves both until :meth:`Store.repair`); each one checked."""
    parts = sorted(path.glob("part-*.parquet"))
    merged: set[str] = set()
    for p in parts:
        meta = _part_schema(p).metadata or {}
        if _SOURCES_KEY in meta:
            try:
                merged.update(json.loads(meta[_SOURCES_KEY]))
            except (ValueError, TypeError):
                raise ConfigError(f"{p}: damaged compaction record; {_REPAIR}") from None
    return [p for p in parts if p.name not in merged]


def read_store(path: str | Path):
    """The store as a :class:`pandas.DataFrame`, one row per (run, controller), sorted by run;
    ``df.attrs["campaign"]`` holds the manifest. Every reader of a store comes here: a damaged
    manifest or part is a ConfigError naming the file and how to repair it."""
    import pandas as pd
    import pyarrow as pa

    path = Path(path)
    meta = read_manifest(path)
    parts = _live_parts(path)
    if not parts:
        df = pd.DataFrame({c: [] for c in meta["columns"]})
    else:
        import pyarrow.parquet as pq

        try:
            df = pq.ParquetDataset(parts).read().to_pandas()
        except (pa.ArrowException, OSError) as exc:
            raise ConfigError(
                f"{path}: its part files do not read together "
                f"({' '.join(str(exc).split())[:160]}); {_REPAIR.replace('it', 'the odd part')}"
            ) from None
    order = {c: k for k, c in enumerate(meta["description"]["controllers"])}
    df = df.assign(_order=df["controller"].map(order))
    df = df.sort_values(["run", "_order"], kind="stable").drop(columns="_order")
    df = df.reset_index(drop=True)
    df.attrs["campaign"] = meta
    df.attrs["store"] = str(path)
    return df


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

    def design_key(self, plan: Plan, controller: str, values: dict) -> str:
        """The design run ``values`` of ``controller`` flies with."""
        return self.design_keys[_config_key(controller, plan.config_table(controller, values))]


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
            configs.setdefault(_config_key(name, cfg), cfg)
    for (name, cfg_key), cfg in configs.items():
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
            metric_names = list(_row_metrics(res))
        t = np.asarray(res.arrays["t"], dtype=float)
        flown = float(t[-1] - t[0]) if t.size > 1 else 0.0
        if flown > 0:
            nbytes = sum(np.asarray(a).nbytes for a in res.arrays.values())
            rate = max(rate, nbytes / flown)
    return Prepared(designs, keys, loaded_artifacts(), metric_names, rate)


def build_controller(name: str, factory: str, params, design, config):
    """``factory(params, design, config)``, checked: a campaign file's ``factory`` names code
    that runs (like a Python configuration file); what it names must build a controller
    (:func:`tiltrotor.interfaces.check_controller`), else a ConfigError (or, for what is not
    a controller, a ConformanceError) names the field."""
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


class _QuietWorker(WorkerPlugin):
    """Dask worker plugin of the local workers only: the worker process ignores SIGINT.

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


def _uninterrupted(make, undo):
    """``make()`` run to its end even when Ctrl-C (or the CLI's SIGTERM) arrives meanwhile: a
    cluster interrupted half-started leaves worker processes that keep the interpreter from
    exiting. It runs in a helper thread; an interruption is re-raised once it is done, after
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

    threading.Thread(target=target, name="tiltrotor-cluster-start", daemon=True).start()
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

    Raises
    ------
    CampaignInterrupted
        On Ctrl-C (or SIGTERM in the CLI), after storing the rows finished so far.
    """
    from dask.distributed import as_completed

    check_cluster_options(workers, scheduler, connect_timeout)  # at once
    store = Path(store)
    check_store(store, plan, resume)  # and before the designs, which may take minutes
    t_start = time.perf_counter()
    prepared = prepare(plan, log)
    metric_names = prepared.metric_names
    existing = Store.open(store, plan, metric_names, resume, check_only=True)
    done = existing.done() if existing is not None else set()
    total = plan.n_runs * len(plan.controller_names)
    names = plan.controller_names
    n_done = sum(1 for i, c in done if i < plan.n_runs and c in names)
    n_todo = total - n_done
    if not n_todo:
        log(f"{store}: all {total} rows already stored")
        return read_store(store)
    keep = plan.campaign.campaign.trajectories  # one file per row
    check_disk_space(
        store,
        existing.columns if existing is not None else store_columns(plan, metric_names),
        names,
        n_todo,
        prepared.trajectory_rate * plan.base_scenario["simulation"]["duration"] if keep else 0.0,
    )
    todo = ((i, c) for i in range(plan.n_runs) for c in names if (i, c) not in done)
    t_prepared = time.perf_counter()
    client = cluster = None
    t_cluster = time.perf_counter()
    bar = None
    stored = n_done
    pending: dict[str, tuple[int, str]] = {}
    futures: dict[str, Any] = {}
    buffer: list[dict] = []
    interrupted = False
    st = None

    def flush(target) -> int:
        """Write the finished rows as one part (taken first: an interruption while writing
        loses them to --resume, never stores them twice)."""
        rows = buffer[:]
        del buffer[:]
        target.append(rows)
        return len(rows)

    try:
        client, cluster = _cluster(workers, scheduler, connect_timeout)  # then the store
        t_cluster = time.perf_counter()
        st = existing or Store.open(store, plan, metric_names, resume)
        if plan.campaign.campaign.trajectories:
            (store / TRAJECTORIES).mkdir(exist_ok=True)
        n_workers = len(client.scheduler_info()["workers"])
        log(f"dask: {n_workers} workers, dashboard {client.dashboard_link}")
        client.register_plugin(_Artifacts(prepared.artifacts))
        remote = {k: client.scatter(d, broadcast=True) for k, d in prepared.designs.items()}
        params_table = plan.params.to_dict()
        window = WINDOW_PER_WORKER * max(n_workers, 1)
        running = as_completed(with_results=True, raise_errors=False)

        def submit_next() -> bool:
            for i, c in todo:
                task = plan.task(i, c, prepared.design_key(plan, c, plan.values(i)), store)
                fut = client.submit(
                    execute,
                    task,
                    remote[task.design_key],
                    params_table,
                    metric_names,
                    key=f"run-{i}-{c}-{uuid.uuid4().hex[:6]}",
                    priority=-i,
                    pure=False,
                )
                pending[fut.key] = (i, c)
                futures[fut.key] = fut
                running.add(fut)
                return True
            return False

        for _ in range(window):
            if not submit_next():
                break
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=total, initial=n_done, unit="run", desc="campaign")
        last_flush = -math.inf  # the first rows at once, then every FLUSH_SECONDS
        for batch in running.batches():
            for fut, result in batch:
                i, c = pending.pop(fut.key)
                futures.pop(fut.key, None)
                if not isinstance(result, dict):
                    # the worker died running it (Dask retried it) or it was cancelled
                    result = _lost_row(plan, i, c, metric_names, result)
                result["success"] = succeeded(result, plan.campaign.campaign.success)
                buffer.append(result)
                submit_next()
            if bar is not None:
                bar.update(len(batch))
            if len(buffer) >= FLUSH_ROWS or time.monotonic() - last_flush >= FLUSH_SECONDS:
                stored += flush(st)
                last_flush = time.monotonic()
        stored += flush(st)
        t_end = time.perf_counter()
        st.compact()  # one file per campaign rather than one per batch
    except KeyboardInterrupt:
        interrupted = True
        if st is not None:
            stored += flush(st)  # the rows that finished before the interruption
        raise CampaignInterrupted(stored, total) from None
    finally:
        if bar is not None:
            bar.close()
        if client is not None:
            _shut_down(client, cluster, list(futures.values()), quiet=interrupted)
    df = read_store(store)
    df.attrs["timing"] = {
        "prepare_seconds": t_prepared - t_start,
        "cluster_start_seconds": t_cluster - t_prepared,
        "execute_seconds": t_end - t_cluster,
        "rows_run": n_todo,
        "workers": n_workers,
    }
    return df


def _shut_down(client, cluster, futures, quiet: bool) -> None:
    """Cancel what is still running and close the client and the local cluster within
    seconds; after an interruption, the closing workers' connection errors are not printed
    (nor later: the loggers stay silenced, since the event loop may report a closed stream
    after the close returned, as the process ends)."""
    import logging

    levels = {}
    if quiet:
        for name in ("distributed", "tornado", "asyncio"):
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


# ---------------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------------

#: Metrics of the summary table, with their percentiles (5, 50, 95).
SUMMARY_METRICS = ("rms_xy", "max_gamma_dev", "max_tilt", "saturation_seconds")


def summary_table(df):
    """Per controller: ``runs`` (a count), ``completed_fraction`` and ``success_fraction`` (of
    the runs), and the 5/50/95th percentiles of :data:`SUMMARY_METRICS` over the completed
    runs."""
    import pandas as pd

    rows = []
    for name, g in df.groupby("controller", sort=False):
        done = g[g["status"] == "completed"]
        row = {
            "controller": name,
            "runs": len(g),
            "completed_fraction": float((g["status"] == "completed").mean()),
            "success_fraction": float(g["success"].mean()),
        }
        for m in SUMMARY_METRICS:
            for q in (5, 50, 95):
                row[f"{m}_p{q}"] = float(np.percentile(done[m], q)) if len(done) else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


def compare_table(df):
    """The side-by-side comparison of ``tiltrotor compare``, one row per controller.

    Counts are named as counts, fractions as fractions: ``runs``; ``flown_runs`` the runs that
    flew (completed or stopped; not invalid or failed to start); ``diverged_runs``;
    ``success_fraction`` of the runs; ``E_violation_run_fraction`` /
    ``V_violation_run_fraction`` the fractions of the flown runs with at least one outer step
    outside E / V (``*_violations_per_run`` the mean count per flown run), and
    ``infeasible_qp_run_fraction`` of those whose QP was infeasible at least once (a fallback
    or the soft problem, so a baseline without a QP has 0); rms_xy [m] and the load swing
    [rad] are the median and 95th percentile over the completed runs; compute time is the
    median over runs of each run's median outer step [us].
    """
    import pandas as pd

    rows = []
    for name, g in df.groupby("controller", sort=False):
        done = g[g["status"] == "completed"]
        flown = g[np.isfinite(g["E_violations"])]  # completed or stopped; not invalid or error

        def frac(values) -> float:
            return float(values.mean()) if len(values) else math.nan

        def pct(col, q, d=done):
            return float(np.percentile(d[col], q)) if len(d) else math.nan

        def infeasible(d):
            """Infeasible QPs per run: fallbacks and soft-problem steps (columns a store of
            an older version may lack)."""
            cols = [c for c in ("qp_fallbacks", "qp_soft_steps") if c in d]
            return d[cols].sum(axis=1) if cols else pd.Series(0, index=d.index)

        rows.append(
            {
                "controller": name,
                "runs": len(g),
                "flown_runs": len(flown),
                "success_fraction": float(g["success"].mean()),
                "diverged_runs": int((g["status"] == "diverged").sum()),
                "E_violation_run_fraction": frac(flown["E_violations"] > 0),
                "E_violations_per_run": frac(flown["E_violations"]),
                "V_violation_run_fraction": frac(flown["V_violations"] > 0),
                "V_violations_per_run": frac(flown["V_violations"]),
                "infeasible_qp_run_fraction": frac(infeasible(flown) > 0),
                "rms_xy_median": pct("rms_xy", 50),
                "rms_xy_p95": pct("rms_xy", 95),
                "max_load_swing_median": pct("max_load_swing", 50),
                "max_load_swing_p95": pct("max_load_swing", 95),
                "saturation_seconds_mean": float(done["saturation_seconds"].mean())
                if len(done)
                else math.nan,
                "outer_step_us_median": float(g["outer_step_us_median"].median()),
            }
        )
    return pd.DataFrame(rows)


def markdown_table(table) -> str:
    """A pandas table as GitHub markdown (no extra dependency), numbers to 4 significant
    digits."""
    cols = list(table.columns)

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in table.iterrows():
        lines.append("| " + " | ".join(fmt(r[c]) for c in cols) + " |")
    return "\n".join(lines)


def grid_success(df, grid: dict, controller: str):
    """The success rate per cell of the first two grid axes (averaged over the draws and any
    further axes); a one-axis grid is one row. Returns ``(x_path, xs, y_path, ys, rate)`` with
    ``rate`` of shape (len(ys), len(xs)), NaN where no run is stored."""
    axes = list(grid.items())
    shape = [len(v) for _, v in axes]
    (px, xs) = axes[0]
    (py, ys) = axes[1] if len(axes) > 1 else ("", [0.0])
    total = np.zeros((len(ys), len(xs)))
    count = np.zeros((len(ys), len(xs)))
    g = df[df["controller"] == controller]
    for gp, ok in zip(g["grid_point"], g["success"], strict=True):
        idx = np.unravel_index(int(gp), shape)
        i, j = idx[0], idx[1] if len(idx) > 1 else 0
        total[j, i] += float(ok)
        count[j, i] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(count > 0, total / count, np.nan)
    return px, list(xs), py, list(ys), rate
