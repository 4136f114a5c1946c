import numpy as np
import pytest

from tiltrotor import load_plant


@pytest.fixture(scope="session")
def plant():
    return load_plant()


@pytest.fixture(scope="session")
def trim(plant):
    return plant.trim()


def random_state(rng, scale_q=0.6, scale_dq=1.5):
    """A random, generic (non-singular Euler angles) state."""
    q = rng.uniform(-scale_q, scale_q, 10)
    q[0:3] = rng.uniform(-3, 3, 3)
    dq = rng.uniform(-scale_dq, scale_dq, 10)
    return q, dq


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def inner_design():
    from tiltrotor.control.config import load_controller_config
    from tiltrotor.control.inner import design_inner

    return design_inner(load_controller_config().inner)
