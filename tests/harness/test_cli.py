"""harness.cli, the command registry: every command module is part of the harness, and one that
cannot be imported fails the command line, naming it; the top-level help says what the harness
is for and where to start."""
import subprocess
import sys
from pathlib import Path

import pytest

from harness import cli

ROOT = Path(__file__).resolve().parents[2]
COMMANDS = ("point", "sweep", "sweep-compare", "design", "figures", "table", "bench", "sensitivity",
            "startup", "cosim", "precision-floor")


def test_every_command_module_registers_its_command():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert tuple(sub.choices) == COMMANDS


def test_a_command_module_that_cannot_be_imported_fails_loudly(monkeypatch):
    monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "bench.no_such_command"))
    with pytest.raises(cli.CommandModuleError, match=r"harness\.bench\.no_such_command cannot "
                                                      r"be imported.*reinstall") as err:
        cli.build_parser()
    assert isinstance(err.value.__cause__, ModuleNotFoundError)


def test_a_command_module_whose_import_fails_inside_fails_loudly_too(monkeypatch, tmp_path):
    (tmp_path / "broken_command.py").write_text("import no_such_dependency_anywhere\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    real = cli.importlib.import_module

    def import_module(name):
        return real("broken_command" if name == "harness.broken" else name)
    monkeypatch.setattr(cli.importlib, "import_module", import_module)
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("point", "broken"))
    with pytest.raises(cli.CommandModuleError, match="harness.broken cannot be imported "
                                                     r"\(ModuleNotFoundError: No module named "
                                                     r"'no_such_dependency_anywhere'\)"):
        cli.build_parser()


def test_the_help_says_what_the_harness_is_for_and_where_to_start():
    proc = subprocess.run([sys.executable, "-m", "harness", "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    assert "impact absorber" in text and "FMU" in text
    assert "Start with" in text and "python -m harness point --backend fmu" in text
    assert "register(subparsers)" not in text  # the registry's implementation note is not help
    for command in COMMANDS:
        assert command in text
