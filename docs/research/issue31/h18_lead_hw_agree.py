"""Issue 31, session 18 (lead): the compiled and the Python loop on the hardware vehicle, with and without the servo dead band and encoder (15 s of the paper scenario)."""
import numpy as np
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim import run_closed_loop
for name, params in (("with dead band", load_parameters("hardware")),
                     ("without", load_parameters("hardware").replace(**{"actuators.tilt.deadband_deg": 0.0, "actuators.tilt.encoder_resolution_deg": 0.0}))):
    sc = load_scenario("paper").shortened(15.0)
    a = run_closed_loop(sc, params=params, loop="compiled"); b = run_closed_loop(sc, params=params, loop="python")
    d = np.abs(a["x"] - b["x"]).max(axis=1); t = a["t"]
    first = {tol: (float(t[np.argmax(d > tol)]) if (d > tol).any() else None) for tol in (1e-12, 1e-9, 1e-6)}
    print(name, "max", d.max(), "over 4 s", d[t <= 4.0].max(), "first exceed", first, flush=True)
