"""harness.design (issue 25): the robust measures, the problem's constraints, a search
reproducible from its seed, and the command end to end on a short chain (N = 10, a few impacts,
coarse tolerances: seconds)."""
import csv
import json
import math
import shlex

import numpy as np
import pytest

from harness.cli import main as harness_main
from harness.design.measures import bootstrap, paired_bootstrap, parse_measure, robust_measure
from harness.design.objective import evaluate
from harness.design.problem import DesignProblem, box_scales
from harness.design.search import LocalMap, paper_x, run_search

PAPER = {"b1": 2.257e4, "b2": 1.187e7, "b3": 1.524e9}


def tiny(**kw) -> DesignProblem:
    """Two parameters of a 10-layer chain, six impacts, coarse tolerances."""
    args = dict(parameters=("b1", "b2"), bounds=((2.0e4, 2.6e4), (1.15e7, 1.3e7)),
                scales=box_scales(1.0, 1.0, 0.2, 6, 3), fixed=(("N", 10),), measure="cvar80",
                max_snap_force=12.7, rtols=(1e-8, 1e-9, 1e-10))
    return DesignProblem(**{**args, **kw})


def test_the_measures_are_what_their_names_say():
    v = np.arange(1.0, 21.0)  # 1 .. 20
    assert robust_measure(v, "mean") == 10.5 and robust_measure(v, "max") == 20.0
    assert robust_measure(v, "p90") == np.percentile(v, 90)
    assert robust_measure(v, "cvar90") == 19.5          # the mean of the worst 2 of 20
    assert robust_measure(v, "cvar80") == 18.5          # of the worst 4
    assert robust_measure(np.arange(1.0, 33.0), "cvar90") == np.mean([29, 30, 31, 32])  # ceil 3.2
    assert math.isnan(robust_measure([1.0, math.nan], "mean"))  # a failed run is not small
    for bad in ("p100", "cvar", "q90", "p-1"):
        with pytest.raises(ValueError, match="measure = "):
            parse_measure(bad)
    # the bootstrap is seeded, and a pair measured on the same impacts shares their luck
    assert bootstrap(v, "cvar90") == bootstrap(v, "cvar90") > 0
    pair = paired_bootstrap(v + 1.0, v, "cvar90")
    assert pair["difference"] == 1.0 and pair["se"] < 1e-12 and pair["share_not_positive"] == 0


def test_constraints_and_derived_parameters():
    p = tiny(parameters=("b1", "b2", "b3"), bounds=((1e4, 4e4), (1e7, 2e7), (1e9, 3e9)),
             max_snap_force=12.65, max_strain=0.45)
    paper = [PAPER["b1"], PAPER["b2"], PAPER["b3"]]
    assert p.constraint_names == ("bistable", "snap_force", "strain")
    assert p.feasible(paper) and list(paper_x(p)) == paper
    g = p.violations([1.1 * PAPER["b1"], PAPER["b2"], PAPER["b3"]])  # no second stable point
    assert g[0] > 0 and not p.feasible([1.1 * PAPER["b1"], PAPER["b2"], PAPER["b3"]])
    g = p.violations([2 * PAPER["b1"], 2 * PAPER["b2"], 2 * PAPER["b3"]])  # twice the force
    assert g[0] < 0 and g[1] == pytest.approx(2 * 12.6422 / 12.65 - 1, rel=1e-4)
    # total mass fixed: m follows N; bounded: a constraint on N m
    fixed = tiny(parameters=("N",), bounds=((10, 40),), fixed=(), total_mass=(1.1, 1.1))
    assert fixed.settings_of([20.4]) == {"N": 20, "m": 1.1 / 20} and fixed.integrality.all()
    bounded = tiny(parameters=("N", "m"), bounds=((10, 40), (0.01, 0.05)), fixed=(),
                   total_mass=(0.5, 1.0))
    assert bounded.feasible([20, 0.04]) and not bounded.feasible([40, 0.04])
    assert bounded.violations([40, 0.04])[-1] == pytest.approx(1.6 / 1.0 - 1)


@pytest.mark.parametrize("kw, words", [
    (dict(parameters=("a",), bounds=((0.01, 0.02),)), "--param a is invalid"),
    (dict(bounds=((2.6e4, 2.0e4), (1.15e7, 1.3e7))), "LO < HI"),
    (dict(fixed=(("b1", 2e4), ("N", 10))), "both a --param and a --set"),
    (dict(measure="p101"), "measure = 'p101'"),
    (dict(parameters=("N", "m"), bounds=((10, 20), (0.01, 0.02)), fixed=(), total_mass=(1, 1)),
     "m cannot also be"),
    (dict(max_snap_force=-1.0), "--max-snap-force -1.0"),
])
def test_a_bad_problem_is_refused_naming_the_value(kw, words):
    with pytest.raises(ValueError, match=words):
        tiny(**kw)


def test_a_candidate_is_certified_impact_by_impact():
    p = tiny()
    r = evaluate(p, [PAPER["b1"], PAPER["b2"]])
    assert r["status"] == "ok" and r["n_converged"] == len(p.scales) == len(r["values"])
    assert r["max_convergence"] <= p.target
    assert r["objective"] == robust_measure(r["values"], "cvar80")
    bad = evaluate(tiny(fixed=(("N", 10), ("m", -1.0))), [PAPER["b1"], PAPER["b2"]])
    assert bad["status"] == "failed" and bad["objective"] == math.inf and "m_kg" in bad["error"]


def test_the_search_is_reproducible_from_its_seed_whatever_runs_it():
    p = tiny()
    with LocalMap(1) as here:
        a = run_search(p, seed=3, popsize=3, generations=2, mapper=here)
    with LocalMap(2) as pool:
        b = run_search(p, seed=3, popsize=3, generations=2, mapper=pool)
    with LocalMap(1) as here:
        c = run_search(p, seed=4, popsize=3, generations=2, mapper=here)
    key = [(h["x"], h["status"], h.get("objective")) for h in a["history"]]
    assert key == [(h["x"], h["status"], h.get("objective")) for h in b["history"]]
    assert a["best"]["x"] == b["best"]["x"] and a["best"]["objective"] == b["best"]["objective"]
    assert key != [(h["x"], h["status"], h.get("objective")) for h in c["history"]]
    # the paper's material is the first candidate, and the best is no worse than it
    first = next(h for h in a["history"] if h["feasible"])
    assert first["x"] == [PAPER["b1"], PAPER["b2"]] and a["started_from_paper"]
    assert a["best"]["objective"] <= first["objective"]
    assert any(h["status"] == "infeasible" for h in a["history"])  # recorded, never run
    assert all("objective" in h and h["evaluation"] for h in a["history"] if h["feasible"])


def test_the_command_writes_its_files_and_its_verification_reruns_with_point(tmp_path, capsys):
    out = tmp_path / "d"
    argv = ["design", "--param", "b1=2.0e4:2.6e4", "--param", "b2=1.15e7:1.3e7", "--set", "N=10",
            "--samples", "6", "--measure", "cvar80", "--max-snap-force", "12.7", "--popsize", "3",
            "--generations", "2", "--jobs", "1", "--verify-samples", "8",
            "--reference-samples", "2", "--map-grid", "none", "--rtols", "1e-8,1e-9,1e-10",
            "--no-progress", "--out", str(out)]
    assert harness_main(argv) == 0
    text = capsys.readouterr().out
    assert "verification on 8 new impacts" in text
    best = json.loads((out / "best.json").read_text())
    ver = json.loads((out / "verification.json").read_text())
    with open(out / "history.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == best["search"]["candidates"] and {"b1", "b2", "objective"} <= set(rows[0])
    assert best["best"]["objective"] <= best["paper"]["objective"]
    assert (out / "objective.png").stat().st_size > 0 and (out / "summary.txt").is_file()
    for name in ("best", "paper"):
        d = ver["designs"][name]
        assert len(d["values"]) == 8 and len(d["reference_values"]) == 2
        assert d["reference_relative_difference"] < 1e-3 and d["reference_agrees_1e-3"]
        assert len(d["tail_impacts"]) == 2 == len(d["tail_reference_values"])  # cvar80 of 8
        assert sorted(d["values"])[-2:] == sorted(d["tail_core_values"])
        assert d["tail_max_impact_difference"] < 1e-3
    # the verification's own point command gives its values again, to the bit
    cmd = shlex.split(ver["designs"]["best"]["commands"]["core"])[3:] + ["--json"]
    assert harness_main(cmd) == 0
    assert json.loads(capsys.readouterr().out)["local"]["values"] == ver["designs"]["best"]["values"]


def test_a_dask_cluster_runs_the_same_search():
    pytest.importorskip("distributed")
    from harness.design.search import DaskMap
    p = tiny()
    with LocalMap(1) as here:
        a = run_search(p, seed=3, popsize=3, generations=1, mapper=here)
    with DaskMap("local:2") as cluster:
        b = run_search(p, seed=3, popsize=3, generations=1, mapper=cluster)
    assert [(h["x"], h.get("objective")) for h in a["history"]] == \
        [(h["x"], h.get("objective")) for h in b["history"]]


def test_an_explicit_impact_sample_is_searched_and_verified_on_itself(tmp_path, capsys):
    impacts = tmp_path / "impacts.csv"
    impacts.write_text("mass_ratio,velocity_ratio\n1.0,1.0\n0.9,1.1\n1.1,0.9\n1.2,1.2\n")
    out = tmp_path / "d"
    assert harness_main(["design", "--param", "b2=1.15e7:1.3e7", "--set", "N=10", "--impacts",
                         str(impacts), "--measure", "max", "--popsize", "3", "--generations",
                         "1", "--jobs", "1", "--map-grid", "none", "--rtols", "1e-8,1e-9,1e-10",
                         "--no-progress", "--out", str(out)]) == 0
    best = json.loads((out / "best.json").read_text())
    ver = json.loads((out / "verification.json").read_text())
    assert best["problem"]["impacts"] == [[1.0, 1.0], [0.9, 1.1], [1.1, 0.9], [1.2, 1.2]]
    assert ver["samples"] == ver["reference_samples"] == 4  # the sample itself, nothing more
    for d in ver["designs"].values():
        assert "commands" not in d and d["reference_agrees_1e-3"]
        assert d["measure"] == max(d["values"])
    bad = tmp_path / "bad.csv"
    bad.write_text("mass_ratio,velocity_ratio\n1.0,-1\n")
    assert harness_main(["design", "--param", "b2=1.15e7:1.3e7", "--impacts", str(bad),
                         "--out", str(tmp_path / "e")]) == 2
    assert "(1.0, -1.0) is invalid" in capsys.readouterr().err


def test_the_help_prints(capsys):
    with pytest.raises(SystemExit) as stop:
        harness_main(["design", "--help"])
    text = " ".join(capsys.readouterr().out.split())  # (argparse wraps the lines)
    assert stop.value.code == 0 and "cvar<q> (mean of the worst 100-q %)" in text
