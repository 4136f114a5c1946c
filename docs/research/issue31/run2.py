import sys, time
from analysis import *
t0=time.time()
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
rows = evaluate(c, [0], inner_only=False, groups=True)
print(rows[0]["ss_check"])
print(time.time()-t0)
