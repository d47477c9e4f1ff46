"""Speed against error: work-precision diagrams (``python -m harness bench --out DIR``).

For three impact conditions (nominal; worst (10^-1, 10^0.75) undamped; damped (10^-0.25,
10^0.25)) every solver runs both materials over a range of tolerances. Each run's relative
error of max KE at layer N/2, and each pair's error of the KE ratio, is measured against a
high-precision value: the core at rtol 1e-14, whose own uncertainty is taken as its distance
to the core at 1e-13 (printed; where it is large the cell is chaotic and no solver can get
below it in double precision).

Solvers: the core's compiled DOP853; the FMU through fmpy at one communication step per run
and at 100 and 1000 steps; scipy.integrate.solve_ivp (RK45, DOP853, Radau, LSODA) on the
independent reference right-hand side (numpy); solve_ivp(DOP853) on the core's compiled
(numba) right-hand side; the public peers on the same (harness/bench/peers.py: CyRK's
nbsolve_ivp DOP853 and numbalsoda's dop853), each where it is installed (the `peers` extra;
left out with a note where not). The table gives, at equal error (1e-3, 1e-5 and 1e-6 in the KE ratio),
each solver's wall time per pair relative to the core's, interpolated along its curve, and
each solver's seconds per accepted step and per right-hand side (where the solver says how
many it took).

``--baseline DIR`` also times another checkout's core (e.g. the core before a change:
``git worktree add /tmp/before 50df1de``) in a child process, in the same session, at the same
tolerances: the before/after ratio side by side. ``--profile-step`` instead profiles one core
step part by part (harness/bench/step_profile.py) and measures the flop rate
(harness/bench/flops.py); ``--profile-fmu`` times each FMI call of a run against the core's run
(harness/bench/fmu_profile.py).
"""
from __future__ import annotations

import importlib.util
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

from bistable_absorber.scene import run_scene

from .baseline import BaselineCore
from .peers import (CYRK_RTOLS, NUMBALSODA_RTOLS, T_EVAL_POINTS, cyrk_dop853,
                    numbalsoda_dop853)
from .conditions import CONDITIONS, condition

CORE_RTOLS = [1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12, 1e-13]
FMU_RTOLS = [1e-6, 1e-8, 1e-10, 1e-11, 1e-12]
FMU_STEPS = [1, 100, 1000]
SCIPY_RTOLS = {"RK45": [1e-4, 1e-6, 1e-8], "DOP853": [1e-6, 1e-8, 1e-10, 1e-12],
               "Radau": [1e-4, 1e-6, 1e-8], "LSODA": [1e-4, 1e-6, 1e-8, 1e-10]}
COMPILED_RTOLS = [1e-6, 1e-8, 1e-10, 1e-12, 1e-13]
REFERENCE_RTOL = 1e-14
#: runs shorter than REPEAT_BELOW_S are timed REPEATS times and the best time kept
REPEATS, REPEAT_BELOW_S = 9, 0.2
#: KE-ratio errors at which times are compared (1e-5: issue 5's "converged pair")
TARGET_ERRORS = (1e-3, 1e-5, 1e-6)
MATERIALS = ("bistable", "linear")


def _core(M, V, eta, p, material, rtol):
    """(max KE at N/2, wall s, accepted steps, right-hand sides) of one core run; every
    solver below returns the same (None where it does not say)."""
    r = run_scene(M, V, material, eta_Ns_per_m=eta, rtol=rtol, params=p)
    return r.ke_mid_max_J, r.wall_s, r.stats["n_accepted"], r.stats["nfev"]


def _reference_rhs(M, V, eta, p, material, rtol, method):
    from ..reference.scipy_reference import simulate_reference
    r = simulate_reference(M, V, material=material, eta=eta, n_layers=p.n_layers, b1=p.b1_N_per_m,
                           b2=p.b2_N_per_m2, b3=p.b3_N_per_m3, k_lin=p.k_lin_N_per_m, m=p.m_kg,
                           K_c=p.K_c_N_per_m1p5, rtol=rtol, method=method)
    return float(r.ke_max[0]), r.wall_s, None, r.nfev


def _compiled_rhs_dop853(M, V, eta, p, material, rtol):
    """solve_ivp(DOP853) on the core's numba right-hand side; max KE at N/2 by events."""
    from scipy.integrate import solve_ivp

    from bistable_absorber.equations import parameter_vector, rhs, state_size
    n = p.n_layers
    pv = parameter_vector(p, M, material)
    ns = state_size(n)
    out = np.empty(ns)
    x0 = np.zeros(ns)
    x0[2 * n + 1] = -V
    j = n + 1 + n // 2 - 1

    def f(t, y):
        rhs(y, pv, n, out)
        return out.copy()

    def accel(t, y):
        rhs(y, pv, n, out)
        return out[j]

    atol = np.empty(ns)
    atol[: n + 1] = rtol * abs(p.u2_m)
    atol[n + 1:] = rtol * max(V, 1e-3 * p.V0_m_per_s)
    f(0.0, x0)  # compile outside the timing
    start = time.perf_counter()
    sol = solve_ivp(f, (0.0, p.T_s_s), x0, method="DOP853", rtol=rtol, atol=atol, events=accel)
    wall = time.perf_counter() - start
    vmax = max(np.max(np.abs(sol.y[j])), np.max(np.abs(sol.y_events[0][:, j])) if sol.y_events[0].size else 0.0)
    return 0.5 * p.m_kg * vmax ** 2, wall, sol.t.size - 1, int(sol.nfev)


#: The public peers (harness/bench/peers.py): (module, the extra that installs it, row label,
#: run, rtols); a row is left out with a note where its module is not installed.
PEERS = (
    ("CyRK", "peers", "CyRK nbsolve_ivp DOP853, numba rhs, max at accepted steps", cyrk_dop853,
     CYRK_RTOLS),
    ("numbalsoda", "peers-source",
     f"numbalsoda dop853, numba cfunc rhs, max at {T_EVAL_POINTS:,} t_eval points",
     numbalsoda_dop853, NUMBALSODA_RTOLS),
)


def _fmu_runner(path):
    """The FMU's run at some communication steps. Its step and right-hand-side counts are the
    core's at the same tolerance (the same integrator, whose steps do not depend on the
    communication steps: dense output serves them), from one untimed core run."""
    from ..hosts.fmu_backend import AbsorberFMU
    fmu = AbsorberFMU(path, instance_name="bench")
    counts = {}

    def run(M, V, eta, p, material, rtol, steps):
        start = time.perf_counter()
        res = fmu.run(M, V, material, eta=eta, rtol=rtol, step_size=p.T_s_s / steps)
        wall = time.perf_counter() - start
        key = (M, V, eta, material, rtol)
        if key not in counts:
            counts[key] = _core(M, V, eta, p, material, rtol)[2:]
        return (res["KE_mid_max"], wall) + counts[key]
    return run


def _solvers(M, V, eta, p, fmu_run, scipy_rtols, baseline) -> dict:
    """label -> [(rtol, run(material)), ...] for one condition."""
    solvers = {"core DOP853 (numba)": [(r, lambda mat, r=r: _core(M, V, eta, p, mat, r))
                                       for r in CORE_RTOLS]}
    if baseline is not None:
        solvers[baseline.label] = [(r, lambda mat, r=r: baseline(M, V, eta, p, mat, r))
                                   for r in CORE_RTOLS]
    for steps in FMU_STEPS:
        solvers[f"FMU via fmpy, {steps} comm. step{'s' if steps > 1 else ''}"] = [
            (r, lambda mat, r=r, s=steps: fmu_run(M, V, eta, p, mat, r, s)) for r in FMU_RTOLS]
    for module, extra, label, fn, rtols in PEERS:
        if importlib.util.find_spec(module) is None:
            print(f"note: {module} is not installed (pip install '.[{extra}]'; "
                  f"harness/bench/peers.py says what it needs): its row is left out")
            continue
        solvers[label] = [(r, lambda mat, r=r, fn=fn: fn(M, V, eta, p, mat, r)) for r in rtols]
    solvers["solve_ivp DOP853, numba rhs"] = [
        (r, lambda mat, r=r: _compiled_rhs_dop853(M, V, eta, p, mat, r)) for r in COMPILED_RTOLS]
    for method, rtols in scipy_rtols.items():
        solvers[f"solve_ivp {method}, numpy rhs"] = [
            (r, lambda mat, r=r, m=method: _reference_rhs(M, V, eta, p, mat, r, m)) for r in rtols]
    return solvers


def _sum_or_none(a, b):
    return None if a is None or b is None else a + b


def _measure(label, rtol, fn, ref, ratio_ref, log) -> dict:
    """One row: both materials at one tolerance, errors against the reference, wall times
    (short runs: best of REPEATS, for the timer's noise), steps and right-hand sides."""
    vals, walls, steps, nfev = {}, {}, {}, {}
    for mat in MATERIALS:
        try:
            vals[mat], walls[mat], steps[mat], nfev[mat] = fn(mat)
            for _ in range(REPEATS - 1):
                if walls[mat] > REPEAT_BELOW_S:
                    break
                walls[mat] = min(walls[mat], fn(mat)[1])
        except Exception as exc:  # a failed solver run is recorded, the rest go on
            vals[mat], walls[mat], steps[mat], nfev[mat] = float("nan"), float("nan"), None, None
            log(f"  {label} rtol {rtol:g} {mat}: failed: {exc}")
    ratio = vals["linear"] / vals["bistable"]
    row = {"rtol": rtol,
           "err_bistable": abs(vals["bistable"] - ref["bistable"]) / ref["bistable"],
           "err_linear": abs(vals["linear"] - ref["linear"]) / ref["linear"],
           "err_ratio": abs(ratio - ratio_ref) / ratio_ref,
           "wall_bistable": walls["bistable"], "wall_linear": walls["linear"],
           "wall_pair": walls["bistable"] + walls["linear"],
           "steps_pair": _sum_or_none(steps["bistable"], steps["linear"]),
           "nfev_pair": _sum_or_none(nfev["bistable"], nfev["linear"])}
    row["s_per_step"] = row["wall_pair"] / row["steps_pair"] if row["steps_pair"] else None
    row["s_per_rhs"] = row["wall_pair"] / row["nfev_pair"] if row["nfev_pair"] else None
    log(f"  {label:38s} rtol {rtol:7.0e}: ratio err {row['err_ratio']:.1e}, "
        f"pair {row['wall_pair'] * 1e3:9.1f} ms"
        + (f", {row['s_per_step'] * 1e6:.2f} us/step" if row["s_per_step"] else ""))
    return row


def run_bench(out_dir, conditions=tuple(CONDITIONS), fmu_path=None, quick=False, log=print,
              baseline=None) -> dict:
    """Measure all solvers at all conditions; write bench.json and the plots into out_dir.
    baseline: a checkout whose core is timed beside this one (BaselineCore)."""
    base = BaselineCore(baseline) if baseline else None  # a bad checkout fails before the build
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if fmu_path is None:
        from ..fmu.build import build
        fmu_path = build(out / "BistableAbsorber_sweep.fmu", outputs=())
    fmu_run = _fmu_runner(fmu_path)
    scipy_rtols = {k: v[:2] for k, v in SCIPY_RTOLS.items()} if quick else SCIPY_RTOLS
    results = {"machine": machine(), "reference_rtol": REFERENCE_RTOL, "conditions": {},
               "baseline": str(baseline) if baseline else None}
    _core(*condition("nominal"), "bistable", 1e-6)  # load compiled code outside the timing
    fmu_run(*condition("nominal"), "bistable", 1e-6, 1)  # and the FMU's (its own copy)
    if base is not None:
        base(*condition("nominal"), "bistable", 1e-6)  # and the baseline's
    try:
        for name in conditions:
            M, V, eta, p = condition(name)
            ref = {mat: _core(M, V, eta, p, mat, REFERENCE_RTOL)[0] for mat in MATERIALS}
            ref_13 = {mat: _core(M, V, eta, p, mat, 1e-13)[0] for mat in MATERIALS}
            unc = {mat: abs(ref[mat] - ref_13[mat]) / ref[mat] for mat in MATERIALS}
            ratio_ref = ref["linear"] / ref["bistable"]
            ratio_unc = abs(ratio_ref - ref_13["linear"] / ref_13["bistable"]) / ratio_ref
            log(f"[{name}] reference (core, rtol {REFERENCE_RTOL:g}): KE ratio {ratio_ref:.7g} "
                f"(uncertainty {ratio_unc:.1e} = distance to rtol 1e-13)")
            cond = {"mass_ratio": CONDITIONS[name][0], "velocity_ratio": CONDITIONS[name][1],
                    "eta": eta, "reference": {"ke_mid_max": ref, "ke_ratio": ratio_ref,
                                              "uncertainty_ke": unc,
                                              "uncertainty_ratio": ratio_unc}, "solvers": {}}
            for label, runs in _solvers(M, V, eta, p, fmu_run, scipy_rtols, base).items():
                cond["solvers"][label] = [_measure(label, rtol, fn, ref, ratio_ref, log)
                                          for rtol, fn in runs]
            results["conditions"][name] = cond
    finally:
        if base is not None:
            base.close()
    results["speed_ratios"] = speed_ratios(results)
    (out / "bench.json").write_text(json.dumps(results, indent=1))
    from .plot import plot
    plot(results, out)
    return results


def machine() -> dict:
    import os
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform()}


def time_at_error(rows, target, key="err_ratio"):
    """Wall time per pair at a given error, interpolated log-log along a solver's curve.

    Returns None when the solver never reaches that error."""
    pts = sorted((r[key], r["wall_pair"]) for r in rows if math.isfinite(r[key]) and r[key] > 0)
    reached = [w for e, w in pts if e <= target]
    if not reached:
        return None
    # the cheapest run at or below the target, refined by interpolation to the next looser one
    best = None
    for (e1, w1), (e2, w2) in zip(pts, pts[1:]):
        if e1 <= target <= e2 and e2 > e1:
            f = (math.log(target) - math.log(e1)) / (math.log(e2) - math.log(e1))
            w = math.exp(math.log(w1) + f * (math.log(w2) - math.log(w1)))
            best = w if best is None else min(best, w)
    return min(min(reached), best) if best is not None else min(reached)


def speed_ratios(results) -> dict:
    """For each condition and target error: each solver's time / the core's time."""
    table = {}
    for name, cond in results["conditions"].items():
        floor = cond["reference"]["uncertainty_ratio"]
        table[name] = {}
        for target in TARGET_ERRORS:
            if target < 10 * floor:
                table[name][f"{target:g}"] = {"note": f"below 10x the reference uncertainty {floor:.1e}"}
                continue
            core_t = time_at_error(cond["solvers"]["core DOP853 (numba)"], target)
            row = {}
            for label, rows in cond["solvers"].items():
                t = time_at_error(rows, target)
                row[label] = {"wall_pair_s": t, "ratio_to_core": None if (t is None or core_t is None) else t / core_t}
            table[name][f"{target:g}"] = row
    return table


def format_table(results) -> str:
    lines = [f"Machine: {results['machine']['cpu']}, {results['machine']['cores']} cores, "
             f"Python {results['machine']['python']}", ""]
    for name, by_target in results["speed_ratios"].items():
        for target, row in by_target.items():
            lines.append(f"### {name}, KE-ratio error {target}")
            if "note" in row:
                lines.append(f"not measurable: {row['note']}")
                lines.append("")
                continue
            lines.append("| solver | wall per pair [ms] | time / core |")
            lines.append("|---|---|---|")
            for label, v in row.items():
                t = "not reached" if v["wall_pair_s"] is None else f"{v['wall_pair_s'] * 1e3:.1f}"
                r = "" if v["ratio_to_core"] is None else f"{v['ratio_to_core']:.2f}"
                lines.append(f"| {label} | {t} | {r} |")
            fmu = row.get("FMU via fmpy, 1 comm. step", {}).get("wall_pair_s")
            ivp = row.get("solve_ivp DOP853, numba rhs", {}).get("wall_pair_s")
            if fmu and ivp:
                lines.append("")
                lines.append(f"solve_ivp DOP853 (numba rhs) / FMU (1 comm. step): {ivp / fmu:.1f}x")
            lines.append("")
        lines += per_step_table(name, results["conditions"][name]) + [""]
    return "\n".join(lines)


def _median(values):
    values = sorted(v for v in values if v is not None and math.isfinite(v))
    return values[len(values) // 2] if values else None


def per_step_table(name, cond) -> list[str]:
    """Each solver's seconds per accepted step and per right-hand side (median over its
    tolerances; both materials together), where it reports its step and evaluation counts."""
    lines = [f"### {name}: cost per accepted step and per right-hand side (median over the "
             "tolerances)", "| solver | us per accepted step | us per right-hand side |",
             "|---|---|---|"]
    for label, rows in cond["solvers"].items():
        st, rh = (_median(r.get(k) for r in rows) for k in ("s_per_step", "s_per_rhs"))
        lines.append(f"| {label} | {'-' if st is None else f'{st * 1e6:.2f}'} | "
                     f"{'-' if rh is None else f'{rh * 1e6:.3f}'} |")
    return lines
