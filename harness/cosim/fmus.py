"""The two FMUs of the example, built through the one build entry point, harness.fmu.build.build:
the absorber with a coupling port (ports.Port: F_ext, or the kinematic drive) and no per-layer
outputs, the carriage from its model folder fmu_src/models/DropCarriage/ with the matching port.
``self_contained``: each FMU carries the Python it runs on (build(..., self_contained=True),
harness/fmu/runtime.py), so that a machine without Python runs it."""
from __future__ import annotations

from pathlib import Path

from ..fmu.build import build
from .ports import DEFAULT_PORT, port


def build_carriage(out_dir: str | Path, port_name: str = DEFAULT_PORT, *,
                   self_contained: bool = False) -> Path:
    """Build the carriage FMU of the port into out_dir (with the status shim: refused values
    give fmi2Error): DropCarriage.fmu, or DropCarriage_kinematic.fmu."""
    suffix = "" if port_name == "force" else f"_{port_name}"
    return build(Path(out_dir) / f"DropCarriage{suffix}.fmu", model="DropCarriage",
                 self_contained=self_contained, **port(port_name).carriage_build)


def build_absorber(out_dir: str | Path, n_layers: int = 100,
                   port_name: str = DEFAULT_PORT, *, self_contained: bool = False) -> Path:
    """Build the absorber with the port's inputs and no per-layer outputs."""
    suffix = "" if port_name == "force" else f"_{port_name}"
    return build(Path(out_dir) / f"BistableAbsorber{suffix}.fmu", n_layers=n_layers, outputs=(),
                 self_contained=self_contained, **port(port_name).absorber_build)


def build_fmus(out_dir: str | Path, n_layers: int = 100, port_name: str = DEFAULT_PORT, *,
               self_contained: bool = False) -> tuple[Path, Path]:
    """(absorber, carriage) FMU paths of the port, built into out_dir."""
    return (build_absorber(out_dir, n_layers, port_name, self_contained=self_contained),
            build_carriage(out_dir, port_name, self_contained=self_contained))
