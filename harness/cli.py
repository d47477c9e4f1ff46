"""Command-line entry points of the harness: small commands over one function each.

Each command module below defines ``register(subparsers)``, which adds its sub-command and
sets ``func`` to the function that runs it.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: Modules of harness/ that contribute sub-commands.
COMMAND_MODULES = ("point", "sweep", "results.figures", "results.table", "bench.command",
                   "results.sensitivity", "bench.startup", "cosim", "bench.precision_floor")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m harness", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"harness.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"harness.{name}":
                continue  # that command is not part of this checkout
            raise
        module.register(sub)
    return ap


def _one_line(exc: BaseException) -> str:
    """An error as one line: an OSError as "PATH: reason" where it names its file."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def main(argv=None) -> int:
    """Run one command. A user error (a bad value, a missing or unwritable file, an input the
    FMU refuses, an integration that cannot go on) prints one line `error: ...` and returns 2;
    Ctrl-C returns 130; anything else is a bug and keeps its traceback."""
    from bistable_absorber.simulation import IntegrationError
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, IntegrationError, FileNotFoundError, NotADirectoryError,
            IsADirectoryError, PermissionError) as exc:
        # ValueError includes fmu_backend.FMUInputError; IntegrationError its FMUIntegrationError
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2
