"""Stability margins of the whole cascade, linearised at operating points (issue 20).

The cascade is a periodic system: the plant is held for one inner period T_si, the inner loop acts
every T_si, the outer loop every T_so = N T_si. :func:`linearize` takes, at an operating point
(a flight flown to its steady state), the exact Jacobians of every component:

- the plant: continuous Jacobians of the forward dynamics (CasADi), discretized with a zero-order
  hold (matrix exponential), with an optional fractional delay at an input or at the sensor; a
  vehicle with actuator dynamics with its actuator states (:mod:`.actuated_plant`, issue 31);
- the inner loop: the compiled inner step (IOFL, dynamic extension, integrals) by central
  differences in its measured state, its reference and its own state;
- the attitude-reference shaper: its impulse response (linear, time invariant), as a FIR;
- the outer loop: the built-in outer controller by central differences with its constraints
  inactive (the plan is then affine), in the measured state, the applied input and its memory
  (through its public ``step_from``).

:class:`LinearCascade` assembles them over one outer period (the monodromy matrix, whose spectral
radius decides stability) and lifts the loop broken at the plant input to a linear time-invariant
system of N-step blocks. A time-invariant complex gain perturbation of a channel is the repeated
scalar delta I_N in the lifted domain, for which the structured singular value is the spectral
radius, so the loop-at-a-time disk margin is exactly

    alpha = 1 / sup_theta rho(S(e^{j theta}) - I / 2)        (balanced disk, skew 0)

with S the lifted sensitivity; with N = 1 this is the ordinary disk margin (checked against
python-control's ``disk_margins`` in the tests). There is no "all loops at once" figure: with
independent perturbations of the four channels the structure is four repeated scalars, whose
structured singular value needs a D-scaled bound with a full-block scaling per channel (an LMI
at every frequency); the unstructured bound 1 / sup sigma_max(S - I/2) it replaced (0.03-0.36
dB on the paper vehicle, against 0.85-4.3 dB for its weakest loop alone) lets one perturbation
mix the samples of an outer period, which no gain can (issue 31). Delay margins are found
directly: a delay is inserted (exactly, fractional part included) and the closed-loop spectral
radius swept.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
from threadpoolctl import threadpool_limits

from ..control.cascade import inner_reference, make_shaper
from ..control.config import ControllerConfig
from ..control.design import ControllerDesign
from ..control.outer import OuterMemory
from ..model import layout
from ..model.dynamics import pack_parameters, symbolic_model
from ..model.params import PlantParameters
from ..scenario.scenario import Scenario
from ..sim.thresholds import MarginTargets, Thresholds, shipped_thresholds, vehicle_thresholds
from .actuated_plant import (
    LINEARIZATION_NOTE,
    input_names,
    plant_linearizations,
    state_names,
    worst_case,
)
from .lifted import (
    DISK_FREQUENCIES,
    DelayBuffers,
    apply_delayed_input,
    disk_frequencies,
    disk_thetas,
    sensitivity_curve,
    shift_measurement_buffers,
    zoh,
)
from .steady_state import OperatingPoint, operating_points, settle

__all__ = [
    "OperatingPoint",
    "operating_points",
    "LinearCascade",
    "linearize",
    "margins_at",
    "run_margins",
    "meets_targets",
    "MARGIN_TARGETS",
    "INPUT_NAMES",
    "STATE_GROUPS",
]

INPUT_NAMES = ("f_R", "f_L", "tau_alpha_R", "tau_alpha_L")
#: Groups of measured states whose delay alone is swept at hover (which latency matters).
STATE_GROUPS = {
    "position": tuple(range(layout.NX))[layout.POSITION],
    "attitude": tuple(range(layout.NX))[layout.ATTITUDE],
    "tilt": tuple(range(layout.NX))[layout.TILT],
    "load angles": tuple(range(layout.NX))[layout.LOAD],
    "velocity": tuple(range(layout.NX))[layout.VELOCITY],
    "body rates": tuple(range(layout.NX))[layout.ATTITUDE_RATE],
    "tilt rates": tuple(range(layout.NX))[layout.TILT_RATE],
    "load rates": tuple(range(layout.NX))[layout.LOAD_RATE],
}
#: Acceptance of issue 20 (the ``margins`` targets of the shipped ``params/thresholds.toml``):
#: delay margin [s] at every point; disk margins loop at a time at hover and at every point
#: (gain [dB], phase [deg]).
MARGIN_TARGETS = dataclasses.asdict(shipped_thresholds().margins)
DELAY_SCAN = 0.12  # [s] longest delay the sweep looks at (10 inner steps)
_FD = 1e-6


# ----------------------------------------------------------------------------- Jacobians


def _central(fun, x0: np.ndarray, n_out: int) -> np.ndarray:
    """Central-difference Jacobian (n_out, x0.size) of fun at x0, step scaled per entry."""
    J = np.empty((n_out, x0.size))
    for i in range(x0.size):
        h = _FD * max(1.0, abs(x0[i]))
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        J[:, i] = (fun(xp) - fun(xm)) / (2 * h)
    return J


@functools.cache
def _jacobian_function() -> ca.Function:
    m = symbolic_model()
    jac = [ca.jacobian(m.xdot, m.state), ca.jacobian(m.xdot, m.u)]
    return ca.Function("plant_jacobians", [m.state, m.u, m.d, m.p], jac)


def _plant_jacobians(params: PlantParameters, x, u, d):
    """Continuous-time A (20, 20), B (20, 4) of the forward dynamics at (x, u, d)."""
    A, B = _jacobian_function()(x, u, d, pack_parameters(params))
    return np.array(A), np.array(B)


def _shaper_fir(config: ControllerConfig, n_max: int = 400) -> np.ndarray:
    """Impulse response H (n, 5) of one channel of the shaper: the reference row [r, r', ...]
    seen at step k is sum_i H[i] c_{k-1-i} for the command sequence c."""
    sh = make_shaper(config)
    sh.reset(np.zeros(2))
    rows = []
    for k in range(n_max):
        rows.append(sh.step(np.array([1.0 if k == 0 else 0.0, 0.0]))[0].copy())
        if k > 30 and np.abs(np.array(rows[-20:])).max() < 1e-13:
            break
    H = np.array(rows)
    last = np.flatnonzero(np.abs(H).max(axis=1) > 1e-13)
    return H[: last[-1] + 1] if last.size else H[:1]


_MODE_NAMES = [*layout.Q_NAMES, *(f"{q}_dot" for q in layout.Q_NAMES)]  # of x's entries


@dataclass
class LinearCascade:
    """The cascade linearised at one operating point (see the module docstring).

    Attributes (shapes): ``Ac``, ``Bc`` (nx, nx), (nx, 4) the plant (nx = 20, the rigid body,
    or 22 with the rotor thrusts of an actuated vehicle, :mod:`.actuated_plant`; the first 20
    states are the measured ones); ``Jx``, ``Jr``, ``Js``
    (16, 20), (16, 20), (16, 12) the inner step's [u; s_next] in the measured state, the
    reference (rows z, phi, theta, psi x 5 derivatives) and its state; ``Ox``, ``Ou``, ``Oo``
    (2 + n_o, 20), (2 + n_o, 4), (2 + n_o, n_o) the outer step's [command; outer state] in the
    measured state, the applied input and its state (n_o = 6: integral, Upsilon in flight, the
    previous Delta Upsilon; 18 with the disturbance estimate: its prediction and estimate too); ``H`` (n_h, 5) the shaper's FIR; ``ratio`` = T_so / T_si; ``inputs`` the
    names of the plant inputs (4,); ``actuator_states`` the names of the plant states after
    the rigid body's 20.
    """

    Ac: np.ndarray
    Bc: np.ndarray
    Jx: np.ndarray
    Jr: np.ndarray
    Js: np.ndarray
    Ox: np.ndarray
    Ou: np.ndarray
    Oo: np.ndarray
    H: np.ndarray
    Ts: float
    ratio: int
    inputs: tuple[str, ...] = INPUT_NAMES
    actuator_states: tuple[str, ...] = ()

    # layout of the loop state: x (nx) | s (NS) | command history (2 n_h) | outer (n_o)
    @property
    def nx(self) -> int:
        """The plant state's size."""
        return self.Ac.shape[0]

    @property
    def _ic(self) -> int:
        """Where the command history starts in the loop state (after x and s)."""
        return self.nx + layout.NS

    @property
    def _held(self) -> slice:
        """Where the input the inner state holds (its S_INPUT) sits in the loop state."""
        return slice(self.nx + layout.S_INPUT.start, self.nx + layout.S_INPUT.stop)

    @property
    def n_h(self) -> int:
        return self.H.shape[0]

    @property
    def n_o(self) -> int:
        return self.Oo.shape[1]

    @property
    def n(self) -> int:
        return self._ic + 2 * self.n_h + self.n_o

    def _maps(self):
        """Rows giving, from the loop state Z (and the measured state y), the inner input u,
        the next inner state, the shaper reference and the outer outputs."""
        n, nh, ic = self.n, self.n_h, self._ic  # c_{k-1-i} of channel ch at ic + 2 i + ch
        io = ic + 2 * nh
        # the inner reference (4 outputs x 5, row-major) from the history: rows phi and theta
        Rz = np.zeros((layout.REF_SIZE, n))
        for ch, out in enumerate((layout.OUT_PHI, layout.OUT_THETA)):
            row = out * layout.REF_ORDERS
            for i in range(nh):
                Rz[row : row + layout.REF_ORDERS, ic + 2 * i + ch] = self.H[i]
        return ic, io, Rz

    def _hold(self, T: float) -> tuple[np.ndarray, np.ndarray]:
        """The plant's zero-order hold over T [s] (:func:`zoh`), computed once per T."""
        cache = self.__dict__.setdefault("_hold_cache", {})
        if T not in cache:
            cache[T] = zoh(self.Ac, self.Bc, T)
        return cache[T]

    def _step_maps(self, outer_step: bool):
        cache = self.__dict__.setdefault("_maps_cache", {})
        if outer_step not in cache:
            cache[outer_step] = self.step_maps(outer_step)
        return cache[outer_step]

    def step_maps(self, outer_step: bool):
        """(My, Mz): the affine maps [u; Z_next] = My y + Mz Z of one inner step, with y the
        measured state (20,), before the plant update (the x block of Z_next is left zero)."""
        n, nh, no, nu = self.n, self.n_h, self.n_o, layout.NU
        nm, nx, held = layout.NX, self.nx, self._held  # measured and plant states
        ic, io, Rz = self._maps()
        # the command c_k: the outer output on outer steps, else the one held (c_{k-1})
        Cy, Cz = np.zeros((2, nm)), np.zeros((2, n))
        Oy, Oz = np.zeros((no, nm)), np.zeros((no, n))
        if outer_step:
            Cy[:] = self.Ox[0:2]
            Cz[:, held] = self.Ou[0:2]  # the input held: the inner state's S_INPUT
            Cz[:, io : io + no] = self.Oo[0:2]
            Oy[:] = self.Ox[2:]
            Oz[:, held] = self.Ou[2:]
            Oz[:, io : io + no] = self.Oo[2:]
        else:
            Cz[:, ic : ic + 2] = np.eye(2)
            Oz[:, io : io + no] = np.eye(no)
        # inner step: [u; s_next] = Jx y + Jr ref + Js s, ref from the history (before the step)
        Iy = self.Jx
        Iz = self.Jr @ Rz
        Iz[:, nx:ic] += self.Js
        My, Mz = np.zeros((nu + n, nm)), np.zeros((nu + n, n))
        My[:nu], Mz[:nu] = Iy[:nu], Iz[:nu]
        My[nu + nx : nu + ic], Mz[nu + nx : nu + ic] = Iy[nu:], Iz[nu:]
        # history shifts: c_k enters at the front
        My[nu + ic : nu + ic + 2], Mz[nu + ic : nu + ic + 2] = Cy, Cz
        for i in range(1, nh):
            Mz[nu + ic + 2 * i : nu + ic + 2 * i + 2, ic + 2 * (i - 1) : ic + 2 * i] = np.eye(2)
        My[nu + io : nu + io + no], Mz[nu + io : nu + io + no] = Oy, Oz
        return My, Mz

    def periodic_system(
        self,
        breaks: tuple[int, ...] = (),
        meas_delay: float = 0.0,
        input_delay: tuple[int, float] | None = None,
        input_gain: tuple[int, float] | None = None,
        delayed_states=None,
    ):
        """Per-step matrices (A_p, B_p, C_p), p = 0..ratio-1, of the augmented loop state.

        ``breaks``: plant-input channels opened (the plant receives w there, C_p Z is what the
        controller commands on them; closing w = C Z is the nominal loop). ``meas_delay`` [s]:
        the controller measures x(t - delay) (every measured state when ``delayed_states`` is
        None); ``input_delay`` = (channel, seconds): that plant
        input is delayed; ``input_gain`` = (channel, k): it is multiplied by k;
        ``delayed_states``: indices of the measured states the sensor delay applies to (all 20
        when None).
        """
        T = self.Ts
        Ad, Bd = self._hold(T)
        buf = DelayBuffers.of(self.n, T, meas_delay, input_delay, self.nx)
        Y = self._measured_rows(buf, delayed_states)
        b_cols = self._delayed_input_columns(buf) if buf.input_delayed else None
        mats = [  # step 0 of the period, then the others
            self._period_step(outer_step, buf, Y, Ad, Bd, breaks, input_gain, b_cols)
            for outer_step in (True, False)
        ]
        return [mats[0]] + [mats[1]] * (self.ratio - 1)

    def _measured_rows(self, buf: DelayBuffers, delayed_states) -> np.ndarray:
        """The measured state y as rows (20, N) over the augmented state: x_k, or x(t_k - tau)
        from the buffers (the fractional part by the plant's own step from the buffered state
        and input); the states not in ``delayed_states`` (None: all delayed) measured now. The
        measured state is the plant state's first 20 entries (the rigid body)."""
        T, ox, ous, nx, nu, nm = self.Ts, buf.ox, buf.ous, self.nx, layout.NU, layout.NX
        m_s, fr_s = buf.m_s, buf.fr_s
        Y = np.zeros((nm, buf.N))
        if buf.meas_delay <= 0:
            Y[:, 0:nm] = np.eye(nm)
        elif fr_s == 0:
            at = ox + nx * (m_s - 1)  # x_{k-m}
            Y[:, at : at + nm] = np.eye(nm)
        else:
            Af, Bf = self._hold(T - fr_s)
            j = m_s  # x_{k-m-1} sits at buffer slot m (0: x_{k-1})
            Y[:, ox + nx * j : ox + nx * (j + 1)] = Af[:nm]
            Y[:, ous + nu * j : ous + nu * (j + 1)] = Bf[:nm]
        if delayed_states is not None and buf.meas_delay > 0:
            now = np.setdiff1d(np.arange(nm), np.asarray(delayed_states, dtype=int))
            Y[now] = 0.0
            Y[now, now] = 1.0
        return Y

    def _delayed_input_columns(self, buf: DelayBuffers) -> tuple[np.ndarray, np.ndarray]:
        """(b_old, b_new), each (nx,): how the delayed channel's older value (held for the
        first fr_d of the step) and newer value (for the rest) move the plant over one step."""
        Ad_a, Bd_a = self._hold(buf.fr_d)  # the old value for the first fr_d
        A_b, Bd_b = self._hold(self.Ts - buf.fr_d)
        return A_b @ Bd_a[:, buf.ch_d], Bd_b[:, buf.ch_d]

    def _period_step(self, outer_step, buf, Y, Ad, Bd, breaks, input_gain, b_cols):
        """(A, B, C) of one inner step over the augmented state (N): the controller's step
        (an outer step or not), the plant input it applies (opened on ``breaks``, scaled by
        ``input_gain``, delayed), the plant's zero-order hold ``Ad``, ``Bd`` and the buffers'
        shifts; B (N, len(breaks)) takes the opened inputs w, C the commands on them."""
        n, N, nb, nx, nu = self.n, buf.N, len(breaks), self.nx, layout.NU
        My, Mz = self._step_maps(outer_step)
        U = np.zeros((nu, N))  # the controller's u_k over the augmented state
        U[:, :] = My[:nu] @ Y
        U[:, :n] += Mz[:nu]
        A = np.zeros((N, N))
        A[nx:n] = My[nu + nx :] @ Y
        A[nx:n, :n] += Mz[nu + nx :]
        B = np.zeros((N, nb))
        # the plant input actually applied on each channel: u_k, w, delayed or scaled
        Upl = U.copy()
        Upl[list(breaks)] = 0.0
        if input_gain is not None:
            Upl[input_gain[0]] *= input_gain[1]
        A[:nx, :nx] = Ad
        if buf.input_delayed:
            apply_delayed_input(A, U, Upl, Bd, buf, b_cols)
        else:
            A[:nx] += Bd @ Upl
        for j, ch in enumerate(breaks):
            B[:nx, j] = Bd[:, ch]
        shift_measurement_buffers(A, B, Upl, buf, breaks)
        C = U[list(breaks)] if nb else np.zeros((0, N))
        return A, B, C

    def monodromy(self, **kw) -> np.ndarray:
        """The closed-loop state transition over one outer period."""
        mats = self.periodic_system(**kw)
        (A0, B0, C0), (A1, B1, C1) = mats[0], mats[-1]
        rest = np.linalg.matrix_power(A1 + B1 @ C1, self.ratio - 1)
        return rest @ (A0 + B0 @ C0)

    def spectral_radius(self, **kw) -> float:
        return float(np.abs(np.linalg.eigvals(self.monodromy(**kw))).max())

    def lifted_loop(self, breaks: tuple[int, ...]):
        """(Phi, Gamma, Psi, D): the open loop lifted over one outer period, from the block of
        plant inputs w on ``breaks`` (ratio x len(breaks)) to the controller's commands on them."""
        mats = self.periodic_system(breaks=breaks)
        N = mats[0][0].shape[0]
        nb, r = len(breaks), self.ratio
        Phi = np.eye(N)
        Gam = np.zeros((N, nb * r))
        Psi = np.zeros((nb * r, N))
        D = np.zeros((nb * r, nb * r))
        for p, (A, B, C) in enumerate(mats):
            Psi[p * nb : (p + 1) * nb] = C @ Phi
            D[p * nb : (p + 1) * nb] = C @ Gam
            Gam = A @ Gam
            Gam[:, p * nb : (p + 1) * nb] += B
            Phi = A @ Phi
        return Phi, Gam, Psi, D

    def disk_margin(self, breaks: tuple[int, ...], n_freq: int = DISK_FREQUENCIES) -> dict:
        """Balanced disk margin of the loop broken at ``breaks`` (see the module docstring)
        under one repeated scalar perturbation: exact for one channel; for several, the same
        perturbation of all of them at once. ``curve``: the disk size alpha at each frequency
        of :func:`disk_frequencies` (the margin is its minimum)."""
        thetas = disk_thetas(n_freq)
        vals = sensitivity_curve(*self.lifted_loop(breaks), thetas)
        i = int(np.argmax(vals))
        w_at = thetas[i] / (self.ratio * self.Ts)
        alpha = 1.0 / float(vals[i])
        order = np.argsort(thetas, kind="stable")
        return _disk(alpha) | {"frequency": w_at, "curve": (1.0 / vals[order]).tolist()}

    def delay_margin(self, channel: int | None = None, step: float = 0.006, states=None) -> float:
        """Smallest delay [s] (up to DELAY_SCAN) at which the loop is unstable: at plant input
        ``channel``, or at the sensor when None (on the measured ``states``, all when None).
        inf if none is found."""

        def unstable(tau: float) -> bool:
            if channel is None:
                kw = {"meas_delay": tau, "delayed_states": states}
            else:
                kw = {"input_delay": (channel, tau)}
            return self.spectral_radius(**kw) >= 1.0

        lo = 0.0
        for tau in np.arange(step, DELAY_SCAN + 1e-12, step):
            if unstable(float(tau)):
                hi = float(tau)
                for _ in range(6):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if not unstable(mid) else (lo, mid)
                return 0.5 * (lo + hi)
            lo = float(tau)
        return math.inf

    def modes(self, k: int = 4):
        """The k slowest-decaying closed-loop modes: (|lambda| per outer period, frequency [Hz],
        the 5 plant coordinates with the largest share of the eigenvector)."""
        w, V = np.linalg.eig(self.monodromy())
        order = np.argsort(-np.abs(w))
        out = []
        To = self.ratio * self.Ts
        for i in order[:k]:
            v = np.abs(V[: self.nx, i])
            v = v / max(v.max(), 1e-300)
            names = [(*_MODE_NAMES, *self.actuator_states)[j] for j in np.argsort(-v)[:5]]
            out.append((float(abs(w[i])), float(abs(np.angle(w[i])) / (2 * math.pi * To)), names))
        return out


def _disk(alpha: float) -> dict:
    """Gain [dB] and phase [deg] margins of the balanced disk of size alpha."""
    a = alpha / 2
    gain = math.inf if a >= 1 else 20 * math.log10((1 + a) / (1 - a))
    return {"alpha": alpha, "gain_db": gain, "phase_deg": math.degrees(2 * math.atan(a))}


# ------------------------------------------------------------------------- linearisation


def linearize(
    point: OperatingPoint,
    base: Scenario,
    config: ControllerConfig,
    params: PlantParameters,
    design: ControllerDesign,
) -> tuple[LinearCascade, dict]:
    """Fly to the steady state of ``point`` (:func:`~.steady_state.settle`) and linearise the
    cascade there. Returns the linear model and facts about the point; for a
    vehicle whose rotor lag has two time constants, the model at the first
    (:func:`linearizations` gives both)."""
    lins, facts = linearizations(point, base, config, params, design)
    return lins[0], facts


def _plant_cases(plant_params: PlantParameters, res, x, u, d6) -> list[tuple[str, tuple]]:
    """[(label, (Ac, Bc))] of the flown plant at the flight's end: the rigid body's (20
    states) for the paper's ideal actuators, the actuated plant's
    (:func:`~.actuated_plant.plant_linearizations`) otherwise, one per rotor time constant."""
    if plant_params.ideal_actuators:
        return [("", _plant_jacobians(plant_params, x, u, d6))]
    rotors = res.arrays["rotor_thrust"][-1] if plant_params.rotor.lagged else np.zeros(0)
    xa = np.concatenate([x, rotors])
    cases = plant_linearizations(plant_params, xa, u, d6)
    return [("" if tau is None else f"rotor lag {tau * 1e3:g} ms", (A, B)) for tau, A, B in cases]


def linearizations(
    point: OperatingPoint,
    base: Scenario,
    config: ControllerConfig,
    params: PlantParameters,
    design: ControllerDesign,
) -> tuple[list[LinearCascade], dict]:
    """Fly to the steady state of ``point`` and linearise the cascade there (see the module
    docstring): one :class:`LinearCascade` per plant linearisation, the same controller's.

    The paper's vehicle gives one, on its 20 states. A vehicle with actuator dynamics gives its
    actuated plant (:mod:`.actuated_plant`: the rotor thrusts as states, position servos with
    their own loop, the dead band and the encoder left out) once per rotor time constant
    (``facts["plant_cases"]`` names them). Returns the models and facts about the point."""
    ratio = config.inner_steps_per_outer
    flight = settle(point, base, config, params, design)
    res, ctrl, sc, ref, lost = (
        flight.results,
        flight.controller,
        flight.scenario,
        flight.reference,
        flight.lost,
    )
    a = res.arrays
    x = a["x"][-1].copy()
    t_end = float(a["t"][-1])
    s_inner = flight.state.inner  # the inner state the flight ended in (12,)
    u_applied = s_inner[layout.S_INPUT].copy()
    plant_params = params.scaled(dict(point.plant)) if point.plant else params
    d6 = np.concatenate([sum((d.force(t_end) for d in sc.disturbance), np.zeros(3)), np.zeros(3)])
    cases = _plant_cases(plant_params, res, x, u_applied, d6)
    # the inner step at z = [x, the inner reference (row-major), the inner state s]
    inner = ctrl.inner
    r_now = ref(t_end)
    z0 = np.concatenate([x, inner_reference(r_now, flight.state.shaped_attitude).ravel(), s_inner])
    zc = np.cumsum([layout.NX, layout.REF_SIZE])  # where the reference and s start

    def inner_fun(z):
        return np.concatenate(inner.step_map(*np.split(z, zc)))

    J = _central(inner_fun, z0, layout.NU + layout.NS)
    # the outer step at y = [x, u, its memory]
    oc = ctrl.outer.controller
    planar = r_now[layout.REF_PLANAR, : layout.PLANAR_ORDERS]
    saved = oc.snapshot()
    ups0 = saved.ups if saved.ups is not None else np.zeros(2)
    # the disturbance estimate's memory (the last prediction and the estimate) is loop state
    # only when it acts: without it the estimate is a constant, a mode at 1 no input reaches
    estimate = oc.cfg.disturbance_gain > 0
    # the response model's past commands (the ones its taps use) are loop state too
    taps = oc.design.taps
    n_hist = 0 if taps is None else max(taps.shape[0] - 2, 0)
    pieces = [x, u_applied, saved.integral, ups0, saved.delta_ups]
    pieces += [saved.prediction, saved.dhat] if estimate else []
    pieces += [saved.history[:n_hist].ravel()] if n_hist else []
    y0 = np.concatenate(pieces)
    yc = np.cumsum([np.size(p) for p in pieces])[:-1]  # where each piece starts (after x)
    names = ["integral", "ups", "delta_ups"] + (["prediction", "dhat"] if estimate else [])

    def outer_fun(y):
        x_y, u_y, *memory = np.split(y, yc)
        kw = dict(zip(names, memory[: len(names)], strict=True))
        if n_hist:
            history = saved.history.copy()
            history[:n_hist] = memory[-1].reshape(n_hist, 2)
            kw["history"] = history
        out, m = oc.step_from(OuterMemory(**kw), x_y, planar, u_y)
        parts = [[out.phi_d, out.theta_d], m.integral, m.ups, m.delta_ups]
        parts += [m.prediction, m.dhat] if estimate else []
        return np.concatenate(parts + ([m.history[:n_hist].ravel()] if n_hist else []))

    base_out = outer_fun(y0)
    step_now, _ = oc.step_from(saved, x, planar, u_applied)
    active = int(step_now.rate_dropped) + int(bool(step_now.solution.n_active))
    O = _central(outer_fun, y0, 2 + y0.size - yc[1])  # the command and the memory
    oc.restore(saved)
    H = _shaper_fir(config)
    lins = [
        LinearCascade(
            Ac=Ac,
            Bc=Bc,
            Jx=J[:, : zc[0]],
            Jr=J[:, zc[0] : zc[1]],
            Js=J[:, zc[1] :],
            Ox=O[:, : yc[0]],
            Ou=O[:, yc[0] : yc[1]],
            Oo=O[:, yc[1] :],
            H=H,
            Ts=config.inner.Ts,
            ratio=ratio,
            inputs=input_names(plant_params),
            actuator_states=state_names(plant_params),
        )
        for _, (Ac, Bc) in cases
    ]
    facts = {
        "lost": lost,
        "linearized_at": t_end,
        "theta": float(x[layout.THETA]),
        "phi": float(x[layout.PHI]),
        "command": base_out[0:2].tolist(),
        "constraints_active": bool(active),
        "position_error": float(np.linalg.norm(x[layout.POSITION] - r_now[layout.REF_POSITION, 0])),
    }
    if not plant_params.ideal_actuators:
        facts["plant_states"] = lins[0].nx
        facts["plant_cases"] = [label for label, _ in cases]
        facts["linearization"] = LINEARIZATION_NOTE
    return lins, facts


def margins_at(lin: LinearCascade) -> dict:
    """Spectral radius, disk margins (loop at a time) and delay margins."""
    rho = lin.spectral_radius()
    out = {
        "spectral_radius": rho,
        "spectral_radius_per_inner_step": rho ** (1.0 / lin.ratio),
        "stable": rho < 1.0,
        "loops": {},
    }
    out["slowest_modes"] = lin.modes()
    if rho >= 1.0:  # margins of an unstable loop mean nothing: all zero
        zero = {"alpha": 0.0, "gain_db": 0.0, "phase_deg": 0.0, "frequency": math.nan}
        out["loops"] = {name: zero | {"delay_margin": 0.0} for name in lin.inputs}
        out["sensor_delay_margin"] = 0.0
        return out
    for i, name in enumerate(lin.inputs):
        dm = lin.disk_margin((i,))
        out["loops"][name] = dm | {"delay_margin": lin.delay_margin(i)}
    out["sensor_delay_margin"] = lin.delay_margin(None)
    return out


def meets_targets(margins: dict, hover: bool, targets: MarginTargets | None = None) -> bool:
    """Whether a point's :func:`margins_at` (plus ``min_delay_margin`` [s]) meet ``targets``
    (the shipped thresholds' by default): stable, the delay margin, every loop's disk gain [dB]
    and phase [deg] margins (the hover targets at ``hover``)."""
    tg = targets or shipped_thresholds().margins
    g_min = tg.hover_gain_db if hover else tg.gain_db
    ph_min = tg.hover_phase_deg if hover else tg.phase_deg
    return bool(
        margins["stable"]
        and margins["min_delay_margin"] >= tg.delay_margin
        and all(
            v["gain_db"] >= g_min and v["phase_deg"] >= ph_min for v in margins["loops"].values()
        )
    )


def _point_margins(p: OperatingPoint, base, config, params, design, targets) -> dict:
    """The row of :func:`run_margins` for one operating point: with several plant
    linearisations (a rotor lag's two time constants) the worse of each figure, and each
    case's own under ``plant_cases``."""
    lins, facts = linearizations(p, base, config, params, design)
    m = margins_at(lins[0]) if len(lins) == 1 else worst_case(list(map(margins_at, lins)))
    if len(lins) > 1:
        m["plant_cases"] = dict(zip(facts["plant_cases"], m.pop("cases"), strict=True))
    hover = p.name == "hover"
    loops = m["loops"].values()
    m["min_delay_margin"] = min([m["sensor_delay_margin"]] + [v["delay_margin"] for v in loops])
    m["meets_targets"] = meets_targets(m, hover, targets)
    if hover and m["stable"]:
        m["sensor_delay_margin_by_group"] = {
            g: min(lin.delay_margin(None, states=idx) for lin in lins)
            for g, idx in STATE_GROUPS.items()
        }
    return {"point": dataclasses.asdict(p)} | facts | m


def run_margins(
    base: Scenario,
    config: ControllerConfig,
    params: PlantParameters,
    design: ControllerDesign,
    quick: bool = False,
    progress: bool = False,
    thresholds: Thresholds | None = None,
) -> dict:
    """Margins at every operating point of :func:`operating_points` and the verdict against
    the ``margins`` targets of ``thresholds`` (by default the vehicle's,
    :func:`~tiltrotor.sim.thresholds.vehicle_thresholds`: the shipped ones, or
    ``params/hardware-thresholds.toml``'s for position servos): delay margins at the sensor and
    at every plant input; disk margins loop at a time."""
    pts = operating_points(quick)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(pts), unit="point", desc="margins")
    rows = []
    targets = (thresholds or vehicle_thresholds(params)).margins
    # the matrices are small (N <= 300): threads of BLAS would only wait on each other
    with threadpool_limits(limits=1, user_api="blas"):
        try:
            for p in pts:
                rows.append(_point_margins(p, base, config, params, design, targets))
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
    return {
        "points": rows,
        "targets": dataclasses.asdict(targets),
        "all_meet_targets": all(r["meets_targets"] for r in rows),
        # the frequencies [rad/s] of every loop's disk-size curve (``curve``)
        "disk_frequencies": disk_frequencies(
            config.inner.Ts * config.inner_steps_per_outer
        ).tolist(),
        "method": "exact Jacobians at each steady state; lifted periodic loop (outer period); "
        "disk margins loop at a time (repeated-scalar mu = spectral radius); delay margins "
        "by a closed-loop eigenvalue sweep",
    }
