"""Outer-loop gain at its Nyquist frequency through each inner loop: command theta_d alternating
+-1 every outer step (through the shaper), the outer's theta_d feedback Ox[1] x at the outer
instants after the transient; paper vs candidate, per state group."""
import numpy as np
from modes import *
from hw import zoh
def alt(Ac, Bc, Jx, Jr, Js, H, keep, Ox, nper=40):
    nX = len(keep); A, B = Ac, Bc
    Ad, Bd = zoh(A, B, TS)
    X = np.zeros(nX); s = np.zeros(Js.shape[1]); hist = []
    cmds = []; res = []
    for k in range(nper * RATIO):
        if k % RATIO == 0:
            c = (-1.0) ** (k // RATIO)
            if k // RATIO > nper - 4: res.append((c, X[:20].copy()))
        cmds.insert(0, c)
        ref = np.zeros(20)
        acc = np.zeros(5)
        for i in range(min(len(cmds) - 1, H.shape[0])):
            acc += H[i] * cmds[i + 1]
        ref[10:15] = acc
        o = Jx @ X[:20] + Jr @ ref + Js @ s
        u, s = o[0:4], o[4:]
        X = Ad @ X + Bd @ u
    return res
i=0; g=lambda k: PTS[f"{i}_{k}"]
N=['x','y','z','phi','th','psi','aR','aL','g1','g2']; N=N+['d'+n for n in N]
Ox = g("Ox")[1]
p = alt(g("Ac"), g("Bc"), g("Jx"), g("Jr"), g("Js"), g("H"), list(range(20)), Ox)
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
K, d = design(c)
ref, s0, (Jx, Jr, Js), chk = steady_controller(c, load_parameters(), 0, K)
Ac, Bc = linearize_plant(load_parameters(), g("x"), g("u"), g("d"), Actuators())
h = alt(Ac, Bc, Jx, Jr, Js, g("H"), list(range(22)), Ox)
for lab, r in (("paper", p), ("hw", h)):
    c_, X = r[-1]
    contrib = Ox * X / c_
    top = np.argsort(-np.abs(contrib))[:6]
    print(lab, "Ox.x/c =", round(float(Ox @ X / c_), 3), [(N[j], round(float(contrib[j]), 3)) for j in top])
