"""The chain of the independent SciPy reference (harness/reference/scipy_reference.py): its
equations of motion, Jacobian and energy, and the checked scene it is built for (chain_for_scene, also used by
harness/reference/ode45.py).

It is written straight from the model document (docs/model.md) and imports nothing from the
project, so that the project's numba core can be checked against it: the core's own force laws
are fmu_src/bistable_absorber/equations.py's, and this second copy is deliberately separate.

Model (SI units). Wall (layer 0, fixed) - layers 1..N (mass m) - Hertz contact - impactor
(layer N+1, mass M). Displacements y_n are measured from rest, positive away from the wall.
Spring n joins layer n-1 and layer n; its stretch is u_n = y_n - y_{n-1} (y_0 = 0) and its
tension is F(u_n) with

    F(u) = b3 u^3 + b2 u^2 + b1 u      (material="bistable")
    F(u) = k_lin u, k_lin = 1.77 b1    (material="linear", the paper's control)

A dashpot eta acts beside every spring. The contact overlap is d = y_N - y_{N+1}; the contact
pushes with K_c [d]_+^{3/2} and never pulls. The equations of motion are

    m y''_n     = F(u_{n+1}) - F(u_n) + eta (u'_{n+1} - u'_n),     1 <= n < N
    m y''_N     = -F(u_N) - eta u'_N - K_c [d]_+^{3/2}
    M y''_{N+1} = K_c [d]_+^{3/2}

with everything at rest at t = 0 except the impactor, y'_{N+1}(0) = -V (toward the wall).

In the code the contact is treated as spring N+1 with stretch u_{N+1} = y_{N+1} - y_N = -d and
tension -K_c [-u_{N+1}]_+^{3/2}; then every body obeys mass * y''_n = T_{n+1} - T_n with
T_n the total tension (spring + dashpot) of link n and T_{N+2} = 0.

Energy. E = sum m v_n^2/2 + M v_{N+1}^2/2 + sum P(u_n) + (2/5) K_c [d]_+^{5/2} + D, where
P(u) = b3 u^4/4 + b2 u^3/3 + b1 u^2/2 (or k_lin u^2/2) and D(t) = int_0^t eta sum u'_n^2 dt is
the energy the dashpots dissipated. D is integrated as one extra ODE state, present only when
eta > 0. E stays at E0 = M V^2/2; max_t |E - E0| / E0 over the accepted steps is the error meter.

State vector: z = [y_1 .. y_N, y_{N+1}, v_1 .. v_N, v_{N+1} (, D)], length 2N+2 (+1 if eta > 0).

"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp

MATERIALS = ("bistable", "linear")


class _Chain:
    """Right-hand side, Jacobian and energy of the chain + impactor (see module docstring)."""

    def __init__(self, n, m, M, K_c, eta, b1, b2, b3):
        self.n, self.m, self.M, self.K_c, self.eta = n, m, M, K_c, eta
        self.b1, self.b2, self.b3 = b1, b2, b3
        self.mass = np.full(n + 1, m)
        self.mass[n] = M
        self.damped = eta > 0.0
        self.size = 2 * n + 2 + (1 if self.damped else 0)

    # spring law, its slope and its potential
    def force(self, u):
        return ((self.b3 * u + self.b2) * u + self.b1) * u

    def stiffness(self, u):
        return (3.0 * self.b3 * u + 2.0 * self.b2) * u + self.b1

    def potential(self, u):
        return ((self.b3 / 4.0 * u + self.b2 / 3.0) * u + self.b1 / 2.0) * u * u

    def _stretches(self, z):
        n = self.n
        y, v = z[: n + 1], z[n + 1 : 2 * n + 2]
        u = np.diff(y, prepend=0.0)   # u[j] = stretch of link j+1; u[n] = -d (contact)
        w = np.diff(v, prepend=0.0)   # stretch rates
        return y, v, u, w

    def rhs(self, t, z):
        n = self.n
        _, v, u, w = self._stretches(z)
        T = np.zeros(n + 2)           # T[j] = tension of link j+1; T[n+1] = 0 (free impactor)
        T[:n] = self.force(u[:n]) + self.eta * w[:n]
        d = -u[n]
        if d > 0.0:
            T[n] = -self.K_c * d * math.sqrt(d)
        dz = np.empty(self.size)
        dz[: n + 1] = v
        dz[n + 1 : 2 * n + 2] = (T[1:] - T[:-1]) / self.mass
        if self.damped:
            dz[-1] = self.eta * np.dot(w[:n], w[:n])
        return dz

    def jac(self, t, z):
        n = self.n
        _, _, u, w = self._stretches(z)
        k = np.zeros(n + 2)           # dT/du per link; k[n+1] = 0
        k[:n] = self.stiffness(u[:n])
        d = -u[n]
        if d > 0.0:
            k[n] = 1.5 * self.K_c * math.sqrt(d)
        c = np.zeros(n + 2)           # dT/du' per link (no damping in the contact)
        c[:n] = self.eta

        def tridiag(s):               # d(acc_i)/d(coord_j) for link coefficients s
            main = -(s[:-1] + s[1:]) / self.mass
            upper = s[1 : n + 1] / self.mass[:n]
            lower = s[1 : n + 1] / self.mass[1:]
            return sp.diags([lower, main, upper], [-1, 0, 1], format="csr")

        blocks = [[None, sp.identity(n + 1)], [tridiag(k), tridiag(c)]]
        if self.damped:               # dD'/dv_i = 2 eta (u'_i - u'_{i+1}), u'_{N+1} := 0
            wp = np.zeros(n + 2)
            wp[:n] = w[:n]
            ddiss = sp.csr_matrix(2.0 * self.eta * (wp[:-1] - wp[1:]))
            blocks = [blocks[0] + [sp.csr_matrix((n + 1, 1))], blocks[1] + [None],
                      [sp.csr_matrix((1, n + 1)), ddiss, sp.csr_matrix((1, 1))]]
        return sp.bmat(blocks, format="csc")

    def accel(self, i, z):
        """Acceleration of body i (0-based: layer i+1), from its two links only."""
        return (self._tension(i + 1, z) - self._tension(i, z)) / self.mass[i]

    def _tension(self, j, z):
        n = self.n
        if j == n + 1:
            return 0.0
        y_lo = z[j - 1] if j > 0 else 0.0
        u = z[j] - y_lo
        if j == n:
            d = -u
            return -self.K_c * d * math.sqrt(d) if d > 0.0 else 0.0
        v_lo = z[n + j] if j > 0 else 0.0
        return self.force(u) + self.eta * (z[n + 1 + j] - v_lo)

    def energy(self, z):
        n = self.n
        _, v, u, _ = self._stretches(z)
        e = 0.5 * np.dot(self.mass, v * v) + np.sum(self.potential(u[:n]))
        d = -u[n]
        if d > 0.0:
            e += 0.4 * self.K_c * d * d * math.sqrt(d)
        if self.damped:
            e += z[-1]
        return e


def _check_real(name, value, lo=None, lo_open=True, hi=None, hi_open=True, valid=""):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} is not a number; valid: {valid}") from None
    bad = not math.isfinite(x)
    if lo is not None:
        bad |= (x <= lo) if lo_open else (x < lo)
    if hi is not None:
        bad |= (x >= hi) if hi_open else (x > hi)
    if bad:
        raise ValueError(f"{name}={value!r} is out of range; valid: {valid}")
    return x


def chain_for_scene(mass, velocity, *, material, eta, n_layers, b1, b2, b3, k_lin, m, K_c,
                    duration):
    """Check one scene's inputs (ValueError naming a bad one and what is valid) and build its
    chain. Returns a namespace of the checked values (M, V, eta, N, m, K_c, b1, b2, b3, k_lin,
    duration) and ``chain``; k_lin None is 1.77 b1, duration None is 1.2 N sqrt(m / b1).
    Shared by simulate_reference and harness/reference/ode45.py."""
    M = _check_real("mass", mass, lo=0.0, valid="finite, > 0 kg")
    V = _check_real("velocity", velocity, lo=0.0, lo_open=False, valid="finite, >= 0 m/s")
    eta = _check_real("eta", eta, lo=0.0, lo_open=False, valid="finite, >= 0 N s/m")
    if material not in MATERIALS:
        raise ValueError(f"material={material!r} is unknown; valid: {MATERIALS}")
    if isinstance(n_layers, bool) or not isinstance(n_layers, (int, np.integer)) or n_layers < 2:
        raise ValueError(f"n_layers={n_layers!r} is invalid; valid: an integer >= 2")
    N = int(n_layers)
    m = _check_real("m", m, lo=0.0, valid="finite, > 0 kg")
    K_c = _check_real("K_c", K_c, lo=0.0, valid="finite, > 0 N/m^1.5")
    b1 = _check_real("b1", b1, lo=0.0, valid="finite, > 0 N/m")
    b2 = _check_real("b2", b2, valid="finite N/m^2")
    b3 = _check_real("b3", b3, valid="finite N/m^3")
    k_lin = 1.77 * b1 if k_lin is None else _check_real("k_lin", k_lin, lo=0.0,
                                                       valid="finite, > 0 N/m")
    if duration is None:
        duration = 1.2 * N * math.sqrt(m / b1)
    duration = _check_real("duration", duration, lo=0.0, valid="finite, > 0 s")
    if material == "linear":
        chain = _Chain(N, m, M, K_c, eta, k_lin, 0.0, 0.0)
    else:
        chain = _Chain(N, m, M, K_c, eta, b1, b2, b3)
    return SimpleNamespace(chain=chain, M=M, V=V, eta=eta, N=N, m=m, K_c=K_c, b1=b1, b2=b2,
                           b3=b3, k_lin=k_lin, duration=duration)
