"""Figures: the paper's Figs. 4-6 style (x and y against their references), the demo's
real-time vs virtual-time figure, and the robustness sweeps.

Compensated runs are drawn solid (blue), uncompensated dashed (red), references black.
Every axis carries its unit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

Trace = Mapping[str, Sequence[float]]
"""Equally long sequences by name (``t``, ``x``, ``y``, ``z``, ``x_ref``, ...)."""


def _save(fig: Figure, path: Path | str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def tracking_figure(path: Path | str, title: str, runs: Sequence[Mapping[str, Any]], *, t_from: float = 0.0,
                    ylim: tuple[float, float] = (-1.2, 0.6)) -> Path:
    """Write a two-panel (x, y) tracking figure.

    Parameters
    ----------
    path : output PNG path.
    title : figure title.
    runs : dicts with keys ``t``, ``x``, ``y``, ``x_ref``, ``y_ref`` (sequences), ``label``
        and ``style`` (``"solid"`` or ``"dashed"``), optional ``crash_t``.
    """
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ref_drawn = False
    for run in runs:
        dashed = run.get("style") == "dashed"
        color = "tab:red" if dashed else "tab:blue"
        ls = "--" if dashed else "-"
        for ax, key in zip(axes, ("x", "y"), strict=False):
            if not ref_drawn:
                ax.plot(run["t"], run[f"{key}_ref"], color="k", lw=1.2, label="reference")
            ax.plot(run["t"], run[key], ls, color=color, lw=1.3, label=run["label"])
            if run.get("crash_t") is not None:
                ax.axvline(run["crash_t"], color=color, ls=":", lw=1)
        ref_drawn = True
    lo = min([ylim[0]] + [max(-3.0, min(r[k])) for r in runs for k in ("x", "y") if len(r[k])])
    hi = max([ylim[1]] + [min(3.0, max(r[k])) for r in runs for k in ("x", "y") if len(r[k])])
    for ax, key in zip(axes, ("x", "y"), strict=False):
        ax.set_ylabel(f"{key} (m)")
        ax.set_ylim(lo - 0.05, hi + 0.05)
        ax.grid(True, alpha=0.3)
        ax.set_xlim(left=t_from)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


REAL_STYLE: dict[str, Any] = {"color": "tab:blue", "ls": "-", "lw": 1.6}
"""Real time (wall clock, separate processes) in the demo figure."""
VIRTUAL_STYLE: dict[str, Any] = {"color": "tab:orange", "ls": (0, (4, 2)), "lw": 1.6}
"""Virtual time (same case, same seed) in the demo figure."""


def _window(tr: Trace, keys: Sequence[str], t_from: float, t_to: float) -> dict[str, np.ndarray]:
    t = np.asarray(tr["t"], float)
    m = (t >= t_from) & (t <= t_to)
    return {"t": t[m], **{k: np.asarray(tr[k], float)[m] for k in keys if k in tr and len(tr[k]) == len(t)}}


def _on_grid(tr: Trace, key: str, grid: np.ndarray) -> np.ndarray:
    """``tr[key]`` linearly interpolated onto ``grid`` (NaN outside the trace)."""
    t = np.asarray(tr["t"], float)
    v = np.asarray(tr[key], float)
    ok = np.isfinite(t) & np.isfinite(v)
    if ok.sum() < 2:
        return np.full(grid.shape, np.nan)
    out: np.ndarray = np.interp(grid, t[ok], v[ok], left=np.nan, right=np.nan)
    return out


def demo_figure(path: Path | str, title: str, real: Trace, virtual: Trace | None = None,
                seeds: Sequence[Trace] = (), *, tilt_max: float, t_from: float, t_to: float,
                notes: Sequence[str] = (), z_ref: float | None = None) -> Path:
    """The demo's figure: one wall-time flight against the virtual-time run of the same case.

    Panels (shared time axis, from ``t_from``: the hover before the first step is cropped):
    x and y against their references (real time solid, virtual time dashed); the difference
    real time - virtual time for x and y, over the band the virtual-time runs of the other
    ``seeds`` span around the same-seed run (seed-to-seed spread: what "agree" can mean);
    altitude z; the attitude commands phi_r, theta_r with the station's tilt limit
    ``tilt_max`` (rad). ``notes``: lines of metrics written on the figure (monospace).

    ``real`` / ``virtual``: ``t`` (s, scenario clock), ``x``, ``y``, ``x_ref``, ``y_ref``,
    ``z``, ``phi_r``, ``theta_r`` (m, rad); ``seeds``: ``t``, ``x``, ``y``.
    """
    keys = ("x", "y", "x_ref", "y_ref", "z", "z_ref", "phi_r", "theta_r")
    rt = _window(real, keys, t_from, t_to)
    vt = _window(virtual, keys, t_from, t_to) if virtual is not None else None
    n_notes = len(notes)
    heights = [2.2, 2.2, 1.7, 1.3, 1.7]
    fig = plt.figure(figsize=(9.5, 12.0 + 0.17 * n_notes))
    top = 1.0 - (0.45 + 0.17 * n_notes) / fig.get_figheight()
    gs = fig.add_gridspec(len(heights), 1, height_ratios=heights, hspace=0.12,
                          left=0.1, right=0.97, top=top, bottom=0.05)
    axes: list[Axes] = [fig.add_subplot(gs[0])]
    axes += [fig.add_subplot(gs[i], sharex=axes[0]) for i in range(1, len(heights))]
    ax_x, ax_y, ax_e, ax_z, ax_c = axes

    for ax, k in ((ax_x, "x"), (ax_y, "y")):
        ax.plot(rt["t"], rt[f"{k}_ref"], color="k", lw=1.0, label="reference (x_r, y_r)")
        ax.plot(rt["t"], rt[k], label="real time (wall clock, 3 processes)", **REAL_STYLE)
        if vt is not None:
            ax.plot(vt["t"], vt[k], label="virtual time (same case, same seed)", **VIRTUAL_STYLE)
        ax.set_ylabel(f"{k} (m)")
    ax_x.legend(loc="upper right", fontsize=8, ncol=3, framealpha=0.9)
    for ax in (ax_x, ax_y):
        lo = min(float(np.nanmin(rt["x"])), float(np.nanmin(rt["y"])), -1.0) if len(rt["t"]) else -1.0
        hi = max(float(np.nanmax(rt["x"])), float(np.nanmax(rt["y"])), 0.1) if len(rt["t"]) else 0.1
        ax.set_ylim(max(-3.0, lo) - 0.08, min(3.0, hi) + 0.15)

    # real - virtual, over the seed-to-seed band
    if vt is not None and len(vt["t"]):
        grid = vt["t"]
        span = 0.01
        for k, color in (("x", "tab:purple"), ("y", "tab:green")):
            base = vt[k]
            if seeds:
                diffs = np.array([_on_grid(s, k, grid) - base for s in seeds])
                with np.errstate(all="ignore"):
                    lo_b, hi_b = np.nanmin(diffs, axis=0), np.nanmax(diffs, axis=0)
                ax_e.fill_between(grid, lo_b, hi_b, color=color, alpha=0.2, lw=0,
                                  label=f"{k}: other seeds − same seed (virtual, {len(seeds)} seeds)")
                span = max(span, float(np.nanmax(np.abs(diffs))))
            d = _on_grid(real, k, grid) - base
            ax_e.plot(grid, d, color=color, lw=1.3, label=f"{k}: real time − virtual time")
            if np.isfinite(d).any():
                span = max(span, float(np.nanmax(np.abs(d))))
        ax_e.axhline(0.0, color="k", lw=0.6)
        ax_e.set_ylim(-1.1 * span, 1.75 * span)
        ax_e.legend(loc="upper right", fontsize=7.5, ncol=2, framealpha=0.9)
    else:
        ax_e.text(0.5, 0.5, "no virtual-time run (--no-compare)", ha="center", va="center",
                  transform=ax_e.transAxes, color="0.4")
    ax_e.set_ylabel("difference (m)")

    if "z" in rt:
        if z_ref is not None:
            ax_z.axhline(z_ref, color="k", lw=1.0, label=f"z_r = {z_ref:g} m")
        ax_z.plot(rt["t"], rt["z"], label="real time (mocap)", **REAL_STYLE)
        if vt is not None and "z" in vt:
            ax_z.plot(vt["t"], vt["z"], label="virtual time", **VIRTUAL_STYLE)
        zs = np.concatenate([rt["z"], vt["z"] if vt is not None and "z" in vt else []])
        zs = zs[np.isfinite(zs)]
        if len(zs):
            pad = max(0.01, 0.15 * float(np.ptp(zs)))
            ax_z.set_ylim(float(zs.min()) - pad, float(zs.max()) + 0.9 * float(np.ptp(zs)) + pad)
        ax_z.legend(loc="upper right", fontsize=7.5, ncol=3, framealpha=0.9)
    ax_z.set_ylabel("z (m)")

    # commands of the real-time flight (the virtual ones are alike: see x, y and the
    # difference panel), against the station's saturation
    for k, color, name in (("theta_r", "tab:blue", "θ_r (pitch, drives x)"),
                           ("phi_r", "tab:red", "φ_r (roll, drives y)")):
        if k in rt:
            ax_c.plot(rt["t"], rt[k], color=color, lw=1.0, label=f"{name}, real time")
    for s in (1, -1):
        ax_c.axhline(s * tilt_max, color="k", ls=(0, (2, 2)), lw=1.2,
                     label=f"station tilt limit ±{tilt_max:g} rad" if s > 0 else None)
    ax_c.set_ylim(-1.2 * tilt_max, 1.75 * tilt_max)
    ax_c.set_ylabel("command (rad)")
    ax_c.legend(loc="upper right", fontsize=7.5, ncol=3, framealpha=0.9)
    ax_c.set_xlabel(f"scenario time (s; take-off at 0 s, hover before {t_from:g} s not shown)")

    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.set_xlim(t_from, t_to)
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    fig.suptitle(title, y=1.0 - 0.12 / fig.get_figheight(), va="top")
    if notes:
        fig.text(0.1, 1.0 - 0.42 / fig.get_figheight(), "\n".join(notes), va="top", ha="left",
                 family="monospace", fontsize=8.2,
                 bbox={"boxstyle": "round", "facecolor": "0.96", "edgecolor": "0.7"})
    return _save(fig, path)


def sweep_figure(path: Path | str, title: str, xlabel: str, series: Mapping[str, tuple[Sequence[float], Sequence[float]]],
                 ylabel: str = "IAE x + IAE y (m s)", *, labels: Mapping[str, str] | None = None,
                 xscale: float = 1.0) -> Path:
    """Line plot of a metric against a swept parameter, one line per series.

    ``xlabel`` / ``ylabel`` carry the units; ``xscale`` multiplies the swept values for
    display (e.g. 100 for a probability shown in %); ``labels`` renames series in the legend.
    """
    fig, ax = plt.subplots(figsize=(7, 4))
    ticks: set[float] = set()
    for label, (xs, ys) in series.items():
        ax.plot([v * xscale for v in xs], ys, "o-", label=(labels or {}).get(label, label))
        ticks.update(v * xscale for v in xs)
    ax.set_xticks(sorted(ticks))  # the swept values
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    top = max((max(ys) for _, ys in series.values() if len(ys)), default=1.0)
    ax.set_ylim(0.0, 1.45 * top)  # room for the legend above the lines
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", framealpha=0.9)
    fig.tight_layout()
    return _save(fig, path)
