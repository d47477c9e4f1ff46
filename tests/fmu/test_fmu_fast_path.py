"""The status shim's fast path (fmu_src/status_shim/fast_path.c, bistable_absorber/fast_path.py):
the every-step calls answered in C give what the Python slave gives, bit for bit, however a
master mixes them with calls the slave answers; a step that fails there is the slave's
fmi2Discard with its message; BISTABLE_ABSORBER_FAST_PATH=0 switches it off."""
import gc

import numpy as np
import pytest

from harness.hosts.fmpy_host import Fmi2Status, HostedFMU

VARIABLE = "BISTABLE_ABSORBER_FAST_PATH"
DRIVE = ("y_drive", "v_drive", "a_drive")


def _host(monkeypatch, fmu, fast, name=None):
    """The FMU instantiated with the fast path on or off (read at fmi2Instantiate)."""
    monkeypatch.setenv(VARIABLE, "1" if fast else "0")
    host = HostedFMU(fmu, name or ("fast" if fast else "slow"))
    reals = [v for v in host.md.modelVariables
             if v.causality == "output" and v.type in ("Real", "Float64")]
    # FMI 2.0's per-layer outputs are KE[1] .. KE[N]; FMI 3.0's one array KE of dimension N
    host.scalars = [v.name for v in reals if "[" not in v.name and not v.dimensions]
    host.layers = [v.name for v in reals if "[" in v.name or v.dimensions]
    host.stop = float(host.md.defaultExperiment.stopTime)
    return host


def _drive(k):
    """A driving body's motion at communication point k (changing at most steps)."""
    return dict(zip(DRIVE, (-1e-4 * k, -3.0 + 0.01 * (k % 5), 0.0 if k % 3 else 9.81)))


def _run(host, n_steps, drive, layers_every):
    """Every scalar output after each step, and every per-layer output every layers_every-th
    step (calls the slave answers: the master mixes the two paths)."""
    rows, t, h = [], 0.0, host.stop / n_steps
    for k in range(n_steps):
        if drive:
            host.set(**_drive(k))
        step = host.stop - t if k == n_steps - 1 else h
        assert host.do_step(t, step) == Fmi2Status.OK
        t += step
        row = host.get(*host.scalars)
        if host.layers and k % layers_every == 0:
            row += host.get(*host.layers)
        rows.append(row)
    return rows


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("build", ["small", "drive"])
@pytest.mark.parametrize("n_steps, layers_every", [(1, 1), (9, 1), (60, 4)])
def test_fast_path_answers_as_the_slave_does_bit_for_bit(build, n_steps, layers_every, version,
                                                         request, monkeypatch):
    """FMI 2.0 and 3.0 (fmi3DoStep, fmi3GetFloat64, fmi3SetFloat64 answered in C by the FMI
    3.0 shim, by FMI 3.0 value reference)."""
    fmu = request.getfixturevalue(("small_fmu" if build == "small" else "small_drive_fmu")
                                  + ("3" if version == 3 else ""))
    results = []
    for fast in (True, False):
        host = _host(monkeypatch, fmu, fast)
        host.start(0.0, host.stop, tolerance=1e-10)
        results.append(_run(host, n_steps, build == "drive", layers_every))
        host.close()
    fast_rows, slow_rows = results
    if version == 3:  # and the FMI 2.0 build's numbers (its fast path)
        host = _host(monkeypatch, request.getfixturevalue(
            "small_fmu" if build == "small" else "small_drive_fmu"), True, "fmi2")
        host.start(0.0, host.stop, tolerance=1e-10)
        fmi2_rows = _run(host, n_steps, build == "drive", n_steps + 1)
        host.close()
        for a, b in zip(fast_rows, fmi2_rows):
            assert np.array_equal(np.array(a)[:len(b)], np.array(b), equal_nan=True)
    assert len(fast_rows) == len(slow_rows) == n_steps
    for a, b in zip(fast_rows, slow_rows):
        assert np.array_equal(np.array(a), np.array(b), equal_nan=True)


def _slave(instance_name, model="BistableAbsorber"):
    """The Python slave of the instance named so, in this process (fmpy's host is Python)."""
    found = [o for o in gc.get_objects()
             if type(o).__name__ == model and getattr(o, "instance_name", None) == instance_name]
    assert len(found) == 1
    return found[0]


@pytest.mark.parametrize("version", [2, 3])
def test_the_fast_path_answers_without_the_slave_and_hands_its_time_over(version, request,
                                                                          monkeypatch):
    fmu = request.getfixturevalue("small_drive_fmu" + ("3" if version == 3 else ""))
    host = _host(monkeypatch, fmu, True, f"handed-over-{version}")
    host.start(0.0, host.stop)
    slave = _slave(f"handed-over-{version}")
    h = host.stop / 50
    for k in range(5):
        host.set(F_ext=-0.5 * k)
        host.do_step(k * h, h)
        host.get("KE_mid_max", "F_drive", "contact_force_max")
    # the slave's Python ran for none of those calls: its time and its input are those of
    # the last call it answered (initialisation)
    assert slave._fmi2_time == 0.0 and slave.F_ext == 0.0
    host.get_integers("solver_steps")  # a call the slave answers: it takes over
    assert slave._fmi2_time == pytest.approx(5 * h) and slave.F_ext == -2.0
    host.close()


def test_without_the_fast_path_the_slave_answers_every_call(small_fmu, monkeypatch):
    host = _host(monkeypatch, small_fmu, False, "off")
    host.start(0.0, host.stop)
    slave = _slave("off")
    host.do_step(0.0, host.stop / 10)
    assert slave._fmi2_time == pytest.approx(host.stop / 10) and slave._fast is None
    host.close()


def test_a_step_that_fails_in_the_fast_path_is_the_slaves_discard(small_fmu, monkeypatch):
    # rtol 0.5 and no stop time: a step fails soon (tests/fmu/test_fmu_fuzz_findings.py, F6)
    outcomes = []
    for fast in (True, False):
        host = _host(monkeypatch, small_fmu, fast)
        host.start(0.0, None, tolerance=0.5)
        t, status = 0.0, Fmi2Status.OK
        for _ in range(2000):
            status = host.do_step(t, 0.05)
            if status != Fmi2Status.OK:
                break
            t += 0.05
        discards = [m for s, m in host.messages if s == Fmi2Status.Discard]
        outcomes.append((t, status, discards, host.get(*host.scalars)))
        host.close()
    fast, slow = outcomes
    assert fast[1] == slow[1] == Fmi2Status.Discard
    assert fast[0] == slow[0] and fast[2] == slow[2] and len(fast[2]) == 1
    assert "integration failed" in fast[2][0]
    assert np.array_equal(fast[3], slow[3], equal_nan=True)


@pytest.fixture(scope="module")
def kinematic_carriage_fmu(tmp_path_factory):
    """The carriage with the kinematic port: its step has a fast path of its own
    (fmu_src/carriage_step)."""
    from harness.fmu import build as fmubuild
    return fmubuild.build(tmp_path_factory.mktemp("carriage_kinematic") / "DropCarriage.fmu",
                          model="DropCarriage", port="kinematic", reference=False)


def test_the_carriage_answers_in_the_fast_path_as_its_slave_does(kinematic_carriage_fmu,
                                                                 monkeypatch):
    outcomes = []
    for fast in (True, False):
        host = _host(monkeypatch, kinematic_carriage_fmu, fast, f"carriage-{fast}")
        host.start(0.0, host.stop, reals={"max_step_size": 2e-3})
        rows, t = [], 0.0
        for k in range(40):
            host.set(F_drive=100.0 * k, dF_drive=-3e4 if k % 2 else 0.0)
            assert host.do_step(t, 1e-3) == Fmi2Status.OK
            t += 1e-3
            rows.append(host.get("y_carriage", "v_carriage", "a_carriage"))
        # with the fast path the slave answered none of those calls: its time is still 0
        assert (_slave(f"carriage-{fast}", "DropCarriage")._fmi2_time == 0.0) == fast
        long_step = host.do_step(t, 5e-3)  # over max_step_size: the slave's discard
        outcomes.append((rows, long_step, [m for s, m in host.messages if s == long_step]))
        host.close()
    (fast_rows, fast_long, fast_log), (slow_rows, slow_long, slow_log) = outcomes
    assert np.array_equal(fast_rows, slow_rows)
    assert fast_long == slow_long == Fmi2Status.Discard and fast_log == slow_log != []
