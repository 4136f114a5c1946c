"""Inner-loop error model with the actuators' own dynamics kept (issue 31, position servos).

The IOFL of :mod:`tiltrotor.control.servo_inner_model` inverts a model in which the servo law
alpha'' = kv (kp (alpha_c - alpha) - alpha') and the rotor lag f' = (f_c - f) / tau are part of
the output chains. Its loop holds alpha_c (and the thrust command) for T_si, not the chain's
input v: inside a step the servo's own terms of b = L_f^4 h move (kv T_si = 2.4 for a 5 ms
velocity loop at 12 ms), so the pure chain e'''' = v of :func:`pid_chain_error_model` misstates
the sampled loop; a gain designed on it leaves the servo inputs 0.4 dB of gain margin. Here the
last row of each chain keeps the actuator's own dynamics,

    e^(order) = nu + Lambda_j [int e, e, ..., e^(order-1)],

discretised exactly with the zero-order hold on nu, and the LMIs (39)-(42) design nu = K_c e on
that model. The law the IOFL applies is v = K e with K = K_c + Lambda: the same structure as the
paper's, with the actuators' dynamics re-inserted instead of cancelled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .inner_design import MixedH2HinfDesign, design_mixed_h2_hinf, inner_weights

__all__ = ["actuated_chain_error_model", "ActuatedInnerDesign", "design_actuated_inner"]


def actuated_chain_error_model(
    natural: np.ndarray, Ts: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete error model (A_d, Bu_d, Bpi_d) of output chains whose last row keeps ``natural``.

    Parameters
    ----------
    natural : ndarray, shape (n_outputs, order + 1)
        Row j: Lambda_j, the coefficients of [int e_j, e_j, ..., e_j^(order-1)] in e_j^(order)
        that the actuator contributes by itself [1/s^(order + 1 - k)]. Zero gives
        :func:`~tiltrotor.control.lmi.pid_chain_error_model`.
    Ts : float
        Sampling time [s].

    Returns
    -------
    A_d : (n, n), Bu_d : (n, n_outputs), Bpi_d : (n, n_outputs) arrays, n = n_outputs (order + 1),
    output-major state order as :func:`pid_chain_error_model`; the disturbance pi enters as nu
    does (Bpi_d == Bu_d).
    """
    lam = np.atleast_2d(np.asarray(natural, dtype=float))
    if not Ts > 0 or lam.shape[1] < 2:
        raise ValueError("need Ts > 0 and chains of order >= 1")
    n_out, nc = lam.shape
    n = n_out * nc
    Ac = np.zeros((n, n))
    Bc = np.zeros((n, n_out))
    for j in range(n_out):
        o = j * nc
        Ac[o : o + nc - 1, o + 1 : o + nc] = np.eye(nc - 1)
        Ac[o + nc - 1, o : o + nc] = lam[j]
        Bc[o + nc - 1, j] = 1.0
    M = np.zeros((n + 2 * n_out, n + 2 * n_out))
    M[:n, :n] = Ac
    M[:n, n : n + n_out] = Bc
    M[:n, n + n_out :] = Bc
    E = sla.expm(M * Ts)
    return E[:n, :n].copy(), E[:n, n : n + n_out].copy(), E[:n, n + n_out :].copy()


@dataclass(frozen=True)
class ActuatedInnerDesign:
    """The certified gain on the actuated error model.

    Attributes
    ----------
    K : ndarray, shape (n_outputs, n_outputs (order + 1))
        The law's gain v = K e_bar (K_c + Lambda, block by output).
    K_c : ndarray
        The LMI's gain on the actuated model, nu = K_c e_bar.
    natural : ndarray
        Lambda (n_outputs, order + 1).
    lmi : MixedH2HinfDesign
        The LMI solution and its certificate (on the actuated model).
    """

    K: np.ndarray
    K_c: np.ndarray
    natural: np.ndarray
    lmi: MixedH2HinfDesign


def design_actuated_inner(
    natural: np.ndarray,
    Ts: float,
    bandwidths,
    state_weights,
    rho: float,
    epsilon: float,
    varpi: float,
) -> ActuatedInnerDesign:
    """Solve (39)-(42) on :func:`actuated_chain_error_model` with the weights of
    :func:`inner_weights`; raises :class:`~tiltrotor.control.lmi.LMIDesignError` if not certified.

    ``epsilon`` bounds Re(z) of every closed-loop pole from below (41): it must stay below the
    actuators' own fast poles that the design keeps (a 5 ms servo velocity loop at 12 ms is
    z = 0.12), or the LMIs must speed them up against the actuator."""
    lam = np.atleast_2d(np.asarray(natural, dtype=float))
    A, Bu, Bpi = actuated_chain_error_model(lam, Ts)
    H, Du, Dpi = inner_weights(bandwidths, state_weights)
    lmi = design_mixed_h2_hinf(A, Bu, Bpi, H, Du, Dpi, rho, epsilon, varpi)
    K_c = np.array(lmi.K)
    nc = lam.shape[1]
    K = K_c.copy()
    for j in range(lam.shape[0]):
        K[j, j * nc : (j + 1) * nc] += lam[j]
    for a in (K, K_c):
        a.setflags(write=False)
    return ActuatedInnerDesign(K=K, K_c=K_c, natural=lam.copy(), lmi=lmi)
