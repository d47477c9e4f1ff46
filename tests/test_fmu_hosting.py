"""The FMU hosted by fmpy in a plain Python process: repeated simulate_fmu calls, clean exit.

Two failures of pythonfmu 0.7 hosts, both fixed in fmu_src/BistableAbsorber.py, each checked
in fresh subprocesses (they are about the whole process, up to its exit):

* repeated ``fmpy.simulate_fmu`` calls in one process: every call extracts the FMU into a new
  folder and deletes it afterwards; pythonfmu re-executes the slave module's text in the
  module already imported (from the deleted folder), which raised and made the second
  ``fmi2Instantiate`` segfault;
* exit: pythonfmu's library releases its static ``PyState`` twice when the process exits
  with it loaded, which corrupted the heap ("corrupted double-linked list", exit status 134,
  in about a third to two thirds of the processes).  A lucky process exits cleanly, so
  several processes are run.
"""
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # build_fmu.py lives at the top level

HOST = r"""
import sys
import fmpy

fmu, n = sys.argv[1], int(sys.argv[2])
values = []
for k in range(n):
    r = fmpy.simulate_fmu(fmu, stop_time=1e-4, output_interval=1e-4, output=["KE_mid_max", "y_impactor"])
    values.append((float(r["KE_mid_max"][-1]), float(r["y_impactor"][-1])))
    print("call", k, flush=True)
assert len(set(values)) == 1, values  # every call gives the same result
print("all calls done", flush=True)
"""

#: fresh processes for the exit check; before the fix 10 of 30 processes (33 %) aborted at
#: exit, and 0.67 ** 8 = 4 % is the chance that 8 processes miss that
N_PROCESSES = 8


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    import build_fmu
    return build_fmu.build(tmp_path_factory.mktemp("fmu_hosting") / "BistableAbsorber.fmu",
                           outputs=(), warm=False)


def _host(fmu, calls, timeout):
    """Run HOST in a fresh Python process; return (exit status, stdout + stderr)."""
    proc = subprocess.run([sys.executable, "-c", HOST, str(fmu), str(calls)],
                          capture_output=True, text=True, timeout=timeout,
                          cwd=str(Path(fmu).parent), env=dict(os.environ))
    return proc.returncode, proc.stdout + proc.stderr


def test_ten_simulate_fmu_calls_in_one_process(fmu):
    # runs first: a cold numba cache (first run of this core version) is filled here, once
    rc, out = _host(fmu, 10, timeout=600)
    assert rc == 0, f"exit status {rc}\n{out[-3000:]}"
    assert "all calls done" in out
    assert out.count("call ") >= 10


def test_fresh_processes_exit_cleanly(fmu):
    with ThreadPoolExecutor(max_workers=min(N_PROCESSES, os.cpu_count() or 1)) as pool:
        results = list(pool.map(lambda _: _host(fmu, 2, timeout=300), range(N_PROCESSES)))
    failed = [(rc, out) for rc, out in results if rc != 0]
    assert not failed, (f"{len(failed)} of {N_PROCESSES} processes failed; exit statuses "
                        f"{[rc for rc, _ in failed]}; first output:\n{failed[0][1][-3000:]}")
    assert all("all calls done" in out for _, out in results)
