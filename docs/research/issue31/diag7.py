import analysis
from modes import *
analysis.SHAPER["H"] = analysis.shaper_fir(0.12, 10)
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
lp = build(c)
for tau in (0.006, 0.008, 0.010):
    P = lp.monodromy(meas_delay=tau); w, V = np.linalg.eig(P); j = np.argmax(np.abs(w))
    print(tau, abs(w[j]), abs(np.angle(w[j]))/(2*np.pi*0.12), "Hz")
# paper cascade, the same
g = lambda k: PTS[f"0_{k}"]
analysis.SHAPER.clear()
pl = Loop(g("Ac"), g("Bc"), maps_cascade(g("Jx"), g("Jr"), g("Js"), 0), TS, RATIO)
for tau in (0.002, 0.003):
    P = pl.monodromy(meas_delay=tau); w = np.linalg.eigvals(P); j = np.argmax(np.abs(w))
    print("paper", tau, abs(w[j]), abs(np.angle(w[j]))/(2*np.pi*0.12), "Hz")
