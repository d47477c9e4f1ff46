"""What one communication step costs a master (``python -m harness bench --comm-step``).

One impact at the nominal conditions (bistable, the FMU's default tolerance) over T_s, driven
through fmpy's FMU2Slave the way a fixed-step master drives it: fmi2DoStep, then fmi2GetReal of
two outputs (KE_mid_max, energy_error), at 1, 100, 1,000 and 10,000 communication steps. Each
row: the wall time of the run (best of REPEATS), the cost per communication step over the
one-step run's (the physics), and KE_mid_max, which must be the same to the bit at every step
count (the results do not depend on the communication step). With ``--against OLD.fmu`` the
same table for another build, the two alternated in one process run after run, so that the
ratio compares like with like on the same machine. ``--libcosim`` adds the same runs in
libcosim's fixed-step master (the absorber alone in an execution stepped by libcosim's own
loop, ``simulate_until``, a time-series observer reading the two outputs after every step;
a fresh process per FMU, libcosim's steps in whole nanoseconds), and libcosim's own cost of
a step (``libcosim_floor``: the kinematic carriage alone, whose step is ~10 flops in C). A kinematic-port build
(``--drive-input``) is driven as a master couples it: the driving body's three inputs set
before every step, KE_mid_max and F_drive read after it; its steps end at every
communication point, so its "over the physics" includes the integrator steps that adds.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from ctypes import byref, c_double, c_uint
from pathlib import Path

from bistable_absorber import UNDAMPED

#: communication steps per impact, and timed runs per row (the best is kept)
STEP_COUNTS, REPEATS = (1, 100, 1000, 10000), 3
OUTPUTS = ("KE_mid_max", "energy_error")
#: what a master coupling the kinematic port reads
PORT_OUTPUTS = ("KE_mid_max", "F_drive")


def _time_run(host, n_steps: int, t_end: float):
    """(wall s, KE_mid_max) of one impact in n_steps communication steps (after a reset).
    With the kinematic port (a --drive-input build) every step also sets the driving body's
    y_drive, v_drive, a_drive (moving on at the impact speed) and reads KE_mid_max and F_drive,
    as a master coupling it does."""
    f = host.fmu
    host.reset()
    host.start(0.0, t_end)
    drive = "y_drive" in host.vr
    outputs = PORT_OUTPUTS if drive else OUTPUTS
    vrs = (c_uint * len(outputs))(*(host.vr[k] for k in outputs))
    out = (c_double * len(outputs))()
    dvrs = (c_uint * 3)(*(host.vr[k] for k in ("y_drive", "v_drive", "a_drive"))) if drive else None
    dvals = (c_double * 3)()
    speed = host.get("V")[0]
    if getattr(f, "fmi_version", 2) == 3:
        return _time_run3(f.slave, n_steps, t_end, vrs, out, dvrs, dvals, speed)
    h, t = t_end / n_steps, 0.0
    t0 = time.perf_counter()
    for k in range(n_steps):
        step = t_end - t if k == n_steps - 1 else h
        if drive:
            dvals[0], dvals[1] = -speed * t, -speed
            f.fmi2SetReal(f.component, dvrs, 3, dvals)
        f.fmi2DoStep(f.component, t, step, 1)
        f.fmi2GetReal(f.component, vrs, len(outputs), out)
        t += step
    return time.perf_counter() - t0, out[0]


def _time_run3(slave, n_steps: int, t_end: float, vrs, out, dvrs, dvals, speed):
    """_time_run's loop for an FMI 3.0 FMU: fmpy's bound fmi3DoStep, fmi3GetFloat64 (and
    fmi3SetFloat64) on prebuilt arguments, as the FMI 2.0 loop calls fmi2DoStep (fmpy's
    FMU3Slave.doStep builds its four output arguments every call: a master's own loop
    would not)."""
    from fmpy.fmi3 import fmi3Boolean, fmi3Float64
    c, n_out = slave.component, len(out)
    flags = (fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64())
    refs = [byref(x) for x in flags]
    no_set_prior = fmi3Boolean(True)
    h, t = t_end / n_steps, 0.0
    t0 = time.perf_counter()
    for k in range(n_steps):
        step = t_end - t if k == n_steps - 1 else h
        if dvrs is not None:
            dvals[0], dvals[1] = -speed * t, -speed
            slave.fmi3SetFloat64(c, dvrs, 3, dvals, 3)
        slave.fmi3DoStep(c, t, step, no_set_prior, *refs)
        slave.fmi3GetFloat64(c, vrs, n_out, out, n_out)
        t += step
    return time.perf_counter() - t0, out[0]


def _duration(host) -> float:
    """T_s of the hosted absorber FMU's chain (its N)."""
    return UNDAMPED.with_(n_layers=int(host.get_integers("N")[0])).T_s_s


def _keep_best(best: dict, n: int, wall: float, ke: float) -> None:
    """best[n] = (the least wall time of the runs in n steps so far, their KE_mid_max)."""
    old = best.get(n)
    best[n] = (min(wall, old[0]) if old else wall, ke)


def _rows(runs: dict) -> list:
    """[(steps, wall, us per step over the one-step run's wall, KE_mid_max)] of {steps: (wall,
    KE_mid_max)}."""
    physics = runs[1][0]
    return [(n, wall, (wall - physics) / n * 1e6 if n > 1 else 0.0, ke)
            for n, (wall, ke) in sorted(runs.items())]


def measure(paths: dict) -> dict:
    """{label: [(steps, wall s, us per step over the physics, KE_mid_max)]} for the FMUs
    ``paths`` ({label: .fmu}), all of them instantiated in this process and timed in turn."""
    from harness.hosts.fmpy_host import HostedFMU
    hosts = {label: HostedFMU(path, f"comm-{label}") for label, path in paths.items()}
    try:
        t_end = _duration(next(iter(hosts.values())))
        for host in hosts.values():
            _time_run(host, 1, t_end)  # warm: compiled code, first-call costs
        best = {label: {} for label in hosts}
        for _ in range(REPEATS):
            for n in STEP_COUNTS:
                for label, host in hosts.items():
                    _keep_best(best[label], n, *_time_run(host, n, t_end))
        return {label: _rows(runs) for label, runs in best.items()}
    finally:
        for host in hosts.values():
            host.close()


def format_rows(rows: dict) -> str:
    from .work_precision import machine
    m = machine()
    lines = [f"communication step cost, one nominal impact over T_s "
             f"(machine: {m['cpu']}, {m['cores']} cores, Python {m['python']})",
             "", "| FMU | steps | wall | per step over the physics | KE_mid_max |", "|---|---|---|---|---|"]
    by_steps = {}  # steps -> {label: KE_mid_max}: the builds compared at each step count
    for label, runs in rows.items():
        for n, _, _, ke in runs:
            by_steps.setdefault(n, {})[label] = ke
    for label, runs in rows.items():
        ke1 = runs[0][3]
        for n, wall, per_step, ke in runs:
            # a port build's steps end at every communication point: its value changes with
            # the step count, and is compared with the other builds' at the same count
            same = "same bits" if ke == ke1 else f"differs from 1 step ({ke1!r})"
            others = [o for o, v in by_steps[n].items() if o != label and v != ke]
            same += f"; differs from {', '.join(others)}" if others else ""
            lines.append(f"| {label} | {n:,} | {wall * 1e3:.1f} ms | "
                         f"{per_step:.1f} us | {ke!r} ({same}) |")
    fmpy_rows = [k for k in rows if not k.endswith("libcosim")]
    if len(fmpy_rows) == 2:
        (a, ra), (b, rb) = ((k, rows[k]) for k in fmpy_rows)
        lines += ["", "ratio per step " + ", ".join(
            f"{x[0]:,} steps: {y[2] / x[2]:.2f}x" for x, y in zip(ra, rb) if x[0] > 1 and x[2] > 0)
            + f" ({b} / {a})"]
    return "\n".join(lines)


def measure_libcosim(paths: dict) -> dict:
    """measure's rows for each FMU in libcosim's fixed-step master (a fresh process each)."""
    from harness.hosts.fmpy_host import HostedFMU
    rows = {}
    for label, path in paths.items():
        host = HostedFMU(path, "comm-n")
        t_end = _duration(host)
        host.close()
        rows[f"{label}, libcosim"] = _rows(_libcosim_process(path, t_end))
    return rows


def floor_fmu(out_dir) -> Path:
    """The FMU libcosim_floor times, built in ``out_dir``."""
    from ..fmu.build import build
    return build(Path(out_dir) / "DropCarriage_kinematic.fmu", model="DropCarriage",
                 port="kinematic")


def libcosim_floor(carriage) -> float:
    """libcosim's own cost of a communication step [us] at 10,000 steps: the kinematic
    carriage (``floor_fmu``) alone (its step, in C through the shim's fast path, is ~10
    flops), observed as the absorber is (a time-series observer on two outputs), in a fresh
    process."""
    runs = _libcosim_process(carriage, UNDAMPED.T_s_s, "y_carriage,v_carriage")
    return (runs[10000][0] - runs[1][0]) / 10000 * 1e6


def _libcosim_process(path, t_end: float, outputs: str | None = None) -> dict:
    """_libcosim_runs in a fresh process: {steps: (wall, first output)}."""
    cmd = [sys.executable, "-m", "harness.bench.comm_step", str(path), repr(t_end)]
    proc = subprocess.run(cmd + ([outputs] if outputs else []), capture_output=True, text=True,
                          timeout=1800)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"the libcosim timing of {path} failed (exit status "
                           f"{proc.returncode}): {(proc.stdout + proc.stderr)[-2000:]}")
    return {int(n): tuple(v) for n, v in json.loads(lines[-1]).items()}


def _libcosim_runs(path, t_end: float, outputs=OUTPUTS) -> dict:
    """{steps: (best wall s, the first output)} of the impact over t_end in libcosim (inside
    the fresh process)."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    log_output_level(CosimLogLevel.WARNING)
    best = {}
    for _ in range(REPEATS):
        for n in STEP_COUNTS:
            h_ns = max(1, int(t_end * 1e9) // n)
            ex = CosimExecution.from_step_size(step_size=h_ns)
            obs = CosimObserver.create_time_series(buffer_size=n + 2)
            ex.add_observer(obs)
            i = ex.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="absorber"))
            refs = {v.name.decode(): v.reference for v in ex.slave_variables(i)}
            for k in outputs:  # exactly these two read after every step
                obs.start_time_series(i, refs[k], CosimVariableType.REAL)
            t0 = time.perf_counter()  # the first step initialises: in every row alike
            ex.simulate_until(n * h_ns)  # libcosim's own loop: no Python between the steps
            wall = time.perf_counter() - t0
            _, _, samples = obs.time_series_real_samples(i, refs[outputs[0]], n, 1)
            _keep_best(best, n, wall, float(samples[-1]))
            del ex
    return best


if __name__ == "__main__":
    names = tuple(sys.argv[3].split(",")) if len(sys.argv) > 3 else OUTPUTS
    print(json.dumps(_libcosim_runs(sys.argv[1], float(sys.argv[2]), names)))
