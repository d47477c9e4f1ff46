"""Derived nominal quantities against docs/model.md's values, and parameter validation."""
import math

import pytest

from bistable_absorber import ChainParameters, UNDAMPED


def rel(a, b):
    return abs(a - b) / abs(b)


@pytest.mark.parametrize("name, expected", [
    ("u0_m", -1.2531515e-3), ("u2_m", -4.4912697e-3), ("V0_m_per_s", 3.5900709),
    ("PE_J", 1.2101750), ("M0_kg", 0.18778985),
])
def test_derived_nominal_values_match_model_md_to_7_digits(name, expected):
    assert rel(getattr(UNDAMPED, name), expected) < 5e-8


def test_rounded_eps_variant_matches_model_md():
    p = UNDAMPED.with_(eps_variant="paper")
    assert rel(p.V0_m_per_s, 3.7243) < 5e-5
    assert rel(p.M0_kg, 0.17487) < 5e-5


def test_u0_is_where_stiffness_vanishes_and_u2_where_force_vanishes():
    p = UNDAMPED
    k = 3 * p.b3_N_per_m3 * p.u0_m ** 2 + 2 * p.b2_N_per_m2 * p.u0_m + p.b1_N_per_m
    assert abs(k) < 1e-9 * p.b1_N_per_m
    assert abs(p.spring_force(p.u2_m)) < 1e-9 * p.b1_N_per_m * abs(p.u2_m)
    # u2 is a stable point (positive stiffness) and beyond the snap
    assert p.u2_m < p.u0_m < 0


def test_roots_follow_the_spring_law_of_each_chain_not_a_cached_one():
    """u0, u2 come from a per-process cache of polynomial roots (parameters._real_roots):
    chains with other coefficients, built after the paper's, get their own roots."""
    for b2 in (UNDAMPED.b2_N_per_m2, 1.02 * UNDAMPED.b2_N_per_m2, 1.1 * UNDAMPED.b2_N_per_m2):
        p = UNDAMPED.with_(b2_N_per_m2=b2)
        k = 3 * p.b3_N_per_m3 * p.u0_m ** 2 + 2 * p.b2_N_per_m2 * p.u0_m + p.b1_N_per_m
        assert abs(k) < 1e-9 * p.b1_N_per_m
        assert abs(p.spring_force(p.u2_m)) < 1e-9 * p.b1_N_per_m * abs(p.u2_m)
    assert UNDAMPED.with_(b2_N_per_m2=1.02 * UNDAMPED.b2_N_per_m2).u2_m != UNDAMPED.u2_m


def test_a_spring_law_that_is_not_bistable_is_named():
    p = UNDAMPED.with_(b2_N_per_m2=0.5 * UNDAMPED.b2_N_per_m2)
    with pytest.raises(ValueError, match=r"b1, b2, b3 = 22570.0, 5935000.0, .*not bistable"):
        p.u0_m


def test_the_papers_law_has_its_second_stable_point_within_full_compression():
    """eps2 = -0.449 (docs/model.md): both readings simulate the fitted polynomial, so both
    check the same point (the mass-ratio reading's rounded eps2 = -0.46 only sets V0, M0)."""
    from bistable_absorber.parameters import READINGS
    for chain in READINGS.values():
        chain.check_spring_law()
        assert chain.second_stable_strain() == UNDAMPED.eps2
    assert rel(UNDAMPED.second_stable_strain(), -0.44912697) < 5e-8
    UNDAMPED.with_(b2_N_per_m2=1.74e7).check_spring_law()  # strain -0.9925: still within


@pytest.mark.parametrize("changes, strain", [
    (dict(b3_N_per_m3=1e-17), "-1.19e+26"),  # the law: it passed, the run failed later
    (dict(b3_N_per_m3=1e-17, eps_variant="paper"), "-1.19e+26"),
    (dict(b2_N_per_m2=1.75e7), "-1 "),  # F_L(-a) = 0: the stable point at full compression
    (dict(a_m=0.004), "-1.12"),  # the paper's law in a cell too short for it
])
def test_a_law_whose_second_stable_point_is_at_or_beyond_full_compression_is_refused(
        changes, strain):
    p = UNDAMPED.with_(**changes)  # valid value by value: refused as a law
    with pytest.raises(ValueError) as err:
        p.check_spring_law()
    message = str(err.value)
    for words in (f"second stable point lies at strain {strain}", "full compression, |strain| < 1",
                  "lower b2 or raise b3", "b1, b2, b3 = 22570.0"):
        assert words in message, message


def test_times_and_speeds():
    p = UNDAMPED
    assert rel(p.c0_m_per_s, 0.010 * math.sqrt(2.257e4 / 0.011)) < 1e-15
    assert rel(p.tau_l_s, 100 * math.sqrt(0.011 / 2.257e4)) < 1e-15
    assert rel(p.T_s_s, 0.0838) < 1e-3  # docs/model.md quotes 0.0838 s
    assert rel(p.k_lin_N_per_m, 1.77 * 2.257e4) < 1e-15
    assert rel(p.M0_kg / p.m_kg, 17.07) < 1e-3


@pytest.mark.parametrize("field, value", [
    ("m_kg", 0.0), ("m_kg", float("nan")), ("eta_Ns_per_m", -0.1), ("n_layers", 1),
    ("K_c_N_per_m1p5", float("inf")), ("eps_variant", "rounded"),
])
def test_bad_parameters_are_rejected_with_the_value_named(field, value):
    with pytest.raises(ValueError, match=field):
        ChainParameters(**{field: value})
