"""Checks of what comes into the core from outside: the impact, the tolerance, the drive, and
a saved integrator state (``check_state``, what an FMU's fmi2SetFMUstate hands back).

``simulation.ChainSimulation`` calls these; they live here so that the simulation module is
about time stepping. Each raises ValueError naming the value and what is valid.
"""
from __future__ import annotations

import math

import numpy as np

from . import dop853 as _dp
from .equations import N_PARAMS, P_ADRIVE, P_FEXT

#: Physically meaningful impactor masses [kg] and speeds [m/s]: from far below the layer mass
#: (0.011 kg) to ~5,000 M0, and up to ~280 V0 (70 times the chain's sound speed c0, far past
#: where a layer model means anything). Beyond them the initial energy or the first step can
#: overflow (V = 1e300 did, at initialisation).
MASS_RANGE_KG = (1e-6, 1e3)
VELOCITY_MAX_M_PER_S = 1e3

#: The tightest tolerance that still converges in double precision (the precision floor).
#: Measured (docs/numerics.md, "Precision floor"): with the compensated state update, values
#: keep converging down to rtol 1e-16 and wander at the ~5e-4 level below it; without it they
#: wandered by ~1 % below 1e-15.
RTOL_FLOOR = 1e-16

#: How far the scales of one run may part before a layer model, and a run that ends in
#: seconds, stop meaning anything (validate_scales): the impactor against the layer mass
#: (README's M range over the paper's m spans ~1e5), the drive's natural and damping rates
#: against the chain's fastest linear rate 2 sqrt(b1/m), and the run span in T_s.
MASS_RATIO_MAX = 1e7
DRIVE_RATE_RATIO_MAX = 1e4
SPAN_MAX_T_S = 1e4

#: The parameter-vector entries a saved state may change (the inputs held over a step).
INPUT_PARAMETERS = (P_FEXT, P_ADRIVE)


def validate_impact(mass_kg, velocity_m_per_s) -> None:
    """Raise ValueError naming a bad impactor mass or velocity and the valid range."""
    (m_lo, m_hi), v_hi = MASS_RANGE_KG, VELOCITY_MAX_M_PER_S
    for name, value, ok, rng in (
        ("impactor mass M [kg]", mass_kg, lambda v: m_lo <= v <= m_hi,
         f"a finite number > 0, in [{m_lo:g}, {m_hi:g}]"),
        ("impact velocity V [m/s]", velocity_m_per_s, lambda v: 0 <= v <= v_hi,
         f"a finite number >= 0, in [0, {v_hi:g}]"),
    ):
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} = {value!r} is invalid: must be {rng}") from None
        if not (math.isfinite(v) and ok(v)):
            raise ValueError(f"{name} = {value!r} is invalid: must be {rng}")


def validate_rtol(rtol) -> None:
    try:
        r = float(rtol)
    except (TypeError, ValueError):
        raise ValueError(f"tolerance rtol = {rtol!r} is invalid: must be in (0, 1)") from None
    if not (math.isfinite(r) and 0.0 < r < 1.0):
        raise ValueError(f"tolerance rtol = {rtol!r} is invalid: must be in (0, 1)")
    if r < RTOL_FLOOR:
        raise ValueError(f"tolerance rtol = {rtol!r} is invalid: below {RTOL_FLOOR:g} double "
                         f"precision cannot follow; use a value in [{RTOL_FLOOR:g}, 1)")


def validate_drive(drive) -> tuple[float, float] | None:
    """(k_d, c_d) as floats, or None (no drive); ValueError naming a bad value."""
    if drive is None:
        return None
    try:
        k, c = (float(v) for v in drive)
    except (TypeError, ValueError):
        raise ValueError(f"drive = {drive!r} is invalid: give (k_drive [N/m], c_drive [N s/m]) "
                         "or None") from None
    for name, v in (("drive stiffness k_drive [N/m]", k), ("drive damping c_drive [N s/m]", c)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} = {v!r} is invalid: must be a finite number >= 0")
    return k, c


def validate_scales(params, mass_kg: float, drive, t_stop_s: float) -> None:
    """Raise ValueError where the run's scales part too far (see MASS_RATIO_MAX,
    DRIVE_RATE_RATIO_MAX, SPAN_MAX_T_S): each such run took minutes before its integrator
    gave up (m = 1e-16 kg: 33 s; k_drive = 1e300: 218 s), where it should be refused."""
    ratio = mass_kg / params.m_kg
    if not 1.0 / MASS_RATIO_MAX <= ratio <= MASS_RATIO_MAX:
        raise ValueError(f"impactor mass M = {mass_kg!r} kg against the layer mass m = "
                         f"{params.m_kg!r} kg (M/m = {ratio:.3g}) is invalid: M/m must be in "
                         f"[{1 / MASS_RATIO_MAX:g}, {MASS_RATIO_MAX:g}]")
    rate = 2.0 * math.sqrt(params.b1_N_per_m / params.m_kg)  # the chain's fastest, 1/s
    if drive is not None:
        k, c = drive
        for name, value, unit, drive_rate in (
                ("k_drive", k, "N/m", math.sqrt(k / mass_kg)), ("c_drive", c, "N s/m", c / mass_kg)):
            if drive_rate > DRIVE_RATE_RATIO_MAX * rate:
                limit = (DRIVE_RATE_RATIO_MAX * rate) ** (2 if name == "k_drive" else 1) * mass_kg
                raise ValueError(f"drive {name} = {value!r} {unit} is invalid with M = "
                                 f"{mass_kg:g} kg: its rate {drive_rate:.3g} 1/s exceeds "
                                 f"{DRIVE_RATE_RATIO_MAX:g} times the chain's fastest, "
                                 f"2 sqrt(b1/m) = {rate:.3g} 1/s; use {name} <= {limit:.3g} {unit}")
    span = SPAN_MAX_T_S * params.T_s_s
    if math.isfinite(t_stop_s) and t_stop_s > span:
        raise ValueError(f"run span {t_stop_s!r} s is invalid: at most {SPAN_MAX_T_S:g} T_s = "
                         f"{span:.6g} s (T_s = {params.T_s_s:.6g} s, the paper's duration)")


def validate_finite(name: str, value) -> float:
    """float(value), or ValueError naming it where it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v):
        raise ValueError(f"{name} = {value!r} is invalid: must be a finite number")
    return v


def validate_drive_input(has_drive: bool, y, v, a) -> tuple[float, float, float]:
    """set_drive's (y, v, a) as floats; ValueError without a drive or for a non-finite value."""
    if not has_drive:
        raise ValueError("set_drive: this simulation has no drive (ChainSimulation(..., "
                         "drive=(k_drive, c_drive)))")
    return (validate_finite("drive position y_drive [m]", y),
            validate_finite("drive velocity v_drive [m/s]", v),
            validate_finite("drive acceleration a_drive [m/s^2]", a))


def check_state(sim, state) -> dict:
    """Validate a get_state() dict against the simulation ``sim``; return C-contiguous copies.

    The compiled integrator indexes its arrays with sizes from N and trusts them: a state
    of another N wrote past the arrays (heap corruption).  So every array must have this
    simulation's shape (its layout's size, N+1 bodies, the integrator's stages), dtype and
    finite values, the integrator's scalars must be consistent (times in order within
    [0, t_stop], counters >= 0, positive step sizes), and the parameter vector must be this
    simulation's (the inputs held over a step aside: F_ext, a_d).  The last step's stages K
    and interpolant F, the running KE maxima taken on that interpolant and the derivative f
    are the state's own and may be non-finite: after a step the integrator could not complete
    (K, f), or one a far too loose tolerance accepted (rtol 0.5: K, F and the maxima); a saved
    state restores what was saved.  Raises ValueError naming the first problem."""
    names = sim.state_array_names
    if not isinstance(state, dict):
        raise ValueError(f"the integrator state is a {type(state).__name__}, not a dict")
    missing = [k for k in names if k not in state]
    unknown = sorted(set(state) - set(names))
    if missing or unknown:
        raise ValueError(f"the integrator state has missing arrays {missing} and unknown "
                         f"ones {unknown}")
    lay = sim.layout
    n, ns, nb = sim.n, lay.size, lay.n_bodies
    n_out = np.shape(state["_t_out"])
    n_out = n_out if len(n_out) == 1 else (-1,)  # output times: one axis
    shapes = {"x": (ns,), "xc": (ns,), "x_old": (ns,), "f": (ns,),
              "K": (_dp.N_STAGES_EXTENDED, ns), "F": (_dp.INTERPOLATOR_POWER, ns),
              "sv": (_dp.N_SV,), "_p": (N_PARAMS,), "ke_max": (nb,), "t_at_max": (nb,),
              "ke_max_prev": (nb,), "t_at_max_prev": (nb,), "_t_out": n_out,
              "_y_out": n_out + (ns,), "_out_pos": (1,), "_drive_in": (3,)}
    out = {}
    for name in names:
        a = state[name]
        dtype = np.dtype(np.int64 if name == "_out_pos" else np.float64)
        if not isinstance(a, np.ndarray) or a.dtype != dtype:
            raise ValueError(f"integrator array {name} is "
                             f"{getattr(a, 'dtype', type(a).__name__)}: expected {dtype}")
        if a.shape != shapes[name]:
            raise ValueError(f"integrator array {name} has shape {a.shape}: expected "
                             f"{shapes[name]} for N = {n} layers"
                             f"{' with the drive' if lay.drive else ''}")
        if name not in _MAY_BE_NON_FINITE and not np.all(np.isfinite(a)) and not (
                name == "f" and _is_derivative(state, a, n)):
            raise ValueError(f"integrator array {name} holds non-finite values"
                             + (" (and is not the derivative at the state x)" if name == "f"
                                else ""))
        out[name] = np.array(a, dtype=dtype, order="C", copy=True)
    for bad, what in _scalar_problems(sim, out, n_out):
        if bad:
            raise ValueError(f"the integrator state is invalid: {what}")
    return out


def _is_derivative(state, f, n) -> bool:
    """Whether ``f`` is the derivative at the state's x (equations.rhs, bit for bit, NaN where
    NaN): a non-finite f is the state's own where it is (after a fmi2Discard of the kinematic
    build at rtol 0.5 the contact force at a finite x overflowed; GetFMUState returned that
    state, so SetFMUState takes it back), and refused where it is not (a hostile state)."""
    from .equations import rhs
    x, p = state.get("x"), state.get("_p")
    if not (isinstance(x, np.ndarray) and isinstance(p, np.ndarray) and x.dtype == np.float64
            and p.dtype == np.float64 and x.shape == f.shape and p.shape == (N_PARAMS,)
            and np.all(np.isfinite(x)) and np.all(np.isfinite(p))):
        return False
    at_x = np.empty_like(f)
    with np.errstate(all="ignore"):
        rhs(np.ascontiguousarray(x), np.ascontiguousarray(p), n, at_x)
    return bool(np.array_equal(at_x, f, equal_nan=True))


#: the arrays of a state that check_state lets hold non-finite values: the scalars (checked
#: one by one in _scalar_problems), the recorded outputs, and what an accepted step of a run
#: gone wild overflows -- the last step's stages and interpolant, the running KE maxima
#: taken on it (a non-finite derivative f only where it is the derivative at x: _is_derivative)
_MAY_BE_NON_FINITE = ("sv", "_y_out", "_out_pos", "K", "F", "ke_max", "t_at_max",
                      "ke_max_prev", "t_at_max_prev")


def _scalar_problems(sim, out, n_out):
    """(bad, what) pairs for the integrator's scalars and the arrays' consistency."""
    sv = out["sv"]
    t, t_old, t_stop = sv[_dp.SV_T], sv[_dp.SV_T_OLD], sv[_dp.SV_T_STOP]
    if not np.all(np.isfinite(np.delete(sv, _dp.SV_T_STOP))):
        raise ValueError("integrator scalars sv hold non-finite values")
    counters = [sv[k] for k in (_dp.SV_NFEV, _dp.SV_NACC, _dp.SV_NREJ, _dp.SV_NCROSS)]
    fixed = [k for k in range(N_PARAMS) if k not in INPUT_PARAMETERS]
    return [
        (t_stop != sim.t_stop, f"stop time {t_stop!r} is not this run's {sim.t_stop!r}"),
        (sv[_dp.SV_RTOL] != sim.rtol, f"rtol {sv[_dp.SV_RTOL]!r} is not this run's {sim.rtol!r}"),
        (sv[_dp.SV_MAX_STEPS] != sim.max_steps, "the step budget is not this run's"),
        (not 0.0 <= t_old <= t <= t_stop, f"times t_old = {t_old!r}, t = {t!r} are not in "
                                          f"order within [0, {t_stop!r}]"),
        (not sv[_dp.SV_H_NEXT] >= 0, f"next step size {sv[_dp.SV_H_NEXT]!r} is negative"),
        (not (sv[_dp.SV_H_LAST] > 0 or (sv[_dp.SV_H_LAST] == 0 and sv[_dp.SV_NACC] == 0)),
         f"last step size {sv[_dp.SV_H_LAST]!r} is invalid"),
        (any(c < 0 or c != int(c) for c in counters), "step counters are not integers >= 0"),
        (sv[_dp.SV_DENSE_OK] not in (0.0, 1.0), "the dense-output flag is not 0 or 1"),
        (not (sv[_dp.SV_EERR_MAX] >= 0 and sv[_dp.SV_EERR_LAST] >= 0),
         "energy errors are negative"),
        (np.any(out["ke_max"] < 0) or np.any(out["ke_max_prev"] < 0), "KE maxima are negative"),
        (not np.array_equal(out["_p"][fixed], sim.parameter_vector[fixed]),
         "the parameter vector is not this run's (chain, impactor mass, material, drive)"),
        (not 0 <= out["_out_pos"][0] <= n_out[0], "the output position is out of range"),
        (n_out[0] and (np.any(np.diff(out["_t_out"]) < 0) or out["_t_out"][0] < 0
                       or out["_t_out"][-1] > t_stop),
         "output times are not ascending within [0, t_stop]"),
    ]
