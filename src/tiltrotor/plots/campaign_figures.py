"""Figures of a campaign store: histograms, metric-against-parameter scatter plots and, for grid
plans of two axes, a map of the grid (success per cell, like the envelope's ROA figure). They read
the store only (:func:`tiltrotor.campaign.store.read_store`)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..campaign import (  # noqa: E402
    REPORT_DIR,
    SUMMARY_METRICS,
    grid_success,
    markdown_table,
    read_store,
    summary_table,
)

__all__ = ["campaign_report", "REPORT_FILES"]

_UNITS = {
    "rms_xy": "m",
    "max_gamma_dev": "rad",
    "max_tilt": "rad",
    "saturation_seconds": "s",
    "max_load_swing": "rad",
    "max_position_error": "m",
    "position_settle_s": "s",
    "load_settle_s": "s",
}


def _label(name: str) -> str:
    unit = _UNITS.get(name)
    return f"{name} [{unit}]" if unit else name


#: The files :func:`campaign_report` may write into its directory.
REPORT_FILES = ("summary.csv", "summary.md", "histograms.png", "scatter.png", "grid.png")


def campaign_report(store, out: str | Path | None = None) -> dict:
    """Write the summary table (CSV and markdown) and the figures of a campaign store into
    ``out`` (default: ``STORE/_report``, which Parquet readers of the store skip); returns the
    summary DataFrame and the written paths. ``store`` is the store's path or what
    :func:`~tiltrotor.campaign.store.read_store` returned for it (then ``out`` is required)."""
    if isinstance(store, str | Path):
        df = read_store(store)
        out = Path(out) if out is not None else Path(store) / REPORT_DIR
    elif out is None:
        raise ValueError("campaign_report: give out with a DataFrame")
    else:
        df = store
    meta = df.attrs["campaign"]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    table = summary_table(df)
    table.to_csv(out / "summary.csv", index=False)
    (out / "summary.md").write_text(markdown_table(table) + "\n")
    written += [out / "summary.csv", out / "summary.md"]
    done = df[df["status"] == "completed"]
    controllers = list(dict.fromkeys(df["controller"]))

    fig, axes = plt.subplots(1, len(SUMMARY_METRICS), figsize=(4 * len(SUMMARY_METRICS), 3.2))
    for ax, m in zip(np.atleast_1d(axes), SUMMARY_METRICS, strict=True):
        finite = done[np.isfinite(done[m])]
        for c in controllers:
            v = finite.loc[finite["controller"] == c, m]
            if len(v):
                ax.hist(v, bins=20, alpha=0.5, label=c)
        ax.set_xlabel(_label(m))
        ax.set_ylabel("runs")
    _legend(np.atleast_1d(axes)[0])
    fig.suptitle(f"{len(df)} rows, {len(done)} completed")
    fig.tight_layout()
    written.append(_save(fig, out / "histograms.png"))

    params = meta["parameter_columns"]
    if params:
        metrics = ("rms_xy", "max_gamma_dev")
        fig, axes = plt.subplots(
            len(metrics),
            len(params),
            figsize=(3.2 * len(params), 2.8 * len(metrics)),
            squeeze=False,
        )
        for r, m in enumerate(metrics):
            for k, p in enumerate(params):
                ax = axes[r, k]
                for ci, c in enumerate(controllers):
                    g = df[df["controller"] == c]
                    ok = g["success"].astype(bool)
                    kw = {"color": f"C{ci}"}
                    ax.scatter(g.loc[ok, p], g.loc[ok, m], s=8, label=c, **kw)
                    ax.scatter(
                        g.loc[~ok, p], g.loc[~ok, m], s=16, marker="x", label=f"{c} failed", **kw
                    )
                ax.set_xlabel(p, fontsize=8)
                if k == 0:
                    ax.set_ylabel(_label(m))
        _legend(axes[0, 0], fontsize=7)
        fig.tight_layout()
        written.append(_save(fig, out / "scatter.png"))

    grid = meta.get("grid", {})
    if grid and controllers:  # an empty store has no controller to map
        fig, axes = plt.subplots(
            1, len(controllers), figsize=(5 * len(controllers), 4), squeeze=False
        )
        for ax, c in zip(axes[0], controllers, strict=True):
            px, xs, py, ys, rate = grid_success(df, grid, c)
            mesh = ax.pcolormesh(_edges(xs), _edges(ys), rate, cmap="RdYlGn", vmin=0, vmax=1)
            ax.set_xlabel(px)
            ax.set_ylabel(py)
            if not py:
                ax.set_yticks([])
            ax.set_title(f"{c}: success rate per grid point")
        fig.colorbar(mesh, ax=axes[0].tolist(), shrink=0.8)
        written.append(_save(fig, out / "grid.png"))
    return {"summary": table, "files": written}


def _legend(ax, **kw) -> None:
    """A legend when something is labelled (an empty store plots nothing)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _edges(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
