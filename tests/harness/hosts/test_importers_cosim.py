"""The FMU in independent co-simulation engines, each against fmpy running the same FMU
(issue 12):

* libcosimpy (the Open Simulation Platform's libcosim, a C++ engine on FMI Library, in a
  Python process: the FMU uses that process's Python): the absorber alone and the drop-tower
  system (absorber with F_ext + DropCarriage), against fmpy driving the same FMUs with
  libcosim's own algorithm and communication times -- bit for bit;
* ecos (ecospy's C++ engine): its command line, a C++ program without Python, under an empty
  environment; and its Python API.

Importers that are not installed are skipped with the reason.  Each host runs in a fresh
process, whose exit status must be 0 (no abort at exit). The project's C host:
test_importers_c_host.py.
"""
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from fmpy import read_model_description
from host_helpers import fmpy_outputs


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
