"""The bench's public peers: ODE libraries a user could pick instead of this project's core,
each on the core's compiled right-hand side (bistable_absorber.equations.rhs), each at the
core's error weights (atol_i = rtol * scale_i: positions by the snap-through distance u2,
velocities and the energy meters by the impact velocity V), so that equal tolerances mean
equal error norms. Each returns (max KE at layer N/2 [J], wall [s], accepted steps or None,
right-hand sides or None) and raises ImportError where its library is not installed (the
`peers` extra; the bench then leaves its row out with a note).

CyRK      nbsolve_ivp, DOP853 (rk_method 2), compiled with numba: the maximum at its accepted
          steps (what it returns without t_eval).
numbalsoda  dop853: Hairer's DOP853 in C behind a numba cfunc right-hand side. It takes one
          scalar atol, so it integrates the state divided by the scales (atol = rtol there is
          the core's weight); it returns the solution only at t_eval, so the maximum is over
          T_EVAL_POINTS evenly spaced output points, what a user asking it for a time series
          gets. It builds from source: it needs a Fortran compiler (Debian: gfortran).
"""
from __future__ import annotations

import time

import numpy as np

CYRK_RTOLS = [1e-6, 1e-8, 1e-10, 1e-12, 1e-13]
NUMBALSODA_RTOLS = [1e-6, 1e-8, 1e-10, 1e-12]
#: numbalsoda's output points over the run (the issue's comparison: 20,001)
T_EVAL_POINTS = 20_001
#: numbalsoda's step limit (its default, 10,000, ends a tight run early)
NUMBALSODA_MXSTEP = 10 ** 8


def _setup(M, V, p, material):
    """The core's parameter vector, the initial state, the error scales and the index of layer
    N/2's velocity."""
    from bistable_absorber.equations import parameter_vector, state_size
    n = p.n_layers
    pv = parameter_vector(p, M, material)
    ns = state_size(n)
    x0 = np.zeros(ns)
    x0[2 * n + 1] = -V
    scale = np.empty(ns)
    scale[: n + 1] = abs(p.u2_m)
    scale[n + 1:] = max(V, 1e-3 * p.V0_m_per_s)
    return n, pv, x0, scale, n + 1 + n // 2 - 1


_CYRK_RHS: dict = {}


def cyrk_dop853(M, V, eta, p, material, rtol):
    """CyRK's nbsolve_ivp (DOP853, numba) on the core's right-hand side; max KE at N/2 at its
    accepted steps."""
    from numba import njit

    from bistable_absorber.equations import rhs
    from CyRK import nbsolve_ivp
    n, pv, x0, scale, j = _setup(M, V, p, material)
    f = _CYRK_RHS.get("f")
    if f is None:
        @njit(cache=True)
        def f(t, y, pv, n):
            out = np.empty_like(y)
            rhs(y, pv, n, out)
            return out
        _CYRK_RHS["f"] = f
    atol = rtol * scale
    nbsolve_ivp(f, (0.0, 1e-9), x0, args=(pv, n), rtol=rtol, atols=atol, rk_method=2,
                warnings=False)  # compiled outside the timing, for these argument types
    start = time.perf_counter()
    res = nbsolve_ivp(f, (0.0, p.T_s_s), x0, args=(pv, n), rtol=rtol, atols=atol, rk_method=2,
                      warnings=False)
    wall = time.perf_counter() - start
    t, y = res.t, res.y  # CyRK 0.20: a named tuple (success, message, ..., y, t)
    if not res.success:
        raise RuntimeError(f"CyRK failed at rtol {rtol:g}: {res.message}")
    return 0.5 * p.m_kg * float(np.max(np.abs(y[j]))) ** 2, wall, t.size - 1, None


_NUMBALSODA_RHS: dict = {}


def _numbalsoda_rhs(n: int, n_params: int, ns: int):
    """The cfunc dy/dt = rhs(scale y) / scale, data = [p, scale] (one per chain size)."""
    key = (n, n_params, ns)
    if key not in _NUMBALSODA_RHS:
        import numbalsoda
        from numba import carray, cfunc

        from bistable_absorber.equations import rhs

        @cfunc(numbalsoda.lsoda_sig)
        def f(t, y_, dy_, data_):
            y = carray(y_, (ns,))
            dy = carray(dy_, (ns,))
            data = carray(data_, (n_params + ns,))
            x = np.empty(ns)
            for i in range(ns):
                x[i] = y[i] * data[n_params + i]
            rhs(x, data[:n_params], n, dy)
            for i in range(ns):
                dy[i] /= data[n_params + i]
        _NUMBALSODA_RHS[key] = f
    return _NUMBALSODA_RHS[key]


def numbalsoda_dop853(M, V, eta, p, material, rtol):
    """numbalsoda's dop853 on the core's right-hand side in scaled variables; max KE at N/2
    over T_EVAL_POINTS output points."""
    import numbalsoda
    n, pv, x0, scale, j = _setup(M, V, p, material)
    f = _numbalsoda_rhs(n, pv.size, x0.size)
    data = np.concatenate([pv, scale])
    y0 = x0 / scale
    t_eval = np.linspace(0.0, p.T_s_s, T_EVAL_POINTS)
    start = time.perf_counter()
    y, ok = numbalsoda.dop853(f.address, y0, t_eval, data=data, rtol=rtol, atol=rtol,
                              mxstep=NUMBALSODA_MXSTEP)
    wall = time.perf_counter() - start
    if not ok:
        raise RuntimeError(f"numbalsoda's dop853 failed at rtol {rtol:g}")
    vmax = float(np.max(np.abs(y[:, j]))) * scale[j]
    return 0.5 * p.m_kg * vmax ** 2, wall, None, None
