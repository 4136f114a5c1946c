"""Outer-loop Jacobians at the operating points for a modified outer configuration (the paper
vehicle flown to each steady state with it).  usage: outer_variant.py TAG key=value ... [--points 0,7]
keys: outer.<field> or inner.<field> (floats or lists); writes outer_TAG.npz."""
import dataclasses, json, sys, time
import numpy as np
from tiltrotor.analysis import margins as mg
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import load_scenario
tag = sys.argv[1]
pts_sel = None
cfg = load_controller_config()
for a in sys.argv[2:]:
    if a.startswith("--points="):
        pts_sel = [int(p) for p in a.split("=")[1].split(",")]; continue
    k, v = a.split("=")
    sect, field = k.split(".")
    val = json.loads(v)
    sub = getattr(cfg, sect)
    old = getattr(sub, field)
    if isinstance(old, tuple): val = tuple(val)
    cfg = dataclasses.replace(cfg, **{sect: dataclasses.replace(sub, **{field: val})})
base = load_scenario(); params = load_parameters()
t0 = time.time()
design, _ = get_design(params, cfg)
print("design", time.time() - t0, flush=True)
pts = mg.operating_points()
out = {}
for i, p in enumerate(pts):
    if pts_sel is not None and i not in pts_sel: continue
    lin, f = mg.linearize(p, base, cfg, params, design)
    out[f"{i}_Ox"], out[f"{i}_Ou"], out[f"{i}_Oo"], out[f"{i}_H"] = lin.Ox, lin.Ou, lin.Oo, lin.H
    out[f"{i}_rho_paper"] = lin.spectral_radius()
    print(i, p.name, "paper-vehicle rho", round(lin.spectral_radius(), 4), f["lost"][:50], flush=True)
np.savez(f"./outer_{tag}.npz", **out)
