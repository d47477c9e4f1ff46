"""The FMU in independent FMI importers, each against fmpy running the same FMU (issue 12).

* the project's C host (harness/hosts/c_host/fmi2_host.c) with ``PATH=/usr/bin:/bin`` as its whole
  environment: the FMU starts its own Python (the status shim, fmu_src/status_shim/
  start_python.c), bit for bit the same results as fmpy; a moved Python fails cleanly and
  BISTABLE_ABSORBER_PYTHON brings it back;
* libcosimpy (the Open Simulation Platform's libcosim, a C++ engine on FMI Library, in a
  Python process: the FMU uses that process's Python): the absorber alone and the drop-tower
  system (absorber with F_ext + DropCarriage), against fmpy driving the same FMUs with
  libcosim's own algorithm and communication times -- bit for bit;
* ecos (ecospy's C++ engine): its command line, a C++ program without Python, under the same
  empty environment; and its Python API.

Importers that are not installed are skipped with the reason.  Each host runs in a fresh
process, whose exit status must be 0 (no abort at exit).
"""
import json
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

import harness.hosts.chost as chost

OVERRIDE = "BISTABLE_ABSORBER_PYTHON"
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")


# -- FMUs ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def coupled_fmu(tmp_path_factory):
    """The absorber with the coupling port F_ext (N = 100, scalar outputs)."""
    from harness.fmu import build as fmubuild
    return fmubuild.build(tmp_path_factory.mktemp("coupled") / "BistableAbsorber.fmu",
                           force_input=True, outputs=(), warm=False, reference=False)


@pytest.fixture(scope="module")
def carriage_fmu(tmp_path_factory):
    from harness.fmu import build as fmubuild
    return fmubuild.build(tmp_path_factory.mktemp("carriage") / "DropCarriage.fmu",
                           model="DropCarriage", reference=False)


def default_experiment(fmu):
    de = read_model_description(str(fmu)).defaultExperiment
    return float(de.startTime or 0.0), float(de.stopTime), float(de.stepSize), float(de.tolerance)


def fmpy_outputs(fmu, names, stop, step, tolerance=None, start_values=None):
    res = simulate_fmu(str(fmu), stop_time=stop, output_interval=step, output=list(names),
                       relative_tolerance=tolerance, start_values=start_values or {})
    return {name: np.asarray(res[name]) for name in ["time", *names]}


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


# -- libcosimpy ---------------------------------------------------------------------------------
_LIBCOSIM = textwrap.dedent(r"""
    import json, sys
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    from libcosimpy._internal import get_last_error_message
    job = json.loads(sys.argv[1])
    log_output_level(CosimLogLevel[job.get("log", "WARNING")])
    ex = CosimExecution.from_step_size(step_size=job["step_ns"])
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    idx, refs = {}, {}
    for name, path in job["fmus"].items():
        idx[name] = ex.add_local_slave(CosimLocalSlave(fmu_path=path, instance_name=name))
        refs[name] = {v.name.decode(): v.reference for v in ex.slave_variables(idx[name])}
    for name, values in job["start"].items():
        for var, value in values.items():
            assert ex.real_initial_value(idx[name], refs[name][var], value)
    for (a, x), (b, y) in job["connections"]:
        assert ex.connect_real_variables(idx[a], refs[a][x], idx[b], refs[b][y]) == 0
    ok = ex.simulate_until(target_time=job["steps"] * job["step_ns"])
    out = {name: dict(zip(names, obs.last_real_values(idx[name], [refs[name][n] for n in names])))
           for name, names in job["outputs"].items()}
    print(json.dumps({"ok": bool(ok), "error": get_last_error_message(), "outputs": out}))
""")


def run_libcosim(job, timeout=300):
    pytest.importorskip("libcosimpy", reason="libcosimpy is not installed (pip install "
                        "libcosimpy; the test extra has it)")
    proc = subprocess.run([sys.executable, "-c", _LIBCOSIM, json.dumps(job)], capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr  # a fresh process that exits cleanly
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["ok"], result["error"]
    return result["outputs"]


def libcosim_order_on_fmpy(fmus, start, connections, outputs, step_ns, steps):
    """libcosim's fixed-step algorithm on fmpy: setup, initial values, one initialisation
    iteration per FMU (outputs read, connections transferred), exit initialisation; then every
    step: the inputs transferred after the last step are set, all FMUs step from the same
    time (Jacobi), outputs are read.  Times as libcosim makes them from its nanoseconds:
    t = k H / 1e9 and the step ((k+1) H) / 1e9 - t."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    inst, vr = {}, {}
    for name, path in fmus.items():
        md = read_model_description(str(path))
        inst[name] = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                               modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        vr[name] = {v.name: v.valueReference for v in md.modelVariables}
        inst[name].instantiate()
        inst[name].setupExperiment(startTime=0.0)
        values = start.get(name, {})
        if values:
            inst[name].setReal([vr[name][k] for k in values], list(values.values()))

    def transfer():
        for (a, x), (b, y) in connections:
            value = inst[a].getReal([vr[a][x]])[0]
            pending.append((b, y, value))

    def apply():
        for b, y, value in pending:
            inst[b].setReal([vr[b][y]], [value])
        pending.clear()

    pending = []
    for f in inst.values():
        f.enterInitializationMode()
    for _ in inst:
        apply()
        transfer()
    apply()
    for f in inst.values():
        f.exitInitializationMode()
    transfer()
    for k in range(steps):
        apply()
        t = (k * step_ns) / 1e9
        h = ((k + 1) * step_ns) / 1e9 - t
        for f in inst.values():
            f.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        transfer()
    out = {name: dict(zip(names, inst[name].getReal([vr[name][n] for n in names])))
           for name, names in outputs.items()}
    for f in inst.values():
        f.terminate()
        f.freeInstance()
    return out


def test_libcosim_runs_the_absorber_alone_bit_for_bit_like_fmpy(default_fmu):
    names = ["KE_mid_max", "t_KE_mid_max", "energy_error", "y_impactor"]
    job = {"fmus": {"absorber": str(default_fmu)}, "start": {}, "connections": [],
           "outputs": {"absorber": names}, "step_ns": 100_000, "steps": 830}
    lc = run_libcosim(job)["absorber"]
    py = libcosim_order_on_fmpy({"absorber": default_fmu}, {}, [], job["outputs"], 100_000, 830)
    assert lc == py["absorber"]  # every output, bit for bit
    assert lc["KE_mid_max"] == pytest.approx(3.863010e-3, rel=1e-5)


def test_libcosim_runs_the_drop_tower_system_bit_for_bit_like_fmpy(coupled_fmu, carriage_fmu):
    """docs/cosim.md's system: carriage F_striker -> absorber F_ext, absorber y_impactor,
    v_impactor -> carriage y_striker, v_striker; Jacobi at H = 5e-5 s to 60 ms (past the
    wave's maximum at layer N/2, 54.8 ms)."""
    M, Mc, V, g = 0.05, 0.15, 1.5 * 3.590070882876045, 9.81
    start = {"absorber": {"M": M, "V": V, "F_ext": 0.0},
             "carriage": {"Mc": Mc, "k_s": 2e4, "c_s": 4.0, "g": g, "M_striker": M, "V": V,
                          "y_striker": 0.0, "v_striker": -V}}
    connections = [[["carriage", "F_striker"], ["absorber", "F_ext"]],
                   [["absorber", "y_impactor"], ["carriage", "y_striker"]],
                   [["absorber", "v_impactor"], ["carriage", "v_striker"]]]
    outputs = {"absorber": ["KE_mid_max", "t_KE_mid_max", "energy_error", "W_external",
                            "y_impactor"],
               "carriage": ["y_carriage", "v_carriage", "F_striker"]}
    fmus = {"absorber": str(coupled_fmu), "carriage": str(carriage_fmu)}
    job = {"fmus": fmus, "start": start, "connections": connections, "outputs": outputs,
           "step_ns": 50_000, "steps": 1200}
    lc = run_libcosim(job)
    py = libcosim_order_on_fmpy(fmus, start, connections, outputs, 50_000, 1200)
    assert lc == py  # both FMUs, every output, bit for bit
    a = lc["absorber"]
    # the wave's maximum (docs/cosim.md: 0.442 J at 54.8 ms; H = 5e-5 s is a coarse step)
    assert a["KE_mid_max"] == pytest.approx(0.442, rel=0.05)
    assert a["t_KE_mid_max"] == pytest.approx(0.0548, rel=0.05)
    assert a["W_external"] != 0 and a["energy_error"] < 1e-8


def test_libcosim_gets_bad_input_as_fmi2error_with_its_message(small_fmu):
    pytest.importorskip("libcosimpy", reason="libcosimpy is not installed")
    job = {"fmus": {"absorber": str(small_fmu)}, "start": {"absorber": {"M": -1.0}},
           "connections": [], "outputs": {"absorber": ["KE_mid_max"]}, "step_ns": 10**6,
           "steps": 10, "log": "INFO"}
    proc = subprocess.run([sys.executable, "-c", _LIBCOSIM, json.dumps(job)],
                          capture_output=True, text=True, timeout=300)
    log = proc.stdout + proc.stderr  # libcosim logs on stdout
    assert "[FMI status=error, category=logStatusError]" in log, log
    assert "impactor mass M [kg] = -1.0 is invalid" in log
    assert "status=fatal" not in log
    # libcosimc itself then ends the process: its execution thread lets the cosim::error
    # ("Model error: ...") escape (std::terminate, exit status 134). Not the FMU's doing.


def test_fresh_libcosim_processes_exit_cleanly(small_fmu):
    job = {"fmus": {"absorber": str(small_fmu)}, "start": {}, "connections": [],
           "outputs": {"absorber": ["KE_mid_max"]}, "step_ns": 10**7, "steps": 2}
    for _ in range(3):
        assert run_libcosim(job)["absorber"]["KE_mid_max"] > 0  # exit status 0 checked there


# -- ecos -----------------------------------------------------------------------------------------
def ecos_binaries(tmp_path):
    """ecospy's command line `ecos` (a C++ program), copied with its library into tmp_path
    (the wheel installs it without the executable bit); skip where it cannot run."""
    import importlib.util
    spec = importlib.util.find_spec("ecospy")  # not imported: it loads libecosc.so at import
    if spec is None:
        pytest.skip("ecospy is not installed (pip install ecospy; the test extra has it)")
    src = Path(spec.origin).parent / "binaries"
    for name in ("ecos", "libecosc.so"):
        shutil.copy2(src / name, tmp_path / name)
    exe = tmp_path / "ecos"
    exe.chmod(0o755)
    ldd = subprocess.run(["ldd", str(exe)], capture_output=True, text=True)
    if "not found" in ldd.stdout:
        pytest.skip("ecos lacks shared libraries (Debian: apt-get install libtbb12): "
                    + " ".join(l.split()[0] for l in ldd.stdout.splitlines() if "not found" in l))
    return exe


def test_ecos_command_line_runs_the_absorber_without_any_python_variable(default_fmu, tmp_path):
    exe = ecos_binaries(tmp_path)
    # ecos needs >= 100 steps: its progress report divides by steps/100 (SIGFPE below that)
    stop, step = 0.08, 0.0008
    proc = subprocess.run([str(exe), "simulate", "--path", str(default_fmu), "--stepSize",
                           str(step), "--stopTime", str(stop), "--noParallel"],
                          cwd=tmp_path, env={"PATH": "/usr/bin:/bin"}, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    csv_path = tmp_path / f"{default_fmu.stem}.csv"
    rows = [[x.strip() for x in line.split(",")] for line in csv_path.read_text().splitlines()]
    header = rows[0]
    last = dict(zip(header, rows[-1]))
    assert float(last["time"]) == pytest.approx(stop)
    py = fmpy_outputs(default_fmu, ["KE_mid_max", "energy_error"], stop, step)
    # ecos writes 6 decimals
    assert abs(float(last["instance::KE_mid_max[REAL]"]) - py["KE_mid_max"][-1]) <= 5e-7
    assert abs(float(last["instance::energy_error[REAL]"]) - py["energy_error"][-1]) <= 5e-7


_ECOSPY = textwrap.dedent(r"""
    import json, sys
    from ecospy import EcosLib, EcosSimulation, EcosSimulationStructure
    EcosLib.set_log_level("warn")
    fmu, step, stop = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    structure = EcosSimulationStructure()
    structure.add_model("absorber", fmu)
    with EcosSimulation(structure=structure, step_size=step) as sim:
        assert sim.init(), EcosLib.get_last_error()
        sim.step_until(stop)
        out = {n: sim.get_real("absorber::" + n) for n in ("KE_mid_max", "energy_error")}
        sim.terminate()
    print(json.dumps(out))
""")


def test_ecospy_runs_the_absorber_bit_for_bit_like_fmpy(default_fmu, tmp_path):
    ecos_binaries(tmp_path)  # skips where ecos cannot run
    stop, step = 0.08, 0.0008
    proc = subprocess.run([sys.executable, "-c", _ECOSPY, str(default_fmu), str(step), str(stop)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    py = fmpy_outputs(default_fmu, ["KE_mid_max", "energy_error"], stop, step)
    # ecos sums its steps (t = 0.07999999999999996 at the end); the absorber's results do not
    # depend on the communication points
    assert out["KE_mid_max"] == py["KE_mid_max"][-1]
    assert out["energy_error"] == py["energy_error"][-1]


# -- what the FMU carries -------------------------------------------------------------------------
def test_fmu_carries_its_python_record_documentation_and_reference_result(tmp_path):
    from harness.fmu import build as fmubuild
    from fmpy.validation import validate_fmu
    fmu = fmubuild.build(tmp_path / "BistableAbsorber.fmu", n_layers=10, warm=False)
    assert validate_fmu(str(fmu)) == []
    with zipfile.ZipFile(fmu) as z:
        env = json.loads(z.read("resources/python_env.json"))
        page = z.read("documentation/index.html").decode()
        ref = z.read("documentation/BistableAbsorber_ref.csv").decode()
        assert "resources/python_env.py" in z.namelist()  # the shim runs it for the override
    # the building interpreter, as it starts (sys.path with .pth files resolved)
    started = json.loads(subprocess.run(
        [sys.executable, "-c", "import json, sys; print(json.dumps(sys.path[1:]))"],
        capture_output=True, text=True, check=True).stdout)
    assert env["executable"] == sys.executable and env["prefix"] == sys.prefix
    assert env["base_prefix"] == sys.base_prefix and Path(env["libpython"]).is_file()
    assert env["sys_path"] == [p for p in started if p]
    assert env["requires"] == ["numpy", "numba"] and env["modules"]["numba"]["version"]
    # index.html: every variable of the modelDescription, with its causality and unit
    md = read_model_description(str(fmu))
    for v in md.modelVariables:
        shown = "KE[1]..KE[10]" if v.name.startswith("KE[") else v.name
        assert f"<code>{shown}</code>" in page, v.name
        assert v.causality in page
        if v.unit:
            assert f"<td>{v.unit}</td>" in page
    for words in (OVERRIDE, sys.executable, "numba", "BistableAbsorber_ref.csv",
                  "--force-input"):
        assert words in page, words
    # the reference result: the default experiment's outputs, as fmpy gives them
    table = fmubuild._docs().read_reference(ref)
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert list(table) == ["time", *outputs]
    start, stop, _, tol = default_experiment(fmu)
    py = fmpy_outputs(fmu, outputs, stop, (stop - start) / 100, tol)
    assert len(table["time"]) == 101
    for name in ["time", *outputs]:
        np.testing.assert_array_equal(table[name], py[name], err_msg=name)


def test_the_coupled_build_documents_its_coupling_recipe(coupled_fmu, carriage_fmu):
    for fmu, words in ((coupled_fmu, ("DropCarriage.F_striker", "BistableAbsorber.F_ext",
                                      "DropCarriage.y_striker", "<code>F_ext</code>")),
                       (carriage_fmu, ("F_striker", "F_ext", "y_striker", "M_striker"))):
        page = zipfile.ZipFile(fmu).read("documentation/index.html").decode()
        for word in words:
            assert word in page, (fmu, word)
