"""What a built FMU carries besides its model (harness/fmu/builder.py): the Python it needs
(resources/python_env.json), its documentation (documentation/index.html, with the coupling
recipe of a coupled build) and its default experiment's reference result."""
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
from fmpy import read_model_description
from host_helpers import OVERRIDE, default_experiment, fmpy_outputs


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


def test_a_build_after_an_fmu_was_hosted_in_the_process_has_its_binaries(carriage_fmu, tmp_path):
    # fmpy loads an FMU's library into this interpreter, and the slave imports the copy of
    # pythonfmu bundled in the FMU's resources/ (no binaries there): a build after it must
    # still take pythonfmu's binaries from the installed package (it wrote an FMU without
    # them before). In a fresh process, so that no other test's FMU was hosted first.
    script = f"""
import sys, zipfile
from fmpy import simulate_fmu
from harness.fmu.build import build
simulate_fmu({str(carriage_fmu)!r}, stop_time=0.001)
assert "resources" in sys.modules["pythonfmu"].__file__, sys.modules["pythonfmu"].__file__
out = build({str(tmp_path / "again.fmu")!r}, model="DropCarriage", reference=False)
print(sorted(n for n in zipfile.ZipFile(out).namelist() if n.startswith("binaries/linux64")))
"""
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.split("\n")[-2] == str(["binaries/linux64/DropCarriage.so",
                                               "binaries/linux64/DropCarriage_pythonfmu.so"])
