"""Every CLI error is one line on stderr naming the value and what would be valid, exit status 2,
no traceback; outputs are checked before anything is computed (issue 14)."""
import os
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import pytest

from harness import cli
from harness.cosim import command as cosim_command
from harness.io_checks import ensure_writable_dir
from harness.results import figures, table

ROOT = Path(__file__).resolve().parents[2]


def _main(capsys, *argv):
    """harness.cli.main in this process: (exit status, the one stderr line)."""
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return rc, lines[0]


def _cli(*argv, timeout=120):
    """python -m harness in a subprocess: (exit status, the one stderr line)."""
    proc = subprocess.run([sys.executable, "-m", "harness", *map(str, argv)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return proc.returncode, lines[0]


# -- point: impact conditions and tolerances ------------------------------------------------
@pytest.mark.parametrize("option, value, shown", [
    ("--velocity-ratio", "1e300", "velocity_ratio = 1e+300"),   # was OverflowError
    ("--mass-ratio", "1e-300", "mass_ratio = 1e-300"),          # was IntegrationError
    ("--velocity-ratio", "0", "velocity_ratio = 0.0"),          # was NaN with exit 0
    ("--mass-ratio", "-1", "mass_ratio = -1.0"),
    ("--velocity-ratio", "nan", "velocity_ratio = nan"),
])
@pytest.mark.parametrize("backend", ["core", "reference"])
def test_point_refuses_impact_conditions_outside_the_valid_range(capsys, backend, option, value, shown):
    rc, line = _main(capsys, "point", "--backend", backend, option, value)
    assert rc == 2
    assert line.startswith("error: ") and shown in line and "must be a number in [0.0001, " in line


def test_reference_refuses_an_rtol_solve_ivp_would_raise(capsys):
    rc, line = _main(capsys, "point", "--backend", "reference", "--rtol", "1e-30")
    assert rc == 2 and "rtol = 1e-30" in line and "2.22e-14" in line


def test_reference_reports_the_rtol_solve_ivp_used():
    from harness.reference.scipy_reference import MIN_RTOL, simulate_reference
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # scipy's "rtol is too small"
        r = simulate_reference(0.05, 1.0, n_layers=2, rtol=1e-15, duration=1e-4)
    assert r.rtol == MIN_RTOL
    assert simulate_reference(0.05, 1.0, n_layers=2, rtol=1e-8, duration=1e-4).rtol == 1e-8


# -- point through the FMU -------------------------------------------------------------------
@pytest.mark.parametrize("args, shown", [
    (("--rtol", "1e-30"), "1e-30"),         # refused by the FMU (fmi2SetupExperiment)
    (("--mass-ratio", "-1"), "mass_ratio = -1.0"),  # refused before the FMU sees it
])
def test_fmu_backend_errors_are_one_line(small_fmu, args, shown):
    rc, line = _cli("point", "--backend", "fmu", "--fmu", small_fmu, *args)
    assert rc == 2 and shown in line
    assert "PyObject_CallMethod" not in line


def test_missing_fmu_is_one_line_naming_it(tmp_path):
    missing = tmp_path / "nope.fmu"
    rc, line = _cli("point", "--backend", "fmu", "--fmu", missing)
    assert rc == 2 and str(missing) in line and "build_fmu.py" in line


def test_file_that_is_not_an_fmu_is_one_line_naming_it(tmp_path, capsys):
    text = tmp_path / "notes.fmu"
    text.write_text("not a zip")
    rc, line = _main(capsys, "point", "--backend", "fmu", "--fmu", text)
    assert rc == 2 and str(text) in line and "not a zip" in line and "build_fmu.py" in line
    archive = tmp_path / "other.fmu"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("readme.txt", "x")
    rc, line = _main(capsys, "point", "--backend", "fmu", "--fmu", archive)
    assert rc == 2 and str(archive) in line and "modelDescription.xml" in line


def test_fmu_error_types():
    from bistable_absorber.simulation import IntegrationError
    from harness.hosts.fmu_backend import FMUError, FMUInputError, FMUIntegrationError, log_text
    assert issubclass(FMUInputError, ValueError) and issubclass(FMUInputError, FMUError)
    assert issubclass(FMUIntegrationError, IntegrationError)
    logged = "[setReal] PyObject_CallMethod\nValueError('eta = -1.0 is invalid: must be >= 0')"
    assert log_text(logged) == "eta = -1.0 is invalid: must be >= 0"


# -- main(): what is a user error ------------------------------------------------------------
def _point_raises(monkeypatch, exc):
    import harness.backends

    def point(*args, **kwargs):
        raise exc
    monkeypatch.setattr(harness.backends, "point", point)


def test_integration_failure_is_one_line(monkeypatch, capsys):
    from bistable_absorber.simulation import IntegrationError
    _point_raises(monkeypatch, IntegrationError("integration failed at t = 0 s:\nstep underflow"))
    rc, line = _main(capsys, "point")
    assert rc == 2 and line == "error: integration failed at t = 0 s: step underflow"


def test_ctrl_c_exits_130_with_one_line(monkeypatch, capsys):
    _point_raises(monkeypatch, KeyboardInterrupt())
    rc, line = _main(capsys, "point")
    assert rc == 130 and line == "interrupted"


def test_a_bug_keeps_its_traceback(monkeypatch):
    _point_raises(monkeypatch, RuntimeError("a bug"))
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["point"])


def test_sweep_compare_on_missing_folders_is_one_line(tmp_path, capsys):
    rc, line = _main(capsys, "sweep-compare", tmp_path / "a", tmp_path / "b")
    assert rc == 2 and str(tmp_path / "a" / "sweep.csv") in line


# -- outputs checked before computing --------------------------------------------------------
def test_ensure_writable_dir(tmp_path):
    assert ensure_writable_dir(tmp_path / "new" / "dir") == tmp_path / "new" / "dir"
    assert (tmp_path / "new" / "dir").is_dir()
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(ValueError, match="--out .*file is not writable: it is a file"):
        ensure_writable_dir(a_file)
    with pytest.raises(ValueError, match="is not writable: Not a directory"):
        ensure_writable_dir(a_file / "sub")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_ensure_writable_dir_read_only(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(ValueError, match="Permission denied; give a folder you can write"):
            ensure_writable_dir(ro)
    finally:
        ro.chmod(0o755)


def _never(*args, **kwargs):
    pytest.fail("computed before checking the output")


def test_table_checks_out_before_computing(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(table, "build_table", _never)
    out = tmp_path / "file"
    out.write_text("x")
    rc, line = _main(capsys, "table", "--out", out, "--sweeps", tmp_path)
    assert rc == 2 and f"--out {out} is not writable" in line


def test_cosim_checks_out_before_computing(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cosim_command, "_fmus", _never)
    out = tmp_path / "file"
    out.write_text("x")
    rc, line = _main(capsys, "cosim", "--out", out)
    assert rc == 2 and f"--out {out} is not writable" in line


def test_cosim_removes_its_fmu_build_folder(tmp_path, monkeypatch, capsys):
    seen = []

    def build_absorber(build_dir, n_layers=100, port_name="kinematic", self_contained=False):
        seen.append(Path(build_dir))
        assert Path(build_dir).is_dir()
        raise ValueError("stop here")
    monkeypatch.setattr(cosim_command, "build_absorber", build_absorber)
    rc, line = _main(capsys, "cosim", "--out", tmp_path / "out")
    assert rc == 2 and line == "error: stop here"
    assert seen and not seen[0].exists()


def test_cosim_missing_fmu_is_one_line(tmp_path, capsys):
    missing = tmp_path / "absorber.fmu"
    rc, line = _main(capsys, "cosim", "--out", tmp_path / "out", "--absorber-fmu", missing,
                     "--carriage-fmu", missing)
    assert rc == 2 and str(missing) in line


def test_figures_refuses_missing_sweeps_before_writing(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(figures, "histories", _never)
    out = tmp_path / "fig"
    rc, line = _main(capsys, "figures", "--sweeps", tmp_path / "none", "--out", out)
    assert rc == 2
    assert str(tmp_path / "none" / "sweep_undamped" / "sweep.csv") in line
    assert "python -m harness sweep --damping undamped" in line
    assert not out.exists()


def test_figures_default_does_not_write_the_committed_figures():
    args = cli.build_parser().parse_args(["figures"])
    assert Path(args.out) != Path("docs/figures") and args.sweeps == "out"


def test_figures_checks_out_before_computing(tmp_path, monkeypatch, capsys):
    for damping in ("undamped", "damped"):
        (tmp_path / f"sweep_{damping}").mkdir()
        (tmp_path / f"sweep_{damping}" / "sweep.csv").write_text("not read before the check\n")
    monkeypatch.setattr(figures, "histories", _never)
    monkeypatch.setattr(figures, "plot_ratio_map", _never)
    out = tmp_path / "file"
    out.write_text("x")
    rc, line = _main(capsys, "figures", "--sweeps", tmp_path, "--out", out)
    assert rc == 2 and f"--out {out} is not writable" in line
