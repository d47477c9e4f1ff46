"""The FMU build itself (harness/fmu/build.py's third job): ``build`` stages a model folder
with the shared pieces and its bundle, has pythonfmu build the FMU, puts the status shim in
front of pythonfmu's library (``add_status_shim``), runs the reference experiment (or a
warm-up, ``warm_up``) and writes the documentation into the FMU (``rewrite_fmu``).

Each step is one function, called by ``build`` in this order: ``_checked_options``,
``_write_resources``, ``_pythonfmu_build``, ``add_status_shim``, ``_reference_run``,
``_write_documentation``.
"""
from __future__ import annotations

import contextlib
import importlib
import importlib.metadata
import json
import shutil
import sys
import tempfile
import time
import zipfile
from pathlib import Path

from .models import (
    DEFAULT_MODEL,
    SHARED,
    SHARED_FMI3,
    SOURCE_DIGEST,
    ModelBuild,
    _docs,
    model_build,
    model_modules,
    slave_file,
    source_digest,
    source_files,
)
from .paths import ENV_PROBE, MODELS_DIR, SHIM3_SOURCE, SHIM_SOURCE, display_path, fmu_dir

ENV_RECORD = "python_env.json"
MODEL_IDENTIFIER = DEFAULT_MODEL  # the default of add_status_shim (callers pass their own)
#: the FMI model options of every FMU (what SlaveBase implements)
FMI_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True,
               "canHandleVariableCommunicationStepSize": True, "needsExecutionTool": True}


def build(out: str | Path | None = None, model: str = DEFAULT_MODEL, *, warm: bool = True,
          status_shim: bool = True, reference: bool = True, verbose: bool = False,
          fmi_version: int = 2, self_contained: bool = False, **options) -> Path:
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
    ``verbose``: progress messages on stderr.  ``fmi_version``: 2 (pythonfmu 0.7) or 3 (an
    FMI 3.0 Co-Simulation FMU through pythonfmu3, of a model with an FMI 3.0 slave: the
    same model, its per-layer outputs as arrays; fmu_src/fmu3_base.py).  ``self_contained``:
    the FMU carries the Python it runs on (CPython, the model's packages, its core compiled
    for a generic x86-64 CPU: harness/fmu/runtime.py), so that a machine without Python runs
    it; needs gcc (the status shim, and the C host that compiles the core)."""
    slave_file(model, fmi_version)  # ValueError for a version the model is not built for
    spec, options = _checked_options(model, options)
    out = Path(fmu_dir() / f"{model}.fmu" if out is None else out)
    if out.suffix != ".fmu":
        raise ValueError(f"out = {str(out)!r} is invalid: the FMU's path must end in .fmu")
    say = _progress(verbose)
    say(f"building {model}{f' ({spec.summary(**options)})' if spec.summary else ''}, FMI "
        f"{fmi_version}.0 -> {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        env, resources = _write_resources(model, spec, options, Path(tmp), say)
        path = _pythonfmu_build(model, spec, out, Path(tmp), resources, say, fmi_version)
        shimmed = False
        if status_shim:
            say(f"compiling the status shim ({display_path(_SHIMS[fmi_version][0])}, gcc) as "
                f"{_SHIMS[fmi_version][1]}/{model}.so")
            shimmed = add_status_shim(path, model, fmi_version)
        ref_text = _reference_run(path, model, spec, Path(tmp), reference, warm, say)
        if self_contained:
            if not shimmed:
                raise ValueError("a self-contained FMU needs its status shim (gcc, Linux): "
                                 "drop --no-status-shim, or build without --self-contained")
            _self_contained(path, model, spec, options, ref_text, fmi_version, say)
        else:
            _write_documentation(path, model, spec, options, env, ref_text, shimmed, say)
    say(f"done: {path}")
    return path


def _checked_options(model: str, options: dict) -> tuple[ModelBuild, dict]:
    """The build description of ``model`` and its options, defaults filled in and checked
    (ValueError naming an option the model does not have, or a bad value)."""
    spec = model_build(model)
    unknown = set(options) - set(spec.options)
    if unknown:
        raise ValueError(f"option(s) {sorted(unknown)} do not apply to {model} (its options: "
                         f"{', '.join(spec.options) or 'none'})")
    options = {**spec.options, **options}
    if spec.check:
        options = spec.check(**options)
    return spec, options


def _progress(verbose: bool):
    """say(msg): a progress line on stderr with the seconds since the build started (nothing
    unless ``verbose``)."""
    t0 = time.perf_counter()

    def say(msg):
        if verbose:
            print(f"[{time.perf_counter() - t0:5.1f} s] {msg}", file=sys.stderr, flush=True)
    return say


def _write_resources(model: str, spec: ModelBuild, options: dict, tmp: Path, say):
    """The build's record of this Python and the model's build-time settings, written into
    ``tmp`` for the FMU's resources/: (the Python record, the files: the model's resources,
    python_env.json, source_digest.txt and the environment probe)."""
    say(f"recording this Python ({sys.executable}) and where it finds "
        f"{', '.join(spec.requires)}: resources/{ENV_RECORD}")
    env = _docs().python_env_record(spec.requires)
    resources = dict(spec.resources(**options) if spec.resources else {})
    resources[ENV_RECORD] = json.dumps(env, indent=1, ensure_ascii=False) + "\n"
    resources[SOURCE_DIGEST] = source_digest(model) + "\n"
    files = []
    for name, text in resources.items():
        (tmp / name).write_text(text)
        files.append(tmp / name)
    return env, files + [ENV_PROBE]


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


def installed_package(name: str) -> Path:
    """The folder of the installed distribution ``name`` (pythonfmu, pythonfmu3), whichever
    copy of it this process imported: an FMU hosted here (fmpy loads its library into this
    interpreter) imports the copy bundled in its resources/, which has no binaries."""
    return Path(importlib.metadata.distribution(name).locate_file(name))


@contextlib.contextmanager
def _installed_builder(name: str):
    """The builder module of the installed ``name``, its folder (HERE: where it finds its
    Python files and binaries) the installed one while the build runs. Without this, a build
    after an FMU was hosted in this process wrote an FMU without binaries."""
    builder = importlib.import_module(f"{name}.builder")
    here = builder.HERE
    builder.HERE = installed_package(name)
    try:
        yield builder
    finally:
        builder.HERE = here


def _pythonfmu_build(model: str, spec: ModelBuild, out: Path, tmp: Path, extra: list,
                     say, fmi_version: int = 2) -> Path:
    """pythonfmu's FMU of the staged slave, with its folder's other modules, the shared pieces,
    the bundle and ``extra`` (the resources written by _write_resources) beside it in
    resources/.  FMI 3.0: pythonfmu3's, the FMI 2.0 slave and pythonfmu 0.7's Python files
    bundled too (its model; fmu_src/fmu3_base.py)."""
    if fmi_version == 3:
        return _pythonfmu3_build(model, spec, out, tmp, extra, say)
    staged = tmp / "src"
    slave = _stage(model, staged)
    bundled = [slave.parent / name for name in model_modules(model)]
    bundled += [staged / name for name in (*SHARED, *spec.bundle)]
    say(f"writing sources: {model}.py with {', '.join(p.name for p in bundled + extra)}; "
        "pythonfmu instantiates the slave for modelDescription.xml")
    sys_path = list(sys.path)
    try:
        with _installed_builder("pythonfmu") as builder:
            return Path(builder.FmuBuilder.build_FMU(slave, dest=out,
                                                     project_files=bundled + extra,
                                                     **FMI_OPTIONS))
    finally:
        sys.path[:] = sys_path  # pythonfmu leaves the (temporary) slave folder on it


def _pythonfmu3_build(model: str, spec: ModelBuild, out: Path, tmp: Path, extra: list,
                      say) -> Path:
    """The FMI 3.0 FMU (see _pythonfmu_build): pythonfmu3 writes <model>.fmu into a folder."""
    staged = tmp / "src"
    slave = _stage(model, staged).parent / slave_file(model, 3)
    package = tmp / "pythonfmu"  # its Python files, as pythonfmu bundles itself
    package.mkdir()
    for f in installed_package("pythonfmu").glob("*.py"):
        shutil.copy2(f, package)
    bundled = [slave.parent / name for name in model_modules(model, 3)]
    bundled += [staged / name for name in (*SHARED, *SHARED_FMI3, *spec.bundle)]
    say(f"writing sources: {slave.name} with {', '.join(p.name for p in bundled + extra)} and "
        "pythonfmu's Python files; pythonfmu3 instantiates the slave for modelDescription.xml")
    sys_path = list(sys.path)
    try:
        with _installed_builder("pythonfmu3") as builder:
            built = Path(builder.FmuBuilder.build_FMU(slave, dest=tmp / "fmu3",
                                                      project_files=[*bundled, *extra, package]))
    finally:
        sys.path[:] = sys_path
    shutil.move(str(built), str(out))
    return out


def _reference_run(path: Path, model: str, spec: ModelBuild, tmp: Path, reference: bool,
                   warm: bool, say) -> str | None:
    """The reference result's text (the default experiment through fmpy in a child process),
    or None without ``reference``; then, with ``warm``, the warm-up run of a model with
    compiled code (both fill numba's cache)."""
    if reference:
        say("running the default experiment through fmpy in a child process for "
            f"documentation/{model}_ref.csv" + (
                " (also warming the numba cache: compiles the core once per version and "
                "user, tens of seconds; then ~1 s)" if spec.warm_output else ""))
        return _docs().reference_result(path, str(tmp))
    if warm and spec.warm_output:
        say("warming the numba cache: one short run in a child process (compiles the core "
            "once per version and user, tens of seconds; then ~1 s)")
        warm_up(path, spec.warm_output)
    return None


def _write_documentation(path: Path, model: str, spec: ModelBuild, options: dict, env: dict,
                         ref_text: str | None, shimmed: bool, say) -> None:
    """documentation/index.html (from the built modelDescription) and the reference result
    documentation/<model>_ref.csv, written into the FMU."""
    with zipfile.ZipFile(path) as z:
        model_description = z.read("modelDescription.xml")
    added = _documentation(model_description, model, spec, options, env, ref_text, shimmed,
                           fmu_path=path)
    say(f"writing {', '.join(added)}")
    rewrite_fmu(path, added)


def _documentation(model_description: bytes, model: str, spec: ModelBuild, options: dict,
                   env: dict, ref_text: str | None, shimmed: bool, runtime: dict | None = None,
                   fmu_path: Path | None = None) -> dict:
    """The FMU's documentation/ files by name: index.html, the reference result
    <model>_ref.csv and its curves (run again from ``fmu_path`` at finer intervals); with
    ``runtime`` (a self-contained build's) runtime.html and the bundled software's
    licenses."""
    ref_name = f"{model}_ref.csv"
    docs = _docs()
    with tempfile.TemporaryDirectory() as tmp:
        files = docs.pictures(model_description, ref_text, model == DEFAULT_MODEL, fmu_path, tmp)
    page = docs.index_html(
        model_description, readme=MODELS_DIR / model / "README.md",
        notes_html=spec.notes(**options) if spec.notes else "",
        build_summary=spec.summary(**options) if spec.summary else "",
        env=env, reference_name=ref_name if ref_text else None, reference_text=ref_text,
        status_shim=shimmed, pictures=sorted(files), runtime=runtime)
    files["documentation/index.html"] = page.encode()
    if ref_text:
        files[f"documentation/{ref_name}"] = ref_text.encode()
    if runtime:
        files.update(docs.runtime_documentation(runtime))
    return files


def _self_contained(path: Path, model: str, spec: ModelBuild, options: dict,
                    ref_text: str | None, fmi_version: int, say) -> None:
    """Make the built FMU self-contained (harness/fmu/runtime.py) and write its
    documentation, the bundled software's included."""
    from . import runtime

    if not spec.bundle:
        raise ValueError(f"{model} bundles no compiled package: it needs no self-contained build")

    def documentation(info, record, model_description):
        return _documentation(model_description, model, spec, options, record, ref_text, True,
                              runtime=info, fmu_path=path)
    runtime.make_self_contained(path, spec.bundle[0], spec.requires, fmi_version, say,
                                documentation)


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


#: FMI version -> (the status shim's source, the Linux binaries' folder, the suffix of the
#: pythonfmu library the shim forwards to)
_SHIMS = {2: (SHIM_SOURCE, "binaries/linux64", "_pythonfmu"),
          3: (SHIM3_SOURCE, "binaries/x86_64-linux", "_pythonfmu3")}


def add_status_shim(fmu_path, model_identifier: str = MODEL_IDENTIFIER,
                    fmi_version: int = 2) -> bool:
    """Compile the status shim and make it the FMU's Linux binary (pythonfmu's library is kept
    beside it as <id>_pythonfmu.so, pythonfmu3's as <id>_pythonfmu3.so); False, with a
    message, where gcc is missing or the build is not on Linux (the shim is Linux-only; the
    FMU then keeps pythonfmu's library)."""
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
    source, folder, suffix = _SHIMS[fmi_version]
    binary = f"{folder}/{model_identifier}.so"
    real = f"{model_identifier}{suffix}.so"
    with tempfile.TemporaryDirectory() as tmp:
        shim = Path(tmp) / "shim.so"
        cmd = [gcc, "-shared", "-fPIC", "-O2", "-pthread", "-fvisibility=hidden", "-o", str(shim),
               str(source), "-ldl", f'-DREAL_LIBRARY="{real}"']
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"warning: compiling the status shim failed ({' '.join(cmd)}):\n{proc.stderr}"
                  "the FMU is built without it: refused input gives fmi2Fatal", file=sys.stderr)
            return False
        with zipfile.ZipFile(fmu_path) as src:
            if binary not in src.namelist():
                raise RuntimeError(f"{fmu_path} has no {binary} to put the status shim in front of")
        rewrite_fmu(fmu_path, {binary: shim}, rename={binary: f"{folder}/{real}"})
    return True


def warm_up(fmu_path, output: str = "KE_mid_max") -> None:
    """Instantiate the FMU and run a few steps in a child process (fills the compile cache)."""
    import subprocess
    code = ("import fmpy, sys; fmpy.simulate_fmu(sys.argv[1], stop_time=1e-4, output_interval=1e-4, "
            "output=[sys.argv[2]])")
    subprocess.run([sys.executable, "-c", code, str(fmu_path), output], check=True)
