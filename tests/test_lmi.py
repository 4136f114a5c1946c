"""Tests of the LMI designs in :mod:`tiltrotor.control.lmi`.

Inner loop: the 20-state PID-chain error model of Sec. 5.1 (4 outputs z, phi, theta, psi; per output
[int e, e, de, d2e, d3e]; ZOH at T_si = 12 ms) with the default weights.

Outer loop: a representative 10-state model built here (the project's own plant model is
maintained elsewhere and not used, so that these tests are independent of it):

* generalized coordinates q = [x, y, gamma1, gamma2]; the vehicle is a point mass
  m_v = m1 + m2 + m3 = 1.98195 kg (paper values), the load m4 = 0.09 kg hangs on a rope of
  l = 1 m, load inertia I4 = 2.645e-6 kg m^2, friction mu = 0.005 N m s/rad on the load angles;
* load position relative to the vehicle R_y(gamma2) R_x(gamma1) [0, 0, -l]
  = l [-sin g2 cos g1, sin g1, -cos g1 cos g2] (docs/design-notes.md convention), hence
  M(gamma) = diag(m_v, m_v, I4, I4) + m4 J' J with J the load-velocity Jacobian; at gamma = 0 this
  is the linearized cart-pendulum M_q = [[m, 0, 0, -m4 l], [0, m, m4 l, 0], [0, m4 l, m4 l^2, 0],
  [-m4 l, 0, 0, m4 l^2]] (m = m_v + m4), gravity stiffness m4 g l on the load angles;
* the inputs Upsilon act on the x and y rows (eq. 14);
* linearization at the hover trim gamma_eq = (0.000154, 0.0411) along a reference with
  acceleration zeta (the scheduling vector of Sec. 4.2): the only zeta-dependent term is
  -M^-1 (dM/dgamma_j) qdd_tr in the gamma columns. Vertices zeta in {+-1}^2 in the order of
  outer_model.VERTICES. In this simplified model that term gives a vertex spread of ~1e-2 in A_d; the
  project's full model gives ~4e-5, so the zeta-dependent part is rescaled to a 4e-5 spread
  (maximum absolute entry difference between vertex matrices of A_d); the physical 1e-2 spread is
  tested too;
* integral states of the x and y errors, Euler discretization at T_so = 0.12 s (eqs. 16-17);
* Q, R of Sec. 6: Q = diag(1/4, 1/4, 5/(pi/2)^2, 5/(pi/2)^2, 1/4, 1/4, 1/(3 pi)^2, 1/(3 pi)^2,
  10, 10), R = diag(1/13^2, 1/15^2).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal as ssig

from tiltrotor.control import lmi
from tiltrotor.control.outer_model import VERTICES, euler_with_integrators, vertex_weights

TS_IN = 0.012
TS_OUT = 0.12

# ---------------------------------------------------------------------------------------------
# representative outer-loop model
# ---------------------------------------------------------------------------------------------

M_V = 1.70249 + 2 * 0.13973
M4 = 0.090
ROPE = 1.0
G = 9.81
MU = 0.005
I4 = 2.645e-6
GAMMA_EQ = (0.000154, 0.0411)

Q_PAPER = np.diag(
    [
        1 / 4,
        1 / 4,
        5 / (np.pi / 2) ** 2,
        5 / (np.pi / 2) ** 2,
        1 / 4,
        1 / 4,
        1 / (3 * np.pi) ** 2,
        1 / (3 * np.pi) ** 2,
        10.0,
        10.0,
    ]
)
R_PAPER = np.diag([1 / 13**2, 1 / 15**2])


def _mass_matrix(g1: float, g2: float) -> np.ndarray:
    s1, c1, s2, c2 = np.sin(g1), np.cos(g1), np.sin(g2), np.cos(g2)
    # d(load position)/dq for q = [x, y, g1, g2] (load position l[-s2 c1, s1, -c1 c2])
    J = np.array(
        [
            [1.0, 0.0, ROPE * s2 * s1, -ROPE * c2 * c1],
            [0.0, 1.0, ROPE * c1, 0.0],
            [0.0, 0.0, ROPE * s1 * c2, ROPE * c1 * s2],
        ]
    )
    return np.diag([M_V, M_V, I4, I4]) + M4 * J.T @ J


def cart_pendulum_continuous(gamma=GAMMA_EQ, accel=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Linearized planar model (8 states [q, dq], 2 inputs) at the trim along acceleration."""
    g1, g2 = gamma
    M0 = _mass_matrix(g1, g2)
    Minv = np.linalg.inv(M0)
    # Hessian of U = -m4 g l cos g1 cos g2 with respect to the load angles
    Kq = np.zeros((4, 4))
    Kq[2, 2] = Kq[3, 3] = M4 * G * ROPE * np.cos(g1) * np.cos(g2)
    Kq[2, 3] = Kq[3, 2] = -M4 * G * ROPE * np.sin(g1) * np.sin(g2)
    Dq = np.diag([0.0, 0.0, MU, MU])
    qdd = np.array([accel[0], accel[1], 0.0, 0.0])
    A21 = -Minv @ Kq
    h = 1e-6
    for j, dg in enumerate(((h, 0.0), (0.0, h))):
        dM = (_mass_matrix(g1 + dg[0], g2 + dg[1]) - _mass_matrix(g1 - dg[0], g2 - dg[1])) / (2 * h)
        A21[:, 2 + j] += -Minv @ dM @ qdd
    Ac = np.block([[np.zeros((4, 4)), np.eye(4)], [A21, -Minv @ Dq]])
    Bc = np.vstack([np.zeros((4, 2)), Minv[:, :2]])
    return Ac, Bc


def outer_vertices(spread: float | None = 4e-5) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Vertex models (A_d, B_d) at zeta in {+-1}^2; ``spread`` = max |A_i - A_j| (None: physical)."""
    Ac0, Bc0 = cart_pendulum_continuous()
    dAs = [cart_pendulum_continuous(accel=z)[0] - Ac0 for z in VERTICES]
    phys = TS_OUT * max(np.abs(a - b).max() for a in dAs for b in dAs)
    scale = 1.0 if spread is None else spread / phys
    A_list, B_list = [], []
    for dA in dAs:
        Ad, Bd = euler_with_integrators(Ac0 + scale * dA, Bc0, TS_OUT)
        A_list.append(Ad)
        B_list.append(Bd)
    return A_list, B_list


@pytest.fixture(scope="module")
def outer_model():
    return outer_vertices(4e-5)


@pytest.fixture(scope="module")
def outer_design(outer_model):
    A_list, B_list = outer_model
    return lmi.design_outer_lyapunov(A_list, B_list, Q_PAPER, R_PAPER)


# ---------------------------------------------------------------------------------------------
# inner-loop fixtures
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def chain_model():
    return lmi.pid_chain_error_model(4, 4, TS_IN)


#: A weighting of the chain model for the LMI tests (the shipped one is params/controller.toml):
#: ``diag(1, 4, 8, 8, 4)`` with unit input weight is the continuous LQR weighting whose optimal
#: closed loop has poles ``w * {-1, -1.19 +- 0.55j, -0.69 +- 0.32j}``: damping ratio >= 0.91,
#: slowest real part 0.69 w; 3 rad/s on z and psi, 5 rad/s on phi and theta; rho = 9
#: (||pi -> z||_inf <= 3), epsilon = 0.5, varpi = exp(-Ts) (every mode decays like exp(-t)).
TEST_BANDWIDTHS = (3.0, 5.0, 5.0, 3.0)
TEST_STATE_WEIGHTS = (1.0, 4.0, 8.0, 8.0, 4.0)


@pytest.fixture(scope="module")
def inner_weights_default():
    H, Du, Dpi = lmi.inner_weights(TEST_BANDWIDTHS, TEST_STATE_WEIGHTS)
    return {
        "bandwidths": list(TEST_BANDWIDTHS),
        "state_weights": list(TEST_STATE_WEIGHTS),
        "H": H,
        "Du": Du,
        "Dpi": Dpi,
        "rho": 9.0,
        "epsilon": 0.5,
        "varpi": float(np.exp(-1.0 * TS_IN)),
    }


@pytest.fixture(scope="module")
def inner_design(chain_model, inner_weights_default):
    A, Bu, Bpi = chain_model
    w = inner_weights_default
    return lmi.design_mixed_h2_hinf(
        A, Bu, Bpi, w["H"], w["Du"], w["Dpi"], w["rho"], w["epsilon"], w["varpi"]
    )


def _sweep_hinf(A, B, C, D, n_freq=20001, log=False):
    """Independent dense frequency sweep of sigma_max(C (zI - A)^-1 B + D) on the unit circle."""
    if log:
        th = np.concatenate([[0.0], np.logspace(-6, 0, n_freq) * np.pi])
    else:
        th = np.linspace(0.0, np.pi, n_freq)
    n = A.shape[0]
    # one batched solve and SVD over all frequencies (same numbers as a loop, 100x faster)
    zI_A = np.exp(1j * th)[:, None, None] * np.eye(n) - A
    G = C @ np.linalg.solve(zI_A, np.broadcast_to(B, (th.size, *B.shape))) + D
    vals = np.linalg.svd(G, compute_uv=False)[:, 0]
    k = int(np.argmax(vals))
    return float(vals[k]), float(th[k])


def _random_stable(rng, n, m, p, radius=0.9):
    A = rng.standard_normal((n, n))
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))


# ---------------------------------------------------------------------------------------------
# error model and weights
# ---------------------------------------------------------------------------------------------


def test_pid_chain_error_model_structure(chain_model):
    A, Bu, Bpi = chain_model
    assert A.shape == (20, 20) and Bu.shape == (20, 4) and Bpi.shape == (20, 4)
    np.testing.assert_array_equal(Bu, Bpi)
    # continuous chain per output built independently, output-major ordering
    a = np.diag(np.ones(4), 1)
    Ac = np.kron(np.eye(4), a)
    np.testing.assert_allclose(A, sla.expm(Ac * TS_IN), rtol=0, atol=1e-15)
    # ZOH input column of one chain: Ts^(5-k) / (5-k)!  for the states [int e, e, de, d2e, d3e]
    b = np.array([TS_IN ** (5 - k) / math.factorial(5 - k) for k in range(5)])
    for i in range(4):
        np.testing.assert_allclose(Bu[5 * i : 5 * i + 5, i], b, rtol=1e-12)
        assert np.count_nonzero(Bu[:, i]) == 5
    # int e_z integrates e_z: A[0, 1] = Ts, and the output chains do not couple
    assert A[0, 1] == pytest.approx(TS_IN, rel=1e-14)
    assert A[0, 4] == pytest.approx(TS_IN**4 / 24, rel=1e-12)
    assert np.all(A[:5, 5:] == 0.0)


def test_inner_weights_structure(inner_weights_default):
    w = inner_weights_default
    H, Du, Dpi = w["H"], w["Du"], w["Dpi"]
    assert H.shape == (24, 20) and Du.shape == (24, 4) and Dpi.shape == (24, 4)
    H2, Du2, Dpi2 = lmi.inner_weights(w["bandwidths"], w["state_weights"])
    np.testing.assert_array_equal(H, H2)
    np.testing.assert_array_equal(Du, Du2)
    np.testing.assert_array_equal(Dpi, Dpi2)
    wz = w["bandwidths"][0]
    np.testing.assert_allclose(
        np.diag(H[:5, :5]), np.sqrt([1, 4, 8, 8, 4]) * wz ** (5 - np.arange(5))
    )
    np.testing.assert_array_equal(Du[20:], np.eye(4))
    assert 0.0 < w["epsilon"] < w["varpi"] < 1.0
    assert w["rho"] > 1.0


# ---------------------------------------------------------------------------------------------
# system norms
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_hinf_matches_independent_sweep(seed):
    rng = np.random.default_rng(seed)
    n, m, p = 6, 2, 3
    A, B, C, D = _random_stable(rng, n, m, p)
    D *= 0.3
    val, th = lmi.hinf_norm_discrete(A, B, C, D)
    ref, th_ref = _sweep_hinf(A, B, C, D, n_freq=40001)
    # the sweep is a lower bound; the Hamiltonian method must not be below it and must agree
    assert val >= ref * (1 - 1e-12)
    assert val <= ref * (1 + 1e-4)
    # the reported peak frequency reproduces the value
    G = C @ np.linalg.solve(np.exp(1j * th) * np.eye(n) - A, B) + D
    assert np.linalg.svd(G, compute_uv=False)[0] == pytest.approx(val, rel=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_hinf_siso_matches_scipy_dfreqresp(seed):
    rng = np.random.default_rng(100 + seed)
    A, B, C, D = _random_stable(rng, 5, 1, 1, radius=0.95)
    w = np.linspace(0.0, np.pi, 50001)
    _, H = ssig.dfreqresp(ssig.dlti(A, B, C, D, dt=1.0), w=w)
    ref = float(np.max(np.abs(H)))
    val, _ = lmi.hinf_norm_discrete(A, B, C, D)
    assert ref * (1 - 1e-12) <= val <= ref * (1 + 1e-4)


@pytest.mark.parametrize("a", [0.5, 0.99, 0.999, -0.9])
def test_hinf_first_order_analytic(a):
    # G(z) = b / (z - a): peak b / (1 - |a|) at z = 1 (a > 0) or z = -1 (a < 0)
    b = 0.3
    val, th = lmi.hinf_norm_discrete(np.array([[a]]), np.array([[b]]), np.array([[1.0]]))
    assert val == pytest.approx(b / (1 - abs(a)), rel=1e-10)
    assert th == pytest.approx(0.0 if a > 0 else np.pi, abs=1e-6)


def test_norms_of_unstable_system_are_infinite():
    A = np.array([[1.01]])
    assert lmi.hinf_norm_discrete(A, np.ones((1, 1)), np.ones((1, 1)))[0] == math.inf
    assert lmi.h2_norm_discrete(A, np.ones((1, 1)), np.ones((1, 1))) == math.inf


@pytest.mark.parametrize("seed", range(4))
def test_h2_matches_impulse_response_sum(seed):
    rng = np.random.default_rng(200 + seed)
    A, B, C, D = _random_stable(rng, 7, 2, 3, radius=0.8)
    total = float(np.sum(D * D))
    Ak = np.eye(7)
    for _ in range(400):
        total += float(np.sum((C @ Ak @ B) ** 2))
        Ak = Ak @ A
    assert lmi.h2_norm_discrete(A, B, C, D) == pytest.approx(math.sqrt(total), rel=1e-10)
    # SISO cross-check against scipy's impulse response
    _, (y,) = ssig.dimpulse(ssig.dlti(A, B[:, :1], C[:1], np.zeros((1, 1)), dt=1.0), n=400)
    ref = math.sqrt(float(np.sum(y**2)))
    assert lmi.h2_norm_discrete(A, B[:, :1], C[:1]) == pytest.approx(ref, rel=1e-10)


def test_norms_invariant_under_state_scaling():
    rng = np.random.default_rng(7)
    A, B, C, D = _random_stable(rng, 5, 2, 2)
    d = np.exp(rng.uniform(-5, 5, 5))
    h2a = lmi.h2_norm_discrete(A, B, C)
    h2b = lmi.h2_norm_discrete(A, B, C, state_scaling=d)
    hia = lmi.hinf_norm_discrete(A, B, C, D)[0]
    hib = lmi.hinf_norm_discrete(A, B, C, D, state_scaling=d)[0]
    assert h2a == pytest.approx(h2b, rel=1e-9)
    assert hia == pytest.approx(hib, rel=1e-9)


# ---------------------------------------------------------------------------------------------
# inner loop: mixed H2/Hinf design
# ---------------------------------------------------------------------------------------------


def test_default_inner_design_certificate(inner_design, chain_model, inner_weights_default):
    d = inner_design
    A, Bu, Bpi = chain_model
    w = inner_weights_default
    cert = d.certificate
    expected = {
        "X_positive",
        "lmi39_h2",
        "lmi40_hinf",
        "lmi41_real_part",
        "lmi42_disc",
        "K_equals_YXinv",
        "spectral_radius",
        "min_real_part",
        "hinf_norm",
        "h2_norm",
    }
    assert set(cert) == expected
    assert d.certificate_ok
    assert d.solver_status == "optimal"
    assert d.n_blocks == 4
    # independent re-computation of the closed loop from K only
    Acl = A + Bu @ d.K
    poles = np.linalg.eigvals(Acl)
    assert np.max(np.abs(poles)) < w["varpi"]
    assert np.min(poles.real) > w["epsilon"]
    Cz = w["H"] + w["Du"] @ d.K
    ref, _ = _sweep_hinf(
        Acl / d.state_scaling[:, None] * d.state_scaling[None, :],
        Bpi / d.state_scaling[:, None],
        Cz * d.state_scaling[None, :],
        w["Dpi"],
        n_freq=6000,
        log=True,
    )
    assert ref <= d.hinf * (1 + 1e-9)
    assert d.hinf <= ref * (1 + 1e-3)
    assert d.hinf <= math.sqrt(w["rho"])
    assert d.h2 <= d.h2_bound
    # the gain is decoupled per output (block-diagonal: 4 chains of 5 states)
    for i in range(4):
        mask = np.ones(20, dtype=bool)
        mask[5 * i : 5 * i + 5] = False
        assert np.all(d.K[i, mask] == 0.0)
        assert np.all(d.K[i, 5 * i : 5 * i + 5] < 0.0)  # PID-like negative feedback
    # well damped and a few rad/s (continuous equivalent)
    s = np.log(poles.astype(complex)) / TS_IN
    damping = -s.real / np.abs(s)
    assert damping.min() > 0.6
    assert 1.0 < -s.real.max() and np.abs(s).max() < 30.0
    # frozen result
    with pytest.raises((AttributeError, TypeError)):
        d.rho = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        d.K[0, 0] = 1.0
    print(
        f"\ninner default: h2 = {d.h2:.4f} <= sqrt(tr N) = {d.h2_bound:.4f}; "
        f"hinf = {d.hinf:.4f} <= sqrt(rho) = {d.hinf_bound:.4f} at "
        f"{d.hinf_frequency / TS_IN:.2f} rad/s; spectral radius = {d.spectral_radius:.5f} "
        f"< {d.varpi:.5f}; min Re = {d.min_real_part:.4f} > {d.epsilon}; "
        f"damping >= {damping.min():.3f}; poles {-s.real.max():.2f} .. {np.abs(s).max():.2f} "
        f"rad/s; solve {d.solve_time:.3f} s (Clarabel {d.solver_time:.3f} s)"
    )
    for name, (value, bound, ok) in cert.items():
        print(f"  {name:16s} value={value: .6e} bound={bound: .6e} ok={ok}")


def test_block_decomposition_is_exact():
    # two chains: the joint SDP and the per-chain SDPs have the same optimum
    A, Bu, Bpi = lmi.pid_chain_error_model(2, 4, TS_IN)
    H, Du, Dpi = lmi.inner_weights([3.0, 5.0], TEST_STATE_WEIGHTS)
    args = (A, Bu, Bpi, H, Du, Dpi, 9.0, 0.5, math.exp(-TS_IN))
    d_split = lmi.design_mixed_h2_hinf(*args)
    d_joint = lmi.design_mixed_h2_hinf(*args, decompose=False)
    assert d_split.n_blocks == 2 and d_joint.n_blocks == 1
    assert d_split.h2_bound == pytest.approx(d_joint.h2_bound, rel=1e-4)
    np.testing.assert_allclose(d_split.K, d_joint.K, rtol=2e-2, atol=1e-6 * np.abs(d_split.K).max())


def test_rho_too_small_is_infeasible(chain_model, inner_weights_default):
    # with integral action the DC gain from pi to v is -1 for every stabilising K: hinf >= 1
    A, Bu, Bpi = chain_model
    w = inner_weights_default
    with pytest.raises(lmi.LMIDesignError) as exc:
        lmi.design_mixed_h2_hinf(
            A, Bu, Bpi, w["H"], w["Du"], w["Dpi"], 0.5, w["epsilon"], w["varpi"]
        )
    assert exc.value.check == "solver_status"
    assert exc.value.value != "optimal"
    assert "solver_status" in str(exc.value)


def test_impossible_pole_region_is_infeasible(chain_model, inner_weights_default):
    A, Bu, Bpi = chain_model
    w = inner_weights_default
    with pytest.raises(lmi.LMIDesignError) as exc:
        lmi.design_mixed_h2_hinf(A, Bu, Bpi, w["H"], w["Du"], w["Dpi"], w["rho"], 0.99, 0.98)
    assert exc.value.check == "solver_status"
    assert exc.value.value != "optimal"


def test_inaccurate_solver_status_is_a_failure():
    class FakeProblem:
        status = "optimal_inaccurate"

        def solve(self, **kwargs):
            return 0.0

    with pytest.raises(lmi.LMIDesignError) as exc:
        lmi.solve_problem(FakeProblem(), None, "fake")
    assert exc.value.check == "solver_status"
    assert "optimal_inaccurate" in str(exc.value)


def test_iteration_limit_is_a_failure(chain_model, inner_weights_default):
    A, Bu, Bpi = chain_model
    w = inner_weights_default
    with pytest.raises(lmi.LMIDesignError) as exc:
        lmi.design_mixed_h2_hinf(
            A,
            Bu,
            Bpi,
            w["H"],
            w["Du"],
            w["Dpi"],
            w["rho"],
            w["epsilon"],
            w["varpi"],
            solver_options={"max_iter": 3},
        )
    assert exc.value.check == "solver_status"


def _eps_lmi41(design):
    """Largest epsilon for which (41) holds with the design's X (<= min Re of the poles)."""
    A, Bu, _ = lmi.pid_chain_error_model(4, 4, TS_IN)
    X = np.array(design.X)
    L = np.linalg.cholesky(X)
    Li = np.linalg.inv(L)
    AXBY = (A + Bu @ design.K) @ X
    M = Li @ (AXBY + AXBY.T) @ Li.T / 2
    eps_x = float(np.linalg.eigvalsh(0.5 * (M + M.T))[0])
    assert eps_x < design.min_real_part - 1e-3
    return eps_x


def _perturbed(design, w, **over):
    args = {
        "rho": w["rho"],
        "epsilon": w["epsilon"],
        "varpi": w["varpi"],
        "K": np.array(design.K),
        "X": np.array(design.X),
        "Y": np.array(design.Y),
        "P": np.array(design.P),
        "N": np.array(design.N),
    }
    args.update(over)
    return args


@pytest.mark.parametrize(
    "check, change",
    [
        ("spectral_radius", lambda d, w: {"varpi": d.spectral_radius - 1e-4}),
        ("min_real_part", lambda d, w: {"epsilon": d.min_real_part + 1e-3}),
        ("hinf_norm", lambda d, w: {"rho": (0.99 * d.hinf) ** 2}),
        # the LMI bound is conservative: rho just above hinf^2 passes the norm check but not (40)
        ("lmi40_hinf", lambda d, w: {"rho": (1.0001 * d.hinf) ** 2}),
        ("h2_norm", lambda d, w: {"N": np.array(d.N) * 0.99 * (d.h2 / d.h2_bound) ** 2}),
        ("lmi39_h2", lambda d, w: {"N": np.array(d.N) * 0.95}),
        ("lmi41_real_part", lambda d, w: {"epsilon": 0.5 * (_eps_lmi41(d) + d.min_real_part)}),
        ("lmi42_disc", lambda d, w: {"varpi": 0.5 * (d.spectral_radius + w["varpi"])}),
        ("X_positive", lambda d, w: {"X": -np.array(d.X)}),
        ("K_equals_YXinv", lambda d, w: {"K": 1.001 * np.array(d.K)}),
    ],
)
def test_each_inner_certificate_check_can_fail(
    check, change, inner_design, chain_model, inner_weights_default
):
    A, Bu, Bpi = chain_model
    w = inner_weights_default
    d = inner_design
    base, _ = lmi.certify_mixed_h2_hinf(A, Bu, Bpi, w["H"], w["Du"], w["Dpi"], **_perturbed(d, w))
    assert all(ok for (_, _, ok) in base.values())
    cert, _ = lmi.certify_mixed_h2_hinf(
        A, Bu, Bpi, w["H"], w["Du"], w["Dpi"], **_perturbed(d, w, **change(d, w))
    )
    assert cert[check][2] is False, cert[check]
    if check in ("lmi40_hinf", "lmi39_h2", "lmi42_disc", "lmi41_real_part"):
        # the LMI test is stricter than the corresponding exact property
        norm_check = {
            "lmi40_hinf": "hinf_norm",
            "lmi39_h2": "h2_norm",
            "lmi42_disc": "spectral_radius",
            "lmi41_real_part": "min_real_part",
        }[check]
        assert cert[norm_check][2] is True
    with pytest.raises(lmi.LMIDesignError) as exc:
        lmi.raise_if_certificate_failed("test", cert)
    assert check in exc.value.failed
    assert check in str(exc.value)
    assert f"{cert[check][0]:.6g}" in str(exc.value)


# ---------------------------------------------------------------------------------------------
# outer loop
# ---------------------------------------------------------------------------------------------


def test_euler_with_integrators():
    rng = np.random.default_rng(3)
    Ac = rng.standard_normal((8, 8))
    Bc = rng.standard_normal((8, 2))
    Ad, Bd = euler_with_integrators(Ac, Bc, TS_OUT)
    assert Ad.shape == (10, 10) and Bd.shape == (10, 2)
    np.testing.assert_allclose(Ad[:8, :8], np.eye(8) + TS_OUT * Ac)
    np.testing.assert_array_equal(Ad[:8, 8:], 0.0)
    np.testing.assert_allclose(Ad[8:, :2], TS_OUT * np.eye(2))
    np.testing.assert_array_equal(Ad[8:, 2:8], 0.0)
    np.testing.assert_array_equal(Ad[8:, 8:], np.eye(2))
    np.testing.assert_allclose(Bd[:8], TS_OUT * Bc)
    np.testing.assert_array_equal(Bd[8:], 0.0)


def test_representative_outer_model(outer_model):
    A_list, B_list = outer_model
    spread = max(np.abs(a - b).max() for a in A_list for b in A_list)
    assert spread == pytest.approx(4e-5, rel=1e-9)
    Ac, Bc = cart_pendulum_continuous(gamma=(0.0, 0.0))
    m = M_V + M4
    M0 = np.array(
        [
            [m, 0, 0, -M4 * ROPE],
            [0, m, M4 * ROPE, 0],
            [0, M4 * ROPE, M4 * ROPE**2 + I4, 0],
            [-M4 * ROPE, 0, 0, M4 * ROPE**2 + I4],
        ]
    )
    np.testing.assert_allclose(Bc[4:], np.linalg.inv(M0)[:, :2], rtol=1e-12)
    # pendulum frequency sqrt(g/l * (1 + m4/m_v)) ~ 3.2 rad/s, lightly damped
    w = np.abs(np.linalg.eigvals(Ac)).max()
    assert w == pytest.approx(math.sqrt(G / ROPE * (1 + M4 / M_V)), rel=1e-3)
    # Euler at 0.12 s makes the pendulum modes unstable (|1 + T s| > 1)
    assert np.max(np.abs(np.linalg.eigvals(A_list[0]))) > 1.05


def test_outer_design_certificate(outer_design, outer_model):
    d = outer_design
    A_list, B_list = outer_model
    assert d.certificate_ok
    assert set(d.certificate) == {
        "P_positive",
        "lmi23_vertices",
        "spectral_radius_vertices",
        "lmi23_grid",
        "spectral_radius_grid",
    }
    assert d.lmi_certificate_margin < -d.certificate_margin < 0.0
    assert d.grid_certificate_margin < -d.certificate_margin
    assert d.margin == pytest.approx(1e-2 / (3 * np.pi) ** 2)
    assert np.all(d.spectral_radius_vertices < 1.0)
    # near-optimality: the Riccati lower bound holds and the bisection reached it to 1e-3
    assert d.trace_lower_bound <= d.trace_P <= d.trace_lower_bound * (1 + 1e-3) * (1 + 1e-9)
    # independent re-check of (23) with K from (26) at every vertex, original coordinates
    P = np.array(d.P)
    assert np.linalg.eigvalsh(P)[0] > 0
    for A, B in zip(A_list, B_list, strict=True):
        K = -np.linalg.solve(R_PAPER + B.T @ P @ B, B.T @ P @ A)
        Af = A + B @ K
        F = Af.T @ P @ Af + K.T @ R_PAPER @ K + Q_PAPER - P
        assert np.linalg.eigvalsh(0.5 * (F + F.T))[-1] <= -d.certificate_margin
    print(
        f"\nouter: trace P = {d.trace_P:.4f} (lower bound {d.trace_lower_bound:.4f}), "
        f"(23) max eig over vertices = {d.lmi_certificate_margin:.3e} (required <= "
        f"{-d.certificate_margin:.3e}), over grid = {d.grid_certificate_margin:.3e}, "
        f"vertex spectral radii <= {d.spectral_radius_vertices.max():.4f}, "
        f"{len(d.trials)} trial(s), solve {d.solve_time:.2f} s"
    )


def test_gain_schedule_stabilizes_every_vertex(outer_design, outer_model):
    A_list, B_list = outer_model
    P = np.array(outer_design.P)
    cm = outer_design.certificate_margin
    grid = np.linspace(-1.0, 1.0, 7)
    for zx in grid:
        for zy in grid:
            iota, _ = vertex_weights(np.array([zx, zy]), 1.0)
            K = outer_design.gain(iota)
            Az = np.einsum("v,vij->ij", iota, np.array(A_list))
            Bz = np.einsum("v,vij->ij", iota, np.array(B_list))
            F = (Az + Bz @ K).T @ P @ (Az + Bz @ K) + K.T @ R_PAPER @ K + Q_PAPER - P
            assert np.linalg.eigvalsh(0.5 * (F + F.T))[-1] <= -cm
            for A, B in zip(A_list, B_list, strict=True):
                assert np.max(np.abs(np.linalg.eigvals(A + B @ K))) < 1.0


def test_schedule_and_batch_match_direct_gain(outer_design, outer_model):
    A_list, B_list = outer_model
    A = np.array(A_list)
    B = np.array(B_list)
    P = np.array(outer_design.P)
    rng = np.random.default_rng(5)
    iotas = rng.dirichlet(np.ones(4), size=20)
    Ag = np.einsum("kv,vij->kij", iotas, A)
    Bg = np.einsum("kv,vij->kij", iotas, B)
    Kb = lmi.mismatch_gain(Ag, Bg, P, R_PAPER)  # the stack at once
    for k in range(iotas.shape[0]):
        Kd = lmi.mismatch_gain(Ag[k], Bg[k], P, R_PAPER)
        np.testing.assert_allclose(outer_design.gain(iotas[k]), Kd, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(Kb[k], Kd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        outer_design.K_vertices, lmi.mismatch_gain(A, B, P, R_PAPER), rtol=1e-12
    )


def test_vertex_weights():
    accel = 2.0
    verts = VERTICES * accel
    rng = np.random.default_rng(0)
    for p in rng.uniform(-accel, accel, size=(50, 2)):
        iota, clipped = vertex_weights(p, accel)
        assert np.all(iota >= 0) and not clipped
        np.testing.assert_allclose(iota.sum(), 1.0)
        np.testing.assert_allclose(iota @ verts, p, atol=1e-12)
    for k, v in enumerate(verts):
        np.testing.assert_allclose(vertex_weights(v, accel)[0], np.eye(4)[k])
    # points outside are clipped onto the box
    iota, clipped = vertex_weights(np.array([9.0, 9.0]), accel)
    assert clipped
    np.testing.assert_allclose(iota, [0, 0, 0, 1])


def _policy_iteration_lqr(A, B, Q, R, K0, n_iter=60):
    """Hewer's algorithm: LQR gain without a Riccati solver (Lyapunov equations only)."""
    K = K0
    for _ in range(n_iter):
        Af = A + B @ K
        P = sla.solve_discrete_lyapunov(Af.T, Q + K.T @ R @ K)
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


def test_mismatch_gain_is_the_lqr_gain(outer_model, outer_design):
    A_list, B_list = outer_model
    A, B = A_list[0], B_list[0]
    P = sla.solve_discrete_are(A, B, Q_PAPER, R_PAPER)
    K26 = lmi.mismatch_gain(A, B, P, R_PAPER)
    K_pi, P_pi = _policy_iteration_lqr(A, B, Q_PAPER, R_PAPER, np.array(outer_design.K_vertices[0]))
    np.testing.assert_allclose(K26, K_pi, rtol=1e-7, atol=1e-9 * np.abs(K26).max())
    # entries of P span 1e-6 .. 60: compare relative to the matrix's scale, not entry by entry
    np.testing.assert_allclose(P, P_pi, rtol=1e-7, atol=1e-9 * np.abs(P).max())
    # with the DARE solution, (23) holds with equality for the gain (26)
    Af = A + B @ K26
    F = Af.T @ P @ Af + K26.T @ R_PAPER @ K26 + Q_PAPER - P
    assert np.max(np.abs(F)) < 1e-8 * np.max(np.abs(P))


def test_single_vertex_design_reproduces_riccati(outer_model):
    A_list, B_list = outer_model
    delta = 1e-2 / (3 * np.pi) ** 2
    P_dare = sla.solve_discrete_are(A_list[0], B_list[0], Q_PAPER + delta * np.eye(10), R_PAPER)
    for method in ("bisection", "minimize"):
        d = lmi.design_outer_lyapunov(A_list[:1], B_list[:1], Q_PAPER, R_PAPER, method=method)
        assert d.certificate_ok
        # any P satisfying (23) dominates the Riccati solution; the trace is within 1e-3
        assert np.linalg.eigvalsh(np.array(d.P) - P_dare)[0] > -1e-6 * np.trace(P_dare)
        assert np.trace(d.P) <= np.trace(P_dare) * (1 + 1.001e-3)


def test_outer_design_with_physical_vertex_spread():
    A_list, B_list = outer_vertices(None)
    assert max(np.abs(a - b).max() for a in A_list for b in A_list) > 5e-3
    d = lmi.design_outer_lyapunov(A_list, B_list, Q_PAPER, R_PAPER, opt_rtol=1e-2)
    assert d.certificate_ok
    assert d.trace_lower_bound <= d.trace_P <= d.trace_lower_bound * 1.02


@pytest.mark.parametrize(
    "check, make_P",
    [
        ("lmi23_vertices", lambda P, A, B: 0.5 * P),
        # the Riccati solution without margin has (23) = 0: not strict enough
        ("lmi23_vertices", lambda P, A, B: sla.solve_discrete_are(A[0], B[0], Q_PAPER, R_PAPER)),
        ("P_positive", lambda P, A, B: -P),
        ("spectral_radius_vertices", lambda P, A, B: 1e-9 * np.eye(10)),
        ("lmi23_grid", lambda P, A, B: 0.5 * P),
    ],
)
def test_each_outer_certificate_check_can_fail(check, make_P, outer_design, outer_model):
    A_list, B_list = outer_model
    cm = outer_design.certificate_margin
    P = np.array(outer_design.P)
    base, _ = lmi.certify_outer_lyapunov(A_list, B_list, Q_PAPER, R_PAPER, P, certificate_margin=cm)
    assert all(ok for (_, _, ok) in base.values())
    cert, _ = lmi.certify_outer_lyapunov(
        A_list, B_list, Q_PAPER, R_PAPER, make_P(P, A_list, B_list), certificate_margin=cm
    )
    assert cert[check][2] is False, cert[check]
    with pytest.raises(lmi.LMIDesignError) as exc:
        lmi.raise_if_certificate_failed("test", cert)
    assert check in exc.value.failed and check in str(exc.value)


def test_grid_check_catches_interior_failure():
    # x+ = 2 x + b u with b = +1 and b = -1: both vertices are stabilisable by a common P with
    # vertex gains of opposite sign, but the midpoint (b = 0) is not stabilisable at all
    A_list = [np.array([[2.0]]), np.array([[2.0]])]
    B_list = [np.array([[1.0]]), np.array([[-1.0]])]
    with pytest.raises(lmi.LMIDesignError) as exc:
        lmi.design_outer_lyapunov(A_list, B_list, np.eye(1), np.eye(1))
    cert = exc.value.certificate
    assert cert["lmi23_vertices"][2] and cert["spectral_radius_vertices"][2]
    assert not cert["lmi23_grid"][2] and not cert["spectral_radius_grid"][2]
    assert exc.value.check in ("lmi23_grid", "spectral_radius_grid")


def test_hamiltonian_crossings_first_order():
    # |b / (e^{j theta} - a)| = g  <=>  cos(theta) = (1 + a^2 - b^2 / g^2) / (2 a)
    a, b, g = 0.8, 0.3, 0.5
    th = lmi.sv_crossings_discrete(
        np.array([[a]]), np.array([[b]]), np.array([[1.0]]), np.zeros((1, 1)), g
    )
    assert th.size == 1
    assert math.cos(th[0]) == pytest.approx((1 + a * a - b * b / g**2) / (2 * a), rel=1e-10)


@pytest.mark.parametrize("seed", range(3))
def test_hamiltonian_crossings_are_singular_value_levels(seed):
    rng = np.random.default_rng(300 + seed)
    A, B, C, D = _random_stable(rng, 5, 2, 3)
    D *= 0.2
    peak, _ = lmi.hinf_norm_discrete(A, B, C, D)
    g = 0.6 * peak
    th = lmi.sv_crossings_discrete(A, B, C, D, g)
    assert th.size >= 1
    for t in th:
        sv = np.linalg.svd(
            C @ np.linalg.solve(np.exp(1j * t) * np.eye(5) - A, B) + D, compute_uv=False
        )
        assert np.min(np.abs(sv - g)) < 1e-7 * peak
    # above the peak there is no crossing
    assert lmi.sv_crossings_discrete(A, B, C, D, 1.001 * peak).size == 0
