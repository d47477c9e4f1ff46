"""Where tightening the tolerance stops helping: the core's precision floor.

    python -m harness precision-floor [--json FILE]

Runs the KE ratio at a few hard cells (the damped V/V0 = 10^0.25 row around the paper's best
cell, and the nominal impact) from rtol 1e-13 down to 3e-17, below the core's floor
(``bistable_absorber.simulation.RTOL_FLOOR``, which this command lifts for the measurement),
and prints each value, its change from the previous rtol, the energy-balance error and the
right-hand-side count. Above the floor successive values approach each other; below it they
wander at the level that round-off leaves.

The same measurement on the core before the compensated state update (commit b9e240c):

    git worktree add /tmp/before b9e240c
    PYTHONPATH=/tmp/before/fmu_src python -m harness precision-floor
"""
from __future__ import annotations

import argparse
import json
import time

#: (log10 M/M0, log10 V/V0, eta [N s/m]): the cells the floor was measured on.
FLOOR_CELLS = ((0.0, 0.25, 0.164), (0.125, 0.25, 0.164), (-0.25, 0.25, 0.164), (0.0, 0.0, 0.0))
FLOOR_RTOLS = (1e-13, 1e-14, 1e-15, 3e-16, 1e-16, 3e-17)


def measure_floor(cells=FLOOR_CELLS, rtols=FLOOR_RTOLS, progress=print) -> list[dict]:
    """One row per (cell, rtol): ke_ratio, rel_change from the previous rtol, energy_error, nfev."""
    from bistable_absorber import UNDAMPED, simulation
    from bistable_absorber.scene import impact_pair
    check = simulation.validate_rtol
    simulation.validate_rtol = lambda rtol: None  # measure below the floor, on purpose
    rows = []
    try:
        for lm, lv, eta in cells:
            p = UNDAMPED.with_(eta_Ns_per_m=eta)
            prev = None
            for rtol in rtols:
                start = time.perf_counter()
                # eta given explicitly: older cores (before ee96820) let its default override params
                r = impact_pair(10 ** lm * p.M0_kg, 10 ** lv * p.V0_m_per_s, eta_Ns_per_m=eta,
                                rtol=rtol, params=p)
                row = {"log10_mass_ratio": lm, "log10_velocity_ratio": lv, "eta": eta,
                       "rtol": rtol, "ke_ratio": r["ke_ratio"],
                       "rel_change": abs(r["ke_ratio"] - prev) / abs(r["ke_ratio"]) if prev else None,
                       "energy_error": r["energy_error"], "nfev": r["nfev"],
                       "wall_s": time.perf_counter() - start}
                prev = r["ke_ratio"]
                rows.append(row)
                if progress:
                    progress(format_row(row))
    finally:
        simulation.validate_rtol = check
    return rows


def format_row(r: dict) -> str:
    change = f"{r['rel_change']:.1e}" if r["rel_change"] is not None else "-"
    return (f"(10^{r['log10_mass_ratio']:g}, 10^{r['log10_velocity_ratio']:g}) eta {r['eta']:g}  "
            f"rtol {r['rtol']:.0e}  KE ratio {r['ke_ratio']:.6f}  change {change:>7}  "
            f"energy error {r['energy_error']:.1e}  nfev {r['nfev']}")


def _cmd(args) -> int:
    rows = measure_floor()
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("precision-floor", help="KE ratio against rtol down past the "
                              "core's floor (1e-13 .. 3e-17) at hard cells",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", default=None, help="also write the rows as JSON here")
    p.set_defaults(func=_cmd)
