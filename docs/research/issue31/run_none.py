"""Rotor lag unmodelled (the paper's thrust extension f'' = u_f, the servo kept): inner loop alone at hover."""
from analysis import *
for eps in (0.05,):
    c = Candidate("C-none", rotor="none", design_model="actuated", epsilon=eps)
    evaluate(c, [0], inner_only=True)
    c = Candidate("C-none bw z4 phi10", rotor="none", design_model="actuated", epsilon=eps, bandwidths=(4.0, 10.0, 20.0, 8.0))
    evaluate(c, [0], inner_only=True)
