"""The state layout (one owner of every index), the one owner of the force laws, and the
simulation's read-only accessors."""
import math

import numpy as np
import pytest

from bistable_absorber import UNDAMPED, ChainSimulation
from bistable_absorber import equations as eq
from bistable_absorber import layout as lay_mod
from bistable_absorber.layout import StateLayout

M0, V0 = UNDAMPED.M0_kg, UNDAMPED.V0_m_per_s


@pytest.mark.parametrize("n", [2, 3, 100])
def test_layout_slices_tile_the_state_vector(n):
    lay = StateLayout(n)
    assert lay.size == 2 * n + 4 == eq.state_size(n)
    assert lay.n_bodies == n + 1 and lay.impactor == n and lay.top_layer == n - 1
    idx = np.arange(lay.size)
    assert list(idx[lay.positions]) == list(range(0, n + 1))
    assert list(idx[lay.velocities]) == list(range(n + 1, 2 * n + 2))
    assert list(idx[lay.layer_positions]) == list(range(0, n))
    assert list(idx[lay.layer_velocities]) == list(range(n + 1, 2 * n + 1))
    assert (lay.impactor_position, lay.impactor_velocity) == (n, 2 * n + 1)
    assert (lay.dissipated, lay.work) == (2 * n + 2, 2 * n + 3)
    assert list(idx[lay.energy_states]) == [2 * n + 2, 2 * n + 3]
    covered = np.concatenate([idx[lay.positions], idx[lay.velocities], idx[lay.energy_states]])
    assert sorted(covered) == list(idx)  # every component exactly once
    assert [lay.velocity_index(b) for b in range(lay.n_bodies)] == list(idx[lay.velocities])
    assert [lay.position_index(b) for b in range(lay.n_bodies)] == list(idx[lay.positions])


def test_compiled_index_helpers_agree_with_the_layout():
    n = 7
    lay = StateLayout(n)
    assert lay_mod.state_size(n) == lay.size
    assert lay_mod.velocity_offset(n) == lay.velocity_index(0)
    assert lay_mod.impactor_body(n) == lay.impactor
    assert lay_mod.top_layer_body(n) == lay.top_layer
    assert lay_mod.dissipated_index(n) == lay.dissipated
    assert lay_mod.work_index(n) == lay.work
    x = np.arange(lay.size, dtype=float) ** 2
    assert lay_mod.overlap(x, n) == lay.overlap(x) == x[n - 1] - x[n]


def test_layout_is_read_only_and_checks_bodies():
    lay = StateLayout(4)
    with pytest.raises(AttributeError):
        lay.size = 3
    with pytest.raises(ValueError, match="body 5"):
        lay.velocity_index(5)
    assert lay == StateLayout(4) and hash(lay) == hash(StateLayout(4)) and lay != StateLayout(5)


def test_layout_masses_state_and_derived_quantities():
    lay = StateLayout(3)
    m = lay.masses(0.011, 0.5)
    assert list(m) == [0.011, 0.011, 0.011, 0.5]
    x = lay.impact_state(2.0)
    assert x[lay.impactor_velocity] == -2.0 and np.count_nonzero(x) == 1
    np.testing.assert_array_equal(lay.kinetic_energies(x, m), [0.0, 0.0, 0.0, 1.0])
    x[lay.layer_positions] = [1.0, 3.0, 6.0]
    np.testing.assert_array_equal(lay.strains(x, 0.5), [2.0, 4.0, 6.0])
    many = np.stack([x, 2 * x])  # states along the last axis
    assert lay.strains(many, 0.5).shape == (2, 3)
    assert lay.kinetic_energies(many, m).shape == (2, 4)


def test_simulation_accessors_expose_what_outside_code_reads():
    sim = ChainSimulation(UNDAMPED.with_(n_layers=6), "bistable", 0.05, V0, rtol=1e-9, track="mid")
    assert sim.layout == StateLayout(6)
    np.testing.assert_array_equal(sim.masses, sim.layout.masses(UNDAMPED.m_kg, 0.05))
    sim.masses[0] = 1.0  # a copy: the simulation's own masses do not change
    assert sim.masses[0] == UNDAMPED.m_kg
    p = sim.parameter_vector
    assert p[eq.P_MIMP] == 0.05 and p[eq.P_LINEAR] == 0.0
    assert sim.tracked_bodies == range(sim.mid_body, sim.mid_body + 1) and sim.mid_body == 2
    assert sim.time == sim.t == 0.0 and sim.last_step_size == 0.0 and sim.next_step_size > 0
    assert sim.initial_energy == pytest.approx(0.5 * 0.05 * V0 ** 2, rel=1e-15)
    sim.advance_to(2e-4)
    assert 0 < sim.t_old < sim.t and sim.last_step_size == pytest.approx(sim.t - sim.t_old)
    np.testing.assert_array_equal(sim.kinetic_energies(), 0.5 * sim.masses * sim.x[sim.layout.velocities] ** 2)
    d, fc = sim.contact()
    assert d == sim.x[5] - sim.x[6]
    assert fc == (UNDAMPED.K_c_N_per_m1p5 * d * math.sqrt(d) if d > 0 else 0.0)
    sim.set_external_force(-3.0)
    assert sim.external_force == -3.0


@pytest.mark.parametrize("material", ["bistable", "linear"])
def test_parameters_spring_law_is_the_compiled_one(material):
    p = UNDAMPED
    pv = eq.parameter_vector(p, 0.0, material)
    u = np.linspace(-6e-3, 2e-3, 41)
    np.testing.assert_array_equal(p.spring_force(u, material), eq.spring_force(u, pv))
    np.testing.assert_array_equal(p.spring_energy(u, material), eq.spring_energy(u, pv))
    assert p.spring_force(-2e-3, material) == eq.spring_force(-2e-3, pv)
    if material == "bistable":  # the paper's eq. 2 and its integral
        b1, b2, b3 = p.b1_N_per_m, p.b2_N_per_m2, p.b3_N_per_m3
        np.testing.assert_allclose(p.spring_force(u), b3 * u ** 3 + b2 * u ** 2 + b1 * u, rtol=1e-12)
        np.testing.assert_allclose(p.spring_energy(u), b3 * u ** 4 / 4 + b2 * u ** 3 / 3 + b1 * u ** 2 / 2,
                                   rtol=1e-12)
    else:
        np.testing.assert_array_equal(p.spring_force(u, "linear"), p.k_lin_N_per_m * u)


def test_contact_law_pushes_and_never_pulls():
    p = UNDAMPED
    assert p.contact_force(-1e-5) == 0.0 and p.contact_force(0.0) == 0.0
    assert p.contact_force(1e-5) == pytest.approx(p.K_c_N_per_m1p5 * 1e-5 ** 1.5, rel=1e-14)
    pv = eq.parameter_vector(p, 0.0, "bistable")
    assert eq.contact_energy(1e-5, pv) == pytest.approx(0.4 * p.K_c_N_per_m1p5 * 1e-5 ** 2.5, rel=1e-14)
    assert eq.contact_energy(-1e-5, pv) == 0.0
