"""Independent reference solver for the bistable impact chain, built on scipy's solve_ivp.

It is written straight from the model document (docs/model.md) and imports nothing from the project, so that
the project's numba core can be checked against it.

Model (SI units). Wall (layer 0, fixed) - layers 1..N (mass m) - Hertz contact - impactor
(layer N+1, mass M). Displacements y_n are measured from rest, positive away from the wall.
Spring n joins layer n-1 and layer n; its stretch is u_n = y_n - y_{n-1} (y_0 = 0) and its
tension is F(u_n) with

    F(u) = b3 u^3 + b2 u^2 + b1 u      (material="bistable")
    F(u) = k_lin u, k_lin = 1.77 b1    (material="linear", the paper's control)

A dashpot eta acts beside every spring. The contact overlap is d = y_N - y_{N+1}; the contact
pushes with K_c [d]_+^{3/2} and never pulls. The equations of motion are

    m y''_n     = F(u_{n+1}) - F(u_n) + eta (u'_{n+1} - u'_n),     1 <= n < N
    m y''_N     = -F(u_N) - eta u'_N - K_c [d]_+^{3/2}
    M y''_{N+1} = K_c [d]_+^{3/2}

with everything at rest at t = 0 except the impactor, y'_{N+1}(0) = -V (toward the wall).

In the code the contact is treated as spring N+1 with stretch u_{N+1} = y_{N+1} - y_N = -d and
tension -K_c [-u_{N+1}]_+^{3/2}; then every body obeys mass * y''_n = T_{n+1} - T_n with
T_n the total tension (spring + dashpot) of link n and T_{N+2} = 0.

Energy. E = sum m v_n^2/2 + M v_{N+1}^2/2 + sum P(u_n) + (2/5) K_c [d]_+^{5/2} + D, where
P(u) = b3 u^4/4 + b2 u^3/3 + b1 u^2/2 (or k_lin u^2/2) and D(t) = int_0^t eta sum u'_n^2 dt is
the energy the dashpots dissipated. D is integrated as one extra ODE state, present only when
eta > 0. E stays at E0 = M V^2/2; max_t |E - E0| / E0 over the accepted steps is the error meter.

State vector: z = [y_1 .. y_N, y_{N+1}, v_1 .. v_N, v_{N+1} (, D)], length 2N+2 (+1 if eta > 0).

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
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp
from scipy.integrate import solve_ivp

METHODS = ("RK23", "RK45", "DOP853", "Radau", "BDF", "LSODA")
MATERIALS = ("bistable", "linear")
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


class _Chain:
    """Right-hand side, Jacobian and energy of the chain + impactor (see module docstring)."""

    def __init__(self, n, m, M, K_c, eta, b1, b2, b3):
        self.n, self.m, self.M, self.K_c, self.eta = n, m, M, K_c, eta
        self.b1, self.b2, self.b3 = b1, b2, b3
        self.mass = np.full(n + 1, m)
        self.mass[n] = M
        self.damped = eta > 0.0
        self.size = 2 * n + 2 + (1 if self.damped else 0)

    # spring law, its slope and its potential
    def force(self, u):
        return ((self.b3 * u + self.b2) * u + self.b1) * u

    def stiffness(self, u):
        return (3.0 * self.b3 * u + 2.0 * self.b2) * u + self.b1

    def potential(self, u):
        return ((self.b3 / 4.0 * u + self.b2 / 3.0) * u + self.b1 / 2.0) * u * u

    def _stretches(self, z):
        n = self.n
        y, v = z[: n + 1], z[n + 1 : 2 * n + 2]
        u = np.diff(y, prepend=0.0)   # u[j] = stretch of link j+1; u[n] = -d (contact)
        w = np.diff(v, prepend=0.0)   # stretch rates
        return y, v, u, w

    def rhs(self, t, z):
        n = self.n
        _, v, u, w = self._stretches(z)
        T = np.zeros(n + 2)           # T[j] = tension of link j+1; T[n+1] = 0 (free impactor)
        T[:n] = self.force(u[:n]) + self.eta * w[:n]
        d = -u[n]
        if d > 0.0:
            T[n] = -self.K_c * d * math.sqrt(d)
        dz = np.empty(self.size)
        dz[: n + 1] = v
        dz[n + 1 : 2 * n + 2] = (T[1:] - T[:-1]) / self.mass
        if self.damped:
            dz[-1] = self.eta * np.dot(w[:n], w[:n])
        return dz

    def jac(self, t, z):
        n = self.n
        _, _, u, w = self._stretches(z)
        k = np.zeros(n + 2)           # dT/du per link; k[n+1] = 0
        k[:n] = self.stiffness(u[:n])
        d = -u[n]
        if d > 0.0:
            k[n] = 1.5 * self.K_c * math.sqrt(d)
        c = np.zeros(n + 2)           # dT/du' per link (no damping in the contact)
        c[:n] = self.eta

        def tridiag(s):               # d(acc_i)/d(coord_j) for link coefficients s
            main = -(s[:-1] + s[1:]) / self.mass
            upper = s[1 : n + 1] / self.mass[:n]
            lower = s[1 : n + 1] / self.mass[1:]
            return sp.diags([lower, main, upper], [-1, 0, 1], format="csr")

        blocks = [[None, sp.identity(n + 1)], [tridiag(k), tridiag(c)]]
        if self.damped:               # dD'/dv_i = 2 eta (u'_i - u'_{i+1}), u'_{N+1} := 0
            wp = np.zeros(n + 2)
            wp[:n] = w[:n]
            ddiss = sp.csr_matrix(2.0 * self.eta * (wp[:-1] - wp[1:]))
            blocks = [blocks[0] + [sp.csr_matrix((n + 1, 1))], blocks[1] + [None],
                      [sp.csr_matrix((1, n + 1)), ddiss, sp.csr_matrix((1, 1))]]
        return sp.bmat(blocks, format="csc")

    def accel(self, i, z):
        """Acceleration of body i (0-based: layer i+1), from its two links only."""
        return (self._tension(i + 1, z) - self._tension(i, z)) / self.mass[i]

    def _tension(self, j, z):
        n = self.n
        if j == n + 1:
            return 0.0
        y_lo = z[j - 1] if j > 0 else 0.0
        u = z[j] - y_lo
        if j == n:
            d = -u
            return -self.K_c * d * math.sqrt(d) if d > 0.0 else 0.0
        v_lo = z[n + j] if j > 0 else 0.0
        return self.force(u) + self.eta * (z[n + 1 + j] - v_lo)

    def energy(self, z):
        n = self.n
        _, v, u, _ = self._stretches(z)
        e = 0.5 * np.dot(self.mass, v * v) + np.sum(self.potential(u[:n]))
        d = -u[n]
        if d > 0.0:
            e += 0.4 * self.K_c * d * d * math.sqrt(d)
        if self.damped:
            e += z[-1]
        return e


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


def _check_real(name, value, lo=None, lo_open=True, hi=None, hi_open=True, valid=""):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} is not a number; valid: {valid}") from None
    bad = not math.isfinite(x)
    if lo is not None:
        bad |= (x <= lo) if lo_open else (x < lo)
    if hi is not None:
        bad |= (x >= hi) if hi_open else (x > hi)
    if bad:
        raise ValueError(f"{name}={value!r} is out of range; valid: {valid}")
    return x


def chain_for_scene(mass, velocity, *, material, eta, n_layers, b1, b2, b3, k_lin, m, K_c,
                    duration):
    """Check one scene's inputs (ValueError naming a bad one and what is valid) and build its
    chain. Returns a namespace of the checked values (M, V, eta, N, m, K_c, b1, b2, b3, k_lin,
    duration) and ``chain``; k_lin None is 1.77 b1, duration None is 1.2 N sqrt(m / b1).
    Shared by simulate_reference and harness/ode45.py."""
    M = _check_real("mass", mass, lo=0.0, valid="finite, > 0 kg")
    V = _check_real("velocity", velocity, lo=0.0, lo_open=False, valid="finite, >= 0 m/s")
    eta = _check_real("eta", eta, lo=0.0, lo_open=False, valid="finite, >= 0 N s/m")
    if material not in MATERIALS:
        raise ValueError(f"material={material!r} is unknown; valid: {MATERIALS}")
    if isinstance(n_layers, bool) or not isinstance(n_layers, (int, np.integer)) or n_layers < 2:
        raise ValueError(f"n_layers={n_layers!r} is invalid; valid: an integer >= 2")
    N = int(n_layers)
    m = _check_real("m", m, lo=0.0, valid="finite, > 0 kg")
    K_c = _check_real("K_c", K_c, lo=0.0, valid="finite, > 0 N/m^1.5")
    b1 = _check_real("b1", b1, lo=0.0, valid="finite, > 0 N/m")
    b2 = _check_real("b2", b2, valid="finite N/m^2")
    b3 = _check_real("b3", b3, valid="finite N/m^3")
    k_lin = 1.77 * b1 if k_lin is None else _check_real("k_lin", k_lin, lo=0.0,
                                                       valid="finite, > 0 N/m")
    if duration is None:
        duration = 1.2 * N * math.sqrt(m / b1)
    duration = _check_real("duration", duration, lo=0.0, valid="finite, > 0 s")
    if material == "linear":
        chain = _Chain(N, m, M, K_c, eta, k_lin, 0.0, 0.0)
    else:
        chain = _Chain(N, m, M, K_c, eta, b1, b2, b3)
    return SimpleNamespace(chain=chain, M=M, V=V, eta=eta, N=N, m=m, K_c=K_c, b1=b1, b2=b2,
                           b3=b3, k_lin=k_lin, duration=duration)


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
    chain, M, V, N, duration = sc.chain, sc.M, sc.V, sc.N, sc.duration
    m, K_c, b1, k_lin = sc.m, sc.K_c, sc.b1, sc.k_lin
    rtol = _check_real("rtol", rtol, lo=0.0, hi=1.0, valid="0 < rtol < 1")
    if layers is None:
        layers = (N // 2,)
    layers = tuple(int(n) for n in layers)
    if not layers or any(n < 1 or n > N for n in layers):
        raise ValueError(f"layers={layers!r} is invalid; valid: a non-empty set of 1..{N}")

    e0 = 0.5 * M * V * V

    if atol is None:
        atol = np.empty(chain.size)
        atol[: N + 1] = rtol * POSITION_SCALE_M
        atol[N + 1 : 2 * N + 2] = rtol * max(V, 1e-3)
        if chain.damped:
            atol[-1] = rtol * (e0 if e0 > 0.0 else 1e-3)
    else:
        atol = np.asarray(atol, dtype=float)
        if not (atol.ndim == 0 or atol.shape == (chain.size,)) or not np.all(
                np.isfinite(atol) & (atol > 0)):
            raise ValueError(f"atol={atol!r} is invalid; valid: finite > 0, a scalar or "
                             f"an array of length {chain.size}")

    if t_eval is not None:
        t_eval = np.asarray(t_eval, dtype=float)
        if (t_eval.ndim != 1 or t_eval.size == 0 or not np.all(np.isfinite(t_eval))
                or t_eval[0] < 0.0 or t_eval[-1] > duration or np.any(np.diff(t_eval) < 0)):
            raise ValueError(f"t_eval is invalid; valid: a sorted 1-D array in [0, {duration}]")
    t_start = time.perf_counter()

    z0 = np.zeros(chain.size)
    z0[2 * N + 1] = -V

    idx = np.array([n - 1 for n in layers])
    peaks = _Peaks(chain, idx)
    accel_events = [lambda t, z, i=i: chain.accel(i, z) for i in idx]

    # First step: 1% of the shortest time scale, the Hertz time (mu^2 / (K_c^2 V))^(1/5) of the
    # impactor on one free layer, or the layer period sqrt(m / k). solve_ivp's own guess uses
    # only the initial slope, which here is zero for all but one component, and can be
    # large enough to overflow the cubic spring on the first trial step.
    mu = M * m / (M + m)
    t_hertz = (mu * mu / (K_c * K_c * V)) ** 0.2 if V > 0.0 else math.inf
    k_scale = k_lin if material == "linear" else b1
    first_step = 0.01 * min(t_hertz, math.sqrt(m / k_scale), duration)
    kwargs = {}
    if method in ("Radau", "BDF"):
        kwargs["jac"] = chain.jac
    elif method == "LSODA":
        kwargs["jac"] = lambda t, z: chain.jac(t, z).toarray()

    out_t, out_y = [], []
    nfev = 0

    def call(t0, t1, z, h0, contact_event, t_from):
        """One solve_ivp call on [t0, t1] from state z; the requested output times in
        (t_from, t1] (t_from < t0 only for the very first call, to include t = 0) are passed as
        t_eval, and t1 is appended as a sentinel that makes the end state available."""
        nonlocal nfev
        mon = _StepMonitor(chain, idx, e0)
        want = t_eval[(t_eval > t_from) & (t_eval <= t1)] if t_eval is not None else np.empty(0)
        te_call = want if (want.size and want[-1] == t1) else np.append(want, t1)
        events = [mon] + accel_events + ([contact_event] if contact_event else [])
        sol = solve_ivp(chain.rhs, (t0, t1), z, method=method, t_eval=te_call, events=events,
                        rtol=rtol, atol=atol, first_step=min(h0, t1 - t0), **kwargs)
        nfev += int(sol.nfev)
        if sol.status < 0:
            raise RuntimeError(f"solve_ivp ({method}, rtol={rtol}) failed at t={t0}: "
                               f"{sol.message}")
        return mon, sol, want.size

    def keep_outputs(sol, n_want, t_keep):
        ts = np.asarray(sol.t)[:n_want]
        if ts.size:
            ok = ts <= t_keep
            out_t.append(ts[ok])
            out_y.append(np.asarray(sol.y)[:, :n_want][:, ok])

    t0, z, h0, t_from = 0.0, z0, first_step, -1.0
    contact_changes = 0
    if not split_at_contact or V == 0.0:             # at V = 0 nothing ever moves
        mon, sol, n_want = call(0.0, duration, z0, first_step, None, -1.0)
        peaks.fold(mon, sol, duration)
        keep_outputs(sol, n_want, duration)
    else:
        # Integrate contact phase by contact phase. In each phase the contact is closed
        # (d > 0, awaiting opening: event direction -1) or open (d < 0, awaiting closing:
        # direction +1); within it [d]_+^{3/2} is smooth, and a terminal event on d = 0 ends the
        # phase. The phase at t = 0 is closed: d = 0 and d' = V > 0.
        def contact(t, y):                            # the overlap d = y_N - y_{N+1}
            return y[N - 1] - y[N]
        contact.terminal = True
        closed = True
        while True:
            contact.direction = -1.0 if closed else 1.0
            mon, sol, n_want = call(t0, duration, z, h0, contact, t_from)
            if sol.status == 0:                       # reached the end of the run
                peaks.fold(mon, sol, duration)
                keep_outputs(sol, n_want, duration)
                break
            t_e = float(sol.t_events[-1][0])
            (t_a, z_a), (t_b, _) = mon.last            # the step [t_a, t_b] crossed d = 0
            h_cross = t_b - t_a
            if redo_crossing_step and t_a < t_e:
                # Its stages sampled both sides of the kink; redo [t_a, t_e] so that none does.
                peaks.fold(mon, sol, t_a)
                keep_outputs(sol, n_want, t_a)
                mon, sol, n_want = call(t_a, t_e, z_a, t_e - t_a, None, t_a)
                z_e = np.asarray(sol.y)[:, -1]
            else:
                z_e = np.asarray(sol.y_events[-1][0])
            peaks.fold(mon, sol, t_e)
            keep_outputs(sol, n_want, t_e)
            contact_changes += 1
            if contact_changes > MAX_CONTACT_CHANGES:
                raise RuntimeError(f"more than {MAX_CONTACT_CHANGES} contact changes by "
                                   f"t={t_e}; the contact chatters")
            rate = z_e[2 * N] - z_e[2 * N + 1]         # d'(t_e)
            closed = (rate > 0.0) if rate != 0.0 else not closed
            t0, z, h0, t_from = t_e, z_e, h_cross, t_e
            if t0 >= duration:
                break
    wall_s = time.perf_counter() - t_start

    if t_eval is not None:
        t_all = np.concatenate(out_t) if out_t else np.empty(0)
        y_all = np.hstack(out_y) if out_y else np.empty((chain.size, 0))
    return ReferenceResult(
        ke_max=0.5 * m * peaks.vmax * peaks.vmax, t_at_max=peaks.tmax.copy(), layers=layers,
        energy_error=float(peaks.energy_error), nfev=nfev, wall_s=wall_s,
        rtol=max(rtol, MIN_RTOL), method=method,
        t=t_all if t_eval is not None else None, y=y_all if t_eval is not None else None,
        contact_changes=contact_changes, split_at_contact=bool(split_at_contact))


def reference_ke_ratio(mass, velocity, **kw) -> dict:
    """KE ratio = max KE_{N/2}(linear) / max KE_{N/2}(bistable) for one impact condition.

    Keyword arguments go to simulate_reference (not material, layers or t_eval)."""
    for key in ("material", "layers", "t_eval"):
        if key in kw:
            raise ValueError(f"{key} cannot be given to reference_ke_ratio; it runs both "
                             "materials and tracks layer n_layers // 2 only")
    lin = simulate_reference(mass, velocity, material="linear", **kw)
    bis = simulate_reference(mass, velocity, material="bistable", **kw)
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
