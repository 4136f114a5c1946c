"""Identify the tube MPC's disturbance set W from the loop's own residuals (issue 21).

The paper leaves W to "try-and-error". Here it is measured: every outer step logs the error it
measured and the outer model's prediction of the next one (``outer_error_measured``,
``outer_prediction``), so each flight yields the realised residuals w_k = e_{k+1} -
prediction_k (:func:`~tiltrotor.sim.criteria.tube_residuals`), the disturbance the model did
not explain. :func:`identify_w` pools them over flights across the envelope (the shipped
scenarios, the envelope's recoveries, and optionally a campaign store's Monte Carlo flights with
wind and mismatch) and fits the box W, per component, as the ``coverage`` quantile of |w|.
:func:`write_controller` writes it into a controller TOML with its provenance, and
:func:`design_with` tries the tube design (24)-(30) with it, and with W scaled down when the
terminal set does not exist, to show the best coverage a design achieves.
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from ..control.config import ControllerConfig
from ..control.design import ControllerDesign, get_design
from ..model.layout import N_ERROR
from ..scenario.scenario import load_scenario, shipped_scenarios
from ..sim.closed_loop import IncompleteRun, LostControl, run_closed_loop
from ..sim.criteria import tube_residuals
from ..sim.results import Results, git_revision
from .envelope import envelope_cases

__all__ = [
    "ERROR_NAMES",
    "WIdentification",
    "identification_flights",
    "fly_residuals",
    "store_residuals",
    "identify_w",
    "write_controller",
    "design_with",
    "designs_with",
    "best_coverage",
    "run_identification",
]

#: The 10 error states W bounds, in order.
ERROR_NAMES = ("x", "y", "gamma_1", "gamma_2", "dx", "dy", "dgamma_1", "dgamma_2", "ix", "iy")


@dataclass(frozen=True)
class WIdentification:
    """The fitted W and what it covers.

    Attributes
    ----------
    W : ndarray (10,)
        Half-widths of the box, the ``coverage`` quantile of |w| per component.
    coverage : float
        The quantile asked for.
    joint_coverage : float
        Fraction of the pooled outer steps whose residual lies in W on every component.
    per_component : dict
        name -> {"max", "p99", "p999", "inside"} (|w| statistics, the fraction inside W).
    n_steps : int
        Outer steps pooled.
    flights : list of str
        The flights they came from.
    shipped_W : ndarray (10,)
        The configuration's W before, and ``shipped_inside`` the fraction of steps it covers.
    second_moment : ndarray (10, 10)
        E[w w'] over the pooled steps, the residual distribution of the stochastic tube's PRS
        (``[outer] w_second_moment``, issue 34); ``excess_kurtosis`` (10,) says how far from
        Gaussian each component is (0 for a Gaussian).
    """

    W: np.ndarray
    coverage: float
    joint_coverage: float
    per_component: dict
    n_steps: int
    flights: list
    shipped_W: np.ndarray
    shipped_inside: float
    revision: str
    second_moment: np.ndarray
    excess_kurtosis: np.ndarray

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["W"] = self.W.tolist()
        d["shipped_W"] = self.shipped_W.tolist()
        d["second_moment"] = self.second_moment.tolist()
        d["excess_kurtosis"] = self.excess_kurtosis.tolist()
        return d


def identification_flights(quick: bool = False) -> list[tuple[str, object]]:
    """(name, scenario) of the flights W is identified from: every shipped scenario whose
    controller reads the state (the tube's W is the full-state loop's; a flight through an
    estimator, ``[estimator]``, adds its estimation error and is left out), and the envelope's
    required recoveries (initial errors, load angles, gusts; with ``quick`` the envelope's quick
    set)."""
    flights = [(name, load_scenario(name)) for name in shipped_scenarios()]
    flights = [(name, sc) for name, sc in flights if sc.estimator.type == "none"]
    base = load_scenario()
    for case in envelope_cases(base, quick):
        if case.required and case.kind in ("position", "load", "gust", "mismatch"):
            flights.append((f"envelope: {case.name}", case.scenario))
    return flights


def fly_residuals(
    flights, config: ControllerConfig, params, design: ControllerDesign, progress: bool = False
) -> list[tuple[str, np.ndarray]]:
    """Fly each (name, scenario) and return (name, residuals (n, 10)); a flight that is lost
    keeps the residuals flown until then."""
    out = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(flights), unit="flight", desc="identify W")
    try:
        for name, sc in flights:
            try:
                res = run_closed_loop(sc, config, params, design=design)
            except LostControl as exc:
                res = exc.results
            except IncompleteRun:
                raise
            out.append((name, tube_residuals(res.arrays)))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return out


def store_residuals(store: str | Path) -> list[tuple[str, np.ndarray]]:
    """(name, residuals) of every flight a campaign store keeps (``trajectories = true``)."""
    from ..campaign import TRAJECTORIES

    folder = Path(store) / TRAJECTORIES
    files = sorted(folder.glob("*.nc")) if folder.is_dir() else []
    if not files:
        raise ValueError(
            f"{store}: no stored flights in {TRAJECTORIES}/ (fly the campaign with "
            "[campaign] trajectories = true)"
        )
    return [(f"{Path(store).name}/{f.stem}", tube_residuals(Results.load(f).arrays)) for f in files]


def identify_w(residual_sets, coverage: float = 0.999, shipped_W=None) -> WIdentification:
    """Fit W (10,) as the per-component ``coverage`` quantile of |w| over the pooled
    residuals of ``residual_sets`` [(name, (n, 10))]."""
    if not 0.0 < coverage <= 1.0:
        raise ValueError(f"--coverage: expected a fraction in (0, 1], got {coverage}")
    sets = [(name, np.asarray(w, dtype=float)) for name, w in residual_sets if len(w)]
    if not sets:
        raise ValueError("no residuals: no flight logged its outer steps")
    signed = np.vstack([s for _, s in sets])
    signed = signed[np.isfinite(signed).all(axis=1)]
    w = np.abs(signed)
    W = np.quantile(w, coverage, axis=0, method="higher")
    inside = w <= W[None, :]
    shipped = np.full(N_ERROR, np.inf) if shipped_W is None else np.asarray(shipped_W, dtype=float)
    per = {
        name: {
            "max": float(w[:, j].max()),
            "p99": float(np.quantile(w[:, j], 0.99)),
            "p999": float(np.quantile(w[:, j], 0.999)),
            "inside": float(inside[:, j].mean()),
            "inside_shipped": float((w[:, j] <= shipped[j]).mean()),
        }
        for j, name in enumerate(ERROR_NAMES)
    }
    return WIdentification(
        W=W,
        coverage=float(coverage),
        joint_coverage=float(inside.all(axis=1).mean()),
        per_component=per,
        n_steps=int(w.shape[0]),
        flights=[name for name, _ in sets],
        shipped_W=shipped,
        shipped_inside=float((w <= shipped[None, :]).all(axis=1).mean()),
        revision=git_revision(),
        second_moment=signed.T @ signed / signed.shape[0],
        excess_kurtosis=np.asarray(stats.kurtosis(signed, axis=0), dtype=float),
    )


_W_LINE = re.compile(r"^W\s*=\s*\[[^\]]*\].*$", re.M)
#: The multi-line ``w_second_moment = [[...], ...]`` of ``[outer]`` (a list of 10 lists).
_M_BLOCK = re.compile(r"^w_second_moment\s*=\s*\[\s*(?:\[[^\]]*\],?\s*)*\]", re.M)


def write_controller(
    source: str | Path,
    ident: WIdentification,
    path: str | Path,
    flights: str = "",
    design: str = "",
) -> Path:
    """A copy of the controller TOML ``source`` with ``[outer] W`` replaced by ``ident.W`` (and
    ``w_second_moment`` by ``ident.second_moment`` where the file has one) and its provenance as comments above it (which flights, steps, coverage, git revision, and
    ``design``: whether the tube design exists with it); validated by loading it back. A JSON
    sidecar (``path`` + ``.json``) keeps every statistic and the flights' names."""
    from ..control.config import load_controller_config

    text = Path(source).read_text()
    if len(_W_LINE.findall(text)) != 1:
        raise ValueError(f"{source}: expected exactly one line 'W = [...]' in [outer]")
    values = ", ".join(f"{v:.6g}" for v in ident.W)
    note = (
        f"# This W replaces the one described above: identified by `tiltrotor identify-w` (git "
        f"{ident.revision}), the {ident.coverage:g} quantile of |w| per component over "
        f"{ident.n_steps} outer steps of {len(ident.flights)} flights"
        + (f" ({flights})" if flights else "")
        + f";\n# jointly {100 * ident.joint_coverage:.2f} % of the steps lie in it (the W "
        f"before covered {100 * ident.shipped_inside:.2f} %)."
        + (f"\n# {design}." if design else "")
    )
    out = _W_LINE.sub(lambda _: f"{note}\nW = [{values}]", text)
    if len(_M_BLOCK.findall(out)) == 1:  # the stochastic tube's residual distribution too
        rows = "\n".join(
            "    [" + ", ".join(f"{v:.6g}" for v in r) + "]," for r in ident.second_moment
        )
        moment = (
            f"# This w_second_moment replaces the one described above: E[w w'] over the same "
            f"{ident.n_steps} outer steps (git "
            f"{ident.revision}).\nw_second_moment = [\n{rows}\n]"
        )
        out = _M_BLOCK.sub(lambda _: moment, out)
    path = Path(path)
    path.write_text(out)
    Path(str(path) + ".json").write_text(json.dumps(ident.to_dict(), indent=1))
    load_controller_config(path)  # what was written is a valid configuration
    return path


def tightening_with(design, W) -> dict:
    """What the constraint tightening leaves of E and V with the disturbance box ``W`` (10,),
    under the tube gains K_i of ``design`` (the vertex gains do not depend on W): the least
    half-widths, over the four vertices and the horizon, of E minus R_i (4,) and of V minus
    K R_i (2,). A negative entry means E or V minus the reachable set is empty there: no tube
    MPC with these gains exists for W, whatever its terminal set."""
    from ..control.mpc import TubeMPC

    o = design.outer
    cfg = o.config
    mpc = TubeMPC(
        o.lpv.A,
        o.lpv.B,
        np.diag(cfg.Q),
        np.diag(cfg.R),
        o.P,
        cfg.E,
        cfg.V,
        np.asarray(W, dtype=float),
        o.omega.polytope.A,
        o.omega.polytope.b,
        cfg.Np,
        cfg.Nc,
        cfg.beyond_Nc,
    )
    tE, tV = [], []
    for i in range(o.lpv.A.shape[0]):
        prob, _ = mpc.problem_at(np.eye(o.lpv.A.shape[0])[i], np.zeros(mpc.n), compiled=False)
        tE.append(prob.tightened_E.min(axis=0))
        tV.append(prob.tightened_V.min(axis=0))
    tE, tV = np.min(tE, axis=0), np.min(tV, axis=0)
    return {
        "E_left": [float(v) for v in tE],
        "V_left": [float(v) for v in tV],
        "empty": bool(np.any(tE < 0) or np.any(tV < 0)),
    }


def _design_with_w(params, config: ControllerConfig, W):
    """(the design with ``config`` and the disturbance box ``W`` (10,), "") if the LMIs
    (24)-(25) and the terminal set (30) exist and certify, else (None, why not)."""
    from ..control.lmi import LMIDesignError
    from ..control.polytope import SetComputationError

    outer = dataclasses.replace(config.outer, W=tuple(float(v) for v in W))
    try:
        return get_design(params, dataclasses.replace(config, outer=outer))[0], ""
    except (LMIDesignError, SetComputationError) as exc:
        return None, str(exc)


def designs_with(params, config: ControllerConfig, W) -> bool:
    """Whether the tube design (the LMIs (24)-(25) and the terminal set (30), certified) exists
    with ``config`` and the disturbance box ``W`` (10,)."""
    return _design_with_w(params, config, W)[0] is not None


def best_coverage(
    residual_sets, params, config: ControllerConfig, lo=0.5, hi=0.999, steps=7, designs=None
) -> dict:
    """The largest per-component quantile of the residuals whose W still designs (bisection on
    [``lo``, ``hi``], ``steps`` halvings): how much of the residual a tube that exists can
    cover. ``designs(W) -> bool`` defaults to :func:`designs_with` (``params``, ``config``).

    Returns {"coverage": q or None (not even ``lo`` designs), "joint_coverage": the fraction
    of steps inside that W on every component, "W": its half-widths, "upper": the least
    quantile found not to design (None if ``hi`` designs), "tried": [(q, designed)]}.
    """
    if not 0.0 < lo < hi <= 1.0:
        raise ValueError(f"coverage bracket: expected 0 < lo < hi <= 1, got {lo}, {hi}")
    designs = designs or (lambda W: designs_with(params, config, W))
    tried = []

    def attempt(q):
        ident = identify_w(residual_sets, q)
        ok = bool(designs(ident.W))
        tried.append((float(q), ok))
        return ok, ident

    ok, ident = attempt(hi)
    if ok:
        best, upper = ident, None
    else:
        ok, ident = attempt(lo)
        if not ok:
            return {
                "coverage": None,
                "joint_coverage": None,
                "W": None,
                "upper": lo,
                "tried": tried,
            }
        best, upper = ident, hi
        a, b = lo, hi
        for _ in range(steps):
            mid = 0.5 * (a + b)
            ok, ident = attempt(mid)
            if ok:
                a, best = mid, ident
            else:
                b = upper = mid
    return {
        "coverage": best.coverage,
        "joint_coverage": best.joint_coverage,
        "W": best.W.tolist(),
        "upper": upper,
        "tried": tried,
    }


def design_with(params, config: ControllerConfig, W, scales=(1.0,)) -> list[dict]:
    """Try the tube design with ``scales`` x W: per scale, whether the LMI design and the
    terminal set (30) exist (the message of the failure otherwise), and what the tightening
    leaves of E and V (:func:`tightening_with`, with the gains of ``config``'s own design)."""
    # the configuration's own W may not design either: then there are no gains to use
    base, _ = _design_with_w(params, config, config.outer.W)
    rows = []
    for s in scales:
        Ws = tuple(float(v) * s for v in W)
        row = {"scale": float(s)}
        if base is not None:
            row["tightening"] = tightening_with(base, Ws)
        design, message = _design_with_w(params, config, Ws)
        if design is not None:
            halfspaces = design.outer.summary()["terminal_halfspaces"]
            row |= {"designed": True, "terminal_halfspaces": halfspaces, "message": ""}
        else:
            row |= {"designed": False, "message": message}
        rows.append(row)
    return rows


def run_identification(
    config: ControllerConfig,
    params,
    *,
    store: str | Path | None = None,
    with_envelope: bool = False,
    quick: bool = False,
    coverage: float = 0.999,
    try_scales: bool = False,
    find_best_coverage: bool = False,
    source: str | Path | None = None,
    out: str | Path | None = None,
    params_name: str | None = None,
    progress: bool = False,
) -> dict:
    """``tiltrotor identify-w``: pool the residuals, fit W, try the designs with it and write it.

    Parameters
    ----------
    config, params
        The controller configuration (its ``outer.W`` is the W before) and the vehicle flown.
    store : path, optional
        A campaign store whose stored flights give residuals (:func:`store_residuals`).
    with_envelope : bool
        With ``store``: also fly :func:`identification_flights` (they are flown without one).
    quick : bool
        The envelope's quick set of recoveries among those flights.
    coverage : float
        The per-component quantile of |w| in (0, 1] (:func:`identify_w`).
    try_scales : bool
        Try the tube design with 1, 0.5, 0.25 and 0.1 x W (:func:`design_with`); with ``out``
        and without it, 1 x W only (the file says whether it designs).
    find_best_coverage : bool
        Also the largest quantile whose W designs (:func:`best_coverage`).
    source, out : path, optional
        The controller TOML ``config`` was read from, and the copy with the fitted W to write
        (:func:`write_controller`, with the flights, the parameters and the design's verdict).
    params_name : str, optional
        The vehicle's parameter file as given (None: the paper's), for the provenance.
    progress : bool
        A progress bar over the flights.

    Returns
    -------
    dict
        ``"identification"``: :meth:`WIdentification.to_dict`; ``"designs"``: the rows of
        :func:`design_with` (with ``try_scales`` or ``out``); ``"best_coverage"``: that of
        :func:`best_coverage` (with ``find_best_coverage``); ``"written"``: ``out`` as a
        string (with ``out``).
    """
    flown = not store or with_envelope
    sets = store_residuals(store) if store else []
    if flown:
        design, _ = get_design(params, config)
        flights = identification_flights(quick=quick)
        sets += fly_residuals(flights, config, params, design, progress=progress)
    ident = identify_w(sets, coverage, config.outer.W)
    report = {"identification": ident.to_dict()}
    if try_scales or out:  # a written W is always tried: the file says whether it designs
        scales = (1.0, 0.5, 0.25, 0.1) if try_scales else (1.0,)
        report["designs"] = design_with(params, config, ident.W, scales)
    if find_best_coverage:
        report["best_coverage"] = best_coverage(sets, params, config)
    if out:
        which = ("the quick set" if quick else "the full set") if not store else ""
        provenance = (
            f"campaign store {store}" if store else "",
            f"the shipped scenarios and the envelope's recoveries ({which})" if flown else "",
            f"parameters {params_name or 'paper'}",
        )
        first = report["designs"][0]
        verdict = (
            "the tube design with it exists"
            if first["designed"]
            else f"the tube design with it FAILS ({first['message']})"
        )
        what = ", ".join(p for p in provenance if p)
        write_controller(source, ident, out, flights=what, design=verdict)
        report["written"] = str(out)
    return report
