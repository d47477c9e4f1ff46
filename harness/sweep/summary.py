"""A sweep's summary: counts and extremes of its rows (summarize, in sweep.json) and the
lines the sweep command prints (format_summary)."""
from __future__ import annotations

import math

from .cell import DEFAULT_TARGET


def _count(values) -> dict:
    out: dict = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return out


def summarize(rows: list[dict], target: float = DEFAULT_TARGET, axes: tuple = ()) -> dict:
    """Counts and extremes of a sweep's rows (an extreme names its chain axes' values too)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    flagged = [r for r in rows if r.get("flag")]
    sensitive = [r for r in ok if r.get("sensitive")]
    reasons: dict = {}
    for r in flagged:
        kind = r["flag"].split(":")[0]
        reasons[kind] = reasons.get(kind, 0) + 1

    def cell(r, key="ke_ratio"):
        return {"log10_mass_ratio": r["log10_mass_ratio"],
                "log10_velocity_ratio": r["log10_velocity_ratio"], "ke_ratio": r[key],
                "ensemble_mean": r.get("ensemble_mean"), "robustness": r.get("robustness"),
                "convergence": r.get("convergence"), "flag": r.get("flag", ""),
                **({"axes": {a: r.get(a) for a in axes}} if axes else {})}

    finite = [r for r in ok if math.isfinite(r["ke_ratio"])]
    out = {
        "n_cells": len(rows), "n_ok": len(ok), "n_failed": len(rows) - len(ok),
        "target": target,
        "n_flagged": len(flagged), "flag_reasons": reasons,
        "flagged_cells": [[r["log10_mass_ratio"], r["log10_velocity_ratio"],
                           "".join(f"{a} = {r.get(a)!r}, " for a in axes) + r["flag"]]
                          for r in flagged],
        "n_sensitive": len(sensitive),
        "n_converged": sum(1 for r in ok if r.get("converged")),
        "max_convergence_unflagged": max((r["convergence"] for r in ok if not r.get("flag")),
                                         default=None),
        "max_robustness": max((r["robustness"] for r in ok if math.isfinite(r["robustness"])),
                              default=None),
        "max_energy_error": max((r["energy_error"] for r in ok), default=None),
        "n_bistable_better": sum(1 for r in finite if r["ke_ratio"] > 1),
        "verdicts": _count(r.get("verdict", "") for r in ok),
        "rtol_needed": {f"{k:g}": v for k, v in sorted(
            _count(r["rtol"] for r in ok if math.isfinite(r["rtol"])).items(), reverse=True)},
    }
    loc = [r for r in ok if math.isfinite(r.get("local_median", float("nan")))]
    if loc:
        out["local"] = {"uncertainty": loc[0]["local_uncertainty"], "n_cells": len(loc),
                        "samples_per_cell": max(int(r["local_n"]) for r in loc),
                        "n_samples_unconverged": sum(int(r["local_n"]) - int(r["local_n_converged"])
                                                     for r in loc),
                        "best_median": cell(max(loc, key=lambda r: r["local_median"]),
                                            "local_median"),
                        "widest_band": cell(max(loc, key=lambda r: r["local_p90"] / r["local_p10"]),
                                            "local_median")}
    if finite:
        out["best"] = cell(max(finite, key=lambda r: r["ke_ratio"]))
        out["worst"] = cell(min(finite, key=lambda r: r["ke_ratio"]))
        ens = [r for r in finite if math.isfinite(r.get("ensemble_mean", float("nan")))]
        if ens:
            out["best_ensemble_mean"] = cell(max(ens, key=lambda r: r["ensemble_mean"]),
                                             "ensemble_mean")
            out["worst_ensemble_mean"] = cell(min(ens, key=lambda r: r["ensemble_mean"]),
                                              "ensemble_mean")
    return out


def _where(record: dict) -> str:
    """Where a sweep's cells ran, for its summary."""
    t, ex = record.get("timing", {}), record.get("executor") or {}
    if ex.get("kind") == "dask":
        return (f"Dask {ex.get('scheduler')}: {ex.get('workers')} workers, "
                f"{ex.get('jobs')} threads")
    return f"{t.get('jobs', ex.get('jobs'))} processes"


def format_summary(record: dict) -> str:
    s, t, c = record["summary"], record.get("timing", {}), record["config"]
    lines = [f"sweep: {s['n_cells']} cells ({s['n_ok']} ok, {s['n_failed']} failed), backend "
             f"{c['backend']}, eta {c['eta']:g} N s/m, rtol ladder "
             f"{', '.join(f'{r:g}' for r in c['rtols'])}, ensemble "
             + (f"{2 * c['ensemble'] + 1} impacts (V * (1 + k*{c['ensemble_step']:g}))"
                if c["ensemble"] else "none")]
    if record.get("status") == "interrupted":
        lines.append(f"  interrupted: {t['cells_left']} of {record['grid']['n_cells']} cells not run")
    if record.get("csv_rows_outside_grid"):
        lines.append(f"  sweep.csv also keeps {record['csv_rows_outside_grid']} rows outside this "
                     "grid (from earlier sweeps)")
    lines.append(f"  convergence <= {s['target']:g}: {s['n_converged']} cells; flagged: "
                 f"{s['n_flagged']} ({', '.join(f'{k} {v}' for k, v in s['flag_reasons'].items()) or 'none'})")
    if s.get("verdicts"):
        lines.append("  verdicts: " + ", ".join(f"{k} {v}" for k, v in s["verdicts"].items())
                     + "; tolerance needed: " + ", ".join(f"rtol {k}: {v}"
                                                          for k, v in s["rtol_needed"].items()))
    if s.get("local"):
        lo = s["local"]
        b, w = lo["best_median"], lo["widest_band"]
        lines.append(f"  local distribution over M, V within +-{lo['uncertainty']:g} "
                     f"({lo['samples_per_cell']} samples per cell, {lo['n_samples_unconverged']} "
                     f"samples unconverged): best median {b['ke_ratio']:.4g} at "
                     f"(10^{b['log10_mass_ratio']:g}, 10^{b['log10_velocity_ratio']:g}); widest "
                     f"p10-p90 band at (10^{w['log10_mass_ratio']:g}, 10^{w['log10_velocity_ratio']:g})")
    for lm, lv, reason in s["flagged_cells"][:30]:
        lines.append(f"    flagged (10^{lm:g}, 10^{lv:g}): {reason}")
    if len(s["flagged_cells"]) > 30:
        lines.append(f"    ... and {len(s['flagged_cells']) - 30} more (see sweep.csv)")
    mr = s.get("max_robustness")
    lines.append(f"  robustness > {s['target']:g} (sensitive, hatched): {s['n_sensitive']} cells; "
                 f"largest spread {mr:.3g}" if mr is not None else "  robustness: not measured "
                 "(no ensemble)")
    for key, name in (("best", "best"), ("worst", "worst")):
        if key in s:
            b = s[key]
            chain = "".join(f", {a} = {v:g}" for a, v in (b.get("axes") or {}).items())
            lines.append(f"  {name}: KE ratio {b['ke_ratio']:.4g} at M/M0 = 10^{b['log10_mass_ratio']:g}, "
                         f"V/V0 = 10^{b['log10_velocity_ratio']:g}{chain} (ensemble mean "
                         f"{b['ensemble_mean']:.4g}, spread {b['robustness']:.2g}, convergence "
                         f"{b['convergence']:.2g})")
    if "best_ensemble_mean" in s:
        b = s["best_ensemble_mean"]
        chain = "".join(f", {a} = {v:g}" for a, v in (b.get("axes") or {}).items())
        lines.append(f"  best ensemble mean: {b['ke_ratio']:.4g} at (10^{b['log10_mass_ratio']:g}, "
                     f"10^{b['log10_velocity_ratio']:g}{chain})")
    me = s.get("max_energy_error")
    lines.append(f"  bistable better than linear (ratio > 1) in {s['n_bistable_better']} cells; "
                 f"largest energy-balance error " + (f"{me:.2g}" if me is not None else "–"))
    if t:
        spp = t.get("seconds_per_pair")
        lines.append(f"  time: {t['wall_s_this_run']:.1f} s wall this run ({t['cells_this_run']} cells, "
                     f"{t['simulations_this_run']} simulations, {_where(record)}"
                     + (f", {spp:.3f} s per pair per process" if spp else "")
                     + f"); {t['cells_resumed']} cells resumed; total {t['wall_s_total']:.1f} s")
    return "\n".join(lines)


