"""The FMUs in other people's hosts, run as a host without Python runs them (``env -i
PATH=/usr/bin:/bin HOME=<temp>``: the FMU starts the Python it was built with), against fmpy
running the same experiment: fmusim (the Modelica Association's reference host) on the default,
sweep, kinematic-port and FMI 3.0 builds; the FMU Compliance Checker on the FMI 2.0 builds;
OMSimulator on the default FMU. OMSimulator on the SSP package, against libcosim:
tests/harness/cosim/test_ssp.py. Where the tools or their libraries are missing the tests skip
saying which (tests/fmitools.py).

What agrees how (measured on this project's machine, worst over the run of
max |host - fmpy| / max |fmpy|):

* fmusim steps at n h like fmpy: the same values to its CSV's 16 digits (KE_mid_max,
  y_impactor <= 2.4e-16 of the signal, on every build; KE_mid_max at the stop time the same
  double) but for the last point, where KE[50] differs by 3.7e-15 (fmpy's last step is a few
  ulps off: all three C hosts agree there); it stops a point early where n h passes the stop
  time by a rounding (the kinematic build's default experiment);
* the Compliance Checker and OMSimulator step at t += h: communication points a few ulps
  off fmpy's, so the integrator (rtol 1e-12) takes other steps: the values agree to the
  integrator's tolerance (KE_mid_max 1.4e-13, KE[50] 4.9e-13 of the signal; energy_error
  within 1.2e-16), not to the bit; KE_mid_max at the stop time the same double.
"""
import numpy as np
import pytest
from host_helpers import default_experiment, fmpy_outputs

import fmitools

SCALARS = ["KE_mid_max", "energy_error", "y_impactor"]
#: the builds fmusim runs: (conftest fixture, outputs compared, start values)
BUILDS = {
    "default": ("default_fmu", SCALARS + ["KE[50]"], {}),
    "sweep": ("sweep_fmu", SCALARS, {}),
    "kinematic": ("small_drive_fmu", SCALARS + ["F_drive"], {"M": 0.05, "V": 2.0}),
    "fmi3": ("default_fmu3", SCALARS, {}),
}
#: fmusim against fmpy (the same communication points): its CSV's 16 digits
FMUSIM_RTOL = 1e-14
#: the Compliance Checker and OMSimulator (points a few ulps off): the integrator's rtol 1e-12
OTHER_POINTS_RTOL = 1e-11


def _experiment(fmu):
    _, stop, step, tol = default_experiment(fmu)
    return stop, step, tol


#: energy_error is itself a relative error near round-off (~1e-11): held to an absolute bound
ENERGY_ERROR_ATOL = 1e-13


def _check_against_fmpy(tool, py, names, rtol, what):
    signals = [n for n in names if n != "energy_error"]
    worst = fmitools.worst_difference(tool, py, signals)
    assert all(v <= rtol for v in worst.values()), (what, worst)
    if "energy_error" in names:
        n = min(len(tool["time"]), len(py["time"]))
        worst["energy_error (absolute)"] = float(np.max(np.abs(
            tool["energy_error"][:n] - py["energy_error"][:n])))
        assert worst["energy_error (absolute)"] <= ENERGY_ERROR_ATOL, (what, worst)
    n, end = len(tool["time"]), py["time"][-1]
    assert n >= len(py["time"]) - 1, (what, n, len(py["time"]))  # at most the last point short
    at_end = abs(tool["time"][-1] - end) <= 1e-15 * end  # else fmusim's point before
    final = tool["KE_mid_max"][-1], py["KE_mid_max"][-1 if at_end else n - 1]
    assert abs(final[0] / final[1] - 1) <= rtol, (what, final)
    return worst


@pytest.mark.parametrize("build", list(BUILDS))
def test_fmusim_runs_each_build_like_fmpy(build, request, tmp_path):
    fixture, names, start = BUILDS[build]
    tool_path = fmitools.require("fmusim")  # skip before a build where the tool is missing
    fmu = request.getfixturevalue(fixture)
    stop, step, tol = _experiment(fmu)
    args = ["--interface-type", "cs", "--stop-time", repr(stop), "--output-interval",
            repr(step), "--tolerance", repr(tol), "--output-file", "out.csv"]
    for name, value in start.items():
        args += ["--start-value", name, repr(value)]
    for name in names:
        args += ["--output-variable", name]
    fmitools.run(tool_path.name, [*args, fmu], tmp_path)
    tool = fmitools.read_csv(tmp_path / "out.csv")
    py = fmpy_outputs(fmu, names, stop, step, tol, start)
    np.testing.assert_allclose(tool["time"], py["time"][:len(tool["time"])], rtol=1e-15)
    _check_against_fmpy(tool, py, names, FMUSIM_RTOL, f"fmusim, {build}")
    if build == "kinematic":
        assert np.max(np.abs(tool["F_drive"])) > 1.0  # the port was used


@pytest.mark.parametrize("fixture", ["default_fmu", "sweep_fmu", "small_drive_fmu"])
def test_the_compliance_checker_passes_the_fmi2_builds_and_simulates_them_like_fmpy(
        fixture, request, tmp_path):
    fmitools.require("fmuCheck.linux64")
    fmu = request.getfixturevalue(fixture)
    stop, step, tol = _experiment(fmu)
    (tmp_path / "unpack").mkdir()
    fmitools.run("fmuCheck.linux64", ["-k", "xml", "-k", "cs", "-h", repr(step), "-n", "0",
                                      "-l", "3", "-t", "unpack", "-o", "out.csv", "-e",
                                      "check.log", fmu], tmp_path)
    log = (tmp_path / "check.log").read_text()
    for words in ("FMU reported:\n\t0 warning(s) and error(s)", "0 Warning(s)", "0 Error(s)"):
        assert words in log, log[-3000:]
    tool = fmitools.read_csv(tmp_path / "out.csv")
    py = fmpy_outputs(fmu, SCALARS, stop, step, tol)
    assert tool["time"][-1] == stop
    _check_against_fmpy(tool, py, SCALARS, OTHER_POINTS_RTOL, f"fmuCheck, {fixture}")


def test_omsimulator_runs_the_default_fmu_like_fmpy(default_fmu, tmp_path):
    # OMSimulator takes a single FMU's start, stop, step and tolerance from its
    # DefaultExperiment; its .mat result keeps every double (its CSV 12 digits)
    fmitools.require("OMSimulator")
    stop, step, tol = _experiment(default_fmu)
    fmitools.run("OMSimulator", ["--resultFile=out.mat", default_fmu], tmp_path)
    tool = fmitools.last_at_each_time(fmitools.read_mat(tmp_path / "out.mat"))
    names = SCALARS + ["KE[50]"]
    py = fmpy_outputs(default_fmu, names, stop, step, tol)
    assert tool["time"][-1] == stop
    _check_against_fmpy(tool, py, names, OTHER_POINTS_RTOL, "OMSimulator, default FMU")
