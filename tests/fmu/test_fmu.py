"""The FMU through fmpy: model description, agreement with the core, state, reset, bad input.

The state, reset and bad-input tests (``small``) run against the FMI 2.0 and the FMI 3.0
build alike (tests/fmi_versions.py); the FMI 3.0 build's own checks: test_fmu3.py."""
import resource

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from bistable_absorber import UNDAMPED
from bistable_absorber.scene import run_scene
from fmi_versions import IDS, VERSIONS, hosted, output_names, version_of
from harness.hosts.fmu_backend import AbsorberFMU, FMUError

M0, V0, T_S = UNDAMPED.M0_kg, UNDAMPED.V0_m_per_s, UNDAMPED.T_s_s


@pytest.fixture(scope="module")
def fmu(default_fmu):
    return AbsorberFMU(default_fmu, instance_name="default")


@pytest.fixture(scope="module", params=VERSIONS, ids=IDS)
def fmu_any(request):
    """The default build (N = 100), FMI 2.0 and FMI 3.0."""
    return hosted(request, "default_fmu", "default")


@pytest.fixture(scope="module", params=VERSIONS, ids=IDS)
def small(request):
    return hosted(request, "small_fmu", "small")


def _init(f, M=M0, V=V0, material=0, rtol=1e-10, stop=T_S, eta=0.0, tolerance_parameter=None):
    f.messages.clear()
    f.fmu.setupExperiment(tolerance=rtol, startTime=0.0, stopTime=stop)
    if tolerance_parameter is not None:
        f.fmu.setReal([f.vr["tolerance"]], [tolerance_parameter])
    f.fmu.setInteger([f.vr["material"]], [material])
    f.fmu.setReal([f.vr["M"], f.vr["V"], f.vr["eta"]], [M, V, eta])
    f.fmu.enterInitializationMode()
    f.fmu.exitInitializationMode()


def _reals(f, names):
    return np.array(f.fmu.getReal([f.vr[n] for n in output_names(names, version_of(f))]))


def test_validation_finds_no_problem_in_default_and_sweep_builds(default_fmu, sweep_fmu):
    assert validate_fmu(str(default_fmu)) == []
    assert validate_fmu(str(sweep_fmu)) == []


def test_model_description_is_complete(default_fmu, sweep_fmu):
    md = read_model_description(str(default_fmu))
    names = [v.name for v in md.modelVariables]
    assert [f"KE[{i}]" for i in range(1, 101)] == [n for n in names if n.startswith("KE[")]
    for v in md.modelVariables:
        if v.type == "Real":
            assert v.unit, f"{v.name} has no unit"
            assert v.description
    assert {u.name for u in md.unitDefinitions} >= {"kg", "m/s", "J", "N", "s"}
    assert float(md.defaultExperiment.stopTime) == pytest.approx(T_S)
    assert float(md.defaultExperiment.tolerance) > 0
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    assert {u.variable.name for u in md.outputs} == outputs
    assert {u.variable.name for u in md.initialUnknowns} >= outputs | {"M0", "V0", "T_s"}
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    inputs = {v.name: v for v in md.modelVariables if v.causality == "input"}
    assert set(inputs) == {"M", "V"}
    assert float(inputs["M"].start) == pytest.approx(M0) and float(inputs["V"].start) == pytest.approx(V0)
    sweep = read_model_description(str(sweep_fmu))
    assert not any("[" in v.name for v in sweep.modelVariables)  # a scene models only what it needs
    assert len(sweep.modelVariables) < 40


@pytest.mark.parametrize("n_steps", [1, 7, 1000])
@pytest.mark.parametrize("material", ["bistable", "linear"])
def test_fmu_equals_core_at_any_communication_step(fmu_any, material, n_steps):
    rtol = 1e-10
    core = run_scene(M0, V0, material, rtol=rtol, outputs=("ke_mid_max", "energy"))
    res = fmu_any.run(M0, V0, material, rtol=rtol, step_size=T_S / n_steps,
                  outputs=("KE_mid_max", "energy_error", "E_dissipated"))
    assert res["KE_mid_max"] == core.ke_mid_max_J  # the same step sequence, bit for bit
    assert res["energy_error"] == core.energy_error
    assert res["energy_error"] < 1e-8


# (log10 M/M0, log10 V/V0, eta, material): converged cells of tests/harness/reference/test_core_vs_reference.py,
# where core and reference agree to <= 4e-10 at rtol 1e-11
FMU_VS_REFERENCE = [(-1.0, -1.0, 0.0, "bistable"), (-1.0, 0.75, 0.164, "bistable"),
                    (0.75, -1.0, 0.0, "bistable"), (-0.125, -0.125, 0.0, "linear")]


@pytest.mark.parametrize("lm, lv, eta, material", FMU_VS_REFERENCE)
def test_fmu_through_fmpy_agrees_with_the_reference_at_three_communication_steps(
        fmu, lm, lv, eta, material):
    from harness.reference.scipy_reference import simulate_reference
    M, V = M0 * 10.0 ** lm, V0 * 10.0 ** lv
    ref = float(simulate_reference(M, V, material=material, eta=eta, rtol=1e-11).ke_max[0])
    for n_steps in (1, 10, 500):  # one step for the whole run, and finer
        res = fmu.run(M, V, material, eta=eta, rtol=1e-11, step_size=T_S / n_steps,
                      outputs=("KE_mid_max",))
        assert res["KE_mid_max"] == pytest.approx(ref, rel=1e-6), n_steps


def test_outputs_are_physical_and_consistent(fmu):
    _init(fmu, rtol=1e-10)
    names = ["E_kinetic", "E_spring", "E_contact", "E_dissipated", "KE_impactor", "KE_mid",
             "contact_force", "contact_overlap", "y_impactor", "v_impactor"]
    e0 = 0.5 * M0 * V0 ** 2
    initial = dict(zip(names, _reals(fmu, names)))
    assert initial["KE_impactor"] == pytest.approx(e0) and initial["v_impactor"] == pytest.approx(-V0)
    for k in range(1, 51):
        fmu.fmu.doStep(currentCommunicationPoint=(k - 1) * T_S / 50, communicationStepSize=T_S / 50)
        v = dict(zip(names, _reals(fmu, names)))
        total = v["E_kinetic"] + v["E_spring"] + v["E_contact"] + v["E_dissipated"]
        assert total == pytest.approx(e0, rel=1e-7)  # dense-output state at the comm point
        if v["contact_overlap"] > 0:
            assert v["contact_force"] == pytest.approx(8.51e8 * v["contact_overlap"] ** 1.5)
        else:
            assert v["contact_force"] == 0.0
        ke = np.array(fmu.fmu.getReal([fmu.vr[f"KE[{i}]"] for i in range(1, 101)]))
        assert ke[49] == v["KE_mid"]
        assert v["E_kinetic"] == pytest.approx(ke.sum() + v["KE_impactor"], rel=1e-12)
    fmu.fmu.reset()


def test_tolerance_from_setup_experiment_takes_effect_and_parameter_overrides(small):
    counts = {}
    for rtol in (1e-6, 1e-11):
        _init(small, rtol=rtol, stop=0.01)
        small.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
        counts[rtol] = small.fmu.getInteger([small.vr["solver_steps"]])[0]
        small.fmu.reset()
    assert counts[1e-11] > 2 * counts[1e-6]
    # an explicitly set 'tolerance' parameter wins over fmi2SetupExperiment's
    _init(small, rtol=1e-11, stop=0.01, tolerance_parameter=1e-6)
    small.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
    assert small.fmu.getInteger([small.vr["solver_steps"]])[0] == counts[1e-6]
    small.fmu.reset()


ALL_SMALL = ["KE_mid_max", "E_kinetic", "y_impactor", "energy_error"] + \
    [f"KE[{i}]" for i in range(1, 11)] + [f"strain[{i}]" for i in range(1, 11)] + \
    [f"KE_max[{i}]" for i in range(1, 11)]


def _run_on(f, t0, t1, n):
    h = (t1 - t0) / n
    for k in range(n):
        f.fmu.doStep(currentCommunicationPoint=t0 + k * h, communicationStepSize=h)
    return _reals(f, ALL_SMALL)


def test_get_set_state_mid_run_restores_everything(small):
    T = UNDAMPED.with_(n_layers=10).T_s_s
    _init(small, M=0.02, V=V0, stop=T)
    _run_on(small, 0.0, 0.4 * T, 13)
    state = small.fmu.getFMUstate()
    first = _run_on(small, 0.4 * T, T, 17)
    small.fmu.setFMUstate(state)
    again = _run_on(small, 0.4 * T, T, 17)
    np.testing.assert_array_equal(first, again)
    # through serialisation
    small.fmu.setFMUstate(state)
    blob = small.fmu.serializeFMUstate(state)
    small.fmu.freeFMUstate(state)
    _run_on(small, 0.4 * T, 0.7 * T, 3)  # wander off, then come back from the bytes
    restored = small.fmu.deSerializeFMUstate(blob)
    small.fmu.setFMUstate(restored)
    np.testing.assert_array_equal(first, _run_on(small, 0.4 * T, T, 17))
    small.fmu.freeFMUstate(restored)
    small.fmu.reset()


def test_corrupt_serialized_state_is_refused_with_a_message(small):
    T = UNDAMPED.with_(n_layers=10).T_s_s
    _init(small, M=0.02, V=V0, stop=T)
    _run_on(small, 0.0, 0.1 * T, 2)
    small.messages.clear()
    # refused where the bytes come in (the status shim), with the reason logged as an error;
    # the instance is unchanged and steps on
    with pytest.raises(FMICallException) as err:
        small.fmu.deSerializeFMUstate(b"not a state")
    assert err.value.status == 3
    assert any(status == 3 and "not a serialized state of this FMU" in m
               for status, m in small.messages)
    _run_on(small, 0.1 * T, 0.2 * T, 1)
    small.fmu.reset()
    assert small.run(0.05, 2.0, stop_time=1e-3)["energy_error"] < 1e-8


def test_fmu_state_functions_follow_fmi2_on_free_overwrite_and_buffer_size(small):
    # the status shim: pythonfmu 0.7 alone left a freed pointer set, leaked an overwritten
    # state and copied whatever size it was given
    from ctypes import byref, c_size_t, create_string_buffer
    T = UNDAMPED.with_(n_layers=10).T_s_s
    _init(small, M=0.02, V=V0, stop=T)
    _run_on(small, 0.0, 0.2 * T, 3)
    f = small.fmu
    state = f.getFMUstate()
    f.freeFMUstate(state)
    assert not state  # fmi2FreeFMUstate set *FMUstate to NULL
    f.freeFMUstate(state)  # and freeing NULL is a no-op
    state = f.getFMUstate()
    _run_on(small, 0.2 * T, 0.3 * T, 2)
    f.fmi2GetFMUstate(f.component, byref(state))  # overwrite the existing state: now at 0.3 T
    expected = _run_on(small, 0.3 * T, 0.5 * T, 4)
    f.setFMUstate(state)
    np.testing.assert_array_equal(expected, _run_on(small, 0.3 * T, 0.5 * T, 4))
    size = c_size_t()
    f.fmi2SerializedFMUstateSize(f.component, state, byref(size))
    small.messages.clear()
    with pytest.raises(FMICallException) as err:
        f.fmi2SerializeFMUstate(f.component, state, create_string_buffer(size.value - 1),
                                size.value - 1)
    assert err.value.status == 3 and "too small" in " ".join(m for _, m in small.messages)
    big = create_string_buffer(size.value + 100)
    f.fmi2SerializeFMUstate(f.component, state, big, size.value + 100)
    assert big.raw[:size.value] == f.serializeFMUstate(state) and big.raw[size.value:] == bytes(100)
    f.freeFMUstate(state)
    f.reset()


def test_reset_and_rerun_is_identical_and_does_not_leak(small):
    T = 2e-3  # a short run: this checks the lifecycle, not the physics

    def cycle():
        _init(small, M=0.05, V=2.0, stop=T)
        small.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=T)
        out = _reals(small, ALL_SMALL)
        small.fmu.reset()
        return out

    reference = cycle()
    for _ in range(100):  # warm up allocator pools
        cycle()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for _ in range(1000):
        out = cycle()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    np.testing.assert_array_equal(reference, out)
    assert rss1 - rss0 < 20_000, f"max RSS grew by {rss1 - rss0} kB over 1000 reset cycles"


@pytest.mark.parametrize("name, value, match", [
    ("M", 0.0, "impactor mass"), ("M", float("nan"), "impactor mass"),
    ("V", -1.0, "impact velocity"), ("V", float("inf"), "impact velocity"),
    ("eta", -0.1, "eta"), ("tolerance", 0.0, "rtol"), ("tolerance", 1.0, "rtol"),
    ("m", float("nan"), "parameter m"),
])
def test_bad_input_is_refused_with_a_logged_message(small, name, value, match):
    small.messages.clear()
    small.fmu.setupExperiment(startTime=0.0, stopTime=0.01)
    with pytest.raises(FMICallException) as err:
        small.fmu.setReal([small.vr[name]], [value])
    assert err.value.status == 3  # fmi2Error (the status shim; pythonfmu alone: fmi2Fatal)
    log = " ".join(m for _, m in small.messages)
    assert match in log and "invalid" in log
    assert any(status == 3 and match in m for status, m in small.messages)  # logged as fmi2Error
    assert not any(status == 4 for status, _ in small.messages)
    small.fmu.reset()
    # the instance still works after the refusal
    assert small.run(0.05, 2.0, stop_time=1e-3)["energy_error"] < 1e-8


def test_bad_tolerance_in_setup_experiment_is_refused(small):
    small.messages.clear()
    with pytest.raises(FMICallException) as err:
        small.fmu.setupExperiment(tolerance=2.0, startTime=0.0, stopTime=0.01)
        small.fmu.enterInitializationMode()  # FMI 3.0: the experiment comes with this call
    assert err.value.status == 3
    assert "rtol" in " ".join(m for _, m in small.messages)
    small.fmu.reset()


def test_input_change_after_initialisation_is_refused_with_a_warning(small):
    _init(small, M=0.05, V=2.0, stop=0.01)
    small.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.005)
    small.fmu.setReal([small.vr["V"]], [2.0])  # unchanged: no warning
    assert not small.messages
    small.fmu.setReal([small.vr["V"]], [3.0])
    assert any(status == 1 and "refused" in msg and "V = 3.0" in msg for status, msg in small.messages)
    assert small.fmu.getReal([small.vr["V"]])[0] == 2.0  # the value in use
    small.fmu.reset()


def test_step_past_stop_time_is_an_error(small):
    # FMI 2.0 section 2.1.6: a step past stopTime is fmi2Error (it was fmi2Discard), and the
    # instance is unchanged: the step to stopTime still runs
    _init(small, M=0.05, V=2.0, stop=0.01)
    with pytest.raises(FMICallException) as err:
        small.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.02)
    assert err.value.status == 3  # fmi2Error
    assert any(status == 3 and "past stopTime" in msg for status, msg in small.messages)
    small.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
    small.fmu.reset()


def test_integrator_failure_is_a_discard_with_a_message(small):
    with pytest.raises(FMUError, match="integration failed"):
        _fail_integration(small)


def _fail_integration(f):
    """Make the integrator fail: a contact so stiff the step size underflows."""
    f.fmu.setupExperiment(tolerance=1e-12, startTime=0.0, stopTime=0.01)
    f.fmu.setReal([f.vr["K_c"], f.vr["M"], f.vr["V"]], [1e300, 0.05, 2.0])
    f.fmu.enterInitializationMode()
    f.fmu.exitInitializationMode()
    try:
        f.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
    except FMICallException as exc:
        assert exc.status == 2
        raise FMUError("; ".join(m for _, m in f.messages)) from exc
    finally:
        f.fmu.reset()


def test_build_refuses_fewer_than_two_layers(tmp_path):
    from harness.fmu import build as fmubuild
    with pytest.raises(ValueError, match="n_layers"):
        fmubuild.build(tmp_path / "x.fmu", n_layers=1)


def test_status_shim_is_the_linux_binary_and_is_skipped_without_a_compiler(tmp_path, monkeypatch,
                                                                           capsys):
    import shutil
    import zipfile

    from harness.fmu import build as fmubuild
    with_shim = fmubuild.build(tmp_path / "shim.fmu", n_layers=4, outputs=(), warm=False)
    names = zipfile.ZipFile(with_shim).namelist()
    assert "binaries/linux64/BistableAbsorber_pythonfmu.so" in names
    assert "binaries/linux64/BistableAbsorber.so" in names
    monkeypatch.setattr(shutil, "which", lambda name: None)
    plain = fmubuild.build(tmp_path / "plain.fmu", n_layers=4, outputs=(), warm=False)
    assert "without its status shim" in capsys.readouterr().err
    names = zipfile.ZipFile(plain).namelist()
    assert "binaries/linux64/BistableAbsorber_pythonfmu.so" not in names
    assert validate_fmu(str(plain)) == []  # still a valid FMU, fmi2Fatal on refusals


def test_build_builds_any_model_folder_and_refuses_what_does_not_apply(tmp_path):
    import zipfile

    from harness.fmu import build as fmubuild
    assert {"BistableAbsorber", "DropCarriage"} <= set(fmubuild.available_models())
    for model in fmubuild.available_models():  # the same layout for every model
        assert (fmubuild.MODELS_DIR / model / "README.md").is_file(), model
    path = fmubuild.build(tmp_path / "c.fmu", model="DropCarriage")
    assert validate_fmu(str(path)) == []
    assert read_model_description(str(path)).coSimulation.modelIdentifier == "DropCarriage"
    names = zipfile.ZipFile(path).namelist()
    assert {"resources/DropCarriage.py", "resources/fmu_base.py", "resources/pythonfmu_fixes.py",
            "binaries/linux64/DropCarriage.so", "binaries/linux64/DropCarriage_pythonfmu.so"} <= set(names)
    assert not any("bistable_absorber" in n for n in names)  # only what the model loads
    with pytest.raises(ValueError, match="unknown: fmu_src/models/ has BistableAbsorber"):
        fmubuild.build(tmp_path / "x.fmu", model="NoSuchModel")
    with pytest.raises(ValueError, match=r"\['n_layers'\] do not apply to DropCarriage"):
        fmubuild.build(tmp_path / "x.fmu", model="DropCarriage", n_layers=5)
    with pytest.raises(ValueError, match="must end in .fmu"):
        fmubuild.build(tmp_path / "DropCarriage", model="DropCarriage")


def test_build_command_line_help_progress_and_errors(tmp_path, capsys):
    from harness.fmu import build as fmubuild
    with pytest.raises(SystemExit):
        fmubuild.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for option, default in (("--model", "default BistableAbsorber"), ("--out", "default dist/NAME.fmu"),
                            ("--n-layers", "default 100"), ("--outputs", "default ke)"),
                            ("--force-input", "default: no port"), ("--no-warm", "default: warm up"),
                            ("--no-status-shim", "default: compile the shim"),
                            ("--quiet", "default: progress on stderr")):
        assert option in text and default in text, (option, default)
    assert fmubuild.main(["--model", "DropCarriage", "--n-layers", "5"]) == 2
    assert "--n-layers does not apply to DropCarriage" in capsys.readouterr().err
    out = tmp_path / "small.fmu"
    assert fmubuild.main(["--n-layers", "4", "--outputs", "none", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == str(out)  # stdout: the path only; progress on stderr
    for step in ("N = 4, per-layer outputs none", "writing sources", "compiling the status shim",
                 "warming the numba cache", "done"):
        assert step in captured.err, (step, captured.err)
    assert validate_fmu(str(out)) == []


def test_a_new_slave_reads_the_scene_of_its_extraction_again_when_the_file_changed(tmp_path):
    """fmi2Reset makes a new slave; it takes scene.json from a per-process cache keyed by
    the file's path, size and time, so that an importer unpacking another build into the
    same folder is not served the old scene."""
    import importlib.util
    import json
    from pathlib import Path
    path = Path(__file__).parents[2] / "fmu_src" / "models" / "BistableAbsorber" / "BistableAbsorber.py"
    spec = importlib.util.spec_from_file_location("absorber_slave_scene_test", path)
    slave = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(slave)
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"n_layers": 10, "ke_per_layer": False}))
    first = slave.BistableAbsorber(instance_name="a", resources=str(tmp_path))
    again = slave.BistableAbsorber(instance_name="b", resources=str(tmp_path))
    assert first.n_layers == again.n_layers == 10
    assert "KE[1]" not in {v.name for v in again.vars.values()}
    scene.write_text(json.dumps({"n_layers": 100, "ke_per_layer": True}))
    other = slave.BistableAbsorber(instance_name="c", resources=str(tmp_path))
    assert other.n_layers == 100 and "KE[100]" in {v.name for v in other.vars.values()}
