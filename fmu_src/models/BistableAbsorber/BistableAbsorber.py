"""BistableAbsorber: the paper's bistable chain as an FMI 2.0 Co-Simulation slave (pythonfmu).

This class only declares variables and maps the FMI lifecycle onto
``bistable_absorber.simulation.ChainSimulation``; the numerics live in the core package,
which the FMU bundles in its resources, and the FMI plumbing and pythonfmu 0.7's workarounds
in fmu_base.SlaveBase (fmu_src/fmu_base.py); the outputs of the chain's state (which exist,
their values) in absorber_outputs.py, a module of this folder bundled beside this file.

When inputs are read: M and V are read once, at fmi2ExitInitializationMode (the instant of
impact). A later fmi2SetReal that changes either is rejected: the value in use is kept, and
a warning is logged naming the value that was refused. Parameters (fixed) likewise may only
change before initialisation ends. fmi2Reset brings back a fresh instance. A saved state is
checked against this instance before it is restored (check_model_state,
ChainSimulation.check_state).

Communication steps: the integrator chooses its own steps and never clips them at
communication points; values at a communication point come from the 7th-order dense output
and the running maximum is tracked inside the step loop, so results do not depend on the
communication step size.

Coupling ports (build options, scene.json): ``force_input`` adds F_ext, a force on the
impactor held over each step; ``drive_input`` (the kinematic port) adds F_ext, the drive's
parameters k_drive, c_drive and inputs y_drive, v_drive, a_drive, applied when they change
(unchanged, the absorber keeps extrapolating them), and the outputs F_drive, dF_drive, from
the absorber's own state (no direct feedthrough). With either port steps end at every
communication point and contact_force_max is the contact force's continuous-time maximum.
README.md and docs/cosim.md have the details.
"""
import functools
import importlib
import json
import math
import numbers
import sys
from pathlib import Path

import numpy as np
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Initial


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


def _load_beside(name):
    """``<name>.py`` of this model folder: beside this file in the FMU (resources/) and in the
    source tree (fmu_src/models/BistableAbsorber/), imported by content like fmu_base."""
    return _base.load_by_content(Path(__file__).resolve().parent / f"{name}.py", name)


# pythonfmu runs this file twice; the second run reuses what the import loaded (fmu_base)
_base = globals().get("_base") or _load_base()
_core = globals().get("_core") or _base.load_package(__file__, "bistable_absorber")
_outputs = globals().get("_outputs") or _load_beside("absorber_outputs")
_params_mod = sys.modules[_core.__name__ + ".parameters"]
_sim_mod = sys.modules[_core.__name__ + ".simulation"]
_valid = sys.modules[_core.__name__ + ".validation"]
ChainParameters = _params_mod.ChainParameters
ChainSimulation = _sim_mod.ChainSimulation
IntegrationError = _sim_mod.IntegrationError
DEFAULT_RTOL = _sim_mod.DEFAULT_RTOL
state_size = sys.modules[_core.__name__ + ".equations"].state_size
_comm_mod = importlib.import_module(_core.__name__ + ".comm_step")
CommStep = _comm_mod.CommStep
CP, OUT, FIXED = _base.CP, _base.OUT, _base.FIXED

MATERIAL_CODES = {0: "bistable", 1: "linear"}
#: The integrator steps one fmi2DoStep may take before it returns fmi2Discard: seconds of
#: work (~5 us a step at N = 100 on 2 cores), ~6 times the hardest impact of README's
#: ranges in one step (M = 1e3 kg, V = 1e3 m/s, bistable, rtol 1e-13: 159,020 steps).
STEPS_PER_DO_STEP = 1_000_000


_SCENES = {}


def _load_scene(resources):
    """The build-time scene (scene.json in the resources): N and which outputs exist. Read
    once per extraction and file version (fmi2Reset makes a new instance, and a sweep resets
    every run; an importer that unpacks another build into the same folder changes the
    file's size or time, and so the key)."""
    path = Path(resources) / "scene.json" if resources else None
    try:
        st = path.stat() if path is not None else None
        key = (resources, st.st_mtime_ns, st.st_size) if st is not None else (resources,)
    except OSError:
        path, key = None, (resources,)
    if key not in _SCENES:
        scene = {"n_layers": 100, "ke_per_layer": True, "strain_per_layer": False,
                 "ke_max_per_layer": False, "force_input": False, "drive_input": False}
        if path is not None:
            scene.update(json.loads(path.read_text()))
        _SCENES[key] = scene
    return dict(_SCENES[key])


@functools.lru_cache(maxsize=None)
def _defaults(n):
    """The paper's chain with n layers (its derived values computed once per process)."""
    return ChainParameters(n_layers=n)


class BistableAbsorber(_base.SlaveBase):
    description = ("Bistable-metamaterial impact absorber: a chain of N masses joined by cubic "
                   "bistable springs with intersite damping, a wall, and a rigid impactor behind "
                   "a Hertz contact (Fancher et al.)")

    # parameters and inputs (a saved state holds all of them; F_ext also without its port)
    SAVED_VALUES = ("material", "eta", "b1", "b2", "b3", "k_lin", "m", "K_c", "a", "tolerance",
                    "M", "V", "F_ext", "k_drive", "c_drive", "y_drive", "v_drive", "a_drive")
    STATE_KEYS = ("scene", "tolerance_set", "t_start", "rtol", "t_stop", "t_now", "sim",
                  "contact_peak", "out")
    #: the drive's inputs, in set_drive's order
    DRIVE_INPUTS = ("y_drive", "v_drive", "a_drive")
    #: the inputs a communication step takes (F_ext with either port, the drive's with it)
    PORT_INPUTS = ("F_ext",) + DRIVE_INPUTS
    #: the inputs check_value takes any finite number for (its messages name their units)
    FREE_INPUTS = {"F_ext": "N", "y_drive": "m", "v_drive": "m/s", "a_drive": "m/s2"}
    STATE_ARRAYS = ("sim", "out")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.scene = _load_scene(self.resources)
        n = self.n_layers = int(self.scene["n_layers"])
        defaults = _defaults(n)
        self._defaults = defaults
        self.default_experiment = DefaultExperiment(
            start_time=0.0, stop_time=defaults.T_s_s, step_size=defaults.T_s_s / 1000,
            tolerance=DEFAULT_RTOL)
        # parameters and inputs
        self.material = 0
        self.eta = defaults.eta_Ns_per_m
        self.b1, self.b2, self.b3 = defaults.b1_N_per_m, defaults.b2_N_per_m2, defaults.b3_N_per_m3
        self.k_lin = defaults.k_lin_N_per_m
        self.m = defaults.m_kg
        self.K_c = defaults.K_c_N_per_m1p5
        self.a = defaults.a_m
        self.tolerance = DEFAULT_RTOL
        self.M = defaults.M0_kg
        self.V = defaults.V0_m_per_s
        self.F_ext = 0.0
        # the kinematic port (saved in every state, like F_ext; variables only with the port):
        # the example's suspension, and a driving body at rest at the impact point
        self.k_drive, self.c_drive = 2.0e4, 4.0
        self.y_drive = self.v_drive = self.a_drive = 0.0
        self._tolerance_set = False
        self._sim = None
        self._comm = None  # the run's communication steps (comm_step.CommStep)
        self._fast = None  # their C callbacks for the status shim (fast_path.Handles)
        self._fast_failure = 0
        self._t_start = 0.0
        self._out = None  # the per-layer arrays at the communication point
        self._register_all()
        self._fast_codes = self._fast_path_codes()

    # -- variables ------------------------------------------------------------------
    def _register_all(self):
        n = self.n_layers
        self.add_parameter(
            "material", None, "0 = bistable (the paper's cubic fit F_L), 1 = linear control (k_lin u)",
            integer=True)
        for name, unit, desc in (
            ("eta", "N.s/m", "intersite damping (paper: 0 undamped, 0.164 damped)"),
            ("b1", "N/m", "linear coefficient of F_L(u) = b3 u^3 + b2 u^2 + b1 u"),
            ("b2", "N/m2", "quadratic coefficient of F_L"),
            ("b3", "N/m3", "cubic coefficient of F_L"),
            ("k_lin", "N/m", "stiffness of the linear control material (default 1.77 b1)"),
            ("m", "kg", "layer mass"),
            ("K_c", "N/m1.5", "Hertz contact constant: force K_c [d]_+^{3/2}"),
            ("a", "m", "cell length (scales the strain outputs only)"),
            ("tolerance", "1", "relative tolerance of the integrator, in (0, 1); "
                               "fmi2SetupExperiment's tolerance is used unless this is set"),
        ):
            self.add_parameter(name, unit, desc)
        self.add_input("M", "kg", "impactor mass (read at initialisation)",
                       setter=lambda v: self._set_impact("M", v))
        self.add_input("V", "m/s", "impact speed toward the wall (read at initialisation)",
                       setter=lambda v: self._set_impact("V", v))
        if self._port():
            self.add_input("F_ext", "N", "external force on the impactor, positive away from the "
                           "wall (held constant over each communication step; a push toward the "
                           "wall is negative)")
        if self.scene["drive_input"]:
            self._register_drive()
        self.add_integer("N", "number of layers (chosen at build time)", CP, FIXED,
                         getter=lambda: n)
        for name, unit, desc, fn in (
            ("M0", "kg", "nominal impactor mass 2 PE / V0^2", lambda: self._chain().M0_kg),
            ("V0", "m/s", "nominal impact velocity 2 c0 |eps0|", lambda: self._chain().V0_m_per_s),
            ("tau_l", "s", "linear transit time N sqrt(m/b1)", lambda: self._chain().tau_l_s),
            ("T_s", "s", "the paper's duration 1.2 tau_l", lambda: self._chain().T_s_s),
        ):
            self.add_real(name, unit, desc, CP, FIXED, getter=fn, initial=Fmi2Initial.calculated)
        _outputs.declare(self.add_output, self._o, self._scalar, n, self.scene)
        if self._port():
            self.add_output("contact_force_max", "N", "running continuous-time maximum of "
                            "contact_force (on the integrator's dense output, every internal step)",
                            lambda: self._scalar("contact_force_max"))
            self.add_output("t_contact_force_max", "s", "time of contact_force_max",
                            lambda: self._scalar("t_contact_force_max"))
        self.add_integer("solver_steps", "accepted integrator steps so far", OUT, _base.DISCRETE,
                         getter=lambda: int(self._sim.stats["n_accepted"]) if self._sim else 0)

    def _port(self):
        """Whether this build has a coupling port (F_ext, and with the drive also the drive's)."""
        return bool(self.scene["force_input"] or self.scene["drive_input"])

    def _register_drive(self):
        """The kinematic port's variables (README.md, docs/cosim.md "Wiring")."""
        for name, unit in (("k_drive", "N/m"), ("c_drive", "N.s/m")):
            self.add_parameter(name, unit, f"{'stiffness' if name[0] == 'k' else 'damping'} of "
                               "the element joining the driving body to the impactor (>= 0)")
        for name, unit, what in (("y_drive", "m", "position"), ("v_drive", "m/s", "velocity"),
                                 ("a_drive", "m/s2", "acceleration")):
            self.add_input(name, unit, f"the driving body's {what} at the start of each "
                           "communication step (positive away from the wall; extrapolated "
                           "inside the step as y + v tau + a tau^2/2; applied when it changes)")
        self.add_output("F_drive", "N", "force of the drive on the impactor, k_drive (y_d - "
                        "y_impactor) + c_drive (v_d - v_impactor), at the communication point "
                        "(the partner feels -F_drive)", lambda: self._scalar("F_drive"))
        self.add_output("dF_drive", "N/s", "time derivative of F_drive at the communication "
                        "point, exact from the state", lambda: self._scalar("dF_drive"))

    # -- values -----------------------------------------------------------------------
    def check_value(self, name, value):
        """``value`` for parameter or input ``name`` (material: int, else float) if it is
        valid; ValueError naming the value and the valid range otherwise."""
        if name == "material":
            if (isinstance(value, bool) or not isinstance(value, numbers.Real)
                    or value not in MATERIAL_CODES):
                raise ValueError(f"material = {value!r} is invalid: use 0 (bistable) or 1 (linear)")
            return int(value)
        unit = self.FREE_INPUTS.get(name)
        what = f"input {name} [{unit}]" if unit else f"parameter {name}"
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"{what} = {value!r} is invalid: must be a finite number")
        value = float(value)
        if name == "M":
            _sim_mod.validate_impact(value, 0.0)
        elif name == "V":
            _sim_mod.validate_impact(1.0, value)
        elif not math.isfinite(value):
            raise ValueError(f"{what} = {value!r} is invalid: must be a finite number")
        elif name == "tolerance":
            _sim_mod.validate_rtol(value)
        elif name in ("eta", "k_drive", "c_drive") and value < 0:
            raise ValueError(f"parameter {name} = {value!r} is invalid: must be >= 0")
        elif name not in ("b2", "eta", "k_drive", "c_drive", *self.FREE_INPUTS) and value <= 0:
            raise ValueError(f"parameter {name} = {value!r} is invalid: must be > 0")
        return value

    def check_tolerance(self, tolerance):
        _sim_mod.validate_rtol(tolerance)

    def value_in_use(self, name):
        # the tolerance in use is the run's (fmi2SetupExperiment's unless `tolerance` was set)
        return self._sim.rtol if name == "tolerance" else getattr(self, name)

    def parameter_changed(self, name):
        if name == "tolerance":
            self._tolerance_set = True

    def check_set_together(self, names):
        # the spring law must stay bistable (b2^2 > 4 b1 b3): b1, b2, b3 set in one call are
        # checked together; the derived M0, V0, T_s then exist
        if not self.initialised and {"b1", "b2", "b3", "m", "a"} & set(names):
            try:
                self._chain().check_spring_law()
            except ValueError as exc:
                raise ValueError(f"fmi2SetReal of {', '.join(names)} refused: {exc} (set b1, "
                                 "b2, b3 together in one fmi2SetReal call to change the law)"
                                 ) from None

    def _set_impact(self, name, value):
        value = self.check_value(name, value)  # invalid in itself: refused at any time
        if not self.initialised:
            setattr(self, name, value)
        elif value != getattr(self, name):
            self.warn(f"input {name} = {value!r} refused: {name} is read once, at the instant of "
                      f"impact (initialisation); the run keeps {name} = {getattr(self, name)!r}. "
                      "Use fmi2Reset to start a new impact.")

    # -- lifecycle ----------------------------------------------------------------------
    def _chain(self, values=None):
        v = values or {k: getattr(self, k) for k in self.SAVED_VALUES}
        return ChainParameters(b1_N_per_m=v["b1"], b2_N_per_m2=v["b2"], b3_N_per_m3=v["b3"],
                               k_lin_N_per_m=v["k_lin"], m_kg=v["m"], K_c_N_per_m1p5=v["K_c"],
                               a_m=v["a"], eta_Ns_per_m=v["eta"], n_layers=self.n_layers)

    def exit_initialization_mode(self):
        # A ValueError here names the bad value: fmi2Error (fmu_library.refusal_mark),
        # and so does any numerical failure in setting up the run; the instance stays in
        # initialization mode.
        rtol = self.tolerance
        if not self._tolerance_set and self._setup["tolerance"] is not None:
            rtol = float(self._setup["tolerance"])
        stop = self._setup["stop"]
        t_stop = math.inf if stop is None else float(stop) - self._setup["start"]
        try:
            sim = self._make_sim(rtol, t_stop)
        except (ArithmeticError, ValueError) as exc:
            raise ValueError(f"fmi2ExitInitializationMode: the run cannot start "
                             f"({type(exc).__name__}: {exc})") from None
        self._sim, self._t_start = sim, self._setup["start"]
        if self.scene["drive_input"]:  # F_drive at t = 0 is read before the first step
            sim.set_external_force(self.F_ext)
            sim.set_drive(*(getattr(self, k) for k in self.DRIVE_INPUTS))
        self._start_comm(sim, self._t_start)
        self._out = None

    def _make_sim(self, rtol, t_stop, values=None):
        v = values or {k: getattr(self, k) for k in self.SAVED_VALUES}
        sim = ChainSimulation(self._chain(v), MATERIAL_CODES[v["material"]], v["M"], v["V"],
                              rtol=rtol, t_stop_s=t_stop,
                              track="all" if self.scene["ke_max_per_layer"] else "mid",
                              drive=(v["k_drive"], v["c_drive"]) if self.scene["drive_input"] else None)
        # an input that changes at communication points needs steps that end there
        sim.clip_steps = self._port()
        return sim

    def do_step(self, current_time, step_size):
        # the call order, the time and the step size are checked before (fmi2_checked)
        sim = self._sim
        # The step ends at currentCommunicationPoint + communicationStepSize (the master's own
        # sum: FMI 3.0 4.2.1, "computing of t_i+1 by one addition, avoiding accumulation of
        # numerical errors"), but never before the FMU's time: a currentCommunicationPoint
        # within the matching tolerance behind it with a tiny step must not set time back.
        t_end = max(float(current_time) + float(step_size), self._fmi2_time)
        t_target = t_end - self._t_start
        if t_target > sim.t_stop * (1 + 1e-12) + 1e-300:  # FMI 2.0 section 2.1.6: fmi2Error
            raise ValueError(f"fmi2DoStep: t = {current_time + step_size!r} is past stopTime "
                             f"({sim.t_stop + self._t_start!r}): refused, the instance is "
                             "unchanged")
        span = _valid.SPAN_MAX_T_S * sim.params.T_s_s  # without a stop time: the same bound
        if t_target > span:
            raise ValueError(f"fmi2DoStep: t = {current_time + step_size!r} is invalid: a run "
                             f"spans at most {_valid.SPAN_MAX_T_S:g} T_s = {span:.6g} s from "
                             f"startTime {self._t_start!r}; refused, the instance is unchanged")
        t_run = min(t_target, sim.t_stop)
        comm = self._comm
        status, self._fast_failure = self._fast_failure, 0
        if not status:  # (else the shim's fast path took this step and it failed)
            if self._port():
                comm.set_inputs(self._input_values())
            status = comm.advance(t_run)
        if status < 0:  # the instance is as before the call (comm_step.step_or_keep)
            return self.discard(str(sim.integration_error(status, comm.budget,
                                                          STEPS_PER_DO_STEP, t_run,
                                                          comm.failure())))
        comm.at(t_run)
        self._out = None
        self._step_end = t_end  # the FMU's time now (SlaveBase.after_fmi_call)
        return True

    def _inputs(self):
        """The port inputs this build has."""
        return self.PORT_INPUTS if self.scene["drive_input"] else self.PORT_INPUTS[:1]

    def _input_values(self) -> dict:
        """The port inputs this build has, as set now (for CommStep.set_inputs)."""
        return {k: getattr(self, k) for k in self._inputs()}

    def _start_comm(self, sim, t_start):
        """The run's communication steps (comm_step.CommStep: the port's inputs as set now)."""
        span = _valid.SPAN_MAX_T_S * sim.params.T_s_s
        self._comm = CommStep(sim, self._port(), self.scene["drive_input"], STEPS_PER_DO_STEP,
                              t_start, span)
        self._comm.set_inputs(self._input_values())
        self._fast = None

    def _o(self, key):
        """The per-layer array ``key`` (absorber_outputs.value_at) at the communication point,
        computed on the first read after a step that needs it; before initialisation the
        instant of impact (not kept: the inputs may still change)."""
        if self._sim is not None:
            if self._out is None:
                self._out = {}
            return _outputs.value_at(self._out, key, self._sim, self._comm.t_now, self.a)
        return self._before_start()[key]

    def _scalar(self, name):
        """The scalar output ``name`` at the communication point (comm_step, its group
        computed on the first read after a step); before initialisation as _o."""
        if self._comm is not None:
            return self._comm.output(name)
        if name in ("contact_force_max", "t_contact_force_max"):
            return 0.0 if name == "contact_force_max" else self._t_start
        return self._before_start()[name]

    def _before_start(self):
        drive = None
        if self.scene["drive_input"]:
            drive = tuple(getattr(self, k) for k in ("F_ext", "k_drive", "c_drive",
                                                     *self.DRIVE_INPUTS))
        return _outputs.values_before_start(self.n_layers, state_size(self.n_layers),
                                            self.M, self.V, drive)

    # -- complete state (rollback by a master) ---------------------------------------------
    def get_model_state(self):
        sim = self._sim
        return {"scene": dict(self.scene), "tolerance_set": self._tolerance_set,
                "t_start": self._t_start,
                "rtol": None if sim is None else sim.rtol,
                "t_stop": None if sim is None else sim.t_stop,
                "t_now": None if sim is None else self._comm.t_now,
                "sim": None if sim is None else sim.get_state(),
                "contact_peak": None if sim is None else list(self._comm.peak),
                # the outputs at the communication point where computed (after fmi2Discard
                # nothing can compute them again)
                "out": None if sim is None else self._known_outputs()}

    def _known_outputs(self):
        """{key: float64 array} of the outputs known at the communication point (the arrays
        computed, the scalar groups read), or None where none is."""
        names = _outputs.scalar_names(self.scene)
        known = {k: v for k, v in self._comm.known().items() if k in names}
        known.update(self._out or {})
        return {k: np.asarray(v, dtype=float) for k, v in known.items()} or None

    def check_model_state(self, state, values, started):
        """(tolerance_set, t_start, the simulation or None, t_now), checked against this
        instance: its build (the scene: N, ports, outputs), the integrator's arrays
        (ChainSimulation.check_state)."""
        saved = state["scene"]
        if not isinstance(saved, dict):
            raise ValueError(f"saved scene {saved!r} is not a dict")
        keys = sorted(set(saved) | set(self.scene), key=lambda k: (k != "n_layers", k))
        differ = [f"{'N' if k == 'n_layers' else k} = {saved.get(k, '(none)')!r} there, "
                  f"{self.scene.get(k, '(none)')!r} here"
                  for k in keys if saved.get(k) != self.scene.get(k)]
        if differ:
            raise ValueError("the state is of another build of this FMU (build options differ: "
                             + "; ".join(differ) + ")")
        if not isinstance(state["tolerance_set"], bool):
            raise ValueError(f"saved tolerance_set {state['tolerance_set']!r} is not a bool")
        rest = (state["tolerance_set"], _base.fixes.finite_value(state["t_start"], "saved t_start"))
        if started != (state["sim"] is not None):
            raise ValueError(f"FMI state {state['fmi2']['state']!r} does not fit a state "
                             f"{'without' if started else 'with'} a running simulation")
        if not started:
            if any(state[k] is not None for k in ("rtol", "t_stop", "t_now", "contact_peak", "out")):
                raise ValueError("rtol, t_stop, t_now, contact_peak and out must be empty "
                                 "before initialisation")
            return rest + (None, None, None, None)
        _sim_mod.validate_rtol(state["rtol"])
        t_now = _base.fixes.finite_value(state["t_now"], "saved t_now")
        t_stop = state["t_stop"]  # inf: no stop time; ChainSimulation checks the rest
        if isinstance(t_stop, bool) or not isinstance(t_stop, numbers.Real):
            raise ValueError(f"saved t_stop = {t_stop!r} is not a number")
        sim = self._make_sim(float(state["rtol"]), float(t_stop), values)
        sim.set_state(state["sim"])  # ChainSimulation.check_state: sizes, dtypes, values
        out = self._checked_outputs(state["out"], len(sim.x))
        # outputs still to be computed from the integrator need t_now in its last step
        all_saved = out is not None and len(out) == len(_outputs.keys(self.scene))
        if not all_saved and not sim.t_old - 1e-15 * max(1.0, sim.t) <= t_now <= sim.t:
            raise ValueError(f"saved t_now = {t_now!r} is outside the integrator's last step "
                             f"[{sim.t_old!r}, {sim.t!r}]")
        peak = state["contact_peak"]
        if not isinstance(peak, (list, tuple)) or len(peak) != 2:
            raise ValueError(f"saved contact_peak {peak!r} is not a (force, time) pair")
        peak = tuple(_base.fixes.finite_value(v, "saved contact_peak") for v in peak)
        return rest + (sim, t_now, peak, out)

    def _checked_outputs(self, out, size):
        """A saved output dict (some of absorber_outputs.keys, their shapes) or None."""
        if out is None:
            return None
        expected = _outputs.keys(self.scene)
        if not isinstance(out, dict) or not set(out) <= set(expected):
            raise ValueError(f"saved outputs are not this build's {list(expected)}")
        checked = {}
        for k in out:
            a, want = out[k], _outputs.shape(k, self.n_layers, size)
            if not isinstance(a, np.ndarray) or a.dtype != np.float64 or a.shape != want:
                raise ValueError(f"saved output {k} is not a float64 array of shape {want}")
            checked[k] = a.copy() if want else float(a)
        return checked

    def restore_model_state(self, checked):
        self._tolerance_set, self._t_start, sim, t_now, peak, out = checked
        self._sim, self._out, self._comm, self._fast_failure = sim, None, None, 0
        if sim is not None:
            self._start_comm(sim, self._t_start)
            self._comm.at(t_now)
            self._comm.peak = peak
            out = out or {}
            self._comm.know({k: v for k, v in out.items() if not _outputs.shape(k, 1, 1)})
            self._out = {k: v for k, v in out.items() if _outputs.shape(k, 1, 1)} or None

    # -- the status shim's fast path (fmu_src/status_shim/fast_path.c) ----------------------
    def _fast_path_codes(self):
        """What the shim's fast path answers: comm_step's scalar outputs and port inputs."""
        return self.fast_path_codes({name: k for k, name in enumerate(_comm_mod.OUTPUTS)},
                                    _comm_mod.INPUT_SLOTS)

    def before_fmi_call(self):
        comm = self._comm
        if comm is None or self._fast is None:
            return
        steps, inputs, failed = comm.take_fast_steps()
        if steps:  # the fast path stepped: its time, its communication point
            self._fmi2_time = comm.fmi_time
            self._out = None
        if inputs:
            for name in self._inputs():
                setattr(self, name, comm.input_value(name))
        self._fast_failure = failed

    def after_fmi_call(self):
        super().after_fmi_call()
        if self._comm is None or not self.may_arm_fast_path():
            return
        if self._fast is None:
            fast = importlib.import_module(_core.__name__ + ".fast_path")
            self._fast = fast.Handles(self._comm)
            self._fast_args = (fast.DO_STEP_ADDRESS, fast.OUTPUT_ADDRESS,
                               self._fast.arrays.ctypes.data, self._comm.dims.ctypes.data,
                               self._comm.live.ctypes.data, self._fast_codes.ctypes.data,
                               self._fast_codes.size, _comm_mod.L_INPUTS_SET)
        self._fast.update()
        comm = self._comm
        comm.live[_comm_mod.L_FMI_TIME] = self._fmi2_time
        comm.set_inputs(self._input_values())
        self._fast_arm(*self._fast_args)


BistableAbsorber = _base.end_of_slave_file(BistableAbsorber, globals(), locals(), _core, _outputs)
