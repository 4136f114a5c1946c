"""Candidate C with the shipped pole region epsilon = 0.5 and with 0: inner loop alone at hover."""
from analysis import *
for eps in (0.5, 0.0):
    print("epsilon", eps)
    try:
        evaluate(Candidate("C", rotor="lag", design_model="actuated", epsilon=eps), [0], inner_only=True)
    except Exception as e:
        print("  failed:", type(e).__name__, str(e)[:150])
