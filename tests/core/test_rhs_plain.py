"""equations.rhs_into (written for speed: two passes over views) against the plain loop over
the springs that it replaced, written here in Python floats: the same operations in the same
order, so the same bits (both IEEE double, neither contracts to fused multiply-adds)."""
import numpy as np
import pytest

from bistable_absorber import DAMPED, UNDAMPED
from bistable_absorber import equations as eq
from bistable_absorber.layout import StateLayout


def _plain_rhs(x, p, n, drive):
    """The loop of the module docstring's equations, one spring after the other."""
    def force(u):
        if p[eq.P_LINEAR] != 0.0:
            return p[eq.P_KLIN] * u
        return ((p[eq.P_B3] * u + p[eq.P_B2]) * u + p[eq.P_B1]) * u
    out = np.zeros(x.size)
    eta, inv_m, nv = p[eq.P_ETA], 1.0 / p[eq.P_M], n + 1
    out[:n + 1] = x[nv:nv + n + 1]
    du = x[nv]
    t_prev = force(x[0]) + eta * du
    dissipation = du * du
    for i in range(1, n):
        du = x[nv + i] - x[nv + i - 1]
        t_next = force(x[i] - x[i - 1]) + eta * du
        dissipation += du * du
        out[nv + i - 1] = (t_next - t_prev) * inv_m
        t_prev = t_next
    d = x[n - 1] - x[n]
    fc = p[eq.P_KC] * d * np.sqrt(d) if d > 0.0 else 0.0
    f_outside = p[eq.P_FEXT] + eq.drive_force(x, p, n)
    out[nv + n - 1] = (-t_prev - fc) * inv_m
    out[nv + n] = (fc + f_outside) / p[eq.P_MIMP]
    out[2 * n + 2] = eta * dissipation
    out[2 * n + 3] = f_outside * x[nv + n]
    if drive:
        out[2 * n + 4] = x[2 * n + 5]
        out[2 * n + 5] = p[eq.P_ADRIVE]
    return out


@pytest.mark.parametrize("n", [2, 3, 10, 100])  # N >= 2: ChainParameters
@pytest.mark.parametrize("params,material", [(UNDAMPED, "bistable"), (UNDAMPED, "linear"),
                                             (DAMPED, "bistable"), (DAMPED, "linear")])
@pytest.mark.parametrize("drive", [None, (2e4, 4.0)])
def test_rhs_into_is_the_plain_loop_to_the_bit(n, params, material, drive):
    rng = np.random.default_rng(n)
    lay = StateLayout(n, drive=drive is not None)
    p = eq.parameter_vector(params.with_(n_layers=n), 0.2, material, drive)
    p[eq.P_FEXT] = -1.5
    if drive is not None:
        p[eq.P_ADRIVE] = -9.81
    for _ in range(5):
        x = rng.standard_normal(lay.size) * 1e-3
        x[n + 1:2 * n + 2] *= 3e3                     # velocities ~ m/s
        x[n] = x[n - 1] - abs(x[n])                   # the contact closed
        rows = rng.standard_normal((3, lay.size))     # garbage where the stage goes
        eq.rhs_into(x, p, n, rows, 1)
        np.testing.assert_array_equal(rows[1], _plain_rhs(x, p, n, drive is not None))
