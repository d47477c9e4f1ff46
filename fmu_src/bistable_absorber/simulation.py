"""One impact of the chain, advanced in time by the compiled DOP853 (the numerics behind the FMU).

``ChainSimulation`` owns the integrator's arrays; it can be advanced to any time, queried at
any time inside the last step (dense output), and its complete state can be copied out and
restored exactly (what an FMU's get/set state needs). Outside code reads it through its public
attributes and read-only properties (``layout``, ``masses``, ``parameter_vector``, ``t``,
``t_old``, ``next_step_size``, ``stats``, ``tracked_bodies``, ...), never its private arrays.
"""
from __future__ import annotations

import math

import numpy as np

from . import dop853 as _dp
from .equations import (N_PARAMS, P_FEXT, conserved_energy, contact_force, energy_balance_error,
                        energy_terms, parameter_vector, rhs)
from .layout import StateLayout
from .parameters import MATERIALS, ChainParameters

#: Default relative tolerance of the integrator (see README, "Tolerance policy").
DEFAULT_RTOL = 1e-12
#: Guard against runaway step counts: a run taking more accepted+rejected steps fails.
DEFAULT_MAX_STEPS = 20_000_000

_STATUS_TEXT = {
    _dp.STEP_TOO_SMALL: "the step size fell below 10 ulp of t (the solution may be singular)",
    _dp.TOO_MANY_STEPS: "the step count exceeded max_steps",
    _dp.NOT_FINITE: "the state or its energy balance became non-finite (NaN or inf)",
}

#: Physically meaningful impactor masses [kg] and speeds [m/s]: from far below the layer mass
#: (0.011 kg) to ~5,000 M0, and up to ~280 V0 (70 times the chain's sound speed c0, far past
#: where a layer model means anything). Beyond them the initial energy or the first step can
#: overflow (V = 1e300 did, at initialisation).
MASS_RANGE_KG = (1e-6, 1e3)
VELOCITY_MAX_M_PER_S = 1e3


class IntegrationError(RuntimeError):
    """The integrator could not complete a step (the message says why)."""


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


#: The tightest tolerance that still converges in double precision (the precision floor).
#: Measured (docs/numerics.md, "Precision floor"): with the compensated state update, values
#: keep converging down to rtol 1e-16 and wander at the ~5e-4 level below it; without it they
#: wandered by ~1 % below 1e-15.
RTOL_FLOOR = 1e-16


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


class ChainSimulation:
    """The chain hit by the impactor, integrated by DOP853 from t = 0 to ``t_stop``.

    Args:
        params: the chain (N, spring law, damping, contact).
        material: "bistable" or "linear" (control).
        impactor_mass_kg, impact_velocity_m_per_s: M and V (the impactor moves at -V).
        rtol: relative tolerance; absolute tolerances are rtol times a scale per component
            (|u2| for positions, max(V, 1e-3 V0) for velocities, max(KE_I, 1e-6 J) for D).
        t_stop_s: end of the run (default T_s = 1.2 tau_l); steps never pass it.
        track: which bodies' KE maxima are tracked: "all" (layers and impactor), "mid"
            (layer N/2 only) or "none".
    """

    def __init__(self, params: ChainParameters, material: str, impactor_mass_kg: float,
                 impact_velocity_m_per_s: float, rtol: float = DEFAULT_RTOL,
                 t_stop_s: float | None = None, track: str = "all",
                 max_steps: int = DEFAULT_MAX_STEPS):
        if material not in MATERIALS:
            raise ValueError(f"material = {material!r} is invalid: use one of {MATERIALS}")
        validate_impact(impactor_mass_kg, impact_velocity_m_per_s)
        validate_rtol(rtol)
        if t_stop_s is None:
            t_stop_s = params.T_s_s
        if math.isnan(t_stop_s) or t_stop_s <= 0:
            raise ValueError(f"t_stop_s = {t_stop_s!r} is invalid: must be > 0 (inf: no stop time)")
        if track not in ("all", "mid", "none"):
            raise ValueError(f"track = {track!r} is invalid: use 'all', 'mid' or 'none'")
        self.params = params
        self.material = material
        self.mass = float(impactor_mass_kg)
        self.velocity = float(impact_velocity_m_per_s)
        self.rtol = float(rtol)
        self.t_stop = float(t_stop_s)
        self.track = track
        self.max_steps = int(max_steps)
        self.clip_steps = False
        n = self.n = params.n_layers
        self.mid = n // 2  # layer N/2, 1-based; body index mid-1
        lay = self._layout = StateLayout(n)
        self._p = parameter_vector(params, self.mass, material)
        v_scale = max(self.velocity, 1e-3 * params.V0_m_per_s)
        ke_i = 0.5 * self.mass * self.velocity ** 2
        self._atol = np.empty(lay.size)
        self._atol[lay.positions] = self.rtol * abs(params.u2_m)
        self._atol[lay.velocities] = self.rtol * v_scale
        self._atol[lay.energy_states] = self.rtol * max(ke_i, 1e-6)
        if track == "all":
            self._lo, self._hi = 0, lay.n_bodies
        elif track == "mid":
            self._lo, self._hi = self.mid - 1, self.mid
        else:
            self._lo, self._hi = 0, 0
        self.reset()

    # -- lifecycle -------------------------------------------------------------------
    def reset(self, x0: np.ndarray | None = None) -> None:
        """Back to the instant of impact (t = 0), or to the given initial state x0 (tests)."""
        n, lay = self.n, self._layout
        ns = lay.size
        self._p[P_FEXT] = 0.0
        if x0 is None:
            self.x = lay.impact_state(self.velocity)
        else:
            self.x = np.array(x0, dtype=float, copy=True)
            if self.x.shape != (ns,):
                raise ValueError(f"x0 has shape {self.x.shape}: expected ({ns},)")
        self.xc = np.zeros(ns)  # the low-order part of x that double rounding lost (dop853)
        self.x_old = self.x.copy()
        self.f = np.empty(ns)
        rhs(self.x, self._p, n, self.f)
        self.K = np.zeros((_dp.N_STAGES_EXTENDED, ns))
        self.F = np.zeros((_dp.INTERPOLATOR_POWER, ns))
        self.W = _dp.new_workspace(ns)  # the integrator's scratch rows (not state)
        self.sv = np.zeros(_dp.N_SV)
        self.sv[_dp.SV_T_STOP] = self.t_stop
        self.sv[_dp.SV_RTOL] = self.rtol
        self.sv[_dp.SV_MAX_STEPS] = self.max_steps
        self.sv[_dp.SV_E0] = conserved_energy(self.x, self._p, n)
        self.sv[_dp.SV_H_NEXT] = _dp.initial_step(self.x, self.f, self._atol, self.rtol,
                                                  self._p, n, self.t_stop)
        self.sv[_dp.SV_NFEV] = 2
        h0, e0 = float(self.sv[_dp.SV_H_NEXT]), float(self.sv[_dp.SV_E0])
        if not (np.all(np.isfinite(self.f)) and math.isfinite(e0) and math.isfinite(h0)
                and h0 >= 0):
            raise ValueError(
                f"the initial state is not finite ({self.material}, M = {self.mass!r} kg, "
                f"V = {self.velocity!r} m/s): initial energy {e0!r} J, first step {h0!r} s, "
                f"derivatives {'finite' if np.all(np.isfinite(self.f)) else 'not finite'}; "
                "the parameters overflow")
        masses = self._masses = lay.masses(self.params.m_kg, self.mass)
        self.ke_max = np.zeros(lay.n_bodies)
        self.ke_max[self._lo:self._hi] = lay.kinetic_energies(self.x, masses)[self._lo:self._hi]
        self.t_at_max = np.zeros(lay.n_bodies)
        self.ke_max_prev = self.ke_max.copy()
        self.t_at_max_prev = self.t_at_max.copy()
        self._t_out = np.empty(0)
        self._y_out = np.empty((0, ns))
        self._out_pos = np.zeros(1, dtype=np.int64)

    def request_outputs(self, times) -> None:
        """Record the full state at these times (ascending, within [t, t_stop]) as steps pass."""
        times = np.ascontiguousarray(times, dtype=float)
        if times.size and (np.any(np.diff(times) < 0) or times[0] < 0 or times[-1] > self.t_stop):
            raise ValueError("output times must be ascending and within [0, t_stop]")
        self._t_out = times
        self._y_out = np.full((times.size, self.x.size), np.nan)
        self._out_pos[0] = 0
        while self._out_pos[0] < times.size and times[self._out_pos[0]] <= self.t:
            self._y_out[self._out_pos[0]] = self.state_at(times[self._out_pos[0]])
            self._out_pos[0] += 1

    # -- read-only views for outside code -----------------------------------------------
    @property
    def layout(self) -> StateLayout:
        """Where each quantity lives in a state vector of this chain (layout.StateLayout)."""
        return self._layout

    @property
    def masses(self) -> np.ndarray:
        """Mass of every body [kg]: the N layers, then the impactor (a copy)."""
        return self._masses.copy()

    @property
    def parameter_vector(self) -> np.ndarray:
        """The compiled code's parameter vector p (equations.P_*; a copy), e.g. for
        equations.rhs(x, sim.parameter_vector, sim.n, out)."""
        return self._p.copy()

    @property
    def external_force(self) -> float:
        """F_ext on the impactor now [N] (set_external_force)."""
        return float(self._p[P_FEXT])

    @property
    def tracked_bodies(self) -> range:
        """The bodies (0-based; layer n is n - 1, the impactor N) whose KE maxima are tracked."""
        return range(self._lo, self._hi)

    @property
    def mid_body(self) -> int:
        """Body index (0-based) of layer N/2, the paper's metric layer."""
        return self.mid - 1

    @property
    def t(self) -> float:
        """The integrator's time (the end of its last step) [s]."""
        return float(self.sv[_dp.SV_T])

    time = t

    @property
    def t_old(self) -> float:
        """The start of the integrator's last step [s] (dense output covers [t_old, t])."""
        return float(self.sv[_dp.SV_T_OLD])

    @property
    def last_step_size(self) -> float:
        """Size of the last accepted step [s] (0 before the first)."""
        return float(self.sv[_dp.SV_H_LAST])

    @property
    def next_step_size(self) -> float:
        """The step size the integrator will try next [s]."""
        return float(self.sv[_dp.SV_H_NEXT])

    @property
    def initial_energy(self) -> float:
        """E_0, the energy balance's initial value [J]."""
        return float(self.sv[_dp.SV_E0])

    def set_external_force(self, force_N: float) -> None:
        """Set F_ext on the impactor from now on (held constant until changed).

        Steps taken beyond the current time with the old force are not undone: use
        ``clip_steps=True`` so that every advance_to() ends exactly at its target."""
        force_N = float(force_N)
        if not math.isfinite(force_N):
            raise ValueError(f"external force F_ext = {force_N!r} is invalid: must be a finite number")
        if force_N != self._p[P_FEXT]:
            self._p[P_FEXT] = force_N
            rhs(self.x, self._p, self.n, self.f)  # the derivative at t changes with the force
            self.sv[_dp.SV_NFEV] += 1

    def advance_to(self, t_target: float) -> int:
        """Integrate until t >= t_target (or t_stop). Raises IntegrationError on failure.

        With ``clip_steps`` the last step ends exactly at t_target (needed when an input
        changes at t_target); otherwise steps run on and t_target is served by dense output."""
        t_stop = self.sv[_dp.SV_T_STOP]
        if self.clip_steps:
            self.sv[_dp.SV_T_STOP] = min(t_stop, float(t_target))
        try:
            status = self._advance(t_target)
        finally:
            self.sv[_dp.SV_T_STOP] = t_stop
        if status == _dp.REACHED_STOP and self.t < t_stop:
            status = _dp.REACHED_TARGET
        return status

    # The compiled code's argument groups (dop853.Integrator, Peaks, Outputs), as plain tuples:
    # numba dispatches those in C, a namedtuple costs ~5 us more per call.
    def _integrator(self) -> tuple:
        return (self.x, self.xc, self.x_old, self.f, self.K, self.F, self._atol, self.sv,
                self.W)

    def _advance(self, t_target: float) -> int:
        status = _dp.advance(
            float(t_target), self._integrator(), self._p, self.n,
            (self.ke_max, self.t_at_max, self.ke_max_prev, self.t_at_max_prev, self._masses,
             self._lo, self._hi),
            (self._t_out, self._y_out, self._out_pos))
        if status < 0:
            raise IntegrationError(
                f"integration failed at t = {self.t:.9g} s ({self.material}, M = {self.mass:g} kg, "
                f"V = {self.velocity:g} m/s, rtol = {self.rtol:g}): {_STATUS_TEXT[status]}")
        return status

    def run(self) -> "ChainSimulation":
        """Integrate to t_stop."""
        self.advance_to(self.t_stop)
        return self

    # -- queries -----------------------------------------------------------------------
    def state_at(self, t_query: float) -> np.ndarray:
        """State vector at t_query, which must lie in the last step [t_old, t]."""
        self._check_in_last_step(t_query)
        out = np.empty_like(self.x)
        _dp.interpolate(float(t_query), self._integrator(), self._p, self.n, out)
        return out

    def _check_in_last_step(self, t_query: float) -> None:
        if t_query < self.sv[_dp.SV_T_OLD] - 1e-15 * max(1.0, abs(t_query)):
            raise ValueError(f"t = {t_query} precedes the last step [{self.sv[_dp.SV_T_OLD]}, {self.t}]")

    def ke_max_until(self, t_query: float, body: int) -> tuple[float, float]:
        """(max KE, time of it) of a tracked body (0-based) over [0, t_query]; t_query in the last step."""
        if not (self._lo <= body < self._hi):
            raise ValueError(f"body {body} is not tracked (tracked: {self._lo}..{self._hi - 1})")
        if t_query >= self.t or self.sv[_dp.SV_NACC] == 0:
            return float(self.ke_max[body]), float(self.t_at_max[body])
        best, t_best = float(self.ke_max_prev[body]), float(self.t_at_max_prev[body])
        self._check_in_last_step(t_query)
        _dp.ensure_dense(self._integrator(), self._p, self.n)  # the last step's interpolant
        h = self.sv[_dp.SV_H_LAST]
        theta_hi = (t_query - self.sv[_dp.SV_T_OLD]) / h
        vpk, th = _dp.interval_peak(self.F, self.x_old, self._layout.velocity_index(body), theta_hi)
        ke = 0.5 * self._masses[body] * vpk * vpk
        if ke > best:
            best, t_best = ke, self.sv[_dp.SV_T_OLD] + th * h
        return best, t_best

    def energies(self, x: np.ndarray | None = None) -> dict:
        """Energy terms [J] of state x (default: the current one) and the balance error."""
        x = self.x if x is None else x
        ek, es, ec, ed, ew = energy_terms(x, self._p, self.n)
        e0 = self.sv[_dp.SV_E0]
        return {"kinetic": ek, "spring": es, "contact": ec, "dissipated": ed, "external_work": ew,
                "initial": e0,
                "balance_error": energy_balance_error(conserved_energy(x, self._p, self.n), e0)}

    def kinetic_energies(self, x: np.ndarray | None = None) -> np.ndarray:
        """KE of every body [J] (layers, then the impactor) of state x (default: the current)."""
        return self._layout.kinetic_energies(self.x if x is None else x, self._masses)

    def contact(self, x: np.ndarray | None = None) -> tuple[float, float]:
        """(overlap d = y_N - y_{N+1} [m], Hertz force K_c [d]_+^{3/2} [N]) of state x."""
        d = float(self._layout.overlap(self.x if x is None else x))
        return d, float(contact_force(d, self._p))

    @property
    def energy_error_max(self) -> float:
        """Largest relative departure of the energy balance over the completed steps."""
        return float(self.sv[_dp.SV_EERR_MAX])

    @property
    def stats(self) -> dict:
        return {"nfev": int(self.sv[_dp.SV_NFEV]), "n_accepted": int(self.sv[_dp.SV_NACC]),
                "n_rejected": int(self.sv[_dp.SV_NREJ]),
                "contact_changes": int(self.sv[_dp.SV_NCROSS])}

    @property
    def outputs(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, states) recorded for request_outputs()."""
        return self._t_out, self._y_out

    # -- complete state, for FMU get/set state -------------------------------------------
    _STATE_ARRAYS = ("x", "xc", "x_old", "f", "K", "F", "sv", "_p", "ke_max", "t_at_max", "ke_max_prev",
                     "t_at_max_prev", "_t_out", "_y_out", "_out_pos")

    def get_state(self) -> dict:
        """Deep copy of everything that evolves in time."""
        return {name: getattr(self, name).copy() for name in self._STATE_ARRAYS}

    def set_state(self, state: dict) -> None:
        """Restore a get_state() copy (it stays reusable); a state that does not fit this
        simulation is refused (ValueError, see check_state) and nothing changes."""
        for name, value in self.check_state(state).items():
            setattr(self, name, value)

    def check_state(self, state) -> dict:
        """Validate a get_state() dict against this simulation; return C-contiguous copies.

        The compiled integrator indexes its arrays with sizes from N and trusts them: a state
        of another N wrote past the arrays (heap corruption).  So every array must have this
        simulation's shape (2N+4 state components, N+1 bodies, the integrator's stages),
        dtype and finite values, the integrator's scalars must be consistent (times in order
        within [0, t_stop], counters >= 0, positive step sizes), and the parameter vector
        must be this simulation's (the external force aside).  Raises ValueError naming the
        first problem."""
        if not isinstance(state, dict):
            raise ValueError(f"the integrator state is a {type(state).__name__}, not a dict")
        missing = [k for k in self._STATE_ARRAYS if k not in state]
        unknown = sorted(set(state) - set(self._STATE_ARRAYS))
        if missing or unknown:
            raise ValueError(f"the integrator state has missing arrays {missing} and unknown "
                             f"ones {unknown}")
        n, ns, nb = self.n, self._layout.size, self._layout.n_bodies
        n_out = np.shape(state["_t_out"])
        n_out = n_out if len(n_out) == 1 else (-1,)  # output times: one axis
        shapes = {"x": (ns,), "xc": (ns,), "x_old": (ns,), "f": (ns,),
                  "K": (_dp.N_STAGES_EXTENDED, ns), "F": (_dp.INTERPOLATOR_POWER, ns), "sv": (_dp.N_SV,), "_p": (N_PARAMS,),
                  "ke_max": (nb,), "t_at_max": (nb,), "ke_max_prev": (nb,),
                  "t_at_max_prev": (nb,), "_t_out": n_out, "_y_out": n_out + (ns,),
                  "_out_pos": (1,)}
        out = {}
        for name in self._STATE_ARRAYS:
            a = state[name]
            dtype = np.dtype(np.int64 if name == "_out_pos" else np.float64)
            if not isinstance(a, np.ndarray) or a.dtype != dtype:
                raise ValueError(f"integrator array {name} is "
                                 f"{getattr(a, 'dtype', type(a).__name__)}: expected {dtype}")
            if a.shape != shapes[name]:
                raise ValueError(f"integrator array {name} has shape {a.shape}: expected "
                                 f"{shapes[name]} for N = {n} layers")
            if name not in ("sv", "_y_out", "_out_pos") and not np.all(np.isfinite(a)):
                raise ValueError(f"integrator array {name} holds non-finite values")
            out[name] = np.array(a, dtype=dtype, order="C", copy=True)
        sv = out["sv"]
        t, t_old, t_stop = sv[_dp.SV_T], sv[_dp.SV_T_OLD], sv[_dp.SV_T_STOP]
        if not np.all(np.isfinite(np.delete(sv, _dp.SV_T_STOP))):
            raise ValueError("integrator scalars sv hold non-finite values")
        counters = [sv[k] for k in (_dp.SV_NFEV, _dp.SV_NACC, _dp.SV_NREJ, _dp.SV_NCROSS)]
        problems = [
            (t_stop != self.t_stop, f"stop time {t_stop!r} is not this run's {self.t_stop!r}"),
            (sv[_dp.SV_RTOL] != self.rtol,
             f"rtol {sv[_dp.SV_RTOL]!r} is not this run's {self.rtol!r}"),
            (sv[_dp.SV_MAX_STEPS] != self.max_steps, "the step budget is not this run's"),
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
            (not np.array_equal(np.delete(out["_p"], P_FEXT), np.delete(self._p, P_FEXT)),
             "the parameter vector is not this run's (chain, impactor mass, material)"),
            (not 0 <= out["_out_pos"][0] <= n_out[0], "the output position is out of range"),
            (n_out[0] and (np.any(np.diff(out["_t_out"]) < 0) or out["_t_out"][0] < 0
                           or out["_t_out"][-1] > t_stop),
             "output times are not ascending within [0, t_stop]"),
        ]
        for bad, what in problems:
            if bad:
                raise ValueError(f"the integrator state is invalid: {what}")
        return out
