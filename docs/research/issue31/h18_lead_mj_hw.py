"""Issue 31, session 18 (lead): the hardware vehicle (physical forces) flown by its controller on our plant and on MuJoCo, with and without the dead band."""
import dataclasses, numpy as np, time
from tiltrotor.model import load_parameters
from tiltrotor.sim import load_scenario, run_closed_loop
hw = load_parameters("hardware")
phys = hw.replace(**{"forces.model": "physical"})
smooth = {"actuators.tilt.deadband_deg": 0.0, "actuators.tilt.encoder_resolution_deg": 0.0}
for label, p in (("hardware, physical, no dead band", phys.replace(**smooth)), ("hardware, physical", phys)):
    sc = load_scenario("paper")
    t0 = time.time(); a = run_closed_loop(sc, params=p)
    mj = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, engine="mujoco"))
    t1 = time.time(); b = run_closed_loop(mj, params=p); t2 = time.time()
    d = np.abs(a["x"] - b["x"]).max()
    print(label, a.meta["status"], b.meta["status"], "max |dx|", d, "rms_xy", a.metrics["rms_xy"], b.metrics["rms_xy"], f"{t1-t0:.1f}s {t2-t1:.1f}s", flush=True)
