"""The models the FMU build knows (harness/fmu/build.py's second job): each model folder of
fmu_src/models/, what its build needs beyond the folder (``ModelBuild``: its options, their
check, the resources they write, its bundle), and the source files an FMU of it is built from
with their digest (``source_files``, ``source_digest``, ``is_stale``).

A model folder without an entry in ``MODELS`` builds with ``ModelBuild()``: no options, no
bundle beyond the shared pieces (``SHARED``).  Its other modules (``model_modules``: e.g. the
absorber's absorber_outputs.py) are bundled beside the slave, in resources/ as in the folder.
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from .paths import ENV_PROBE, MODELS_DIR, SHIM_SOURCE, SRC

#: bundled into every FMU, beside the slave file in resources/
SHARED = ("fmu_base.py", "pythonfmu_fixes.py", "fmu_library.py", "model_description.py")
#: bundled besides into an FMI 3.0 FMU: the FMI 3.0 face of the slave (fmu_src/fmu3_base.py)
SHARED_FMI3 = ("fmu3_base.py", "model_description3.py")
#: the FMI versions the build makes (build_fmu.py --fmi-version)
FMI_VERSIONS = (2, 3)
DEFAULT_MODEL = "BistableAbsorber"
PER_LAYER = {"ke": "ke_per_layer", "strain": "strain_per_layer", "ke_max": "ke_max_per_layer"}
#: the FMU's record of the sources it was built from (resources/source_digest.txt)
SOURCE_DIGEST = "source_digest.txt"


@dataclass(frozen=True)
class ModelBuild:
    """What the build of one model needs beyond its folder and the shared pieces."""
    #: folders or files of fmu_src/ (or installed packages, bundle_path) the slave loads
    #: (bundled beside it)
    bundle: tuple = ()
    #: build options and their defaults (build(**options), the command line)
    options: dict = field(default_factory=dict)
    #: options -> the options checked (ValueError naming a bad one) and normalised
    check: object = None
    #: options -> {file name: text}: build-time settings written into the FMU's resources
    resources: object = None
    #: an output read by the warm-up run, for a model with compiled code to cache (else None)
    warm_output: str | None = None
    #: options -> a few words for the progress messages
    summary: object = None
    #: the modules the slave imports from the Python it runs in (checked by the status shim
    #: before pythonfmu's library loads the slave; pythonfmu itself is bundled)
    requires: tuple = ("numpy",)
    #: options -> HTML for documentation/index.html: how to use the model in a system
    notes: object = None
    #: the FMI 3.0 slave file of the model folder (None: the model builds for FMI 2.0 only);
    #: it runs the FMI 2.0 slave, bundled beside it (fmu_src/fmu3_base.py)
    fmi3_slave: str | None = None


# -- the absorber -----------------------------------------------------------------------------
def _absorber_resources(n_layers, outputs, force_input, drive_input):
    """scene.json, read by the slave at instantiation: N, which outputs and ports exist."""
    scene = {"n_layers": int(n_layers), "force_input": bool(force_input),
             **{flag: (key in outputs) for key, flag in PER_LAYER.items()}}
    if drive_input:  # only then: the default scene.json stays as it was
        scene["drive_input"] = True
    return {"scene.json": json.dumps(scene, indent=1)}


def _absorber_options(n_layers, outputs, force_input, drive_input):
    if isinstance(outputs, str):
        outputs = parse_outputs(outputs)
    if isinstance(n_layers, bool) or int(n_layers) != n_layers or n_layers < 2:
        raise ValueError(f"n_layers = {n_layers!r} is invalid: must be an integer >= 2")
    bad = set(outputs) - set(PER_LAYER)
    if bad:
        raise ValueError(f"per-layer outputs {sorted(bad)} are unknown: choose from {sorted(PER_LAYER)}")
    return {"n_layers": int(n_layers), "outputs": tuple(outputs), "force_input": bool(force_input),
            "drive_input": bool(drive_input)}


def _absorber_summary(n_layers, outputs, force_input, drive_input):
    return (f"N = {n_layers}, per-layer outputs {','.join(outputs) or 'none'}"
            f"{', input F_ext' if force_input else ''}"
            f"{', kinematic port (y_drive, v_drive, a_drive; F_ext)' if drive_input else ''}")


def parse_outputs(text: str) -> tuple:
    """``--outputs`` text: comma-separated group names, or "none" / "" for none."""
    return () if text.strip() in ("", "none") else tuple(s.strip() for s in text.split(","))


# -- the carriage -----------------------------------------------------------------------------
#: The carriage's coupling ports: "force" (F_striker out, the striker's motion in) or
#: "kinematic" (its own motion out, the drive's force and rate in).
CARRIAGE_PORTS = ("force", "kinematic")


def _carriage_options(port):
    if port not in CARRIAGE_PORTS:
        raise ValueError(f"port = {port!r} is invalid: use one of {', '.join(CARRIAGE_PORTS)}")
    return {"port": port}


def _carriage_resources(port):
    """port.json, read by the carriage's slave at instantiation (none for the force port: the
    default FMU is built as before)."""
    return {} if port == "force" else {"port.json": json.dumps({"port": port})}


MODELS = {
    "BistableAbsorber": ModelBuild(
        bundle=("bistable_absorber",),
        options={"n_layers": 100, "outputs": ("ke",), "force_input": False, "drive_input": False},
        check=_absorber_options, resources=_absorber_resources, warm_output="KE_mid_max",
        summary=_absorber_summary, requires=("numpy", "numba"),
        notes=lambda **o: _docs().absorber_notes(**o), fmi3_slave="BistableAbsorber3.py"),
    "DropCarriage": ModelBuild(
        bundle=("carriage_step",), requires=("numpy", "numba"),
        options={"port": "force"}, check=_carriage_options, resources=_carriage_resources,
        summary=lambda port: f"{port} port", notes=lambda **o: _docs().carriage_notes(**o)),
}


def _docs():
    """fmu_src/fmu_docs.py (the Python record, the reference result, index.html): build-side
    only, a file of the FMU sources and not a module of the package."""
    name = "_bistable_absorber_fmu_docs"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, SRC / "fmu_docs.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


# -- the registry -----------------------------------------------------------------------------
def available_models() -> list[str]:
    """The model folders of fmu_src/models/ (a folder <NAME>/ holding <NAME>.py)."""
    return sorted(p.name for p in MODELS_DIR.iterdir() if (p / f"{p.name}.py").is_file())


def model_build(model: str) -> ModelBuild:
    """The build description of ``model``; ValueError naming the models there are."""
    if not isinstance(model, str) or not (MODELS_DIR / model / f"{model}.py").is_file():
        raise ValueError(f"model {model!r} is unknown: fmu_src/models/ has "
                         f"{', '.join(available_models())}")
    return MODELS.get(model, ModelBuild())


# -- the sources of an FMU --------------------------------------------------------------------
def bundle_path(name: str) -> Path:
    """A file or package the FMU bundles: fmu_src/<name> where the sources have it (a
    checkout), else the installed package ``name`` (the core, bistable_absorber, which an
    installed harness does not ship twice): the FMU bundles the core the harness runs."""
    path = SRC / name
    if path.exists():
        return path
    spec = importlib.util.find_spec(name)
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations))).resolve()
    if spec is not None and spec.origin:
        return Path(spec.origin).resolve()
    raise FileNotFoundError(f"{name}, which the FMU bundles, is neither in {SRC} nor installed")


def slave_file(model: str, fmi_version: int = 2) -> str:
    """The slave file of ``model``'s folder for ``fmi_version``: <NAME>.py (FMI 2.0), or the
    model's fmi3_slave; ValueError for a model without one or another version."""
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"fmi_version = {fmi_version!r} is invalid: use one of "
                         f"{', '.join(map(str, FMI_VERSIONS))}")
    if fmi_version == 2:
        return f"{model}.py"
    spec = model_build(model)
    if spec.fmi3_slave is None:
        raise ValueError(f"{model} builds for FMI 2.0 only (it has no FMI 3.0 slave)")
    return spec.fmi3_slave


def model_modules(model: str, fmi_version: int = 2) -> list[str]:
    """The modules of ``model``'s folder besides its slave for ``fmi_version``
    (fmu_src/models/<NAME>/*.py; the FMI 2.0 slave is a module of the FMI 3.0 one, the FMI
    3.0 slave none of the FMI 2.0 one): the FMU has them beside the slave in resources/, so
    the slave finds each beside itself there as in the source tree; ValueError for one named
    like a file the FMU bundles already."""
    spec = model_build(model)
    slaves = {f"{model}.py", spec.fmi3_slave}
    names = sorted(f.name for f in (MODELS_DIR / model).glob("*.py") if f.name not in slaves)
    if fmi_version == 3:
        names = sorted([*names, f"{model}.py"])
    taken = {*SHARED, *SHARED_FMI3, *(PurePosixPath(name).name for name in spec.bundle),
             "pythonfmu", "pythonfmu3"}
    clash = [name for name in names if name in taken or name[:-3] in taken]
    if clash:
        raise ValueError(f"fmu_src/models/{model}/ has {', '.join(clash)}, named like what every "
                         f"FMU of it bundles in resources/ ({', '.join(sorted(taken))}): rename it")
    return names


def source_files(model: str = DEFAULT_MODEL) -> dict[str, Path]:
    """Every source file an FMU of ``model`` is built from, by its name relative to fmu_src/
    (the slave and its folder's other modules, the shared pieces, its bundle, the status
    shim, the environment probe)."""
    spec = model_build(model)
    files = {f"models/{model}/{name}": MODELS_DIR / model / name
             for name in (f"{model}.py", *model_modules(model))}
    if spec.fmi3_slave:  # one digest for both versions: the FMI 3.0 build's sources too
        files[f"models/{model}/{spec.fmi3_slave}"] = MODELS_DIR / model / spec.fmi3_slave
    for f in (SHIM_SOURCE, *SHIM_SOURCE.parent.glob("*.c"), ENV_PROBE):
        files[f"status_shim/{f.name}"] = f
    for name in (*SHARED, *(SHARED_FMI3 if spec.fmi3_slave else ()), *spec.bundle):
        path = bundle_path(name)
        if path.is_dir():
            for f in path.rglob("*.py"):
                files[f"{name}/{f.relative_to(path).as_posix()}"] = f
        else:
            files[name] = path
    return dict(sorted(files.items(), key=lambda item: PurePosixPath(item[0]).parts))


def source_digest(model: str = DEFAULT_MODEL) -> str:
    """sha256 over every source file an FMU of ``model`` is built from (source_files): an FMU
    whose resources/source_digest.txt differs was built from other sources than these."""
    digest = hashlib.sha256()
    for name, f in source_files(model).items():
        digest.update(name.encode() + b"\0" + f.read_bytes() + b"\0")
    return digest.hexdigest()


def built_digest(fmu_path) -> str | None:
    """The source digest an FMU was built with (None: built before digests were recorded)."""
    with zipfile.ZipFile(fmu_path) as z:
        try:
            return z.read(f"resources/{SOURCE_DIGEST}").decode().strip()
        except KeyError:
            return None


def is_stale(fmu_path, model: str = DEFAULT_MODEL) -> bool:
    """Whether the FMU was built from other sources than this harness's (source_digest)."""
    return built_digest(fmu_path) != source_digest(model)
