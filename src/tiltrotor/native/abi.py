"""The C ABI between Python and the compiled libraries, declared once.

Every struct that crosses the boundary, and every event, fault and stop code, is declared here.
:func:`header` generates ``tr_abi.h`` (the C side includes it), :func:`layout_source` generates
``tr_abi.c`` (``sizeof`` and ``offsetof`` of every declared field, as the C compiler laid them
out) and :meth:`Struct.ctypes_class` builds the ctypes side. :func:`check_layout` compares the
two when a library loads: a field reordered, resized or retyped on one side only is an
:class:`AbiError`, never silent memory corruption.

Struct field counts are integers or the names of dimensions: those of the design's
``tr_config.h`` (``TR_N``, ``TR_NXNOM``, ...) or the constants of :data:`CONSTANTS`.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

from ..build.compiler import CompileError
from ..control.outer_log import OUTER_LOG
from ..model.estimation import MEASUREMENTS
from ..model.layout import NX

__all__ = [
    "MAX_DELAY_STEPS",
    "CONSTANTS",
    "Field",
    "Struct",
    "Code",
    "OUTER_EVENTS",
    "INNER_EVENTS",
    "FAULTS",
    "STOPS",
    "SAFETY",
    "COUNTERS",
    "OUTER_OUT",
    "SIM",
    "EKF",
    "STRUCTS",
    "AbiError",
    "header",
    "layout_source",
    "abi_files",
    "check_layout",
    "declare_layout_functions",
]

#: The longest measurement delay of the closed loops [inner steps].
MAX_DELAY_STEPS = 8

#: Dimensions the declarations use besides those of ``tr_config.h``.
CONSTANTS = {
    "TR_SIM_MAX_DELAY": MAX_DELAY_STEPS,
    "TR_SIM_HELD": NX * (MAX_DELAY_STEPS + 1),  # the last delay + 1 measurements of the state
    "TR_EKF_KINDS": len(MEASUREMENTS),  # its measurement kinds, in MEASUREMENTS order
    "TR_EKF_NNU": sum(m.size for m in MEASUREMENTS.values()),  # their innovations, end to end
}

_C_TYPES = {
    "double": ctypes.c_double,
    "int": ctypes.c_int,
    "long": ctypes.c_long,
    "const double *": ctypes.POINTER(ctypes.c_double),
    "double *": ctypes.POINTER(ctypes.c_double),
    "int *": ctypes.POINTER(ctypes.c_int),
    "const int *": ctypes.POINTER(ctypes.c_int),
    "void *": ctypes.c_void_p,
}


class AbiError(CompileError):
    """A compiled library's struct layout differs from its ctypes declaration."""


@dataclass(frozen=True)
class Field:
    """One struct field: ``ctype`` (a key of the supported C types), ``count`` elements (an
    integer or a dimension's name; 1 is a scalar), and what it holds."""

    name: str
    ctype: str
    count: int | str = 1
    doc: str = ""

    def length(self, dims: dict) -> int:
        if isinstance(self.count, int):
            return self.count
        if self.count in CONSTANTS:
            return CONSTANTS[self.count]
        try:
            return int(dims[self.count])
        except KeyError:
            raise AbiError(f"field {self.name}: unknown dimension {self.count!r}") from None


@dataclass(frozen=True)
class Struct:
    """A C struct (``typedef struct {...} name;``) and its ctypes mirror."""

    name: str
    fields: tuple[Field, ...]
    doc: str = ""

    def c_declaration(self) -> str:
        lines = [f"/* {self.doc} */", "typedef struct {"]
        for f in self.fields:
            if f.ctype not in _C_TYPES:
                raise AbiError(f"{self.name}.{f.name}: unsupported C type {f.ctype!r}")
            arr = "" if f.count == 1 else f"[{f.count}]"
            sep = "" if f.ctype.endswith("*") else " "
            decl = f"    {f.ctype}{sep}{f.name}{arr};"
            lines.append(f"{decl:<44}/* {f.doc} */" if f.doc else decl)
        lines.append(f"}} {self.name};")
        return "\n".join(lines) + "\n"

    def ctypes_class(self, dims: dict | None = None) -> type[ctypes.Structure]:
        """The ctypes structure for one design's dimensions ``dims`` (``tr_config.h``)."""
        dims = dims or {}
        fields = []
        for f in self.fields:
            t = _C_TYPES[f.ctype]
            n = f.length(dims)
            fields.append((f.name, t if f.count == 1 else t * n))
        return type(self.name, (ctypes.Structure,), {"_fields_": fields})


@dataclass(frozen=True)
class Code:
    """A named integer code: its C macro, its value, the key Python uses, what it means."""

    macro: str
    value: int
    key: str
    doc: str


def _d(name, count=1, doc=""):
    return Field(name, "double", count, doc)


def _i(name, count=1, doc=""):
    return Field(name, "int", count, doc)


#: Events of ``tiltrotor_outer_step`` (bits of its return value).
OUTER_EVENTS = (
    Code("TR_EV_FALLBACK_SHIFTED", 1, "shifted", "QP failed: the previous plan, shifted"),
    Code("TR_EV_FALLBACK_FEEDBACK", 2, "feedback", "QP failed with no plan: K(zeta) e alone"),
    Code("TR_EV_RATE_DROPPED", 4, "rate_dropped", "infeasible with the rate rows: without"),
    Code("TR_EV_ATTITUDE_SATURATED", 8, "attitude_saturated", "eq. (13) or the tilt bound"),
    Code("TR_EV_ZETA_CLIPPED", 16, "zeta_clipped", "reference acceleration outside the box"),
    Code("TR_EV_SOFT", 32, "soft", "QP infeasible: the soft problem solved it"),
    Code(
        "TR_EV_FEASIBILITY_LOST",
        64,
        "feasibility_lost",
        "QP infeasible right after a feasible step",
    ),
)
#: Events of ``tiltrotor_inner_step`` (bits of its return value).
INNER_EVENTS = (
    Code("TR_EV_SINGULAR_DELTA", 1, "singular_delta", "near-singular decoupling matrix"),
    Code("TR_EV_NONFINITE_LAW", 2, "nonfinite_law", "non-finite law: previous input held"),
    Code("TR_EV_THRUST_SATURATED", 4, "thrust_saturated", "a thrust state at its limit"),
    Code("TR_EV_TORQUE_SATURATED", 8, "torque_saturated", "a servo torque clipped"),
)
#: Faults of both steps (negative return values); the context is then unchanged.
FAULTS = (
    Code("TR_ERR_NONFINITE_INPUT", -1, "nonfinite_input", "non-finite state or reference"),
    Code(
        "TR_ERR_NONFINITE_OUTPUT",
        -2,
        "nonfinite_output",
        "non-finite command computed (not applied)",
    ),
    Code("TR_ERR_EVALUATION", -3, "evaluation", "a generated function failed"),
    Code(
        "TR_ERR_SHAPER_FULL",
        -4,
        "shaper_full",
        "more attitude transitions in flight than the shaper holds",
    ),
)
#: Why ``tr_sim_run`` stopped (``tr_sim.stop_code``).
STOPS = (
    Code("TR_SIM_FLOWN", 0, "flown", "every step asked for was flown"),
    Code("TR_SIM_UNSAFE", 1, "unsafe", "the state left the safety envelope"),
    Code("TR_SIM_CONTROLLER_FAULT", 2, "controller_fault", "a controller fault (stop_fault)"),
    Code("TR_SIM_NONFINITE", 3, "nonfinite", "the plant's state became non-finite"),
)

#: Where a state is relative to the safety envelope (``tr_sim_unsafe``).
SAFETY = (
    Code("TR_SAFE", 0, "safe", "inside the envelope"),
    Code("TR_UNSAFE_NONFINITE", 1, "nonfinite", "non-finite state"),
    Code("TR_UNSAFE_TILT", 2, "tilt", "tilt beyond tilt_max"),
    Code("TR_UNSAFE_LOAD", 3, "load", "rope angle beyond load_angle_max"),
    Code("TR_UNSAFE_X", 4, "x", "x error beyond its bound"),
    Code("TR_UNSAFE_Y", 5, "y", "y error beyond its bound"),
    Code("TR_UNSAFE_Z", 6, "z", "z error beyond its bound"),
)

COUNTERS = Struct(
    "tiltrotor_counters",
    tuple(
        Field(n, "long")
        for n in (
            "outer_steps",
            "fallbacks",
            "rate_dropped",
            "zeta_clipped",
            "attitude_saturated",
            "soft_steps",
            "feasibility_lost",
            "inner_steps",
            "singular_delta",
            "nonfinite",
            "thrust_saturated",
            "torque_saturated",
        )
    ),
    "event counters since tiltrotor_init",
)

OUTER_OUT = Struct(
    "tiltrotor_outer_out",
    (
        _d("attitude", 2, "phi_d, theta_d [rad] handed to the shaper"),
        _d("upsilon", 2, "inertial planar force [N]"),
        _d("delta_upsilon", 2, "heading-frame K(zeta) e_hat + g_0 [N]"),
        _d("error", "TR_N", "heading-frame error state"),
        _d("x_nom", "TR_NXNOM", "nominal prediction (Np + 1) x 10, row-major"),
        _d("tight_E", "TR_NTE", "half-widths of E minus R_i, (Np + 1) x 4"),
        _d("tight_V", "TR_NTV", "half-widths of V minus K R_i, Np x 2"),
        _d("error_measured", "TR_N", "the error measured now (before the delay prediction)"),
        _d("prediction", "TR_N", "the model's prediction of the next measured error"),
        _d("demand", 2, "K(zeta) e_hat + g_0 before the V clip [N]"),
        _d("disturbance", 2, "the disturbance estimate d_hat, inertial [N]"),
        _i("qp_status", 1, "TR_QP_* of the last solve (1 without a QP)"),
        _i("fallback", 1, "0 none, 1 shifted plan, 2 feedback only"),
        _i("n_active", 1, "active QP constraints at the optimum"),
        _d("slack", 1, "sigma of the soft problem (0: the hard one was solved)"),
        _i("recovery", 1, "stochastic tube: 1 planned from z (the QP from the error infeasible)"),
    ),
    "what one outer step computed",
)

_DP, _CDP, _IP, _CIP = "double *", "const double *", "int *", "const int *"
SIM = Struct(
    "tr_sim",
    (
        _i("n_steps", 1, "steps to fly in this call"),
        _i("k0", 1, "global index of the first"),
        _i("n_sub", 1, "plant substeps per inner step"),
        _i("delay", 1, "measurement delay [inner steps] <= TR_SIM_MAX_DELAY"),
        _i("n_held", 1, "measurements held for the delay"),
        _d("h", 1, "plant substep [s]"),
        _d("k_body", 1, "wind drag coefficient of the body [N s^2/m^2]"),
        _d("k_load", 1, "wind drag coefficient of the load [N s^2/m^2]"),
        Field("p", _CDP, 1, "plant parameters"),
        Field("ref", _CDP, 1, "n x 20: the reference (row-major 4 x 5) at every step"),
        Field("dext", _CDP, 1, "n x 6: forces on the vehicle and the load [N]"),
        Field("wind", _CDP, 1, "n x 3 wind velocity [m/s] or NULL"),
        Field("noise", _CDP, 1, "n x 20 summed measurement noise or NULL"),
        Field("u_lo", _CDP, 1, "the flown plant's lower actuator limits (4)"),
        Field("u_hi", _CDP, 1, "the flown plant's upper actuator limits (4)"),
        _d("tilt_max", 1, "safety envelope: tilt [rad]"),
        _d("load_max", 1, "safety envelope: rope angle to the vertical [rad]"),
        _d("pos_max", 3, "safety envelope: |x|, |y|, |z| errors [m]"),
        _d("held", "TR_SIM_HELD", "the last delay + 1 measurements, oldest first"),
        _d("x", NX, "state (in: at k0, out: at the last step flown)"),
        _i("actuated", 1, "1: the actuated plant tr_plant_act_rk4 (rotor lag, position servos)"),
        _i("lagged", 1, "1: the rotor thrusts are states (xa)"),
        Field("a", _CDP, 1, "actuator parameters (tiltrotor.model.actuators.ACTUATOR_LAYOUT)"),
        _d("xa", 2, "rotor thrust states [N] (in: at k0, out: at the last step flown)"),
        Field("log_act", _DP, 1, "(n + 1) x 2 rotor thrust states or NULL"),
        Field("log_eff", _DP, 1, "(n + 1) x 4 what the actuators exerted, or NULL"),
        _i("chain", 1, "1: the sensor chain reads the history (tiltrotor.sim.sensor_chain)"),
        _i("depth", 1, "rows of the chain's history"),
        _i("head", 1, "its newest row (in/out)"),
        _d("fz", 2 * NX, "the chain's filter states, (2, 20) column-major (in/out)"),
        Field("fcoef", _CDP, 1, "20 x 5 biquad coefficients per state entry"),
        Field("hist", _DP, 1, "depth x 20 history of the filtered state"),
        Field("back", _CIP, 1, "n x 20 rows back of each reading"),
        Field("frac", _CDP, 1, "n x 20 fraction of each reading toward the row before"),
        Field("log_x", _DP, 1, "(n + 1) x 20 states"),
        Field("log_u", _DP, 1, "n x 4 applied inputs"),
        Field("log_d", _DP, 1, "n x 6 external forces"),
        Field("log_att", _DP, 1, "n x 2 shaped attitude references"),
        Field("log_ti", _DP, 1, "n controller wall times [s]"),
        Field("log_tp", _DP, 1, "n plant wall times [s]"),
        Field("log_sat", _IP, 1, "n: bit 1 a controller limit acted, bit 2 the plant's"),
        *(
            Field(f"o_{f.c_log}", _IP if f.dtype is np.int32 else _DP, 1, f"outer log: {f.c_log}")
            for dtype in (float, np.int32)  # the doubles, then the integers
            for f in OUTER_LOG
            if f.dtype is dtype
        ),
        Field("ekf", "void *", 1, "the estimator's tr_ekf (tr_ekf.c), or NULL"),
        _d("t_outer", 1, "wall seconds in the outer step"),
        _d("t_inner", 1, "wall seconds in the inner step"),
        _d("t_plant", 1, "wall seconds in the plant"),
        _i("stop_k", 1, "the step where the loop stopped"),
        _i("stop_code", 1, "why: TR_SIM_*"),
        _i("stop_fault", 1, "the controller's TR_ERR_* with TR_SIM_CONTROLLER_FAULT"),
    ),
    "one call of the compiled closed loop: its inputs, logs and where it stopped",
)

EKF = Struct(
    "tr_ekf",
    (
        _i("depth", 1, "steps the buffer holds"),
        _i("len", 1, "steps in it (in/out)"),
        _i("head", 1, "the slot of its oldest (in/out)"),
        _i("max_readings", 1, "readings one step of it holds"),
        _d("Ts", 1, "the inner period [s]"),
        _d("h", 1, "the prediction's RK4 step [s]"),
        Field("q", _CDP, 1, "NE: process noise intensities [unit^2/s]"),
        _d("gate", "TR_EKF_KINDS", "chi-square gate of each kind"),
        Field("p", _CDP, 1, "the model's packed parameters (the controller's nominal vehicle)"),
        Field("prior", _DP, 1, "depth x TR_EKF_SLOT: state, covariance, J, lag before the updates"),
        Field("post", _DP, 1, "depth x TR_EKF_SLOT: after them"),
        Field("u_before", _DP, 1, "depth x 4: the input held over the period before"),
        Field("n_read", _IP, 1, "depth: readings of each step"),
        Field("read_id", _IP, 1, "depth x max_readings: which, in time order"),
        Field("mid", _DP, 1, "depth x max_readings x TR_EKF_SLOT: the state after each"),
        Field("valid", _IP, 1, "depth: how many of those hold (the rest to fuse again)"),
        Field(
            "r_first", _CIP, 1, "n + 1 + imu_delay: the first reading arriving at each step, then R"
        ),
        Field("r_kind", _CIP, 1, "R: the measurement kind"),
        Field("r_time", _CDP, 1, "R: sample time [s]"),
        Field("r_offset", _CDP, 1, "R x 6: noise added to the state's entries"),
        Field("r_glitch", _CDP, 1, "R x 6: then the glitch"),
        Field("r_var", _CDP, 1, "R x 6: noise variances"),
        Field("r_res", _CDP, 1, "R: quantisation step (0: none)"),
        Field("r_value", _DP, 1, "R x 6: the values (written on arrival)"),
        Field("r_decided", _IP, 1, "R: -1 not yet fused, 0 rejected, 1 accepted, 2 reset"),
        _i("imu", 1, "1: an IMU reads every step"),
        Field("imu_bias", _CDP, 1, "(n + 1) x 6 its biases"),
        Field("imu_noise", _CDP, 1, "(n + 1) x 6 its noise"),
        _d("imu_limit", 6, "its ranges"),
        _i("hist_depth", 1, "rows of the true-state history"),
        Field("hist", _DP, 1, "hist_depth x 20 true states, by step modulo hist_depth"),
        _d("x0", NX, "the true state at rest before t = 0"),
        _d("u0", 4, "the input before t = 0"),
        Field("log_xe", _DP, 1, "(n + 1) x 20 the estimate"),
        Field("log_var", _DP, 1, "(n + 1) x TR_EKF_NLOG its variances (tr_ekf_size.h)"),
        Field("log_extra", _DP, 1, "(n + 1) x (TR_EKF_NLOG - 20) biases and force"),
        Field("log_nu", _DP, 1, "(n + 1) x TR_EKF_NNU innovations (NaN: none)"),
        Field("log_nis", _DP, 1, "(n + 1) x TR_EKF_KINDS normalised innovations squared"),
        Field("log_nees", _DP, 1, "(n + 1) the state's NEES against the true one, or NULL"),
        _i("nees_every", 1, "steps between its samples (NaN between)"),
        _i("accepted", "TR_EKF_KINDS", "readings fused per kind"),
        _i("rejected", "TR_EKF_KINDS", "readings the gate rejected per kind"),
        _i("too_old", 1, "readings older than the buffer"),
        _i("imu_saturated", 1, "IMU readings clipped to its range"),
        _d("reset_timeout", 1, "seconds a kind is rejected before a reading resets it"),
        _d("last_good", "TR_EKF_KINDS", "sample time of each kind's last fused or reset [s]"),
        _i("resets", "TR_EKF_KINDS", "readings that reset the state per kind"),
        _i("imu_delay", 1, "inner steps from an IMU reading's sample to its arrival"),
        _i("cov_steps", 1, "steps a covariance prediction covers at least (1: every step)"),
    ),
    "the EKF of tiltrotor.sim.estimator in the compiled loop: its buffer, readings, logs",
)

#: Every struct checked when a library loads, in the order of ``tr_abi_sizeof``'s index.
STRUCTS = (COUNTERS, OUTER_OUT, SIM, EKF)


def _codes_block(title: str, codes) -> list[str]:
    lines = [f"/* {title} */"]
    for c in codes:
        value = f"({c.value})" if c.value < 0 else str(c.value)
        lines.append(f"#define {c.macro + ' ' + value:<36} /* {c.doc} */")
    return lines


def header(structs=STRUCTS) -> str:
    """``tr_abi.h``: the codes, the dimensions of :data:`CONSTANTS` and the structs."""
    lines = [
        "/* Generated by tiltrotor.native.abi from its declaration: edit that, not this. */",
        "#ifndef TR_ABI_H",
        "#define TR_ABI_H",
        "",
        '#include "tr_config.h"',
        "",
    ]
    lines += [f"#define {k} {v}" for k, v in CONSTANTS.items()]
    lines += _codes_block("events of tiltrotor_outer_step (bits)", OUTER_EVENTS)
    lines += _codes_block("events of tiltrotor_inner_step (bits)", INNER_EVENTS)
    lines += _codes_block("faults (negative): the context is unchanged", FAULTS)
    lines += _codes_block("why tr_sim_run stopped (tr_sim.stop_code)", STOPS)
    lines += _codes_block("the safety envelope (tr_sim_unsafe)", SAFETY)
    lines.append("")
    lines += [s.c_declaration() for s in structs]
    lines += [
        "/* sizeof of struct `which` (the order of tiltrotor.native.abi.STRUCTS), -1 if none */",
        "long tr_abi_sizeof(int which);",
        "/* offsetof of its field `field` (declaration order), -1 if none */",
        "long tr_abi_offsetof(int which, int field);",
        "/* sizeof of that field, -1 if none */",
        "long tr_abi_fieldsize(int which, int field);",
        '/* its name, "" if none */',
        "const char *tr_abi_fieldname(int which, int field);",
        "",
        "#endif",
    ]
    return "\n".join(lines) + "\n"


def layout_source(structs=STRUCTS) -> str:
    """``tr_abi.c``: the layout as the C compiler made it (sizes and offsets of the structs and
    of every field), for :func:`check_layout`."""
    lines = [
        "/* Generated by tiltrotor.native.abi: the struct layouts, for the check at load. */",
        "#include <stddef.h>",
        '#include "tr_abi.h"',
        "",
        "long tr_abi_sizeof(int which) {",
        "    switch (which) {",
    ]
    lines += [f"    case {i}: return (long)sizeof({s.name});" for i, s in enumerate(structs)]
    lines += ["    default: return -1;", "    }", "}", ""]
    lines += _per_field("tr_abi_offsetof", structs, "offsetof({s}, {f})")
    lines += [""] + _per_field("tr_abi_fieldsize", structs, "sizeof((({s} *)0)->{f})")
    lines += [""] + _per_field("tr_abi_fieldname", structs, '"{f}"', "const char *", '""')
    return "\n".join(lines) + "\n"


def _per_field(name: str, structs, expression: str, ctype="long", none="-1") -> list[str]:
    """A C function ``ctype name(int which, int field)`` returning ``expression`` (with ``{s}``
    the struct and ``{f}`` the field) for every declared field, ``none`` for any other."""
    cast = "(long)" if ctype == "long" else ""
    lines = [f"{ctype} {name}(int which, int field) {{".replace("* ", "*"), "    switch (which) {"]
    for i, s in enumerate(structs):
        lines += [f"    case {i}:", "        switch (field) {"]
        for j, f in enumerate(s.fields):
            value = expression.format(s=s.name, f=f.name)
            lines.append(f"        case {j}: return {cast}{value};")
        lines += [f"        default: return {none};", "        }"]
    return lines + [f"    default: return {none};", "    }", "}"]


def abi_files(structs=STRUCTS) -> dict[str, str]:
    """The generated ABI files of every library: ``tr_abi.h`` and ``tr_abi.c``."""
    return {"tr_abi.h": header(structs), "tr_abi.c": layout_source(structs)}


def declare_layout_functions(lib) -> None:
    """Declare the signatures of ``tr_abi_sizeof`` and ``tr_abi_offsetof`` on ``lib``."""
    lib.tr_abi_sizeof.argtypes = [ctypes.c_int]
    lib.tr_abi_sizeof.restype = ctypes.c_long
    lib.tr_abi_offsetof.argtypes = [ctypes.c_int, ctypes.c_int]
    lib.tr_abi_offsetof.restype = ctypes.c_long
    lib.tr_abi_fieldsize.argtypes = [ctypes.c_int, ctypes.c_int]
    lib.tr_abi_fieldsize.restype = ctypes.c_long
    lib.tr_abi_fieldname.argtypes = [ctypes.c_int, ctypes.c_int]
    lib.tr_abi_fieldname.restype = ctypes.c_char_p


def check_layout(lib, dims: dict, structs=STRUCTS) -> None:
    """Compare every struct's size and field offsets in ``lib`` with its ctypes class.

    Raises
    ------
    AbiError
        Naming the first struct and field that differ.
    """
    declare_layout_functions(lib)
    for i, s in enumerate(structs):
        cls = s.ctypes_class(dims)
        for j, f in enumerate(s.fields):
            c_name = lib.tr_abi_fieldname(i, j).decode()
            if c_name != f.name:
                raise AbiError(
                    f"{s.name}: field {j} is {c_name!r} in the library, {f.name!r} in ctypes "
                    "(built from another ABI declaration)"
                )
            c_off, py_off = lib.tr_abi_offsetof(i, j), getattr(cls, f.name).offset
            c_size, py_size = lib.tr_abi_fieldsize(i, j), getattr(cls, f.name).size
            if (c_off, c_size) != (py_off, py_size):
                raise AbiError(
                    f"{s.name}.{f.name}: {c_size} bytes at byte {c_off} in the library, "
                    f"{py_size} at {py_off} in ctypes (built from another ABI declaration)"
                )
        if lib.tr_abi_offsetof(i, len(s.fields)) != -1:
            raise AbiError(f"{s.name}: the library has more fields than its declaration")
        c_size, py_size = lib.tr_abi_sizeof(i), ctypes.sizeof(cls)
        if c_size != py_size:
            raise AbiError(f"{s.name}: {c_size} bytes in the library, {py_size} in ctypes")
    if lib.tr_abi_sizeof(len(structs)) != -1:
        raise AbiError("the library declares more structs than tiltrotor.native.abi")


def code_names(codes) -> dict[int, str]:
    """``{value: doc}`` of a code group (for messages)."""
    return {c.value: c.doc for c in codes}


def code_keys(codes) -> dict[str, int]:
    """``{key: value}`` of a code group."""
    return {c.key: c.value for c in codes}
