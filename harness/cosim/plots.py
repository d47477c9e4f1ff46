"""The co-simulation's figures: error against the step, and the histories of one run."""
from __future__ import annotations

from pathlib import Path

from .scenario import Scenario
from .study import QUANTITIES, SCHEMES


#: the two compared quantities' names in the panels' titles
_TITLES = {"peak_contact_force": "peak contact force", "ke_mid_max": "max KE at layer N/2"}


def _error_curve(ax, rows, q, top, colour, fmt, label, unstable_shift=1.0, **style):
    """One error-against-H curve of rows (one scheme, sorted by H): |rel_err_q| of the stable
    runs, and an x at ``top`` for each unstable one (H scaled by unstable_shift so that several
    schemes' markers stand side by side)."""
    ok = [r for r in rows if not r["unstable"]]
    ax.loglog([r["H"] for r in ok], [max(abs(r[f"rel_err_{q}"]), 1e-12) for r in ok],
              fmt, color=colour, label=label, **style)
    bad = [r for r in rows if r["unstable"]]
    if bad:
        ax.loglog([r["H"] * unstable_shift for r in bad], [top] * len(bad), "x", color=colour,
                  ms=9, mew=2)


def _error_axes(ax, hs, target, top, title):
    """An error-against-H panel's furniture: the target line, the line marking unstable runs,
    labels and grid."""
    ax.axhline(target, color="k", lw=0.8, ls="--")
    ax.axhline(top, color="r", lw=0.5, ls=":")
    ax.text(hs[0], top * 1.25, "x: unstable (diverged or energy created)", fontsize=8, color="r")
    ax.set_xlabel("communication step H [s]")
    ax.set_title(f"relative error of the {title}")
    ax.grid(True, which="both", alpha=0.3)


#: where the panels of an error figure mark the unstable runs
_TOP = 10.0


def _error_figure(path):
    """(pyplot, figure, axes, path) of an error-against-H figure: one panel per quantity."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3), sharey=True)
    return plt, fig, axes, path


def _finish_error_figure(plt, fig, axes, path, y_low, legend_size, title) -> Path:
    """The shared y axis, the legend and the title; written to path."""
    axes[0].set_ylabel("|co-simulation / monolithic - 1|")
    axes[0].set_ylim(y_low, 60)
    axes[0].legend(fontsize=legend_size, loc="lower right")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_error_vs_step(study: dict, path: str | Path, target: float = 1e-3) -> Path:
    plt, fig, axes, path = _error_figure(path)
    colours = dict(zip((s[0] for s in SCHEMES), ("C0", "C1", "C2")))
    top = _TOP
    shift = dict(zip(colours, (0.9, 1.0, 1.1)))   # unstable markers side by side
    for ax, q in zip(axes, QUANTITIES):
        for label in colours:
            rows = sorted((r for r in study["rows"] if r["scheme"] == label), key=lambda r: r["H"])
            _error_curve(ax, rows, q, top, colours[label], "o-", label, shift[label], ms=4)
        hs = sorted({r["H"] for r in study["rows"]})
        _error_axes(ax, hs, target, top, _TITLES[q])
        ax.text(hs[0], target * 1.25, f"{target:g}", fontsize=8)
    sc = study["scenario"]
    return _finish_error_figure(
        plt, fig, axes, path, 1e-5, 8,
        f"absorber FMU + carriage FMU vs one monolithic ODE (SciPy DOP853, rtol "
        f"{study['reference']['rtol']:g}): M = {sc['M']:g} kg, Mc = {sc['Mc']:g} kg, "
        f"V = {sc['V']:.3g} m/s, k_s = {sc['k_s']:g} N/m, c_s = {sc['c_s']:g} N s/m, "
        f"N = {sc['n_layers']}, {sc['material']}")


def plot_histories(sc: Scenario, cosim_run: dict, ref: dict, path: str | Path) -> Path:
    """Striker and carriage motion, interface force and contact force: both solutions."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    s, r = cosim_run["series"], ref["series"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ms = 1e3
    axes[0].plot(r["t"] * ms, r["y_striker"] * ms, "k-", lw=1, label="striker, monolithic")
    axes[0].plot(r["t"] * ms, r["y_carriage"] * ms, "k--", lw=1, label="carriage, monolithic")
    axes[0].plot(s["t"] * ms, s["y_striker"] * ms, "C0:", lw=2, label="striker, co-simulation")
    axes[0].plot(s["t"] * ms, s["y_carriage"] * ms, "C1:", lw=2, label="carriage, co-simulation")
    axes[0].set_ylabel("displacement [mm]")
    axes[0].legend(fontsize=8)
    axes[1].plot(r["t"] * ms, r["F_suspension"] - sc.M * sc.g, "k-", lw=1, label="monolithic")
    axes[1].plot(s["t"] * ms, s["F_ext"], "C0:", lw=2, label="co-simulation (F_ext held)")
    axes[1].set_ylabel("force on striker\nfrom outside [N]")
    axes[1].legend(fontsize=8)
    axes[2].plot(r["t"] * ms, r["contact_force"], "k-", lw=1, label="monolithic")
    axes[2].plot(s["t_sample"] * ms, s["contact_force_sample"], "C0:", lw=1.5,
                 label="co-simulation (sampled)")
    axes[2].set_ylabel("contact force [N]")
    axes[2].set_xlabel("t [ms]")
    axes[2].legend(fontsize=8)
    fig.suptitle(f"{cosim_run['method']} co-simulation, H = {cosim_run['H']:g} s", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path



def plot_port_error_vs_step(study: dict, path: str | Path, target: float = 1e-3) -> Path:
    """Error against H per coupling port (colour) and master (line style): port_study."""
    plt, fig, axes, path = _error_figure(path)
    colour = {"force": "C3", "kinematic": "C0"}
    style = {"project": ("o-", 5), "libcosim": ("s--", 7)}
    combos = sorted({(r["port"], r["master"]) for r in study["rows"]})
    top = _TOP
    for ax, q in zip(axes, QUANTITIES):
        for port_name, master in combos:
            rows = sorted((r for r in study["rows"] if r["port"] == port_name
                           and r["master"] == master), key=lambda r: r["H"])
            marker, ms = style[master]
            _error_curve(ax, rows, q, top, colour[port_name], marker,
                         f"{port_name} port, {master} master", ms=ms,
                         mfc="none" if master == "libcosim" else colour[port_name])
        hs = sorted({r["H"] for r in study["rows"]})
        for order, ls in ((1, ":"), (2, "-.")):
            ax.loglog(hs, [1e-3 * (h / 1e-4) ** order for h in hs], "k", ls=ls, lw=0.7,
                      label=f"slope {order}")
        _error_axes(ax, hs, target, top, _TITLES[q])
    sc = study["scenario"]
    return _finish_error_figure(
        plt, fig, axes, path, 1e-9, 7,
        f"coupling ports in two fixed-step masters (Jacobi) vs one monolithic ODE: "
        f"M = {sc['M']:g} kg, Mc = {sc['Mc']:g} kg, k_s = {sc['k_s']:g} N/m, "
        f"c_s = {sc['c_s']:g} N s/m, N = {sc['n_layers']}")
