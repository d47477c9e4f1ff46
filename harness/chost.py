"""Run FMI 2.0 Co-Simulation FMUs built with pythonfmu in a plain C host.

The C host is ``harness/c_host/fmi2_host.c`` (shipped with the package): a small
FMI 2.0 importer that ``dlopen()``s the FMU's shared library, the way fmusim,
OMSimulator or any other C/C++ simulation tool does.  These helpers compile it, run it on an FMU
and parse its CSV output, so that tests can check that an FMU gives the same
results in a C process as in fmpy (a Python process).

This project's FMUs start their own Python in a host process that has none (the status
shim, ``fmu_src/status_shim/``; the interpreter recorded at build time in
``resources/python_env.json``, or the one ``BISTABLE_ABSORBER_PYTHON`` names), so
:func:`run_c_host` runs the host on them with ``PATH=/usr/bin:/bin`` as its whole environment,
as ``env -i PATH=/usr/bin:/bin`` would.  A plain pythonfmu FMU (built without the shim) still
needs the three variables of :func:`c_host_environment`, which it then gets.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import shutil
import site
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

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

#: The whole environment of the C host for an FMU that starts its own Python: no Python
#: variable at all (``env -i PATH=/usr/bin:/bin``).
MINIMAL_ENVIRONMENT = {"PATH": "/usr/bin:/bin"}

#: Source of the C host.
HOST_SOURCE = Path(__file__).resolve().parent / "c_host" / "fmi2_host.c"


class CHostUnavailable(RuntimeError):
    """The C host cannot be built here (no C compiler)."""


class CHostError(RuntimeError):
    """The C host failed; the message contains its stderr."""


# --------------------------------------------------------------------------
# Environment
# --------------------------------------------------------------------------


def find_libpython() -> Path:
    """The shared libpython of the running interpreter's base installation (the status shim's
    own probe, fmu_src/status_shim/python_env.py, finds it; CHostUnavailable if there is none)."""
    found = _env_probe().find_libpython()
    if found is None:
        raise CHostUnavailable(
            "no shared libpython found for this Python; it was probably built without "
            "--enable-shared, and a C host cannot run pythonfmu FMUs with it -- use an "
            "interpreter with a shared libpython")
    return Path(found)


def _env_probe():
    """The shim's environment probe as a module (a file of the FMU sources, not of the package)."""
    from .fmubuild import ENV_PROBE
    name = "_bistable_absorber_python_env"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ENV_PROBE)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def find_libllvmlite() -> Path | None:
    """llvmlite's LLVM library (numba's compiler) in this environment, or None."""
    spec = importlib.util.find_spec("llvmlite")
    if spec is None or not spec.submodule_search_locations:
        return None
    for loc in spec.submodule_search_locations:
        libs = sorted(Path(loc, "binding").glob("libllvmlite*.so*"))
        if libs:
            return libs[0]
    return None


def starts_own_python(fmu_path: str | os.PathLike) -> bool:
    """Whether the FMU starts its own Python in a host without one: this project's status shim
    is its Linux binary (pythonfmu's library beside it as ``<id>_pythonfmu.so``) and it
    carries ``resources/python_env.json``."""
    with zipfile.ZipFile(fmu_path) as zf:
        names = set(zf.namelist())
    return ("resources/python_env.json" in names
            and any(n.startswith("binaries/linux64/") and n.endswith("_pythonfmu.so") for n in names))


def c_host_environment(*, preload_llvmlite: bool = False) -> dict[str, str]:
    """Environment variables a C host needs to run a *plain* pythonfmu FMU.

    Not for this project's FMUs, which start their own Python (:func:`starts_own_python`;
    README, "C hosts"): only for one built without the status shim, or by pythonfmu alone.

    pythonfmu FMUs embed a CPython interpreter, but their binary
    (``binaries/linux64/<modelIdentifier>.so``) is *not* linked against
    libpython: it expects the symbols to be present in the process already,
    as they are when fmpy loads it into ``python``.  In a C host (fmusim,
    OMSimulator, a custom importer) loading it fails with ``undefined symbol:
    _Py_NoneStruct`` unless libpython is preloaded, and the embedded
    interpreter must be told where its standard library and the FMU's
    dependencies (numpy, scipy, ...) live.  Set exactly these three variables
    for the host process (the values returned are for the interpreter running
    this function and its virtual environment):

    ``LD_PRELOAD``
        The base interpreter's shared libpython, from ``sysconfig``
        (``LIBDIR``/``INSTSONAME``), e.g.
        ``/root/.pyenv/versions/3.11.7/lib/libpython3.11.so.1.0``.
        Required: without it ``dlopen`` of the FMU fails.  It must be the
        Python version the FMU's dependencies were installed for.  (Prepend
        it to an existing ``LD_PRELOAD`` with a colon.)

        Known problem with FMUs that use numba: a generic host may abort
        at exit, *after* a successful simulation, with ``free(): corrupted
        unsorted chunks`` (exit status 134).  pythonfmu finalizes the
        interpreter (``Py_Finalize``) from a C++ static destructor of its
        library during ``exit()``, after the static destructors of libraries
        Python loaded later (LLVM in llvmlite).  Appending llvmlite's
        library (``preload_llvmlite=True``; e.g. ``:/work/venv/lib/
        python3.11/site-packages/llvmlite/binding/libllvmlite.so``) lets
        LLVM's destructors run last; it reduced the aborts of a tiny numba
        FMU from 100/100 runs to 3/100, but is no complete fix (another
        numba FMU that never aborted without it aborted 2/100 with it), so
        it is not on by default.  The fix is on the host side:
        harness/c_host/fmi2_host calls pythonfmu's exported
        ``finalizePythonInterpreter()`` after ``fmi2FreeInstance`` (0/100
        aborts); fmusim or OMSimulator don't.
    ``PYTHONHOME``
        ``sys.base_prefix`` (``prefix:exec_prefix`` if they differ), e.g.
        ``/root/.pyenv/versions/3.11.7``.  Required in practice: without it
        the embedded interpreter guesses its prefix from the first
        ``python3`` on ``PATH``; if that belongs to another installation
        (e.g. ``/usr/bin/python3``), ``fmi2Instantiate`` fails with
        ``ModuleNotFoundError: No module named 'math'``.
    ``PYTHONPATH``
        The virtual environment's site-packages (``site.getsitepackages()``),
        e.g. ``/work/venv/lib/python3.11/site-packages``.  Required when the
        FMU's dependencies are installed in a venv (``PYTHONHOME`` cannot
        point at a venv); left out when running from a base interpreter,
        whose site-packages ``PYTHONHOME`` already provides.

    On this machine::

        export LD_PRELOAD=/root/.pyenv/versions/3.11.7/lib/libpython3.11.so.1.0
        export PYTHONHOME=/root/.pyenv/versions/3.11.7
        export PYTHONPATH=/work/venv/lib/python3.11/site-packages
        fmusim ... model.fmu        # or OMSimulator, or harness/c_host/fmi2_host

    Nothing else is needed: tests/test_chost_generic.py runs the host with
    only these three variables in its environment (not even ``PATH``, or a
    ``PATH`` whose first ``python3`` is the system's).  Notes:

    * Directories on ``PYTHONPATH`` are not scanned for ``.pth`` files, so
      editable installs (``pip install -e``) of a venv are not visible; the
      FMU's own code must be in the FMU (pythonfmu's ``project_files``),
      its dependencies installed normally.  The base installation's
      site-packages stays on ``sys.path``, behind the venv's.
    * An alternative that reproduces the venv exactly (``.pth`` files
      included) is ``LD_PRELOAD`` plus ``PATH=<venv>/bin:$PATH`` and no
      ``PYTHONHOME``/``PYTHONPATH``: pythonfmu 0.7.0 does not set a program
      name, so CPython looks up ``python3`` on ``PATH`` and finds the venv's
      ``pyvenv.cfg``.  That relies on an implementation detail of pythonfmu
      (newer sources call ``Py_SetProgramName``) and is not used here.
    * ``LD_PRELOAD`` is inherited by the host's child processes.
    * pythonfmu forwards FMU log messages, errors included, only when the
      host instantiates with ``loggingOn=fmi2True`` (or calls
      ``fmi2SetDebugLogging``); turn on the host's debug logging to see why
      an FMU fails.
    """
    preload = [str(find_libpython())]
    if preload_llvmlite:
        llvmlite = find_libllvmlite()
        if llvmlite is None:
            raise CHostUnavailable("preload_llvmlite=True, but llvmlite is not installed")
        preload.append(str(llvmlite))
    env = {"LD_PRELOAD": ":".join(preload)}
    home = sys.base_prefix
    if sys.base_exec_prefix != sys.base_prefix:
        home = f"{sys.base_prefix}:{sys.base_exec_prefix}"
    env["PYTHONHOME"] = home
    if sys.prefix != sys.base_prefix:  # a virtual environment
        paths = [p for p in site.getsitepackages() if os.path.isdir(p)]
        if paths:
            env["PYTHONPATH"] = os.pathsep.join(paths)
    return env


# --------------------------------------------------------------------------
# Building the host
# --------------------------------------------------------------------------


def compile_host(build_dir: str | os.PathLike) -> Path:
    """Compile ``harness/c_host/fmi2_host.c`` into *build_dir*; return the executable.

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
    ``result.returncode`` (and no runs where it printed none).
    """
    from fmpy import read_model_description

    fmu_path = Path(fmu_path)
    md = read_model_description(str(fmu_path))
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise ValueError(f"{fmu_path} is not an FMI 2.0 co-simulation FMU")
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
        cmd = [
            str(exe),
            "--dir", str(unzip_dir),
            "--id", md.coSimulation.modelIdentifier,
            "--guid", md.guid,
            "--start", repr(float(start_time)),
            "--stop", repr(float(stop_time)),
            "--step", repr(float(step_size)),
        ]
        if tolerance is not None:
            cmd += ["--tol", repr(float(tolerance))]
        for name, value in start_values.items():
            cmd += ["--set", f"{real_vr(name)}={float(value)!r}"]
        if get_vrs:
            cmd += ["--get", ",".join(map(str, get_vrs))]
        if reset:
            cmd.append("--reset")
        if state:
            cmd.append("--state")
        if debug_logging:
            cmd.append("--debug-logging")
        if not finalize:
            cmd.append("--no-finalize")
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)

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
