"""The environment of a C host: what it needs to run an FMU built with pythonfmu.

This project's FMUs need none: they start their own Python (the status shim; see
harness/hosts/chost.py), and :func:`starts_own_python` tells them apart.  A *plain* pythonfmu FMU
(built without the shim, or by pythonfmu alone) needs the three variables of
:func:`c_host_environment`, for these reasons:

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
    harness/hosts/c_host/fmi2_host calls pythonfmu's exported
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
    fmusim ... model.fmu        # or OMSimulator, or harness/hosts/c_host/fmi2_host

Nothing else is needed: tests/harness/hosts/test_chost_generic.py runs the host with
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

from __future__ import annotations

import importlib.util
import os
import site
import sys
import zipfile
from pathlib import Path

#: The whole environment of the C host for an FMU that starts its own Python: no Python
#: variable at all (``env -i PATH=/usr/bin:/bin``).
MINIMAL_ENVIRONMENT = {"PATH": "/usr/bin:/bin"}


class CHostUnavailable(RuntimeError):
    """The C host cannot be built here (no C compiler), or cannot run an FMU (no shared
    libpython)."""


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
    from ..fmu.build import ENV_PROBE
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

    Exactly the three variables the module docstring describes (``LD_PRELOAD``, ``PYTHONHOME``,
    ``PYTHONPATH``), for the interpreter running this function and its virtual environment;
    ``preload_llvmlite`` appends llvmlite's library to ``LD_PRELOAD`` (see there why it is not
    on by default).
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
