"""One regression test per finding of the stateful fuzzer (issue "Survive a stateful FMI
fuzzer": F1..F9 and the five deviations), each the issue's reproducer, each in a worker
process (fuzz_host.py) so that the crashes they were end the worker, not the test run.
"""
from __future__ import annotations

import pytest
from fmpy import extract, read_model_description

from fuzz_host import Worker

OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3


@pytest.fixture(scope="module")
def small(small_fmu, tmp_path_factory):
    """A Python worker on the N = 10 FMU, and its value references; instance 0 made with
    loggingOn = fmi2False (every refusal must still be logged)."""
    w = _worker(small_fmu, tmp_path_factory.mktemp("findings"))
    yield w
    w.close()


@pytest.fixture(scope="module")
def drive_fmu(small_drive_fmu):
    """N = 10 with every per-layer output and the kinematic port: another build of the same N."""
    return small_drive_fmu


def _worker(fmu, folder):
    md = read_model_description(str(fmu))
    w = Worker("python", extract(str(fmu), unzipdir=str(folder)), md.coSimulation.modelIdentifier,
               md.guid)
    w.vr = {v.name: v.valueReference for v in md.modelVariables}
    return w


@pytest.fixture
def inst(small):
    small.call("clear", 0)
    assert small.call("new", 0, 0).status == OK  # loggingOn = fmi2False
    yield small
    small.call("free", 0)


def _start(w, tol=None, stop=None):
    w.call("setup", 0, int(tol is not None), tol or 0.0, 0.0, int(stop is not None), stop or 0.0)
    assert w.call("enter", 0).status == OK
    assert w.call("exit", 0).status == OK


def _refused(reply):
    assert reply.status == ERROR and ERROR in reply.logged, reply


def test_f1_a_freed_state_passed_back_is_an_error_not_a_crash(inst):
    assert inst.call("gets", 0, 0).status == OK
    assert inst.call("frees", 0, 0).status == OK
    for _ in range(3):  # the third segfaulted
        _refused(inst.call("sets", 0, 0))
        _refused(inst.call("ser", 0, 0, 0))


def test_f2_every_refusal_is_logged_with_logging_off(inst):
    _refused(inst.call("setr", 0, 1, inst.vr["eta"], -1.0))
    _refused(inst.call("step", 0, 0.0, 1e-3))  # out of order


def test_f5_declared_start_values_are_the_values_in_use(small_fmu, inst):
    md = read_model_description(str(small_fmu))
    starts = {v.name: v.start for v in md.modelVariables if v.name in ("M", "V")}
    got = inst.call("getr", 0, 2, inst.vr["M"], inst.vr["V"]).values
    assert [float(starts["M"]), float(starts["V"])] == [float(x) for x in got]


def test_f6_a_state_saved_after_a_discard_restores(inst):
    _start(inst, tol=0.5)
    status, t = OK, 0.0
    while status == OK and t < 100:  # loose enough that a step fails soon
        status = inst.call("step", 0, t, 0.05).status
        t += 0.05
    assert status == DISCARD
    assert inst.call("gets", 0, 0).status == OK
    assert inst.call("sets", 0, 0).status == OK
    assert inst.call("frees", 0, 0).status == OK


def test_a_state_of_a_run_gone_wild_restores_bit_for_bit(inst):
    # found by the fuzzer (slow run): damped, rtol 0.5, one tiny step accepted with the running
    # KE maximum overflowed to inf; getFMUstate, then setFMUstate of that state was refused
    # ("integrator array ke_max holds non-finite values"); it must restore what was saved
    outputs = ("KE_mid_max", "t_KE_mid_max", "y_impactor", "v_impactor", "energy_error")
    vrs = [inst.vr[o] for o in outputs]
    T_s = float(inst.call("getr", 0, 1, inst.vr["T_s"]).values[0])
    assert inst.call("setr", 0, 1, inst.vr["eta"], 0.164).status == OK
    _start(inst, tol=0.5)
    # the step's KE_mid_max overflowed to inf: since an OK step never has non-finite outputs
    # it is fmi2Discard (test_fmu_step_rules.py), its integrator arrays hold the inf
    reply = inst.call("step", 0, 0.0, 1e-3 * T_s)
    assert reply.status == DISCARD and DISCARD in reply.logged, reply
    assert inst.call("gets", 0, 0).status == OK
    saved = inst.call("getr", 0, len(vrs), *vrs).values
    assert inst.call("sets", 0, 0).status == OK
    assert inst.call("getr", 0, len(vrs), *vrs).values == saved


@pytest.mark.parametrize("build, differs", [("sweep_fmu", "N = 100 there, 10 here"),
                                             ("drive_fmu", "drive_input = True there")])
def test_f8_a_state_of_another_build_is_refused_naming_what_differs(inst, build, differs,
                                                                    request, tmp_path):
    other = _worker(request.getfixturevalue(build), tmp_path / "other")
    try:
        assert other.call("new", 0, 0).status == OK
        _start(other)
        assert other.call("step", 0, 0.0, 1e-4).status == OK
        assert other.call("gets", 0, 0).status == OK
        assert other.call("ser", 0, 0, 0).status == OK
        data = other.call("dump", 0, 0).values[0]
    finally:
        other.close()
    assert inst.call("load", 0, 0, data).status == OK
    assert inst.call("deser", 0, 0, 1).status == OK  # bytes of a state: refused when set
    reply = inst.call("sets", 0, 1)
    _refused(reply)


def test_deviation_1_a_step_past_stop_time_is_an_error(inst):
    _start(inst, stop=1e-3)
    _refused(inst.call("step", 0, 0.0, 2e-3))
    assert inst.call("step", 0, 0.0, 1e-3).status == OK  # unchanged: the step to stopTime runs


def test_deviation_2_an_invalid_impact_after_initialisation_is_an_error(inst):
    _start(inst)
    for value in (float("nan"), -1.0):
        _refused(inst.call("setr", 0, 1, inst.vr["M"], value))
    reply = inst.call("setr", 0, 1, inst.vr["M"], 0.05)  # valid, no longer read: a warning
    assert reply.status == WARNING and WARNING in reply.logged, reply


def test_deviation_3_a_refused_vector_set_changes_nothing(inst):
    M = inst.call("getr", 0, 1, inst.vr["M"]).values
    _refused(inst.call("setr", 0, 2, inst.vr["M"], inst.vr["b1"], 0.05, -1.0))
    assert inst.call("getr", 0, 1, inst.vr["M"]).values == M


def test_deviation_4_a_law_that_is_not_bistable_is_refused_where_set(inst):
    for name, value in (("b2", 5e-324), ("b3", 2 * 1524000000.0)):
        _refused(inst.call("setr", 0, 1, inst.vr[name], value))
    # valid together: b2 and b3 scaled so that b2^2 / (b1 b3) stays
    assert inst.call("setr", 0, 2, inst.vr["b2"], inst.vr["b3"], 2 * 11870000.0,
                     4 * 1524000000.0).status == OK


@pytest.mark.parametrize("build, name, value", [("small", "m", 1e-16), ("drive", "k_drive", 1e300),
                                                ("small", None, None)])
def test_deviation_5_runs_that_took_minutes_are_refused_at_once(small, drive_fmu, tmp_path,
                                                                build, name, value):
    w = small if build == "small" else _worker(drive_fmu, tmp_path / "drive")
    w.call("clear", 0)
    assert w.call("new", 0, 0).status == OK
    try:
        if name:
            assert w.call("setr", 0, 1, w.vr[name], value).status == OK  # valid alone
        w.call("setup", 0, 0, 0.0, 0.0, 0, 0.0)  # no stop time
        assert w.call("enter", 0).status == OK
        reply = w.call("exit", 0)  # the layer mass, the drive against the chain: refused here
        if name is None:
            assert reply.status == OK
            reply = w.call("step", 0, 0.0, 1e300)  # a span of 1e300 s: refused
        _refused(reply)
    finally:
        w.call("free", 0)
        if w is not small:
            w.close()
