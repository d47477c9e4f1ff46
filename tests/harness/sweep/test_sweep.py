"""harness.sweep: one cell's ladder and ensemble, the CSV/JSON, resume, failures, and the FMU
backend against the reference backend on a small sub-grid (coarse tolerances: fast)."""
import json
import math
from pathlib import Path

import pytest

from harness import sweep
from harness.sweep import cell as sweep_cell
from harness.sweep import CSV_COLUMNS, CellConfig, evaluate_cell, read_csv, run_sweep
from sweep_helpers import COARSE, EASY_M, EASY_V, cli_main

# easy cells: low velocity, far from the chaotic region; converge to ~1e-8 by rtol 1e-8


def test_paper_grid_is_15_by_15_from_minus_1_to_0_75():
    g = sweep.PAPER_EXPONENTS
    assert len(g) == 15 and g[0] == -1.0 and g[-1] == 0.75
    assert all(abs((b - a) - 0.125) < 1e-15 for a, b in zip(g, g[1:]))
    for named in (-1.0, -0.625, -0.25, 0.25, 0.75):
        assert named in g


def test_cell_ladder_ensemble_and_columns():
    row = evaluate_cell(-1.0, -1.0, CellConfig(backend="core", rtols=(1e-6, 1e-7, 1e-8), ensemble=1))
    assert row["status"] == "ok", row["error"]
    assert set(CSV_COLUMNS) <= set(row)
    assert row["convergence"] <= 1e-3 and row["converged"] and row["flag"] == ""
    # stops as soon as two successive tolerances agree: 1e-6 and 1e-7 suffice here
    assert row["rtol_ladder"] == "1e-06;1e-07" and row["rtol"] == 1e-7
    assert row["ensemble_n"] == 3 and row["n_pairs"] == 2 + 2
    assert row["ensemble_min"] <= row["ke_ratio"] <= row["ensemble_max"]
    assert 0 <= row["robustness"] < 1e-3 and not row["sensitive"]
    assert row["ke_ratio"] == pytest.approx(row["ke_mid_max_linear"] / row["ke_mid_max_bistable"])
    assert row["ke_ratio"] == pytest.approx(1.40309, rel=1e-5)


def test_sweep_csv_json_resume_and_failed_cell(tmp_path, monkeypatch):
    out = tmp_path / "s"
    cfg = CellConfig(backend="core", rtols=COARSE, ensemble=1)
    real_pair = sweep_cell.pair

    def flaky(mr, vr, config, rtol):
        if abs(math.log10(mr) + 0.875) < 1e-9 and abs(math.log10(vr) + 0.875) < 1e-6:
            raise RuntimeError("injected failure")
        return real_pair(mr, vr, config, rtol)

    monkeypatch.setattr(sweep_cell, "pair", flaky)
    rec = run_sweep(out, cfg, EASY_M, EASY_V, jobs=1, progress=False)
    rows = read_csv(out / "sweep.csv")
    assert len(rows) == 4
    header = (out / "sweep.csv").read_text().splitlines()[0].split(",")
    assert tuple(header[:len(CSV_COLUMNS)]) == CSV_COLUMNS
    failed = [r for r in rows if r["status"] != "ok"]
    assert len(failed) == 1 and "injected failure" in failed[0]["error"]
    assert failed[0]["flag"].startswith("failed")
    assert rec["summary"]["n_failed"] == 1 and rec["summary"]["n_ok"] == 3
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["status"] == "done" and meta["config"]["rtols"] == list(COARSE)
    assert meta["versions"]["numpy"] and meta["parameters"]["M0_kg"] == pytest.approx(0.18779, rel=1e-4)
    assert meta["timing"]["cells_this_run"] == 4

    # rerun: only the failed cell runs again
    monkeypatch.setattr(sweep_cell, "pair", real_pair)
    rec2 = run_sweep(out, cfg, EASY_M, EASY_V, jobs=1, progress=False)
    assert rec2["timing"]["cells_this_run"] == 1 and rec2["timing"]["cells_resumed"] == 3
    assert rec2["summary"]["n_failed"] == 0
    assert all(r["status"] == "ok" for r in read_csv(out / "sweep.csv"))
    # resuming with another configuration is refused
    with pytest.raises(ValueError, match="another configuration"):
        run_sweep(out, CellConfig(backend="core", rtols=(1e-6, 1e-7), ensemble=1), EASY_M, EASY_V,
                  jobs=1, progress=False)


def test_fmu_and_reference_sweeps_agree_on_a_subgrid(tmp_path, sweep_fmu, capsys):
    """The FMU (through fmpy, in worker processes) against SciPy, cell by cell."""
    common = ["--log10-mass-ratios=-1,-0.875", "--log10-velocity-ratios=-1,-0.875",
              "--rtols", "1e-9", "--ensemble", "0", "--no-progress"]
    fmu_dir, ref_dir = tmp_path / "fmu", tmp_path / "ref"
    assert cli_main(["sweep", "--backend", "fmu", "--fmu", str(sweep_fmu), "--jobs", "2",
                     "--out", str(fmu_dir), *common]) == 0
    assert cli_main(["sweep", "--backend", "reference", "--jobs", "2", "--out", str(ref_dir),
                     *common]) == 0
    text = capsys.readouterr().out
    assert "flagged: 4 (convergence not estimated 4)" in text  # one tolerance: not estimated
    cmp = sweep.compare_sweeps(fmu_dir, ref_dir, tol=1e-6)
    assert cmp["n_common"] == 4 and cmp["disagree"] == []
    assert cmp["max_rel_diff"] < 1e-6
    assert cli_main(["sweep-compare", str(fmu_dir), str(ref_dir)]) == 0


def test_cli_rejects_bad_arguments(tmp_path, capsys):
    assert cli_main(["sweep", "--backend", "core", "--rtols", "0", "--out", str(tmp_path)]) == 2
    assert "rtols" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main(["sweep", "--log10-mass-ratios", "x"])


def test_summary_counts_verdicts_tolerances_and_local_distributions():
    from harness.sweep import format_summary, summarize
    base = {"status": "ok", "ke_ratio": 2.0, "convergence": 1e-5, "converged": True,
            "robustness": 1e-6, "energy_error": 1e-10, "flag": "", "ensemble_mean": 2.0,
            "log10_velocity_ratio": 0.0, "local_uncertainty": 0.01, "local_n": 4,
            "local_n_converged": 4, "local_median": 2.0, "local_p10": 1.9, "local_p90": 2.1}
    rows = [dict(base, log10_mass_ratio=0.0, verdict="converged", rtol=1e-12),
            dict(base, log10_mass_ratio=0.125, verdict="sensitive", rtol=1e-14, sensitive=True,
                 local_median=3.0, local_p10=1.0, local_p90=5.0, local_n_converged=3)]
    s = summarize(rows)
    assert s["verdicts"] == {"converged": 1, "sensitive": 1}
    assert s["rtol_needed"] == {"1e-12": 1, "1e-14": 1}
    assert s["local"]["n_samples_unconverged"] == 1
    assert s["local"]["widest_band"]["log10_mass_ratio"] == 0.125
    text = format_summary({"summary": s, "config": {"backend": "core", "eta": 0.0,
                                                    "rtols": [1e-12], "ensemble": 0,
                                                    "ensemble_step": 1e-9}})
    assert "verdicts: converged 1, sensitive 1" in text and "rtol 1e-14: 1" in text


def test_a_stale_default_fmu_is_rebuilt_and_a_stale_named_one_warned_about(sweep_fmu, tmp_path,
                                                                           monkeypatch, capsys):
    """An FMU records the digest of the sources it was built from; results from an FMU built
    from other sources would silently not be this checkout's."""
    import shutil
    import zipfile

    from harness.fmu import builder as fmu_builder, paths as fmu_paths, build as fmubuild
    from harness.sweep import store
    assert not fmubuild.is_stale(sweep_fmu)
    old = tmp_path / "old.fmu"              # the same FMU with another digest
    with zipfile.ZipFile(sweep_fmu) as zin, zipfile.ZipFile(old, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == f"resources/{fmubuild.SOURCE_DIGEST}":
                data = b"0" * 64 + b"\n"
            zout.writestr(item, data)
    assert fmubuild.is_stale(old)
    assert store.ensure_sweep_fmu(old) == old                       # named: used, with a warning
    assert "built from other sources" in capsys.readouterr().err
    monkeypatch.setattr(fmu_paths, "fmu_dir", lambda: tmp_path / "dist")
    default = fmubuild.default_fmu_path("sweep")                    # the default: rebuilt
    assert default == tmp_path / "dist" / "BistableAbsorber_sweep.fmu"
    default.parent.mkdir()
    shutil.copy(old, default)
    built = []

    def fake_build(path, **kw):  # the FMU under a temporary name, renamed when complete
        built.append((Path(path).parent, kw))
        shutil.copy(sweep_fmu, path)
        return Path(path)
    monkeypatch.setattr(fmu_builder, "build", fake_build)
    assert store.ensure_sweep_fmu() == default
    assert built == [(default.parent, {"outputs": ()})] and not fmubuild.is_stale(default)
    assert "built from older sources" in capsys.readouterr().err
    assert sorted(p.name for p in default.parent.iterdir()) == [default.name]
    assert store.ensure_sweep_fmu() == default and len(built) == 1  # fresh: left alone
    # the point FMU: built where missing; a checkout's stale one (the README's build, perhaps
    # with options) is only warned about, an installed harness's (in its cache) rebuilt
    point = fmubuild.default_fmu_path("default")
    assert fmubuild.ensure_default_fmu("default") == point and len(built) == 2
    assert "missing" in capsys.readouterr().err
    shutil.copy(old, point)
    assert fmubuild.ensure_default_fmu("default") == point and len(built) == 2
    monkeypatch.setattr(fmu_paths, "checkout_root", lambda: None)
    assert fmubuild.ensure_default_fmu("default") == point and len(built) == 3
    assert not fmubuild.is_stale(point)
