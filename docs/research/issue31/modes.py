import numpy as np, math
from analysis import *
NAMES = ["x","y","z","phi","theta","psi","aR","aL","g1","g2"]
NAMES = NAMES + ["d"+n for n in NAMES] + ["fR","fL"]
def modes(loop, k=5, per=None):
    P = loop.monodromy()
    w, V = np.linalg.eig(P)
    o = np.argsort(-np.abs(w))
    To = loop.ratio*loop.T
    for j in o[:k]:
        v = np.abs(V[:len(loop.keep), j]); v = v/max(v.max(),1e-300)
        nm = [NAMES[loop.keep[q]] for q in np.argsort(-v)[:5]]
        print(f"  |l|={abs(w[j]):.4f} f={abs(np.angle(w[j]))/(2*math.pi*To):.3f}Hz", nm)
def build(c, i=0, inner_only=False, tr=0.04, K=None):
    base = load_parameters()
    if K is None: K, d = design(c)
    ref, s, (Jx, Jr, Js), chk = steady_controller(c, base, i, K)
    act = Actuators(c.act.servo_tau, c.act.servo_vtau, tr)
    Ac, Bc = linearize_plant(point_params(base, i), PTS[f"{i}_x"], PTS[f"{i}_u"], PTS[f"{i}_d"], act)
    if inner_only:
        return Loop(Ac, Bc, maps_inner_only(Jx, Js), TS, 1, keep=INNER_ONLY_KEEP)
    return Loop(Ac, Bc, maps_cascade(Jx, Jr, Js, i), TS, RATIO)
if __name__ == "__main__":
    c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
    print("inner only"); modes(build(c, inner_only=True))
    print("cascade"); modes(build(c))
