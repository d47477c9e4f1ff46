"""The drop tower as an SSP 1.0 package (harness/cosim/ssp.py): valid against the SSP schemas,
complete (a connection, a unit or a parameter binding taken out is caught), and run unchanged
-- nothing set -- in libcosim (``CosimExecution.from_ssp_file``) and in the project's master,
within 1e-3 of the independently computed monolithic solution; in OMSimulator (its stop time
on its command line, as the package says) like libcosim to 1e-9 (measured 7e-11). The slow
run: the package of self-contained FMUs (``cosim --ssp OUT.ssp --self-contained``) in
OMSimulator on a machine without Python (harness/hosts/without_python.py), like libcosim on
the default package to 1e-9, and in libcosim bit for bit."""
from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from harness import cosim
from harness.cosim.libcosim_master import run_libcosim_ssp
from harness.cosim.ssp import read_ssp, run_in_project_master, scenario_of, write_ssp

pytest.importorskip("libcosimpy")

#: the drop tower's monolithic solution, written independently of this project's code (issue
#: "The coupled system as a standard file"): max KE at layer N/2 and the peak contact force
KE_MID_MAX_J, PEAK_FORCE_N = 0.44233900297, 2118.6237


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return cosim.build_fmus(tmp_path_factory.mktemp("ssp_fmus"), port_name="kinematic")


@pytest.fixture(scope="module")
def package(fmus, tmp_path_factory):
    return write_ssp(tmp_path_factory.mktemp("ssp") / "drop_tower.ssp", fmus=fmus)


def test_the_package_runs_unchanged_in_libcosim_and_the_projects_master(package):
    ssp = read_ssp(package)
    assert ssp["step"] == 1e-4 and ssp["components"]["absorber"]["reals"]["M"] == 0.05
    lc = run_libcosim_ssp(package)["absorber"]
    assert abs(lc["KE_mid_max"] / KE_MID_MAX_J - 1) < 1e-3
    assert abs(lc["contact_force_max"] / PEAK_FORCE_N - 1) < 1e-3
    own = run_in_project_master(package)
    assert own["port"] == "kinematic" and own["steps"] == 838
    # no feedthrough in the kinematic port: every master gets the same numbers
    assert abs(own["ke_mid_max"] / lc["KE_mid_max"] - 1) < 1e-10
    assert abs(own["peak_contact_force"] / lc["contact_force_max"] - 1) < 1e-10


def test_the_package_runs_unchanged_in_omsimulator_like_libcosim(package, tmp_path):
    # OMSimulator (a C++ SSP tool, no Python: env -i, tests/fmitools.py) finds its fixed step
    # in the package's org.openmodelica annotation, but takes the stop time from its command
    # line only (default 1 s): the package's description says so, and the test passes it
    import fmitools
    fmitools.require("OMSimulator")
    ssp = read_ssp(package)
    assert f"--stopTime={ssp['stop']!r}" in zipfile.ZipFile(package).read(
        "SystemStructure.ssd").decode()
    fmitools.run("OMSimulator", [f"--stopTime={ssp['stop']!r}", "--resultFile=out.mat", package],
                 tmp_path)
    om = fmitools.last_at_each_time(fmitools.read_mat(tmp_path / "out.mat"))
    absorber = {k.rsplit(".", 1)[1]: v for k, v in om.items() if ".absorber." in k}
    assert om["time"][-1] == ssp["stop"] and np.all(np.diff(om["time"]) <= 1.0001 * ssp["step"])
    lc = run_libcosim_ssp(package)["absorber"]
    assert abs(absorber["KE_mid_max"][-1] / lc["KE_mid_max"] - 1) < 1e-9
    assert abs(absorber["contact_force_max"][-1] / lc["contact_force_max"] - 1) < 1e-9


def test_omsimulators_step_must_be_libcosims(package, tmp_path):
    bad = _edited(package, tmp_path, r'stepSize="0.0001"', 'stepSize="0.001"')
    with pytest.raises(ValueError, match="stepSize = 0.001 s differs from libcosim's"):
        read_ssp(bad)


def _edited(package, tmp_path, pattern, replacement):
    """The package with the first match of ``pattern`` in SystemStructure.ssd replaced."""
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(package) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                text, n = re.subn(pattern, replacement, data.decode(), count=1, flags=re.S)
                assert n == 1, pattern
                data = text.encode()
            dst.writestr(item, data)
    return bad


def _without(package, tmp_path, pattern):
    """The package with the first match of ``pattern`` cut out of SystemStructure.ssd."""
    return _edited(package, tmp_path, pattern, "")


@pytest.mark.parametrize("piece, pattern", [
    ("a connection", r"<ssd:Connection [^>]*endConnector=\"a_drive\"\s*/>"),
    ("a unit", r"<ssc:Unit name=\"m/s2\">.*?</ssc:Unit>"),
    ("a parameter binding", r"<ssd:ParameterBindings>\s*<ssd:ParameterBinding "
                            r"source=\"resources/absorber.ssv\"\s*/>\s*</ssd:ParameterBindings>"),
])
def test_the_check_fails_when_a_piece_is_taken_out(package, tmp_path, piece, pattern):
    scenario_of(read_ssp(package))  # complete: the schema check and the recipe pass
    with pytest.raises(ValueError):
        scenario_of(read_ssp(_without(package, tmp_path, pattern)))


def test_the_absorber_drops_into_a_users_system(fmus, package, tmp_path):
    # the carriage as "your partner FMU", with its own defaults (the example's) and the
    # connections given on the command line's form: the same run as the drop tower's
    absorber, carriage = fmus
    mine = write_ssp(tmp_path / "mine.ssp", fmus=(absorber,), partner=carriage,
                     partner_connections=["partner.y_carriage=absorber.y_drive",
                                          "partner.v_carriage=absorber.v_drive",
                                          "partner.a_carriage=absorber.a_drive",
                                          "absorber.F_drive=partner.F_drive",
                                          "absorber.dF_drive=partner.dF_drive"])
    ssp = read_ssp(mine)
    assert set(ssp["components"]) == {"absorber", "partner"}
    assert not ssp["components"]["partner"]["reals"]  # nothing set on the partner
    with pytest.raises(ValueError, match="drop tower"):
        scenario_of(ssp)  # the project's master runs the drop tower only
    assert run_libcosim_ssp(mine)["absorber"] == run_libcosim_ssp(package)["absorber"]


def test_a_connection_spec_names_component_and_variable(tmp_path):
    from harness.cosim.ssp import parse_connections
    assert parse_connections(["a.x=b.y"]) == [(("a", "x"), ("b", "y"))]
    with pytest.raises(ValueError, match="COMPONENT.OUTPUT"):
        parse_connections(["ax=b.y"])


ECOS = r'''
import json, sys
from ecospy import EcosSimulation
path, step, stop, pset = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
with EcosSimulation(step_size=step, ssp_path=path) as sim:
    sim.init(parameter_set=pset)
    sim.step_until(stop)
    print(json.dumps({k: sim.get_real(f"absorber::{k}") for k in ("KE_mid_max", "contact_force_max")}))
    sim.terminate()
'''


def test_the_package_runs_in_ecos_choosing_its_parameter_set_by_name(package):
    # ecos (an independent C++ SSP engine) applies a package's parameter sets only by name:
    # the package's single name selects them all, nothing else is set
    import subprocess
    import sys
    try:
        import ecospy  # noqa: F401  (loads libecosc.so, which needs Debian's libtbb12)
    except (ImportError, OSError) as exc:
        pytest.skip(f"ecospy cannot load: {exc} (.ci/run installs libtbb12 where apt works)")
    ssp = read_ssp(package)
    proc = subprocess.run([sys.executable, "-c", ECOS, str(package), repr(ssp["step"]),
                           repr(ssp["stop"]), "drop_tower"], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    import json
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert abs(r["KE_mid_max"] / KE_MID_MAX_J - 1) < 1e-3
    assert abs(r["contact_force_max"] / PEAK_FORCE_N - 1) < 1e-3


@pytest.mark.slow
def test_a_self_contained_package_runs_in_omsimulator_without_python(package, tmp_path):
    # `cosim --ssp OUT.ssp --self-contained` (two self-contained builds, ~1 min each):
    # OMSimulator (a C++ tool) runs the package on a machine without Python
    # (harness/hosts/without_python.py), its FMUs on their own runtime, with libcosim's
    # numbers on the default package (to 1e-9, as OMSimulator on that package)
    import json
    import subprocess
    import sys

    import fmitools
    from harness.hosts import without_python
    why = without_python.available()
    if why:
        pytest.skip(f"no private mount namespace: {why}")
    omsimulator = fmitools.require("OMSimulator")
    out = tmp_path / "drop_tower_self_contained.ssp"
    proc = subprocess.run([sys.executable, "-m", "harness", "cosim", "--ssp", str(out),
                           "--self-contained"], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    assert "self-contained" in proc.stdout, proc.stdout
    size = out.stat().st_size
    print(f"self-contained package: {size / 1e6:.1f} MB")
    assert size < 300e6, size
    ssp = read_ssp(out)
    with zipfile.ZipFile(out) as z:
        for comp in ssp["components"].values():
            z.extract(comp["source"], tmp_path / "fmus")
    for comp in ssp["components"].values():
        with zipfile.ZipFile(tmp_path / "fmus" / comp["source"]) as fmu:
            record = json.loads(fmu.read("resources/python_env.json"))
            assert record["kind"] == "self-contained", comp["source"]
            assert 'needsExecutionTool="false"' in fmu.read("modelDescription.xml").decode()
    work = tmp_path / "om"
    work.mkdir()
    proc = without_python.run_without_python(
        [omsimulator, f"--stopTime={ssp['stop']!r}", f"--resultFile={work / 'out.mat'}",
         f"--tempDir={work / 'temp'}", f"--workingDir={work}", out],
        visible=[tmp_path, omsimulator.parent.parent], timeout=600)
    assert proc.returncode == 0, (proc.returncode, (proc.stdout + proc.stderr)[-3000:])
    om = fmitools.last_at_each_time(fmitools.read_mat(work / "out.mat"))
    absorber = {k.rsplit(".", 1)[1]: v for k, v in om.items() if ".absorber." in k}
    assert om["time"][-1] == ssp["stop"]
    lc = run_libcosim_ssp(package)["absorber"]
    for name in ("KE_mid_max", "contact_force_max"):
        print(f"{name}: OMSimulator without Python {float(absorber[name][-1])!r}, libcosim "
              f"{lc[name]!r}, relative difference {absorber[name][-1] / lc[name] - 1:+.1e}")
        assert abs(absorber[name][-1] / lc[name] - 1) < 1e-9, (name, absorber[name][-1], lc[name])
    # libcosim (in this Python process: the FMUs run in its interpreter) runs the package
    # with the default package's numbers, bit for bit
    assert run_libcosim_ssp(out)["absorber"] == lc


@pytest.mark.parametrize("partner", [False, True])
def test_self_contained_reaches_the_builds_of_the_package(fmus, tmp_path, monkeypatch, partner):
    # `cosim --ssp --self-contained` builds every FMU it builds self-contained (the carriage
    # too; with --partner only the absorber): the build's calls recorded, the default FMUs
    # standing in for the builds (the builds themselves: the slow test above)
    import shutil

    from harness.cli import main
    from harness.cosim import fmus as cosim_fmus
    calls = []

    def build(out, model="BistableAbsorber", **options):
        calls.append((model, options.get("self_contained")))
        return Path(shutil.copy(fmus[0] if model == "BistableAbsorber" else fmus[1], out))
    monkeypatch.setattr(cosim_fmus, "build", build)
    argv = ["cosim", "--ssp", str(tmp_path / "p.ssp"), "--self-contained"]
    if partner:
        argv += ["--partner", str(fmus[1]), "--connect", "partner.y_carriage=absorber.y_drive"]
    assert main(argv) == 0
    assert calls == [("BistableAbsorber", True)] + [("DropCarriage", True)] * (not partner)
    assert main(["cosim", "--self-contained"]) == 2  # applies to --ssp only
