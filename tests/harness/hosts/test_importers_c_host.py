"""The FMU in the project's C host, an independent FMI importer, against fmpy running the same
FMU (issue 12): the C host (harness/hosts/c_host/fmi2_host.c) with ``PATH=/usr/bin:/bin`` as its
whole environment: the FMU starts its own Python (the status shim, fmu_src/status_shim/
start_python.c), bit for bit the same results as fmpy; a moved Python fails cleanly and
BISTABLE_ABSORBER_PYTHON brings it back. The other importers (libcosimpy, ecos):
test_importers_cosim.py.

Each host runs in a fresh process, whose exit status must be 0 (no abort at exit).
"""
import json
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from host_helpers import OVERRIDE, default_experiment, fmpy_outputs

import harness.hosts.chost as chost

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")


def with_record(fmu, out, **changes):
    """A copy of ``fmu`` whose resources/python_env.json has ``changes``."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename == "resources/python_env.json":
                data = json.dumps({**json.loads(data), **changes}, indent=1).encode()
            dst.writestr(info, data)
    return out


# -- the C host, no Python variable at all -------------------------------------------------------
@needs_gcc
def test_c_host_with_only_path_set_runs_the_default_fmu_bit_for_bit_like_fmpy(default_fmu):
    _, stop, step, tol = default_experiment(default_fmu)
    names = ["KE_mid_max", "energy_error", "y_impactor", "KE[50]"]
    c = chost.run_c_host(default_fmu, start_values={}, outputs=names, stop_time=stop,
                         step_size=step, tolerance=tol, timeout=300)
    assert c.environment == {"PATH": "/usr/bin:/bin"}  # env -i PATH=/usr/bin:/bin
    assert "started Python" in c.stderr and sys.executable in c.stderr  # its own, the recorded one
    py = fmpy_outputs(default_fmu, names, stop, step, tol)
    assert len(c["time"]) == len(py["time"]) == round(stop / step) + 1
    for name in ["time", *names]:
        np.testing.assert_array_equal(c[name], py[name], err_msg=name)
    assert c["KE_mid_max"][-1] == pytest.approx(3.863010e-3, rel=1e-5)  # README's value


@needs_gcc
def test_c_host_with_only_path_set_runs_the_force_input_fmu_bit_for_bit_like_fmpy(coupled_fmu):
    start = {"M": 0.05, "V": 5.385, "F_ext": -0.05 * 9.81}
    names = ["KE_mid_max", "energy_error", "W_external", "y_impactor"]
    c = chost.run_c_host(coupled_fmu, start_values=start, outputs=names, stop_time=0.02,
                         step_size=1e-4, tolerance=1e-12, timeout=300)
    assert c.environment == {"PATH": "/usr/bin:/bin"}
    py = fmpy_outputs(coupled_fmu, names, 0.02, 1e-4, 1e-12, start)
    for name in ["time", *names]:
        np.testing.assert_array_equal(c[name], py[name], err_msg=name)
    assert c["W_external"][-1] != 0  # the port was used


def _fails_cleanly(result, *words):
    assert result.returncode == 1, (result.returncode, result.stderr)  # the host's own exit
    assert "fmi2Instantiate failed" in result.stderr
    assert "[Error]" in result.stderr and "cannot start the Python this FMU runs in" in result.stderr
    for word in (OVERRIDE, *words):
        assert word in result.stderr, (word, result.stderr)


@needs_gcc
def test_a_moved_python_fails_cleanly_and_the_override_variable_brings_it_back(small_fmu,
                                                                               tmp_path):
    moved = tmp_path / "moved" / "venv"
    fmu = with_record(small_fmu, tmp_path / "moved.fmu", executable=str(moved / "bin/python"),
                      libpython=str(moved / "lib/libpython3.so"))
    run = dict(start_values={}, outputs=["KE_mid_max", "energy_error"], stop_time=0.02,
               step_size=0.01, timeout=300)
    c = chost.run_c_host(fmu, check=False, **run)
    _fails_cleanly(c, str(moved / "bin/python"), "python_env.json")
    reference = chost.run_c_host(small_fmu, **run)
    for override in (sys.executable, sys.prefix):  # the interpreter, or its environment's folder
        c = chost.run_c_host(fmu, extra_env={OVERRIDE: override}, **run)
        assert f"chosen by {OVERRIDE}={override}" in c.stderr
        np.testing.assert_array_equal(c["KE_mid_max"], reference["KE_mid_max"])
        np.testing.assert_array_equal(c["energy_error"], reference["energy_error"])


@needs_gcc
def test_the_override_variable_pointing_at_a_missing_or_unfit_python_fails_cleanly(small_fmu,
                                                                                   tmp_path):
    run = dict(start_values={}, outputs=["KE_mid_max"], stop_time=0.01, step_size=0.01,
               timeout=300, check=False)
    missing = tmp_path / "nowhere" / "python"
    _fails_cleanly(chost.run_c_host(small_fmu, extra_env={OVERRIDE: str(missing)}, **run),
                   f"{missing} does not exist")
    # a Python without numpy and numba: a fresh virtual environment of the same base
    bare = tmp_path / "bare"
    subprocess.run([getattr(sys, "_base_executable", sys.executable), "-m", "venv",
                    "--without-pip", str(bare)], check=True)
    c = chost.run_c_host(small_fmu, extra_env={OVERRIDE: str(bare)}, **run)
    _fails_cleanly(c, "lacks numpy, numba", str(bare))
    # a description that is not one
    bad = tmp_path / "env.json"
    bad.write_text('{"format": "something else"}')
    _fails_cleanly(chost.run_c_host(small_fmu, extra_env={OVERRIDE: str(bad)}, **run),
                   "does not describe a Python environment")


@needs_gcc
def test_bad_input_is_fmi2error_with_its_message_in_the_c_host(small_fmu):
    c = chost.run_c_host(small_fmu, start_values={"M": -1.0}, outputs=["KE_mid_max"],
                         stop_time=0.01, step_size=0.01, timeout=300, check=False)
    assert c.returncode == 1
    assert "fmi2SetReal returned fmi2Error" in c.stderr
    assert "[Error]" in c.stderr and "impactor mass M [kg] = -1.0 is invalid" in c.stderr
    assert "[Fatal]" not in c.stderr


@needs_gcc
def test_fresh_c_host_processes_exit_cleanly(small_fmu):
    # a generic host: no finalizePythonInterpreter() call (20 of 20 by hand, README)
    for _ in range(5):
        c = chost.run_c_host(small_fmu, start_values={}, outputs=["KE_mid_max"], stop_time=0.02,
                             step_size=0.01, finalize=False, debug_logging=False, timeout=300,
                             check=False)
        assert c.returncode == 0, c.stderr
        assert c["KE_mid_max"][-1] > 0
