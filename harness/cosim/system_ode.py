"""The independent reference: the coupled system as ONE ODE, integrated by SciPy's solve_ivp.

    wall - chain (N layers) - Hertz contact - striker (M) - suspension (k_s, c_s) - carriage (Mc)

This is an independent check of the co-simulation, so its physics is deliberately kept apart
from the absorber's core: the right-hand side below is written here, from docs/model.md, and this
module imports none of the core's equations (bistable_absorber.equations, .dop853,
.simulation) and neither FMU. It takes only the parameter *values* (b1, b2, b3, K_c, m, eta,
k_lin) from the scenario's ChainParameters. Do not replace it with calls into the core: a
shared mistake would then pass unnoticed.

SciPy DOP853 at a tight tolerance; contact changes end an integration segment (terminal
events on d = 0) and the next one restarts with the contact switched; the maxima are
continuous-time (events d' = 0 and a_{N/2} = 0).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .scenario import Scenario


class _System:
    """RHS of  wall - N layers - contact - striker - suspension - carriage  (docs/model.md).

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

