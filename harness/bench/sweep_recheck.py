"""Do the committed sweeps still come out of this core? (``python -m harness bench
--recheck-sweeps K``)

Reruns K evenly spaced cells of each committed sweep (docs/results/sweeps/sweep_undamped and
sweep_damped) with the core at the tolerance each row records, and prints each cell's KE ratio
and energy-balance error then and now, and the largest relative change over the converged
cells. A change of the core that should move results only at round-off must keep that ~0
(docs/benchmarks.md: the unrolled core reproduces them to the bit).
"""
from __future__ import annotations

import csv
from pathlib import Path

SWEEPS = ("sweep_undamped", "sweep_damped")
SWEEP_DIR = Path(__file__).resolve().parents[2] / "docs" / "results" / "sweeps"


def sample_rows(k: int, sweeps=SWEEPS, folder=SWEEP_DIR) -> list[tuple[str, dict]]:
    """k evenly spaced rows with status ok of each sweep's sweep.csv."""
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"--recheck-sweeps {k!r} is invalid: give a number of cells >= 1")
    out = []
    for name in sweeps:
        with open(Path(folder) / name / "sweep.csv", newline="") as fh:
            rows = [r for r in csv.DictReader(fh) if r["status"] == "ok"]
        step = max(1, len(rows) // k)
        out += [(name, r) for r in rows[::step][:k]]
    return out


def recheck(k: int, log=print) -> dict:
    """Rerun the sampled cells; returns the rows and the worst change of a converged cell."""
    from .. import backends
    rows, worst = [], 0.0
    for name, r in sample_rows(k):
        now = backends.point(float(r["mass_ratio"]), float(r["velocity_ratio"]),
                             eta=float(r["eta"]), backend="core", rtol=float(r["rtol"]))
        then = float(r["ke_ratio"])
        row = {"sweep": name, "log10_mass_ratio": float(r["log10_mass_ratio"]),
               "log10_velocity_ratio": float(r["log10_velocity_ratio"]),
               "rtol": float(r["rtol"]), "verdict": r["verdict"], "ke_ratio_then": then,
               "ke_ratio_now": now["ke_ratio"], "rel_change": abs(now["ke_ratio"] - then) / then,
               "energy_error_then": float(r["energy_error"]),
               "energy_error_now": now["energy_error"]}
        rows.append(row)
        if row["verdict"] == "converged":
            worst = max(worst, row["rel_change"])
        if log:
            log(f"{name} (10^{row['log10_mass_ratio']:g}, 10^{row['log10_velocity_ratio']:g}) "
                f"rtol {row['rtol']:.0e} {row['verdict']}: KE ratio {then:.12g} -> "
                f"{row['ke_ratio_now']:.12g} (change {row['rel_change']:.1e}), energy error "
                f"{row['energy_error_then']:.2e} -> {row['energy_error_now']:.2e}")
    if log:
        log(f"largest change of a converged cell: {worst:.1e} ({len(rows)} cells)")
    return {"rows": rows, "worst_converged_change": worst}
