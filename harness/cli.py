"""Command-line entry points of the harness: small commands over one function each.

Each command module below defines ``register(subparsers)``, which adds its sub-command and
sets ``func`` to the function that runs it. Every one of them is part of the harness: one that
cannot be imported is a broken install or checkout, and the command line fails on it, naming
the module, instead of leaving its command out.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: Modules of harness/ that contribute sub-commands, in the order of the help.
COMMAND_MODULES = ("point", "sweep", "design.command", "results.figures", "results.table", "bench.command",
                   "results.sensitivity", "bench.startup", "cosim", "bench.precision_floor")

#: What ``python -m harness --help`` tells a user first.
DESCRIPTION = """\
The bistable-metamaterial impact absorber: a rigid impactor (mass M, speed V) strikes a chain
of bistable layers, an FMI 2.0 co-simulation FMU. These commands run impacts through the FMU
(and through the core and two independent solvers), sweep the paper's (M, V) plane, reproduce
the paper's table and figures, co-simulate the FMU with another, and measure speed.

Start with one impact at the nominal conditions, both materials, through the FMU (built on
first use):

    python -m harness point --backend fmu

`python -m harness COMMAND --help` gives each command's options and defaults (README.md,
"Commands")."""


class CommandModuleError(ImportError):
    """A command module of COMMAND_MODULES cannot be imported: the harness is incomplete."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m harness", description=DESCRIPTION,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"harness.{name}")
        except ImportError as exc:
            raise CommandModuleError(
                f"the command module harness.{name} cannot be imported ({type(exc).__name__}: "
                f"{exc}): this harness is incomplete or broken; reinstall it (pip install .) "
                "or restore the file") from exc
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
    Ctrl-C returns 130; anything else is a bug and keeps its traceback (a command module that
    cannot be imported among them: CommandModuleError)."""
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
