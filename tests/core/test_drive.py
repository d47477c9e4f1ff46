"""The kinematic coupling port in the core (issue 15): the drive states, the drive force, the
energy balance with it, the contact-force running maximum, and the default layout unchanged."""
import numpy as np
import pytest

from bistable_absorber import UNDAMPED, ChainSimulation
from bistable_absorber import equations as eq
from bistable_absorber.contact_peak import ContactPeak
from bistable_absorber.layout import StateLayout

CHAIN = UNDAMPED.with_(n_layers=20)
M, V = 0.05, 1.5 * UNDAMPED.V0_m_per_s
K_D, C_D = 2e4, 4.0


def drive_sim(eta=0.0, **kw):
    sim = ChainSimulation(CHAIN.with_(eta_Ns_per_m=eta), "bistable", M, V, t_stop_s=0.02,
                          track="mid", drive=(K_D, C_D), **kw)
    sim.clip_steps = True
    return sim


def test_default_layout_and_parameters_are_unchanged():
    lay = StateLayout(20)
    assert lay.size == 44 and not lay.drive and lay.drive_position is None
    assert lay == StateLayout(20, drive=False) != StateLayout(20, drive=True)
    d = StateLayout(20, drive=True)
    assert d.size == 46 and (d.drive_position, d.drive_velocity) == (44, 45)
    assert (d.impactor_velocity, d.work) == (lay.impactor_velocity, lay.work)  # appended only
    p = eq.parameter_vector(CHAIN, M, "bistable")
    assert p[eq.P_DRIVE] == p[eq.P_KDRIVE] == p[eq.P_CDRIVE] == p[eq.P_ADRIVE] == 0.0
    sim = ChainSimulation(CHAIN, "bistable", M, V, t_stop_s=0.01)
    assert sim.drive_input is None and "_drive_in" not in sim.get_state()
    with pytest.raises(ValueError, match="has no drive"):
        sim.set_drive(0.0, 0.0, 0.0)


def test_a_zero_drive_force_leaves_the_right_hand_side_bit_for_bit():
    """rhs adds F_ext + 0.0 without the drive: the chain's derivatives are the same bits as
    with a drive whose spring and damper are at rest (F_drive = 0)."""
    rng = np.random.default_rng(1)
    n = CHAIN.n_layers
    p0 = eq.parameter_vector(CHAIN, M, "bistable")
    p0[eq.P_FEXT] = -0.49
    p1 = eq.parameter_vector(CHAIN, M, "bistable", drive=(K_D, C_D))
    p1[eq.P_FEXT] = -0.49
    for _ in range(20):
        x0 = rng.normal(scale=1e-3, size=2 * n + 4)
        x1 = np.concatenate((x0, [x0[n], x0[2 * n + 1]]))  # driving body with the impactor
        f0, f1 = np.empty_like(x0), np.empty_like(x1)
        eq.rhs(x0, p0, n, f0)
        eq.rhs(x1, p1, n, f1)
        assert np.array_equal(f0, f1[: 2 * n + 4])
        assert (f1[2 * n + 4], f1[2 * n + 5]) == (x1[2 * n + 5], 0.0)


def test_drive_states_follow_the_extrapolation_exactly():
    sim = drive_sim()
    t, y, v, a = 0.0, 0.0, -V, -9.81
    for k, h in enumerate((1e-5, 3.7e-5, 2e-4, 1e-6)):
        sim.set_drive(y, v, a)
        assert sim.drive_input == (y, v, a)
        sim.advance_to(t + h)
        assert sim.t == t + h
        lay = sim.layout
        y1, v1 = y + v * h + 0.5 * a * h * h, v + a * h
        assert sim.x[lay.drive_position] == pytest.approx(y1, rel=1e-14, abs=1e-18)
        assert sim.x[lay.drive_velocity] == pytest.approx(v1, rel=1e-14)
        t, y, v, a = t + h, y1 + 1e-5 * k, v1, a * 0.5  # a new input (jumps are allowed)


def test_drive_force_and_its_rate_are_consistent_with_the_trajectory():
    sim = drive_sim()
    sim.set_drive(0.0, -V + 0.3, -9.81)  # a relative speed: the element loads at once
    sim.advance_to(1e-3)
    lay, x = sim.layout, sim.x
    f, df = sim.drive_force()
    assert f == pytest.approx(K_D * (x[lay.drive_position] - x[lay.impactor_position])
                              + C_D * (x[lay.drive_velocity] - x[lay.impactor_velocity]), rel=1e-14)
    h = 2e-7  # the rate against a central difference on the dense output
    sim.clip_steps = False
    sim.advance_to(1e-3 + 2 * h)
    fa, _ = sim.drive_force(sim.state_at(1e-3 + 2 * h))
    fb, _ = sim.drive_force(sim.state_at(1e-3))
    fm, dfm = sim.drive_force(sim.state_at(1e-3 + h))
    assert dfm == pytest.approx((fa - fb) / (2 * h), rel=1e-6)


@pytest.mark.parametrize("eta", [0.0, 0.164])
def test_energy_balance_holds_with_the_drive(eta):
    """E = E_0 + W with W the work of F_ext + F_drive: the drive's work is in the balance.
    The inputs jump at every communication point (as a master would set them)."""
    sim = drive_sim(eta=eta)
    sim.set_external_force(-M * 9.81)
    rng = np.random.default_rng(3)
    t, y, v = 0.0, 0.0, -V
    for k in range(200):
        a = -9.81 + rng.normal(scale=2e3)
        sim.set_drive(y, v, a)
        h = 1e-4
        sim.advance_to(t + h)
        t, y, v = t + h, y + v * h + 0.5 * a * h * h, v + a * h
    e = sim.energies()
    assert e["external_work"] != 0.0 and e["dissipated"] >= 0.0
    assert e["balance_error"] < 1e-9 and sim.energy_error_max < 1e-9


def test_saved_state_holds_the_drive_and_refuses_a_state_without_it():
    sim = drive_sim()
    sim.set_drive(1e-4, -V, -9.81)
    sim.advance_to(2e-4)
    saved = sim.get_state()
    sim.set_drive(0.0, 0.0, 100.0)
    sim.advance_to(4e-4)
    after = sim.x.copy()
    sim.set_state(saved)
    assert sim.drive_input == (1e-4, -V, -9.81)
    sim.set_drive(0.0, 0.0, 100.0)
    sim.advance_to(4e-4)
    assert np.array_equal(sim.x, after)
    plain = ChainSimulation(CHAIN, "bistable", M, V, t_stop_s=0.02, track="mid")
    with pytest.raises(ValueError, match="missing arrays|shape"):
        sim.set_state(plain.get_state())
    with pytest.raises(ValueError, match="drive velocity v_drive"):
        sim.set_drive(0.0, float("nan"), 0.0)
    with pytest.raises(ValueError, match="k_drive"):
        ChainSimulation(CHAIN, "bistable", M, V, drive=(-1.0, 0.0))


def test_contact_peak_is_the_continuous_maximum_and_changes_no_step():
    runs = []
    for track in (False, True):
        sim = drive_sim()
        peak, sampled = ContactPeak(), []
        for k in range(1, 401):
            sim.set_drive(-V * (k - 1) * 1e-5, -V, 0.0)
            sim.advance_to(k * 1e-5, on_step=peak if track else None)
            sampled.append(sim.contact()[1])
        runs.append((sim.x.copy(), sim.stats["n_accepted"], peak, max(sampled)))
    (x0, n0, _, s0), (x1, n1, peak, s1) = runs
    assert np.array_equal(x0, x1) and n0 == n1  # the same steps, bit for bit
    assert s0 > 0 and peak.value >= s1 and peak.value / s1 - 1 < 0.02
    # against the contact force sampled every 1e-8 s (steps clipped there; the drive's inputs
    # unchanged inside a communication step) through the communication step of the peak
    sim = drive_sim()
    k_peak = int(peak.time / 1e-5)
    for k in range(1, k_peak + 2):
        sim.set_drive(-V * (k - 1) * 1e-5, -V, 0.0)
        if k <= k_peak:
            sim.advance_to(k * 1e-5)
    fine = []
    for t in np.linspace(k_peak * 1e-5, (k_peak + 1) * 1e-5, 1001)[1:]:
        sim.advance_to(t)
        fine.append(sim.contact()[1])
    assert peak.value == pytest.approx(max(fine), rel=1e-6)
