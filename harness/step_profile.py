"""Where one DOP853 step of the core goes, part by part (``python -m harness bench --profile-step``).

A run of the nominal impact (bistable, rtol 1e-12, the mid layer tracked, as in a sweep) is
stopped a third of the way through; from that state each part of the step is called R times
in a compiled loop and timed (best of a few repeats), so each row is the cost of that part
alone with its data in L1. The whole step is timed the same way (``advance`` over the rest of
the run, per accepted step, rejections and contact cuts included) and must be close to the
sum of its parts. The parts are the integrator's own functions (dop853.py), not copies.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit

from bistable_absorber import UNDAMPED
from bistable_absorber import dop853 as dp
from bistable_absorber.equations import rhs_into
from bistable_absorber.layout import overlap
from bistable_absorber.simulation import ChainSimulation

#: calls per timed loop, and timed loops per part (the best is kept)
CALLS, REPEATS = 20_000, 5


@njit(cache=True)
def _loop_rhs(reps, x, p, n, K):
    for _ in range(reps):
        for s in range(1, dp.N_STAGES + 1):
            rhs_into(x, p, n, K, s)


@njit(cache=True)
def _loop_stage_sums(reps, x, K, h, xs, acc):
    for _ in range(reps):
        for s in range(1, dp.N_STAGES):
            dp._combine(dp.A, s, K, x, h, xs, acc)


@njit(cache=True)
def _loop_update(reps, x, xc, K, h, x_new, xc_new, acc):
    for _ in range(reps):
        dp._combine_compensated(dp.B, K, dp.N_STAGES, x, xc, h, x_new, xc_new, acc)


@njit(cache=True)
def _loop_error_norm(reps, ig, h, ws):
    e = 0.0
    for _ in range(reps):
        e += dp._error_norm(ig, h, ws)
    return e


@njit(cache=True)
def _loop_energy(reps, ig, p, n):
    for _ in range(reps):
        dp._update_energy(ig, p, n)


@njit(cache=True)
def _loop_peaks(reps, ig, n, pk, t, h):
    c = 0
    for _ in range(reps):
        c += dp._track_peaks(ig, n, pk, t, h)
    return c


@njit(cache=True)
def _loop_contact(reps, x, x_new, n):
    c = 0
    for _ in range(reps):
        if overlap(x, n) * overlap(x_new, n) < 0.0:
            c += 1
    return c


@njit(cache=True)
def _loop_accept(reps, ig, ws, t, h):
    for _ in range(reps):
        dp._accept_step(ig, ws, t, t + h, h)


def _best(fn, *args, calls=CALLS) -> float:
    fn(1, *args)  # compile / load outside the timing
    best = float("inf")
    for _ in range(REPEATS):
        start = time.perf_counter()
        fn(calls, *args)
        best = min(best, time.perf_counter() - start)
    return best / calls


def _snapshot(rtol=1e-12, fraction=1 / 3):
    p = UNDAMPED
    sim = ChainSimulation(p, "bistable", p.M0_kg, p.V0_m_per_s, rtol=rtol, track="mid")
    sim.advance_to(fraction * sim.t_stop)
    return sim


def _whole_step(rtol=1e-12, fraction=1 / 3) -> tuple[float, int]:
    """Seconds per accepted step of advance() from the snapshot to t_stop (best of REPEATS)."""
    best, steps = float("inf"), 0
    for _ in range(REPEATS):
        sim = _snapshot(rtol, fraction)
        n0 = sim.stats["n_accepted"]
        start = time.perf_counter()
        sim.run()
        wall = time.perf_counter() - start
        steps = sim.stats["n_accepted"] - n0
        best = min(best, wall / steps)
    return best, steps


def profile_step(log=print) -> dict:
    """Seconds per call of each part of one accepted step (see the module docstring)."""
    sim = _snapshot()
    n, pv = sim.n, sim.parameter_vector
    ig = dp.Integrator(*sim._integrator())
    pk = dp.Peaks(sim.ke_max, sim.t_at_max, sim.ke_max_prev, sim.t_at_max_prev, sim._masses,
                  sim._lo, sim._hi)
    ns = ig.x.size
    ws = dp.Workspace(*(np.zeros(ns) for _ in dp.Workspace._fields))
    h = sim.next_step_size
    dp._trial_step(ig, h, pv, n, ws)  # real stages and a real trial solution in K, ws
    x, K = ig.x.copy(), ig.K.copy()
    parts = {
        "stage sums (11 stages)": _best(_loop_stage_sums, x, K, h, ws.xs, ws.acc),
        "right-hand side (12 calls)": _best(_loop_rhs, x, pv, n, K.copy()),
        "compensated update (B sum + TwoSum)": _best(_loop_update, x, ig.xc, K, h,
                                                     ws.x_new.copy(), ws.xc_new.copy(), ws.acc),
        "error norm (E5, E3 sums + norm)": _best(_loop_error_norm, ig, h, ws),
        "energy meter": _best(_loop_energy, ig, pv, n),
        "peak check (mid layer)": _best(_loop_peaks, ig, n, pk, sim.t, h),
        "contact check": _best(_loop_contact, x, ws.x_new, n),
    }
    ig2 = dp.Integrator(*(a.copy() if isinstance(a, np.ndarray) else a for a in ig))
    parts["accept (copies, counters)"] = _best(_loop_accept, ig2, ws, sim.t, h)
    whole, steps = _whole_step()
    res = {"state_size": ns, "n_layers": n, "parts_s": parts, "sum_of_parts_s": sum(parts.values()),
           "whole_step_s": whole, "steps_timed": steps}
    if log:
        log(format_profile(res))
    return res


def format_profile(res: dict) -> str:
    whole = res["whole_step_s"]
    lines = [f"One accepted DOP853 step, N = {res['n_layers']} (state {res['state_size']}), "
             "nominal impact, bistable, rtol 1e-12", "",
             "| part | us per step | share of the step |", "|---|---|---|"]
    for name, s in res["parts_s"].items():
        lines.append(f"| {name} | {s * 1e6:.3f} | {s / whole:.0%} |")
    lines.append(f"| sum of the parts | {res['sum_of_parts_s'] * 1e6:.3f} | "
                 f"{res['sum_of_parts_s'] / whole:.0%} |")
    lines.append(f"| whole step (advance, {res['steps_timed']} steps, rejections and contact "
                 f"cuts included) | {whole * 1e6:.3f} | 100% |")
    return "\n".join(lines)
