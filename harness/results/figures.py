"""The paper's figures from our sweeps and histories.

    python -m harness figures [--sweeps out] [--out out/figures]
    python -m harness figures --sweeps docs/results/sweeps --out docs/results/figures   # the committed figures
    python -m harness figures --map DIR/sweep.csv --out docs/results/figures   # one map, any grid

Reads the sweeps from SWEEPS (default out, where `python -m harness sweep` writes them) and
refuses, before writing anything, if either sweep.csv is missing.

Fig. 2a / 4a  KE ratio over M/M0 and V/V0 (log axes), read from SWEEPS/sweep_undamped/sweep.csv
              and SWEEPS/sweep_damped/sweep.csv. White/blue threshold at ratio 1 (grey below,
              blue above, a black contour at 1); sensitive cells (ensemble spread > target)
              hatched, flagged cells (convergence not reached) outlined in red; the paper's named points
              marked, and our best cell starred.
Fig. 2b-e / 4b-e  kappa_n = N KE_n / KE_I and strain eps_n = u_n / a over layer n and
              tau = t sqrt(b1/m), at M0, V0, bistable and linear; kappa saturated at N/10
              (KE_n = KE_I / 10), as the paper says. The impactor is layer N + 1 in the kappa
              plots and is left out of the strain plots.
Fig. 3a-c / 5a-c  kappa of the bistable chain at the paper's named conditions.

The maps are drawn by harness/results/figure_maps.py, the histories (Fig. 2b-e, 3, 4b-e, 5) here.
Histories are computed here with the core (bistable_absorber.scene.run_scene). The time axis
is tau = t sqrt(b1/m) (T_s = 1.2 tau_l is tau = 120 for N = 100); the right-hand axis gives t
in ms. (The paper's prose puts features at tau ~ 4-5, which fits an axis ~10x shorter.)
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from ..io_checks import ensure_writable_dir
from ..paper import DAMPING, PAPER_RATIO
from ..sweep import read_csv
from .figure_maps import (ANNOTATE_MAX, DETAIL_FIG, MAP_FIG, NAMED, _edges, _grid,  # noqa: F401
                          _map_axes, _plt, _save, has_local, plot_local_maps, plot_ratio_map,
                          ratio_colormap)

def histories(log10_m: float, log10_v: float, damping: str, material: str, rtol: float = 1e-12,
              samples: int = 2401):
    """kappa (len(t) x N+1), strain (len(t) x N), tau, t of one scene."""
    from bistable_absorber import UNDAMPED
    from bistable_absorber.scene import run_scene
    p = UNDAMPED.with_(eta_Ns_per_m=DAMPING[damping])
    M = 10.0 ** log10_m * p.M0_kg
    V = 10.0 ** log10_v * p.V0_m_per_s
    t = np.linspace(0.0, p.T_s_s, samples)
    res = run_scene(M, V, material, eta_Ns_per_m=p.eta_Ns_per_m, rtol=rtol,
                    outputs=("histories", "ke_mid_max"), t_out=t, params=p)
    ke_i = 0.5 * M * V * V
    kappa = p.n_layers * res.ke_J / ke_i
    return {"kappa": kappa, "strain": res.strain, "t_s": res.t_s, "tau": res.t_s / p.time_unit_s,
            "params": p, "M": M, "V": V, "ke_mid_max": res.ke_mid_max_J,
            "energy_error": res.energy_error}


def _time_axes(ax, p):
    ax.set_ylabel(r"$\tau = t\sqrt{\beta_1/m}$  [–]")
    sec = ax.secondary_yaxis("right", functions=(lambda tau: tau * p.time_unit_s * 1e3,
                                                 lambda tms: tms / (p.time_unit_s * 1e3)))
    sec.set_ylabel("t  [ms]")


def plot_field(h: dict, field: str, title: str, out: Path, name: str, formats=("png", "pdf")):
    """kappa or strain over layer n (x) and tau (y)."""
    plt = _plt()
    from matplotlib.colors import TwoSlopeNorm
    p = h["params"]
    N = p.n_layers
    tau = h["tau"]
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    if field == "kappa":
        data = h["kappa"]
        vmax = N / 10.0
        img = ax.imshow(data, origin="lower", aspect="auto", cmap="viridis", vmin=0.0, vmax=vmax,
                        extent=(0.5, N + 1.5, tau[0], tau[-1]), interpolation="nearest")
        cb = fig.colorbar(img, ax=ax, extend="max", pad=0.12)
        cb.set_label(r"$\kappa = N\,\mathrm{KE}_n/\mathrm{KE}_I$  [–]  (saturated at KE$_I$/10)")
        ax.axvline(N + 0.5, color="w", lw=0.6, ls=":")
        ax.set_xlabel(f"layer n  (1 = at the wall, {N} = impacted, {N + 1} = impactor)")
    else:
        data = h["strain"]
        lo, hi = float(np.nanmin(data)), float(np.nanmax(data))
        lo, hi = min(lo, -1e-6), max(hi, 1e-6)
        img = ax.imshow(data, origin="lower", aspect="auto", cmap="RdBu_r",
                        norm=TwoSlopeNorm(vmin=lo, vcenter=0.0, vmax=hi),
                        extent=(0.5, N + 0.5, tau[0], tau[-1]), interpolation="nearest")
        cb = fig.colorbar(img, ax=ax, pad=0.17)
        cb.set_label(r"strain $\varepsilon_n = u_n/a$  [–]  (compression < 0)")
        for eps, lab in ((p.eps0, r"$\varepsilon_0$"), (p.eps2, r"$\varepsilon_2$")):
            if lo <= eps <= hi:
                cb.ax.axhline(eps, color="k", lw=1.0)
                cb.ax.text(-0.2, eps, lab, transform=cb.ax.get_yaxis_transform(), ha="right",
                           va="center", fontsize=8)
        ax.set_xlabel(f"layer n  (1 = at the wall, {N} = impacted)")
    ax.axvline(N / 2, color="w" if field == "kappa" else "k", lw=0.6, ls="--")
    _time_axes(ax, p)
    ax.set_title(title, fontsize=9)
    return _save(fig, out, name, formats)


def _ratio_at(rows, lm, lv):
    for r in rows or ():
        if abs(r["log10_mass_ratio"] - lm) < 1e-9 and abs(r["log10_velocity_ratio"] - lv) < 1e-9:
            return r
    return None


def make_figures(out: str | Path, sweeps: str | Path = "out", undamped_csv=None, damped_csv=None,
                 rtol: float = 1e-12, samples: int = 2401, formats=("png", "pdf"),
                 which=("maps", "nominal", "named"), log=print) -> list[Path]:
    """Write the figures to ``out``. Both sweeps' CSVs must exist (FileNotFoundError naming the
    missing one and the command that makes it) and ``out`` must be writable (ValueError);
    both are checked before anything is computed or written."""
    csvs = {"undamped": Path(undamped_csv) if undamped_csv else Path(sweeps) / "sweep_undamped" / "sweep.csv",
            "damped": Path(damped_csv) if damped_csv else Path(sweeps) / "sweep_damped" / "sweep.csv"}
    for damping, path in csvs.items():
        if not path.is_file():
            raise FileNotFoundError(
                f"sweep results {path} do not exist: make them with `python -m harness sweep "
                f"--damping {damping} --out {path.parent}`, or give --sweeps docs/results/sweeps (the "
                "committed sweeps)")
    out = ensure_writable_dir(out)
    rows = {damping: read_csv(path) for damping, path in csvs.items()}
    paths: list[Path] = []
    for damping in ("undamped", "damped"):
        fig_no = MAP_FIG[damping]
        if "maps" in which and damping in rows:
            paths += plot_ratio_map(rows[damping], damping, out, formats)
            if has_local(rows[damping]):
                paths += plot_local_maps(rows[damping], damping, out, formats)
        if "nominal" in which:
            r = _ratio_at(rows.get(damping), 0.0, 0.0)
            note = (f"KE ratio {r['ke_ratio']:.4g}" if r else "")
            for mat, (kl, sl) in (("bistable", ("b", "c")), ("linear", ("d", "e"))):
                t0 = time.perf_counter()
                h = histories(0.0, 0.0, damping, mat, rtol=rtol, samples=samples)
                base = f"{damping}, {mat}, M = M0, V = V0"
                paths += plot_field(h, "kappa", f"Fig. {fig_no[3]}{kl}: kappa, {base}  ({note})",
                                    out, f"{fig_no}{kl}_kappa_{mat}_{damping}", formats)
                paths += plot_field(h, "strain", f"Fig. {fig_no[3]}{sl}: strain, {base}",
                                    out, f"{fig_no}{sl}_strain_{mat}_{damping}", formats)
                log(f"  {fig_no}{kl}/{sl} {damping} {mat}: {time.perf_counter() - t0:.1f} s")
        if "named" in which:
            for key, (lm, lv, label) in NAMED[damping].items():
                t0 = time.perf_counter()
                h = histories(lm, lv, damping, "bistable", rtol=rtol, samples=samples)
                r = _ratio_at(rows.get(damping), lm, lv)
                paper = PAPER_RATIO.get((damping, lm, lv))
                note = f"ours {r['ke_ratio']:.4g}" if r else ""
                if r and r.get("sensitive"):
                    note += f" (ensemble {r['ensemble_mean']:.4g}, spread {r['robustness']:.2g})"
                if paper is not None:
                    note += f", paper {paper:g}"
                title = (f"Fig. {key[3:]}: kappa, {damping} bistable, "
                         f"M/M0 = 10^{lm:g}, V/V0 = 10^{lv:g}\nKE ratio {note}")
                paths += plot_field(h, "kappa", title, out, f"{key}_kappa_bistable_{damping}", formats)
                log(f"  {key} {damping}: {time.perf_counter() - t0:.1f} s")
    return paths


def make_map(csv_path: str | Path, out: str | Path, formats=("png", "pdf")) -> list[Path]:
    """One KE-ratio map from any sweep.csv, e.g. a finer grid than the paper's (sweep
    --grid-step 0.03125): fig2a_ke_ratio_undamped_57x57 (fig4a_... for the damped chain), beside
    the paper-grid Fig. 2a / 4a. The sweep's eta must be one of the paper's two."""
    path = Path(csv_path)
    if not path.is_file():
        raise FileNotFoundError(f"sweep results {path} do not exist: make them with `python -m "
                                "harness sweep --grid-step 0.03125 --out DIR` (its DIR/sweep.csv)")
    rows = [r for r in read_csv(path) if r.get("status") == "ok"]
    if not rows:
        raise ValueError(f"{path} holds no finished cell")
    etas = {r["eta"] for r in rows}
    named = [d for d, eta in DAMPING.items() if all(math.isclose(e, eta, abs_tol=1e-12) for e in etas)]
    if len(etas) != 1 or not named:
        raise ValueError(f"{path} holds eta {', '.join(f'{e:g}' for e in sorted(etas))} N s/m: a "
                         f"map needs one of the paper's ({', '.join(f'{d} {e:g}' for d, e in DAMPING.items())})")
    damping = named[0]
    n_m = len({r["log10_mass_ratio"] for r in rows})
    n_v = len({r["log10_velocity_ratio"] for r in rows})
    out = ensure_writable_dir(out)
    letter = "Fig. 2a" if damping == "undamped" else "Fig. 4a"
    title = (f"{letter} at {n_m} x {n_v}: KE ratio, {damping} (eta = {DAMPING[damping]:g} N s/m), "
             "N = 100")
    return plot_ratio_map(rows, damping, out, formats, title=title,
                          name=f"{MAP_FIG[damping]}a_ke_ratio_{damping}_{n_m}x{n_v}")


def _cmd_figures(args) -> int:
    formats = tuple(f.strip() for f in args.formats.split(",") if f.strip())
    bad = set(formats) - {"png", "pdf", "svg"}
    if bad or not formats:
        raise ValueError(f"formats = {args.formats!r} is invalid: use a comma-separated subset "
                         "of png, pdf, svg")
    if args.samples < 2:
        raise ValueError(f"samples = {args.samples!r} is invalid: must be >= 2")
    which = tuple(w.strip() for w in args.which.split(",") if w.strip())
    bad = set(which) - {"maps", "nominal", "named"}
    if bad or not which:
        raise ValueError(f"which = {args.which!r} is invalid: use a comma-separated subset of "
                         "maps, nominal, named")
    start = time.perf_counter()
    if args.map:
        paths = make_map(args.map, args.out, formats)
        print(f"wrote {', '.join(str(p) for p in paths)} in {time.perf_counter() - start:.1f} s")
        return 0
    paths = make_figures(args.out, args.sweeps, args.undamped, args.damped, rtol=args.rtol,
                         samples=args.samples, formats=formats, which=which)
    print(f"wrote {len(paths)} files to {args.out} in {time.perf_counter() - start:.1f} s")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("figures", help="the paper's Fig. 2-5 from our sweeps and histories",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/figures",
                   help="output folder (default out/figures; the committed ones: docs/results/figures)")
    p.add_argument("--sweeps", default="out",
                   help="folder holding sweep_undamped/ and sweep_damped/ (default out, where "
                        "`sweep` writes; the committed ones: docs/results/sweeps)")
    p.add_argument("--undamped", default=None, help="undamped sweep.csv (overrides --sweeps)")
    p.add_argument("--damped", default=None, help="damped sweep.csv (overrides --sweeps)")
    p.add_argument("--rtol", type=float, default=1e-12, help="tolerance of the history runs (default 1e-12)")
    p.add_argument("--samples", type=int, default=2401, help="output times over T_s (default 2401)")
    p.add_argument("--formats", default="png,pdf", help="comma-separated: png, pdf, svg (default png,pdf)")
    p.add_argument("--which", default="maps,nominal,named",
                   help="comma-separated subset of maps, nominal, named (default all)")
    p.add_argument("--map", default=None, metavar="CSV",
                   help="draw only the KE-ratio map of this sweep.csv, at whatever grid it ran "
                        "(e.g. sweep --grid-step 0.03125): fig2a_ke_ratio_undamped_57x57 beside "
                        "Fig. 2a")
    p.set_defaults(func=_cmd_figures)
