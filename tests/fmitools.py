"""Other people's FMI and SSP hosts for the tests (tests/harness/hosts/test_fmitools.py,
tests/harness/cosim/test_ssp.py): fmusim, the FMU Compliance Checker and OMSimulator, built
from their public sources (the tools' folder has a README.md saying how). Imported by name
(pyproject.toml puts tests/ on the path), like host_helpers.

Where they are: $BISTABLE_ABSORBER_FMITOOLS if set, else ``<repo root>/../shared/fmitools``,
else /work/shared/fmitools. Each tool is started once (``--version`` or ``-v``) before a test
uses it: where the folder, the binary or a library it needs is missing, ``require`` skips the
test saying which (the loader's own words, e.g. "libminizip.so.1: cannot open shared object
file"; .ci/run installs the Debian libraries where apt works).

They run as a host without Python is run: ``env -i PATH=/usr/bin:/bin HOME=<a temp dir>``,
nothing else set (``run``). The temp HOME is one per test session: the FMU copies its core
into $HOME/.cache and numba compiles it there once (~20 s), then every tool reuses it.
"""
from __future__ import annotations

import csv
import functools
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

#: the variable that names the tools' folder
ENV_VAR = "BISTABLE_ABSORBER_FMITOOLS"
#: the folders looked in where ENV_VAR is not set, in order
DEFAULT_FOLDERS = (Path(__file__).resolve().parents[1].parent / "shared" / "fmitools",
                   Path("/work/shared/fmitools"))
#: each tool's binary in <folder>/bin and the argument that makes it start and stop at once
VERSION_ARGS = {"fmusim": "--version", "fmuCheck.linux64": "-v", "OMSimulator": "--version"}
#: a host's whole environment besides HOME (what a shell started by ``env -i`` gets)
PATH = "/usr/bin:/bin"


def folder() -> tuple[Path | None, str]:
    """(the tools' folder, or None; what was looked for): ENV_VAR's folder where it is set
    (only that one: a set variable that names nothing is a mistake to report, not to mend)."""
    if os.environ.get(ENV_VAR):
        where = Path(os.environ[ENV_VAR])
        return (where if where.is_dir() else None), f"${ENV_VAR} = {where}"
    for where in DEFAULT_FOLDERS:
        if where.is_dir():
            return where, str(where)
    return None, " or ".join(str(f) for f in DEFAULT_FOLDERS) + f" (or set ${ENV_VAR})"


@functools.lru_cache(maxsize=None)
def probe(tool: str) -> tuple[Path | None, str]:
    """(the tool's path, its version line) where it starts; (None, why not) where the folder,
    the binary or a library is missing: the loader's message quoted."""
    where, looked = folder()
    if where is None:
        return None, f"the FMI tools' folder is missing: {looked}"
    path = where / "bin" / tool
    if not path.is_file():
        return None, f"{tool} is missing: no {path}"
    try:
        proc = subprocess.run([str(path), VERSION_ARGS[tool]], capture_output=True, text=True,
                              timeout=60, env={"PATH": PATH})
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"{path} does not start: {exc}"
    said = (proc.stderr.strip() or proc.stdout.strip()).splitlines()
    if proc.returncode != 0:
        return None, (f"{path} does not start (exit status {proc.returncode}): "
                      f"{said[-1] if said else 'no message'}")
    return path, said[0] if said else ""


def find(tool: str) -> Path | None:
    """The tool's path where it starts, else None (``probe`` says why)."""
    return probe(tool)[0]


def require(tool: str) -> Path:
    """The tool's path; skips the test naming what is missing where it cannot start."""
    path, said = probe(tool)
    if path is None:
        pytest.skip(said)
    return path


_HOME: list = []


def home() -> Path:
    """The HOME the tools run with: a temp dir, one per test process (removed at its end)."""
    if not _HOME:
        _HOME.append(tempfile.TemporaryDirectory(prefix="fmitools_home_"))
    return Path(_HOME[0].name)


def run(tool: str, args, cwd, timeout: float = 300) -> subprocess.CompletedProcess:
    """``tool args`` in ``cwd`` under ``env -i PATH=/usr/bin:/bin HOME=home()``; AssertionError
    with the tool's output where it fails."""
    cmd = ["env", "-i", f"PATH={PATH}", f"HOME={home()}", str(require(tool)),
           *(str(a) for a in args)]
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, (proc.returncode, (proc.stdout + proc.stderr)[-3000:])
    return proc


def read_csv(path, prefix: str = "") -> dict:
    """A tool's CSV result as {column: array}, ``prefix`` taken off the names (OMSimulator's
    ``model.system.component.``), surrounding blanks and quotes stripped."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    names = [n.strip().strip('"') for n in rows[0]]
    names = [n[len(prefix):] if prefix and n.startswith(prefix) else n for n in names]
    data = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=float)
    return {name: data[:, i] for i, name in enumerate(names)}


def last_at_each_time(result: dict) -> dict:
    """``result`` with one row per time, the last: OMSimulator writes a communication point
    twice (before and after its event handling)."""
    t = result["time"]
    keep = np.r_[t[1:] != t[:-1], True]
    return {k: v[keep] for k, v in result.items()}


def worst_difference(tool: dict, fmpy: dict, names) -> dict:
    """{name: max |tool - fmpy| / max |fmpy|} over the times both have (the tool's may stop a
    point early: fmusim stops where n h passes the stop time by a rounding)."""
    n = min(len(tool["time"]), len(fmpy["time"]))
    out = {}
    for name in names:
        a, b = tool[name][:n], fmpy[name][:n]
        scale = max(float(np.max(np.abs(b))), 1e-300)
        out[name] = float(np.max(np.abs(a - b))) / scale
    return out


def read_mat(path) -> dict:
    """OMSimulator's .mat result (OpenModelica's MAT v4 layout: names transposed, dataInfo
    saying which matrix and row holds each variable, parameters in data_1) as {name: array},
    every double as computed (its CSV keeps 12 digits)."""
    from scipy.io import loadmat
    m = loadmat(str(path), chars_as_strings=False)
    names = ["".join(m["name"][:, j]).rstrip("\x00 ") for j in range(m["name"].shape[1])]
    t = m["data_2"][0]
    out = {}
    for j, name in enumerate(names):
        matrix, row = int(m["dataInfo"][0, j]), int(m["dataInfo"][1, j])
        values = np.sign(row) * (m["data_1"] if matrix == 1 else m["data_2"])[abs(row) - 1]
        out[name] = np.full(t.shape, values[0]) if matrix == 1 else values
    return out
