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

The kinematic port (built with ``port="kinematic"``: resources/port.json) is the partner of
the absorber's drive port (``--drive-input``): the suspension is then inside the absorber
(its k_drive, c_drive), and the carriage takes the force on the absorber's striker and its
rate at the start of a step, F_drive and dF_drive, and feels their reaction over the step,

    Mc y_c'' = -(F_drive + dF_drive tau) - Mc g          0 <= tau <= h

advanced exactly (a polynomial in tau). Its outputs y_carriage, v_carriage and a_carriage (the
acceleration with the force extrapolated to the step's end) are its own state: no output
depends directly on an input.

A communication step longer than ``max_step_size`` (a parameter; 0 = no limit) is refused
with fmi2Discard: a master is expected to roll back (fmi2SetFMUstate) and retry shorter.
The FMI plumbing and pythonfmu 0.7's workarounds are fmu_base.SlaveBase's.
"""
import cmath
import json
import math
import sys
from pathlib import Path

import numpy as np
from pythonfmu.default_experiment import DefaultExperiment


def _load_base():
    """fmu_base.py, beside this file in the FMU and in fmu_src/ in the source tree, imported
    under a name keyed by its content (fmu_base.load_by_content says why)."""
    import hashlib
    import importlib.util
    here = Path(__file__).resolve().parent
    path = next(p for p in (here / "fmu_base.py", here.parent.parent / "fmu_base.py") if p.exists())
    name = "fmu_base_" + hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[name])
    return sys.modules[name]


# pythonfmu runs this file twice; the second run reuses what the import loaded (fmu_base)
_base = globals().get("_base") or _load_base()
# carriage_step: the kinematic port's compiled step and its C callbacks, bundled beside this
# file (loaded by the import, like the absorber's core: one slave class per content outlives
# the folder its file was imported from)
_step_package = globals().get("_step_package") or _base.load_package(__file__, "carriage_step")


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


class DropCarriage(_base.SlaveBase):
    description = ("Drop-tower carriage (mass Mc, gravity g) on a spring-damper suspension that "
                   "drives the absorber's striker; output F_striker connects to the absorber's F_ext")

    PARAMS = ("Mc", "k_s", "c_s", "g", "M_striker", "V", "max_step_size")
    SAVED_VALUES = PARAMS + ("y_striker", "v_striker", "F_drive", "dF_drive")
    #: y, v: the carriage's state; a: its acceleration at the last communication point
    #: (the kinematic port's output)
    STATE_KEYS = ("y", "v", "a")
    # the force and the extension read the held inputs directly (direct feedthrough)
    DIRECT_FEEDTHROUGH = {"F_striker": ("y_striker", "v_striker"),
                          "F_suspension": ("y_striker", "v_striker"),
                          "suspension_extension": ("y_striker",), "E_suspension": ("y_striker",)}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # the drop-tower example's (harness/cosim/scenario.py, docs/cosim.md): a master that
        # sets nothing runs the example
        self.Mc = 0.15
        self.k_s = 2.0e4
        self.c_s = 4.0
        self.g = 9.81
        self.M_striker = 0.05
        self.V = 5.385106324314067  # 1.5 V0 toward the wall
        self.max_step_size = 0.0
        self.y_striker = 0.0
        self.v_striker = -self.V
        self.F_drive = self.dF_drive = 0.0
        self._y, self._v, self._a = 0.0, -self.V, -self.g
        # the example's run: T_s of the N = 100 chain, at the kinematic port's recommended step
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.08377449317477424,
                                                    step_size=1e-4)
        path = Path(self.resources) / "port.json" if self.resources else None
        self.port = json.loads(path.read_text())["port"] if path and path.exists() else "force"
        self._live = None  # the fast path's vector (carriage_step), the kinematic port's
        if self.port == "kinematic":
            self.DIRECT_FEEDTHROUGH = {}  # every output is the carriage's own state
            self._step = _step_package
        self._register()

    # -- variables ------------------------------------------------------------------------
    #: every parameter's unit and description (the kinematic port's V: its own text)
    PARAMETER_TEXT = {
        "Mc": ("kg", "carriage mass"),
        "k_s": ("N/m", "suspension spring stiffness (> 0)"),
        "c_s": ("N.s/m", "suspension damping (>= 0)"),
        "g": ("m/s2", "gravity, acting toward the wall (>= 0)"),
        "M_striker": ("kg", "striker mass, only for the gravity term -M_striker g in F_striker"),
        "V": ("m/s", "speed toward the wall at t = 0, shared by carriage and striker (>= 0)"),
        "max_step_size": ("s", "longest communication step accepted; longer ones return "
                               "fmi2Discard (0 = no limit)"),
    }
    #: which parameters each port declares, in the modelDescription's order
    PORT_PARAMETERS = {"force": PARAMS, "kinematic": ("Mc", "g", "V", "max_step_size")}
    PORT_TEXT = {"kinematic": {"V": "speed toward the wall at t = 0 (>= 0)"}}

    def _register(self):
        """The variables of this build's port (module docstring): its parameters, its inputs
        and outputs, the carriage's own motion among them."""
        for name in self.PORT_PARAMETERS[self.port]:
            unit, desc = self.PARAMETER_TEXT[name]
            self.add_parameter(name, unit, self.PORT_TEXT.get(self.port, {}).get(name, desc))
        inputs, outputs = (self._kinematic_port() if self.port == "kinematic"
                           else self._force_port())
        for name, unit, desc in inputs:
            self.add_input(name, unit, desc)
        for name, unit, desc, fn in outputs:
            self.add_output(name, unit, desc, fn)

    def _motion_outputs(self):
        return (("y_carriage", "m", "carriage displacement from t = 0 (positive away from the "
                                    "wall)", lambda: self._state()[0]),
                ("v_carriage", "m/s", "carriage velocity (negative toward the wall)",
                 lambda: self._state()[1]))

    def _force_port(self):
        inputs = (("y_striker", "m", "striker (absorber impactor) displacement, positive away "
                                     "from the wall; held over each communication step"),
                  ("v_striker", "m/s", "striker velocity (negative toward the wall); held over "
                                       "each communication step"))
        outputs = (
            ("F_striker", "N", "total external force on the striker, F_suspension - M_striker g "
                               "(positive away from the wall): connect to the absorber's F_ext",
             lambda: self._force() - self.M_striker * self.g),
            ("F_suspension", "N", "force of the suspension on the striker, k_s s + c_s s' "
                                  "(positive away from the wall)", self._force),
            *self._motion_outputs(),
            ("suspension_extension", "m", "s = y_carriage - y_striker (< 0: compressed)",
             lambda: self._state()[0] - self.y_striker),
            ("E_suspension", "J", "energy stored in the suspension spring, k_s s^2 / 2",
             lambda: 0.5 * self.k_s * (self._state()[0] - self.y_striker) ** 2),
        )
        return inputs, outputs

    def _kinematic_port(self):
        inputs = (("F_drive", "N", "force the absorber's drive (spring and damper) exerts on "
                                   "its striker at the start of the step; the carriage feels "
                                   "-F_drive"),
                  ("dF_drive", "N/s", "time derivative of F_drive at the start of the step "
                                      "(the force is extrapolated as F_drive + dF_drive tau)"))
        outputs = (*self._motion_outputs(),
                   ("a_carriage", "m/s2", "carriage acceleration at the communication point, "
                                          "with the force extrapolated to the step's end",
                    self._acceleration))
        return inputs, outputs

    # -- values ---------------------------------------------------------------------------
    def check_value(self, name, value):
        if name not in self.PARAMS:
            return _base.fixes.finite_value(value, f"input {name}")
        value = _base.fixes.finite_value(value, f"parameter {name}")
        if name in ("Mc", "k_s") and value <= 0:
            raise ValueError(f"parameter {name} = {value!r} is invalid: must be > 0")
        if name in ("c_s", "g", "M_striker", "V", "max_step_size") and value < 0:
            raise ValueError(f"parameter {name} = {value!r} is invalid: must be >= 0")
        return value

    def parameter_changed(self, name):
        if name == "V":  # the striker starts with the carriage
            self.v_striker = -self.V

    def _state(self):
        if not self.initialised:
            return 0.0, -self.V
        return self._y, self._v

    def _acceleration(self):
        if not self.initialised:  # at t = 0: the force as the inputs say now
            return -self.F_drive / self.Mc - self.g
        return self._a

    def _force(self):
        y, v = self._state()
        return self.k_s * (y - self.y_striker) + self.c_s * (v - self.v_striker)

    # -- lifecycle ------------------------------------------------------------------------
    def exit_initialization_mode(self):
        self._y, self._v = 0.0, -self.V
        self._a = -self.F_drive / self.Mc - self.g

    def do_step(self, current_time, step_size):
        # the call order, the time and the step size are checked before (fmi2_checked)
        if self.max_step_size > 0 and step_size > self.max_step_size * (1 + 1e-12):
            return self.discard(f"fmi2DoStep: step {step_size!r} s at t = {current_time!r} is "
                                f"longer than max_step_size = {self.max_step_size!r} s: "
                                "discarded, retry a shorter step")
        if self.port == "kinematic":
            self._kinematic_step(step_size)
            return True
        forcing = self.k_s * self.y_striker + self.c_s * self.v_striker - self.Mc * self.g
        self._y, self._v = _propagate(self._y, self._v, step_size, self.k_s, self.c_s, self.Mc,
                                      forcing)
        return True

    def _kinematic_step(self, h):
        """Exact over the step: Mc y'' = -(F + dF tau) - Mc g, a polynomial in tau
        (carriage_step.kinematic_step, the status shim's fast path's step too)."""
        y, v, a = self._step.kinematic_step(self._y, self._v, float(h), self.F_drive,
                                            self.dF_drive, self.Mc, self.g)
        self._y, self._v, self._a = float(y), float(v), float(a)

    # -- the status shim's fast path (kinematic port; fmu_src/status_shim/fast_path.c) ------
    def before_fmi_call(self):
        live = self._live
        if live is None:
            return
        c = self._step
        if live[c.L_FAST_STEPS]:  # the shim stepped: the time and the motion are its
            self._fmi2_time = float(live[c.L_FMI_TIME])
            self._y, self._v, self._a = (float(live[i]) for i in (c.L_Y, c.L_V, c.L_A))
            live[c.L_FAST_STEPS] = 0.0
        if live[c.L_INPUTS_SET]:
            self.F_drive, self.dF_drive = float(live[c.L_F]), float(live[c.L_DF])
            live[c.L_INPUTS_SET] = 0.0

    def after_fmi_call(self):
        if self.port != "kinematic" or not self.may_arm_fast_path():
            return
        c = self._step
        if self._live is None:
            self._live = np.zeros(c.N_LIVE)
            codes = self.fast_path_codes(c.OUTPUTS, c.INPUTS)
            self._fast_codes, self._no_arrays = codes, np.zeros(1, dtype=np.int64)
            self._fast_args = (c.DO_STEP_ADDRESS, c.OUTPUT_ADDRESS, self._no_arrays.ctypes.data,
                               self._no_arrays.ctypes.data, self._live.ctypes.data,
                               codes.ctypes.data, codes.size, c.L_INPUTS_SET)
        live = self._live
        live[[c.L_FMI_TIME, c.L_Y, c.L_V, c.L_A, c.L_F, c.L_DF, c.L_MC, c.L_G, c.L_MAX_STEP]] = (
            self._fmi2_time, self._y, self._v, self._a, self.F_drive, self.dF_drive, self.Mc,
            self.g, self.max_step_size)
        self._fast_arm(*self._fast_args)

    # -- complete state (rollback) --------------------------------------------------------
    def get_model_state(self):
        return {"y": self._y, "v": self._v, "a": self._a}

    def check_model_state(self, state, values, started):
        return tuple(_base.fixes.finite_value(state[k], f"saved {k}") for k in self.STATE_KEYS)

    def restore_model_state(self, checked):
        self._y, self._v, self._a = checked


DropCarriage = _base.end_of_slave_file(DropCarriage, globals(), locals(), _step_package)
