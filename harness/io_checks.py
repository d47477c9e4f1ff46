"""Checks on the commands' files, made before anything is computed.

A command that computes for minutes and then finds it cannot write its output throws the work
away; each command checks its output folder first with ``ensure_writable_dir``.
"""
from __future__ import annotations

import tempfile
from pathlib import Path


def ensure_writable_dir(path, option: str = "--out") -> Path:
    """Create the folder ``path`` (and its parents) if needed and check that a file can be
    written in it. Raises ValueError naming ``option``, the path and the reason."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        if not p.is_dir():
            raise NotADirectoryError(f"{p} is a file")
        with tempfile.TemporaryFile(dir=p):  # the probe: can a file be created there?
            pass
    except FileExistsError:  # mkdir on an existing file
        raise ValueError(f"{option} {p} is not writable: it is a file, not a folder; "
                         "give a folder you can write") from None
    except OSError as exc:
        reason = exc.strerror or str(exc)
        where = Path(exc.filename) if exc.filename else p
        if where != p and p not in where.parents:  # a parent folder failed: name it
            reason += f" ({where})"
        raise ValueError(f"{option} {p} is not writable: {reason}; give a folder you can write") from None
    return p
