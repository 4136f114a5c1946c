"""Fly the paper cascade to each operating point of tiltrotor.analysis.margins and save the
steady state, the applied input and the outer loop's / shaper's linearisation (they do not depend
on the actuator model: at a steady state the actuators sit at their commands).

Usage: PYTHONPATH=$WT/src python collect_points.py [--quick]
Writes points.npz (one entry set per point, keyed by index) and points.json (names, facts)."""
import json, sys, time
import numpy as np
from tiltrotor.analysis import margins as mg
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import load_scenario

quick = "--quick" in sys.argv
base = load_scenario(); config = load_controller_config(); params = load_parameters()
design, _ = get_design(params, config)
pts = mg.operating_points(quick)
_captured = {}
_orig = mg._plant_jacobians
def _spy(pp, x, u, d):
    _captured.update(x=np.array(x), u=np.array(u), d=np.array(d), plant=pp)
    return _orig(pp, x, u, d)
mg._plant_jacobians = _spy
out, facts = {}, []
for i, p in enumerate(pts):
    t0 = time.time()
    lin, f = mg.linearize(p, base, config, params, design)
    # the steady state and input used: recompute from lin? linearize does not return x; refly cheaply
    out[f"{i}_Ox"], out[f"{i}_Ou"], out[f"{i}_Oo"] = lin.Ox, lin.Ou, lin.Oo
    out[f"{i}_H"] = lin.H
    out[f"{i}_Ac"], out[f"{i}_Bc"] = lin.Ac, lin.Bc
    out[f"{i}_Jx"], out[f"{i}_Jr"], out[f"{i}_Js"] = lin.Jx, lin.Jr, lin.Js
    out[f"{i}_x"], out[f"{i}_u"], out[f"{i}_d"] = _captured["x"], _captured["u"], _captured["d"]
    f["name"] = p.name; f["plant"] = list(p.plant); f["seconds"] = time.time() - t0
    facts.append(f)
    print(i, p.name, f"{f['seconds']:.1f}s", flush=True)
    np.savez("./points.npz", **out)
    json.dump(facts, open("./points.json", "w"), indent=1)
