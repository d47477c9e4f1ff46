"""Comparing two sweeps cell by cell."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .cell import DEFAULT_TARGET, _relative
from .store import read_csv, read_json, row_key


# ---------------------------------------------------------------------------------------------
# comparing two sweeps cell by cell
# ---------------------------------------------------------------------------------------------
def compare_sweeps(a_dir, b_dir, tol: float = DEFAULT_TARGET, quality_dir=None) -> dict:
    """Cell-by-cell relative difference of ke_ratio between two sweeps (same grid).

    A cell agrees if the difference is <= tol, or, where the cell is sensitive, <= its
    robustness (ensemble spread): from ``quality_dir`` (a full sweep) if given, else the larger
    of the two sweeps' own robustness values. Sweeps with chain axes (sweep --axis) compare
    point by point: both must have the same axes (their sweep.json says which)."""
    ja, jb = (read_json(Path(d) / "sweep.json", advice="rerun that sweep with --fresh")
              if (Path(d) / "sweep.json").exists() else {} for d in (a_dir, b_dir))
    axes = tuple((ja.get("config") or {}).get("axes", ()))
    if axes != tuple((jb.get("config") or {}).get("axes", ())):
        raise ValueError(f"{a_dir} and {b_dir} sweep other axes ({', '.join(axes) or 'none'} "
                         f"and {', '.join((jb.get('config') or {}).get('axes', ())) or 'none'}): "
                         "compare sweeps of the same axes")

    def by_cell(folder) -> dict:
        rows = read_csv(Path(folder) / "sweep.csv")
        return {k: r for r in rows if (k := row_key(r, axes)) is not None}
    a, b = by_cell(a_dir), by_cell(b_dir)
    q = by_cell(quality_dir) if quality_dir else {}
    common = sorted(set(a) & set(b))
    cells = []
    for k in common:
        ra, rb = a[k], b[k]
        d = _relative(ra["ke_ratio"], rb["ke_ratio"])
        if k in q:
            spread = q[k].get("robustness", float("nan"))
        else:
            spread = max((x for x in (ra.get("robustness", float("nan")),
                                      rb.get("robustness", float("nan"))) if math.isfinite(x)),
                         default=float("nan"))
        qrow = q.get(k) or {}
        conv = qrow.get("convergence", float("nan"))
        within_tol = math.isfinite(d) and d <= tol
        within_spread = math.isfinite(d) and math.isfinite(spread) and d <= spread
        cells.append({"log10_mass_ratio": k[0], "log10_velocity_ratio": k[1],
                      **dict(zip(axes, k[2:])),
                      "ke_ratio_a": ra["ke_ratio"], "ke_ratio_b": rb["ke_ratio"],
                      "rel_diff": d, "spread": spread, "within_tol": within_tol,
                      "within_spread": within_spread, "agree": within_tol or within_spread,
                      "quality_convergence": conv,
                      "quality_rtol": qrow.get("rtol", float("nan")),
                      # the quality sweep certified this cell only at a tighter tolerance than
                      # the one compared: a difference here is under-resolution of a and b
                      "needs_tighter": bool(q) and qrow.get("rtol", 0.0) < min(
                          ra.get("rtol", math.inf), rb.get("rtol", math.inf)),
                      "quality_flag": qrow.get("flag", "") if q else ""})
    diffs = np.array([c["rel_diff"] for c in cells], dtype=float)
    fin = diffs[np.isfinite(diffs)]
    return {
        "a": str(a_dir), "b": str(b_dir), "tol": tol, "quality": str(quality_dir) if quality_dir else None,
        "n_common": len(common), "only_a": len(set(a) - set(b)), "only_b": len(set(b) - set(a)),
        "n_within_tol": sum(c["within_tol"] for c in cells),
        "n_within_spread_only": sum(c["within_spread"] and not c["within_tol"] for c in cells),
        "n_agree": sum(c["agree"] for c in cells),
        "max_rel_diff": float(fin.max()) if fin.size else None,
        "median_rel_diff": float(np.median(fin)) if fin.size else None,
        "disagree": [c for c in cells if not c["agree"]],
        "n_disagree_flagged": sum(1 for c in cells if not c["agree"] and c["quality_flag"]),
        "n_disagree_needs_tighter": sum(1 for c in cells if not c["agree"] and c["needs_tighter"]),
        "wall_a": ja.get("timing", {}).get("wall_s_total"),
        "wall_b": jb.get("timing", {}).get("wall_s_total"),
        "sims_a": ja.get("timing", {}).get("simulations_this_run"),
        "sims_b": jb.get("timing", {}).get("simulations_this_run"),
        "backend_a": ja.get("config", {}).get("backend"),
        "backend_b": jb.get("config", {}).get("backend"),
        "cells": cells,
    }


def format_compare(cmp: dict) -> str:
    lines = [f"compare {cmp['a']} ({cmp['backend_a']}) vs {cmp['b']} ({cmp['backend_b']}): "
             f"{cmp['n_common']} common cells",
             f"  |difference| <= {cmp['tol']:g}: {cmp['n_within_tol']}; within the cell's ensemble "
             f"spread only: {cmp['n_within_spread_only']}; disagree: {len(cmp['disagree'])}",
             f"  relative difference: median {cmp['median_rel_diff']:.2g}, max {cmp['max_rel_diff']:.2g}"]
    if cmp["quality"] and cmp["disagree"]:
        lines.append(f"  of the disagreeing cells, {cmp['n_disagree_flagged']} are flagged "
                     f"(not converged) in {cmp['quality']}, and "
                     f"{cmp['n_disagree_needs_tighter']} converge there only at a tighter rtol "
                     "than the one compared")
    for c in cmp["disagree"][:20]:
        extra = ""
        if cmp["quality"]:
            qc = c.get("quality_convergence", float("nan"))
            extra = (f", convergence {qc:.2g}" if math.isfinite(qc) else "") + (
                ", flagged" if c.get("quality_flag") else "") + (
                f", needs rtol {c['quality_rtol']:g}" if c.get("needs_tighter") else "")
        lines.append(f"    (10^{c['log10_mass_ratio']:g}, 10^{c['log10_velocity_ratio']:g}): "
                     f"{c['ke_ratio_a']:.6g} vs {c['ke_ratio_b']:.6g}, diff {c['rel_diff']:.2g}, "
                     f"spread {c['spread']:.2g}{extra}")
    if cmp["wall_a"] is not None and cmp["wall_b"] is not None:
        lines.append(f"  wall time: {cmp['backend_a']} {cmp['wall_a']:.1f} s "
                     f"({cmp['sims_a']} simulations), {cmp['backend_b']} {cmp['wall_b']:.1f} s "
                     f"({cmp['sims_b']} simulations); ratio {cmp['wall_b'] / cmp['wall_a']:.1f}x")
    return "\n".join(lines)


