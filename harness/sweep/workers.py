"""The local pool's worker processes (LocalPool with jobs > 1, harness/sweep/runner.py): how a
worker starts and dies with its parent, the pool that runs the cells with one retry when a
worker dies, and the row of a cell that raised (also Dask's, harness/sweep/dask_runner.py)."""
from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context

from .cell import FLOAT_COLUMNS, CellConfig, evaluate_cell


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
    """evaluate_cell of (cell, config): the cell's exponents, the config, its axes' values."""
    cell, config = args
    return evaluate_cell(cell[0], cell[1], config, *cell[2:])


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: drop its queued cells and kill its workers (shutdown alone lets the
    workers finish every cell already queued)."""
    procs = list((pool._processes or {}).values())  # Python < 3.14 has no public kill_workers
    for p in procs:
        p.kill()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.join(timeout=2)



def _run_pool(todo: list, config: CellConfig, jobs: int, take) -> None:
    pending = list(todo)
    for _ in range(2):  # a worker that dies takes its pool down: retry once
        if not pending:
            break
        pool = ProcessPoolExecutor(max_workers=min(jobs, len(pending)),
                                   mp_context=get_context("spawn"), initializer=_worker_init,
                                   initargs=(os.getpid(),))
        try:
            futures = {pool.submit(_worker, (c, config)): c for c in pending}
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
    row.update(zip(config.axes, cell[2:]))
    row["flag"] = "failed: " + row["error"]
    return row

