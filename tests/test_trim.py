import json
import subprocess
import sys

import numpy as np

from tiltrotor.model import TRIM_KEYS


def test_trim_residual_and_paper_values(plant, trim):
    assert trim.residual < 1e-10
    res = plant.gravity(trim.q) - plant.input_matrix(trim.q) @ trim.u
    assert np.abs(res).max() < 1e-10
    g = trim.as_dict()
    assert abs(g["gamma_1"] - 0.000154) < 2e-6
    assert abs(g["gamma_2"] - 0.0411) / 0.0411 < 0.01
    assert 0 < g["f_R"] < 15 and 0 < g["f_L"] < 15
    # The vertical component of the thrust (canted by beta, tilted by alpha) balances the weight.
    fz = plant.input_matrix(trim.q)[2, :2] @ trim.u[:2]
    assert abs(fz - plant.params.total_mass * plant.params.g_z) < 1e-9


def test_trim_stays_at_rest(plant, trim):
    sim = plant.simulator()
    x = trim.x
    for _ in range(int(2.0 / 0.012)):
        x = sim.step(x, trim.u, np.zeros(3), T=0.012)
    assert np.abs(x - trim.x).max() < 1e-9


def test_trim_at_yaw_is_the_same_equilibrium(plant, trim):
    t2 = plant.trim(psi=0.7)
    np.testing.assert_allclose(t2.u, trim.u, atol=1e-9)
    np.testing.assert_allclose(np.delete(t2.q, 5), np.delete(trim.q, 5), atol=1e-9)


def test_trim_cli_json():
    out = subprocess.run(
        [sys.executable, "-m", "tiltrotor.cli", "trim", "--json"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    data = json.loads(out)
    assert list(data) == list(TRIM_KEYS)
    assert abs(data["gamma_1"] - 0.000154) < 2e-6
