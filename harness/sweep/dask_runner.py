"""The sweep on a Dask cluster (issue 13): the same cells, the same sweep.csv, other machines.

    python -m harness sweep --scheduler tcp://host:8786 ...   # a running cluster
    python -m harness sweep --scheduler local:4 ...           # a LocalCluster of 4 processes

DaskExecutor is run_sweep's second executor beside runner.LocalPool (the same interface:
start, describe, run, close). run_sweep keeps everything that touches the files -- the lock,
resume, the configuration checks, sweep.csv and sweep.json -- in this process, the client, which
is their only writer; the cluster only computes rows.

* One FMU instance per worker process for its lifetime: the FMU file is shipped to every
  worker (a WorkerPlugin, so a worker that joins or is restarted later gets it too) and the
  cell function opens it through fmu_backend.shared_fmu, the per-process cache the local pool
  uses. Cells in one worker process run one at a time (a process lock): one FMU instance is not
  for concurrent calls, and the compiled core holds the GIL anyway. Start workers with
  ``--nthreads 1`` and as many processes as cores (``--nworkers N``).
* Cells are submitted a batch at a time: at most two per worker thread are in the cluster at
  once (one running, one queued behind it), topped up as each finishes, so every worker stays
  busy and the scheduler never holds the whole grid. Rows come back with
  distributed.as_completed and are handed to run_sweep's take(): appended to sweep.csv and
  counted on the progress bar as they finish.
* Faults, as Dask handles them: the cells of a worker that dies are run again on another
  (a cell is written once, when its future completes, so none is lost or written twice); a
  cell that kills its worker distributed.scheduler.allowed-failures + 1 times (default 4), or
  raises, is recorded as failed and the sweep goes on; an interrupted client resumes from
  sweep.csv as a local sweep does. Ctrl-C cancels the futures; a LocalCluster this executor
  started has its worker processes killed at once and is closed. (On a cluster of its own a
  worker finishes the cell it is computing: Dask cannot stop a running task.)
"""
from __future__ import annotations

import asyncio
import dataclasses
import hashlib
import logging
import os
import signal
import sys
import threading
import time
import uuid
from pathlib import Path

from .cell import CellConfig, evaluate_cell
from .workers import evaluate_failed

LOCAL_PREFIX = "local:"
#: How long start() waits for a scheduler to answer, and for its first worker.
CONNECT_TIMEOUT_S = 10.0
WORKER_TIMEOUT_S = 60.0
#: Cells in the cluster per worker thread: one running and one waiting behind it.
CELLS_PER_THREAD = 2
INSTALL_HINT = ("--scheduler needs dask.distributed, an optional extra: "
                "pip install -e '.[distributed]'")


def parse_scheduler(text: str) -> tuple[str, int | str]:
    """("local", N) for "local:N", ("address", ADDRESS) for a scheduler address; a one-line
    ValueError otherwise."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"scheduler = {text!r} is invalid: give a scheduler address "
                         "(tcp://host:8786) or local:N")
    text = text.strip()
    if text.startswith(LOCAL_PREFIX):
        n = text[len(LOCAL_PREFIX):]
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"--scheduler {text} is invalid: local:N needs a number of worker "
                             "processes N >= 1, e.g. local:2")
        return "local", int(n)
    if "://" not in text or text.endswith("://"):
        raise ValueError(f"--scheduler {text} is invalid: give a scheduler address with its "
                         "protocol, e.g. tcp://127.0.0.1:8786, or local:N")
    return "address", text


# ---------------------------------------------------------------------------------------------
# on the workers
# ---------------------------------------------------------------------------------------------
#: One cell at a time in a worker process (its one FMU instance; the core holds the GIL).
_CELL_LOCK = threading.Lock()


def _fmu_name(sha256: str) -> str:
    return f"BistableAbsorber-{sha256[:16]}.fmu"


def _worker_fmu(name: str) -> Path:
    """The shipped FMU on this worker (ShipFMU put it in the worker's local directory)."""
    from distributed import get_worker
    path = Path(get_worker().local_directory) / name
    if not path.is_file():
        raise RuntimeError(f"{name} was not shipped to this worker ({path} is missing)")
    return path


def dask_cell(log10_m: float, log10_v: float, config: CellConfig, fmu_name: str | None,
              values: tuple = ()) -> dict:
    """One cell on a worker: evaluate_cell with the worker's copy of the FMU (``values``: the
    cell's chain axes' values; a point of an N axis other than the shipped FMU's runs the
    worker's own sweep build of that N, built there on first use)."""
    if fmu_name:
        config = dataclasses.replace(config, fmu_path=str(_worker_fmu(fmu_name)))
    with _CELL_LOCK:
        return evaluate_cell(log10_m, log10_v, config, *values)


def _plugins():
    """The worker plugins (defined here so that the module imports without distributed)."""
    from distributed.diagnostics.plugin import UploadFile, WorkerPlugin

    class ShipFMU(UploadFile):
        """distributed's UploadFile, for an FMU: the bytes go to every worker's local
        directory under a name that carries their hash, and are not imported (a .fmu is a zip
        but not a Python package). Registered on the scheduler, so workers that join later
        (or that a nanny restarts) get the file before their first task."""

        def __init__(self, data: bytes, filename: str):  # (not UploadFile's: no file to read)
            self.filename, self.data, self.load = filename, data, False

    class IgnoreSigint(WorkerPlugin):
        """For the worker processes of a LocalCluster this client started: a terminal's Ctrl-C
        reaches the whole process group, and the client stops them itself (DaskExecutor.run);
        left to it, each worker would print a traceback."""

        name = "bistable-absorber-ignore-sigint"

        def setup(self, worker) -> None:
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGINT, signal.SIG_IGN)

    return ShipFMU, IgnoreSigint


# ---------------------------------------------------------------------------------------------
# the client
# ---------------------------------------------------------------------------------------------
class DaskExecutor:
    """Cells on a Dask cluster: an existing one (``scheduler`` = its address) or a LocalCluster
    of N worker processes, one thread each, started here (``scheduler`` = "local:N") and closed
    by close(). Use it as a context manager, for one sweep or several (--etas)."""

    kind = "dask"

    def __init__(self, scheduler: str, log=None):
        self.mode, self.target = parse_scheduler(scheduler)
        self.scheduler = scheduler.strip()
        self.client = None
        self.cluster = None
        self._shipped: dict[str, str] = {}  # sha256 -> name on the workers
        self._log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self._threads_at = (0.0, 0, 0)      # (when, workers, threads)
        self.address = self.dashboard = None

    # -- lifecycle ----------------------------------------------------------------------
    def start(self, config: CellConfig | None = None) -> None:
        if self.client is None:
            self._connect()
        if config is not None and config.backend == "fmu":
            self._ship(config.fmu_path)

    def _connect(self) -> None:
        try:
            import distributed
        except ImportError:
            raise ValueError(INSTALL_HINT) from None
        if self.mode == "local":
            import logging
            self.cluster = distributed.LocalCluster(
                n_workers=self.target, threads_per_worker=1, processes=True,
                host="127.0.0.1", dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
            self.client = distributed.Client(self.cluster)
            self.client.register_plugin(_plugins()[1]())
        else:
            try:
                self.client = distributed.Client(self.target, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError) as exc:
                raise ValueError(f"--scheduler {self.target}: no Dask scheduler answered within "
                                 f"{CONNECT_TIMEOUT_S:g} s ({' '.join(str(exc).split())[:200]}); "
                                 "start one with `dask scheduler` or check the address") from None
            try:
                self.client.wait_for_workers(1, timeout=WORKER_TIMEOUT_S)
            except (TimeoutError, OSError):
                self.close()
                raise ValueError(f"--scheduler {self.target}: the scheduler has no workers "
                                 f"after {WORKER_TIMEOUT_S:g} s; start some with `dask worker "
                                 f"{self.target} --nthreads 1`") from None
        workers, threads = self._size(force=True)
        info = self.client.scheduler_info()
        # (the address given, for a cluster of one's own: a scheduler may report another one of
        # its interfaces)
        self.address = info.get("address", "") if self.cluster is not None else self.target
        dash = "dashboard" in (info.get("services") or {})
        self.dashboard = self.client.dashboard_link if dash else None
        self._log(f"dask: scheduler {self.address} ({'LocalCluster started here' if self.cluster else 'existing cluster'}), "
                  f"{workers} workers, {threads} threads; dashboard "
                  + (self.dashboard or "not served by this scheduler"))
        if threads > workers:
            self._log(f"dask: note: {threads} threads on {workers} workers, but each worker "
                      "process runs one cell at a time (one FMU instance); start workers with "
                      "--nthreads 1 and one process per core (--nworkers N)")

    def _ship(self, fmu_path) -> str:
        """Ship the FMU to the workers (once per content); its name on them."""
        data = Path(fmu_path).read_bytes()
        sha = hashlib.sha256(data).hexdigest()
        if sha not in self._shipped:
            ship, _ = _plugins()
            name = _fmu_name(sha)
            self.client.register_plugin(ship(data, name), name=f"bistable-absorber-fmu-{sha[:16]}")
            self._shipped[sha] = name
        return self._shipped[sha]

    def close(self) -> None:
        client, cluster, self.client, self.cluster = self.client, self.cluster, None, None
        self._shipped.clear()
        if client is not None:
            try:
                client.close()
            except Exception:
                pass
        if cluster is not None:
            try:
                cluster.close()
            except Exception:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- what the cluster offers ------------------------------------------------------------
    def _size(self, force: bool = False) -> tuple[int, int]:
        """(workers, threads) of the cluster now (asked at most once a second)."""
        when, workers, threads = self._threads_at
        if force or time.monotonic() - when > 1.0:
            nthreads = self.client.nthreads()
            workers, threads = len(nthreads), sum(nthreads.values())
            self._threads_at = (time.monotonic(), workers, threads)
        return workers, threads

    def describe(self) -> dict:
        workers, threads = self._size(force=True)
        return {"kind": self.kind, "scheduler": self.address,
                "local_cluster": self.cluster is not None, "workers": workers,
                "jobs": threads, "dashboard": self.dashboard,
                "distributed": _version()}

    # -- the cells --------------------------------------------------------------------------
    def run(self, todo: list, config: CellConfig, take) -> None:
        from distributed import as_completed
        self.start(config)
        fmu_name = self._ship(config.fmu_path) if config.backend == "fmu" else None
        run_id = uuid.uuid4().hex[:12]
        pending = list(reversed(todo))  # popped from the end: grid order
        futures: dict = {}
        done = as_completed()

        def submit() -> None:
            c = pending.pop()
            fut = self.client.submit(dask_cell, c[0], c[1], config, fmu_name, tuple(c[2:]),
                                     pure=False, key=f"sweep-cell-{run_id}-"
                                     + "-".join(repr(x) for x in c))
            futures[fut] = c
            done.add(fut)

        def top_up() -> None:
            _, threads = self._size()
            while pending and len(futures) < CELLS_PER_THREAD * max(1, threads):
                submit()

        try:
            top_up()
            for fut in done:
                c = futures.pop(fut)
                try:
                    row = fut.result()
                # raised on the worker, KilledWorker, or cancelled by another client (a
                # CancelledError is no Exception): record the cell as failed and go on
                except (Exception, asyncio.CancelledError) as exc:
                    row = evaluate_failed(c, config, exc)
                fut.release()
                take(row)
                top_up()
        except BaseException:  # Ctrl-C above all: stop the cluster's work on this sweep now
            self._stop(list(futures))
            raise

    def _stop(self, futures: list) -> None:
        """Cancel the futures; kill the worker processes of a LocalCluster started here (a
        worker inside a compiled call would finish its cell first) and close it.

        The scheduler's own connections to the killed workers then fail in its event loop,
        and distributed logs each such failure with a traceback (seen in CI: a
        CommClosedError from distributed.batched after Ctrl-C); the sweep is being stopped on
        purpose, so distributed's loggers are switched off from here on (this process is
        about to report the interruption and exit)."""
        if self.cluster is not None:
            for name, logger in list(logging.root.manager.loggerDict.items()):
                if name.split(".")[0] == "distributed" and isinstance(logger, logging.Logger):
                    logger.disabled = True
            for nanny in list(getattr(self.cluster, "workers", {}).values()):
                try:
                    nanny.close_gracefully()  # no restart of the process killed next
                    if nanny.pid:
                        os.kill(nanny.pid, signal.SIGKILL)
                except Exception:
                    pass
            self.close()
            return
        try:
            self.client.cancel(futures, force=True)
        except Exception:
            pass


def _version() -> str | None:
    try:
        import distributed
        return distributed.__version__
    except ImportError:
        return None
