"""Workarounds for pythonfmu 0.7, shared by this project's FMUs (each bundles this file).

Each was measured and has a test that fails without it (tests/test_fmu_hosting.py,
tests/test_chost_absorber.py, tests/test_fmu.py):

* balanced_on_error: an exception leaving a slave method made pythonfmu release its
  references to the instance, its class and its log queue once too often;
* refused_input_flag: with the status shim (fmu_src/status_shim) a refused value gives
  fmi2Error instead of pythonfmu's fmi2Fatal;
* guard_process_exit / guard_c_host_exit: pythonfmu's library crashed Python and C hosts at
  exit.

A slave calls ``install(self, MODEL_IDENTIFIER)`` in __init__, ``on_terminate`` in terminate,
and ``patch_entry_points(SlaveClass)`` once after its class.  Everything is Linux-only and
does nothing where the instance was not created through the FMU's own library.
"""
import functools
import os
import sys
from pathlib import Path

#: what this process has registered already (one Python exit handler; C ones per library)
_registered = {"python_exit": False, "c_exit": set()}


def library_path(resources, model_identifier):
    """The FMU's Linux binary in the extraction that ``resources`` belongs to."""
    return str(Path(resources).parent / "binaries" / "linux64" / f"{model_identifier}.so")


def own_library(resources, model_identifier):
    """This FMU's library (from this extraction) if it is loaded in this process, else None:
    None also where the slave class is used from Python directly or at build time."""
    if not sys.platform.startswith("linux") or not resources:
        return None
    import ctypes
    try:
        return ctypes.CDLL(library_path(resources, model_identifier),
                           mode=os.RTLD_NOW | getattr(os, "RTLD_NOLOAD", 0))
    except OSError:
        return None


def _c_host():
    """Whether pythonfmu started this interpreter (a C host): ``sys.orig_argv`` is empty."""
    return not getattr(sys, "orig_argv", None)


def guard_process_exit():
    """Make the exit of a Python host safe from pythonfmu 0.7's libraries (Linux).

    Root cause (measured; valgrind): a pythonfmu FMU's shared library keeps its ``PyState``
    in a static ``std::shared_ptr``.  When the process exits with the library still loaded
    (always: dlclose leaves it mapped -- it defines STB_GNU_UNIQUE symbols, which glibc
    never unloads), the C++ destructor of that shared_ptr runs first (an exit handler) and
    frees the 128-byte block; then ``_dl_fini`` runs the library's ``onLibraryUnload``,
    which assigns ``nullptr`` to the destroyed shared_ptr and so decrements a count inside
    the freed block.  Where malloc keeps its list pointer there (a chunk in the unsorted or
    small bin), the heap is corrupted and the host aborts a little later in ``_dl_fini``
    ("corrupted double-linked list", SIGABRT, exit status 134): in a third to two thirds
    of the fmpy runs of this FMU, now and then for any pythonfmu FMU.  Calling a library's
    exported ``finalizePythonInterpreter`` before the C exit handlers (a Python atexit
    handler runs in Py_FinalizeEx, before them) empties its shared_ptr properly, after
    which both exit paths are no-ops.

    Every extraction of an FMU is a separate copy of its library with its own PyState, and
    a master may load other pythonfmu FMUs (the co-simulation's carriage), so at exit this
    is done for every loaded library that exports the function.  Only where the host
    process is Python: there a PyState owns nothing (the interpreter was already running).
    Where pythonfmu itself started the interpreter (a C host; ``sys.orig_argv`` is then
    empty), see guard_c_host_exit.  Registered once per process, and only by an instance
    created through this FMU's own library (install; not at build time, nor when the class
    is used from Python directly).
    """
    import atexit
    if not _registered["python_exit"]:
        _registered["python_exit"] = True
        atexit.register(finalize_pythonfmu_libraries)


def guard_c_host_exit(resources, model_identifier, stage):
    """Make the exit of a C host (fmusim, OMSimulator, ...) safe: finalize Python early.

    In a C host pythonfmu starts the interpreter itself and finalizes it (Py_Finalize) from
    the destructor of its static PyState, a C++ exit handler registered when the FMU's
    library was loaded -- before numba loaded LLVM.  Exit handlers run last-registered
    first, so LLVM's static destructors have run by then, and Py_Finalize, tearing numba
    down, corrupts the heap: measured, 20 of 20 runs of tests/c_host/fmi2_host.c with
    --no-finalize aborted at exit ("free(): corrupted unsorted chunks", status 134) after a
    correct simulation.  So the library's exported ``finalizePythonInterpreter`` is
    registered as an exit handler of its own (``__cxa_atexit``; a C function, no Python
    frame on the stack when it runs) *after* LLVM is loaded: it then runs before LLVM's
    destructors, and the library's own handler later finds nothing left to do (as when a
    host calls the function itself before exiting, which stays harmless).  Done at
    instantiation and again at the first fmi2Terminate (LLVM may create more static
    objects while compiling or running), once per library copy and stage.  The library is
    never unloaded (see guard_process_exit), so the handler's address stays valid.
    """
    import ctypes
    lib_path = library_path(resources, model_identifier)
    if (lib_path, stage) in _registered["c_exit"]:
        return
    lib = own_library(resources, model_identifier)
    if lib is None:
        return  # not hosted through this FMU's library
    try:
        finalize = ctypes.cast(lib.finalizePythonInterpreter, ctypes.c_void_p).value
        cxa_atexit = ctypes.CDLL(None).__cxa_atexit
    except (OSError, AttributeError):
        return  # not glibc
    cxa_atexit.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    cxa_atexit.restype = ctypes.c_int
    if cxa_atexit(finalize, None, None) == 0:
        _registered["c_exit"].add((lib_path, stage))


def loaded_libraries():
    """File names of the shared objects loaded in this process (dl_iterate_phdr)."""
    import ctypes

    class Info(ctypes.Structure):  # the leading fields of struct dl_phdr_info
        _fields_ = [("addr", ctypes.c_void_p), ("name", ctypes.c_char_p)]

    names = []

    def collect(info, size, data):  # runs under the loader's lock: no dlopen in here
        if info.contents.name:
            names.append(os.fsdecode(info.contents.name))
        return 0

    callback = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(Info), ctypes.c_size_t,
                                ctypes.c_void_p)(collect)
    ctypes.CDLL(None).dl_iterate_phdr(callback, None)
    return names


def finalize_pythonfmu_libraries():
    """At exit: ``finalizePythonInterpreter()`` in every loaded pythonfmu library."""
    import ctypes
    try:
        names = loaded_libraries()
    except Exception:  # never disturb the exit
        return
    for name in names:
        try:
            finalize = ctypes.CDLL(name, mode=os.RTLD_NOW | os.RTLD_NOLOAD).finalizePythonInterpreter
        except (OSError, AttributeError):
            continue  # not a pythonfmu library
        finalize.restype = None
        finalize.argtypes = []
        finalize()


#: the slave methods pythonfmu's library calls on an instance (fmi2SetupExperiment, ...)
ENTRY_POINTS = (
    "setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step",
    "terminate", "set_real", "set_integer", "set_boolean", "set_string", "get_real",
    "get_integer", "get_boolean", "get_string", "_get_fmu_state", "_set_fmu_state")


def refused_input_flag(lib):
    """The status shim's flag (fmu_src/status_shim) in the FMU's loaded library ``lib``, or
    None where there is no library or it has no shim.

    Every refusal of a value (a ValueError naming it and the valid range) sets it just before
    the exception leaves; the shim then returns fmi2Error for the call, and logs its message
    as fmi2Error, where pythonfmu alone would say fmi2Fatal.  Other exceptions stay fatal."""
    if lib is None:
        return None
    import ctypes
    try:
        return ctypes.c_int.in_dll(lib, "fmi2_status_shim_refused")
    except ValueError:
        return None  # built without the shim (no compiler): pythonfmu's statuses


def balanced_on_error(method):
    """Keep pythonfmu 0.7's references valid when a slave method raises.

    When an exception leaves a slave method, pythonfmu's library logs it, returns fmi2Fatal
    and (handle_py_exception -> cleanPyObject) releases its references to the instance,
    the instance's class and its log queue -- without forgetting them: fmi2FreeInstance
    and fmi2Reset release them a second time.  Measured through fmpy: each fmi2Fatal lowers
    the three reference counts by one; the third bad fmi2SetReal on one instance crashed the
    process (segfault), and a test run that provokes many errors crashed later, in the
    garbage collector.  So before the exception leaves, one reference to each is taken on
    the library's behalf; its release then balances.  Only for instances created through
    the library (self._hosted): an instance used from Python directly keeps its counts.
    """
    if getattr(method, "_balanced_on_error", False):
        return method  # never twice: each wrapper would take its own reference

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except BaseException as exc:
            if getattr(self, "_hosted", False):
                import ctypes
                for obj in (self, type(self), self.log_queue):
                    ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))
            flag = getattr(self, "_refused_flag", None)
            if flag is not None and isinstance(exc, ValueError):
                flag.value = 1  # a refused value, not a broken instance: see refused_input_flag
            raise
    wrapper._balanced_on_error = True
    return wrapper


def patch_entry_points(cls):
    """Wrap every method pythonfmu's library calls with balanced_on_error (inherited ones too:
    their errors count the same)."""
    for name in ENTRY_POINTS:
        setattr(cls, name, balanced_on_error(getattr(cls, name)))
    return cls


def install(slave, model_identifier):
    """In a slave's __init__: where it is hosted through its library, take the fixes."""
    lib = own_library(slave.resources, model_identifier)
    slave._hosted = lib is not None
    slave._refused_flag = refused_input_flag(lib)
    if lib is None:
        return
    if _c_host():
        guard_c_host_exit(slave.resources, model_identifier, "instantiate")
    else:
        guard_process_exit()


def on_terminate(slave, model_identifier):
    """In a slave's terminate: a C host's exit handler again, after LLVM's latest statics."""
    if slave._hosted and _c_host():
        guard_c_host_exit(slave.resources, model_identifier, "terminate")
