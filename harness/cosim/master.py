"""The co-simulation master: absorber FMU + carriage FMU, Jacobi or Gauss-Seidel, with rollback.

Either coupling port (ports.py): the force port (Jacobi or Gauss-Seidel, the carriage's
feed-through force re-read after its inputs are set), or the kinematic port (Jacobi: every
output is an FMU's own state, so the values at t go to the inputs and both FMUs step).

Both FMUs are hosted by harness/hosts/fmpy_host.py (one instance per FMU file and process).
Peak contact force: the absorber FMU reports contact_force at communication points only. The master
samples it on a fine grid (``sample_dt``, the absorber is sub-stepped with the same held
F_ext, which does not change the coupling) and refines every candidate peak by golden-section
search: it rolls the absorber back (fmi2SetFMUstate) to the macro step holding the bracket,
replays the identical sub-steps and probes the force at intermediate times. The result is the
continuous-time maximum (to ~1e-9 relative), independent of the sampling.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..hosts.fmpy_host import FMUError, Fmi2Status, HostedFMU, shared_host
from .ports import port_of
from .scenario import Scenario

METHODS = ("jacobi", "gauss-seidel")
#: Gauss-Seidel orders: which FMU steps first.
ORDERS = ("absorber-first", "carriage-first")
DEFAULT_METHOD = "jacobi"
#: Interval at which the master samples the absorber's contact force (the peak is then refined).
DEFAULT_SAMPLE_DT = 1e-5


@dataclass
class _Macro:
    """An accepted communication step, kept for replay (peak refinement)."""
    t0: float
    h: float
    n_sub: int
    inputs: dict         # the absorber's inputs held over the step (F_ext, or the drive's)
    state: object        # the absorber's FMU state at t0 (before its inputs were set)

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
        self.absorber: HostedFMU = shared_host(absorber_fmu, "absorber")
        self.carriage: HostedFMU = shared_host(carriage_fmu, "carriage")
        if "F_ext" not in self.absorber.vr:
            raise ValueError(f"{absorber_fmu} has no input F_ext: build it with "
                             "harness.fmu.build.build(path, force_input=True)")
        self.port = port_of(self.absorber.vr, self.carriage.vr)
        self.kinematic = self.port.name == "kinematic"
        self._fmus = {"absorber": self.absorber, "carriage": self.carriage}

    # -- one run ------------------------------------------------------------------------
    def run(self, sc: Scenario, H: float, method: str = DEFAULT_METHOD,
            order: str = "absorber-first", sample_dt: float | None = DEFAULT_SAMPLE_DT,
            refine_peak: bool = True, max_force_change: float | None = None,
            h_min: float | None = None, carriage_max_step: float = 0.0,
            record: bool = False, divergence_force: float = 1e6) -> dict:
        self._check_run(sc, H, method, order)
        h_min = H / 1024 if h_min is None else float(h_min)
        a, c = self.absorber, self.carriage
        t_wall = time.perf_counter()
        t_stop = sc.t_stop
        a.start(0.0, t_stop, tolerance=sc.rtol, reals=self.port.absorber_start(sc),
                integers=self.port.absorber_integers(sc))
        c.start(0.0, t_stop, reals=self.port.carriage_start(sc, carriage_max_step))
        y_s, v_s = a.get("y_impactor", "v_impactor")
        if self.kinematic:
            link = self._link()
            force = link[self.port.force]
        else:
            link = None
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
            if self.kinematic:
                ok, new_link, held, n_sub = self._step_kinematic(t, h, link, sample_dt,
                                                                 samples_t, samples_f)
                new_force = new_link[self.port.force]
            else:
                ok, new_force, f_held, n_sub = self._step(t, h, method, order, force, sample_dt,
                                                           samples_t, samples_f)
                held = {"F_ext": f_held}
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
                                   f"{a.log_line() or c.log_line()}")
                h_try = h / 2
                continue
            c.free_state(scs)
            history.append(_Macro(t, h, n_sub, held, sa))
            force = new_force
            if self.kinematic:
                link = new_link
            t = t + h
            if t >= t_grid * (1 - 1e-13):
                t, k_grid = t_grid, k_grid + 1
            h_try = min(H, 2 * h_try)
            stats["steps"] += 1
            if not math.isfinite(force) or abs(force) > divergence_force:
                diverged = t
            if rec is not None:
                self._record(rec, sc, t, force)
            checked = self._scan_peaks(samples_t, samples_f, checked, peaks, history,
                                       refine_peak, sample_dt, stats)
            while len(history) > 3:
                a.free_state(history.pop(0).state)
        for m in history:
            a.free_state(m.state)
        return self._result(H, method, order, samples_t, samples_f, peaks, diverged, t, stats,
                            t_wall, rec)

    def _check_run(self, sc: Scenario, H: float, method: str, order: str) -> None:
        """Refuse a run's bad arguments, naming the value and what is valid."""
        if method not in METHODS:
            raise ValueError(f"method = {method!r} is invalid: use one of {METHODS}")
        if order not in ORDERS:
            raise ValueError(f"order = {order!r} is invalid: use one of {ORDERS}")
        if not (math.isfinite(H) and H > 0):
            raise ValueError(f"communication step H = {H!r} is invalid: must be > 0 [s]")
        if self.kinematic and method != "jacobi":
            raise ValueError(f"method = {method!r} is invalid for the kinematic port: use jacobi "
                             "(its outputs are the FMUs' states at the start of the step)")
        n = int(self.absorber.get_integers("N")[0])
        if n != sc.n_layers:
            raise ValueError(f"the absorber FMU has N = {n} layers, the scenario {sc.n_layers}")

    def _record(self, rec: dict, sc: Scenario, t: float, force: float) -> None:
        """Append the motion of striker and carriage and the force on the striker at t."""
        ys, vs = self.absorber.get("y_impactor", "v_impactor")
        yc, vc = self.carriage.get("y_carriage", "v_carriage")
        f_out = force - sc.M * sc.g if self.kinematic else force  # total on the striker
        for key, val in zip(rec, (t, ys, vs, yc, vc, f_out)):
            rec[key].append(val)

    def _scan_peaks(self, samples_t, samples_f, checked, peaks, history, refine_peak,
                    sample_dt, stats) -> int:
        """Candidate peaks of the sampled contact force among the samples from ``checked`` on
        (one on each side known), refined by replay (_refine) when within half of the best so
        far; returns the new ``checked``."""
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
        return checked

    def _result(self, H, method, order, samples_t, samples_f, peaks, diverged, t, stats,
                t_wall, rec) -> dict:
        """The run's result: the peak contact force (refined, or the largest sample), the
        absorber's KE_mid_max and energy error, the counters and, if recorded, the series."""
        a = self.absorber
        ke_mid_max, t_ke, e_err = a.get("KE_mid_max", "t_KE_mid_max", "energy_error")
        fc_max = a.get("contact_force_max")[0] if "contact_force_max" in a.vr else math.nan
        j = int(np.argmax(samples_f))
        peaks.append((samples_t[j], samples_f[j]))
        t_peak, f_peak = max(peaks, key=lambda p: p[1])
        out = {"H": H, "method": method, "order": order if method == "gauss-seidel" else None,
               "port": self.port.name, "master": "project",
               "peak_contact_force": f_peak, "t_peak_contact_force": t_peak,
               "contact_force_max": fc_max,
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
            if a.do_step(pts[j], pts[j + 1] - pts[j]) == Fmi2Status.Discard:
                return False
            if samples_t is not None:
                samples_t.append(pts[j + 1])
                samples_f.append(a.get("contact_force")[0])
        return True

    def _link(self) -> dict:
        """Every connection's output now: {(FMU, output): value}."""
        return {src: self._fmus[src[0]].get(src[1])[0] for src, _ in self.port.connections}

    def _step_kinematic(self, t, h, link, sample_dt, samples_t, samples_f):
        """One Jacobi step of the kinematic port: each input gets its output's value at t,
        both FMUs step; (ok, the outputs at t + h, the absorber's inputs, n_sub). The
        absorber's sub-steps see unchanged drive inputs, so it keeps extrapolating them."""
        held = {}
        for src, (fmu, name) in self.port.connections:
            if fmu == "absorber":
                held[name] = link[src]
            else:
                self.carriage.set(**{name: link[src]})
        self.absorber.set(**held)
        n_sub = 1 if not sample_dt else max(1, int(math.ceil(h / sample_dt - 1e-9)))
        if not self._advance_absorber(t, h, n_sub, samples_t, samples_f):
            return False, link, held, n_sub
        if self.carriage.do_step(t, h) == Fmi2Status.Discard:
            return False, link, held, n_sub
        return True, self._link(), held, n_sub

    def _step(self, t, h, method, order, force, sample_dt, samples_t, samples_f):
        """One communication step; (ok, F(t+h), F held by the absorber, n_sub)."""
        a, c = self.absorber, self.carriage
        n_sub = 1 if not sample_dt else max(1, int(math.ceil(h / sample_dt - 1e-9)))
        if method == "gauss-seidel" and order == "carriage-first":
            if c.do_step(t, h) == Fmi2Status.Discard:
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
            if c.do_step(t, h) == Fmi2Status.Discard:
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
        a.set(**first.inputs)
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
            a.set(**first.inputs)
            t_here = t_base
            for m in macros:
                end = m.t0 + m.h
                if m is not first:
                    if tp <= m.t0:
                        break
                    a.set(**m.inputs)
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

