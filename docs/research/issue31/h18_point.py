"""Issue 31 follow-up (h18): one operating point's margins in detail for a candidate (every loop's
disk and delay margin, the sensor delay margin, per rotor-lag case, the slowest modes).

usage: h18_point.py 'JSON overrides' 'point name' (over params/hardware-controller.toml, as
h16_candidate.py)
"""

import json
import sys

from h16_candidate import candidate_file
from threadpoolctl import threadpool_limits

from tiltrotor.analysis.margins import linearizations, margins_at
from tiltrotor.analysis.steady_state import operating_points
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
from tiltrotor.scenario.scenario import load_scenario

overrides, name = json.loads(sys.argv[1]), sys.argv[2]
params = load_parameters("hardware")
config = load_controller_config(candidate_file("h18_point", overrides))
design, _ = get_design(params, config)
point = next(p for p in operating_points() if p.name == name)
with threadpool_limits(limits=1, user_api="blas"):
    lins, facts = linearizations(point, load_scenario("paper"), config, params, design)
    for label, lin in zip(facts["plant_cases"], lins, strict=True):
        m = margins_at(lin)
        loops = {
            k: [
                round(v["gain_db"], 2),
                round(v["phase_deg"], 1),
                round(1e3 * v["delay_margin"], 1),
                round(v["frequency"] / (2 * 3.141592653589793), 2),
            ]
            for k, v in m["loops"].items()
        }
        print(
            label,
            "rho",
            round(m["spectral_radius"], 4),
            "sensor delay [ms]",
            round(1e3 * m["sensor_delay_margin"], 1),
            "loops [dB, deg, delay ms, disk freq Hz]",
            loops,
        )
        print("  modes", [(round(a, 3), round(f, 2), n[:3]) for a, f, n in m["slowest_modes"]])
