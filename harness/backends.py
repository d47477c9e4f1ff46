"""One impact condition, both materials, through one of four backends.

core       the compiled DOP853 of bistable_absorber, called directly
fmu        the FMU (the default one, fmubuild.default_fmu_path, or a given path) driven through fmpy
reference  scipy.integrate.solve_ivp on an independent right-hand side
           (harness/reference/scipy_reference.py)
ode45      MATLAB's ode45 algorithm (harness/reference/ode45.py) on the reference's right-hand
           side, at MATLAB's default tolerances unless told otherwise: what the paper's authors
           ran

Every backend returns the same dict (see ``point``), so the sweep, the table and the tests
can compare them cell by cell.
"""
from __future__ import annotations

import math
import time

from bistable_absorber import DEFAULT_READING, DEFAULT_RTOL, reading as chain_reading
from bistable_absorber.scene import impact_pair
from bistable_absorber.simulation import RTOL_FLOOR

from .reference.scipy_reference import MIN_RTOL

BACKENDS = ("core", "fmu", "reference", "ode45")
#: The fastest converged backend (measured: README, "Speed against error").
DEFAULT_BACKEND = "core"
#: The reference's default tolerance: DOP853 of solve_ivp at its practical limit.
REFERENCE_RTOL = 1e-12
#: MATLAB ode45's default tolerances.
ODE45_RTOL, ODE45_ATOL = 1e-3, 1e-6
#: The tightest rtol each backend honours (a tolerance ladder ends there): the core's precision
#: floor (bistable_absorber.simulation.RTOL_FLOOR), solve_ivp's 100 machine epsilons.
RTOL_FLOORS = {"core": RTOL_FLOOR, "fmu": RTOL_FLOOR, "reference": MIN_RTOL, "ode45": MIN_RTOL}
#: Accepted M/M0 and V/V0 (closed ranges), checked first so that an error names the ratio the
#: user gave. Across them every backend integrates (measured with the core at the corners of
#: [1e-4, 1e4]^2: energy-balance error <= 3e-9, <= 3 s), and M, V stay inside the core's own
#: limits (bistable_absorber.simulation.MASS_RANGE_KG, VELOCITY_MAX_M_PER_S) for every reading.
#: Far outside, V^2 overflows (V/V0 = 1e300), the step size underflows (M/M0 = 1e-300) or the
#: result is NaN (V/V0 = 1e-50). The paper's sweep spans 10^-1 .. 10^0.75. V = 0 is refused:
#: nothing moves and the KE ratio is 0 / 0.
MASS_RATIO_RANGE = (1e-4, 1e3)
VELOCITY_RATIO_RANGE = (1e-4, 1e2)


#: The materials a point may run: both (the KE ratio) or the bistable one alone (what its
#: ke_mid_fraction needs; ode45 runs both either way).
BOTH_MATERIALS = ("bistable", "linear")
BISTABLE_ONLY = ("bistable",)

#: The chain parameters a point may set (``point --set NAME=VALUE``), by their FMU names.
CHAIN_PARAMETERS = {"N": "n_layers", "b1": "b1_N_per_m", "b2": "b2_N_per_m2",
                    "b3": "b3_N_per_m3", "k_lin": "k_lin_N_per_m", "m": "m_kg",
                    "K_c": "K_c_N_per_m1p5", "a": "a_m"}


def chain_for(eta: float, reading: str | None = None):
    """The paper's chain (the named reading, default exact-roots) with damping eta [N s/m]."""
    return chain_reading(reading or DEFAULT_READING, float(eta))


def chain_with(base, settings: dict):
    """``base`` (a ChainParameters) with ``settings`` {FMU name: value} applied (k_lin stays
    unless set); ValueError naming an unknown name, a bad value, or a law that is not
    bistable."""
    unknown = sorted(set(settings) - set(CHAIN_PARAMETERS))
    if unknown:
        raise ValueError(f"chain parameter(s) {unknown} unknown: set one of "
                         f"{', '.join(CHAIN_PARAMETERS)}")
    changes = {}
    for name, value in settings.items():
        if name == "N":
            if isinstance(value, bool) or not float(value).is_integer() or value < 2:
                raise ValueError(f"N = {value!r} is invalid: the number of layers must be a whole "
                                 "number >= 2")
            changes["n_layers"] = int(value)
        else:
            changes[CHAIN_PARAMETERS[name]] = float(value)
    chain = base.with_(**changes)  # validates each value (finite, > 0 ...)
    chain.check_spring_law()
    return chain


def point(mass_ratio: float, velocity_ratio: float, eta: float = 0.0, backend: str = DEFAULT_BACKEND,
          rtol: float | None = None, fmu_path=None, reading: str | None = None,
          atol: float | None = None, settings: dict | None = None,
          materials: tuple = BOTH_MATERIALS) -> dict:
    """KE ratio at M = mass_ratio M0, V = velocity_ratio V0 (M0, V0 of the reading), and
    ke_mid_fraction = max_t KE_{N/2}(bistable) / (M V^2 / 2), the share of the impactor's
    kinetic energy that reaches the middle layer (what the design search minimises).

    materials: BOTH_MATERIALS (default), or BISTABLE_ONLY: the linear control is not run
    (its keys and the KE ratio are NaN; the bistable run is the same, bit for bit).

    atol: ode45's absolute tolerance (default 1e-6, MATLAB's); the other backends scale their
    absolute tolerances with rtol. settings: chain parameters by their FMU names
    (CHAIN_PARAMETERS, e.g. {"b2": 1.3e7, "N": 50}); M0 and V0 stay the paper's chain's, so
    that a point with other settings is the same impact in kg and m/s, and the run lasts T_s
    of the chain set. The FMU backend runs a sweep build of that N (built on first use).

    Raises ValueError for a ratio outside MASS_RATIO_RANGE / VELOCITY_RATIO_RANGE and, with the
    reference backend, for an rtol below what solve_ivp honours (reference.MIN_RTOL)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend = {backend!r} is invalid: use one of {BACKENDS}")
    materials = tuple(materials)
    if materials not in (BOTH_MATERIALS, BISTABLE_ONLY):
        raise ValueError(f"materials = {materials!r} is invalid: use {BOTH_MATERIALS} or "
                         f"{BISTABLE_ONLY}")
    both = materials == BOTH_MATERIALS
    for name, value, (lo, hi), what in (("mass_ratio", mass_ratio, MASS_RATIO_RANGE, "M/M0"),
                                        ("velocity_ratio", velocity_ratio, VELOCITY_RATIO_RANGE, "V/V0")):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{name} = {value!r} is invalid: {what} must be a number in "
                             f"[{lo:g}, {hi:g}]")
    if backend in ("reference", "ode45") and rtol is not None:
        if isinstance(rtol, (int, float)) and rtol < MIN_RTOL:
            raise ValueError(f"rtol = {rtol!r} is invalid for the {backend} backend: it "
                             f"raises any rtol below 100 machine epsilons to {MIN_RTOL:.3g}; "
                             f"use a value in [{MIN_RTOL:.3g}, 1)")
    settings = dict(settings or {})
    base = chain_for(eta, reading)
    params = chain_with(base, settings) if settings else base
    M = mass_ratio * base.M0_kg
    V = velocity_ratio * base.V0_m_per_s
    # the independent solvers take the chain as plain numbers (their physics is their own)
    chain = dict(eta=eta, n_layers=params.n_layers, b1=params.b1_N_per_m, b2=params.b2_N_per_m2,
                 b3=params.b3_N_per_m3, k_lin=params.k_lin_N_per_m, m=params.m_kg,
                 K_c=params.K_c_N_per_m1p5)
    start = time.perf_counter()
    if backend == "core":
        rtol = DEFAULT_RTOL if rtol is None else rtol
        res = impact_pair(M, V, rtol=rtol, params=params) if both else _bistable_core(M, V, rtol,
                                                                                      params)
    elif backend == "reference":
        from .reference.scipy_reference import reference_ke_ratio
        rtol = REFERENCE_RTOL if rtol is None else rtol
        res = reference_ke_ratio(M, V, rtol=rtol, materials=materials, **chain)
    elif backend == "ode45":
        from .reference.ode45 import ode45_ke_ratio
        rtol = ODE45_RTOL if rtol is None else rtol
        res = ode45_ke_ratio(M, V, rtol=rtol, atol=ODE45_ATOL if atol is None else atol, **chain)
    else:
        from .hosts.fmu_backend import default_fmu, fmu_of_n, fmu_pair, shared_fmu, warn_if_stale
        if fmu_path:
            warn_if_stale(fmu_path)
        elif params.n_layers != base.n_layers:
            fmu_path = fmu_of_n(params.n_layers)
        else:
            fmu_path = default_fmu()  # built where it is missing, warned about where stale
        n_fmu = shared_fmu(fmu_path).n_layers
        if "N" in settings and n_fmu != params.n_layers:
            raise ValueError(f"the FMU {fmu_path} has N = {n_fmu} layers, not "
                             f"{params.n_layers}: build one with --n-layers {params.n_layers} "
                             "or leave out --fmu")
        params = params.with_(n_layers=n_fmu)  # a given FMU's N rules (its run's T_s)
        rtol = DEFAULT_RTOL if rtol is None else rtol
        custom = params.m_kg != chain_for(0.0).m_kg or bool(settings)
        res = fmu_pair(M, V, eta=eta, rtol=rtol, fmu_path=fmu_path,
                       layer_mass_kg=params.m_kg if custom else None,
                       stop_time=params.T_s_s if custom else None,
                       params={k: v for k, v in settings.items() if k != "N"},
                       materials=materials)
    wall = time.perf_counter() - start
    ke_bistable, ke_linear = res["ke_mid_max_bistable"], res["ke_mid_max_linear"]
    if not both:
        ke_linear = float("nan")  # (ode45 ran it anyway: the same keys either way)
    return {
        "mass_ratio": mass_ratio, "velocity_ratio": velocity_ratio, "M": M, "V": V, "eta": eta,
        "ke_mid_max_bistable": ke_bistable, "ke_mid_max_linear": ke_linear,
        "ke_ratio": ke_linear / ke_bistable if ke_bistable > 0 else float("nan"),
        "ke_mid_fraction": ke_bistable / (0.5 * M * V * V),
        "materials": materials,
        "rtol": rtol, "backend": backend, "wall_s": wall, "energy_error": res["energy_error"],
        "reading": reading or DEFAULT_READING, "settings": settings,
    }


def _bistable_core(M: float, V: float, rtol: float, params) -> dict:
    """The bistable run of impact_pair alone (the same call, so the same bits)."""
    from bistable_absorber.scene import run_scene
    run = run_scene(M, V, "bistable", rtol=rtol, params=params)
    return {"ke_mid_max_bistable": run.ke_mid_max_J, "ke_mid_max_linear": float("nan"),
            "energy_error": run.energy_error}
