"""Run one scene (an impact on one material) and return only what was asked for.

    result = run_scene(mass_kg=M, velocity_m_per_s=V, material="bistable", eta_Ns_per_m=0.0,
                       n_layers=100, rtol=1e-12, outputs=("ke_mid_max",))

and ``impact_pair`` runs both materials at one impact condition and forms the paper's metric,
KE ratio = max_t KE_{N/2}(linear) / max_t KE_{N/2}(bistable).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .parameters import UNDAMPED, ChainParameters
from .simulation import DEFAULT_RTOL, ChainSimulation

#: Outputs run_scene can return.
OUTPUTS = ("ke_mid_max", "ke_max", "energy", "histories")


@dataclass
class SceneResult:
    """What a scene returned; fields not asked for stay None.

    ke_mid_max_J: continuous-time max of KE at layer N/2 [J] and t_mid_max_s its time [s].
    ke_max_J: per body (layers 1..N, then the impactor) continuous-time max KE [J].
    energy_error: largest relative departure of the energy balance over the run.
    energies_J: final kinetic, spring, contact and dissipated energy [J].
    t_s, ke_J, strain: histories at the requested times (shape (len(t), N+1) for KE,
        (len(t), N) for the strains u_n / a).
    """

    material: str
    mass_kg: float
    velocity_m_per_s: float
    eta_Ns_per_m: float
    n_layers: int
    duration_s: float
    rtol: float
    energy_error: float
    wall_s: float
    stats: dict
    ke_mid_max_J: float | None = None
    t_mid_max_s: float | None = None
    ke_max_J: np.ndarray | None = None
    energies_J: dict | None = None
    t_s: np.ndarray | None = None
    ke_J: np.ndarray | None = None
    strain: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def run_scene(mass_kg: float, velocity_m_per_s: float, material: str = "bistable",
              eta_Ns_per_m: float | None = None, n_layers: int | None = None,
              duration_s: float | None = None, rtol: float = DEFAULT_RTOL,
              outputs=("ke_mid_max",), t_out=None,
              params: ChainParameters = UNDAMPED) -> SceneResult:
    """Integrate one impact and return the requested outputs (see OUTPUTS).

    eta_Ns_per_m and n_layers override ``params``; duration defaults to T_s = 1.2 tau_l of
    the chain; t_out (ascending times within the run) is needed for "histories".
    """
    bad = set(outputs) - set(OUTPUTS)
    if bad:
        raise ValueError(f"outputs {sorted(bad)} are unknown: choose from {OUTPUTS}")
    changes = {}
    if eta_Ns_per_m is not None:
        changes["eta_Ns_per_m"] = float(eta_Ns_per_m)
    if n_layers is not None:
        changes["n_layers"] = n_layers
    if changes:
        params = params.with_(**changes)
    track = "all" if "ke_max" in outputs else ("mid" if "ke_mid_max" in outputs else "none")
    start = time.perf_counter()
    sim = ChainSimulation(params, material, mass_kg, velocity_m_per_s, rtol=rtol,
                          t_stop_s=duration_s, track=track)
    if "histories" in outputs:
        if t_out is None:
            raise ValueError("outputs 'histories' needs t_out (the output times)")
        sim.request_outputs(t_out)
    sim.run()
    wall = time.perf_counter() - start
    n = params.n_layers
    res = SceneResult(material=material, mass_kg=float(mass_kg),
                      velocity_m_per_s=float(velocity_m_per_s),
                      eta_Ns_per_m=params.eta_Ns_per_m, n_layers=n, duration_s=sim.t_stop,
                      rtol=float(rtol), energy_error=sim.energy_error_max, wall_s=wall,
                      stats=sim.stats)
    if "ke_mid_max" in outputs or "ke_max" in outputs:
        res.ke_mid_max_J = float(sim.ke_max[sim.mid_body])
        res.t_mid_max_s = float(sim.t_at_max[sim.mid_body])
    if "ke_max" in outputs:
        res.ke_max_J = sim.ke_max.copy()
    if "energy" in outputs:
        res.energies_J = sim.energies()
    if "histories" in outputs:
        t, y = sim.outputs
        res.t_s = t.copy()
        res.ke_J = sim.kinetic_energies(y)
        res.strain = sim.layout.strains(y, params.a_m)
    return res


def impact_pair(mass_kg: float, velocity_m_per_s: float, eta_Ns_per_m: float | None = None,
                rtol: float = DEFAULT_RTOL, params: ChainParameters = UNDAMPED, **kw) -> dict:
    """Both materials at one impact condition; returns the metric and its diagnostics.

    eta_Ns_per_m, if given, overrides the damping of ``params`` (default: params' own)."""
    if eta_Ns_per_m is not None:
        params = params.with_(eta_Ns_per_m=float(eta_Ns_per_m))
    runs = {mat: run_scene(mass_kg, velocity_m_per_s, mat, rtol=rtol, params=params, **kw)
            for mat in ("bistable", "linear")}
    b, lin = runs["bistable"], runs["linear"]
    ratio = lin.ke_mid_max_J / b.ke_mid_max_J if b.ke_mid_max_J > 0 else float("nan")
    return {
        "M": float(mass_kg), "V": float(velocity_m_per_s), "eta": params.eta_Ns_per_m,
        "ke_mid_max_bistable": b.ke_mid_max_J, "ke_mid_max_linear": lin.ke_mid_max_J,
        "ke_ratio": ratio, "rtol": float(rtol),
        "energy_error": max(b.energy_error, lin.energy_error),
        "wall_s": b.wall_s + lin.wall_s,
        "nfev": b.stats["nfev"] + lin.stats["nfev"],
    }
