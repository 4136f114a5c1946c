"""The EKF's generated algebra (tiltrotor.model.estimation) against the textbook forms
evaluated in numpy at random states: the products it computes once per symmetric pair, the
gain it reuses and the acceleration's Jacobian it shares between the prediction and the
updates are, with that Jacobian exact, the same numbers to rounding as CasADi's Jacobians of
the model itself."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tiltrotor.model.dynamics import NP, NU, pack_parameters
from tiltrotor.model.estimation import (
    MEASUREMENTS,
    NE,
    _forces,
    _measurement,
    _xdot,
    predict_function,
    update_function,
)
from tiltrotor.model.layout import NX
from tiltrotor.model.plant import load_plant

P_PLANT = pack_parameters(load_plant().params)
TS = 0.012


def _state(rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random state near the trim, a random SPD covariance and an input near the trim's."""
    trim = load_plant().trim()
    xe = np.zeros(NE)
    xe[:NX] = trim.x + 0.05 * rng.standard_normal(NX)
    xe[NX:] = 0.1 * rng.standard_normal(NE - NX)
    A = rng.standard_normal((NE, NE))
    return xe, A @ A.T / NE + 1e-3 * np.eye(NE), trim.u * (1 + 0.05 * rng.standard_normal(NU))


def _jacobian(kind: str) -> ca.Function:
    xe, u, p, tau = ca.SX.sym("xe", NE), ca.SX.sym("u", NU), ca.SX.sym("p", NP), ca.SX.sym("t")
    h = _measurement(kind, xe, u, p, tau)
    return ca.Function("h", [xe, u, p, tau], [h, ca.jacobian(h, xe)])


@pytest.mark.parametrize("kind", sorted(MEASUREMENTS))
def test_the_update_is_the_joseph_form_at_random_states(kind):
    rng = np.random.default_rng(sorted(MEASUREMENTS).index(kind))
    m = MEASUREMENTS[kind].size
    for _ in range(3):
        xe, Pm, u = _state(rng)
        tau = 0.01 * rng.random()
        h, H = (np.asarray(v) for v in _jacobian(kind)(xe, u, P_PLANT, tau))
        y = h.ravel() + 0.1 * rng.standard_normal(m)  # small: no angle wraps
        r = 1e-2 * (1 + rng.random(m))
        J = predict_function(1)(xe, Pm, u, P_PLANT, 0.0, np.zeros(NE), 0.0)[
            2
        ]  # exact: H the model's
        xn, Pn, nu, nis = (
            np.asarray(v) for v in update_function(kind)(xe, Pm, y, r, u, P_PLANT, tau, J)
        )
        S = H @ Pm @ H.T + np.diag(r)
        K = Pm @ H.T @ np.linalg.inv(S)
        IKH = np.eye(NE) - K @ H
        joseph = IKH @ Pm @ IKH.T + K @ np.diag(r) @ K.T
        innovation = y - h.ravel()
        np.testing.assert_allclose(nu.ravel(), innovation, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(nis.item(), innovation @ np.linalg.solve(S, innovation), 1e-9)
        np.testing.assert_allclose(xn.ravel(), xe + K @ innovation, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(Pn, joseph, rtol=1e-9, atol=1e-9 * np.abs(Pm).max())
        assert np.array_equal(Pn, Pn.T)


def test_the_covariance_prediction_is_f_p_f_transposed_at_random_states():
    rng = np.random.default_rng(7)
    z, u, p = ca.SX.sym("z", NE), ca.SX.sym("u", NU), ca.SX.sym("p", NP)
    rate = ca.vertcat(_xdot()(z[:NX], u, _forces(z), p), ca.SX.zeros(NE - NX))
    jac = ca.Function("A", [z, u, p], [ca.jacobian(rate, z)])
    for substeps in (1, 2):
        xe, Pm, u0 = _state(rng)
        q = 1e-4 * (1 + rng.random(NE))
        out = predict_function(substeps)(xe, Pm, u0, P_PLANT, TS, q, substeps * TS)
        _, Pn, J = (np.asarray(v) for v in out)
        A = np.asarray(jac(xe, u0, P_PLANT))
        AT = A * substeps * TS
        F = np.eye(NE) + AT + AT @ AT / 2 + AT @ AT @ AT / 6
        expected = F @ Pm @ F.T + np.diag(q) * substeps * TS
        np.testing.assert_allclose(Pn, expected, rtol=1e-9, atol=1e-9 * np.abs(Pm).max())
        assert np.array_equal(Pn, Pn.T)
        # the acceleration's Jacobian it hands the updates: the model's at the start
        acceleration = A[NX // 2 : NX // 2 + 3]
        assert np.abs(acceleration).max() > 1.0  # the test can see a wrong row
        np.testing.assert_allclose(J, acceleration, rtol=1e-9, atol=1e-12)
        # over no time (the start's J): the state and covariance as they are
        x0, P0, J0 = (
            np.asarray(v) for v in predict_function(substeps)(xe, Pm, u0, P_PLANT, 0, q, 0)
        )
        assert np.array_equal(x0.ravel(), xe) and np.array_equal(P0, Pm)
        np.testing.assert_allclose(J0, acceleration, rtol=1e-9, atol=1e-12)
