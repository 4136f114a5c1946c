from modes import *
i=0; g=lambda k: PTS[f"{i}_{k}"]
def nyq(loop, label):
    P = loop.monodromy(); w, V = np.linalg.eig(P)
    sel = np.flatnonzero((np.abs(np.angle(w)) > 0.9*np.pi))
    o = sel[np.argsort(-np.abs(w[sel]))][:3]
    print(label, [round(abs(w[j]),4) for j in o])
paper = Loop(g("Ac"), g("Bc"), maps_cascade(g("Jx"), g("Jr"), g("Js"), i), TS, RATIO)
nyq(paper, "paper: modes near the outer Nyquist")
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
nyq(build(c), "hw C")
