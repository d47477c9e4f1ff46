"""The work-precision diagrams of ``python -m harness bench`` (harness/bench/work_precision.py
measures)."""
from __future__ import annotations

import math
from pathlib import Path


def plot(results, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    conds = list(results["conditions"])
    fig, axes = plt.subplots(2, len(conds), figsize=(5.2 * len(conds), 8.5), squeeze=False)
    for c, name in enumerate(conds):
        cond = results["conditions"][name]
        for r, (key, what, wall) in enumerate((("err_bistable", "max KE$_{N/2}$ (bistable)", "wall_bistable"),
                                               ("err_ratio", "KE ratio", "wall_pair"))):
            ax = axes[r, c]
            for label, rows in cond["solvers"].items():
                pts = [(row[wall], max(row[key], 1e-16)) for row in rows if math.isfinite(row[key])]
                if pts:
                    ax.loglog(*zip(*pts), marker="o", ms=3, label=label)
            refc = cond["reference"]
            floor = refc["uncertainty_ratio"] if key == "err_ratio" else refc["uncertainty_ke"]["bistable"]
            ax.axhline(max(floor, 1e-16), color="grey", ls=":", lw=1, label="reference uncertainty")
            ax.set_xlabel("wall time per run [s]" if wall != "wall_pair" else "wall time per pair (both materials) [s]")
            ax.set_ylabel(f"relative error of {what}")
            mr, vr = cond["mass_ratio"], cond["velocity_ratio"]
            ax.set_title(f"{name}: M/M0 = {mr:.3g}, V/V0 = {vr:.3g}, eta = {cond['eta']:g}", fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Work-precision, {results['machine']['cpu']} ({results['machine']['cores']} cores)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "work_precision.png", dpi=110)
    fig.savefig(out / "work_precision.pdf")
    plt.close(fig)
