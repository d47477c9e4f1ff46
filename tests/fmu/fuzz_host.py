"""The fuzzer's end of a worker (fuzz_worker.py or, compiled, fuzz_worker.c): a child process
that hosts one FMU and runs the FMI calls it is sent, one line each (the protocol is
fuzz_worker.py's).  A crash or a call that hangs is the worker's death, reported as
``WorkerDied`` with its exit status and the end of its stderr; the next request starts a
fresh worker, which first runs a warm-up (WARM_UP) with a generous timeout, so that the
core's compilation on a cold cache is not taken for a hang.
"""
from __future__ import annotations

import os
import selectors
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).parent
#: the longest one FMI call may take (a hang is a failure, not a slow test)
CALL_TIMEOUT_S = 10.0
#: the longest a new worker's warm-up may take: the first run of the FMU's core in a process
#: compiles it where the compile cache is cold (a fresh machine: tens of seconds)
WARM_UP_TIMEOUT_S = 600.0
#: the warm-up: every path the fuzzer takes through the core, once, on an instance and a state
#: slot of its own (3), forgotten after
WARM_UP = (("new", 3, 0), ("setup", 3, 0, 0.0, 0.0, 0, 0.0), ("enter", 3), ("exit", 3),
           ("step", 3, 0.0, 1e-6), ("gets", 3, 3), ("ser", 3, 3, 3), ("deser", 3, 3, 3),
           ("sets", 3, 3), ("frees", 3, 3), ("free", 3), ("clear", 0))
#: what a host without Python has for an environment (the FMU finds its own Python)
BARE_ENV = {"PATH": "/usr/bin:/bin"}


class WorkerDied(AssertionError):
    """The worker crashed, hung or answered garbage: the FMU failed a host."""


@dataclass
class Reply:
    status: int  # what the FMI function returned
    logged: list  # the statuses of the messages logged during the call
    values: list  # what a getter read (as text: bit-exact comparisons)


def compile_c_worker(build_dir, name: str = "fuzz_worker") -> Path:
    """The C worker ``name``.c of this folder (fuzz_worker: FMI 2.0, fuzz3_worker: FMI 3.0)
    compiled into ``build_dir``; pytest.skip where there is no compiler."""
    import pytest
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler for the C fuzz worker")
    exe = Path(build_dir) / name
    subprocess.run([cc, "-std=c99", "-O1", "-Wall", "-o", str(exe),
                    str(HERE / f"{name}.c"), "-ldl"], check=True, capture_output=True, text=True)
    return exe


class Worker:
    """One worker process for the FMU extracted in ``unzipdir``; ``kind`` "python" (fmpy, in
    this interpreter) or the path of the compiled C worker (run with a bare environment)."""
    #: the calls a fresh worker makes first, with a generous timeout (a subclass for another
    #: FMI version names its own)
    warm_up = WARM_UP

    def __init__(self, kind, unzipdir, model_identifier: str, guid: str):
        if kind == "python":
            self.cmd = [sys.executable, str(HERE / "fuzz_worker.py")]
            self.env = None
        else:
            self.cmd = [str(kind)]
            self.env = BARE_ENV
        self.cmd += [str(unzipdir), model_identifier, guid]
        self.proc = None
        self.starts = 0  # how many worker processes have run
        self.requests = []  # since the worker started: what a report of its death shows

    def start(self):
        self._stderr = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self._stderr, env=self.env, text=True, bufsize=1)
        self.requests = []
        self.starts += 1
        for words in self.warm_up:  # so that no fuzzed call pays for compiling the core
            self.call(*words, timeout=WARM_UP_TIMEOUT_S)

    def call(self, *words, timeout: float = CALL_TIMEOUT_S) -> Reply:
        """Send one request; its reply, or WorkerDied (none within ``timeout`` s: a hang)."""
        self.ensure_started()
        line = " ".join(str(w) for w in words)
        self.requests.append(line)
        try:
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            self._died("could not send")
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        ready = sel.select(timeout)
        sel.close()
        if not ready:
            self._died(f"no reply within {timeout:g} s (a hang)")
        answer = self.proc.stdout.readline()
        if not answer:
            self._died("it exited")
        words = answer.split()
        try:
            status = int(words[0])
            logged = [] if words[1] == "-" else [int(s) for s in words[1].split(",")]
        except (IndexError, ValueError):
            self._died(f"garbled reply {answer!r}")
        if status < 0:
            raise AssertionError(f"the worker refused the request {line!r}: {answer!r}")
        return Reply(status, logged, words[2:])

    def _died(self, how):
        proc, self.proc = self.proc, None
        proc.kill()
        rc = proc.wait()
        self._stderr.seek(0)
        err = self._stderr.read().decode(errors="replace")[-3000:]
        raise WorkerDied(f"worker {how}; exit status {rc} after the requests\n  "
                         + "\n  ".join(self.requests[-40:]) + f"\nstderr:\n{err}")

    def ensure_started(self):
        if self.proc is None or self.proc.poll() is not None:
            self.start()

    def close(self):
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
                self.proc.wait(timeout=CALL_TIMEOUT_S)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
        self.proc = None
