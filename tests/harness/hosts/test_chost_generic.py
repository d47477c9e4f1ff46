"""A pythonfmu FMU runs in a plain C host (harness/hosts/c_host/fmi2_host.c).

A tiny FMU (a damped oscillator, explicit Euler in do_step) is built with
pythonfmu in a temporary directory and simulated

* by the C host, in a process that is not Python, with only the
  environment variables of ``harness.hosts.chost.c_host_environment()``, and
* by ``fmpy.simulate_fmu`` inside this Python process;

the outputs must be identical (bit for bit, same communication points).  The
C host also checks fmi2Reset (a second run after reset equals the first) and
fmi2GetFMUstate/fmi2SetFMUstate plus serialization (the second half run again
from the state saved half way equals the straight run).
"""

import math
import shutil
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

try:
    import harness.hosts.chost as chost
except ImportError:  # run from elsewhere than the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
    import harness.hosts.chost as chost

MODEL = textwrap.dedent(
    '''
    import numpy as np
    from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


    class DampedOscillator(Fmi2Slave):
        """m x'' = -k x - c x' + F, explicit Euler in do_step."""

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.m = 1.0
            self.k = 4.0
            self.c = 0.3
            self.F = 0.0
            self.x0 = 1.0
            self.x = 0.0
            self.v = 0.0
            self.energy = 0.0
            for name in ("m", "k", "c", "x0"):
                self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                            variability=Fmi2Variability.tunable))
            self.register_variable(Real("F", causality=Fmi2Causality.input))
            for name in ("x", "v", "energy"):
                self.register_variable(Real(name, causality=Fmi2Causality.output))

        def exit_initialization_mode(self):
            self.x = self.x0
            self.v = 0.0
            self.energy = self._energy()
            # shows where the embedded interpreter found the dependencies
            self.log(f"numpy {np.__version__} from {np.__file__}")

        def _energy(self):
            return float(0.5 * self.m * self.v ** 2 + 0.5 * self.k * self.x ** 2)

        def do_step(self, current_time, step_size):
            a = (-self.k * self.x - self.c * self.v + self.F) / self.m
            self.x, self.v = self.x + step_size * self.v, self.v + step_size * a
            self.energy = self._energy()
            return True
    '''
)

START_VALUES = {"k": 9.0, "c": 0.4, "F": 0.5, "x0": 0.8}
OUTPUTS = ["x", "v", "energy"]
STOP, STEP = 2.0, 0.01


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not found: cannot build the FMI C host")
    return tmp_path_factory.mktemp("chost_build")


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    from pythonfmu import FmuBuilder

    src = tmp_path_factory.mktemp("model")
    script = src / "damped_oscillator.py"
    script.write_text(MODEL)
    path = FmuBuilder.build_FMU(
        script,
        dest=src,
        project_files=[],
        needsExecutionTool=True,
        canGetAndSetFMUstate=True,
        canSerializeFMUstate=True,
    )
    return Path(path)


def run(fmu, host, **kwargs):
    return chost.run_c_host(
        fmu, start_values=START_VALUES, outputs=OUTPUTS, stop_time=STOP, step_size=STEP,
        build_dir=host, **kwargs
    )


def assert_same(a, b, names=("time", *OUTPUTS)):
    for name in names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_environment_describes_this_interpreter():
    env = chost.c_host_environment()
    preload = env["LD_PRELOAD"].split(":")
    assert all(Path(p).is_file() for p in preload)
    assert "libpython" in Path(preload[0]).name
    assert env["PYTHONHOME"].split(":")[0] == sys.base_prefix
    if sys.prefix != sys.base_prefix:
        assert all(Path(p).is_dir() for p in env["PYTHONPATH"].split(":"))


def test_c_host_matches_fmpy(fmu, host):
    from fmpy import simulate_fmu

    # PATH with the system's bin dirs first: PYTHONHOME must make the prefix
    # lookup independent of whichever python3 comes first on PATH
    c = run(fmu, host, extra_env={"PATH": "/usr/bin:/bin"})
    py = simulate_fmu(
        str(fmu), start_values=START_VALUES, output=OUTPUTS, stop_time=STOP,
        output_interval=STEP,
    )

    n = round(STOP / STEP) + 1
    assert len(c["time"]) == n
    assert c["time"][-1] == STOP
    assert_same(c, py)
    # the model really ran: damped, forced oscillation around F/k
    assert not np.allclose(c["x"], c["x"][0])
    assert math.isfinite(c["x"][-1])
    assert "numpy" in c.stderr  # the FMU's log reached the host's logger
    pythonpath = chost.c_host_environment().get("PYTHONPATH")
    if pythonpath:  # numpy came from the environment's site-packages
        assert f"from {pythonpath.split(':')[0]}" in c.stderr


def test_reset_run_equals_first(fmu, host):
    c = run(fmu, host, reset=True)
    assert c.reset is not None
    assert_same(c.reset, c.main)


def test_state_save_restore_tail_equals_straight_run(fmu, host):
    c = run(fmu, host, state=True, tolerance=1e-6)
    straight = run(fmu, host)
    assert_same(c.main, straight.main)  # saving the state does not disturb the run
    for tail in (c.restored, c.deserialized):
        assert tail is not None
        i = int(np.flatnonzero(c.main["time"] == tail["time"][0])[0])
        assert 0 < i < len(c.main["time"]) - 1
        assert_same(tail, {k: v[i:] for k, v in c.main.items()})


def test_without_libpython_preload_the_fmu_does_not_load(fmu, host, monkeypatch):
    env = chost.c_host_environment()
    del env["LD_PRELOAD"]
    monkeypatch.setattr(chost, "c_host_environment", lambda: dict(env))
    with pytest.raises(chost.CHostError, match="undefined symbol"):
        run(fmu, host)


NUMBA_MODEL = textwrap.dedent(
    '''
    import numba
    from pythonfmu import Fmi2Causality, Fmi2Slave, Real


    @numba.njit
    def decay(y, h):
        return y - h * y


    class NumbaDecay(Fmi2Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.y = 1.0
            self.register_variable(Real("y", causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            self.y = float(decay(self.y, step_size))
            return True
    '''
)


def test_numba_fmu_in_c_host(tmp_path, host):
    """An FMU whose do_step calls a numba-compiled function runs and exits
    cleanly (the host calls pythonfmu's finalizePythonInterpreter before
    exiting; without that such a process may abort at exit)."""
    pytest.importorskip("numba")
    from pythonfmu import FmuBuilder

    script = tmp_path / "numba_decay.py"
    script.write_text(NUMBA_MODEL)
    fmu = FmuBuilder.build_FMU(script, dest=tmp_path, project_files=[])
    c = chost.run_c_host(
        fmu, start_values={}, outputs=["y"], stop_time=1.0, step_size=0.25, build_dir=host,
    )
    expected = [1.0]
    for _ in range(4):
        expected.append(expected[-1] - 0.25 * expected[-1])
    np.testing.assert_array_equal(c["y"], expected)
