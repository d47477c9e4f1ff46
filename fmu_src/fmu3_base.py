"""Fmi3Face: a slave of this project (fmu_base.SlaveBase, FMI 2.0) behind FMI 3.0 (pythonfmu3).

The FMI 3.0 build of a model is its FMI 2.0 slave class with this mixin in front (the model
folder's ``<Name>3.py``: ``class Name(Fmi3Face, Name2, Fmi3Slave)``), so both versions run one
model: the same variables (declared once, by the FMI 2.0 slave), the same value checks, FMI
state machine, saved states and numerics, and so the same numbers bit for bit.  What this
module adds is the FMI 3.0 view of it:

* the variables (``Fmi3Variable``, ``fmi3_variables``): Real -> Float64, Integer -> Int32,
  ``N`` -> a UInt64 structural parameter; the per-layer variables ``name[1]`` .. ``name[N]``
  of FMI 2.0 -> one Float64 array ``name`` of dimension N (element i at index i - 1: the
  2.0 variable ``name[i]``); ``time``, the independent variable FMI 3.0 asks for, first
  (value reference 0).  The modelDescription is written from the FMI 2.0 one the slave
  already makes (units, start values that round-trip, dependencies): ``to_xml``;
* the calls pythonfmu3's library makes (get/set_float64, int32, uint64, ...; lifecycle;
  states) mapped onto the FMI 2.0 slave's checked methods (pythonfmu_fixes.fmi2_checked),
  with FMI 3.0 value references checked here first and FMI 3.0 names in every message;
* pythonfmu3 0.3.4 workarounds (docs/fmu.md lists them): its fmi3EnterInitializationMode
  drops tolerance, startTime and stopTime (the status shim keeps them for the slave:
  ``fmi3_status_shim_experiment``); its getters copy as many values as the host asks for,
  whatever the variables hold (the shim passes nValues: ``fmi3_status_shim_values``); it
  reads a ``debug`` field from every log message (pythonfmu 0.7's have none: ``log``) and a
  ctypes.c_uint64 from every UInt64 value (``get_uint64``); its C++ layer releases the class,
  the instance and the log queue after every exception, as pythonfmu 0.7's did
  (pythonfmu_fixes.balanced_on_error, reused); it inserts the resources folder into sys.path
  at every instantiation and imports the slave file once per process by its name (``__init__``).
"""
import ctypes
import functools
import re
import sys
from pathlib import Path

from pythonfmu3 import Fmi3Slave, Fmi3Status, Fmi3StepResult  # noqa: F401  (Fmi3Slave: the
# slave file's base, which pythonfmu3 looks for)
from pythonfmu3.logmsg import LogMsg



def _load_beside(name):
    """``<name>.py`` beside this file, imported under a name keyed by its content (as
    fmu_base.load_by_content), now: a module imported later would be looked for beside the
    first copy of this file imported in the process, which may be gone (another extraction)."""
    import hashlib
    import importlib.util
    path = Path(__file__).resolve().parent / f"{name}.py"
    key = f"{name}_{hashlib.sha256(path.read_bytes()).hexdigest()[:16]}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, path)
        sys.modules[key] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[key])
    return sys.modules[key]


#: what do_step returns to pythonfmu3's library
_STEP_OK, _STEP_DISCARD = Fmi3StepResult(Fmi3Status.ok), Fmi3StepResult(Fmi3Status.discard)
#: the FMI 3.0 modelDescription writer (build time)
model_description3 = _load_beside("model_description3")
#: pythonfmu 0.7's per-element name of an array element: ``name[i]``
_ELEMENT = re.compile(r"^(\w+)\[(\d+)\]$")
#: the FMI 2.0 slave's name of a call -> FMI 3.0's, for the messages of the shared checks
_FMI3_NAMES = [
    ("fmi2SetupExperiment", "fmi3EnterInitializationMode"), ("fmi2SetReal", "fmi3SetFloat64"),
    ("fmi2GetReal", "fmi3GetFloat64"), ("fmi2SetInteger", "fmi3SetInt32"),
    ("fmi2GetInteger", "fmi3GetInt32"), ("fmi2GetFMUstate", "fmi3GetFMUState"),
    ("fmi2SetFMUstate", "fmi3SetFMUState"), ("fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"),
    ("FMI 2.0", "FMI 3.0"), ("'stepComplete'", "'stepMode'"), ("'stepFailed'", "'stepDiscarded'"),
]
#: any other FMI 2.0 function or status name (fmi2Reset, fmi2Discard, ...): FMI 3.0's is the
#: same after its prefix; a saved state's key 'fmi2' is not a name of the standard and stays
_FMI2_NAME = re.compile(r"\bfmi2(?=[A-Z])")


def fmi3_message(text):
    """A message of the FMI 2.0 slave in FMI 3.0's words (its function and state names)."""
    for old, new in _FMI3_NAMES:
        text = text.replace(old, new)
    return _FMI2_NAME.sub("fmi3", text)


class Fmi3Variable:
    """One FMI 3.0 variable: its FMI 2.0 variables ``vrs2`` (one, N for an array, none for
    ``time``), type, causality and the rest of its modelDescription entry."""

    def __init__(self, name, vr, type_, vrs2, causality, variability, description,
                 initial=None, array=False):
        self.name, self.vr, self.type, self.vrs2 = name, vr, type_, list(vrs2)
        self.causality, self.variability, self.initial = causality, variability, initial
        self.description, self.array = description, array

    @property
    def settable(self):
        return self.causality in ("parameter", "structuralParameter", "input")


def fmi3_variables(slave, array_descriptions):
    """The FMI 3.0 variables of the FMI 2.0 slave ``slave`` (its ``vars``), in its order:
    ``time`` first, then each variable, the elements name[1]..name[N] of an array as one
    Float64 array ``name`` (described by ``array_descriptions[name]``) where its first element
    stood.  Integer ``N`` is the structural parameter the arrays' dimension refers to."""
    out = [Fmi3Variable("time", 0, "Float64", (), "independent", "continuous",
                        "simulation time (the FMU's current communication point)")]
    arrays = {}
    for vr2, v in slave.vars.items():
        match = _ELEMENT.match(v.name)
        if match and match.group(1) in array_descriptions:
            name = match.group(1)
            if name not in arrays:
                arrays[name] = Fmi3Variable(name, len(out), "Float64", (), v.causality.name,
                                            v.variability.name, array_descriptions[name],
                                            v.initial and v.initial.name, array=True)
                out.append(arrays[name])
            if int(match.group(2)) != len(arrays[name].vrs2) + 1:
                raise ValueError(f"{v.name} is out of order: arrays are declared element by element")
            arrays[name].vrs2.append(vr2)
            continue
        kind = type(v).__name__
        if v.name == "N" and kind == "Integer":
            type_, causality = "UInt64", "structuralParameter"
        else:
            type_, causality = {"Real": "Float64", "Integer": "Int32"}[kind], v.causality.name
        out.append(Fmi3Variable(v.name, len(out), type_, (vr2,), causality, v.variability.name,
                                v.description, v.initial and v.initial.name))
    return out


def _shim_function(lib, name, restype, argtypes):
    """The FMI 3.0 status shim's function ``name`` in the FMU's loaded library, or None."""
    fn = getattr(lib, name, None) if lib is not None else None
    if fn is not None:
        fn.restype, fn.argtypes = restype, argtypes
    return fn


#: the slave methods pythonfmu3's library calls -> their FMI 3.0 function
_FMI3_FUNCTION = {
    "get_float64": "fmi3GetFloat64", "get_int32": "fmi3GetInt32", "get_uint64": "fmi3GetUInt64",
    "get_int64": "fmi3GetInt64", "get_boolean": "fmi3GetBoolean", "get_string": "fmi3GetString",
    "set_float64": "fmi3SetFloat64", "set_int32": "fmi3SetInt32", "set_uint64": "fmi3SetUInt64",
    "set_int64": "fmi3SetInt64", "set_boolean": "fmi3SetBoolean", "set_string": "fmi3SetString",
    "enter_initialization_mode": "fmi3EnterInitializationMode",
    "exit_initialization_mode": "fmi3ExitInitializationMode", "do_step": "fmi3DoStep",
    "terminate": "fmi3Terminate", "_get_fmu_state": "fmi3GetFMUState",
    "_set_fmu_state": "fmi3SetFMUState"}
#: what Configuration Mode allows (FMI 3.0 section 2.3.3: fmi3Set{VariableType} of structural
#: parameters, here N, fmi3UInt64), besides fmi3ExitConfigurationMode (routed through
#: set_int64, see Fmi3Face.set_int64); the getters, which this FMU answers in every state
_IN_CONFIGURATION = ("set_uint64", "set_int64", "get_float64", "get_int32", "get_uint64",
                     "get_int64", "get_boolean", "get_string")


def _configuration_refusal(name):
    return ValueError(f"{_FMI3_FUNCTION[name]} is not allowed in Configuration Mode (FMI 3.0: "
                      "there only fmi3Set{VariableType} of structural parameters, this FMU's N, "
                      "and fmi3ExitConfigurationMode); call fmi3ExitConfigurationMode first")


def _entry(method):
    """A method pythonfmu3's library calls: the FMI 2.0 slave's refusals in FMI 3.0's words,
    and FMI 3.0's Configuration Mode (_IN_CONFIGURATION).  fmi3_class then puts
    pythonfmu_fixes.balanced_on_error around it (the references pythonfmu3 releases after an
    exception taken back, a refused value marked as one)."""
    name = method.__name__

    @functools.wraps(method)
    def translated(self, *args):
        if self._configuration and name not in _IN_CONFIGURATION:
            raise _configuration_refusal(name)
        try:
            return method(self, *args)
        except ValueError as exc:
            raise ValueError(fmi3_message(str(exc))) from None
    translated._fmi3_entry = True
    return translated


class Fmi3Face:
    """The FMI 3.0 side of a slave class (see the module docstring).  The slave file's class
    is ``class Name(Fmi3Face, Name2, Fmi3Slave)``, with ``ARRAYS`` (array name -> its
    description) and ``FMI2`` (the FMI 2.0 slave class) set, and is finished by
    ``fmi3_class``."""
    ARRAYS = {}
    #: in FMI 3.0's Configuration Mode (fmi3EnterConfigurationMode .. Exit; fmi3Reset: a new
    #: instance, not in it)
    _configuration = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        lib = self._library()
        self._experiment_of = _shim_function(lib, "fmi3_status_shim_experiment", ctypes.c_int,
                                             [ctypes.POINTER(ctypes.c_double)])
        # 1: this thread's call is fmi3EnterConfigurationMode, 2: Exit (the shim routes them
        # through fmi3SetInt64: pythonfmu3 answers them itself, without the slave)
        self._configuration_call = _shim_function(lib, "fmi3_status_shim_configuration",
                                                  ctypes.c_int, [])
        self._values_of = _shim_function(lib, "fmi3_status_shim_values", ctypes.c_longlong, [])
        self._discard_time = _shim_function(lib, "fmi3_status_shim_discard_time", None,
                                            [ctypes.c_double])
        self._v3 = fmi3_variables(self, self.ARRAYS)
        # pythonfmu3 imports the slave file once per process, by its name: the next instance
        # (another extraction: another build, or this one deleted) imports its own.  Only the
        # module that made this class, once: fmi3Reset makes a new instance too, and deleting
        # a later instantiation's module there (one of this extraction, imported under the
        # status shim's process-wide lock: instantiate_lock.c) failed that import (issue 31)
        module = sys.modules.get(type(self).__module__)
        if self.resources and getattr(module, type(self).__name__, None) is type(self):
            del sys.modules[type(self).__module__]
        # pythonfmu3, as pythonfmu 0.7, inserts the resources folder at the front of sys.path
        # at every instantiation (it kept growing, one entry per instance): one is kept
        if sys.path and sys.path.count(sys.path[0]) > 1:
            first = sys.path[0]
            sys.path[1:] = [p for p in sys.path[1:] if p != first]

    def _library(self):
        return self._fmu_library().own_library(self.resources, self.modelName)

    # -- the status shim's fast path (fmu_src/status_shim/fast_path.c) ------------------------
    def fast_path_codes(self, outputs, inputs):
        """The FMI 2.0 slave's codes (SlaveBase.fast_path_codes), by FMI 3.0 value reference:
        the shim's fmi3GetFloat64 / fmi3SetFloat64 get FMI 3.0's. A scalar Float64 keeps its
        FMI 2.0 variable's code; time and the arrays go to the slave (-1)."""
        import numpy as np
        codes2 = super().fast_path_codes(outputs, inputs)
        v3 = fmi3_variables(self, self.ARRAYS)
        codes = np.full(len(v3), -1, dtype=np.int64)
        for var in v3:
            if var.type == "Float64" and not var.array and len(var.vrs2) == 1:
                codes[var.vr] = codes2[var.vrs2[0]]
        return codes

    # -- the FMI 2.0 slave's checked methods (fmi2_checked, without their second balancing) --
    def _v2(self, name, *args):
        method = getattr(self.FMI2, name)
        return getattr(method, "__wrapped__", method)(self, *args)

    # -- value references ---------------------------------------------------------------------
    def _references(self, call, type_, vrs, setting=False):
        """The FMI 2.0 references of the FMI 3.0 ``vrs`` (None for ``time``) for ``call``;
        ValueError naming the first that is unknown, of another type or (``setting``) not
        settable; and the number of values they hold against the host's nValues."""
        v3, flat = self._v3, []
        for vr in vrs:
            var = v3[vr] if isinstance(vr, int) and 0 <= vr < len(v3) else None
            if var is None:
                raise ValueError(f"{call}: value reference {vr!r} is unknown: this FMU's value "
                                 f"references are 0..{len(v3) - 1}")
            if var.type != type_:
                raise ValueError(f"{call}: value reference {vr} is {var.name!r}, a {var.type} "
                                 f"variable, not {type_}")
            if setting and not var.settable:
                raise ValueError(f"{call}: {var.name!r} (value reference {vr}) is of causality "
                                 f"{var.causality} and cannot be set: only parameters, structural "
                                 "parameters and inputs can")
            flat.extend(var.vrs2 if var.vrs2 else [None])
        n = self._values_of() if self._values_of is not None else -1
        if n >= 0 and n != len(flat):
            raise ValueError(f"{call}: nValues = {n} does not fit the value references "
                             f"{list(vrs)}: they hold {len(flat)} values (an array counts its "
                             "elements)")
        return flat

    def _get(self, call, type_, getter, vrs):
        flat = self._references(call, type_, vrs)
        values = iter(self._v2(getter, [vr for vr in flat if vr is not None]))
        return [self._fmi2_time if vr is None else next(values) for vr in flat]

    @_entry
    def get_float64(self, vrs):
        return self._get("fmi3GetFloat64", "Float64", "get_real", vrs)

    @_entry
    def get_int32(self, vrs):
        return self._get("fmi3GetInt32", "Int32", "get_integer", vrs)

    @_entry
    def get_uint64(self, vrs):
        # pythonfmu3's library reads each value's .value (a ctypes.c_uint64)
        return [ctypes.c_uint64(v) for v in self._get("fmi3GetUInt64", "UInt64", "get_integer", vrs)]

    @_entry
    def set_float64(self, vrs, values):
        self._v2("set_real", self._references("fmi3SetFloat64", "Float64", vrs, True), values)

    @_entry
    def set_int32(self, vrs, values):
        self._v2("set_integer", self._references("fmi3SetInt32", "Int32", vrs, True), values)

    @_entry
    def set_uint64(self, vrs, values):
        """N, the structural parameter: fixed by the build (another N is another build).  Its
        own value is accepted where a structural parameter may be set (FMI 3.0: Instantiated,
        Configuration Mode, Initialization Mode); Step Mode sets only inputs and tunable
        parameters, and where the FMI 2.0 slave refuses every set (Terminated, after a
        Discard) its empty set_integer refuses this one."""
        self._v2("set_integer", [], [])
        fixes = self._fmu_fixes()
        if not self._configuration and self._fmi2_state not in (fixes.INSTANTIATED,
                                                                fixes.INITIALIZATION_MODE):
            raise ValueError(f"fmi3SetUInt64: the structural parameter 'N' can be set only in "
                             f"Instantiated, Configuration Mode or Initialization Mode, not in "
                             f"FMI state {fmi3_message(repr(self._fmi2_state))}")
        flat = self._references("fmi3SetUInt64", "UInt64", vrs, True)
        current = self._v2("get_integer", flat)
        for vr, value, now in zip(vrs, values, current):
            if value != now:
                raise ValueError(f"fmi3SetUInt64: {self._v3[vr].name!r} = {value} is refused: it is "
                                 f"fixed at build time ({now}); build another with "
                                 "build_fmu.py --fmi-version 3 --n-layers")

    def _no_variables(self, call, type_, vrs):
        self._references(call, type_, vrs)  # refuses any reference: none is of this type
        return []

    @_entry
    def get_int64(self, vrs):
        return self._no_variables("fmi3GetInt64", "Int64", vrs)

    @_entry
    def get_boolean(self, vrs):
        return self._no_variables("fmi3GetBoolean", "Boolean", vrs)

    @_entry
    def get_string(self, vrs):
        return self._no_variables("fmi3GetString", "String", vrs)

    @_entry
    def set_int64(self, vrs, values):
        call = self._configuration_call() if self._configuration_call is not None else 0
        if call:  # fmi3EnterConfigurationMode (1) or fmi3ExitConfigurationMode (2)
            return self._configuration_mode(call == 1)
        if self._configuration:
            raise _configuration_refusal("set_int64")
        self._no_variables("fmi3SetInt64", "Int64", vrs)

    def _configuration_mode(self, enter):
        """FMI 3.0's Configuration Mode: entered from 'instantiated' only, left back to it."""
        state = self._fmi2_state
        if enter and self._configuration:
            raise ValueError("fmi3EnterConfigurationMode: the FMU is in Configuration Mode "
                             "already; leave it with fmi3ExitConfigurationMode")
        if enter and state != self._fmu_fixes().INSTANTIATED:
            raise ValueError(f"fmi3EnterConfigurationMode is not allowed in FMI state {state!r} "
                             "(FMI 3.0: Configuration Mode only from 'instantiated'; from "
                             "'stepComplete' it would be Reconfiguration Mode, which needs a "
                             "tunable structural parameter: this FMU has none, N is fixed)")
        if not enter and not self._configuration:
            raise ValueError(f"fmi3ExitConfigurationMode is not allowed in FMI state {state!r}: "
                             "the FMU is not in Configuration Mode (fmi3EnterConfigurationMode "
                             "enters it)")
        self._configuration = enter

    @_entry
    def set_boolean(self, vrs, values):
        self._no_variables("fmi3SetBoolean", "Boolean", vrs)

    @_entry
    def set_string(self, vrs, values):
        self._no_variables("fmi3SetString", "String", vrs)

    # -- lifecycle --------------------------------------------------------------------------------
    @_entry
    def enter_initialization_mode(self):
        # pythonfmu3 drops fmi3EnterInitializationMode's arguments: the shim kept them
        start, stop, tolerance = 0.0, None, None
        if self._experiment_of is not None:
            got = (ctypes.c_double * 5)()
            if self._experiment_of(got):
                tol_defined, tol, start, stop_defined, stop = got
                tolerance = tol if tol_defined else None
                stop = stop if stop_defined else None
        if self._fmi2_state == self._fmu_fixes().INSTANTIATED:
            self._v2("setup_experiment", start, stop, tolerance)
        self._v2("enter_initialization_mode")

    @_entry
    def exit_initialization_mode(self):
        self._v2("exit_initialization_mode")

    @_entry
    def do_step(self, current_time, step_size):
        # pythonfmu3 reads .status and .terminateSimulation where they exist (a bool has
        # neither: two failed attribute lookups per step)
        if self._v2("do_step", current_time, step_size):
            return _STEP_OK
        if self._discard_time is not None:  # lastSuccessfulTime: where the FMU stayed
            self._discard_time(self._fmi2_time)
        # FMI 3.0 has no stepFailed state: the FMU is as before the call (a failed step puts
        # everything back, comm_step.step_or_keep) and "the computation may continue", so it
        # stays in Step Mode and a master may retry, e.g. with a shorter step
        self._fmi2_state = self._fmu_fixes().STEP_COMPLETE
        return _STEP_DISCARD

    @_entry
    def terminate(self):
        self._v2("terminate")

    @_entry
    def _get_fmu_state(self):
        return self._v2("_get_fmu_state")

    @_entry
    def _set_fmu_state(self, state):
        self._v2("_set_fmu_state", state)

    def setup_experiment(self, start_time):  # pythonfmu3 never calls it (FMI 3.0 has none)
        raise ValueError("setup_experiment: FMI 3.0 has no fmi3SetupExperiment")

    def log(self, msg, status=0, category=None, debug=False):
        """pythonfmu3's message (with the ``debug`` field its library reads), in FMI 3.0's
        words; info messages only where the host asked for debug logging."""
        status = int(status)
        if category is None:
            category = {1: "logStatusWarning", 2: "logStatusDiscard", 3: "logStatusError",
                        4: "logStatusFatal"}.get(status, "logAll")
        self.log_queue.append(LogMsg(status, category, fmi3_message(str(msg)), status == 0))

    # -- modelDescription.xml ----------------------------------------------------------------------
    def to_xml(self, model_options=dict()):
        """The FMI 3.0 modelDescription, written from the FMI 2.0 one of the same slave
        (model_description3.py): one declaration of the variables for both versions."""
        root2 = self.FMI2.to_xml(self, model_options)
        starts = {v.vr: self._v2("get_integer", v.vrs2)[0] for v in self._v3
                  if v.causality == "structuralParameter"}
        return model_description3.fmi3_model_description(root2, self._v3, starts)


def fmi3_class(cls, base):
    """The slave file's class, finished: every method pythonfmu3's library calls balanced on
    error (``base.fixes.balanced_on_error``); ``base``: the fmu_base module of its FMI 2.0
    slave (its fixes, library, shared modules)."""
    cls._fmu_base = staticmethod(lambda: base)
    cls._fmu_fixes = staticmethod(lambda: base.fixes)
    cls._fmu_library = staticmethod(lambda: base.library)
    fixes = base.fixes
    for name, method in list(vars(Fmi3Face).items()):
        if getattr(method, "_fmi3_entry", False):
            setattr(cls, name, fixes.balanced_on_error(getattr(cls, name)))
    return cls
