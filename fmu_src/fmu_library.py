"""The FMU's own shared library in this process, and pythonfmu 0.7's crashes at exit.

Shared by this project's FMUs (each bundles this file beside fmu_base.py; fmu_base.SlaveBase
calls ``install(self, model_identifier)`` in __init__ and ``on_terminate`` in terminate).
Each piece was measured and has a test that fails without it (tests/harness/hosts/test_fmu_hosting.py,
tests/harness/hosts/test_chost_absorber.py):

* own_library: the library this instance was created through (None where the slave class
  is used from Python directly, or at build time: then nothing here does anything);
* refusal_mark: with the status shim (fmu_src/status_shim) a refused value gives
  fmi2Error instead of pythonfmu's fmi2Fatal (pythonfmu_fixes.balanced_on_error sets it);
* fast_arm: the shim's fast path for the every-step calls (a slave hands it its compiled
  communication step);
* guard_process_exit / guard_c_host_exit: pythonfmu's library crashed Python and C hosts at
  exit.

The other pythonfmu 0.7 workarounds (reference counts, one slave class per content, FMI
2.0's call order) are pythonfmu_fixes.py's.  Linux-only: elsewhere own_library is None.
"""
import os
import sys
from pathlib import Path

#: the variable that switches the status shim's fast path off where it is "0" (read at
#: fmi2Instantiate)
FAST_PATH_VARIABLE = "BISTABLE_ABSORBER_FAST_PATH"
#: what this process has registered already (one Python exit handler; C ones per library)
_registered = {"python_exit": False, "c_exit": set()}


#: the Linux binaries' folder: FMI 2.0's name, then FMI 3.0's (fmu3_base.py)
PLATFORM_FOLDERS = ("linux64", "x86_64-linux")


def library_path(resources, model_identifier):
    """The FMU's Linux binary in the extraction that ``resources`` belongs to (the first of
    PLATFORM_FOLDERS that has it: an FMU is of one FMI version)."""
    binaries = Path(resources).parent / "binaries"
    for folder in PLATFORM_FOLDERS:
        path = binaries / folder / f"{model_identifier}.so"
        if path.exists():
            return str(path)
    return str(binaries / PLATFORM_FOLDERS[0] / f"{model_identifier}.so")


#: the libraries found loaded, by path (a library once loaded stays: see guard_process_exit)
_loaded = {}


def own_library(resources, model_identifier):
    """This FMU's library (from this extraction) if it is loaded in this process, else None:
    None also where the slave class is used from Python directly or at build time. Looked
    up once per extraction (fmi2Reset makes a new instance: a sweep asks at every run)."""
    if not sys.platform.startswith("linux") or not resources:
        return None
    path = library_path(resources, model_identifier)
    if path not in _loaded:
        import ctypes
        try:
            _loaded[path] = ctypes.CDLL(path, mode=os.RTLD_NOW | getattr(os, "RTLD_NOLOAD", 0))
        except OSError:
            return None  # not loaded (yet): asked again next time
    return _loaded[path]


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
    down, corrupts the heap: measured, 20 of 20 runs of harness/hosts/c_host/fmi2_host.c with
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


def refusal_mark(lib):
    """The status shim's ``fmi2_status_shim_refuse()`` (fmu_src/status_shim) in the FMU's loaded
    library ``lib``, or None where there is no library or it has no shim.

    Every refusal of a value (a ValueError naming it and the valid range) calls it just before
    the exception leaves; the shim then returns fmi2Error for the call, and logs its message
    as fmi2Error, where pythonfmu alone would say fmi2Fatal.  Other exceptions stay fatal.
    The mark is the calling thread's: the call runs in the host's thread, and another thread
    calling another instance meanwhile never sees it."""
    return _shim_function(lib, "fmi2_status_shim_refuse", [])


def invalid_state_mark(lib):
    """The status shim's ``fmi2_status_shim_invalid_state(why)`` in the FMU's loaded library
    ``lib``, or None (no library, no shim).  Bytes that are no state of this FMU are decoded on
    the slave class, which must not raise (fmu_base.SlaveBase._fmu_state_from_bytes); it
    calls this instead, and the shim's fmi2DeSerializeFMUstate returns fmi2Error with ``why``
    logged.  The mark is the calling thread's, and each library clears its own before it
    decodes: calling the marks of every library loaded is safe."""
    import ctypes
    mark = _shim_function(lib, "fmi2_status_shim_invalid_state", [ctypes.c_char_p])
    return None if mark is None else lambda why: mark(str(why).encode("utf-8", "replace"))


def fast_arm(lib):
    """The status shim's ``fmi2_status_shim_fast_arm(step, output, arrays, dims, live, codes,
    n_codes, inputs_set_slot)`` in the loaded library ``lib`` (fmu_src/status_shim/fast_path.c),
    or None (no library, or a shim without the fast path).  A slave calls it at the end of a
    call it answered, where the instance may step: the shim then answers fmi2DoStep and the
    scalar fmi2GetReal / fmi2SetReal in C (bistable_absorber/fast_path.py) until it forwards
    the next call."""
    import ctypes
    p = ctypes.c_void_p
    return _shim_function(lib, "fmi2_status_shim_fast_arm",
                          [p, p, p, p, p, p, ctypes.c_size_t, ctypes.c_longlong])


def _shim_function(lib, name, argtypes):
    """The status shim's void function ``name`` in the loaded library ``lib``, or None where
    there is no library or it was built without the shim (no compiler: pythonfmu's
    statuses)."""
    if lib is None:
        return None
    try:  # the FMI 3.0 shim exports the same marks as fmi3_* (fmi3_status_shim.c)
        fn = getattr(lib, name) if hasattr(lib, name) else getattr(lib, name.replace("fmi2", "fmi3", 1))
    except AttributeError:
        return None
    fn.restype, fn.argtypes = None, argtypes
    return fn


def install(slave, model_identifier):
    """In a slave's __init__: where it is hosted through its library, take the fixes."""
    lib = own_library(slave.resources, model_identifier)
    slave._hosted = lib is not None
    slave._mark_refused = refusal_mark(lib)
    # BISTABLE_ABSORBER_FAST_PATH=0: every call through the Python slave (a check, a debug aid)
    slave._fast_arm = None if os.environ.get(FAST_PATH_VARIABLE) == "0" else fast_arm(lib)
    invalid = invalid_state_mark(lib)
    if invalid is not None:  # on the class: decoding a state has no instance at hand
        marks = type(slave).__dict__.get("_invalid_state_marks")
        if marks is None:
            marks = type(slave)._invalid_state_marks = {}
        marks.setdefault(id(lib), invalid)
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
