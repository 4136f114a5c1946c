"""Margins of candidate inner loops for the hardware vehicle, per operating point.

Usage (from the worktree):
  PYTHONPATH=$PWD/src:$PWD \
    python ./analysis.py CANDIDATE [--points 0,7] [--inner-only]
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ctrl import HWInnerModel
from hw import Actuators, linearize_plant
from lin import Loop
from tiltrotor.control.lmi import design_mixed_h2_hinf, inner_weights
from tiltrotor.model import load_parameters

TS = 0.012
RATIO = 10
PTS = np.load("./points.npz")
FACTS = json.load(open("./points.json"))
INNER_ONLY_KEEP = [i for i in range(22) if i not in (0, 1, 10, 11)]


@dataclass
class Candidate:
    name: str
    rotor: str = "lag"  # controller's thrust model: "lag" or "none"
    design_model: str = "actuated"  # "chain" (servo/lag inverted, design on e'''' = v) or
    # "actuated" (the actuators' own dynamics kept in the error model)
    bandwidths: tuple = (4.0, 20.0, 20.0, 8.0)
    state_weights: tuple = (1.0, 4.0, 8.0, 8.0, 4.0)
    rho: float = 9.0
    epsilon: float = 0.5
    decay_rate: float = 1.0
    tau_m: float = 0.04  # controller's rotor lag model [s]
    act: Actuators = field(default_factory=Actuators)  # the plant's
    servo_model: Actuators = field(default_factory=Actuators)  # the controller's


def natural_rows(c: Candidate) -> np.ndarray:
    """Lambda (4, 5): the actuators' own dynamics per output chain [ie, e, de, d2e, d3e]:
    thrust-driven z, phi: -d3e / tau_m (lag model); tilt-driven theta, psi: -kv kp d2e - kv d3e."""
    L = np.zeros((4, 5))
    if c.design_model == "chain":
        return L
    a = c.servo_model
    if c.rotor == "lag":
        L[0, 4] = L[1, 4] = -1.0 / c.tau_m
    L[2, 3] = L[3, 3] = -a.kv * a.kp
    L[2, 4] = L[3, 4] = -a.kv
    return L


def error_model(c: Candidate):
    L = natural_rows(c)
    n = 20
    Ac = np.zeros((n, n))
    Bc = np.zeros((n, 4))
    for j in range(4):
        o = 5 * j
        Ac[o : o + 4, o + 1 : o + 5] = np.eye(4)
        Ac[o + 4, o : o + 5] = L[j]
        Bc[o + 4, j] = 1.0
    M = np.zeros((n + 8, n + 8))
    M[:n, :n], M[:n, n : n + 4], M[:n, n + 4 :] = Ac, Bc, Bc
    E = sla.expm(M * TS)
    return E[:n, :n], E[:n, n : n + 4], E[:n, n + 4 :], L


def design(c: Candidate):
    A, Bu, Bpi, L = error_model(c)
    H, Du, Dpi = inner_weights(c.bandwidths, c.state_weights)
    varpi = math.exp(-TS * c.decay_rate)
    d = design_mixed_h2_hinf(A, Bu, Bpi, H, Du, Dpi, c.rho, c.epsilon, varpi)
    Kc = np.array(d.K)
    KA = Kc.copy()
    for j in range(4):
        KA[j, 5 * j : 5 * j + 5] += L[j]
    return KA, d


_MODELS = {}


def controller_jacobians(c: Candidate, params, x, K):
    key = (c.rotor, c.tau_m, c.servo_model.kp, c.servo_model.kv)
    if key not in _MODELS:
        mdl = HWInnerModel(params, c.servo_model.kp, c.servo_model.kv, c.rotor, c.tau_m)
        F = mdl.step_function(TS)
        xs, rs, ss = ca.SX.sym("x", 20), ca.SX.sym("r", 20), ca.SX.sym("s", 8)
        Ks = ca.SX.sym("K", 4, 20)
        u, sn, *_ = F(xs, rs, ss, Ks)
        out = ca.vertcat(u, sn)
        J = ca.Function(
            "J", [xs, rs, ss, Ks],
            [out, ca.jacobian(out, xs), ca.jacobian(out, rs), ca.jacobian(out, ss)],
        )  # fmt: skip
        href = ca.Function("h", [xs, ss], [F(xs, ca.SX.zeros(20), ss, ca.SX.zeros(4, 20))[2]])
        _MODELS[key] = (mdl, J, href)
    return _MODELS[key]


def steady_controller(c, params, i, K):
    """(ref20, s8) of the controller's fixed point at point i (e = 0, integrals balancing)."""
    mdl, J, href = controller_jacobians(c, params, None, K)
    x = PTS[f"{i}_x"]
    u_ss = np.concatenate([PTS[f"{i}_u"][0:2], x[6:8]])
    s = mdl.trim_state(x, PTS[f"{i}_u"])
    eb = np.array(href(x, s)).ravel()  # with ref = 0: e = h
    ref = np.zeros(20)
    for j in range(4):
        ref[5 * j] = eb[5 * j + 1]  # r = h(x)
    for _ in range(3):
        out, Jx, Jr, Js = (np.array(v) for v in J(x, ref, s, K))
        u = out.ravel()[0:4]
        Jie = Js[0:4, 4:8]
        s[4:8] += np.linalg.solve(Jie, u_ss - u)
    out, Jx, Jr, Js = (np.array(v) for v in J(x, ref, s, K))
    err = np.abs(out.ravel()[0:4] - u_ss).max()
    drift = np.abs(out.ravel()[4:12] - s).max()
    return ref, s, (Jx, Jr, Js), (err, drift)


def point_params(base, i):
    pl = FACTS[i]["plant"]
    return base.scaled(dict((k, v) for k, v in pl)) if pl else base


def maps_inner_only(Jx, Js):
    return [(Jx[0:4], Js[0:4], Jx[4:], Js[4:])] * 2


SHAPER = {}  # {"H": FIR} overrides the shipped shaper's impulse response


def shaper_fir(duration, box):
    """FIR of the shipped shaper with another duration [s] / box [steps] (margins._shaper_fir)."""
    import dataclasses

    from tiltrotor.analysis.margins import _shaper_fir
    from tiltrotor.control.config import load_controller_config

    cfg = load_controller_config()
    inner = dataclasses.replace(cfg.inner, shaper_duration=duration, shaper_box=box)
    return _shaper_fir(dataclasses.replace(cfg, inner=inner))


def maps_cascade(Jx, Jr, Js, i):
    Ox, Ou, Oo = PTS[f"{i}_Ox"], PTS[f"{i}_Ou"].copy(), PTS[f"{i}_Oo"]
    H = SHAPER.get("H", PTS[f"{i}_H"])
    Ou[:, 2:4] = 0.0  # the outer loop reads the thrusts only (f^B)
    ns, nh, no = Js.shape[1], H.shape[0], Oo.shape[1]
    i_s, i_u, i_h, i_o = 0, ns, ns + 4, ns + 4 + 2 * nh
    nc = i_o + no
    Rz = np.zeros((20, nc))
    for ch, row in ((0, 5), (1, 10)):
        for k in range(nh):
            Rz[row : row + 5, i_h + 2 * k + ch] = H[k]
    out = []
    for outer in (True, False):
        Cy, Cz = np.zeros((2, 20)), np.zeros((2, nc))
        Oy, Oz = np.zeros((no, 20)), np.zeros((no, nc))
        if outer:
            Cy[:] = Ox[0:2]
            Cz[:, i_u : i_u + 4] = Ou[0:2]
            Cz[:, i_o:] = Oo[0:2]
            Oy[:] = Ox[2:]
            Oz[:, i_u : i_u + 4] = Ou[2:]
            Oz[:, i_o:] = Oo[2:]
        else:
            Cz[:, i_h : i_h + 2] = np.eye(2)
            Oz[:, i_o:] = np.eye(no)
        Iy = Jx
        Iz = Jr @ Rz
        Iz[:, i_s : i_s + ns] += Js
        Dy, Dz = Iy[0:4], Iz[0:4]
        Ey, Ez = np.zeros((nc, 20)), np.zeros((nc, nc))
        Ey[i_s : i_s + ns], Ez[i_s : i_s + ns] = Iy[4:], Iz[4:]
        Ey[i_u : i_u + 4], Ez[i_u : i_u + 4] = Dy, Dz
        Ey[i_h : i_h + 2], Ez[i_h : i_h + 2] = Cy, Cz
        for k in range(1, nh):
            Ez[i_h + 2 * k : i_h + 2 * k + 2, i_h + 2 * (k - 1) : i_h + 2 * k] = np.eye(2)
        Ey[i_o:], Ez[i_o:] = Oy, Oz
        out.append((Dy, Dz, Ey, Ez))
    return out


def evaluate(c: Candidate, points, inner_only=False, K=None, plant_rotor_taus=(0.03, 0.05),
             groups=False):
    base = load_parameters()
    if K is None:
        K, d = design(c)
    rows = []
    for i in points:
        params = point_params(base, i)
        ref, s, (Jx, Jr, Js), chk = steady_controller(c, base, i, K)
        for tr in plant_rotor_taus:
            act = Actuators(c.act.servo_tau, c.act.servo_vtau, tr)
            Ac, Bc = linearize_plant(params, PTS[f"{i}_x"], PTS[f"{i}_u"], PTS[f"{i}_d"], act)
            if inner_only:
                loop = Loop(Ac, Bc, maps_inner_only(Jx, Js), TS, 1, keep=INNER_ONLY_KEEP)
            else:
                loop = Loop(Ac, Bc, maps_cascade(Jx, Jr, Js, i), TS, RATIO)
            r = {"point": FACTS[i]["name"], "rotor_tau": tr, "rho": loop.rho(),
                 "ss_check": chk}  # fmt: skip
            if r["rho"] < 1:
                r["delay"] = loop.delay_margin()
                r["disk"] = {n: loop.disk(k) for k, n in enumerate(("f_R", "f_L", "a_R", "a_L"))}
                if groups:
                    G = {"attitude": (3, 4, 5), "tilt": (6, 7), "body rates": (13, 14, 15),
                         "tilt rates": (16, 17), "load": (8, 9, 18, 19), "velocity": (10, 11, 12),
                         "position": (0, 1, 2)}  # fmt: skip
                    r["groups"] = {g: loop.delay_margin(groups=idx) for g, idx in G.items()}
            rows.append(r)
            print(fmt(r), flush=True)
    return rows


def fmt(r):
    s = f"{r['point'][:24]:24s} tr={r['rotor_tau'] * 1e3:2.0f}ms rho={r['rho']:.4f}"
    if "delay" in r:
        s += f" delay={r['delay'] * 1e3:5.1f}ms"
        for n, d in r["disk"].items():
            s += f" {n}:{d['gain_db']:4.1f}dB/{d['phase_deg']:4.1f}"
    if "groups" in r:
        s += " | " + " ".join(f"{g}={v * 1e3:.1f}" for g, v in r["groups"].items())
    return s
