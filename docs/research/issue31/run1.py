import sys, time
from analysis import *
t0=time.time()
cands = {
 "A-chain-lag": Candidate("A", rotor="lag", design_model="chain"),
 "C-act-lag": Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05),
}
for n, c in cands.items():
    print("==", n)
    try:
        evaluate(c, [0], inner_only=True)
    except Exception as e:
        print("failed", type(e).__name__, e)
print(time.time()-t0)
