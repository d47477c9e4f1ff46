"""What one communication step costs a master (``python -m harness bench --comm-step``).

One impact at the nominal conditions (bistable, the FMU's default tolerance) over T_s, driven
through fmpy's FMU2Slave the way a fixed-step master drives it: fmi2DoStep, then fmi2GetReal of
two outputs (KE_mid_max, energy_error), at 1, 100, 1,000 and 10,000 communication steps. Each
row: the wall time of the run (best of REPEATS), the cost per communication step over the
one-step run's (the physics), and KE_mid_max, which must be the same to the bit at every step
count (the results do not depend on the communication step). With ``--against OLD.fmu`` the
same table for another build, the two alternated in one process run after run, so that the
ratio compares like with like on the same machine.
"""
from __future__ import annotations

import time
from ctypes import c_double, c_uint

from bistable_absorber import UNDAMPED

#: communication steps per impact, and timed runs per row (the best is kept)
STEP_COUNTS, REPEATS = (1, 100, 1000, 10000), 3
OUTPUTS = ("KE_mid_max", "energy_error")


def _time_run(host, n_steps: int, t_end: float):
    """(wall s, KE_mid_max) of one impact in n_steps communication steps (after a reset)."""
    f = host.fmu
    host.reset()
    host.start(0.0, t_end)
    vrs = (c_uint * len(OUTPUTS))(*(host.vr[k] for k in OUTPUTS))
    out = (c_double * len(OUTPUTS))()
    h, t = t_end / n_steps, 0.0
    t0 = time.perf_counter()
    for k in range(n_steps):
        step = t_end - t if k == n_steps - 1 else h
        f.fmi2DoStep(f.component, t, step, 1)
        f.fmi2GetReal(f.component, vrs, len(OUTPUTS), out)
        t += step
    return time.perf_counter() - t0, out[0]


def measure(paths: dict) -> dict:
    """{label: [(steps, wall s, us per step over the physics, KE_mid_max)]} for the FMUs
    ``paths`` ({label: .fmu}), all of them instantiated in this process and timed in turn."""
    from harness.hosts.fmpy_host import HostedFMU
    hosts = {label: HostedFMU(path, f"comm-{label}") for label, path in paths.items()}
    try:
        t_end = UNDAMPED.with_(n_layers=int(next(iter(hosts.values())).get_integers("N")[0])).T_s_s
        for host in hosts.values():
            _time_run(host, 1, t_end)  # warm: compiled code, first-call costs
        best = {label: {} for label in hosts}
        for _ in range(REPEATS):
            for n in STEP_COUNTS:
                for label, host in hosts.items():
                    wall, ke = _time_run(host, n, t_end)
                    old = best[label].get(n)
                    best[label][n] = (min(wall, old[0]) if old else wall, ke)
        rows = {}
        for label, runs in best.items():
            physics = runs[1][0]
            rows[label] = [(n, wall, (wall - physics) / n * 1e6 if n > 1 else 0.0, ke)
                           for n, (wall, ke) in sorted(runs.items())]
        return rows
    finally:
        for host in hosts.values():
            host.close()


def format_rows(rows: dict) -> str:
    from .work_precision import machine
    m = machine()
    lines = [f"communication step cost, one nominal impact over T_s, through fmpy "
             f"(machine: {m['cpu']}, {m['cores']} cores, Python {m['python']})",
             "", "| FMU | steps | wall | per step over the physics | KE_mid_max |", "|---|---|---|---|---|"]
    for label, runs in rows.items():
        ke1 = runs[0][3]
        for n, wall, per_step, ke in runs:
            same = "same bits" if ke == ke1 else f"DIFFERS from 1 step ({ke1!r})"
            lines.append(f"| {label} | {n:,} | {wall * 1e3:.1f} ms | "
                         f"{per_step:.1f} us | {ke!r} ({same}) |")
    if len(rows) == 2:
        (a, ra), (b, rb) = rows.items()
        lines += ["", "ratio per step " + ", ".join(
            f"{x[0]:,} steps: {y[2] / x[2]:.2f}x" for x, y in zip(ra, rb) if x[0] > 1 and x[2] > 0)
            + f" ({b} / {a})"]
    return "\n".join(lines)
