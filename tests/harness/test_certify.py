"""harness.certify: the ladder, the verdict rules and the percentile bookkeeping, on synthetic
runs whose answers are known (run(m_scale, v_scale, rtol) -> {"ke_ratio": ...})."""
import math

import numpy as np
import pytest

from harness.certify import (DEFAULT_LADDER, certify, climb, local_distribution, percentile_of,
                             sample_seed, spread, summarize_samples)


def _noise(v_scale: float, rtol: float) -> float:
    """A reproducible pseudo-random number in [-1, 1] for each (impact, tolerance)."""
    return math.sin(1e6 * math.log(rtol) + 7e9 * (v_scale - 1.0) + 0.3)


def test_climb_stops_at_the_first_agreeing_rung():
    values = {1e-11: 10.0, 1e-12: 10.5, 1e-13: 10.501, 1e-14: 99.0}
    lad = climb(lambda r: {"ke_ratio": values[r]}, (1e-11, 1e-12, 1e-13, 1e-14), 1e-3)
    assert lad.rtols == [1e-11, 1e-12, 1e-13] and lad.converged
    assert lad.convergence == pytest.approx(0.001 / 10.501)


def test_spread_that_shrinks_with_the_tolerance_is_not_chaos():
    # integration error amplified: each perturbed member is off by ~1e10 rtol; the true value
    # is 20 for every member and the centre converges at once. Spread ~2e-2 at 1e-12, ~2e-3
    # at 1e-13 ...: it shrinks 10x per decade, so the ladder climbs instead of calling it chaos.
    def run(m, v, rtol):
        err = 0.0 if v == 1.0 else 1e10 * rtol * _noise(v, rtol)
        return {"ke_ratio": 20.0 * (1.0 + err)}
    cert = certify(run, DEFAULT_LADDER, 1e-3, ensemble=3, ensemble_step=1e-9)
    assert cert.verdict == "converged", cert.evidence
    assert not cert.sensitive
    assert cert.robustness <= 1e-3
    assert len(cert.spreads) >= 2          # it looked again one decade tighter
    assert cert.ladder.rtol < 1e-12        # and climbed past where the centre converged
    assert cert.spreads[0][1] > 2 * cert.spreads[-1][1]


def test_tolerance_independent_spread_is_sensitive_with_the_numbers():
    # a rough landscape: 1e-9 in V moves the value by ~5 %, at any tolerance
    def run(m, v, rtol):
        return {"ke_ratio": 30.0 * (1.0 + 0.05 * math.sin(3e9 * (v - 1.0))) * (1 + rtol)}
    cert = certify(run, DEFAULT_LADDER, 1e-3, ensemble=3, ensemble_step=1e-9)
    assert cert.ladder.converged
    assert cert.verdict == "sensitive" and cert.sensitive
    assert cert.evidence.startswith("sensitive: ensemble spread")
    assert "tolerance-independent" in cert.evidence and "rtol" in cert.evidence
    a, b = cert.spreads[-2][1], cert.spreads[-1][1]
    assert 0.5 <= b / a <= 2


def test_chaotic_needs_a_value_that_never_converges_and_a_stable_spread():
    def run(m, v, rtol):   # every rtol gives another value, 1e-9 in V another again
        return {"ke_ratio": 5.0 * (1.0 + 0.2 * _noise(v, rtol))}
    cert = certify(run, (1e-12, 1e-13, 1e-14), 1e-3, ensemble=2, ensemble_step=1e-9)
    assert not cert.ladder.converged
    assert cert.verdict == "chaotic", cert.evidence
    assert cert.evidence.startswith("chaotic:") and "tolerance-independent" in cert.evidence
    assert len(cert.spreads) == 2         # the floor's spread and one rung looser


def test_not_converged_with_a_shrinking_spread_is_unresolved_not_chaotic():
    # error ~1e12 rtol: still 1e-4 relative at 1e-16 would be fine, but the ladder ends at 1e-14
    def run(m, v, rtol):
        return {"ke_ratio": 5.0 * (1.0 + 1e11 * rtol * _noise(v, rtol))}
    cert = certify(run, (1e-12, 1e-13, 1e-14), 1e-3, ensemble=2, ensemble_step=1e-9)
    assert cert.verdict == "unresolved" and not cert.sensitive
    assert "chaotic" not in cert.evidence
    assert cert.spreads[0][1] > 2 * cert.spreads[-1][1]


def test_one_tolerance_says_so():
    cert = certify(lambda m, v, r: {"ke_ratio": 1.0}, (1e-3,), 1e-3, ensemble=0)
    assert cert.verdict == "unresolved" and "one tolerance only" in cert.evidence
    nan = certify(lambda m, v, r: {"ke_ratio": float("nan")}, (1e-3, 1e-4), 1e-3, ensemble=0)
    assert "not finite" in nan.evidence      # not "one tolerance only" when two were given


def test_percentile_bookkeeping():
    vals = [float(x) for x in range(1, 11)]          # 1..10
    s = summarize_samples(vals + [float("nan")], 0.01)
    assert s["n"] == 10 and s["n_nonfinite"] == 1
    assert s["median"] == 5.5 and s["min"] == 1.0 and s["max"] == 10.0
    assert s["p10"] == pytest.approx(np.percentile(vals, 10)) == pytest.approx(1.9)
    assert s["p90"] == pytest.approx(9.1)
    assert percentile_of(5.5, vals) == 50.0
    assert percentile_of(0.5, vals) == 0.0 and percentile_of(11, vals) == 100.0
    assert percentile_of(3.0, vals) == 25.0         # 2 below, one equal: (2 + 0.5) / 10
    assert math.isnan(spread([1.0]))
    assert spread([1.0, 3.0]) == 1.0


def test_local_distribution_samples_m_and_v_within_the_uncertainty():
    seen = []

    def run(m, v, rtol):
        seen.append((m, v))
        return {"ke_ratio": m * v}
    loc = local_distribution(run, 0.02, samples=40, rtols=(1e-12, 1e-13), seed=sample_seed(0, 0))
    assert loc["n"] == 40 and loc["n_converged"] == 40 and loc["uncertainty"] == 0.02
    ms, vs = np.array(seen).T
    assert ms.min() >= 0.98 and ms.max() <= 1.02 and vs.min() >= 0.98 and vs.max() <= 1.02
    assert np.std(ms) > 0.005 and abs(np.corrcoef(ms, vs)[0, 1]) < 0.5   # independent
    assert 0.98 ** 2 <= loc["min"] <= loc["p10"] <= loc["median"] <= loc["p90"] <= loc["max"] <= 1.02 ** 2
    again = local_distribution(run, 0.02, samples=40, rtols=(1e-12, 1e-13), seed=sample_seed(0, 0))
    assert again["values"] == loc["values"]       # reproducible per cell
    with pytest.raises(ValueError, match="uncertainty"):
        local_distribution(run, 0.0)


def test_the_nearest_member_settles_a_smooth_ensemble_and_only_it():
    # a value 1e-8 apart from its neighbours: the nearest member (k = 1) settles the ensemble
    # (spread < SETTLE * target) and the other five are never run
    asked = []

    def run(m, v, rtol):
        asked.append(v)
        return {"ke_ratio": 3.0 * (1.0 + 10.0 * (v - 1.0))}
    cert = certify(run, (1e-11, 1e-12), 1e-3, ensemble=3, ensemble_step=1e-9)
    assert cert.verdict == "converged" and len(cert.members) == 2
    assert sorted(set(asked)) == [1.0, 1.0 + 1e-9]
    full = certify(run, (1e-11, 1e-12), 1e-3, ensemble=3, ensemble_step=1e-9, settle=None)
    assert full.verdict == "converged" and len(full.members) == 7


def test_a_spread_near_the_target_runs_the_whole_ensemble_in_the_old_order():
    # neighbours 1e-4 apart (above SETTLE * target): all seven members, as without settling,
    # the same members in the same order, so the same verdict and the same numbers
    def run(m, v, rtol):
        return {"ke_ratio": 5.0 * (1.0 + 1e5 * (v - 1.0) ** 1 + 3e4 * _noise(v, 1e-12) * 1e-9)}
    settled = certify(run, (1e-11, 1e-12), 1e-3, ensemble=3, ensemble_step=1e-9)
    full = certify(run, (1e-11, 1e-12), 1e-3, ensemble=3, ensemble_step=1e-9, settle=None)
    assert settled.members == full.members and len(settled.members) == 7
    assert (settled.verdict, settled.robustness) == (full.verdict, full.robustness)


def _counting(value):
    """run(m, v, rtol) -> {"ke_ratio": value(v, rtol)}, recording every (v, rtol) asked."""
    asked = []

    def run(m, v, rtol):
        asked.append((v, rtol))
        return {"ke_ratio": value(v, rtol)}
    return run, asked


def test_a_pair_above_the_target_is_looked_at_again_before_the_whole_ensemble():
    # a rough landscape: the nearest member alone is 5 % off at every tolerance. The pair is
    # measured again one decade tighter; it shows the same spread, so the whole ensemble runs
    # once, at the final tolerance, and its spread is the one reported
    def value(v, rtol):
        return 30.0 * (1.0 + 0.05 * math.sin(3e9 * (v - 1.0))) * (1 + rtol)
    run, asked = _counting(value)
    cert = certify(run, DEFAULT_LADDER, 1e-3, ensemble=3, ensemble_step=1e-9)
    assert cert.verdict == "sensitive", cert.evidence
    assert cert.ladder.rtols == [1e-11, 1e-12, 1e-13]
    at = {r: sorted(v for v, rr in asked if rr == r) for r in cert.ladder.rtols}
    assert at[1e-12] == [1.0, 1.0 + 1e-9]                      # the pair only
    assert len(at[1e-13]) == 7                                 # the whole ensemble, once
    assert len(asked) == 10                                    # (15 with the whole at both)
    assert cert.robustness == pytest.approx(spread([value(v, 1e-13) for v in at[1e-13]]), rel=1e-12)
    assert "(impacts k = 0, 1: " in cert.evidence


def test_a_spread_the_pair_does_not_show_is_judged_on_whole_ensembles_at_both_rungs():
    # the nearest member agrees with the centre to 1e-4 (no evidence either way), k = -3 and
    # k = 3 are 1 % off: the whole ensemble at 1e-12 and again at 1e-13, as without settling,
    # so the same runs, the same verdict and the same spread reported
    offsets = {-3: -0.01, -2: 1e-4, -1: 2e-4, 1: 1e-4, 2: 3e-4, 3: 0.01}

    def value(v, rtol):
        k = round((v - 1.0) / 1e-9)
        return 7.0 * (1.0 + offsets.get(k, 0.0)) * (1 + 10 * rtol)
    run, asked = _counting(value)
    cert = certify(run, DEFAULT_LADDER, 1e-3, ensemble=3, ensemble_step=1e-9)
    full_run, full_asked = _counting(value)
    full = certify(full_run, DEFAULT_LADDER, 1e-3, ensemble=3, ensemble_step=1e-9, settle=None)
    assert cert.verdict == full.verdict == "sensitive", cert.evidence
    assert sorted(asked) == sorted(full_asked)
    assert (cert.robustness, cert.spreads, cert.evidence) == (full.robustness, full.spreads,
                                                               full.evidence)


def test_a_pair_whose_spread_is_integration_error_gets_the_whole_ensemble_at_both_rungs():
    # the members are off by ~1e10 rtol (integration error): the pair at 1e-12 is above the
    # target, at 1e-13 it is 10x smaller, so the deferred whole ensemble at 1e-12 is run after
    # all and the rule goes on as with the whole ensemble everywhere: the same verdict, the
    # same ladder, the same spreads
    def value(v, rtol):
        return 20.0 * (1.0 + (0.0 if v == 1.0 else 1e10 * rtol * (1.5 + _noise(v, rtol))))
    run, _ = _counting(value)
    cert = certify(run, DEFAULT_LADDER, 1e-3, ensemble=3, ensemble_step=1e-9)
    full = certify(run, DEFAULT_LADDER, 1e-3, ensemble=3, ensemble_step=1e-9, settle=None)
    assert cert.verdict == full.verdict == "converged", cert.evidence
    assert cert.ladder.rtols == full.ladder.rtols and cert.ladder.values == full.ladder.values
    assert cert.spreads[0] == full.spreads[0]                  # the whole ensemble at 1e-12
    assert cert.spreads[0][1] > 2 * cert.spreads[-1][1]

