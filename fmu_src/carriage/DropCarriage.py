"""DropCarriage: a drop-tower carriage on a suspension, as an FMI 2.0 Co-Simulation slave (pythonfmu).

The carriage (mass Mc) falls under gravity g toward the wall and is joined to the absorber's
striker (its impactor) by a suspension: a linear spring k_s in parallel with a dashpot c_s.
Positions are measured from the instant of impact, positive away from the wall (the absorber's
convention); the suspension is at its free length at t = 0, so with carriage and striker
moving together at -V it starts at rest.

    s       = y_c - y_s                       suspension extension (> 0: stretched)
    F_susp  = k_s s + c_s (v_c - v_s)         force the suspension exerts on the striker
                                              (positive away from the wall)
    Mc y_c'' = -F_susp - Mc g                 the carriage
    F_striker = F_susp - M_striker g          total external force on the striker: connect
                                              to the absorber's input F_ext

Inputs y_striker, v_striker are held constant over each communication step (zero-order
hold); with them constant the carriage's ODE is linear with constant coefficients, and
do_step advances it exactly (closed-form 2x2 matrix exponential). The force outputs read the
current inputs directly (direct feedthrough, declared in ModelStructure): after fmi2DoStep a
master sets the striker's new position and velocity and then reads a consistent F_striker.
The carriage's own position and velocity do not depend directly on the inputs.

A communication step longer than ``max_step_size`` (a parameter; 0 = no limit) is refused
with fmi2Discard: a master is expected to roll back (fmi2SetFMUstate) and retry shorter.
"""
import cmath
import hashlib
import json
import math
import sys
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Initial, Fmi2Status

UNIT_DEFINITIONS = {
    "kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2}, "N": {"kg": 1, "m": 1, "s": -2}, "J": {"kg": 1, "m": 2, "s": -2},
    "N/m": {"kg": 1, "s": -2}, "N.s/m": {"kg": 1, "s": -1},
}


def _propagate(y, v, h, k, c, mass, forcing):
    """Exact solution after time h of  mass y'' = -k y - c v + forcing  (k > 0).

    Equilibrium y* = forcing / k; the deviation x = (y - y*, v) obeys x' = A x with
    A = [[0, 1], [-k/mass, -c/mass]]. For a 2x2 matrix with eigenvalues s +- q,
    exp(A h) = e^{s h} [cosh(q h) I + sinh(q h)/q (A - s I)]."""
    ystar = forcing / k
    x0, x1 = y - ystar, v
    a10, a11 = -k / mass, -c / mass
    s = 0.5 * a11
    q = cmath.sqrt(s * s + a10)  # (tr/2)^2 - det, det = -a10
    qh = q * h
    ch = cmath.cosh(qh)
    # sinh(q h) / q, with its series where q h is tiny (critical damping, very short steps)
    sh_q = h * (1.0 + qh * qh / 6.0) if abs(qh) < 1e-6 else cmath.sinh(qh) / q
    e = math.exp(s * h)
    # A - s I = [[-s, 1], [a10, a11 - s]]
    m00 = (ch + sh_q * (-s)).real * e
    m01 = (sh_q).real * e
    m10 = (sh_q * a10).real * e
    m11 = (ch + sh_q * (a11 - s)).real * e
    return ystar + m00 * x0 + m01 * x1, m10 * x0 + m11 * x1


def _load_fixes():
    """pythonfmu_fixes.py: beside this file in the FMU, in fmu_src/ at build time; imported
    under a name keyed by its content (see fmu_src/BistableAbsorber.py, _load_fixes)."""
    import importlib.util
    here = Path(__file__).resolve().parent
    path = next(p for p in (here / "pythonfmu_fixes.py", here.parent / "pythonfmu_fixes.py")
                if p.exists())
    name = "pythonfmu_fixes_" + hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


# pythonfmu 0.7 executes this file a second time in the imported module's namespace: reuse
# what the import made (see fmu_src/BistableAbsorber.py and pythonfmu_fixes.finish_second_run)
_fixes = globals().get("_fixes") or _load_fixes()
if locals() is globals():
    _SLAVE_KEY = _fixes.content_key(__file__, _fixes.__name__)
MODEL_IDENTIFIER = "DropCarriage"


def _check_param(name, value):
    """float(value) if it is valid for parameter ``name``; ValueError naming it otherwise."""
    value = _fixes.finite_value(value, f"parameter {name}")
    if name in ("Mc", "k_s") and value <= 0:
        raise ValueError(f"parameter {name} = {value!r} is invalid: must be > 0")
    if name in ("c_s", "g", "M_striker", "V", "max_step_size") and value < 0:
        raise ValueError(f"parameter {name} = {value!r} is invalid: must be >= 0")
    return value


class DropCarriage(Fmi2Slave):
    author = "bistable-absorber project"
    description = ("Drop-tower carriage (mass Mc, gravity g) on a spring-damper suspension that "
                   "drives the absorber's striker; output F_striker connects to the absorber's F_ext")
    version = "0.1.0"

    _PARAMS = ("Mc", "k_s", "c_s", "g", "M_striker", "V", "max_step_size")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        _fixes.install(self, MODEL_IDENTIFIER)
        self.units = {}
        self.Mc = 0.15
        self.k_s = 5.0e3
        self.c_s = 4.0
        self.g = 9.81
        self.M_striker = 0.05
        self.V = 3.5900709
        self.max_step_size = 0.0
        self.y_striker = 0.0
        self.v_striker = -self.V
        self._initialised = False
        self._y, self._v, self._t = 0.0, -self.V, 0.0
        self._start = 0.0
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.1, step_size=1e-5)
        P, IN, OUT = Fmi2Causality.parameter, Fmi2Causality.input, Fmi2Causality.output
        fixed, cont = Fmi2Variability.fixed, Fmi2Variability.continuous
        for name, unit, desc in (
            ("Mc", "kg", "carriage mass"),
            ("k_s", "N/m", "suspension spring stiffness (> 0)"),
            ("c_s", "N.s/m", "suspension damping (>= 0)"),
            ("g", "m/s2", "gravity, acting toward the wall (>= 0)"),
            ("M_striker", "kg", "striker mass, only for the gravity term -M_striker g in F_striker"),
            ("V", "m/s", "speed toward the wall at t = 0, shared by carriage and striker (>= 0)"),
            ("max_step_size", "s", "longest communication step accepted; longer ones return "
                                   "fmi2Discard (0 = no limit)"),
        ):
            self._real(name, unit, desc, P, fixed, setter=lambda x, k=name: self._set_param(k, x))
        self._real("y_striker", "m", "striker (absorber impactor) displacement, positive away from "
                   "the wall; held over each communication step", IN, cont,
                   setter=lambda x: self._set_input("y_striker", x))
        self._real("v_striker", "m/s", "striker velocity (negative toward the wall); held over each "
                   "communication step", IN, cont, setter=lambda x: self._set_input("v_striker", x))
        outputs = (
            ("F_striker", "N", "total external force on the striker, F_suspension - M_striker g "
                               "(positive away from the wall): connect to the absorber's F_ext",
             lambda: self._force() - self.M_striker * self.g),
            ("F_suspension", "N", "force of the suspension on the striker, k_s s + c_s s' "
                                  "(positive away from the wall)", self._force),
            ("y_carriage", "m", "carriage displacement from t = 0 (positive away from the wall)",
             lambda: self._state()[0]),
            ("v_carriage", "m/s", "carriage velocity (negative toward the wall)",
             lambda: self._state()[1]),
            ("suspension_extension", "m", "s = y_carriage - y_striker (< 0: compressed)",
             lambda: self._state()[0] - self.y_striker),
            ("E_suspension", "J", "energy stored in the suspension spring, k_s s^2 / 2",
             lambda: 0.5 * self.k_s * (self._state()[0] - self.y_striker) ** 2),
        )
        for name, unit, desc, fn in outputs:
            self._real(name, unit, desc, OUT, cont, getter=fn)

    def _real(self, name, unit, description, causality, variability, getter=None, setter=None):
        self.units[name] = unit
        self.register_variable(Real(name, causality=causality, variability=variability,
                                    description=description, getter=getter, setter=setter))

    # -- values ---------------------------------------------------------------------------
    def _state(self):
        if not self._initialised:
            return 0.0, -self.V
        return self._y, self._v

    def _force(self):
        y, v = self._state()
        return self.k_s * (y - self.y_striker) + self.c_s * (v - self.v_striker)

    def _set_param(self, name, value):
        value = float(value)
        if self._initialised:
            if value != getattr(self, name):
                raise ValueError(f"parameter {name} cannot change after initialisation "
                                 f"(in use: {getattr(self, name)!r}, refused: {value!r})")
            return
        setattr(self, name, _check_param(name, value))
        if name == "V" and not self._initialised:
            self.v_striker = -value

    def _set_input(self, name, value):
        setattr(self, name, _fixes.finite_value(value, f"input {name}"))

    # -- lifecycle ------------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._start = float(start_time)

    def exit_initialization_mode(self):
        self._y, self._v, self._t = 0.0, -self.V, self._start
        self._initialised = True

    def do_step(self, current_time, step_size):
        # the call order, the time and the step size are checked before (fmi2_checked)
        if self.max_step_size > 0 and step_size > self.max_step_size * (1 + 1e-12):
            self.log(f"fmi2DoStep: step {step_size!r} s at t = {current_time!r} is longer than "
                     f"max_step_size = {self.max_step_size!r} s: discarded, retry a shorter step",
                     Fmi2Status.discard)
            return False
        forcing = self.k_s * self.y_striker + self.c_s * self.v_striker - self.Mc * self.g
        self._y, self._v = _propagate(self._y, self._v, step_size, self.k_s, self.c_s, self.Mc,
                                      forcing)
        self._t = current_time + step_size
        return True

    # -- model description: units and the dependency structure ----------------------------
    def to_xml(self, model_options=dict()):
        from xml.etree.ElementTree import SubElement
        root = super().to_xml(model_options)
        units = SubElement(root, "UnitDefinitions")
        for name, exps in UNIT_DEFINITIONS.items():
            unit = SubElement(units, "Unit", {"name": name})
            SubElement(unit, "BaseUnit", {k: str(v) for k, v in exps.items()})
        root.remove(units)
        root.insert(list(root).index(root.find("CoSimulation")) + 1, units)
        index = {}
        initial_unknowns = []
        for i, sv in enumerate(root.find("ModelVariables"), start=1):
            index[sv.get("name")] = i
            real = sv.find("Real")
            if real is not None and sv.get("name") in self.units:
                real.set("unit", self.units[sv.get("name")])
            if sv.get("causality") == "output":
                initial_unknowns.append(i)
        # the force and the extension read the held inputs directly (direct feedthrough)
        direct = {"F_striker": "y_striker v_striker", "F_suspension": "y_striker v_striker",
                  "suspension_extension": "y_striker", "E_suspension": "y_striker"}
        structure = root.find("ModelStructure")
        for unknown in structure.find("Outputs"):
            name = next(k for k, v in index.items() if str(v) == unknown.get("index"))
            deps = " ".join(str(index[d]) for d in direct.get(name, "").split())
            unknown.set("dependencies", deps)
            if deps:
                unknown.set("dependenciesKind", " ".join("dependent" for _ in deps.split()))
        node = SubElement(structure, "InitialUnknowns")  # no dependencies: on every known
        for i in initial_unknowns:
            SubElement(node, "Unknown", {"index": str(i)})
        return root

    # -- complete state (rollback) --------------------------------------------------------
    def _get_fmu_state(self):
        return {"params": {k: getattr(self, k) for k in self._PARAMS},
                "inputs": [self.y_striker, self.v_striker], "initialised": self._initialised,
                "y": self._y, "v": self._v, "t": self._t, "start": self._start}

    def _set_fmu_state(self, state):
        # checked before anything changes (fmi2_checked has checked the "invalid" and "fmi2"
        # parts): ValueError names what is wrong
        keys = {"params", "inputs", "initialised", "y", "v", "t", "start", "fmi2"}
        if set(state) != keys or not isinstance(state["params"], dict) or \
                set(state["params"]) != set(self._PARAMS) or len(state["inputs"]) != 2:
            raise ValueError("fmi2SetFMUstate: not a state of this FMU (its keys, parameters "
                             "or inputs differ)")
        params = {k: _check_param(k, v) for k, v in state["params"].items()}
        inputs = [_fixes.finite_value(x, "saved input") for x in state["inputs"]]
        y, v, t, start = (_fixes.finite_value(state[k], f"saved {k}")
                          for k in ("y", "v", "t", "start"))
        initialised = state["fmi2"]["state"] in _fixes.INITIALISED_STATES
        if state["initialised"] is not initialised:
            raise ValueError(f"fmi2SetFMUstate: saved initialised = {state['initialised']!r} "
                             f"does not fit FMI state {state['fmi2']['state']!r}")
        for k, x in params.items():
            setattr(self, k, x)
        self.y_striker, self.v_striker = inputs
        self._initialised = initialised
        self._y, self._v, self._t, self._start = y, v, t, start

    @staticmethod
    def _fmu_state_to_bytes(state):
        try:  # floats round-trip exactly through repr; never raise on the class (see below)
            return json.dumps(state).encode("utf-8")
        except (TypeError, ValueError):
            return b""

    @staticmethod
    def _fmu_state_from_bytes(data):
        try:  # never raise on the class (no instance to balance: pythonfmu_fixes.balanced_on_error)
            return json.loads(bytes(data).decode("utf-8"))
        except ValueError as exc:
            return {"invalid": f"fmi2DeSerializeFMUstate: not a state of this FMU: {exc}"}


DropCarriage = _fixes.slave_class(DropCarriage, _SLAVE_KEY)
if locals() is not globals():
    _fixes.finish_second_run(globals(), locals(), "DropCarriage")
