"""Hostile saved states and instance lifecycles (issue 14), in child processes whose exit
status counts: a saved state of another FMU (N = 10 into N = 100), or one with an array cut
short, was accepted by fmi2SetFMUstate and the next fmi2DoStep wrote past the integrator's
arrays ("double free or corruption", SIGSEGV); a state without its parameters was fmi2Fatal
(KeyError).  Now every key, size, dtype and value is checked against the instance
(ChainSimulation.check_state, fmu_base.SlaveBase._set_fmu_state and
BistableAbsorber.check_model_state): fmi2Error with a message, the instance unchanged.  And
every fmi2Instantiate leaked ~175 kB (pythonfmu kept each instantiation's slave class and
module alive): pythonfmu_fixes.slave_class / finish_second_run.  (The calls' order and
values: test_fmu_hostile.py.)  Both run against the FMI 2.0 and the FMI 3.0 build
(``hostile_fmus`` is parametrised: tests/fmi_versions.py).
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bistable_absorber import UNDAMPED
from fmi_versions import IDS, VERSIONS, fmu_path, words
from harness.hosts.fmu_backend import AbsorberFMU

ROOT = Path(__file__).resolve().parents[2]
V0 = UNDAMPED.V0_m_per_s


def _python(script, *args, timeout=300):
    """Run ``script`` in a fresh Python process (repository root as cwd); (status, output)."""
    proc = subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=str(ROOT), env=dict(os.environ))
    return proc.returncode, proc.stdout, proc.stderr


# ---------------------------------------------------------------------------------------------
# 1. saved states: checked against the instance before anything changes
# ---------------------------------------------------------------------------------------------
STATES = r'''
import io, json, sys
import numpy as np
from fmpy.fmi1 import FMICallException
from harness.hosts.fmu_backend import AbsorberFMU

big_path, small_path, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
T, H = 4e-3, 1e-3


def start(f):
    f.fmu.setupExperiment(startTime=0.0, stopTime=T)
    f.fmu.setReal([f.vr["M"], f.vr["V"]], [0.05, 2.0])
    f.fmu.enterInitializationMode()
    f.fmu.exitInitializationMode()


def blob(f):
    s = f.fmu.getFMUstate()
    data = f.fmu.serializeFMUstate(s)
    f.fmu.freeFMUstate(s)
    return data


def edit(data, arrays=(), meta=None):
    """The serialized state with arrays changed (fn(array), None: removed) and its JSON part
    replaced by meta(json)."""
    with np.load(io.BytesIO(data)) as z:
        d = {k: z[k] for k in z.files}
    m = json.loads(d["__meta__"].tobytes())
    if meta is not None:
        m = meta(m)
    for k, fn in dict(arrays).items():
        v = fn(d[k].copy() if k in d else None)
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    d["__meta__"] = np.frombuffer(json.dumps(m).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **d)
    return buf.getvalue()


def put(m, key, value):
    m = dict(m)
    if value is None:
        m.pop(key, None)
    else:
        m[key] = value
    return m


def sv(i, value):
    def fn(a):
        a[i] = value
        return a
    return fn


def outputs(f):
    names = ("KE_mid_max", "E_kinetic", "y_impactor", "energy_error")
    return f.fmu.getReal([f.vr[n] for n in names])


# one instance at a time: pythonfmu 0.7 logs an exception through the logger of the
# instance created last
small = AbsorberFMU(small_path, "small")
start(small)
small.fmu.doStep(0.0, H)
small_blob = blob(small)
small.close()
big = AbsorberFMU(big_path, "big")
start(big)
big.fmu.doStep(0.0, H)
good = blob(big)  # at t = H
# the straight run from here, for comparison after every refusal
big.fmu.doStep(H, H)
straight = outputs(big)
p = json.loads(np.load(io.BytesIO(good))["__meta__"].tobytes())["params"]
cases = {
    "state of an FMU with N = 10": small_blob,
    "sim.x cut to 5 values": edit(good, {"sim.x": lambda a: a[:5]}),
    "sim.x_old longer": edit(good, {"sim.x_old": lambda a: np.concatenate([a, a])}),
    "sim.K transposed": edit(good, {"sim.K": lambda a: np.ascontiguousarray(a.T)}),
    "sim.F one row short": edit(good, {"sim.F": lambda a: a[:-1]}),
    "sim.ke_max of N = 10": edit(good, {"sim.ke_max": lambda a: a[:11]}),
    "sim.sv cut": edit(good, {"sim.sv": lambda a: a[:5]}),
    "sim._p cut": edit(good, {"sim._p": lambda a: a[:3]}),
    "sim._y_out rows without output times":
        edit(good, {"sim._y_out": lambda a: np.zeros((7, a.shape[1]))}),
    "sim._t_out a scalar": edit(good, {"sim._t_out": lambda a: np.array(0.5)}),
    "sim._out_pos far out": edit(good, {"sim._out_pos": lambda a: np.array([10 ** 9])}),
    "sim._out_pos negative": edit(good, {"sim._out_pos": lambda a: np.array([-3])}),
    "sim.x float32": edit(good, {"sim.x": lambda a: a.astype(np.float32)}),
    "sim.x int64": edit(good, {"sim.x": lambda a: a.astype(np.int64)}),
    "sim.x big-endian": edit(good, {"sim.x": lambda a: a.astype(">f8")}),
    "sim._out_pos float": edit(good, {"sim._out_pos": lambda a: a.astype(float)}),
    "NaN in sim.x": edit(good, {"sim.x": sv(3, np.nan)}),
    "inf in sim.f": edit(good, {"sim.f": lambda a: np.full_like(a, np.inf)}),
    "t_old after t": edit(good, {"sim.sv": sv(2, 1.0)}),
    "negative step count": edit(good, {"sim.sv": sv(6, -1.0)}),
    "next step negative": edit(good, {"sim.sv": sv(1, -1e-3)}),
    "another rtol in sv": edit(good, {"sim.sv": sv(4, 0.5)}),
    "another b1 in _p": edit(good, {"sim._p": sv(0, 1.0)}),
    "a missing array": edit(good, {"sim.F": lambda a: None}),
    "an unknown array": edit(good, {"sim.evil": lambda a: np.zeros(3)}),
    "no params": edit(good, meta=lambda m: put(m, "params", None)),
    "params a list": edit(good, meta=lambda m: put(m, "params", [1, 2])),
    "a parameter missing": edit(good, meta=lambda m: put(m, "params", put(p, "b1", None))),
    "V = 1e300": edit(good, meta=lambda m: put(m, "params", put(p, "V", 1e300))),
    "M = NaN": edit(good, meta=lambda m: put(m, "params", put(p, "M", float("nan")))),
    "M a string": edit(good, meta=lambda m: put(m, "params", put(p, "M", "heavy"))),
    "material 7": edit(good, meta=lambda m: put(m, "params", put(p, "material", 7))),
    "eta negative": edit(good, meta=lambda m: put(m, "params", put(p, "eta", -1.0))),
    "no scene": edit(good, meta=lambda m: put(m, "scene", None)),
    "no fmi2 part": edit(good, meta=lambda m: put(m, "fmi2", None)),
    "an unknown FMI state": edit(good, meta=lambda m: put(
        m, "fmi2", {"state": "flying", "start": 0.0, "time": 0.0})),
    "FMI state without its run": edit(good, meta=lambda m: put(
        m, "fmi2", {"state": "instantiated", "start": 0.0, "time": 0.0})),
    "no sim arrays": edit(good, meta=lambda m: put(m, "has_sim", False)),
    "t_now outside the last step": edit(good, meta=lambda m: put(m, "t_now", 1.0)),
    "rtol 2": edit(good, meta=lambda m: put(m, "rtol", 2.0)),
    "t_stop a string": edit(good, meta=lambda m: put(m, "t_stop", "later")),
    "setup a number": edit(good, meta=lambda m: put(m, "setup", 3)),
    "meta a list": edit(good, meta=lambda m: [m]),
    "not a state": b"\0" * 64,
    "empty": b"",
}
for rep in range(repeats):
    for name, data in cases.items():
        big.messages.clear()
        state = None
        try:  # bytes that are no state are refused here, the rest at fmi2SetFMUstate
            state = big.fmu.deSerializeFMUstate(data)
            big.fmu.setFMUstate(state)
            status = 0
        except FMICallException as exc:
            status = exc.status
        if state is not None:
            big.fmu.freeFMUstate(state)
        logged = [s for s, _ in big.messages]
        print(json.dumps({"case": name, "status": status, "logged": logged,
                          "message": " ".join(m for _, m in big.messages)[:300]}), flush=True)
        # the instance is unchanged and usable: it steps on from where it was (t = 2 H)
        big.fmu.doStep(2 * H, H)
        assert all(np.isfinite(outputs(big)))
        restored = big.fmu.deSerializeFMUstate(good)
        big.fmu.setFMUstate(restored)
        big.fmu.freeFMUstate(restored)
        big.fmu.doStep(H, H)
        assert outputs(big) == straight, (name, outputs(big), straight)
print("states done", flush=True)
'''

#: a state that did not fit corrupted the heap at the next fmi2DoStep (exit 134 or SIGSEGV)
MEMORY_CASES = ("state of an FMU with N = 10", "sim.x cut to 5 values", "sim.x_old longer",
                "sim.K transposed", "sim.ke_max of N = 10", "sim._out_pos far out")
#: what the message names, per case (the rest: "fmi2SetFMUstate" and "invalid"/"not a state")
NAMED = {"state of an FMU with N = 10": "N = 10", "sim.x cut to 5 values": "x has shape (5,)",
         "sim.x float32": "float32", "NaN in sim.x": "non-finite", "no params": "params",
         "V = 1e300": "impact velocity", "a missing array": "missing arrays ['F']",
         "t_old after t": "not in order", "another b1 in _p": "parameter vector",
         "material 7": "material", "no fmi2 part": "'fmi2'"}


@pytest.fixture(scope="module", params=VERSIONS, ids=IDS)
def hostile_fmus(request):
    """(N = 100 without per-layer outputs, N = 10 with all of them, the FMI version)."""
    return (fmu_path(request, "sweep_fmu", request.param),
            fmu_path(request, "small_fmu", request.param), request.param)


def test_states_that_do_not_fit_are_refused_with_fmi2error_and_no_memory_corruption(hostile_fmus):
    big, small, version = hostile_fmus
    rc, out, err = _python(STATES, big, small, 3)
    assert rc == 0, f"exit status {rc}\n{out[-2000:]}\n{err[-3000:]}"
    assert "states done" in out, err[-3000:]
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert len(rows) == 3 * len({r["case"] for r in rows})
    for r in rows:
        assert r["status"] == 3, r                        # fmi2Error, not OK, not fatal
        assert 3 in r["logged"] and 4 not in r["logged"], r
        assert (words("fmi2SetFMUstate", version) in r["message"]
                or words("fmi2DeSerializeFMUstate", version) in r["message"]), r
        assert r["case"] not in NAMED or NAMED[r["case"]] in r["message"], r
    assert set(MEMORY_CASES) <= {r["case"] for r in rows}


def test_check_state_accepts_its_own_states_and_names_a_bad_size():
    from bistable_absorber.simulation import ChainSimulation
    p = UNDAMPED.with_(n_layers=6)
    sim = ChainSimulation(p, "bistable", 0.05, V0, rtol=1e-9, t_stop_s=1e-3)
    sim.advance_to(5e-4)
    state = sim.get_state()
    sim.check_state(state)
    other = ChainSimulation(UNDAMPED.with_(n_layers=5), "bistable", 0.05, V0, rtol=1e-9,
                            t_stop_s=1e-3)
    with pytest.raises(ValueError, match="x has shape"):
        other.set_state(state)
    assert other.t == 0.0  # unchanged


# ---------------------------------------------------------------------------------------------
# 2. no leak per instance
# ---------------------------------------------------------------------------------------------
LEAK = r'''
import gc, json, os, sys, types
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

path, n = sys.argv[1], int(sys.argv[2])
Slave = FMU3Slave if sys.argv[3] == "3" else FMU2Slave
md = read_model_description(path)
unzipdir = extract(path)


def rss_mb():  # the current resident set (ru_maxrss is the peak: it never goes down)
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def cycle():
    fmu = Slave(guid=md.guid, unzipDirectory=unzipdir, instanceName="leak",
                modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    fmu.freeInstance()


def slave_objects():
    return sum(1 for o in gc.get_objects() if isinstance(o, (types.FunctionType, type))
               and str(getattr(o, "__module__", "")).startswith("BistableAbsorber"))


for _ in range(50):  # warm-up: caches, allocator pools
    cycle()
gc.collect()
rss0, obj0, path0 = rss_mb(), slave_objects(), len(sys.path)
for _ in range(n):
    cycle()
gc.collect()
print(json.dumps({"rss_mb": rss_mb() - rss0, "objects": slave_objects() - obj0,
                  "sys_path": len(sys.path) - path0}))
'''


def _leak(fmu, cycles, version=2):
    rc, out, err = _python(LEAK, fmu, cycles, version, timeout=600)
    assert rc == 0, f"exit status {rc}\n{err[-3000:]}"
    res = json.loads(out.strip().splitlines()[-1])
    # before the fix: ~170 MB per 1000 cycles, 73 functions and 2 classes more per cycle;
    # measured since (300 cycles after 50 to warm up): FMI 2.0 1.7-1.8 MB, FMI 3.0 3.0 MB
    # (pythonfmu3's own ~10 kB a cycle, the same with and without this project's code per
    # instance), so the bound is 15 MB per 1000, a tenth of the leak it guards against
    assert res["rss_mb"] < 15.0 * cycles / 1000, res
    assert res["objects"] <= 0 and res["sys_path"] <= 0, res


def test_instantiate_and_free_does_not_leak(hostile_fmus):
    _leak(hostile_fmus[0], 300, hostile_fmus[2])


@pytest.mark.slow
def test_a_thousand_instantiate_and_free_cycles_grow_rss_by_less_than_15_mb(hostile_fmus):
    _leak(hostile_fmus[0], 1000, hostile_fmus[2])
