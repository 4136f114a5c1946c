"""h7: the realised planar thrust force per outer period after one outer command, measured on
the linear loops (inner loop closed, outer loop open), against the shaper-only model.

A unit attitude command (theta, then phi) held for one outer period (the outer loop's command
for that period, as a change of Upsilon of fz rad per N) goes through the shaper's FIR, the inner
loop and the plant; the output is the inertial planar thrust force (R_B^I f^B)[x, y] linearised,
divided by f_z (so 1 rad of command realised = 1). Averaged over each outer period (the input of
the outer Euler model) it is the taps the variant's model must have.
usage: h7_response.py [dur,box ...] [--point=0]   (default 0.14,10, hover)"""
import sys
import casadi as ca
import numpy as np
import analysis
from analysis import Candidate, design, steady_controller, point_params, TS, RATIO
from hw import Actuators, linearize_plant, zoh
from tiltrotor.model import load_parameters
from tiltrotor.model.dynamics import pack_parameters, symbolic_model
from tiltrotor.control.attitude_response import shaper_taps

PTS = analysis.PTS


def force_rows(params, x):
    m = symbolic_model()
    rr, rl = m.thrust_directions()
    fb = rr * m.u[0] + rl * m.u[1]
    F = (m.R @ fb)[0:2]
    F = ca.substitute(F, m.p, ca.DM(pack_parameters(params)))
    J = ca.Function("J", [m.q, m.u], [ca.jacobian(F, m.q), ca.jacobian(F, m.u)])
    return J


def response(Ac, Bc, Jx, Jr, Js, H, nX, thrust_from_state, Fq, Fu, fz, ch, nsteps=60):
    Ad, Bd = zoh(Ac, Bc, TS)
    X = np.zeros(nX); s = np.zeros(Js.shape[1]); out = []
    c = np.zeros(nsteps); c[0:RATIO] = 1.0   # one outer period of command (inner rate)
    for k in range(nsteps):
        acc = np.zeros(5)
        for i in range(min(k, H.shape[0])):
            acc += H[i] * c[k - 1 - i]
        ref = np.zeros(20); ref[5 * (1 + ch):5 * (1 + ch) + 5] = acc
        o = Jx @ X[0:20] + Jr @ ref + Js @ s
        u, s = o[0:4], o[4:]
        f = X[20:22] if thrust_from_state else u[0:2]
        Fxy = Fq @ X[0:10] + Fu[:, 0:2] @ f
        out.append((acc[0], Fxy[1 - ch] / fz * (1 if ch == 1 else -1)))
        X = Ad @ X + Bd @ u
    return np.array(out)


def nyq(t):
    """The taps' response at the outer Nyquist frequency, sum_j (-1)^j h_j."""
    return round(float(np.sum(t * (-1.0) ** np.arange(t.size))), 3)


def period_avg(y):
    yt = 0.5 * (y[:-1] + y[1:])  # trapezoid over each inner step
    n = len(yt) // RATIO
    return yt[: n * RATIO].reshape(n, RATIO).mean(1)


shapers = [tuple(float(v) for v in a.split(",")) for a in sys.argv[1:] if not a.startswith("--")] or [(0.14, 10)]
POINT = next((int(a.split("=")[1]) for a in sys.argv[1:] if a.startswith("--point=")), 0)
base = load_parameters()
g = lambda k: PTS[f"{POINT}_{k}"]
x = g("x"); u = g("u")
J = force_rows(base, x)
Fq, Fu = (np.array(v) for v in J(x[0:10], u))
fz = float(u[0] + u[1]) * np.cos(x[6])  # vertical body thrust (alpha ~ trim)
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
K, _ = design(c)
ref, s0, (Jxh, Jrh, Jsh), chk = steady_controller(c, base, POINT, K)
np.set_printoptions(precision=4, suppress=True, linewidth=150)
for dur, box in shapers:
    H = analysis.shaper_fir(dur, int(box))
    print(f"shaper {dur} s / box {int(box)}: model taps (shaper only)", shaper_taps(dur, int(box), TS, RATIO)[:6], "z=-1:", nyq(shaper_taps(dur, int(box), TS, RATIO)))
    for ch, name in ((1, "theta -> F_x"), (0, "phi -> F_y")):
        p = response(g("Ac"), g("Bc"), g("Jx"), g("Jr"), g("Js"), H, 20, False, Fq, Fu, fz, ch)
        for tr in (0.03, 0.05):
            Ac, Bc = linearize_plant(point_params(base, POINT), x, u, g("d"), Actuators(rotor_tau=tr))
            h = response(Ac, Bc, Jxh, Jrh, Jsh, H, 22, True, Fq, Fu, fz, ch)
            if tr == 0.03:
                print(f"  {name}: ref         ", period_avg(p[:, 0])[:6])
                print(f"  {name}: paper       ", period_avg(p[:, 1])[:6], "z=-1:", nyq(period_avg(p[:, 1])))
            print(f"  {name}: hw C rotor {tr*1e3:.0f}ms", period_avg(h[:, 1])[:6], "z=-1:", nyq(period_avg(h[:, 1])))
