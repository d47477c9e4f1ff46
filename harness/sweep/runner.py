"""Running (or resuming) a sweep over worker processes, and its summary."""
from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path

from bistable_absorber.simulation import RTOL_FLOOR

from ..io_checks import ensure_writable_dir
from .cell import (
    DEFAULT_TARGET,
    FLOAT_COLUMNS,
    PAPER_EXPONENTS,
    SWEEP_BACKENDS,
    CellConfig,
    evaluate_cell,
)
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

#: Grid exponents a sweep accepts: |log10(M/M0)|, |log10(V/V0)| <= 4 (M from 19 mg to 1.9 t,
#: V from 0.36 mm/s to 36 km/s; the paper's grid spans -1..0.75), the ratios harness.backends
#: accepts. Far beyond, M and V overflow, or underflow to a zero velocity (KE ratio 0/0).
MAX_ABS_LOG10 = 4.0
#: The smallest rtol each backend honours. The core (and the FMU built on it) refuses rtol below
#: RTOL_FLOOR (bistable_absorber.simulation.validate_rtol); SciPy's solve_ivp (reference) and
#: harness/ode45.py silently raise any rtol below 100 machine epsilons to that value, so a
#: ladder reaching below it would repeat one tolerance and look converged.
MIN_RTOL = {"core": RTOL_FLOOR, "fmu": RTOL_FLOOR, "reference": 100 * sys.float_info.epsilon,
            "ode45": 100 * sys.float_info.epsilon}


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a sweep; its finished cells and sweep.json (status "interrupted") are
    written (``.record``), and a rerun resumes. A KeyboardInterrupt, so that a caller that does
    not handle it stops too."""

    def __init__(self, record: dict):
        super().__init__("sweep interrupted")
        self.record = record


# ---------------------------------------------------------------------------------------------
# worker processes
# ---------------------------------------------------------------------------------------------
def _worker_init(parent_pid: int | None = None) -> None:
    """Worker start.

    * SIGINT is ignored: a terminal's Ctrl-C reaches the whole process group, and the main
      process stops the pool and kills the workers; a worker left to raise KeyboardInterrupt
      would only hand it back as its current cell's result and go on with the next one.
    * The worker dies with its parent (a kill -9 of the sweep used to leave the workers
      computing the grid, and the resource tracker waiting for them, indefinitely). On Linux the
      kernel sends SIGKILL when the parent dies (PR_SET_PDEATHSIG: immediate, even inside
      compiled code that holds the GIL); a thread that watches the parent's pid covers other
      systems, a failed prctl, and a parent that died before prctl was called.
    * Interpreter teardown is skipped at exit (the results are already sent; tearing down a
      process that holds an FMU instance has been seen to abort in glibc)."""
    import atexit
    atexit.register(os._exit, 0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid() if parent_pid is None else parent_pid
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            PR_SET_PDEATHSIG = 1
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass  # the watcher below still works
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="watch-parent").start()


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:  # an orphan is adopted by another process
        time.sleep(0.5)
    os._exit(1)


def _worker(args) -> dict:
    return evaluate_cell(*args)


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: drop its queued cells and kill its workers (shutdown alone lets the
    workers finish every cell already queued)."""
    procs = list((pool._processes or {}).values())  # Python < 3.14 has no public kill_workers
    for p in procs:
        p.kill()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.join(timeout=2)


# ---------------------------------------------------------------------------------------------
# what a sweep accepts
# ---------------------------------------------------------------------------------------------
def check_config(config: CellConfig) -> None:
    """A one-line ValueError for a configuration no cell could run with."""
    if config.backend not in SWEEP_BACKENDS:
        raise ValueError(f"backend = {config.backend!r} is invalid: use one of {SWEEP_BACKENDS}")
    lo = MIN_RTOL[config.backend]
    try:
        rtols = [float(r) for r in config.rtols]
    except (TypeError, ValueError):
        raise ValueError(f"rtols = {config.rtols!r} is invalid: give numbers") from None
    text = ", ".join(f"{r:g}" for r in rtols) or "(none)"
    if not rtols or any(not (lo <= r < 1) for r in rtols):  # NaN fails too
        raise ValueError(f"rtols = {text} is invalid for backend {config.backend}: give one or "
                         f"more values in [{lo!r}, 1)")
    if any(b >= a for a, b in zip(rtols, rtols[1:])):
        raise ValueError(f"rtols = {text} is invalid: the ladder must be strictly decreasing "
                         "(loosest first)")
    if not (math.isfinite(config.eta) and config.eta >= 0):
        raise ValueError(f"eta = {config.eta!r} is invalid: must be a finite number >= 0 [N s/m]")
    if not (math.isfinite(config.target) and config.target > 0):
        raise ValueError(f"target = {config.target!r} is invalid: must be a finite number > 0")
    if not (isinstance(config.ensemble, int) and config.ensemble >= 0):
        raise ValueError(f"ensemble = {config.ensemble!r} is invalid: must be an integer >= 0")
    step = config.ensemble_step
    if config.ensemble and not (math.isfinite(step) and 0 < step * config.ensemble < 1):
        raise ValueError(f"ensemble_step = {step!r} is invalid: must be > 0 with ensemble * step "
                         f"< 1 (V * (1 + k*step) > 0 for |k| <= {config.ensemble})")
    u = config.uncertainty  # (certify.local_distribution refuses the same, but cell by cell)
    if u and not (math.isfinite(u) and 0 < u < 1):
        raise ValueError(f"uncertainty = {u!r} is invalid: give a relative uncertainty in (0, 1), "
                         "e.g. 0.01 for +-1 %")
    if u and not (isinstance(config.samples, int) and config.samples >= 2):
        raise ValueError(f"samples = {config.samples!r} is invalid: give an integer >= 2")


def grid_cells(m_exponents, v_exponents) -> list[tuple]:
    """The cells (log10 M/M0, log10 V/V0) of a grid; a one-line ValueError for a bad exponent.
    A repeated value is taken once (it would compute, and write, the same cell twice)."""
    axes = []
    for name, values in (("log10_mass_ratios", m_exponents),
                         ("log10_velocity_ratios", v_exponents)):
        try:
            values = [float(x) for x in values]
        except (TypeError, ValueError):
            raise ValueError(f"{name} = {values!r} is invalid: give numbers") from None
        if not values:
            raise ValueError(f"{name} is empty: give one or more values")
        for x in values:
            if not (abs(x) <= MAX_ABS_LOG10):  # NaN fails too
                raise ValueError(f"{name}: {x:g} is invalid: each value must be finite and "
                                 f"within +-{MAX_ABS_LOG10:g} (a ratio between "
                                 f"10^-{MAX_ABS_LOG10:g} and 10^{MAX_ABS_LOG10:g})")
        unique: dict = {}
        for x in values:
            unique.setdefault(_cell_key(x, 0)[0], x)
        axes.append(list(unique.values()))
    return [(lm, lv) for lm in axes[0] for lv in axes[1]]


#: The paper's range on both axes: 10^-1 .. 10^0.75 in 0.125-decade steps (PAPER_EXPONENTS).
PAPER_RANGE = (PAPER_EXPONENTS[0], PAPER_EXPONENTS[-1])
PAPER_STEP = 0.125
#: The finest --grid-step: 0.125 / 64 (897 points per axis).
MAX_REFINE = 64


def step_exponents(step: float) -> tuple:
    """The paper's range 10^-1 .. 10^0.75 in steps of ``step`` decades, which must divide the
    paper's 0.125 (0.0625, 0.03125, 0.125/3, ...): the grid then holds every paper point, with
    the same value (-1 + 0.125 j, bit for bit), and ``0.125 / step - 1`` points between two of
    them. A one-line ValueError otherwise."""
    try:
        step = float(step)
    except (TypeError, ValueError):
        raise ValueError(f"grid_step = {step!r} is invalid: give a number") from None
    k = round(PAPER_STEP / step) if math.isfinite(step) and step > 0 else 0
    if not (1 <= k <= MAX_REFINE and math.isclose(PAPER_STEP / k, step, rel_tol=1e-9)):
        raise ValueError(f"grid_step = {step!r} is invalid: give 0.125 / k for a whole k from 1 "
                         f"to {MAX_REFINE} (0.125, 0.0625, 0.03125, ...), so that the grid keeps "
                         "the paper's points")
    lo, hi = PAPER_RANGE
    n = round((hi - lo) / PAPER_STEP) * k
    # -1 + (0.125 i) / k: 0.125 i is exact, so a paper point (i = j k) is -1 + 0.125 j exactly
    return tuple(lo + (PAPER_STEP * i) / k for i in range(n + 1))


# ---------------------------------------------------------------------------------------------
# the sweep
# ---------------------------------------------------------------------------------------------
def run_sweep(out_dir: str | Path, config: CellConfig, m_exponents=PAPER_EXPONENTS,
              v_exponents=PAPER_EXPONENTS, jobs: int | None = None, fresh: bool = False,
              progress: bool = True, label: str | None = None, executor=None,
              scheduler: str | None = None) -> dict:
    """Run (or resume) a sweep into out_dir; returns the JSON record (also DIR/sweep.json).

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
    cells = grid_cells(m_exponents, v_exponents)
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
        config = dataclasses.replace(config, fmu_path=str(ensure_sweep_fmu(config.fmu_path)))
    out = ensure_writable_dir(out_dir)
    with executor if owned else contextlib.nullcontext(), sweep_lock(out):
        return _run_locked(out, config, cells, executor, fresh, progress, label)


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
    if "eta" in row and not math.isclose(row["eta"], config.eta, rel_tol=1e-12, abs_tol=0.0):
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
        key = row_key(raw)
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


def _in_order(rows: list[dict]) -> list[dict]:
    """Rows sorted by cell; rows whose cell does not parse last, as they came."""
    return sorted(rows, key=lambda r: (row_key(r) is None, row_key(r) or (0.0, 0.0)))


def _run_locked(out: Path, config: CellConfig, cells: list, executor, fresh: bool,
                progress: bool, label: str | None) -> dict:
    from bistable_absorber import UNDAMPED
    csv_path, json_path = out / "sweep.csv", out / "sweep.json"
    keys = [_cell_key(*c) for c in cells]
    kept, done, stale, previous_wall = [], {}, {}, 0.0
    if csv_path.exists() and not fresh:
        kept, done, stale, previous_wall = _resume(csv_path, json_path, config, set(keys))
    results = dict(done)
    executor.start(config)  # (a cluster is reached after the cheap checks above)
    where = executor.describe()
    jobs = where["jobs"]

    def grid_rows():
        return [results.get(k) or stale[k] for k in keys if k in results or k in stale]

    # rewritten before appending: a row cut short by a crash, or an older header, would
    # otherwise run into the rows appended next
    write_csv(csv_path, _in_order(kept + grid_rows()))
    todo = [c for c, k in zip(cells, keys) if k not in done]
    record = {
        "command": "sweep", "label": label, "argv": sys.argv,
        "config": config.key(),
        "grid": {"log10_mass_ratio": list(dict.fromkeys(c[0] for c in cells)),
                 "log10_velocity_ratio": list(dict.fromkeys(c[1] for c in cells)),
                 "n_cells": len(cells)},
        "csv_rows_outside_grid": len(kept),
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
        "jobs": jobs, "executor": where, "status": "running",
    }
    write_json(json_path, record)

    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(cells), initial=len(cells) - len(todo), unit="cell",
                   desc=label or f"sweep {config.backend}", file=sys.stderr, dynamic_ncols=True)

    def take(row):
        results[_cell_key(row["log10_mass_ratio"], row["log10_velocity_ratio"])] = row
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
        write_csv(csv_path, _in_order(kept + grid_rows()))
        rows = _in_order(list(results.values()))
        new_rows = [r for k, r in results.items() if k not in done]
        n_pairs = sum(int(r.get("n_pairs", 0) or 0) for r in new_rows)
        cell_s = sum(float(r.get("wall_s", 0.0) or 0.0) for r in new_rows)
        wall = time.perf_counter() - start
        record["timing"] = {
            "wall_s_this_run": wall, "wall_s_total": previous_wall + wall,
            "cells_this_run": len(new_rows), "cells_resumed": len(done),
            "cells_left": len(cells) - len(results),
            "pairs_this_run": n_pairs, "simulations_this_run": 2 * n_pairs,
            "cell_seconds_sum": cell_s,
            "seconds_per_pair": cell_s / n_pairs if n_pairs else None,
            "jobs": jobs, "executor": where.get("kind", "local"),
        }
        record["summary"] = summarize(rows, config.target)
        write_json(json_path, record)
    if record["status"] == "interrupted":
        raise SweepInterrupted(record)
    return record


def _run_here(todo: list, config: CellConfig, take) -> None:
    for c in todo:
        try:
            row = evaluate_cell(c[0], c[1], config)
        except Exception as exc:  # evaluate_cell records what it expects; anything else too
            row = evaluate_failed(c, config, exc)
        take(row)


def _run_pool(todo: list, config: CellConfig, jobs: int, take) -> None:
    pending = list(todo)
    for _ in range(2):  # a worker that dies takes its pool down: retry once
        if not pending:
            break
        pool = ProcessPoolExecutor(max_workers=min(jobs, len(pending)),
                                   mp_context=get_context("spawn"), initializer=_worker_init,
                                   initargs=(os.getpid(),))
        try:
            futures = {pool.submit(_worker, (c[0], c[1], config)): c for c in pending}
            broken = []
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                except BrokenProcessPool:
                    broken.append(futures[fut])
                    continue
                except Exception as exc:  # pickling, or a cell that raised: record and go on
                    row = evaluate_failed(futures[fut], config, exc)
                take(row)
        except BaseException:  # Ctrl-C above all: stop now, not after the queued cells
            _kill_pool(pool)
            raise
        pool.shutdown()
        pending = broken
    for c in pending:
        take(evaluate_failed(c, config, RuntimeError("worker process died (twice)")))


def _pow10(x: float) -> float:
    try:
        return 10.0 ** x
    except OverflowError:
        return math.inf


def evaluate_failed(cell, config: CellConfig, exc: Exception) -> dict:
    """The row of a cell that raised; never raises itself."""
    row = {c: float("nan") for c in FLOAT_COLUMNS}
    row.update(log10_mass_ratio=cell[0], log10_velocity_ratio=cell[1], mass_ratio=_pow10(cell[0]),
               velocity_ratio=_pow10(cell[1]), eta=config.eta, backend=config.backend,
               status="failed", error=f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500],
               converged=False, sensitive=False, ensemble_n=0, n_pairs=0, rtol_ladder="",
               ke_ratio_ladder="")
    row["flag"] = "failed: " + row["error"]
    return row


def _count(values) -> dict:
    out: dict = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return out


def summarize(rows: list[dict], target: float = DEFAULT_TARGET) -> dict:
    """Counts and extremes of a sweep's rows."""
    ok = [r for r in rows if r.get("status") == "ok"]
    flagged = [r for r in rows if r.get("flag")]
    sensitive = [r for r in ok if r.get("sensitive")]
    reasons: dict = {}
    for r in flagged:
        kind = r["flag"].split(":")[0]
        reasons[kind] = reasons.get(kind, 0) + 1

    def cell(r, key="ke_ratio"):
        return {"log10_mass_ratio": r["log10_mass_ratio"],
                "log10_velocity_ratio": r["log10_velocity_ratio"], "ke_ratio": r[key],
                "ensemble_mean": r.get("ensemble_mean"), "robustness": r.get("robustness"),
                "convergence": r.get("convergence"), "flag": r.get("flag", "")}

    finite = [r for r in ok if math.isfinite(r["ke_ratio"])]
    out = {
        "n_cells": len(rows), "n_ok": len(ok), "n_failed": len(rows) - len(ok),
        "target": target,
        "n_flagged": len(flagged), "flag_reasons": reasons,
        "flagged_cells": [[r["log10_mass_ratio"], r["log10_velocity_ratio"], r["flag"]]
                          for r in flagged],
        "n_sensitive": len(sensitive),
        "n_converged": sum(1 for r in ok if r.get("converged")),
        "max_convergence_unflagged": max((r["convergence"] for r in ok if not r.get("flag")),
                                         default=None),
        "max_robustness": max((r["robustness"] for r in ok if math.isfinite(r["robustness"])),
                              default=None),
        "max_energy_error": max((r["energy_error"] for r in ok), default=None),
        "n_bistable_better": sum(1 for r in finite if r["ke_ratio"] > 1),
        "verdicts": _count(r.get("verdict", "") for r in ok),
        "rtol_needed": {f"{k:g}": v for k, v in sorted(
            _count(r["rtol"] for r in ok if math.isfinite(r["rtol"])).items(), reverse=True)},
    }
    loc = [r for r in ok if math.isfinite(r.get("local_median", float("nan")))]
    if loc:
        out["local"] = {"uncertainty": loc[0]["local_uncertainty"], "n_cells": len(loc),
                        "samples_per_cell": max(int(r["local_n"]) for r in loc),
                        "n_samples_unconverged": sum(int(r["local_n"]) - int(r["local_n_converged"])
                                                     for r in loc),
                        "best_median": cell(max(loc, key=lambda r: r["local_median"]),
                                            "local_median"),
                        "widest_band": cell(max(loc, key=lambda r: r["local_p90"] / r["local_p10"]),
                                            "local_median")}
    if finite:
        out["best"] = cell(max(finite, key=lambda r: r["ke_ratio"]))
        out["worst"] = cell(min(finite, key=lambda r: r["ke_ratio"]))
        ens = [r for r in finite if math.isfinite(r.get("ensemble_mean", float("nan")))]
        if ens:
            out["best_ensemble_mean"] = cell(max(ens, key=lambda r: r["ensemble_mean"]),
                                             "ensemble_mean")
            out["worst_ensemble_mean"] = cell(min(ens, key=lambda r: r["ensemble_mean"]),
                                              "ensemble_mean")
    return out


def _where(record: dict) -> str:
    """Where a sweep's cells ran, for its summary."""
    t, ex = record.get("timing", {}), record.get("executor") or {}
    if ex.get("kind") == "dask":
        return (f"Dask {ex.get('scheduler')}: {ex.get('workers')} workers, "
                f"{ex.get('jobs')} threads")
    return f"{t.get('jobs', ex.get('jobs'))} processes"


def format_summary(record: dict) -> str:
    s, t, c = record["summary"], record.get("timing", {}), record["config"]
    lines = [f"sweep: {s['n_cells']} cells ({s['n_ok']} ok, {s['n_failed']} failed), backend "
             f"{c['backend']}, eta {c['eta']:g} N s/m, rtol ladder "
             f"{', '.join(f'{r:g}' for r in c['rtols'])}, ensemble "
             + (f"{2 * c['ensemble'] + 1} impacts (V * (1 + k*{c['ensemble_step']:g}))"
                if c["ensemble"] else "none")]
    if record.get("status") == "interrupted":
        lines.append(f"  interrupted: {t['cells_left']} of {record['grid']['n_cells']} cells not run")
    if record.get("csv_rows_outside_grid"):
        lines.append(f"  sweep.csv also keeps {record['csv_rows_outside_grid']} rows outside this "
                     "grid (from earlier sweeps)")
    lines.append(f"  convergence <= {s['target']:g}: {s['n_converged']} cells; flagged: "
                 f"{s['n_flagged']} ({', '.join(f'{k} {v}' for k, v in s['flag_reasons'].items()) or 'none'})")
    if s.get("verdicts"):
        lines.append("  verdicts: " + ", ".join(f"{k} {v}" for k, v in s["verdicts"].items())
                     + "; tolerance needed: " + ", ".join(f"rtol {k}: {v}"
                                                          for k, v in s["rtol_needed"].items()))
    if s.get("local"):
        lo = s["local"]
        b, w = lo["best_median"], lo["widest_band"]
        lines.append(f"  local distribution over M, V within +-{lo['uncertainty']:g} "
                     f"({lo['samples_per_cell']} samples per cell, {lo['n_samples_unconverged']} "
                     f"samples unconverged): best median {b['ke_ratio']:.4g} at "
                     f"(10^{b['log10_mass_ratio']:g}, 10^{b['log10_velocity_ratio']:g}); widest "
                     f"p10-p90 band at (10^{w['log10_mass_ratio']:g}, 10^{w['log10_velocity_ratio']:g})")
    for lm, lv, reason in s["flagged_cells"][:30]:
        lines.append(f"    flagged (10^{lm:g}, 10^{lv:g}): {reason}")
    if len(s["flagged_cells"]) > 30:
        lines.append(f"    ... and {len(s['flagged_cells']) - 30} more (see sweep.csv)")
    mr = s.get("max_robustness")
    lines.append(f"  robustness > {s['target']:g} (sensitive, hatched): {s['n_sensitive']} cells; "
                 f"largest spread {mr:.3g}" if mr is not None else "  robustness: not measured "
                 "(no ensemble)")
    for key, name in (("best", "best"), ("worst", "worst")):
        if key in s:
            b = s[key]
            lines.append(f"  {name}: KE ratio {b['ke_ratio']:.4g} at M/M0 = 10^{b['log10_mass_ratio']:g}, "
                         f"V/V0 = 10^{b['log10_velocity_ratio']:g} (ensemble mean "
                         f"{b['ensemble_mean']:.4g}, spread {b['robustness']:.2g}, convergence "
                         f"{b['convergence']:.2g})")
    if "best_ensemble_mean" in s:
        b = s["best_ensemble_mean"]
        lines.append(f"  best ensemble mean: {b['ke_ratio']:.4g} at (10^{b['log10_mass_ratio']:g}, "
                     f"10^{b['log10_velocity_ratio']:g})")
    me = s.get("max_energy_error")
    lines.append(f"  bistable better than linear (ratio > 1) in {s['n_bistable_better']} cells; "
                 f"largest energy-balance error " + (f"{me:.2g}" if me is not None else "–"))
    if t:
        spp = t.get("seconds_per_pair")
        lines.append(f"  time: {t['wall_s_this_run']:.1f} s wall this run ({t['cells_this_run']} cells, "
                     f"{t['simulations_this_run']} simulations, {_where(record)}"
                     + (f", {spp:.3f} s per pair per process" if spp else "")
                     + f"); {t['cells_resumed']} cells resumed; total {t['wall_s_total']:.1f} s")
    return "\n".join(lines)


