"""The package stands on its own: what it needs ships inside it, it runs from any directory, and
a non-editable install (no checkout) builds and runs its default FMU (the slow test)."""
import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from harness.hosts import chost
from harness.fmu import build as fmubuild
from harness.sweep import store

ROOT = Path(__file__).resolve().parents[3]


def _pyproject() -> dict:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_checkout_is_found_and_its_sources_are_used():
    assert fmubuild.checkout_root() == ROOT
    assert fmubuild.source_dir() == ROOT / "fmu_src"
    assert fmubuild.fmu_dir() == ROOT / "dist"
    assert fmubuild.default_fmu_path("sweep") == ROOT / "dist" / "BistableAbsorber_sweep.fmu"
    assert fmubuild.bundle_path("bistable_absorber") == ROOT / "fmu_src" / "bistable_absorber"
    assert fmubuild.display_path(ROOT / "dist" / "X.fmu") == "dist/X.fmu"
    with pytest.raises(ValueError, match="unknown"):
        fmubuild.default_fmu_path("nope")
    assert chost.HOST_SOURCE.is_file() and ROOT / "harness" in chost.HOST_SOURCE.parents


def test_the_wheel_lists_every_model_folder_and_every_data_file():
    """pyproject.toml names the shipped folders one by one (setuptools wants every folder of
    package data to be a package): a new model folder must be added there."""
    tool = _pyproject()["tool"]["setuptools"]
    packages, data = set(tool["packages"]), tool["package-data"]
    assert tool["package-dir"]["harness.fmu_src"] == "fmu_src"
    for model in fmubuild.available_models():
        package = f"harness.fmu_src.models.{model}"
        assert package in packages and "README.md" in data[package], model
    for package, folder in (("harness.fmu_src.status_shim", "fmu_src/status_shim"),
                            ("harness.hosts.c_host", "harness/hosts/c_host")):
        assert package in packages and "*.c" in data[package]
        assert list((ROOT / folder).glob("*.c")), folder
    assert not list((ROOT / "harness").rglob("fmu_src"))  # the checkout has one copy: fmu_src/


def test_the_wheel_lists_every_package_of_the_harness():
    """setuptools ships the packages pyproject.toml names, no others: a new package of harness/
    must be named there (or the installed harness lacks it, and its command fails)."""
    packages = set(_pyproject()["tool"]["setuptools"]["packages"])
    for init in sorted((ROOT / "harness").rglob("__init__.py")):
        name = ".".join(init.parent.relative_to(ROOT).parts)
        assert name in packages, f"{name} is not in pyproject.toml's packages"


def test_build_fmu_py_is_a_command_line_from_any_directory(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--help"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: build_fmu.py") and "--outputs LIST" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "harness.fmu.build", "--model", "Nope"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "model 'Nope' is unknown" in proc.stderr


def test_versions_outside_a_checkout_have_no_commit_and_do_not_fail(tmp_path, monkeypatch):
    assert store._git_commit(None) is None
    assert store._git_commit(tmp_path) is None  # not a git work tree
    monkeypatch.setattr(fmubuild, "checkout_root", lambda: None)
    info = store.versions()
    assert info["git_commit"] is None and info["numpy"]


def _install(tmp_path) -> Path:
    """A fresh virtual environment with this project installed into it from a wheel (not
    editable), from a copy of the sources (the checkout gets no build/ folder). Its
    dependencies come from this environment through a .pth line: that adds the folder only,
    not the .pth files in it, so this checkout's editable install stays out of it."""
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        "__pycache__", ".venv", ".git", "out", "dist", "build", "docs", "tests", "*.egg-info",
        ".pytest_cache", ".ruff_cache", "*.fmu"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    purelib = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    deps = [p for p in site.getsitepackages() if Path(p).is_dir()]
    (Path(purelib) / "_test_dependencies.pth").write_text("\n".join(deps) + "\n")
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install",
                           "--no-deps", "--disable-pip-version-check", str(src)],
                          capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        text = proc.stdout + proc.stderr
        if any(s in text for s in ("No matching distribution", "Could not find a version",
                                   "NewConnectionError", "Network is unreachable")):
            pytest.skip(f"pip could not fetch the build backend (setuptools): {text[-300:]}")
        raise AssertionError(f"pip install failed:\n{text}")
    return python


@pytest.mark.slow
def test_a_non_editable_install_builds_and_runs_its_default_fmu_from_any_directory(tmp_path):
    python = _install(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["BISTABLE_ABSORBER_CACHE"] = str(cache)

    def run(*args, timeout=900):
        return subprocess.run([python, *args], cwd=elsewhere, env=env, capture_output=True,
                              text=True, timeout=timeout)

    where = run("-c", "import harness, bistable_absorber; "
                      "from harness.fmu import build as fmubuild; "
                      "print(harness.__file__, bistable_absorber.__file__, "
                      "fmubuild.checkout_root(), fmubuild.source_dir(), fmubuild.fmu_dir())")
    assert where.returncode == 0, where.stderr
    harness_file, core_file, root, src, fmus = where.stdout.split()
    venv = str(tmp_path / "venv")
    assert harness_file.startswith(venv) and core_file.startswith(venv) and root == "None"
    assert src.startswith(venv) and fmus == str(cache / "fmus")
    proc = run("-m", "harness", "point", "--backend", "fmu")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "KE ratio (linear / bistable) = 20.8765" in proc.stdout, proc.stdout
    assert "building " in proc.stderr and "(missing)" in proc.stderr, proc.stderr
    fmu = cache / "fmus" / "BistableAbsorber.fmu"
    assert not fmubuild.is_stale(fmu)  # the installed sources are this checkout's
    with zipfile.ZipFile(fmu) as z:
        assert "documentation/BistableAbsorber_ref.csv" in z.namelist()
    again = run("-m", "harness", "point", "--backend", "fmu")  # built once
    assert again.returncode == 0 and "building" not in again.stderr, again.stderr
    # every command's module is installed (the command line fails on a missing one), and the
    # installed build command works
    helped = run("-m", "harness", "--help")
    assert helped.returncode == 0 and "precision-floor" in helped.stdout, helped.stderr
    build = run("-m", "harness.fmu.build", "--help")
    assert build.returncode == 0 and "usage: python -m harness.fmu.build" in build.stdout
    c_host = run("-c", "from harness.hosts import chost; print(chost.HOST_SOURCE.is_file(), "
                       "chost.HOST_SOURCE)")
    assert c_host.stdout.split()[0] == "True" and c_host.stdout.split()[1].startswith(venv)
    assert not list(elsewhere.iterdir())  # nothing written where it ran
