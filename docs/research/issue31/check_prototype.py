"""The prototype in src (control/servo_inner_model.py + control/lmi/actuated.py) in place of the
research controller (ctrl.py + analysis.design): the same margins (inner loop alone, hover)."""
import numpy as np, casadi as ca
import analysis
from analysis import *
from tiltrotor.control.servo_inner_model import ServoActuatorModel, ServoInnerModel
from tiltrotor.control.lmi.actuated import design_actuated_inner
base = load_parameters()
act = ServoActuatorModel(kp=20.0, kv=200.0, rotor_tau=0.04)
mdl = ServoInnerModel(base, act)
d = design_actuated_inner(mdl.natural_dynamics(), TS, (4.0, 20.0, 20.0, 8.0), (1.0, 4.0, 8.0, 8.0, 4.0), 9.0, 0.05, np.exp(-TS))
print("certificate ok", d.lmi.certificate_ok)
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
K_research, _ = design(c)
print("K equal to research:", np.abs(d.K - K_research).max())
F = mdl.controller_function(TS)
xs, rs, ss = ca.SX.sym("x", 20), ca.SX.sym("r", 20), ca.SX.sym("s", 8)
u, sn, e = F(xs, rs, ss, ca.DM(d.K))
out = ca.vertcat(u, sn)
J = ca.Function("J", [xs, rs, ss], [out, ca.jacobian(out, xs), ca.jacobian(out, rs), ca.jacobian(out, ss)])
x = PTS["0_x"]; s = mdl.steady_state(PTS["0_u"][0:2])
_, _, href = controller_jacobians(c, base, None, K_research)
ref, s_r, (Jx_r, Jr_r, Js_r), chk = steady_controller(c, base, 0, K_research)
o, Jx, Jr, Js = (np.array(v) for v in J(x, ref, s_r))
print("u at the fixed point", o.ravel()[0:4], "trim", PTS["0_u"][0:2], x[6:8])
print("Jacobians equal to research:", np.abs(Jx - Jx_r).max(), np.abs(Js - Js_r).max(), np.abs(Jr - Jr_r).max())
for tr in (0.03, 0.05):
    Ac, Bc = linearize_plant(base, x, PTS["0_u"], PTS["0_d"], Actuators(0.05, 0.005, tr))
    lp = Loop(Ac, Bc, maps_inner_only(Jx, Js), TS, 1, keep=INNER_ONLY_KEEP)
    print(tr, "inner-only delay margin", lp.delay_margin(), {k: round(lp.disk(k)["gain_db"], 2) for k in range(4)})
