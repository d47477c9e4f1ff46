"""Where the FMU build finds things and puts them (harness/fmu/build.py's first job).

* ``checkout_root()``: the source checkout the harness runs from, or None where it is an
  installed package: the one switch every other path here follows;
* ``source_dir()``: the FMU sources: the checkout's fmu_src/, else the copy the installed
  package ships (harness/fmu_src/, package data);
* ``cache_dir()``: the per-user cache ($BISTABLE_ABSORBER_CACHE, else ~/.cache/bistable_absorber:
  the cache the FMUs keep their compiled core in);
* ``fmu_dir()``: where FMUs go by default: the checkout's dist/, else ``cache_dir()/fmus``;
* ``display_path``, ``build_command``: how messages name a path and the build command here.
"""
from __future__ import annotations

import os
from pathlib import Path

#: the harness package (this module is harness/fmu/paths.py)
_HARNESS = Path(__file__).resolve().parents[1]


def checkout_root() -> Path | None:
    """The source checkout this harness runs from (an editable install, or build_fmu.py run in
    it), or None where the harness is an installed package."""
    root = _HARNESS.parent
    if all((root / name).exists() for name in ("pyproject.toml", "build_fmu.py", "fmu_src")):
        return root
    return None


def source_dir() -> Path:
    """The FMU sources (models/, fmu_base.py, pythonfmu_fixes.py, fmu_docs.py, status_shim/):
    the checkout's fmu_src/, else the copy the installed package ships (harness/fmu_src/)."""
    root = checkout_root()
    return root / "fmu_src" if root else _HARNESS / "fmu_src"


def cache_dir() -> Path:
    """The per-user cache: $BISTABLE_ABSORBER_CACHE, else $XDG_CACHE_HOME/bistable_absorber,
    else ~/.cache/bistable_absorber (the same folder fmu_base.load_package keeps the FMUs'
    compiled core in)."""
    named = os.environ.get("BISTABLE_ABSORBER_CACHE")
    if named:
        return Path(named)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "bistable_absorber"


def fmu_dir() -> Path:
    """Where FMUs go by default: the checkout's dist/, else cache_dir()/fmus."""
    root = checkout_root()
    return root / "dist" if root else cache_dir() / "fmus"


def display_path(path) -> str:
    """``path`` relative to the checkout where it is inside it (dist/X.fmu), else in full."""
    path, root = Path(path), checkout_root()
    if root is not None:
        try:
            return str(path.resolve().relative_to(root))
        except ValueError:
            pass
    return str(path)


def build_command() -> str:
    """The command that builds an FMU here: build_fmu.py in a checkout, else the module."""
    return "python build_fmu.py" if checkout_root() else "python -m harness.fmu.build"


SRC = source_dir()
MODELS_DIR = SRC / "models"
SHIM_SOURCE = SRC / "status_shim" / "fmi2_status_shim.c"
#: the FMI 3.0 build's shim (in front of pythonfmu3's library)
SHIM3_SOURCE = SRC / "status_shim" / "fmi3_status_shim.c"
#: the shim's environment probe: bundled into resources/, run by the build (python_env.json)
#: and by the shim for BISTABLE_ABSORBER_PYTHON
ENV_PROBE = SRC / "status_shim" / "python_env.py"
