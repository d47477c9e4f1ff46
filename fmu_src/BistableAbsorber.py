"""BistableAbsorber: the paper's bistable chain as an FMI 2.0 Co-Simulation slave (pythonfmu).

This class only declares variables and maps the FMI lifecycle onto
``bistable_absorber.simulation.ChainSimulation``; the numerics live in the core package,
which the FMU bundles in its resources.

When inputs are read: M and V are read once, at fmi2ExitInitializationMode (the instant of
impact). A later fmi2SetReal that changes either is rejected: the value in use is kept, and
a warning is logged naming the value that was refused. Parameters (fixed) likewise may only
change before initialisation ends. fmi2Reset brings back a fresh instance. FMI 2.0's call
order, communication time and value references are checked in front of this class
(pythonfmu_fixes.fmi2_checked); a saved state is checked against this instance before it is
restored (_checked_state, ChainSimulation.check_state).

Communication steps: the integrator chooses its own steps and never clips them at
communication points; values at a communication point come from the 7th-order dense output
and the running maximum is tracked inside the step loop, so results do not depend on the
communication step size.
"""
import hashlib
import io
import json
import math
import numbers
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Initial, Fmi2Status

_HERE = Path(__file__).resolve().parent


def _load_core():
    """Import the bundled core from a stable per-user copy keyed by its content hash.

    numba caches compiled code next to the source file; an FMU is unpacked into a new
    temporary folder by most importers, which would force a recompilation (seconds) in every
    new process. A copy at a fixed path keeps the cache valid across processes. The module is
    loaded under its own name so that it never mixes with an installed ``bistable_absorber``.
    """
    import importlib.util
    src = _HERE / "bistable_absorber"
    digest = hashlib.sha256()
    for f in sorted(src.glob("*.py")):
        digest.update(f.name.encode() + f.read_bytes())
    tag = digest.hexdigest()[:16]
    name = f"bistable_absorber_fmu_{tag}"
    if name in sys.modules:
        return sys.modules[name]
    base = Path(os.environ.get("BISTABLE_ABSORBER_CACHE")
                or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "bistable_absorber")
    pkg = base / tag / "bistable_absorber"
    try:
        if not (pkg / "__init__.py").exists():
            base.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(dir=base))
            shutil.copytree(src, tmp / "bistable_absorber",
                            ignore=shutil.ignore_patterns("__pycache__"))
            try:
                (base / tag).mkdir(exist_ok=True)
                os.replace(tmp / "bistable_absorber", pkg)  # atomic: parallel processes are safe
            except OSError:
                pass  # another process won the race; its copy is identical
            shutil.rmtree(tmp, ignore_errors=True)
    except OSError:
        pkg = src  # read-only home: run from the bundle (numba then compiles in memory)
    spec = importlib.util.spec_from_file_location(name, pkg / "__init__.py",
                                                  submodule_search_locations=[str(pkg)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _load_fixes():
    """fmu_src/pythonfmu_fixes.py (bundled beside this file in the FMU), imported under a name
    keyed by its content, so that two FMUs built from different versions never share one."""
    import importlib.util
    path = _HERE / "pythonfmu_fixes.py"
    name = "pythonfmu_fixes_" + hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


MODEL_IDENTIFIER = "BistableAbsorber"


if locals() is not globals():
    # pythonfmu 0.7 runs this file twice per fmi2Instantiate: it imports the module, then
    # executes the file's text again in the imported module's namespace (its "findClass"
    # looks for the Fmi2Slave subclass among the new names).  An exception in that second
    # run is not handled there and crashes the host (segfault in PySlaveInstance's
    # constructor).  So this run only reuses what the import made, touching no file; it
    # ends with pythonfmu_fixes.finish_second_run (the module leaves sys.modules, so that
    # the next instance imports its own file; what pythonfmu leaks is balanced).
    _core = globals().get("_core") or _load_core()
    _fixes = globals().get("_fixes") or _load_fixes()
else:
    _core = _load_core()
    _fixes = _load_fixes()
    #: one class per content of this file and its core (pythonfmu_fixes.slave_class)
    _SLAVE_KEY = _fixes.content_key(__file__, _core.__name__, _fixes.__name__)
_params_mod = sys.modules[_core.__name__ + ".parameters"]
_sim_mod = sys.modules[_core.__name__ + ".simulation"]
ChainParameters = _params_mod.ChainParameters
ChainSimulation = _sim_mod.ChainSimulation
IntegrationError = _sim_mod.IntegrationError
DEFAULT_RTOL = _sim_mod.DEFAULT_RTOL
state_size = sys.modules[_core.__name__ + ".equations"].state_size

MATERIAL_CODES = {0: "bistable", 1: "linear"}

#: Units of the FMU's variables (FMI UnitDefinitions: name -> SI base-unit exponents).
UNIT_DEFINITIONS = {
    "kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "m/s": {"m": 1, "s": -1},
    "N": {"kg": 1, "m": 1, "s": -2}, "J": {"kg": 1, "m": 2, "s": -2},
    "N/m": {"kg": 1, "s": -2}, "N/m2": {"kg": 1, "m": -1, "s": -2},
    # kg m^-1/2 s^-2 has a fractional exponent, which BaseUnit (integers) cannot express
    "N/m3": {"kg": 1, "m": -2, "s": -2}, "N/m1.5": {},
    "N.s/m": {"kg": 1, "s": -1}, "1": {},
}


def _check_value(name, value):
    """``value`` for parameter or input ``name`` (material: int, else float) if it is valid;
    ValueError naming the value and the valid range otherwise.  The rule for fmi2Set* and
    for a restored state alike."""
    if name == "material":
        if (isinstance(value, bool) or not isinstance(value, numbers.Real)
                or value not in MATERIAL_CODES):
            raise ValueError(f"material = {value!r} is invalid: use 0 (bistable) or 1 (linear)")
        return int(value)
    what = "input F_ext [N]" if name == "F_ext" else f"parameter {name}"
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
    elif name == "eta" and value < 0:
        raise ValueError(f"eta = {value!r} is invalid: must be >= 0")
    elif name not in ("b2", "eta", "F_ext") and value <= 0:
        raise ValueError(f"parameter {name} = {value!r} is invalid: must be > 0")
    return value


def _load_scene(resources):
    """The build-time scene (scene.json in the resources): N and which outputs exist."""
    scene = {"n_layers": 100, "ke_per_layer": True, "strain_per_layer": False,
             "ke_max_per_layer": False, "force_input": False}
    if resources:
        path = Path(resources) / "scene.json"
        if path.exists():
            scene.update(json.loads(path.read_text()))
    return scene


class BistableAbsorber(Fmi2Slave):
    author = "bistable-absorber project"
    description = ("Bistable-metamaterial impact absorber: a chain of N masses joined by cubic "
                   "bistable springs with intersite damping, a wall, and a rigid impactor behind "
                   "a Hertz contact (Fancher et al.; MODEL.md)")
    version = "0.1.0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        _fixes.install(self, MODEL_IDENTIFIER)
        self.scene = _load_scene(self.resources)
        n = self.n_layers = int(self.scene["n_layers"])
        defaults = ChainParameters(n_layers=n)
        self._defaults = defaults
        self.units = {}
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
        self._tolerance_set = False
        self._setup = {"start": 0.0, "stop": None, "tolerance": None}
        self._sim = None
        self._t_start = 0.0
        self._out = None
        self._register_all()

    # -- variables ------------------------------------------------------------------
    def _real(self, name, unit, description, causality, variability=None, getter=None,
              setter=None, initial=None):
        self.units[name] = unit
        self.register_variable(Real(name, causality=causality, variability=variability,
                                    description=description, getter=getter, setter=setter,
                                    initial=initial))

    def _register_all(self):
        P, CP, IN, OUT = (Fmi2Causality.parameter, Fmi2Causality.calculatedParameter,
                          Fmi2Causality.input, Fmi2Causality.output)
        fixed, cont = Fmi2Variability.fixed, Fmi2Variability.continuous
        n = self.n_layers
        self.register_variable(Integer(
            "material", causality=P, variability=fixed,
            description="0 = bistable (the paper's cubic fit F_L), 1 = linear control (k_lin u)",
            setter=lambda v: self._set_param("material", int(v))))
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
            self._real(name, unit, desc, P, fixed, setter=lambda v, k=name: self._set_param(k, float(v)))
        self._real("M", "kg", "impactor mass (read at initialisation)", IN, cont,
                   setter=lambda v: self._set_input("M", v))
        self._real("V", "m/s", "impact speed toward the wall (read at initialisation)", IN, cont,
                   setter=lambda v: self._set_input("V", v))
        if self.scene["force_input"]:
            self._real("F_ext", "N", "external force on the impactor, positive away from the wall "
                       "(held constant over each communication step; a push toward the wall is "
                       "negative)", IN, cont, setter=self._set_force)
        self.register_variable(Integer("N", causality=CP, variability=fixed,
                                       description="number of layers (chosen at build time)",
                                       getter=lambda: n))
        for name, unit, desc, fn in (
            ("M0", "kg", "nominal impactor mass 2 PE / V0^2", lambda: self._chain().M0_kg),
            ("V0", "m/s", "nominal impact velocity 2 c0 |eps0|", lambda: self._chain().V0_m_per_s),
            ("tau_l", "s", "linear transit time N sqrt(m/b1)", lambda: self._chain().tau_l_s),
            ("T_s", "s", "the paper's duration 1.2 tau_l", lambda: self._chain().T_s_s),
        ):
            self._real(name, unit, desc, CP, fixed, getter=fn, initial=Fmi2Initial.calculated)
        outputs = [
            ("KE_mid", "J", f"kinetic energy of layer N/2 = {n // 2}", lambda: self._o("ke")[n // 2 - 1]),
            ("KE_mid_max", "J", "running continuous-time maximum of KE_mid", lambda: self._o("ke_mid_max")),
            ("t_KE_mid_max", "s", "time of KE_mid_max", lambda: self._o("t_ke_mid_max")),
            ("KE_impactor", "J", "kinetic energy of the impactor", lambda: self._o("ke")[n]),
            ("y_impactor", "m", "impactor displacement (positive away from the wall)", lambda: self._o("x")[n]),
            ("v_impactor", "m/s", "impactor velocity (negative toward the wall)", lambda: self._o("x")[2 * n + 1]),
            ("contact_force", "N", "Hertz contact force K_c [d]_+^{3/2}", lambda: self._o("fc")),
            ("contact_overlap", "m", "overlap d = y_N - y_impactor (contact if > 0)", lambda: self._o("d")),
            ("E_kinetic", "J", "kinetic energy of layers and impactor", lambda: self._o("ek")),
            ("E_spring", "J", "energy stored in the layer springs", lambda: self._o("es")),
            ("E_contact", "J", "energy stored in the contact, 2/5 K_c d^{5/2}", lambda: self._o("ec")),
            ("E_dissipated", "J", "energy dissipated by the dashpots", lambda: self._o("ed")),
            ("W_external", "J", "work done on the impactor by F_ext (0 without the force port)",
             lambda: self._o("ew")),
            ("energy_error", "1", "largest relative departure of the energy balance over the "
                                  "integrator's completed steps", lambda: self._o("eerr")),
        ]
        for name, unit, desc, fn in outputs:
            self._real(name, unit, desc, OUT, cont, getter=fn)
        if self.scene["ke_per_layer"]:
            for i in range(n):
                self._real(f"KE[{i + 1}]", "J", f"kinetic energy of layer {i + 1} (1 = at the wall)",
                           OUT, cont, getter=lambda i=i: self._o("ke")[i])
        if self.scene["ke_max_per_layer"]:
            for i in range(n):
                self._real(f"KE_max[{i + 1}]", "J", f"running maximum of KE[{i + 1}]",
                           OUT, cont, getter=lambda i=i: self._o("ke_max")[i])
        if self.scene["strain_per_layer"]:
            for i in range(n):
                self._real(f"strain[{i + 1}]", "1", f"strain u_{i + 1} / a of spring {i + 1}",
                           OUT, cont, getter=lambda i=i: self._o("strain")[i])
        self.register_variable(Integer("solver_steps", causality=OUT,
                                       variability=Fmi2Variability.discrete,
                                       description="accepted integrator steps so far",
                                       getter=lambda: int(self._sim.stats["n_accepted"]) if self._sim else 0))

    # -- setters ------------------------------------------------------------------------
    def _set_param(self, name, value):
        if self._sim is not None:
            # the tolerance in use is the run's (fmi2SetupExperiment's unless `tolerance` was set)
            in_use = self._sim.rtol if name == "tolerance" else getattr(self, name)
            if value != in_use:
                raise ValueError(f"parameter {name} cannot change after initialisation "
                                 f"(in use: {in_use!r}, refused: {value!r}); "
                                 "use fmi2Reset to start over")
            return
        setattr(self, name, _check_value(name, value))
        if name == "tolerance":
            self._tolerance_set = True

    def _set_input(self, name, value):
        value = float(value)
        if self._sim is None:
            setattr(self, name, _check_value(name, value))
        elif value != getattr(self, name):
            self.log(f"input {name} = {value!r} refused: {name} is read once, at the instant of "
                     f"impact (initialisation); the run keeps {name} = {getattr(self, name)!r}. "
                     "Use fmi2Reset to start a new impact.", Fmi2Status.warning)

    def _set_force(self, value):
        self.F_ext = _check_value("F_ext", value)

    # -- lifecycle ----------------------------------------------------------------------
    def _chain(self, values=None):
        v = values or {k: getattr(self, k) for k in self._PARAMS}
        return ChainParameters(b1_N_per_m=v["b1"], b2_N_per_m2=v["b2"], b3_N_per_m3=v["b3"],
                               k_lin_N_per_m=v["k_lin"], m_kg=v["m"], K_c_N_per_m1p5=v["K_c"],
                               a_m=v["a"], eta_Ns_per_m=v["eta"], n_layers=self.n_layers)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        for name, value in (("startTime", start_time), ("stopTime", stop_time)):
            if value is not None and not math.isfinite(value):
                raise ValueError(f"fmi2SetupExperiment: {name} = {value!r} is invalid: must be finite")
        if stop_time is not None and stop_time <= start_time:
            raise ValueError(f"fmi2SetupExperiment: stopTime = {stop_time!r} must be > startTime = {start_time!r}")
        if tolerance is not None:
            _sim_mod.validate_rtol(tolerance)
        self._setup = {"start": float(start_time), "stop": stop_time, "tolerance": tolerance}

    def exit_initialization_mode(self):
        # A ValueError here names the bad value; pythonfmu logs it, and the status shim turns
        # its fmi2Fatal into fmi2Error (pythonfmu_fixes.refused_input_flag).  So does any
        # numerical failure in setting up the run: the instance stays in initialization mode.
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
        self._mark_outputs(0.0)

    def _make_sim(self, rtol, t_stop, values=None):
        v = values or {k: getattr(self, k) for k in self._PARAMS}
        sim = ChainSimulation(self._chain(v), MATERIAL_CODES[v["material"]], v["M"], v["V"],
                              rtol=rtol, t_stop_s=t_stop,
                              track="all" if self.scene["ke_max_per_layer"] else "mid")
        # an input that changes at communication points needs steps that end there
        sim.clip_steps = bool(self.scene["force_input"])
        return sim

    def do_step(self, current_time, step_size):
        # the call order, the time and the step size are checked before (fmi2_checked)
        sim = self._sim
        t_target = current_time + step_size - self._t_start
        if t_target > sim.t_stop * (1 + 1e-12) + 1e-300:
            self.log(f"fmi2DoStep: t = {current_time + step_size!r} is past stopTime "
                     f"({sim.t_stop + self._t_start!r}): step discarded", Fmi2Status.discard)
            return False
        try:
            if self.scene["force_input"]:
                sim.set_external_force(self.F_ext)
            sim.advance_to(min(t_target, sim.t_stop))
        except IntegrationError as exc:
            self.log(str(exc), Fmi2Status.discard)
            return False
        self._mark_outputs(min(t_target, sim.t_stop))
        return True

    def terminate(self):
        _fixes.on_terminate(self, MODEL_IDENTIFIER)

    def _mark_outputs(self, t):
        """Outputs at t are computed on the first fmi2Get after the step (a master that
        reads rarely pays nothing per step)."""
        self._out = None
        self._t_now = t

    def _update_outputs(self, t):
        sim = self._sim
        n = self.n_layers
        x = sim.state_at(t)
        masses = sim._masses
        ke = 0.5 * masses * x[n + 1:2 * n + 2] ** 2
        e = sim.energies(x)
        d = x[n - 1] - x[n]
        ke_mid_max, t_mid_max = sim.ke_max_until(t, sim.mid - 1)
        out = {"x": x, "ke": ke, "ke_mid_max": ke_mid_max, "t_ke_mid_max": t_mid_max + self._t_start,
               "d": d, "fc": self.K_c * d ** 1.5 if d > 0 else 0.0,
               "ek": e["kinetic"], "es": e["spring"], "ec": e["contact"], "ed": e["dissipated"],
               "ew": e["external_work"], "eerr": sim.energy_error_max}
        if self.scene["strain_per_layer"]:
            out["strain"] = np.diff(x[:n], prepend=0.0) / self.a
        if self.scene["ke_max_per_layer"]:
            out["ke_max"] = np.array([sim.ke_max_until(t, b)[0] for b in range(n)])
        self._out = out
        self._t_now = t

    def _o(self, key):
        if self._out is None and self._sim is not None:
            self._update_outputs(self._t_now)
        if self._out is None:  # before initialisation: the instant of impact
            n = self.n_layers
            x = np.zeros(state_size(n))
            x[2 * n + 1] = -self.V
            ke = np.zeros(n + 1)
            ke[n] = 0.5 * self.M * self.V ** 2
            early = {"x": x, "ke": ke, "ke_mid_max": 0.0, "t_ke_mid_max": 0.0, "d": 0.0, "fc": 0.0,
                     "ek": ke[n], "es": 0.0, "ec": 0.0, "ed": 0.0, "ew": 0.0, "eerr": 0.0,
                     "strain": np.zeros(n), "ke_max": ke[:n]}
            return early[key]
        return self._out[key]

    # -- model description: what pythonfmu leaves out -----------------------------------
    def to_xml(self, model_options=dict()):
        """pythonfmu's modelDescription plus units, UnitDefinitions and InitialUnknowns."""
        from xml.etree.ElementTree import Element, SubElement
        root = super().to_xml(model_options)
        units = SubElement(root, "UnitDefinitions")
        for name, exps in UNIT_DEFINITIONS.items():
            unit = SubElement(units, "Unit", {"name": name})
            if exps:
                SubElement(unit, "BaseUnit", {k: str(v) for k, v in exps.items()})
        # FMI 2.0 fixes the order of the children of fmiModelDescription
        root.remove(units)
        root.insert(list(root).index(root.find("CoSimulation")) + 1, units)
        initial_unknowns = []
        for index, sv in enumerate(root.find("ModelVariables"), start=1):
            real = sv.find("Real")
            if real is not None and sv.get("name") in self.units:
                real.set("unit", self.units[sv.get("name")])
            causality, initial = sv.get("causality"), sv.get("initial")
            if causality == "calculatedParameter" or (
                    causality == "output" and initial in (None, "approx", "calculated")):
                initial_unknowns.append(index)
        structure = root.find("ModelStructure")
        outputs = structure.find("Outputs")
        if outputs is not None:  # outputs depend on the state only, not directly on inputs
            for unknown in outputs:
                unknown.set("dependencies", "")
        node = SubElement(structure, "InitialUnknowns")
        for index in initial_unknowns:
            SubElement(node, "Unknown", {"index": str(index)})
        return root

    # -- complete state (rollback by a master) ---------------------------------------------
    _PARAMS = ("material", "eta", "b1", "b2", "b3", "k_lin", "m", "K_c", "a", "tolerance", "M", "V",
               "F_ext")

    def _get_fmu_state(self):
        sim = self._sim
        return {"n_layers": self.n_layers, "params": {k: getattr(self, k) for k in self._PARAMS},
                "tolerance_set": self._tolerance_set, "setup": dict(self._setup),
                "t_start": self._t_start,
                "rtol": None if sim is None else sim.rtol,
                "t_stop": None if sim is None else sim.t_stop,
                "t_now": None if sim is None else self._t_now,
                "sim": None if sim is None else sim.get_state()}

    def _set_fmu_state(self, state):
        # everything is checked (against this instance's N, layout and ranges) before
        # anything changes: a refused state leaves the instance as it was
        values, rest, sim, t_now = _checked_state(self, state)
        for k, v in values.items():
            setattr(self, k, v)
        self._tolerance_set, self._setup, self._t_start = rest
        self._sim, self._out = sim, None
        if sim is not None:
            self._mark_outputs(t_now)

    @staticmethod
    def _fmu_state_to_bytes(state):
        """Serialise without pickle: arrays to .npz, the small rest to JSON."""
        # never raise on the class (see _fmu_state_from_bytes): a state that failed to
        # deserialize (or any other that cannot be written) gives b"", which stays invalid
        try:
            if "invalid" in state:
                return b""
            buf = io.BytesIO()
            sim = state["sim"]
            arrays = {} if sim is None else {f"sim.{k}": v for k, v in sim.items()}
            meta = {k: v for k, v in state.items() if k != "sim"}
            meta["has_sim"] = sim is not None
            np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
                     **arrays)
            return buf.getvalue()
        except Exception:
            return b""

    @staticmethod
    def _fmu_state_from_bytes(data):
        # Called on the class: an exception here would release the instance's references
        # too (see pythonfmu_fixes.balanced_on_error) with no instance at hand to balance them, so bad bytes
        # give a state that fmi2SetFMUstate refuses instead.
        try:
            with np.load(io.BytesIO(bytes(data)), allow_pickle=False) as z:
                meta = json.loads(z["__meta__"].tobytes().decode())
                sim = {k[4:]: z[k].copy() for k in z.files if k.startswith("sim.")}
            has_sim = meta.pop("has_sim")
            meta["sim"] = sim if has_sim else None
            return meta
        except Exception as exc:
            return {"invalid": f"fmi2DeSerializeFMUstate: not a serialized state of this FMU "
                               f"({len(data)} bytes): {type(exc).__name__}: {exc}"}


def _checked_state(slave, state):
    """What fmi2SetFMUstate restores from ``state`` (a _get_fmu_state dict, perhaps from
    bytes of unknown origin): (parameter values, (tolerance_set, setup, t_start), the
    simulation or None, t_now).  Every key, value, size and range is checked against
    ``slave`` (its N, its scene) with the rules of fmi2Set*; ValueError names the first thing
    wrong.  The FMI part ("fmi2") was checked by pythonfmu_fixes.fmi2_checked."""
    def bad(what):
        return ValueError(f"fmi2SetFMUstate: {what}; the instance is unchanged")

    keys = {"n_layers", "params", "tolerance_set", "setup", "t_start", "rtol", "t_stop",
            "t_now", "sim", "fmi2"}
    if set(state) != keys:
        raise bad(f"not a state of this FMU (missing {sorted(keys - set(state))}, unknown "
                  f"{sorted(set(state) - keys)})")
    if state["n_layers"] != slave.n_layers:
        raise bad(f"the state is of an FMU with N = {state['n_layers']!r} layers; this one has "
                  f"N = {slave.n_layers}")
    params = state["params"]
    if not isinstance(params, dict) or set(params) != set(slave._PARAMS):
        raise bad(f"the saved parameters are not this FMU's {list(slave._PARAMS)}")
    try:
        values = {k: _check_value(k, params[k]) for k in slave._PARAMS}
        setup = state["setup"]
        if not isinstance(setup, dict) or set(setup) != {"start", "stop", "tolerance"}:
            raise ValueError(f"saved experiment setup {setup!r} is invalid")
        start = _fixes.finite_value(setup["start"], "saved startTime")
        stop, tol = setup["stop"], setup["tolerance"]
        if stop is not None and not _fixes.finite_value(stop, "saved stopTime") > start:
            raise ValueError(f"saved stopTime {stop!r} is not > startTime {start!r}")
        if tol is not None:
            _sim_mod.validate_rtol(tol)
        if not isinstance(state["tolerance_set"], bool):
            raise ValueError(f"saved tolerance_set {state['tolerance_set']!r} is not a bool")
        setup = {"start": start, "stop": None if stop is None else float(stop),
                 "tolerance": None if tol is None else float(tol)}
        rest = (state["tolerance_set"], setup,
                _fixes.finite_value(state["t_start"], "saved t_start"))
        started = state["fmi2"]["state"] in _fixes.INITIALISED_STATES
        if started != (state["sim"] is not None):
            raise ValueError(f"FMI state {state['fmi2']['state']!r} does not fit a state "
                             f"{'without' if started else 'with'} a running simulation")
        if not started:
            if any(state[k] is not None for k in ("rtol", "t_stop", "t_now")):
                raise ValueError("rtol, t_stop and t_now must be empty before initialisation")
            return values, rest, None, None
        _sim_mod.validate_rtol(state["rtol"])
        t_now = _fixes.finite_value(state["t_now"], "saved t_now")
        t_stop = state["t_stop"]  # inf: no stop time; ChainSimulation checks the rest
        if isinstance(t_stop, bool) or not isinstance(t_stop, numbers.Real):
            raise ValueError(f"saved t_stop = {t_stop!r} is not a number")
        t_stop = float(t_stop)
        sim = slave._make_sim(float(state["rtol"]), t_stop, values)
        sim.set_state(state["sim"])  # ChainSimulation.check_state: sizes, dtypes, values
    except (ArithmeticError, ValueError, TypeError) as exc:
        raise bad(str(exc)) from None
    t_old, t = sim.t_old, sim.t
    if not t_old - 1e-15 * max(1.0, t) <= t_now <= t:
        raise bad(f"saved t_now = {t_now!r} is outside the integrator's last step "
                  f"[{t_old!r}, {t!r}]")
    return values, rest, sim, t_now


BistableAbsorber = _fixes.slave_class(BistableAbsorber, _SLAVE_KEY)
if locals() is not globals():
    _fixes.finish_second_run(globals(), locals(), "BistableAbsorber")
