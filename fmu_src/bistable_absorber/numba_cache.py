"""numba's on-disk cache, made safe for a package whose compiled functions call each other
across files.

numba keys the cache of a compiled function by its own source file's timestamp only (numba's
documentation, "Cache invalidation": changes in functions it calls from other files are not
seen). The integrator's cached machine code (dop853.py) has the right-hand side
(equations.py) compiled into it, so an edit of equations.py, or an upgrade that changes it,
left the old right-hand side running: seen here, an integration with the old law gave other
results than a fresh compile, silently. So the package keeps one digest of all its sources in
its ``__pycache__``; where it differs, the package's numba cache files are removed before any
compiled function loads (``clear_if_stale``, run by ``__init__``). A bundled copy in an FMU is
keyed by content already (fmu_base.load_package) and passes the check at once.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

STAMP_NAME = "numba_sources.sha256"


def sources_digest(package_dir: Path) -> str:
    """SHA-256 over the names and bytes of the package's .py files."""
    digest = hashlib.sha256()
    for f in sorted(Path(package_dir).glob("*.py")):
        digest.update(f.name.encode() + b"\0" + f.read_bytes())
    return digest.hexdigest()


def clear_if_stale(package_dir: Path) -> bool:
    """Remove the package's numba cache (``__pycache__/*.nbi``, ``*.nbc``) if its sources
    changed since the cache was written; True if it did. A folder that cannot be written is
    left alone (numba then caches elsewhere or compiles in memory)."""
    cache = Path(package_dir) / "__pycache__"
    digest = sources_digest(package_dir)
    stamp = cache / STAMP_NAME
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        fd, tmp = tempfile.mkstemp(dir=cache, prefix=STAMP_NAME)
        with os.fdopen(fd, "w") as out:
            out.write(digest)
        os.replace(tmp, stamp)  # atomic: parallel processes read a whole stamp
    except OSError:
        return False
    return True
