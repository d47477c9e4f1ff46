"""sweep.csv and sweep.json: reading, writing, versions and the sweep FMU."""
from __future__ import annotations

import csv
import hashlib
import os
import platform
import subprocess
from pathlib import Path

from .cell import ALL_COLUMNS, BOOL_COLUMNS, FLOAT_COLUMNS, INT_COLUMNS, ROOT, SWEEP_FMU


# ---------------------------------------------------------------------------------------------
# CSV / JSON
# ---------------------------------------------------------------------------------------------
def _fmt(value) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _parse(row: dict) -> dict:
    out = dict(row)
    for c in FLOAT_COLUMNS:
        if c in out:
            try:
                out[c] = float(out[c])
            except (TypeError, ValueError):
                out[c] = float("nan")
    for c in INT_COLUMNS:
        if c in out:
            try:
                out[c] = int(out[c])
            except (TypeError, ValueError):
                out[c] = 0
    for c in BOOL_COLUMNS:
        if c in out:
            out[c] = str(out[c]).strip().lower() in ("1", "true")
    return out


def read_csv(path: str | Path) -> list[dict]:
    """Rows of a sweep.csv with numbers parsed (missing quality columns are left out)."""
    with open(path, newline="") as fh:
        return [_parse(r) for r in csv.DictReader(fh)]


def write_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(ALL_COLUMNS)
        for r in rows:
            w.writerow([_fmt(r.get(c, "")) for c in ALL_COLUMNS])
    os.replace(tmp, path)


def _append_csv(path: Path, row: dict) -> None:
    with open(path, "a", newline="") as fh:
        csv.writer(fh).writerow([_fmt(row.get(c, "")) for c in ALL_COLUMNS])
        fh.flush()


def _cell_key(log10_m: float, log10_v: float) -> tuple:
    return (round(float(log10_m), 9), round(float(log10_v), 9))


def versions() -> dict:
    import importlib.metadata as md
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("numpy", "scipy", "numba", "fmpy", "pythonfmu", "bistable-absorber", "matplotlib"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    try:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        out["git_commit"] = rev + ("+dirty" if dirty else "")
    except Exception:
        out["git_commit"] = None
    return out


def _fmu_info(path) -> dict:
    path = Path(path)
    info = {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    try:
        from fmpy import read_model_description
        md = read_model_description(str(path))
        info.update(guid=md.guid, generationTool=md.generationTool,
                    n_variables=len(md.modelVariables))
    except Exception as exc:
        info["error"] = str(exc)
    return info


def ensure_sweep_fmu(path: str | Path | None = None) -> Path:
    """The sweep FMU (no per-layer outputs); built with build_fmu.build if it is missing."""
    path = Path(path) if path else SWEEP_FMU
    if not path.exists():
        from ..fmu_backend import build_fmu_module
        build_fmu_module().build(path, outputs=())
    return path


