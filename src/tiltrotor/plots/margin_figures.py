"""The margins figure, drawn from ``tiltrotor margins``' JSON results (never linearises).

One page a control engineer reads at a glance (issue 31): at every operating point the sensor
delay margin, and each plant input's disk gain and phase margins, against their targets (the
hover target at hover, the every-point target elsewhere); unstable points marked with their
spectral radius; and each loop's disk margin against frequency at hover and at the point where
that loop is weakest (the curve's minimum is the loop's margin, :func:`disk_gain_db`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_margins", "disk_gain_db", "margin_figure_paths", "is_margins_results"]

#: The formats :func:`plot_margins` writes.
_FORMATS = (".png", ".pdf")
_TARGET = {"color": "k", "ls": "--", "lw": 1}
#: The loops' colours: none of them red, which marks what misses its target.
_LOOP_COLORS = ("tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:olive", "tab:cyan")


def is_margins_results(data: dict) -> bool:
    """Whether ``data`` is the JSON object of :func:`~tiltrotor.analysis.margins.run_margins`."""
    return isinstance(data, dict) and {"points", "targets", "all_meet_targets"} <= data.keys()


def disk_gain_db(alpha) -> np.ndarray:
    """The gain margin [dB] of a balanced disk of size ``alpha`` (any shape): the same
    conversion as the margins' own (20 log10((1 + a/2) / (1 - a/2)); inf from alpha = 2)."""
    a = np.asarray(alpha, dtype=float) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(a >= 1, np.inf, 20 * np.log10((1 + a) / (1 - a)))


def margin_figure_paths(out_dir: str | Path, stem: str = "margins") -> list[Path]:
    """The files :func:`plot_margins` writes: ``stem`` .png and .pdf in ``out_dir``."""
    return [Path(out_dir) / f"{stem}{ext}" for ext in _FORMATS]


def _load(results) -> dict:
    if isinstance(results, dict):
        data = results
    else:
        data = json.loads(Path(results).read_text())
    if not is_margins_results(data):
        raise ValueError(f"{results}: not the results of `tiltrotor margins` (points, targets)")
    return data


def _bars(ax, names, values, ok, target_of, label, unit_scale=1.0):
    x = np.arange(len(names))
    vals = np.array([v * unit_scale if math.isfinite(v) else np.nan for v in values])
    ax.bar(x, np.nan_to_num(vals), color=["tab:green" if k else "tab:red" for k in ok])
    for i, n in enumerate(names):
        t = target_of(n) * unit_scale
        ax.plot([i - 0.45, i + 0.45], [t, t], **_TARGET)
    ax.set_ylabel(label)
    ax.set_xticks(x, [])
    ax.grid(axis="y", alpha=0.3)


def plot_margins(
    results: dict | str | Path, out_dir: str | Path, stem: str = "margins"
) -> list[Path]:
    """Draw the margins figure (:func:`margin_figure_paths`) into ``out_dir`` from margins
    results (a dict or the JSON file ``tiltrotor margins --out`` wrote). Returns the paths
    written."""
    data = _load(results)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pts, t = data["points"], data["targets"]
    names = [p["point"]["name"] for p in pts]
    loops = list(pts[0]["loops"]) if pts else []
    hover = [n == "hover" for n in names]
    fig = plt.figure(figsize=(13, 12))
    grid = fig.add_gridspec(4, 2, height_ratios=[1, 1, 1, 1.3], hspace=0.75, wspace=0.25)
    # 1. the sensor delay margin [ms] against its target
    ax = fig.add_subplot(grid[0, :])
    delay = [p["sensor_delay_margin"] for p in pts]
    _bars(
        ax,
        names,
        delay,
        [d >= t["delay_margin"] for d in delay],
        lambda n: t["delay_margin"],
        "sensor delay\nmargin [ms]",
        1e3,
    )
    for i, p in enumerate(pts):
        if not p["stable"]:
            ax.text(i, 0, f"unstable\nrho {p['spectral_radius']:.3f}", ha="center", va="bottom",
                    fontsize=7, color="tab:red")  # fmt: skip
    ax.set_title(
        "Margins per operating point (bars) against their targets (dashed); red: below target"
    )
    # 2-3. the disk gain [dB] and phase [deg] margins per loop
    for row, (key, label, hov, every) in enumerate(
        (
            ("gain_db", "disk gain\nmargin [dB]", t["hover_gain_db"], t["gain_db"]),
            ("phase_deg", "disk phase\nmargin [deg]", t["hover_phase_deg"], t["phase_deg"]),
        ),
        start=1,
    ):
        ax = fig.add_subplot(grid[row, :])
        width = 0.8 / max(len(loops), 1)
        for j, loop in enumerate(loops):
            vals = np.array([min(p["loops"][loop][key], 1e3) for p in pts])
            target = np.where(hover, hov, every)
            x = np.arange(len(pts)) + (j - (len(loops) - 1) / 2) * width
            color = _LOOP_COLORS[j % len(_LOOP_COLORS)]
            bars = ax.bar(x, vals, width, label=loop, color=color)
            for b, v, tg in zip(bars, vals, target, strict=True):
                if v < tg:  # below its target: hatched, outlined in red
                    b.set_hatch("///")
                    b.set_edgecolor("tab:red")
        for i, h in enumerate(hover):
            tg = hov if h else every
            ax.plot([i - 0.45, i + 0.45], [tg, tg], **_TARGET)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
        ax.set_xticks(np.arange(len(pts)), [] if row == 1 else names, rotation=35, ha="right",
                      fontsize=8)  # fmt: skip
        if row == 1:
            ax.legend(fontsize=8, ncol=len(loops) + 1, loc="lower center", bbox_to_anchor=(0.5, 1.0),
                      title="hatched: below target", title_fontsize=8)  # fmt: skip
    # 4. each loop's disk margin against frequency: at hover, and where the loop is weakest
    w = np.asarray(data.get("disk_frequencies", []), dtype=float)
    for col, which in enumerate(("hover", "weakest")):
        ax = fig.add_subplot(grid[3, col])
        for j, loop in enumerate(loops):
            cand = [p for p, h in zip(pts, hover, strict=True) if h] if which == "hover" else pts
            with_curve = [p for p in cand if p["loops"][loop].get("curve")]
            if not with_curve or w.size == 0:
                continue
            p = min(with_curve, key=lambda q, lp=loop: q["loops"][lp]["alpha"])
            gain = disk_gain_db(p["loops"][loop]["curve"])
            tag = "" if which == "hover" else f" ({p['point']['name']})"
            ax.semilogx(w / (2 * math.pi), gain, label=f"{loop}{tag}",
                        color=_LOOP_COLORS[j % len(_LOOP_COLORS)])  # fmt: skip
        tg = t["hover_gain_db"] if which == "hover" else t["gain_db"]
        ax.axhline(tg, **_TARGET)
        ax.set_ylim(0, 3 * tg)
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("disk gain margin [dB]")
        ax.set_title(
            "each loop's disk margin at hover"
            if which == "hover"
            else "each loop at its weakest stable point"
        )
        ax.grid(alpha=0.3, which="both")
        if ax.lines[:-1]:  # a curve beside the target line
            ax.legend(fontsize=7)
    verdict = "all points meet the targets" if data["all_meet_targets"] else "targets NOT met"
    fig.suptitle(f"tiltrotor margins: {verdict}", fontsize=12)
    paths = margin_figure_paths(out_dir, stem)
    for p in paths:
        fig.savefig(p, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return paths
