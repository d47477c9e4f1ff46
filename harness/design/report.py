"""What a design search writes into its folder:

    best.json          the best design (settings, objective, its law's derived quantities), the
                       paper's material beside it, the problem, the seed, DE's summary, versions
    history.csv        every candidate in the order the search made it (infeasible ones too)
    history.json       the same with every candidate's sample values
    verification.json  verify.verify_designs's result (with the point commands it ran)
    objective.png      the objective of every run candidate against its evaluation number, the
                       running best and the paper's material
    maps/              the KE-ratio map of the best material and of the paper's (sweep folders,
                       and map_best.png, map_paper.png drawn by harness.results.figure_maps)
    summary.txt        what the command printed
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..sweep.store import versions, write_text

HISTORY_COLUMNS = ("evaluation", "generation", "status", "feasible", "objective", "n_converged",
                   "max_convergence", "n_runs", "wall_s", "settings", "violations", "error")


def _finite(obj):
    """JSON has no NaN or inf: not-measured numbers become null."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_json(path: Path, data) -> None:
    write_text(path, json.dumps(_finite(data), indent=1))


def write_history(out: Path, history: list, parameters: tuple) -> None:
    """history.csv (one row per candidate: its parameters' values, then HISTORY_COLUMNS) and
    history.json (the records, sample values included)."""
    def objective(h) -> str:
        return repr(float(h["objective"])) if h.get("objective") is not None else ""
    rows = [[h.get("evaluation", ""), h.get("generation", ""), h["status"],
             int(bool(h.get("feasible"))), objective(h),
             h.get("n_converged", ""), h.get("max_convergence", ""), h.get("n_runs", ""),
             h.get("wall_s", ""), json.dumps(h["settings"], sort_keys=True),
             json.dumps(h.get("violations", {})), h.get("error", "")]
            + [repr(float(v)) for v in h["x"]] for h in history]
    path = out / "history.csv"
    tmp = path.with_name(".history.csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(HISTORY_COLUMNS) + list(parameters))
        w.writerows(rows)
    tmp.replace(path)
    write_json(out / "history.json", history)


def write_best(out: Path, problem, search: dict, paper: dict, seed: int, settings: dict) -> dict:
    best = search["best"]
    record = {"best": {**best, **problem.describe(best["x"])},
              "paper": {**paper, **problem.describe(paper["x"])},
              "problem": {"parameters": list(problem.parameters),
                          "bounds": [list(b) for b in problem.bounds],
                          "fixed": dict(problem.fixed), "measure": problem.measure,
                          "constraints": list(problem.constraint_names),
                          "max_snap_force_N": problem.max_snap_force,
                          "max_strain": problem.max_strain, "total_mass_kg": problem.total_mass,
                          "total_length_m": problem.total_length, "backend": problem.backend,
                          "rtols": list(problem.rtols), "target": problem.target,
                          "distribution": problem.distribution,
                          "impacts": [list(s) for s in problem.scales]},
              "search": {"seed": seed, **settings, "de": search["de"],
                         "wall_s": search["wall_s"],
                         "candidates": len(search["history"]),
                         "evaluated": sum(1 for h in search["history"] if h["feasible"]),
                         "started_from_paper": search["started_from_paper"]},
              "versions": versions()}
    write_json(out / "best.json", record)
    return record


def plot_objective(out: Path, history: list, paper_objective: float, measure: str) -> Path:
    """objective.png: each run candidate's objective (dots), the running best (line), the
    paper's material (dashed)."""
    from ..results.figure_maps import _plt
    plt = _plt()
    run = [h for h in history if h["feasible"] and h["status"] == "ok"]
    n = np.array([h["evaluation"] for h in run])
    f = np.array([h["objective"] for h in run])
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.plot(n, f, ".", color="0.55", ms=4, label="candidate")
    ax.plot(n, np.minimum.accumulate(f), "-", color="tab:blue", lw=1.6, label="best so far")
    ax.axhline(paper_objective, color="tab:red", ls="--", lw=1.2, label="the paper's material")
    ax.set_yscale("log")
    ax.set_xlabel("evaluation (feasible candidates, in the search's order)")
    ax.set_ylabel(f"{measure} of max KE$_{{N/2}}$ / KE$_I$ over the impacts")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    path = out / "objective.png"
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)
    return path


def draw_maps(out: Path, sweeps: dict, title_of: dict) -> list[Path]:
    """map_<name>.png for each {name: sweep folder} (harness.results.figure_maps)."""
    from ..results.figure_maps import plot_ratio_map
    from ..sweep.store import read_csv
    paths = []
    for name, folder in sweeps.items():
        rows = read_csv(Path(folder) / "sweep.csv")
        paths += plot_ratio_map(rows, "undamped", out, formats=("png",), name=f"map_{name}",
                                title=title_of[name])
    return paths
