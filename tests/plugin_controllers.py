"""A user's controller factory for the campaign tests (importable by the Dask workers, which
inherit the tests' import path): the cascade with a PD outer loop on the planar error."""

import numpy as np

from tiltrotor.control.cascade import CascadeController
from tiltrotor.control.outer import AttitudeInversion


class PDOuter:
    """The README's user outer loop: a PD on the planar error, realised by eq. (13)."""

    def __init__(self, params, kp=1.5, kd=2.2):
        self.invert, self.m, self.kp, self.kd = AttitudeInversion(params), params.total_mass, kp, kd

    def reset(self):
        pass

    def step(self, x, planar, u):
        e, de = x[0:2] - planar[:, 0], x[10:12] - planar[:, 1]
        ups = self.m * (planar[:, 2] - self.kp * e - self.kd * de)  # desired planar force [N]
        phi, theta, _ = self.invert(ups, x, u)  # eq. (13)
        return np.array([phi, theta]), {"ups": ups}


def make_pd(params, design, config):
    return CascadeController(params, design, config, outer=PDOuter(params))


def make_broken(params, design, config):
    """Not a controller: the campaign records the conformance failure as a row."""
    return object()
