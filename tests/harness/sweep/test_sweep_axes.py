"""sweep --axis (issue 25): any chain parameter as an axis; every row with its chain, resumable
after Ctrl-C, refused before it starts where a point cannot run, and each row rerun alone by
``point`` to the bit. Short chains (N = 10, 12) at coarse tolerances keep it fast."""
import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap

import pytest

from harness import sweep
from harness.cli import main as harness_main
from harness.sweep import CellConfig, cell as sweep_cell, read_csv, run_sweep
from sweep_helpers import SLOW_SWEEP, cli_main, group_members, n_rows, wait_for

AXES3 = ["--axis", "eta=0,0.164", "--axis", "N=10,12", "--axis", "b2=1.19e7,1.22e7",
         "--mass-ratio", "1", "--velocity-ratio", "1"]
FAST = ["--backend", "core", "--rtols", "1e-9,1e-10", "--ensemble", "1", "--no-progress"]


def rerun(capsys, row, axes):
    """The row's point command (axes.point_argv), run in this process: its JSON."""
    capsys.readouterr()
    assert harness_main(sweep.point_argv(row, axes) + ["--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_axis_lists_and_ranges_parse_and_bad_ones_name_the_value():
    assert sweep.parse_axis("b2=1.19e7, 1.22e7,1.19e7") == ("b2", (1.19e7, 1.22e7))
    assert sweep.parse_axis("eta=lin:0:0.2:5") == ("eta", (0.0, 0.05, 0.1, 0.15000000000000002, 0.2))
    name, values = sweep.parse_axis("K_c=log:1e6:1e8:3")
    assert name == "K_c" and values == pytest.approx((1e6, 1e7, 1e8), rel=1e-15)
    assert sweep.parse_axis("N=50,100") == ("N", (50, 100))
    for spec, words in (("b9=1,2", "NAME one of"), ("b2", "NAME one of"),
                        ("b2=log:0:1:3", "START and STOP > 0"), ("b2=lin:1:2", "lin:START:STOP:K"),
                        ("b2=lin:1:2:x", "whole number K"), ("b2=1,nan", "finite numbers"),
                        ("N=10.5", "10.5 is invalid")):
        with pytest.raises(ValueError, match=words):
            sweep.parse_axis(spec)


def test_a_three_axis_sweep_writes_every_parameter_and_reruns_with_point_to_the_bit(
        tmp_path, capsys):
    out = tmp_path / "s"
    assert cli_main(["sweep", "--out", str(out), "--jobs", "1", *AXES3, *FAST]) == 0
    rows = read_csv(out / "sweep.csv")
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows)
    points = {(r["eta"], r["N"], r["b2"]) for r in rows}
    assert points == {(e, n, b) for e in (0.0, 0.164) for n in (10, 12) for b in (1.19e7, 1.22e7)}
    for r in rows:  # every parameter's value: the paper's where not swept
        assert (r["b1"], r["b3"], r["m"], r["K_c"], r["a"]) == (2.257e4, 1.524e9, 0.011, 8.51e8,
                                                                0.01)
        assert r["k_lin"] == 1.77 * 2.257e4 and r["mass_ratio"] == r["velocity_ratio"] == 1.0
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["config"]["axes"] == ["eta", "N", "b2"] and meta["grid"]["N"] == [10, 12]
    assert len({r["ke_ratio"] for r in rows}) == 8  # eight chains, eight values
    for r in rows[::3]:
        res = rerun(capsys, r, ("eta", "N", "b2"))
        assert res["ke_ratio"] == r["ke_ratio"] and res["energy_error"] == r["energy_error"]
        assert res["settings"] == {"N": r["N"], "b2": r["b2"]}


def test_sweep_compare_matches_points_not_just_cells(tmp_path):
    config = CellConfig(backend="core", rtols=(1e-9, 1e-10), ensemble=0, axes=("b2",))
    for name in ("a", "b"):
        run_sweep(tmp_path / name, config, (0.0,), (0.0,), jobs=1, progress=False,
                  axis_values=((1.19e7, 1.22e7),))
    cmp = sweep.compare_sweeps(tmp_path / "a", tmp_path / "b")
    assert cmp["n_common"] == 2 and not cmp["disagree"]  # two points of one (M, V) cell
    assert {c["b2"] for c in cmp["cells"]} == {1.19e7, 1.22e7}
    run_sweep(tmp_path / "c", CellConfig(backend="core", rtols=(1e-9, 1e-10), ensemble=0),
              (0.0,), (0.0,), jobs=1, progress=False)
    with pytest.raises(ValueError, match="sweep other axes"):
        sweep.compare_sweeps(tmp_path / "a", tmp_path / "c")


def test_the_fmu_backend_runs_each_n_on_its_own_build_and_point_reruns_it(tmp_path, sweep_fmu,
                                                                            monkeypatch, capsys):
    from harness.fmu import build as fmubuild
    from harness.hosts import fmu_backend
    from harness.sweep import runner
    n10 = fmubuild.build(tmp_path / "n10.fmu", n_layers=10, outputs=(), warm=False,
                         reference=False)
    built = []

    def fmu_of_n(n):
        built.append(n)
        assert n == 10
        return n10
    monkeypatch.setattr(fmu_backend, "fmu_of_n", fmu_of_n)
    monkeypatch.setattr(runner, "ensure_sweep_fmu", lambda path=None: sweep_fmu)
    config = CellConfig(backend="fmu", rtols=(1e-9, 1e-10), ensemble=0, axes=("N",))
    run_sweep(tmp_path / "s", config, (0.0,), (0.0,), jobs=1, progress=False,
              axis_values=((10, 100),))
    rows = {r["N"]: r for r in read_csv(tmp_path / "s" / "sweep.csv")}
    assert set(rows) == {10, 100} and all(r["status"] == "ok" for r in rows.values())
    assert 10 in built  # built before the cells start
    # the core gives the same bits as each N's FMU
    for n, r in rows.items():
        core = rerun(capsys, dict(r, backend="core"), ("N",))
        assert core["ke_ratio"] == r["ke_ratio"], n
    with pytest.raises(ValueError, match="an FMU has one N"):
        run_sweep(tmp_path / "t", CellConfig(backend="fmu", fmu_path=str(sweep_fmu), axes=("N",)),
                  (0.0,), (0.0,), jobs=1, progress=False, axis_values=((10,),))


NOMINAL = ["--mass-ratio", "1", "--velocity-ratio", "1"]


@pytest.mark.parametrize("args, words", [
    (["--axis", "b2=1.15e7,1.2e7", *NOMINAL], ["b2 = 11500000.0", "not bistable"]),
    (["--axis", "b3=1.5e9,1e-17", *NOMINAL], ["b3 = 1e-17", "second stable point lies at "
                                                 "strain -1.19e+26", "full compression"]),
    (["--axis", "m=1e-9", *NOMINAL], ["m = 1e-09", "M/m"]),
    (["--axis", "N=1", *NOMINAL], ["N = 1", "whole number >= 2"]),
    (["--axis", "eta=-1", *NOMINAL], ["eta = -1.0", ">= 0"]),
    (["--axis", "mass_ratio=0,1", "--velocity-ratio", "1"], ["--axis mass_ratio", "0.0 is invalid"]),
    (["--axis", "velocity_ratio=1e3", "--mass-ratio", "1", "--axis", "b2=1.2e7"],
     ["velocity_ratio", "1000 is invalid"]),
    (["--axis", "b2=1.2e7", "--axis", "b2=1.3e7", *NOMINAL], ["b2 is given twice"]),
    (["--axis", "eta=0", "--eta", "0.1", *NOMINAL], ["--axis eta and --eta"]),
    (["--axis", "mass_ratio=1", *NOMINAL], ["--axis mass_ratio and --mass-ratio"]),
])
def test_a_point_that_cannot_run_is_refused_before_anything_is_written(tmp_path, capsys, args,
                                                                        words):
    out = tmp_path / "s"
    assert cli_main(["sweep", "--out", str(out), *FAST, *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    assert not out.exists()


def test_a_point_that_fails_is_recorded_and_the_others_finish(tmp_path, monkeypatch):
    real = sweep_cell.pair

    def flaky(mr, vr, config, rtol, eta=None, settings=None):
        if settings and settings.get("b2") == 1.22e7:
            raise RuntimeError("injected failure")
        return real(mr, vr, config, rtol, eta=eta, settings=settings)
    monkeypatch.setattr(sweep_cell, "pair", flaky)
    config = CellConfig(backend="core", rtols=(1e-9, 1e-10), ensemble=0, axes=("N", "b2"))
    rec = run_sweep(tmp_path / "s", config, (0.0,), (0.0,), jobs=1, progress=False,
                    axis_values=((10,), (1.19e7, 1.22e7)))
    rows = {r["b2"]: r for r in read_csv(tmp_path / "s" / "sweep.csv")}
    assert rows[1.19e7]["status"] == "ok" and rows[1.22e7]["status"] == "failed"
    assert "injected failure" in rows[1.22e7]["error"] and rows[1.22e7]["N"] == 10
    assert rec["summary"]["n_failed"] == 1
    assert "b2 = 12200000.0" in rec["summary"]["flagged_cells"][0][2]
    monkeypatch.setattr(sweep_cell, "pair", real)  # a rerun computes the failed point only
    rec = run_sweep(tmp_path / "s", config, (0.0,), (0.0,), jobs=1, progress=False,
                    axis_values=((10,), (1.19e7, 1.22e7)))
    assert rec["timing"]["cells_this_run"] == 1 and rec["summary"]["n_failed"] == 0


def test_ctrl_c_of_a_three_axis_sweep_keeps_its_rows_and_a_rerun_finishes_them(tmp_path, capsys):
    script = tmp_path / "slow_sweep.py"
    # the shared slow pair, with the keywords a point of chain axes passes
    script.write_text(textwrap.dedent(SLOW_SWEEP).replace("slow_pair(*args)", "slow_pair(*args, **kw)")
                      .replace("_pair(*args)", "_pair(*args, **kw)"))
    out = tmp_path / "s"

    def start(delay_s):
        env = {**os.environ, "PAIR_DELAY_S": str(delay_s)}
        return subprocess.Popen([sys.executable, str(script), "sweep", "--out", str(out),
                                 "--jobs", "2", *AXES3, *FAST], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
    proc = start(0.4)
    try:
        assert wait_for(lambda: n_rows(out / "sweep.csv") >= 2, 120), proc.communicate()
        os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C
        assert wait_for(lambda: not group_members(proc.pid), 10)
        _, err = proc.communicate(timeout=10)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "interrupted" in err, err
    kept = read_csv(out / "sweep.csv")
    assert 2 <= len(kept) < 8 and all(r["status"] == "ok" for r in kept)
    proc = start(0)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["timing"]["cells_resumed"] == len(kept)
    assert meta["timing"]["cells_this_run"] == 8 - len(kept)
    rows = read_csv(out / "sweep.csv")
    assert len(rows) == 8
    before = {(r["eta"], r["N"], r["b2"]): r["ke_ratio"] for r in kept}
    assert all(before[k] == r["ke_ratio"] for r in rows
               if (k := (r["eta"], r["N"], r["b2"])) in before)  # kept as they were
    for r in (rows[0], rows[-1]):  # and every row, resumed or new, reruns alone to the bit
        assert rerun(capsys, r, ("eta", "N", "b2"))["ke_ratio"] == r["ke_ratio"]


def test_a_three_axis_sweep_on_a_dask_cluster_equals_the_local_pool_point_for_point(tmp_path):
    pytest.importorskip("distributed")
    from harness.sweep.dask_runner import DaskExecutor
    config = CellConfig(backend="core", rtols=(1e-9, 1e-10), ensemble=1, axes=("eta", "N", "b2"))
    values = ((0.0, 0.164), (10,), (1.19e7, 1.22e7))
    run_sweep(tmp_path / "here", config, (0.0,), (0.0,), jobs=1, progress=False,
              axis_values=values)
    with DaskExecutor("local:2", log=lambda text: None) as cluster:
        run_sweep(tmp_path / "dask", config, (0.0,), (0.0,), executor=cluster, progress=False,
                  axis_values=values)

    def rows(folder):
        return {(r["eta"], r["N"], r["b2"]): {k: v for k, v in r.items() if k != "wall_s"}
                for r in read_csv(folder / "sweep.csv")}
    here, there = rows(tmp_path / "here"), rows(tmp_path / "dask")
    assert len(here) == 4 and here.keys() == there.keys()
    for key in here:  # NaN != NaN: compare the rows as text
        assert repr(here[key]) == repr(there[key]), key
