"""A communication step's cost in the project's C hosts, where no Python host adds its own:
``bench --comm-step --self-contained FMU`` and ``bench --comm-step --fmi3-in-c FMU3``.

Builds run in the project's C hosts (harness/hosts/c_host/fmi2_host.c, fmi3_host.c),
alternated round by round in one session.  A host prints how long its main run took after
its first step (the first loads the compiled core); a step here is fmi2DoStep / fmi3DoStep,
the get of the outputs read and the host writing the row.  ``KE_mid_max`` of each run is kept
beside its time: equal speed means nothing if the numbers differ.

* ``self_contained``: the self-contained build in a namespace without Python
  (harness/hosts/without_python.py, its core compiled for a generic x86-64 CPU level) against
  the default build outside it (this machine's Python, its core compiled for this CPU).
* ``fmi3_against_fmi2``: the FMI 3.0 build in the FMI 3.0 host against the FMI 2.0 build in
  the FMI 2.0 host, both with this machine's Python: the FMU's own cost of an FMI 3.0 step,
  without fmpy's cost of marshalling FMI 3.0's twice as many arguments.
"""
from __future__ import annotations

import re
import statistics
from typing import NamedTuple

STOP = 0.08377449317477424  # the default experiment (T_s)
OUTPUTS = ("KE_mid_max", "contact_force")


class Build(NamedTuple):
    label: str  # names its columns (``{label}_us``, ``{label}_KE_mid_max``)
    fmu: object
    fmi_version: int  # which C host runs it
    without_python: bool = False


def _run(build: Build, n: int, outputs) -> tuple[float, float]:
    """(microseconds a step after the first, the final KE_mid_max) of one run in n steps."""
    from ..hosts.chost import run_c_host
    from ..hosts.chost3 import run_fmi3_host
    if build.fmi_version == 3:
        result = run_fmi3_host(build.fmu, {}, list(outputs), STOP, STOP / n,
                               without_python=build.without_python, timeout=900)
        stderr, ke = result.stderr, float(result["main"]["KE_mid_max"][-1])
    else:
        result = run_c_host(build.fmu, start_values={}, outputs=list(outputs), stop_time=STOP,
                            step_size=STOP / n, without_python=build.without_python,
                            timeout=900)
        stderr, ke = result.stderr, float(result["KE_mid_max"][-1])
    seconds = float(re.search(r"# timing: main run after its first step ([0-9.]+) s",
                              stderr).group(1))
    return 1e6 * seconds / (n - 1), ke


def measure(builds: list[Build], steps=(1_000, 10_000), rounds: int = 3,
            outputs=OUTPUTS) -> list[dict]:
    """Rows (one per step count): microseconds a step of each build (median over ``rounds``,
    each round every build in turn), the second's over the first's, each one's final
    KE_mid_max and every round's time."""
    rows = []
    for n in steps:
        times = {b.label: [] for b in builds}
        last = {}
        for _ in range(rounds):
            for b in builds:
                us, last[b.label] = _run(b, n, outputs)
                times[b.label].append(us)
        us = {k: statistics.median(v) for k, v in times.items()}
        first, second = builds[0].label, builds[1].label
        row = {"steps": n, "ratio": us[second] / us[first]}
        for b in builds:
            row[f"{b.label}_us"] = us[b.label]
            row[f"{b.label}_KE_mid_max"] = last[b.label]
        row["rounds"] = {k: [round(x, 2) for x in v] for k, v in times.items()}
        rows.append(row)
    return rows


def self_contained(fmu, default) -> list[dict]:
    return measure([Build("default", default, 2), Build("self_contained", fmu, 2, True)])


def fmi3_against_fmi2(fmu3, fmu2) -> list[dict]:
    return measure([Build("fmi2", fmu2, 2), Build("fmi3", fmu3, 3)])


def format_rows(rows, titles: dict) -> str:
    """A Markdown table of ``measure``'s rows; ``titles``: {label: column title}, in order."""
    (a, ta), (b, tb) = titles.items()
    lines = [f"| steps | {ta} (us/step) | {tb} (us/step) | ratio | KE_mid_max {ta} | "
             f"KE_mid_max {tb} |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['steps']:,} | {r[f'{a}_us']:.2f} | {r[f'{b}_us']:.2f} | "
                     f"{r['ratio']:.3f} | {r[f'{a}_KE_mid_max']!r} | {r[f'{b}_KE_mid_max']!r} |")
    return "\n".join(lines)
