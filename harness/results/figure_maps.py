"""The KE-ratio maps of the (M, V) plane (Fig. 2a / 4a, and the local-distribution maps of
sweep --uncertainty), and the plotting helpers every figure uses (harness/results/figures.py
draws the histories and writes the set)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..paper import DAMPING


#: The paper's named impact conditions (log10 M/M0, log10 V/V0), per figure panel.
NAMED = {
    "undamped": {"fig3a": (-1.0, 0.75, "3a worst"), "fig3b": (-0.625, 0.25, "3b good"),
                 "fig3c": (0.75, 0.75, "3c poor")},
    "damped": {"fig5a": (-1.0, 0.75, "5a worst"), "fig5b": (-0.25, 0.25, "5b best"),
               "fig5c": (0.75, 0.75, "5c poor")},
}
MAP_FIG = {"undamped": "fig2", "damped": "fig4"}
DETAIL_FIG = {"undamped": "fig3", "damped": "fig5"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, out: Path, name: str, formats) -> list[Path]:
    paths = []
    for fmt in formats:
        p = out / f"{name}.{fmt}"
        fig.savefig(p, dpi=150 if fmt == "png" else None, bbox_inches="tight")
        paths.append(p)
    _plt().close(fig)
    return paths


def _grid(rows: list[dict], key: str):
    """rows -> (log10 M axis, log10 V axis, array [iv, im] of row[key]) for a full grid."""
    lm = sorted({r["log10_mass_ratio"] for r in rows})
    lv = sorted({r["log10_velocity_ratio"] for r in rows})
    z = np.full((len(lv), len(lm)), np.nan)
    im = {x: i for i, x in enumerate(lm)}
    iv = {x: i for i, x in enumerate(lv)}
    for r in rows:
        val = r.get(key)
        if isinstance(val, bool):
            val = float(val)
        elif isinstance(val, str):
            val = 1.0 if val else 0.0
        z[iv[r["log10_velocity_ratio"]], im[r["log10_mass_ratio"]]] = val
    return np.array(lm), np.array(lv), z


def _edges(centres: np.ndarray) -> np.ndarray:
    if centres.size == 1:
        return np.array([centres[0] - 0.0625, centres[0] + 0.0625])
    mid = 0.5 * (centres[1:] + centres[:-1])
    return np.concatenate([[2 * centres[0] - mid[0]], mid, [2 * centres[-1] - mid[-1]]])


def _map_axes(ax, xe, ye, xlabel: str, ylabel: str) -> None:
    """Log axes spanning the cells' edges xe, ye, labelled (every map of the (M, V) plane)."""
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)


def ratio_colormap(log_min: float, log_max: float):
    """Grey (ratio < 1, bistable worse) through white at 1 to blue (bistable better)."""
    from matplotlib.colors import LinearSegmentedColormap, TwoSlopeNorm
    import matplotlib
    log_min = min(log_min, -1e-3)
    log_max = max(log_max, 1e-3)
    greys = matplotlib.colormaps["Greys"]
    blues = matplotlib.colormaps["Blues"]
    lo = [greys(x) for x in np.linspace(0.55, 0.0, 128)]
    hi = [blues(x) for x in np.linspace(0.0, 1.0, 128)]
    hi[0] = lo[-1] = (1.0, 1.0, 1.0, 1.0)
    cmap = LinearSegmentedColormap.from_list("ratio", lo + hi)
    return cmap, TwoSlopeNorm(vmin=log_min, vcenter=0.0, vmax=log_max)


#: Up to this many cells per axis a map prints each cell's value in it (the paper's 15 x 15);
#: a finer map (sweep --grid-step) is read from its colours and contour.
ANNOTATE_MAX = 20


def plot_ratio_map(rows: list[dict], damping: str, out: Path, formats=("png", "pdf"),
                   name: str | None = None, title: str | None = None,
                   column: str = "ke_ratio") -> list[Path]:
    """Fig. 2a / 4a: KE ratio map with quality marks and named points (column: the one shown,
    e.g. local_median for the median over the local distribution). Any grid the sweep ran
    (--grid-step): cell values are printed up to ANNOTATE_MAX cells per axis."""
    plt = _plt()
    ok = [r for r in rows if r.get("status", "ok") == "ok"]
    lm, lv, z = _grid(rows, column)
    _, _, sens = _grid(rows, "sensitive")
    _, _, flag = _grid(rows, "flag")
    with np.errstate(divide="ignore", invalid="ignore"):
        lz = np.log10(z)
    finite = lz[np.isfinite(lz)]
    cmap, norm = ratio_colormap(float(finite.min()), float(finite.max()))
    xe, ye = 10.0 ** _edges(lm), 10.0 ** _edges(lv)
    fig, ax = plt.subplots(figsize=(7.6, 6.2))
    mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(lz), cmap=cmap, norm=norm, shading="flat",
                         edgecolors="none")
    _quality_marks(ax, plt, xe, ye, lz, sens, flag)
    if lm.size > 1 and lv.size > 1 and np.isfinite(lz).all():
        ax.contour(10 ** lm, 10 ** lv, lz, levels=[0.0], colors="k", linewidths=1.2)
    if max(lm.size, lv.size) <= ANNOTATE_MAX:
        _cell_values(ax, lm, lv, z, lz, norm)
    _reference_points(ax, damping, ok, column)
    _map_axes(ax, xe, ye, r"impactor mass $M/M_0$  ($M_0$ = 0.1878 kg)",
              r"impact velocity $V/V_0$  ($V_0$ = 3.590 m/s)")
    _ratio_legend(fig, ax, mesh, norm, sens, flag)
    letter = "Fig. 2a" if damping == "undamped" else "Fig. 4a"
    eta = DAMPING[damping]
    ax.set_title(title or f"{letter}: KE ratio, {damping} (eta = {eta:g} N s/m), N = 100", fontsize=10)
    return _save(fig, out, name or f"{MAP_FIG[damping]}a_ke_ratio_{damping}", formats)


def _quality_marks(ax, plt, xe, ye, lz, sens, flag) -> None:
    """Failed cells (no finite ratio) red, sensitive cells hatched, flagged cells outlined."""
    failed = ~np.isfinite(lz)
    for iv, im in zip(*np.nonzero(failed)):
        ax.add_patch(plt.Rectangle((xe[im], ye[iv]), xe[im + 1] - xe[im], ye[iv + 1] - ye[iv],
                                   facecolor="red", edgecolor="none", alpha=0.6))
    for iv, im in zip(*np.nonzero(np.nan_to_num(sens) > 0)):
        ax.add_patch(plt.Rectangle((xe[im], ye[iv]), xe[im + 1] - xe[im], ye[iv + 1] - ye[iv],
                                   fill=False, hatch="////", edgecolor=(0.35, 0.35, 0.35),
                                   linewidth=0))
    for iv, im in zip(*np.nonzero(np.nan_to_num(flag) > 0)):
        if failed[iv, im]:
            continue
        ax.add_patch(plt.Rectangle((xe[im], ye[iv]), xe[im + 1] - xe[im], ye[iv + 1] - ye[iv],
                                   fill=False, edgecolor="tab:red", linewidth=1.6, zorder=3))


def _cell_values(ax, lm, lv, z, lz, norm) -> None:
    """Each cell's value printed in it (light text on the darkest blues)."""
    for iv in range(lv.size):
        for im in range(lm.size):
            if np.isfinite(z[iv, im]):
                v = z[iv, im]
                txt = f"{v:.2g}" if v < 10 else f"{v:.0f}"
                dark = norm(lz[iv, im]) > 0.8
                ax.text(10 ** lm[im], 10 ** lv[iv], txt, ha="center", va="center", fontsize=4.6,
                        color="white" if dark else "0.15")


def _reference_points(ax, damping, ok, column) -> None:
    """The paper's named points, the nominal (M0, V0) and our best cell."""
    for key, (pm, pv, label) in NAMED[damping].items():
        ax.plot(10 ** pm, 10 ** pv, marker="o", mfc="none", mec="tab:purple", ms=13, mew=1.6)
        dx = -9 if pm > 0.3 else 9
        dy = -14 if pv > 0.5 else 8
        ax.annotate(label, (10 ** pm, 10 ** pv), xytext=(dx, dy), textcoords="offset points",
                    ha="right" if dx < 0 else "left", color="tab:purple", fontsize=8,
                    fontweight="bold", bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none",
                                                 alpha=0.8))
    ax.plot(1, 1, marker="s", mfc="none", mec="tab:orange", ms=13, mew=1.6)
    ax.annotate("M0, V0", (1, 1), xytext=(8, -12), textcoords="offset points", color="tab:orange",
                fontsize=8, fontweight="bold")
    if ok:
        best = max((r for r in ok if math.isfinite(r[column])), key=lambda r: r[column])
        ax.plot(best["mass_ratio"], best["velocity_ratio"], marker="*", color="gold", mec="k", ms=14)


def _ratio_legend(fig, ax, mesh, norm, sens, flag) -> None:
    """The colour bar (ticks at round ratios) and the legend of the marks."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    cb = fig.colorbar(mesh, ax=ax, pad=0.02)
    cb.set_label("KE ratio (linear / bistable), max KE at layer N/2  [–]")
    ticks = [t for t in (0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50)
             if norm.vmin <= math.log10(t) <= norm.vmax]
    cb.set_ticks([math.log10(t) for t in ticks])
    cb.set_ticklabels([f"{t:g}" for t in ticks])
    n_sens = int(np.nansum(np.nan_to_num(sens) > 0))
    n_flag = int(np.nansum(np.nan_to_num(flag) > 0))
    handles = [Line2D([], [], color="k", lw=1.2, label="ratio = 1"),
               Patch(facecolor="white", edgecolor="0.35", hatch="////",
                     label=f"sensitive: 1e-9 in V moves it > 1e-3 ({n_sens})"),
               Patch(facecolor="none", edgecolor="tab:red", linewidth=1.6,
                     label=f"flagged: not converged ({n_flag})"),
               Line2D([], [], ls="", marker="o", mfc="none", mec="tab:purple", ms=9, label="paper's named points"),
               Line2D([], [], ls="", marker="*", color="gold", mec="k", ms=11, label="our best cell")]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=7,
              frameon=False)


def has_local(rows) -> bool:
    """Whether a sweep carries the local distribution (sweep --uncertainty)."""
    return any(math.isfinite(r.get("local_median", float("nan"))) for r in rows)


def plot_local_maps(rows: list[dict], damping: str, out: Path, formats=("png", "pdf")) -> list[Path]:
    """The median of each cell's local distribution (the KE ratio map a drop test with that
    input uncertainty sees) and the width of its p10..p90 band, p90 / p10."""
    plt = _plt()
    u = next(r["local_uncertainty"] for r in rows if math.isfinite(r.get("local_median", math.nan)))
    n = max(int(r.get("local_n", 0) or 0) for r in rows)
    fig_no = MAP_FIG[damping]
    paths = plot_ratio_map(rows, damping, out, formats, column="local_median",
                           name=f"{fig_no}a_local_median_{damping}",
                           title=f"median KE ratio over M, V within ±{u:.0%} ({n} samples per cell), "
                                 f"{damping}")
    lm, lv, p10 = _grid(rows, "local_p10")
    _, _, p90 = _grid(rows, "local_p90")
    with np.errstate(divide="ignore", invalid="ignore"):
        band = np.log10(p90 / p10)
    xe, ye = 10.0 ** _edges(lm), 10.0 ** _edges(lv)
    fig, ax = plt.subplots(figsize=(7.6, 6.2))
    mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(band), cmap="magma_r", shading="flat",
                         vmin=0.0, vmax=max(float(np.nanmax(band)), 1e-3))
    for iv in range(lv.size):
        for im in range(lm.size):
            if np.isfinite(band[iv, im]):
                v = 10 ** band[iv, im]
                ax.text(10 ** lm[im], 10 ** lv[iv], f"{v:.2g}" if v < 10 else f"{v:.0f}",
                        ha="center", va="center", fontsize=4.6,
                        color="white" if band[iv, im] > 0.6 * np.nanmax(band) else "0.15")
    _map_axes(ax, xe, ye, r"impactor mass $M/M_0$", r"impact velocity $V/V_0$")
    cb = fig.colorbar(mesh, ax=ax, pad=0.02)
    cb.set_label("log10(p90 / p10) of the KE ratio  [–]")
    ax.set_title(f"spread of the KE ratio over M, V within ±{u:.0%}: p90 / p10 per cell, {damping}",
                 fontsize=10)
    return paths + _save(fig, out, f"{fig_no}a_local_band_{damping}", formats)
