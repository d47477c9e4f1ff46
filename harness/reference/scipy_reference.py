"""Independent reference solver for the bistable impact chain, built on scipy's solve_ivp.

It is written straight from the model document (docs/model.md) and imports nothing from the
project, so that the project's numba core can be checked against it: the chain (equations of
motion, Jacobian, energy, state vector) is harness/reference/chain.py's, the integration of
one impact and its continuous-time maximum KE this module's.

Maximum kinetic energy. KE_n = m v_n^2 / 2 is maximal where |v_n| is, i.e. at a zero of the
acceleration y''_n (an extremum of v_n) or at an end of [0, duration]. Each tracked layer's
acceleration is a solve_ivp event (root found by brentq on the step's dense interpolant to
~4 machine epsilons in t); |v_n| is read there, and also at every accepted step end (which
includes both ends of the run, and covers a pair of zeros inside one step).

Contact phases (split_at_contact=True, the default). [d]_+^{3/2} has a kink at d = 0: a
step whose stages sample both sides of it loses the method's order, and its dense output
(which the error estimate does not check) can be far worse than its end point. Measured at the
nominal condition (M0, V0, N = 100) without splitting, max KE_{N/2} was still 2e-4 off at
rtol 1e-12 and the energy error ~1e-8. So the run is integrated one contact phase at a time:
in a closed phase (d > 0) a terminal event waits for d to fall through 0 (direction -1), in an
open phase (d < 0) for it to rise through 0 (direction +1); the first phase is closed (d = 0,
d' = V > 0 at t = 0). When the event fires inside the step [t_a, t_b], the part [t_a, t_e] is
integrated again on its own (a fresh solve_ivp call with t_bound = t_e, first_step t_e - t_a),
so that no stage lies across the kink, and the state it ends with starts the next phase (a
fresh solve_ivp call, first_step = t_b - t_a, the last step size the solver chose). Step-end
records and acceleration events of the crossing step are discarded in favour of the redone
part. (redo_crossing_step=False takes the event state from the crossing step's interpolant
instead; measured, that is unreliable: at the nominal condition, rtol 1e-13, max KE_{N/2}
came out 21% off.) Each new phase's contact state is read from the sign of d' at the event.
A contact that opens and closes again within one step is not seen (as in any step-end test).

Tolerances. The error test is |err_i| <= atol_i + rtol |z_i|. Positions (~1e-3 m) and velocities
(~1 m/s) have very different scales, so the default atol is per component:
    rtol * 4.5e-3 m            for positions (about the bistable spring's second stable stretch)
    rtol * max(V, 1e-3 m/s)    for velocities
    rtol * (E0 or 1e-3 J)      for the dissipated energy D.

Implicit methods (Radau, BDF) get the analytic Jacobian as a scipy.sparse matrix (tridiagonal
blocks); LSODA gets the same Jacobian as a dense array (it cannot take a sparse one).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from .chain import MATERIALS, _Chain, _check_real, chain_for_scene  # noqa: F401

METHODS = ("RK23", "RK45", "DOP853", "Radau", "BDF", "LSODA")
POSITION_SCALE_M = 4.5e-3
MAX_CONTACT_CHANGES = 100_000
#: solve_ivp raises any smaller rtol to this, 100 machine epsilons (2.22e-14), with a warning.
MIN_RTOL = 100 * float(np.finfo(float).eps)


@dataclass
class ReferenceResult:
    ke_max: np.ndarray        # max over [0, duration] of KE_n = m v_n^2 / 2, one per tracked layer
    t_at_max: np.ndarray      # time of each max
    layers: tuple[int, ...]   # tracked layers, 1-based, counted from the wall
    energy_error: float       # max over accepted steps of |E - E0| / E0 (0.0 if E0 == 0)
    nfev: int
    wall_s: float
    rtol: float               # the rtol solve_ivp used: max(requested, MIN_RTOL)
    method: str
    t: np.ndarray | None      # output times, if t_eval was given
    y: np.ndarray | None      # state at t: shape (2N+2 (+1 if eta > 0), len(t))
    contact_changes: int = 0  # contact openings + closings after t = 0 (0 if not split)
    split_at_contact: bool = True


class _StepMonitor:
    """A solve_ivp 'event' that never fires: called at t0 and at every accepted step end of one
    solve_ivp call, it records there the time, the energy error and |v| of the tracked layers,
    and keeps the last two states (the start and end of the latest step). Whoever runs the call
    folds the records it trusts into a _Peaks (see _Peaks.fold)."""

    def __init__(self, chain, idx, e0):
        self.chain, self.idx, self.e0 = chain, idx, e0
        self.t, self.err, self.v = [], [], []
        self.last = []                # [(t, z)] of the last two calls, oldest first

    def __call__(self, t, z):
        err = abs(self.chain.energy(z) - self.e0) / self.e0 if self.e0 > 0.0 else 0.0
        self.t.append(t)
        self.err.append(err)
        self.v.append(np.abs(z[self.chain.n + 1 + self.idx]))
        self.last = self.last[-1:] + [(t, z.copy())]
        return 1.0


class _Peaks:
    """Running max of |v| per tracked layer (with its time) and of the energy error, over
    the parts of the solve_ivp calls that are kept."""

    def __init__(self, chain, idx):
        self.chain, self.idx = chain, idx
        self.energy_error = 0.0
        self.vmax = np.zeros(len(idx))
        self.tmax = np.zeros(len(idx))

    def _offer(self, t, v):
        better = v > self.vmax
        self.vmax[better] = v[better]
        self.tmax[better] = t

    def fold(self, monitor, sol, t_keep):
        """Take the monitor's step-end records and the acceleration events (events 1.. of
        the call, one per tracked layer; event 0 is the monitor) with t <= t_keep."""
        for t, err, v in zip(monitor.t, monitor.err, monitor.v):
            if t <= t_keep:
                self.energy_error = max(self.energy_error, err)
                self._offer(t, v)
        n = self.chain.n
        for k, i in enumerate(self.idx):
            for te, ye in zip(sol.t_events[k + 1], sol.y_events[k + 1]):
                v = abs(ye[n + 1 + i])
                if te <= t_keep and v > self.vmax[k]:
                    self.vmax[k], self.tmax[k] = v, te


def simulate_reference(mass, velocity, *, material="bistable", eta=0.0, n_layers=100,
                       b1=2.257e4, b2=1.187e7, b3=1.524e9, k_lin=None, m=0.011, K_c=8.51e8,
                       duration=None, rtol=1e-12, atol=None, method="DOP853",
                       layers=None, t_eval=None, split_at_contact=True,
                       redo_crossing_step=True) -> ReferenceResult:
    """Integrate one impact and return the continuous-time max KE of the tracked layers.

    mass, velocity: impactor mass M [kg] > 0 and impact speed V [m/s] >= 0.
    material: "bistable" (F = b3 u^3 + b2 u^2 + b1 u) or "linear" (F = k_lin u).
    k_lin: linear stiffness [N/m], default 1.77 * b1.
    duration: default T_s = 1.2 * N * sqrt(m / b1) (the same for both materials).
    rtol: in (0, 1). atol: default per component, rtol * (4.5e-3 m for positions,
        max(V, 1e-3 m/s) for velocities, E0 or 1e-3 J for the dissipated energy); a scalar or
        an array of the state's length overrides it.
    method: any of RK23, RK45, DOP853, Radau, BDF, LSODA (the implicit ones get the analytic
        sparse Jacobian).
    layers: 1-based layer numbers counted from the wall, default (n_layers // 2,).
    t_eval: optional output times in [0, duration]; the state there is returned in .t/.y.
    split_at_contact: integrate contact phase by contact phase (see the module docstring);
        False integrates [0, duration] in one solve_ivp call, steps straddling the kink.
    redo_crossing_step: with split_at_contact, re-integrate the part of the crossing step up to
        the contact event (default) instead of taking the event state from its interpolant.
    Note: scipy raises any rtol below 100 machine epsilons (MIN_RTOL, 2.2e-14) to that value
    (with a warning), and the result reports that rtol; atol is not changed.
    """
    if method not in METHODS:
        raise ValueError(f"method={method!r} is unknown; valid: {METHODS}")
    sc = chain_for_scene(mass, velocity, material=material, eta=eta, n_layers=n_layers, b1=b1,
                         b2=b2, b3=b3, k_lin=k_lin, m=m, K_c=K_c, duration=duration)
    rtol = _check_real("rtol", rtol, lo=0.0, hi=1.0, valid="0 < rtol < 1")
    layers = _checked_layers(layers, sc.N)
    e0 = 0.5 * sc.M * sc.V * sc.V
    atol = _checked_atol(atol, rtol, sc, e0)
    t_eval = _checked_t_eval(t_eval, sc.duration)
    t_start = time.perf_counter()
    run = _Run(sc, method, rtol, atol, t_eval, layers, e0, _first_step(sc, material))
    if not split_at_contact or sc.V == 0.0:             # at V = 0 nothing ever moves
        run.whole()
    else:
        run.by_contact_phase(redo_crossing_step)
    wall_s = time.perf_counter() - t_start
    peaks = run.peaks
    t_all, y_all = run.outputs()
    return ReferenceResult(
        ke_max=0.5 * sc.m * peaks.vmax * peaks.vmax, t_at_max=peaks.tmax.copy(), layers=layers,
        energy_error=float(peaks.energy_error), nfev=run.nfev, wall_s=wall_s,
        rtol=max(rtol, MIN_RTOL), method=method, t=t_all, y=y_all,
        contact_changes=run.contact_changes, split_at_contact=bool(split_at_contact))


def _checked_layers(layers, N):
    """The tracked layers (default the middle one), 1-based; ValueError if one is not 1..N."""
    if layers is None:
        layers = (N // 2,)
    layers = tuple(int(n) for n in layers)
    if not layers or any(n < 1 or n > N for n in layers):
        raise ValueError(f"layers={layers!r} is invalid; valid: a non-empty set of 1..{N}")
    return layers


def _checked_atol(atol, rtol, sc, e0):
    """atol as solve_ivp takes it: the per-component default (module docstring), or the
    caller's scalar or array, checked."""
    chain, N, V = sc.chain, sc.N, sc.V
    if atol is None:
        atol = np.empty(chain.size)
        atol[: N + 1] = rtol * POSITION_SCALE_M
        atol[N + 1 : 2 * N + 2] = rtol * max(V, 1e-3)
        if chain.damped:
            atol[-1] = rtol * (e0 if e0 > 0.0 else 1e-3)
        return atol
    atol = np.asarray(atol, dtype=float)
    if not (atol.ndim == 0 or atol.shape == (chain.size,)) or not np.all(
            np.isfinite(atol) & (atol > 0)):
        raise ValueError(f"atol={atol!r} is invalid; valid: finite > 0, a scalar or "
                         f"an array of length {chain.size}")
    return atol


def _checked_t_eval(t_eval, duration):
    if t_eval is None:
        return None
    t_eval = np.asarray(t_eval, dtype=float)
    if (t_eval.ndim != 1 or t_eval.size == 0 or not np.all(np.isfinite(t_eval))
            or t_eval[0] < 0.0 or t_eval[-1] > duration or np.any(np.diff(t_eval) < 0)):
        raise ValueError(f"t_eval is invalid; valid: a sorted 1-D array in [0, {duration}]")
    return t_eval


def _first_step(sc, material):
    """1% of the shortest time scale, the Hertz time (mu^2 / (K_c^2 V))^(1/5) of the impactor
    on one free layer, or the layer period sqrt(m / k). solve_ivp's own guess uses only the
    initial slope, which here is zero for all but one component, and can be large enough to
    overflow the cubic spring on the first trial step."""
    M, m, K_c, V = sc.M, sc.m, sc.K_c, sc.V
    mu = M * m / (M + m)
    t_hertz = (mu * mu / (K_c * K_c * V)) ** 0.2 if V > 0.0 else math.inf
    k_scale = sc.k_lin if material == "linear" else sc.b1
    return 0.01 * min(t_hertz, math.sqrt(m / k_scale), sc.duration)


class _Run:
    """The solve_ivp calls of one simulate_reference run, and what they leave: the peaks
    (_Peaks), the requested outputs, nfev and the contact changes."""

    def __init__(self, sc, method, rtol, atol, t_eval, layers, e0, first_step):
        chain = sc.chain
        self.chain, self.N, self.duration = chain, sc.N, sc.duration
        self.method, self.rtol, self.atol, self.t_eval, self.e0 = method, rtol, atol, t_eval, e0
        self.first_step = first_step
        self.z0 = np.zeros(chain.size)
        self.z0[2 * sc.N + 1] = -sc.V
        self.idx = np.array([n - 1 for n in layers])
        self.peaks = _Peaks(chain, self.idx)
        self.accel_events = [lambda t, z, i=i: chain.accel(i, z) for i in self.idx]
        self.kwargs = {}
        if method in ("Radau", "BDF"):
            self.kwargs["jac"] = chain.jac
        elif method == "LSODA":
            self.kwargs["jac"] = lambda t, z: chain.jac(t, z).toarray()
        self.out_t, self.out_y = [], []
        self.nfev = 0
        self.contact_changes = 0

    def call(self, t0, t1, z, h0, contact_event, t_from):
        """One solve_ivp call on [t0, t1] from state z; the requested output times in
        (t_from, t1] (t_from < t0 only for the very first call, to include t = 0) are passed as
        t_eval, and t1 is appended as a sentinel that makes the end state available."""
        t_eval = self.t_eval
        mon = _StepMonitor(self.chain, self.idx, self.e0)
        want = t_eval[(t_eval > t_from) & (t_eval <= t1)] if t_eval is not None else np.empty(0)
        te_call = want if (want.size and want[-1] == t1) else np.append(want, t1)
        events = [mon] + self.accel_events + ([contact_event] if contact_event else [])
        sol = solve_ivp(self.chain.rhs, (t0, t1), z, method=self.method, t_eval=te_call,
                        events=events, rtol=self.rtol, atol=self.atol,
                        first_step=min(h0, t1 - t0), **self.kwargs)
        self.nfev += int(sol.nfev)
        if sol.status < 0:
            raise RuntimeError(f"solve_ivp ({self.method}, rtol={self.rtol}) failed at t={t0}: "
                               f"{sol.message}")
        return mon, sol, want.size

    def keep(self, mon, sol, n_want, t_keep):
        """Fold the call's records up to t_keep into the peaks, and keep its outputs there."""
        self.peaks.fold(mon, sol, t_keep)
        ts = np.asarray(sol.t)[:n_want]
        if ts.size:
            ok = ts <= t_keep
            self.out_t.append(ts[ok])
            self.out_y.append(np.asarray(sol.y)[:, :n_want][:, ok])

    def whole(self):
        """[0, duration] in one solve_ivp call (split_at_contact=False), steps straddling the
        contact's kink."""
        mon, sol, n_want = self.call(0.0, self.duration, self.z0, self.first_step, None, -1.0)
        self.keep(mon, sol, n_want, self.duration)

    def by_contact_phase(self, redo_crossing_step):
        """Contact phase by contact phase (module docstring). In each phase the contact is
        closed (d > 0, awaiting opening: event direction -1) or open (d < 0, awaiting closing:
        direction +1); within it [d]_+^{3/2} is smooth, and a terminal event on d = 0 ends the
        phase. The phase at t = 0 is closed: d = 0 and d' = V > 0."""
        N, duration = self.N, self.duration

        def contact(t, y):                            # the overlap d = y_N - y_{N+1}
            return y[N - 1] - y[N]
        contact.terminal = True
        t0, z, h0, t_from = 0.0, self.z0, self.first_step, -1.0
        closed = True
        while True:
            contact.direction = -1.0 if closed else 1.0
            mon, sol, n_want = self.call(t0, duration, z, h0, contact, t_from)
            if sol.status == 0:                       # reached the end of the run
                self.keep(mon, sol, n_want, duration)
                break
            t_e = float(sol.t_events[-1][0])
            (t_a, z_a), (t_b, _) = mon.last            # the step [t_a, t_b] crossed d = 0
            h_cross = t_b - t_a
            if redo_crossing_step and t_a < t_e:
                # Its stages sampled both sides of the kink; redo [t_a, t_e] so that none does.
                self.keep(mon, sol, n_want, t_a)
                mon, sol, n_want = self.call(t_a, t_e, z_a, t_e - t_a, None, t_a)
                z_e = np.asarray(sol.y)[:, -1]
            else:
                z_e = np.asarray(sol.y_events[-1][0])
            self.keep(mon, sol, n_want, t_e)
            self.contact_changes += 1
            if self.contact_changes > MAX_CONTACT_CHANGES:
                raise RuntimeError(f"more than {MAX_CONTACT_CHANGES} contact changes by "
                                   f"t={t_e}; the contact chatters")
            rate = z_e[2 * N] - z_e[2 * N + 1]         # d'(t_e)
            closed = (rate > 0.0) if rate != 0.0 else not closed
            t0, z, h0, t_from = t_e, z_e, h_cross, t_e
            if t0 >= duration:
                break

    def outputs(self):
        """(t, y) at the requested output times, or (None, None) without t_eval."""
        if self.t_eval is None:
            return None, None
        t_all = np.concatenate(self.out_t) if self.out_t else np.empty(0)
        y_all = np.hstack(self.out_y) if self.out_y else np.empty((self.chain.size, 0))
        return t_all, y_all


def reference_ke_ratio(mass, velocity, materials=("bistable", "linear"), **kw) -> dict:
    """KE ratio = max KE_{N/2}(linear) / max KE_{N/2}(bistable) for one impact condition
    (materials=("bistable",): the bistable run alone, the linear keys NaN).

    Keyword arguments go to simulate_reference (not material, layers or t_eval)."""
    for key in ("material", "layers", "t_eval"):
        if key in kw:
            raise ValueError(f"{key} cannot be given to reference_ke_ratio; it runs both "
                             "materials and tracks layer n_layers // 2 only")
    lin = simulate_reference(mass, velocity, material="linear", **kw) if "linear" in materials \
        else None
    bis = simulate_reference(mass, velocity, material="bistable", **kw)
    if lin is None:
        ke_bis = float(bis.ke_max[0])
        return {"ke_mid_max_bistable": ke_bis, "ke_mid_max_linear": math.nan,
                "ke_ratio": math.nan, "energy_error": bis.energy_error, "wall_s": bis.wall_s,
                "nfev": bis.nfev, "rtol": bis.rtol, "method": bis.method}
    ke_lin, ke_bis = float(lin.ke_max[0]), float(bis.ke_max[0])
    return {
        "ke_mid_max_bistable": ke_bis,
        "ke_mid_max_linear": ke_lin,
        "ke_ratio": ke_lin / ke_bis if ke_bis > 0.0 else (math.nan if ke_lin == 0 else math.inf),
        "energy_error": max(lin.energy_error, bis.energy_error),
        "wall_s": lin.wall_s + bis.wall_s,
        "nfev": lin.nfev + bis.nfev,
        "rtol": bis.rtol,
        "method": bis.method,
    }
