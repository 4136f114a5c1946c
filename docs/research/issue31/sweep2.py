import itertools, sys
from modes import *
def nyq(loop):
    P = loop.monodromy(); w = np.linalg.eigvals(P)
    return round(float(np.abs(w).max()), 4)
base = dict(rotor="lag", design_model="actuated", epsilon=0.05)
variants = [
  ("shipped weights", {}),
  ("sw 1,4,8,8,0.5", dict(state_weights=(1,4,8,8,0.5))),
  ("sw 1,4,8,1,0.1", dict(state_weights=(1,4,8,1,0.1))),
  ("sw 1,8,8,2,0.5", dict(state_weights=(1,8,8,2,0.5))),
  ("rho 100", dict(rho=100.0)),
  ("rho 4", dict(rho=4.0)),
  ("eps 0", dict(epsilon=0.0)),
  ("bw th 12 psi 8", dict(bandwidths=(4,20,12,8))),
  ("bw phi 12", dict(bandwidths=(4,12,20,8))),
  ("bw th 30", dict(bandwidths=(4,20,30,8))),
  ("bw z 8", dict(bandwidths=(8,20,20,8))),
  ("bw psi 4", dict(bandwidths=(4,20,20,4))),
]
for name, kw in variants:
    c = Candidate("C", **(base | kw))
    try:
        lp = build(c); print(f"{name:20s} cascade rho {nyq(lp)}", flush=True); modes(lp, 1)
    except Exception as e:
        print(name, "failed", type(e).__name__, str(e)[:120])
