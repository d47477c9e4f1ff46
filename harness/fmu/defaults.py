"""The harness's default FMUs (harness/fmu/build.py's fourth job): where they are
(``default_fmu_path``), whether the harness rebuilds a stale one (``owns_default_fmu``), and
``ensure_default_fmu``, which builds one that is missing (or stale, where it is the
harness's own), saying so on stderr.

The paths, the build and the staleness check are looked up through their modules
(``fmu_paths.fmu_dir()``, ``fmu_builder.build``, ...) at each call, so that a test replacing
one there (monkeypatch) replaces it here too.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from . import builder as fmu_builder, models as fmu_models, paths as fmu_paths

#: kind -> (file name in fmu_dir(), build options): "default" is what ``point --backend fmu``
#: and ``fmu_backend.AbsorberFMU()`` run (the README's build), "sweep" what the sweeps run
DEFAULT_FMUS = {"default": ("BistableAbsorber.fmu", {}),
                "sweep": ("BistableAbsorber_sweep.fmu", {"outputs": ()})}


def _spec(kind: str) -> tuple:
    """(file name, build options) of a default FMU kind: DEFAULT_FMUS, or "sweep-n<N>", the
    sweep build of a chain of N layers (what ``point --set N=...`` runs through the FMU)."""
    if kind in DEFAULT_FMUS:
        return DEFAULT_FMUS[kind]
    if kind.startswith("sweep-n") and kind[7:].isdigit():
        n = int(kind[7:])
        return f"BistableAbsorber_sweep_n{n}.fmu", {"outputs": (), "n_layers": n}
    raise ValueError(f"default FMU kind {kind!r} is unknown: choose from "
                     f"{', '.join(DEFAULT_FMUS)} or sweep-n<N>")


def default_fmu_path(kind: str = "default") -> Path:
    """Where the default FMU of ``kind`` is: dist/ in a checkout, else the per-user cache."""
    return fmu_paths.fmu_dir() / _spec(kind)[0]


def owns_default_fmu(kind: str = "default") -> bool:
    """Whether the default FMU of ``kind`` is the harness's own, rebuilt when it is stale: the
    sweep FMU, and every default FMU of an installed package (in its cache).  A checkout's
    dist/BistableAbsorber.fmu is the one the README builds (`python build_fmu.py`, perhaps
    with options): a stale one is warned about (fmu_backend.warn_if_stale), not replaced."""
    return kind.startswith("sweep") or fmu_paths.checkout_root() is None


def ensure_default_fmu(kind: str = "default") -> Path:
    """The default FMU of ``kind`` (default_fmu_path), built there first if it is missing, or
    stale and the harness's own (owns_default_fmu), with a line on stderr saying so; written
    under a temporary name and renamed, so a parallel process never reads half an FMU."""
    path = default_fmu_path(kind)
    if path.exists() and not (owns_default_fmu(kind) and fmu_models.is_stale(path)):
        return path
    why = "missing" if not path.exists() else "built from older sources"
    what = "default FMU" if kind == "default" else f"default {kind} FMU"
    print(f"building {fmu_paths.display_path(path)} ({why}): the harness's {what}, built once "
          "(the first build also compiles the core, up to a minute) ...", file=sys.stderr,
          flush=True)
    t0 = time.perf_counter()
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.stem}.{os.getpid()}.partial.fmu")
    try:
        fmu_builder.build(partial, **_spec(kind)[1])
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    print(f"built {fmu_paths.display_path(path)} in {time.perf_counter() - t0:.0f} s",
          file=sys.stderr, flush=True)
    return path
