"""Run FMI 2.0 Co-Simulation FMUs built with pythonfmu in a plain C host.

The C host is ``harness/hosts/c_host/fmi2_host.c`` (shipped with the package): a small
FMI 2.0 importer that ``dlopen()``s the FMU's shared library, the way fmusim,
OMSimulator or any other C/C++ simulation tool does.  These helpers compile it, run it on an FMU
and parse its CSV output, so that tests can check that an FMU gives the same
results in a C process as in fmpy (a Python process).

This project's FMUs start their own Python in a host process that has none (the status
shim, ``fmu_src/status_shim/``; the interpreter recorded at build time in
``resources/python_env.json``, or the one ``BISTABLE_ABSORBER_PYTHON`` names), so
:func:`run_c_host` runs the host on them with ``PATH=/usr/bin:/bin`` as its whole environment,
as ``env -i PATH=/usr/bin:/bin`` would.  A plain pythonfmu FMU (built without the shim) still
needs the three variables of :func:`c_host_environment`, which it then gets
(harness/hosts/chost_env.py: the environment a C host needs, and why).
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .chost_env import (MINIMAL_ENVIRONMENT, CHostUnavailable, c_host_environment,  # noqa: F401
                        find_libllvmlite, find_libpython, starts_own_python)

__all__ = [
    "CHostError",
    "CHostResult",
    "CHostUnavailable",
    "HOST_SOURCE",
    "c_host_environment",
    "compile_host",
    "MINIMAL_ENVIRONMENT",
    "find_libllvmlite",
    "find_libpython",
    "run_c_host",
    "starts_own_python",
]

#: Source of the C host.
HOST_SOURCE = Path(__file__).resolve().parent / "c_host" / "fmi2_host.c"


class CHostError(RuntimeError):
    """The C host failed; the message contains its stderr."""


# --------------------------------------------------------------------------
# Building the host
# --------------------------------------------------------------------------


def compile_host(build_dir: str | os.PathLike) -> Path:
    """Compile ``harness/hosts/c_host/fmi2_host.c`` into *build_dir*; return the executable.

    Uses ``$CC`` or ``gcc``; raises :class:`CHostUnavailable` if there is no
    compiler and :class:`CHostError` if compilation fails.
    """
    cc = os.environ.get("CC") or "gcc"
    cc_path = shutil.which(cc)
    if cc_path is None:
        raise CHostUnavailable(f"C compiler {cc!r} not found on PATH; cannot build the FMI C host")
    build_dir = Path(build_dir)
    build_dir.mkdir(parents=True, exist_ok=True)
    exe = build_dir / "fmi2_host"
    cmd = [cc_path, "-std=c99", "-O2", "-Wall", "-o", str(exe), str(HOST_SOURCE), "-ldl", "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CHostError(f"compiling the C host failed: {' '.join(cmd)}\n{proc.stderr}")
    return exe


@functools.lru_cache(maxsize=None)
def _cached_host(source_digest: str) -> Path:
    build_dir = Path(tempfile.gettempdir()) / f"fmi2_host-{os.getuid()}-{source_digest[:16]}"
    exe = build_dir / "fmi2_host"
    if exe.is_file():
        return exe
    return compile_host(build_dir)


def _default_host() -> Path:
    return _cached_host(hashlib.sha256(HOST_SOURCE.read_bytes()).hexdigest())


# --------------------------------------------------------------------------
# Running the host
# --------------------------------------------------------------------------

Trajectory = dict[str, np.ndarray]


@dataclass
class CHostResult:
    """Output of :func:`run_c_host`.

    Each run is a dict ``name -> array`` with the outputs and ``'time'``.
    ``main`` is the normal run, ``reset`` the run after ``fmi2Reset``
    (``reset=True``), ``restored`` / ``deserialized`` the second half run
    again from the state saved half way with ``fmi2GetFMUstate`` / from its
    serialized copy (``state=True``; they start with the half-way row).
    Indexing the result indexes ``main``.
    """

    runs: dict[str, Trajectory]
    stderr: str
    command: list[str] = field(default_factory=list)
    returncode: int = 0
    environment: dict[str, str] = field(default_factory=dict)

    @property
    def main(self) -> Trajectory:
        return self.runs["main"]

    @property
    def reset(self) -> Trajectory | None:
        return self.runs.get("reset")

    @property
    def restored(self) -> Trajectory | None:
        return self.runs.get("restored")

    @property
    def deserialized(self) -> Trajectory | None:
        return self.runs.get("deserialized")

    def __getitem__(self, name: str) -> np.ndarray:
        return self.main[name]


def _parse_output(text: str, vr_to_names: Mapping[int, list[str]]) -> dict[str, Trajectory]:
    runs: dict[str, Trajectory] = {}
    name = header = rows = None

    def finish():
        if name is None:
            return
        data = np.array(rows, dtype=float).reshape(len(rows), len(header))
        traj: Trajectory = {"time": data[:, 0]}
        for j, col in enumerate(header[1:], start=1):
            for var in vr_to_names[int(col)]:
                traj[var] = data[:, j]
        runs[name] = traj

    for line in text.splitlines():
        if not line.strip():
            continue
        if line.startswith("# run:"):
            finish()
            name, header, rows = line.split(":", 1)[1].strip(), None, []
        elif header is None:
            header = line.split(",")
            if name is None or header[0] != "time":
                raise CHostError(f"unexpected C host output line: {line!r}")
        else:
            rows.append([float(v) for v in line.split(",")])
    finish()
    return runs


def run_c_host(
    fmu_path: str | os.PathLike,
    *,
    start_values: Mapping[str, float],
    outputs: Sequence[str],
    stop_time: float,
    step_size: float,
    tolerance: float | None = None,
    reset: bool = False,
    state: bool = False,
    build_dir: str | os.PathLike | None = None,
    start_time: float = 0.0,
    debug_logging: bool = True,
    finalize: bool = True,
    extra_env: Mapping[str, str] | None = None,
    timeout: float | None = None,
    environment: Mapping[str, str] | None = None,
    check: bool = True,
    without_python: bool = False,
) -> CHostResult:
    """Simulate an FMI 2.0 CS FMU in the C host and return its outputs.

    The FMU is extracted to a temporary directory, names are mapped to value
    references with ``fmpy.read_model_description``, and the host runs with
    only *environment* (plus *extra_env*) as its environment: by default
    :data:`MINIMAL_ENVIRONMENT` for an FMU that starts its own Python
    (:func:`starts_own_python`), :func:`c_host_environment` for a plain
    pythonfmu FMU.
    The communication points are ``start_time + n*step_size`` with the last
    step cut at ``stop_time``, as in ``fmpy.simulate_fmu(...,
    output_interval=step_size)``.

    *debug_logging* turns on the FMU's logging (``loggingOn`` in
    ``fmi2Instantiate``): pythonfmu forwards no message at all without it,
    not even the Python traceback of a failing call.  The log ends up in
    ``result.stderr``.  With ``finalize=False`` the host does not call
    pythonfmu's ``finalizePythonInterpreter()`` before exiting, as a
    generic FMI host would not.

    Raises :class:`CHostError` with the host's stderr if it fails (any FMI
    call returning fmi2Error/fmi2Fatal), :class:`CHostUnavailable` if it
    cannot be built; with ``check=False`` returns instead, the exit status in
    ``result.returncode`` (and no runs where it printed none).  ``without_python``: run it as
    on a machine without Python (harness/hosts/without_python.py: a private mount namespace;
    *environment* then adds to its PATH and HOME).
    """
    from fmpy import read_model_description

    fmu_path = Path(fmu_path)
    md = read_model_description(str(fmu_path))
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise ValueError(f"{fmu_path} is not an FMI 2.0 co-simulation FMU")
    real_vr, get_vrs, vr_to_names = _value_references(md, fmu_path, outputs)

    exe = compile_host(build_dir) if build_dir is not None else _default_host()

    if environment is None:
        environment = (MINIMAL_ENVIRONMENT if starts_own_python(fmu_path)
                       else c_host_environment())
    env = dict(environment)
    if extra_env:
        env.update(extra_env)

    with tempfile.TemporaryDirectory(prefix="fmu_chost_") as tmp:
        unzip_dir = Path(tmp) / "fmu"
        with zipfile.ZipFile(fmu_path) as zf:
            zf.extractall(unzip_dir)
        cmd = [str(exe), "--dir", str(unzip_dir), "--id", md.coSimulation.modelIdentifier,
               "--guid", md.guid, *_host_options(
                   start_time=start_time, stop_time=stop_time, step_size=step_size,
                   tolerance=tolerance, sets=[(real_vr(n), v) for n, v in start_values.items()],
                   get_vrs=get_vrs, reset=reset, state=state, debug_logging=debug_logging,
                   finalize=finalize)]
        if without_python:
            from .without_python import run_without_python
            env.pop("PATH", None)
            proc = run_without_python(cmd, visible=[tmp, str(exe.parent)], timeout=timeout,
                                      home=f"{tmp}/home", env=env)
        else:
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)

    return _result(proc, cmd, env, vr_to_names, check)


def _result(proc, cmd: list[str], env: dict[str, str], vr_to_names, check: bool) -> CHostResult:
    """The host's runs from its output; CHostError where it failed and ``check``."""
    if proc.returncode != 0 and check:
        raise CHostError(
            f"C host failed with exit status {proc.returncode}\n"
            f"command: {' '.join(cmd)}\nenvironment: {env}\n--- stderr ---\n{proc.stderr}"
        )
    try:
        runs = _parse_output(proc.stdout, vr_to_names)
    except (CHostError, ValueError):
        if check:
            raise
        runs = {}
    return CHostResult(runs=runs, stderr=proc.stderr, command=cmd, returncode=proc.returncode,
                       environment=env)


def _value_references(md, fmu_path: Path, outputs: Sequence[str]):
    """(real_vr: name -> value reference of a Real variable, the value references to read in
    order, value reference -> the output names it gives); KeyError for an unknown name,
    TypeError for a variable that is not Real."""
    variables = {v.name: v for v in md.modelVariables}

    def real_vr(name: str) -> int:
        if name not in variables:
            raise KeyError(f"{fmu_path.name} has no variable {name!r}")
        v = variables[name]
        if v.type != "Real":
            raise TypeError(f"variable {name!r} is {v.type}, the C host handles only Real")
        return int(v.valueReference)

    get_vrs: list[int] = []
    vr_to_names: dict[int, list[str]] = {}
    for name in outputs:
        vr = real_vr(name)
        if vr not in vr_to_names:
            get_vrs.append(vr)
            vr_to_names[vr] = []
        vr_to_names[vr].append(name)
    return real_vr, get_vrs, vr_to_names


def _host_options(*, start_time, stop_time, step_size, tolerance, sets, get_vrs, reset, state,
                  debug_logging, finalize) -> list[str]:
    """The C host's options after --dir/--id/--guid (harness/hosts/c_host/fmi2_host.c reads
    them)."""
    opts = ["--start", repr(float(start_time)), "--stop", repr(float(stop_time)),
            "--step", repr(float(step_size))]
    if tolerance is not None:
        opts += ["--tol", repr(float(tolerance))]
    for vr, value in sets:
        opts += ["--set", f"{vr}={float(value)!r}"]
    if get_vrs:
        opts += ["--get", ",".join(map(str, get_vrs))]
    for flag, on in (("--reset", reset), ("--state", state), ("--debug-logging", debug_logging),
                     ("--no-finalize", not finalize)):
        if on:
            opts.append(flag)
    return opts
