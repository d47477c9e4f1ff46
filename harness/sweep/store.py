"""sweep.csv and sweep.json: reading, writing, versions and the sweep FMU."""
from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import math
import os
import platform
import secrets
import subprocess
from pathlib import Path

from ..fmu import build as fmubuild
from .cell import ALL_COLUMNS, BOOL_COLUMNS, CSV_COLUMNS, FLOAT_COLUMNS, INT_COLUMNS, SWEEP_FMU


# ---------------------------------------------------------------------------------------------
# CSV / JSON
# ---------------------------------------------------------------------------------------------
def _fmt(value) -> str:
    if value is None:  # a field missing from a damaged row read back raw
        return ""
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


def row_problems(raw: dict) -> list[str]:
    """The columns of a row as read from sweep.csv that do not parse: a row cut short by a crash
    (its missing fields read as None) or edited by hand. (_parse alone would read them as NaN,
    0 or False.) An empty field is a column an older sweep did not record, except in the
    columns every sweep has written (CSV_COLUMNS)."""
    def bad(c, text):
        if text is None or (text == "" and c in CSV_COLUMNS):
            return True
        if text == "":
            return False
        try:
            if c in FLOAT_COLUMNS:
                float(text)
            elif c in INT_COLUMNS:
                int(text)
            else:
                return text.strip().lower() not in ("0", "1", "true", "false")
        except ValueError:
            return True
        return False

    out = [c for c in FLOAT_COLUMNS + INT_COLUMNS + BOOL_COLUMNS if c in raw and bad(c, raw[c])]
    if raw.get("status") not in ("ok", "failed"):
        out.append("status")
    if None in raw:  # more fields than the header
        out.append("extra fields")
    return out


def read_csv(path: str | Path) -> list[dict]:
    """Rows of a sweep.csv with numbers parsed (missing quality columns are left out)."""
    with open(path, newline="") as fh:
        return [_parse(r) for r in csv.DictReader(fh)]


def read_raw_csv(path: Path) -> list[dict]:
    """Rows of a sweep.csv as text, as they are in the file (see row_problems)."""
    try:
        with open(path, newline="") as fh:
            return list(csv.DictReader(fh))
    except (csv.Error, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is not a readable CSV ({exc}): use --fresh to start over or "
                         "another --out") from None


def _write_atomic(path: Path, write) -> None:
    """write(fh) into a temporary file beside path, then rename it over path: a reader or a crash
    sees the old file or the new one, never a part. The temporary name is unique, so two
    writers never share one."""
    # (not mkstemp: its files are mode 0600 whatever the umask, and sweep.csv is for sharing)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "x", newline="") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_csv(path: Path, rows: list[dict]) -> None:
    def write(fh):
        w = csv.writer(fh)
        w.writerow(ALL_COLUMNS)
        for r in rows:
            w.writerow([_fmt(r.get(c, "")) for c in ALL_COLUMNS])
    _write_atomic(Path(path), write)


def write_text(path: Path, text: str) -> None:
    """path's new content, written atomically (sweep.json, summary.txt)."""
    _write_atomic(Path(path), lambda fh: fh.write(text))


def write_json(path: Path, record: dict) -> None:
    write_text(path, json.dumps(record, indent=1, default=str))


def read_json(path: Path, advice: str = "use --fresh to start over or another --out") -> dict:
    """sweep.json as a dict; a damaged file is a one-line ValueError naming it."""
    try:
        data = json.loads(Path(path).read_text())
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} is damaged ({exc}): {advice}") from None
    return data


def write_combined_csv(path: Path, folders, keys=None) -> int:
    """One CSV of several sweeps (the --etas axis: one folder per eta): each folder's sweep.csv
    rows, in the folders' order, as they are in the files (its eta column tells them apart),
    restricted to the cells ``keys`` (_cell_key values) where given. A folder without a
    sweep.csv is skipped. Written atomically; returns the number of rows."""
    wanted = set(keys) if keys is not None else None
    rows = []
    for folder in folders:
        csv_path = Path(folder) / "sweep.csv"
        if not csv_path.is_file():
            continue
        part = [r for r in read_raw_csv(csv_path) if wanted is None or row_key(r) in wanted]
        rows += sorted(part, key=lambda r: (row_key(r) is None, row_key(r) or (0.0, 0.0)))
    write_csv(Path(path), rows)
    return len(rows)


def _append_csv(path: Path, row: dict) -> None:
    with open(path, "a", newline="") as fh:
        csv.writer(fh).writerow([_fmt(row.get(c, "")) for c in ALL_COLUMNS])
        fh.flush()


def _cell_key(log10_m: float, log10_v: float, *values) -> tuple:
    """A cell's identity: its (M, V) exponents to 9 decimals (exponents computed two ways may
    differ in their last bits), then its chain axes' values exactly (a CSV keeps them as
    repr, which reads back to the same float)."""
    return (round(float(log10_m), 9), round(float(log10_v), 9)) + tuple(float(v) for v in values)


def row_key(row: dict, axes: tuple = ()) -> tuple | None:
    """The cell of a row (parsed or raw; ``axes``: the sweep's chain axes, whose columns hold
    the rest of the cell), None where its grid columns do not parse."""
    try:
        key = _cell_key(row["log10_mass_ratio"], row["log10_velocity_ratio"],
                        *(row[a] for a in axes))
    except (KeyError, TypeError, ValueError):
        return None
    return key if all(math.isfinite(x) for x in key) else None


# ---------------------------------------------------------------------------------------------
# one sweep at a time in a folder
# ---------------------------------------------------------------------------------------------
@contextlib.contextmanager
def sweep_lock(out: Path):
    """Hold DIR/.sweep.lock while a sweep runs: a second sweep into DIR refuses (ValueError)
    instead of racing the first on sweep.csv. The kernel drops an flock when its holder dies, so
    a killed sweep leaves no stale lock. The file is never deleted: unlinking a lock file lets
    a third process lock a new file while the second still holds the old one."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    with open(Path(out) / ".sweep.lock", "a+") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            pid = fh.read().strip() or "unknown"
            raise ValueError(f"{out} is in use by another sweep (pid {pid}): wait for it to "
                             "finish or use another --out") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        yield


def versions() -> dict:
    import importlib.metadata as md
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("numpy", "scipy", "numba", "fmpy", "pythonfmu", "bistable-absorber", "matplotlib"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    out["git_commit"] = _git_commit(fmubuild.checkout_root())
    return out


def _git_commit(root) -> str | None:
    """The checkout's commit (with "+dirty" for uncommitted changes); None for an installed
    package (no checkout), where git is missing, or where ``root`` is not a git work tree."""
    if root is None:
        return None
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain"],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if rev.returncode != 0 or not rev.stdout.strip():
        return None
    return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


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
    """The sweep FMU (no per-layer outputs): a named one must exist (a stale one is warned
    about); the default one (SWEEP_FMU) is built if it is missing or stale: it is the
    harness's own, kept in step with its sources (fmubuild.ensure_default_fmu)."""
    if path:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"--fmu {path} does not exist: build it with "
                             f"`{fmubuild.build_command()} --outputs none --out {path}`, or omit "
                             f"--fmu to use the default ({fmubuild.display_path(SWEEP_FMU)}, "
                             "built if missing)")
        from ..hosts.fmu_backend import warn_if_stale
        warn_if_stale(path)
        return path
    return fmubuild.ensure_default_fmu("sweep")


