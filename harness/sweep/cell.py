"""One sweep cell: its configuration, the tolerance ladder and the ensemble; the row schema."""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent.parent
#: The FMU a sweep uses by default: built without per-layer outputs (built on first use).
SWEEP_FMU = ROOT / "dist" / "BistableAbsorber_sweep.fmu"
SWEEP_BACKENDS = ("fmu", "core", "reference", "ode45")
#: "ode45": SciPy's RK45 (the Dormand-Prince 5(4) pair of MATLAB's ode45) in harness.reference
#: with a scalar atol, at MATLAB's default tolerances: rtol 1e-3, atol 1e-6.
ODE45_RTOL, ODE45_ATOL = 1e-3, 1e-6
DEFAULT_SWEEP_BACKEND = "fmu"
DAMPING = {"undamped": 0.0, "damped": 0.164}
#: The paper's grid: 0.125-decade steps from 10^-1 to 10^0.75 on both axes (MODEL.md).
PAPER_EXPONENTS = tuple(-1.0 + 0.125 * k for k in range(15))
GRIDS = {"paper": PAPER_EXPONENTS, "quarter": PAPER_EXPONENTS[::2]}
DEFAULT_RTOLS = (1e-11, 1e-12, 1e-13)
DEFAULT_TARGET = 1e-3
DEFAULT_ENSEMBLE = 3          # k = -3..3: 7 impacts
DEFAULT_ENSEMBLE_STEP = 1e-9  # V scaled by 1 + k * step

#: The columns the issue asks for, in its order; the quality and bookkeeping columns follow.
CSV_COLUMNS = ("log10_mass_ratio", "log10_velocity_ratio", "mass_ratio", "velocity_ratio", "eta",
               "ke_mid_max_bistable", "ke_mid_max_linear", "ke_ratio", "energy_error",
               "convergence")
EXTRA_COLUMNS = ("robustness", "ensemble_mean", "ensemble_std", "ensemble_min", "ensemble_max",
                 "ensemble_n", "rtol", "rtol_ladder", "ke_ratio_ladder", "converged", "sensitive",
                 "flag", "status", "error", "backend", "n_pairs", "wall_s")
ALL_COLUMNS = CSV_COLUMNS + EXTRA_COLUMNS
FLOAT_COLUMNS = ("log10_mass_ratio", "log10_velocity_ratio", "mass_ratio", "velocity_ratio", "eta",
                 "ke_mid_max_bistable", "ke_mid_max_linear", "ke_ratio", "energy_error",
                 "convergence", "robustness", "ensemble_mean", "ensemble_std", "ensemble_min",
                 "ensemble_max", "rtol", "wall_s")
INT_COLUMNS = ("ensemble_n", "n_pairs")
BOOL_COLUMNS = ("converged", "sensitive")


# ---------------------------------------------------------------------------------------------
# one cell
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class CellConfig:
    """How every cell of a sweep is computed (the part of the configuration a resume must match)."""

    backend: str = DEFAULT_SWEEP_BACKEND
    eta: float = 0.0
    rtols: tuple = DEFAULT_RTOLS
    target: float = DEFAULT_TARGET
    ensemble: int = DEFAULT_ENSEMBLE
    ensemble_step: float = DEFAULT_ENSEMBLE_STEP
    fmu_path: str | None = None

    def key(self) -> dict:
        d = dataclasses.asdict(self)
        d["rtols"] = [float(r) for r in self.rtols]
        d.pop("fmu_path")
        if self.backend == "ode45":
            d["atol"] = ODE45_ATOL
            d["method"] = "RK45"
            d["split_at_contact"] = False
        return d


def _relative(a: float, b: float) -> float:
    """|a - b| / |a| (inf where a is 0 and b is not, nan where either is nan)."""
    if not (math.isfinite(a) and math.isfinite(b)):
        return float("nan")
    if a == b:
        return 0.0
    return abs(a - b) / abs(a) if a != 0 else float("inf")


def evaluate_cell(log10_m: float, log10_v: float, config: CellConfig) -> dict:
    """One grid cell: the tolerance ladder, then the ensemble at the final tolerance.

    Never raises: a failure is returned as a row with status "failed" and the error text."""
    start = time.perf_counter()
    mr, vr = 10.0 ** log10_m, 10.0 ** log10_v
    row = {c: float("nan") for c in FLOAT_COLUMNS}
    row.update(log10_mass_ratio=log10_m, log10_velocity_ratio=log10_v, mass_ratio=mr,
               velocity_ratio=vr, eta=config.eta, backend=config.backend, status="failed",
               error="", flag="", rtol_ladder="", ke_ratio_ladder="", converged=False,
               sensitive=False, ensemble_n=0, n_pairs=0)
    n_pairs = 0
    try:
        ladder = []
        conv = float("nan")
        for rtol in config.rtols:
            res = pair(mr, vr, config, rtol)
            n_pairs += 1
            ladder.append((rtol, res))
            if len(ladder) >= 2:
                conv = _relative(res["ke_ratio"], ladder[-2][1]["ke_ratio"])
                if conv <= config.target:
                    break
        rtol, final = ladder[-1]
        row.update({k: final[k] for k in ("ke_mid_max_bistable", "ke_mid_max_linear", "ke_ratio",
                                           "energy_error")})
        row["rtol"] = rtol
        row["convergence"] = conv
        row["converged"] = bool(conv <= config.target)
        row["rtol_ladder"] = ";".join(f"{r:g}" for r, _ in ladder)
        row["ke_ratio_ladder"] = ";".join(repr(float(x["ke_ratio"])) for _, x in ladder)
        members = [final["ke_ratio"]]
        for k in range(-config.ensemble, config.ensemble + 1):
            if k == 0:
                continue
            res = pair(mr, vr * (1.0 + k * config.ensemble_step), config, rtol)
            n_pairs += 1
            members.append(res["ke_ratio"])
        ens = np.asarray(members, dtype=float)
        row["ensemble_n"] = int(ens.size)
        row["ensemble_mean"] = float(ens.mean())
        row["ensemble_std"] = float(ens.std(ddof=1)) if ens.size > 1 else float("nan")
        row["ensemble_min"] = float(ens.min())
        row["ensemble_max"] = float(ens.max())
        row["robustness"] = (float((ens.max() - ens.min()) / abs(ens.mean()))
                             if ens.size > 1 else float("nan"))
        row["sensitive"] = bool(ens.size > 1 and row["robustness"] > config.target)
        row["flag"] = flag_reason(row, config.target)
        row["status"] = "ok"
    except Exception as exc:  # a failed cell is recorded; the sweep goes on
        row["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]
        row["flag"] = "failed: " + row["error"]
    row["n_pairs"] = n_pairs
    row["wall_s"] = time.perf_counter() - start
    return row


def pair(mass_ratio: float, velocity_ratio: float, config: CellConfig, rtol: float) -> dict:
    """Both materials at one impact condition through the sweep's backend."""
    from ..backends import point
    if config.backend != "ode45":
        kw = {"fmu_path": config.fmu_path} if config.backend == "fmu" else {}
        return point(mass_ratio, velocity_ratio, eta=config.eta, backend=config.backend, rtol=rtol,
                     **kw)
    from bistable_absorber import UNDAMPED

    from ..reference import reference_ke_ratio
    p = UNDAMPED.with_(eta_Ns_per_m=config.eta)
    M, V = mass_ratio * p.M0_kg, velocity_ratio * p.V0_m_per_s
    res = reference_ke_ratio(M, V, eta=config.eta, n_layers=p.n_layers, b1=p.b1_N_per_m,
                             b2=p.b2_N_per_m2, b3=p.b3_N_per_m3, k_lin=p.k_lin_N_per_m, m=p.m_kg,
                             K_c=p.K_c_N_per_m1p5, rtol=rtol, atol=ODE45_ATOL, method="RK45",
                             # MATLAB's ode45 integrates straight through the contact's kink
                             split_at_contact=False)
    return {"ke_mid_max_bistable": res["ke_mid_max_bistable"],
            "ke_mid_max_linear": res["ke_mid_max_linear"], "ke_ratio": res["ke_ratio"],
            "energy_error": res["energy_error"], "rtol": rtol}


def flag_reason(row: dict, target: float) -> str:
    """Why a cell's convergence is not <= target ("" if it is)."""
    conv, rob = row["convergence"], row["robustness"]
    if isinstance(conv, float) and math.isfinite(conv) and conv <= target:
        return ""
    if not (isinstance(conv, float) and math.isfinite(conv)):
        return "convergence not estimated: one tolerance only (give two or more --rtols)"
    where = f"rtol {row['rtol_ladder'].replace(';', ', ')}"
    if isinstance(rob, float) and math.isfinite(rob) and rob > target:
        return (f"chaotic: ensemble spread {rob:.2g} exceeds {target:g} "
                f"(successive tolerances differ by {conv:.2g}; {where})")
    return f"not converged: successive tolerances differ by {conv:.2g} ({where}; end of ladder)"


