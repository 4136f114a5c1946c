"""Body pitch, tilt and x-acceleration response to a 0.01 rad theta command through the shaper,
inner loop only (linear), paper vs candidate."""
import numpy as np
from modes import *
from hw import zoh
def sim(Ac, Bc, Jx, Jr, Js, H, keep, nsteps=60, ch=1, amp=0.01):
    nX = len(keep); A, B = Ac[np.ix_(keep,keep)], Bc[keep]
    Ad, Bd = zoh(A, B, TS)
    X = np.zeros(nX); s = np.zeros(Js.shape[1]); out = []
    meas = [keep.index(j) for j in range(20)]
    for k in range(nsteps):
        ref = np.zeros(20)
        # command step at k=0: reference row from FIR: sum_i H[i] c_{k-1-i}
        acc = np.zeros(5)
        for i in range(min(k, H.shape[0])):
            acc += H[i] * amp
        ref[5*(1+ch):5*(1+ch)+5] = acc
        y = np.zeros(20); y[:] = X[meas]
        o = Jx @ y + Jr @ ref + Js @ s
        u, s = o[0:4], o[4:]
        out.append((k*TS, X[keep.index(4)], X[keep.index(6)], acc[0]))
        X = Ad @ X + Bd @ u
    return np.array(out)
i=0; g=lambda k: PTS[f"{i}_{k}"]
keep20 = [j for j in range(20)]
p = sim(g("Ac"), g("Bc"), g("Jx"), g("Jr"), g("Js"), g("H"), keep20)
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
K, d = design(c)
base = load_parameters()
ref, s0, (Jx, Jr, Js), chk = steady_controller(c, base, 0, K)
Ac, Bc = linearize_plant(base, g("x"), g("u"), g("d"), Actuators())
h = sim(Ac, Bc, Jx, Jr, Js, g("H"), list(range(22)))
np.set_printoptions(precision=4, suppress=True)
print(" t     ref    | paper: theta  alpha | hw: theta  alpha")
for k in range(0, 60, 3):
    print(f"{p[k,0]:.3f} {p[k,3]:.4f} | {p[k,1]:.4f} {p[k,2]:.4f} | {h[k,1]:.4f} {h[k,2]:.4f}")
