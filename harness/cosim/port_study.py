"""Error against the communication step per coupling port and master (issue 15).

Both ports (ports.py: force, kinematic) in both masters: the project's (master.CoSimulation,
Jacobi) and libcosim's fixed-step master (libcosim_master). Behind
docs/results/figures/cosim_ports_error_vs_step.png and the recommended-step table of
docs/cosim.md; ``python -m harness cosim --sweep-ports`` runs it.
"""
from __future__ import annotations

import math
from dataclasses import asdict

from ..hosts.fmpy_host import FMUError
from .libcosim_master import run_libcosim
from .master import CoSimulation
from .ports import PORTS
from .scenario import Scenario
from .study import QUANTITIES, compare
from .system_ode import monolithic

MASTERS = ("project", "libcosim")
#: (port, master) pairs compared, in the figure's order.
COMBINATIONS = tuple((p, m) for p in PORTS for m in MASTERS)
DEFAULT_PORT_STEPS = (2e-3, 1e-3, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5, 5e-6, 2e-6, 1e-6)


def run_one(sc: Scenario, H: float, port_name: str, master: str, fmus: dict) -> dict:
    """One run of the port in the master; ``fmus``: {port: (absorber, carriage)} paths."""
    absorber, carriage = fmus[port_name]
    if master == "project":
        return CoSimulation(absorber, carriage).run(sc, H, "jacobi")
    if master == "libcosim":
        return run_libcosim(sc, H, absorber, carriage, port_name)
    raise ValueError(f"master = {master!r} is invalid: use one of {MASTERS}")


def port_study(sc: Scenario, fmus: dict, steps=DEFAULT_PORT_STEPS, combinations=COMBINATIONS,
               ref: dict | None = None, progress=None) -> dict:
    """Every (port, master) at every step; relative errors against the monolithic solution
    and the convergence orders (``convergence_orders``)."""
    ref = ref or monolithic(sc)
    rows = []
    for port_name, master in combinations:
        for H in steps:
            try:
                r = run_one(sc, H, port_name, master, fmus)
            except (FMUError, RuntimeError) as exc:
                r = {"failed": str(exc)[-500:], "peak_contact_force": math.nan,
                     "ke_mid_max": math.nan, "wall_s": math.nan}
            row = {"port": port_name, "master": master, "H": H,
                   **{k: r.get(k) for k in ("peak_contact_force", "ke_mid_max", "wall_s", "steps",
                                            "contact_force_sampled_max", "failed")},
                   **compare(r, ref, sc)}
            rows.append(row)
            if progress:
                progress(row)
    study = {"scenario": asdict(sc),
             "reference": {k: ref[k] for k in ("peak_contact_force", "ke_mid_max", "rtol",
                                               "wall_s")},
             "rows": rows}
    study["orders"] = convergence_orders(study)
    return study


def _rows(study, port_name, master):
    return sorted((r for r in study["rows"] if r["port"] == port_name and r["master"] == master),
                  key=lambda r: -r["H"])


def convergence_orders(study: dict) -> dict:
    """Per "port/master" and quantity: ``pairs``, the order log(e_i / e_{i+1}) / log(H_i /
    H_{i+1}) between successive stable steps (largest first), and ``slope``, the
    least-squares slope of log|e| against log H over all of them (robust where the error
    changes sign between two steps, which makes one pair's order meaningless)."""
    out = {}
    for port_name, master in {(r["port"], r["master"]) for r in study["rows"]}:
        rows = [r for r in _rows(study, port_name, master) if not r["unstable"]]
        out[f"{port_name}/{master}"] = per_q = {}
        for q in QUANTITIES:
            pts = [(math.log(r["H"]), math.log(abs(r[f"rel_err_{q}"]))) for r in rows
                   if r[f"rel_err_{q}"] != 0 and math.isfinite(r[f"rel_err_{q}"])]
            pairs = [{"H": [math.exp(a[0]), math.exp(b[0])],
                      "order": (a[1] - b[1]) / (a[0] - b[0])} for a, b in zip(pts, pts[1:])]
            slope = None
            if len(pts) >= 2:
                mx = sum(p[0] for p in pts) / len(pts)
                my = sum(p[1] for p in pts) / len(pts)
                slope = (sum((p[0] - mx) * (p[1] - my) for p in pts)
                         / sum((p[0] - mx) ** 2 for p in pts))
            per_q[q] = {"pairs": pairs, "slope": slope}
    return out


def recommend(study: dict, port_name: str, master: str, target: float = 1e-3) -> float | None:
    """Largest step from which on (all smaller steps too) both errors stay below target."""
    best = None
    for r in sorted(_rows(study, port_name, master), key=lambda r: r["H"]):
        if r["unstable"] or not all(abs(r[f"rel_err_{q}"]) < target for q in QUANTITIES):
            break
        best = r["H"]
    return best
