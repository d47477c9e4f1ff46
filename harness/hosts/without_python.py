"""Run a command as on a machine without Python: ``python -m harness.hosts.without_python
[--visible DIR ...] -- COMMAND ...``.

What a colleague's machine without this project looks like, made on this one in a private
mount namespace (``unshare -m``; root, or a user allowed to make one): an empty tmpfs over
every Python installation, virtual environment, site-packages and cache folder (``hidden``),
``/dev/null`` over every interpreter and libpython file outside them, an empty tmpfs over
``/tmp`` and an empty ``HOME``, and the command started under ``env -i`` with
``PATH=/usr/bin:/bin`` and that ``HOME`` only.  The folders given as ``visible`` (the FMU's
extraction, the host, the output) stay as they are.  Before the command runs, the namespace is
checked (``PROBE``): no interpreter on PATH or anywhere in the scanned folders, no libpython
and no numpy outside the visible folders; a failed check is exit status ``CHECK_FAILED`` with
what was found on stderr.  Nothing outside the namespace changes.

``available()`` says whether this machine permits it (tests skip, saying why, where not).
"""
from __future__ import annotations

import argparse
import glob
import os
import shlex
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

#: the exit status of a namespace in which Python was still found
CHECK_FAILED = 97
#: top-level folders that hold no files: kernel and device file systems
PSEUDO = ("/proc", "/sys", "/dev", "/run")
#: what the scan looks for (find's expression): interpreters, libpython, numpy
FIND_PYTHON = (r"\( \( -type f \( -name python -o -name python3 -o -name 'python3.[0-9]*' \) "
               r"-perm -u+x ! -name '*-config' ! -name '*.*.*' -size +0 \) "
               r"-o \( -type f -name 'libpython*.so*' -size +0 \) "
               r"-o \( -type d -name numpy ! -empty \) \)")


def hidden(visible=()) -> tuple[list[str], list[str]]:
    """(folders to cover with an empty tmpfs, files to cover with /dev/null): this machine's
    Python installations, virtual environments, site-packages and caches; its interpreters
    and libpython files."""
    home = Path.home()
    folders = {sys.prefix, sys.base_prefix, sys.exec_prefix, sys.base_exec_prefix,
               sysconfig.get_path("stdlib"), *site.getsitepackages(), site.getusersitepackages(),
               str(home / ".cache"), str(home / ".local"), str(home / ".pyenv"),
               str(home / ".conda"), "/opt/conda", "/usr/lib/python3", "/usr/share/python3"}
    for pattern in ("/usr/lib/python3*", "/usr/local/lib/python3*", "/usr/lib/*/python3*",
                    "/opt/*python*", "/opt/*venv*", "/opt/pypi*", "/opt/wheels"):
        folders.update(glob.glob(pattern))
    folders = sorted(f for f in folders if f and os.path.isdir(f))
    # a folder inside another covered one needs nothing of its own
    folders = [f for f in folders if not any(f != g and f.startswith(g + "/") for g in folders)]
    files = set()
    for pattern in ("/usr/bin/python*", "/usr/local/bin/python*", "/bin/python*",
                    "/usr/lib/*/libpython*", "/usr/lib/libpython*", "/usr/local/lib/libpython*",
                    "/lib/*/libpython*"):
        files.update(p for p in glob.glob(pattern) if os.path.isfile(p))
    files = {os.path.realpath(f) for f in files}
    # and whatever else the check would find (another tool's bundled Python, a stray venv)
    covered = [*folders, *files, *visible]
    # (/tmp is covered whole: nothing of it needs its own)
    for hit in _scan([p for p in scanned() if p != "/tmp" and not p.startswith("/tmp/")],
                     covered):
        if os.path.isdir(hit):
            folders.append(hit)
        else:
            files.add(hit)
    files = sorted(files)
    return folders, [f for f in files if not any(f.startswith(g + "/") for g in folders)]


def scanned() -> list[str]:
    """The folders the check scans for interpreters, libpython and numpy: every top-level
    folder but the kernel's and the devices' (a checkout and its venv may sit anywhere, e.g.
    ``/check/...``), and every other mount point outside those, which ``find -xdev`` would
    not enter from its parent."""
    def pseudo(path):
        return any(path == p or path.startswith(p + "/") for p in PSEUDO)
    roots = {entry.path for entry in os.scandir("/")
             if entry.is_dir(follow_symlinks=False) and not pseudo(entry.path)}
    try:
        with open("/proc/self/mounts") as mounts:
            for line in mounts:
                point = line.split()[1].replace("\\040", " ")
                if point != "/" and not pseudo(point) and os.path.isdir(point):
                    roots.add(point)
    except OSError:
        pass
    return sorted(roots)


def _scan(roots, pruned) -> list[str]:
    """What the namespace's check would find under ``roots`` outside ``pruned``."""
    prune = " ".join(f"-path {shlex.quote(p)} -prune -o" for p in pruned)
    cmd = (f"find {' '.join(map(shlex.quote, roots))} -xdev {prune} {FIND_PYTHON} -print "
           "-prune 2>/dev/null")
    out = subprocess.run(["sh", "-c", cmd], capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if line]


def available() -> str | None:
    """None where a private mount namespace can be made here, else why not."""
    unshare = shutil.which("unshare")
    if unshare is None:
        return "unshare (util-linux) is not installed"
    proc = subprocess.run([unshare, "-m", "--propagation", "private", "true"],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        return f"a private mount namespace is not permitted here: {proc.stderr.strip()}"
    return None


#: the check inside the namespace: $VISIBLE (colon-separated) is left out of the scan
PROBE = r"""
found=""
for name in python python3 python3.8 python3.9 python3.10 python3.11 python3.12 python3.13 python3.14; do
    p=$(command -v "$name" 2>/dev/null) && [ -s "$p" ] && found="$found interpreter:$p"
done
prune=""
IFS=:; for v in $VISIBLE; do prune="$prune -path $v -prune -o"; done; unset IFS
for hit in $(eval "find $SCANNED -xdev $prune $FIND_PYTHON -print -prune" 2>/dev/null); do
    found="$found $hit"
done
if [ -n "$found" ]; then
    echo "without_python: Python is still reachable:$found" >&2
    exit 97
fi
"""


def script(command: list[str], visible: list[str], home: str, env=None) -> str:
    """The shell script run in the namespace: cover, re-show the visible folders, check, run."""
    folders, files = hidden(visible)
    q = shlex.quote
    lines = ["set -e", "keep=$(mktemp -d /mnt/without_python.XXXXXX 2>/dev/null || "
             "mktemp -d /dev/shm/without_python.XXXXXX)"]
    # the visible folders are bound aside first: the tmpfs over /tmp (or a Python folder) would
    # hide them, and they are bound back in place after it
    for i, v in enumerate(visible):
        lines += [f"mkdir -p \"$keep/{i}\"", f"mount --bind {q(v)} \"$keep/{i}\""]
    for f in [*folders, "/tmp"]:
        lines.append(f"mount -t tmpfs -o mode=1777 none {q(f)}")
    for f in files:
        lines.append(f"mount --bind /dev/null {q(f)}")
    for i, v in enumerate(visible):
        lines += [f"mkdir -p {q(v)}", f"mount --bind \"$keep/{i}\" {q(v)}",
                  f"umount \"$keep/{i}\""]
    lines += [f"mkdir -p {q(home)}", "set +e",
              f"VISIBLE={q(':'.join(visible))}", f"SCANNED={q(' '.join(map(q, scanned())))}",
              f"FIND_PYTHON={q(FIND_PYTHON)}", PROBE,
              "exec env -i PATH=/usr/bin:/bin HOME=" + q(home) + " "
              + "".join(f"{q(f'{k}={v}')} " for k, v in (env or {}).items())
              + " ".join(q(c) for c in command)]
    return "\n".join(lines) + "\n"


def run_without_python(command, visible=(), timeout: float | None = None,
                       home: str | None = None, env=None) -> subprocess.CompletedProcess:
    """Run ``command`` (a list) as on a machine without Python (see the module); the folders
    ``visible`` stay; ``env``: variables besides PATH and HOME. Returns the finished process
    (text output); exit status CHECK_FAILED where the namespace still showed Python.
    RuntimeError where no namespace can be made."""
    why = available()
    if why:
        raise RuntimeError(why)
    visible = [os.path.realpath(v) for v in visible]
    home = home or "/tmp/without_python_home"
    with tempfile.NamedTemporaryFile("w", suffix=".sh", dir="/dev/shm" if
                                     os.path.isdir("/dev/shm") else None, delete=False) as f:
        f.write(script([str(c) for c in command], visible, home, env))
    try:
        return subprocess.run(["unshare", "-m", "--propagation", "private", "sh", f.name],
                              capture_output=True, text=True, timeout=timeout)
    finally:
        os.unlink(f.name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.hosts.without_python",
                                 description=__doc__.split("\n\n")[1])
    ap.add_argument("--visible", action="append", default=[], metavar="DIR",
                    help="a folder that stays visible (repeatable): the FMU, the host, the output")
    ap.add_argument("--show", action="store_true", help="print what would be hidden and exit")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARG ...]")
    args = ap.parse_args(argv)
    if args.show:
        folders, files = hidden()
        print("\n".join([*(f"tmpfs     {f}" for f in [*folders, "/tmp"]),
                         *(f"/dev/null {f}" for f in files)]))
        return 0
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        ap.error("no command given (-- COMMAND ...)")
    proc = run_without_python(command, args.visible)
    sys.stdout.write(proc.stdout)
    sys.stderr.write(proc.stderr)
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main())
