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

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .._config import ConfigError, from_table, get_path, read_toml, set_path, spec, to_table
from ..control.baselines import ControllerSpec, builtin_controllers, configure
from ..control.config import ControllerConfig, load_controller_config
from ..model.params import ParameterError, PlantParameters, load_parameters
from ..scenario.scenario import Scenario, load_scenario
from ..sim.thresholds import threshold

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
SOURCES_KEY = b"tiltrotor_compacted_from"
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
#: Flights per task (at most; fewer as the last rows are submitted, so that the workers finish
#: together): each Dask task costs its worker's event loop and the scheduler a few milliseconds
#: beside the flight, which a 50 s flight flown at 700x (70 ms) feels.
FLIGHTS_PER_TASK = 4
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
    feasible_starts: bool = spec(
        False,
        doc="draw each run's samples again until it starts inside the flown controller's "
        "feasible set X_N (its first QP has a solution); the row's draws counts them",
    )
    max_draws: int = spec(1000, ge=1, doc="draws per run at most (feasible_starts)")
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
    return from_table(Campaign, _named_thresholds(read_toml(p))), p.resolve().parent


def _named_thresholds(table: dict) -> dict:
    """The campaign table with every ``[campaign.success]`` bound given as the name of a
    threshold (its dotted path in ``params/thresholds.toml``, ``"acceptance.rms_xy"``) replaced
    by that threshold's value: the campaigns judge by the report's and the envelope's numbers."""
    settings = table.get("campaign")
    success = settings.get("success") if isinstance(settings, dict) else None
    if not isinstance(success, dict):
        return table  # from_table names what is wrong
    bounds = {}
    for key, bound in success.items():
        if isinstance(bound, str):
            try:
                bound = threshold(bound)
            except ConfigError as exc:
                raise ConfigError(
                    f"campaign.success.{key}: {exc} (params/thresholds.toml)"
                ) from None
        bounds[key] = bound
    return {**table, "campaign": {**settings, "success": bounds}}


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
    draws: int = 0  # draws until a start inside X_N (campaign.feasible_starts), else 0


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
        self._choose_runs_and_controllers(runs, controllers)
        self._load_base_scenario(base_dir)
        self._load_params(base_dir)
        self.base_config = load_controller_config()
        self._resolve_controllers()
        self.axes = [(a.path, a.points()) for a in campaign.grid]
        self.n_grid = int(np.prod([len(p) for _, p in self.axes])) if self.axes else 1
        self.n_runs = self.n_grid * self.runs
        self.columns = [a.path for a in campaign.grid] + [s.path for s in campaign.sample]
        self._seeds_scenario = not any(c == "scenario.simulation.seed" for c in self.columns)
        self._check_paths()

    def _choose_runs_and_controllers(self, runs, controllers) -> None:
        """Set ``runs`` and ``controller_names`` (the overrides, else the campaign's), checked:
        at least one run and one controller, none listed twice, at most ``max_flights``."""
        st = self.campaign.campaign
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

    def _load_base_scenario(self, base_dir: Path) -> None:
        """Set ``base_scenario``: the campaign's scenario (a file next to the campaign, a path
        or a shipped name) with its ``duration`` and ``[scenario]`` overrides, validated, with
        every default filled in (so that each path names an existing entry)."""
        st = self.campaign.campaign
        scen = Path(st.scenario)
        if not scen.is_absolute() and (base_dir / scen).is_file():
            scen = base_dir / scen  # a file next to the campaign; otherwise a shipped name
        self._scenario_file = scen if scen.is_file() else None
        base = load_scenario(scen if scen.is_file() else st.scenario).to_dict()
        if st.duration > 0:
            base["simulation"]["duration"] = st.duration
        self.base_scenario = to_table(from_table(Scenario, _merge(base, self.campaign.scenario)))

    def _load_params(self, base_dir: Path) -> None:
        """Set ``params``: the campaign's vehicle (a path relative to ``base_dir``), else the
        paper's."""
        st = self.campaign.campaign
        ppath = Path(st.params) if st.params else None
        if ppath is not None and not ppath.is_absolute():
            ppath = base_dir / ppath
        self._params_file = ppath
        self.params: PlantParameters = load_parameters(ppath)

    def _resolve_controllers(self) -> None:
        """Set ``specs``: each named controller's spec, built in or from ``[controllers.NAME]``;
        an unknown name is refused."""
        specs = {**builtin_controllers(), **self.campaign.controllers}
        self.specs: dict[str, ControllerSpec] = {}
        for name in self.controller_names:
            if name not in specs:
                raise ConfigError(
                    f"campaign.controllers: unknown controller {name!r} (known: "
                    f"{', '.join(sorted(specs))}; define others in [controllers.NAME])"
                )
            self.specs[name] = specs[name]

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

    def values(self, i: int, draw: int = 0) -> dict[str, float]:
        """The sampled parameter values of run i, by path (grid axes first, in file order); a
        later ``draw`` (``campaign.feasible_starts``) samples from ``SeedSequence(seed,
        spawn_key=(i, draw))`` instead of run i's own sequence, on the same grid point."""
        out: dict[str, float] = {}
        if self.axes:
            idx = np.unravel_index(self.grid_point(i), [len(p) for _, p in self.axes])
            for (path, pts), j in zip(self.axes, idx, strict=True):
                out[path] = float(pts[j])
        seq = self.sequence(i)
        if draw:
            seq = np.random.SeedSequence(self.campaign.campaign.seed, spawn_key=(i, draw))
        rng = np.random.default_rng(seq)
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

    def task(
        self, i: int, controller: str, design_key: str, store: Path | None, draw: int = -1
    ) -> RunTask:
        """Run i of ``controller``; ``draw`` >= 0 flies that draw of its samples (see
        :meth:`values`) and records ``draw + 1`` draws."""
        values = self.values(i, max(draw, 0))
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
            draws=draw + 1,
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
