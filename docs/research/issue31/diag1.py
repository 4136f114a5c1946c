from modes import *
fast = Actuators(0.01, 0.001, 0.002)
for name, c, tr in [
  ("fast actuators, actuated", Candidate("C", rotor="lag", design_model="actuated", epsilon=0.0, tau_m=0.002, act=fast, servo_model=fast), 0.002),
  ("fast actuators, chain", Candidate("A", rotor="lag", design_model="chain", tau_m=0.002, act=fast, servo_model=fast), 0.002),
  ("hw, rotor none ctrl, plant tr 2ms", Candidate("C", rotor="none", design_model="actuated", epsilon=0.05), 0.002),
]:
    try:
        lp = build(c, tr=tr); print(name, "rho", round(lp.rho(),4)); modes(lp, 2)
    except Exception as e: print(name, "failed", e)
