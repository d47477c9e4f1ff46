"""Run an FMI 3.0 Co-Simulation FMU in a plain C host (harness/hosts/c_host/fmi3_host.c).

The FMI 3.0 sibling of chost.py: ``run_fmi3_host(fmu, start_values, outputs, ...)`` compiles the
host once (gcc, cached by its source), extracts the FMU, runs it with ``PATH=/usr/bin:/bin``
as the whole environment (as ``env -i PATH=/usr/bin:/bin`` would: the FMU starts its own
Python, docs/fmu.md) and returns its runs by name ("main", "reset", "restored",
"deserialized"), each ``{variable name: array}`` (an array variable: one column per element,
shape (rows, N)).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description

from .chost import CHostError
from .chost_env import MINIMAL_ENVIRONMENT, CHostUnavailable

HOST3_SOURCE = Path(__file__).resolve().parent / "c_host" / "fmi3_host.c"


def compile_fmi3_host() -> Path:
    """The compiled host (compiled once per source into the temporary directory)."""
    digest = hashlib.sha256(HOST3_SOURCE.read_bytes()).hexdigest()[:16]
    exe = Path(tempfile.gettempdir()) / f"fmi3_host-{os.getuid()}-{digest}" / "fmi3_host"
    if exe.is_file():
        return exe
    cc = shutil.which(os.environ.get("CC") or "gcc")
    if cc is None:
        raise CHostUnavailable("no C compiler on PATH: cannot build the FMI 3.0 C host")
    exe.parent.mkdir(parents=True, exist_ok=True)
    cmd = [cc, "-std=c99", "-O2", "-Wall", "-o", str(exe), str(HOST3_SOURCE), "-ldl"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CHostError(f"compiling the FMI 3.0 C host failed: {' '.join(cmd)}\n{proc.stderr}")
    return exe


def run_fmi3_host(fmu, start_values: dict, outputs, stop_time: float, step_size: float,
                  tolerance: float | None = None, reset: bool = False, state: bool = False,
                  timeout: float = 300, environment: dict | None = None,
                  without_python: bool = False) -> dict:
    """Run ``fmu`` in the C host (see the module); CHostError with its stderr if it fails.
    ``environment``: variables besides PATH (e.g. BISTABLE_ABSORBER_PYTHON).
    ``without_python``: as on a machine without Python (harness/hosts/without_python.py)."""
    md = read_model_description(str(fmu))
    by_name = {v.name: v for v in md.modelVariables}
    n = {v.valueReference: int(v.start) for v in md.modelVariables
         if v.causality == "structuralParameter"}
    sizes = {name: int(np.prod([n[d.valueReference] if d.start is None else int(d.start)
                                for d in by_name[name].dimensions])) for name in outputs}
    with tempfile.TemporaryDirectory(prefix="fmi3_host_") as tmp:
        unzipdir = str(extract(str(fmu), unzipdir=tmp))
        cmd = [str(compile_fmi3_host()), "--dir", unzipdir, "--id",
               md.coSimulation.modelIdentifier, "--token", md.guid, "--stop", repr(stop_time),
               "--step", repr(step_size),
               "--get", ",".join(f"{by_name[k].valueReference}:{sizes[k]}" for k in outputs)]
        for k, v in start_values.items():
            cmd += ["--set", f"{by_name[k].valueReference}={float(v)!r}"]
        if tolerance is not None:
            cmd += ["--tol", repr(tolerance)]
        cmd += ["--reset"] * reset + ["--state"] * state
        if without_python:
            from .without_python import run_without_python
            proc = run_without_python(cmd, visible=[tmp, str(Path(cmd[0]).parent)],
                                      timeout=timeout, home=f"{tmp}/home", env=environment)
        else:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                                  env={**MINIMAL_ENVIRONMENT, **(environment or {})})
    if proc.returncode != 0:
        raise CHostError(f"the FMI 3.0 C host failed (exit status {proc.returncode}): "
                         f"{' '.join(cmd)}\n{proc.stderr[-4000:]}")
    return Runs(_parse(proc.stdout, list(outputs), sizes), stderr=proc.stderr)


class Runs(dict):
    """{run name: {"time": ..., output: ...}} as the host printed them; ``stderr``: what it
    wrote there (its "# timing:" lines)."""

    def __init__(self, runs: dict, stderr: str = ""):
        super().__init__(runs)
        self.stderr = stderr


def _parse(text: str, outputs: list, sizes: dict) -> dict:
    runs, name, rows = {}, None, []

    def finish():
        if name is not None:
            table = np.array(rows, dtype=float).reshape(len(rows), -1)
            run, col = {"time": table[:, 0]}, 1
            for k in outputs:
                run[k] = table[:, col] if sizes[k] == 1 else table[:, col:col + sizes[k]]
                col += sizes[k]
            runs[name] = run

    for line in text.splitlines():
        if line.startswith("# run: "):
            finish()
            name, rows = line[len("# run: "):].strip(), []
        elif line and not line.startswith("time"):
            rows.append([float(x) for x in line.split(",")])
    finish()
    return runs
