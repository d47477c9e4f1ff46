"""One impact condition, both materials, through one of three backends.

core       the compiled DOP853 of bistable_absorber, called directly
fmu        the FMU (dist/BistableAbsorber.fmu or a given path) driven through fmpy
reference  scipy.integrate.solve_ivp on an independent right-hand side (harness/reference.py)

Every backend returns the same dict (see ``point``), so the sweep, the table and the tests
can compare them cell by cell.
"""
from __future__ import annotations

import math
import time

from bistable_absorber import DAMPED, DEFAULT_RTOL, UNDAMPED
from bistable_absorber.scene import impact_pair

BACKENDS = ("core", "fmu", "reference")
#: The fastest converged backend (measured: README, "Speed against error").
DEFAULT_BACKEND = "core"
#: The reference's default tolerance: DOP853 of solve_ivp at its practical limit.
REFERENCE_RTOL = 1e-12


def chain_for(eta: float):
    """The paper's chain with damping eta [N s/m]."""
    return UNDAMPED.with_(eta_Ns_per_m=float(eta))


def point(mass_ratio: float, velocity_ratio: float, eta: float = 0.0, backend: str = DEFAULT_BACKEND,
          rtol: float | None = None, fmu_path=None) -> dict:
    """KE ratio at M = mass_ratio M0, V = velocity_ratio V0 (M0, V0 from the exact roots)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r} is invalid: use one of {BACKENDS}")
    for name, value in (("mass_ratio", mass_ratio), ("velocity_ratio", velocity_ratio)):
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise ValueError(f"{name} = {value!r} is invalid: must be a finite number")
    params = chain_for(eta)
    M = mass_ratio * params.M0_kg
    V = velocity_ratio * params.V0_m_per_s
    start = time.perf_counter()
    if backend == "core":
        rtol = DEFAULT_RTOL if rtol is None else rtol
        res = impact_pair(M, V, eta_Ns_per_m=eta, rtol=rtol, params=params)
    elif backend == "reference":
        from .reference import reference_ke_ratio
        rtol = REFERENCE_RTOL if rtol is None else rtol
        res = reference_ke_ratio(M, V, eta=eta, n_layers=params.n_layers, b1=params.b1_N_per_m,
                                 b2=params.b2_N_per_m2, b3=params.b3_N_per_m3,
                                 k_lin=params.k_lin_N_per_m, m=params.m_kg,
                                 K_c=params.K_c_N_per_m1p5, rtol=rtol)
    else:
        from .fmu_backend import fmu_pair
        rtol = DEFAULT_RTOL if rtol is None else rtol
        res = fmu_pair(M, V, eta=eta, rtol=rtol, fmu_path=fmu_path)
    wall = time.perf_counter() - start
    return {
        "mass_ratio": mass_ratio, "velocity_ratio": velocity_ratio, "M": M, "V": V, "eta": eta,
        "ke_mid_max_bistable": res["ke_mid_max_bistable"],
        "ke_mid_max_linear": res["ke_mid_max_linear"],
        "ke_ratio": res["ke_mid_max_linear"] / res["ke_mid_max_bistable"]
        if res["ke_mid_max_bistable"] > 0 else float("nan"),
        "rtol": rtol, "backend": backend, "wall_s": wall, "energy_error": res["energy_error"],
    }
