"""The harness's folders are its architecture (harness/__init__.py): every module sits in a
package that says what it may import, except the shared top; imports flow one way; nothing
imports in a circle. Read from the sources with ast (nothing is imported), every import counted,
those inside functions too."""
import ast
import re
from pathlib import Path

import pytest

HARNESS = Path(__file__).resolve().parents[2] / "harness"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(HARNESS.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict:
    """module name -> (path, is a package's __init__)."""
    return {_module_name(p): (p, p.name == "__init__.py") for p in sorted(HARNESS.rglob("*.py"))}


MODULES = _modules()


def _imports(name: str) -> set:
    """The harness modules `name` imports: `from harness.fmu import build` is harness.fmu.build
    where that is a module, else harness.fmu (its __init__)."""
    path, is_package = MODULES[name]
    package = name if is_package else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
            out.update(t for t in targets if t == "harness" or t.startswith("harness."))
            continue
        if not isinstance(node, ast.ImportFrom):
            continue
        if node.level:
            base = package.split(".")[: len(package.split(".")) - node.level + 1]
            module = ".".join(base + ([node.module] if node.module else []))
        else:
            module = node.module or ""
        if not (module == "harness" or module.startswith("harness.")):
            continue
        for alias in node.names:
            sub = f"{module}.{alias.name}"
            out.add(sub if sub in MODULES else module)
    out.discard(name)
    return out


GRAPH = {name: _imports(name) for name in MODULES}


def _docstring(path: Path) -> str:
    return ast.get_docstring(ast.parse(path.read_text())) or ""


def _names(text: str) -> set:
    """The harness units a rule names (``harness.fmu``, ...), up to its first parenthesis."""
    return set(re.findall(r"harness(?:\.\w+)+", text.split("(")[0]))


def _shared_top() -> dict:
    """The shared top's rules from harness/__init__.py: module -> the units it may import."""
    doc = _docstring(HARNESS / "__init__.py")
    block = doc.split("the shared top", 1)[1]
    rules = {}
    for line in block.splitlines():
        m = re.match(r"^    (\w+)\s{2,}(.*)$", line)
        if m:
            rules[m.group(1)] = _names(m.group(2).split(":")[0])
    return rules


def _package_rules() -> dict:
    """Each package's rule from its __init__: package -> the units it may import."""
    rules = {}
    for path in sorted(HARNESS.glob("*/__init__.py")):
        doc = _docstring(path)
        m = re.search(r"^May import: (.*?)(?:\n\n|\Z)", doc, re.S | re.M)
        assert m, f"{path.relative_to(HARNESS.parent)}: its docstring has no 'May import:' line"
        rules[path.parent.name] = _names(" ".join(m.group(1).split()))
    return rules


SHARED_TOP = _shared_top()
PACKAGES = _package_rules()


def _unit(module: str) -> str:
    """The unit a module belongs to: harness.X for a package X or a shared-top module X."""
    parts = module.split(".")
    return "harness" if len(parts) == 1 else f"harness.{parts[1]}"


def _cycle(graph: dict):
    """One cycle of the graph as a list of nodes, or None."""
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_rules_are_read_from_the_docstrings():
    assert {"paper", "io_checks", "certify", "backends", "point", "cli", "__main__"} <= set(SHARED_TOP)
    assert {"fmu", "hosts", "reference", "sweep", "design", "cosim", "bench", "results"} <= set(PACKAGES)
    assert PACKAGES["fmu"] == set() and PACKAGES["reference"] == set()
    assert PACKAGES["hosts"] == {"harness.fmu"}


def test_no_module_outside_a_package_but_the_shared_top():
    top = {p.stem for p in HARNESS.glob("*.py")} - {"__init__"}
    assert top == set(SHARED_TOP), ("modules directly in harness/ that harness/__init__.py does "
                                    f"not list as the shared top: {sorted(top - set(SHARED_TOP))}; "
                                    f"listed but missing: {sorted(set(SHARED_TOP) - top)}")
    for folder in sorted(p for p in HARNESS.rglob("*") if p.is_dir() and p.name != "__pycache__"):
        if list(folder.glob("*.py")):
            assert (folder / "__init__.py").is_file(), f"{folder}: Python modules, no package"
    assert {p.parent.name for p in HARNESS.glob("*/__init__.py")} == set(PACKAGES)


def test_every_import_is_one_its_package_or_module_may_make():
    allowed = {f"harness.{k}": v for k, v in {**SHARED_TOP, **PACKAGES}.items()}
    wrong = []
    for module, targets in sorted(GRAPH.items()):
        if module == "harness":
            continue
        own = _unit(module)
        for target in sorted(targets):
            to = _unit(target)
            if to == own:
                continue  # within its own package
            if to not in allowed[own]:
                wrong.append(f"{module} imports {target} ({own} may import: "
                             f"{', '.join(sorted(allowed[own])) or 'nothing of the harness'})")
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("level", ["module", "package"])
def test_nothing_imports_in_a_circle(level):
    if level == "module":
        graph = GRAPH
    else:
        graph = {}
        for module, targets in GRAPH.items():
            if module == "harness":
                continue
            graph.setdefault(_unit(module), set()).update(
                _unit(t) for t in targets if t != "harness" and _unit(t) != _unit(module))
    cycle = _cycle(graph)
    assert cycle is None, f"an import circle: {' -> '.join(cycle)}"


def test_the_declared_rules_flow_one_way():
    rules = {f"harness.{k}": v for k, v in {**SHARED_TOP, **PACKAGES}.items()}
    assert all(target in rules for targets in rules.values() for target in targets), rules
    cycle = _cycle(rules)
    assert cycle is None, f"the docstrings allow a circle: {' -> '.join(cycle)}"


def test_the_package_inits_import_nothing_but_sweep_and_cosim():
    """A package's __init__ is its docstring (so importing one module loads only what that
    module needs); sweep and cosim re-export their modules' names."""
    for package in sorted(PACKAGES):
        if package in ("sweep", "cosim"):
            continue
        assert not GRAPH[f"harness.{package}"], package


def test_the_bench_and_its_fmu_profile_no_longer_import_each_other():
    assert "harness.bench.work_precision" not in GRAPH["harness.bench.fmu_profile"]
    assert "harness.bench.conditions" in GRAPH["harness.bench.fmu_profile"]
    assert "harness.bench.fmu_profile" not in GRAPH["harness.bench.work_precision"]
