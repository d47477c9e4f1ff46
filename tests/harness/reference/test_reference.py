"""Fast checks of the independent solve_ivp reference (harness/reference/scipy_reference.py).
"""
import math

import numpy as np
import pytest

from harness.reference.scipy_reference import _Chain, reference_ke_ratio, simulate_reference

M_KG = 0.011                    # layer mass
B1 = 2.257e4
K_C = 8.51e8
M0, V0 = 0.18778985, 3.5900709  # nominal impact condition (docs/model.md)


def test_zero_velocity_stays_at_rest():
    r = simulate_reference(M0, 0.0, n_layers=10, rtol=1e-8, layers=(1, 5, 10),
                           t_eval=np.linspace(0.0, 1e-3, 5))
    assert np.all(r.ke_max == 0.0)
    assert r.energy_error == 0.0
    assert np.all(r.y == 0.0)
    out = reference_ke_ratio(M0, 0.0, n_layers=10, rtol=1e-8, eta=0.164)
    assert out["ke_mid_max_linear"] == 0.0 and out["ke_mid_max_bistable"] == 0.0
    assert out["energy_error"] == 0.0


@pytest.mark.parametrize("material", ["bistable", "linear"])
def test_undamped_energy_conserved(material):
    # measured at N = 20 with the default split at contact changes: 5.3e-10 (bistable) and
    # 8.8e-10 (linear) at rtol 1e-10; 3.4e-11 and 1.6e-11 at rtol 1e-12
    r = simulate_reference(M0 / 5, V0, material=material, n_layers=20, rtol=1e-10)
    assert r.split_at_contact and r.contact_changes >= 5
    assert 0.0 < r.energy_error < 1e-8
    r12 = simulate_reference(M0 / 5, V0, material=material, n_layers=20, rtol=1e-12)
    assert r12.energy_error < 3e-10


@pytest.mark.parametrize("material", ["bistable", "linear"])
def test_split_at_contact_beats_straddling_steps(material):
    # Steps across the contact kink are what limit the unsplit run: at rtol 1e-10, N = 20 its
    # energy error was measured at 2.0e-8 (bistable) / 6.9e-8 (linear), 38x / 78x the split
    # run's. The split and unsplit runs agree on the max KE (measured: 2e-8 / 7e-9 relative).
    kw = dict(material=material, n_layers=20, rtol=1e-10)
    split = simulate_reference(M0 / 5, V0, **kw)
    whole = simulate_reference(M0 / 5, V0, split_at_contact=False, **kw)
    assert whole.contact_changes == 0 and not whole.split_at_contact
    assert whole.energy_error > 10 * split.energy_error
    assert split.ke_max[0] == pytest.approx(whole.ke_max[0], rel=1e-6)


def test_damped_energy_balance_closes():
    r = simulate_reference(M0 / 5, V0, eta=0.164, n_layers=20, rtol=1e-10,
                           t_eval=[0.0, 1.2 * 20 * math.sqrt(M_KG / B1)])
    assert r.y.shape == (2 * 20 + 3, 2)
    dissipated = r.y[-1, -1]
    assert dissipated > 0.1 * 0.5 * (M0 / 5) * V0**2    # the dashpots do take energy
    assert r.energy_error < 1e-6


@pytest.mark.parametrize("split, redo", [(True, True), (True, False), (False, True)])
def test_two_body_hertz_collision(split, redo):
    # Chain springs almost absent (k_lin = 1e-3 N/m): the first contact is a free Hertz
    # collision of M onto layer N (mass m). Closed forms: max overlap
    # d_max = (5 mu V^2 / (4 K_c))^(2/5), mu = M m / (M + m), and elastic rebound
    # v_N = -2 M V / (M + m). Tests the contact law and both contact equations.
    M, V, N = 2 * M_KG, 1.0, 3
    t = np.linspace(0.0, 3e-4, 30001)
    r = simulate_reference(M, V, material="linear", k_lin=1e-3, n_layers=N, duration=3e-4,
                           layers=(N,), rtol=1e-11, t_eval=t, split_at_contact=split,
                           redo_crossing_step=redo)
    # one contact phase and then free flight: exactly one change (the opening) when split;
    # the output times come back once each, across the phase boundary
    assert r.contact_changes == (1 if split else 0)
    assert np.array_equal(r.t, t) and r.y.shape == (2 * N + 2, t.size)
    mu = M * M_KG / (M + M_KG)
    d_max = (5 * mu * V**2 / (4 * K_C)) ** 0.4
    d = r.y[N - 1] - r.y[N]
    assert d.max() == pytest.approx(d_max, rel=1e-6)
    v_after = 2 * M * V / (M + M_KG)
    assert r.ke_max[0] == pytest.approx(0.5 * M_KG * v_after**2, rel=1e-6)
    assert r.y[2 * N + 1, -1] == pytest.approx(-(M - M_KG) * V / (M + M_KG), rel=1e-6)


def test_linear_chain_matches_fixed_free_normal_modes():
    # A light impactor bounces off; afterwards layers 1..N are a free linear chain fixed at
    # the wall, m y'' = -k L y, whose normal modes are known in closed form:
    # phi_j(n) = sin((2j-1) pi n / (2N+1)), omega_j = 2 sqrt(k/m) sin((2j-1) pi / (2(2N+1))).
    # Propagate the state at t1 with them and compare with the integrator at t2.
    N, M, V = 8, 0.3 * M_KG, 0.5
    k = 1.77 * B1
    T = 1.2 * N * math.sqrt(M_KG / B1)
    t = np.linspace(0.0, T, 401)
    r = simulate_reference(M, V, material="linear", n_layers=N, rtol=1e-11, t_eval=t)
    d = r.y[N - 1] - r.y[N]
    i1 = 100
    assert np.all(d[i1:] < 0.0)                       # no contact after t1
    j = np.arange(1, N + 1)
    n = np.arange(1, N + 1)
    phi = np.sin(np.outer(n, 2 * j - 1) * math.pi / (2 * N + 1))
    phi /= np.linalg.norm(phi, axis=0)                # orthonormal columns
    omega = 2 * math.sqrt(k / M_KG) * np.sin((2 * j - 1) * math.pi / (2 * (2 * N + 1)))
    q1, p1 = phi.T @ r.y[:N, i1], phi.T @ r.y[N + 1:2 * N + 1, i1]
    scale = np.abs(r.y[:N]).max()
    for i2 in (150, 250, 400):
        dt = t[i2] - t[i1]
        q2 = q1 * np.cos(omega * dt) + p1 / omega * np.sin(omega * dt)
        assert np.max(np.abs(phi @ q2 - r.y[:N, i2])) < 1e-7 * scale
    # and the impactor coasts
    assert np.allclose(r.y[2 * N + 1, i1:], r.y[2 * N + 1, i1], rtol=1e-12)


def test_event_max_equals_fine_grid_max():
    N = 20
    T = 1.2 * N * math.sqrt(M_KG / B1)
    t = np.linspace(0.0, T, 200001)
    layers = (1, 10, 20)
    r = simulate_reference(M0 / 5, V0, n_layers=N, rtol=1e-9, layers=layers, t_eval=t)
    for k, n in enumerate(layers):
        v = np.abs(r.y[N + n, :])                    # velocity of layer n (1-based)
        grid_ke = 0.5 * M_KG * v.max()**2
        assert grid_ke <= r.ke_max[k] * (1 + 1e-12)  # the event max is never below the grid
        assert grid_ke == pytest.approx(r.ke_max[k], rel=1e-6)
        assert r.t_at_max[k] == pytest.approx(t[np.argmax(v)], abs=2 * (t[1] - t[0]))


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    for eta in (0.0, 0.164):
        c = _Chain(6, M_KG, 0.05, K_C, eta, B1, 1.187e7, 1.524e9)
        z = rng.normal(size=c.size) * 1e-3
        z[6] = z[5] - 2e-4                          # contact closed
        J = c.jac(0.0, z).toarray()
        h = 1e-9
        fd = np.column_stack([(c.rhs(0.0, z + h * e) - c.rhs(0.0, z - h * e)) / (2 * h)
                              for e in np.eye(c.size)])
        assert np.max(np.abs(J - fd)) < 1e-8 * np.max(np.abs(J))


@pytest.mark.parametrize("method", ["Radau", "BDF", "LSODA", "RK45"])
def test_other_methods_agree(method):
    kw = dict(n_layers=10, rtol=1e-8, eta=0.05)
    ref = simulate_reference(0.3 * M_KG, 0.5, method="DOP853", **kw)
    r = simulate_reference(0.3 * M_KG, 0.5, method=method, **kw)
    assert r.method == method
    assert r.ke_max[0] == pytest.approx(ref.ke_max[0], rel=1e-4)


@pytest.mark.parametrize("kw, name", [
    (dict(mass=0.0), "mass"), (dict(mass=-1.0), "mass"), (dict(mass=math.nan), "mass"),
    (dict(velocity=-1.0), "velocity"), (dict(velocity=math.inf), "velocity"),
    (dict(n_layers=1), "n_layers"), (dict(n_layers=2.5), "n_layers"),
    (dict(rtol=0.0), "rtol"), (dict(rtol=1.0), "rtol"), (dict(rtol=math.nan), "rtol"),
    (dict(material="steel"), "material"), (dict(method="Euler"), "method"),
    (dict(eta=-0.1), "eta"), (dict(layers=(0,)), "layers"), (dict(layers=(11,)), "layers"),
])
def test_bad_input_raises(kw, name):
    args = dict(mass=M0, velocity=V0, n_layers=10)
    args.update(kw)
    mass, velocity = args.pop("mass"), args.pop("velocity")
    with pytest.raises(ValueError, match=name):
        simulate_reference(mass, velocity, **args)
