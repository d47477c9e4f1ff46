"""SlaveBase: what every FMU of this project shares on top of pythonfmu 0.7 (bundled into each).

A model is one file, ``fmu_src/models/<Name>/<Name>.py``, that subclasses SlaveBase and says
only what is its own: its variables (``add_parameter``, ``add_input``, ``add_output``, ...),
the rules for their values (``check_value``) and how the FMI lifecycle maps onto its numerics
(``exit_initialization_mode``, ``do_step``, the ``*_model_state`` hooks).  This class owns the
rest, once for all models:

* the bootstrap: ``load_shared`` (the shared files beside this one: pythonfmu_fixes.py,
  fmu_library.py, model_description.py) and ``load_package`` (a bundled package such as the
  absorber's core), each imported under a name keyed by its content;
* variable registration with units; the modelDescription.xml that pythonfmu leaves out
  (UnitDefinitions, units, InitialUnknowns, output dependencies): ``to_xml``
  (model_description.py);
* the value rules FMI 2.0 sets: a parameter is fixed once initialised (``set_parameter``),
  fmi2SetupExperiment's times and tolerance are checked (``setup_experiment``);
* the complete FMU state: saved values, experiment setup and the model's part, every piece
  checked before anything changes (``_set_fmu_state``); serialised as ``.npz`` bytes with a
  JSON part, no pickle (``_fmu_state_to_bytes``);
* every pythonfmu 0.7 workaround: those that need the FMU's own library in the process
  (fmu_library: ``install`` in __init__, ``on_terminate`` in terminate: the exit guards, the
  status shim's fmi2Error) and the others (pythonfmu_fixes: FMI 2.0's call order and
  communication time, ``fmi2_checked``; one slave class per content and the end of
  pythonfmu's second run of the file, ``end_of_slave_file``).

The first and the last lines of a slave file
--------------------------------------------
pythonfmu 0.7 runs a slave file twice per fmi2Instantiate: it imports the module, then
executes the file's text again in the imported module's namespace (globals: the module's,
locals: a new dict; its "findClass" looks for the Fmi2Slave subclass among the new names).
An exception in that second run is not handled there and crashes the host (segfault in
PySlaveInstance's constructor).  So the second run only reuses what the import made and
touches no file: a slave file binds what it loads as ``_x = globals().get("_x") or load()``
(the import loads, the second run finds it in the module's namespace), and ends with

    Name = _base.end_of_slave_file(Name, globals(), locals(), *what_it_loaded)

which binds the one class per content (pythonfmu_fixes.slave_class) and, in the second run,
balances what pythonfmu leaks there (pythonfmu_fixes.finish_second_run: it binds None in the
run's locals, and pythonfmu finds the class through the module's ``__getattr__``; the module
then leaves sys.modules, so that the next instance imports its own file).  The base itself is found by
a few lines at the top of each slave file (it cannot be imported before it is found):
``resources/fmu_base.py`` in the FMU, ``fmu_src/fmu_base.py`` in the source tree.
"""
import hashlib
import importlib.util
import io
import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

_HERE = Path(__file__).resolve().parent


# -- bootstrap ---------------------------------------------------------------------------------
def load_by_content(path, prefix):
    """Import the module file ``path`` under ``<prefix>_<hash of its content>``.

    Two FMUs built from different versions of a shared file (an absorber and a carriage in
    one co-simulation process, or two builds) then never share one module, and two
    instances of the same version share it instead of importing it again."""
    path = Path(path)
    name = f"{prefix}_{hashlib.sha256(path.read_bytes()).hexdigest()[:16]}"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def load_shared(name):
    """The shared module ``name`` (a file beside this one: in the FMU's resources, or
    fmu_src/), imported by content (load_by_content)."""
    return load_by_content(_HERE / f"{name}.py", name)


def load_fixes():
    """pythonfmu_fixes.py: beside this file (in the FMU's resources, or fmu_src/)."""
    return load_shared("pythonfmu_fixes")


fixes = load_fixes()
#: the FMU's own library in this process: the exit guards, the status shim's flag
library = load_shared("fmu_library")
#: what pythonfmu leaves out of modelDescription.xml
model_description = load_shared("model_description")


def shared_path(slave_file, name):
    """A shared piece of the build (``name``, e.g. the core package) for the slave file
    ``slave_file``: beside it in the FMU (resources/), in fmu_src/ in the source tree
    (fmu_src/models/<Name>/<Name>.py).  Looked up from the slave and not from this module,
    which may have been imported from another FMU's extraction (load_by_content)."""
    here = Path(slave_file).resolve().parent
    for path in (here / name, here.parent.parent / name):
        if path.exists():
            return path
    raise FileNotFoundError(f"{name} is neither beside {slave_file} nor in fmu_src/")


def load_package(slave_file, name):
    """Import the bundled package ``name`` from a stable per-user copy keyed by its content.

    numba caches compiled code next to the source file; an FMU is unpacked into a new
    temporary folder by most importers, which would force a recompilation (seconds) in every
    new process.  A copy at a fixed path keeps the cache valid across processes.  The module
    is loaded under its own name (``<name>_fmu_<hash>``) so that it never mixes with an
    installed package of the same name.
    """
    src = shared_path(slave_file, name)
    digest = hashlib.sha256()
    for f in sorted(src.glob("*.py")):
        digest.update(f.name.encode() + f.read_bytes())
    tag = digest.hexdigest()[:16]
    module_name = f"{name}_fmu_{tag}"
    if module_name in sys.modules:
        return sys.modules[module_name]
    base = Path(os.environ.get("BISTABLE_ABSORBER_CACHE")
                or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "bistable_absorber")
    shipped = shipped_compiled_core(src)
    # a self-contained FMU's core, compiled for numba's generic CPU, has a folder of its own:
    # the per-user copy of a default build (compiled for this CPU) keeps its cache
    pkg = base / (f"{tag}-{shipped}" if shipped else tag) / name
    try:
        if not (pkg / "__init__.py").exists():
            base.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(dir=base))
            shutil.copytree(src, tmp / name, ignore=None if shipped else
                            shutil.ignore_patterns("__pycache__"))
            try:
                pkg.parent.mkdir(exist_ok=True)
                os.replace(tmp / name, pkg)  # atomic: parallel processes are safe
            except OSError:
                pass  # another process won the race; its copy is identical
            shutil.rmtree(tmp, ignore_errors=True)
    except OSError:
        pkg = src  # read-only home: run from the bundle (numba then compiles in memory)
    spec = importlib.util.spec_from_file_location(module_name, pkg / "__init__.py",
                                                  submodule_search_locations=[str(pkg)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def shipped_compiled_core(src):
    """The CPU name a self-contained FMU's compiled core (numba's cache, in the bundled
    package's __pycache__) was compiled for, where this process's numba targets that CPU
    (the FMU's own runtime, or a host that lacked numba: the status shim set NUMBA_CPU_NAME);
    else None (the core compiles for this CPU, cached per user)."""
    cpu = os.environ.get("NUMBA_CPU_NAME")
    if cpu and any((Path(src) / "__pycache__").glob("*.nbc")):
        return cpu
    return None


def end_of_slave_file(cls, module_globals, run_locals, *loaded):
    """The last statement of a slave file (see the module docstring): the slave class for
    this content (the file, this module, the fixes and the modules in ``loaded``, e.g. the
    core), patched with FMI 2.0's rules and the workarounds (pythonfmu_fixes.slave_class);
    in pythonfmu's second run, which must not touch a file, the key computed by the import
    is reused and the run is finished (pythonfmu_fixes.finish_second_run)."""
    if run_locals is module_globals:  # the import
        module_globals["_SLAVE_KEY"] = fixes.content_key(
            module_globals["__file__"], __name__, fixes.__name__, library.__name__,
            model_description.__name__, *(m.__name__ for m in loaded))
    cls = fixes.slave_class(cls, module_globals["_SLAVE_KEY"])
    if run_locals is not module_globals:  # None there: pythonfmu finds the class without
        return fixes.finish_second_run(module_globals, run_locals, cls)  # leaking (issue 31)
    return cls


# -- units ---------------------------------------------------------------------------------------
#: FMI UnitDefinitions: unit name -> SI base-unit exponents (model_description.UNITS).
UNITS = model_description.UNITS

P, CP, IN, OUT = (Fmi2Causality.parameter, Fmi2Causality.calculatedParameter,
                  Fmi2Causality.input, Fmi2Causality.output)
FIXED, DISCRETE, CONTINUOUS = Fmi2Variability.fixed, Fmi2Variability.discrete, Fmi2Variability.continuous


class SlaveBase(Fmi2Slave):
    """The FMI plumbing of this project's slaves (see the module docstring).

    A subclass sets ``SAVED_VALUES`` (the parameters and inputs a saved state holds),
    ``STATE_KEYS`` / ``STATE_ARRAYS`` (its own part of a saved state; the keys in
    STATE_ARRAYS hold a dict of numpy arrays or None) and ``DIRECT_FEEDTHROUGH`` (output ->
    the inputs it reads directly; default: none), and implements ``check_value``,
    ``get_model_state``, ``check_model_state`` and ``restore_model_state``."""
    author = "bistable-absorber project"
    version = "0.1.0"

    SAVED_VALUES = ()
    STATE_KEYS = ()
    STATE_ARRAYS = ()
    DIRECT_FEEDTHROUGH = {}

    #: FMI 2.0 lifecycle state (pythonfmu_fixes.fmi2_checked keeps it per instance)
    _fmi2_state, _fmi2_start, _fmi2_time = fixes.INSTANTIATED, 0.0, 0.0
    #: the shim's fmi2_status_shim_fast_arm where hosted with one (fmu_library.install)
    _fast_arm = None

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        library.install(self, self.modelName)
        self.units = {}
        #: fmi2SetupExperiment's arguments (stop and tolerance None where not given)
        self._setup = {"start": 0.0, "stop": None, "tolerance": None}

    # -- variables ------------------------------------------------------------------------------
    def add_real(self, name, unit, description, causality, variability, getter=None,
                 setter=None, initial=None):
        if unit not in UNITS:
            raise ValueError(f"unit {unit!r} of {name} is not in fmu_base.UNITS")
        self.units[name] = unit
        self.register_variable(Real(name, causality=causality, variability=variability,
                                    description=description, getter=getter, setter=setter,
                                    initial=initial))

    def add_integer(self, name, description, causality, variability, getter=None, setter=None):
        self.register_variable(Integer(name, causality=causality, variability=variability,
                                       description=description, getter=getter, setter=setter))

    def add_parameter(self, name, unit, description, integer=False):
        """A fixed parameter, set through set_parameter (an Integer where ``integer``)."""
        if integer:
            self.add_integer(name, description, P, FIXED,
                             setter=lambda v: self.set_parameter(name, int(v)))
        else:
            self.add_real(name, unit, description, P, FIXED,
                          setter=lambda v: self.set_parameter(name, float(v)))

    def add_input(self, name, unit, description, setter=None):
        """A continuous input; by default any value check_value accepts, at any time."""
        if setter is None:
            def setter(v):
                setattr(self, name, self.check_value(name, v))
        self.add_real(name, unit, description, IN, CONTINUOUS, setter=setter)

    def add_output(self, name, unit, description, getter):
        self.add_real(name, unit, description, OUT, CONTINUOUS, getter=getter)

    # -- values -----------------------------------------------------------------------------------
    @property
    def initialised(self):
        """Whether fmi2ExitInitializationMode has been passed (the run has begun)."""
        return self._fmi2_state in fixes.INITIALISED_STATES

    def check_value(self, name, value):
        """``value`` for parameter or input ``name``, if it is valid; ValueError naming the value
        and the valid range otherwise.  The rule for fmi2Set* and a restored state alike."""
        return fixes.finite_value(value, f"parameter {name}")

    def value_in_use(self, name):
        """The value of parameter ``name`` the run uses (after initialisation)."""
        return getattr(self, name)

    def parameter_changed(self, name):
        """Called after parameter ``name`` was set before initialisation."""

    def check_set_together(self, names):
        """After one fmi2Set* call set the variables ``names`` (each valid alone): ValueError
        where their values together are not (the call is then undone: fmi2_checked)."""

    def set_parameter(self, name, value):
        """fmi2Set* of a parameter: checked before initialisation; after it, only the value in
        use is accepted (and changes nothing)."""
        if self.initialised:
            in_use = self.value_in_use(name)
            if value != in_use:
                raise ValueError(f"parameter {name} cannot change after initialisation "
                                 f"(in use: {in_use!r}, refused: {value!r}); "
                                 "use fmi2Reset to start over")
            return
        setattr(self, name, self.check_value(name, value))
        self.parameter_changed(name)

    def check_tolerance(self, tolerance):
        """fmi2SetupExperiment's tolerance, if the model uses one: ValueError if it is invalid."""

    # -- lifecycle --------------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        # startTime is checked finite by fmi2_checked before this runs
        for name, value in (("startTime", start_time), ("stopTime", stop_time)):
            if value is not None and not math.isfinite(value):
                raise ValueError(f"fmi2SetupExperiment: {name} = {value!r} is invalid: must be finite")
        if stop_time is not None and stop_time <= start_time:
            raise ValueError(f"fmi2SetupExperiment: stopTime = {stop_time!r} must be > startTime = {start_time!r}")
        if tolerance is not None:
            self.check_tolerance(tolerance)
        self._setup = {"start": float(start_time), "stop": stop_time, "tolerance": tolerance}

    def terminate(self):
        library.on_terminate(self, self.modelName)

    def before_fmi_call(self):
        """First thing in every FMI call the slave answers (pythonfmu_fixes.fmi2_checked): a
        model with a fast path (the status shim answering calls in C) takes over here what
        it did since the slave's last call."""

    def after_fmi_call(self):
        """Last thing in every FMI call the slave answers, whatever its outcome: a model with
        a fast path hands it the instance here where the instance may step (after calling
        this).  Here: a do_step that set ``_step_end`` (the time it reached) makes that the
        FMU's time where the checks' currentCommunicationPoint + communicationStepSize lies
        behind it (pythonfmu_fixes.fmi2_checked sets that sum: a matching communication
        point behind the FMU's time with a tiny step would set time back)."""
        end = self.__dict__.pop("_step_end", None)
        if end is not None and self._fmi2_state == fixes.STEP_COMPLETE and end > self._fmi2_time:
            self._fmi2_time = end

    # -- the status shim's fast path (fmu_src/status_shim/fast_path.c) ------------------------
    def may_arm_fast_path(self):
        """Whether the shim's fast path may take the instance now: hosted through a shim that
        has one (fmu_library.fast_arm), and in a state where it may step.  (The shim disarmed
        it when it forwarded the call that is ending.)"""
        return self._fast_arm is not None and self._fmi2_state == fixes.STEP_COMPLETE

    def fast_path_codes(self, outputs, inputs):
        """By value reference, what the shim's fast path answers (the ``codes`` it is armed
        with): k >= 0 for an output its callback computes as k (``outputs``: name -> k),
        -2 - slot for an input it stores at live[slot] (``inputs``: name -> slot), -1 for
        neither (the call goes to the slave)."""
        codes = np.full(max(self.vars) + 1, -1, dtype=np.int64)
        for vr, var in self.vars.items():
            if var.causality == OUT and var.name in outputs:
                codes[vr] = outputs[var.name]
            elif var.causality == IN and var.name in inputs:
                codes[vr] = -2 - inputs[var.name]
        return codes

    # -- model description: what pythonfmu leaves out --------------------------------------------
    def to_xml(self, model_options=dict()):
        """pythonfmu's modelDescription plus units, UnitDefinitions, InitialUnknowns and the
        outputs' dependencies (none, or DIRECT_FEEDTHROUGH's inputs), and start values that
        round-trip: model_description.py."""
        root = super().to_xml(model_options)  # sets each variable's start from its getter
        starts = {v.name: v.start for v in self.vars.values()
                  if isinstance(v, Real) and v.start is not None}
        return model_description.complete(root, self.units, self.DIRECT_FEEDTHROUGH, starts)

    # -- complete state (rollback by a master) ----------------------------------------------------
    def get_model_state(self):
        """The model's part of a saved state: a dict with the keys STATE_KEYS."""
        return {}

    def check_model_state(self, state, values, started):
        """What restore_model_state needs from ``state`` (a saved state of unknown origin, its
        saved values already checked: ``values``; ``started``: saved after initialisation),
        checked against this instance; ValueError naming the first thing wrong.  Changes
        nothing."""

    def restore_model_state(self, checked):
        """Apply check_model_state's result (after the saved values are restored)."""

    def _get_fmu_state(self):
        return {"model": type(self).__name__,
                "params": {k: getattr(self, k) for k in self.SAVED_VALUES},
                "setup": dict(self._setup), **self.get_model_state()}

    def _set_fmu_state(self, state):
        # Everything is checked (against this instance) before anything changes: a refused
        # state leaves the instance as it was.  The FMI part ("fmi2": its lifecycle state and
        # times) was checked by pythonfmu_fixes.fmi2_checked, which restores it afterwards.
        def bad(what):
            return ValueError(f"fmi2SetFMUstate: {what}; the instance is unchanged")

        keys = {"model", "params", "setup", "fmi2", *self.STATE_KEYS}
        if state.get("model") != type(self).__name__:
            raise bad(f"a state of the model {state.get('model')!r}, not of "
                      f"{type(self).__name__!r}")
        if set(state) != keys:
            raise bad(f"not a state of this FMU (missing {sorted(keys - set(state))}, unknown "
                      f"{sorted(set(state) - keys)})")
        params = state["params"]
        if not isinstance(params, dict) or set(params) != set(self.SAVED_VALUES):
            raise bad(f"not a state of this FMU: the saved parameters are not this FMU's "
                      f"{list(self.SAVED_VALUES)}")
        try:
            values = {k: self.check_value(k, params[k]) for k in self.SAVED_VALUES}
            setup = self._checked_setup(state["setup"])
            started = state["fmi2"]["state"] in fixes.INITIALISED_STATES
            checked = self.check_model_state(state, values, started)
        except (ArithmeticError, ValueError, TypeError) as exc:
            raise bad(str(exc)) from None
        for k, v in values.items():
            setattr(self, k, v)
        self._setup = setup
        self.restore_model_state(checked)

    def _checked_setup(self, setup):
        if not isinstance(setup, dict) or set(setup) != {"start", "stop", "tolerance"}:
            raise ValueError(f"saved experiment setup {setup!r} is invalid")
        start = fixes.finite_value(setup["start"], "saved startTime")
        stop, tol = setup["stop"], setup["tolerance"]
        if stop is not None and not fixes.finite_value(stop, "saved stopTime") > start:
            raise ValueError(f"saved stopTime {stop!r} is not > startTime {start!r}")
        if tol is not None:
            self.check_tolerance(tol)
        return {"start": start, "stop": None if stop is None else float(stop),
                "tolerance": None if tol is None else float(tol)}

    @classmethod
    def _fmu_state_to_bytes(cls, state):
        """Serialise without pickle: the arrays of STATE_ARRAYS to .npz, the rest to JSON
        (floats round-trip exactly)."""
        # never raise on the class (see _fmu_state_from_bytes): a state that failed to
        # deserialize (or any other that cannot be written) gives b"", which stays invalid
        try:
            if "invalid" in state:
                return b""
            arrays = {}
            meta = dict(state)
            for key in cls.STATE_ARRAYS:
                group = meta.pop(key)
                arrays.update({} if group is None else {f"{key}.{k}": v for k, v in group.items()})
                meta[f"has_{key}"] = group is not None
            buf = io.BytesIO()
            np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
                     **arrays)
            return buf.getvalue()
        except Exception:
            return b""

    @classmethod
    def _fmu_state_from_bytes(cls, data):
        # Called on the class: an exception here would release the instance's references
        # too (see pythonfmu_fixes.balanced_on_error) with no instance at hand to balance
        # them, so bad bytes give a state that fmi2SetFMUstate refuses instead.
        try:
            with np.load(io.BytesIO(bytes(data)), allow_pickle=False) as z:
                meta = json.loads(z["__meta__"].tobytes().decode())
                for key in cls.STATE_ARRAYS:
                    group = {k[len(key) + 1:]: z[k].copy() for k in z.files
                             if k.startswith(key + ".")}
                    meta[key] = group if meta.pop(f"has_{key}") else None
            return meta
        except Exception as exc:
            why = (f"fmi2DeSerializeFMUstate: not a serialized state of this FMU "
                   f"({len(data)} bytes): {type(exc).__name__}: {exc}")
            for mark in getattr(cls, "_invalid_state_marks", {}).values():
                mark(why)  # the status shim refuses it now (fmu_library.invalid_state_mark)
            return {"invalid": why}

    # -- messages ---------------------------------------------------------------------------------
    def discard(self, message):
        """Log ``message`` as fmi2Discard; do_step then returns False (fmi2Discard)."""
        self.log(message, Fmi2Status.discard)
        return False

    def warn(self, message):
        self.log(message, Fmi2Status.warning)
