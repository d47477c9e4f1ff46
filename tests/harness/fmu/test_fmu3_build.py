"""build_fmu.py --fmi-version 3 (issue 23): the build's options for FMI 3.0, and the FMU's
documentation as for FMI 2.0 -- its reference CSV is byte for byte the FMI 2.0 build's."""
import zipfile

import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu

from harness.fmu import build as fmubuild


def _read(fmu, name):
    with zipfile.ZipFile(fmu) as z:
        return z.read(name).decode()


def test_a_kinematic_port_build_in_both_versions_gives_the_same_reference_csv(tmp_path):
    paths = {v: fmubuild.build(tmp_path / f"fmi{v}" / "BistableAbsorber.fmu", n_layers=6,
                               outputs=("ke", "ke_max"), drive_input=True, fmi_version=v)
             for v in (2, 3)}
    assert validate_fmu(str(paths[3])) == []
    ref = "documentation/BistableAbsorber_ref.csv"
    assert _read(paths[3], ref) == _read(paths[2], ref)  # the default experiment, every digit
    assert '"KE[6]","KE_max[1]"' in _read(paths[3], ref)  # arrays: one column per element
    page = _read(paths[3], "documentation/index.html")
    assert "FMI 3.0 Co-Simulation" in page and "Float64[N]" in page and "structuralParameter" in page
    # the port's inputs mid-run, through fmpy's FMI 3.0 support: the same numbers
    inputs = {"y_drive": 1e-3, "v_drive": -1.0, "a_drive": 2.0, "k_drive": 1e4, "F_ext": -0.5}
    runs = [simulate_fmu(str(paths[v]), start_values=inputs, stop_time=2e-3,
                         output_interval=1e-4, output=["KE_mid_max", "F_drive", "dF_drive"])
            for v in (2, 3)]
    for name in ("KE_mid_max", "F_drive", "dF_drive"):
        assert (runs[0][name] == runs[1][name]).all(), name


def test_fmi_version_is_checked_where_it_is_given(tmp_path, capsys):
    with pytest.raises(ValueError, match="DropCarriage builds for FMI 2.0 only"):
        fmubuild.build(tmp_path / "DropCarriage.fmu", model="DropCarriage", fmi_version=3)
    with pytest.raises(ValueError, match="fmi_version = 4 is invalid"):
        fmubuild.build(tmp_path / "X.fmu", fmi_version=4)
    assert fmubuild.main(["--fmi-version", "3", "--model", "DropCarriage",
                          "--out", str(tmp_path / "D.fmu")]) == 2
    assert "FMI 2.0 only" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        fmubuild.main(["--fmi-version", "1"])
    assert "invalid choice" in capsys.readouterr().err
