"""Shared fixtures: FMUs built once per test session (through harness.fmu.build, the build
behind build_fmu.py)."""
import pytest

from harness.fmu import build as fmubuild


@pytest.fixture(scope="session")
def default_fmu(tmp_path_factory):
    """The paper's scene: N = 100, KE of every layer."""
    return fmubuild.build(tmp_path_factory.mktemp("fmu") / "BistableAbsorber.fmu", warm=False,
                          reference=False)


@pytest.fixture(scope="session")
def sweep_fmu(tmp_path_factory):
    """A sweep-tailored build: no per-layer outputs."""
    return fmubuild.build(tmp_path_factory.mktemp("fmu_sweep") / "BistableAbsorber.fmu", outputs=(),
                          warm=False, reference=False)


@pytest.fixture(scope="session")
def small_fmu(tmp_path_factory):
    """N = 10 with every per-layer output: fast runs for lifecycle tests."""
    return fmubuild.build(tmp_path_factory.mktemp("fmu_small") / "BistableAbsorber.fmu",
                          n_layers=10, outputs=("ke", "strain", "ke_max"), warm=False,
                          reference=False)


@pytest.fixture(scope="session")
def coupled_fmu(tmp_path_factory):
    """The absorber with the coupling port F_ext (N = 100, scalar outputs)."""
    return fmubuild.build(tmp_path_factory.mktemp("coupled") / "BistableAbsorber.fmu",
                          force_input=True, outputs=(), warm=False, reference=False)


@pytest.fixture(scope="session")
def carriage_fmu(tmp_path_factory):
    """The drop-tower carriage of the co-simulation example."""
    return fmubuild.build(tmp_path_factory.mktemp("carriage") / "DropCarriage.fmu",
                          model="DropCarriage", reference=False)


@pytest.fixture(scope="session")
def small_drive_fmu(tmp_path_factory):
    """N = 10 with every per-layer output and the kinematic port (F_ext, the drive's inputs,
    F_drive, contact_force_max)."""
    return fmubuild.build(tmp_path_factory.mktemp("fmu_small_drive") / "BistableAbsorber.fmu",
                          n_layers=10, outputs=("ke", "strain", "ke_max"), drive_input=True,
                          warm=False, reference=False)


# -- the same builds for FMI 3.0 (build_fmu.py --fmi-version 3): tests/fmi_versions.py ----------
@pytest.fixture(scope="session")
def default_fmu3(tmp_path_factory):
    return fmubuild.build(tmp_path_factory.mktemp("fmu3") / "BistableAbsorber.fmu", warm=False,
                          reference=False, fmi_version=3)


@pytest.fixture(scope="session")
def sweep_fmu3(tmp_path_factory):
    return fmubuild.build(tmp_path_factory.mktemp("fmu3_sweep") / "BistableAbsorber.fmu",
                          outputs=(), warm=False, reference=False, fmi_version=3)


@pytest.fixture(scope="session")
def small_drive_fmu3(tmp_path_factory):
    """small_drive_fmu as FMI 3.0: N = 10, every per-layer output, the kinematic port."""
    return fmubuild.build(tmp_path_factory.mktemp("fmu3_small_drive") / "BistableAbsorber.fmu",
                          n_layers=10, outputs=("ke", "strain", "ke_max"), drive_input=True,
                          warm=False, reference=False, fmi_version=3)


@pytest.fixture(scope="session")
def small_fmu3(tmp_path_factory):
    return fmubuild.build(tmp_path_factory.mktemp("fmu3_small") / "BistableAbsorber.fmu",
                          n_layers=10, outputs=("ke", "strain", "ke_max"), warm=False,
                          reference=False, fmi_version=3)


# -- self-contained builds (build_fmu.py --self-contained): tests/harness/fmu/test_self_contained*
@pytest.fixture(scope="session")
def build_self_contained(tmp_path_factory):
    """build(folder, **options): a self-contained build into a fresh temp folder (~30-60 s:
    the runtime bundled, the core compiled ahead for the CPUs it ships for); skips the test
    where gcc is missing (neither the shim nor the compile run)."""
    from harness.hosts.chost import CHostUnavailable

    def build(folder: str, **options):
        try:
            return fmubuild.build(tmp_path_factory.mktemp(folder) / "BistableAbsorber.fmu",
                                  self_contained=True, **options)
        except CHostUnavailable as exc:
            pytest.skip(f"a self-contained build needs gcc: {exc}")
    return build


@pytest.fixture(scope="session")
def self_contained_fmu(build_self_contained):
    """The default build (N = 100, KE of every layer), FMI 2.0, self-contained."""
    return build_self_contained("fmu_sc")
