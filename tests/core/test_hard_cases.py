"""Numerical stability on the hard cases: each test asserts a physical invariant or agreement.

Measured on this model (see README, "Hard cases"): the energy balance holds to ~1e-10 at the
default tolerance everywhere from M/M0 = 0.01 to 100 and V/V0 = 0.1 to 30; it is the HEAVY
impactor that chatters (M/M0 = 100, V/V0 = 30: ~800 contact changes), a light one bounces
off once.
"""
import numpy as np
import pytest

from bistable_absorber import UNDAMPED, ChainSimulation
from bistable_absorber.scene import run_scene

P = UNDAMPED
M0, V0 = P.M0_kg, P.V0_m_per_s


def _run(params=P, material="bistable", mr=1.0, vr=1.0, rtol=1e-12, t_stop=None):
    return ChainSimulation(params, material, params.M0_kg * mr, params.V0_m_per_s * vr,
                           rtol=rtol, t_stop_s=t_stop, track="all").run()


@pytest.mark.parametrize("material", ["bistable", "linear"])
@pytest.mark.parametrize("mr, vr", [(0.01, 0.1), (0.01, 30.0), (100.0, 0.1), (1.0, 30.0),
                                    (0.1, 10 ** 0.75), (10 ** 0.75, 10 ** 0.75)])
def test_far_beyond_the_sweep_energy_is_conserved_and_no_layer_exceeds_the_input(material, mr, vr):
    sim = _run(material=material, mr=mr, vr=vr)
    ke_i = 0.5 * M0 * mr * (V0 * vr) ** 2
    assert np.all(np.isfinite(sim.x))
    assert sim.energy_error_max < 5e-9
    assert np.all(sim.ke_max[:-1] <= ke_i * (1 + 1e-9))  # no layer ever holds more than came in
    assert sim.ke_max[-1] == pytest.approx(ke_i)  # the impactor's KE is largest at impact


@pytest.mark.slow
@pytest.mark.parametrize("material", ["bistable", "linear"])
def test_heaviest_fastest_corner(material):
    sim = _run(material=material, mr=100.0, vr=30.0)
    assert sim.energy_error_max < 5e-10
    assert np.all(sim.ke_max[:-1] <= 0.5 * M0 * 100 * (30 * V0) ** 2)


def test_heavy_impactor_chatters_many_contact_changes_with_energy_kept():
    sim = _run(mr=100.0, vr=0.1)
    assert sim.stats["contact_changes"] > 50
    assert sim.energy_error_max < 1e-10
    light = _run(mr=0.01, vr=1.0)
    assert light.stats["contact_changes"] <= 3  # a light impactor bounces off and leaves


def test_two_layers_agree_with_the_reference():
    from harness.reference.scipy_reference import simulate_reference
    p = P.with_(n_layers=2)
    for material in ("bistable", "linear"):
        core = _run(params=p, material=material)
        ref = simulate_reference(p.M0_kg, p.V0_m_per_s, material=material, n_layers=2, rtol=1e-12,
                                 layers=(1,))
        assert core.ke_max[0] == pytest.approx(float(ref.ke_max[0]), rel=1e-7)
        assert core.energy_error_max < 1e-10


@pytest.mark.slow
def test_two_thousand_layers():
    p = P.with_(n_layers=2000)
    sim = ChainSimulation(p, "linear", p.M0_kg, p.V0_m_per_s, rtol=1e-9, track="mid").run()
    assert sim.energy_error_max < 1e-5
    coarse = ChainSimulation(p, "linear", p.M0_kg, p.V0_m_per_s, rtol=1e-8, track="mid").run()
    assert coarse.ke_max[999] == pytest.approx(sim.ke_max[999], rel=1e-3)


@pytest.mark.parametrize("material", ["bistable", "linear"])
def test_twenty_transit_times_undamped_drift_stays_bounded(material, record_property):
    sim = _run(material=material, t_stop=20 * P.tau_l_s)
    record_property("energy_drift", sim.energy_error_max)
    assert sim.energy_error_max < 1e-9


def test_contact_a_hundred_times_stiffer_keeps_balance_and_converges():
    p = P.with_(K_c_N_per_m1p5=100 * P.K_c_N_per_m1p5)
    a = run_scene(M0, V0, "linear", rtol=1e-13, params=p)
    b = run_scene(M0, V0, "linear", rtol=1e-14, params=p)
    assert a.energy_error < 1e-11 and b.energy_error < 1e-11
    # measured: 1e-12 / 1e-13 / 1e-14 give 0.0819743 / 0.0819752 / 0.0819751 J (the contact
    # chatters ~70 times; its count still moves with the tolerance)
    assert a.ke_mid_max_J == pytest.approx(b.ke_mid_max_J, rel=5e-5)
    # a stiffer contact is a harder impact: it does not change the energy that came in
    assert b.ke_mid_max_J < 0.5 * M0 * V0 ** 2


@pytest.mark.parametrize("material", ["bistable", "linear"])
def test_loose_tolerance_stays_stable_and_reports_its_error(material):
    """rtol 1e-3 (ode45's default) runs to the end, stays physical, and its energy error says
    it is not to be trusted. Measured: energy error 1e-1 (bistable) / 1.5e-2 (linear); the
    bistable max KE at N/2 is then noise, the linear one 1% off (the paper's ~1% note)."""
    loose = ChainSimulation(P, material, M0, V0, rtol=1e-3, track="all").run()
    tight = run_scene(M0, V0, material, rtol=1e-12)
    assert loose.t == pytest.approx(P.T_s_s)
    assert np.all(np.isfinite(loose.x))
    assert np.all(loose.ke_max[:-1] <= 0.5 * M0 * V0 ** 2)
    assert 1e-3 < loose.energy_error_max < 0.5  # it reports that it is inaccurate
    error = abs(loose.ke_max[loose.mid - 1] - tight.ke_mid_max_J) / tight.ke_mid_max_J
    # An honest meter: where the value is off by more than 1 %, the energy error says so
    # (> 1e-2). Its size does not predict the error's: at this tolerance the bistable max KE
    # is noise (measured 65 % off before the compensated state update, 370 % after, with an
    # energy error of 0.026 both times), the linear one 1 % off.
    assert error < 1e-2 or loose.energy_error_max > 1e-2
