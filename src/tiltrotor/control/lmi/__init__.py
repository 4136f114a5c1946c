"""LMI designs of the cascade controller (paper Sec. 4.4 and Sec. 5.2), numpy in and numpy out,
independent of any plant model.

The semidefinite programmes are written with cvxpy and solved with Clarabel. Every design is
followed by an independent numerical certificate computed from the returned matrices only
(eigenvalues, a Lyapunov equation, a Hamiltonian-based H-infinity norm), so a solver that reports
success on a wrong answer cannot slip through.

Modules
-------
:mod:`.norms`
    :func:`h2_norm_discrete`, :func:`hinf_norm_discrete`.
:mod:`.inner_design` (Sec. 5.2, eqs. 38-42)
    :func:`pid_chain_error_model`, :func:`inner_weights`,
    :func:`design_mixed_h2_hinf`, :func:`certify_mixed_h2_hinf`.
:mod:`.outer_design` (Sec. 4.2-4.4, eqs. 21-26)
    :func:`design_outer_lyapunov`, :func:`certify_outer_lyapunov`, :func:`mismatch_gain`,
    :func:`simplex_grid`.
:mod:`._common`
    Clarabel settings, status checks, certificates, diagonal scalings.
"""

from ._common import CLARABEL_DEFAULTS, LMIDesignError, raise_if_certificate_failed, solve_problem
from .inner_design import (
    MixedH2HinfDesign,
    certify_mixed_h2_hinf,
    design_mixed_h2_hinf,
    inner_weights,
    pid_chain_error_model,
)
from .norms import h2_norm_discrete, hinf_norm_discrete, sv_crossings_discrete
from .outer_design import (
    OuterLyapunovDesign,
    certify_outer_lyapunov,
    design_outer_lyapunov,
    mismatch_gain,
    simplex_grid,
)

__all__ = [
    "LMIDesignError",
    "MixedH2HinfDesign",
    "OuterLyapunovDesign",
    "pid_chain_error_model",
    "inner_weights",
    "design_mixed_h2_hinf",
    "certify_mixed_h2_hinf",
    "design_outer_lyapunov",
    "certify_outer_lyapunov",
    "mismatch_gain",
    "simplex_grid",
    "raise_if_certificate_failed",
    "CLARABEL_DEFAULTS",
    "h2_norm_discrete",
    "hinf_norm_discrete",
    "solve_problem",
    "sv_crossings_discrete",
]
