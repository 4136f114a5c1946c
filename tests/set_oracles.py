"""Independent set computations used only as test oracles (vertex enumeration with cdd, explicit
zonotopes, containment by LP); the package itself never needs them."""

from __future__ import annotations

import itertools

import cdd
import numpy as np

from tiltrotor.control.polytope import Box, Polytope


def box_polytope(box: Box) -> Polytope:
    """H-representation ``[I; -I] x <= [hi; -lo]``."""
    eye = np.eye(box.dim)
    return Polytope(np.vstack([eye, -eye]), np.concatenate([box.hi, -box.lo]))


def mapped_box_polytope(M: np.ndarray, box: Box) -> Polytope:
    """``{x : M x in box}``."""
    return Polytope(np.vstack([M, -M]), np.concatenate([box.hi, -box.lo]))


def bounds_polytope(lo, hi) -> Polytope:
    """``{x : lo <= x <= hi}`` with infinite entries dropped (unbounded directions)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    eye = np.eye(lo.size)
    rows = [eye[i] for i in range(lo.size) if np.isfinite(hi[i])]
    rows += [-eye[i] for i in range(lo.size) if np.isfinite(lo[i])]
    rhs = [hi[i] for i in range(lo.size) if np.isfinite(hi[i])]
    rhs += [-lo[i] for i in range(lo.size) if np.isfinite(lo[i])]
    return Polytope(np.array(rows), np.array(rhs))


def intersect(*ps: Polytope) -> Polytope:
    return Polytope(np.vstack([p.A for p in ps]), np.concatenate([p.b for p in ps]))


def box_vertices(box: Box) -> np.ndarray:
    signs = np.array(list(itertools.product([0, 1], repeat=box.dim)), dtype=bool)
    return np.where(signs, box.hi, box.lo)


def polytope_vertices(P: Polytope) -> np.ndarray:
    """Vertices by cdd (bounded polytopes in low dimension); raises AssertionError otherwise."""
    mat = cdd.matrix_from_array(np.hstack([P.b[:, None], -P.A]), rep_type=cdd.RepType.INEQUALITY)
    gen = cdd.copy_generators(cdd.polyhedron_from_matrix(mat))
    arr = np.array(gen.array, dtype=float).reshape(-1, P.dim + 1)
    assert len(gen.lin_set) == 0 and np.all(arr[:, 0] != 0.0), "unbounded polytope"
    return arr[:, 1:]


def issubset(P: Polytope, Q: Polytope, tol: float = 1e-7) -> bool:
    """``P subset Q`` by LP: the support of P along every row of Q is below its bound."""
    nrm = np.linalg.norm(Q.A, axis=1)
    return bool(np.all(P.support(Q.A) <= Q.b + tol * nrm))


def reach_generators(Af: np.ndarray, w: np.ndarray, N: int) -> list[np.ndarray]:
    """Generator matrices of the reachable sets R_0 = {0}, R_{i+1} = Af R_i (+) box(w) (27),
    built explicitly as zonotopes (one generator block per step)."""
    n = Af.shape[0]
    G = np.zeros((n, 0))
    out = [G]
    for _ in range(N):
        G = np.hstack([Af @ G, np.diag(w)])
        out.append(G)
    return out


def zonotope_support(G: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Support of the centred zonotope ``G [-1, 1]^p`` along the rows of D."""
    return np.abs(D @ G).sum(axis=1) if G.size else np.zeros(D.shape[0])


def mrpi_support(A: np.ndarray, w: np.ndarray, D: np.ndarray, tol=1e-12, max_terms=100_000):
    """Lower bounds ``sum_{j<k} h_W(A^j' d)`` of the support of the minimal RPI set of
    ``x+ = A x + w``, ``|w| <= w`` (increasing to it for a stable A)."""
    Y = np.atleast_2d(np.asarray(D, dtype=float)).copy()
    h = np.zeros(Y.shape[0])
    for _ in range(max_terms):
        inc = np.abs(Y) @ w
        h += inc
        if inc.max() < tol:
            break
        Y = Y @ A
    return h
