"""harness/bench/work_precision.py: the equal-error timing that the speed ratios rest on (the
runs themselves are a benchmark: ``python -m harness bench``, not part of the test run)."""
import math

import pytest

from harness.bench.work_precision import speed_ratios, time_at_error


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


def test_measure_records_steps_and_right_hand_sides_per_pair():
    from harness.bench.work_precision import _measure
    calls = {"n": 0}

    def fn(mat):  # max KE, wall, steps, nfev
        calls["n"] += 1
        return (1.0 if mat == "bistable" else 3.0), 0.5, 100, 1200
    row = _measure("x", 1e-8, fn, {"bistable": 1.0, "linear": 3.0}, 3.0, log=lambda s: None)
    assert row["err_ratio"] == 0.0 and row["steps_pair"] == 200 and row["nfev_pair"] == 2400
    assert math.isclose(row["s_per_step"], 1.0 / 200) and math.isclose(row["s_per_rhs"], 1.0 / 2400)
    assert calls["n"] == 2  # runs longer than REPEAT_BELOW_S are not repeated

    def no_counts(mat):
        return 1.0, 0.01, None, None
    row = _measure("y", 1e-8, no_counts, {"bistable": 1.0, "linear": 1.0}, 1.0, log=lambda s: None)
    assert row["s_per_step"] is None and row["s_per_rhs"] is None


def test_per_step_table_takes_the_median_and_marks_missing_counts():
    from harness.bench.work_precision import per_step_table
    cond = {"solvers": {"a": [{"s_per_step": s, "s_per_rhs": s / 12} for s in (1e-6, 3e-6, 2e-6)],
                        "b": [{"s_per_step": None, "s_per_rhs": None}]}}
    lines = per_step_table("c", cond)
    assert "| a | 2.00 | 0.167 |" in lines and "| b | - | - |" in lines


def test_baseline_core_runs_another_checkout_in_a_child(tmp_path):
    from pathlib import Path

    import pytest

    from harness.bench.conditions import condition
    from harness.bench.work_precision import BaselineCore, _core
    with pytest.raises(ValueError, match="no fmu_src/bistable_absorber"):
        BaselineCore(tmp_path)
    here = Path(__file__).resolve().parents[3]
    base = BaselineCore(here)  # this checkout as its own baseline: the very same numbers
    try:
        args = (*condition("worst_undamped"), "linear", 1e-6)
        ke, wall, steps, nfev = base(*args)
        mine = _core(*args)
        assert (ke, steps, nfev) == (mine[0], mine[2], mine[3]) and wall > 0
    finally:
        base.close()


def test_profile_step_times_every_part_and_counts_flops(monkeypatch):
    from harness.bench import flops, step_profile
    monkeypatch.setattr(step_profile, "REPEATS", 1)
    monkeypatch.setattr(step_profile, "CALLS", 5)
    monkeypatch.setattr(flops, "flop_rate", lambda: {"test": 10.0})
    res = step_profile.profile_step(log=None)
    assert set(res["parts_per_call_s"]) == set(step_profile._PART_TEXT)
    assert res["whole_step_s"] > 0 and 1.0 <= res["trials_per_step"] < 2.0
    # the flops follow the tableau: 50 stage-sum terms and 11 stages, 8 b's, 8 + 8 e's
    assert res["trial_step_flops"]["stage sums"] == (2 * 50 + 11) * res["state_size"]
    assert res["trial_step_flops"]["right-hand side (12)"] == 12 * flops.rhs_flops(100)
    assert flops.update_flops_per_component() == 23 and flops.error_norm_flops_per_component() == 38
    assert res["flop_bound_s"]["test"] == res["flops_per_step"] / 1e10
    assert "| sum of the parts |" in step_profile.format_profile(res)


def test_the_nystrom_form_needs_more_position_terms_than_this_one():
    from harness.bench.flops import rkn_position_terms
    this, nystrom = rkn_position_terms()
    assert (this, nystrom) == (50, 59)  # A^2 is about as full as A: no saving in the sums


def test_recheck_sweeps_samples_evenly_and_refuses_a_bad_count():
    import pytest

    from harness.bench.sweep_recheck import sample_rows
    rows = sample_rows(3)
    assert [name for name, _ in rows] == ["sweep_undamped"] * 3 + ["sweep_damped"] * 3
    assert all(r["status"] == "ok" for _, r in rows)
    for bad in (0, -1, 2.0):
        with pytest.raises(ValueError, match="--recheck-sweeps"):
            sample_rows(bad)


def test_the_committed_sweeps_come_out_of_this_core_unchanged():
    from harness.bench.sweep_recheck import recheck
    res = recheck(1, log=None)  # the first cell of each sweep, at its recorded tolerance
    assert len(res["rows"]) == 2
    assert res["worst_converged_change"] <= 1e-9  # the bound (measured: 0, to the bit)


def test_bench_command_line_refuses_bad_options_with_one_line(tmp_path, capsys):
    from harness.cli import main
    assert main(["bench", "--out", str(tmp_path / "o"), "--baseline", str(tmp_path)]) == 2
    assert "--baseline" in capsys.readouterr().err and not (tmp_path / "o").exists()
    assert main(["bench", "--recheck-sweeps", "0"]) == 2
    assert "--recheck-sweeps 0 is invalid" in capsys.readouterr().err


def test_profile_fmu_times_each_call_of_a_run_beside_the_core(monkeypatch, tmp_path, sweep_fmu,
                                                              default_fmu):
    from harness.bench import fmu_profile
    monkeypatch.setattr(fmu_profile, "REPEATS", 3)
    monkeypatch.setattr(fmu_profile, "WARMUP", 1)
    monkeypatch.setattr(fmu_profile, "_builds",
                        lambda out, baseline: {"sweep FMU": sweep_fmu, "default FMU": default_fmu})
    res = fmu_profile.profile_fmu(tmp_path, log=None)
    assert set(res["fmus"]) == {"sweep FMU", "default FMU"}
    for r in res["fmus"].values():
        assert set(r["calls_s"]) == set(fmu_profile.CALLS)
        assert all(s > 0 for s in r["calls_s"].values())
        # the integration happens in fmi2DoStep: about the core's run, not a fraction of it
        assert r["calls_s"]["fmi2DoStep (the integration)"] > 0.5 * res["core_run_s"]
        assert r["total_s"] >= max(r["calls_s"].values())
    table = fmu_profile.format_profile(res)
    assert "| **the FMU's fixed cost per run** |" in table and "default FMU" in table


def test_profile_fmu_refuses_a_baseline_that_is_no_checkout(tmp_path):
    from harness.bench import fmu_profile
    with pytest.raises(ValueError, match="--baseline .* no build_fmu.py"):
        fmu_profile._builds(tmp_path, tmp_path)


def test_comm_step_rows_keep_the_bits_at_every_step_count(small_fmu, monkeypatch):
    # bench --comm-step: the results must not depend on the communication step (the table
    # says "same bits"), and the per-step cost is the run's less the one-step run's, per step
    from harness.bench import comm_step
    monkeypatch.setattr(comm_step, "REPEATS", 1)
    rows = comm_step.measure({"small": small_fmu})["small"]
    assert [n for n, *_ in rows] == list(comm_step.STEP_COUNTS)
    assert len({ke for *_, ke in rows}) == 1 and rows[0][3] > 0
    for n, wall, per_step, _ in rows[1:]:
        assert per_step == pytest.approx((wall - rows[0][1]) / n * 1e6)
    assert "same bits" in comm_step.format_rows({"small": rows})


def test_the_cyrk_peer_runs_the_same_impact_and_converges_toward_the_core():
    # the bench's public peer (CyRK's numba DOP853 on the core's right-hand side, the maximum
    # at its accepted steps): the nominal KE ratio within 1e-3 of the core's at rtol 1e-12
    pytest.importorskip("CyRK")
    from bistable_absorber import UNDAMPED as p
    from harness.bench.peers import cyrk_dop853
    from harness.bench.work_precision import _core
    ratio = {}
    for name, fn in (("cyrk", cyrk_dop853), ("core", _core)):
        b, l = (fn(p.M0_kg, p.V0_m_per_s, 0.0, p, m, 1e-12)[0] for m in ("bistable", "linear"))
        ratio[name] = l / b
    assert abs(ratio["cyrk"] / ratio["core"] - 1) < 1e-3


def test_the_numbalsoda_peer_integrates_the_scaled_state_and_samples_the_maximum():
    # numbalsoda's dop853 on the core's right-hand side in scaled variables, the maximum over
    # 20,001 output points: at rtol 1e-12 its trajectory is the core's, so each sampled maximum
    # lies at or below the core's (which is taken on the dense output) and within 1 %
    pytest.importorskip("numbalsoda", reason="numbalsoda is not installed (the peers-source "
                        "extra; it builds with a Fortran compiler)")
    from bistable_absorber import UNDAMPED as p
    from harness.bench.peers import numbalsoda_dop853
    from harness.bench.work_precision import _core
    for material in ("bistable", "linear"):
        ke = numbalsoda_dop853(p.M0_kg, p.V0_m_per_s, 0.0, p, material, 1e-12)[0]
        core = _core(p.M0_kg, p.V0_m_per_s, 0.0, p, material, 1e-12)[0]
        assert core * (1 - 1e-2) < ke <= core * (1 + 1e-9), (material, ke, core)


def test_comm_step_drives_a_kinematic_port_build_and_compares_builds_at_each_count(
        small_drive_fmu, monkeypatch):
    # a port build's steps end at every communication point, so its value changes with the
    # step count; the drive's inputs are set every step, and the table compares the builds
    # row by row (two hosts of the same build agree at every count)
    from harness.bench import comm_step
    monkeypatch.setattr(comm_step, "REPEATS", 1)
    monkeypatch.setattr(comm_step, "STEP_COUNTS", (1, 10, 100))
    rows = comm_step.measure({"a": small_drive_fmu, "b": small_drive_fmu})
    assert [r[3] for r in rows["a"]] == [r[3] for r in rows["b"]]
    assert len({r[3] for r in rows["a"]}) > 1  # the drive's sub-steps change the value
    table = comm_step.format_rows(rows)
    assert "differs from b" not in table and "differs from 1 step" in table
    rows["b"][1] = (*rows["b"][1][:3], rows["b"][1][3] * 2)
    assert "differs from b" in comm_step.format_rows(rows)
