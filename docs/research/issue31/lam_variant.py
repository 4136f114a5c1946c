"""Variants of Lambda (the natural dynamics kept in the design model): inner loop alone at hover
and the held-force points, and the cascade (shipped outer, shaper 0.12 s box 20)."""
import sys, numpy as np
import analysis
from analysis import *
variant = sys.argv[1]
orig = analysis.natural_rows
def rows(c):
    L = orig(c)
    if variant == "velocity":      # only the servo velocity loop (-kv d3e) and the rotor lag
        L[2, 3] = L[3, 3] = 0.0
    if variant == "servo-only":    # no rotor lag term
        L[0, 4] = L[1, 4] = 0.0
    return L
analysis.natural_rows = rows
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=float(sys.argv[2]) if len(sys.argv) > 2 else 0.05)
pts = [0, 7, 8, 9, 11]
print("== inner only", variant)
evaluate(c, pts, inner_only=True, plant_rotor_taus=(0.05,))
analysis.SHAPER["H"] = shaper_fir(0.12, 20)
print("== cascade", variant)
evaluate(c, pts, plant_rotor_taus=(0.05,))
