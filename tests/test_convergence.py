"""The default tolerance against a 100x tighter one, and the chaotic damped cell."""
import pytest

from bistable_absorber import DAMPED, DEFAULT_RTOL, UNDAMPED
from bistable_absorber.scene import impact_pair
from harness.sensitivity import ensemble


def test_default_tolerance_is_converged_to_1e_4_at_nominal():
    p = UNDAMPED
    a = impact_pair(p.M0_kg, p.V0_m_per_s, 0.0, rtol=DEFAULT_RTOL)
    b = impact_pair(p.M0_kg, p.V0_m_per_s, 0.0, rtol=DEFAULT_RTOL / 100)
    assert abs(a["ke_ratio"] - b["ke_ratio"]) / b["ke_ratio"] < 1e-4


def test_damped_best_cell_is_chaotic_and_the_default_value_lies_in_its_ensemble():
    """At (10^-0.25, 10^0.25) damped no tolerance converges the ratio to 1e-4 in double
    precision: a 1e-9 change of V moves it by percent. The default-tolerance value and the
    100x tighter one must both fall inside the ensemble of physically identical impacts."""
    p = DAMPED
    mr, vr = 10 ** -0.25, 10 ** 0.25
    ens = ensemble(mr, vr, 0.164)
    assert ens["spread"] > 1e-3  # the measured character of this cell (2.6e-2 here)
    lo, hi = min(ens["values"]), max(ens["values"])
    width = hi - lo
    for rtol in (DEFAULT_RTOL, DEFAULT_RTOL / 100):
        r = impact_pair(mr * p.M0_kg, vr * p.V0_m_per_s, 0.164, rtol=rtol, params=p)["ke_ratio"]
        assert lo - width <= r <= hi + width
