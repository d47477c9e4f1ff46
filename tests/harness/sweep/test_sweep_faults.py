"""harness.sweep under hostile input and faults (issue 14): nothing is lost, everything stops
when asked. Easy cells at coarse tolerances keep it fast; the Ctrl-C and kill -9 tests run a
sweep in a subprocess of its own process group, as a terminal does."""
import contextlib
import csv
import fcntl
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from harness import sweep
from harness.sweep import CellConfig, read_csv, run_sweep
from harness.sweep import runner as sweep_runner
from harness.sweep import store as sweep_store
from sweep_helpers import (EASY_M, EASY_V, FAST_ARGS, SLOW_SWEEP, cli_main,
                           group_members, linux_only, n_rows, wait_for)

FAST = CellConfig(backend="core", rtols=(1e-7, 1e-8), ensemble=0)


def refused(capsys, argv, *words):
    """The command exits 2 with one line naming words, and no traceback."""
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


# ---------------------------------------------------------------------------------------------
# 1. a smaller grid into a folder keeps the other cells
# ---------------------------------------------------------------------------------------------
def test_smaller_grid_keeps_the_other_cells(tmp_path):
    out = tmp_path / "s"
    run_sweep(out, FAST, EASY_M, EASY_V, jobs=1, progress=False)
    before = {(r["log10_mass_ratio"], r["log10_velocity_ratio"]): r["ke_ratio"]
              for r in read_csv(out / "sweep.csv")}
    rec = run_sweep(out, FAST, (-1.0,), (-1.0,), jobs=1, progress=False)
    assert rec["grid"]["n_cells"] == 1 and rec["summary"]["n_cells"] == 1  # the requested grid
    assert rec["timing"]["cells_this_run"] == 0 and rec["csv_rows_outside_grid"] == 3
    after = {(r["log10_mass_ratio"], r["log10_velocity_ratio"]): r["ke_ratio"]
             for r in read_csv(out / "sweep.csv")}
    assert after == before
    run_sweep(out, FAST, (-0.75,), (-1.0,), jobs=1, progress=False)  # a new cell joins them
    assert len(read_csv(out / "sweep.csv")) == 5


# ---------------------------------------------------------------------------------------------
# 2. Ctrl-C and kill -9: a sweep in its own process group, its pair slowed down
# ---------------------------------------------------------------------------------------------
GRID4 = ["--log10-mass-ratios=-1,-0.875,-0.75,-0.625", "--log10-velocity-ratios=-1,-0.875,-0.75,-0.625"]


def start_slow_sweep(tmp_path, out, delay_s, jobs=2):
    script = tmp_path / "slow_sweep.py"
    script.write_text(textwrap.dedent(SLOW_SWEEP))
    marks = tmp_path / f"marks_{time.monotonic_ns()}"
    marks.mkdir()
    env = {**os.environ, "PAIR_DELAY_S": str(delay_s), "PAIR_MARKS": str(marks)}
    proc = subprocess.Popen([sys.executable, str(script), "sweep", "--out", str(out), "--jobs",
                             str(jobs), *GRID4, *FAST_ARGS], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    return proc, marks




@linux_only
def test_ctrl_c_stops_the_sweep_at_once_keeps_its_cells_and_a_rerun_resumes(tmp_path, capsys):
    out = tmp_path / "s"
    proc, _ = start_slow_sweep(tmp_path, out, delay_s=0.5)
    try:
        assert wait_for(lambda: n_rows(out / "sweep.csv") >= 2, 120), proc.communicate()
        # meanwhile a second sweep into the folder is refused, naming the first
        refused(capsys, ["sweep", "--out", str(out), *GRID4, *FAST_ARGS],
                "is in use by another sweep", f"(pid {proc.pid})")
        n_before = n_rows(out / "sweep.csv")
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        gone = wait_for(lambda: not group_members(proc.pid), 10)
        elapsed = time.monotonic() - t0
        _, err = proc.communicate(timeout=10)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    print(f"SIGINT to process group gone: {elapsed:.2f} s")
    assert gone and elapsed < 2.0, (elapsed, err)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().count("\n") == 0 and "interrupted" in err, err
    rows = read_csv(out / "sweep.csv")
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["status"] == "interrupted" and n_before <= len(rows) < 16
    assert all(r["status"] == "ok" for r in rows)
    assert meta["summary"]["n_cells"] == len(rows) and meta["timing"]["cells_left"] == 16 - len(rows)
    assert "interrupted" in (out / "summary.txt").read_text()

    # a rerun computes only the rest
    proc, _ = start_slow_sweep(tmp_path, out, delay_s=0)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    meta2 = json.loads((out / "sweep.json").read_text())
    assert meta2["status"] == "done" and meta2["timing"]["cells_resumed"] == len(rows)
    assert meta2["timing"]["cells_this_run"] == 16 - len(rows)
    assert len(read_csv(out / "sweep.csv")) == 16


@linux_only
def test_kill_9_of_the_sweep_takes_its_workers_down(tmp_path):
    out = tmp_path / "s"
    proc, marks = start_slow_sweep(tmp_path, out, delay_s=60)
    try:
        # both workers inside a pair, which would keep them busy for a minute
        assert wait_for(lambda: len(list(marks.iterdir())) >= 2, 120), proc.communicate()
        t0 = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        gone = wait_for(lambda: not group_members(proc.pid), 10)
        elapsed = time.monotonic() - t0
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
    print(f"kill -9 of the parent to process group gone: {elapsed:.2f} s")
    assert gone and elapsed < 3.0, elapsed


# ---------------------------------------------------------------------------------------------
# 3. one sweep at a time in a folder; unique temporary files
# ---------------------------------------------------------------------------------------------
def test_a_folder_held_by_another_sweep_is_refused(tmp_path, capsys):
    out = tmp_path / "s"
    out.mkdir()
    with open(out / ".sweep.lock", "w") as fh:  # what a running sweep holds
        fcntl.flock(fh, fcntl.LOCK_EX)
        fh.write("4242\n")
        fh.flush()
        refused(capsys, ["sweep", "--out", str(out), "--log10-mass-ratios=-1",
                         "--log10-velocity-ratios=-1", *FAST_ARGS],
                f"{out} is in use by another sweep (pid 4242)")
    assert not (out / "sweep.csv").exists()


def test_atomic_writes_use_unique_temporary_names(tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    (out / "sweep.csv.tmp").mkdir()  # a fixed temporary name taken (by another writer)
    rec = run_sweep(out, FAST, (-1.0,), (-1.0,), jobs=1, progress=False)
    assert rec["status"] == "done" and len(read_csv(out / "sweep.csv")) == 1
    assert sorted(p.name for p in out.iterdir()) == [".sweep.lock", "sweep.csv", "sweep.csv.tmp",
                                                     "sweep.json"]


# ---------------------------------------------------------------------------------------------
# 4. resume checks what it finds
# ---------------------------------------------------------------------------------------------
def test_resume_refuses_rows_of_another_configuration_without_sweep_json(tmp_path):
    out = tmp_path / "s"
    run_sweep(out, CellConfig(backend="core", rtols=(1e-7, 1e-8), ensemble=0, eta=0.164),
              (-1.0,), (-1.0,), jobs=1, progress=False)
    (out / "sweep.json").unlink()
    with pytest.raises(ValueError, match=r"eta 0\.164 N s/m \(this sweep: 0\).*--fresh"):
        run_sweep(out, FAST, (-1.0,), (-1.0,), jobs=1, progress=False)
    with pytest.raises(ValueError, match=r"backend core \(this sweep: reference\).*--fresh"):
        run_sweep(out, CellConfig(backend="reference", rtols=(1e-7, 1e-8), ensemble=0, eta=0.164),
                  (-1.0,), (-1.0,), jobs=1, progress=False)
    rec = run_sweep(out, FAST, (-1.0,), (-1.0,), jobs=1, progress=False, fresh=True)
    assert read_csv(out / "sweep.csv")[0]["eta"] == 0.0 and rec["summary"]["n_ok"] == 1


def test_resume_names_the_configuration_that_differs(tmp_path):
    out = tmp_path / "s"
    run_sweep(out, FAST, (-1.0,), (-1.0,), jobs=1, progress=False)
    with pytest.raises(ValueError, match=r"another configuration \(rtols \[1e-07, 1e-08\] there, "
                                         r"\[1e-06, 1e-07\] here\)"):
        run_sweep(out, CellConfig(backend="core", rtols=(1e-6, 1e-7), ensemble=0), (-1.0,),
                  (-1.0,), jobs=1, progress=False)


def test_rows_that_do_not_parse_are_computed_again_with_one_warning(tmp_path, capsys):
    out = tmp_path / "s"
    run_sweep(out, FAST, EASY_M, EASY_V, jobs=1, progress=False)
    path = out / "sweep.csv"
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    good = {(float(r["log10_mass_ratio"]), float(r["log10_velocity_ratio"])): r["ke_ratio"]
            for r in rows}
    rows[0]["ke_ratio"] = "1.40x"  # edited by hand
    lines = path.read_text().splitlines()
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows[:3])
        fh.write(lines[4][: len(lines[4]) // 2])  # the last row cut short, as by a crash
    capsys.readouterr()
    rec = run_sweep(out, FAST, EASY_M, EASY_V, jobs=1, progress=False)
    err = capsys.readouterr().err
    assert err.count("warning") == 1 and "2 row(s)" in err and str(path) in err, err
    assert rec["timing"]["cells_this_run"] == 2 and rec["timing"]["cells_resumed"] == 2
    after = read_csv(path)
    assert len(after) == 4 and all(r["status"] == "ok" and math.isfinite(r["ke_ratio"])
                                   for r in after)
    assert {(r["log10_mass_ratio"], r["log10_velocity_ratio"]): repr(r["ke_ratio"])
            for r in after} == good


def test_a_damaged_sweep_json_is_one_line_naming_it(tmp_path, capsys):
    out = tmp_path / "s"
    run_sweep(out, FAST, (-1.0,), (-1.0,), jobs=1, progress=False)
    text = (out / "sweep.json").read_text()
    (out / "sweep.json").write_text(text[: len(text) // 2])
    refused(capsys, ["sweep", "--out", str(out), "--log10-mass-ratios=-1",
                     "--log10-velocity-ratios=-1", *FAST_ARGS],
            str(out / "sweep.json"), "--fresh")
    assert cli_main(["sweep", "--out", str(out), "--log10-mass-ratios=-1",
                     "--log10-velocity-ratios=-1", "--fresh", *FAST_ARGS]) == 0


# ---------------------------------------------------------------------------------------------
# 5. the command line refuses what no cell could run with, before computing
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (["--log10-mass-ratios=nan"], ["log10_mass_ratios", "nan"]),
    (["--log10-mass-ratios=0,400"], ["log10_mass_ratios", "400", "within +-4"]),
    (["--log10-velocity-ratios=-inf"], ["log10_velocity_ratios"]),
    (["--target", "nan"], ["target"]),
    (["--target", "-1"], ["target"]),
    (["--rtols", "1e-30"], ["rtols", "1e-30", "backend core"]),
    (["--rtols", "1e-8,1e-7"], ["rtols", "strictly decreasing"]),
    (["--rtols", "1e-8,1e-8"], ["rtols", "strictly decreasing"]),
    (["--backend", "reference", "--rtols", "1e-14"], ["rtols", "backend reference"]),
    (["--eta", "nan"], ["eta"]),
    (["--ensemble", "1", "--ensemble-step", "nan"], ["ensemble_step"]),
    (["--jobs", "0"], ["jobs"]),
    (["--uncertainty", "nan"], ["uncertainty"]),
    (["--uncertainty", "2"], ["uncertainty"]),
    (["--uncertainty", "0.01", "--samples", "1"], ["samples"]),
])
def test_cli_refuses_bad_values_in_one_line(tmp_path, capsys, args, words):
    out = tmp_path / "s"
    # later options win: the bad value overrides the good one of FAST_ARGS
    refused(capsys, ["sweep", "--out", str(out), "--log10-mass-ratios=-1",
                     "--log10-velocity-ratios=-1", *FAST_ARGS, *args], *words)
    assert not out.exists()  # refused before anything was written


@pytest.mark.parametrize("backend", ["fmu", "core"])
def test_cli_refuses_a_named_fmu_that_does_not_exist(tmp_path, capsys, backend):
    fmu = tmp_path / "missing_dir" / "x.fmu"
    refused(capsys, ["sweep", "--fmu", str(fmu), "--out", str(tmp_path / "s"),
                     "--log10-mass-ratios=-1", "--log10-velocity-ratios=-1", *FAST_ARGS,
                     "--backend", backend],
            f"--fmu {fmu} does not exist", "build_fmu.py --outputs none --out")
    assert not fmu.parent.exists() and not (tmp_path / "s").exists()


def test_cli_refuses_an_out_that_is_not_a_writable_folder(tmp_path, capsys):
    (tmp_path / "f").write_text("")
    refused(capsys, ["sweep", "--out", str(tmp_path / "f"), "--log10-mass-ratios=-1",
                     "--log10-velocity-ratios=-1", *FAST_ARGS], "--out", str(tmp_path / "f"))


def test_cli_refuses_an_empty_list(tmp_path):
    # (it used to fall back to the default grid, or the default ladder, unnoticed)
    for bad in (["--log10-mass-ratios=,"], ["--rtols="]):
        with pytest.raises(SystemExit):  # argparse: exit 2 with its usage line
            cli_main(["sweep", "--out", str(tmp_path / "s"), "--log10-velocity-ratios=-1",
                      *FAST_ARGS, *bad])
    assert not (tmp_path / "s").exists()


def test_a_cell_that_raises_is_recorded_as_failed_and_the_rest_finishes(tmp_path, monkeypatch):
    real = sweep_runner.evaluate_cell

    def raising(lm, lv, config):
        if lm == -0.875:
            return 10.0 ** 400  # OverflowError, outside evaluate_cell's own try
        return real(lm, lv, config)

    monkeypatch.setattr(sweep_runner, "evaluate_cell", raising)
    rec = run_sweep(tmp_path / "s", FAST, EASY_M, (-1.0,), jobs=1, progress=False)
    assert rec["status"] == "done" and rec["summary"]["n_ok"] == 1 and rec["summary"]["n_failed"] == 1
    failed = [r for r in read_csv(tmp_path / "s" / "sweep.csv") if r["status"] == "failed"]
    assert len(failed) == 1 and failed[0]["error"].startswith("OverflowError")
    # the row of a cell that raised is built without raising, whatever the cell
    row = sweep_runner.evaluate_failed((400.0, -400.0), FAST, OverflowError("x"))
    assert row["mass_ratio"] == math.inf and row["velocity_ratio"] == 0.0


def test_sweep_json_is_not_left_running_when_the_sweep_raises(tmp_path, monkeypatch):
    def disk_full(path, row):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(sweep_runner, "_append_csv", disk_full)
    with pytest.raises(OSError, match="No space"):
        run_sweep(tmp_path / "s", FAST, (-1.0,), (-1.0,), jobs=1, progress=False)
    meta = json.loads((tmp_path / "s" / "sweep.json").read_text())
    assert meta["status"] == "failed" and "No space" in meta["error"]


def test_row_problems_reads_what_a_sweep_writes_and_flags_the_rest():
    ok = {c: "nan" for c in sweep.FLOAT_COLUMNS}
    ok.update({c: "0" for c in sweep.INT_COLUMNS + sweep.BOOL_COLUMNS}, status="ok")
    assert sweep_store.row_problems(ok) == []
    assert sweep_store.row_problems({**ok, "robustness": ""}) == []  # not recorded by an older sweep
    assert sweep_store.row_problems({**ok, "ke_ratio": ""}) == ["ke_ratio"]
    assert sweep_store.row_problems({**ok, "eta": None}) == ["eta"]  # cut short
    assert sweep_store.row_problems({**ok, "status": "o"}) == ["status"]


def test_sweep_compare_names_a_damaged_sweep_json(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run_sweep(a, FAST, (-1.0,), (-1.0,), jobs=1, progress=False)
    b.mkdir()
    (b / "sweep.csv").write_text((a / "sweep.csv").read_text())
    (b / "sweep.json").write_text((a / "sweep.json").read_text()[:100])
    with pytest.raises(ValueError, match=f"{b / 'sweep.json'} is damaged"):
        sweep.compare_sweeps(a, b)
