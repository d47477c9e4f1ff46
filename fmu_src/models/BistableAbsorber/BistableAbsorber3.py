"""BistableAbsorber as an FMI 3.0 Co-Simulation slave (pythonfmu3): ``build_fmu.py --fmi-version 3``.

The model is the FMI 2.0 slave of this folder, BistableAbsorber.py (bundled beside this file),
behind fmu3_base.Fmi3Face: the same variables (declared there once), checks, states and
numerics, so both builds give the same numbers bit for bit.  FMI 3.0's view: Float64 and
Int32 variables, N a UInt64 structural parameter, the per-layer outputs KE, KE_max and
strain as Float64 arrays of dimension N (absorber_outputs.ARRAYS: element i - 1 is layer i,
layer 1 at the wall), ``time`` the independent variable (docs/fmu.md).
"""
import sys
from pathlib import Path


def _load(name):
    """``<name>.py`` beside this file (resources/ in the FMU) or in fmu_src/ (two folders up
    in the source tree), imported under a name keyed by its content (fmu_base.load_by_content
    says why; that module is not found yet here)."""
    import hashlib
    import importlib.util
    here = Path(__file__).resolve().parent
    path = next(p for p in (here / f"{name}.py", here.parent.parent / f"{name}.py") if p.exists())
    key = f"{name}_{hashlib.sha256(path.read_bytes()).hexdigest()[:16]}"
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, path)
        sys.modules[key] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[key])
    return sys.modules[key]


_model = _load("BistableAbsorber")  # the FMI 2.0 slave: the model itself
_fmi3 = _load("fmu3_base")


class BistableAbsorber(_fmi3.Fmi3Face, _model.BistableAbsorber, _fmi3.Fmi3Slave):
    FMI2 = _model.BistableAbsorber
    #: the per-layer arrays and their descriptions (one table for both versions)
    ARRAYS = {name: spec[4] for name, spec in _model._outputs.ARRAYS.items()}


BistableAbsorber = _fmi3.fmi3_class(BistableAbsorber, _model._base)
