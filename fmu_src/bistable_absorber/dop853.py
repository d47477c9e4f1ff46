"""Adaptive DOP853 for the chain, compiled with numba, with dense output and peak tracking.

This is the explicit Runge-Kutta method of order 8 of Dormand & Prince with the 5th/3rd
order combined error estimate and the 7th-order dense output of Hairer's DOP853 (the same
algorithm and step-size control as ``scipy.integrate.DOP853``). Three things are added inside
the step loop, because they cannot be done well outside it:

* contact changes: K_c [d]_+^{3/2} has a kink at d = 0, and a step across it loses the
  method's order, so a step over which d changes sign is redone ending at the crossing;
* the continuous-time maximum of every tracked body's kinetic energy. On each accepted step
  a cubic Hermite interpolant of the velocity (from y' and y'' at both ends, free) says whether
  the step holds an interior extremum that could beat the running maximum; only then is the
  7th-order interpolant built and the peak refined on it (golden section);
* the energy balance E = kinetic + spring + contact + dissipated - work, compared with its
  initial value after every step (its largest relative departure is the run's energy error).

The integrator never steps past ``t_stop``; a target time inside the last step is served by
the dense output, so results do not depend on how often a caller asks for them.

All persistent integrator state lives in plain arrays, grouped for the compiled code in the
named tuples below (``Integrator``, ``Peaks``, ``Outputs``, and the scratch ``Workspace``;
the Butcher tableau is a module constant); ``simulation.ChainSimulation`` owns the arrays, so
they can be copied, saved and restored exactly. One step of ``advance``:

    step-size control   (in advance) _trial_step, _error_norm, _next_step_size until the
                        error is < 1; a step over which the contact changed is redone ending
                        at the crossing (_contact_cut)
    _accept_step        x_old <- x <- x_new, f <- k_13, clock and counters
    _update_energy      energy-balance error of the new state
    _track_peaks        continuous-time KE maxima over the step (_refine_peaks on candidates)
    _record_outputs     dense output at requested times inside the step
"""
import math
from collections import namedtuple

import numpy as np
from numba import njit

from . import dop853_coefficients as _c
from .equations import conserved_energy, energy_balance_error, rhs, rhs_into
from .layout import impactor_body, overlap, top_layer_body, velocity_offset

# The Butcher tableau, as contiguous arrays: constants, frozen into the compiled code.
A = np.ascontiguousarray(_c.A)
B = np.ascontiguousarray(_c.B)
E3 = np.ascontiguousarray(_c.E3)
E5 = np.ascontiguousarray(_c.E5)
D = np.ascontiguousarray(_c.D)
N_STAGES = _c.N_STAGES
N_STAGES_EXTENDED = _c.N_STAGES_EXTENDED
INTERPOLATOR_POWER = _c.INTERPOLATOR_POWER

SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 10.0
ERROR_EXPONENT = -1.0 / 8.0

# Layout of the scalar vector sv.
SV_T, SV_H_NEXT, SV_T_OLD, SV_T_STOP, SV_RTOL, SV_NFEV, SV_NACC, SV_NREJ, SV_E0, \
    SV_EERR_MAX, SV_DENSE_OK, SV_H_LAST, SV_MAX_STEPS, SV_EERR_LAST, SV_NCROSS = range(15)
N_SV = 15

# Status codes returned by advance().
REACHED_TARGET = 0
REACHED_STOP = 1
STEP_TOO_SMALL = -1
TOO_MANY_STEPS = -2
NOT_FINITE = -3

# How the pieces are compiled, so that splitting the step loop costs nothing measurable. A
# numba function holds a reference to each array it is passed (an atomic increment and
# decrement per array and call, ~10 ns), unless numba's reference-count pruning proves them
# unneeded, which it does in a function that calls no other compiled function and inlines
# none with array arguments inside a loop. So the step-size control loop lives in advance()
# (its arguments are held once per call), and the pieces it calls once per step are leaves or
# call only leaves (_combine, equations.rhs_into: the stages go into the rows of K, no array
# view per stage); only small scalar helpers are inlined (_inline). Measured: the split costs
# < 1 % against the former single loop (and its ~25 positional arguments).
_jit = njit(cache=True)
_inline = njit(cache=True, inline="always")

# A step's interior peak is refined when its Hermite estimate comes within this fraction
# of the running maximum (the Hermite estimate is accurate to far better than this).
_CANDIDATE_MARGIN = 1e-2

#: The integrator's persistent arrays (length ns = 2N + 4 unless said): the state x at t, the
#: low-order part xc of x that double rounding lost, x_old at the start of the last step,
#: f = dx/dt at t, the stages K (N_STAGES_EXTENDED x ns), the dense-output coefficients F
#: (INTERPOLATOR_POWER x ns) of the last step, the absolute tolerances atol and the scalars sv
#: (SV_* indices).
Integrator = namedtuple("Integrator", "x xc x_old f K F atol sv")
#: KE maxima of the bodies lo <= b < hi (0-based; layer n is b = n - 1, the impactor b = N):
#: running maximum and its time, both as they were before the last step, and the bodies'
#: masses (layout.StateLayout.masses).
Peaks = namedtuple("Peaks", "ke_max t_at_max ke_max_prev t_at_max_prev masses lo hi")
#: States at the ascending times t_out are written to y_out[k] as steps pass them; pos[0] is
#: the next k.
Outputs = namedtuple("Outputs", "t_out y_out pos")
#: Scratch arrays of one advance() call: the trial step's solution x_new, its compensation
#: xc_new and derivative f_new, a stage argument xs, and two accumulators.
Workspace = namedtuple("Workspace", "x_new xc_new f_new xs acc acc3")


@_jit
def initial_step(x, f, atol, rtol, p, n, t_span):
    """Hairer's starting step (ODE I, Sec. II.4), as in scipy.integrate._ivp.common."""
    ns = x.size
    d0 = 0.0
    d1 = 0.0
    for j in range(ns):
        sc = atol[j] + abs(x[j]) * rtol
        d0 += (x[j] / sc) ** 2
        d1 += (f[j] / sc) ** 2
    d0 = math.sqrt(d0 / ns)
    d1 = math.sqrt(d1 / ns)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, t_span)
    x1 = x + h0 * f
    f1 = np.empty_like(x)
    rhs(x1, p, n, f1)
    d2 = 0.0
    for j in range(ns):
        sc = atol[j] + abs(x[j]) * rtol
        d2 += ((f1[j] - f[j]) / sc) ** 2
    d2 = math.sqrt(d2 / ns) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
    return min(100.0 * h0, h1, t_span)


@_jit
def _combine(A, s, K, x, h, out, acc):
    """out = x + h * sum_{k<s} A[s, k] K[k] (zero coefficients skipped)."""
    ns = x.size
    for j in range(ns):
        acc[j] = 0.0
    for k in range(s):
        c = A[s, k]
        if c != 0.0:
            for j in range(ns):
                acc[j] += c * K[k, j]
    for j in range(ns):
        out[j] = x[j] + h * acc[j]


@_jit
def _combine_compensated(coef, K, s, x, xc, h, out, xc_out, acc):
    """out + xc_out = (x + xc) + h * sum_{k<s} coef[k] K[k], the sum carried in two parts.

    The state update adds increments far smaller than the state; rounding each sum to double
    loses their low bits every step, and over ~10^5 steps that round-off, not the tolerance,
    sets the precision floor (measured: rtol below 1e-15 stopped converging). Compensated
    summation (Kahan, with Knuth's TwoSum so that no ordering of |x| and |dx| is assumed) keeps
    the lost part in xc and adds it back in the next step."""
    ns = x.size
    for j in range(ns):
        acc[j] = 0.0
    for k in range(s):
        c = coef[k]
        if c != 0.0:
            for j in range(ns):
                acc[j] += c * K[k, j]
    for j in range(ns):
        dx = h * acc[j] + xc[j]
        sj = x[j] + dx
        bj = sj - x[j]
        out[j] = sj
        xc_out[j] = (x[j] - (sj - bj)) + (dx - bj)


@_jit
def dense_coefficients(x, x_old, f, K, F, h, p, n, xs, acc):
    """Build the 7th-order interpolant of the step [x_old -> x] (h, stages K, derivative f at
    its end) into F, with its 3 extra stages k_14..k_16 into K (xs, acc: scratch):

        F_0 = dx,  F_1 = h k_1 - dx,  F_2 = 2 dx - h (f + k_1),  F_{3+i} = h sum_k D_ik k_k,

    dx = x - x_old (Hairer's contd8; scipy's Dop853DenseOutput)."""
    ns = x.size
    for s in range(N_STAGES + 1, N_STAGES_EXTENDED):
        _combine(A, s, K, x_old, h, xs, acc)
        rhs_into(xs, p, n, K, s)
    for j in range(ns):
        dx = x[j] - x_old[j]
        F[0, j] = dx
        F[1, j] = h * K[0, j] - dx
        F[2, j] = 2.0 * dx - h * (f[j] + K[0, j])
    for i in range(INTERPOLATOR_POWER - 3):
        for j in range(ns):
            acc[j] = 0.0
        for k in range(N_STAGES_EXTENDED):
            c = D[i, k]
            if c != 0.0:
                for j in range(ns):
                    acc[j] += c * K[k, j]
        for j in range(ns):
            F[3 + i, j] = h * acc[j]


@_inline
def dense_value(F, x_old, j, theta):
    """Component j of the interpolant at theta = (t - t_old)/h in [0, 1]."""
    y = 0.0
    for i in range(INTERPOLATOR_POWER - 1, -1, -1):
        y += F[i, j]
        if (INTERPOLATOR_POWER - 1 - i) % 2 == 0:
            y *= theta
        else:
            y *= 1.0 - theta
    return y + x_old[j]


@_jit
def interval_peak(F, x_old, j, theta_hi):
    """Max of |component j| of the interpolant on [0, theta_hi]: returns (value, theta)."""
    n_grid = 16
    best = -1.0
    best_theta = 0.0
    for k in range(n_grid + 1):
        th = theta_hi * k / n_grid
        v = abs(dense_value(F, x_old, j, th))
        if v > best:
            best = v
            best_theta = th
    # golden-section refinement in the grid cell around the best sample
    lo = max(0.0, best_theta - theta_hi / n_grid)
    hi = min(theta_hi, best_theta + theta_hi / n_grid)
    g = 0.6180339887498949
    c = hi - g * (hi - lo)
    d = lo + g * (hi - lo)
    fc = abs(dense_value(F, x_old, j, c))
    fd = abs(dense_value(F, x_old, j, d))
    for _ in range(40):
        if fc > fd:
            hi = d
            d = c
            fd = fc
            c = hi - g * (hi - lo)
            fc = abs(dense_value(F, x_old, j, c))
        else:
            lo = c
            c = d
            fc = fd
            d = lo + g * (hi - lo)
            fd = abs(dense_value(F, x_old, j, d))
    if fc > best:
        best, best_theta = fc, c
    if fd > best:
        best, best_theta = fd, d
    return best, best_theta


@_jit
def _contact_root(F, x_start, n):
    """theta in (0, 1) where the interpolated overlap y_N - y_{N+1} changes sign (bisection)."""
    lo = 0.0
    hi = 1.0
    g_lo = overlap(x_start, n)
    top, imp = top_layer_body(n), impactor_body(n)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        g = dense_value(F, x_start, top, mid) - dense_value(F, x_start, imp, mid)
        if (g > 0.0) == (g_lo > 0.0):
            lo = mid
            g_lo = g
        else:
            hi = mid
    return hi


@_inline
def _hermite_interior_peak(v0, v1, a0h, a1h):
    """Largest |H(theta)| at interior extrema of the cubic Hermite velocity interpolant.

    a0h, a1h are h times the accelerations at the ends. Returns -1 if there is no interior
    extremum (then |v| is largest at an end of the step)."""
    qa = 6.0 * v0 + 3.0 * a0h - 6.0 * v1 + 3.0 * a1h
    qb = -6.0 * v0 - 4.0 * a0h + 6.0 * v1 - 2.0 * a1h
    qc = a0h
    r1 = -1.0
    r2 = -1.0
    if abs(qa) < 1e-300:
        if qb != 0.0:
            r1 = -qc / qb
    else:
        disc = qb * qb - 4.0 * qa * qc
        if disc >= 0.0:
            sq = math.sqrt(disc)
            r1 = (-qb - sq) / (2.0 * qa)
            r2 = (-qb + sq) / (2.0 * qa)
    best = -1.0
    for th in (r1, r2):
        if 0.0 < th < 1.0:
            h00 = (1.0 + 2.0 * th) * (1.0 - th) ** 2
            h10 = th * (1.0 - th) ** 2
            h01 = th * th * (3.0 - 2.0 * th)
            h11 = th * th * (th - 1.0)
            val = abs(h00 * v0 + h10 * a0h + h01 * v1 + h11 * a1h)
            if val > best:
                best = val
    return best


@_jit
def _ensure_dense(ig, p, n, ws):
    """Build the 7th-order interpolant of the last accepted step into ig.F, once per step."""
    sv = ig.sv
    if sv[SV_DENSE_OK] == 0.0:
        dense_coefficients(ig.x, ig.x_old, ig.f, ig.K, ig.F, sv[SV_H_LAST], p, n, ws.xs, ws.acc)
        sv[SV_NFEV] += N_STAGES_EXTENDED - N_STAGES - 1
        sv[SV_DENSE_OK] = 1.0


@_jit
def _trial_step(ig, h, p, n, ws):
    """One DOP853 step of size h from x (Hairer's dop853 core, scipy's rk_step):

        k_1 = f,  k_s = f(x + h sum_{i<s} a_si k_i)  (s = 2..12),
        x_new = x + h sum_s b_s k_s  (compensated: see _combine_compensated),
        k_13 = f(x_new)  (first same as last: the next step's k_1).

    Stage sums run with the stage index outside and the component inside (contiguous,
    vectorisable loops), the tableau's zeros skipped."""
    x, xc, f, K = ig.x, ig.xc, ig.f, ig.K
    x_new, xc_new, xs, acc = ws.x_new, ws.xc_new, ws.xs, ws.acc
    for j in range(x.size):
        K[0, j] = f[j]
    for s in range(1, N_STAGES):
        _combine(A, s, K, x, h, xs, acc)
        rhs_into(xs, p, n, K, s)
    _combine_compensated(B, K, N_STAGES, x, xc, h, x_new, xc_new, acc)
    rhs_into(x_new, p, n, K, N_STAGES)


@_jit
def _error_norm(ig, h, ws):
    """DOP853's combined error estimate of the trial step (scipy's _estimate_error_norm):

        e5 = sum_k E5_k k_k,  e3 = sum_k E3_k k_k,  sc_j = atol_j + rtol max(|x_j|, |x_new_j|),
        s5 = sum_j (e5_j / sc_j)^2,  s3 = sum_j (e3_j / sc_j)^2,
        err = h s5 / sqrt((s5 + 0.01 s3) ns)   (0 if s5 = s3 = 0).

    The step is acceptable when err < 1."""
    K, x, atol = ig.K, ig.x, ig.atol
    rtol = ig.sv[SV_RTOL]
    x_new, acc, acc3 = ws.x_new, ws.acc, ws.acc3
    ns = x.size
    for j in range(ns):
        acc[j] = 0.0
        acc3[j] = 0.0
    for k in range(N_STAGES + 1):
        c5 = E5[k]
        c3 = E3[k]
        if c5 != 0.0 or c3 != 0.0:
            for j in range(ns):
                acc[j] += c5 * K[k, j]
                acc3[j] += c3 * K[k, j]
    err5 = 0.0
    err3 = 0.0
    for j in range(ns):
        sc = atol[j] + rtol * max(abs(x[j]), abs(x_new[j]))
        err5 += (acc[j] / sc) ** 2
        err3 += (acc3[j] / sc) ** 2
    err = 0.0
    if err5 != 0.0 or err3 != 0.0:
        err = h * err5 / math.sqrt((err5 + 0.01 * err3) * ns)
    return err


@_inline
def _next_step_size(h_abs, h, err, rejected, clipped):
    """The step size to try after an accepted step of size h (h_abs before clipping at
    t_stop) with error err < 1: h_abs f, f = min(MAX_FACTOR, SAFETY err^(-1/8)) (MAX_FACTOR
    for err = 0), f <= 1 after a rejection; at most h f if the step was clipped."""
    if err == 0.0:
        factor = MAX_FACTOR
    else:
        factor = min(MAX_FACTOR, SAFETY * err ** ERROR_EXPONENT)
    if rejected:
        factor = min(1.0, factor)
    return min(h_abs, h * factor) if clipped else h_abs * factor


@_inline
def _min_step(t):
    """The smallest step allowed at t: 10 ulp of t."""
    return 10.0 * abs(np.nextafter(t, np.inf) - t)


@_jit
def _contact_cut(t, h, ig, p, n, ws):
    """Where a step [t, t + h] over which the contact changed should end instead (or -1).

    The contact force K_c [d]_+^{3/2} has a kink at d = 0: a step across it loses the method's
    order. The sign change of d = y_N - y_{N+1} is located on the step's 7th-order
    interpolant (built into ig.F), theta* h, and returned when it is a usable step
    (> 1e-6 h and > the smallest step); otherwise -1 (the step is kept)."""
    x, K, f_new = ig.x, ig.K, ws.f_new
    for j in range(x.size):
        f_new[j] = K[N_STAGES, j]
    dense_coefficients(ws.x_new, x, f_new, K, ig.F, h, p, n, ws.xs, ws.acc)
    ig.sv[SV_NFEV] += N_STAGES_EXTENDED - N_STAGES - 1
    th = _contact_root(ig.F, x, n)
    h_cut = -1.0
    if th * h > 1e-6 * h and th * h > _min_step(t):
        h_cut = th * h
    return h_cut


@_jit
def _accept_step(ig, ws, t, t_new, h):
    """Move to the accepted step's end: x_old <- x, x <- x_new (xc <- xc_new), f <- k_13; the
    clock, the counters and the dense-output flag follow. False if the new x is not finite."""
    x, xc, x_old, f, K, sv = ig.x, ig.xc, ig.x_old, ig.f, ig.K, ig.sv
    x_new, xc_new = ws.x_new, ws.xc_new
    for j in range(x.size):
        x_old[j] = x[j]
        x[j] = x_new[j]
        xc[j] = xc_new[j]
        f[j] = K[N_STAGES, j]
    sv[SV_T_OLD] = t
    sv[SV_T] = t_new
    sv[SV_H_LAST] = h
    sv[SV_NACC] += 1
    sv[SV_DENSE_OK] = 0.0
    finite = True
    for j in range(x.size):
        finite = finite and math.isfinite(x[j])
    return finite


@_jit
def _update_energy(ig, p, n):
    """Energy-balance error |E(x) - E_0| / E_0 of the new state (E = kinetic + spring + contact
    + dissipated - work; E_0 = 0: in J) into sv[SV_EERR_LAST], its running maximum into
    sv[SV_EERR_MAX]. False if it is not finite (overflowed energies: no "0 error")."""
    sv = ig.sv
    e_err = energy_balance_error(conserved_energy(ig.x, p, n), sv[SV_E0])
    finite = math.isfinite(e_err)
    if finite:
        sv[SV_EERR_LAST] = e_err
        if e_err > sv[SV_EERR_MAX]:
            sv[SV_EERR_MAX] = e_err
    return finite


@_inline
def _peak_candidate(v0, v1, a0h, a1h, mass, ke_max):
    """Whether the cubic Hermite interpolant of a velocity over a step (v0, v1 and h times
    the accelerations at its ends) has an interior extremum whose KE comes within
    _CANDIDATE_MARGIN of the running maximum ke_max: then the 7th-order interpolant is worth
    building (_refine_peaks)."""
    peak = _hermite_interior_peak(v0, v1, a0h, a1h)
    return peak >= 0.0 and 0.5 * mass * peak * peak >= (1.0 - _CANDIDATE_MARGIN) * ke_max


@_jit
def _track_peaks(ig, n, pk, t_new, h):
    """Continuous-time KE maxima, KE_b = m_b v_b^2 / 2, of the tracked bodies, first part:
    the maxima before the step are kept in *_prev, the KE at the step's end counts. Returns
    how many bodies may peak inside the step (_peak_candidate), for _refine_peaks."""
    x, x_old, f, K = ig.x, ig.x_old, ig.f, ig.K
    ke_max, t_at_max, masses = pk.ke_max, pk.t_at_max, pk.masses
    ke_max_prev, t_at_max_prev = pk.ke_max_prev, pk.t_at_max_prev
    nv = velocity_offset(n)
    n_candidates = 0
    for b in range(pk.lo, pk.hi):
        ke_max_prev[b] = ke_max[b]
        t_at_max_prev[b] = t_at_max[b]
        mass = masses[b]
        j = nv + b
        v1 = x[j]
        ke1 = 0.5 * mass * v1 * v1
        if ke1 > ke_max[b]:
            ke_max[b] = ke1
            t_at_max[b] = t_new
        if _peak_candidate(x_old[j], v1, h * K[0, j], h * f[j], mass, ke_max[b]):
            n_candidates += 1
    return n_candidates


@_jit
def _refine_peaks(ig, p, n, ws, pk, t, h):
    """Continuous-time KE maxima, second part: for each candidate body, max |v_b| on the
    step's 7th-order interpolant (built once, _ensure_dense), refined by interval_peak."""
    x, x_old, f, K = ig.x, ig.x_old, ig.f, ig.K
    ke_max, t_at_max, masses = pk.ke_max, pk.t_at_max, pk.masses
    nv = velocity_offset(n)
    for b in range(pk.lo, pk.hi):
        mass = masses[b]
        j = nv + b
        if _peak_candidate(x_old[j], x[j], h * K[0, j], h * f[j], mass, ke_max[b]):
            _ensure_dense(ig, p, n, ws)
            vpk, th = interval_peak(ig.F, x_old, j, 1.0)
            kepk = 0.5 * mass * vpk * vpk
            if kepk > ke_max[b]:
                ke_max[b] = kepk
                t_at_max[b] = t + th * h


@_jit
def _record_outputs(ig, p, n, ws, out, t, t_new, h):
    """Write the interpolated state at every requested time t_out[k] <= t_new (from
    out.pos[0] on) into y_out[k]: x(t + theta h) on the step's 7th-order interpolant."""
    t_out, y_out = out.t_out, out.y_out
    k = out.pos[0]
    while k < t_out.size and t_out[k] <= t_new:
        _ensure_dense(ig, p, n, ws)
        th = (t_out[k] - t) / h
        for jj in range(ig.x.size):
            y_out[k, jj] = dense_value(ig.F, ig.x_old, jj, th)
        k += 1
    out.pos[0] = k


@_jit
def _workspace(ns):
    """Scratch arrays for one advance() call (Workspace)."""
    return Workspace(np.empty(ns), np.empty(ns), np.empty(ns), np.empty(ns), np.empty(ns),
                     np.empty(ns))


@_jit
def advance(t_target, ig_fields, p, n, pk_fields, out_fields):
    """Step from sv[SV_T] until t_target (or t_stop) is reached; see the module docstring.

    The fields, in order, of ig: the Integrator arrays; pk: the Peaks tracked; out: the
    Outputs requested, as the named tuples or as plain tuples (numba dispatches plain
    tuples several microseconds faster, which matters for an FMU's communication steps);
    p, n: the chain (equations.parameter_vector, N). Returns a status code (REACHED_TARGET,
    REACHED_STOP or a negative failure code).

    Step-size control (the loop here, so that the pieces it calls are leaves): a rejected
    step (err >= 1) is retried with h max(MIN_FACTOR, SAFETY err^(-1/8)), one with a
    non-finite error with MIN_FACTOR h; an accepted one sets the next step's size (no larger
    than the step if it was clipped at t_stop). A step over which the contact changed is
    redone ending at the crossing (_contact_cut), keeping that suggestion."""
    ig, pk, out = Integrator(*ig_fields), Peaks(*pk_fields), Outputs(*out_fields)
    sv, x = ig.sv, ig.x
    t_out, out_pos = out.t_out, out.pos
    t_stop = sv[SV_T_STOP]
    ws = _workspace(x.size)
    x_new = ws.x_new
    while sv[SV_T] < t_target and sv[SV_T] < t_stop:
        if sv[SV_NACC] + sv[SV_NREJ] >= sv[SV_MAX_STEPS]:
            return TOO_MANY_STEPS
        t = sv[SV_T]
        h_abs = sv[SV_H_NEXT]
        min_step = _min_step(t)
        rejected = truncated = False
        while True:
            if h_abs < min_step:
                return STEP_TOO_SMALL
            if not math.isfinite(h_abs):
                return NOT_FINITE
            if sv[SV_NACC] + sv[SV_NREJ] >= sv[SV_MAX_STEPS]:
                return TOO_MANY_STEPS  # rejections count too: no endless retry loop
            t_new = min(t + h_abs, t_stop)
            h = t_new - t
            _trial_step(ig, h, p, n, ws)
            sv[SV_NFEV] += N_STAGES
            err = _error_norm(ig, h, ws)
            if err < 1.0:
                if truncated:
                    break  # keep the untruncated attempt's step-size suggestion
                sv[SV_H_NEXT] = _next_step_size(h_abs, h, err, rejected, t + h_abs > t_stop)
                if overlap(x, n) * overlap(x_new, n) >= 0.0:
                    break
                h_cut = _contact_cut(t, h, ig, p, n, ws)
                if h_cut < 0.0:
                    break
                h_abs, truncated = h_cut, True
                sv[SV_NCROSS] += 1
                continue
            h_abs = h * (MIN_FACTOR if not math.isfinite(err)
                         else max(MIN_FACTOR, SAFETY * err ** ERROR_EXPONENT))
            rejected = True
            sv[SV_NREJ] += 1
        if not (_accept_step(ig, ws, t, t_new, h) and _update_energy(ig, p, n)):
            return NOT_FINITE
        if _track_peaks(ig, n, pk, t_new, h) > 0:
            _refine_peaks(ig, p, n, ws, pk, t, h)
        if out_pos[0] < t_out.size and t_out[out_pos[0]] <= t_new:
            _record_outputs(ig, p, n, ws, out, t, t_new, h)
    if sv[SV_T] >= t_stop:
        return REACHED_STOP
    return REACHED_TARGET


@_jit
def interpolate(t_query, ig_fields, p, n, out):
    """State at t_query in [t_old, t] (the last step) into out; builds F if needed (ig_fields:
    the Integrator's fields, as a named or a plain tuple, as for advance)."""
    ig = Integrator(*ig_fields)
    sv, x = ig.sv, ig.x
    if t_query >= sv[SV_T] or sv[SV_NACC] == 0:
        for j in range(x.size):
            out[j] = x[j]
    else:
        if sv[SV_DENSE_OK] == 0.0:
            _ensure_dense(ig, p, n, _workspace(x.size))
        th = (t_query - sv[SV_T_OLD]) / sv[SV_H_LAST]
        for j in range(x.size):
            out[j] = dense_value(ig.F, ig.x_old, j, th)


@_jit
def ensure_dense(ig_fields, p, n):
    """Build the 7th-order interpolant of the last step into F, unless it exists (ig_fields
    as for interpolate)."""
    ig = Integrator(*ig_fields)
    if ig.sv[SV_DENSE_OK] == 0.0:
        _ensure_dense(ig, p, n, _workspace(ig.x.size))
