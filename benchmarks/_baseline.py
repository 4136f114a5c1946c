"""A baseline source tree timed in the same run as this one: a child process imports the
package from ``--baseline SRC`` (e.g. ``/work/main/src``, or a worktree of an older commit),
prepares once, and flies on request, so that the two alternate on the same machine load.

The child speaks one JSON line per request on stdout; what it runs is the public API
(``run_closed_loop``), which every revision has (``load_scenario`` in
``tiltrotor.scenario`` or, before that package, ``tiltrotor.sim``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

_CHILD = r"""
import json, sys
import numpy as np
from tiltrotor.control.config import load_controller_config
from tiltrotor.control.design import get_design
from tiltrotor.model import load_parameters
try:
    from tiltrotor.scenario.scenario import load_scenario
except ImportError:  # a tree from before the scenario package (issue 33's 17c633b)
    from tiltrotor.sim.scenario import load_scenario
from tiltrotor.sim.closed_loop import run_closed_loop
scenario, params, config = load_scenario(), load_parameters(), load_controller_config()
design, _ = get_design(params, config)
run_closed_loop(scenario.shortened(1.0), config, params, design=design, loop="compiled")
print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    r = run_closed_loop(scenario, config, params, design=design, loop="compiled")
    t = np.asarray(r["t_outer"], dtype=float) * 1e6
    print(json.dumps({
        "real_time_factor": r.meta["timing"]["real_time_factor"],
        "outer_step_us_median": float(np.median(t)),
        "outer_step_us_p99": float(np.percentile(t, 99)),
        "x": np.asarray(r["x"]).tolist(),
    }), flush=True)
"""


class Baseline:
    """The compiled closed loop of the source tree ``src`` in a child process.

    Parameters
    ----------
    src : str
        A directory holding the ``tiltrotor`` package of the baseline.
    """

    def __init__(self, src: str):
        env = {**os.environ, "PYTHONPATH": os.path.abspath(src)}
        self.src = os.path.abspath(src)
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _CHILD],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            text=True,
        )
        self._read()  # designed, compiled and warmed up

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the baseline at {self.src} stopped (see its stderr)")
        return json.loads(line)

    def fly(self) -> dict:
        """One paper-scenario flight of the baseline: its real-time factor, outer-step median
        and p99 [us] and its states ``x`` (n + 1, 20)."""
        self.proc.stdin.write("fly\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()
