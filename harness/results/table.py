"""The paper's reported KE ratios beside ours: converged, as distributions, in two readings,
and through MATLAB's ode45 at its default tolerances.

    python -m harness table --sweeps docs/results/sweeps --out docs/results

Writes OUT/table.md, OUT/table.csv and OUT/table.json. For every value the paper reports
(harness/paper.py):

ours        the sweep's certified value (harness/certify.py; from SWEEPS/sweep_DAMPING/sweep.csv,
            computed here if the sweep lacks the cell): convergence, the tolerance it needed,
            its verdict, and the ensemble of 7 physically identical impacts (V * (1 + k 1e-9)).
local       the distribution of the KE ratio over M and V each within +-1 % (uniform, 32 samples,
            each converged): median, p10-p90, and where the paper's value lies in it (its
            percentile). Where the landscape is rough this, not a point, is the comparison.
mass-ratio  the converged value in the paper's other reading (bistable_absorber.READINGS).
ode45       MATLAB's ode45 (harness/reference/ode45.py) at rtol 1e-3, atol 1e-6, maxima over
            its Refine-4 output points, with the same ensemble. "Best of sweep" rows use the best
            cell of an ode45 sweep (SWEEPS/sweep_DAMPING_ode45) if there is one.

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

from ..certify import percentile_of
from ..paper import DAMPING, PAPER_CASES
from ..sweep import (DEFAULT_ENSEMBLE, DEFAULT_RTOLS, DEFAULT_TARGET, ODE45_ATOL, ODE45_RTOL,
                     CellConfig, _worker_init, ensure_sweep_fmu, evaluate_cell, read_csv)

#: The local distribution the table compares the paper with.
TABLE_UNCERTAINTY = 0.01
TABLE_SAMPLES = 32
OTHER_READING = "mass-ratio"

COLUMNS = ("damping", "case", "log10_mass_ratio", "log10_velocity_ratio", "paper",
           "ours", "rel_diff_ours", "ours_convergence", "ours_rtol", "ours_verdict",
           "ours_robustness", "ours_ensemble_mean", "ours_ensemble_min", "ours_ensemble_max",
           "ours_flag", "ours_source",
           "local_median", "local_p10", "local_p90", "local_min", "local_max", "local_n",
           "paper_percentile", "rel_diff_local_median",
           "mass_ratio_reading", "mass_ratio_convergence", "rel_diff_mass_ratio",
           "ode45", "rel_diff_ode45", "ode45_robustness", "ode45_ensemble_mean",
           "ode45_ensemble_min", "ode45_ensemble_max", "ode45_energy_error",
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
                rtols=DEFAULT_RTOLS, uncertainty: float = TABLE_UNCERTAINTY,
                samples: int = TABLE_SAMPLES, log=print) -> tuple[list[dict], dict]:
    """Rows of the table (dicts with COLUMNS) and a meta record. Cells the sweeps lack, the
    local distributions, the other reading and the ode45 values are computed with ``backend``."""
    sweeps = Path(sweeps)
    ours_rows = {d: _load(sweeps / f"sweep_{d}" / "sweep.csv") for d in DAMPING}
    ode_rows = {d: _load(sweeps / f"sweep_{d}_ode45" / "sweep.csv") for d in DAMPING}
    fmu_path = str(ensure_sweep_fmu()) if backend == "fmu" else None

    def cfg(d, **kw):
        base = dict(backend=backend, eta=DAMPING[d], rtols=tuple(rtols), ensemble=ensemble,
                    fmu_path=fmu_path)
        return CellConfig(**(base | kw))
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
            plan.append((len(table), "_ours", (lm, lv, cfg(damping))))
            row["ours_source"] = f"computed ({backend})"
        if uncertainty:
            plan.append((len(table), "_local", (lm, lv, cfg(damping, ensemble=0,
                                                            uncertainty=uncertainty,
                                                            samples=samples))))
        plan.append((len(table), "_reading", (lm, lv, cfg(damping, ensemble=0,
                                                          reading=OTHER_READING))))
        if ode45:
            olm, olv = lm, lv
            if paper is not None and case.startswith("best of sweep") and ode_rows[damping]:
                ob = _best(ode_rows[damping])
                olm, olv = ob["log10_mass_ratio"], ob["log10_velocity_ratio"]
            row["ode45_log10_mass_ratio"], row["ode45_log10_velocity_ratio"] = olm, olv
            plan.append((len(table), "_ode45", (olm, olv, cfg(damping, backend="ode45",
                                                              rtols=(ODE45_RTOL,), fmu_path=None))))
        table.append(row)
    start = time.perf_counter()
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    if plan:
        log(f"computing {len(plan)} cells in {jobs} processes ...")
        results = _compute([p[2] for p in plan], jobs)
        for (i, which, _), res in zip(plan, results):
            table[i][which] = res
    wall = time.perf_counter() - start
    for row in table:
        _fill(row)
    meta = {"backend": backend, "ensemble": ensemble,
            # the method's name as the committed table.json and the ode45 sweeps record it
            "ode45": {"method": "MATLAB ode45 (harness/ode45.py), Refine 4, max over output points",
                      "rtol": ODE45_RTOL, "atol": ODE45_ATOL},
            "local": {"uncertainty": uncertainty, "samples": samples,
                      "sampling": "M and V independent, uniform in [1 - U, 1 + U]"},
            "other_reading": OTHER_READING,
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


def _compute(configs: list, jobs: int) -> list[dict]:
    """evaluate_cell over configs, in order, with a progress bar (the table takes a minute)."""
    import sys

    from tqdm import tqdm
    bar = tqdm(total=len(configs), unit="cell", desc="table", file=sys.stderr, dynamic_ncols=True)
    try:
        if jobs == 1:
            out = []
            for c in configs:
                out.append(_eval(c))
                bar.update(1)
            return out
        with ProcessPoolExecutor(max_workers=min(jobs, len(configs)),
                                 mp_context=get_context("spawn"), initializer=_worker_init) as pool:
            futures = [pool.submit(_eval, c) for c in configs]
            for f in futures:
                f.add_done_callback(lambda _f: bar.update(1))
            return [f.result() for f in futures]
    finally:
        bar.close()


def _fill(row: dict) -> None:
    """Turn the computed cells (_ours, _local, _reading, _ode45) into the row's columns."""
    paper = row["paper"]
    o = row.pop("_ours", None)
    if o is not None:
        row.update(ours=o["ke_ratio"], ours_convergence=o["convergence"], ours_rtol=o["rtol"],
                   ours_verdict=o.get("verdict", ""), ours_robustness=o["robustness"],
                   ours_ensemble_mean=o["ensemble_mean"], ours_ensemble_min=o["ensemble_min"],
                   ours_ensemble_max=o["ensemble_max"], ours_flag=o.get("flag", ""),
                   rel_diff_ours=_rel(o["ke_ratio"], paper))
    loc = row.pop("_local", None)
    if loc is not None and loc.get("status") == "ok":
        row.update({f"local_{k}": loc[f"local_{k}"] for k in ("median", "p10", "p90", "min",
                                                              "max", "n")})
        row["rel_diff_local_median"] = _rel(loc["local_median"], paper)
        if paper is not None:
            row["paper_percentile"] = percentile_of(paper, loc.get("local_values", []))
    e = row.pop("_reading", None)
    if e is not None and e.get("status") == "ok":
        row.update(mass_ratio_reading=e["ke_ratio"], mass_ratio_convergence=e["convergence"],
                   rel_diff_mass_ratio=_rel(e["ke_ratio"], paper))
    e = row.pop("_ode45", None)
    if e is not None:
        row.update(ode45=e["ke_ratio"], ode45_robustness=e["robustness"],
                   ode45_ensemble_mean=e["ensemble_mean"], ode45_ensemble_min=e["ensemble_min"],
                   ode45_ensemble_max=e["ensemble_max"], ode45_energy_error=e["energy_error"],
                   rel_diff_ode45=_rel(e["ke_ratio"], paper))
    for which, r in (("ode45", e), ("local", loc)):
        if r is not None and r.get("status") != "ok":
            row["note"] = (row["note"] + "; " if row["note"] else "") + f"{which}: {r['error']}"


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
             f"| damping | case | M/M0 | V/V0 | paper | ours (converged) | vs paper | convergence "
             f"(rtol), verdict | ours over M, V ±{meta['local']['uncertainty']:.0%}: median "
             f"[p10, p90] | paper's percentile | {meta['other_reading']} reading | vs paper | "
             f"ode45 | vs paper | ode45 energy error |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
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
        if r.get("ours_verdict"):
            conv += f", {r['ours_verdict']}"
        dist = "–"
        if r.get("local_median") is not None:
            dist = f"{r['local_median']:.4g} [{r['local_p10']:.4g}, {r['local_p90']:.4g}]"
        lines.append(
            f"| {r['damping']} | {r['case']} | {loc[0]} | {loc[1]} | {_g(r['paper'])} | "
            f"{_g(r.get('ours'))} | {_pct(r.get('rel_diff_ours'))} | {conv} | {dist} | "
            f"{_g(r.get('paper_percentile'), '{:.0f}')} | {_g(r.get('mass_ratio_reading'))} | "
            f"{_pct(r.get('rel_diff_mass_ratio'))} | {_g(r.get('ode45'))}{ode_loc} | "
            f"{_pct(r.get('rel_diff_ode45'))} | {_g(r.get('ode45_energy_error'), '{:.1e}')} |")
    lines += ["", "## Sweep extremes", "",
              "| sweep | best (M/M0, V/V0): ratio | worst (M/M0, V/V0): ratio | cells with ratio > 1 |",
              "|---|---|---|---|"]
    for key, ex in meta["extremes"].items():
        b, w = ex["best"], ex["worst"]
        lines.append(f"| {key.replace('_', ' ')} | (10^{b[0]:g}, 10^{b[1]:g}): {b[2]:.4g} | "
                     f"(10^{w[0]:g}, 10^{w[1]:g}): {w[2]:.4g} | {ex['n_ratio_gt_1']} of {ex['n']} |")
    e, lo = meta["ode45"], meta["local"]
    lines += [
        "", "## Notes", "",
        f"- **ours**: backend `{meta['backend']}`, tolerance ladder rtol "
        f"{', '.join(f'{x:g}' for x in meta['rtols'])}, climbed until two successive values agree "
        f"to {meta['target']:g} (harness/certify.py); *convergence* is that last difference and "
        "the rtol the one it needed. Verdict: *converged*; *sensitive* (converged, but 1e-9 in V "
        "moves it by more than the target, at every tolerance: one sample of a distribution); "
        "*chaotic* or *unresolved* (not converged; see the sweep's evidence column).",
        f"- **distribution**: {lo['samples']} impacts with M and V each scaled by an independent "
        f"uniform factor in [1 - {lo['uncertainty']:g}, 1 + {lo['uncertainty']:g}], each converged "
        "on its own ladder; *paper's percentile* is where the paper's value falls among them "
        "(0: below all, 100: above all). Where the band is wide a point comparison with the paper "
        "means little; where it is narrow it is a sharp test.",
        f"- **{meta['other_reading']} reading**: the chain that honours the paper's mass ratios "
        "(M/m = 1.5 and 87 at M/M0 = 10^-1 and 10^0.75): rounded strains eps0 = -0.13, eps2 = "
        "-0.46 for V0, M0, and layers of 0.01132 kg (docs/model.md, 'Readings'); converged value.",
        f"- **ode45**: MATLAB's ode45 algorithm (Dormand-Prince 5(4), max-norm error control, "
        f"MATLAB's initial step and step-size rules, Refine 4) at rtol {e['rtol']:g}, atol "
        f"{e['atol']:g}, through the contact's kink as MATLAB would, with KE maxima over its output "
        "points: what the paper's authors most likely ran. The energy-balance error shows how far "
        "such a run is from the physics.",
        "- Relative differences are (value - paper) / paper. Paper values: harness/paper.py.",
        f"- Computed in {meta['wall_s']:.0f} s (cells not in the sweeps, the distributions, the "
        "other reading and every ode45 value).",
    ]
    md_path.write_text("\n".join(lines) + "\n")
    (out / "table.json").write_text(json.dumps({"meta": meta, "rows": table}, indent=1, default=str))
    return md_path, csv_path


def _cmd_table(args) -> int:
    if args.ensemble < 0:
        raise ValueError(f"ensemble = {args.ensemble!r} is invalid: must be >= 0")
    from ..io_checks import ensure_writable_dir
    ensure_writable_dir(args.out)  # before minutes of computing, not after
    table, meta = build_table(args.sweeps, backend=args.backend, ensemble=args.ensemble,
                              jobs=args.jobs, ode45=not args.no_ode45,
                              uncertainty=args.uncertainty, samples=args.samples)
    md, cp = write_table(table, meta, args.out)
    print(md.read_text())
    print(f"wrote {md} and {cp}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("table", help="the paper's reported KE ratios beside ours (Markdown, CSV)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sweeps", default="out", help="folder with sweep_undamped/, sweep_damped/ "
                   "(and optionally sweep_*_ode45/) (default out)")
    p.add_argument("--out", default="out", help="folder for table.md, table.csv, table.json (default out; the committed ones: docs/results)")
    p.add_argument("--backend", choices=("fmu", "core", "reference"), default="fmu",
                   help="backend for cells the sweeps lack (default fmu)")
    p.add_argument("--ensemble", type=int, default=DEFAULT_ENSEMBLE, help="ensemble half-width (default 3)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--no-ode45", action="store_true", help="skip the ode45 column")
    p.add_argument("--uncertainty", type=float, default=TABLE_UNCERTAINTY,
                   help=f"relative M, V uncertainty of the distribution column (default "
                        f"{TABLE_UNCERTAINTY:g}; 0: none)")
    p.add_argument("--samples", type=int, default=TABLE_SAMPLES,
                   help=f"samples of the distribution (default {TABLE_SAMPLES})")
    p.set_defaults(func=_cmd_table)
