"""h7 (cmdloop.py with an outer variant TAG, outer_TAG.npz, and a shaper): the cascade broken at the outer loop's attitude command (before the shaper): lifted over one
outer period, L(z) (2x2) from the command fed to the shaper to the command the outer loop
computes. Disk margin loop at a time there, and L at the outer Nyquist frequency."""
import math
import numpy as np
from modes import *
from hw import zoh
from analysis import maps_cascade
import sys, analysis, modes as md
TAG = sys.argv[1]; DUR, BOX = (float(v) for v in sys.argv[2].split(","))
PT = dict(np.load("./points.npz"))
if TAG != "shipped":
    PT.update({k: v for k, v in np.load(f"./outer_{TAG}.npz").items()})
analysis.PTS = PT; md.PTS = PT; PTS = PT
analysis.SHAPER["H"] = analysis.shaper_fir(DUR, int(BOX))

def command_loop(Ac, Bc, maps, nm_keep=None):
    nX = Ac.shape[0]
    Ad, Bd = zoh(Ac, Bc, TS)
    (Dy0, Dz0, Ey0, Ez0), (Dy1, Dz1, Ey1, Ez1) = maps
    nc = Dz0.shape[1]
    N = nX + nc
    Y = np.zeros((20, N)); Y[:, 0:20] = np.eye(20)
    ns = nc - (Ez0.shape[0] - 0)  # unused
    # locate the history block: rows of Ey0 equal to the outer command rows
    def closed(Dy, Dz, Ey, Ez):
        U = Dy @ Y; U[:, nX:] += Dz
        A = np.zeros((N, N)); A[nX:] = Ey @ Y; A[nX:, nX:] += Ez
        A[0:nX, 0:nX] += Ad; A[0:nX] += Bd @ U
        return A
    return closed, Y, N, nX

def lifted_cmd(c_or_paper, i=0):
    g = lambda k: PTS[f"{i}_{k}"]
    if c_or_paper == "paper":
        Ac, Bc, Jx, Jr, Js = g("Ac"), g("Bc"), g("Jx"), g("Jr"), g("Js")
    else:
        c = c_or_paper; K, d = design(c)
        ref, s0, (Jx, Jr, Js), chk = steady_controller(c, load_parameters(), i, K)
        Ac, Bc = linearize_plant(load_parameters(), g("x"), g("u"), g("d"), Actuators())
    maps = maps_cascade(Jx, Jr, Js, i)
    ns = Js.shape[1]; i_h = ns + 4
    closed, Y, N, nX = command_loop(Ac, Bc, maps)
    (Dy0, Dz0, Ey0, Ez0) = maps[0]
    # outer step with the command path into the history broken
    Ey0b, Ez0b = Ey0.copy(), Ez0.copy()
    Cout = np.zeros((2, N)); Cout[:, 0:20] = Ey0[i_h:i_h+2]; Cout[:, nX:] = Ez0[i_h:i_h+2]
    Cout = Cout.copy()
    Cout[:, 0:nX] = Cout[:, 0:nX] if nX == 20 else np.hstack([Ey0[i_h:i_h+2], np.zeros((2, nX-20))])
    Ey0b[i_h:i_h+2] = 0; Ez0b[i_h:i_h+2] = 0
    A0 = closed(Dy0, Dz0, Ey0b, Ez0b)
    B0 = np.zeros((N, 2)); B0[nX + i_h: nX + i_h + 2] = np.eye(2)
    A1 = closed(*maps[1])
    Phi = np.linalg.matrix_power(A1, RATIO - 1) @ A0
    Gam = np.linalg.matrix_power(A1, RATIO - 1) @ B0
    # output at the next outer step: Cout Z_{k+1}; L(z) = Cout (zI - Phi)^-1 Gam  (strictly proper)
    def L(z):
        return Cout @ np.linalg.solve(z * np.eye(N) - Phi, Gam)
    lifted_cmd.last = (Cout, Phi, Gam, N)
    return L, Phi
c = Candidate("C", rotor="lag", design_model="actuated", epsilon=0.05)
L, Phi = lifted_cmd(c)
print(TAG, DUR, BOX, "hw C: open loop (cmd broken) rho", round(float(np.abs(np.linalg.eigvals(Phi)).max()), 4))
print("  L(-1) =", np.round(L(-1.0), 3).tolist())
for th in (0.5, 1.0, 2.0, 2.6, 3.0):
    print(f"  L at {th/(2*math.pi*RATIO*TS):.2f} Hz:", np.round(np.diag(L(np.exp(1j*th))), 3))
NM = ['x','y','z','phi','th','psi','aR','aL','g1','g2']; NM = NM + ['d'+n for n in NM]
Cout, Phi, Gam, N = lifted_cmd.last
for ch in (0, 1):
    Z = np.linalg.solve(-np.eye(N) - Phi, Gam[:, ch])
    contrib = (Cout[ch] * Z).real
    top = np.argsort(-np.abs(contrib))[:8]
    nm = lambda j: NM[j] if j < 20 else (f"fact{j-20}" if j < 22 else f"ctrl{j-22}")
    print(f"  channel {ch} at z=-1: {contrib.sum():.3f}", [(nm(j), round(float(contrib[j]), 3)) for j in top])
