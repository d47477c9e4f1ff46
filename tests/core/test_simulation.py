"""The compiled chain integrator: invariants, closed forms and state handling."""
import math

import numpy as np
import pytest

from bistable_absorber import DAMPED, UNDAMPED, ChainSimulation, IntegrationError
from bistable_absorber.equations import rhs

M0, V0 = UNDAMPED.M0_kg, UNDAMPED.V0_m_per_s


def test_impact_at_zero_velocity_stays_at_rest():
    sim = ChainSimulation(UNDAMPED, "bistable", M0, 0.0).run()
    assert sim.t == pytest.approx(UNDAMPED.T_s_s)
    assert np.all(sim.x == 0.0)
    assert np.all(sim.ke_max == 0.0)
    assert sim.energy_error_max == 0.0


@pytest.mark.parametrize("material", ["bistable", "linear"])
def test_undamped_energy_balance_at_default_tolerance(material):
    sim = ChainSimulation(UNDAMPED, material, M0, V0).run()
    assert sim.energy_error_max < 1e-10
    e = sim.energies()
    assert e["dissipated"] == 0.0
    assert e["balance_error"] < 1e-10


def test_damped_balance_closes_with_dissipated_energy():
    sim = ChainSimulation(DAMPED, "bistable", M0, V0).run()
    e = sim.energies()
    assert e["dissipated"] > 0.01 * e["initial"]  # damping really acts
    assert sim.energy_error_max < 1e-10


def _fixed_free_mode(n, j):
    """Mode j of a fixed-free chain of n equal springs: shape and eigenvalue of the stiffness/k."""
    idx = np.arange(1, n + 1)
    shape = np.sin((2 * j - 1) * math.pi * idx / (2 * n + 1))
    lam = 4 * math.sin((2 * j - 1) * math.pi / (2 * (2 * n + 1))) ** 2
    return shape, lam


@pytest.mark.parametrize("eta", [0.0, 0.164])
def test_linear_chain_normal_mode_matches_closed_form(eta):
    """A linear chain started in mode j oscillates as A e^{-s t} cos(w_d t) (impactor far away)."""
    n, j, amp = 20, 3, 1e-4
    params = UNDAMPED.with_(n_layers=n, eta_Ns_per_m=eta)
    k, m = params.k_lin_N_per_m, params.m_kg
    shape, lam = _fixed_free_mode(n, j)
    w2 = k * lam / m
    s = eta * lam / (2 * m)
    wd = math.sqrt(w2 - s * s)
    period = 2 * math.pi / wd
    t_end = 5 * period
    sim = ChainSimulation(params, "linear", 1.0, 0.0, rtol=1e-12, t_stop_s=t_end, track="none")
    lay = sim.layout
    x0 = np.zeros(lay.size)
    x0[lay.layer_positions] = amp * shape
    # initial velocity so that y = A e^{-s t} cos(wd t) exactly: y'(0) = -s A
    x0[lay.layer_velocities] = -s * amp * shape
    x0[lay.impactor_position] = 1.0  # impactor 1 m away: the contact never closes
    sim.reset(x0)
    times = np.linspace(0, t_end, 41)
    sim.request_outputs(times)
    sim.run()
    _, y = sim.outputs
    expected = amp * np.exp(-s * times)[:, None] * np.cos(wd * times)[:, None] * shape[None, :]
    assert np.max(np.abs(y[:, lay.layer_positions] - expected)) < 1e-8 * amp


def test_rhs_matches_hand_computed_forces_for_three_layers():
    p = UNDAMPED.with_(n_layers=3, eta_Ns_per_m=0.2)
    sim = ChainSimulation(p, "bistable", 0.5, 1.0, track="none")
    y = np.array([-1e-3, -2.5e-3, -2.0e-3, -2.1e-3])  # impactor overlaps layer 3 by 0.1 mm
    v = np.array([0.1, -0.2, 0.3, -1.0])
    x = np.concatenate([y, v, [0.0, 0.0]])
    out = np.empty_like(x)
    rhs(x, sim.parameter_vector, 3, out)
    F = p.spring_force
    u = np.diff(np.concatenate([[0.0], y[:3]]))
    du = np.diff(np.concatenate([[0.0], v[:3]]))
    T = F(u) + 0.2 * du
    fc = p.K_c_N_per_m1p5 * (1e-4) ** 1.5
    acc = np.array([T[1] - T[0], T[2] - T[1], -T[2] - fc]) / p.m_kg
    lay = sim.layout
    np.testing.assert_allclose(out[lay.positions], v, rtol=0, atol=0)
    np.testing.assert_allclose(out[lay.layer_velocities], acc, rtol=1e-13)
    assert out[lay.impactor_velocity] == pytest.approx(fc / 0.5, rel=1e-13)
    assert out[lay.dissipated] == pytest.approx(0.2 * np.sum(du ** 2), rel=1e-13)


def test_contact_cannot_pull():
    p = UNDAMPED.with_(n_layers=3)
    sim = ChainSimulation(p, "bistable", 0.5, 1.0, track="none")
    lay = sim.layout
    x = np.zeros(lay.size)
    x[lay.impactor_position] = 1e-4  # impactor ahead of layer 3: a gap, no force
    out = np.empty_like(x)
    rhs(x, sim.parameter_vector, 3, out)
    assert out[lay.impactor_velocity] == 0.0 and out[lay.velocity_index(lay.top_layer)] == 0.0
    assert sim.contact(x) == (-1e-4, 0.0)


def test_results_do_not_depend_on_how_often_they_are_asked_for():
    a = ChainSimulation(UNDAMPED, "bistable", M0, V0, rtol=1e-9)
    a.run()
    b = ChainSimulation(UNDAMPED, "bistable", M0, V0, rtol=1e-9)
    for t in np.linspace(0, UNDAMPED.T_s_s, 997)[1:]:
        b.advance_to(t)
        b.state_at(t)
        b.ke_max_until(t, b.mid - 1)
    assert np.array_equal(a.x, b.x)
    assert np.array_equal(a.ke_max, b.ke_max)


def test_running_max_until_a_time_inside_a_step_is_the_max_so_far():
    sim = ChainSimulation(UNDAMPED, "bistable", M0, V0, rtol=1e-10)
    mid = sim.mid - 1
    sim.advance_to(0.5 * UNDAMPED.T_s_s)
    t_q = 0.5 * (sim.t_old + sim.t)  # halfway through the last step
    ke_q, t_at = sim.ke_max_until(t_q, mid)
    assert t_at <= t_q
    assert sim.ke_max_prev[mid] <= ke_q <= sim.ke_max[mid]


def test_peak_between_steps_beats_step_ends_and_matches_a_fine_grid():
    """The tracked max is found between steps: compare with a dense evaluation on a fine grid."""
    rtol = 1e-11
    sim = ChainSimulation(UNDAMPED, "linear", M0, V0, rtol=rtol, track="mid")
    mid = sim.mid - 1
    t_peak = ChainSimulation(UNDAMPED, "linear", M0, V0, rtol=rtol, track="mid").run().t_at_max[mid]
    grid = np.linspace(t_peak - 2e-4, t_peak + 2e-4, 4001)
    sim.request_outputs(grid)
    sim.run()
    _, y = sim.outputs
    ke_grid = 0.5 * UNDAMPED.m_kg * y[:, sim.layout.velocity_index(mid)] ** 2
    assert sim.ke_max[mid] >= ke_grid.max() * (1 - 1e-12)
    assert sim.ke_max[mid] == pytest.approx(ke_grid.max(), rel=1e-6)


def test_state_round_trip_reproduces_the_run_exactly():
    sim = ChainSimulation(UNDAMPED, "bistable", M0, V0, rtol=1e-9)
    sim.advance_to(0.3 * UNDAMPED.T_s_s)
    saved = sim.get_state()
    sim.run()
    first = (sim.x.copy(), sim.ke_max.copy(), sim.energy_error_max)
    sim.set_state(saved)
    sim.run()
    assert np.array_equal(first[0], sim.x)
    assert np.array_equal(first[1], sim.ke_max)
    assert first[2] == sim.energy_error_max


@pytest.mark.parametrize("kwargs, match", [
    (dict(impactor_mass_kg=0.0), "mass"), (dict(impactor_mass_kg=float("nan")), "mass"),
    (dict(impact_velocity_m_per_s=-1.0), "velocity"), (dict(rtol=0.0), "rtol"),
    (dict(rtol=1.5), "rtol"), (dict(material="steel"), "material"),
])
def test_bad_input_names_the_value(kwargs, match):
    args = dict(params=UNDAMPED, material="bistable", impactor_mass_kg=M0,
                impact_velocity_m_per_s=V0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        ChainSimulation(**args)


def test_step_budget_exhaustion_is_an_error_not_a_hang():
    sim = ChainSimulation(UNDAMPED, "bistable", M0, V0, max_steps=50)
    with pytest.raises(IntegrationError, match="max_steps"):
        sim.run()


def test_clipped_steps_at_many_communication_points_neither_hang_nor_drift():
    """Steps that end at every communication point (the F_ext port) keep a sane step size:
    a step-size suggestion taken from the unclipped step used to grow 10x per step to inf."""
    p = UNDAMPED.with_(n_layers=10)
    free = ChainSimulation(p, "bistable", 0.05, V0, rtol=1e-10).run()
    clipped = ChainSimulation(p, "bistable", 0.05, V0, rtol=1e-10, max_steps=200_000)
    clipped.clip_steps = True
    n_comm = 2000
    for k in range(1, n_comm + 1):
        clipped.advance_to(p.T_s_s * k / n_comm)
    assert clipped.t == pytest.approx(p.T_s_s)
    assert math.isfinite(clipped.next_step_size)
    assert clipped.ke_max[4] == pytest.approx(free.ke_max[4], rel=1e-7)
    assert clipped.energy_error_max < 1e-8


def test_impact_pair_keeps_the_damping_of_its_parameters():
    # a damped parameter set gives the damped ratio unless eta is given explicitly (the old
    # default eta_Ns_per_m=0.0 silently overrode params)
    from bistable_absorber import DAMPED, UNDAMPED
    from bistable_absorber.scene import impact_pair
    M, V = UNDAMPED.M0_kg * 0.1, UNDAMPED.V0_m_per_s * 0.1
    damped = impact_pair(M, V, rtol=1e-8, params=DAMPED)
    explicit = impact_pair(M, V, eta_Ns_per_m=0.164, rtol=1e-8)
    undamped = impact_pair(M, V, rtol=1e-8, params=UNDAMPED)
    assert damped["eta"] == 0.164 and damped["ke_ratio"] == explicit["ke_ratio"]
    assert abs(damped["ke_ratio"] - undamped["ke_ratio"]) > 1e-3 * abs(undamped["ke_ratio"])
