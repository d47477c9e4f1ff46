"""Adaptive DOP853 for the chain, compiled with numba, with dense output and peak tracking.

This is the explicit Runge-Kutta method of order 8 of Dormand & Prince with the 5th/3rd
order combined error estimate and the 7th-order dense output of Hairer's DOP853 (the same
algorithm and step-size control as ``scipy.integrate.DOP853``). Two things are added inside
the step loop, because they cannot be done well outside it:

* the continuous-time maximum of every tracked body's kinetic energy. On each accepted step
  a cubic Hermite interpolant of the velocity (from y' and y'' at both ends, free) says whether
  the step holds an interior extremum that could beat the running maximum; only then is the
  7th-order interpolant built and the peak refined on it (golden section);
* the energy balance E = kinetic + spring + contact + dissipated, compared with its initial
  value after every step (its largest relative departure is the run's energy error).

The integrator never steps past ``t_stop``; a target time inside the last step is served by
the dense output, so results do not depend on how often a caller asks for them.

All persistent integrator state lives in plain arrays (see ``IntegratorState`` in
``simulation.py``), so it can be copied, saved and restored exactly.
"""
import math

import numpy as np
from numba import njit

from . import dop853_coefficients as _c
from .equations import P_M, P_MIMP, energy_terms, rhs

# The Butcher tableau, as contiguous arrays (passed to the compiled code as arguments).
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

# A step's interior peak is refined when its Hermite estimate comes within this fraction
# of the running maximum (the Hermite estimate is accurate to far better than this).
_CANDIDATE_MARGIN = 1e-2


@njit(cache=True)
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


@njit(cache=True, inline="always")
def _combine(coef, K, s, x, h, out, acc):
    """out = x + h * sum_{k<s} coef[k] K[k] (zero coefficients skipped)."""
    ns = x.size
    for j in range(ns):
        acc[j] = 0.0
    for k in range(s):
        c = coef[k]
        if c != 0.0:
            for j in range(ns):
                acc[j] += c * K[k, j]
    for j in range(ns):
        out[j] = x[j] + h * acc[j]


@njit(cache=True)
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


@njit(cache=True)
def dense_coefficients(x, x_old, f, K, F, h, p, n, A, D):
    """Build the 7th-order interpolant of the last step [x_old -> x] into F (3 extra stages)."""
    ns = x.size
    xs = np.empty(ns)
    acc = np.empty(ns)
    for s in range(N_STAGES + 1, N_STAGES_EXTENDED):
        _combine(A[s], K, s, x_old, h, xs, acc)
        rhs(xs, p, n, K[s])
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


@njit(cache=True, inline="always")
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


@njit(cache=True)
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


@njit(cache=True)
def _contact_root(F, x_start, n):
    """theta in (0, 1) where the interpolated overlap y_N - y_{N+1} changes sign (bisection)."""
    lo = 0.0
    hi = 1.0
    g_lo = x_start[n - 1] - x_start[n]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        g = dense_value(F, x_start, n - 1, mid) - dense_value(F, x_start, n, mid)
        if (g > 0.0) == (g_lo > 0.0):
            lo = mid
            g_lo = g
        else:
            hi = mid
    return hi


@njit(cache=True, inline="always")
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


@njit(cache=True)
def advance(t_target, x, xc, x_old, f, K, F, atol, p, n, sv, A, B, E3, E5, D,
            ke_max, t_at_max, ke_max_prev, t_at_max_prev, track_lo, track_hi,
            t_out, y_out, out_pos):
    """Step from sv[SV_T] until t_target (or t_stop) is reached; see the module docstring.

    Bodies track_lo <= b < track_hi (0-based; layer n is b = n-1, the impactor b = N) have
    their KE maximum tracked in ke_max / t_at_max (running, over completed steps);
    ke_max_prev holds the maximum before the last step. States at the times t_out[k]
    (ascending) are written to y_out[k] as the steps pass them; out_pos[0] is the next k.
    Returns a status code (REACHED_TARGET, REACHED_STOP or a negative failure code).
    """
    ns = x.size
    nv = n + 1
    rtol = sv[SV_RTOL]
    t_stop = sv[SV_T_STOP]
    e0 = sv[SV_E0]
    e_scale = e0 if e0 > 0.0 else 1.0
    x_new = np.empty(ns)
    xc_new = np.empty(ns)
    xs = np.empty(ns)
    acc = np.empty(ns)
    acc3 = np.empty(ns)
    while sv[SV_T] < t_target and sv[SV_T] < t_stop:
        if sv[SV_NACC] + sv[SV_NREJ] >= sv[SV_MAX_STEPS]:
            return TOO_MANY_STEPS
        t = sv[SV_T]
        h_abs = sv[SV_H_NEXT]
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        rejected = False
        truncated = False
        while True:
            if h_abs < min_step:
                return STEP_TOO_SMALL
            if not math.isfinite(h_abs):
                return NOT_FINITE
            if sv[SV_NACC] + sv[SV_NREJ] >= sv[SV_MAX_STEPS]:
                return TOO_MANY_STEPS  # rejections count too: no endless retry loop
            t_new = t + h_abs
            clipped = t_new > t_stop
            if clipped:
                t_new = t_stop
            h = t_new - t
            # --- one DOP853 step: stages K[0..11], solution, FSAL stage K[12]
            for j in range(ns):
                K[0, j] = f[j]
            # Stage sums with the stage index outside and the component inside: contiguous,
            # vectorisable loops, and the tableau's zeros skipped (same sums, same order).
            for s in range(1, N_STAGES):
                _combine(A[s], K, s, x, h, xs, acc)
                rhs(xs, p, n, K[s])
            _combine_compensated(B, K, N_STAGES, x, xc, h, x_new, xc_new, acc)
            rhs(x_new, p, n, K[N_STAGES])
            sv[SV_NFEV] += N_STAGES
            # --- error norm (5th and 3rd order estimates combined, as in DOP853)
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
            if err5 == 0.0 and err3 == 0.0:
                err = 0.0
            else:
                err = h * err5 / math.sqrt((err5 + 0.01 * err3) * ns)
            if not math.isfinite(err):
                h_abs = h * MIN_FACTOR
                rejected = True
                sv[SV_NREJ] += 1
                continue
            if err < 1.0:
                if err == 0.0:
                    factor = MAX_FACTOR
                else:
                    factor = min(MAX_FACTOR, SAFETY * err ** ERROR_EXPONENT)
                if rejected:
                    factor = min(1.0, factor)
                if truncated:
                    break  # keep the step-size suggestion of the untruncated attempt
                sv[SV_H_NEXT] = min(h_abs, h * factor) if clipped else h_abs * factor
                # The contact force K_c [d]_+^{3/2} has a kink at d = 0: a step across it
                # loses the method's order. End the step at the crossing instead.
                d0 = x[n - 1] - x[n]
                d1 = x_new[n - 1] - x_new[n]
                if d0 * d1 < 0.0:
                    dense_coefficients(x_new, x, K[N_STAGES], K, F, h, p, n, A, D)
                    sv[SV_NFEV] += N_STAGES_EXTENDED - N_STAGES - 1
                    th = _contact_root(F, x, n)
                    if th * h > 1e-6 * h and th * h > min_step:
                        h_abs = th * h
                        truncated = True
                        sv[SV_NCROSS] += 1
                        continue
                break
            h_abs = h * max(MIN_FACTOR, SAFETY * err ** ERROR_EXPONENT)
            rejected = True
            sv[SV_NREJ] += 1
        # --- accept the step
        for j in range(ns):
            x_old[j] = x[j]
            x[j] = x_new[j]
            xc[j] = xc_new[j]
            f[j] = K[N_STAGES, j]
        sv[SV_T_OLD] = t
        sv[SV_T] = t_new
        sv[SV_H_LAST] = h
        sv[SV_NACC] += 1
        sv[SV_DENSE_OK] = 0.0
        for j in range(ns):
            if not math.isfinite(x[j]):
                return NOT_FINITE
        # --- energy balance
        ek, es, ec, ed, ew = energy_terms(x, p, n)
        e_err = abs(ek + es + ec + ed - ew - e0) / e_scale
        if not math.isfinite(e_err):
            return NOT_FINITE  # overflowed energies: no "0 error" (NaN compares False below)
        sv[SV_EERR_LAST] = e_err
        if e_err > sv[SV_EERR_MAX]:
            sv[SV_EERR_MAX] = e_err
        # --- continuous-time KE maxima of the tracked bodies
        for b in range(track_lo, track_hi):
            ke_max_prev[b] = ke_max[b]
            t_at_max_prev[b] = t_at_max[b]
            mass = p[P_MIMP] if b == n else p[P_M]
            j = nv + b
            v1 = x[j]
            ke1 = 0.5 * mass * v1 * v1
            if ke1 > ke_max[b]:
                ke_max[b] = ke1
                t_at_max[b] = t_new
            peak = _hermite_interior_peak(x_old[j], v1, h * K[0, j], h * f[j])
            if peak >= 0.0 and 0.5 * mass * peak * peak >= (1.0 - _CANDIDATE_MARGIN) * ke_max[b]:
                if sv[SV_DENSE_OK] == 0.0:
                    dense_coefficients(x, x_old, f, K, F, h, p, n, A, D)
                    sv[SV_NFEV] += N_STAGES_EXTENDED - N_STAGES - 1
                    sv[SV_DENSE_OK] = 1.0
                vpk, th = interval_peak(F, x_old, j, 1.0)
                kepk = 0.5 * mass * vpk * vpk
                if kepk > ke_max[b]:
                    ke_max[b] = kepk
                    t_at_max[b] = t + th * h
        # --- requested output times inside this step
        k = out_pos[0]
        while k < t_out.size and t_out[k] <= t_new:
            if sv[SV_DENSE_OK] == 0.0:
                dense_coefficients(x, x_old, f, K, F, h, p, n, A, D)
                sv[SV_NFEV] += N_STAGES_EXTENDED - N_STAGES - 1
                sv[SV_DENSE_OK] = 1.0
            th = (t_out[k] - t) / h
            for jj in range(ns):
                y_out[k, jj] = dense_value(F, x_old, jj, th)
            k += 1
        out_pos[0] = k
    if sv[SV_T] >= t_stop:
        return REACHED_STOP
    return REACHED_TARGET


@njit(cache=True)
def interpolate(t_query, x, x_old, f, K, F, p, n, sv, A, D, out):
    """State at t_query in [t_old, t] (the last step) into out; builds F if needed."""
    t = sv[SV_T]
    if t_query >= t or sv[SV_NACC] == 0:
        for j in range(x.size):
            out[j] = x[j]
        return
    if sv[SV_DENSE_OK] == 0.0:
        dense_coefficients(x, x_old, f, K, F, sv[SV_H_LAST], p, n, A, D)
        sv[SV_NFEV] += N_STAGES_EXTENDED - N_STAGES - 1
        sv[SV_DENSE_OK] = 1.0
    th = (t_query - sv[SV_T_OLD]) / sv[SV_H_LAST]
    for j in range(x.size):
        out[j] = dense_value(F, x_old, j, th)
