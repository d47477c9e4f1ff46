"""The paper's reported KE ratios beside ours: converged, and at MATLAB ode45's default tolerances.

    python -m harness table [--sweeps out] [--out docs]

Writes OUT/table.md and OUT/table.csv. For every value the paper reports (MODEL.md):

ours      the sweep's converged value (tolerance ladder to 1e-3, from SWEEPS/sweep_DAMPING/sweep.csv,
          computed here if the sweep lacks the cell), its convergence, and its robustness: the
          mean, range and relative spread of an ensemble of 7 physically identical impacts
          (V * (1 + k*1e-9), k = -3..3).
ode45     the same point with SciPy's RK45 (the Dormand-Prince 5(4) pair MATLAB's ode45 uses) at
          ode45's default tolerances, rtol 1e-3 and a scalar atol 1e-6 (harness.reference with
          method="RK45", integrating straight through the contact's kink as ode45 does), with
          the same ensemble. "Best of sweep" rows use the best cell of an ode45 sweep
          (SWEEPS/sweep_DAMPING_ode45) if there is one, else our best cell.

Relative differences are (value - paper) / paper.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from .sweep import (DAMPING, DEFAULT_ENSEMBLE, DEFAULT_RTOLS, DEFAULT_TARGET, ODE45_ATOL,
                    ODE45_RTOL, CellConfig, _worker_init, ensure_sweep_fmu, evaluate_cell,
                    read_csv)

#: (damping, case, log10 M/M0, log10 V/V0 (None: the sweep's best), paper's KE ratio, note)
PAPER_CASES = (
    ("undamped", "best of sweep (Fig. 2a)", None, None, 20.9, "paper: 'up to 21x', cell not named"),
    ("undamped", "worst (Fig. 3a)", -1.0, 0.75, 0.0848, ""),
    ("undamped", "good (Fig. 3b)", -0.625, 0.25, 4.44, ""),
    ("undamped", "poor (Fig. 3c)", 0.75, 0.75, 0.246, ""),
    ("undamped", "nominal M0, V0 (Fig. 2b-e)", 0.0, 0.0, None, "no value reported"),
    ("damped", "best (Fig. 5b)", -0.25, 0.25, 34.58, "paper: also the best of its sweep"),
    ("damped", "best of sweep (Fig. 4a)", None, None, 34.58, "paper: at 10^-0.25, 10^0.25"),
    ("damped", "worst (Fig. 5a)", -1.0, 0.75, 0.2073, ""),
    ("damped", "poor (Fig. 5c)", 0.75, 0.75, None, "no value reported"),
    ("damped", "nominal M0, V0 (Fig. 4b-e)", 0.0, 0.0, None, "no value reported"),
)
COLUMNS = ("damping", "case", "log10_mass_ratio", "log10_velocity_ratio", "paper",
           "ours", "rel_diff_ours", "ours_convergence", "ours_rtol", "ours_robustness",
           "ours_ensemble_mean", "ours_ensemble_min", "ours_ensemble_max", "rel_diff_ours_mean",
           "ours_flag", "ours_source",
           "ode45", "rel_diff_ode45", "ode45_robustness", "ode45_ensemble_mean",
           "ode45_ensemble_min", "ode45_ensemble_max", "rel_diff_ode45_mean", "ode45_energy_error",
           "ode45_log10_mass_ratio", "ode45_log10_velocity_ratio", "note")


def _rel(x, ref):
    if ref is None or x is None or not math.isfinite(x):
        return float("nan")
    return (x - ref) / ref


def _find(rows, lm, lv):
    for r in rows or ():
        if abs(r["log10_mass_ratio"] - lm) < 1e-9 and abs(r["log10_velocity_ratio"] - lv) < 1e-9:
            return r
    return None


def _best(rows):
    ok = [r for r in rows or () if r.get("status", "ok") == "ok" and math.isfinite(r["ke_ratio"])]
    return max(ok, key=lambda r: r["ke_ratio"]) if ok else None


def _load(path: Path):
    return read_csv(path) if path.exists() else None


def _eval(args):
    return evaluate_cell(*args)


def build_table(sweeps="out", backend: str = "fmu", ensemble: int = DEFAULT_ENSEMBLE,
                jobs: int | None = None, ode45: bool = True, cases=PAPER_CASES,
                rtols=DEFAULT_RTOLS, log=print) -> tuple[list[dict], dict]:
    """Rows of the table (dicts with COLUMNS) and a meta record. Cells the sweeps lack are
    computed with ``backend`` and the ``rtols`` ladder; the ode45-like values always are."""
    sweeps = Path(sweeps)
    ours_rows = {d: _load(sweeps / f"sweep_{d}" / "sweep.csv") for d in DAMPING}
    ode_rows = {d: _load(sweeps / f"sweep_{d}_ode45" / "sweep.csv") for d in DAMPING}
    fmu_path = str(ensure_sweep_fmu()) if backend == "fmu" else None
    ours_cfg = {d: CellConfig(backend=backend, eta=DAMPING[d], rtols=tuple(rtols),
                              ensemble=ensemble, fmu_path=fmu_path) for d in DAMPING}
    ode_cfg = {d: CellConfig(backend="ode45", eta=DAMPING[d], rtols=(ODE45_RTOL,),
                             ensemble=ensemble) for d in DAMPING}
    plan = []  # (row index, which, (lm, lv, config))
    table = []
    for damping, case, lm, lv, paper, note in cases:
        row = {"damping": damping, "case": case, "paper": paper, "note": note}
        if lm is None:
            best = _best(ours_rows[damping])
            if best is None:
                log(f"warning: no {damping} sweep in {sweeps}: row '{case}' left out")
                continue
            lm, lv = best["log10_mass_ratio"], best["log10_velocity_ratio"]
        row["log10_mass_ratio"], row["log10_velocity_ratio"] = lm, lv
        r = _find(ours_rows[damping], lm, lv)
        if r is not None and r.get("status") == "ok":
            row["_ours"] = r
            row["ours_source"] = f"sweep ({r.get('backend', '?')})"
        else:
            plan.append((len(table), "_ours", (lm, lv, ours_cfg[damping])))
            row["ours_source"] = f"computed ({backend})"
        if ode45:
            olm, olv = lm, lv
            if paper is not None and case.startswith("best of sweep") and ode_rows[damping]:
                ob = _best(ode_rows[damping])
                olm, olv = ob["log10_mass_ratio"], ob["log10_velocity_ratio"]
            row["ode45_log10_mass_ratio"], row["ode45_log10_velocity_ratio"] = olm, olv
            plan.append((len(table), "_ode45", (olm, olv, ode_cfg[damping])))
        table.append(row)
    start = time.perf_counter()
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    if plan:
        log(f"computing {len(plan)} cells ({sum(1 for p in plan if p[1] == '_ode45')} at ode45 "
            f"tolerances) in {jobs} processes ...")
        if jobs == 1:
            results = [_eval(p[2]) for p in plan]
        else:
            with ProcessPoolExecutor(max_workers=min(jobs, len(plan)), mp_context=get_context("spawn"),
                                     initializer=_worker_init) as pool:
                results = list(pool.map(_eval, [p[2] for p in plan]))
        for (i, which, _), res in zip(plan, results):
            table[i][which] = res
    wall = time.perf_counter() - start
    for row in table:
        paper = row["paper"]
        o = row.pop("_ours", None)
        if o is not None:
            row.update(ours=o["ke_ratio"], ours_convergence=o["convergence"], ours_rtol=o["rtol"],
                       ours_robustness=o["robustness"], ours_ensemble_mean=o["ensemble_mean"],
                       ours_ensemble_min=o["ensemble_min"], ours_ensemble_max=o["ensemble_max"],
                       ours_flag=o.get("flag", ""))
            row["rel_diff_ours"] = _rel(o["ke_ratio"], paper)
            row["rel_diff_ours_mean"] = _rel(o["ensemble_mean"], paper)
        e = row.pop("_ode45", None)
        if e is not None:
            row.update(ode45=e["ke_ratio"], ode45_robustness=e["robustness"],
                       ode45_ensemble_mean=e["ensemble_mean"], ode45_ensemble_min=e["ensemble_min"],
                       ode45_ensemble_max=e["ensemble_max"], ode45_energy_error=e["energy_error"])
            row["rel_diff_ode45"] = _rel(e["ke_ratio"], paper)
            row["rel_diff_ode45_mean"] = _rel(e["ensemble_mean"], paper)
            if e.get("status") != "ok":
                row["note"] = (row["note"] + "; " if row["note"] else "") + "ode45: " + e["error"]
    meta = {"backend": backend, "ensemble": ensemble, "ode45": {"method": "RK45", "rtol": ODE45_RTOL,
                                                                "atol": ODE45_ATOL},
            "rtols": [float(x) for x in rtols], "target": DEFAULT_TARGET, "wall_s": wall,
            "sweeps": {d: str(sweeps / f"sweep_{d}") for d in DAMPING},
            "ode45_sweeps": {d: (str(sweeps / f"sweep_{d}_ode45") if ode_rows[d] else None)
                             for d in DAMPING},
            "extremes": {}}
    for d in DAMPING:
        for name, rows in (("ours", ours_rows[d]), ("ode45", ode_rows[d])):
            ok = [r for r in rows or () if r.get("status") == "ok" and math.isfinite(r["ke_ratio"])]
            if ok:
                b = max(ok, key=lambda r: r["ke_ratio"])
                w = min(ok, key=lambda r: r["ke_ratio"])
                meta["extremes"][f"{d}_{name}"] = {
                    "best": [b["log10_mass_ratio"], b["log10_velocity_ratio"], b["ke_ratio"]],
                    "worst": [w["log10_mass_ratio"], w["log10_velocity_ratio"], w["ke_ratio"]],
                    "n_ratio_gt_1": sum(1 for r in ok if r["ke_ratio"] > 1), "n": len(ok)}
    return table, meta


def _g(x, fmt="{:.4g}"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return fmt.format(x)


def _pct(x):
    return _g(x, "{:+.1%}")


def _spread(mean, lo, hi, rob):
    if mean is None or not math.isfinite(mean if mean is not None else float("nan")):
        return "–"
    return f"{mean:.4g} [{lo:.4g}, {hi:.4g}], {rob:.1e}"


def write_table(table: list[dict], meta: dict, out: str | Path) -> tuple[Path, Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out / "table.csv", out / "table.md"
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in table:
            w.writerow(["" if r.get(c) is None else (repr(r[c]) if isinstance(r.get(c), float) else r[c])
                        for c in COLUMNS])
    lines = ["# The paper's KE ratios beside ours", "",
             "KE ratio = max_t KE_{N/2}(linear) / max_t KE_{N/2}(bistable) (continuous-time max, "
             "layer 50 of 100). Generated by `python -m harness table`; see the notes below.", "",
             "| damping | case | M/M0 | V/V0 | paper | ours (converged) | vs paper | ours: ensemble mean "
             "[min, max], spread | convergence (rtol) | ode45-like | vs paper | ode45-like: ensemble "
             "mean [min, max], spread | ode45-like energy error |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in table:
        loc = f"10^{r['log10_mass_ratio']:g}", f"10^{r['log10_velocity_ratio']:g}"
        ode_loc = ""
        if r.get("ode45_log10_mass_ratio") is not None and (
                r["ode45_log10_mass_ratio"], r["ode45_log10_velocity_ratio"]) != (
                r["log10_mass_ratio"], r["log10_velocity_ratio"]):
            ode_loc = f" at (10^{r['ode45_log10_mass_ratio']:g}, 10^{r['ode45_log10_velocity_ratio']:g})"
        conv = _g(r.get("ours_convergence"), "{:.1e}")
        if r.get("ours_rtol") is not None:
            conv += f" ({r['ours_rtol']:g})"
        if r.get("ours_flag"):
            conv += " **flagged**: " + r["ours_flag"].split("(")[0].strip()
        lines.append(
            f"| {r['damping']} | {r['case']} | {loc[0]} | {loc[1]} | {_g(r['paper'])} | "
            f"{_g(r.get('ours'))} | {_pct(r.get('rel_diff_ours'))} | "
            f"{_spread(r.get('ours_ensemble_mean'), r.get('ours_ensemble_min'), r.get('ours_ensemble_max'), r.get('ours_robustness'))} | "
            f"{conv} | {_g(r.get('ode45'))}{ode_loc} | {_pct(r.get('rel_diff_ode45'))} | "
            f"{_spread(r.get('ode45_ensemble_mean'), r.get('ode45_ensemble_min'), r.get('ode45_ensemble_max'), r.get('ode45_robustness'))} | "
            f"{_g(r.get('ode45_energy_error'), '{:.1e}')} |")
    lines += ["", "## Sweep extremes", "",
              "| sweep | best (M/M0, V/V0): ratio | worst (M/M0, V/V0): ratio | cells with ratio > 1 |",
              "|---|---|---|---|"]
    for key, ex in meta["extremes"].items():
        b, w = ex["best"], ex["worst"]
        lines.append(f"| {key.replace('_', ' ')} | (10^{b[0]:g}, 10^{b[1]:g}): {b[2]:.4g} | "
                     f"(10^{w[0]:g}, 10^{w[1]:g}): {w[2]:.4g} | {ex['n_ratio_gt_1']} of {ex['n']} |")
    e = meta["ode45"]
    lines += [
        "", "## Notes", "",
        f"- **ours**: backend `{meta['backend']}` (the FMU driven through fmpy unless noted), tolerance "
        f"ladder rtol {', '.join(f'{x:g}' for x in meta['rtols'])}, refined until two successive "
        f"values agree to {meta['target']:g}; *convergence* is that last relative difference. A "
        "**flagged** cell did not get there by the end of the ladder.",
        f"- **ensemble**: {2 * meta['ensemble'] + 1} physically identical impacts, V scaled by "
        f"1 + k·1e-9 (k = -{meta['ensemble']}..{meta['ensemble']}), at the final tolerance; *spread* = "
        "(max - min) / |mean|. Where the spread is far above the convergence target the cell is "
        "chaotic: its point value is one sample, and the ensemble mean and range are the result.",
        f"- **ode45-like**: SciPy `solve_ivp` method `{e['method']}` (the Dormand-Prince 5(4) pair of "
        f"MATLAB's ode45) at ode45's default tolerances rtol {e['rtol']:g}, scalar atol {e['atol']:g}, "
        "through `harness.reference.simulate_reference` (not our DOP853: rtol 1e-3 through an 8th-"
        "order method would not test ode45). It is not MATLAB: SciPy's error norm is the RMS over "
        "the state's components, MATLAB's is the maximum (so MATLAB at the same tolerances is "
        "somewhat stricter); MATLAB's initial step and step-size control differ; and we take the "
        "continuous-time maximum of KE, where the paper probably took it over ode45's output "
        "points (Refine = 4 per step). The energy-balance error column shows how far such a run is "
        "from the physics.",
        "- Relative differences are (value - paper) / paper. Paper values: MODEL.md, 'What the "
        "paper reports'.",
        f"- Computed in {meta['wall_s']:.0f} s (cells not in the sweeps, and every ode45-like value).",
    ]
    md_path.write_text("\n".join(lines) + "\n")
    (out / "table.json").write_text(json.dumps({"meta": meta, "rows": table}, indent=1, default=str))
    return md_path, csv_path


def _cmd_table(args) -> int:
    if args.ensemble < 0:
        raise ValueError(f"ensemble = {args.ensemble!r} is invalid: must be >= 0")
    table, meta = build_table(args.sweeps, backend=args.backend, ensemble=args.ensemble,
                              jobs=args.jobs, ode45=not args.no_ode45)
    md, cp = write_table(table, meta, args.out)
    print(md.read_text())
    print(f"wrote {md} and {cp}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("table", help="the paper's reported KE ratios beside ours (Markdown, CSV)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sweeps", default="out", help="folder with sweep_undamped/, sweep_damped/ "
                   "(and optionally sweep_*_ode45/) (default out)")
    p.add_argument("--out", default="docs", help="folder for table.md, table.csv (default docs)")
    p.add_argument("--backend", choices=("fmu", "core", "reference"), default="fmu",
                   help="backend for cells the sweeps lack (default fmu)")
    p.add_argument("--ensemble", type=int, default=DEFAULT_ENSEMBLE, help="ensemble half-width (default 3)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--no-ode45", action="store_true", help="skip the ode45-like column")
    p.set_defaults(func=_cmd_table)
