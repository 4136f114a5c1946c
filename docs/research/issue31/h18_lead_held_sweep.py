"""Issue 31, session 18 (lead): the held -x push's neighbourhood on the hardware vehicle: amplitude, direction, a vertical push added, the gyro chain + 10 ms."""
import copy, json, math
from tiltrotor._config import from_table
from tiltrotor.analysis.envelope import envelope_cases, position_error
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import Scenario, load_scenario
from tiltrotor.sim import run_closed_loop
hw = load_parameters("hardware")
base = next(c for c in envelope_cases(load_scenario("paper")) if c.name == "held -x 4 N").scenario.to_dict()
def fly(force, chain=False):
    d = copy.deepcopy(base)
    d["disturbance"] = [{"type": "step", "channel": ch, "start": 1.0, "amplitude": a, "ramp": 0.3}
                        for ch, a in zip("xyz", force) if a != 0.0]
    if chain:
        d["measurement"] = [{"group": "all", "delay_ms": 10.0},
                            {"group": "body_rates", "delay_ms": 10.0, "filter_order": 2, "filter_cutoff_hz": 40.0}]
    from tiltrotor.sim.closed_loop import LostControl
    try:
        r = run_closed_loop(from_table(Scenario, d), params=hw)
    except LostControl as exc:
        r = exc.results
    a = r.arrays
    return {"status": r.meta["status"], "max_error": round(float(position_error(a["x"], a["ref"]).max()), 3),
            "torque_hf": float("%.3g" % r.metrics["tilt_torque_hf_rms"])}
out = []
for f in (4.2, 4.4, 6.5, 7.0):
    out.append(("-x", f, False, fly((-f, 0.0, 0.0)))); print(out[-1], flush=True)
for ang in (135, 150, 165, 195, 210, 225):
    c, s = math.cos(math.radians(ang)), math.sin(math.radians(ang))
    out.append((f"{ang} deg", 4.0, False, fly((4 * c, 4 * s, 0.0)))); print(out[-1], flush=True)
for f in (4.0, 5.0):
    out.append(("-x chain", f, True, fly((-f, 0.0, 0.0), chain=True))); print(out[-1], flush=True)
for zf in (-2.0, 2.0):
    out.append(("-x 4 N + z", zf, False, fly((-4.0, 0.0, zf)))); print(out[-1], flush=True)
