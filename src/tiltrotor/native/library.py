"""The cascade in its C library (:mod:`tiltrotor.native.sources`), called through ctypes:
one call per outer step (the whole tube-MPC step, QP and fallbacks included) and one per inner
step (shaper and IOFL). :class:`NativeCascade` implements
:class:`~tiltrotor.interfaces.Controller` with the same ``info`` and counters as
:class:`~tiltrotor.control.cascade.CascadeController`, the Python reference it is tested against.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import time
import zlib

import casadi as ca
import numpy as np

from .._codec import dumps
from ..build.cache import cache_dir, discard, exclusive, read_verified, source_hash, write_verified
from ..build.compiler import load_library
from ..control.baselines import GainOnlyOuterController, NominalOuterController
from ..control.cascade import CascadeController, TubeMPCOuterLoop
from ..control.config import ControllerConfig
from ..control.design import DESIGN_TYPES, ControllerDesign
from ..control.guards import ControllerInputError
from ..control.inner import InnerController
from ..control.outer import OuterController
from ..control.outer_log import OUTER_LOG
from ..control.servo_inner import ServoInnerController
from ..control.shaping import ReferenceFilter, SmoothStepShaper
from ..model.layout import NU, NX, REF_SIZE, ROLL_PITCH
from ..model.params import PlantParameters
from . import abi, lowering
from .ekf import EKF_OPTIMIZE, EKF_STEM
from .sources import GLUE_FILES, CascadeSources, cascade_sources, read_glue

__all__ = ["NativeCascade", "native_library", "EVENTS", "FAULTS", "counters_dict", "solve_qp"]

#: Fault codes of the C library (negative returns), by value.
FAULTS = abi.code_names(abi.FAULTS)
#: Event bits of the outer (first) and inner (second) step, by key.
EVENTS = (abi.code_keys(abi.OUTER_EVENTS), abi.code_keys(abi.INNER_EVENTS))
_SATURATED = EVENTS[1]["thrust_saturated"] | EVENTS[1]["torque_saturated"]

_D = ctypes.POINTER(ctypes.c_double)
#: Libraries built in this process, by a digest of what they were built from (oldest first).
_BUILT: dict[str, tuple] = {}
_MAX_BUILT = 32


def native_library(sources: CascadeSources, name: str = "tiltrotor_cascade") -> ctypes.CDLL:
    """Compile (cached) and load the cascade library with its signatures declared and its
    struct layouts checked against :mod:`~tiltrotor.native.abi` (:class:`~.abi.AbiError`)."""
    symbols = ("tiltrotor_init", "tiltrotor_reset", "tiltrotor_outer_step", "tiltrotor_inner_step")
    symbols += ("tiltrotor_predict",)
    symbols += ("tiltrotor_ctx_size", "tiltrotor_get_counters", "tr_abi_sizeof", "tr_abi_offsetof")
    symbols += ("tr_abi_fieldsize", "tr_abi_fieldname")
    # the generated outer-loop file at -O2: without the terminal rows (tiltrotor.c computes
    # them) it compiles in seconds at -O2 as at -O1, and its outer step runs 1.5 us faster
    # (the EKF's at its own level: the object the Python filter loads, shared)
    optimize = {"tr_gen_outer.c": "-O2", f"{EKF_STEM}.c": EKF_OPTIMIZE}
    lib = load_library(name, sources.files, optimize, symbols)
    abi.check_layout(lib, sources.dims)
    vp = ctypes.c_void_p
    lib.tiltrotor_init.argtypes = [vp]
    lib.tiltrotor_reset.argtypes = [vp, _D, _D]
    lib.tiltrotor_outer_step.argtypes = [vp, _D, _D, vp]
    lib.tiltrotor_inner_step.argtypes = [vp, _D, _D, _D, _D]
    lib.tiltrotor_predict.argtypes = [vp, _D, _D]
    lib.tiltrotor_ctx_size.restype = ctypes.c_ulong
    lib.tiltrotor_get_counters.argtypes = [vp]
    lib.tiltrotor_get_counters.restype = ctypes.POINTER(abi.COUNTERS.ctypes_class())
    return lib


class NativeCascade:
    """The paper's cascade (or a built-in baseline planner) in compiled C.

    Parameters
    ----------
    params : PlantParameters
        The controller's nominal model.
    design : ControllerDesign
    config : ControllerConfig, optional
        Default: the design's.
    outer_class : type
        :class:`~tiltrotor.control.outer.OuterController` or a built-in baseline subclass
        (:mod:`tiltrotor.control.baselines`): its planner's data go into the library.
    extra_functions, extra_files
        Compiled into the same library (see
        :func:`~tiltrotor.native.sources.cascade_sources`).
    reference : CascadeController, optional
        The Python cascade to lower (built from the other arguments by default).
    """

    def __init__(
        self,
        params: PlantParameters,
        design: ControllerDesign,
        config: ControllerConfig | None = None,
        outer_class: type = OuterController,
        extra_functions=None,
        extra_files=None,
        reference: CascadeController | None = None,
    ):
        config = config or design.config
        key = hashlib.sha256(
            "\0".join(
                [
                    design.key,
                    _design_digest(design),
                    repr(config),
                    repr(params),
                    f"{outer_class.__module__}.{outer_class.__qualname__}",
                    *(f"{k}:{f.name()}" for k, fs in (extra_functions or {}).items() for f in fs),
                    *(f"{k}:{v}" for k, v in sorted((extra_files or {}).items())),
                ]
            ).encode()
        ).hexdigest()
        built = _BUILT.get(key)
        if built is None:

            def generate() -> CascadeSources:
                ref = reference
                if ref is None:
                    ref = CascadeController(params, design, config, planner=outer_class)
                return cascade_sources(
                    ref.outer.controller,
                    ref.inner,
                    ref.shaper,
                    params,
                    config,
                    design.trim,
                    extra_functions,
                    extra_files,
                )

            sources = _stored_sources(
                _stored_key(key, design, extra_functions, reference), generate
            )
            built = (sources, native_library(sources))
            if len(_BUILT) >= _MAX_BUILT:
                _BUILT.pop(next(iter(_BUILT)))
            _BUILT[key] = built
        # the library is stateless (all state lives in the context): shared by every instance
        self.sources, self.lib = built
        self.dims = self.sources.dims
        self.ratio = config.inner_steps_per_outer
        self.Np = config.outer.Np
        self._ctx = ctypes.create_string_buffer(self.lib.tiltrotor_ctx_size())
        self._out = abi.OUTER_OUT.ctypes_class(self.dims)()
        self._x = np.zeros(NX)
        self._ref = np.zeros(REF_SIZE)
        self._u = np.zeros(NU)
        self._att = np.zeros(2)
        self._ptr = [a.ctypes.data_as(_D) for a in (self._x, self._ref, self._u, self._att)]
        self._k = 0
        self.lib.tiltrotor_init(self._ctx)

    @property
    def context(self):
        """The C context (``tiltrotor_ctx``) as a ctypes buffer."""
        return self._ctx

    def reset(self, trim=None) -> None:
        """Back to hover: integrals zero, no plan. With ``trim`` (``q`` (10,), ``u`` (4,)) the
        thrust states, the held input, the attitude command and the shaper start at that trim,
        as :meth:`CascadeController.reset <tiltrotor.control.cascade.CascadeController.reset>`
        does; without it at the design's trim (compiled into the library)."""
        self._k = 0
        if trim is None:
            self.lib.tiltrotor_init(self._ctx)
            return
        u = np.ascontiguousarray(trim.u, dtype=float)
        att = np.ascontiguousarray(np.asarray(trim.q, dtype=float)[ROLL_PITCH])
        self.lib.tiltrotor_reset(self._ctx, u.ctypes.data_as(_D), att.ctypes.data_as(_D))

    def step(self, t: float, x: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, dict]:
        self._x[:] = x
        self._ref[:] = np.ravel(reference)
        px, pr, pu, pa = self._ptr
        info: dict = {}
        if self.sources.dims["TR_PRED"]:  # a known measurement delay: carried to now
            meas = np.ascontiguousarray(x, dtype=float)
            ev = self.lib.tiltrotor_predict(self._ctx, meas.ctypes.data_as(_D), px)
            if ev < 0:
                raise ControllerInputError(f"delay prediction: {FAULTS.get(ev, ev)}")
        if self._k % self.ratio == 0:
            t0 = time.perf_counter()
            ev = self.lib.tiltrotor_outer_step(self._ctx, px, pr, ctypes.byref(self._out))
            if ev < 0:
                raise ControllerInputError(f"outer loop: {FAULTS.get(ev, ev)}")
            info["outer"] = self._outer_info(time.perf_counter() - t0)
        self._k += 1
        t0 = time.perf_counter()
        ev = self.lib.tiltrotor_inner_step(self._ctx, px, pr, pu, pa)
        if ev < 0:
            raise ControllerInputError(f"inner loop: {FAULTS.get(ev, ev)}")
        info["inner_seconds"] = time.perf_counter() - t0
        info["saturated"] = bool(ev & _SATURATED)
        info["attitude_reference"] = (float(self._att[0]), float(self._att[1]))
        return self._u.copy(), info

    def _outer_info(self, seconds: float) -> dict:
        """The outer step's ``info["outer"]`` read from ``tiltrotor_outer_out`` (its entries of
        :data:`~tiltrotor.control.outer_log.OUTER_LOG`) and its wall time [s]."""
        info: dict = {}
        for f in OUTER_LOG:
            if not f.c_out:
                continue
            value = getattr(self._out, f.c_out)
            if f.axes:
                info[f.name] = np.ctypeslib.as_array(value).reshape(f.shape(self.Np)).copy()
            else:
                info[f.name] = int(value) if f.dtype is np.int32 else float(value)
        info["seconds"] = seconds
        return info

    def counters(self) -> dict:
        return counters_dict(self.lib.tiltrotor_get_counters(self._ctx).contents)


def counters_dict(c) -> dict:
    """The counters of :class:`~tiltrotor.control.cascade.CascadeController` from the C ones."""
    return {
        "inner_singular_delta": int(c.singular_delta),
        "inner_nonfinite": int(c.nonfinite),
        "inner_thrust_saturated_steps": int(c.thrust_saturated),
        "inner_torque_saturated_steps": int(c.torque_saturated),
        "outer_zeta_clipped": int(c.zeta_clipped),
        "outer_attitude_saturated": int(c.attitude_saturated),
        "outer_fallbacks": int(c.fallbacks),
        "outer_rate_dropped": int(c.rate_dropped),
        "outer_soft_steps": int(c.soft_steps),
        "outer_feasibility_lost": int(c.feasibility_lost),
    }


def _design_digest(design: ControllerDesign) -> str:
    """A digest of the numbers a library bakes in from ``design``: a design edited in memory
    (``dataclasses.replace``, a gain of one's own) keeps the key of the one it came from."""
    o = design.outer
    arrays = [design.inner.K, o.P, o.K_vertices, o.lpv.A, o.lpv.B, o.q_trim]
    arrays += [o.omega.polytope.A, o.omega.polytope.b, design.trim.q, design.trim.u]
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()


def _stored_key(key: str, design: ControllerDesign, extra_functions, reference) -> str:
    """The key of a cascade's stored sources: the library's ``key`` in this process, the
    package's Python and C sources, CasADi's version, the whole design (its stored bytes), the
    sizes of the extra functions and, for a ``reference`` controller given, the numbers its
    parts carry themselves (a part edited in memory gets sources of its own)."""
    h = hashlib.sha256(key.encode() + source_hash().encode() + ca.__version__.encode())
    for name in GLUE_FILES:
        h.update(read_glue(name).encode())
    h.update(dumps(design, DESIGN_TYPES))
    for stem, fs in sorted((extra_functions or {}).items()):
        h.update(repr([(stem, f.name(), f.nnz_in(), f.nnz_out()) for f in fs]).encode())
    if reference is not None:
        outer, inner, mpc = (
            reference.outer.controller,
            reference.inner,
            reference.outer.controller.mpc,
        )
        arrays = [inner.gain, inner.constants, outer.S_gamma, outer.q_trim, outer.R]
        arrays += [getattr(mpc, k, None) for k in _PLANNER_ARRAYS]
        arrays += [getattr(reference.shaper, k, None) for k in ("Ad", "Bd")]
        for a in arrays:
            if a is not None:
                h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()[:32]


#: The planner's numbers that the generated outer step bakes in (a TubeMPC's; a planner
#: without one of them has none to bake).
_PLANNER_ARRAYS = ("A_list", "B_list", "P", "Q", "R", "E", "V", "W", "F", "fo", "prs_E", "prs_S")


def _stored_sources(key: str, generate) -> CascadeSources:
    """The cascade's C files stored under ``key`` (:func:`_stored_key`) in the verified cache
    (``cascades/``), else ``generate()`` d and stored: generating them is 0.5-1 s of every
    process that flies a design (a CLI command, each campaign worker), reading them 10 ms.
    What is read is data (zlib-compressed JSON of file texts and integer or float sizes),
    checked before use; an entry that does not decode is discarded and generated again."""
    path = cache_dir() / "cascades" / f"{key}.json.z"
    with exclusive(path):  # one process generates, the others wait and read
        data = read_verified(path, "cascade sources")
        if data is not None:
            try:
                return _decoded_sources(data)
            except (ValueError, zlib.error) as exc:  # verified but written by other code
                discard(path, f"unusable cascade sources: {exc}")
        sources = generate()
        blob = json.dumps({"files": sources.files, "dims": sources.dims}).encode()
        write_verified(path, zlib.compress(blob, 1))
    return sources


def _decoded_sources(data: bytes) -> CascadeSources:
    tree = json.loads(zlib.decompress(data))
    if not isinstance(tree, dict):
        raise ValueError("not a table of files and sizes")
    files, dims = tree.get("files"), tree.get("dims")
    if not isinstance(files, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in files.items()
    ):
        raise ValueError("its files are not texts by name")
    if not isinstance(dims, dict) or not all(
        isinstance(k, str) and type(v) in (int, float) for k, v in dims.items()
    ):
        raise ValueError("its sizes are not numbers by name")
    return CascadeSources(files=files, dims=dims)


class _QPLibrary:
    """``tr_qp_solve`` alone (for tests, benchmarks and analysis)."""

    def __init__(self):
        from .sources import read_glue

        files = {name: read_glue(name) for name in ("tr_qp.h", "tr_qp.c")}
        self.lib = load_library("tr_qp", files, symbols=("tr_qp_solve",))
        ip = ctypes.POINTER(ctypes.c_int)
        self.lib.tr_qp_solve.argtypes = [ctypes.c_int, ctypes.c_int, *[_D] * 7, ip, _D, ip]


_QP: _QPLibrary | None = None


def solve_qp(H, f, C, lower, upper) -> tuple[np.ndarray, int, np.ndarray, int]:
    """The C library's QP: minimise 0.5 x'Hx + f'x subject to lower <= C x <= upper.

    Parameters
    ----------
    H : ndarray (n, n), positive definite
    f : ndarray (n,)
    C : ndarray (nc, n)
    lower, upper : ndarray (nc,)
        Bounds beyond +-1e20 are absent.

    Returns
    -------
    (x, status, lam, n_active)
        The solution (n,), the exit code (1 optimal, see :data:`QP_STATUS`), the row
        multipliers (nc,; > 0 upper bound active, < 0 lower bound active) and the active-set
        size. Stationarity reads H x + f + C' lam = 0.
    """
    global _QP
    if _QP is None:
        _QP = _QPLibrary()
    H = np.asfortranarray(H, dtype=float)
    C = np.asfortranarray(np.reshape(C, (-1, H.shape[0])), dtype=float)
    f, lo, up = (np.ascontiguousarray(a, dtype=float) for a in (f, lower, upper))
    x = np.zeros(H.shape[0])
    lam = np.zeros(lo.size)
    na = ctypes.c_int()
    n = H.shape[0]
    dwork = np.zeros(3 * n * n + 5 * n + 3 * lo.size)  # TR_QP_DWORK(n, nc)
    iwork = np.zeros(max(2 * n, 1), dtype=np.intc)  # TR_QP_IWORK(n)
    st = _QP.lib.tr_qp_solve(
        n,
        lo.size,
        *(a.ctypes.data_as(_D) for a in (H, f, C, lo, up, x, lam)),
        ctypes.byref(na),
        dwork.ctypes.data_as(_D),
        iwork.ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
    )
    return x, int(st), lam, int(na.value)


def _part(component, **extras):
    """The lowering of a part whose data :func:`~.sources.cascade_sources` reads itself."""
    return component


def _lower_cascade(controller, extra_functions=None, extra_files=None) -> NativeCascade:
    """The built-in cascade: its outer loop, planner and shaper must each have a registered
    compiled form (their exact types)."""
    outer = controller.outer
    lowering.require(controller.inner, "the inner loop")
    lowering.require(outer, "the outer loop")
    lowering.require(outer.controller, "the planner")
    lowering.require(controller.shaper, "the shaper")
    return NativeCascade(
        controller.params,
        controller.design,
        controller.config,
        type(outer.controller),
        extra_functions,
        extra_files,
        reference=controller,
    )


# the built-ins register their compiled forms as a user's component would
for _cls in (
    InnerController,
    ServoInnerController,
    TubeMPCOuterLoop,
    OuterController,
    GainOnlyOuterController,
    NominalOuterController,
    SmoothStepShaper,
    ReferenceFilter,
):
    lowering.register(_cls, _part)
lowering.register(CascadeController, _lower_cascade)
