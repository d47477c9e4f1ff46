"""harness sweep --scheduler (issue 13): the same sweep on a Dask cluster. A real LocalCluster of
worker processes runs small grids through the FMU and the core: the rows equal the local pool's,
cell for cell; a worker killed mid-sweep loses no cell and duplicates none; a cell that raises is
recorded; Ctrl-C stops the sweep and its cluster, and a rerun resumes. Also --grid-step and
--etas (which need no cluster). Easy cells at coarse tolerances keep it fast."""
import contextlib
import csv
import hashlib
import importlib.util
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from harness import sweep
from harness.sweep import CellConfig, read_csv, run_sweep
from harness.sweep.cell import ALL_COLUMNS

from harness.sweep import dask_runner  # (imports without distributed: it is imported on use)
from harness.sweep.dask_runner import DaskExecutor
from sweep_helpers import (FAST_ARGS, SLOW_SWEEP, cli_main, group_members, linux_only,
                           n_rows, wait_for)

needs_dask = pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                                reason="the 'distributed' extra is not installed")

EASY_M = (-1.0, -0.875)
EASY_V = (-1.0, -0.875)
COARSE = (1e-7, 1e-8)
FAST = CellConfig(backend="core", rtols=COARSE, ensemble=0)


def raw_rows(folder) -> dict:
    """sweep.csv as text, by cell, without the one column that is a timing (wall_s)."""
    with open(folder / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for r in rows:
        key = (r["log10_mass_ratio"], r["log10_velocity_ratio"])
        assert key not in out, f"cell {key} written twice"
        out[key] = {c: r[c] for c in ALL_COLUMNS if c != "wall_s"}
    return out


@pytest.fixture(scope="module")
def cluster():
    pytest.importorskip("distributed")
    """One LocalCluster (2 worker processes, 1 thread each) for the tests that do not kill it."""
    with DaskExecutor("local:2", log=lambda text: None) as ex:
        ex.start()
        yield ex


# ---------------------------------------------------------------------------------------------
# the same rows as the local pool
# ---------------------------------------------------------------------------------------------
@needs_dask
def test_fmu_sweep_on_a_local_cluster_equals_the_local_pool_cell_for_cell(tmp_path, sweep_fmu,
                                                                          cluster):
    cfg = CellConfig(backend="fmu", rtols=COARSE, ensemble=1, fmu_path=str(sweep_fmu))
    pids = cluster.client.run(os.getpid)
    local = run_sweep(tmp_path / "pool", cfg, EASY_M, EASY_V, jobs=2, progress=False)
    dask = run_sweep(tmp_path / "dask", cfg, EASY_M, EASY_V, executor=cluster, progress=False)
    assert local["status"] == dask["status"] == "done"
    assert dask["summary"]["n_ok"] == 4 and dask["summary"]["n_failed"] == 0
    a, b = raw_rows(tmp_path / "pool"), raw_rows(tmp_path / "dask")
    assert len(a) == 4 and a == b  # every column but wall_s, as text: bit for bit
    ex = json.loads((tmp_path / "dask" / "sweep.json").read_text())["executor"]
    assert ex["kind"] == "dask" and ex["workers"] == 2 and ex["jobs"] == 2 and ex["local_cluster"]
    assert ex["scheduler"].startswith("tcp://127.0.0.1:") and ex["dashboard"].startswith("http")

    def instances():
        from harness.hosts import fmpy_host as host
        return sorted(type(v).__name__ for v in host._SHARED.values())

    # one FMU instance per worker process, reused by every cell it ran (the same processes)
    assert cluster.client.run(os.getpid) == pids
    assert set(map(tuple, cluster.client.run(instances).values())) == {("AbsorberFMU",)}
    # the shipped copy on each worker, not the client's path
    names = cluster.client.run(lambda dask_worker: sorted(
        p for p in os.listdir(dask_worker.local_directory) if p.endswith(".fmu")))
    sha = hashlib.sha256(sweep_fmu.read_bytes()).hexdigest()
    assert all(v == [dask_runner._fmu_name(sha)] for v in names.values()), names


@needs_dask
def test_a_cell_that_raises_on_a_worker_is_recorded_as_failed_and_the_rest_finish(cluster):
    rows = []
    # 10^400 overflows before evaluate_cell's own try: the task itself raises on the worker
    cluster.run([(400.0, -1.0), (-1.0, -1.0), (-0.875, -1.0)], FAST, rows.append)
    by_cell = {(r["log10_mass_ratio"], r["log10_velocity_ratio"]): r for r in rows}
    assert len(rows) == 3 and len(by_cell) == 3
    assert by_cell[(400.0, -1.0)]["status"] == "failed"
    assert by_cell[(400.0, -1.0)]["error"].startswith("OverflowError")
    assert by_cell[(-1.0, -1.0)]["status"] == by_cell[(-0.875, -1.0)]["status"] == "ok"


@needs_dask
def test_cli_on_an_existing_cluster_with_a_damping_axis_and_resume(tmp_path, cluster, capsys):
    out = tmp_path / "etas"
    args = ["sweep", "--scheduler", cluster.address, "--etas", "0,0.164", "--out", str(out),
            "--log10-mass-ratios=-1,-0.875", "--log10-velocity-ratios=-1", *FAST_ARGS]
    assert cli_main(args) == 0
    captured = capsys.readouterr()
    assert f"dask: scheduler {cluster.address} (existing cluster), 2 workers, 2 threads; " \
           "dashboard http" in captured.err
    assert "eta_0, eta_0.164" in captured.out and "Dask tcp://" in captured.out
    combined = read_csv(out / "sweep_etas.csv")
    assert [r["eta"] for r in combined] == [0.0, 0.0, 0.164, 0.164]
    for eta, folder in ((0.0, "eta_0"), (0.164, "eta_0.164")):
        rows = read_csv(out / folder / "sweep.csv")
        assert len(rows) == 2 and all(r["status"] == "ok" and r["eta"] == eta for r in rows)
    # the damped rows differ from the undamped ones
    assert combined[0]["ke_ratio"] != combined[2]["ke_ratio"]
    # a rerun resumes every folder: nothing computed again
    assert cli_main(args) == 0
    for folder in ("eta_0", "eta_0.164"):
        meta = json.loads((out / folder / "sweep.json").read_text())
        assert meta["timing"]["cells_this_run"] == 0 and meta["timing"]["cells_resumed"] == 2
    assert len(read_csv(out / "sweep_etas.csv")) == 4


# ---------------------------------------------------------------------------------------------
# a worker killed mid-sweep
# ---------------------------------------------------------------------------------------------
class KillingExecutor(DaskExecutor):
    """Kills the process of a worker that has cells in hand when the first row arrives."""

    killed = None

    def run(self, todo, config, take):
        def take_and_kill(row):
            if self.killed is None:
                held = {w: len(keys) for w, keys in self.client.processing().items() if keys}
                worker = next(iter(held))
                pid = self.client.run(os.getpid, workers=[worker])[worker]
                os.kill(pid, signal.SIGKILL)
                self.killed = (worker, pid, held[worker])
            take(row)
        super().run(todo, config, take_and_kill)


@needs_dask
@linux_only
def test_a_worker_killed_mid_sweep_loses_no_cell_and_duplicates_none(tmp_path):
    cfg = CellConfig(backend="core", rtols=(1e-8, 1e-9), ensemble=2)  # 7 pairs a cell
    grid = (-1.0, -0.875, -0.75)
    with KillingExecutor("local:2", log=lambda text: None) as ex:
        before = set(ex.start() or ex.client.run(os.getpid).values())
        rec = run_sweep(tmp_path / "dask", cfg, grid, grid, executor=ex, progress=False)
        assert ex.killed and ex.killed[2] >= 1  # it held at least one cell
        assert ex.killed[1] in before
    assert rec["status"] == "done" and rec["summary"]["n_ok"] == 9
    rows = raw_rows(tmp_path / "dask")  # (raises on a cell written twice)
    assert len(rows) == 9 and all(r["status"] == "ok" for r in rows.values())
    # the cells rerun elsewhere have the values they have anywhere
    run_sweep(tmp_path / "here", cfg, grid, grid, jobs=1, progress=False)
    assert rows == raw_rows(tmp_path / "here")


# ---------------------------------------------------------------------------------------------
# Ctrl-C: the client in its own process group, as in a terminal; its pair slowed down
# ---------------------------------------------------------------------------------------------
GRID4 = ["--log10-mass-ratios=-1,-0.875,-0.75,-0.625", "--log10-velocity-ratios=-1,-0.875"]




@needs_dask
@linux_only
def test_ctrl_c_stops_a_local_cluster_sweep_at_once_and_a_rerun_resumes(tmp_path):
    script = tmp_path / "slow_sweep.py"
    script.write_text(textwrap.dedent(SLOW_SWEEP))
    out = tmp_path / "s"
    cmd = [sys.executable, str(script), "sweep", "--scheduler", "local:2", "--out", str(out),
           *GRID4, *FAST_ARGS]
    proc = subprocess.Popen(cmd, env={**os.environ, "PAIR_DELAY_S": "0.5"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        assert wait_for(lambda: n_rows(out / "sweep.csv") >= 2, 120), proc.communicate()
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        gone = wait_for(lambda: not group_members(proc.pid), 15)
        elapsed = time.monotonic() - t0
        _, err = proc.communicate(timeout=15)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    print(f"SIGINT to process group gone: {elapsed:.2f} s")
    assert gone and elapsed < 5.0, (elapsed, err)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err, err
    rows = read_csv(out / "sweep.csv")
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["status"] == "interrupted" and 2 <= len(rows) < 8
    assert all(r["status"] == "ok" for r in rows)

    # the rerun (on the local pool here: the CSV does not care where cells ran) does the rest
    assert cli_main(["sweep", "--out", str(out), "--jobs", "1", *GRID4, *FAST_ARGS]) == 0
    meta2 = json.loads((out / "sweep.json").read_text())
    assert meta2["timing"]["cells_resumed"] == len(rows)
    assert meta2["timing"]["cells_this_run"] == 8 - len(rows)
    assert len(read_csv(out / "sweep.csv")) == 8


# ---------------------------------------------------------------------------------------------
# what the command accepts; the default path needs no Dask
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (["--scheduler", "local:0"], ["local:N", "N >= 1"]),
    (["--scheduler", "local:x"], ["local:N"]),
    (["--scheduler", "127.0.0.1:8786"], ["protocol", "tcp://"]),
    (["--scheduler", "local:2", "--jobs", "2"], ["--jobs and --scheduler"]),
    (["--etas", "0,0.1", "--eta", "0.1"], ["--eta and --etas"]),
    (["--etas", "0,-1"], ["eta = -1.0"]),
    (["--grid-step", "0.1"], ["grid_step", "0.125 / k"]),
])
def test_cli_refuses_bad_values_in_one_line(tmp_path, capsys, args, words):
    out = tmp_path / "s"
    assert cli_main(["sweep", "--out", str(out), *FAST_ARGS, *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    assert not out.exists()


@needs_dask
def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(dask_runner, "CONNECT_TIMEOUT_S", 1.0)
    with socket_closed_port() as port:
        assert cli_main(["sweep", "--scheduler", f"tcp://127.0.0.1:{port}", "--out",
                         str(tmp_path / "s"), "--log10-mass-ratios=-1",
                         "--log10-velocity-ratios=-1", *FAST_ARGS]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no Dask scheduler answered" in err, err
    assert not (tmp_path / "s" / "sweep.csv").exists()


@contextlib.contextmanager
def socket_closed_port():
    import socket
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    yield port


def test_the_default_path_does_not_import_dask():
    code = ("import sys, harness.sweep, harness.cli; harness.cli.build_parser(); "
            "assert 'distributed' not in sys.modules and 'dask' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_grid_step_keeps_the_papers_range_and_points():
    g = sweep.step_exponents(0.03125)
    assert len(g) == 57 and g[0] == -1.0 and g[-1] == 0.75
    assert set(sweep.PAPER_EXPONENTS) <= set(g)  # the same values, bit for bit
    assert all(abs((b - a) - 0.03125) < 1e-15 for a, b in zip(g, g[1:]))
    assert sweep.step_exponents(0.125) == sweep.PAPER_EXPONENTS
    assert len(sweep.step_exponents(0.0625)) == 29
    g3 = sweep.step_exponents(0.125 / 3)
    assert len(g3) == 43 and set(sweep.PAPER_EXPONENTS) <= set(g3)
    for bad in (0.1, 0.25, 0.0, -0.125, float("nan"), 0.125 / 65):
        with pytest.raises(ValueError, match="grid_step"):
            sweep.step_exponents(bad)


def test_etas_on_the_local_pool_write_one_folder_per_eta_and_a_combined_csv(tmp_path, capsys):
    out = tmp_path / "etas"
    argv = ["sweep", "--etas", "0.164,0", "--jobs", "1", "--out", str(out), "--grid-step",
            "0.125", "--log10-mass-ratios=-1", "--log10-velocity-ratios=-1,-0.875", *FAST_ARGS]
    assert cli_main(argv) == 0
    assert "eta_0.164, eta_0" in capsys.readouterr().out
    rows = read_csv(out / "sweep_etas.csv")  # in the order given
    assert [(r["eta"], r["log10_velocity_ratio"]) for r in rows] == [
        (0.164, -1.0), (0.164, -0.875), (0.0, -1.0), (0.0, -0.875)]
    assert sorted(p.name for p in out.iterdir()) == [".sweep.lock", "eta_0", "eta_0.164",
                                                     "summary.txt", "sweep_etas.csv"]
    assert "eta 0.164 N s/m (eta_0.164)" in (out / "summary.txt").read_text()


def test_a_map_at_any_grid(tmp_path):
    """figures --map: the KE-ratio map of a finer sweep (no cell values printed past 20 per axis)."""
    from harness.results import figures
    from harness.sweep.store import write_csv
    grid = sweep.step_exponents(0.0625)  # 29 x 29
    rows = [{"log10_mass_ratio": lm, "log10_velocity_ratio": lv, "mass_ratio": 10 ** lm,
             "velocity_ratio": 10 ** lv, "eta": 0.0, "ke_ratio": 10 ** (lm - lv), "status": "ok",
             "sensitive": lm == lv, "flag": "", "energy_error": 1e-10, "convergence": 1e-6}
            for lm in grid for lv in grid]
    write_csv(tmp_path / "sweep.csv", rows)
    paths = figures.make_map(tmp_path / "sweep.csv", tmp_path / "fig", formats=("png",))
    assert [p.name for p in paths] == ["fig2a_ke_ratio_undamped_29x29.png"]
    assert paths[0].stat().st_size > 10_000
    rows[0]["eta"] = 0.05
    write_csv(tmp_path / "bad.csv", rows)
    with pytest.raises(ValueError, match="eta 0, 0.05"):
        figures.make_map(tmp_path / "bad.csv", tmp_path / "fig")
