"""The FMI 3.0 build (build_fmu.py --fmi-version 3, issue 23) through fmpy's FMI 3.0 support:
validation, its modelDescription (arrays of dimension N, the structural parameter, the same
variables as the FMI 2.0 build), the same numbers as the FMI 2.0 build bit for bit
(simulate_fmu), and what only FMI 3.0 has to refuse.  The hostile-input and state tests of
both versions: test_fmu_hostile*.py, test_fmu.py (parametrised); without Python in the host:
tests/harness/hosts/test_chost_fmi3.py."""
from ctypes import byref

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import fmi3Float32, fmi3Float64, fmi3ValueReference
from fmpy.validation import validate_fmu
from fmi_versions import TWO_THREADS

from harness.hosts.fmu_backend import AbsorberFMU

ARRAYS = ("KE", "strain", "KE_max")


def test_fmpy_validates_every_fmi3_build_with_no_problem(default_fmu3, sweep_fmu3, small_fmu3):
    for path in (default_fmu3, sweep_fmu3, small_fmu3):
        assert validate_fmu(str(path)) == [], path


def test_model_description_has_the_fmi2_variables_with_per_layer_arrays(small_fmu, small_fmu3):
    md2, md3 = (read_model_description(str(p)) for p in (small_fmu, small_fmu3))
    assert md3.fmiVersion == "3.0" and md3.coSimulation.modelIdentifier == "BistableAbsorber"
    v3 = {v.name: v for v in md3.modelVariables}
    n = v3["N"]
    assert (n.type, n.causality, n.variability, int(n.start)) == (
        "UInt64", "structuralParameter", "fixed", 10)
    assert v3["time"].causality == "independent"
    for name in ARRAYS:  # one Float64 array of dimension N each, where FMI 2.0 has N scalars
        a = v3[name]
        assert a.type == "Float64" and a.causality == "output"
        assert [d.valueReference for d in a.dimensions] == [n.valueReference]
        assert a.description and a.unit
    same_types = {"Real": "Float64", "Integer": "Int32"}
    scalars2 = [v for v in md2.modelVariables if "[" not in v.name]
    assert [v.name for v in scalars2] == [n for n in v3 if n not in ("time", *ARRAYS)]
    for v in scalars2:  # the same declaration: unit, start, causality, variability
        w = v3[v.name]
        assert (w.unit, w.start, w.causality if v.name != "N" else "calculatedParameter",
                w.variability) == (v.unit, v.start if v.name != "N" else w.start, v.causality,
                                   v.variability), v.name
        assert w.type == ("UInt64" if v.name == "N" else same_types[v.type])
        if v.name != "tolerance":  # its text names the FMI call that gives the tolerance
            assert w.description == v.description
    assert md3.defaultExperiment.stopTime == md2.defaultExperiment.stopTime
    assert {u.variable.name for u in md3.outputs} == {
        v.name for v in md3.modelVariables if v.causality == "output"}
    assert md3.coSimulation.canGetAndSetFMUstate and md3.coSimulation.canSerializeFMUstate


def _flat(result, names):
    return np.concatenate([np.asarray(result[n], dtype=float).reshape(len(result), -1)
                           for n in names], axis=1)


@pytest.mark.parametrize("interval_fraction", [1.0, 0.01])
def test_simulate_fmu_gives_the_fmi2_numbers_bit_for_bit(small_fmu, small_fmu3, interval_fraction):
    md = read_model_description(str(small_fmu))
    stop = float(md.defaultExperiment.stopTime)
    scalars = ["KE_mid_max", "t_KE_mid_max", "E_kinetic", "contact_force", "energy_error"]
    common = dict(stop_time=stop, output_interval=stop * interval_fraction,
                  start_values={"M": 0.02, "V": 3.0, "material": 1, "eta": 0.05})
    elements = [f"{a}[{i}]" for a in ARRAYS for i in range(1, 11)]  # element i: index i - 1
    r2 = simulate_fmu(str(small_fmu), output=scalars + elements, **common)
    r3 = simulate_fmu(str(small_fmu3), output=scalars + list(ARRAYS), **common)
    got, want = _flat(r3, scalars + list(ARRAYS)), _flat(r2, scalars + elements)
    assert got.shape == want.shape == (len(r2), len(scalars) + 30)
    np.testing.assert_array_equal(got, want)  # every output at every communication point
    assert (r3["KE"][-1] > 0).all()


def test_the_default_build_reproduces_the_fmi2_ke_mid_max_bit_for_bit(default_fmu, default_fmu3):
    values = [simulate_fmu(str(p), output=["KE_mid_max"])["KE_mid_max"][-1]
              for p in (default_fmu, default_fmu3)]
    assert values[0] == values[1] and values[0] == pytest.approx(3.863e-3, rel=1e-3)


@pytest.fixture(scope="module")
def small3(small_fmu3):
    f = AbsorberFMU(small_fmu3, instance_name="fmi3")
    yield f
    f.close()


def _refused(f, call, *args, match):
    f.messages.clear()
    with pytest.raises(FMICallException) as err:
        call(*args)
    assert err.value.status == 3, f.messages  # fmi3Error, its message logged as an error
    assert any(s == 3 and match in m for s, m in f.messages), f.messages
    assert not any(s == 4 for s, _ in f.messages), f.messages


def test_fmi3_refusals_are_errors_with_a_message_and_the_instance_stays_usable(small3):
    f, s, vr = small3, small3.fmu.slave, small3.vr
    f.fmu.reset()
    _refused(f, s.setUInt64, [vr["N"]], [5], match="'N' = 5 is refused")
    s.setUInt64([vr["N"]], [10])  # its own value: accepted, nothing changes
    _refused(f, s.setFloat64, [vr["time"]], [1.0], match="'time'")
    # nValues that do not fit the references: pythonfmu3 alone copied past the values
    _refused(f, s.getFloat64, [vr["KE"]], 3, match="nValues = 3")
    _refused(f, s.getFloat64, [vr["M"], vr["V"]], 1, match="nValues = 1")
    values = (fmi3Float32 * 1)()
    refs = (fmi3ValueReference * 1)(vr["M"])
    # functions pythonfmu3 does not implement threw a C++ exception: the host aborted
    _refused(f, s.fmi3GetFloat32, s.component, refs, 1, values, 1, match="no Float32 variables")
    _refused(f, s.fmi3EnterEventMode, s.component, match="no event mode")
    _refused(f, s.fmi3GetContinuousStates, s.component, (fmi3Float64 * 1)(), 1,
             match="Co-Simulation only")
    _refused(f, s.fmi3DoStep, s.component, 0.0, 1e-3, False, None, None, None, None,
             match="NULL")
    assert f.run(0.05, 2.0, stop_time=1e-3)["energy_error"] < 1e-8


def test_time_and_the_experiment_come_through_enter_initialization_mode(small3):
    f, s, vr = small3, small3.fmu.slave, small3.vr
    f.fmu.reset()
    s.setFloat64([vr["M"], vr["V"]], [0.05, 2.0])
    s.enterInitializationMode(tolerance=1e-6, startTime=0.5, stopTime=0.502)
    s.exitInitializationMode()
    assert s.getFloat64([vr["time"]]) == [0.5]
    s.doStep(0.5, 1e-3)
    assert s.getFloat64([vr["time"]]) == [0.501]
    steps_coarse = s.getInt32([vr["solver_steps"]])[0]
    f.messages.clear()
    with pytest.raises(FMICallException):  # stopTime 0.502 was given: a step past it
        s.doStep(0.501, 2e-3)
    assert any("past stopTime" in m for _, m in f.messages)
    f.fmu.reset()
    assert f.run(0.05, 2.0, stop_time=1e-3, rtol=1e-12)  # a finer tolerance takes more steps
    s.setFloat64([vr["M"], vr["V"]], [0.05, 2.0])
    s.enterInitializationMode(tolerance=1e-12, startTime=0.5, stopTime=0.502)
    s.exitInitializationMode()
    s.doStep(0.5, 1e-3)
    assert s.getInt32([vr["solver_steps"]])[0] > steps_coarse
    f.fmu.reset()


def test_a_wrong_instantiation_token_or_event_mode_is_refused(small_fmu3, tmp_path):
    from fmpy import extract
    from fmpy.fmi3 import FMU3Slave
    md = read_model_description(str(small_fmu3))
    unzipdir = extract(str(small_fmu3), unzipdir=str(tmp_path / "x"))
    logged = []
    for token, event_mode, why in ((md.guid, True, "eventModeUsed"),
                                   ("{not-this-one}", False, "instantiationToken")):
        slave = FMU3Slave(guid=token, unzipDirectory=unzipdir, instanceName="wrong",
                          modelIdentifier=md.coSimulation.modelIdentifier)
        with pytest.raises(Exception, match="Failed to instantiate"):
            slave.instantiate(eventModeUsed=event_mode,
                              logMessage=lambda env, status, cat, msg: logged.append(
                                  (status, msg.decode())))
        assert any(s == 3 and why in m for s, m in logged), logged
        slave.freeLibrary()
    slave = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir, instanceName="right",
                      modelIdentifier=md.coSimulation.modelIdentifier)
    slave.instantiate()
    s = slave.getFMUState()
    slave.freeFMUState(s)
    assert not s  # fmi3FreeFMUState set the pointer to NULL
    slave.fmi3FreeFMUState(slave.component, byref(s))  # NULL: ignored
    slave.freeInstance()


def test_a_state_serialized_by_the_fmi2_build_restores_in_the_fmi3_build(small_fmu, small_fmu3):
    # the same model and scene: the same bytes, checked the same way (docs/fmu.md)
    hosts = [AbsorberFMU(p, instance_name=f"cross{i}") for i, p in enumerate((small_fmu, small_fmu3))]
    try:
        for f in hosts:
            f.start(0.0, 4e-3, reals={"M": 0.05, "V": 2.0})
            f.fmu.doStep(0.0, 1e-3)
        f2, f3 = hosts
        saved = f2.fmu.getFMUstate()
        f2.fmu.doStep(1e-3, 2e-3)
        state = f3.fmu.deSerializeFMUstate(f2.fmu.serializeFMUstate(saved))
        f3.fmu.doStep(1e-3, 1e-3)  # wander off first
        f3.fmu.setFMUstate(state)
        f3.fmu.doStep(1e-3, 2e-3)
        names = ("KE_mid_max", "y_impactor", "energy_error")
        assert f3.get(*names) == f2.get(*names)
        f2.fmu.freeFMUstate(saved)
        f3.fmu.freeFMUstate(state)
    finally:
        for f in hosts:
            f.close()


def test_a_host_without_a_logger_gets_the_statuses_and_no_crash(small_fmu3, tmp_path):
    # FMI 3.0 allows logMessage = NULL; pythonfmu3 called it unchecked
    import os
    from fmpy import extract
    from fmpy.fmi3 import (FMU3Slave, fmi3IntermediateUpdateCallback, fmi3InstanceEnvironment,
                           fmi3LogMessageCallback)
    md = read_model_description(str(small_fmu3))
    unzipdir = extract(str(small_fmu3), unzipdir=str(tmp_path / "x"))
    slave = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir, instanceName="no-logger",
                      modelIdentifier=md.coSimulation.modelIdentifier)
    slave.component = slave.fmi3InstantiateCoSimulation(
        b"no-logger", md.guid.encode(), (os.path.join(unzipdir, "resources") + os.sep).encode(),
        False, True, False, False, (fmi3ValueReference * 0)(), 0, fmi3InstanceEnvironment(),
        fmi3LogMessageCallback(), fmi3IntermediateUpdateCallback())
    assert slave.component
    vr = {v.name: v.valueReference for v in md.modelVariables}
    with pytest.raises(FMICallException) as err:
        slave.setFloat64([vr["V"]], [1e300])
    assert err.value.status == 3
    slave.setFloat64([vr["M"], vr["V"]], [0.05, 2.0])
    slave.enterInitializationMode(startTime=0.0, stopTime=1e-3)
    slave.exitInitializationMode()
    slave.doStep(0.0, 1e-3)
    assert slave.getFloat64([vr["energy_error"]])[0] < 1e-8
    slave.terminate()
    slave.freeInstance()


@pytest.mark.parametrize("folder, works", [("a b#ä%[x]", True), ("lit%20eral", False)])
def test_an_fmu_unpacked_where_the_path_needs_care_runs_or_is_refused(small_fmu3, tmp_path,
                                                                     folder, works):
    # FMI 3.0's resourcePath is a native path; pythonfmu3 reads "%20" in it as a space
    from fmpy import extract
    from fmpy.fmi3 import FMU3Slave
    md = read_model_description(str(small_fmu3))
    unzipdir = extract(str(small_fmu3), unzipdir=str(tmp_path / folder))
    slave = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir, instanceName="path",
                      modelIdentifier=md.coSimulation.modelIdentifier)
    logged = []
    log = lambda env, status, cat, msg: logged.append((status, msg.decode()))  # noqa: E731
    if not works:
        with pytest.raises(Exception, match="Failed to instantiate"):
            slave.instantiate(logMessage=log)
        assert any(s == 3 and "'%20'" in m for s, m in logged), logged
        slave.freeLibrary()
        return
    slave.instantiate(logMessage=log)
    slave.enterInitializationMode(startTime=0.0, stopTime=1e-3)
    slave.exitInitializationMode()
    slave.doStep(0.0, 1e-3)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    assert slave.getFloat64([vr["energy_error"]])[0] < 1e-8
    slave.terminate()
    slave.freeInstance()


THREADS3 = r'''
import os, sys
from ctypes import byref, c_double, c_uint32
from fmpy import extract, read_model_description
from fmpy.fmi3 import (FMU3Slave, fmi3Boolean, fmi3Float64, fmi3IntermediateUpdateCallback,
                       fmi3InstanceEnvironment, fmi3LogMessageCallback, fmi3ValueReference)
path = sys.argv[1]
md = read_model_description(path)
unzipdir = extract(path)
fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzipdir, instanceName="probe",
                modelIdentifier=md.coSimulation.modelIdentifier)
log = fmi3LogMessageCallback(lambda env, status, cat, msg: None)
vr = {v.name: v.valueReference for v in md.modelVariables}
def instantiate(name):
    return fmu.fmi3InstantiateCoSimulation(
        name, md.guid.encode(), (os.path.join(unzipdir, "resources") + os.sep).encode(), False,
        False, False, False, (fmi3ValueReference * 0)(), 0, fmi3InstanceEnvironment(), log,
        fmi3IntermediateUpdateCallback()) or None
def initialise(c):
    fmu.fmi3EnterInitializationMode(c, False, 0.0, 0.0, False, 0.0)
    fmu.fmi3ExitInitializationMode(c)
def set_eta(c, value):
    fmu.fmi3SetFloat64(c, (c_uint32 * 1)(vr["eta"]), 1, (c_double * 1)(value), 1)
def do_step(c, t, h):
    e, t_, r, l = fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64()
    fmu.fmi3DoStep(c, t, h, False, byref(e), byref(t_), byref(r), byref(l))
free_instance = fmu.fmi3FreeInstance
''' + TWO_THREADS


def test_refusals_under_two_threads_stay_errors_and_80_concurrent_instantiations_succeed(
        small_fmu3):
    import json
    import subprocess
    import sys
    proc = subprocess.run([sys.executable, "-c", THREADS3, str(small_fmu3)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out == {"fatal": 0, "refused": 1000, "steps": 1000, "instantiated": 80}
