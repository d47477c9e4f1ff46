"""Equations of motion of the chain (MODEL.md, paper eqs. 1-5 with consistent signs), compiled.

State vector x (length 2 (N+1) + 1), positions from rest, positive away from the wall:

    x[0:N]        y_1 .. y_N        layer displacements [m]
    x[N]          y_{N+1}           impactor displacement [m]
    x[N+1:2N+1]   y'_1 .. y'_N      layer velocities [m/s]
    x[2N+1]       y'_{N+1}          impactor velocity [m/s]
    x[2N+2]       D                 energy dissipated by the dashpots [J]
    x[2N+3]       W                 work done on the impactor by an external force [J]

With u_n = y_n - y_{n-1} (y_0 = 0, the wall), spring tension T_n = F(u_n) + eta u'_n and
contact overlap d = y_N - y_{N+1}:

    m y''_n     = T_{n+1} - T_n                      1 <= n < N
    m y''_N     = -T_N - K_c [d]_+^{3/2}
    M y''_{N+1} = K_c [d]_+^{3/2} + F_ext
    D'          = eta sum_n (u'_n)^2
    W'          = F_ext y'_{N+1}

F_ext (0 in the paper's scene) is a force on the impactor from outside the block (gravity, a
vehicle's push), positive away from the wall; the energy balance is then E = E_0 + W.

F is the bistable fit F_L(u) = b3 u^3 + b2 u^2 + b1 u, or k_lin u for the linear control.
The parameter vector p is laid out by the P_* indices below.
"""
import math

import numpy as np
from numba import njit

# Layout of the parameter vector p passed to the compiled functions.
P_B1, P_B2, P_B3, P_KLIN, P_M, P_KC, P_MIMP, P_ETA, P_LINEAR, P_FEXT = range(10)
N_PARAMS = 10


def parameter_vector(params, impactor_mass_kg: float, material: str) -> np.ndarray:
    """Pack a ChainParameters, the impactor mass and the material into p."""
    p = np.zeros(N_PARAMS)
    p[P_B1] = params.b1_N_per_m
    p[P_B2] = params.b2_N_per_m2
    p[P_B3] = params.b3_N_per_m3
    p[P_KLIN] = params.k_lin_N_per_m
    p[P_M] = params.m_kg
    p[P_KC] = params.K_c_N_per_m1p5
    p[P_MIMP] = impactor_mass_kg
    p[P_ETA] = params.eta_Ns_per_m
    p[P_LINEAR] = 1.0 if material == "linear" else 0.0
    return p


def state_size(n_layers: int) -> int:
    return 2 * (n_layers + 1) + 2


@njit(cache=True, inline="always")
def spring_force(u, p):
    """F_L(u) (bistable) or k_lin u (linear control) [N]."""
    if p[P_LINEAR] != 0.0:
        return p[P_KLIN] * u
    return ((p[P_B3] * u + p[P_B2]) * u + p[P_B1]) * u


@njit(cache=True, inline="always")
def spring_energy(u, p):
    """Integral of F from 0 to u [J]."""
    if p[P_LINEAR] != 0.0:
        return 0.5 * p[P_KLIN] * u * u
    return ((0.25 * p[P_B3] * u + p[P_B2] / 3.0) * u + 0.5 * p[P_B1]) * u * u


@njit(cache=True, inline="always")
def contact_force(d, p):
    """Hertz contact K_c [d]_+^{3/2} [N]: pushes the impactor back, never pulls."""
    if d > 0.0:
        return p[P_KC] * d * math.sqrt(d)
    return 0.0


@njit(cache=True)
def rhs(x, p, n, dxdt):
    """dx/dt for the chain of n layers (see the module docstring); writes into dxdt."""
    eta = p[P_ETA]
    inv_m = 1.0 / p[P_M]
    nv = n + 1  # offset of the velocity block
    for i in range(n + 1):
        dxdt[i] = x[nv + i]
    # spring 1 joins the wall and layer 1
    du = x[nv]
    t_prev = spring_force(x[0], p) + eta * du
    dissipation = du * du
    for i in range(1, n):
        du = x[nv + i] - x[nv + i - 1]
        t_next = spring_force(x[i] - x[i - 1], p) + eta * du
        dissipation += du * du
        dxdt[nv + i - 1] = (t_next - t_prev) * inv_m
        t_prev = t_next
    fc = contact_force(x[n - 1] - x[n], p)
    dxdt[nv + n - 1] = (-t_prev - fc) * inv_m
    dxdt[nv + n] = (fc + p[P_FEXT]) / p[P_MIMP]
    dxdt[2 * n + 2] = eta * dissipation
    dxdt[2 * n + 3] = p[P_FEXT] * x[nv + n]


@njit(cache=True)
def energy_terms(x, p, n):
    """(kinetic, spring, contact, dissipated, external work) energy [J] of state x."""
    nv = n + 1
    kinetic = 0.5 * p[P_MIMP] * x[nv + n] ** 2
    spring = spring_energy(x[0], p)
    vsum = x[nv] ** 2
    for i in range(1, n):
        spring += spring_energy(x[i] - x[i - 1], p)
        vsum += x[nv + i] ** 2
    kinetic += 0.5 * p[P_M] * vsum
    d = x[n - 1] - x[n]
    contact = 0.4 * p[P_KC] * d * d * math.sqrt(d) if d > 0.0 else 0.0
    return kinetic, spring, contact, x[2 * n + 2], x[2 * n + 3]
