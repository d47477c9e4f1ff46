"""fmi2Instantiate against what hosts really do (issue "Survive a stateful FMI fuzzer": F3,
F4, F7, F9): odd but valid resource URIs, arguments that are wrong, instantiation and refusals
from several threads at once; and (issue 31) threads instantiating through their own extractions
of one FMU or of two builds at once (the status shim's process-wide lock, instantiate_lock.c),
and what 5,000 instantiate/free cycles leave behind (pythonfmu_fixes.finish_second_run).  Each
in a child process: what crashed must not take the test run with it.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from fmi_versions import TWO_THREADS

ROOT = Path(__file__).resolve().parents[2]

PRELUDE = r'''
import json, sys, threading
from ctypes import byref
from pathlib import Path
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)
from fmpy.logging import addLoggerProxy
path = sys.argv[1]
md = read_model_description(path)
unzipdir = extract(path)
messages = []
logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: messages.append(
    (int(status), msg.decode(errors="replace"))))
cb = fmi2CallbackFunctions()
cb.logger = logger
cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
addLoggerProxy(byref(cb))
fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="probe")
resources = Path(unzipdir, "resources").as_uri().encode()
guid = md.guid.encode()
vr = {v.name: v.valueReference for v in md.modelVariables}

def instantiate(name=b"x", kind=1, guid=guid, location=resources, logging=0):
    c = fmu.fmi2Instantiate(name, kind, guid, location, byref(cb), 0, logging)
    return c or None
'''

ARGUMENTS = PRELUDE + r'''
out = {}
cases = {
    "valid": {}, "file:/ without authority": {"location": b"file:" + resources[7:]},
    "file://localhost/": {"location": b"file://localhost" + resources[7:]},
    "instanceName NULL": {"name": None}, "instanceName empty": {"name": b""},
    "instanceName not UTF-8": {"name": b"\xff\xfe"}, "fmi2ModelExchange": {"kind": 0},
    "fmuType 7": {"kind": 7}, "another GUID": {"guid": b"{00000000-0000}"}, "GUID NULL": {"guid": None},
    "resourceLocation NULL": {"location": None},
    "another host": {"location": b"file://example.com" + resources[7:]},
    "no resources folder": {"location": resources + b"/nowhere"},
    "a bad escape": {"location": resources + b"%zz"},
}
for case, kwargs in cases.items():
    messages.clear()
    c = instantiate(**kwargs)
    out[case] = {"instance": c is not None, "logged": [s for s, _ in messages],
                 "message": " ".join(m for _, m in messages)[:300]}
    if c is not None:
        fmu.fmi2FreeInstance(c)
print(json.dumps(out))
'''

VALID = ("valid", "file:/ without authority", "file://localhost/")


def _python(script, fmu, env=None, timeout=300):
    proc = subprocess.run([sys.executable, "-c", script, str(fmu)], capture_output=True, text=True,
                          timeout=timeout, cwd=str(ROOT), env=env)
    assert proc.returncode == 0, f"exit status {proc.returncode}\n{proc.stderr[-3000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_f3_f4_valid_uris_instantiate_and_wrong_arguments_are_refused_with_a_message(small_fmu):
    out = _python(ARGUMENTS, small_fmu)
    for case, r in out.items():
        if case in VALID:
            assert r["instance"], (case, r)
        else:  # NULL, with the reason logged as an error (loggingOn off)
            assert not r["instance"] and 3 in r["logged"] and "fmi2Instantiate" in r["message"], (case, r)
    assert "guid" in out["another GUID"]["message"]
    assert "Co-Simulation" in out["fmi2ModelExchange"]["message"]


@pytest.mark.parametrize("folder", ["x_ä", "a#b", "100%", "[x] y"])
def test_f3_an_fmu_unpacked_where_the_path_needs_percent_encoding_runs(small_fmu, folder):
    # fmpy extracts into $TMPDIR: the resource URI then carries %C3%A4, %23, %25, %5B ...
    tmp = Path(tempfile.mkdtemp()) / folder
    tmp.mkdir()
    code = ("import sys; from fmpy import simulate_fmu; "
            "r = simulate_fmu(sys.argv[1], stop_time=1e-3, output=['KE_mid_max']); "
            "print('{\"ke\": %r}' % float(r['KE_mid_max'][-1]))")
    out = _python(code, small_fmu, env=dict(os.environ, TMPDIR=str(tmp)))
    assert out["ke"] >= 0.0


THREADS = PRELUDE + r'''
from ctypes import c_double, c_uint
def initialise(c):
    fmu.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0)
    fmu.fmi2EnterInitializationMode(c)
    fmu.fmi2ExitInitializationMode(c)
def set_eta(c, value):
    fmu.fmi2SetReal(c, (c_uint * 1)(vr["eta"]), 1, (c_double * 1)(value))
def do_step(c, t, h):
    fmu.fmi2DoStep(c, t, h, 0)
free_instance = fmu.fmi2FreeInstance
''' + TWO_THREADS


def test_f7_f9_refusals_under_two_threads_stay_errors_and_80_concurrent_instantiations_succeed(
        small_fmu):
    out = _python(THREADS, small_fmu)
    assert out == {"fatal": 0, "refused": 1000, "steps": 1000, "instantiated": 80}


# ---------------------------------------------------------------------------------------------
# Issue 31: instantiation from several extractions at once, and what each instance leaves behind
# ---------------------------------------------------------------------------------------------
#: One thread per FMU path given (a path given twice: two extractions of the same FMU), each
#: instantiating and freeing ``cycles`` instances through its own extraction, all at once.
#: Prints {"ok", "failed", "errors": the three most frequent fmiError/fmiFatal messages}.
EXTRACTIONS = r'''
import collections, json, os, sys, threading
from ctypes import byref
from pathlib import Path
from fmpy import extract, read_model_description
version, cycles, paths = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
errors, lock = collections.Counter(), threading.Lock()

def note(status, msg):
    if status >= 3:
        with lock:
            errors[msg.decode(errors="replace")[:200]] += 1

def extraction(path):
    """(instantiate(k) -> instance or None, free(instance), what must stay alive)"""
    md, unzipdir = read_model_description(path), extract(path)
    if version == 2:
        from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE,
                               fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE, free)
        from fmpy.logging import addLoggerProxy
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: note(status, msg))
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, instanceName="probe",
                        modelIdentifier=md.coSimulation.modelIdentifier)
        uri, guid = Path(unzipdir, "resources").as_uri().encode(), md.guid.encode()
        return (lambda k: fmu.fmi2Instantiate(b"c%d" % k, 1, guid, uri, byref(cb), 0, 0) or None,
                fmu.fmi2FreeInstance, cb)
    from fmpy.fmi3 import (FMU3Slave, fmi3IntermediateUpdateCallback, fmi3InstanceEnvironment,
                           fmi3LogMessageCallback, fmi3ValueReference)
    log = fmi3LogMessageCallback(lambda env, status, cat, msg: note(status, msg))
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir, instanceName="probe",
                    modelIdentifier=md.coSimulation.modelIdentifier)
    res = (os.path.join(unzipdir, "resources") + os.sep).encode()
    return (lambda k: fmu.fmi3InstantiateCoSimulation(
                b"c%d" % k, md.guid.encode(), res, False, False, False, False,
                (fmi3ValueReference * 0)(), 0, fmi3InstanceEnvironment(), log,
                fmi3IntermediateUpdateCallback()) or None,
            fmu.fmi3FreeInstance, log)

loaded = [extraction(p) for p in paths]
ok, failed = [0] * len(paths), [0] * len(paths)
start = threading.Barrier(len(paths))

def run(i):
    instantiate, free_instance, _ = loaded[i]
    start.wait()
    for k in range(cycles):
        c = instantiate(k)
        if c is None:
            failed[i] += 1
        else:
            ok[i] += 1
            free_instance(c)

threads = [threading.Thread(target=run, args=(i,)) for i in range(len(paths))]
[t.start() for t in threads]
[t.join() for t in threads]
print(json.dumps({"ok": sum(ok), "failed": sum(failed), "errors": dict(errors.most_common(3))}))
'''


def _builds(request, version, which):
    """The FMU paths of ``which``: "same" (one FMU, extracted twice) or "builds" (the N = 10
    build and the N = 10 kinematic-port build)."""
    small = request.getfixturevalue("small_fmu" if version == 2 else "small_fmu3")
    if which == "same":
        return [small, small]
    return [small, request.getfixturevalue("small_drive_fmu" if version == 2 else "small_drive_fmu3")]


def _extractions(version, cycles, paths, threads=1):
    proc = subprocess.run([sys.executable, "-c", EXTRACTIONS, str(version), str(cycles),
                           *[str(p) for p in paths] * threads], capture_output=True, text=True,
                          timeout=600, cwd=str(ROOT))
    # before issue 31's fix: a crash (FMI 3.0: KeyError 'BistableAbsorber3', then a segfault)
    assert proc.returncode == 0, f"exit status {proc.returncode}\n{proc.stderr[-3000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("which", ["same", "builds"])
@pytest.mark.parametrize("version", [2, 3], ids=["fmi2", "fmi3"])
def test_issue31_threads_instantiate_through_their_own_extractions(request, version, which):
    # before the fix (2 threads x 50, FMI 2.0): 15-45 % "[ctor] findClass 'BistableAbsorber'"
    # (fmi2Fatal), FMI 3.0 now and then a crash; each thread's extraction has its own copy of
    # the status shim, whose lock serialised one extraction's instantiations only
    out = _extractions(version, 50, _builds(request, version, which), threads=2)
    assert out == {"ok": 200, "failed": 0, "errors": {}}, out


@pytest.mark.slow
@pytest.mark.parametrize("which", ["same", "builds"])
@pytest.mark.parametrize("version", [2, 3], ids=["fmi2", "fmi3"])
def test_issue31_a_thousand_concurrent_instantiations_across_two_extractions(request, version, which):
    out = _extractions(version, 500, _builds(request, version, which))
    assert out == {"ok": 1000, "failed": 0, "errors": {}}, out


#: ``cycles`` instantiate/free cycles of one extraction after 50 to warm up; prints the growth
#: of the resident set (bytes) at a few cycle counts, and of sys.modules and sys.path.
CYCLES = r'''
import gc, json, os, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
path, version, cycles = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
md = read_model_description(path)
fmu = (FMU3Slave if version == 3 else FMU2Slave)(
    guid=md.guid, unzipDirectory=extract(path), instanceName="cycle",
    modelIdentifier=md.coSimulation.modelIdentifier)

def rss():  # the current resident set (ru_maxrss is the peak)
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

def cycle():
    fmu.instantiate()
    fmu.freeInstance()

for _ in range(50):
    cycle()
gc.collect()
rss0, modules0, path0 = rss(), len(sys.modules), len(sys.path)
growth = {}
for k in range(1, cycles + 1):
    cycle()
    if k in (250, 450, 1000, 2000, 3000, 4000, cycles):
        gc.collect()
        growth[k] = rss() - rss0
print(json.dumps({"rss": growth, "modules": len(sys.modules) - modules0,
                  "sys_path": len(sys.path) - path0}))
'''


@pytest.mark.slow
@pytest.mark.parametrize("version", [2, 3], ids=["fmi2", "fmi3"])
def test_issue31_five_thousand_instantiate_free_cycles_keep_under_half_a_kb_each(request, version):
    # before the fix (FMI 2.0, the default build): +0.7 MB over the first 450 cycles, then
    # +1.23 kB a cycle (6.5 MB at 5,000): pythonfmu's findClass kept a list of the slave class's
    # __mro__, each class's repr and its UTF-8 bytes per fmi2Instantiate
    fmu = request.getfixturevalue("default_fmu" if version == 2 else "default_fmu3")
    proc = subprocess.run([sys.executable, "-c", CYCLES, str(fmu), str(version), "5000"],
                          capture_output=True, text=True, timeout=900, cwd=str(ROOT))
    assert proc.returncode == 0, f"exit status {proc.returncode}\n{proc.stderr[-3000:]}"
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    rss = {int(k): v for k, v in out["rss"].items()}
    assert rss[450] <= 2e6, out
    assert (rss[5000] - rss[1000]) / 4000 <= 500, out
    assert out["modules"] <= 0 and out["sys_path"] <= 0, out
