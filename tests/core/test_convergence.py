"""The default tolerance against a 100x tighter one, and the chaotic damped cell."""

from bistable_absorber import DAMPED, DEFAULT_RTOL, UNDAMPED
from bistable_absorber.scene import impact_pair
from harness.results.sensitivity import ensemble


def test_default_tolerance_is_converged_to_1e_4_at_nominal():
    p = UNDAMPED
    a = impact_pair(p.M0_kg, p.V0_m_per_s, 0.0, rtol=DEFAULT_RTOL)
    b = impact_pair(p.M0_kg, p.V0_m_per_s, 0.0, rtol=DEFAULT_RTOL / 100)
    assert abs(a["ke_ratio"] - b["ke_ratio"]) / b["ke_ratio"] < 1e-4


def test_damped_best_cell_converges_on_the_ladder_and_its_spread_shrinks():
    """Fig. 5b (10^-0.25, 10^0.25, damped) was once called chaotic: its 1e-9 ensemble spread at
    rtol 1e-12 (4.7e-2) was read as physics. It is integration error: the spread falls >2x per
    decade, and the value converges to 1e-3 by rtol 1e-15 (measured 33.695 at 1e-14, 33.7105
    at 1e-15; sweeps: harness/certify.py climbs there by itself)."""
    mr, vr = 10 ** -0.25, 10 ** 0.25
    loose = ensemble(mr, vr, 0.164, rtol=1e-12)["spread"]
    tight = ensemble(mr, vr, 0.164, rtol=1e-14)["spread"]
    assert loose > 4 * tight                      # two decades: shrinks, not tolerance-independent
    p = DAMPED
    r14, r15 = (impact_pair(mr * p.M0_kg, vr * p.V0_m_per_s, rtol=r, params=p)["ke_ratio"]
                for r in (1e-14, 1e-15))
    assert abs(r15 - r14) / r15 < 1e-3
    assert abs(r15 - 33.71) / 33.71 < 2e-3       # not the 33.51 that rtol 1e-13 gave
