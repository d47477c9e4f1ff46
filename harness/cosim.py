"""System-level co-simulation: the absorber FMU coupled to a drop-tower carriage FMU (issue 6).

The system (positions from the instant of impact, positive away from the wall; gravity g
toward the wall):

    wall - chain (N layers) - Hertz contact - striker (M) - suspension (k_s, c_s) - carriage (Mc)

The stiff Hertz contact stays inside the absorber FMU, which integrates it adaptively; the
two FMUs are joined through the soft suspension only:

    absorber  (BistableAbsorber.fmu, built with the F_ext port)
        in:  F_ext        [N]    force on the striker (= impactor), positive away from the wall
        out: y_impactor   [m], v_impactor [m/s]
    carriage  (DropCarriage.fmu, fmu_src/carriage/DropCarriage.py)
        in:  y_striker    [m], v_striker [m/s]
        out: F_striker    [N]    k_s (y_c - y_s) + c_s (v_c - v_s) - M g

This module has four parts:

* ``Scenario``: the example's parameters (one place);
* ``monolithic``: the same system as ONE ODE, integrated by SciPy's solve_ivp (DOP853, tight
  tolerance, contact changes located by terminal events). Its right-hand side is written here
  from MODEL.md and imports nothing of the absorber's core: it is an independent check;
* ``CoSimulation``: a fixed-step master on fmpy (Jacobi or Gauss-Seidel, inputs held over a
  communication step, rollback through fmi2Get/SetFMUstate when a step is discarded or,
  optionally, when the interface force jumps too much);
* the ``cosim`` sub-command of ``python -m harness`` (``register``) and the error-vs-step study
  behind docs/figures/cosim_error_vs_step.png.

Peak contact force. The absorber FMU reports contact_force at communication points only. The
master samples it on a fine grid (``sample_dt``, the absorber is sub-stepped with the same held
F_ext, which does not change the coupling) and refines every candidate peak by golden-section
search: it rolls the absorber back (fmi2SetFMUstate) to the macro step holding the bracket,
replays the identical sub-steps and probes the force at intermediate times. The result is the
continuous-time maximum (to ~1e-9 relative), independent of the sampling.
"""
from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
from ctypes import byref
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from .io_checks import ensure_writable_dir

ROOT = Path(__file__).resolve().parent.parent
CARRIAGE_SRC = ROOT / "fmu_src" / "carriage" / "DropCarriage.py"
METHODS = ("jacobi", "gauss-seidel")
#: Gauss-Seidel orders: which FMU steps first.
ORDERS = ("absorber-first", "carriage-first")
#: The recommended communication step (see docs/cosim.md, measured by ``error_vs_step``).
RECOMMENDED_STEP_S = 5e-6
DEFAULT_METHOD = "jacobi"
#: Interval at which the master samples the absorber's contact force (the peak is then refined).
DEFAULT_SAMPLE_DT = 1e-5


# ------------------------------------------------------------------------------------------
# The example
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Scenario:
    """A drop-tower carriage on a suspension hitting the bistable absorber (SI units).

    Defaults: striker M = 0.05 kg and carriage Mc = 0.15 kg (together 1.07 M0), both moving
    at 1.5 V0 toward the wall at t = 0; suspension k_s = 2e4 N/m (natural frequency of the
    striker-carriage pair sqrt(k_s (1/M + 1/Mc)) = 730 rad/s = 116 Hz, about 40x below the
    contact's ~3e4 rad/s), c_s = 4 N s/m (damping ratio 0.07); run for the paper's
    T_s = 1.2 tau_l. These were chosen so that both compared quantities are well conditioned:
    the peak contact force (a second impact, driven by the carriage, at t = 4.5 ms) and the
    transmitted wave's max KE at layer N/2 move by <= 2e-4 for a 1e-3 change of k_s and by
    ~2e-6 for a 1e-6 change of V. (At V = V0 the bistable chain locks the energy and
    KE_{N/2} ~ 2e-3 of the input changes by tens of percent for a 1e-3 change of k_s: a
    chaotic quantity no coupling can be validated on.)"""
    n_layers: int = 100
    material: str = "bistable"
    eta: float = 0.0                # intersite damping [N s/m]
    M: float = 0.05                 # striker (the absorber's impactor) [kg]
    Mc: float = 0.15                # carriage [kg]
    V: float = float("nan")         # initial speed toward the wall [m/s]; nan: 1.5 V0
    k_s: float = 2.0e4              # suspension stiffness [N/m]
    c_s: float = 4.0                # suspension damping [N s/m]
    g: float = 9.81                 # gravity [m/s^2]
    t_stop: float = float("nan")    # end [s]; nan: T_s of the chain
    rtol: float = 1e-12             # the absorber FMU's integrator tolerance

    def __post_init__(self):
        chain = self.chain()
        if math.isnan(self.V):
            object.__setattr__(self, "V", 1.5 * chain.V0_m_per_s)
        if math.isnan(self.t_stop):
            object.__setattr__(self, "t_stop", chain.T_s_s)
        for name in ("M", "Mc", "k_s", "t_stop"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r} is invalid: must be a finite number > 0")
        for name in ("V", "c_s", "g", "eta"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} = {v!r} is invalid: must be a finite number >= 0")
        if self.material not in ("bistable", "linear"):
            raise ValueError(f"material = {self.material!r} is invalid: use 'bistable' or 'linear'")

    def chain(self):
        from bistable_absorber import UNDAMPED
        return UNDAMPED.with_(n_layers=int(self.n_layers), eta_Ns_per_m=float(self.eta))

    def with_(self, **kw) -> "Scenario":
        return replace(self, **kw)

    @property
    def suspension_omega(self) -> float:
        """Natural frequency of striker and carriage on the suspension alone [rad/s]."""
        return math.sqrt(self.k_s * (1.0 / self.M + 1.0 / self.Mc))


# ------------------------------------------------------------------------------------------
# The monolithic reference: the whole system as one ODE (independent of the absorber core)
# ------------------------------------------------------------------------------------------
class _System:
    """RHS of  wall - N layers - contact - striker - suspension - carriage  (MODEL.md).

    State z = [y_1..y_N, y_s, y_c, v_1..v_N, v_s, v_c]. Links: spring j (1..N) joins body j-1
    and j (body 0 = wall), tension F(u_j) + eta u'_j; link N+1 is the contact, tension
    -K_c [d]_+^{3/2} with d = y_N - y_s (it only pushes); link N+2 is the suspension, tension
    k_s (y_c - y_s) + c_s (v_c - v_s). Body i: mass_i y_i'' = T_{i+1} - T_i - g_i, gravity g_i
    acting on striker and carriage only (as in the co-simulation: the absorber has no gravity).
    """

    def __init__(self, sc: Scenario):
        c = sc.chain()
        self.n = n = int(sc.n_layers)
        self.b1, self.b2, self.b3 = c.b1_N_per_m, c.b2_N_per_m2, c.b3_N_per_m3
        self.linear = sc.material == "linear"
        self.k_lin = c.k_lin_N_per_m
        self.K_c, self.eta = c.K_c_N_per_m1p5, c.eta_Ns_per_m
        self.k_s, self.c_s = sc.k_s, sc.c_s
        self.mass = np.full(n + 2, c.m_kg)
        self.mass[n], self.mass[n + 1] = sc.M, sc.Mc
        self.grav = np.zeros(n + 2)
        self.grav[n:] = sc.g
        self.m = c.m_kg
        self.mid = n // 2            # layer N/2 (1-based); index mid-1

    def spring(self, u):
        if self.linear:
            return self.k_lin * u
        return ((self.b3 * u + self.b2) * u + self.b1) * u

    def rhs(self, z, contact):
        n = self.n
        y, v = z[: n + 2], z[n + 2:]
        T = np.zeros(n + 3)
        u = np.diff(y[:n], prepend=0.0)
        w = np.diff(v[:n], prepend=0.0)
        T[:n] = self.spring(u) + self.eta * w
        if contact:
            d = y[n - 1] - y[n]
            T[n] = -self.K_c * d * math.sqrt(d) if d > 0.0 else 0.0
        T[n + 1] = self.k_s * (y[n + 1] - y[n]) + self.c_s * (v[n + 1] - v[n])
        return np.concatenate((v, (T[1:] - T[:-1]) / self.mass - self.grav))

    def accel_mid(self, z, contact):
        """Acceleration of layer N/2 (only its two springs)."""
        n, i = self.n, self.mid - 1
        y, v = z[: n + 2], z[n + 2:]
        yl = y[i - 1] if i > 0 else 0.0
        vl = v[i - 1] if i > 0 else 0.0
        t_lo = self.spring(y[i] - yl) + self.eta * (v[i] - vl)
        # i + 1 <= N - 1 for N >= 2: the next link is a layer spring, never the contact
        t_hi = self.spring(y[i + 1] - y[i]) + self.eta * (v[i + 1] - v[i])
        return (t_hi - t_lo) / self.m


def monolithic(sc: Scenario, rtol: float = 1e-12, record_dt: float | None = None,
               max_contact_changes: int = 100_000) -> dict:
    """The coupled system as one ODE (SciPy DOP853), with continuous-time maxima.

    Contact changes end an integration segment (terminal event on d = 0); the next segment
    starts from the event state with the contact switched. The peak contact force is read at
    the events d' = 0 inside contact; max KE of layer N/2 at the events a_{N/2} = 0 and at the
    segment ends. Returns peak_contact_force [N], t_peak_contact_force, ke_mid_max [J],
    t_ke_mid_max, contact_changes, nfev, wall_s and (with record_dt) sampled series."""
    from scipy.integrate import solve_ivp
    sysm = _System(sc)
    n = sysm.n
    t0 = time.perf_counter()
    z = np.zeros(2 * n + 4)
    z[n + 2 + n] = z[n + 2 + n + 1] = -sc.V
    pos_scale, vel_scale = 4.5e-3, max(sc.V, 1e-3)
    atol = np.concatenate((np.full(n + 2, rtol * pos_scale), np.full(n + 2, rtol * vel_scale)))
    mid = sysm.mid - 1
    ke_best, t_ke = 0.5 * sysm.m * z[n + 2 + mid] ** 2, 0.0
    fc_best, t_fc = 0.0, 0.0
    contact = True               # at t = 0 the striker touches layer N and closes on it
    t = 0.0
    changes = nfev = 0
    t_rec = np.arange(0.0, sc.t_stop + 1e-15, record_dt) if record_dt else None
    rec = []

    while t < sc.t_stop:
        def f(_t, zz, c=contact):
            return sysm.rhs(zz, c)

        def ev_contact(_t, zz):
            return zz[n - 1] - zz[n]
        ev_contact.terminal = True
        ev_contact.direction = -1.0 if contact else 1.0

        def ev_dmax(_t, zz):     # d' = v_N - v_s: + to - at a maximum of the overlap
            return zz[n + 2 + n - 1] - zz[n + 2 + n]
        ev_dmax.direction = -1.0

        def ev_amid(_t, zz, c=contact):
            return sysm.accel_mid(zz, c)

        events = [ev_contact, ev_amid] + ([ev_dmax] if contact else [])
        sol = solve_ivp(f, (t, sc.t_stop), z, method="DOP853", rtol=rtol, atol=atol,
                        events=events, dense_output=t_rec is not None)
        if sol.status < 0:
            raise RuntimeError(f"monolithic reference failed at t = {sol.t[-1]}: {sol.message}")
        nfev += sol.nfev
        # KE of layer N/2: at its acceleration zeros and at the accepted step ends
        vm = np.concatenate((sol.y[n + 2 + mid], sol.y_events[1][:, n + 2 + mid]
                             if len(sol.t_events[1]) else np.empty(0)))
        tm = np.concatenate((sol.t, sol.t_events[1]))
        k = int(np.argmax(np.abs(vm)))
        ke = 0.5 * sysm.m * vm[k] ** 2
        if ke > ke_best:
            ke_best, t_ke = ke, float(tm[k])
        if contact and len(sol.t_events[2]):
            dd = sol.y_events[2][:, n - 1] - sol.y_events[2][:, n]
            j = int(np.argmax(dd))
            fc = sysm.K_c * max(dd[j], 0.0) ** 1.5
            if fc > fc_best:
                fc_best, t_fc = fc, float(sol.t_events[2][j])
        if t_rec is not None:
            tr = t_rec[(t_rec >= sol.t[0]) & (t_rec <= sol.t[-1])]
            if tr.size:
                rec.append((tr, sol.sol(tr)))
        if sol.status == 1:      # contact change
            t = float(sol.t_events[0][0])
            z = sol.y_events[0][0].copy()
            contact = not contact
            changes += 1
            if changes > max_contact_changes:
                raise RuntimeError(f"more than {max_contact_changes} contact changes")
        else:
            t = sc.t_stop
            z = sol.y[:, -1]
    out = {"peak_contact_force": fc_best, "t_peak_contact_force": t_fc, "ke_mid_max": ke_best,
           "t_ke_mid_max": t_ke, "contact_changes": changes, "nfev": nfev, "rtol": rtol,
           "final_state": z, "wall_s": time.perf_counter() - t0}
    if t_rec is not None and rec:
        tt = np.concatenate([r[0] for r in rec])
        yy = np.concatenate([r[1] for r in rec], axis=1)
        tt, idx = np.unique(tt, return_index=True)
        yy = yy[:, idx]
        out["series"] = {"t": tt, "y_striker": yy[n], "y_carriage": yy[n + 1],
                         "v_striker": yy[n + 2 + n], "v_carriage": yy[n + 2 + n + 1],
                         "contact_force": sysm.K_c * np.clip(yy[n - 1] - yy[n], 0, None) ** 1.5,
                         "F_suspension": sc.k_s * (yy[n + 1] - yy[n])
                         + sc.c_s * (yy[n + 2 + n + 1] - yy[n + 2 + n]),
                         "ke_mid": 0.5 * sysm.m * yy[n + 2 + mid] ** 2}
    return out


# ------------------------------------------------------------------------------------------
# Building and loading the two FMUs
# ------------------------------------------------------------------------------------------
def build_carriage(out_dir: str | Path) -> Path:
    """Build DropCarriage.fmu (fmu_src/carriage/DropCarriage.py) into out_dir, with the status
    shim of build_fmu.py (refused values give fmi2Error)."""
    from pythonfmu import FmuBuilder
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = Path(FmuBuilder.build_FMU(CARRIAGE_SRC, dest=out_dir,
                                     project_files=[ROOT / "fmu_src" / "pythonfmu_fixes.py"],
                                     canGetAndSetFMUstate=True,
                                     canSerializeFMUstate=True,
                                     canHandleVariableCommunicationStepSize=True,
                                     needsExecutionTool=True))
    from .fmu_backend import build_fmu_module
    build_fmu_module().add_status_shim(path, "DropCarriage")
    return path


def build_absorber(out_dir: str | Path, n_layers: int = 100) -> Path:
    """Build the absorber with the coupling port F_ext and no per-layer outputs."""
    from .fmu_backend import build_fmu_module
    return build_fmu_module().build(Path(out_dir) / "BistableAbsorber.fmu", n_layers=n_layers,
                                    outputs=(), force_input=True)


def build_fmus(out_dir: str | Path, n_layers: int = 100) -> tuple[Path, Path]:
    """(absorber, carriage) FMU paths, built into out_dir."""
    return build_absorber(out_dir, n_layers), build_carriage(out_dir)


class FMUError(RuntimeError):
    """An FMI call failed (not a discard); the message carries the FMU's log."""


class Slave:
    """One fmpy FMU2Slave, instantiated once and reused (fmi2Reset between runs).

    pythonfmu FMUs share the master's interpreter: load each FMU library once per process
    (``slave()`` caches the instances) rather than loading and freeing it repeatedly."""

    def __init__(self, path: str | Path, instance_name: str):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE,
                               fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE, free)
        self.path = Path(path)
        self.md = read_model_description(str(self.path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.unzipdir = extract(str(self.path))
        self.messages: list[tuple[int, str]] = []
        self._logger = fmi2CallbackLoggerTYPE(self._log)
        cb = fmi2CallbackFunctions()
        cb.logger = self._logger
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception:
            pass
        self._callbacks = cb
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.initialised = False

    def _log(self, env, instance, status, category, message):
        self.messages.append((int(status), message.decode(errors="replace")))

    def log_text(self) -> str:
        return "; ".join(m for _, m in self.messages[-5:])

    def set(self, **values):
        self.fmu.setReal([self.vr[k] for k in values], [float(v) for v in values.values()])

    def get(self, *names) -> list[float]:
        return self.fmu.getReal([self.vr[k] for k in names])

    def start(self, start: float, stop: float, tolerance=None, reals=None, integers=None):
        """fmi2Reset if used, set parameters and inputs, initialise."""
        if self.initialised:
            self.fmu.reset()
        self.messages.clear()
        self.fmu.setupExperiment(tolerance=tolerance, startTime=start, stopTime=stop)
        for k, v in (integers or {}).items():
            self.fmu.setInteger([self.vr[k]], [int(v)])
        if reals:
            self.set(**reals)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.initialised = True

    def do_step(self, t: float, h: float) -> bool:
        """fmi2DoStep; False if the FMU discarded the step, FMUError on error."""
        from fmpy.fmi1 import FMICallException
        try:
            self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h,
                            noSetFMUStatePriorToCurrentPoint=False)
        except FMICallException as exc:
            if getattr(exc, "status", None) == 2:   # fmi2Discard
                return False
            raise FMUError(f"{self.md.modelName}: {exc}: {self.log_text()}") from exc
        return True

    def get_state(self):
        return self.fmu.getFMUstate()

    def set_state(self, state) -> None:
        self.fmu.setFMUstate(state)

    def free_state(self, state) -> None:
        self.fmu.freeFMUstate(state)


_SLAVES: dict[str, Slave] = {}


def slave(path: str | Path, instance_name: str) -> Slave:
    """The process's instance of this FMU file (created on first use, then reused)."""
    key = str(Path(path).resolve())
    if key not in _SLAVES:
        _SLAVES[key] = Slave(key, instance_name)
    return _SLAVES[key]


# ------------------------------------------------------------------------------------------
# The co-simulation master
# ------------------------------------------------------------------------------------------
@dataclass
class _Macro:
    """An accepted communication step, kept for replay (peak refinement)."""
    t0: float
    h: float
    n_sub: int
    force: float
    state: object        # the absorber's FMU state at t0 (before F_ext was set)

    def sub_points(self):
        return [self.t0 + self.h * j / self.n_sub for j in range(self.n_sub)] + [self.t0 + self.h]


class CoSimulation:
    """Fixed-step master for absorber + carriage on fmpy.

    Each communication step [t, t + h]:
      jacobi          both FMUs step from the values at t: the absorber with F_ext = F(t),
                      the carriage with y_s(t), v_s(t) held;
      gauss-seidel    absorber-first (default order): the absorber steps with F(t), then the
                      carriage steps with the absorber's new y_s(t + h), v_s(t + h) held;
                      carriage-first: the carriage steps with y_s(t), v_s(t), then the
                      absorber with the carriage's new force (evaluated at y_s(t)).
    After the step the carriage gets y_s, v_s at t + h and F(t + h) is read from it (its force
    output depends directly on those inputs: no algebraic loop, the absorber's outputs do not
    depend on F_ext directly).

    Rollback: the state of both FMUs is saved at every communication point; a step that
    either FMU discards (fmi2Discard), or (with ``max_force_change``) one whose interface
    force changes by more than that, is undone (fmi2SetFMUstate) and retried with half the
    step, down to ``h_min``; later steps grow back to the grid of H."""

    def __init__(self, absorber_fmu: str | Path, carriage_fmu: str | Path):
        self.absorber = slave(absorber_fmu, "absorber")
        self.carriage = slave(carriage_fmu, "carriage")
        if "F_ext" not in self.absorber.vr:
            raise ValueError(f"{absorber_fmu} has no input F_ext: build it with "
                             "build_fmu.build(path, force_input=True)")

    # -- one run ------------------------------------------------------------------------
    def run(self, sc: Scenario, H: float, method: str = DEFAULT_METHOD,
            order: str = "absorber-first", sample_dt: float | None = DEFAULT_SAMPLE_DT,
            refine_peak: bool = True, max_force_change: float | None = None,
            h_min: float | None = None, carriage_max_step: float = 0.0,
            record: bool = False, divergence_force: float = 1e6) -> dict:
        if method not in METHODS:
            raise ValueError(f"method = {method!r} is invalid: use one of {METHODS}")
        if order not in ORDERS:
            raise ValueError(f"order = {order!r} is invalid: use one of {ORDERS}")
        if not (math.isfinite(H) and H > 0):
            raise ValueError(f"communication step H = {H!r} is invalid: must be > 0 [s]")
        h_min = H / 1024 if h_min is None else float(h_min)
        a, c = self.absorber, self.carriage
        n = int(a.fmu.getInteger([a.vr["N"]])[0])
        if n != sc.n_layers:
            raise ValueError(f"the absorber FMU has N = {n} layers, the scenario {sc.n_layers}")
        t_wall = time.perf_counter()
        t_stop = sc.t_stop
        a.start(0.0, t_stop, tolerance=sc.rtol, reals={"M": sc.M, "V": sc.V, "eta": sc.eta,
                                                       "F_ext": 0.0},
                integers={"material": 0 if sc.material == "bistable" else 1})
        c.start(0.0, t_stop, reals={"Mc": sc.Mc, "k_s": sc.k_s, "c_s": sc.c_s, "g": sc.g,
                                    "M_striker": sc.M, "V": sc.V,
                                    "max_step_size": carriage_max_step,
                                    "y_striker": 0.0, "v_striker": -sc.V})
        y_s, v_s = a.get("y_impactor", "v_impactor")
        c.set(y_striker=y_s, v_striker=v_s)
        force = c.get("F_striker")[0]
        t, k_grid = 0.0, 0
        h_try = H
        samples_t, samples_f = [0.0], [a.get("contact_force")[0]]
        checked = 1                   # samples before this index were examined for peaks
        history: list[_Macro] = []
        peaks: list[tuple[float, float]] = []
        stats = {"steps": 0, "rollbacks": 0, "discards": 0, "force_rejections": 0,
                 "refinements": 0, "probes": 0}
        rec = {"t": [0.0], "y_striker": [y_s], "v_striker": [v_s], "y_carriage": [0.0],
               "v_carriage": [-sc.V], "F_ext": [force]} if record else None
        diverged = None
        while t < t_stop and diverged is None:
            t_grid = min((k_grid + 1) * H, t_stop)
            h = min(h_try, t_grid - t)
            sa, scs = a.get_state(), c.get_state()
            n_samples = len(samples_t)
            ok, new_force, f_held, n_sub = self._step(t, h, method, order, force, sample_dt,
                                                       samples_t, samples_f)
            reason = None
            if not ok:
                reason = "discard"
            elif (max_force_change is not None and abs(new_force - force) > max_force_change
                  and h / 2 >= h_min):
                reason = "force"
            if reason is not None:
                a.set_state(sa)
                c.set_state(scs)
                a.free_state(sa)
                c.free_state(scs)
                del samples_t[n_samples:], samples_f[n_samples:]
                stats["rollbacks"] += 1
                stats["discards" if reason == "discard" else "force_rejections"] += 1
                if h / 2 < h_min:
                    raise FMUError(f"communication step at t = {t:.9g} s discarded down to "
                                   f"h = {h:.3g} s < h_min = {h_min:.3g} s: "
                                   f"{a.log_text() or c.log_text()}")
                h_try = h / 2
                continue
            c.free_state(scs)
            history.append(_Macro(t, h, n_sub, f_held, sa))
            force = new_force
            t = t + h
            if t >= t_grid * (1 - 1e-13):
                t, k_grid = t_grid, k_grid + 1
            h_try = min(H, 2 * h_try)
            stats["steps"] += 1
            if not math.isfinite(force) or abs(force) > divergence_force:
                diverged = t
            if rec is not None:
                ys, vs = a.get("y_impactor", "v_impactor")
                yc, vc = c.get("y_carriage", "v_carriage")
                for key, val in zip(rec, (t, ys, vs, yc, vc, force)):
                    rec[key].append(val)
            # candidate peaks of the sampled contact force, refined by replay
            while checked + 1 < len(samples_f):
                j = checked
                checked += 1
                fj = samples_f[j]
                if fj > 0 and samples_f[j - 1] < fj >= samples_f[j + 1]:
                    best = max((p[1] for p in peaks), default=0.0)
                    if refine_peak and fj >= 0.5 * best:
                        peaks.append(self._refine(samples_t[j - 1], samples_t[j + 1], history,
                                                  sample_dt, stats))
                    else:
                        peaks.append((samples_t[j], fj))
            while len(history) > 3:
                a.free_state(history.pop(0).state)
        ke_mid_max, t_ke, e_err = a.get("KE_mid_max", "t_KE_mid_max", "energy_error")
        j = int(np.argmax(samples_f))
        peaks.append((samples_t[j], samples_f[j]))
        t_peak, f_peak = max(peaks, key=lambda p: p[1])
        for m in history:
            a.free_state(m.state)
        out = {"H": H, "method": method, "order": order if method == "gauss-seidel" else None,
               "peak_contact_force": f_peak, "t_peak_contact_force": t_peak,
               "ke_mid_max": ke_mid_max, "t_ke_mid_max": t_ke, "energy_error": e_err,
               "diverged_at": diverged, "t_end": t, **stats,
               "wall_s": time.perf_counter() - t_wall}
        if rec is not None:
            out["series"] = {k: np.array(v) for k, v in rec.items()}
            out["series"]["t_sample"] = np.array(samples_t)
            out["series"]["contact_force_sample"] = np.array(samples_f)
        return out

    def _advance_absorber(self, t0, h, n_sub, samples_t, samples_f) -> bool:
        a = self.absorber
        pts = [t0 + h * j / n_sub for j in range(n_sub)] + [t0 + h]
        for j in range(n_sub):
            if not a.do_step(pts[j], pts[j + 1] - pts[j]):
                return False
            if samples_t is not None:
                samples_t.append(pts[j + 1])
                samples_f.append(a.get("contact_force")[0])
        return True

    def _step(self, t, h, method, order, force, sample_dt, samples_t, samples_f):
        """One communication step; (ok, F(t+h), F held by the absorber, n_sub)."""
        a, c = self.absorber, self.carriage
        n_sub = 1 if not sample_dt else max(1, int(math.ceil(h / sample_dt - 1e-9)))
        if method == "gauss-seidel" and order == "carriage-first":
            if not c.do_step(t, h):
                return False, force, force, n_sub
            f_held = c.get("F_striker")[0]    # carriage at t + h, striker input at t
            a.set(F_ext=f_held)
            if not self._advance_absorber(t, h, n_sub, samples_t, samples_f):
                return False, force, f_held, n_sub
        else:
            f_held = force
            a.set(F_ext=f_held)
            if not self._advance_absorber(t, h, n_sub, samples_t, samples_f):
                return False, force, f_held, n_sub
            if method == "gauss-seidel":  # the carriage sees the striker at t + h
                y_s, v_s = a.get("y_impactor", "v_impactor")
                c.set(y_striker=y_s, v_striker=v_s)
            if not c.do_step(t, h):
                return False, force, f_held, n_sub
        y_s, v_s = a.get("y_impactor", "v_impactor")
        c.set(y_striker=y_s, v_striker=v_s)
        return True, c.get("F_striker")[0], f_held, n_sub

    def _refine(self, lo, hi, history, sample_dt, stats) -> tuple[float, float]:
        """Continuous maximum of the contact force in [lo, hi] (golden section, replay)."""
        a = self.absorber
        stats["refinements"] += 1
        now = a.get_state()
        macros = [m for m in history if m.t0 < hi and m.t0 + m.h > lo]
        first = macros[0]
        # replay the first macro step up to the sub-point at or before lo, save that state
        a.set_state(first.state)
        a.set(F_ext=first.force)
        pts = first.sub_points()
        j = 0
        while j < first.n_sub and pts[j + 1] <= lo * (1 + 1e-15):
            a.do_step(pts[j], pts[j + 1] - pts[j])
            j += 1
        t_base = pts[j]
        base = a.get_state()

        def probe(tp):
            stats["probes"] += 1
            a.set_state(base)
            a.set(F_ext=first.force)
            t_here = t_base
            for m in macros:
                end = m.t0 + m.h
                if m is not first:
                    if tp <= m.t0:
                        break
                    a.set(F_ext=m.force)
                    sp = m.sub_points()
                    k = 0
                    while k < m.n_sub and sp[k + 1] <= tp:   # identical sub-steps as in the run
                        a.do_step(sp[k], sp[k + 1] - sp[k])
                        t_here = sp[k + 1]
                        k += 1
                    if tp > t_here:
                        a.do_step(t_here, tp - t_here)
                        t_here = tp
                    break
                stop = min(tp, end)
                if stop > t_here:
                    a.do_step(t_here, stop - t_here)
                    t_here = stop
                if tp <= end:
                    break
            return a.get("contact_force")[0]

        g = 0.6180339887498949
        x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
        f1, f2 = probe(x1), probe(x2)
        for _ in range(36):
            if f1 > f2:
                hi, x2, f2 = x2, x1, f1
                x1 = hi - g * (hi - lo)
                f1 = probe(x1)
            else:
                lo, x1, f1 = x1, x2, f2
                x2 = lo + g * (hi - lo)
                f2 = probe(x2)
        a.set_state(now)
        a.free_state(now)
        a.free_state(base)
        return (x1, f1) if f1 > f2 else (x2, f2)


# ------------------------------------------------------------------------------------------
# Error against the communication step
# ------------------------------------------------------------------------------------------
#: (label, method, order) of the coupling schemes compared.
SCHEMES = (("jacobi", "jacobi", "absorber-first"),
           ("gauss-seidel (absorber first)", "gauss-seidel", "absorber-first"),
           ("gauss-seidel (carriage first)", "gauss-seidel", "carriage-first"))
DEFAULT_STEPS = (2e-3, 1e-3, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5, 5e-6, 2e-6, 1e-6)
QUANTITIES = ("peak_contact_force", "ke_mid_max")


def compare(run: dict, ref: dict, sc: Scenario) -> dict:
    """Relative errors of a co-simulation against the monolithic reference, and stability.

    A run counts as unstable when its interface force diverged, the run failed, or the
    co-simulated KE at layer N/2 exceeds the system's whole input energy (the explicit
    coupling then creates energy)."""
    e_in = 0.5 * (sc.M + sc.Mc) * sc.V ** 2
    err = {q: run[q] / ref[q] - 1.0 for q in QUANTITIES}
    unstable = bool(run.get("failed") or run.get("diverged_at") is not None
                    or not all(math.isfinite(v) for v in err.values())
                    or run["ke_mid_max"] > e_in)
    return {**{f"rel_err_{q}": v for q, v in err.items()}, "unstable": unstable}


def error_vs_step(sc: Scenario, cosim: CoSimulation, steps=DEFAULT_STEPS, schemes=SCHEMES,
                  ref: dict | None = None, progress=None) -> dict:
    """Run every scheme at every step; relative errors against the monolithic solution."""
    ref = ref or monolithic(sc)
    rows = []
    for H in steps:
        for label, method, order in schemes:
            try:
                r = cosim.run(sc, H, method, order)
            except FMUError as exc:
                r = {"H": H, "method": method, "order": order, "failed": str(exc),
                     "peak_contact_force": math.nan, "ke_mid_max": math.nan, "wall_s": math.nan}
            row = {"scheme": label, "H": H, "method": method, "order": order,
                   "peak_contact_force": r["peak_contact_force"], "ke_mid_max": r["ke_mid_max"],
                   "wall_s": r["wall_s"], "steps": r.get("steps"), **compare(r, ref, sc)}
            rows.append(row)
            if progress:
                progress(row)
    return {"scenario": asdict(sc), "reference": {k: ref[k] for k in
                                                  ("peak_contact_force", "ke_mid_max", "rtol",
                                                   "t_peak_contact_force", "t_ke_mid_max",
                                                   "wall_s")},
            "rows": rows}


def recommend_step(study: dict, target: float = 1e-3, scheme: str = "jacobi") -> float | None:
    """Largest step from which on (all smaller steps too) both errors stay below target."""
    rows = sorted((r for r in study["rows"] if r["scheme"] == scheme), key=lambda r: r["H"])
    best = None
    for r in rows:
        ok = not r["unstable"] and all(abs(r[f"rel_err_{q}"]) < target for q in QUANTITIES)
        if not ok:
            break
        best = r["H"]
    return best


def plot_error_vs_step(study: dict, path: str | Path, target: float = 1e-3) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3), sharey=True)
    titles = {"peak_contact_force": "peak contact force", "ke_mid_max": "max KE at layer N/2"}
    colours = dict(zip((s[0] for s in SCHEMES), ("C0", "C1", "C2")))
    top = 10.0
    shift = dict(zip(colours, (0.9, 1.0, 1.1)))   # unstable markers side by side
    for ax, q in zip(axes, QUANTITIES):
        for label in colours:
            rows = sorted((r for r in study["rows"] if r["scheme"] == label), key=lambda r: r["H"])
            ok = [r for r in rows if not r["unstable"]]
            ax.loglog([r["H"] for r in ok], [max(abs(r[f"rel_err_{q}"]), 1e-12) for r in ok],
                      "o-", color=colours[label], label=label, ms=4)
            bad = [r for r in rows if r["unstable"]]
            if bad:
                ax.loglog([r["H"] * shift[label] for r in bad], [top] * len(bad), "x", color=colours[label],
                          ms=9, mew=2)
        hs = sorted({r["H"] for r in study["rows"]})
        ax.axhline(target, color="k", lw=0.8, ls="--")
        ax.text(hs[0], target * 1.25, f"{target:g}", fontsize=8)
        ax.axhline(top, color="r", lw=0.5, ls=":")
        ax.text(hs[0], top * 1.25, "x: unstable (diverged or energy created)", fontsize=8,
                color="r")
        ax.set_xlabel("communication step H [s]")
        ax.set_title(f"relative error of the {titles[q]}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("|co-simulation / monolithic - 1|")
    axes[0].set_ylim(1e-5, 60)
    axes[0].legend(fontsize=8, loc="lower right")
    sc = study["scenario"]
    fig.suptitle(f"absorber FMU + carriage FMU vs one monolithic ODE (SciPy DOP853, rtol "
                 f"{study['reference']['rtol']:g}): M = {sc['M']:g} kg, Mc = {sc['Mc']:g} kg, "
                 f"V = {sc['V']:.3g} m/s, k_s = {sc['k_s']:g} N/m, c_s = {sc['c_s']:g} N s/m, "
                 f"N = {sc['n_layers']}, {sc['material']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_histories(sc: Scenario, cosim_run: dict, ref: dict, path: str | Path) -> Path:
    """Striker and carriage motion, interface force and contact force: both solutions."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    s, r = cosim_run["series"], ref["series"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ms = 1e3
    axes[0].plot(r["t"] * ms, r["y_striker"] * ms, "k-", lw=1, label="striker, monolithic")
    axes[0].plot(r["t"] * ms, r["y_carriage"] * ms, "k--", lw=1, label="carriage, monolithic")
    axes[0].plot(s["t"] * ms, s["y_striker"] * ms, "C0:", lw=2, label="striker, co-simulation")
    axes[0].plot(s["t"] * ms, s["y_carriage"] * ms, "C1:", lw=2, label="carriage, co-simulation")
    axes[0].set_ylabel("displacement [mm]")
    axes[0].legend(fontsize=8)
    axes[1].plot(r["t"] * ms, r["F_suspension"] - sc.M * sc.g, "k-", lw=1, label="monolithic")
    axes[1].plot(s["t"] * ms, s["F_ext"], "C0:", lw=2, label="co-simulation (F_ext held)")
    axes[1].set_ylabel("force on striker\nfrom outside [N]")
    axes[1].legend(fontsize=8)
    axes[2].plot(r["t"] * ms, r["contact_force"], "k-", lw=1, label="monolithic")
    axes[2].plot(s["t_sample"] * ms, s["contact_force_sample"], "C0:", lw=1.5,
                 label="co-simulation (sampled)")
    axes[2].set_ylabel("contact force [N]")
    axes[2].set_xlabel("t [ms]")
    axes[2].legend(fontsize=8)
    fig.suptitle(f"{cosim_run['method']} co-simulation, H = {cosim_run['H']:g} s", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------
# The sub-command
# ------------------------------------------------------------------------------------------
def _fmus(args, build_dir) -> tuple[Path, Path]:
    """The FMUs given (checked first, to be FMU files), or built into build_dir."""
    from .fmu_backend import check_fmu_file
    absorber = carriage = None
    if args.absorber_fmu:
        absorber = check_fmu_file(args.absorber_fmu, "give one built with F_ext (`python "
                                  "build_fmu.py --force-input`), or leave out --absorber-fmu")
    if args.carriage_fmu:
        carriage = check_fmu_file(args.carriage_fmu, "leave out --carriage-fmu to build one")
    return (absorber or build_absorber(build_dir, args.n_layers),
            carriage or build_carriage(build_dir))


def _scenario(args) -> Scenario:
    kw = {k: getattr(args, k) for k in ("M", "Mc", "V", "k_s", "c_s", "g", "eta", "t_stop",
                                        "material", "n_layers") if getattr(args, k) is not None}
    return Scenario(**kw)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o))


def _cmd_cosim(args) -> int:
    import warnings
    sc = _scenario(args)
    out = ensure_writable_dir(args.out)  # before computing, not after
    with tempfile.TemporaryDirectory(prefix="cosim_fmus_") as build:
        absorber, carriage = _fmus(args, build)
        cosim = CoSimulation(absorber, carriage)  # extracts both: the .fmu files are done with
    fmus = {"absorber": str(absorber) if args.absorber_fmu else "built for this run",
            "carriage": str(carriage) if args.carriage_fmu else "built for this run"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow in rejected trial steps
        ref = None if args.no_reference else monolithic(sc, rtol=args.reference_rtol,
                                                        record_dt=None if args.sweep else 2e-5)
    if args.sweep:
        steps = tuple(float(s) for s in args.steps.split(",")) if args.steps else DEFAULT_STEPS

        def progress(row):
            if not args.json:
                print(f"  H = {row['H']:8.1e} s  {row['scheme']:30s} peak Fc {row['rel_err_peak_contact_force']:+.3e}"
                      f"  KE_mid_max {row['rel_err_ke_mid_max']:+.3e}  "
                      f"{'UNSTABLE' if row['unstable'] else ''}  ({row['wall_s']:.2f} s)", flush=True)
        study = error_vs_step(sc, cosim, steps, ref=ref, progress=progress)
        study["recommended_step"] = {label: recommend_step(study, args.target, label)
                                     for label, _, _ in SCHEMES}
        (out / "cosim_error_vs_step.json").write_text(json.dumps(study, indent=1,
                                                                 default=_json_default))
        plot = plot_error_vs_step(study, out / "cosim_error_vs_step.png", args.target)
        if args.json:
            print(json.dumps(study, default=_json_default))
        else:
            print(f"largest step with both errors < {args.target:g} (and at all smaller steps):")
            for label, h in study["recommended_step"].items():
                print(f"  {label:30s} {h if h is not None else 'none in the grid'}")
            print(f"wrote {plot} and {out / 'cosim_error_vs_step.json'}")
        return 0
    H = args.step
    res = cosim.run(sc, H, args.method, args.order, record=True,
                    max_force_change=args.max_force_change,
                    carriage_max_step=args.carriage_max_step)
    summary = {k: v for k, v in res.items() if k != "series"}
    summary["scenario"] = asdict(sc)
    summary["fmus"] = fmus
    if ref is not None:
        summary["reference"] = {k: ref[k] for k in ("peak_contact_force", "ke_mid_max", "rtol",
                                                    "wall_s", "contact_changes")}
        summary.update(compare(res, ref, sc))
        if "series" in ref:
            plot_histories(sc, res, ref, out / "cosim_histories.png")
    (out / "cosim_result.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    series = res["series"]
    cols = ("t", "y_striker", "v_striker", "y_carriage", "v_carriage", "F_ext")
    np.savetxt(out / "cosim_series.csv", np.column_stack([series[c] for c in cols]),
               delimiter=",", header=",".join(cols), comments="")
    if args.json:
        print(json.dumps(summary, default=_json_default))
        return 0
    print(f"{res['method']}{' (' + res['order'] + ')' if res['order'] else ''} co-simulation, "
          f"H = {H:g} s, {res['steps']} steps, {res['rollbacks']} rollbacks, "
          f"wall {res['wall_s']:.2f} s")
    print(f"  peak contact force  {res['peak_contact_force']:.6f} N at t = "
          f"{res['t_peak_contact_force'] * 1e3:.4f} ms")
    print(f"  max KE at layer N/2 {res['ke_mid_max']:.6e} J at t = {res['t_ke_mid_max'] * 1e3:.4f} ms")
    if ref is not None:
        print(f"  monolithic (solve_ivp DOP853, rtol {ref['rtol']:g}, {ref['wall_s']:.2f} s): "
              f"{ref['peak_contact_force']:.6f} N, {ref['ke_mid_max']:.6e} J")
        print(f"  relative error: peak force {summary['rel_err_peak_contact_force']:+.2e}, "
              f"KE_mid_max {summary['rel_err_ke_mid_max']:+.2e}"
              f"{'  UNSTABLE' if summary['unstable'] else ''}")
    print(f"wrote {out / 'cosim_result.json'}, {out / 'cosim_series.csv'}"
          + (f", {out / 'cosim_histories.png'}" if ref is not None else ""))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "cosim", help="couple the absorber FMU to a drop-carriage FMU; check against one ODE",
        description="Co-simulate the absorber FMU (with the F_ext port) and the drop-tower "
                    "carriage FMU on fmpy, and compare with the same system solved as one "
                    "monolithic ODE (docs/cosim.md).")
    p.add_argument("--step", type=float, default=RECOMMENDED_STEP_S,
                   help=f"communication step H [s] (default {RECOMMENDED_STEP_S:g})")
    p.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD)
    p.add_argument("--order", choices=ORDERS, default="absorber-first",
                   help="Gauss-Seidel order (default absorber-first)")
    p.add_argument("--carriage-max-step", type=float, default=0.0, metavar="S",
                   help="the carriage discards steps longer than this [s] (exercises the "
                        "rollback path; default 0 = never)")
    p.add_argument("--max-force-change", type=float, default=None, metavar="N",
                   help="retry a step (rollback, half the step) whose interface force changes "
                        "by more than this [N]")
    p.add_argument("--out", default="out/cosim", help="output folder (default out/cosim)")
    p.add_argument("--sweep", action="store_true",
                   help="error against the step for all schemes: cosim_error_vs_step.png/.json")
    p.add_argument("--steps", default=None, help="comma-separated steps for --sweep")
    p.add_argument("--target", type=float, default=1e-3, help="relative error target (default 1e-3)")
    p.add_argument("--no-reference", action="store_true", help="skip the monolithic reference")
    p.add_argument("--reference-rtol", type=float, default=1e-12)
    p.add_argument("--absorber-fmu", default=None, help="absorber FMU with F_ext (default: build one)")
    p.add_argument("--carriage-fmu", default=None, help="carriage FMU (default: build one)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    for name, unit in (("M", "kg"), ("Mc", "kg"), ("V", "m/s"), ("k_s", "N/m"), ("c_s", "N s/m"),
                       ("g", "m/s^2"), ("eta", "N s/m"), ("t_stop", "s")):
        p.add_argument(f"--{name.replace('_', '-')}", dest=name, type=float, default=None,
                       help=f"scenario {name} [{unit}] (default: Scenario's)")
    p.add_argument("--material", choices=("bistable", "linear"), default=None)
    p.add_argument("--n-layers", type=int, default=100)
    p.set_defaults(func=_cmd_cosim)
