"""Truncated Taylor series ("jets") for exact derivatives of composed references.

A jet of order n is the array ``[f, f', ..., f^(n)]`` of a function's value and derivatives at
one point. The operations here (product, quotient, atan2, composition) return the jet of the
result exactly (up to rounding), so a yaw of ``atan2(dy/ds, dx/ds)`` along a path ``p(s(t))``
gets its four time derivatives without finite differences.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["to_taylor", "from_taylor", "mul", "div", "atan2", "compose", "sin", "cos"]

_FACT = np.array([math.factorial(k) for k in range(12)], dtype=float)


def to_taylor(jet: np.ndarray) -> np.ndarray:
    """Derivatives [f, f', ...] -> Taylor coefficients [f, f', f''/2, ...] (last axis)."""
    jet = np.asarray(jet, dtype=float)
    return jet / _FACT[: jet.shape[-1]]


def from_taylor(c: np.ndarray) -> np.ndarray:
    """Taylor coefficients -> derivatives."""
    c = np.asarray(c, dtype=float)
    return c * _FACT[: c.shape[-1]]


def _cauchy(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index k - i and mask i <= k of the truncated Cauchy product (lower-triangular Toeplitz)."""
    k, i = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return np.where(i <= k, k - i, 0), (i <= k).astype(float)


_CAUCHY = {n: _cauchy(n) for n in range(1, 12)}


def _mul_c(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Truncated product of Taylor series: out_k = sum_{i <= k} a_i b_{k-i} (one matrix
    product per series instead of a Python sum per coefficient)."""
    n = a.shape[-1]
    idx, mask = _CAUCHY[n] if n in _CAUCHY else _cauchy(n)
    toeplitz = a[..., idx] * mask  # (..., n, n): row k holds a_{k-i} for i <= k
    # a plain sum over the last axis (not einsum, whose order may depend on the batch size):
    # many jets at once give bit for bit the result of one at a time
    return (toeplitz * b[..., None, :]).sum(axis=-1)


def _div_c(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = a.shape[-1]
    out = np.zeros(np.broadcast_shapes(a.shape, b.shape))
    for k in range(n):
        acc = a[..., k] - sum(out[..., i] * b[..., k - i] for i in range(k))
        out[..., k] = acc / b[..., 0]
    return out


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Jet of the product."""
    return from_taylor(_mul_c(to_taylor(a), to_taylor(b)))


def div(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Jet of the quotient (``b[0] != 0``)."""
    return from_taylor(_div_c(to_taylor(a), to_taylor(b)))


def atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Jet of ``atan2(y, x)`` from the jets of y and x (same order; ``(x, y) != 0``).

    Uses ``theta' = (x y' - y x') / (x^2 + y^2)`` on the series and integrates term by term.
    """
    cy, cx = to_taylor(y), to_taylor(x)
    n = cy.shape[-1]
    dy = np.zeros_like(cy)
    dx = np.zeros_like(cx)
    k = np.arange(1, n)
    dy[..., :-1] = cy[..., 1:] * k
    dx[..., :-1] = cx[..., 1:] * k
    num = _mul_c(cx, dy) - _mul_c(cy, dx)
    den = _mul_c(cx, cx) + _mul_c(cy, cy)
    dtheta = _div_c(num, den)
    out = np.zeros_like(cy)
    out[..., 0] = np.arctan2(cy[..., 0], cx[..., 0])
    out[..., 1:] = dtheta[..., :-1] / k
    return from_taylor(out)


def compose(f_of_s: np.ndarray, s_of_t: np.ndarray) -> np.ndarray:
    """Jet in t of ``f(s(t))`` from the jet of f in s (at s(t0)) and the jet of s in t.

    ``f_of_s`` has shape (..., n+1); ``s_of_t`` has shape (n+1,) or a shape that broadcasts
    against ``f_of_s`` (e.g. (m, 1, n+1) for m times of an (m, 3, n+1) path jet).
    """
    b = to_taylor(f_of_s)
    a = to_taylor(s_of_t)
    n = a.shape[-1]
    delta = a.copy()
    delta[..., 0] = 0.0  # s(t0 + h) - s(t0) as a series in h
    power = np.zeros(a.shape)
    power[..., 0] = 1.0
    out = np.zeros(np.broadcast_shapes(b.shape, a.shape))
    for k in range(n):
        out = out + b[..., k : k + 1] * power
        power = _mul_c(power, delta)
    return from_taylor(out)


def _periodic(a: np.ndarray, first: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    s, c = np.sin(a[..., 0]), np.cos(a[..., 0])
    cycle = [s, c, -s, -c] if first == "sin" else [c, -s, -c, s]
    n = a.shape[-1]
    derivs = np.stack([cycle[k % 4] for k in range(n)], axis=-1)
    return compose(derivs, a)


def sin(a: np.ndarray) -> np.ndarray:
    """Jet of sin(a(t)) from the jet of a (shape (..., n+1): many jets at once)."""
    return _periodic(a, "sin")


def cos(a: np.ndarray) -> np.ndarray:
    """Jet of cos(a(t)) from the jet of a (shape (..., n+1))."""
    return _periodic(a, "cos")
