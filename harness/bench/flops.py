"""Floating-point operations of one DOP853 step of the chain, and this machine's rate on
comparable loops: how far the step is from what its arithmetic alone would cost
(``python -m harness bench --profile-step`` prints both).

Counted: multiplications, additions, divisions and square roots (abs and max are not
counted), per component of the state (ns = 2N + 4) for the stage sums, update and error
norm as dop853_stages.py computes them, and per spring for the right-hand side as
equations.rhs_into computes it for the bistable law.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit

from bistable_absorber import dop853_coefficients as tab

#: ns of the rate kernel (the N = 100 chain's state) and its stage-sum length (a long stage)
RATE_NS, RATE_TERMS = 204, 8


def stage_sum_flops_per_component() -> int:
    """Stages k_2..k_12: x + h (c_0 k_0 + ... ): m products, m - 1 sums, h and x: 2m + 1."""
    return sum(2 * np.count_nonzero(tab.A[s, :s]) + 1 for s in range(1, tab.N_STAGES))


def update_flops_per_component() -> int:
    """h sum_s b_s k_s + xc (2m + 1 for m = 8 terms), then TwoSum's 6 operations."""
    return 2 * np.count_nonzero(tab.B) + 1 + 6


def error_norm_flops_per_component() -> int:
    """e5 and e3 (2m - 1 each), sc (2), two divisions, two squares, two sums."""
    m5, m3 = np.count_nonzero(tab.E5), np.count_nonzero(tab.E3)
    return (2 * m5 - 1) + (2 * m3 - 1) + 2 + 2 + 2 + 2


def rhs_flops(n: int) -> int:
    """equations.rhs_into, bistable: springs 2..N 13 each (stretch 1, F_L 5, its rate 1,
    tension 2, dissipation 2, acceleration 2); spring 1 7 + 1; 1/m 1; contact 4 (overlap,
    K_c d sqrt(d)); the last two accelerations 4; D' and W' 2."""
    return 13 * (n - 1) + 19


def trial_step_flops(n: int, ns: int) -> dict:
    """Flops of one trial step by part (12 right-hand sides: k_2..k_13)."""
    return {"right-hand side (12)": tab.N_STAGES * rhs_flops(n),
            "stage sums": stage_sum_flops_per_component() * ns,
            "compensated update": update_flops_per_component() * ns,
            "error norm": error_norm_flops_per_component() * ns}


def rkn_position_terms() -> tuple[int, int]:
    """Stage-sum terms per position component: (this form, the Runge-Kutta-Nystrom form).

    For x'' = g(x) the same method in Nystrom form computes a stage's positions as
    y + c_s h v + h^2 sum_k (A^2)_sk g_k, so it needs the nonzeros of A^2 plus one term
    per stage where this form needs those of A (the velocities' sums are the same)."""
    a = tab.A[:tab.N_STAGES, :tab.N_STAGES]
    a2 = a @ a
    stages = range(1, tab.N_STAGES)
    this = sum(np.count_nonzero(a[s, :s]) for s in stages)
    nystrom = sum(np.count_nonzero(a2[s, :s]) + 1 for s in stages)
    return this, nystrom


def _rate_kernel(reps, K, y, h):
    """y += h (c_0 K_0 + ... + c_7 K_7), RATE_TERMS rows, in L1: a long stage sum."""
    for _ in range(reps):
        for j in range(y.size):
            y[j] += h * (0.11 * K[0, j] + 0.21 * K[1, j] + 0.31 * K[2, j] + 0.41 * K[3, j]
                         + 0.51 * K[4, j] + 0.61 * K[5, j] + 0.71 * K[6, j] + 0.81 * K[7, j])


#: as the core's kernels are compiled (no fastmath), and with fused multiply-adds allowed
_RATE_KERNELS = {"as the core (no fastmath)": njit(cache=True, error_model="numpy")(_rate_kernel)}


def _fma_kernel():
    # compiled on demand and not cached: a second cached copy of one function would share
    # its cache entry (numba keys the cache by the function, not by the flags)
    return njit(error_model="numpy", fastmath={"contract"})(_rate_kernel)


def flop_rate(reps: int = 20_000, repeats: int = 15) -> dict:
    """Sustained Gflop/s of the rate kernel, best of `repeats` timed loops, per compile mode."""
    K = np.random.default_rng(0).normal(size=(RATE_TERMS, RATE_NS))
    flops = reps * RATE_NS * (2 * RATE_TERMS + 1)
    rates = {}
    kernels = dict(_RATE_KERNELS, **{"fused multiply-adds (fastmath contract)": _fma_kernel()})
    for name, fn in kernels.items():
        y = np.zeros(RATE_NS)
        fn(1, K, y, 1e-9)
        best = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            fn(reps, K, y, 1e-9)
            best = min(best, time.perf_counter() - start)
        rates[name] = flops / best / 1e9
    return rates
