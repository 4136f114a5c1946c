"""Our PRS tightening against ampyc's (ETH Zurich, MIT licence), issue 34.

ampyc 0.0.3's ``compute_prs`` (``ampyc.utils.set_computation``, the tightening its
``IndirectFeedbackSMPC`` is given) on its own linear example (``SMPCParams``: the inverted
pendulum at dt = 0.1 s, Gaussian noise of covariance 5e-4 I, chance level p): the chi-square PRS
of the error i steps after e_0 = 0 under its tube gain. Ours (:mod:`tiltrotor.control.prs`)
must give the same tightening of every state and input row at every step.

ampyc depends on jupyter and PyQt6, which its PRS never imports: ``make test`` installs it with
``pip install --no-deps ampyc==0.0.3 polytope==0.2.5`` (5.6 s here); without it this module skips.
"""

import numpy as np
import pytest

from tiltrotor.control.prs import error_second_moments, quantile_factor, row_tightening


@pytest.fixture(scope="module")
def ampyc_sets():
    """ampyc's set computations, imported by the one worker that runs these tests (its
    imports are 4 s, which every xdist worker paid at collection)."""
    return pytest.importorskip("ampyc.utils.set_computation")


@pytest.mark.parametrize("level", [0.8, 0.9, 0.99])
def test_our_prs_tightening_is_ampycs_on_its_own_example(level, ampyc_sets):
    from ampyc.params import SMPCParams
    from ampyc.systems import LinearSystem

    params = SMPCParams()
    system = LinearSystem(params.sys)
    N = params.ctrl.N
    x_tight, u_tight, _, p_tilde, _, K = ampyc_sets.compute_prs(system, level, N)
    A_K = system.A + system.B @ K
    sigma = error_second_moments(A_K, system.noise_generator.cov, N)
    c = quantile_factor(level, "chi2", system.n)
    assert c**2 == pytest.approx(p_tilde, rel=1e-12)
    ours_x = np.column_stack([row_tightening(system.X.A, s, c) for s in sigma])
    ours_u = np.column_stack([row_tightening(system.U.A @ K, s, c) for s in sigma])
    np.testing.assert_allclose(ours_x, x_tight, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(ours_u, u_tight, rtol=1e-8, atol=1e-12)
    assert np.all(x_tight[:, 1:] > 0)  # the comparison is not of zeros
