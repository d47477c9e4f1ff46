"""The example in libcosim's fixed-step master (the Open Simulation Platform, through libcosimpy).

A system integrator's run of the two FMUs: libcosim adds both, sets the port's start values,
makes the port's connections (``ports.Port``, the same recipe the project's master follows)
and steps with its fixed-step algorithm. That algorithm is Jacobi: every step it sets the
values transferred after the previous step, steps all FMUs from the same time and then reads
their outputs, without re-reading an output after its inputs change. Nothing of the
project's master is involved (no rollback, no sub-stepping, no peak refinement): the peak
contact force is the absorber's own output ``contact_force_max`` (its continuous-time running
maximum); the maximum of ``contact_force`` at the communication points, what any master sees,
is reported beside it (``contact_force_sampled_max``).

libcosim counts time in integer nanoseconds: H must be a whole number of them, and the run
takes ceil(t_stop / H) steps (it ends up to one step after t_stop; the compared maxima are at
4.5 and 55 ms of 84).

Each run is a fresh Python process (``python -m harness.cosim.libcosim_master JOB``): the FMUs
load their Python into the process that hosts them, and libcosim is then ended with the process.
``run_libcosim`` starts it and returns the result as a dict.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

from .ports import port as port_named
from .scenario import Scenario

#: Variables read from the absorber at the end of the run.
RESULTS = ("KE_mid_max", "t_KE_mid_max", "contact_force_max", "t_contact_force_max",
           "energy_error", "W_external")


def step_ns(H: float) -> int:
    """H in libcosim's integer nanoseconds; ValueError unless H is a whole number of them."""
    ns = round(H * 1e9)
    if not (math.isfinite(H) and ns >= 1 and abs(ns - H * 1e9) <= 1e-6 * max(1.0, H * 1e9)):
        raise ValueError(f"communication step H = {H!r} is invalid for libcosim: must be a "
                         "whole number of nanoseconds >= 1 ns")
    return int(ns)


def run_libcosim(sc: Scenario, H: float, absorber_fmu: str | Path, carriage_fmu: str | Path,
                 port_name: str = "kinematic", timeout: float = 900) -> dict:
    """Run the example in libcosim (a fresh process); the absorber's results, the sampled
    peak contact force, steps and wall time, in the keys of master.CoSimulation.run."""
    p = port_named(port_name)
    job = {"H_ns": step_ns(H), "steps": int(math.ceil(sc.t_stop / H - 1e-9)),
           "fmus": {"absorber": str(absorber_fmu), "carriage": str(carriage_fmu)},
           "start": {"absorber": p.absorber_values(sc),
                     "carriage": p.carriage_start(sc)},
           "integers": {"absorber": p.absorber_integers(sc)},
           "connections": [list(map(list, c)) for c in p.connections],
           "scenario": asdict(sc)}
    t0 = time.perf_counter()
    out = _in_fresh_process(job, timeout, "the libcosim run")
    r = out["absorber"]
    return {"H": H, "method": "jacobi", "order": None, "port": port_name, "master": "libcosim",
            "peak_contact_force": r["contact_force_max"],
            "t_peak_contact_force": r["t_contact_force_max"],
            "contact_force_sampled_max": out["contact_force_sampled_max"],
            "ke_mid_max": r["KE_mid_max"], "t_ke_mid_max": r["t_KE_mid_max"],
            "energy_error": r["energy_error"], "diverged_at": out["diverged_at"],
            "steps": out["steps"], "t_end": out["t_end"], "wall_s": time.perf_counter() - t0,
            "libcosim_wall_s": out["wall_s"]}


def run_libcosim_ssp(ssp_path: str | Path, timeout: float = 900) -> dict:
    """Run an SSP package in libcosim as it stands (``CosimExecution.from_ssp_file``: its
    components, connections, parameter sets, stop time and fixed step, nothing set here; a
    fresh process): the absorber's results (RESULTS), steps and wall time."""
    from .ssp import read_ssp
    ssp = read_ssp(ssp_path)  # the schemas first: a clear error, not libcosim's
    if ssp["stop"] is None:
        raise ValueError(f"{ssp_path} has no DefaultExperiment stopTime: libcosim would not stop")
    job = {"ssp": str(Path(ssp_path).resolve()), "stop_ns": int(round(ssp["stop"] * 1e9))}
    t0 = time.perf_counter()
    out = _in_fresh_process(job, timeout, f"the libcosim run of {ssp_path}")
    return {**out, "wall_s": time.perf_counter() - t0}


def _in_fresh_process(job: dict, timeout: float, what: str) -> dict:
    """``job`` run by this module in a fresh Python process: its result dict (RuntimeError
    naming ``what`` where the process or libcosim failed)."""
    proc = subprocess.run([sys.executable, "-m", "harness.cosim.libcosim_master", json.dumps(job)],
                          capture_output=True, text=True, timeout=timeout)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines or not lines[-1].startswith("{"):
        raise RuntimeError(f"{what} failed (exit status {proc.returncode}): "
                           f"{(proc.stdout + proc.stderr)[-2000:]}")
    out = json.loads(lines[-1])
    if not out["ok"]:
        raise RuntimeError(f"libcosim: {out['error']}")
    return out


def _run_ssp(job: dict) -> dict:
    """An SSP package in libcosim, inside the fresh process."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy._internal import get_last_error_message
    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_ssp_file(job["ssp"])
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    index = {s.name.decode(): s.index for s in ex.slave_infos()}
    if "absorber" not in index:
        return {"ok": False, "error": f"no component named absorber among {sorted(index)}"}
    refs = {v.name.decode(): v.reference for v in ex.slave_variables(index["absorber"])}
    t0 = time.perf_counter()
    ok = ex.simulate_until(job["stop_ns"])
    names = [n for n in RESULTS if n in refs]
    values = obs.last_real_values(index["absorber"], [refs[n] for n in names])
    return {"ok": bool(ok), "error": None if ok else get_last_error_message(),
            "absorber": dict(zip(names, values)), "t_end": ex.status().current_time / 1e9,
            "libcosim_wall_s": time.perf_counter() - t0}


def _run(job: dict) -> dict:
    """The run itself, inside the fresh process."""
    if "ssp" in job:
        return _run_ssp(job)
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    from libcosimpy._internal import get_last_error_message
    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(step_size=job["H_ns"])
    idx, refs = {}, {}
    for name, path in job["fmus"].items():
        idx[name] = ex.add_local_slave(CosimLocalSlave(fmu_path=path, instance_name=name))
        refs[name] = {v.name.decode(): v.reference for v in ex.slave_variables(idx[name])}

    def ref(fmu, var):
        if var not in refs[fmu]:
            raise ValueError(f"the {fmu} FMU {job['fmus'][fmu]} has no variable {var!r}: is it "
                             "built with this port?")
        return refs[fmu][var]

    for fmu, values in job["start"].items():
        for var, value in values.items():
            if not ex.real_initial_value(idx[fmu], ref(fmu, var), float(value)):
                raise RuntimeError(f"{fmu}.{var} = {value!r}: {get_last_error_message()}")
    for fmu, values in job["integers"].items():
        for var, value in values.items():
            if not ex.integer_initial_value(idx[fmu], ref(fmu, var), int(value)):
                raise RuntimeError(f"{fmu}.{var} = {value!r}: {get_last_error_message()}")
    for (a, x), (b, y) in job["connections"]:
        if ex.connect_real_variables(idx[a], ref(a, x), idx[b], ref(b, y)) != 0:
            raise RuntimeError(f"connecting {a}.{x} -> {b}.{y}: {get_last_error_message()}")
    absorber = idx["absorber"]
    watched = ["contact_force", "KE_mid_max", *RESULTS]
    obs = CosimObserver.create_time_series(buffer_size=job["steps"] + 2)
    ex.add_observer(obs)
    for name in dict.fromkeys(watched):
        obs.start_time_series(absorber, ref("absorber", name), CosimVariableType.REAL)
    t0 = time.perf_counter()
    # libcosim's own loop (C++): no Python between the steps; the observer keeps what is read
    ok = ex.simulate_until(job["steps"] * job["H_ns"])
    wall = time.perf_counter() - t0
    series = {n: _series(obs, absorber, ref("absorber", n), job["steps"]) for n in set(watched)}
    sc = job["scenario"]
    k = len(series["contact_force"])
    diverged = _divergence(series["contact_force"], series["KE_mid_max"],
                           0.5 * (sc["M"] + sc["Mc"]) * sc["V"] ** 2)
    if diverged is not None:
        k = diverged  # the run as it stood at the step where the coupling created energy
    sampled = max(series["contact_force"][:k], default=0.0)
    return {"ok": bool(ok), "error": None if ok else get_last_error_message(),
            "absorber": {n: series[n][k - 1] if k else math.nan for n in RESULTS},
            "contact_force_sampled_max": sampled,
            "diverged_at": None if diverged is None else diverged * job["H_ns"] / 1e9,
            "steps": k, "t_end": k * job["H_ns"] / 1e9, "wall_s": wall}


def _series(obs, slave, reference, steps):
    """The values the time-series observer kept after each of the steps 1..steps (libcosim's
    step numbers; not the initial values)."""
    _, numbers, values = obs.time_series_real_samples(slave, reference, 1, steps)
    return [float(v) for k, v in zip(numbers, values) if 1 <= k <= steps]


def _divergence(contact_force, ke_mid_max, e_in):
    """The first step (1-based) after which the absorber's values are not finite or KE_mid_max
    exceeds the energy put in (the coupling creates energy: unstable), or None."""
    for k, (fc, ke) in enumerate(zip(contact_force, ke_mid_max), start=1):
        if not (math.isfinite(fc) and math.isfinite(ke)) or ke > e_in:
            return k
    return None


if __name__ == "__main__":
    print(json.dumps(_run(json.loads(sys.argv[1]))), flush=True)
