"""How the KE ratio at the paper's named cells moves with tolerance (``python -m harness sensitivity``).

For each named cell: the KE ratio at rtol 1e-8 ... 1e-14 (core), and the spread of an ensemble
of physically identical impacts (V scaled by 1 + k 1e-9, k = -3..3) at the default tolerance.
A cell whose tolerance-to-tolerance changes fall below its ensemble spread is as converged as
double precision allows: its point value is one sample, the ensemble mean the usable number.
Writes sensitivity.json, sensitivity.md and sensitivity.png/.pdf.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bistable_absorber import DEFAULT_RTOL, UNDAMPED
from bistable_absorber.scene import impact_pair

#: The paper's named cells (MODEL.md): (label, M/M0, V/V0, eta).
NAMED_CELLS = [
    ("nominal, undamped", 1.0, 1.0, 0.0),
    ("Fig. 3a worst, undamped", 10 ** -1, 10 ** 0.75, 0.0),
    ("Fig. 3b good, undamped", 10 ** -0.625, 10 ** 0.25, 0.0),
    ("Fig. 3c poor, undamped", 10 ** 0.75, 10 ** 0.75, 0.0),
    ("Fig. 5a worst, damped", 10 ** -1, 10 ** 0.75, 0.164),
    ("Fig. 5b best, damped", 10 ** -0.25, 10 ** 0.25, 0.164),
]
RTOLS = [1e-8, 1e-9, 1e-10, 1e-11, 1e-12, 1e-13, 1e-14]
ENSEMBLE = range(-3, 4)


def ensemble(mr, vr, eta, rtol=DEFAULT_RTOL, ks=ENSEMBLE, scale=1e-9) -> dict:
    """KE ratios of impacts with V scaled by 1 + k*scale: mean, relative spread, values."""
    p = UNDAMPED.with_(eta_Ns_per_m=eta)
    vals = [impact_pair(mr * p.M0_kg, vr * p.V0_m_per_s * (1 + k * scale), eta, rtol=rtol,
                        params=p)["ke_ratio"] for k in ks]
    mean = float(np.mean(vals))
    return {"mean": mean, "spread": float((max(vals) - min(vals)) / mean),
            "std_rel": float(np.std(vals) / mean), "values": vals, "rtol": rtol, "scale": scale}


def measure(cells=NAMED_CELLS, rtols=RTOLS) -> list[dict]:
    rows = []
    for label, mr, vr, eta in cells:
        p = UNDAMPED.with_(eta_Ns_per_m=eta)
        by_rtol = {r: impact_pair(mr * p.M0_kg, vr * p.V0_m_per_s, eta, rtol=r, params=p)["ke_ratio"]
                   for r in rtols}
        rows.append({"cell": label, "mass_ratio": mr, "velocity_ratio": vr, "eta": eta,
                     "ke_ratio_by_rtol": {f"{r:g}": v for r, v in by_rtol.items()},
                     "ensemble": ensemble(mr, vr, eta)})
    return rows


def to_markdown(rows) -> str:
    rt = list(rows[0]["ke_ratio_by_rtol"])
    head = "| cell | " + " | ".join(f"rtol {r}" for r in rt) + " | ensemble mean | spread |"
    lines = [head, "|" + "---|" * (len(rt) + 3)]
    for row in rows:
        vals = " | ".join(f"{v:.5g}" for v in row["ke_ratio_by_rtol"].values())
        ens = row["ensemble"]
        lines.append(f"| {row['cell']} | {vals} | {ens['mean']:.5g} | {ens['spread']:.1e} |")
    lines.append("")
    lines.append(f"Ensemble: V scaled by 1 + k*1e-9, k = -3..3, at rtol {DEFAULT_RTOL:g}; spread = "
                 "(max - min) / mean of the KE ratio.")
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
        # the last (tightest) value is the yardstick; plot the others against it
        line, = ax.loglog(r[:-1], [max(abs(x - final) / final, 1e-10) for x in v[:-1]], marker="o",
                          ms=3, label=row["cell"])
        ax.axhline(max(row["ensemble"]["spread"], 1e-10), color=line.get_color(), ls=":", lw=1)
    ax.invert_xaxis()
    ax.set_xlabel("relative tolerance rtol")
    ax.set_ylabel("|KE ratio(rtol) - KE ratio(1e-14)| / KE ratio(1e-14)")
    ax.set_title("KE ratio against tolerance; dotted: ensemble spread (V x (1 + k 1e-9))", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "sensitivity.png", dpi=110)
    fig.savefig(out / "sensitivity.pdf")
    plt.close(fig)


def _cmd(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = measure()
    (out / "sensitivity.json").write_text(json.dumps(rows, indent=1))
    md = to_markdown(rows)
    (out / "sensitivity.md").write_text(md + "\n")
    plot(rows, out)
    print(md)
    return 0


def register(sub) -> None:
    p = sub.add_parser("sensitivity", help="KE ratio at the paper's named cells against tolerance")
    p.add_argument("--out", default="out/sensitivity", help="output folder (default out/sensitivity)")
    p.set_defaults(func=_cmd)
