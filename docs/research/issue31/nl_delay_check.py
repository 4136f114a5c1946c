"""Independent check of one delay margin: the NONLINEAR hardware plant (hw.plant_function, RK4 at
1 ms) with the nonlinear candidate controller (ctrl.py, every 12 ms, ZOH), the measurement
delayed by a 1 ms-resolution buffer, inner loop alone at hover (constant references), from a
small perturbation. Compares the growth of the error with the linear margin (analysis.py)."""
import sys
import numpy as np
from analysis import *
from hw import plant_function, act_vec
from tiltrotor.model.dynamics import pack_parameters
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
K, d = design(c)
base = load_parameters()
ref, s, _, _ = steady_controller(c, base, 0, K)
mdl = HWInnerModel(base, c.servo_model.kp, c.servo_model.kv, c.rotor, c.tau_m)
F = mdl.step_function(TS)
Fx, _ = plant_function()
p = pack_parameters(base)
tr = float(sys.argv[1]) if len(sys.argv) > 1 else 0.05
act = act_vec(Actuators(0.05, 0.005, tr))
x0 = PTS["0_x"]; u0 = PTS["0_u"]
d6 = np.zeros(6)
def run(delay_ms, T_end=6.0, h=0.001):
    X = np.concatenate([x0, u0[0:2]]).copy()
    X[4] += 0.002; X[3] += 0.002  # small attitude perturbation
    buf = [X[:20].copy()] * (delay_ms + 1)
    s_ = s.copy(); u = np.concatenate([u0[0:2], x0[6:8]])
    n_sub = int(round(TS / h)); out = []
    for k in range(int(T_end / TS)):
        y = buf[-1 - delay_ms]
        uo, sn, *_ = F(y, ref, s_, K)
        u = np.array(uo).ravel(); s_ = np.array(sn).ravel()
        for _ in range(n_sub):
            f = lambda Z: np.array(Fx(Z, u, d6, p, act)).ravel()
            k1 = f(X); k2 = f(X + h/2*k1); k3 = f(X + h/2*k2); k4 = f(X + h*k3)
            X = X + h/6*(k1 + 2*k2 + 2*k3 + k4)
            buf.append(X[:20].copy()); buf = buf[-(delay_ms + 2):]
        out.append(np.abs(X[[3, 4, 5, 6, 7]] - x0[[3, 4, 5, 6, 7]]).max())
    out = np.array(out)
    return out[len(out)//2:].max(), out[-40:].max()
for dm in [int(a) for a in sys.argv[2:]]:
    mid, last = run(dm)
    print(f"tau_r {tr*1e3:.0f} ms, delay {dm} ms: max |attitude/tilt error| 3-6 s {mid:.2e}, last 0.5 s {last:.2e}", flush=True)
