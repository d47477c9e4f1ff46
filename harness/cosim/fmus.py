"""The two FMUs of the example, built through the one build entry point, harness.fmubuild.build:
the absorber with the coupling port F_ext and no per-layer outputs, the carriage from its model
folder fmu_src/models/DropCarriage/."""
from __future__ import annotations

from pathlib import Path

from ..fmubuild import build


def build_carriage(out_dir: str | Path) -> Path:
    """Build DropCarriage.fmu into out_dir (with the status shim: refused values give
    fmi2Error)."""
    return build(Path(out_dir) / "DropCarriage.fmu", model="DropCarriage")


def build_absorber(out_dir: str | Path, n_layers: int = 100) -> Path:
    """Build the absorber with the coupling port F_ext and no per-layer outputs."""
    return build(Path(out_dir) / "BistableAbsorber.fmu", n_layers=n_layers, outputs=(),
                 force_input=True)


def build_fmus(out_dir: str | Path, n_layers: int = 100) -> tuple[Path, Path]:
    """(absorber, carriage) FMU paths, built into out_dir."""
    return build_absorber(out_dir, n_layers), build_carriage(out_dir)
