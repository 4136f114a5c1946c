"""Self-contained HTML reports (plotly, its JavaScript embedded: they open offline).

:func:`run_report` reads a results file: the metrics and acceptance table, the Figs. 2-6
equivalents and the tube figure as interactive plots (names and units from the results file), an
interactive 3-D trajectory of vehicle and load, the configuration, parameters, seed, versions and
git revision, and the departures from the paper that apply to the run. :func:`campaign_html`
does the same for a campaign store. Neither simulates.
"""

from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .._config import ConfigError, from_table, get_path, read_toml, spec
from ..model.layout import POSITION
from ..model.params import PlantParameters
from ..model.plant import Plant
from ..sim.criteria import ACCEPTANCE, METRIC_UNITS, acceptance
from ..sim.results import AXES, Results, drawable
from ..sim.thresholds import Thresholds
from .estimate_error import SIGMAS, estimation_error, has_estimate

__all__ = [
    "run_report",
    "campaign_html",
    "ACCEPTANCE",
    "departures",
    "load_departures",
    "Departure",
    "DEPARTURES_PATH",
]

_MAX_POINTS = 2500  # per time series: the plots stay light; the results file has every sample


def _plotly():
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    return go, make_subplots


#: The departures from the paper, one ``[[departure]]`` table each (:class:`Departure`).
DEPARTURES_PATH = resources.files("tiltrotor") / "params" / "departures.toml"


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Departure:
    """One entry of ``params/departures.toml``: a setting whose value departs from the paper."""

    key: str = spec(doc="dotted path into the controller configuration, e.g. 'outer.V'")
    paper: Any = spec(doc="the paper's value: a number, a list of numbers, a string or a flag")
    why: str = spec(doc="the reason, as measured (docs/design-notes.md)")

    def validate(self, prefix: str) -> None:
        parts = self.key.split(".")
        if not all(p.isidentifier() for p in parts):
            raise ConfigError(
                f"{prefix}.key: expected a dotted path such as 'outer.V', got {self.key!r}"
            )
        v = self.paper
        ok = isinstance(v, str | bool) or _is_number(v)
        ok = ok or (isinstance(v, list) and len(v) > 0 and all(_is_number(e) for e in v))
        if not ok:
            raise ConfigError(
                f"{prefix}.paper: expected a finite number, a list of them, a string or true/false, "
                f"got {v!r}"
            )
        if not self.why.strip():
            raise ConfigError(f"{prefix}.why: empty; say why the setting departs from the paper")


@dataclass(frozen=True)
class Departures:
    """The file ``params/departures.toml``."""

    departure: tuple[Departure, ...] = spec(min_len=1)


def load_departures(path: str | Path | None = None) -> tuple[Departure, ...]:
    """The validated entries of ``path`` (default :data:`DEPARTURES_PATH`); a ConfigError names
    the file and the field of a malformed entry (``departure[2].why: missing key``)."""
    path = Path(str(DEPARTURES_PATH)) if path is None else Path(path)
    table = read_toml(path)  # its errors name the file
    try:
        return from_table(Departures, table).departure
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def departures(config: dict, path: str | Path | None = None) -> list[dict]:
    """The entries of ``params/departures.toml`` (or ``path``) whose configured value differs
    from the paper's: key, configured value, paper value and why."""
    entries = load_departures(path)
    where = Path(str(DEPARTURES_PATH)) if path is None else Path(path)
    out = []
    for i, d in enumerate(entries):
        node = get_path(config, d.key, f"{where}: departure[{i}].key: ")
        value = list(node) if isinstance(node, list | tuple) else node
        paper = d.paper
        differs = (
            not np.allclose(value, paper, rtol=1e-9, atol=0.0)
            if isinstance(paper, list | float | int) and not isinstance(paper, bool)
            else value != paper
        )
        if differs:
            out.append({"key": d.key, "value": value, "paper": paper, "why": d.why})
    return out


def _stride(n: int) -> int:
    return max(1, int(np.ceil(n / _MAX_POINTS)))


def _names(axis: str) -> tuple[list[str], list[str]]:
    names, units = AXES[axis]
    return list(names), list(units)


def _figures(res: Results) -> list[tuple[str, object]]:
    """The report's figures as ``(div id, plotly figure)`` in page order: Figs. 2-6, then the
    tube and the disturbance estimate where the run logged them."""
    a = res.arrays
    s = _stride(a["t"].size)
    figs = [
        ("fig2", _trajectory_3d_figure(res, s)),
        ("fig3", _disturbance_figure(res, s)),
        ("fig4", _regulated_figure(res, s)),
        ("fig5", _attitude_figure(res, s)),
        ("fig6", _inputs_figure(res, s)),
    ]
    if "outer_error" in a and a["outer_error"].size:
        figs.append(("tube", _tube_figure(res)))
    if "outer_disturbance" in a and np.any(a["outer_disturbance"]):
        figs.append(("disturbance", _estimate_figure(res, s)))
    if has_estimate(res):
        figs.append(("estimation", _estimation_figure(res, s)))
    return figs


def _scene(pts: np.ndarray) -> dict:
    """A plotly 3-D scene around the points ``pts`` (k, 3) [m]: 0.3 m of margin, at least 1 m
    per axis, equal scales on the three axes (non-finite rows ignored)."""
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo, hi = pts.min(axis=0) - 0.3, pts.max(axis=0) + 0.3  # [m] of margin
    span = np.maximum(hi - lo, 1.0)
    ratio = span / span.max()
    scene = {
        f"{c}axis": {"title": f"{c} [m]", "range": [float(lo[i]), float(lo[i] + span[i])]}
        for i, c in enumerate("xyz")
    }
    scene["aspectmode"] = "manual"
    scene["aspectratio"] = {c: float(r) for c, r in zip("xyz", ratio, strict=True)}
    return scene


def _trajectory_3d_figure(res: Results, s: int):
    """Fig. 2: the reference, the vehicle and the load in 3-D, with the cable at 12 instants.

    Parameters
    ----------
    res : Results
        The run.
    s : int
        Stride of the plotted samples.
    """
    go, _ = _plotly()
    a = res.arrays
    t, x, ref = a["t"], a["x"], a["ref"]
    ts = t[::s]
    plant = Plant(PlantParameters.from_dict(res.meta["plant_parameters"]))
    load = plant.geometry(x[::s])["load"]
    f = go.Figure()
    f.add_trace(
        go.Scatter3d(
            x=ref[::s, 0],
            y=ref[::s, 1],
            z=ref[::s, 2],
            mode="lines",
            name="reference",
            line={"dash": "dash", "color": "black"},
        )
    )
    f.add_trace(
        go.Scatter3d(
            x=x[::s, 0],
            y=x[::s, 1],
            z=x[::s, 2],
            mode="lines",
            name="vehicle",
            text=[f"t = {v:.2f} s" for v in ts],
        )
    )
    f.add_trace(
        go.Scatter3d(
            x=load[:, 0],
            y=load[:, 1],
            z=load[:, 2],
            mode="lines",
            name="load",
            text=[f"t = {v:.2f} s" for v in ts],
        )
    )
    for k in np.linspace(0, ts.size - 1, 12).astype(int):
        f.add_trace(
            go.Scatter3d(
                x=[x[k * s, 0], load[k, 0]],
                y=[x[k * s, 1], load[k, 1]],
                z=[x[k * s, 2], load[k, 2]],
                mode="lines",
                showlegend=False,
                line={"color": "gray", "width": 2},
                hoverinfo="skip",
            )
        )
    scene = _scene(np.vstack([x[::s, POSITION], load, ref[::s, POSITION]]))
    f.update_layout(title="Fig. 2: vehicle and load in 3-D", height=600, scene=scene)
    return f


def _disturbance_figure(res: Results, s: int):
    """Fig. 3: the disturbance force on the vehicle [N] (inertial), every ``s``-th sample."""
    go, _ = _plotly()
    ts, d = res.arrays["t"][::s], res.arrays["d"]
    f = go.Figure()
    for i, name in enumerate(("d_x", "d_y", "d_z")):
        f.add_trace(go.Scatter(x=ts, y=d[::s, i], name=f"{name} [N]"))
    f.update_layout(
        title="Fig. 3: disturbance force on the vehicle (inertial)",
        xaxis_title="t [s]",
        yaxis_title="force [N]",
    )
    return f


def _regulated_figure(res: Results, s: int):
    """Fig. 4: the regulated states (x, y, z, yaw) against their references, every ``s``-th
    sample."""
    go, make_subplots = _plotly()
    a = res.arrays
    ts, x, ref = a["t"][::s], a["x"], a["ref"]
    state, state_u = _names("state")
    refs, _ = _names("reference")
    rows = ((0, 0), (1, 1), (2, 2), (5, 5))
    f = make_subplots(
        rows=4,
        cols=1,
        shared_xaxes=True,
        subplot_titles=[f"{state[i]} [{state_u[i]}]" for i, _ in rows],
    )
    for r, (i, j) in enumerate(rows, start=1):
        f.add_trace(go.Scatter(x=ts, y=x[::s, i], name=f"{state[i]} [{state_u[i]}]"), r, 1)
        f.add_trace(
            go.Scatter(x=ts, y=ref[::s, j], name=f"{refs[j]} reference", line={"dash": "dash"}),
            r,
            1,
        )
    f.update_layout(title="Fig. 4: regulated variables and references", height=850)
    f.update_xaxes(title_text="t [s]", row=4, col=1)
    return f


def _attitude_figure(res: Results, s: int):
    """Fig. 5: roll and pitch (with their shaped references), tilt angles and load angles,
    every ``s``-th sample."""
    go, make_subplots = _plotly()
    a = res.arrays
    ts, x, ref = a["t"][::s], a["x"], a["ref"]
    state, state_u = _names("state")
    refs, _ = _names("reference")
    idx = (3, 4, 6, 7, 8, 9)
    f = make_subplots(
        rows=3,
        cols=2,
        shared_xaxes=True,
        subplot_titles=[f"{state[i]} [{state_u[i]}]" for i in idx],
    )
    for n, i in enumerate(idx):
        r, c = n // 2 + 1, n % 2 + 1
        f.add_trace(go.Scatter(x=ts, y=x[::s, i], name=f"{state[i]} [{state_u[i]}]"), r, c)
        if i in (3, 4):
            f.add_trace(
                go.Scatter(
                    x=ts, y=ref[::s, i], name=f"{refs[i]} reference (shaped)", line={"dash": "dash"}
                ),
                r,
                c,
            )
    f.update_layout(title="Fig. 5: attitude, tilt angles and load angles", height=750)
    return f


def _inputs_figure(res: Results, s: int):
    """Fig. 6: the four inputs, every ``s``-th sample, with the thrust and tilt-torque limits."""
    go, make_subplots = _plotly()
    ts, u = res.arrays["t"][::s], res.arrays["u"]
    inputs, input_u = _names("input")
    lo, hi = res.meta["thrust_limits"]
    tau = res.meta["tilt_torque_max"]
    f = make_subplots(
        rows=2,
        cols=2,
        shared_xaxes=True,
        subplot_titles=[f"{inputs[i]} [{input_u[i]}]" for i in range(4)],
    )
    for i in range(4):
        r, c = i // 2 + 1, i % 2 + 1
        f.add_trace(go.Scatter(x=ts, y=u[::s, i], name=f"{inputs[i]} [{input_u[i]}]"), r, c)
    for i, (a_lo, a_hi) in enumerate(((lo, hi), (lo, hi), (-tau, tau), (-tau, tau))):
        r, c = i // 2 + 1, i % 2 + 1
        for v in (a_lo, a_hi):
            f.add_hline(y=v, line={"color": "red", "dash": "dot", "width": 1}, row=r, col=c)
    f.update_layout(title="Fig. 6: inputs and actuator limits (red)", height=600)
    return f


def _tube_figure(res: Results):
    """The tube: the logged outer-loop error per axis inside the tightened bound ``E minus R_1``
    (grey band) and ``E`` (red), at the outer-loop log times (every sample)."""
    go, make_subplots = _plotly()
    a, m = res.arrays, res.meta
    to, err, tE = a["t_outer_log"], a["outer_error"], a["outer_tight_E"]
    enames, eunits = _names("E_axis")
    f = make_subplots(
        rows=4,
        cols=1,
        shared_xaxes=True,
        subplot_titles=[f"{n} error [{un}]" for n, un in zip(enames, eunits, strict=True)],
    )
    for c in range(4):
        r = c + 1
        f.add_trace(
            go.Scatter(x=to, y=tE[:, 1, c], line={"width": 0}, showlegend=False, hoverinfo="skip"),
            r,
            1,
        )
        f.add_trace(
            go.Scatter(
                x=to,
                y=-tE[:, 1, c],
                fill="tonexty",
                line={"width": 0},
                fillcolor="rgba(128,128,128,0.3)",
                name="E minus R_1",
            ),
            r,
            1,
        )
        f.add_trace(go.Scatter(x=to, y=err[:, c], name=f"e_{enames[c]} [{eunits[c]}]"), r, 1)
        for v in (m["E"][c], -m["E"][c]):
            f.add_hline(y=v, line={"color": "red", "width": 1}, row=r, col=1)
    f.update_layout(
        title="Tube: outer-loop error, tightened bound E minus R_1, E (red)", height=850
    )
    return f


def _estimate_figure(res: Results, s: int):
    """The disturbance estimate ``d_hat`` (x, y) [N] at the outer-loop log times against the
    force applied to the vehicle (every ``s``-th sample)."""
    go, make_subplots = _plotly()
    a = res.arrays
    t, d = a["t"], a["d"]
    to, dh = a["t_outer_log"], a["outer_disturbance"]
    f = make_subplots(rows=2, cols=1, shared_xaxes=True, subplot_titles=["x [N]", "y [N]"])
    for c in range(2):
        f.add_trace(
            go.Scatter(x=t[::s], y=d[::s, c], name=f"force on the vehicle, {'xy'[c]}"), c + 1, 1
        )
        f.add_trace(go.Scatter(x=to, y=dh[:, c], name=f"estimate d_hat, {'xy'[c]}"), c + 1, 1)
    f.update_layout(
        title="Disturbance estimate d_hat against the force applied to the vehicle (inertial;"
        " d_hat also absorbs what the outer model misses, e.g. the load's drag)",
        height=500,
    )
    return f


def _estimation_figure(res: Results, s: int):
    """The estimation error of the position, the yaw and the load's angles with the
    estimator's 3-sigma band (every ``s``-th sample; :mod:`tiltrotor.plots.estimate_error`)."""
    go, make_subplots = _plotly()
    e = estimation_error(res)
    inside = e.inside_fraction()
    titles = [
        f"{n} [{u}]: {100 * f:.1f} % inside"
        for n, u, f in zip(e.names, e.units, inside, strict=True)
    ]
    f = make_subplots(rows=3, cols=2, shared_xaxes=True, subplot_titles=titles)
    t = e.t[::s]
    for c in range(len(e.names)):
        row, col = c % 3 + 1, c // 3 + 1
        band = e.band[::s, c]
        f.add_trace(
            go.Scatter(
                x=np.concatenate([t, t[::-1]]),
                y=np.concatenate([band, -band[::-1]]),
                fill="toself",
                line={"width": 0},
                fillcolor="rgba(150,150,150,0.3)",
                name=f"+-{SIGMAS:g} sigma, {e.names[c]}",
            ),
            row,
            col,
        )
        f.add_trace(
            go.Scatter(x=t, y=e.error[::s, c], name=f"estimate - truth, {e.names[c]}"), row, col
        )
    f.update_layout(title=f"Estimation error and the estimator's {SIGMAS:g}-sigma band", height=800)
    return f


def _table(rows: list[list], header: list[str]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


_STYLE = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;
text-align:left;font-size:13px}th{background:#f3f3f3}.pass{color:#070}.fail{color:#b00}
pre{background:#f7f7f7;padding:1em;overflow:auto;font-size:12px;max-height:30em}
"""


def _page(title: str, sections: list[str], figs: list[tuple[str, object]]) -> str:
    import plotly.io as pio

    parts = []
    for n, (name, fig) in enumerate(figs):
        parts.append(
            pio.to_html(
                fig,
                full_html=False,
                include_plotlyjs=(n == 0),
                div_id=name,
                config={"displaylogo": False},
            )
        )
    return (
        "<!DOCTYPE html><html><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>"
        f"<h1>{html.escape(title)}</h1>" + "".join(sections) + "".join(parts) + "</body></html>"
    )


def run_report(results, out: str | Path, thresholds: Thresholds | None = None) -> Path:
    """Write the HTML report of one run to ``out``, its acceptance judged by ``thresholds``
    (the shipped ``params/thresholds.toml`` by default); returns the path."""
    res = drawable(results)
    m = res.meta
    metrics = res.metrics
    status = m.get("status", "completed")
    rows = [
        [k, _fmt(v) if k in ACCEPTANCE else v, unit, bound, "pass" if ok else "FAIL"]
        for k, v, unit, bound, ok in acceptance(metrics, status, thresholds)
    ]
    verdict = all(r[-1] == "pass" for r in rows)
    rows.append(["overall", "", "", "every row passes", "pass" if verdict else "FAIL"])
    sections = [
        f"<p>Status: <b>{html.escape(status)}</b> {html.escape(m.get('status_message', ''))}</p>",
        "<h2>Acceptance</h2>",
        _table(rows, ["metric", "value", "unit", "bound", "result"]),
        "<h2>Metrics</h2>",
        _table(
            [[k, _fmt(v), METRIC_UNITS.get(k, "")] for k, v in metrics.items()],
            ["metric", "value", "unit"],
        ),
    ]
    deps = departures(m["controller_config"])
    sections.append("<h2>Departures from the paper in this run</h2>")
    if deps:
        sections.append(
            _table(
                [[d["key"], _fmt(d["value"]), _fmt(d["paper"]), d["why"]] for d in deps],
                ["setting", "this run", "paper", "why"],
            )
        )
    else:
        sections.append("<p>None: every listed setting has the paper's value.</p>")
    plant = m.get("scenario", {}).get("plant") or {}
    if plant:
        sections.append(
            "<p>Plant mismatch (the controllers keep the nominal model): "
            + html.escape(", ".join(f"{k} x {v:g}" for k, v in plant.items()))
            + "</p>"
        )
    prov = {
        "seed": m.get("seed"),
        "git_revision": m.get("git_revision"),
        "versions": m.get("versions"),
        "design_key": m.get("design_key"),
        "timing": m.get("timing"),
        "counters": m.get("counters"),
    }
    for title, obj in (
        ("Provenance", prov),
        ("Scenario", m.get("scenario")),
        ("Controller configuration", m.get("controller_config")),
        ("Plant parameters (flown)", m.get("plant_parameters")),
        ("Design summary", m.get("design_summary")),
    ):
        text = html.escape(json.dumps(obj, indent=1, default=str))
        sections.append(f"<details><summary><b>{title}</b></summary><pre>{text}</pre></details>")
    sections.append("<h2>Figures</h2>")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    page = _page("tiltrotor run report", sections, _figures(res))
    out.write_text(page, encoding="utf-8")
    return out


def campaign_html(store, out: str | Path) -> Path:
    """Write the HTML report of a campaign store: success summary, histograms, parameter
    scatter plots and, for two-axis grids, the map of the grid. ``store`` is the store's path
    or what :func:`~tiltrotor.campaign.store.read_store` returned for it."""
    from ..campaign import SUMMARY_METRICS, grid_success, read_store, summary_table

    go, make_subplots = _plotly()
    df = read_store(store) if isinstance(store, str | Path) else store
    store = df.attrs.get("store", "the store") if not isinstance(store, str | Path) else store
    meta = df.attrs["campaign"]
    controllers = list(dict.fromkeys(df["controller"]))
    table = summary_table(df)
    sections = [
        f"<p>{len(df)} rows in {html.escape(str(store))}; success means: completed, no NaN and "
        + html.escape(json.dumps(meta["success"]))
        + "</p>",
        _table([[_fmt(v) for v in r] for r in table.itertuples(index=False)], list(table.columns)),
        "<details><summary><b>Campaign</b></summary><pre>"
        + html.escape(json.dumps(meta["description"]["campaign"], indent=1))
        + "</pre></details>",
        f"<p>git revision {html.escape(str(meta.get('git_revision')))}, versions "
        + html.escape(json.dumps(meta.get("versions")))
        + "</p>",
    ]
    figs = []
    done = df[df["status"] == "completed"]
    f = make_subplots(rows=1, cols=len(SUMMARY_METRICS), subplot_titles=list(SUMMARY_METRICS))
    for k, metric in enumerate(SUMMARY_METRICS, start=1):
        for ci, c in enumerate(controllers):
            v = done.loc[done["controller"] == c, metric]
            f.add_trace(
                go.Histogram(
                    x=v,
                    name=c,
                    legendgroup=c,
                    showlegend=k == 1,
                    opacity=0.6,
                    marker_color=f"hsl({ci * 97 % 360},60%,45%)",
                ),
                1,
                k,
            )
    f.update_layout(title="Histograms (completed runs)", barmode="overlay", height=400)
    figs.append(("histograms", f))
    params = meta["parameter_columns"]
    if params:
        f = make_subplots(rows=1, cols=len(params), subplot_titles=params)
        for k, p in enumerate(params, start=1):
            for ci, c in enumerate(controllers):
                g = df[df["controller"] == c]
                f.add_trace(
                    go.Scatter(
                        x=g[p],
                        y=g["rms_xy"],
                        mode="markers",
                        name=c,
                        legendgroup=c,
                        showlegend=k == 1,
                        marker={
                            "symbol": np.where(g["success"], "circle", "x").tolist(),
                            "color": f"hsl({ci * 97 % 360},60%,45%)",
                        },
                        text=[f"run {r}, {s}" for r, s in zip(g["run"], g["status"], strict=True)],
                    ),
                    1,
                    k,
                )
        f.update_layout(title="rms_xy [m] against each sampled parameter (x: failed)", height=380)
        figs.append(("scatter", f))
    grid = meta.get("grid", {})
    if grid and controllers:  # an empty store has no controller to map
        f = make_subplots(rows=1, cols=len(controllers), subplot_titles=controllers)
        for k, c in enumerate(controllers, start=1):
            px, xs, py, ys, rate = grid_success(df, grid, c)
            f.add_trace(
                go.Heatmap(
                    x=xs, y=ys, z=rate, zmin=0, zmax=1, colorscale="RdYlGn", showscale=k == 1
                ),
                1,
                k,
            )
            f.update_xaxes(title_text=px, row=1, col=k)
            f.update_yaxes(title_text=py, row=1, col=k)
        f.update_layout(title="Success rate per grid point (green)", height=450)
        figs.append(("grid", f))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(_page("tiltrotor campaign report", sections, figs), encoding="utf-8")
    return out
