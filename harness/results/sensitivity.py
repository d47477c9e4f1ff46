"""The paper's named cells against tolerance and against input uncertainty.

    python -m harness sensitivity --out docs/results/sensitivity

For each named cell (harness/paper.py, plus the nominal impact), with the core:

by tolerance  the KE ratio at rtol 1e-8 .. 1e-16 (the core's precision floor): where it stops
              moving is where it has converged;
ensemble      the relative spread of V * (1 + k 1e-9), k = -3..3, at rtol 1e-12, 1e-14 and 1e-16:
              a spread that shrinks with the tolerance is integration error, one that stays is a
              property of the impact (harness/certify.py);
uncertainty   the KE ratio's p10 .. p90 over M and V within +-1e-4 and +-1 % (16 samples each,
              each converged): how much one point value means where the landscape is rough.

Writes sensitivity.json, sensitivity.md and sensitivity.png/.pdf into --out.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from bistable_absorber import UNDAMPED
from bistable_absorber.scene import impact_pair

from ..certify import DEFAULT_LADDER, local_distribution, sample_seed, spread
from ..paper import DAMPING, PAPER_CASES

RTOLS = (1e-8, 1e-9, 1e-10, 1e-11, 1e-12, 1e-13, 1e-14, 1e-15, 1e-16)
ENSEMBLE_RTOLS = (1e-12, 1e-14, 1e-16)
ENSEMBLE = range(-3, 4)
UNCERTAINTIES = (1e-4, 1e-2)
SAMPLES = 16


def named_cells() -> list[tuple]:
    """(label, log10 M/M0, log10 V/V0, eta): the nominal impact and the paper's named cells."""
    cells = [("nominal, undamped", 0.0, 0.0, 0.0)]
    for damping, case, lm, lv, value, _ in PAPER_CASES:
        if lm is not None and value is not None:
            cells.append((f"{case}, {damping}", lm, lv, DAMPING[damping]))
    return cells


def _run(mr: float, vr: float, eta: float):
    """run(m_scale, v_scale, rtol) at M = mr M0, V = vr V0 (harness/certify.py's Run)."""
    p = UNDAMPED.with_(eta_Ns_per_m=eta)

    def run(m_scale: float, v_scale: float, rtol: float) -> dict:
        return impact_pair(mr * p.M0_kg * m_scale, vr * p.V0_m_per_s * v_scale, rtol=rtol,
                           params=p)
    return run


def ensemble(mr, vr, eta, rtol=1e-12, ks=ENSEMBLE, scale=1e-9) -> dict:
    """KE ratios of impacts with V scaled by 1 + k*scale: mean, relative spread, values."""
    run = _run(mr, vr, eta)
    vals = [run(1.0, 1.0 + k * scale, rtol)["ke_ratio"] for k in ks]
    mean = sum(vals) / len(vals)
    return {"mean": mean, "spread": spread(vals), "values": vals, "rtol": rtol, "scale": scale}


def measure(cells=None, rtols=RTOLS, log=print) -> list[dict]:
    rows = []
    for label, lm, lv, eta in cells or named_cells():
        run = _run(10 ** lm, 10 ** lv, eta)
        by_rtol = {f"{r:g}": run(1.0, 1.0, r)["ke_ratio"] for r in rtols}
        spreads = {f"{r:g}": spread([run(1.0, 1.0 + k * 1e-9, r)["ke_ratio"] for k in ENSEMBLE])
                   for r in ENSEMBLE_RTOLS}
        local = {}
        for u in UNCERTAINTIES:
            d = local_distribution(run, u, SAMPLES, DEFAULT_LADDER[1:], seed=sample_seed(lm, lv, eta))
            local[f"{u:g}"] = {k: d[k] for k in ("median", "p10", "p90", "min", "max", "n",
                                                 "n_converged")}
        rows.append({"cell": label, "log10_mass_ratio": lm, "log10_velocity_ratio": lv,
                     "eta": eta, "ke_ratio_by_rtol": by_rtol, "ensemble_spread_by_rtol": spreads,
                     "local": local})
        if log:
            log(f"  {label}: done")
    return rows


def to_markdown(rows) -> str:
    rt = list(rows[0]["ke_ratio_by_rtol"])
    er = list(rows[0]["ensemble_spread_by_rtol"])
    lines = ["### KE ratio against rtol (core)", "",
             "| cell | " + " | ".join(f"{r}" for r in rt) + " |", "|" + "---|" * (len(rt) + 1)]
    for row in rows:
        lines.append(f"| {row['cell']} | " + " | ".join(f"{v:.5g}" for v in row["ke_ratio_by_rtol"].values()) + " |")
    lines += ["", "### Ensemble spread (V * (1 + k 1e-9), k = -3..3) against rtol, and the KE "
              f"ratio over M, V within ± U ({SAMPLES} samples, each converged)", "",
              "| cell | " + " | ".join(f"spread at {r}" for r in er) + " | "
              + " | ".join(f"±{u}: median [p10, p90]" for u in rows[0]["local"]) + " |",
              "|" + "---|" * (len(er) + len(rows[0]["local"]) + 1)]
    for row in rows:
        sp = " | ".join(f"{v:.1e}" for v in row["ensemble_spread_by_rtol"].values())
        loc = " | ".join(f"{d['median']:.4g} [{d['p10']:.4g}, {d['p90']:.4g}]"
                         for d in row["local"].values())
        lines.append(f"| {row['cell']} | {sp} | {loc} |")
    return "\n".join(lines)


def plot(rows, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for row in rows:
        r = [float(k) for k in row["ke_ratio_by_rtol"]]
        v = list(row["ke_ratio_by_rtol"].values())
        final = v[-1]
        # the tightest value is the yardstick; the others against it
        line, = ax.loglog(r[:-1], [max(abs(x - final) / final, 1e-12) for x in v[:-1]],
                          marker="o", ms=3, label=row["cell"])
        sp = row["ensemble_spread_by_rtol"]
        ax.loglog([float(k) for k in sp], [max(s, 1e-12) for s in sp.values()], ls=":", lw=1,
                  marker="x", ms=4, color=line.get_color())
    ax.invert_xaxis()
    ax.set_xlabel("relative tolerance rtol")
    ax.set_ylabel(f"|KE ratio(rtol) - KE ratio({RTOLS[-1]:g})| / KE ratio")
    ax.set_title("KE ratio against tolerance (solid); ensemble spread V x (1 + k 1e-9) (dotted)",
                 fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "sensitivity.png", dpi=110)
    fig.savefig(out / "sensitivity.pdf")
    plt.close(fig)


def _cmd(args) -> int:
    from ..io_checks import ensure_writable_dir
    out = ensure_writable_dir(args.out)
    rows = measure()
    (out / "sensitivity.json").write_text(json.dumps(rows, indent=1))
    md = to_markdown(rows)
    (out / "sensitivity.md").write_text(md + "\n")
    plot(rows, out)
    print(md)
    return 0


def register(sub) -> None:
    p = sub.add_parser("sensitivity", help="the paper's named cells against tolerance and input "
                       "uncertainty (a few minutes)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/sensitivity", help="output folder (default out/sensitivity)")
    p.set_defaults(func=_cmd)
