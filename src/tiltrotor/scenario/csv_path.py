"""A logged or planned path from a ``csv`` file, fitted within ``trajectory.tolerance`` by
least-squares degree-9 splines at rest at both ends (C4 into the hover before and after)."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .._config import ConfigError
from ..model.layout import REF_PSI, REF_SHAPE
from .references import DT_TABLE, MAX_DURATION, ReferenceBase

#: The knots of a CSV fit are never closer than this [s] (unless the samples are): the peaks and
#: limits are checked on a grid this fine, so finer structure could hide between its samples.
CSV_MIN_KNOT_SPACING = DT_TABLE
#: A refinement round that shrinks the largest deviation by less than this factor has stalled
#: (a well-resolved smooth path gains 2^3 or more per halving of its knot spacing, noise and
#: jumps gain nothing); two stalled rounds in a row end the refinement.
_CSV_STALL_FACTOR = 1.5
#: At most this many refinement rounds (each halves the knot spacing where the fit misses:
#: 1 h down to 10 ms is 19 halvings).
_CSV_MAX_ROUNDS = 40
#: Fitted CSV files by (content hash, tolerance): a scenario builds its reference several times
#: when it loads and flies; the key is the file's bytes, so an edited file is fitted anew.
_CSV_FITS: dict = {}
_CSV_FITS_MAX = 8


def _upper_band(M, width: int) -> np.ndarray:
    """A symmetric sparse matrix in LAPACK upper banded storage, shape (width + 1, n)."""
    M = scipy.sparse.dia_array(M)
    ab = np.zeros((width + 1, M.shape[0]))
    for off, row in zip(M.offsets, M.data, strict=True):
        if 0 <= off <= width:
            ab[width - off, off:] = row[off:]
    return ab


def _rest_lsq(t: np.ndarray, Y: np.ndarray, idx: np.ndarray):
    """The least-squares degree-9 spline through the samples ``(t, Y)`` (n,), (n, c) with knots
    at the sample times ``t[idx]``, at rest at both ends (derivatives 1-4 zero: the first five
    and the last five B-spline coefficients equal). With a knot at every sample it is the
    interpolating spline. Returns the knot vector, the coefficients (m, c) and the residuals
    Y - fit (n, c)."""
    from scipy.interpolate import BSpline
    from scipy.linalg import LinAlgError, cho_solve_banded, cholesky_banded

    s = t[idx]
    n_iv = s.size - 1
    knots = np.concatenate([np.full(9, s[0]), s, np.full(9, s[-1])])
    m = n_iv + 9
    cols = np.arange(m)
    merge = scipy.sparse.csr_array(
        (np.ones(m), (cols, np.minimum(np.maximum(cols - 4, 0), n_iv))), shape=(m, n_iv + 1)
    )
    A = scipy.sparse.csr_array(BSpline.design_matrix(t, knots, 9) @ merge)
    # knots at samples: the interpolation at the knots is well posed (Schoenberg-Whitney), so
    # A has full column rank and its normal matrix is positive definite
    try:
        chol = cholesky_banded(_upper_band(A.T @ A, 9))
    except LinAlgError:
        return None
    coef = cho_solve_banded((chol, False), A.T @ Y)
    # one step of refinement: the normal equations lose half the digits, this wins them back
    coef += cho_solve_banded((chol, False), A.T @ (Y - A @ coef))
    return knots, merge @ coef, Y - A @ coef


def _fit_rest_spline(t, Y, tolerance, columns, units):
    """Degree-9 splines at rest at both ends within ``tolerance`` of every sample, with the
    fewest knots the refinement finds: from one interval, every interval holding a sample the
    fit misses by more than the tolerance is halved (at the sample nearest its midpoint, no
    closer than :data:`CSV_MIN_KNOT_SPACING` to its ends) until every sample is within it.

    Returns the knot vector, the coefficients (m, c) and the residuals (n, c).

    Raises
    ------
    ConfigError
        ``trajectory.tolerance``: the refinement stalled or reached the knot spacing limit with
        samples still missed; names the column, the deviation and the time span.
    """
    n = t.size
    idx = np.array([0, n - 1])
    best, stalled, fit = np.inf, 0, None
    for _ in range(_CSV_MAX_ROUNDS):
        fit = _rest_lsq(t, Y, idx)
        if fit is None:
            break
        resid = np.abs(fit[2])
        worst = resid.max(axis=1)
        if not np.all(np.isfinite(worst)):
            break
        bad = worst > tolerance
        if not bad.any():
            return fit
        dev = float(worst.max())
        stalled = stalled + 1 if dev > best / _CSV_STALL_FACTOR else 0
        best = min(best, dev)
        s = t[idx]
        iv = np.unique(np.clip(np.searchsorted(s, t[bad], side="right") - 1, 0, s.size - 2))
        if stalled >= 2:
            # no fit follows it (a jump, noise above the tolerance): only narrow the knots about
            # the worst sample, so that the message names a short span
            w = int(
                np.clip(np.searchsorted(s, t[np.argmax(worst)], side="right") - 1, 0, s.size - 2)
            )
            iv = iv[np.abs(iv - w) <= 1]
        a, b = idx[iv], idx[iv + 1]
        k = np.clip(np.searchsorted(t, 0.5 * (t[a] + t[b])), a + 1, np.maximum(b - 1, a + 1))
        ok = (
            (b - a >= 2)
            & (t[k] - t[a] >= CSV_MIN_KNOT_SPACING * (1 - 1e-9))
            & (t[b] - t[k] >= CSV_MIN_KNOT_SPACING * (1 - 1e-9))
        )
        if not ok.any():
            break
        idx = np.union1d(idx, k[ok])
    else:
        fit = _rest_lsq(t, Y, idx) if fit is not None else None
    if fit is None or not np.all(np.isfinite(fit[2])):
        raise ConfigError(
            "trajectory.file: the least-squares fit of the path failed (a singular or "
            "non-finite system); resample the path"
        )
    resid = np.abs(fit[2])
    j, col = np.unravel_index(int(np.argmax(resid)), resid.shape)
    # the span: the run of consecutive missed samples around the worst one
    missed = resid.max(axis=1) > tolerance
    lo, hi = j, j
    while lo > 0 and missed[lo - 1]:
        lo -= 1
    while hi < n - 1 and missed[hi + 1]:
        hi += 1
    raise ConfigError(
        f"trajectory.tolerance: the fitted path misses the samples of {columns[col]} by up to "
        f"{resid[j, col]:.3g} {units[col]} at t = {t[lo]:.3f}-{t[hi]:.3f} s, more than the "
        f"tolerance {tolerance:g} (the path changes there faster than a smooth fit follows: a "
        "jump, or noise above the tolerance); raise trajectory.tolerance or resample the path"
    )


def _read_csv_rows(text: str, path, field: str) -> tuple[list[str], np.ndarray]:
    """The header names and the numbers (n, len(names)) of a CSV ``text`` (blank and ``#``
    lines skipped); a ConfigError naming ``field`` and ``path`` if it is not a header with at
    least the columns t, x, y, z over comma-separated rows of numbers."""
    import io

    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 2:
        raise ConfigError(
            f"{field}: {str(path)!r} has no data rows (expected a header t,x,y,z[,psi] "
            "and at least 6 rows)"
        )
    names = [h.strip().strip('"').strip() for h in lines[0].split(",")]
    if len(names) < 4:
        raise ConfigError(
            f"{field}: {str(path)!r} has {len(names)} column(s) {names}: expected "
            "comma-separated t, x, y, z[, psi]"
        )
    for col in ("t", "x", "y", "z"):
        if col not in names:
            raise ConfigError(f"{field}: needs columns t, x, y, z (found {names})")
    try:  # np.loadtxt: 200,000 rows in a quarter of a second
        data = np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", ndmin=2)
    except ValueError as exc:  # a row with another number of columns, or not a number
        detail = " ".join(str(exc).split())
        raise ConfigError(
            f"{field}: {str(path)!r} is not comma-separated rows of numbers ({detail})"
        ) from None
    if data.shape[1] != len(names):
        raise ConfigError(
            f"{field}: {str(path)!r} is not comma-separated rows ({data.shape[1]} values a "
            f"row under a header of {len(names)} columns {names})"
        )
    return names, data


def _csv_columns(
    names: list[str], data: np.ndarray, field: str
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The times ``t`` (n,) [s] and the fitted columns ``Y`` (n, c) (x, y, z [m], and psi
    [rad] unwrapped if there is one) of the rows ``data``, checked: at least 6 increasing
    finite times within :data:`MAX_DURATION`, finite values. Returns ``t``, ``Y`` and the
    column names."""
    t = data[:, names.index("t")]
    if t.size < 6 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ConfigError(f"{field}: t must be at least 6 increasing finite times")
    if t[-1] > MAX_DURATION or t[-1] - t[0] > MAX_DURATION:
        raise ConfigError(
            f"{field}: its times run to {t[-1]:.4g} s, longer than the longest run "
            f"({MAX_DURATION:g} s)"
        )
    cols = ["x", "y", "z"] + (["psi"] if "psi" in names else [])
    Y = data[:, [names.index(c) for c in cols]]
    for j, col in enumerate(cols):
        if not np.all(np.isfinite(Y[:, j])):
            raise ConfigError(f"{field}: column {col} has non-finite values")
    if "psi" in cols:
        Y[:, 3] = np.unwrap(Y[:, 3])
    return t, Y, cols


def _fit_csv_columns(t: np.ndarray, Y: np.ndarray, cols: list[str], tolerance: float) -> dict:
    """Fit the columns ``Y`` (n, c) sampled at ``t`` (n,) [s] within ``tolerance``
    (:func:`_fit_rest_spline`); returns the fit as :meth:`CsvReference._fit` does."""
    from scipy.interpolate import BSpline

    # fitted about the first row: the normal equations then carry the motion, not the offset
    origin = Y[0].copy()
    units = ["m", "m", "m", "rad"]
    knots, coef, resid = _fit_rest_spline(t, Y - origin, tolerance, cols, units)
    splines = []
    for j in range(len(cols)):
        sp = BSpline(knots, coef[:, j] + origin[j], 9)
        splines.append([sp.derivative(k) if k else sp for k in range(5)])
    absr = np.abs(resid)
    worst = np.argmax(absr, axis=0)
    deviation = {
        col: {"value": float(absr[worst[j], j]), "t": float(t[worst[j]]), "unit": units[j]}
        for j, col in enumerate(cols)
    }
    return {
        "t0": float(t[0]),
        "duration": float(t[-1]),
        "splines": splines,
        "deviation": deviation,
        "n_samples": int(t.size),
        "n_knots": int(np.unique(knots).size),
    }


class CsvReference(ReferenceBase):
    """Time-stamped positions (and optionally yaw) from a CSV file, fitted to C4.

    Columns ``t`` [s], ``x``, ``y``, ``z`` [m] and optionally ``psi`` [rad] (a header row names
    them; a UTF-8 byte-order mark and ``#`` comment lines are accepted; ``psi`` is unwrapped, a
    step of more than pi between rows taken as a wrap). The columns are fitted, not
    interpolated: least-squares degree-9 splines at rest at both ends (derivatives 1-4 zero, so
    C4 where they join the hover before and after) with knots chosen by the data
    (:func:`_fit_rest_spline`), within ``tolerance`` [m for x, y, z; rad for psi] of every
    sample. Interpolating a densely logged path would turn the rounding of its values into
    huge 4th derivatives (1e-9 m of rounding at 1 kHz is 1e3 m/s^4). The four derivatives the
    loops need are exact for the fitted curve. Without a ``psi`` column the yaw is
    ``yaw_value``.

    Attributes
    ----------
    deviation : dict
        Per fitted column (``x``, ``y``, ``z``, ``psi``): ``{"value", "t", "unit"}``, the largest
        |fit - sample| and the time of that sample [s].
    tolerance : float
    n_samples, n_knots : int
        Rows of the file and distinct knots of the fit.
    """

    def __init__(
        self, path, tolerance: float, yaw_value: float = 0.0, field: str = "trajectory.file"
    ):
        import hashlib

        if not (math.isfinite(tolerance) and tolerance > 0):
            raise ConfigError(f"trajectory.tolerance: must be > 0 (m and rad), got {tolerance}")
        try:
            raw = open(path, "rb").read()
            text = raw.decode("utf-8-sig")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{field}: cannot read {str(path)!r} ({exc})") from None
        key = (hashlib.sha256(raw).hexdigest(), float(tolerance))
        fitted = _CSV_FITS.get(key)
        if fitted is None:
            fitted = self._fit(text, path, float(tolerance), field)
            while len(_CSV_FITS) >= _CSV_FITS_MAX:
                _CSV_FITS.pop(next(iter(_CSV_FITS)))
            _CSV_FITS[key] = fitted
        self.t0, self.duration = fitted["t0"], fitted["duration"]
        self.deviation = {k: dict(v) for k, v in fitted["deviation"].items()}
        self.n_samples, self.n_knots = fitted["n_samples"], fitted["n_knots"]
        self.tolerance = float(tolerance)
        self._splines = fitted["splines"]
        self.yaw_value = float(yaw_value)

    @staticmethod
    def _fit(text: str, path, tolerance: float, field: str) -> dict:
        """Read the CSV ``text`` of ``path`` and fit its columns within ``tolerance``.

        Returns
        -------
        dict
            ``t0``, ``duration`` [s], ``splines`` (per column, the fit and its derivatives
            1-4), ``deviation`` (per column), ``n_samples`` and ``n_knots``. Raises
            :class:`~tiltrotor._config.ConfigError` naming ``field`` for a file it cannot use.
        """
        names, data = _read_csv_rows(text, path, field)
        t, Y, cols = _csv_columns(names, data, field)
        return _fit_csv_columns(t, Y, cols, tolerance)

    def sample(self, times) -> np.ndarray:
        t = np.clip(np.asarray(times, dtype=float).ravel(), self.t0, self.duration)
        out = np.zeros((t.size, *REF_SHAPE))
        out[:, REF_PSI, 0] = self.yaw_value
        moving = (t > self.t0) & (t < self.duration)
        for row, derivs in enumerate(self._splines):
            for k, d in enumerate(derivs):
                out[:, row, k] = d(t) if k == 0 else np.where(moving, d(t), 0.0)
        return out


def csv_reference(cfg):
    return CsvReference(cfg.file, cfg.tolerance, cfg.yaw_value)
