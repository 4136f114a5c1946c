import analysis
from modes import *
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
for dur, box in ((0.12, 10), (0.12, 20)):
    analysis.SHAPER["H"] = analysis.shaper_fir(dur, box)
    for i in (0, 7, 11):
        lp = build(c, i=i, tr=0.05)
        r = lp.rho()
        print(dur, box, FACTS[i]["name"], "rho", round(r, 4))
        modes(lp, 2)
        if r < 1:
            for ch in (0, 2):
                d = lp.disk(ch); print("   disk ch", ch, round(d["gain_db"], 2), "dB at", round(d["w"] / (2 * np.pi), 3), "Hz")
