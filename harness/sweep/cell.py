"""One sweep cell: its configuration, its certified value (harness/certify.py), the row schema.

A cell is (log10 M/M0, log10 V/V0, v_1, ..., v_k): the (M, V) plane's point and, where the
sweep has chain axes (CellConfig.axes, ``sweep --axis``: harness/sweep/axes.py), their values."""
from __future__ import annotations

import dataclasses
import time

import numpy as np
from bistable_absorber import DEFAULT_READING

from ..certify import (DEFAULT_ENSEMBLE, DEFAULT_ENSEMBLE_STEP, DEFAULT_LADDER, DEFAULT_TARGET,
                       SETTLE, certify, local_distribution, sample_seed)
from ..certify import relative as _relative  # noqa: F401  (re-exported for compare)
# "ode45": MATLAB's ode45 (harness/reference/ode45.py) at its default tolerances, rtol 1e-3,
# atol 1e-6
from ..backends import ODE45_ATOL, ODE45_RTOL  # noqa: F401  (ODE45_RTOL: for the command)
from ..fmu.build import default_fmu_path
from ..paper import DAMPING, PAPER_EXPONENTS  # noqa: F401  (re-exported)
from .axes import PARAMETER_COLUMNS, chain_columns, point_settings

#: The FMU a sweep uses by default: built without per-layer outputs (built on first use, in
#: dist/ of a checkout, else in the per-user cache: fmubuild.default_fmu_path).
SWEEP_FMU = default_fmu_path("sweep")
#: Its N: the paper's (harness.fmu.defaults builds it with the default n_layers).
SWEEP_FMU_LAYERS = 100
SWEEP_BACKENDS = ("fmu", "core", "reference", "ode45")
DEFAULT_SWEEP_BACKEND = "fmu"
GRIDS = {"paper": PAPER_EXPONENTS, "quarter": PAPER_EXPONENTS[::2]}
DEFAULT_RTOLS = DEFAULT_LADDER
DEFAULT_SAMPLES = 16

#: The columns the issue asks for, in its order; the quality and bookkeeping columns follow.
CSV_COLUMNS = ("log10_mass_ratio", "log10_velocity_ratio", "mass_ratio", "velocity_ratio", "eta",
               "ke_mid_max_bistable", "ke_mid_max_linear", "ke_ratio", "energy_error",
               "convergence")
LOCAL_COLUMNS = ("local_uncertainty", "local_n", "local_median", "local_p10", "local_p90",
                 "local_min", "local_max", "local_n_converged")
EXTRA_COLUMNS = ("robustness", "ensemble_mean", "ensemble_std", "ensemble_min", "ensemble_max",
                 "ensemble_n", "rtol", "rtol_ladder", "ke_ratio_ladder", "robustness_ladder",
                 "converged", "sensitive", "verdict", "flag", "evidence") + LOCAL_COLUMNS + (
                 "status", "error", "backend", "reading", "n_pairs", "wall_s")
#: Every row's chain (N, b1, b2, b3, k_lin, m, K_c, a: the values it ran with), after the
#: issue's columns (an older sweep.csv has them empty: resumed rows keep what they recorded).
ALL_COLUMNS = CSV_COLUMNS + PARAMETER_COLUMNS + EXTRA_COLUMNS
FLOAT_COLUMNS = ("log10_mass_ratio", "log10_velocity_ratio", "mass_ratio", "velocity_ratio", "eta",
                 "ke_mid_max_bistable", "ke_mid_max_linear", "ke_ratio", "energy_error",
                 "convergence", "robustness", "ensemble_mean", "ensemble_std", "ensemble_min",
                 "ensemble_max", "rtol", "wall_s", "local_uncertainty", "local_median",
                 "local_p10", "local_p90", "local_min", "local_max") + PARAMETER_COLUMNS[1:]
INT_COLUMNS = ("ensemble_n", "n_pairs", "local_n", "local_n_converged", "N")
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
    settle: float | None = SETTLE  # the nearest member settles the ensemble (certify.SETTLE)
    uncertainty: float = 0.0      # > 0: the local distribution over M, V * (1 +- uncertainty)
    samples: int = DEFAULT_SAMPLES
    reading: str = DEFAULT_READING
    fmu_path: str | None = None
    #: the chain axes (``sweep --axis``: eta or backends.CHAIN_PARAMETERS names, in order): a
    #: cell carries one value for each after its (M, V) exponents
    axes: tuple = ()

    def key(self) -> dict:
        d = dataclasses.asdict(self)
        d["rtols"] = [float(r) for r in self.rtols]
        d.pop("fmu_path")
        if not self.uncertainty:
            d.pop("samples")
        if self.axes:  # (a sweep without axes keeps the key it always had: it resumes)
            d["axes"] = list(self.axes)
        else:
            d.pop("axes")
        if self.backend == "ode45":
            d["atol"] = ODE45_ATOL
            # the method's name as sweeps record it (sweep.json): a resumed sweep must match it,
            # so it keeps the module's former path (now harness/reference/ode45.py)
            d["method"] = "MATLAB ode45 (harness/ode45.py), Refine 4, max over output points"
        return d


def evaluate_cell(log10_m: float, log10_v: float, config: CellConfig, *values) -> dict:
    """One grid cell, certified (harness/certify.py): the tolerance ladder, the ensemble and
    its verdict, and with config.uncertainty the local distribution. ``values``: the chain
    axes' values of the cell (one per config.axes).

    Never raises: a failure is returned as a row with status "failed" and the error text."""
    start = time.perf_counter()
    mr, vr = 10.0 ** log10_m, 10.0 ** log10_v
    eta, settings = point_settings(config.axes, values, config.eta)
    row = {c: float("nan") for c in FLOAT_COLUMNS}
    row.update(log10_mass_ratio=log10_m, log10_velocity_ratio=log10_v, mass_ratio=mr,
               velocity_ratio=vr, eta=eta, backend=config.backend, reading=config.reading,
               status="failed", error="", flag="", evidence="", verdict="failed", rtol_ladder="",
               ke_ratio_ladder="", robustness_ladder="", converged=False, sensitive=False,
               ensemble_n=0, n_pairs=0, local_n=0, local_n_converged=0)
    row.update(zip(config.axes, values))  # (a failed chain still names its point)
    # a sweep without axes calls pair as it always has (tests stand in for it by that call)
    chain = {"eta": eta, "settings": settings} if config.axes else {}
    calls = [0]

    def run(m_scale: float, v_scale: float, rtol: float) -> dict:
        calls[0] += 1
        return pair(mr * m_scale, vr * v_scale, config, rtol, **chain)

    try:
        row.update(chain_columns(eta, settings, config.reading))
        cert = certify(run, config.rtols, config.target, config.ensemble, config.ensemble_step,
                       config.settle)
        lad = cert.ladder
        final = lad.results[-1]
        row.update({k: final[k] for k in ("ke_mid_max_bistable", "ke_mid_max_linear", "ke_ratio",
                                           "energy_error")})
        row.update(rtol=lad.rtol, convergence=lad.convergence, converged=lad.converged,
                   rtol_ladder=";".join(f"{r:g}" for r in lad.rtols),
                   ke_ratio_ladder=";".join(repr(v) for v in lad.values),
                   robustness_ladder=";".join(f"{r:g}:{s!r}" for r, s in cert.spreads),
                   verdict=cert.verdict, sensitive=cert.sensitive, evidence=cert.evidence,
                   flag="" if cert.verdict in ("converged", "sensitive") else cert.evidence)
        if cert.members:
            ens = np.asarray(cert.members, dtype=float)
            row.update(ensemble_n=int(ens.size), ensemble_mean=float(ens.mean()),
                       ensemble_std=float(ens.std(ddof=1)) if ens.size > 1 else float("nan"),
                       ensemble_min=float(ens.min()), ensemble_max=float(ens.max()),
                       robustness=cert.robustness)
        if config.uncertainty:
            # each sample climbs from one rung above where the cell itself converged
            first = max(0, list(config.rtols).index(lad.rtol) - 1) if lad.rtol in config.rtols else 0
            loc = local_distribution(run, config.uncertainty, config.samples,
                                     config.rtols[first:], config.target,
                                     seed=sample_seed(log10_m, log10_v, eta, *values))
            row.update({f"local_{k}": loc[k] for k in ("uncertainty", "n", "median", "p10", "p90",
                                                       "min", "max", "n_converged")})
            row["local_values"] = loc["values"]   # for callers (the paper table), not the CSV
        row["status"] = "ok"
    except Exception as exc:  # a failed cell is recorded; the sweep goes on
        row["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]
        row["flag"] = "failed: " + row["error"]
    row["n_pairs"] = calls[0]
    row["wall_s"] = time.perf_counter() - start
    return row


def pair(mass_ratio: float, velocity_ratio: float, config: CellConfig, rtol: float,
         eta: float | None = None, settings: dict | None = None) -> dict:
    """Both materials at one impact condition through the sweep's backend: the sweep's chain,
    or a point's (eta and settings of its chain axes). Through the FMU, a point of another N
    runs the harness's sweep build of that N (fmu_backend.fmu_of_n, built on first use)."""
    from ..backends import point
    settings = settings or {}
    kw = {}
    if config.backend == "fmu":
        kw["fmu_path"] = config.fmu_path
        # (an N axis runs without --fmu: config.fmu_path is the default sweep FMU's N)
        if "N" in settings and settings["N"] != SWEEP_FMU_LAYERS:
            from ..hosts.fmu_backend import fmu_of_n
            kw["fmu_path"] = fmu_of_n(settings["N"])
    if config.backend == "ode45":
        kw["atol"] = ODE45_ATOL
    if settings:
        kw["settings"] = settings
    return point(mass_ratio, velocity_ratio, eta=config.eta if eta is None else eta,
                 backend=config.backend, rtol=rtol, reading=config.reading, **kw)

