"""Regression tests of seven defects (a loose tolerance, time going back, states after a step
gone non-finite, FMI 3.0's Discard, logging, configuration mode and the structural parameter),
each failing before its fix.  Defects 1-4 run against the FMI 2.0 and the FMI 3.0 build
(tests/fmi_versions.py); the others are FMI 3.0's own (fmpy's FMU3Slave, directly).
"""
import math

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave

from fmi_versions import IDS, VERSIONS, hosted, version_of
from harness.hosts.fmpy_host import Fmi2Status
from harness.hosts.fmu_backend import AbsorberFMU

OUTPUTS = ("contact_force", "E_kinetic", "E_spring", "E_contact", "KE_mid", "KE_mid_max",
           "y_impactor", "v_impactor", "energy_error")


@pytest.fixture(scope="module", params=VERSIONS, ids=IDS)
def small(request):
    return hosted(request, "small_fmu", "rules")


@pytest.fixture(scope="module", params=VERSIONS, ids=IDS)
def drive(request):
    return hosted(request, "small_drive_fmu", "rules_drive")


def _t_s(f):
    return f.get("T_s")[0]


# -- 1. a loose tolerance: a step is Discard (with a message) or its outputs are finite -----------
@pytest.mark.parametrize("tolerance", [0.3, 0.5, 0.999])
@pytest.mark.parametrize("how", ["experiment", "parameter"])
def test_a_loose_tolerance_never_gives_an_ok_step_with_non_finite_outputs(small, tolerance, how):
    if how == "experiment":
        small.start(0.0, None, tolerance=tolerance)
    else:
        small.reset()
        small.set(tolerance=tolerance)
        small.start(0.0, None)
    small.messages.clear()
    status = small.do_step(0.0, _t_s(small) / 100)
    if status == Fmi2Status.Discard:
        assert any(s == Fmi2Status.Discard and "not finite" in m for s, m in small.messages), \
            small.messages
        return
    assert status == Fmi2Status.OK
    values = small.get(*OUTPUTS)
    assert all(math.isfinite(v) for v in values), dict(zip(OUTPUTS, values))


# -- 2. time never goes back; a state saved anywhere restores --------------------------------------
@pytest.mark.parametrize("start", [0.0, 1.0])
def test_a_matching_communication_point_behind_the_fmu_never_sets_time_back(small, start):
    small.start(start, None)
    behind = start - 6e-13 * max(1.0, start)  # within the 1e-12 matching tolerance
    assert small.do_step(behind, 1e-13 * max(1.0, start)) == Fmi2Status.OK  # ends before `start`
    if version_of(small) == 3:
        assert small.fmu.slave.getFloat64([small.vr["time"]])[0] >= start
    state = small.get_state()
    small.set_state(state)  # was refused: "saved t_now ... outside the integrator's last step"
    assert small.do_step(start, 1e-4) == Fmi2Status.OK  # the FMU's own time is still `start`
    after = small.get(*OUTPUTS)
    small.set_state(state)
    assert small.do_step(start, 1e-4) == Fmi2Status.OK
    assert small.get(*OUTPUTS) == after
    small.free_state(state)


# -- 3. a state GetFMUState returns after a step gone non-finite restores ------------------------
def test_a_state_saved_after_a_non_finite_discard_restores(drive):
    drive.start(0.0, None, tolerance=0.5)
    h, t, statuses = 0.05 * _t_s(drive), 0.0, []
    for _ in range(10):
        statuses.append(drive.do_step(t, h))
        if statuses[-1] != Fmi2Status.OK:
            break
        t += h
    assert statuses[-1] == Fmi2Status.Discard, statuses
    state = drive.get_state()
    drive.set_state(state)  # was refused: "integrator array f holds non-finite values"
    drive.free_state(state)


# -- 4. a Discard leaves the instance as before the call ----------------------------------------
def _step_until_discard(f, h):
    """Steps of h from the FMU's start until one is discarded: (its t, every output and
    solver_steps read just before it, then just after it)."""
    names = [*OUTPUTS, "contact_force_max", "t_contact_force_max", "KE_mid", "F_drive"]
    names = [k for k in names if k in f.vr]
    t = 0.0
    for _ in range(400):
        before = (f.get(*names), f.get_integers("solver_steps"))
        status = f.do_step(t, h)
        if status == Fmi2Status.Discard:
            return t, before, (f.get(*names), f.get_integers("solver_steps"))
        assert status == Fmi2Status.OK
        t += h
    raise AssertionError("no step was discarded")


def test_a_discard_leaves_the_instance_as_before_the_call(small):
    """FMI 3.0 section 2.2.3: fmi3Discard, "the call was not successful and the FMU is in the
    same state as before the call".  Every output and solver_steps (it counted the failed
    attempt) read the same after the Discard as before it; both versions (FMI 2.0 asks less,
    but the same code answers)."""
    _discard_changes_nothing(small, 1e-3)


def test_a_discard_leaves_the_contact_peak_as_before_the_call(drive):
    """Where steps end at every communication point (the kinematic port), the contact's
    running maximum took the discarded part's before."""
    _discard_changes_nothing(drive, 0.05)


def _discard_changes_nothing(f, h_per_t_s):
    f.start(0.0, None, tolerance=0.5)
    h = h_per_t_s * _t_s(f)
    t, before, after = _step_until_discard(f, h)
    assert after == before
    if version_of(f) == 3:  # FMI 3.0: "the computation may continue"
        # ... from where it was: a retry of the same step fails the same way, and a state
        # saved now is the state saved before the call (restoring it gives the same steps)
        state = f.get_state()
        assert f.do_step(t, h) == Fmi2Status.Discard
        assert (f.get(*OUTPUTS), f.get_integers("solver_steps")) == (before[0][:len(OUTPUTS)],
                                                                     before[1])
        f.set_state(state)
        assert f.do_step(t, h) == Fmi2Status.Discard
        f.free_state(state)


def test_a_discard_after_a_million_steps_puts_back_the_step_it_started_in(small):
    """The hardest case for putting things back: a call that accepts its budget of 10^6
    integrator steps and then fails (fmi2Discard, "this call's budget"), from a communication
    point inside an integrator step, whose outputs are read off that step's dense output.
    Outputs first read after the Discard (computed then, on what was put back) equal those of
    the state saved before the call, and so does the next step."""
    names = [*OUTPUTS, "KE_mid", "t_KE_mid_max", "E_dissipated"]
    small.start(0.0, None)
    t_s, t, h = _t_s(small), 0.0, 0.013 * _t_s(small)
    for _ in range(5):
        assert small.do_step(t, h) == Fmi2Status.OK
        t += h
    saved = small.get_state()  # nothing read at this communication point before the call
    small.messages.clear()
    assert small.do_step(t, 9500 * t_s) == Fmi2Status.Discard  # ~113 steps a T_s
    message = next(m for _, m in small.messages if "budget of 1000000 steps" in m)
    began = float(message.split("steps, from t = ")[1].split()[0])  # where the call began
    assert t <= began < t + t_s, message  # (not where its last step began, ~8,900 T_s on)
    after = (small.get(*names), small.get_integers("solver_steps"))
    small.set_state(saved)
    assert (small.get(*names), small.get_integers("solver_steps")) == after
    small.free_state(saved)


@pytest.mark.parametrize("which, h_per_t_s", [("small_fmu3", 1e-3), ("small_drive_fmu3", 0.05)])
def test_after_a_discard_an_fmi3_master_may_retry_a_shorter_step(request, which, h_per_t_s):
    """The retry a Discard invites (FMI 3.0: "the computation may continue ... calling the
    function with different arguments"): after the Discard, a step of a tenth the size gives
    the status and outputs, to the bit, of an instance that never tried the long step (the
    impactor build, whose communication points lie inside integrator steps, and the kinematic
    port, whose steps end at every one: what a failure puts back differs)."""
    runs = []
    for tried in (True, False):
        f = AbsorberFMU(request.getfixturevalue(which), instance_name=f"retry_{tried}")
        try:
            f.start(0.0, None, tolerance=0.5)
            h = h_per_t_s * _t_s(f)
            if tried:
                t, _, _ = _step_until_discard(f, h)
            else:  # the same steps (the same sums of h), the long one left out
                t_here = 0.0
                while t_here < t:
                    assert f.do_step(t_here, h) == Fmi2Status.OK
                    t_here += h
            status = f.do_step(t, h / 10)
            names = [k for k in (*OUTPUTS, "contact_force_max", "F_drive") if k in f.vr]
            runs.append((status, f.get(*names), f.get_integers("solver_steps")))
        finally:
            f.close()
    assert runs[0] == runs[1]


# -- FMI 3.0's own -------------------------------------------------------------------------------
class Host3:
    """fmpy's FMU3Slave on an extraction, its messages as (status, category, text)."""

    def __init__(self, path, folder, logging_on):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.unzipdir = extract(str(path), unzipdir=str(folder))
        self.s = FMU3Slave(guid=self.md.guid, unzipDirectory=self.unzipdir, instanceName="h3",
                           modelIdentifier=self.md.coSimulation.modelIdentifier)
        self.messages = []
        self.s.instantiate(loggingOn=logging_on, logMessage=lambda env, status, cat, msg:
                           self.messages.append((int(status), cat and cat.decode(),
                                                 msg.decode())))

    def status(self, call, *args):
        self.messages.clear()
        try:
            result = call(*args)
        except FMICallException as exc:
            return exc.status
        return result if isinstance(result, int) else 0

    def step(self, t, h):
        from ctypes import byref
        from fmpy.fmi3 import fmi3Boolean, fmi3Float64
        e, term, early, last = fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64()
        return self.status(self.s.fmi3DoStep, self.s.component, t, h, fmi3Boolean(False),
                           byref(e), byref(term), byref(early), byref(last))

    def close(self):
        self.s.freeInstance()


@pytest.fixture
def host3(small_fmu3, tmp_path):
    made = []

    def make(logging_on=True):
        made.append(Host3(small_fmu3, tmp_path / f"x{len(made)}", logging_on))
        return made[-1]
    yield make
    for h in made:
        h.close()


def _discard_soon(h):
    """A run at rtol 0.5 without a stop time stepped until a step is discarded."""
    h.s.enterInitializationMode(tolerance=0.5, startTime=0.0)
    h.s.exitInitializationMode()
    t, dt = 0.0, 0.05
    for _ in range(200):
        status = h.step(t, dt)
        if status:
            return status
        t += dt
    raise AssertionError("no step was discarded")


def _warning(h):
    """A valid M after initialisation: fmi3Warning (no longer read; fmpy's setFloat64 drops the
    status, its C function returns it)."""
    from fmpy.fmi3 import fmi3Float64, fmi3ValueReference
    return h.status(h.s.fmi3SetFloat64, h.s.component, (fmi3ValueReference * 1)(h.vr["M"]), 1,
                    (fmi3Float64 * 1)(0.01), 1)


# -- 4. fmi3Discard leaves the instance as it was -------------------------------------------------
# (not fixed in this round: see the report)


# -- 5. logging follows loggingOn and the categories; errors are logged always -------------------
def test_with_logging_off_warnings_and_discards_are_not_logged_but_errors_are(host3):
    h = host3(logging_on=False)
    assert h.status(h.s.setFloat64, [h.vr["eta"]], [-1.0]) == 3
    assert any(s == 3 for s, _, _ in h.messages), h.messages
    h.s.enterInitializationMode(startTime=0.0)
    h.s.exitInitializationMode()
    assert _warning(h) == 1 and h.messages == []
    h.s.reset()
    assert _discard_soon(h) == 2 and h.messages == []


def test_set_debug_logging_enables_and_disables_categories(host3):
    h = host3(logging_on=True)
    h.s.enterInitializationMode(startTime=0.0)
    h.s.exitInitializationMode()
    assert _warning(h) == 1 and [s for s, _, _ in h.messages] == [1]
    h.s.setDebugLogging(False, [])  # every category off
    assert _warning(h) == 1 and h.messages == []
    assert h.status(h.s.setFloat64, [h.vr["M"]], [-1.0]) == 3
    assert [s for s, _, _ in h.messages] == [3]  # an error is logged whatever is set
    h.s.setDebugLogging(True, ["logStatusDiscard"])  # only discards
    assert _warning(h) == 1 and h.messages == []
    h.s.reset()  # back to what loggingOn enabled: every category
    assert _discard_soon(h) == 2 and [s for s, _, _ in h.messages] == [2]
    h.s.reset()
    h.s.setDebugLogging(False, [])  # FMI 3.0's example: all off, then the one wanted on
    h.s.setDebugLogging(True, ["logStatusWarning"])
    h.s.enterInitializationMode(startTime=0.0)
    h.s.exitInitializationMode()
    assert _warning(h) == 1 and [(s, c) for s, c, _ in h.messages] == [(1, "logStatusWarning")]
    h.s.setDebugLogging(False, ["logStatusWarning"])
    assert _warning(h) == 1 and h.messages == []
    assert h.status(h.s.setDebugLogging, True, ["noSuchCategory"]) == 3
    assert any(s == 3 and "noSuchCategory" in m for s, _, m in h.messages), h.messages


# -- 6. configuration mode: FMI 3.0's state machine -----------------------------------------------
def test_configuration_mode_follows_the_state_machine(host3):
    h = host3()
    s, vr = h.s, h.vr
    assert h.status(s.exitConfigurationMode) == 3  # not in configuration mode
    assert any(m_s == 3 and "fmi3ExitConfigurationMode" in m for m_s, _, m in h.messages)
    assert h.status(s.enterConfigurationMode) == 0
    assert h.status(s.enterConfigurationMode) == 3  # already there
    assert h.status(s.setUInt64, [vr["N"]], [10]) == 0  # its own value: the one allowed set
    assert h.status(s.setUInt64, [vr["N"]], [5]) == 3
    assert h.status(s.setFloat64, [vr["M"]], [0.05]) == 3  # only structural parameters
    assert any("Configuration Mode" in m for _, _, m in h.messages), h.messages
    assert h.status(s.enterInitializationMode, None, 0.0, None) == 3
    assert h.status(s.exitConfigurationMode) == 0
    assert h.status(s.exitConfigurationMode) == 3
    assert h.status(s.setFloat64, [vr["M"]], [0.05]) == 0  # instantiated again
    s.enterInitializationMode(startTime=0.0)
    assert h.status(s.enterConfigurationMode) == 3  # only from 'instantiated'
    s.exitInitializationMode()
    assert h.status(s.enterConfigurationMode) == 3  # no tunable structural parameter
    assert h.step(0.0, 1e-4) == 0
    s.reset()  # back to instantiated, out of configuration mode
    assert h.status(s.enterConfigurationMode) == 0
    s.reset()
    assert h.status(s.exitConfigurationMode) == 3


# -- 7. N set to its own value follows every other set's rules -----------------------------------
def test_setting_n_follows_the_rules_of_every_other_set(host3):
    h = host3()
    s, vr = h.s, h.vr
    assert h.status(s.setUInt64, [vr["N"]], [10]) == 0
    s.enterInitializationMode(startTime=0.0, stopTime=1e-3)
    s.exitInitializationMode()
    assert h.step(0.0, 1e-3) == 0
    s.terminate()
    for call, args in ((s.setFloat64, ([vr["eta"]], [0.0])), (s.setUInt64, ([vr["N"]], [10]))):
        assert h.status(call, *args) == 3, call
        assert any(m_s == 3 and "terminated" in m for m_s, _, m in h.messages), h.messages
    s.reset()
    assert _discard_soon(h) == 2
    # after a Discard the instance is in Step Mode, as before the call (FMI 3.0 has no
    # stepFailed): a parameter may be set only to the value in use, N not at all
    h.messages.clear()
    assert h.status(s.setFloat64, [vr["eta"]], [0.5]) == 3
    assert h.status(s.setUInt64, [vr["N"]], [10]) == 3
    assert any(m_s == 3 and "N" in m for m_s, _, m in h.messages), h.messages
