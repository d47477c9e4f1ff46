"""Shared fixtures: FMUs built once per test session."""
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # build_fmu.py lives at the top level


@pytest.fixture(scope="session")
def default_fmu(tmp_path_factory):
    """The paper's scene: N = 100, KE of every layer."""
    import build_fmu
    return build_fmu.build(tmp_path_factory.mktemp("fmu") / "BistableAbsorber.fmu", warm=False,
                           reference=False)


@pytest.fixture(scope="session")
def sweep_fmu(tmp_path_factory):
    """A sweep-tailored build: no per-layer outputs."""
    import build_fmu
    return build_fmu.build(tmp_path_factory.mktemp("fmu_sweep") / "BistableAbsorber.fmu", outputs=(), warm=False,
                           reference=False)


@pytest.fixture(scope="session")
def small_fmu(tmp_path_factory):
    """N = 10 with every per-layer output: fast runs for lifecycle tests."""
    import build_fmu
    return build_fmu.build(tmp_path_factory.mktemp("fmu_small") / "BistableAbsorber.fmu",
                           n_layers=10, outputs=("ke", "strain", "ke_max"), warm=False,
                           reference=False)
