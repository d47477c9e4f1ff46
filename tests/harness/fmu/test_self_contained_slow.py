"""The slow run of the self-contained build (build_fmu.py --self-contained; the quick checks:
tests/harness/fmu/test_self_contained.py): each build takes 30-60 s (the runtime bundled,
the core compiled ahead for the CPUs it ships for), so every test here is marked slow.

On a machine without Python (harness/hosts/without_python.py: a private mount namespace that
hides every Python installation, venv, site-packages and cache), against the default build of
the same options run in the same host outside the namespace, on this machine's Python:

* the FMI 3.0 build in the project's FMI 3.0 C host: every output bit for bit over 1,000
  communication steps, the KE array of every layer included, in the main run, after fmi3Reset
  and from the state saved half way (get/set and serialised);
* fmusim (the Modelica Association's reference host, tests/fmitools.py) on the FMI 2.0 and
  FMI 3.0 builds: KE_mid_max over the whole run, the same doubles;
* the sweep build (no per-layer outputs) and the kinematic-port build (N = 10) in the FMI 2.0
  C host: every output bit for bit, with fmi2Reset and the saved states.
"""
import numpy as np
import pytest
from host_helpers import default_experiment

import fmitools
from harness.hosts import without_python
from harness.hosts.chost import run_c_host
from harness.hosts.chost3 import run_fmi3_host

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(without_python.available() is not None,
                                 reason=f"no private mount namespace: "
                                        f"{without_python.available()}")]

STOP = 0.08377449317477424  # the default experiment (T_s)
SCALARS = ["KE_mid", "KE_mid_max", "t_KE_mid_max", "contact_force", "energy_error", "E_kinetic"]
RUNS = {"main", "reset", "restored", "deserialized"}


@pytest.fixture(scope="session")
def self_contained_fmu3(build_self_contained):
    """The default build (N = 100, the KE array), FMI 3.0, self-contained."""
    return build_self_contained("fmu3_sc", fmi_version=3)


@pytest.fixture(scope="session")
def self_contained_sweep_fmu(build_self_contained):
    """The sweep build (conftest's sweep_fmu: no per-layer outputs), self-contained."""
    return build_self_contained("fmu_sweep_sc", outputs=())


@pytest.fixture(scope="session")
def self_contained_small_drive_fmu(build_self_contained):
    """The kinematic-port build of conftest's small_drive_fmu (N = 10), self-contained."""
    return build_self_contained("fmu_small_drive_sc", n_layers=10,
                                outputs=("ke", "strain", "ke_max"), drive_input=True)


def _assert_runs_equal(ours, theirs, names):
    assert set(ours) == RUNS == set(theirs), (set(ours), set(theirs))
    for run in RUNS:
        for name in ["time", *names]:
            np.testing.assert_array_equal(ours[run][name], theirs[run][name],
                                          err_msg=f"{run}: {name}")


def test_fmi3_build_in_the_fmi3_c_host_without_python_bit_for_bit(self_contained_fmu3,
                                                                    default_fmu3):
    names = [*SCALARS, "KE"]
    args = ({}, names, STOP, STOP / 1000)
    kw = dict(reset=True, state=True, timeout=600)
    ours = run_fmi3_host(self_contained_fmu3, *args, without_python=True, **kw)
    theirs = run_fmi3_host(default_fmu3, *args, **kw)
    _assert_runs_equal(ours, theirs, names)
    assert ours["main"]["KE"].shape == (1001, 100)
    assert ours["main"]["KE_mid_max"][-1] > 0


def _fmusim_args(fmu, out_csv):
    _, stop, step, tol = default_experiment(fmu)
    return ["--interface-type", "cs", "--stop-time", repr(stop), "--output-interval",
            repr(step), "--tolerance", repr(tol), "--output-variable", "KE_mid_max",
            "--output-file", str(out_csv), str(fmu)]


@pytest.mark.parametrize("version", [2, 3])
def test_fmusim_runs_the_self_contained_build_without_python(version, request, tmp_path):
    fmusim = fmitools.require("fmusim")  # skip before a build where the tool is missing
    ours_fmu = request.getfixturevalue("self_contained_fmu" if version == 2
                                       else "self_contained_fmu3")
    default = request.getfixturevalue("default_fmu" if version == 2 else "default_fmu3")
    proc = without_python.run_without_python(
        [fmusim, *_fmusim_args(ours_fmu, tmp_path / "ours.csv")],
        visible=[tmp_path, ours_fmu.parent, fmusim.parent.parent], home=str(tmp_path / "home"),
        timeout=600)
    assert proc.returncode == 0, (proc.returncode, (proc.stdout + proc.stderr)[-3000:])
    fmitools.run("fmusim", _fmusim_args(default, tmp_path / "theirs.csv"), tmp_path)
    ours = fmitools.read_csv(tmp_path / "ours.csv")
    theirs = fmitools.read_csv(tmp_path / "theirs.csv")
    assert len(ours["time"]) == len(theirs["time"]) > 1000
    np.testing.assert_array_equal(ours["time"], theirs["time"])
    np.testing.assert_array_equal(ours["KE_mid_max"], theirs["KE_mid_max"])
    assert ours["KE_mid_max"][-1] == pytest.approx(3.863e-3, rel=1e-3)


def _c_host_both(ours_fmu, theirs_fmu, names, start, stop, steps):
    kw = dict(start_values=start, outputs=names, stop_time=stop, step_size=stop / steps,
              reset=True, state=True, timeout=600)
    ours = run_c_host(ours_fmu, without_python=True, **kw)
    theirs = run_c_host(theirs_fmu, **kw)
    assert "the FMU's own runtime" in ours.stderr, ours.stderr[-2000:]
    _assert_runs_equal(ours.runs, theirs.runs, names)
    assert len(ours["time"]) == steps + 1
    return ours


def test_sweep_build_in_the_c_host_without_python_bit_for_bit(self_contained_sweep_fmu,
                                                               sweep_fmu):
    _c_host_both(self_contained_sweep_fmu, sweep_fmu, [*SCALARS, "y_impactor"], {}, STOP, 200)


def test_kinematic_port_build_in_the_c_host_without_python_bit_for_bit(
        self_contained_small_drive_fmu, small_drive_fmu):
    _, stop, _, _ = default_experiment(small_drive_fmu)
    names = [*SCALARS, "F_drive", "dF_drive", "contact_force_max", "KE[1]", "KE[5]", "KE[10]"]
    ours = _c_host_both(self_contained_small_drive_fmu, small_drive_fmu, names,
                        {"M": 0.05, "V": 2.0}, stop, 200)
    assert np.max(np.abs(ours["F_drive"])) > 1.0  # the port was used
