"""harness/bench.py: the equal-error timing that the speed ratios rest on (the runs themselves
are a benchmark: ``python -m harness bench``, not part of the test run)."""
import math

from harness.bench import speed_ratios, time_at_error


def _rows(points):
    return [{"err_ratio": e, "wall_pair": w} for e, w in points]


def test_time_at_error_interpolates_log_log_between_bracketing_runs():
    rows = _rows([(1e-2, 0.01), (1e-4, 0.1)])  # error falls 100x for 10x the time
    assert math.isclose(time_at_error(rows, 1e-3), math.sqrt(0.01 * 0.1), rel_tol=1e-12)
    assert math.isclose(time_at_error(rows, 1e-4), 0.1, rel_tol=1e-12)


def test_time_at_error_none_when_never_reached_and_ignores_failed_runs():
    rows = _rows([(1e-2, 0.01), (float("nan"), float("nan")), (1e-3, 0.1)])
    assert time_at_error(rows, 1e-5) is None
    assert math.isclose(time_at_error(rows, 1e-3), 0.1, rel_tol=1e-12)


def test_time_at_error_takes_the_cheapest_run_when_the_curve_is_not_monotone():
    # a loose tolerance that is lucky (small error, cheap) counts: it did reach the error
    rows = _rows([(1e-6, 0.02), (1e-3, 0.05), (1e-7, 0.2)])
    assert math.isclose(time_at_error(rows, 1e-5), 0.02, rel_tol=1e-12)


def test_speed_ratios_relative_to_the_core_and_skip_targets_below_the_reference_floor():
    results = {"conditions": {"c": {
        "reference": {"uncertainty_ratio": 2e-7},
        "solvers": {"core DOP853 (numba)": _rows([(1e-3, 0.01), (1e-5, 0.02)]),
                    "other": _rows([(1e-3, 0.1), (1e-5, 0.4)])}}}}
    table = speed_ratios(results)["c"]
    assert math.isclose(table["0.001"]["other"]["ratio_to_core"], 10.0)
    assert math.isclose(table["1e-05"]["other"]["ratio_to_core"], 20.0)
    assert "note" in table["1e-06"]  # 1e-6 < 10 x 2e-7: not measurable against this reference
