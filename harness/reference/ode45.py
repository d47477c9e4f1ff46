"""MATLAB's ode45, step for step, in numpy -- and the paper's KE ratio computed with it.

The paper's sweeps were run in MATLAB, presumably with ode45 at its default options. SciPy's
RK45 uses the same Dormand-Prince 5(4) pair but a different error norm, step-size controller,
initial step and output, so it does not reproduce ode45's step sequence. This module follows
MATLAB's ode45.m (Shampine & Reichelt, "The MATLAB ODE Suite", SIAM J. Sci. Comput. 18(1),
1997; ode45.m, odearguments.m and ntrp45.m / ntrp45split.m of MATLAB), with the options
RelTol, AbsTol, Refine, MaxStep and InitialStep, NormControl 'off', no events, no mass matrix,
no NonNegative.

The method (y' = f(t, y), y in R^n)
-----------------------------------
Dormand-Prince RK5(4)7FM with FSAL and local extrapolation: seven stages

    f_1 = f(t, y)  (= f_7 of the previous step)
    f_i = f(t + c_i h, y + h sum_{j<i} a_ij f_j),   i = 2..6
    y_new = y + h sum_i b_i f_i                     (5th order; b_2 = b_7 = 0)
    f_7 = f(t + h, y_new)

with c = (0, 1/5, 3/10, 4/5, 8/9, 1, 1) and a, b in the tables below. The local error of the
embedded 4th-order formula is estimated as h E.F, E = b - b*,

    E = (71/57600, 0, -71/16695, 71/1920, -17253/339200, 22/525, -1/40).

Error control (ode45.m, NormControl off). threshold = AbsTol / RelTol (per component if AbsTol
is a vector). The step's error is measured in the MAX norm, relative to the larger of the old
and new solution:

    err = |h| max_i |(E.F)_i| / max(|y_i|, |y_new,i|, threshold_i)

and the step is accepted iff err <= rtol. (SciPy's RK45 instead uses the RMS norm of
err_i / (atol + rtol max(|y_i|, |y_new,i|)) <= 1: same test for n = 1 up to the weighting, very
different for a vector with one large component.)

Step sizes. hmax = min(|tf - t0|, MaxStep), MaxStep defaulting to 0.1 |tf - t0|;
hmin = 16 eps(t), recomputed at every step. Initial step (no InitialStep given):

    absh = min(hmax, |tspan(2) - tspan(1)|)
    rh   = max_i |f0_i| / max(|y0_i|, threshold_i) / (0.8 rtol^(1/5))
    if absh rh > 1:  absh = 1 / rh
    absh = max(absh, hmin)

At the top of every step absh = min(hmax, max(hmin, absh)); if 1.1 absh >= |tf - t| the step
is stretched (or shrunk) to end exactly at tf. A failed step (err > rtol) is retried with

    absh = max(hmin, absh max(0.1, 0.8 (rtol/err)^(1/5)))   on the step's first failure,
    absh = max(hmin, absh / 2)                               on its later failures,

(no stretch to tf on a retry), and the integration stops with a warning if it fails with
absh <= hmin. After an accepted step WITHOUT failures, with temp = 1.25 (err/rtol)^(1/5),

    absh = absh / temp  if temp > 0.2,  else  absh = 5 absh,

and after an accepted step that had failures absh is kept. RelTol below 100 eps is raised to
100 eps (with a warning), as in odearguments.m.

Output (Refine). With a two-element tspan MATLAB outputs t0, and for every accepted step
[t, t_new] the points t + s (t_new - t), s = 1/refine, ..., (refine-1)/refine, from the
continuous extension, followed by t_new itself; Refine defaults to 4 (s = 1/4, 1/2, 3/4). The
continuous extension is ntrp45's 4th-order "free" interpolant (Dormand & Prince):

    y(t + s h) = y + h F BI [s, s^2, s^3, s^4]^T,     F = [f_1 .. f_7]  (n x 7)

with the 7 x 4 matrix BI below (its rows sum to b at s = 1, so y(t + h) = y_new).

Deviations from ode45.m, none of which changes a step: tspan must have two elements (output at
the steps, not at requested times); a non-finite solution stops the run (MATLAB would carry the
NaNs on to tf); max_steps guards against runaway runs (MATLAB has no such limit); ``control``
(not a MATLAB option) can leave pure quadrature components, such as a dissipated-energy
integral, out of the error norm and the initial-step estimate, so that adding them leaves the
step sequence that of the system without them.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

# --- Dormand-Prince 5(4): the coefficients of ode45.m (a2..a5, b11..b66, e1..e7) --------------
A2, A3, A4, A5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
B11 = 1 / 5
B21, B22 = 3 / 40, 9 / 40
B31, B32, B33 = 44 / 45, -56 / 15, 32 / 9
B41, B42, B43, B44 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
B51, B52, B53, B54, B55 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B61, B63, B64, B65, B66 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
E = np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40])
#: ntrp45's BI: y(t + s h) = y + h [f_1..f_7] BI [s, s^2, s^3, s^4]^T.
BI = np.array([
    [1.0, -183 / 64, 37 / 12, -145 / 128],
    [0.0, 0.0, 0.0, 0.0],
    [0.0, 1500 / 371, -1000 / 159, 1000 / 371],
    [0.0, -125 / 32, 125 / 12, -375 / 64],
    [0.0, 9477 / 3392, -729 / 106, 25515 / 6784],
    [0.0, -11 / 7, 11 / 3, -55 / 28],
    [0.0, 3 / 2, -4.0, 5 / 2],
])
POW = 1 / 5
DEFAULT_MAX_STEPS = 1_000_000


@dataclass
class ODE45Result:
    """What ``[t, y] = ode45(...)`` returns, plus its statistics.

    t: output times, t0 first, then per accepted step the refine - 1 interior points and the
        step end (length 1 + refine n_steps when the run succeeds).
    y: the solution at t, shape (n, len(t)) (SciPy's layout; MATLAB's yout is y.T).
    t_steps: t0 and the accepted step ends (= t[::refine]).
    n_steps, n_failed, nfev: MATLAB's Stats (successful steps, failed attempts, f calls).
    success: False if the run stopped early (step size below hmin, a non-finite solution or
        max_steps); message says why.
    """
    t: np.ndarray
    y: np.ndarray
    t_steps: np.ndarray
    n_steps: int
    n_failed: int
    nfev: int
    refine: int
    success: bool
    message: str

    @property
    def y_steps(self) -> np.ndarray:
        """The solution at t_steps (the accepted step ends), shape (n, n_steps + 1)."""
        return self.y[:, :: self.refine]


def ntrp45(s, y, h, F):
    """ode45's continuous extension at fractions s (array) of the step [t, t + h] from y,
    F = the step's seven stage derivatives as an (n, 7) array. Returns (n, len(s))."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    powers = np.cumprod(np.broadcast_to(s, (4, s.size)), axis=0)   # rows s, s^2, s^3, s^4
    return y[:, None] + (h * F) @ (BI @ powers)


def _tolerances(y, rtol, atol, control):
    """(rtol, threshold seen by the norm, component selection): odearguments.m's checks, RelTol
    below 100 eps raised to 100 eps with a warning."""
    neq = y.size
    rtol = float(rtol)
    if not rtol > 0.0:
        raise ValueError("RelTol must be a positive scalar")
    if rtol < 100 * np.finfo(float).eps:
        rtol = 100 * np.finfo(float).eps
        warnings.warn(f"RelTol has been increased to {rtol:g}", stacklevel=3)
    atol = np.asarray(atol, dtype=float).ravel()
    if atol.size not in (1, neq) or np.any(~(atol > 0.0)):
        raise ValueError(f"AbsTol must be positive, a scalar or one per component ({neq})")
    sel = slice(None) if control is None else np.asarray(control)
    threshold = atol / rtol
    return rtol, (threshold if threshold.size == 1 else threshold[sel]), sel


def _initial_step(t0, y, f1, hmax, htspan, rtol, thr, sel, first_step):
    """ode45's first |h|: from y'(t0) unless InitialStep is given."""
    hmin = 16 * np.spacing(abs(t0))
    if first_step is not None:
        return min(hmax, max(hmin, abs(float(first_step))))
    absh = min(hmax, htspan)
    rh = np.max(np.abs(f1[sel]) / np.maximum(np.abs(y[sel]), thr)) / (0.8 * rtol ** POW)
    if absh * rh > 1:
        absh = 1 / rh
    return max(absh, hmin)


def _dormand_prince(f, t, y, f1, h, tnew):
    """One Dormand-Prince 5(4) trial step from (t, y) with f1 = f(t, y), ending at tnew (h is
    purified to tnew - t before the last stage, as ode45.m does): (h, y_new, [f_1 .. f_7])."""
    y2 = y + h * (B11 * f1)
    f2 = f(t + h * A2, y2)
    y3 = y + h * (B21 * f1 + B22 * f2)
    f3 = f(t + h * A3, y3)
    y4 = y + h * (B31 * f1 + B32 * f2 + B33 * f3)
    f4 = f(t + h * A4, y4)
    y5 = y + h * (B41 * f1 + B42 * f2 + B43 * f3 + B44 * f4)
    f5 = f(t + h * A5, y5)
    y6 = y + h * (B51 * f1 + B52 * f2 + B53 * f3 + B54 * f4 + B55 * f5)
    f6 = f(t + h, y6)
    h = tnew - t                       # purify h
    ynew = y + h * (B61 * f1 + B63 * f3 + B64 * f4 + B65 * f5 + B66 * f6)
    f7 = f(tnew, ynew)
    return h, ynew, (f1, f2, f3, f4, f5, f6, f7)


def _error(absh, y, ynew, stages, sel, thr):
    """ode45's max-norm error estimate of a trial step (module docstring)."""
    f1, _, f3, f4, f5, f6, f7 = stages
    fE = (E[0] * f1 + E[2] * f3 + E[3] * f4 + E[4] * f5 + E[5] * f6 + E[6] * f7)[sel]
    scale = np.maximum(np.maximum(np.abs(y[sel]), np.abs(ynew[sel])), thr)
    return absh * np.max(np.abs(fE) / scale)


class _Run:
    """What an ode45 run carries from step to step: the counters, the output and the verdict."""

    def __init__(self, t0, y, refine):
        self.nfev, self.n_steps, self.n_failed = 1, 0, 0
        self.refine = refine
        self.S = np.arange(1, refine) / refine
        self.t_out, self.y_out = [np.array([t0])], [y[:, None].copy()]
        self.t_steps = [t0]
        self.success, self.message = True, "reached tf"

    def record(self, t, y, h, tnew, ynew, stages, F):
        """Output of an accepted step: the Refine points from ntrp45 and its end."""
        self.n_steps += 1
        for i, fi in enumerate(stages):
            F[:, i] = fi
        if self.refine > 1:
            self.t_out.append(np.append(t + (tnew - t) * self.S, tnew))
            self.y_out.append(np.column_stack((ntrp45(self.S, y, h, F), ynew)))
        else:
            self.t_out.append(np.array([tnew]))
            self.y_out.append(ynew[:, None].copy())
        self.t_steps.append(tnew)

    def fail(self, message):
        self.success, self.message = False, message

    def result(self):
        return ODE45Result(t=np.concatenate(self.t_out), y=np.hstack(self.y_out),
                           t_steps=np.array(self.t_steps), n_steps=self.n_steps,
                           n_failed=self.n_failed, nfev=self.nfev, refine=self.refine,
                           success=self.success, message=self.message)


def ode45(fun, tspan, y0, rtol=1e-3, atol=1e-6, refine=4, hmax=None, first_step=None,
          max_steps=DEFAULT_MAX_STEPS, control=None) -> ODE45Result:
    """Solve y' = fun(t, y) on tspan = (t0, tf) from y0 as MATLAB's ode45 does.

    fun: any callable fun(t, y) -> array of y's shape (y a 1-D float array).
    rtol, atol: RelTol (scalar) and AbsTol (scalar or one per component); MATLAB's defaults.
    refine: Refine (default 4): refine - 1 interpolated points per step besides its end.
    hmax: MaxStep, default 0.1 |tf - t0|. first_step: InitialStep, default ode45's estimate.
    max_steps: stop (success False) after this many accepted steps; not a MATLAB option.
    control: indices (or a boolean mask) of the components the error norm and the initial-step
        estimate see; default all (MATLAB). Not a MATLAB option: see the module docstring.
    The algorithm is the module docstring's.
    """
    t0, tfinal = (float(v) for v in np.asarray(tspan, dtype=float).ravel()[[0, -1]])
    if np.asarray(tspan).size != 2:
        raise ValueError("tspan must be (t0, tf): output at requested times is not supported")
    if not (math.isfinite(t0) and math.isfinite(tfinal)) or t0 == tfinal:
        raise ValueError(f"tspan={tspan!r} is invalid: finite, distinct end points")
    y = np.array(y0, dtype=float).ravel()
    neq = y.size
    rtol, thr, sel = _tolerances(y, rtol, atol, control)
    tdir = math.copysign(1.0, tfinal - t0)
    htspan = abs(tfinal - t0)
    max_step = 0.1 * (tfinal - t0) if hmax is None else float(hmax)
    hmax = min(htspan, abs(max_step))
    if not hmax > 0.0:
        raise ValueError("MaxStep must be greater than zero")

    def f(t, z):
        return np.asarray(fun(t, z), dtype=float).ravel()

    f1 = f(t0, y)
    if f1.size != neq:
        raise ValueError(f"fun returned {f1.size} values for {neq} states")
    t = t0
    absh = _initial_step(t0, y, f1, hmax, htspan, rtol, thr, sel, first_step)
    run = _Run(t0, y, max(1, int(refine)))
    F = np.empty((neq, 7))
    done = False
    while not done:
        hmin = 16 * np.spacing(abs(t))
        absh = min(hmax, max(hmin, absh))
        h = tdir * absh
        if 1.1 * absh >= abs(tfinal - t):     # stretch the step to hit tf
            h = tfinal - t
            absh = abs(h)
            done = True

        nofailed = True
        while True:                            # one step, retried until accepted
            tnew = tfinal if done else t + h   # hit the end point exactly
            h, ynew, stages = _dormand_prince(f, t, y, f1, h, tnew)
            run.nfev += 6
            err = _error(absh, y, ynew, stages, sel, thr)
            if not err > rtol:                 # successful step (a NaN err lands here too)
                break
            run.n_failed += 1                  # failed step
            if absh <= hmin:
                run.fail(f"Failure at t={t:e}. Unable to meet integration tolerances without "
                         f"reducing the step size below the smallest value allowed "
                         f"({hmin:e}) at time t.")
                warnings.warn(run.message, stacklevel=2)
                break
            if nofailed:
                nofailed = False
                absh = max(hmin, absh * max(0.1, 0.8 * (rtol / err) ** POW))
            else:
                absh = max(hmin, 0.5 * absh)
            h = tdir * absh
            done = False
        if not run.success:
            break
        run.record(t, y, h, tnew, ynew, stages, F)
        if not np.all(np.isfinite(ynew)):
            run.fail(f"non-finite solution at t={tnew:e}")
            break
        if done:
            break
        if run.n_steps >= max_steps:
            run.fail(f"max_steps={max_steps} reached at t={tnew:e}")
            break
        if nofailed:                           # no failures: compute a new h
            temp = 1.25 * (err / rtol) ** POW
            absh = absh / temp if temp > 0.2 else 5.0 * absh
        t, y, f1 = tnew, ynew, stages[6]       # advance; FSAL
    return run.result()


# --- the impact chain through ode45 ------------------------------------------------------------

def simulate_ode45(mass, velocity, *, material="bistable", eta=0.0, n_layers=100, b1=2.257e4,
                   b2=1.187e7, b3=1.524e9, k_lin=None, m=0.011, K_c=8.51e8, duration=None,
                   rtol=1e-3, atol=1e-6, refine=4, hmax=None, layer=None,
                   dissipation_in_norm=False, keep_solution=False) -> dict:
    """One impact integrated by ode45 on harness/reference/scipy_reference.py's right-hand side
    (its _Chain).

    The state is the reference's z = [y_1..y_{N+1}, v_1..v_{N+1} (, D)] (impactor last, D the
    dissipated energy when eta > 0), from rest but v_{N+1} = -V, on [0, duration] (default
    T_s = 1.2 N sqrt(m / b1)), in one ode45 call: the contact's kink is integrated straight
    through, as ode45 would. D is a quadrature for the energy meter only; unless
    dissipation_in_norm, it is left out of the error control (``control``), so that the steps
    are those of the 2N+2 mechanical equations a MATLAB model would integrate.

    Returned (KE_n = m v_n^2 / 2 of layer ``layer``, default N // 2, 1-based from the wall):
    ke_max: max over ode45's output points (step ends and Refine points), with t_at_max;
    ke_max_step_ends: max over the accepted step ends only (diagnostic);
    energy_error: max over the output points of |E - E0| / E0, E from _Chain.energy
        (kinetic + spring + contact + D), E0 = M V^2 / 2; energy_error_step_ends likewise;
    n_steps, n_failed, nfev, wall_s; t, z (the output) if keep_solution.
    """
    from .scipy_reference import chain_for_scene

    sc = chain_for_scene(mass, velocity, material=material, eta=eta, n_layers=n_layers, b1=b1,
                         b2=b2, b3=b3, k_lin=k_lin, m=m, K_c=K_c, duration=duration)
    chain, M, V, N, duration, m = sc.chain, sc.M, sc.V, sc.N, sc.duration, sc.m
    layer = N // 2 if layer is None else int(layer)
    if not 1 <= layer <= N:
        raise ValueError(f"layer={layer!r} is invalid; valid: 1..{N}")
    z0 = np.zeros(chain.size)
    z0[2 * N + 1] = -V
    e0 = 0.5 * M * V * V
    control = None
    if chain.damped and not dissipation_in_norm:
        control = np.arange(2 * N + 2)
    start = time.perf_counter()
    sol = ode45(chain.rhs, (0.0, duration), z0, rtol=rtol, atol=atol, refine=refine,
                hmax=hmax, control=control)
    if not sol.success:
        raise RuntimeError(f"ode45 ({material}, rtol={rtol}, atol={atol}) failed: {sol.message}")
    v = sol.y[N + layer, :]                    # v of layer `layer` (0-based row N+1+layer-1)
    ke = 0.5 * m * v * v
    k = int(np.argmax(ke))
    if e0 > 0.0:
        err = np.abs(np.array([chain.energy(z) for z in sol.y.T]) - e0) / e0
    else:
        err = np.zeros(sol.t.size)
    wall = time.perf_counter() - start
    out = {
        "ke_max": float(ke[k]), "t_at_max": float(sol.t[k]),
        "ke_max_step_ends": float(ke[:: sol.refine].max()),
        "energy_error": float(err.max()), "energy_error_step_ends": float(err[:: sol.refine].max()),
        "n_steps": sol.n_steps, "n_failed": sol.n_failed, "nfev": sol.nfev, "wall_s": wall,
        "layer": layer, "material": material,
    }
    if keep_solution:
        out["t"], out["z"] = sol.t, sol.y
    return out


def _ratio(lin, bis):
    return lin / bis if bis > 0.0 else (math.nan if lin == 0 else math.inf)


def ode45_ke_ratio(mass, velocity, **kw) -> dict:
    """KE ratio = max KE_{N/2}(linear) / max KE_{N/2}(bistable) through MATLAB's ode45.

    Same interface and keys as harness.reference.scipy_reference.reference_ke_ratio (keyword
    arguments go to simulate_ode45: eta, n_layers, b1, b2, b3, k_lin, m, K_c, duration, rtol (default 1e-3),
    atol (default 1e-6), refine (default 4), hmax, dissipation_in_norm; not material or layer).
    The maxima are over ode45's output points (step ends and Refine points), what a MATLAB
    script taking max(KE) over [t, y] = ode45(...) sees; the *_step_ends keys are the same over
    the accepted step ends only."""
    for key in ("material", "layer", "layers", "t_eval", "keep_solution"):
        if key in kw:
            raise ValueError(f"{key} cannot be given to ode45_ke_ratio; it runs both "
                             "materials and tracks layer n_layers // 2 only")
    lin = simulate_ode45(mass, velocity, material="linear", **kw)
    bis = simulate_ode45(mass, velocity, material="bistable", **kw)
    return {
        "ke_mid_max_bistable": bis["ke_max"],
        "ke_mid_max_linear": lin["ke_max"],
        "ke_ratio": _ratio(lin["ke_max"], bis["ke_max"]),
        "energy_error": max(lin["energy_error"], bis["energy_error"]),
        "wall_s": lin["wall_s"] + bis["wall_s"],
        "nfev": lin["nfev"] + bis["nfev"],
        "rtol": float(kw.get("rtol", 1e-3)),
        "method": "ode45",
        "atol": kw.get("atol", 1e-6),
        "ke_mid_max_bistable_step_ends": bis["ke_max_step_ends"],
        "ke_mid_max_linear_step_ends": lin["ke_max_step_ends"],
        "ke_ratio_step_ends": _ratio(lin["ke_max_step_ends"], bis["ke_max_step_ends"]),
        "energy_error_step_ends": max(lin["energy_error_step_ends"],
                                      bis["energy_error_step_ends"]),
        "n_steps": lin["n_steps"] + bis["n_steps"],
        "n_failed": lin["n_failed"] + bis["n_failed"],
    }
