"""Hostile calls and values (issue 14): a refusal is fmi2Error, nothing changes.  Each test
failed before its fix:

* FMI 2.0's call order and communication time were not checked (a doStep back in time, over
  a gap or after fmi2Terminate returned fmi2OK): pythonfmu_fixes.fmi2_checked;
* fmi2Fatal where FMI 2.0 wants fmi2Error (V = 1e300 overflowing at initialisation, setReal
  on an output or an unknown value reference), a bad step size or a discarded step reported
  with the wrong status, and an overflowed energy balance reported as a zero energy error.

Hostile saved states and the instantiation leak: test_fmu_hostile_states.py.  The absorber's
tests run against the FMI 2.0 and the FMI 3.0 build (``small`` is parametrised; the messages
in each version's words: tests/fmi_versions.py).
"""
import json
import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from bistable_absorber import UNDAMPED
from fmi_versions import IDS, VERSIONS, fmu_path, version_of, words
from harness import cosim
from harness.hosts.fmu_backend import AbsorberFMU

V0 = UNDAMPED.V0_m_per_s


# ---------------------------------------------------------------------------------------------
# 1. FMI 2.0 call order and communication time
# ---------------------------------------------------------------------------------------------
#: the hosts of this module: pythonfmu 0.7 logs an exception of one FMU instance through the
#: logger of the instance created last in the process (also without the status shim), so a
#: message is looked for in all of them
_HOSTS = []


@pytest.fixture(scope="module", params=VERSIONS, ids=IDS)
def small(request):
    f = AbsorberFMU(fmu_path(request, "small_fmu", request.param), instance_name="hostile")
    _HOSTS.append(f)
    yield f
    _HOSTS.remove(f)
    f.close()


def _messages(f):
    return [m for host in {id(h): h for h in _HOSTS + [f]}.values() for m in host.messages]


def _start(f, stop=0.01, M=0.05, V=2.0):
    f.messages.clear()
    f.fmu.setupExperiment(startTime=0.0, stopTime=stop)
    f.fmu.setReal([f.vr["M"], f.vr["V"]], [M, V])
    f.fmu.enterInitializationMode()
    f.fmu.exitInitializationMode()


def _refused(f, call, *args, match, **kwargs):
    """call(*args) returns fmi2Error and logs a message (as fmi2Error) containing ``match``
    (FMI 2.0's words: FMI 3.0's for an FMI 3.0 FMU, fmi3Error)."""
    match = words(match, version_of(f))
    for host in _HOSTS + [f]:
        host.messages.clear()
    with pytest.raises(FMICallException) as err:
        call(*args, **kwargs)
    messages = _messages(f)
    assert err.value.status == 3, (err.value.status, messages)
    assert any(s == 3 and match in m for s, m in messages), messages
    assert not any(s == 4 for s, _ in messages), messages


OUT = ("KE_mid_max", "E_kinetic", "y_impactor", "v_impactor", "energy_error")


def _out(f):
    return f.fmu.getReal([f.vr[n] for n in OUT])


def test_an_error_is_logged_whatever_categories_the_host_asked_for(small):
    # pythonfmu 0.7 and pythonfmu3 0.3.4 alone dropped every message whose category was not
    # in the host's list, an error's included (found on the FMI 3.0 build first)
    small.fmu.reset()
    small.fmu.setDebugLogging(True, ["logAll"])
    _refused(small, small.fmu.setReal, [small.vr["V"]], [-1.0], match="impact velocity")
    small.fmu.setDebugLogging(False, [])
    _refused(small, small.fmu.setReal, [small.vr["V"]], [-1.0], match="impact velocity")
    small.fmu.reset()


def test_do_step_must_start_at_the_current_time_with_a_positive_step(small):
    f, h = small.fmu, 1e-3
    _start(small)
    for k in range(3):
        f.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    straight = _out(small)
    small.fmu.reset()
    _start(small)
    f.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
    _refused(small, f.doStep, currentCommunicationPoint=0.0, communicationStepSize=h,
             match="back in time")
    _refused(small, f.doStep, currentCommunicationPoint=2 * h, communicationStepSize=h,
             match="a gap")
    for bad in (0.0, -h, math.nan, math.inf):
        _refused(small, f.doStep, currentCommunicationPoint=h, communicationStepSize=bad,
                 match="communicationStepSize")
    _refused(small, f.doStep, currentCommunicationPoint=math.nan, communicationStepSize=h,
             match="currentCommunicationPoint")
    # float round-off of a master's own sums is the current time
    f.doStep(currentCommunicationPoint=h * (1 + 1e-15), communicationStepSize=h)
    f.doStep(currentCommunicationPoint=2 * h, communicationStepSize=h)
    assert _out(small) == straight  # the refusals changed nothing
    f.reset()


def test_calls_out_of_order_are_refused_and_reset_starts_over(small):
    f = small.fmu
    f.reset()
    _refused(small, f.doStep, currentCommunicationPoint=0.0, communicationStepSize=1e-3,
             match="not allowed in FMI state 'instantiated'")
    _refused(small, f.exitInitializationMode, match="fmi2ExitInitializationMode")
    _refused(small, f.terminate, match="fmi2Terminate")
    f.setupExperiment(startTime=0.0, stopTime=0.01)
    f.setReal([small.vr["M"], small.vr["V"]], [0.05, 2.0])
    f.enterInitializationMode()
    _refused(small, f.enterInitializationMode, match="'initializationMode'")
    if version_of(small) == 2:  # FMI 3.0 has no setupExperiment: it comes with the call above
        _refused(small, f.setupExperiment, startTime=0.0, stopTime=0.01,
                 match="fmi2SetupExperiment")
    _refused(small, f.doStep, currentCommunicationPoint=0.0, communicationStepSize=1e-3,
             match="fmi2DoStep")
    f.exitInitializationMode()
    _refused(small, f.enterInitializationMode, match="'stepComplete'")
    _refused(small, f.exitInitializationMode, match="'stepComplete'")
    f.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
    f.terminate()
    end = _out(small)
    _refused(small, f.doStep, currentCommunicationPoint=1e-3, communicationStepSize=1e-3,
             match="'terminated'")
    _refused(small, f.terminate, match="'terminated'")
    _refused(small, f.setReal, [small.vr["V"]], [3.0], match="fmi2SetReal")
    assert _out(small) == end  # outputs stay readable
    f.reset()  # back to "instantiated": a whole new run
    _start(small)
    f.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
    assert _out(small) == end
    f.reset()


def test_after_a_discard_only_a_restored_state_steps_on(small):
    """FMI 2.0: after fmi2Discard a step is refused ('stepFailed') until a state is restored.
    FMI 3.0 has no such state: the instance is as before the call, so the same step is
    discarded again (and one from elsewhere refused as at the wrong time)."""
    f = small.fmu
    f.reset()
    _start(small, stop=0.01)
    f.doStep(currentCommunicationPoint=0.0, communicationStepSize=5e-3)
    saved = f.getFMUstate()
    f.reset()  # a run whose integrator cannot complete its first step: a contact too stiff
    f.setupExperiment(startTime=0.0, stopTime=0.01)
    f.setReal([small.vr["K_c"]], [1e300])
    f.enterInitializationMode()
    f.exitInitializationMode()
    for host in _HOSTS:
        host.messages.clear()
    with pytest.raises(FMICallException) as err:
        f.doStep(currentCommunicationPoint=0.0, communicationStepSize=5e-3)
    assert err.value.status == 2  # fmi2Discard, its message logged as a discard (not an error)
    assert [s for s, m in _messages(small) if "integration failed" in m] == [2], _messages(small)
    if version_of(small) == 2:
        _refused(small, f.doStep, currentCommunicationPoint=5e-3, communicationStepSize=1e-3,
                 match="'stepFailed'")
    else:
        _refused(small, f.doStep, currentCommunicationPoint=5e-3, communicationStepSize=1e-3,
                 match="is not the FMU's current time")
        with pytest.raises(FMICallException) as err:
            f.doStep(currentCommunicationPoint=0.0, communicationStepSize=5e-3)
        assert err.value.status == 2
    f.setFMUstate(saved)  # back to the healthy run, across the reset
    f.doStep(currentCommunicationPoint=5e-3, communicationStepSize=5e-3)
    f.freeFMUstate(saved)
    f.terminate()  # from stepComplete
    f.reset()


def _edit_meta(data, **changes):
    """Serialized FMU state ``data`` with keys of its JSON part replaced (a value, or a
    function of the old value)."""
    import io
    with np.load(io.BytesIO(data)) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["__meta__"].tobytes())
    for key, value in changes.items():
        meta[key] = value(meta[key]) if callable(value) else value
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


@pytest.fixture(scope="module")
def carriage(tmp_path_factory):
    from harness.fmu import build as fmubuild
    path = fmubuild.build(tmp_path_factory.mktemp("hostile_carriage") / "DropCarriage.fmu",
                           model="DropCarriage")
    c = cosim.Slave(path, "hostile-carriage")
    _HOSTS.append(c)
    yield c
    c.fmu.freeInstance()


def test_carriage_follows_the_same_rules(carriage):
    c, f = carriage, carriage.fmu
    _refused(c, f.doStep, currentCommunicationPoint=0.0, communicationStepSize=1e-4,
             match="'instantiated'")
    c.start(0.0, 1.0)
    f.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-4)
    _refused(c, f.doStep, currentCommunicationPoint=0.0, communicationStepSize=1e-4,
             match="back in time")
    _refused(c, f.doStep, currentCommunicationPoint=1e-4, communicationStepSize=-1e-4,
             match="communicationStepSize")
    _refused(c, f.enterInitializationMode, match="'stepComplete'")
    _refused(c, f.setReal, [c.vr["F_striker"]], [1.0], match="F_striker")
    _refused(c, f.setReal, [10 ** 6], [1.0], match="unknown")
    good = c.get_state()
    data = f.serializeFMUstate(good)
    c.free_state(good)
    # the same .npz + JSON bytes as the absorber's (fmu_base.SlaveBase), checked the same way
    for params, match in (({"Mc": -1}, "not a state of this FMU"),
                          (lambda p: {**p, "Mc": -1.0}, "parameter Mc = -1.0 is invalid")):
        state = f.deSerializeFMUstate(_edit_meta(data, params=params))
        _refused(c, f.setFMUstate, state, match=match)
        c.free_state(state)
    f.doStep(currentCommunicationPoint=1e-4, communicationStepSize=1e-4)
    f.terminate()
    _refused(c, f.doStep, currentCommunicationPoint=2e-4, communicationStepSize=1e-4,
             match="'terminated'")
    f.reset()
    _refused(c, f.setupExperiment, startTime=1.0, stopTime=0.5, match="must be > startTime")
    c.initialised = False


# ---------------------------------------------------------------------------------------------
# 2. fmi2Error (not fmi2Fatal) for values FMI 2.0 calls errors
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name, value, match", [
    ("V", 1e300, "impact velocity"), ("V", 2e3, "impact velocity"),
    ("M", 1e300, "impactor mass"), ("M", 1e-300, "impactor mass"),
])
def test_impact_outside_its_physical_range_is_refused(small, name, value, match):
    small.fmu.reset()
    small.fmu.setupExperiment(startTime=0.0, stopTime=0.01)
    _refused(small, small.fmu.setReal, [small.vr[name]], [value], match=match)
    small.fmu.reset()


def test_numerical_failure_at_initialisation_is_an_error_and_the_instance_stays_usable(small):
    f = small.fmu
    f.reset()
    f.setupExperiment(startTime=0.0, stopTime=0.01)
    # a layer mass whose derived scales overflow is refused where it is set (the spring law's
    # M0, V0, T_s must exist) ...
    _refused(small, f.setReal, [small.vr["m"]], [5e-324], match="V0_m_per_s")
    # ... one that is finite but 1e298 times lighter than the impactor when the run starts
    f.setReal([small.vr["m"]], [1e-300])
    f.enterInitializationMode()
    _refused(small, f.exitInitializationMode, match="M/m = 1.88e+298")
    f.reset()
    assert small.run(0.05, 2.0, stop_time=1e-3)["energy_error"] < 1e-8


def test_a_law_whose_second_stable_point_lies_beyond_full_compression_is_refused_where_set(
        small):
    # b3 = 1e-17 is bistable (b2^2 > 4 b1 b3) but its second stable point lies at strain
    # -1.19e26: it was accepted here and the run failed mid-step
    f, vr = small.fmu, small.vr
    f.reset()
    _refused(small, f.setReal, [vr["b3"]], [1e-17], match="lies at strain -1.19e+26")
    assert f.getReal([vr["b3"]]) == [UNDAMPED.b3_N_per_m3]  # nothing changed
    _refused(small, f.setReal, [vr["b2"], vr["b3"]], [1.75e7, UNDAMPED.b3_N_per_m3],
             match="full compression, |strain| < 1")
    assert small.run(0.05, 2.0, stop_time=1e-3)["energy_error"] < 1e-8


def test_setting_outputs_calculated_parameters_or_unknown_references_is_an_error(small):
    f, vr = small.fmu, small.vr
    f.reset()
    _refused(small, f.setReal, [vr["KE_mid"]], [1.0], match="'KE_mid'")
    _refused(small, f.setReal, [vr["M0"]], [1.0], match="'M0'")
    _refused(small, f.setInteger, [vr["N"]], [3], match="'N'")
    _refused(small, f.setInteger, [vr["solver_steps"]], [3], match="'solver_steps'")
    _refused(small, f.setReal, [123456], [1.0], match="value reference 123456 is unknown")
    _refused(small, f.getReal, [123456], match="value reference 123456 is unknown")
    _refused(small, f.setInteger, [vr["M"]], [1], match="not Integer")
    _refused(small, f.getReal, [vr["material"]], match="not Real")
    _refused(small, f.setBoolean, [vr["M"]], [True], match="not Boolean")
    assert small.run(0.05, 2.0, stop_time=1e-3)["energy_error"] < 1e-8


def test_a_refused_tolerance_names_the_tolerance_in_use(small):
    # the run uses fmi2SetupExperiment's tolerance (1e-8 here); the message named the
    # parameter's default (1e-12) instead
    f, vr = small.fmu, small.vr
    f.reset()
    f.setupExperiment(tolerance=1e-8, startTime=0.0, stopTime=1e-3)
    f.setReal([vr["M"], vr["V"]], [0.05, 2.0])
    f.enterInitializationMode()
    f.exitInitializationMode()
    _refused(small, f.setReal, [vr["tolerance"]], [1e-12], match="in use: 1e-08, refused: 1e-12")
    f.reset()


def test_an_overflowed_energy_balance_is_an_integration_failure_not_a_zero_error():
    from bistable_absorber.simulation import ChainSimulation, IntegrationError
    sim = ChainSimulation(UNDAMPED.with_(n_layers=6), "bistable", 0.05, V0, rtol=1e-9,
                          t_stop_s=1e-3)
    sim.sv[8] = np.inf  # SV_E0: the initial energy overflowed (KE ~ 1e300 J before)
    with pytest.raises(IntegrationError, match="non-finite"):
        sim.advance_to(1e-3)  # before: completed, energy_error_max == 0.0
