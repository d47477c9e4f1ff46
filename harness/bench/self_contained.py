"""The self-contained build's cost of a communication step where it matters: in a host without
Python, its core compiled for a generic x86-64 CPU (``bench --comm-step --self-contained FMU``).

Both builds run in the project's C host (harness/hosts/c_host/fmi2_host.c), alternated round by
round in one session: the default build outside (this machine's Python, its core compiled for
this CPU), the self-contained one in a namespace without Python
(harness/hosts/without_python.py).  The host prints how long its main run took after its first
step (the first loads the compiled core); a step here is fmi2DoStep plus fmi2GetReal of the
outputs read and the host writing the row.  ``KE_mid_max`` of each run is kept beside its time:
equal speed means nothing if the numbers differ.
"""
from __future__ import annotations

import re
import statistics

STOP = 0.08377449317477424  # the default experiment (T_s)


def measure(self_contained, default, steps=(1_000, 10_000), rounds: int = 3,
            outputs=("KE_mid_max", "contact_force")) -> list[dict]:
    """Rows (one per step count): microseconds a step of each build (median over ``rounds``,
    each round both builds), their ratio, and each build's final KE_mid_max."""
    from ..hosts.chost import run_c_host
    rows = []
    for n in steps:
        times = {"default": [], "self-contained": []}
        last = {}
        for _ in range(rounds):
            for name, fmu, hidden in (("default", default, False),
                                      ("self-contained", self_contained, True)):
                result = run_c_host(fmu, start_values={}, outputs=list(outputs), stop_time=STOP,
                                    step_size=STOP / n, without_python=hidden, timeout=900)
                seconds = float(re.search(r"# timing: main run after its first step ([0-9.]+) s",
                                          result.stderr).group(1))
                times[name].append(1e6 * seconds / (n - 1))
                last[name] = float(result["KE_mid_max"][-1])
        us = {k: statistics.median(v) for k, v in times.items()}
        rows.append({"steps": n, "default_us": us["default"],
                     "self_contained_us": us["self-contained"],
                     "ratio": us["self-contained"] / us["default"],
                     "default_KE_mid_max": last["default"],
                     "self_contained_KE_mid_max": last["self-contained"],
                     "rounds": {k: [round(x, 2) for x in v] for k, v in times.items()}})
    return rows


def format_rows(rows) -> str:
    lines = ["| steps | default build (us/step) | self-contained (us/step) | ratio | KE_mid_max "
             "default | KE_mid_max self-contained |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['steps']:,} | {r['default_us']:.2f} | {r['self_contained_us']:.2f} | "
                     f"{r['ratio']:.3f} | {r['default_KE_mid_max']!r} | "
                     f"{r['self_contained_KE_mid_max']!r} |")
    return "\n".join(lines)
