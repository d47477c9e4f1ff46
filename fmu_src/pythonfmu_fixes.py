"""Workarounds for pythonfmu 0.7, shared by this project's FMUs (each bundles this file).

Each was measured and has a test that fails without it (tests/harness/hosts/test_fmu_hosting.py,
tests/fmu/test_fmu.py, tests/fmu/test_fmu_hostile.py):

* balanced_on_error: an exception leaving a slave method made pythonfmu release its
  references to the instance, its class and its log queue once too often;
* slave_class / finish_second_run: pythonfmu's library kept every instantiation's slave class
  (and through it the whole module) alive, and released the module's namespace once too often;
  it also kept a list and ~12 strings per instantiation for the classes it found (issue 31);
* fmi2_checked: FMI 2.0's Co-Simulation state machine, communication times and value
  references, which pythonfmu leaves to the slave (tests/fmu/test_fmu_hostile.py).

The workarounds that need the FMU's own library in the process (the crashes at exit, the
status shim's fmi2Error for a refused value) are fmu_library.py's.  fmu_base.SlaveBase
(fmu_src/fmu_base.py) applies them all to every slave of fmu_src/models/: a slave file ends
with ``fmu_base.end_of_slave_file``, i.e. ``slave_class(Cls, key)`` and, in pythonfmu's
second run of the file, ``finish_second_run(globals(), locals(), Cls)``.  The
reference-count guard does nothing where the instance was not created through the FMU's own
library.
"""
import functools
import hashlib
import math
import sys
from pathlib import Path

#: the slave class of each content, made once per process (slave_class)
_registered = {}


#: the slave methods pythonfmu's library calls on an instance (fmi2SetupExperiment, ...)
ENTRY_POINTS = (
    "setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step",
    "terminate", "set_real", "set_integer", "set_boolean", "set_string", "get_real",
    "get_integer", "get_boolean", "get_string", "_get_fmu_state", "_set_fmu_state")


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
            mark = getattr(self, "_mark_refused", None)
            if mark is not None and isinstance(exc, ValueError):
                mark()  # a refused value, not a broken instance: fmu_library.refusal_mark
            raise
    wrapper._balanced_on_error = True
    return wrapper


def patch_entry_points(cls):
    """Wrap every method pythonfmu's library calls with fmi2_checked and balanced_on_error
    (inherited ones too: their errors count the same)."""
    cls._fmi2_state, cls._fmi2_start, cls._fmi2_time = INSTANTIATED, 0.0, 0.0
    for name in ENTRY_POINTS:
        method = getattr(cls, name)
        if not getattr(method, "_balanced_on_error", False):
            setattr(cls, name, balanced_on_error(fmi2_checked(name, method)))
    return cls


# -- FMI 2.0 Co-Simulation: call order, communication time, value references ---------------
# pythonfmu 0.7 passes every call to the slave whatever the state of the instance, and a
# slave method can only return (fmi2OK, or fmi2Discard for a do_step that returns False) or
# raise (fmi2Fatal; fmi2Error for a ValueError with the status shim).  So a doStep going back
# in time, skipping a gap, or coming after fmi2Terminate returned fmi2OK, and a setReal on an
# output or an unknown value reference was fmi2Fatal (TypeError, KeyError).  fmi2_checked
# implements FMI 2.0's state machine (section 4.2.4) in front of the slave's methods; a call
# it refuses raises ValueError (fmi2Error, logged) and changes nothing.

INSTANTIATED, INITIALIZATION_MODE, STEP_COMPLETE, STEP_FAILED, TERMINATED = (
    "instantiated", "initializationMode", "stepComplete", "stepFailed", "terminated")
STATES = (INSTANTIATED, INITIALIZATION_MODE, STEP_COMPLETE, STEP_FAILED, TERMINATED)
#: the states after fmi2ExitInitializationMode (the slave has begun its run)
INITIALISED_STATES = (STEP_COMPLETE, STEP_FAILED, TERMINATED)
_SETTABLE = (INSTANTIATED, INITIALIZATION_MODE, STEP_COMPLETE)

#: slave method -> (FMI function, the states in which FMI 2.0 allows it, None: any)
CALLS = {
    "setup_experiment": ("fmi2SetupExperiment", (INSTANTIATED,)),
    "enter_initialization_mode": ("fmi2EnterInitializationMode", (INSTANTIATED,)),
    "exit_initialization_mode": ("fmi2ExitInitializationMode", (INITIALIZATION_MODE,)),
    "do_step": ("fmi2DoStep", (STEP_COMPLETE,)),  # after fmi2Discard: fmi2SetFMUstate first
    "terminate": ("fmi2Terminate", (STEP_COMPLETE, STEP_FAILED)),
    "set_real": ("fmi2SetReal", _SETTABLE), "set_integer": ("fmi2SetInteger", _SETTABLE),
    "set_boolean": ("fmi2SetBoolean", _SETTABLE), "set_string": ("fmi2SetString", _SETTABLE),
    # getters in any state (FMI 2.0 has none in "instantiated"; hosts read N and start values)
    "get_real": ("fmi2GetReal", None), "get_integer": ("fmi2GetInteger", None),
    "get_boolean": ("fmi2GetBoolean", None), "get_string": ("fmi2GetString", None),
    "_get_fmu_state": ("fmi2GetFMUstate", None), "_set_fmu_state": ("fmi2SetFMUstate", None),
}
#: the state a successful call leads to (do_step: STEP_FAILED where it returns False)
_AFTER = {"enter_initialization_mode": INITIALIZATION_MODE,
          "exit_initialization_mode": STEP_COMPLETE, "do_step": STEP_COMPLETE,
          "terminate": TERMINATED}


def same_time(t, now):
    """Whether a currentCommunicationPoint t is the FMU's time ``now`` (float round-off: the
    master sums its steps in its own order)."""
    return abs(t - now) <= 1e-12 * max(1.0, abs(now))


def finite_value(value, what):
    """float(value) if it is a finite number (not a bool); ValueError naming ``what``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} = {value!r} is invalid: must be a finite number") from None
    if isinstance(value, bool) or not math.isfinite(v):
        raise ValueError(f"{what} = {value!r} is invalid: must be a finite number")
    return v


def _check_references(slave, name, vrs):
    """Refuse an unknown value reference, one of another type, and a setter on a variable that
    cannot be set (pythonfmu: KeyError or TypeError, fmi2Fatal).  The references each call may
    take are found once per instance: a master calls fmi2GetReal every communication step."""
    valid = slave.__dict__.get("_valid_references")
    if valid is None:
        valid = slave._valid_references = {}
    if name not in valid:
        valid[name] = frozenset(vr for vr in slave.vars if _reference_problem(slave, name, vr) is None)
    if valid[name].issuperset(vrs):
        return
    for vr in vrs:
        problem = _reference_problem(slave, name, vr)
        if problem:
            raise ValueError(problem)


def _reference_problem(slave, name, vr):
    """Why ``vr`` cannot be passed to the slave method ``name``, or None."""
    from pythonfmu.enums import Fmi2Causality, Fmi2Variability
    fmi_name = CALLS[name][0]
    kind = name.split("_")[1].capitalize()  # Real, Integer, Boolean, String
    var = slave.vars.get(vr)
    if var is None:
        return (f"{fmi_name}: value reference {vr!r} is unknown: this FMU's value "
                f"references are 0..{len(slave.vars) - 1}")
    if type(var).__name__ != kind:
        return (f"{fmi_name}: value reference {vr} is {var.name!r}, a "
                f"{type(var).__name__} variable, not {kind}")
    if name.startswith("set_") and (
            var.causality not in (Fmi2Causality.parameter, Fmi2Causality.input)
            or var.variability == Fmi2Variability.constant or var.setter is None):
        what = ("a constant" if var.variability == Fmi2Variability.constant
                else f"of causality {var.causality.name}")
        return (f"{fmi_name}: {var.name!r} (value reference {vr}) is {what} and "
                "cannot be set: only parameters and inputs can")
    return None


def _check_step(slave, current_time, step_size):
    now = slave._fmi2_time
    t = finite_value(current_time, "fmi2DoStep: currentCommunicationPoint")
    h = finite_value(step_size, "fmi2DoStep: communicationStepSize")
    if h <= 0:
        raise ValueError(f"fmi2DoStep: communicationStepSize = {step_size!r} is invalid: must "
                         "be > 0")
    if not same_time(t, now):
        raise ValueError(f"fmi2DoStep: currentCommunicationPoint = {t!r} is not the FMU's "
                         f"current time {now!r} ({'back in time' if t < now else 'a gap'}); "
                         "to repeat a step, restore a state saved there with fmi2SetFMUstate")


def _saved_lifecycle(state):
    """The lifecycle part of a saved state (see fmi2_checked), validated."""
    if not isinstance(state, dict):
        raise ValueError(f"fmi2SetFMUstate: not a state of this FMU (a {type(state).__name__})")
    if "invalid" in state:
        raise ValueError(str(state["invalid"]))
    saved = state.get("fmi2")
    if not isinstance(saved, dict) or set(saved) != {"state", "start", "time"}:
        raise ValueError("fmi2SetFMUstate: the state has no valid 'fmi2' part (state, start, "
                         "time): not a state of this FMU")
    if saved["state"] not in STATES:
        raise ValueError(f"fmi2SetFMUstate: saved FMI state {saved['state']!r} is invalid: "
                         f"one of {', '.join(STATES)}")
    return (saved["state"], finite_value(saved["start"], "fmi2SetFMUstate: saved start time"),
            finite_value(saved["time"], "fmi2SetFMUstate: saved time"))


def fmi2_checked(name, method):
    """``method`` (the slave's ``name``) behind FMI 2.0's Co-Simulation rules (see above).

    The instance's FMI state (``_fmi2_state``), start time and current communication time
    (``_fmi2_start``, ``_fmi2_time``) live on the instance; fmi2Reset makes a new instance
    (pythonfmu), so it starts again in "instantiated".  They are part of the saved FMU state
    (key "fmi2"): fmi2SetFMUstate brings them back with the rest."""
    fmi_name, allowed = CALLS[name]

    @functools.wraps(method)
    def checked(self, *args, **kwargs):
        # the slave takes over what the shim's fast path did since its last call, and hands
        # the instance back to it when this call is done (SlaveBase.before_fmi_call)
        self.before_fmi_call()
        try:
            return _checked_call(self, args, kwargs)
        finally:
            self.after_fmi_call()

    def _checked_call(self, args, kwargs):
        state = self._fmi2_state
        if allowed is not None and state not in allowed:
            raise ValueError(f"{fmi_name} is not allowed in FMI state {state!r} (FMI 2.0: only "
                             f"in {' or '.join(repr(s) for s in allowed)})"
                             + ("; after fmi2Discard, restore a saved state with "
                                "fmi2SetFMUstate or use fmi2Reset" if state == STEP_FAILED
                                else "; use fmi2Reset to start over"))
        if name == "do_step":
            _check_step(self, *args)
        elif name == "setup_experiment":
            finite_value(args[0] if args else kwargs["start_time"],
                         "fmi2SetupExperiment: startTime")
        elif name.startswith(("set_", "get_")):
            _check_references(self, name, args[0])
        elif name == "_set_fmu_state":
            saved = _saved_lifecycle(args[0])
        # a vector fmi2Set* is all or nothing (pythonfmu sets element by element: a refusal at
        # element k kept 0..k-1); the setters only rebind the instance's attributes, so those
        # as they were are all there is to restore
        before = dict(self.__dict__) if name.startswith("set_") else None
        try:
            result = method(self, *args, **kwargs)
            if before is not None:  # values that are only valid together (SlaveBase)
                self.check_set_together([self.vars[vr].name for vr in args[0]])
        except ArithmeticError as exc:  # overflow, division by zero: a value problem, fmi2Error
            _restore(self, before)
            raise ValueError(f"{fmi_name}: numerical failure ({type(exc).__name__}: "
                             f"{exc})") from None
        except (KeyError, TypeError, AttributeError, IndexError) as exc:
            _restore(self, before)
            if name != "_set_fmu_state":
                raise
            raise ValueError(f"fmi2SetFMUstate: not a state of this FMU ({type(exc).__name__}: "
                             f"{exc})") from None
        except BaseException:
            _restore(self, before)
            raise
        if name == "setup_experiment":
            self._fmi2_start = float(args[0] if args else kwargs["start_time"])
        elif name == "exit_initialization_mode":
            self._fmi2_time = self._fmi2_start
        elif name == "do_step":
            if not result:
                self._fmi2_state = STEP_FAILED
                return result
            self._fmi2_time = float(args[0]) + float(args[1])
        elif name == "_get_fmu_state":
            result["fmi2"] = {"state": self._fmi2_state, "start": self._fmi2_start,
                              "time": self._fmi2_time}
        elif name == "_set_fmu_state":
            self._fmi2_state, self._fmi2_start, self._fmi2_time = saved
        if name in _AFTER:
            self._fmi2_state = _AFTER[name]
        return result
    return checked


def _restore(slave, attributes):
    """Put back the instance's attributes as a refused fmi2Set* found them (None: nothing)."""
    if attributes is not None:
        slave.__dict__.clear()
        slave.__dict__.update(attributes)


# -- one slave class per content, however often pythonfmu runs the file ---------------------
def content_key(path, *extra):
    """A key for a slave file's content (and whatever else it depends on, e.g. its core)."""
    digest = hashlib.sha256(Path(path).read_bytes())
    for item in extra:
        digest.update(str(item).encode())
    return digest.hexdigest()[:16]


def slave_class(cls, key):
    """The slave class for this content: the first one made in this process (patched with
    patch_entry_points), whichever run of the file asks.

    Root cause of a leak of ~170 kB per fmi2Instantiate (measured: 1,000 instantiate+free
    cycles in one fmpy process grew the resident memory by 169 MB, 73 functions and 2 classes
    more per cycle, beyond gc's reach; now 2-3 MB, tests/fmu/test_fmu_hostile_states.py): pythonfmu
    0.7's fmi2Instantiate imports the slave module, executes the file's
    text a second time (globals: the module's namespace, locals: a new dict), and looks for
    the Fmi2Slave subclass among the new locals by listing each class's __mro__
    (PySequence_List) -- a list it never releases.  So every class that second run defined
    stayed alive, and through its methods' __globals__ the whole module of that
    instantiation.  With this function each run binds the one class instead, so the leaked
    list holds an object that lives anyway; the classes the runs define are garbage.
    """
    registry = _registered
    if key not in registry:
        registry[key] = patch_entry_points(cls)
    return registry[key]


def finish_second_run(module_globals, run_locals, cls):
    """The end of pythonfmu 0.7's second run of a slave file (``locals() is not globals()``);
    returns what the run's last statement binds in its locals (None: see below).  ``cls``:
    the slave class (slave_class), or its name.

    * pythonfmu releases the module's namespace (from PyModule_GetDict, a borrowed reference)
      after the run: measured, one reference fewer after every fmi2Instantiate.  The missing
      one is taken here, so the namespace lives as long as its module (and its functions);
    * pythonfmu's findClass lists the __mro__ of every class among the run's locals and
      never releases the list, nor the repr of each class in it, nor that repr's UTF-8
      bytes (measured, issue 31: ~14 objects, 1.0-1.2 kB, per fmi2Instantiate; 6 MB over
      5,000 cycles).  So the run leaves no class in its locals at all: they are emptied, and
      the slave file's last statement binds None there (fmu_base.end_of_slave_file returns
      this function's result).  findClass then finds no class and asks the module for the
      attribute named "" -- the module's ``__getattr__`` (PEP 562), set here, answers it
      with the slave class; any other missing name stays an AttributeError;
    * pythonfmu inserts the resources folder at the front of sys.path on every
      fmi2Instantiate: a repeated entry is removed (it kept growing, one per instance);
    * the module leaves sys.modules: the next instance, typically a new extraction of the
      FMU with this folder already deleted, imports its own file (slave_class shares the class
      where the content is the same).  Another thread importing the module meanwhile (another
      extraction) then failed ("[ctor] findClass 'BistableAbsorber'", a KeyError): the status
      shim runs every pythonfmu instantiation in the process under one lock
      (fmu_src/status_shim/instantiate_lock.c).
    """
    import ctypes
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(module_globals))
    if isinstance(cls, str):  # a slave file of before issue 31: its class stays in the locals
        found = run_locals[cls]
        run_locals.clear()
        run_locals[cls] = found
        result = found
    else:
        run_locals.clear()
        module_globals["__getattr__"] = _slave_class_getattr(cls, module_globals.get("__name__"))
        result = None
    if sys.path and sys.path.count(sys.path[0]) > 1:
        first = sys.path[0]
        sys.path[1:] = [p for p in sys.path[1:] if p != first]
    name = module_globals.get("__name__")
    if getattr(sys.modules.get(name), "__dict__", None) is module_globals:
        del sys.modules[name]
    return result


def _slave_class_getattr(cls, module_name):
    """A slave module's ``__getattr__`` (PEP 562): ``cls`` for the name "", which pythonfmu's
    findClass asks for when the second run left it no class (finish_second_run)."""
    def __getattr__(name):
        if name == "":
            return cls
        raise AttributeError(f"module {module_name!r} has no attribute {name!r}")
    return __getattr__
