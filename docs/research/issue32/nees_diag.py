"""NEES diagnosis: which entries and which times are outside the bounds."""
import sys, json
sys.path.insert(0, str(__import__("pathlib").Path(__file__).parents[3] / "benchmarks"))
import numpy as np, scipy.stats
import estimation as B
from tiltrotor.model.layout import NX
from tiltrotor.model.estimation import NE
from tiltrotor.model.params import load_parameters
from tiltrotor.sim.closed_loop import run_closed_loop

class A: pass
args = A(); args.profile = sys.argv[1] if len(sys.argv) > 1 else "mocap-lab"
args.duration = float(sys.argv[2]) if len(sys.argv) > 2 else 50.0
args.outage = None; args.glitch = None; args.load_encoder = False
seed = int(sys.argv[3]) if len(sys.argv) > 3 else 0
sc = B.scenario(args, seed)
ekf = B.Recorded(sc.estimator, sc.sensors(), load_parameters(), 0.012)
res = run_closed_loop(sc, estimator=ekf)
x, xe = res["x"][:-1], res["x_estimate"][:-1]
n = min(len(ekf.states), x.shape[0])
err = xe[:n] - x[:n]
P = np.array(ekf.covariances[:n])[:, :NX, :NX]
nees = np.einsum("ki,ki->k", err, np.linalg.solve(P, err[..., None])[..., 0])
skip = int(2 / 0.012)
lo, hi = scipy.stats.chi2.ppf([0.025, 0.975], NX)
v = nees[skip:]
print("in", np.mean((v >= lo) & (v <= hi)), "below", np.mean(v < lo), "above", np.mean(v > hi), "mean", v.mean())
z2 = err[skip:] ** 2 / np.einsum("kii->ki", P)[skip:]
names = "x y z phi th psi a1 a2 g1 g2".split()
names = names + ["d" + s for s in names]
for i, nm in enumerate(names):
    print(f"{nm:5s} mean z2 {z2[:, i].mean():8.3f}  rms err {np.sqrt((err[skip:, i]**2).mean()):.2e} rms sd {np.sqrt(np.einsum('kii->ki', P)[skip:, i].mean()):.2e}")
t = np.arange(n) * 0.012
for a in range(0, int(args.duration), 5):
    m = (t >= max(a, 2)) & (t < a + 5)
    w = nees[m]
    print(f"t {a:2d}-{a+5:2d}: in {np.mean((w>=lo)&(w<=hi)):.2f} below {np.mean(w<lo):.2f} above {np.mean(w>hi):.2f} mean {w.mean():.1f}")
np.savez("nees_%s_%d.npz" % (args.profile, seed), err=err, P=P, nees=nees)
