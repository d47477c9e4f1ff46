"""What one run through the FMU costs beyond the core's (``python -m harness bench --profile-fmu``).

A run through fmpy is fmi2SetupExperiment, the parameters (fmi2SetInteger, fmi2SetReal),
fmi2Enter/ExitInitializationMode (the slave builds its ChainSimulation), one fmi2DoStep to
the end (the integration), fmi2GetReal of two outputs and fmi2Reset (pythonfmu makes a new
slave instance: its variables registered again). Each call is timed on its own over REPEATS
runs of one short impact (the median is kept), beside the core's run of the same impact
(ChainSimulation built and run, the median of as many): the FMU's fixed cost per run is the
difference of the two totals. Timed for the sweep's FMU (no per-layer outputs, what the
sweeps and ``bench`` drive) and the default one (the per-layer KE outputs: ~130 variables),
both built into the output folder from this checkout; with ``--baseline DIR`` also the same two
built by that checkout's build_fmu.py, hosted in this process beside them (each FMU bundles
its own core), the runs of all of them alternated so that they share the machine's state.
"""
from __future__ import annotations

import statistics
import time
from pathlib import Path

from bistable_absorber.simulation import ChainSimulation

from .conditions import condition

#: runs timed per FMU (the median of each call is kept), after WARMUP untimed ones
REPEATS, WARMUP = 60, 5
#: the impact timed: the bench's worst undamped cell, linear control, rtol 1e-10 (a ~3 ms run,
#: so that the fixed cost shows)
CONDITION, MATERIAL, RTOL = "worst_undamped", "linear", 1e-10
CALLS = ("setup and initialise", "fmi2DoStep (the integration)", "fmi2GetReal (2 outputs)",
         "fmi2Reset (a new slave)")


def _fmu_calls(fmu, M, V, eta, t_stop) -> list[float]:
    """Seconds of each of CALLS in one run."""
    from ..hosts.fmu_backend import MATERIAL_CODE
    t = [time.perf_counter()]
    fmu.start(0.0, t_stop, tolerance=RTOL, integers={"material": MATERIAL_CODE[MATERIAL]},
              reals={"eta": eta, "M": M, "V": V})
    t.append(time.perf_counter())
    fmu.do_step(0.0, t_stop, no_set_fmu_state_prior=True)
    t.append(time.perf_counter())
    fmu.get("KE_mid_max", "energy_error")
    t.append(time.perf_counter())
    fmu.reset()
    t.append(time.perf_counter())
    return [b - a for a, b in zip(t, t[1:])]


def _core_run(M, V, p) -> float:
    start = time.perf_counter()
    ChainSimulation(p, MATERIAL, M, V, rtol=RTOL, track="mid").run()
    return time.perf_counter() - start


def _builds(out_dir: Path, baseline) -> dict:
    """label -> FMU path: this checkout's two builds and, with a baseline, that checkout's."""
    from ..fmu.build import build
    root = None if baseline is None else Path(baseline).resolve()
    if root is not None and not (root / "build_fmu.py").is_file():
        raise ValueError(f"--baseline {str(baseline)!r} is invalid: no build_fmu.py there "
                         "(give a checkout of this project)")
    fmus = {"sweep FMU": build(out_dir / "BistableAbsorber_sweep.fmu", outputs=()),
            "default FMU": build(out_dir / "BistableAbsorber_default.fmu")}
    if root is not None:
        import os
        import subprocess
        import sys
        env = dict(os.environ, PYTHONPATH=f"{root / 'fmu_src'}{os.pathsep}{root}")
        for label, options in (("sweep FMU", ["--outputs", "none"]), ("default FMU", [])):
            path = out_dir / f"baseline_{label.split()[0]}.fmu"
            subprocess.run([sys.executable, str(root / "build_fmu.py"), "--out", str(path),
                            "--quiet", *options], cwd=root, env=env, check=True)
            fmus[f"{label}, baseline"] = path
    return fmus


def profile_fmu(out_dir="out/bench", baseline=None, log=print) -> dict:
    """Median seconds of each FMI call of a run and of the core's run, for each FMU."""
    from ..hosts.fmu_backend import AbsorberFMU
    M, V, eta, p = condition(CONDITION)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    hosts = {label: AbsorberFMU(path, instance_name="profile")
             for label, path in _builds(out, baseline).items()}
    rows = {label: [] for label in hosts}
    core = []
    try:
        for k in range(WARMUP + REPEATS):  # all alternated: the same machine state
            for label, fmu in hosts.items():
                calls = _fmu_calls(fmu, M, V, eta, p.T_s_s)
                if k >= WARMUP:
                    rows[label].append(calls)
            wall = _core_run(M, V, p)
            if k >= WARMUP:
                core.append(wall)
    finally:
        for fmu in hosts.values():
            fmu.close()
    res = {"condition": CONDITION, "material": MATERIAL, "rtol": RTOL, "repeats": REPEATS,
           "core_run_s": statistics.median(core), "fmus": {}}
    for label, r in rows.items():
        res["fmus"][label] = {"calls_s": {name: statistics.median(c[i] for c in r)
                                          for i, name in enumerate(CALLS)},
                              "total_s": statistics.median(map(sum, r))}
    if log:
        log(format_profile(res))
    return res


def format_profile(res: dict) -> str:
    labels = list(res["fmus"])
    core = res["core_run_s"]
    lines = [f"One run through the FMU against the core's ({res['condition']}, {res['material']}, "
             f"rtol {res['rtol']:g}; medians of {res['repeats']} runs, in ms)", "",
             "| call | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for name in CALLS:
        lines.append(f"| {name} | " + " | ".join(
            f"{res['fmus'][k]['calls_s'][name] * 1e3:.3f}" for k in labels) + " |")
    lines.append("| **run through the FMU** | " + " | ".join(
        f"**{res['fmus'][k]['total_s'] * 1e3:.3f}**" for k in labels) + " |")
    lines.append("| the core's run (ChainSimulation built and run) | "
                 + " | ".join(f"{core * 1e3:.3f}" for _ in labels) + " |")
    lines.append("| **the FMU's fixed cost per run** | " + " | ".join(
        f"**{(res['fmus'][k]['total_s'] - core) * 1e3:.3f}**" for k in labels) + " |")
    return "\n".join(lines)
