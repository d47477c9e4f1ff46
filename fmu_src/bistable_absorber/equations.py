"""Equations of motion of the chain (MODEL.md, paper eqs. 1-5 with consistent signs), compiled.

This module owns the physics of the core: the spring law, the contact law, their energies,
the right-hand side and the energy balance. ``parameters.ChainParameters`` calls the same
compiled functions (numba functions are callable from Python).

State vector x (length 2N + 4; its layout is owned by ``layout.py``), positions from rest,
positive away from the wall:

    x[0:N]        y_1 .. y_N        layer displacements [m]
    x[N]          y_{N+1}           impactor displacement [m]
    x[N+1:2N+1]   y'_1 .. y'_N      layer velocities [m/s]
    x[2N+1]       y'_{N+1}          impactor velocity [m/s]
    x[2N+2]       D                 energy dissipated by the dashpots [J]
    x[2N+3]       W                 work done on the impactor by an external force [J]

With u_n = y_n - y_{n-1} (y_0 = 0, the wall), spring tension T_n = F(u_n) + eta u'_n and
contact overlap d = y_N - y_{N+1}:

    m y''_n     = T_{n+1} - T_n                      1 <= n < N      (paper eqs. 4, 5)
    m y''_N     = -T_N - K_c [d]_+^{3/2}                             (paper eq. 3)
    M y''_{N+1} = K_c [d]_+^{3/2} + F_ext                            (paper eq. 1)
    D'          = eta sum_n (u'_n)^2
    W'          = F_ext y'_{N+1}

F_ext (0 in the paper's scene) is a force on the impactor from outside the block (gravity, a
vehicle's push), positive away from the wall; the energy balance is then E = E_0 + W.

The drive (the kinematic coupling port, off unless p[P_DRIVE] = 1; layout.StateLayout(n,
drive=True) then appends the driving body's y_d, v_d to x): a driving body of prescribed
motion, y_d' = v_d, v_d' = a_d (a_d held over a communication step), joined to the impactor
by a spring k_d and a damper c_d, pushes it with

    F_drive     = k_d (y_d - y_{N+1}) + c_d (v_d - y'_{N+1})         (drive_force)
    M y''_{N+1} = K_c [d]_+^{3/2} + F_ext + F_drive
    W'          = (F_ext + F_drive) y'_{N+1}

so E = E_0 + W still holds (the drive's spring is outside the energy E: its work is in W).

F is the bistable fit F_L(u) = b3 u^3 + b2 u^2 + b1 u (paper eq. 2), or k_lin u for the
linear control. The parameter vector p is laid out by the P_* indices below.
"""
import math

import numpy as np
from numba import njit

from .layout import (dissipated_index, drive_position_index, drive_velocity_index, overlap,
                     state_size, velocity_offset, work_index)

__all__ = ["N_PARAMS", "P_ADRIVE", "P_B1", "P_B2", "P_B3", "P_CDRIVE", "P_DRIVE", "P_ETA",
           "P_FEXT", "P_KC", "P_KDRIVE", "P_KLIN", "P_LINEAR", "P_M", "P_MIMP", "conserved_energy", "contact_energy", "contact_force",
           "drive_force", "drive_force_rate", "energy_balance_error", "energy_terms",
           "parameter_vector", "rhs", "rhs_into",
           "spring_energy", "spring_force", "spring_law", "state_size", "tension"]

# Layout of the parameter vector p passed to the compiled functions.
# The drive's entries (P_KDRIVE, P_CDRIVE: its spring and damper; P_ADRIVE: the driving body's
# acceleration, held; P_DRIVE: 1 when the drive states exist) come last; without the drive they
# are 0 and the right-hand side is the same, bit for bit.
P_B1, P_B2, P_B3, P_KLIN, P_M, P_KC, P_MIMP, P_ETA, P_LINEAR, P_FEXT, \
    P_KDRIVE, P_CDRIVE, P_ADRIVE, P_DRIVE = range(14)
N_PARAMS = 14


def parameter_vector(params, impactor_mass_kg: float, material: str, drive=None) -> np.ndarray:
    """Pack a ChainParameters, the impactor mass and the material into p (F_ext = 0); with
    ``drive`` = (k_d [N/m], c_d [N s/m]) the drive is on (a_d = 0 until set)."""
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
    if drive is not None:
        p[P_KDRIVE], p[P_CDRIVE] = drive
        p[P_DRIVE] = 1.0
    return p


@njit(cache=True, inline="always")
def spring_law(p):
    """(c1, c2, c3) of the spring tension F(u) = ((c3 u + c2) u + c1) u [N]: the paper's eq. 2,
    F_L(u) = b3 u^3 + b2 u^2 + b1 u (bistable), or k_lin u (linear control: (k_lin, 0, 0), which
    gives k_lin u to the bit)."""
    if p[P_LINEAR] != 0.0:
        return p[P_KLIN], 0.0, 0.0
    return p[P_B1], p[P_B2], p[P_B3]


@njit(cache=True, inline="always")
def tension(u, c1, c2, c3):
    """The spring law F(u) = ((c3 u + c2) u + c1) u [N] with spring_law's coefficients."""
    return ((c3 * u + c2) * u + c1) * u


@njit(cache=True, inline="always")
def spring_force(u, p):
    """Spring tension [N] at stretch u [m] (spring_law, tension). u may be a number or an
    array."""
    c1, c2, c3 = spring_law(p)
    return tension(u, c1, c2, c3)


@njit(cache=True, inline="always")
def spring_energy(u, p):
    """Spring energy [J], int_0^u F du: b3 u^4/4 + b2 u^3/3 + b1 u^2/2 for eq. 2's F_L (the
    integrand of the paper's eq. 7), or k_lin u^2/2. u may be a number or an array."""
    if p[P_LINEAR] != 0.0:
        return 0.5 * p[P_KLIN] * u * u
    return ((0.25 * p[P_B3] * u + p[P_B2] / 3.0) * u + 0.5 * p[P_B1]) * u * u


@njit(cache=True, inline="always")
def contact_force(d, p):
    """Hertz contact force [N] at overlap d [m], K_c [d]_+^{3/2} (paper eqs. 1 and 3, with
    K_c = |C_1|): pushes the impactor back, never pulls."""
    if d > 0.0:
        return p[P_KC] * d * math.sqrt(d)
    return 0.0


@njit(cache=True, inline="always")
def contact_energy(d, p):
    """Energy stored in the contact [J], int_0^d K_c [s]_+^{3/2} ds = 2/5 K_c [d]_+^{5/2}."""
    if d > 0.0:
        return 0.4 * p[P_KC] * d * d * math.sqrt(d)
    return 0.0


@njit(cache=True, inline="always")
def drive_force(x, p, n):
    """Force of the drive's spring and damper on the impactor [N], positive away from the
    wall: k_d (y_d - y_{N+1}) + c_d (v_d - y'_{N+1}); 0 without the drive."""
    if p[P_DRIVE] == 0.0:
        return 0.0
    nv = velocity_offset(n)
    return (p[P_KDRIVE] * (x[drive_position_index(n)] - x[n])
            + p[P_CDRIVE] * (x[drive_velocity_index(n)] - x[nv + n]))


@njit(cache=True, inline="always")
def drive_force_rate(x, dxdt, p, n):
    """d F_drive / dt [N/s] at state x with derivative dxdt (rhs): k_d (v_d - y'_{N+1}) +
    c_d (a_d - y''_{N+1}), exact on the state (no differencing); 0 without the drive."""
    if p[P_DRIVE] == 0.0:
        return 0.0
    nv = velocity_offset(n)
    return (p[P_KDRIVE] * (x[drive_velocity_index(n)] - x[nv + n])
            + p[P_CDRIVE] * (dxdt[drive_velocity_index(n)] - dxdt[nv + n]))


@njit(cache=True, error_model="numpy")
def rhs_into(x, p, n, out, row):
    """dx/dt for the chain of n layers (the module docstring's equations) into out[row, :].

    The integrator writes its stages k_s straight into the rows of its stage array (no
    array view per stage); ``rhs`` is the same for a 1-D dxdt.

    Written for speed, with the same arithmetic (to the bit) as the plain loop over springs: the
    tensions T_2..T_N go into the acceleration slots in one pass and become the differences
    (T_{n+1} - T_n)/m in place in a second, both over views indexed from 0 (so that no index
    needs numba's negative-index check and LLVM vectorises them; measured 2.2x faster at
    N = 100); the dissipation's sum runs (in its order) only where eta != 0. The error model
    "numpy" spares the divisions numba's zero test (the parameters are checked > 0)."""
    eta = p[P_ETA]
    inv_m = 1.0 / p[P_M]
    c1, c2, c3 = spring_law(p)
    nv = velocity_offset(n)
    o = out[row]
    pos_dot, vel = o[:n + 1], x[nv:nv + n + 1]
    for i in range(n + 1):
        pos_dot[i] = vel[i]
    # spring k (2 <= k <= N) joins layers k-1 and k: stretch y_k - y_{k-1}
    y_hi, y_lo = x[1:n], x[0:n - 1]
    v_hi, v_lo = x[nv + 1:nv + n], x[nv:nv + n - 1]
    acc = o[nv:nv + n]
    t_upper = o[nv + 1:nv + n]  # T_2 .. T_N, then overwritten by the accelerations
    for i in range(n - 1):
        t_upper[i] = tension(y_hi[i] - y_lo[i], c1, c2, c3) + eta * (v_hi[i] - v_lo[i])
    t_first = tension(x[0], c1, c2, c3) + eta * x[nv]  # spring 1 joins the wall and layer 1
    t_last = acc[n - 1]
    acc_first = (acc[1] - t_first) * inv_m  # N >= 2 (ChainParameters)
    for i in range(1, n - 1):
        acc[i] = (acc[i + 1] - acc[i]) * inv_m
    acc[0] = acc_first
    dissipation = 0.0
    if eta != 0.0:
        du = x[nv]
        dissipation = du * du
        for i in range(n - 1):
            du = v_hi[i] - v_lo[i]
            dissipation += du * du
    fc = contact_force(overlap(x, n), p)
    f_outside = p[P_FEXT] + drive_force(x, p, n)  # + 0.0 without the drive: the same bits
    o[nv + n - 1] = (-t_last - fc) * inv_m
    o[nv + n] = (fc + f_outside) / p[P_MIMP]
    o[dissipated_index(n)] = eta * dissipation
    o[work_index(n)] = f_outside * x[nv + n]
    if p[P_DRIVE] != 0.0:  # the driving body: y_d' = v_d, v_d' = a_d
        o[drive_position_index(n)] = x[drive_velocity_index(n)]
        o[drive_velocity_index(n)] = p[P_ADRIVE]


@njit(cache=True)
def rhs(x, p, n, dxdt):
    """dx/dt for the chain of n layers (the module docstring's equations) into dxdt (a
    contiguous 1-D array)."""
    rhs_into(x, p, n, dxdt.reshape((1, dxdt.size)), 0)


@njit(cache=True)
def energy_terms(x, p, n):
    """(kinetic, spring, contact, dissipated, external work) energy [J] of state x.

    The balance kinetic + spring + contact + dissipated - work is constant in time."""
    nv = velocity_offset(n)
    kinetic = 0.5 * p[P_MIMP] * x[nv + n] ** 2
    spring = spring_energy(x[0], p)
    vsum = x[nv] ** 2
    for i in range(1, n):
        spring += spring_energy(x[i] - x[i - 1], p)
        vsum += x[nv + i] ** 2
    kinetic += 0.5 * p[P_M] * vsum
    contact = contact_energy(overlap(x, n), p)
    return kinetic, spring, contact, x[dissipated_index(n)], x[work_index(n)]


@njit(cache=True)
def conserved_energy(x, p, n):
    """E = kinetic + spring + contact + dissipated - external work [J] of state x: the
    energy balance says E stays at its initial value E_0."""
    ek, es, ec, ed, ew = energy_terms(x, p, n)
    return ek + es + ec + ed - ew


@njit(cache=True, inline="always")
def energy_balance_error(e, e0):
    """Relative departure |E - E_0| / E_0 of the energy balance (absolute, in J, if E_0 = 0)."""
    return abs(e - e0) / (e0 if e0 > 0.0 else 1.0)
