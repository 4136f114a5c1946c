"""Issue 31 follow-up (h18): the tilt-command content of an envelope case, by band. The envelope's
servo criterion (``held_torque_hf_rms``, tiltrotor.sim.criteria.high_frequency_rms) takes the
content above 5 Hz up to the Nyquist frequency of the inner period; a 6 ms inner period sees up to
83 Hz where a 12 ms one sees 41.7 Hz. Prints the rms in 5-41.7 Hz and above, the largest lines
and the flight's max error.

usage: h18_hf.py 'JSON overrides' 'case name' [seconds]
"""

import dataclasses
import json
import sys

import numpy as np
import scipy.fft
from h16_candidate import candidate_file

from tiltrotor.analysis.envelope import envelope_cases, position_error
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import layout, load_parameters
from tiltrotor.scenario.scenario import load_scenario
from tiltrotor.sim import run_closed_loop


def band_rms(s, dt, lo, hi):
    s = s - s.mean(axis=0)
    F = scipy.fft.rfft(s, axis=0)
    f = np.fft.rfftfreq(s.shape[0], dt)
    F[(f < lo) | (f >= hi)] = 0.0
    return np.sqrt(np.mean(scipy.fft.irfft(F, s.shape[0], axis=0) ** 2, axis=0)).max()


overrides, name = json.loads(sys.argv[1]), sys.argv[2]
params = load_parameters("hardware")
config = load_controller_config(candidate_file("h18_hf", overrides))
design, _ = get_design(params, config)
case = next(c for c in envelope_cases(load_scenario("paper")) if c.name == name)
if len(sys.argv) > 3:
    sim = dataclasses.replace(case.scenario.simulation, duration=float(sys.argv[3]))
    case = dataclasses.replace(case, scenario=dataclasses.replace(case.scenario, simulation=sim))
res = run_closed_loop(case.scenario, config, params, design=design)
a = res.arrays
dt = float(a["t"][1] - a["t"][0])
u = a["u"][:-1, layout.TILT_TORQUE]
s = u - u.mean(axis=0)
F = np.abs(scipy.fft.rfft(s, axis=0)).max(axis=1)
f = np.fft.rfftfreq(s.shape[0], dt)
top = np.argsort(-F * (f >= 5.0))[:5]
print(
    json.dumps(
        {
            "case": name,
            "Ts": dt,
            "max_error": round(float(position_error(a["x"], a["ref"]).max()), 3),
            "hf_rms_metric": res.meta["metrics"]["tilt_torque_hf_rms"],
            "rms_5_41.7Hz": band_rms(u, dt, 5.0, 41.67),
            "rms_above_41.7Hz": band_rms(u, dt, 41.67, np.inf),
            "rms_5_20Hz": band_rms(u, dt, 5.0, 20.0),
            "lines_Hz": [round(float(f[i]), 2) for i in top],
        }
    )
)
