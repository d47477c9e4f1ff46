"""DOP853's 7th-order dense output: the interpolant of a step, its values, the largest |value|
of a component over part of a step, and where the contact overlap changes sign inside one.

The interpolant of a step [x_old -> x] of size h (Hairer's contd8; scipy's Dop853DenseOutput):

    x(t_old + theta h) = x_old + F_0 + theta' (F_1 + theta (F_2 + theta' (F_3 + ...))),

theta' = 1 - theta, the factors alternating, with F_0 = dx, F_1 = h k_1 - dx,
F_2 = 2 dx - h (f + k_1), F_{3+i} = h sum_k D_ik k_k (three extra stages k_14..k_16), dx =
x - x_old.
"""
from .dop853_stages import dense_sums, extended_stages
from .dop853_state import (INTERPOLATOR_POWER, N_STAGES, N_STAGES_EXTENDED, SV_DENSE_OK,
                           SV_H_LAST, SV_NFEV, inline, jit)
from .layout import impactor_body, overlap, top_layer_body


@jit
def dense_coefficients(x, x_old, f, K, F, h, p, n, xs):
    """Build the interpolant of the step [x_old -> x] (h, stages K, derivative f at its end)
    into F, with its 3 extra stages k_14..k_16 into K (xs: scratch)."""
    extended_stages(x_old, K, h, p, n, xs)
    for j in range(x.size):
        dx = x[j] - x_old[j]
        F[0, j] = dx
        F[1, j] = h * K[0, j] - dx
        F[2, j] = 2.0 * dx - h * (f[j] + K[0, j])
    dense_sums(K, h, F)


@jit
def build_dense(ig, p, n, xs):
    """Build the interpolant of the last accepted step into ig.F, once per step."""
    sv = ig.sv
    if sv[SV_DENSE_OK] == 0.0:
        dense_coefficients(ig.x, ig.x_old, ig.f, ig.K, ig.F, sv[SV_H_LAST], p, n, xs)
        sv[SV_NFEV] += N_STAGES_EXTENDED - N_STAGES - 1
        sv[SV_DENSE_OK] = 1.0


@inline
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


@jit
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


@jit
def contact_root(F, x_start, n):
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
