"""harness.point: the certified point (its JSON keys, its warning where a cell is sensitive)."""
import json
import math

import pytest

from harness import backends
from harness.point import certified_point, ladder_from


def test_ladder_from_climbs_decades_to_the_floor():
    assert ladder_from(1e-12, 1e-16) == pytest.approx((1e-12, 1e-13, 1e-14, 1e-15, 1e-16))
    assert ladder_from(1e-3, 2.2e-14, rungs=2) == pytest.approx((1e-3, 1e-4))


def test_a_sensitive_cell_gets_a_one_line_warning(monkeypatch):
    # a landscape where 1e-9 in V moves the ratio by 10 % at every tolerance
    def fake(mr, vr, rtol=None, **kw):
        rtol = rtol or 1e-12
        return {"mass_ratio": mr, "velocity_ratio": vr, "M": mr, "V": vr, "eta": 0.0,
                "ke_mid_max_bistable": 1.0, "ke_mid_max_linear": 1.0,
                "ke_ratio": 5.0 * (1 + 0.1 * math.sin(1e9 * (vr - 1.0) * 3.0)), "rtol": rtol,
                "backend": "core", "wall_s": 0.0, "energy_error": 0.0, "reading": "exact-roots"}
    monkeypatch.setattr(backends, "point", fake)
    res = certified_point(1.0, 1.0)
    assert res["verdict"] == "sensitive" and res["converged"]
    assert res["warning"].startswith("warning: sensitive cell:") and "--uncertainty" in res["warning"]
    assert "\n" not in res["warning"]


def test_a_real_sensitive_cell_warns_and_a_smooth_one_does_not():
    # undamped (10^-1, 10^0.25): converged at rtol 1e-13, ensemble spread 1.6e-2 at 1e-12 and
    # 1e-13 (the committed sweep); Fig. 3a (10^-1, 10^0.75): spread 1e-10
    rough = certified_point(10 ** -1, 10 ** 0.25)
    assert rough["verdict"] == "sensitive" and rough["warning"].startswith("warning: sensitive")
    smooth = certified_point(10 ** -1, 10 ** 0.75)
    assert smooth["verdict"] == "converged" and smooth["warning"] == ""
    assert smooth["convergence"] < 1e-6 and smooth["rtol_used"] <= 1e-12


def test_json_has_the_documented_keys_and_no_nan(capsys):
    from harness.cli import main
    assert main(["point", "--mass-ratio", "0.1", "--velocity-ratio", "0.1", "--rtol", "1e-8",
                 "--uncertainty", "0.01", "--samples", "3", "--json"]) == 0
    def refuse(name):
        raise AssertionError(f"{name} in the JSON: not standard JSON")
    out = json.loads(capsys.readouterr().out, parse_constant=refuse)
    for key in ("convergence", "converged", "rtol_used", "verdict", "robustness", "warning"):
        assert key in out
    assert set(out["local"]) == {"uncertainty", "n", "median", "p10", "p90", "min", "max",
                                 "n_converged", "values"}
    assert len(out["local"]["values"]) == 3 and out["metric"] == "ke_ratio"
    assert out["local"]["n"] == 3 and out["local"]["min"] <= out["local"]["median"] <= out["local"]["max"]


def _counting_fake(calls):
    """A backends.point stand-in whose n-th call takes n seconds (so the best is known)."""
    def fake(mr, vr, rtol=None, **kw):
        calls.append(rtol)
        return {"mass_ratio": mr, "velocity_ratio": vr, "M": mr, "V": vr, "eta": 0.0,
                "ke_mid_max_bistable": 1.0, "ke_mid_max_linear": 2.0, "ke_ratio": 2.0,
                "rtol": rtol or 1e-12, "backend": "core", "wall_s": float(10 - len(calls)),
                "energy_error": 0.0, "reading": "exact-roots"}
    return fake


def test_repeat_runs_the_pair_k_more_times_at_the_tolerance_used(monkeypatch):
    calls = []
    monkeypatch.setattr(backends, "point", _counting_fake(calls))
    res = certified_point(1.0, 1.0, rtol=1e-9, check=False, repeat=3)
    assert calls == [1e-9] * 4  # the first run, then 3 warm runs at rtol_used
    assert res["repeat"] == 3 and res["first_wall_s"] == 9.0
    assert res["warm_walls_s"] == [8.0, 7.0, 6.0] and res["wall_s"] == 6.0  # the best warm run
    assert res["total_wall_s"] >= 0.0
    plain = certified_point(1.0, 1.0, rtol=1e-9, check=False)
    assert "first_wall_s" not in plain and "repeat" not in plain


@pytest.mark.parametrize("bad", [-1, 1.5, "2", True])
def test_repeat_refuses_a_bad_count(bad):
    with pytest.raises(ValueError, match=r"repeat = .* is invalid"):
        certified_point(1.0, 1.0, check=False, repeat=bad)


def test_repeat_from_the_command_line(capsys):
    from harness.cli import main
    args = ["point", "--mass-ratio", "0.1", "--velocity-ratio", "0.1", "--rtol", "1e-8",
            "--no-check"]
    assert main(args + ["--repeat", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["repeat"] == 2 and len(out["warm_walls_s"]) == 2
    assert out["wall_s"] == min(out["warm_walls_s"]) and out["first_wall_s"] > 0
    assert main(args + ["--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ke_ratio"] == out["ke_ratio"]  # same pair
    assert main(args + ["--repeat", "1"]) == 0
    assert "timing: first run" in capsys.readouterr().out
    assert main(args + ["--repeat", "-2"]) == 2
    assert "repeat = -2 is invalid" in capsys.readouterr().err


def test_ode45_reports_matlabs_default_tolerance_and_the_tighter_one_as_its_check(monkeypatch):
    """point --backend ode45 is ode45 at MATLAB's rtol 1e-3 (what the paper's authors ran);
    one decade tighter is its check, reported beside the value, not instead of it."""
    calls = []

    def fake(mr, vr, rtol=None, backend=None, **kw):
        rtol = backends.ODE45_RTOL if rtol is None else rtol
        calls.append(rtol)
        value = 27.83 if rtol == 1e-3 else 9.95
        return {"mass_ratio": mr, "velocity_ratio": vr, "M": mr, "V": vr, "eta": 0.0,
                "ke_mid_max_bistable": 1.0, "ke_mid_max_linear": value, "ke_ratio": value,
                "rtol": rtol, "backend": backend, "wall_s": 0.0, "energy_error": 0.0,
                "reading": "exact-roots"}
    monkeypatch.setattr(backends, "point", fake)
    res = certified_point(1.0, 1.0, backend="ode45")
    assert res["ke_ratio"] == 27.83 and res["rtol"] == res["rtol_used"] == 1e-3
    assert res["check_rtol"] == pytest.approx(1e-4) and res["check_ke_ratio"] == 9.95
    assert res["convergence"] == pytest.approx(abs(27.83 - 9.95) / 9.95)
    assert not res["converged"] and "10x tighter moves the KE ratio" in res["warning"]
    assert max(calls) == 1e-3 and min(calls) == pytest.approx(1e-4)  # never climbs further
    once = certified_point(1.0, 1.0, backend="ode45", check=False)
    assert once["ke_ratio"] == 27.83 and "check_rtol" not in once


def test_ode45_prints_its_check_beside_its_value(monkeypatch, capsys):
    from harness.cli import main

    def fake(mr, vr, rtol=None, backend=None, **kw):
        value = 27.83 if rtol in (None, 1e-3) else 9.95
        return {"mass_ratio": mr, "velocity_ratio": vr, "M": mr, "V": vr, "eta": 0.0,
                "ke_mid_max_bistable": 1.0, "ke_mid_max_linear": value, "ke_ratio": value,
                "rtol": rtol or 1e-3, "backend": backend, "wall_s": 0.0, "energy_error": 0.0,
                "reading": "exact-roots"}
    monkeypatch.setattr(backends, "point", fake)
    assert main(["point", "--backend", "ode45"]) == 0
    out = capsys.readouterr().out
    assert "KE ratio (linear / bistable) = 27.83" in out and "backend ode45, rtol 0.001" in out
    assert "check: rtol 0.0001 (10x tighter) gives KE ratio 9.95" in out


# -- point --set: a chain other than the paper's ------------------------------------------------
def test_a_set_chain_is_the_same_impact_through_the_core_the_fmu_and_the_reference(small_fmu):
    # b2 and N set: M0 and V0 stay the paper's (the same impact in kg and m/s); the core and
    # the FMU (a build of that N) agree to the bit, the independent reference within 1e-6
    settings = {"b2": 1.2e7, "N": 10, "m": 0.02}
    core = backends.point(1.0, 1.0, backend="core", rtol=1e-12, settings=settings)
    fmu = backends.point(1.0, 1.0, backend="fmu", rtol=1e-12, settings=settings,
                         fmu_path=small_fmu)
    ref = backends.point(1.0, 1.0, backend="reference", rtol=1e-12, settings=settings)
    paper = backends.point(1.0, 1.0, backend="core", rtol=1e-12)
    assert core["M"] == paper["M"] and core["V"] == paper["V"] and core["settings"] == settings
    assert fmu["ke_ratio"] == core["ke_ratio"]
    assert abs(ref["ke_ratio"] / core["ke_ratio"] - 1) < 1e-6
    assert abs(core["ke_ratio"] / paper["ke_ratio"] - 1) > 1e-2  # another chain, another value


def test_a_set_chain_is_refused_naming_what_is_wrong(small_fmu):
    for settings, match in (({"b9": 1.0}, r"\['b9'\] unknown"), ({"N": 1.5}, "whole number"),
                            ({"b2": 5e-324}, "not bistable"), ({"m": -1.0}, "m_kg = -1.0")):
        with pytest.raises(ValueError, match=match):
            backends.point(1.0, 1.0, backend="core", settings=settings)
    with pytest.raises(ValueError, match="N = 10 layers, not 12"):
        backends.point(1.0, 1.0, backend="fmu", settings={"N": 12}, fmu_path=small_fmu)


def test_set_from_the_command_line(capsys):
    from harness.cli import main
    assert main(["point", "--set", "b2=1.2e7", "--no-check", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["settings"] == {"b2": 1.2e7} and math.isfinite(res["ke_ratio"])
    assert main(["point", "--set", "b2"]) == 2
    assert "NAME=NUMBER" in capsys.readouterr().err
