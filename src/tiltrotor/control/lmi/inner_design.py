"""Inner-loop LMI design (Sec. 5.2, eqs. 38-42): the PID-like error model of the output
chains, the performance weights and the certified discrete mixed H2/Hinf state feedback."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ._common import (
    Certificate,
    Certified,
    as2d,
    frozen_array,
    frozen_complex,
    gramian_scaling,
    min_eig_normalized,
    positive_scaling,
    psd_margin,
    raise_if_certificate_failed,
    solve_problem,
    symmetric_part,
)
from .norms import h2_norm_discrete, hinf_norm_discrete


def pid_chain_error_model(
    n_outputs: int, order: int, Ts: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete error model of the IOFL loop (paper Sec. 5.1, eqs. 37-38), exact ZOH.

    Per output ``i`` the linearised error obeys ``e_i^(order) = v_i + pi_i`` (``order`` = relative
    degree, 4 for z, phi, theta, psi after the dynamic extension). The error state of one output
    is the chain ``[int e_i, e_i, e_i', ..., e_i^(order-1)]`` (``order + 1`` states) so that the
    state feedback ``v = K e`` is the paper's PID-like law with integral action.

    State ordering is output-major: for the default 4 outputs (z, phi, theta, psi)
    ``[int e_z, e_z, de_z, d2e_z, d3e_z, int e_phi, e_phi, ..., d3e_psi]`` (20 states); the input
    ordering is ``[v_z, v_phi, v_theta, v_psi]`` and ``pi`` has the same ordering as ``v``.

    The continuous model ``(A_c, [B_c, B_c])`` is discretised exactly with a zero-order hold on
    both ``v`` and ``pi``: ``expm([[A_c, B_c, B_c], [0, 0, 0]] * Ts)``. Hence ``Bpi_d == Bu_d``.

    Parameters
    ----------
    n_outputs : int
    order : int
        Relative degree of each output (>= 1).
    Ts : float
        Sampling time in s (the controller configuration's ``inner.Ts``; the paper's T_si).

    Returns
    -------
    A_d : (n_outputs * (order + 1), n_outputs * (order + 1)) array
    Bu_d : (n_outputs * (order + 1), n_outputs) array
    Bpi_d : (n_outputs * (order + 1), n_outputs) array
    """
    if n_outputs < 1 or order < 1 or not Ts > 0:
        raise ValueError("need n_outputs >= 1, order >= 1 and Ts > 0")
    nc = order + 1
    a = np.diag(np.ones(nc - 1), 1)
    b = np.zeros((nc, 1))
    b[-1, 0] = 1.0
    Ac = np.kron(np.eye(n_outputs), a)
    Bc = np.kron(np.eye(n_outputs), b)
    n, m = Ac.shape[0], Bc.shape[1]
    Maug = np.zeros((n + 2 * m, n + 2 * m))
    Maug[:n, :n] = Ac
    Maug[:n, n : n + m] = Bc
    Maug[:n, n + m :] = Bc
    E = sla.expm(Maug * Ts)
    return E[:n, :n].copy(), E[:n, n : n + m].copy(), E[:n, n + m :].copy()


def inner_weights(
    bandwidths: Sequence[float],
    state_weights: Sequence[float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Performance weights ``(H, Du, Dpi)`` for the chain model of :func:`pid_chain_error_model`.

    For output ``i`` with bandwidth ``w_i`` and ``q = state_weights`` (length ``order + 1``) the
    performance output has one row per chain state and one row per input::

        z = [H e; Du v] ,  H_i = diag(sqrt(q_k) * w_i^(order + 1 - k)), k = 0..order,
                            Du = I, Dpi = 0.

    This is Bryson-type weighting of the chain written in time normalised by ``1 / w_i`` and then
    multiplied by ``w_i^order``: every output's loop is the same normalised problem, the H2 cost
    is an LQR cost ``sum e'H'He + v'v`` whose optimum is close to the continuous LQR with poles
    at ``w_i`` times the normalised pattern, and the H-infinity norm from ``pi`` to ``z`` is
    dimensionless and comparable between outputs (one ``rho`` constrains all loops alike).

    Parameters
    ----------
    bandwidths : sequence of float, length n_outputs, rad/s
    state_weights : sequence of float, length order + 1

    Returns
    -------
    H : (n_states + n_outputs, n_states) array with ``n_states = n_outputs * (order + 1)``
    Du : (n_states + n_outputs, n_outputs) array
    Dpi : (n_states + n_outputs, n_outputs) array (zeros)
    """
    w = np.asarray(bandwidths, dtype=float).reshape(-1)
    q = np.asarray(state_weights, dtype=float).reshape(-1)
    if np.any(w <= 0) or np.any(q < 0):
        raise ValueError("bandwidths must be > 0 and state weights >= 0")
    no, nc = w.size, q.size
    order = nc - 1
    blocks = [np.diag(np.sqrt(q) * wi ** (order + 1 - np.arange(nc))) for wi in w]
    He = sla.block_diag(*blocks)
    n = no * nc
    H = np.vstack([He, np.zeros((no, n))])
    Du = np.vstack([np.zeros((n, no)), np.eye(no)])
    Dpi = np.zeros((n + no, no))
    return H, Du, Dpi


@dataclass(frozen=True)
class MixedH2HinfDesign(Certified):
    """Result of :func:`design_mixed_h2_hinf` (original coordinates).

    Attributes
    ----------
    K : (m, n) array
        State feedback ``u = K e`` (``K = Y X^-1``).
    X, P : (n, n) arrays
        LMI variables (``X = X' = T``).
    Y : (m, n) array
    N : (nz, nz) array
    rho, epsilon, varpi : float
        The data of the design.
    h2_bound : float
        ``sqrt(trace(N))``, upper bound of the H2 norm from pi to ``H e + Du u``.
    hinf_bound : float
        ``sqrt(rho)``.
    h2 : float
        H2 norm from pi to ``H e + Du u`` (Lyapunov equation).
    hinf : float
        H-infinity norm from pi to ``z = H e + Du u + Dpi pi`` (Hamiltonian bisection).
    hinf_frequency : float
        Frequency of the H-infinity peak, rad/sample.
    poles : (n,) complex array
        Closed-loop poles, eigenvalues of ``A + Bu K``.
    spectral_radius, min_real_part : float
    solver_status : str
        ``"optimal"`` (anything else raises).
    n_blocks : int
        Number of independent SDPs solved (see ``decompose`` of :func:`design_mixed_h2_hinf`).
    solve_time : float
        Wall-clock time of ``problem.solve`` (cvxpy compilation + Clarabel), summed over the
        blocks, s.
    solver_time : float
        Clarabel's own solve time, s.
    state_scaling, input_scaling : arrays
        Diagonal scalings used for the SDP (``e = diag(d) e~``, ``u = diag(s) u~``).
    certificate : dict
        Check name -> (value, bound, ok); see :func:`certify_mixed_h2_hinf`.
    """

    K: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    P: np.ndarray
    N: np.ndarray
    rho: float
    epsilon: float
    varpi: float
    h2_bound: float
    hinf_bound: float
    h2: float
    hinf: float
    hinf_frequency: float
    poles: np.ndarray
    spectral_radius: float
    min_real_part: float
    solver_status: str
    n_blocks: int
    solve_time: float
    solver_time: float
    state_scaling: np.ndarray
    input_scaling: np.ndarray
    certificate: Certificate


def _inner_lmi_matrices(A, Bu, Bpi, H, Du, Dpi, rho, epsilon, varpi, X, Y, P, N):
    """Numerical LMI matrices (39)-(42), each oriented so that it must be positive definite."""
    n = A.shape[0]
    mp = Bpi.shape[1]
    nz = H.shape[0]
    Cz = H @ X + Du @ Y
    AXBY = A @ X + Bu @ Y
    G = 2.0 * X - P
    L39 = np.block([[N, Cz], [Cz.T, G]])
    L40 = np.block(
        [
            [P, AXBY, Bpi, np.zeros((n, nz))],
            [AXBY.T, G, np.zeros((n, mp)), Cz.T],
            [Bpi.T, np.zeros((mp, n)), np.eye(mp), Dpi.T],
            [np.zeros((nz, n)), Cz, Dpi, rho * np.eye(nz)],
        ]
    )
    L41 = AXBY + AXBY.T - 2.0 * epsilon * X
    L42 = np.block([[varpi * X, -AXBY], [-AXBY.T, varpi * X]])  # = -(42) matrix
    return {
        "lmi39_h2": L39,
        "lmi40_hinf": L40,
        "lmi41_real_part": L41,
        "lmi42_disc": L42,
        "X_positive": X,
    }


def certify_mixed_h2_hinf(
    A: np.ndarray,
    Bu: np.ndarray,
    Bpi: np.ndarray,
    H: np.ndarray,
    Du: np.ndarray,
    Dpi: np.ndarray,
    rho: float,
    epsilon: float,
    varpi: float,
    K: np.ndarray,
    X: np.ndarray,
    Y: np.ndarray,
    P: np.ndarray,
    N: np.ndarray,
    *,
    lmi_margin: float = 1e-8,
    hinf_rtol: float = 1e-9,
    state_scaling: np.ndarray | None = None,
) -> tuple[Certificate, dict]:
    """Independent numerical certificate of a mixed H2/Hinf design (original coordinates).

    Checks (name: value vs bound):

    ``X_positive``, ``lmi39_h2``, ``lmi40_hinf``, ``lmi41_real_part``, ``lmi42_disc``
        Smallest eigenvalue of the Jacobi-normalised LMI matrix evaluated at the returned
        matrices (sign oriented so that it must be positive definite) ``> lmi_margin``. The
        normalisation ``diag(M)^-1/2 M diag(M)^-1/2`` is a congruence (it keeps the sign of
        the eigenvalues) and is invariant under diagonal scaling of the state, so the margin is
        scale free; rounding errors of the check itself are ~1e-14.
    ``K_equals_YXinv``
        ``||K X - Y|| / ||Y||`` ``<= 1e-8`` (the gain is the one the LMIs certify).
    ``spectral_radius``
        max |eig(A + Bu K)| ``< varpi``.
    ``min_real_part``
        ``-min Re eig(A + Bu K) < -epsilon`` (stored negated so every bound is an upper bound:
        value ``-min Re``, bound ``-epsilon``).
    ``hinf_norm``
        H-infinity norm from pi to ``z = (H + Du K) e + Dpi pi`` by :func:`hinf_norm_discrete`
        (not derived from the LMI), ``<= sqrt(rho) * (1 + hinf_rtol)``.
    ``h2_norm``
        H2 norm from pi to ``(H + Du K) e`` by :func:`h2_norm_discrete` ``<= sqrt(trace N)``.

    The ``ok`` flag is ``value < bound`` for the strict checks and ``value <= bound`` for the
    norm checks; for the LMI checks the stored value is ``-min_eig`` and the bound
    ``-lmi_margin`` so that ``ok`` reads the same way for all checks.

    Parameters
    ----------
    A, Bu, Bpi, H, Du, Dpi, rho, epsilon, varpi
        Data of :func:`design_mixed_h2_hinf`.
    K : (m, n), X : (n, n), Y : (m, n), P : (n, n), N : (nz, nz)
        The design to certify.
    lmi_margin : float
    hinf_rtol : float
    state_scaling : (n,) array, optional
        Diagonal scaling used to condition the norm computations (default ``sqrt(diag X)``).

    Returns
    -------
    certificate : dict
    values : dict
        ``h2, h2_bound, hinf, hinf_bound, hinf_frequency, poles, spectral_radius,
        min_real_part`` and the LMI minimum eigenvalues.
    """
    A, Bu, Bpi = as2d(A, "A"), as2d(Bu, "Bu"), as2d(Bpi, "Bpi")
    H, Du, Dpi = as2d(H, "H"), as2d(Du, "Du"), as2d(Dpi, "Dpi")
    K, X, Y, P, N = (as2d(M, nm) for M, nm in ((K, "K"), (X, "X"), (Y, "Y"), (P, "P"), (N, "N")))
    cert: Certificate = {}
    values: dict = {}
    lmis = _inner_lmi_matrices(A, Bu, Bpi, H, Du, Dpi, rho, epsilon, varpi, X, Y, P, N)
    for name in ("X_positive", "lmi39_h2", "lmi40_hinf", "lmi41_real_part", "lmi42_disc"):
        lam = min_eig_normalized(lmis[name])
        values[name] = lam
        cert[name] = (-lam, -lmi_margin, bool(-lam < -lmi_margin))
    ny = max(np.linalg.norm(Y), 1e-300)
    res = float(np.linalg.norm(K @ X - Y) / ny)
    cert["K_equals_YXinv"] = (res, 1e-8, bool(res <= 1e-8))

    Acl = A + Bu @ K
    poles = np.linalg.eigvals(Acl)
    srad = float(np.max(np.abs(poles)))
    minre = float(np.min(poles.real))
    cert["spectral_radius"] = (srad, float(varpi), bool(srad < varpi))
    cert["min_real_part"] = (-minre, -float(epsilon), bool(minre > epsilon))

    if state_scaling is None:
        dx = np.diag(X)
        state_scaling = np.sqrt(dx) if np.all(dx > 0) else None
    Cz = H + Du @ K
    if srad < 1.0:
        hinf, th = hinf_norm_discrete(Acl, Bpi, Cz, Dpi, state_scaling=state_scaling)
        h2 = h2_norm_discrete(Acl, Bpi, Cz, state_scaling=state_scaling)
    else:
        hinf, th, h2 = float("inf"), float("nan"), float("inf")
    hb = math.sqrt(rho)
    trn = float(np.trace(N))
    h2b = math.sqrt(trn) if trn > 0 else 0.0
    cert["hinf_norm"] = (hinf, hb * (1.0 + hinf_rtol), bool(hinf <= hb * (1.0 + hinf_rtol)))
    cert["h2_norm"] = (h2, h2b, bool(h2 <= h2b))
    values.update(
        h2=h2,
        h2_bound=h2b,
        hinf=hinf,
        hinf_bound=hb,
        hinf_frequency=th,
        poles=poles,
        spectral_radius=srad,
        min_real_part=minre,
    )
    return cert, values


def _inner_auto_scaling(A, Bu, Bpi, H, Du) -> tuple[np.ndarray, np.ndarray]:
    """State/input scaling from the H2-optimal (LQR) closed loop: sqrt of Gramian diagonals."""
    n, m = Bu.shape
    try:
        Qw = H.T @ H
        Rw = Du.T @ Du
        Sw = H.T @ Du
        reg = 1e-9 * max(np.trace(Rw) / m, 1e-12)
        Pd = sla.solve_discrete_are(
            A, Bu, Qw + 1e-12 * np.trace(Qw) / n * np.eye(n), Rw + reg * np.eye(m), s=Sw
        )
        K0 = -np.linalg.solve(Rw + reg * np.eye(m) + Bu.T @ Pd @ Bu, Bu.T @ Pd @ A + Sw.T)
        Acl = A + Bu @ K0
        if not np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0:
            raise np.linalg.LinAlgError("unstable LQR")
        Bn = np.hstack([Bpi, Bu])  # excite through both channels
        d = gramian_scaling(Acl, Bn)
        # one refinement in the scaled coordinates
        As = Acl / d[:, None] * d[None, :]
        W = sla.solve_discrete_lyapunov(As, (Bn / d[:, None]) @ (Bn / d[:, None]).T)
        d = d * np.sqrt(np.abs(np.diag(W)))
        d = np.maximum(d, 1e-12 * d.max())
        Ks = K0 * d[None, :]
        Ws = sla.solve_discrete_lyapunov(
            Acl / d[:, None] * d[None, :], (Bn / d[:, None]) @ (Bn / d[:, None]).T
        )
        s = np.sqrt(np.abs(np.diag(Ks @ Ws @ Ks.T)))
        s = np.maximum(s, 1e-12 * max(s.max(), 1e-300))
        if not (np.all(np.isfinite(d)) and np.all(np.isfinite(s)) and s.max() > 0):
            raise np.linalg.LinAlgError("bad scaling")
        return d, s
    except (np.linalg.LinAlgError, ValueError):
        return gramian_scaling(A, np.hstack([Bpi, Bu])), np.ones(m)


def _decouple(A, Bu, Bpi, H, Du, Dpi) -> list[tuple[np.ndarray, ...]] | None:
    """Split the mixed problem into independent blocks (connected components of the data).

    Nodes are the states, the inputs u, the disturbances pi and the outputs z; every nonzero entry
    of A, Bu, Bpi, H, Du, Dpi is an edge. Returns a list of index arrays (states, u, pi, z) per
    component, or None when there is only one component or a component lacks a state, an input,
    a disturbance or an output (then the problem is solved as a whole).
    """
    n, m = Bu.shape
    mp = Bpi.shape[1]
    nz = H.shape[0]
    off_u, off_p, off_z = n, n + m, n + m + mp
    rows, cols = [], []
    for M, ro, co in (
        (A, 0, 0),
        (Bu, 0, off_u),
        (Bpi, 0, off_p),
        (H, off_z, 0),
        (Du, off_z, off_u),
        (Dpi, off_z, off_p),
    ):
        r, c = np.nonzero(M)
        rows.append(r + ro)
        cols.append(c + co)
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    tot = off_z + nz
    G = coo_matrix((np.ones(r.size), (r, c)), shape=(tot, tot))
    ncomp, lab = connected_components(G, directed=False)
    if ncomp <= 1:
        return None
    out = []
    for k in range(ncomp):
        idx = np.flatnonzero(lab == k)
        ix = idx[idx < off_u]
        iu = idx[(idx >= off_u) & (idx < off_p)] - off_u
        ip = idx[(idx >= off_p) & (idx < off_z)] - off_p
        iz = idx[idx >= off_z] - off_z
        if min(ix.size, iu.size, ip.size, iz.size) == 0:
            return None  # degenerate block (no state, input, disturbance or output): no split
        out.append((ix, iu, ip, iz))
    return out


def _solve_mixed_block(A, Bu, Bpi, H, Du, Dpi, rho, epsilon, varpi, d, s, margin, solver_options):
    """Solve (39)-(42) for one block in the scaled coordinates; return original-coordinate data."""
    import cvxpy as cp

    n, m = Bu.shape
    mp = Bpi.shape[1]
    nz = H.shape[0]
    As = A / d[:, None] * d[None, :]
    Bus = Bu / d[:, None] * s[None, :]
    Bps = Bpi / d[:, None]
    Hs = H * d[None, :]
    Dus = Du * s[None, :]

    X = cp.Variable((n, n), symmetric=True)
    P = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n))
    Cz = Hs @ X + Dus @ Y
    AXBY = As @ X + Bus @ Y
    G = 2 * X - P
    if nz > 0:
        N = cp.Variable((nz, nz), symmetric=True)
        l39 = cp.bmat([[N, Cz], [Cz.T, G]])
        l40 = cp.bmat(
            [
                [P, AXBY, Bps, np.zeros((n, nz))],
                [AXBY.T, G, np.zeros((n, mp)), Cz.T],
                [Bps.T, np.zeros((mp, n)), np.eye(mp), Dpi.T],
                [np.zeros((nz, n)), Cz, Dpi, rho * np.eye(nz)],
            ]
        )
        objective = cp.trace(N)
    else:  # pragma: no cover - degenerate block without performance output
        N = None
        l39 = G
        l40 = cp.bmat(
            [[P, AXBY, Bps], [AXBY.T, G, np.zeros((n, mp))], [Bps.T, np.zeros((mp, n)), np.eye(mp)]]
        )
        objective = cp.Constant(0.0)
    # (42) after the constant congruence T = [[I, 0], [I/sqrt(h), I/sqrt(h)]]:
    # T [[varpi X, -AXBY], [*, varpi X]] T' =
    #   [[varpi X, (varpi X - AXBY)/sqrt(h)], [*, (2 varpi X - AXBY - AXBY')/h]].
    # For A close to I (fast sampling) the original matrix is nearly singular ([[X, -X], [-X, X]]
    # plus O(h)); the congruent form has O(1) blocks. h ~ ||A - I|| (clipped to [1e-6, 1]).
    h = float(np.clip(np.linalg.norm(As - np.eye(n), 2), 1e-6, 1.0))
    dX = varpi * X - AXBY
    l42 = cp.bmat([[varpi * X, dX / math.sqrt(h)], [dX.T / math.sqrt(h), (dX + dX.T) / h]])
    cons = [
        psd_margin(X, margin),
        psd_margin(l39, margin),
        psd_margin(l40, margin),
        psd_margin(AXBY + AXBY.T - 2 * epsilon * X, margin),
        psd_margin(l42, margin),
    ]
    prob = cp.Problem(cp.Minimize(objective), cons)
    wall, stime = solve_problem(prob, solver_options, "design_mixed_h2_hinf")
    Xs, Ys, Ps = symmetric_part(X.value), np.asarray(Y.value), symmetric_part(P.value)
    Ns = symmetric_part(N.value) if N is not None else np.zeros((0, 0))
    Ks = np.linalg.solve(Xs.T, Ys.T).T  # Y X^-1 in scaled coordinates
    Xo = Xs * d[:, None] * d[None, :]
    Po = Ps * d[:, None] * d[None, :]
    Yo = Ys * s[:, None] * d[None, :]
    Ko = Ks * s[:, None] / d[None, :]
    return Xo, Yo, Po, Ns, Ko, wall, stime


def design_mixed_h2_hinf(
    A: np.ndarray,
    Bu: np.ndarray,
    Bpi: np.ndarray,
    H: np.ndarray,
    Du: np.ndarray,
    Dpi: np.ndarray,
    rho: float,
    epsilon: float,
    varpi: float,
    *,
    state_scaling: np.ndarray | None = None,
    input_scaling: np.ndarray | None = None,
    margin: float = 1e-5,
    lmi_margin: float = 1e-8,
    hinf_rtol: float = 1e-9,
    decompose: bool = True,
    solver_options: Mapping | None = None,
) -> MixedH2HinfDesign:
    """Discrete mixed H2/H-infinity state feedback with LMI pole region (paper eqs. 38-42).

    System ``e+ = A e + Bu u + Bpi pi``, ``u = K e``, performance output
    ``z = H e + Du u + Dpi pi``. Solves::

        min  trace(N)  over  X = X' (= T), Y, P = P', N = N'
        (39) [[N, H X + Du Y], [*, 2X - P]] > 0
        (40) [[P, A X + Bu Y, Bpi, 0], [*, 2X - P, 0, X H' + Y' Du'], [*, *, I, Dpi'],
              [*, *, *, rho I]] > 0
        (41) X A' + A X + Y' Bu' + Bu Y - 2 epsilon X > 0
        (42) [[-varpi X, A X + Bu Y], [*, -varpi X]] < 0,      X > 0

    and returns ``K = Y X^-1``. (The paper prints ``K = -Y X^-1``; with the closed loop written as
    ``A X + Bu Y`` the consistent sign is ``+``.) With ``X = X'`` the extended term
    ``X + X' - P`` of the paper becomes ``2X - P``. Meaning of the constraints:

    * (40) => ``||pi -> z||_inf < sqrt(rho)`` and, with (39),
      ``||pi -> H e + Du u||_2 < sqrt(trace N)`` (the H2 part has no feedthrough);
    * (41) => every closed-loop pole has ``Re z > epsilon``; (42) => ``|z| < varpi``.

    Strict inequalities are imposed with the margin ``margin * I`` in the scaled coordinates
    (``>= margin I`` / ``<= -margin I``), so the certificate has real slack.

    Numerics: the 20-state chain model has input matrices from ``Ts^5/120 ~ 2e-12`` to
    ``Ts ~ 1e-2`` and a closed-loop Gramian spanning 3 decades; the SDP is therefore solved in
    the coordinates ``e = diag(d) e~``, ``u = diag(s) u~`` (a similarity transform of the state and
    a scaling of the internal signal ``u``; neither changes any certified quantity). By default
    ``d`` and ``s`` are the square roots of the diagonal of the state and input covariances of
    the H2-optimal (LQR) closed loop, so that the scaled X has an O(1) diagonal. The certificate
    is computed afterwards from the original-coordinate matrices (see
    :func:`certify_mixed_h2_hinf`).

    Parameters
    ----------
    A : (n, n) array
    Bu : (n, m) array
    Bpi : (n, mp) array
    H : (nz, n) array
    Du : (nz, m) array
    Dpi : (nz, mp) array
    rho : float
        Bound on the squared H-infinity norm (the paper's tilde-rho).
    epsilon : float
        Lower bound of the real part of the closed-loop poles, (41).
    varpi : float
        Radius of the pole disc, (42).
    state_scaling : (n,) array, optional
    input_scaling : (m,) array, optional
        Override the automatic scalings.
    margin : float
        Strictness margin of the LMIs in the scaled coordinates (where the matrices are O(1)):
        each LMI is imposed as ``>= margin * I``. 1e-5 changes the optimum by ~4e-4 relative
        and leaves a Jacobi-normalised eigenvalue slack of >= ~1e-7 in the certificate.
    lmi_margin, hinf_rtol : float
        Certificate tolerances, see :func:`certify_mixed_h2_hinf`.
    decompose : bool
        Split the SDP into independent blocks when the data decouple (connected components of
        the nonzero pattern of A, Bu, Bpi, H, Du, Dpi; e.g. the 4 output chains). This is exact:
        the LMIs of block-diagonal data are satisfied by block-diagonal variables iff they are
        satisfied blockwise, and trace(N) is the sum of the blocks' traces. It turns one
        68 x 68 LMI problem (~12 s) into four 17 x 17 ones (~0.2 s).
    solver_options : mapping, optional
        Clarabel settings overriding :data:`CLARABEL_DEFAULTS`.

    Returns
    -------
    MixedH2HinfDesign

    Raises
    ------
    LMIDesignError
        Solver status other than ``optimal`` (infeasible data such as a too small ``rho`` or an
        empty pole region give ``infeasible``), or a failed certificate check.
    """
    import cvxpy as cp

    A, Bu, Bpi = as2d(A, "A"), as2d(Bu, "Bu"), as2d(Bpi, "Bpi")
    H, Du, Dpi = as2d(H, "H"), as2d(Du, "Du"), as2d(Dpi, "Dpi")
    n, m = Bu.shape
    mp = Bpi.shape[1]
    nz = H.shape[0]
    if A.shape != (n, n) or Bpi.shape[0] != n or H.shape[1] != n:
        raise ValueError("inconsistent shapes of A, Bu, Bpi, H")
    if Du.shape != (nz, m) or Dpi.shape != (nz, mp):
        raise ValueError("inconsistent shapes of Du, Dpi")
    if not (rho > 0 and varpi > 0):
        raise ValueError("rho and varpi must be positive")

    if state_scaling is None or input_scaling is None:
        d_auto, s_auto = _inner_auto_scaling(A, Bu, Bpi, H, Du)
    d = d_auto if state_scaling is None else positive_scaling(state_scaling, n, "state_scaling")
    s = s_auto if input_scaling is None else positive_scaling(input_scaling, m, "input_scaling")

    blocks = _decouple(A, Bu, Bpi, H, Du, Dpi) if decompose else None
    if blocks is None:
        blocks = [(np.arange(n), np.arange(m), np.arange(mp), np.arange(nz))]
    Xo = np.zeros((n, n))
    Po = np.zeros((n, n))
    Yo = np.zeros((m, n))
    Ko = np.zeros((m, n))
    Nv = np.zeros((nz, nz))
    wall = 0.0
    stime = 0.0
    status = cp.OPTIMAL
    for ix, iu, ip, iz in blocks:
        sub = _solve_mixed_block(
            A[np.ix_(ix, ix)],
            Bu[np.ix_(ix, iu)],
            Bpi[np.ix_(ix, ip)],
            H[np.ix_(iz, ix)],
            Du[np.ix_(iz, iu)],
            Dpi[np.ix_(iz, ip)],
            rho,
            epsilon,
            varpi,
            d[ix],
            s[iu],
            margin,
            solver_options,
        )
        Xb, Yb, Pb, Nb, Kb, w_b, t_b = sub
        Xo[np.ix_(ix, ix)] = Xb
        Po[np.ix_(ix, ix)] = Pb
        Yo[np.ix_(iu, ix)] = Yb
        Ko[np.ix_(iu, ix)] = Kb
        Nv[np.ix_(iz, iz)] = Nb
        wall += w_b
        stime += t_b

    cert, vals = certify_mixed_h2_hinf(
        A,
        Bu,
        Bpi,
        H,
        Du,
        Dpi,
        rho,
        epsilon,
        varpi,
        Ko,
        Xo,
        Yo,
        Po,
        Nv,
        lmi_margin=lmi_margin,
        hinf_rtol=hinf_rtol,
        state_scaling=d,
    )
    raise_if_certificate_failed("design_mixed_h2_hinf", cert)
    return MixedH2HinfDesign(
        K=frozen_array(Ko),
        X=frozen_array(Xo),
        Y=frozen_array(Yo),
        P=frozen_array(Po),
        N=frozen_array(Nv),
        rho=float(rho),
        epsilon=float(epsilon),
        varpi=float(varpi),
        h2_bound=vals["h2_bound"],
        hinf_bound=vals["hinf_bound"],
        h2=vals["h2"],
        hinf=vals["hinf"],
        hinf_frequency=vals["hinf_frequency"],
        poles=frozen_complex(vals["poles"]),
        spectral_radius=vals["spectral_radius"],
        min_real_part=vals["min_real_part"],
        solver_status=str(status),
        n_blocks=len(blocks),
        solve_time=wall,
        solver_time=stime,
        state_scaling=frozen_array(d),
        input_scaling=frozen_array(s),
        certificate=cert,
    )
