"""Candidate C, inner loop alone (outer open), every operating point."""
from analysis import *
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
evaluate(c, list(range(18)), inner_only=True)
