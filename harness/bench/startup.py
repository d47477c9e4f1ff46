"""Start-up and fixed costs of the FMU (``python -m harness startup``).

Measures, each in a fresh Python process driving the FMU through fmpy:
  1. the first run after install: an empty compilation cache, so numba compiles the core;
  2. the first run in a new process afterwards (the cache is warm);
and, in one process, the fixed cost of a run without integration (setup, initialise, a
zero-length step, read outputs, reset) and of instantiate-to-free.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from harness.hosts.fmu_backend import AbsorberFMU
from bistable_absorber import UNDAMPED as P
t1 = time.perf_counter()
fmu = AbsorberFMU(sys.argv[1])
t2 = time.perf_counter()
res = fmu.run(P.M0_kg, P.V0_m_per_s, "bistable", rtol=1e-12)
t3 = time.perf_counter()
res2 = fmu.run(P.M0_kg, P.V0_m_per_s, "bistable", rtol=1e-12)
t4 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "instantiate_s": t2 - t1, "first_run_s": t3 - t2,
                  "second_run_s": t4 - t3, "ke_mid_max": res["KE_mid_max"]}))
"""


def _child(fmu_path, cache_dir) -> dict:
    env = dict(os.environ, BISTABLE_ABSORBER_CACHE=str(cache_dir))
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _CHILD, str(fmu_path)], env=env, check=True,
                         capture_output=True, text=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["process_total_s"] = time.perf_counter() - start
    return res


def fixed_costs(fmu_path, repeats=200) -> dict:
    """Per-run cost without integration, and instantiate-to-free, in this process."""
    from ..hosts.fmu_backend import AbsorberFMU
    fmu = AbsorberFMU(fmu_path, instance_name="fixed")
    fmu.run(0.1, 1.0, stop_time=1e-12)  # warm
    start = time.perf_counter()
    for _ in range(repeats):
        fmu.run(0.1, 1.0, stop_time=1e-12)  # setup, init, one zero-length step, get, reset
    per_run = (time.perf_counter() - start) / repeats
    start = time.perf_counter()
    extra = AbsorberFMU(fmu_path, instance_name="fixed2")
    inst = time.perf_counter() - start
    extra.fmu.fmi2FreeInstance(extra.fmu.component)
    return {"run_without_integration_s": per_run, "instantiate_s": inst}


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)   # progress: the whole command takes ~20 s


def measure(fmu_path=None, log=_say) -> dict:
    from ..fmu.build import build
    with tempfile.TemporaryDirectory() as tmp:
        if fmu_path is None:
            log("building a default FMU (no warm-up) ...")
            fmu_path = build(Path(tmp) / "BistableAbsorber.fmu", warm=False, reference=False)
        cache = Path(tmp) / "numba-cache"
        log("1/3 first run in a new process with an empty compile cache (numba compiles) ...")
        cold = _child(fmu_path, cache)   # empty cache: compiles
        log("2/3 first run in another new process, cache warm ...")
        warm = _child(fmu_path, cache)   # a new process afterwards
        log("3/3 fixed costs in this process (200 runs without integration) ...")
        fixed = fixed_costs(fmu_path)
    return {"first_run_after_install": cold, "first_run_new_process": warm, "fixed": fixed}


def _cmd(args) -> int:
    res = measure(args.fmu)
    c, w, f = res["first_run_after_install"], res["first_run_new_process"], res["fixed"]
    print(json.dumps(res, indent=1))
    print(f"\nfirst run after install (compiles): {c['first_run_s']:.2f} s run, "
          f"{c['process_total_s']:.2f} s whole process\n"
          f"first run in a new process: {w['first_run_s']:.3f} s run "
          f"(import {w['import_s']:.2f} s, instantiate {w['instantiate_s']:.2f} s), "
          f"{w['process_total_s']:.2f} s whole process; second run {w['second_run_s']:.3f} s\n"
          f"fixed cost per run without integration: {f['run_without_integration_s'] * 1e3:.2f} ms; "
          f"instantiate: {f['instantiate_s'] * 1e3:.1f} ms")
    return 0


def register(sub) -> None:
    p = sub.add_parser("startup", help="first-run, new-process and fixed costs of the FMU "
                       "(~20 s: compiles the core once in an empty cache)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fmu", default=None, help="FMU to measure (default: a fresh default build)")
    p.set_defaults(func=_cmd)
