"""Describe a Python environment for the FMU's status shim: ``python python_env.py [MODULE ...]``.

Prints one JSON object on stdout: the interpreter (``executable``), its shared libpython, its
prefixes, its standard library and site-packages, and ``sys_path`` -- the module search path
this interpreter starts with, ``.pth`` files of its site-packages resolved (editable installs
included), without the directory of this script.  With module names, also where each of them
is found (``modules``: name -> {"version", "file"}, or null where it is missing).

Two users, one description:

* ``build_fmu.py`` runs it with the interpreter that builds the FMU (and the FMU's
  requirements, e.g. ``numpy numba``) and stores the result as ``resources/python_env.json``;
* the status shim (``fmi2_status_shim.c``), in a process that has no Python (a C or C++
  host), starts exactly that Python: it loads ``libpython``, gives ``executable`` as the
  program name (CPython then finds the virtual environment's ``pyvenv.cfg`` and
  site-packages itself, as when that interpreter is started), ignores the host's PYTHON*
  variables, puts ``sys_path`` first on the module search path and checks that the modules
  the FMU needs (the record's ``requires``) can be found.  Where ``BISTABLE_ABSORBER_PYTHON``
  names another interpreter, the shim runs this file with it once (``python -E
  python_env.py``) and uses that description instead.

Only the standard library; Python >= 3.8.
"""
import importlib.util
import json
import os
import site
import sys
import sysconfig

#: what a reader checks before it trusts the other fields
FORMAT = "bistable-absorber python_env 1"


def find_libpython():
    """The shared libpython of this interpreter's base installation, or None (a static build).

    From the build configuration (``INSTSONAME`` / ``LDLIBRARY`` in ``LIBDIR``), which in a
    virtual environment describes the base interpreter the environment was made from."""
    names = [sysconfig.get_config_var(k) for k in ("INSTSONAME", "LDLIBRARY")]
    names = [n for n in names if n and ".so" in n]  # not a static libpythonX.Y.a
    libdir = sysconfig.get_config_var("LIBDIR") or os.path.join(sys.base_prefix, "lib")
    dirs = [libdir, os.path.join(sys.base_prefix, "lib")]
    multiarch = sysconfig.get_config_var("MULTIARCH")
    if multiarch:
        dirs += [os.path.join(d, multiarch) for d in list(dirs)]
    for d in dirs:
        for n in names:
            path = os.path.join(d, n)
            if os.path.isfile(path):
                return os.path.realpath(path)
    return None


def _search_path():
    """sys.path as this interpreter started, without this script's own directory."""
    here = os.path.dirname(os.path.abspath(__file__))
    paths = list(sys.path)
    if paths and (paths[0] == "" or os.path.abspath(paths[0]) == here):
        paths = paths[1:]  # the script's directory (or the current one, for -c)
    return [p for p in paths if p]


def _module(name):
    spec = importlib.util.find_spec(name)
    if spec is None:
        return None
    try:
        module = importlib.import_module(name)
        version = str(getattr(module, "__version__", ""))
    except Exception as exc:  # found but broken: say so
        version = f"(import failed: {type(exc).__name__}: {exc})"
    return {"version": version, "file": spec.origin}


def describe(modules=()):
    """This interpreter's environment as a dict (see the module docstring)."""
    site_packages = [p for p in getattr(site, "getsitepackages", lambda: [])()
                     if os.path.isdir(p)]
    if getattr(site, "ENABLE_USER_SITE", False) and os.path.isdir(site.getusersitepackages()):
        site_packages.append(site.getusersitepackages())
    env = {
        "format": FORMAT,
        "python_version": ".".join(map(str, sys.version_info[:3])),
        "abi": f"{sys.version_info[0]}.{sys.version_info[1]}",
        "implementation": sys.implementation.name,
        "executable": os.path.abspath(sys.executable) if sys.executable else None,
        "libpython": find_libpython(),
        "prefix": sys.prefix,
        "exec_prefix": sys.exec_prefix,
        "base_prefix": sys.base_prefix,
        "base_exec_prefix": sys.base_exec_prefix,
        "virtual_environment": sys.prefix != sys.base_prefix,
        "stdlib": sysconfig.get_path("stdlib"),
        "site_packages": site_packages,
        "sys_path": _search_path(),
    }
    if modules:
        env["modules"] = {name: _module(name) for name in modules}
    return env


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    json.dump(describe(argv), sys.stdout, indent=1, ensure_ascii=False)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
