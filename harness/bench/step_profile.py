"""Where one DOP853 step of the core goes, part by part (``python -m harness bench --profile-step``).

A run of the nominal impact (bistable, rtol 1e-12, the mid layer tracked, as in a sweep) is
stopped a third of the way through; from that state each part of the step is called CALLS
times in a compiled loop and timed (best of REPEATS loops), so each row is the cost of that
part alone with its data in L1; the stage sums are the stages' time less that of their
right-hand sides. The whole step is ``advance`` over the rest of the run, per accepted step
(rejections, contact cuts and dense output included); the parts done once per trial step
count 1 + rejections/accepted times in it, and their sum must come close to it. The parts are
the integrator's own functions (dop853*.py), not copies. The flops and the machine's flop
rate: harness/bench/flops.py.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit

from bistable_absorber import UNDAMPED
from bistable_absorber import dop853 as dp
from bistable_absorber.dop853_monitors import track_peaks, update_energy
from bistable_absorber.dop853_stages import error_norm, stage_argument, update
from bistable_absorber.equations import rhs_into
from bistable_absorber.layout import overlap
from bistable_absorber.simulation import ChainSimulation

#: calls per timed loop, and timed loops per part (the best is kept)
CALLS, REPEATS = 2_000, 25


@njit(cache=True)
def _loop_rhs(reps, x, p, n, K):
    for _ in range(reps):
        for s in range(1, dp.N_STAGES + 1):
            rhs_into(x, p, n, K, s)


@njit(cache=True)
def _loop_stages(reps, x, K, h, p, n, xs):
    for _ in range(reps):
        for s in range(1, dp.N_STAGES):
            stage_argument(s, x, K, h, xs)
            rhs_into(xs, p, n, K, s)


@njit(cache=True)
def _loop_update(reps, x, xc, K, h, x_new, xc_new):
    for _ in range(reps):
        update(x, xc, K, h, x_new, xc_new)


@njit(cache=True)
def _loop_error_norm(reps, x, x_new, K, h, atol, rtol, q5, q3):
    e = 0.0
    for _ in range(reps):
        e += error_norm(x, x_new, K, h, atol, rtol, q5, q3)
    return e


@njit(cache=True)
def _loop_energy(reps, ig, p, n):
    for _ in range(reps):
        update_energy(ig, p, n)


@njit(cache=True)
def _loop_peaks(reps, ig, n, pk, t, h):
    c = 0
    for _ in range(reps):
        c += track_peaks(ig, n, pk, t, h)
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


def _whole_step(rtol=1e-12, fraction=1 / 3) -> dict:
    """Seconds per accepted step of advance() from the snapshot to t_stop (best of REPEATS),
    and the run's trial steps and extra right-hand sides (dense output) per accepted step."""
    best = float("inf")
    for _ in range(REPEATS):
        sim = _snapshot(rtol, fraction)
        s0 = sim.stats
        start = time.perf_counter()
        sim.run()
        wall = time.perf_counter() - start
        s1 = sim.stats
        steps = s1["n_accepted"] - s0["n_accepted"]
        trials = steps + s1["n_rejected"] - s0["n_rejected"]
        best = min(best, wall / steps)
    extra = (s1["nfev"] - s0["nfev"] - dp.N_STAGES * trials) / steps
    return {"s": best, "steps": steps, "trials_per_step": trials / steps,
            "extra_rhs_per_step": extra}


#: the parts done once per trial step (the rest once per accepted step)
TRIAL_PARTS = ("stage sums", "right-hand side", "compensated update", "error norm")


def profile_step(log=print) -> dict:
    """Seconds per call of each part of one step, the whole step, its flops and this
    machine's flop rate (see the module docstring and harness/bench/flops.py)."""
    from . import flops
    sim = _snapshot()
    n, pv = sim.n, sim.parameter_vector
    ig = dp.Integrator(*sim._integrator())
    pk = dp.Peaks(sim.ke_max, sim.t_at_max, sim.ke_max_prev, sim.t_at_max_prev, sim._masses,
                  sim._lo, sim._hi)
    ns, rtol = ig.x.size, sim.rtol
    h = sim.next_step_size
    ws = dp.Workspace(*(np.zeros(ns) for _ in dp.Workspace._fields))
    # real stages and a real trial solution in K and ws
    dp._trial_step(ig.x, ig.xc, ig.f, ig.K, ig.atol, rtol, h, pv, n, ws.x_new, ws.xc_new, ws.xs,
                   ws.q5, ws.q3)
    x, K = ig.x.copy(), ig.K.copy()
    rhs_s = _best(_loop_rhs, x, pv, n, K.copy())
    parts = {
        "stage sums": _best(_loop_stages, x, K.copy(), h, pv, n, ws.xs) - rhs_s * 11 / 12,
        "right-hand side": rhs_s,
        "compensated update": _best(_loop_update, x, ig.xc, K, h, ws.x_new.copy(),
                                    ws.xc_new.copy()),
        "error norm": _best(_loop_error_norm, x, ws.x_new, K, h, ig.atol, rtol, ws.q5, ws.q3),
        "energy meter": _best(_loop_energy, ig, pv, n),
        "peak check": _best(_loop_peaks, ig, n, pk, sim.t, h),
        "contact check": _best(_loop_contact, x, ws.x_new, n),
    }
    ig2 = dp.Integrator(*(a.copy() if isinstance(a, np.ndarray) else a for a in ig))
    parts["accept"] = _best(_loop_accept, ig2, ws, sim.t, h)
    whole = _whole_step()
    per_step = {k: v * (whole["trials_per_step"] if k in TRIAL_PARTS else 1.0)
                for k, v in parts.items()}
    trial_flops = flops.trial_step_flops(n, ns)
    step_flops = (sum(trial_flops.values()) * whole["trials_per_step"]
                  + whole["extra_rhs_per_step"] * flops.rhs_flops(n))
    rates = flops.flop_rate()
    this, nystrom = flops.rkn_position_terms()
    res = {"state_size": ns, "n_layers": n, "parts_per_call_s": parts,
           "parts_per_step_s": per_step, "sum_of_parts_s": sum(per_step.values()),
           "whole_step_s": whole["s"], "steps_timed": whole["steps"],
           "trials_per_step": whole["trials_per_step"],
           "extra_rhs_per_step": whole["extra_rhs_per_step"],
           "trial_step_flops": trial_flops, "flops_per_step": step_flops,
           "gflops": rates, "flop_bound_s": {k: step_flops / (r * 1e9) for k, r in rates.items()},
           "rkn_position_terms": {"this form": this, "Nystrom form": nystrom}}
    if log:
        log(format_profile(res))
    return res


_PART_TEXT = {
    "stage sums": "stage sums, 11 stages (stages k_2..k_12 less their 11 right-hand sides)",
    "right-hand side": "right-hand side, 12 calls",
    "compensated update": "compensated update (B sum + TwoSum)",
    "error norm": "error norm (E5, E3 sums + norm)",
    "energy meter": "energy meter (conserved_energy of the new state)",
    "peak check": "peak check (Hermite test of the mid layer)",
    "contact check": "contact check (sign of the overlap)",
    "accept": "accept (copies, finiteness, counters)",
}


def format_profile(res: dict) -> str:
    whole, tps = res["whole_step_s"], res["trials_per_step"]
    lines = [f"One accepted DOP853 step, N = {res['n_layers']} (state {res['state_size']}), "
             "nominal impact, bistable, rtol 1e-12, from t = T_s/3 on "
             f"({res['steps_timed']} steps, {tps:.3f} trial steps and "
             f"{res['extra_rhs_per_step']:.3f} dense-output right-hand sides per step)", "",
             "| part | us per call | us per accepted step | share |", "|---|---|---|---|"]
    for name, s in res["parts_per_call_s"].items():
        ps = res["parts_per_step_s"][name]
        lines.append(f"| {_PART_TEXT[name]} | {s * 1e6:.3f} | {ps * 1e6:.3f} | {ps / whole:.0%} |")
    lines.append(f"| sum of the parts | | {res['sum_of_parts_s'] * 1e6:.3f} | "
                 f"{res['sum_of_parts_s'] / whole:.0%} |")
    lines.append(f"| whole step (advance: rejections, contact cuts, dense output included) | "
                 f"| {whole * 1e6:.3f} | 100% |")
    fl = res["trial_step_flops"]
    lines += ["", "Flops per trial step: " + ", ".join(f"{k} {v}" for k, v in fl.items())
              + f"; per accepted step {res['flops_per_step']:.0f} (x {tps:.3f} trials, plus "
              "the dense output's right-hand sides)"]
    for name, rate in res["gflops"].items():
        bound = res["flop_bound_s"][name]
        lines.append(f"Rate of an L1-resident 8-term stage sum, {name}: {rate:.2f} Gflop/s; "
                     f"the step's flops at that rate: {bound * 1e6:.3f} us, the step is "
                     f"{whole / bound:.2f}x that")
    rkn = res["rkn_position_terms"]
    lines.append(f"Stage-sum terms per position component: {rkn['this form']} (this form), "
                 f"{rkn['Nystrom form']} (Runge-Kutta-Nystrom form, A^2 + c h v)")
    return "\n".join(lines)
