"""Results of a closed-loop run: named time series with units, metadata, metrics, NetCDF4 files.

A results file (``results.nc``, an :class:`xarray.Dataset`) holds every logged array with named
coordinates and units plus, as attributes, the scenario, the controller configuration, the
nominal and the plant parameters, the seed, package versions and the git revision, so that
figures and metrics can be regenerated from the file alone:
``xarray.open_dataset("results/results.nc")``.
"""

from __future__ import annotations

import functools
import json
import pickle
import platform
import subprocess
import weakref
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

from ..control.outer_log import OUTER_FIELDS, OUTER_LOG
from ..model.actuators import EFFORT_NAMES, EFFORT_UNITS, ROTOR_STATE_NAMES
from ..model.estimation import AUGMENTED_NAMES, AUGMENTED_UNITS, MEASUREMENTS
from ..model.layout import NU, NX, POSE, Q_NAMES, Q_UNITS, U_NAMES, U_UNITS
from .criteria import HF_CUTOFF, high_frequency_rms, run_metrics

__all__ = [
    "Results",
    "UNITS",
    "VARIABLES",
    "AXES",
    "to_dataset",
    "run_dataset",
    "from_dataset",
    "high_frequency_rms",  # from tiltrotor.sim.criteria, where the metrics live
    "HF_CUTOFF",
    "check_dataset",
    "ResultsFileError",
    "REQUIRED_VARIABLES",
    "REQUIRED_META",
    "package_versions",
    "git_revision",
]

FORMAT = "tiltrotor-results-2"

_STATE = [*Q_NAMES, *(f"d{q}" for q in Q_NAMES)]
_STATE_UNITS = [*Q_UNITS, *(f"{u}/s" for u in Q_UNITS)]
_ERROR = [
    "e_x",
    "e_y",
    "e_gamma_1",
    "e_gamma_2",
    "e_dx",
    "e_dy",
    "e_dgamma_1",
    "e_dgamma_2",
    "int_e_x",
    "int_e_y",
]
_ERROR_UNITS = ["m", "m", "rad", "rad", "m/s", "m/s", "rad/s", "rad/s", "m s", "m s"]
#: Named axes of the dataset: name -> (labels, units of the labelled entries).
AXES = {
    "state": (_STATE, _STATE_UNITS),
    "input": (list(U_NAMES), list(U_UNITS)),
    "force": (["x", "y", "z"], ["N"] * 3),
    "reference": (list(Q_NAMES[POSE]), list(Q_UNITS[POSE])),  # the log's columns: q[POSE]
    "error_state": (_ERROR, _ERROR_UNITS),
    "E_axis": (["x", "y", "gamma_1", "gamma_2"], ["m", "m", "rad", "rad"]),
    "V_axis": (["Upsilon_1", "Upsilon_2"], ["N", "N"]),
    "attitude": (["phi_d", "theta_d"], ["rad", "rad"]),
    "rotor": (list(ROTOR_STATE_NAMES), ["N"] * len(ROTOR_STATE_NAMES)),
    "actuator": (list(EFFORT_NAMES), list(EFFORT_UNITS)),
}
#: The estimator's axes (in a dataset only when it has the variables along them): its augmented
#: state, the extra entries beyond the plant state, each measurement kind's components.
ESTIMATE_AXES = {
    "augmented": (list(AUGMENTED_NAMES), [f"({u})^2" for u in AUGMENTED_UNITS]),
    "augmented_extra": (list(AUGMENTED_NAMES[NX:]), list(AUGMENTED_UNITS[NX:])),
    **{f"{k}_axis": (list(m.labels), list(m.units)) for k, m in MEASUREMENTS.items()},
}
#: Logged arrays: name -> (dimensions, units, description). "time" is the inner-rate time base
#: (n+1 samples), "step" the n inner steps, "outer_time" the outer steps.
VARIABLES = {
    "x": (("time", "state"), "see state_units", "plant state [q, dq]"),
    "u": (("time", "input"), "see input_units", "input applied by the actuators"),
    "d": (("time", "force"), "N", "disturbance force on the vehicle, inertial frame"),
    "d_load": (("time", "force"), "N", "disturbance force on the load, inertial frame"),
    "ref": (("time", "reference"), "see reference_units", "references (phi, theta: shaped)"),
    "saturated": (("time",), "1", "an actuator limit was hit in this step"),
    "rotor_thrust": (("time", "rotor"), "N", "rotor thrust states (a rotor lag; not measured)"),
    "x_estimate": (
        ("time", "state"),
        "see state_units",
        "the estimator's state, what the controller read",
    ),
    "estimate_variance": (
        ("time", "augmented"),
        "see augmented_units",
        "the estimator's covariance diagonal (plant state, IMU biases, force on the vehicle)",
    ),
    "nees_state": (
        ("time",),
        "1",
        "the plant state's normalised estimation error squared against the true state "
        "(chi-square, 20 degrees of freedom, for a consistent filter)",
    ),
    "estimate_extra": (
        ("time", "augmented_extra"),
        "see augmented_extra_units",
        "the estimator's IMU biases and force on the vehicle (inertial)",
    ),
    **{
        f"innovation_{k}": (
            ("time", f"{k}_axis"),
            f"see {k}_axis_units",
            f"innovation of the {k} reading first fused in the step (NaN: none)",
        )
        for k in MEASUREMENTS
    },
    **{
        f"nis_{k}": (("time",), "1", f"its normalised innovation squared ({k}; gated on)")
        for k in MEASUREMENTS
    },
    "effort": (
        ("time", "actuator"),
        "see actuator_units",
        "what the actuators exerted at the start of each step (actuator dynamics only)",
    ),
    "t_inner": (("step",), "s", "controller compute time (outer loop excluded)"),
    "t_plant": (("step",), "s", "plant integration time"),
    "t_outer": (("outer_time",), OUTER_FIELDS["seconds"].units, OUTER_FIELDS["seconds"].doc),
    **{
        f"outer_{f.name}": (("outer_time", *f.axes), f.units, f.doc)
        for f in OUTER_LOG
        if f.name != "seconds"
    },
}
#: Units of the logged series (what the figures label their axes with).
UNITS = {name: units for name, (_, units, _) in VARIABLES.items()}


def input_units(plant_parameters: dict | None) -> list[str]:
    """Units of u for a vehicle (its ``to_dict()`` table): the servo torques [N m], or with
    position servos the commanded tilt angles [rad]."""
    tilt = ((plant_parameters or {}).get("actuators") or {}).get("tilt") or {}
    if tilt.get("type") == "position":
        return [*U_UNITS[:2], "rad", "rad"]
    return list(U_UNITS)


def to_dataset(arrays: dict, meta: dict):
    """Logged arrays and metadata -> :class:`xarray.Dataset` (see :data:`VARIABLES`)."""
    import xarray as xr

    t = arrays["t"]
    coords = {
        "time": ("time", t, {"units": "s", "long_name": "time (inner rate)"}),
        "step": ("step", t[:-1], {"units": "s", "long_name": "start of each inner step"}),
        "outer_time": ("outer_time", arrays["t_outer_log"], {"units": "s"}),
    }
    for axis, (labels, units) in AXES.items():
        coords[axis] = (axis, labels)
        coords[f"{axis}_units"] = (axis, units)
    coords["input_units"] = ("input", input_units(meta.get("plant_parameters")))
    used = {d for name in arrays if name in VARIABLES for d in VARIABLES[name][0]}
    for axis, (labels, units) in ESTIMATE_AXES.items():
        if axis in used:
            coords[axis] = (axis, labels)
            coords[f"{axis}_units"] = (axis, units)
    data = {}
    for name, arr in arrays.items():
        if name in ("t", "t_outer_log"):
            continue
        if name in VARIABLES:
            dims, units, desc = VARIABLES[name]
        else:  # a plug-in's info: outer-step series with generic extra dimensions
            dims = ("outer_time", *(f"{name}_dim{i}" for i in range(1, arr.ndim)))
            units, desc = "", "logged by the controller"
        data[name] = (dims, arr, {"units": units, "long_name": desc})
    attrs = {"format": FORMAT, "meta_keys": json.dumps(sorted(meta))}
    for key, value in meta.items():
        attrs[f"meta_{key}"] = json.dumps(value)
    for key in ("status", "seed", "git_revision"):  # the headline provenance, readable as is
        if key in meta:
            attrs[key] = meta[key]
    return xr.Dataset(data, coords=coords, attrs=attrs)


def run_dataset(t, x, u, kind: str, attrs: dict | None = None):
    """A plain run (hover, open loop) as a Dataset with the closed loop's named axes: states
    (n, 20) and inputs (n, 4) or (4,) on the time base t [s]."""
    import xarray as xr

    u = np.asarray(u, dtype=float)
    u = np.broadcast_to(u, (len(t), 4)) if u.ndim == 1 else u
    return xr.Dataset(
        {
            "x": (("time", "state"), x, {"long_name": "plant state [q, dq]"}),
            "u": (("time", "input"), u, {"long_name": "applied input"}),
        },
        coords={
            "time": ("time", t, {"units": "s"}),
            "state": AXES["state"][0],
            "state_units": ("state", AXES["state"][1]),
            "input": AXES["input"][0],
            "input_units": ("input", AXES["input"][1]),
        },
        attrs={"format": f"tiltrotor-{kind}-1", "kind": kind, **(attrs or {})},
    )


#: What every reader of a results file may rely on: variables (with their dimensions) ...
REQUIRED_VARIABLES = ("x", "u", "d", "ref", "saturated", "t_inner", "t_outer")
#: ... and metadata entries.
REQUIRED_META = (
    "status",
    "scenario",
    "controller_config",
    "plant_parameters",
    "trim",
    "gamma_eq",
    "E",
    "V",
    "thrust_limits",
    "tilt_torque_max",
)


class DrawWarning(UserWarning):
    """A run is drawn up to its last finite sample (:meth:`Results.drawable`)."""


def drawable(results, label: str | None = None) -> Results:
    """``results`` (a :class:`Results` or a results file's path) as the figures draw it: up
    to its last finite sample, with a :class:`DrawWarning` saying where it was cut."""
    import warnings

    res = results if isinstance(results, Results) else Results.load(results)
    res, note = res.drawable(label or res.source or "the run")
    if note:
        warnings.warn(note, DrawWarning, stacklevel=3)
    return res


class ResultsFileError(ValueError):
    """A results file that a reader cannot use; the message names what is missing or wrong."""


def check_dataset(ds) -> dict:
    """Validate a results dataset for every reader (plot, report, animate, export-c --flight);
    returns its decoded metadata.

    Checks the format, each required variable with its dimensions and axis lengths, the time
    bases (at least two finite, increasing samples; one step per interval; outer steps) and
    the required metadata (JSON). Raises :class:`ResultsFileError` naming the first problem.
    """
    _check_format(ds)
    _check_time_bases(ds)
    _check_variables(ds)
    return _decoded_meta(ds)


def _check_format(ds) -> None:
    """The ``format`` attribute is the closed loop's :data:`FORMAT` (another run kind is named)."""
    fmt = ds.attrs.get("format")
    if fmt != FORMAT:
        kind = f"a {ds.attrs['kind']} run" if "kind" in ds.attrs else f"format {fmt!r}"
        raise ResultsFileError(f"not a closed-loop results file ({kind}; expected {FORMAT})")


def _check_time_bases(ds) -> None:
    """The coordinates ``time`` (at least two finite, strictly increasing samples [s]),
    ``step`` (one per time interval) and ``outer_time`` (at least one outer step)."""
    for coord in ("time", "step", "outer_time"):
        if coord not in ds.coords:
            raise ResultsFileError(f"no coordinate {coord!r}")
    t = np.asarray(ds["time"].values, dtype=float)
    if t.size < 2:
        raise ResultsFileError(f"time: {t.size} sample(s); a flight has at least 2 (one step)")
    if not (np.isfinite(t).all() and (np.diff(t) > 0).all()):
        raise ResultsFileError("time: not finite and strictly increasing")
    if ds.sizes["step"] != t.size - 1:
        raise ResultsFileError(
            f"step: {ds.sizes['step']} entries, expected one per time interval ({t.size - 1})"
        )
    if ds.sizes["outer_time"] < 1:
        raise ResultsFileError("outer_time: no outer step")


def _check_variables(ds) -> None:
    """Every one of :data:`REQUIRED_VARIABLES` is there with its dimensions, and every named
    axis (:data:`AXES`) has its number of labels."""
    for name in REQUIRED_VARIABLES:
        if name not in ds.data_vars:
            raise ResultsFileError(f"no variable {name!r} ({VARIABLES[name][2]})")
        dims = VARIABLES[name][0]
        if tuple(ds[name].dims) != dims:
            raise ResultsFileError(
                f"variable {name!r}: dimensions {tuple(ds[name].dims)}, expected {dims}"
            )
    for axis, (labels, _) in AXES.items():
        if axis in ds.sizes and ds.sizes[axis] != len(labels):
            raise ResultsFileError(
                f"axis {axis!r}: {ds.sizes[axis]} entries, expected {len(labels)}"
            )
    for name in REQUIRED_VARIABLES:
        for dim in ds[name].dims:
            if dim in AXES and ds.sizes[dim] != len(AXES[dim][0]):
                raise ResultsFileError(f"variable {name!r}: axis {dim!r} has the wrong length")


def _decoded_meta(ds) -> dict:
    """The metadata: every key of the ``meta_keys`` index decoded from its JSON attribute
    ``meta_<key>``, with every one of :data:`REQUIRED_META` present."""
    if "meta_keys" not in ds.attrs:
        raise ResultsFileError("no attribute 'meta_keys' (the metadata index)")
    try:
        keys = json.loads(ds.attrs["meta_keys"])
    except (TypeError, ValueError):
        raise ResultsFileError("attribute 'meta_keys': not JSON") from None
    meta = {}
    for k in keys:
        attr = f"meta_{k}"
        if attr not in ds.attrs:
            raise ResultsFileError(f"no attribute {attr!r} (listed in meta_keys)")
        try:
            meta[k] = json.loads(ds.attrs[attr])
        except (TypeError, ValueError):
            raise ResultsFileError(f"attribute {attr!r}: not JSON") from None
    for k in REQUIRED_META:
        if k not in meta:
            raise ResultsFileError(f"no attribute 'meta_{k}' (metadata {k!r})")
    return meta


def from_dataset(ds) -> tuple[dict, dict]:
    """Inverse of :func:`to_dataset` (after :func:`check_dataset`)."""
    meta = check_dataset(ds)
    arrays = {"t": ds["time"].values, "t_outer_log": ds["outer_time"].values}
    for name in ds.data_vars:
        arrays[name] = ds[name].values
    arrays["saturated"] = arrays["saturated"].astype(bool)
    return arrays, meta


def package_versions() -> dict:
    """The versions of Python and of the packages a run depends on (recorded with every run
    and campaign store)."""
    return dict(_installed_versions())


@functools.cache
def _installed_versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("tiltrotor", "numpy", "scipy", "casadi", "cvxpy", "clarabel", "daqp", "xarray"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


@functools.cache
def git_revision() -> str:
    """The git revision of the source tree ("unknown" outside a checkout), asked of ``git``
    once per process (a subprocess of ~10 ms, per flight before): the code a process flies
    is the one it imported, whatever is committed later."""
    try:
        here = Path(__file__).resolve().parent
        r = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
        return r.stdout.strip() if r.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


#: The tables of the long-lived frozen objects a run records (a design's summary, a controller
#: configuration), pickled once per object: (weak reference, bytes) by (id, what).
_TABLES: dict[tuple[int, str], tuple[weakref.ref, bytes]] = {}


def _table_of(obj, what: str, make) -> dict:
    """``make()``, the table ``what`` of the frozen ``obj``, computed once per object and
    returned as a new copy each time (a run's metadata is its own to change). A campaign's
    worker records the same design and configuration with each flight: their summary and
    table took 0.7 ms of each flight, a copy takes 0.02 ms."""
    key = (id(obj), what)
    entry = _TABLES.get(key)
    if entry is None or entry[0]() is not obj:
        # dropped with the object (its id may then be another's)
        ref = weakref.ref(obj, lambda _, k=key: _TABLES.pop(k, None))
        entry = _TABLES[key] = (ref, pickle.dumps(make(), protocol=pickle.HIGHEST_PROTOCOL))
    return pickle.loads(entry[1])  # our own bytes, made above in this process


@dataclass
class Results:
    """Arrays by name (see :data:`VARIABLES`) and metadata (JSON-serialisable); the run as an
    :class:`xarray.Dataset` is :attr:`dataset`."""

    arrays: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)
    #: the file it was loaded from (messages name it), None for a run in memory
    source: str | None = field(default=None, compare=False, repr=False)

    @classmethod
    def from_run(
        cls,
        log,
        scenario,
        config,
        params,
        plant_params,
        design,
        timing,
        counters,
        status="completed",
        message="",
        loop="python",
        loop_reason="",
    ):
        meta = {
            "status": status,
            "status_message": message,
            "loop": loop,  # which closed loop flew it: "compiled" or "python" (the reference)
            "loop_reason": loop_reason,  # why that one
            "scenario": scenario.to_dict(),
            "controller_config": _table_of(config, "to_dict", config.to_dict),
            "nominal_parameters": params.to_dict(),
            "plant_parameters": plant_params.to_dict(),
            "seed": scenario.simulation.seed,
            "versions": package_versions(),
            "git_revision": git_revision(),
            "design_key": design.key,
            "design_summary": _table_of(design, "summary", design.summary),
            "trim": design.trim.as_dict(),
            "gamma_eq": design.outer.lpv.gamma_eq.tolist(),
            "E": list(config.outer.E),
            "V": list(config.outer.V),
            "thrust_limits": [plant_params.thrust_min, plant_params.thrust_max],
            "tilt_torque_max": plant_params.tilt_torque_max,
            "timing": timing,
            "counters": counters,
        }
        res = cls(arrays=dict(log), meta=meta)
        res.meta["metrics"] = res.compute_metrics()
        return res

    @classmethod
    def from_arrays(
        cls,
        t,
        x,
        u,
        ref,
        *,
        d=None,
        d_load=None,
        saturated=None,
        outer=None,
        t_outer=None,
        scenario=None,
        config=None,
        params=None,
        plant_params=None,
        design=None,
        status: str = "completed",
        message: str = "",
        timing: dict | None = None,
        counters: dict | None = None,
        loop: str = "user",
    ) -> Results:
        """Results (metrics computed) from the arrays of a loop of one's own.

        Parameters
        ----------
        t : array_like, shape (n+1,)
            Inner-step times [s], uniformly spaced.
        x : array_like, shape (n+1, 20)
            Plant states [q, dq] at ``t``.
        u : array_like, shape (n+1, 4)
            Input applied over [t_k, t_k+1) (the last row repeats the one before).
        ref : array_like, shape (n+1, 6)
            References x, y, z, phi, theta, psi [m, rad] at ``t`` (NaN where there is none).
        d, d_load : array_like, shape (n+1, 3), optional
            Disturbance forces on the vehicle and on the load [N] (zero by default).
        saturated : array_like of bool, shape (n+1,), optional
            An actuator limit was hit in the step (False by default).
        outer : dict of arrays, optional
            Outer-step series by key, as the cascade's ``info["outer"]`` holds them (``error``
            (m, 10), ``status`` (m,), ``fallback`` (m,), ...): stored as ``outer_<key>``.
        t_outer : array_like, shape (m,), optional
            Start times of the outer steps [s] (by default every ``ratio`` inner steps of the
            configuration).
        scenario, config, params, plant_params, design
            What was flown (defaults: the paper scenario, the shipped controller configuration,
            the paper's vehicle, ``plant_params = params``, the cached design of those).
        status, message, timing, counters, loop
            Recorded in ``meta`` (``loop`` names the loop that flew it).
        """
        from ..control.config import load_controller_config
        from ..control.design import get_design
        from ..model.params import load_parameters
        from ..scenario.scenario import load_scenario

        scenario = scenario or load_scenario()
        config = config or load_controller_config()
        params = params or load_parameters()
        plant_params = plant_params or params
        if design is None:
            design, _ = get_design(params, config)
        t = np.asarray(t, dtype=float)
        n1 = t.size
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        ref = np.asarray(ref, dtype=float)
        for name, arr, cols in (("x", x, NX), ("u", u, NU), ("ref", ref, POSE.stop)):
            if arr.shape != (n1, cols):
                raise ValueError(f"{name}: expected shape ({n1}, {cols}), got {arr.shape}")

        def series(a, shape, dtype=float):
            return np.zeros(shape, dtype=dtype) if a is None else np.asarray(a, dtype=dtype)

        outer = dict(outer or {})
        n_out = len(next(iter(outer.values()))) if outer else 0
        if t_outer is None:
            t_outer = np.arange(n_out) * config.inner.Ts * config.inner_steps_per_outer
        log = {
            "t": t,
            "x": x,
            "u": u,
            "d": series(d, (n1, 3)),
            "d_load": series(d_load, (n1, 3)),
            "ref": ref,
            "saturated": series(saturated, n1, bool),
            "t_inner": np.zeros(n1 - 1),
            "t_plant": np.zeros(n1 - 1),
            "t_outer_log": np.asarray(t_outer, dtype=float),
            "t_outer": np.zeros(n_out),
        }
        for key, arr in outer.items():
            a = np.asarray(arr)
            log[f"outer_{key}"] = a.astype(np.int32) if a.dtype.kind in "iub" else a.astype(float)
        return cls.from_run(
            log=log,
            scenario=scenario,
            config=config,
            params=params,
            plant_params=plant_params,
            design=design,
            timing=dict(timing or {}),
            counters=dict(counters or {}),
            status=status,
            message=message,
            loop=loop,
        )

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    #: The series a figure draws against time, checked by :meth:`drawable`.
    DRAWN = ("x", "u", "d")

    def drawable(self, label: str = "the run") -> tuple[Results, str]:
        """The run up to its last sample where every drawn series (:attr:`DRAWN`: the state,
        the input, the force) is finite, and a one-line note saying where it was cut ('' when
        nothing was). The figures, the report and the animation draw this, so a run that ends
        in NaN is drawn up to its last finite sample instead of failing in matplotlib.

        Raises
        ------
        ResultsFileError
            Fewer than two finite samples from the start: nothing to draw (the message names
            ``label`` and the variable).
        """
        t = self.arrays["t"]
        n = t.size
        first_bad, culprit = n, ""
        for name in self.DRAWN:
            a = np.asarray(self.arrays[name], dtype=float).reshape(n, -1)
            bad = ~np.isfinite(a).all(axis=1)
            if bad.any() and int(np.argmax(bad)) < first_bad:
                k = int(np.argmax(bad))
                first_bad, culprit = k, f"{name}[{int(np.argmax(~np.isfinite(a[k])))}]"
        if first_bad == n:
            return self, ""
        if first_bad < 2:
            raise ResultsFileError(
                f"{label}: variable {culprit.split('[')[0]!r} is not finite from t = "
                f"{t[first_bad]:g} s ({culprit}): nothing to draw"
            )
        t_cut = t[first_bad - 1]
        arrays = {}
        for name, value in self.arrays.items():
            dims = VARIABLES[name][0] if name in VARIABLES else ()
            if name == "t" or (dims and dims[0] == "time"):
                arrays[name] = value[:first_bad]
            elif dims and dims[0] == "step":
                arrays[name] = value[: first_bad - 1]
            elif name == "t_outer_log" or (dims and dims[0] == "outer_time"):
                keep = int(np.searchsorted(self.arrays["t_outer_log"], t_cut, side="right"))
                arrays[name] = value[:keep]
            else:
                arrays[name] = value
        meta = {k: v for k, v in self.meta.items() if k != "metrics"}
        note = (
            f"{label}: {culprit} is not finite from t = {t[first_bad]:g} s; drawing up to "
            f"t = {t_cut:g} s"
        )
        return Results(arrays=arrays, meta=meta, source=self.source), note

    @property
    def metrics(self) -> dict:
        """Tracking, constraint and timing metrics of the run (a dict, stored with the run)."""
        if "metrics" not in self.meta:
            self.meta["metrics"] = self.compute_metrics()
        return self.meta["metrics"]

    def compute_metrics(self) -> dict:
        """Tracking, constraint and timing metrics from the logged arrays (vectorised; see
        :func:`tiltrotor.sim.criteria.run_metrics`)."""
        return run_metrics(self.arrays, self.meta)

    @property
    def dataset(self):
        """The run as an :class:`xarray.Dataset`: named coordinates (state, input, error and
        constraint names), units as attributes, one time base plus the outer-step axis, and the
        provenance (configuration, parameters, seed, versions, git revision) as attributes."""
        return to_dataset(self.arrays, self.meta)

    def save(self, path: str | Path) -> Path:
        """Write the :attr:`dataset` as NetCDF4 (atomically: a temporary file, then a rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        ds = self.dataset
        enc = {v: {"zlib": True, "complevel": 4} for v in ds.data_vars if ds[v].ndim >= 1}
        try:
            ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=enc)
            tmp.replace(path)
        except BaseException:  # a failed or interrupted write leaves no .tmp behind
            tmp.unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | Path) -> Results:
        """Read a file written by :meth:`save`; a ValueError names the file otherwise."""
        import xarray as xr

        path = Path(path)
        if path.is_dir():
            raise ResultsFileError(f"{path}: a directory, not a results file")
        if not path.is_file():
            raise ResultsFileError(f"{path}: no such results file")
        try:
            with xr.open_dataset(path, engine="netcdf4") as ds:
                ds.load()
                arrays, meta = from_dataset(ds)
        except ResultsFileError as exc:
            raise ResultsFileError(f"{path}: {exc}") from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ResultsFileError(
                f"{path}: not a readable tiltrotor results file ({exc})"
            ) from None
        return cls(arrays=arrays, meta=meta, source=str(path))
