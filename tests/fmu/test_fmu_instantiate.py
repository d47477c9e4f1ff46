"""fmi2Instantiate against what hosts really do (issue "Survive a stateful FMI fuzzer": F3,
F4, F7, F9): odd but valid resource URIs, arguments that are wrong, instantiation and refusals
from several threads at once.  Each in a child process: what crashed must not take the test run
with it.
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
