"""Paper vehicle, shipped cascade but inner decoupling = "reaction" (locked attitude outputs):
does the locked output alone destabilise the cascade at hover?"""
import dataclasses
from tiltrotor.analysis import margins as mg
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import load_scenario
base = load_scenario(); params = load_parameters()
config = load_controller_config()
for dec in ("coupled", "reaction"):
    cfg = dataclasses.replace(config, inner=dataclasses.replace(config.inner, decoupling=dec))
    design, _ = get_design(params, cfg)
    lin, f = mg.linearize(mg.OperatingPoint("hover"), base, cfg, params, design)
    print(dec, "rho", lin.spectral_radius(), "lost:", f["lost"][:60])
    for m in lin.modes(3): print("   ", m)
