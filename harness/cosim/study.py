"""Error against the communication step: every coupling scheme against the one-ODE reference."""
from __future__ import annotations

import math
from dataclasses import asdict

from ..hosts.fmpy_host import FMUError
from .master import CoSimulation
from .ports import FORCE
from .scenario import Scenario
from .system_ode import monolithic

#: The force port's recommended communication step (docs/cosim.md, measured by
#: ``error_vs_step``; ports.Port.recommended_step holds each port's).
RECOMMENDED_STEP_S = FORCE.recommended_step
#: (label, method, order) of the coupling schemes compared.
SCHEMES = (("jacobi", "jacobi", "absorber-first"),
           ("gauss-seidel (absorber first)", "gauss-seidel", "absorber-first"),
           ("gauss-seidel (carriage first)", "gauss-seidel", "carriage-first"))
DEFAULT_STEPS = (2e-3, 1e-3, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5, 5e-6, 2e-6, 1e-6)
QUANTITIES = ("peak_contact_force", "ke_mid_max")


def compare(run: dict, ref: dict, sc: Scenario) -> dict:
    """Relative errors of a co-simulation against the monolithic reference, and stability.

    A run counts as unstable when its interface force diverged, the run failed, or the
    co-simulated KE at layer N/2 exceeds the system's whole input energy (the explicit
    coupling then creates energy)."""
    e_in = 0.5 * (sc.M + sc.Mc) * sc.V ** 2
    err = {q: run[q] / ref[q] - 1.0 for q in QUANTITIES}
    unstable = bool(run.get("failed") or run.get("diverged_at") is not None
                    or not all(math.isfinite(v) for v in err.values())
                    or run["ke_mid_max"] > e_in)
    return {**{f"rel_err_{q}": v for q, v in err.items()}, "unstable": unstable}


def error_vs_step(sc: Scenario, cosim: CoSimulation, steps=DEFAULT_STEPS, schemes=SCHEMES,
                  ref: dict | None = None, progress=None) -> dict:
    """Run every scheme at every step; relative errors against the monolithic solution."""
    ref = ref or monolithic(sc)
    rows = []
    for H in steps:
        for label, method, order in schemes:
            try:
                r = cosim.run(sc, H, method, order)
            except FMUError as exc:
                r = {"H": H, "method": method, "order": order, "failed": str(exc),
                     "peak_contact_force": math.nan, "ke_mid_max": math.nan, "wall_s": math.nan}
            row = {"scheme": label, "H": H, "method": method, "order": order,
                   "peak_contact_force": r["peak_contact_force"], "ke_mid_max": r["ke_mid_max"],
                   "wall_s": r["wall_s"], "steps": r.get("steps"), **compare(r, ref, sc)}
            rows.append(row)
            if progress:
                progress(row)
    return {"scenario": asdict(sc), "reference": {k: ref[k] for k in
                                                  ("peak_contact_force", "ke_mid_max", "rtol",
                                                   "t_peak_contact_force", "t_ke_mid_max",
                                                   "wall_s")},
            "rows": rows}


def recommend_step(study: dict, target: float = 1e-3, scheme: str = "jacobi") -> float | None:
    """Largest step from which on (all smaller steps too) both errors stay below target."""
    rows = sorted((r for r in study["rows"] if r["scheme"] == scheme), key=lambda r: r["H"])
    best = None
    for r in rows:
        ok = not r["unstable"] and all(abs(r[f"rel_err_{q}"]) < target for q in QUANTITIES)
        if not ok:
            break
        best = r["H"]
    return best

