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
from . import validation as _valid
from .equations import (P_ADRIVE, P_FEXT, conserved_energy, contact_force, drive_force,
                        drive_force_rate, energy_balance_error, energy_terms, parameter_vector,
                        rhs)
from .layout import StateLayout
from .parameters import MATERIALS, ChainParameters
# the checks of outside values, re-exported here (their former home); ChainSimulation calls
# validate_rtol through this module's name, which precision_floor lifts on purpose
from .validation import (MASS_RANGE_KG, RTOL_FLOOR, VELOCITY_MAX_M_PER_S,  # noqa: F401
                         validate_impact, validate_rtol)

#: Default relative tolerance of the integrator (see README, "Tolerance policy").
DEFAULT_RTOL = 1e-12
#: Guard against runaway step counts: a run taking more accepted+rejected steps fails.
DEFAULT_MAX_STEPS = 20_000_000

_STATUS_TEXT = {
    _dp.STEP_TOO_SMALL: "the step size fell below 10 ulp of t (the solution may be singular)",
    _dp.TOO_MANY_STEPS: "the step count exceeded max_steps",
    _dp.NOT_FINITE: "the state or its energy balance became non-finite (NaN or inf)",
    # comm_step.OUTPUTS_NOT_FINITE (a literal here: comm_step imports this module's neighbours)
    -10: ("the outputs at the communication point are not finite (the dense output of a step "
          "that a far too loose tolerance accepted overflowed); use a tolerance <= 1e-3"),
}

class IntegrationError(RuntimeError):
    """The integrator could not complete a step (the message says why)."""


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
        drive: None (default), or (k_d [N/m], c_d [N s/m]): the kinematic coupling port, a
            driving body of prescribed motion joined to the impactor by a spring and a damper
            (equations.drive_force; its y_d, v_d are state components, layout.StateLayout
            with drive=True); set its motion with set_drive at communication points.
    """

    def __init__(self, params: ChainParameters, material: str, impactor_mass_kg: float,
                 impact_velocity_m_per_s: float, rtol: float = DEFAULT_RTOL,
                 t_stop_s: float | None = None, track: str = "all",
                 max_steps: int = DEFAULT_MAX_STEPS, drive=None):
        if material not in MATERIALS:
            raise ValueError(f"material = {material!r} is invalid: use one of {MATERIALS}")
        validate_impact(impactor_mass_kg, impact_velocity_m_per_s)
        validate_rtol(rtol)
        self.drive = _valid.validate_drive(drive)
        if t_stop_s is None:
            t_stop_s = params.T_s_s
        if math.isnan(t_stop_s) or t_stop_s <= 0:
            raise ValueError(f"t_stop_s = {t_stop_s!r} is invalid: must be > 0 (inf: no stop time)")
        _valid.validate_scales(params, float(impactor_mass_kg), self.drive, float(t_stop_s))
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
        lay = self._layout = StateLayout(n, drive=self.drive is not None)
        self._p = parameter_vector(params, self.mass, material, self.drive)
        v_scale = max(self.velocity, 1e-3 * params.V0_m_per_s)
        ke_i = 0.5 * self.mass * self.velocity ** 2
        self._atol = np.empty(lay.size)
        self._atol[lay.positions] = self.rtol * abs(params.u2_m)
        self._atol[lay.velocities] = self.rtol * v_scale
        self._atol[lay.energy_states] = self.rtol * max(ke_i, 1e-6)
        if lay.drive:  # the driving body: scaled like the chain's positions and velocities
            self._atol[lay.drive_position] = self.rtol * abs(params.u2_m)
            self._atol[lay.drive_velocity] = self.rtol * v_scale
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
        self._p[P_FEXT] = self._p[P_ADRIVE] = 0.0
        # the drive inputs last applied (y_d, v_d, a_d): the impact state's until set_drive
        self._drive_in = np.array([0.0, -self.velocity, 0.0])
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
        force_N = _valid.validate_finite("external force F_ext", force_N)
        if force_N != self._p[P_FEXT]:
            self._p[P_FEXT] = force_N
            rhs(self.x, self._p, self.n, self.f)  # the derivative at t changes with the force
            self.sv[_dp.SV_NFEV] += 1

    def set_drive(self, position_m: float, velocity_m_per_s: float,
                  acceleration_m_per_s2: float) -> None:
        """Set the driving body's motion from now on (the kinematic port): y_d, v_d at the
        current time, and a_d held, so that over the next step y_d(t + tau) = y + v tau +
        a tau^2 / 2 and v_d = v + a tau exactly (the integrator follows a polynomial of
        degree 2 without error). Like set_external_force, use clip_steps=True so that steps
        end where the drive is set."""
        lay = self._layout
        y, v, a = _valid.validate_drive_input(lay.drive, position_m, velocity_m_per_s,
                                              acceleration_m_per_s2)
        self.x[lay.drive_position], self.x[lay.drive_velocity] = y, v
        self.xc[lay.drive_position] = self.xc[lay.drive_velocity] = 0.0  # exact values now
        self._p[P_ADRIVE] = a
        self._drive_in[:] = (y, v, a)
        rhs(self.x, self._p, self.n, self.f)  # the derivative at t changes with the drive
        self.sv[_dp.SV_NFEV] += 1

    @property
    def drive_input(self) -> tuple[float, float, float] | None:
        """(y, v, a) last given to set_drive (before it: the impact state's 0, -V, 0); None
        without the drive."""
        return tuple(float(v) for v in self._drive_in) if self._layout.drive else None

    def drive_force(self, x: np.ndarray | None = None) -> tuple[float, float]:
        """(F_drive [N], dF_drive/dt [N/s]) on the impactor for state x (default: the current
        one, with its derivative f), both from the state alone: the driving body where the
        drive put it (extrapolated over the step), not where a later input says it is."""
        dxdt = self.f if x is None else np.empty_like(x)
        if x is None:
            x = self.x
        else:
            rhs(x, self._p, self.n, dxdt)
        return (float(drive_force(x, self._p, self.n)),
                float(drive_force_rate(x, dxdt, self._p, self.n)))

    def advance_to(self, t_target: float, on_step=None, max_new_steps: int | None = None) -> int:
        """Integrate until t >= t_target (or t_stop). Raises IntegrationError on failure.

        With ``clip_steps`` the last step ends exactly at t_target (needed when an input
        changes at t_target); otherwise steps run on and t_target is served by dense output.
        ``on_step(sim)``, if given, is called after every accepted step (the steps are the
        same, bit for bit: the integrator is then asked for one step at a time).
        ``max_new_steps``: this call's own step budget (on top of the run's max_steps), so
        that one call fails in seconds, not minutes (an FMU's fmi2DoStep)."""
        per_call = math.inf if max_new_steps is None else float(max_new_steps)
        t_stop, budget = _dp.limit_call(self.sv, float(t_target), self.clip_steps,
                                        float(self.max_steps), per_call)
        if max_new_steps is None:
            budget = None
        status = _dp.REACHED_TARGET
        try:
            if on_step is None:
                status = self._advance(t_target)
            else:
                while status == _dp.REACHED_TARGET and self.t < t_target:
                    status = self._advance(np.nextafter(self.t, math.inf))  # exactly one step
                    on_step(self)
        except IntegrationError:
            raise self.integration_error(self._last_status, budget, max_new_steps,
                                         t_target) from None
        finally:
            status = _dp.end_call(self.sv, t_stop, float(self.max_steps), status)
        return status

    def compiled_arguments(self) -> tuple:
        """(Integrator fields, p, n, Peaks fields, Outputs fields, the drive inputs last
        applied): the arrays the compiled code works on, as they are now (comm_step; reset,
        set_state and request_outputs replace them)."""
        return (self._integrator(), self._p, self.n, self._peaks(),
                (self._t_out, self._y_out, self._out_pos), self._drive_in)

    def _peaks(self) -> tuple:
        return (self.ke_max, self.t_at_max, self.ke_max_prev, self.t_at_max_prev, self._masses,
                self._lo, self._hi)

    # The compiled code's argument groups (dop853.Integrator, Peaks, Outputs), as plain tuples:
    # numba dispatches those in C, a namedtuple costs ~5 us more per call.
    def _integrator(self) -> tuple:
        return (self.x, self.xc, self.x_old, self.f, self.K, self.F, self._atol, self.sv,
                self.W)

    def _advance(self, t_target: float) -> int:
        status = _dp.advance(float(t_target), self._integrator(), self._p, self.n,
                             self._peaks(), (self._t_out, self._y_out, self._out_pos))
        if status < 0:
            self._last_status = status
            raise self.integration_error(status)
        return status

    def integration_error(self, status: int, budget: float | None = None,
                          max_new_steps: int | None = None, t_target: float | None = None,
                          reached: tuple[float, float] | None = None):
        """The IntegrationError of a failed advance (dop853's negative ``status``); with a
        call's step budget (``budget`` of the run's steps, ``max_new_steps`` of its own,
        toward ``t_target``) that ran out, it says so.  ``reached``: (time, steps counted)
        where the failed advance got to, the run put back since to where the call began
        (comm_step.CommStep.failure); else the run as it is, where it failed."""
        steps_now = self.sv[_dp.SV_NACC] + self.sv[_dp.SV_NREJ]
        t, steps = reached or (self.t, steps_now)
        began = self.t if reached else self.t_old
        message = (f"integration failed at t = {t:.9g} s ({self.material}, M = "
                   f"{self.mass:g} kg, V = {self.velocity:g} m/s, rtol = {self.rtol:g}): "
                   f"{_STATUS_TEXT[status]}")
        if budget is not None and budget < self.max_steps and steps >= budget:
            message += (f" (this call's budget of {max_new_steps} steps, from t = "
                        f"{began:.9g} s toward {t_target:.9g} s)")
        return IntegrationError(message)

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

    @property
    def state_array_names(self) -> tuple:
        """The arrays of a get_state() dict (with the drive also the inputs last applied)."""
        return self._STATE_ARRAYS + (("_drive_in",) if self._layout.drive else ())

    def get_state(self) -> dict:
        """Deep copy of everything that evolves in time."""
        return {name: getattr(self, name).copy() for name in self.state_array_names}

    def set_state(self, state: dict) -> None:
        """Restore a get_state() copy (it stays reusable); a state that does not fit this
        simulation is refused (ValueError, see check_state) and nothing changes."""
        for name, value in self.check_state(state).items():
            setattr(self, name, value)

    def check_state(self, state) -> dict:
        """Validate a get_state() dict against this simulation; return C-contiguous copies
        (validation.check_state: shapes for this N and layout, dtypes, finite values but in
        the last step's stages and interpolant and the running maxima, consistent scalars,
        this run's parameters).
        Raises ValueError naming the first problem."""
        return _valid.check_state(self, state)
