"""The self-contained build (``build_fmu.py --self-contained``): an FMU that carries the Python
it runs on, so that a machine with no Python at all runs it.

What goes into ``resources/runtime/`` (``RUNTIME``), laid out as a Python installation so that
CPython, started with ``runtime/bin/python3.X`` as its program name, finds its prefix, standard
library and site-packages by itself:

* ``bin/python3.X`` and ``lib/libpython3.X.so.1.0`` (stripped): the building interpreter's;
* ``lib/python3.X/``: its standard library without what an FMU never imports (``STDLIB_LEFT_OUT``:
  tests, IDLE, Tk, ...), and ``lib-dynload/`` without the extension modules whose libraries a
  target may lack (``DYNLOAD_LEFT_OUT``: ssl, readline, sqlite, ...; hashlib and the rest fall
  back to CPython's built-in modules);
* ``lib/python3.X/site-packages/``: the distributions the model imports (its ``requires``,
  e.g. numpy and numba) and theirs (llvmlite), without their tests;
* ``lib/*.so*``: the few shared libraries beyond glibc and libstdc++ that those need (libffi for
  ctypes, zlib for LLVM, ...), which the status shim loads before libpython (``preload``).

Every .py file gets an unchecked-hash .pyc beside it (PEP 552): valid wherever the FMU is
unpacked, whatever the files' times, so nothing is compiled at the first import.  The compiled
core is numba's cache of the model's bundled package, compiled for x86-64-v3 (AVX2) and for a
generic x86-64 CPU (``NUMBA_CPUS``; the shim picks the best the machine has) by the numba this
runtime bundles, in one run of the FMU's whole
lifecycle at build time (``fill_compile_cache``) and shipped in ``resources/<package>/__pycache__/``: numba keys it by the
sources' content and the CPU name, so it loads on any x86-64 machine and nothing is compiled
there (fmu_base.load_package).

``python_env.json`` of such an FMU describes the runtime with paths relative to resources/
(``runtime_record``); the shim resolves them against the extraction (start_python.c).
"""
from __future__ import annotations

import compileall
import importlib.metadata
import json
import os
import py_compile
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path

#: the runtime's folder in the FMU's resources/
RUNTIME = "runtime"
#: what this build marks in python_env.json (the shim and fmu_base read it)
RECORD_KIND = "self-contained"
#: the CPUs the shipped compiled core is compiled for, best first, each with the flags of
#: /proc/cpuinfo it needs (the x86-64 micro-architecture levels); the status shim picks the
#: first one the machine has. The last, numba's generic x86-64 (SSE2), runs on any. Measured:
#: in the C host a step of the generic code costs 1.2-1.45x this CPU's, of x86-64-v3's (AVX2)
#: 1.02-1.07x (bench --comm-step --self-contained; docs/fmu.md)
NUMBA_CPUS = (("x86-64-v3", ("avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe",
                             "xsave", "cx16", "lahf_lm", "popcnt", "sse4_1", "sse4_2", "ssse3")),
              ("generic", ()))
#: standard-library folders and modules an FMU never imports (tests, GUIs, installers, the
#: build configuration with its static library)
STDLIB_LEFT_OUT = ("test", "idlelib", "tkinter", "turtledemo", "ensurepip", "lib2to3",
                   "pydoc_data", "site-packages", "__pycache__", "turtle.py")
#: extension modules left out: test modules, and those needing libraries outside glibc that a
#: target may lack and nothing of an FMU uses (hashlib falls back to CPython's own _sha256 ...)
DYNLOAD_LEFT_OUT = ("_tkinter", "_test", "xx", "_ctypes_test", "readline", "_curses", "_dbm",
                    "_gdbm", "_sqlite3", "_ssl", "_hashlib", "nis", "_crypt")
#: libraries every target has (glibc, the C++ runtime a C++ host links): not bundled
SYSTEM_LIBRARIES = ("linux-vdso.so", "libc.so", "libm.so", "libpthread.so", "libdl.so",
                    "librt.so", "libutil.so", "ld-linux", "libgcc_s.so", "libstdc++.so")


def base_interpreter() -> Path:
    """The building interpreter's base executable (a virtual environment's base Python)."""
    version = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    for path in (Path(sys.base_prefix) / "bin" / version, Path(getattr(sys, "_base_executable", ""))):
        if path.is_file():
            return path.resolve()
    raise RuntimeError(f"the building interpreter's base executable {version} is not in "
                       f"{sys.base_prefix}/bin: a self-contained FMU needs it")


def distributions(requires) -> list[importlib.metadata.Distribution]:
    """The installed distributions of ``requires`` and of what they require (no extras)."""
    seen, order, todo = set(), [], list(requires)
    while todo:
        name = re.sub(r"[-_.]+", "-", todo.pop(0)).lower()
        if name in seen:
            continue
        seen.add(name)
        dist = importlib.metadata.distribution(name)
        order.append(dist)
        for req in dist.requires or []:
            if "extra ==" in req or "extra==" in req:
                continue
            todo.append(re.match(r"[A-Za-z0-9_.-]+", req).group(0))
    return order


def _top_level(dist) -> list[Path]:
    """The top-level files and folders of ``dist`` in site-packages (numpy, numpy.libs, its
    .dist-info, ...)."""
    root = Path(dist.locate_file(""))
    tops = {Path(f).parts[0] for f in dist.files or [] if not str(f).startswith("..")}
    return sorted(root / t for t in tops if (root / t).exists() and t != "__pycache__")


def _ignore_tests(folder, names):
    return [n for n in names if n in ("tests", "__pycache__") or n.endswith(".pyc")]


def _needed(path: Path) -> list[tuple[str, Path]]:
    """The shared libraries ``path`` needs that a target may lack, (soname, file) (ldd;
    SYSTEM_LIBRARIES excluded)."""
    proc = subprocess.run(["ldd", str(path)], capture_output=True, text=True)
    found = []
    for line in proc.stdout.splitlines():
        m = re.match(r"\s*(\S+) => (/\S+)", line)
        if m and not m.group(1).startswith(SYSTEM_LIBRARIES):
            found.append((m.group(1), Path(m.group(2))))
    return found


def _strip(path: Path) -> None:
    strip = shutil.which("strip")
    if strip:
        subprocess.run([strip, "--strip-unneeded", str(path)], capture_output=True)


def write_runtime(dest: Path, requires, say=lambda msg: None) -> dict:
    """Write the runtime (see the module) into ``dest`` (resources/runtime/) and return what
    the record and the documentation say of it: the files to preload, the bundled software
    and the left-out modules."""
    abi = f"{sys.version_info[0]}.{sys.version_info[1]}"
    lib = dest / "lib"
    stdlib_dest = lib / f"python{abi}"
    site = stdlib_dest / "site-packages"
    (dest / "bin").mkdir(parents=True)
    lib.mkdir()
    shutil.copy2(base_interpreter(), dest / "bin" / f"python{abi}")
    env_probe = _python_env_module()
    libpython = Path(env_probe.find_libpython())
    shutil.copy2(libpython, lib / libpython.name)
    _strip(lib / libpython.name)
    say(f"bundling CPython {sys.version.split()[0]} ({libpython.name}, its standard library)")
    stdlib = Path(sysconfig.get_path("stdlib"))
    left_out_dirs = (*STDLIB_LEFT_OUT, Path(sysconfig.get_config_var("LIBPL") or "x").name)
    shutil.copytree(stdlib, stdlib_dest, symlinks=False, ignore=lambda d, names: [
        n for n in names if (Path(d) == stdlib and n in left_out_dirs)
        or n in ("__pycache__",) or n.endswith(".pyc")])
    dynload = stdlib_dest / "lib-dynload"
    left_out = []
    for so in sorted(dynload.glob("*.so")):
        if so.name.startswith(DYNLOAD_LEFT_OUT):
            so.unlink()
            left_out.append(so.name.split(".")[0])
    site.mkdir(exist_ok=True)
    bundled = [{"name": "CPython", "version": sys.version.split()[0],
                "license": "PSF-2.0", "license_file": str(stdlib / "LICENSE.txt")}]
    for dist in distributions(requires):
        say(f"bundling {dist.metadata['Name']} {dist.version}")
        for top in _top_level(dist):
            if top.is_dir():
                shutil.copytree(top, site / top.name, ignore=_ignore_tests)
            else:
                shutil.copy2(top, site / top.name)
        bundled.append({"name": dist.metadata["Name"], "version": dist.version,
                        "license": _license_name(dist), "license_files": _license_files(dist)})
    big = site / "llvmlite" / "binding" / "libllvmlite.so"
    if big.exists():
        _strip(big)
    preload, libraries = [], {}
    for so in [*dynload.glob("*.so"), *site.rglob("*.so")]:
        for soname, dep in _needed(so):
            if dep.parent.name.endswith(".libs"):
                continue  # a wheel's own vendored library, found through its rpath
            libraries.setdefault(soname, dep)
    for name, path in sorted(libraries.items()):
        shutil.copy2(path, lib / name)
        preload.append(f"{RUNTIME}/lib/{name}")
        bundled.append({"name": name, "version": _debian_version(path), "license":
                        "see its copyright file", "license_file": _debian_copyright(path)})
    say("compiling every .py to an unchecked-hash .pyc (valid wherever the FMU is unpacked)")
    compileall.compile_dir(str(stdlib_dest), quiet=2, workers=os.cpu_count() or 1,
                           invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
    return {"preload": preload, "bundled": bundled, "left_out_modules": left_out, "abi": abi}


def _python_env_module():
    """fmu_src/status_shim/python_env.py (find_libpython), loaded by path."""
    import importlib.util

    from .paths import ENV_PROBE
    spec = importlib.util.spec_from_file_location("_bistable_absorber_python_env", ENV_PROBE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _license_name(dist) -> str:
    meta = dist.metadata
    return (meta.get("License-Expression") or
            next((c.split("::")[-1].strip() for c in meta.get_all("Classifier") or []
                  if c.startswith("License ::")), None) or
            (meta.get("License") or "").split("\n")[0][:80] or "see its license file")


def _license_files(dist) -> list[str]:
    return [str(dist.locate_file(f)) for f in dist.files or []
            if re.search(r"(LICEN[CS]E|COPYING|NOTICE)", Path(f).name, re.I)
            and Path(dist.locate_file(f)).is_file()]


def _debian_package(path: Path) -> str | None:
    dpkg = shutil.which("dpkg")
    if not dpkg:
        return None
    proc = subprocess.run([dpkg, "-S", str(path.resolve())], capture_output=True, text=True)
    if proc.returncode != 0:
        proc = subprocess.run([dpkg, "-S", str(path)], capture_output=True, text=True)
    return proc.stdout.split(":")[0].strip() or None if proc.returncode == 0 else None


def _debian_version(path: Path) -> str:
    package = _debian_package(path)
    if not package:
        return "unknown"
    proc = subprocess.run(["dpkg-query", "-W", "-f=${Version}", package], capture_output=True,
                          text=True)
    return f"{package} {proc.stdout.strip()}" if proc.returncode == 0 else package


def _debian_copyright(path: Path) -> str | None:
    package = _debian_package(path)
    if package:
        f = Path("/usr/share/doc") / package.split(":")[0] / "copyright"
        if f.is_file():
            return str(f)
    return None


def runtime_record(requires, abi: str, preload) -> dict:
    """python_env.json of a self-contained FMU: the runtime, its paths relative to resources/
    (the shim resolves them), what it must not read (another Python, the user's site-packages)."""
    return {
        "format": "bistable-absorber python_env 1",
        "kind": RECORD_KIND,
        "runtime": RUNTIME,
        "python_version": ".".join(map(str, sys.version_info[:3])),
        "abi": abi,
        "implementation": sys.implementation.name,
        "executable": f"{RUNTIME}/bin/python{abi}",
        "libpython": f"{RUNTIME}/lib/{Path(_python_env_module().find_libpython()).name}",
        "stdlib": f"{RUNTIME}/lib/python{abi}",
        "site_packages": [f"{RUNTIME}/lib/python{abi}/site-packages"],
        "sys_path": [],
        "preload": list(preload),
        "requires": list(requires),
        "numba_cpus": [[name, list(flags)] for name, flags in NUMBA_CPUS],
        "recorded_by": "build_fmu.py --self-contained",
    }


# -- what a target needs ------------------------------------------------------------------------
def minimum_versions(root: Path) -> dict:
    """The newest GLIBC_, GLIBCXX_ and CXXABI_ symbol versions any ELF file under ``root``
    needs (objdump -T): the oldest glibc and libstdc++ it runs with."""
    objdump = shutil.which("objdump")
    newest: dict = {}
    if not objdump:
        return newest
    files = [p for p in root.rglob("*") if p.is_file() and (".so" in p.name or p.parent.name == "bin")]
    for chunk in range(0, len(files), 200):
        proc = subprocess.run([objdump, "-T", *map(str, files[chunk:chunk + 200])],
                              capture_output=True, text=True)
        for kind, version in re.findall(r"\((GLIBC|GLIBCXX|CXXABI)_([0-9.]+)\)", proc.stdout):
            key = tuple(int(x) for x in version.split("."))
            if key > newest.get(kind, ()):
                newest[kind] = key
    return {k: ".".join(map(str, v)) for k, v in newest.items()}


def numpy_cpu_baseline() -> list[str]:
    """The CPU features numpy's build assumes (its baseline: the oldest CPU it runs on)."""
    try:
        from numpy._core._multiarray_umath import __cpu_baseline__
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_baseline__
    return list(__cpu_baseline__)


# -- the compiled core ----------------------------------------------------------------------------
#: the whole lifecycle of an FMU through fmpy (argv: FMU, output name, stop time, FMI version):
#: steps, reading the output, get/set and serialised state, reset and a second run -- every
#: code path of the core a host reaches, so that each one's compiled code is in the cache
_LIFECYCLE = r"""
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
fmu, output, stop, version = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
md = read_model_description(fmu)
vr = [v.valueReference for v in md.modelVariables if v.name == output]
slave = (FMU2Slave if version == 2 else FMU3Slave)(
    guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier=md.coSimulation.modelIdentifier,
    instanceName="compile")
get = slave.getReal if version == 2 else slave.getFloat64
slave.instantiate()
for run in range(2):
    if version == 2:
        slave.setupExperiment(startTime=0.0, stopTime=stop)
        slave.enterInitializationMode()
    else:
        slave.enterInitializationMode(startTime=0.0, stopTime=stop)
    slave.exitInitializationMode()
    for k in range(20):
        t, t_next = stop * k / 20, stop * (k + 1) / 20
        slave.doStep(t, t_next - t)
        get(vr)
        if k == 9:
            state = slave.getFMUState()
            data = slave.serializeFMUState(state)
            slave.setFMUState(state)
            slave.setFMUState(slave.deserializeFMUState(data))
            slave.freeFMUState(state)
    if run == 0:
        slave.reset()
slave.terminate()
slave.freeInstance()
"""


def fill_compile_cache(fmu_path: Path, package: str, fmi_version: int, output: str,
                       stop_time: float, cache: Path) -> Path:
    """Run the FMU's whole lifecycle (``_LIFECYCLE``) through fmpy in a child process of this
    interpreter -- the very numba and llvmlite the runtime bundles -- once for each of
    NUMBA_CPUS, numba targeting that CPU, with the per-user cache in ``cache``: the core
    compiles there for each (numba's index holds them side by side).
    Returns the folder of the compiled core's cache (``<cache>/<tag>/<package>/__pycache__``).
    (The shipped cache serves the FMU's own runtime because numba keys it by the sources'
    content, numba's version and the CPU name only; tests/harness/fmu/test_self_contained.py
    shows its first step loads it in under a second, where a compile takes tens.)"""
    for cpu, _ in NUMBA_CPUS:
        env = {**os.environ, "BISTABLE_ABSORBER_CACHE": str(cache), "NUMBA_CPU_NAME": cpu,
               "NUMBA_CPU_FEATURES": ""}
        env.pop("NUMBA_CACHE_DIR", None)
        subprocess.run([sys.executable, "-c", _LIFECYCLE, str(fmu_path), output,
                        repr(stop_time), str(fmi_version)], check=True, env=env)
    found = sorted(cache.glob(f"*/{package}/__pycache__"))
    if len(found) != 1 or not any(found[0].glob("*.nbc")):
        raise RuntimeError(f"the run of {fmu_path} left no compiled core in {cache} (found "
                           f"{found})")
    return found[0]


def store_zip(folder: Path, out: Path) -> None:
    """The folder's files as the deflated zip ``out`` (an FMU), read a MiB at a time."""
    method = zipfile.ZIP_DEFLATED
    with zipfile.ZipFile(out, "w", method) as z:
        for f in sorted(folder.rglob("*")):
            if f.is_file() and not f.is_symlink():
                info = zipfile.ZipInfo.from_file(f, f.relative_to(folder).as_posix())
                info.compress_type = method
                with open(f, "rb") as src, z.open(info, "w") as dst:
                    shutil.copyfileobj(src, dst, 1 << 20)


def make_self_contained(fmu_path: Path, package: str, requires, fmi_version: int, say,
                        documentation) -> dict:
    """Turn the built FMU ``fmu_path`` into a self-contained one, in place: the runtime and
    its record (python_env.json), the core compiled for NUMBA_CPUS, the modelDescription's
    needsExecutionTool false, and the documentation files ``documentation(info, record,
    model_description)`` returns (name -> bytes).  Returns ``info``: what the documentation
    says of the runtime (bundled software, minimum glibc and CPU, sizes)."""
    with tempfile.TemporaryDirectory(prefix="self_contained_") as tmp:
        tmp = Path(tmp)
        tree = tmp / "fmu"
        with zipfile.ZipFile(fmu_path) as z:
            z.extractall(tree)
        info = write_runtime(tree / "resources" / RUNTIME, requires, say)
        for name in ("pythonfmu", "pythonfmu3")[:fmi_version - 1]:  # bundled in resources/
            dist = importlib.metadata.distribution(name)
            info["bundled"].append({"name": name, "version": dist.version,
                                    "license": _license_name(dist),
                                    "license_files": _license_files(dist)})
        record = runtime_record(requires, info["abi"], info["preload"])
        (tree / "resources" / "python_env.json").write_text(
            json.dumps(record, indent=1, ensure_ascii=False) + "\n")
        md = tree / "modelDescription.xml"
        text = md.read_text(encoding="utf-8")
        text = text.replace('needsExecutionTool="true"', 'needsExecutionTool="false"')
        md.write_text(text, encoding="utf-8")
        stop = _default_stop_time(text)
        output = re.search(r'name="([^"]+)"[^>]*causality="output"', text).group(1)
        say(f"compiling the core for {' and '.join(c for c, _ in NUMBA_CPUS)} x86-64 CPUs: the "
            f"FMU's whole lifecycle through fmpy in a child process each, to t = {stop} s with "
            "saved states and reset (tens of seconds each)")
        # the FMU as built (the runtime is not needed where fmpy's Python runs it)
        compiled = fill_compile_cache(fmu_path, package, fmi_version, output, stop,
                                      tmp / "cache")
        dest = tree / "resources" / package / "__pycache__"
        dest.mkdir(parents=True, exist_ok=True)
        for f in compiled.iterdir():
            if f.suffix in (".nbi", ".nbc") or f.name == "numba_sources.sha256":
                shutil.copy2(f, dest / f.name)
        info["compiled_core_files"] = len(list(dest.glob("*.nbc")))
        info["minimum"] = minimum_versions(tree / "resources" / RUNTIME)
        info["numpy_cpu_baseline"] = numpy_cpu_baseline()
        info["numba_cpus"] = [c for c, _ in NUMBA_CPUS]
        info["unpacked_bytes"] = sum(f.stat().st_size for f in tree.rglob("*") if f.is_file())
        for name, data in documentation(info, record, md.read_bytes()).items():
            (tree / name).parent.mkdir(parents=True, exist_ok=True)
            (tree / name).write_bytes(data)
        say("writing the self-contained FMU (deflated)")
        store_zip(tree, fmu_path)
    info["fmu_bytes"] = fmu_path.stat().st_size
    say(f"{fmu_path.name}: {info['fmu_bytes'] / 1e6:.1f} MB "
        f"({info['unpacked_bytes'] / 1e6:.0f} MB unpacked)")
    return info


def _default_stop_time(model_description: str) -> float:
    m = re.search(r'<DefaultExperiment[^>]*stopTime="([^"]+)"', model_description)
    return float(m.group(1)) if m else 1.0
