"""The FMU hosted by fmpy in a plain Python process: repeated simulate_fmu calls, clean exit.

Failures of pythonfmu 0.7 hosts, fixed in fmu_src/pythonfmu_fixes.py for every slave of
fmu_src/models/ (through fmu_src/fmu_base.py), each checked
in fresh subprocesses (they are about the whole process, up to its exit):

* repeated ``fmpy.simulate_fmu`` calls in one process: every call extracts the FMU into a new
  folder and deletes it afterwards; pythonfmu re-executes the slave module's text in the
  module already imported (from the deleted folder), which raised and made the second
  ``fmi2Instantiate`` segfault;
* exit: pythonfmu's library releases its static ``PyState`` twice when the process exits
  with it loaded, which corrupted the heap ("corrupted double-linked list", exit status 134,
  in about a third to two thirds of the processes).  A lucky process exits cleanly, so
  several processes are run;
* errors: every exception that leaves a slave method (fmi2Fatal) made pythonfmu release its
  references to the instance, its class and its log queue once too often; the third bad
  fmi2SetReal on one instance crashed the process.
"""
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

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
    from harness.fmu import build as fmubuild
    return fmubuild.build(tmp_path_factory.mktemp("fmu_hosting") / "BistableAbsorber.fmu",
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


ERRORS = r"""
import gc, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

path, class_name, bad_name, good = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4] == "run"
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), instanceName="errors",
                modelIdentifier=md.coSimulation.modelIdentifier)
fmu.instantiate()
inst = next(o for o in gc.get_objects() if type(o).__name__ == class_name)
counts = lambda: (sys.getrefcount(inst), sys.getrefcount(type(inst)), sys.getrefcount(inst.log_queue))
before = counts()
fatal = 0
for k in range(20):
    try:
        fmu.setReal([vr[bad_name]], [-1.0])
    except Exception:
        fatal += 1
    gc.collect()
assert fatal == 20, fatal
assert counts() == before, (before, counts())
if good:  # the instance still works after a reset
    fmu.reset()
    fmu.setupExperiment(startTime=0.0, stopTime=1e-4)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 1e-4)
fmu.terminate()
fmu.freeInstance()
gc.collect()
print("errors survived", flush=True)
"""


@pytest.mark.parametrize("which", ["absorber", "carriage"])
def test_twenty_fatal_errors_leave_reference_counts_and_the_process_intact(fmu, which, tmp_path):
    if which == "absorber":
        path, args = fmu, ["BistableAbsorber", "eta", "run"]
    else:
        from harness.fmu import build as fmubuild
        path = fmubuild.build(tmp_path / "DropCarriage.fmu", model="DropCarriage")
        args = ["DropCarriage", "Mc", "run"]
    proc = subprocess.run([sys.executable, "-c", ERRORS, str(path), *args], capture_output=True,
                          text=True, timeout=300, cwd=str(tmp_path))
    assert proc.returncode == 0, f"exit status {proc.returncode}\n{(proc.stdout + proc.stderr)[-3000:]}"
    assert "errors survived" in proc.stdout
