"""The self-contained build (build_fmu.py --self-contained, harness/fmu/runtime.py) on a machine
without Python (harness/hosts/without_python.py: a private mount namespace that hides every
Python installation, venv, site-packages and cache, the check inside it included).

Every number is compared with the default build's, run in the same C host outside the
namespace (on this machine's Python): bit for bit, over 1,000 communication steps, every
layer's KE, after fmi2Reset and from a saved and a serialised state.  The FMI 3.0 build and the
independent hosts (fmusim) are in the slow run.
"""
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from harness.fmu import build as fmubuild
from harness.hosts import without_python
from harness.hosts.chost import run_c_host

WHY_NOT = without_python.available()
needs_namespace = pytest.mark.skipif(WHY_NOT is not None, reason=f"no private mount "
                                     f"namespace: {WHY_NOT}")
STOP = 0.08377449317477424  # the default experiment (T_s)
OUTPUTS = ["KE_mid", "KE_mid_max", "t_KE_mid_max", "contact_force", "energy_error",
           "E_kinetic", "KE[1]", "KE[50]", "KE[100]"]


# self_contained_fmu: tests/conftest.py (one build per session, shared with the slow run,
# tests/harness/fmu/test_self_contained_slow.py)


def _runs(result):
    return {name: run for name, run in result.runs.items()}


def test_namespace_hides_what_it_finds(tmp_path):
    """A libpython the scan finds outside every known installation is covered too (its
    content reads empty inside), and the check passes: nothing of Python is left."""
    if WHY_NOT:
        pytest.skip(WHY_NOT)
    # outside /tmp, which the namespace covers whole (a checkout there: /mnt instead)
    root = fmubuild.checkout_root()
    stray = (root if root and not str(root).startswith("/tmp/") else Path("/mnt")) / "build" / \
        "nopy_probe"
    stray.mkdir(parents=True, exist_ok=True)
    fake = stray / "libpython3.99.so.1.0"
    fake.write_bytes(b"\x7fELF not really")
    try:
        folders, files = without_python.hidden()
        assert str(fake) in files
        proc = without_python.run_without_python(["sh", "-c", f"wc -c < {fake}; command -v python3"
                                                  " || echo no-python3"])
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.split() == ["0", "no-python3"], proc.stdout
    finally:
        fake.unlink()


@needs_namespace
def test_c_host_without_python_bit_for_bit(self_contained_fmu, default_fmu):
    """1,000 communication steps, every output bit for bit the default build's (the core
    compiled for a generic x86-64 CPU rounds as the one compiled for this CPU: no fast-math,
    no FMA contraction, so the same IEEE operations in the same order), in the main run,
    after fmi2Reset and from the state saved half way (get/set and serialised)."""
    kw = dict(start_values={}, outputs=OUTPUTS, stop_time=STOP, step_size=STOP / 1000,
              reset=True, state=True, timeout=600)
    ours = run_c_host(self_contained_fmu, without_python=True, **kw)
    theirs = run_c_host(default_fmu, **kw)
    assert "started Python" in ours.stderr and "the FMU's own runtime" in ours.stderr
    assert set(ours.runs) == {"main", "reset", "restored", "deserialized"} == set(theirs.runs)
    for run in ours.runs:
        for name in ["time", *OUTPUTS]:
            np.testing.assert_array_equal(ours.runs[run][name], theirs.runs[run][name],
                                          err_msg=f"{run}: {name}")
    assert len(ours["time"]) == 1001


@needs_namespace
@pytest.mark.parametrize("cpu", ["x86-64-v3", "generic"])
def test_each_shipped_cpu_level_bit_for_bit(self_contained_fmu, default_fmu, cpu):
    """The core is shipped compiled for x86-64-v3 (AVX2) and for any x86-64 (SSE2); each,
    chosen by BISTABLE_ABSORBER_NUMBA_CPU, loads without compiling and gives the default
    build's numbers bit for bit (where this machine has the CPU: x86-64-v3 needs AVX2)."""
    if cpu != "generic" and "avx2" not in Path("/proc/cpuinfo").read_text():
        pytest.skip("this CPU has no AVX2: x86-64-v3 code cannot run here")
    kw = dict(start_values={}, outputs=["KE_mid_max", "KE[50]", "energy_error"], stop_time=STOP,
              step_size=STOP / 100, state=True)
    ours = run_c_host(self_contained_fmu, without_python=True, timeout=300,
                      extra_env={"BISTABLE_ABSORBER_NUMBA_CPU": cpu}, **kw)
    theirs = run_c_host(default_fmu, **kw)
    assert f"its compiled core for the CPU {cpu}" in ours.stderr, ours.stderr[-2000:]
    first = float(re.search(r"first fmi2DoStep done ([0-9.]+) s", ours.stderr).group(1))
    assert first < 5.0  # loaded, not compiled
    for run in ours.runs:
        for name in kw["outputs"]:
            np.testing.assert_array_equal(ours.runs[run][name], theirs.runs[run][name])


@needs_namespace
def test_first_instantiate_with_empty_caches(self_contained_fmu):
    """With an empty HOME (no per-user cache), the first fmi2Instantiate and the first step
    load the shipped compiled core: nothing is compiled (a compile takes tens of seconds)."""
    result = run_c_host(self_contained_fmu, start_values={}, outputs=["KE_mid_max"],
                        stop_time=STOP / 100, step_size=STOP / 100, without_python=True,
                        timeout=300)
    seconds = {k: float(v) for k, v in re.findall(
        r"# timing: (fmi2Instantiate took|first fmi2DoStep done) ([0-9.]+) s", result.stderr)}
    assert set(seconds) == {"fmi2Instantiate took", "first fmi2DoStep done"}, result.stderr
    print(f"first fmi2Instantiate {seconds['fmi2Instantiate took']:.2f} s, first step done "
          f"{seconds['first fmi2DoStep done']:.2f} s after it began")
    assert seconds["first fmi2DoStep done"] < 5.0


def test_contents_and_documentation(self_contained_fmu):
    """At most 150 MB; no execution tool needed; the runtime, its record and the compiled core
    inside; documentation that names the bundled software, licenses, glibc and CPU, and points
    only at files the FMU has."""
    size = self_contained_fmu.stat().st_size
    assert size < 150e6, size
    with zipfile.ZipFile(self_contained_fmu) as z:
        names = set(z.namelist())
        md = z.read("modelDescription.xml").decode()
        record = z.read("resources/python_env.json").decode()
        index = z.read("documentation/index.html").decode()
        runtime = z.read("documentation/runtime.html").decode()
    assert 'needsExecutionTool="false"' in md and 'needsExecutionTool="true"' not in md
    assert '"kind": "self-contained"' in record and '"/' not in record.split('"preload"')[1]
    assert any(n.startswith("resources/bistable_absorber/__pycache__/") and n.endswith(".nbc")
               for n in names)
    assert "resources/runtime/lib/libpython3.11.so.1.0" in names or any(
        re.fullmatch(r"resources/runtime/lib/libpython3\.\d+\.so\.1\.0", n) for n in names)
    for software in ("CPython", "numpy", "numba", "llvmlite"):
        assert software in runtime
    assert re.search(r"glibc 2\.\d+ or newer", runtime)
    assert any(n.startswith("documentation/licenses/") for n in names)
    for target in re.findall(r'(?:href|src)="([^"#:]+)"', index + runtime):
        assert f"documentation/{target}" in names, target
    assert "docs/" not in index and "README" not in index
    assert {"documentation/schematic.svg", "documentation/reference.png"} <= names
    assert "Quick start" in index


def test_fmpy_host_uses_its_own_python(self_contained_fmu, default_fmu):
    """In a Python host the FMU runs in the host's interpreter (here with numpy and numba):
    the same numbers as the default build."""
    from fmpy import simulate_fmu
    a = simulate_fmu(str(self_contained_fmu), output=["KE_mid_max", "energy_error"])
    b = simulate_fmu(str(default_fmu), output=["KE_mid_max", "energy_error"])
    np.testing.assert_array_equal(a["KE_mid_max"], b["KE_mid_max"])
    np.testing.assert_array_equal(a["energy_error"], b["energy_error"])
