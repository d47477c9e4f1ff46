"""Running (or resuming) a sweep: run_sweep, the default executor LocalPool, resuming from what
an earlier sweep left in the folder, and the sweep's record (sweep.json).

What a sweep accepts is checked in grid.py, the local pool's worker processes are workers.py's,
the summary is summary.py's; this module ties them together and alone writes the folder."""
from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import time
from pathlib import Path

from ..io_checks import ensure_writable_dir
from .axes import axis_cells, check_points
from .cell import PAPER_EXPONENTS, SWEEP_FMU_LAYERS, CellConfig, evaluate_cell
from .grid import (MAX_ABS_LOG10, MAX_REFINE, MIN_RTOL, PAPER_RANGE, PAPER_STEP,  # noqa: F401
                   check_config, grid_cells, step_exponents)
from .store import (
    _append_csv,
    _cell_key,
    _fmu_info,
    _parse,
    ensure_sweep_fmu,
    read_json,
    read_raw_csv,
    row_key,
    row_problems,
    sweep_lock,
    versions,
    write_csv,
    write_json,
)
from .summary import format_summary, summarize  # noqa: F401
from .workers import _run_pool, _worker, _worker_init, evaluate_failed  # noqa: F401


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a sweep; its finished cells and sweep.json (status "interrupted") are
    written (``.record``), and a rerun resumes. A KeyboardInterrupt, so that a caller that does
    not handle it stops too."""

    def __init__(self, record: dict):
        super().__init__("sweep interrupted")
        self.record = record


def run_sweep(out_dir: str | Path, config: CellConfig, m_exponents=PAPER_EXPONENTS,
              v_exponents=PAPER_EXPONENTS, jobs: int | None = None, fresh: bool = False,
              progress: bool = True, label: str | None = None, executor=None,
              scheduler: str | None = None, axis_values: tuple = ()) -> dict:
    """Run (or resume) a sweep into out_dir; returns the JSON record (also DIR/sweep.json).

    axis_values: one tuple of values per chain axis of config.axes (``sweep --axis``): the
    cells are every (M, V) cell with every combination of them (axes.axis_cells), each point
    checked before anything runs (axes.check_points).

    Resume keeps the finished cells; the rows of DIR/sweep.csv outside this grid stay in it (a
    sweep never deletes a result it did not replace), and rows or a sweep.json computed with
    another configuration are refused. sweep.json describes this grid. One sweep at a time
    holds DIR. Ctrl-C stops the workers at once, writes the finished cells and sweep.json
    (status "interrupted") and raises SweepInterrupted.

    Where the cells run: ``executor`` (an object with start/describe/run, see LocalPool; the
    caller opens and closes it, and may pass it to several sweeps), or ``scheduler`` (a Dask
    scheduler address or "local:N": harness/sweep/dask_runner.py, opened and closed here), or
    by default LocalPool(jobs): worker processes of this machine. Whichever runs them, this
    process alone writes DIR."""
    check_config(config)
    if len(axis_values) != len(config.axes):
        raise ValueError(f"axis_values has {len(axis_values)} axes, config.axes "
                         f"{len(config.axes)} ({', '.join(config.axes) or 'none'}): give one "
                         "tuple of values per axis")
    cells = axis_cells(grid_cells(m_exponents, v_exponents), axis_values)
    if config.axes:
        check_points(cells, config.axes, config.eta, config.reading)
    given = [n for n, v in (("jobs", jobs), ("executor", executor), ("scheduler", scheduler))
             if v is not None]
    if len(given) > 1:
        raise ValueError(f"{' and '.join(given)} are given: give one (jobs is the local pool's "
                         "size; with a scheduler, its workers decide)")
    owned = executor is None  # opened, and closed, here
    if scheduler is not None:
        from .dask_runner import DaskExecutor
        executor = DaskExecutor(scheduler)  # checks the address before anything is written
    elif executor is None:
        executor = LocalPool(jobs)  # checks jobs
    if config.backend == "fmu":
        n_values = axis_values[config.axes.index("N")] if "N" in config.axes else ()
        if config.fmu_path and n_values:
            raise ValueError(f"--fmu {config.fmu_path} and an N axis are both given: an FMU has "
                             "one N; leave out --fmu, and each N runs the harness's sweep build "
                             "of that N (built on first use)")
        config = dataclasses.replace(config, fmu_path=str(ensure_sweep_fmu(config.fmu_path)))
        _build_fmus_of(n_values)
    out = ensure_writable_dir(out_dir)
    with executor if owned else contextlib.nullcontext(), sweep_lock(out):
        return _run_locked(out, config, cells, executor, fresh, progress, label)


def _build_fmus_of(n_values) -> None:
    """The sweep build of every N of an N axis but the sweep FMU's own, built here before the
    cells start (so that workers find them instead of each building its own)."""
    from ..hosts.fmu_backend import fmu_of_n
    for n in dict.fromkeys(n_values):
        if n != SWEEP_FMU_LAYERS:
            fmu_of_n(n)


class LocalPool:
    """The default executor: cells in worker processes of this machine (spawn), jobs of them
    (default: all cores), each holding one FMU instance; jobs = 1 runs them in this process.

    An executor is what run_sweep hands the cells to; it never writes a file. Its interface
    (DaskExecutor in dask_runner.py has the same):

    start(config)  get ready for cells of this configuration (connect, ship the FMU); may be
                   called again for another sweep
    describe()     a JSON-able dict for sweep.json ("kind", "jobs": the cells it runs at once)
    run(todo, config, take)
                   compute the cells [(log10 M/M0, log10 V/V0), ...] and call take(row) in this
                   thread once per cell, as each finishes (a cell that raised: its
                   evaluate_failed row); on Ctrl-C stop the computing at once and re-raise
    close()        release what start took"""

    kind = "local"

    def __init__(self, jobs: int | None = None):
        if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
            raise ValueError(f"jobs = {jobs!r} is invalid: must be an integer >= 1")
        self.jobs = jobs or os.cpu_count() or 1

    def start(self, config: CellConfig | None = None) -> None:
        pass

    def describe(self) -> dict:
        return {"kind": self.kind, "jobs": self.jobs}

    def run(self, todo: list, config: CellConfig, take) -> None:
        if self.jobs == 1:
            _run_here(todo, config, take)
        else:
            _run_pool(todo, config, self.jobs, take)

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _row_mismatch(row: dict, config: CellConfig) -> str:
    """How a row's own configuration columns differ from config ("" if they do not): checked
    row by row, since sweep.json may be missing or belong to another run."""
    for c in ("backend", "reading"):
        want, got = getattr(config, c, None), row.get(c)
        if want is not None and got not in (None, "") and got != want:  # "": an older file
            return f"{c} {got} (this sweep: {want})"
    if "eta" in row and "eta" not in config.axes and not math.isclose(
            row["eta"], config.eta, rel_tol=1e-12, abs_tol=0.0):
        return f"eta {row['eta']:g} N s/m (this sweep: {config.eta:g})"
    return ""


def _differences(old, new: dict) -> str:
    if not isinstance(old, dict):
        return repr(old)
    return "; ".join(f"{k} {old.get(k)!r} there, {new.get(k)!r} here"
                     for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k))


def _resume(csv_path: Path, json_path: Path, config: CellConfig, wanted: set):
    """What an earlier sweep in the folder left: (kept, done, stale, previous_wall).

    kept   raw rows this sweep does not replace: outside its grid, or with unreadable cells
    done   parsed "ok" rows of this grid, by cell: not computed again
    stale  raw rows of this grid that failed or do not parse, by cell: computed again, and kept
           until their new row replaces them"""
    old = read_json(json_path) if json_path.exists() else {}
    if old.get("config") not in (None, config.key()):
        raise ValueError(f"{json_path} holds a sweep with another configuration "
                         f"({_differences(old['config'], config.key())}): use --fresh to "
                         "overwrite it or another --out")
    kept, done, stale, damaged = [], {}, {}, 0
    for raw in read_raw_csv(csv_path):
        key = row_key(raw, config.axes)
        if key is None or row_problems(raw):
            damaged += 1
            if key in wanted:
                stale[key] = raw
            else:
                kept.append(raw)
            continue
        row = _parse(raw)
        mismatch = _row_mismatch(row, config)
        if mismatch:
            raise ValueError(f"{csv_path} holds rows computed with {mismatch}, e.g. cell "
                             f"(10^{key[0]:g}, 10^{key[1]:g}): use --fresh to discard them or "
                             "another --out")
        if key not in wanted:
            kept.append(raw)
        elif row["status"] == "ok":
            done[key] = row
        else:
            stale[key] = raw
    if damaged:
        print(f"warning: {damaged} row(s) of {csv_path} do not parse (cut short or edited): "
              "those in this grid are computed again, the others are kept as they are",
              file=sys.stderr)
    try:
        previous_wall = float(old.get("timing", {}).get("wall_s_total", 0.0) or 0.0)
    except (AttributeError, TypeError, ValueError):
        previous_wall = 0.0
    return kept, done, stale, previous_wall


def _in_order(rows: list[dict], axes: tuple = ()) -> list[dict]:
    """Rows sorted by cell; rows whose cell does not parse last, as they came."""
    blank = (0.0,) * (2 + len(axes))
    return sorted(rows, key=lambda r: (row_key(r, axes) is None, row_key(r, axes) or blank))


def _run_locked(out: Path, config: CellConfig, cells: list, executor, fresh: bool,
                progress: bool, label: str | None) -> dict:
    csv_path, json_path = out / "sweep.csv", out / "sweep.json"
    keys = [_cell_key(*c) for c in cells]
    kept, done, stale, previous_wall = [], {}, {}, 0.0
    if csv_path.exists() and not fresh:
        kept, done, stale, previous_wall = _resume(csv_path, json_path, config, set(keys))
    results = dict(done)
    executor.start(config)  # (a cluster is reached after the cheap checks above)
    where = executor.describe()

    def grid_rows():
        return [results.get(k) or stale[k] for k in keys if k in results or k in stale]

    # rewritten before appending: a row cut short by a crash, or an older header, would
    # otherwise run into the rows appended next
    write_csv(csv_path, _in_order(kept + grid_rows(), config.axes))
    todo = [c for c, k in zip(cells, keys) if k not in done]
    record = _new_record(config, cells, len(kept), where, label)
    write_json(json_path, record)

    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(cells), initial=len(cells) - len(todo), unit="cell",
                   desc=label or f"sweep {config.backend}", file=sys.stderr, dynamic_ncols=True)

    def take(row):
        results[_cell_key(row["log10_mass_ratio"], row["log10_velocity_ratio"],
                          *(row[a] for a in config.axes))] = row
        _append_csv(csv_path, row)
        if bar is not None:
            bar.update(1)
            if row["status"] != "ok":
                bar.write(f"cell ({row['log10_mass_ratio']:g}, {row['log10_velocity_ratio']:g}) "
                          f"failed: {row['error']}")

    # sweep.json never stays "running" once this process is done with it
    try:
        executor.run(todo, config, take)
        record["status"] = "done"
    except KeyboardInterrupt:
        record["status"] = "interrupted"
    except BaseException as exc:
        record.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        raise
    finally:
        if bar is not None:
            bar.close()
        write_csv(csv_path, _in_order(kept + grid_rows(), config.axes))
        new_rows = [r for k, r in results.items() if k not in done]
        record["timing"] = _timing(new_rows, len(done), len(cells) - len(results),
                                   time.perf_counter() - start, previous_wall, where)
        record["summary"] = summarize(_in_order(list(results.values()), config.axes),
                                      config.target, config.axes)
        write_json(json_path, record)
    if record["status"] == "interrupted":
        raise SweepInterrupted(record)
    return record


def _new_record(config: CellConfig, cells: list, n_kept: int, where: dict,
                label: str | None) -> dict:
    """sweep.json as a sweep starts (status "running"; timing and summary come at its end)."""
    from bistable_absorber import UNDAMPED
    return {
        "command": "sweep", "label": label, "argv": sys.argv,
        "config": config.key(),
        "grid": {"log10_mass_ratio": list(dict.fromkeys(c[0] for c in cells)),
                 "log10_velocity_ratio": list(dict.fromkeys(c[1] for c in cells)),
                 **{a: list(dict.fromkeys(c[2 + i] for c in cells))
                    for i, a in enumerate(config.axes)},
                 "n_cells": len(cells)},
        "csv_rows_outside_grid": n_kept,
        "parameters": {**dataclasses.asdict(UNDAMPED.with_(eta_Ns_per_m=config.eta)),
                       **UNDAMPED.derived()},
        "metric": "ke_ratio = max_t KE_{N/2}(linear) / max_t KE_{N/2}(bistable), continuous time",
        "quality": {
            "convergence": "|r_k - r_{k-1}| / |r_k| for the last two tolerances of the ladder",
            "robustness": "(max - min) / |mean| of ke_ratio over V * (1 + k * ensemble_step), "
                          "k = -ensemble..ensemble, at the final tolerance",
            "target": config.target},
        "versions": versions(),
        "fmu": _fmu_info(config.fmu_path) if config.backend == "fmu" else None,
        "jobs": where["jobs"], "executor": where, "status": "running",
    }


def _timing(new_rows: list[dict], n_resumed: int, n_left: int, wall: float,
            previous_wall: float, where: dict) -> dict:
    """sweep.json's "timing": this run's cells (new_rows) and wall time, and the total."""
    n_pairs = sum(int(r.get("n_pairs", 0) or 0) for r in new_rows)
    cell_s = sum(float(r.get("wall_s", 0.0) or 0.0) for r in new_rows)
    return {
        "wall_s_this_run": wall, "wall_s_total": previous_wall + wall,
        "cells_this_run": len(new_rows), "cells_resumed": n_resumed,
        "cells_left": n_left,
        "pairs_this_run": n_pairs, "simulations_this_run": 2 * n_pairs,
        "cell_seconds_sum": cell_s,
        "seconds_per_pair": cell_s / n_pairs if n_pairs else None,
        "jobs": where["jobs"], "executor": where.get("kind", "local"),
    }


def _run_here(todo: list, config: CellConfig, take) -> None:
    for c in todo:
        try:
            row = evaluate_cell(c[0], c[1], config, *c[2:])
        except Exception as exc:  # evaluate_cell records what it expects; anything else too
            row = evaluate_failed(c, config, exc)
        take(row)

