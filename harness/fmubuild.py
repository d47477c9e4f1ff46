"""Build an FMU from a model folder of the FMU sources (fmu_src/models/), and find the harness's
default FMUs.  In a checkout: ``python build_fmu.py [--model NAME] [--out PATH]``; anywhere
(an installed package): ``python -m harness.fmubuild [--model NAME] [--out PATH]``.

Every model is one folder, fmu_src/models/<NAME>/, holding its slave <NAME>.py (a subclass of
fmu_base.SlaveBase) and a README.md.  The FMU bundles the slave with the shared pieces beside
the model folders: fmu_src/fmu_base.py, fmu_src/pythonfmu_fixes.py, the model's bundle (the
absorber's: the core package bistable_absorber) and, as the FMU's Linux binary, the status
shim compiled from fmu_src/status_shim/ (refused input gives fmi2Error).

Every FMU also carries ``resources/python_env.json`` (the building interpreter: the status shim
starts that Python in a host process that has none; ``BISTABLE_ABSORBER_PYTHON`` names another),
``resources/source_digest.txt`` (the hash of the sources it was built from: ``is_stale``),
``documentation/index.html`` (what it is, its variables with units and causality, the coupling
recipe, the Python it needs) and ``documentation/<model>_ref.csv`` (the default experiment's
outputs, run through fmpy at build time), all written from the built modelDescription and the
same build (fmu_src/fmu_docs.py).

The default is the absorber in the paper's scene: N = 100 layers with the kinetic energy of
every layer as an output.  A scene models only what it needs: a sweep FMU can drop the
per-layer outputs (--outputs none) and keep the scalar ones (KE at N/2, its running maximum,
impactor motion, contact force, energies, energy-balance error).

    python build_fmu.py                                     # dist/BistableAbsorber.fmu
    python build_fmu.py --outputs none --out dist/BistableAbsorber_sweep.fmu
    python build_fmu.py --model DropCarriage --out dist/DropCarriage.fmu

Where things are (one function each):

* ``source_dir()``: the FMU sources: the checkout's fmu_src/, else the copy shipped in the
  installed package (harness/fmu_src/, package data); a bundled package missing there (the
  core, bistable_absorber) is taken from the installed package of that name (``bundle_path``);
* ``fmu_dir()``: where FMUs go by default: the checkout's dist/, else the per-user cache
  ``cache_dir()/fmus`` ($BISTABLE_ABSORBER_CACHE, else ~/.cache/bistable_absorber: the cache
  the FMUs keep their compiled core in);
* ``default_fmu_path(kind)``: the harness's default FMUs there ("default": what
  ``point --backend fmu`` runs, "sweep": what the sweeps run); ``ensure_default_fmu(kind)``
  builds one that is missing (or stale, where it is the harness's own), saying so on stderr.

From Python: ``build(out, model="BistableAbsorber", **options)`` returns the FMU's path.
"""
from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import shutil
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

_HARNESS = Path(__file__).resolve().parent


# -- where things are ----------------------------------------------------------------------------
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
    return "python build_fmu.py" if checkout_root() else "python -m harness.fmubuild"


SRC = source_dir()
MODELS_DIR = SRC / "models"
#: bundled into every FMU, beside the slave file in resources/
SHARED = ("fmu_base.py", "pythonfmu_fixes.py", "fmu_library.py", "model_description.py")
SHIM_SOURCE = SRC / "status_shim" / "fmi2_status_shim.c"
#: the shim's environment probe: bundled into resources/, run by the build (python_env.json)
#: and by the shim for BISTABLE_ABSORBER_PYTHON
ENV_PROBE = SRC / "status_shim" / "python_env.py"
ENV_RECORD = "python_env.json"
DEFAULT_MODEL = "BistableAbsorber"
MODEL_IDENTIFIER = DEFAULT_MODEL  # the default of add_status_shim (callers pass their own)
#: the FMI model options of every FMU (what SlaveBase implements)
FMI_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True,
               "canHandleVariableCommunicationStepSize": True, "needsExecutionTool": True}
PER_LAYER = {"ke": "ke_per_layer", "strain": "strain_per_layer", "ke_max": "ke_max_per_layer"}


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
        notes=lambda **o: _docs().absorber_notes(**o)),
    "DropCarriage": ModelBuild(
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


def parse_outputs(text: str) -> tuple:
    """``--outputs`` text: comma-separated group names, or "none" / "" for none."""
    return () if text.strip() in ("", "none") else tuple(s.strip() for s in text.split(","))


def available_models() -> list[str]:
    """The model folders of fmu_src/models/ (a folder <NAME>/ holding <NAME>.py)."""
    return sorted(p.name for p in MODELS_DIR.iterdir() if (p / f"{p.name}.py").is_file())


def model_build(model: str) -> ModelBuild:
    """The build description of ``model``; ValueError naming the models there are."""
    if not isinstance(model, str) or not (MODELS_DIR / model / f"{model}.py").is_file():
        raise ValueError(f"model {model!r} is unknown: fmu_src/models/ has "
                         f"{', '.join(available_models())}")
    return MODELS.get(model, ModelBuild())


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


SOURCE_DIGEST = "source_digest.txt"


def source_files(model: str = DEFAULT_MODEL) -> dict[str, Path]:
    """Every source file an FMU of ``model`` is built from, by its name relative to fmu_src/
    (the slave, the shared pieces, its bundle, the status shim, the environment probe)."""
    spec = model_build(model)
    files = {f"models/{model}/{model}.py": MODELS_DIR / model / f"{model}.py"}
    for f in (SHIM_SOURCE, *SHIM_SOURCE.parent.glob("*.c"), ENV_PROBE):
        files[f"status_shim/{f.name}"] = f
    for name in (*SHARED, *spec.bundle):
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


def _stage(model: str, dest: Path) -> Path:
    """The Python sources of ``model`` (source_files) copied into ``dest`` in fmu_src/'s layout
    (models/<NAME>/<NAME>.py two levels below fmu_base.py and the bundle, where the slave finds
    them when pythonfmu imports it), wherever each comes from; returns the slave file."""
    for name, f in source_files(model).items():
        if name.startswith("status_shim/"):
            continue  # compiled or bundled from where they are
        target = dest / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, target)
    return dest / "models" / model / f"{model}.py"


def build(out: str | Path | None = None, model: str = DEFAULT_MODEL, *, warm: bool = True,
          status_shim: bool = True, reference: bool = True, verbose: bool = False,
          **options) -> Path:
    """Build the FMU of ``model`` (a folder of fmu_src/models/) and return its path.

    ``out``: the .fmu file to write (default fmu_dir()/<model>.fmu: dist/<model>.fmu in a
    checkout).  ``options``: the model's own (the absorber's: ``n_layers`` = 100,
    ``outputs`` = ("ke",) per-layer output groups from ke, strain, ke_max, ``force_input`` =
    False to add the coupling port F_ext, an external force on the impactor read every
    communication step, ``drive_input`` = False to add the kinematic port: inputs y_drive,
    v_drive, a_drive, parameters k_drive, c_drive, outputs F_drive, dF_drive, and F_ext; the
    carriage's: ``port`` = "force" or "kinematic"); an option the model does not have is a
    ValueError.  ``warm``: run
    the FMU once in a separate process so that numba's compilation (tens of seconds, once per
    version of the core and per user) happens now and not in the first simulation (models
    with compiled code only).  ``status_shim``: put fmu_src/status_shim in front of
    pythonfmu's Linux library, so that refused input gives fmi2Error rather than pythonfmu's
    fmi2Fatal (needs gcc; without it the FMU is built without the shim and says so; Linux
    only: elsewhere pythonfmu's library stays the binary).  ``reference``: run the default
    experiment through fmpy in a child process and store its outputs as
    documentation/<model>_ref.csv (this run also fills numba's cache, so ``warm`` then
    changes nothing).  Every FMU carries resources/python_env.json (the building interpreter,
    which the shim starts in a host without Python) and documentation/index.html.
    ``verbose``: progress messages on stderr."""
    spec = model_build(model)
    unknown = set(options) - set(spec.options)
    if unknown:
        raise ValueError(f"option(s) {sorted(unknown)} do not apply to {model} (its options: "
                         f"{', '.join(spec.options) or 'none'})")
    options = {**spec.options, **options}
    if spec.check:
        options = spec.check(**options)
    out = Path(fmu_dir() / f"{model}.fmu" if out is None else out)
    if out.suffix != ".fmu":
        raise ValueError(f"out = {str(out)!r} is invalid: the FMU's path must end in .fmu")
    t0 = time.perf_counter()

    def say(msg):
        if verbose:
            print(f"[{time.perf_counter() - t0:5.1f} s] {msg}", file=sys.stderr, flush=True)

    from pythonfmu import FmuBuilder
    docs = _docs()
    say(f"building {model}{f' ({spec.summary(**options)})' if spec.summary else ''} -> {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        extra = []
        say(f"recording this Python ({sys.executable}) and where it finds "
            f"{', '.join(spec.requires)}: resources/{ENV_RECORD}")
        env = docs.python_env_record(spec.requires)
        resources = dict(spec.resources(**options) if spec.resources else {})
        resources[ENV_RECORD] = json.dumps(env, indent=1, ensure_ascii=False) + "\n"
        resources[SOURCE_DIGEST] = source_digest(model) + "\n"
        for name, text in resources.items():
            (Path(tmp) / name).write_text(text)
            extra.append(Path(tmp) / name)
        extra.append(ENV_PROBE)
        bundled = [*SHARED, *spec.bundle]
        staged = Path(tmp) / "src"
        slave = _stage(model, staged)
        say(f"writing sources: {model}.py with {', '.join(bundled + [p.name for p in extra])}; "
            "pythonfmu instantiates the slave for modelDescription.xml")
        sys_path = list(sys.path)
        try:
            path = Path(FmuBuilder.build_FMU(
                slave, dest=out, project_files=[staged / name for name in bundled] + extra,
                **FMI_OPTIONS))
        finally:
            sys.path[:] = sys_path  # pythonfmu leaves the (temporary) slave folder on it
        shimmed = False
        if status_shim:
            say(f"compiling the status shim ({display_path(SHIM_SOURCE)}, gcc) as "
                f"binaries/linux64/{model}.so")
            shimmed = add_status_shim(path, model)
        ref_name, ref_text = f"{model}_ref.csv", None
        if reference:
            say("running the default experiment through fmpy in a child process for "
                f"documentation/{ref_name}" + (
                    " (also warming the numba cache: compiles the core once per version and "
                    "user, tens of seconds; then ~1 s)" if spec.warm_output else ""))
            ref_text = docs.reference_result(path, tmp)
        elif warm and spec.warm_output:
            say("warming the numba cache: one short run in a child process (compiles the core "
                "once per version and user, tens of seconds; then ~1 s)")
            warm_up(path, spec.warm_output)
        with zipfile.ZipFile(path) as z:
            model_description = z.read("modelDescription.xml")
        page = docs.index_html(
            model_description, readme=MODELS_DIR / model / "README.md",
            notes_html=spec.notes(**options) if spec.notes else "",
            build_summary=spec.summary(**options) if spec.summary else "",
            env=env, reference_name=ref_name if ref_text else None, reference_text=ref_text,
            status_shim=shimmed)
        added = {"documentation/index.html": page.encode()}
        if ref_text:
            added[f"documentation/{ref_name}"] = ref_text.encode()
        say(f"writing documentation/index.html{f' and documentation/{ref_name}' if ref_text else ''}")
        rewrite_fmu(path, added)
    say(f"done: {path}")
    return path


def rewrite_fmu(fmu_path, add: dict, rename: dict | None = None) -> None:
    """Rewrite the FMU (a zip file) with the entries ``add`` (name -> bytes or a file Path;
    replacing entries of that name) and the entries of ``rename`` (old name -> new name)."""
    rename = rename or {}
    fmu_path = Path(fmu_path)
    with tempfile.TemporaryDirectory() as tmp:
        rebuilt = Path(tmp) / "rebuilt.fmu"
        with zipfile.ZipFile(fmu_path) as src, \
                zipfile.ZipFile(rebuilt, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                if info.filename in add and info.filename not in rename:
                    continue
                data = src.read(info.filename)
                if info.filename in rename:
                    dst.writestr(rename[info.filename], data)
                else:
                    dst.writestr(info, data)
            for name, data in add.items():
                if isinstance(data, Path):
                    dst.write(data, name)
                else:
                    dst.writestr(name, data)
        shutil.move(str(rebuilt), str(fmu_path))


def add_status_shim(fmu_path, model_identifier: str = MODEL_IDENTIFIER) -> bool:
    """Compile the status shim and make it the FMU's Linux binary (pythonfmu's library is kept
    beside it as <id>_pythonfmu.so); False, with a message, where gcc is missing or the build
    is not on Linux (the shim is Linux-only; the FMU then keeps pythonfmu's library)."""
    import subprocess
    if not sys.platform.startswith("linux"):
        print(f"note: the status shim is Linux-only: on {sys.platform} the FMU keeps pythonfmu's "
              "library (refused input gives fmi2Fatal, and a host must provide Python)",
              file=sys.stderr)
        return False
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        print("warning: gcc not found: the FMU is built without its status shim, so refused "
              "input gives pythonfmu's fmi2Fatal instead of fmi2Error, and a host without Python "
              "must preload libpython itself", file=sys.stderr)
        return False
    binary = f"binaries/linux64/{model_identifier}.so"
    real = f"{model_identifier}_pythonfmu.so"
    with tempfile.TemporaryDirectory() as tmp:
        shim = Path(tmp) / "shim.so"
        cmd = [gcc, "-shared", "-fPIC", "-O2", "-pthread", "-fvisibility=hidden", "-o", str(shim),
               str(SHIM_SOURCE), "-ldl", f'-DREAL_LIBRARY="{real}"']
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"warning: compiling the status shim failed ({' '.join(cmd)}):\n{proc.stderr}"
                  "the FMU is built without it: refused input gives fmi2Fatal", file=sys.stderr)
            return False
        with zipfile.ZipFile(fmu_path) as src:
            if binary not in src.namelist():
                raise RuntimeError(f"{fmu_path} has no {binary} to put the status shim in front of")
        rewrite_fmu(fmu_path, {binary: shim}, rename={binary: f"binaries/linux64/{real}"})
    return True


def warm_up(fmu_path, output: str = "KE_mid_max") -> None:
    """Instantiate the FMU and run a few steps in a child process (fills the compile cache)."""
    import subprocess
    code = ("import fmpy, sys; fmpy.simulate_fmu(sys.argv[1], stop_time=1e-4, output_interval=1e-4, "
            "output=[sys.argv[2]])")
    subprocess.run([sys.executable, "-c", code, str(fmu_path), output], check=True)


# -- the harness's default FMUs -----------------------------------------------------------------
#: kind -> (file name in fmu_dir(), build options): "default" is what ``point --backend fmu``
#: and ``fmu_backend.AbsorberFMU()`` run (the README's build), "sweep" what the sweeps run
DEFAULT_FMUS = {"default": ("BistableAbsorber.fmu", {}),
                "sweep": ("BistableAbsorber_sweep.fmu", {"outputs": ()})}


def default_fmu_path(kind: str = "default") -> Path:
    """Where the default FMU of ``kind`` is: dist/ in a checkout, else the per-user cache."""
    if kind not in DEFAULT_FMUS:
        raise ValueError(f"default FMU kind {kind!r} is unknown: choose from {', '.join(DEFAULT_FMUS)}")
    return fmu_dir() / DEFAULT_FMUS[kind][0]


def owns_default_fmu(kind: str = "default") -> bool:
    """Whether the default FMU of ``kind`` is the harness's own, rebuilt when it is stale: the
    sweep FMU, and every default FMU of an installed package (in its cache).  A checkout's
    dist/BistableAbsorber.fmu is the one the README builds (`python build_fmu.py`, perhaps
    with options): a stale one is warned about (fmu_backend.warn_if_stale), not replaced."""
    return kind == "sweep" or checkout_root() is None


def ensure_default_fmu(kind: str = "default") -> Path:
    """The default FMU of ``kind`` (default_fmu_path), built there first if it is missing, or
    stale and the harness's own (owns_default_fmu), with a line on stderr saying so; written
    under a temporary name and renamed, so a parallel process never reads half an FMU."""
    path = default_fmu_path(kind)
    if path.exists() and not (owns_default_fmu(kind) and is_stale(path)):
        return path
    why = "missing" if not path.exists() else "built from older sources"
    what = "default FMU" if kind == "default" else f"default {kind} FMU"
    print(f"building {display_path(path)} ({why}): the harness's {what}, built once (the "
          "first build also compiles the core, up to a minute) ...", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.stem}.{os.getpid()}.partial.fmu")
    try:
        build(partial, **DEFAULT_FMUS[kind][1])
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    print(f"built {display_path(path)} in {time.perf_counter() - t0:.0f} s", file=sys.stderr,
          flush=True)
    return path


# -- the command line -----------------------------------------------------------------------------
def main(argv=None, prog: str | None = None) -> int:
    """The command line (``prog``: its name in the help; build_fmu.py passes its own)."""
    absorber = MODELS["BistableAbsorber"].options
    default_out = display_path(fmu_dir() / "NAME.fmu")
    ap = argparse.ArgumentParser(prog=prog or "python -m harness.fmubuild",
                                 description=__doc__.split("\nWhere things are")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=DEFAULT_MODEL, metavar="NAME",
                    help=f"the model folder fmu_src/models/NAME/ to build: "
                         f"{', '.join(available_models())} (default {DEFAULT_MODEL})")
    ap.add_argument("--out", metavar="PATH",
                    help=f"the FMU file to write, ending in .fmu (default {default_out}, e.g. "
                         f"{default_out.replace('NAME', DEFAULT_MODEL)})")
    ap.add_argument("--no-warm", action="store_true",
                    help="with --no-reference: skip the warm-up run (models with compiled code: "
                         "BistableAbsorber) that fills numba's compilation cache, so that the "
                         "first simulation does not compile (default: warm up; the reference run "
                         "warms it too)")
    ap.add_argument("--no-reference", action="store_true",
                    help="do not run the default experiment for the reference result "
                         "documentation/NAME_ref.csv (default: run it, through fmpy in a child "
                         "process)")
    ap.add_argument("--no-status-shim", action="store_true",
                    help="leave pythonfmu's library alone: refused input then gives fmi2Fatal "
                         "instead of fmi2Error, and a host without Python must preload libpython "
                         "and set PYTHONHOME/PYTHONPATH itself (default: compile the shim with gcc "
                         "on Linux; without gcc the FMU is built without it, with a warning)")
    ap.add_argument("--quiet", action="store_true",
                    help="no progress messages (default: progress on stderr, the FMU's path on stdout)")
    group = ap.add_argument_group("BistableAbsorber options (the absorber's scene, fixed at build time)")
    group.add_argument("--n-layers", type=int, metavar="N",
                       help=f"number of layers N, an integer >= 2 (default {absorber['n_layers']})")
    group.add_argument("--outputs", metavar="LIST",
                       help="per-layer outputs, comma-separated from ke (KE[n]), strain (strain[n]), "
                            "ke_max (KE_max[n]), or none (default "
                            f"{','.join(absorber['outputs'])})")
    group.add_argument("--force-input", action="store_true", default=None,
                       help="add the coupling port: input F_ext [N], an external force on the "
                            "impactor read every communication step (default: no port)")
    group.add_argument("--drive-input", action="store_true", default=None,
                       help="add the kinematic coupling port: inputs y_drive, v_drive, a_drive "
                            "(a driving body's motion, extrapolated over each step), parameters "
                            "k_drive, c_drive, outputs F_drive, dF_drive; and F_ext (default: no "
                            "port; docs/cosim.md)")
    group = ap.add_argument_group("DropCarriage options")
    group.add_argument("--port", choices=CARRIAGE_PORTS, default=None,
                       help="force (default: output F_striker, inputs y_striker, v_striker) or "
                            "kinematic (inputs F_drive, dF_drive; outputs y_carriage, v_carriage, "
                            "a_carriage: the partner of the absorber's --drive-input)")
    args = ap.parse_args(argv)
    given = {"n_layers": args.n_layers,
             "outputs": None if args.outputs is None else parse_outputs(args.outputs),
             "force_input": args.force_input, "drive_input": args.drive_input,
             "port": args.port}
    options = {k: v for k, v in given.items() if v is not None}
    try:
        spec = model_build(args.model)
        wrong = [f"--{k.replace('_', '-')}" for k in options if k not in spec.options]
        if wrong:
            raise ValueError(f"{', '.join(wrong)} {'does' if len(wrong) == 1 else 'do'} not apply "
                             f"to {args.model}")
        path = build(args.out, args.model, warm=not args.no_warm,
                     status_shim=not args.no_status_shim, reference=not args.no_reference,
                     verbose=not args.quiet, **options)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
