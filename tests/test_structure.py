"""The package's structure, read from its source: no import cycle (lazy imports included), no
tensor factory without a device outside an allow-list, pathwise files of reviewable size."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "torchpwlfd"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """Modules of the package that ``path`` imports anywhere (top level or inside functions)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            for alias in node.names:
                candidate = f"{base}.{alias.name}"
                found.add(candidate if candidate in modules else base)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module" and node.args \
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            found.add(node.args[0].value)
    return {m for m in found if m in modules and m != name}


def import_graph() -> dict[str, set[str]]:
    """Edges of the package's import graph. A package's ``__init__`` re-exporting its own
    submodules is not an edge back to it (importing a submodule runs its parent first anyway)."""
    paths = {(_module_name(p)): p for p in PACKAGE.rglob("*.py")}
    modules = set(paths)
    graph = {}
    for name, path in paths.items():
        edges = _imports(path, modules)
        if path.name == "__init__.py":
            edges = {e for e in edges if not e.startswith(name + ".")}
        # a module importing its own parent package only runs what already ran
        graph[name] = {e for e in edges if not name.startswith(e + ".")}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of the graph, or None (depth-first search with colours)."""
    colour: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        colour[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if colour.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in colour:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        colour[node] = 2
        return None

    for node in sorted(graph):
        if node not in colour:
            found = visit(node)
            if found:
                return found
    return None


def test_the_cycle_finder_finds_cycles():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_module_imports_a_module_that_imports_it_back():
    graph = import_graph()
    assert "torchpwlfd.pathwise.prepare" in graph and graph["torchpwlfd.primitive"]  # the graph was read
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


# The demo is an application on top of the library: what it places or generates for the robots
# lives in torchpwlfd.robots.presets, so nothing but the command line needs the demo itself.
DEMO_MODULES = ("torchpwlfd.demo", "torchpwlfd.demo_figures", "torchpwlfd.apps.demo")


def _is_demo(module: str) -> bool:
    return any(module == m or module.startswith(m + ".") for m in DEMO_MODULES)


def test_only_the_cli_imports_the_demo():
    graph = import_graph()
    assert "torchpwlfd.apps.demo" in graph["torchpwlfd.cli"]  # the graph sees the CLI's (lazy) import
    importers = sorted(name for name, edges in graph.items()
                       if name != "torchpwlfd.cli" and not _is_demo(name) and any(_is_demo(e) for e in edges))
    assert not importers, f"modules importing the demo (import torchpwlfd.robots.presets instead): {importers}"


def test_pathwise_files_are_of_reviewable_size():
    sizes = {p.name: len(p.read_text().splitlines()) for p in (PACKAGE / "pathwise").glob("*.py")}
    assert len(sizes) >= 8 and max(sizes.values()) <= 400, sizes


# --- tensor factories without a device ---------------------------------------------------

FACTORIES = {"tensor", "zeros", "ones", "full", "arange", "linspace", "eye", "empty", "rand", "randn", "randint",
             "randperm", "as_tensor"}
# (file relative to the package, factory, the source line's text that identifies the call): why it
# needs no device. Keep each reason to one line.
ALLOWED: dict[tuple[str, str, str], str] = {
    ("benchmarks/", "*", ""): "benchmarks build their own CPU scenes and inputs; nothing of a caller's is mixed in",
    ("apps/demo/", "*", ""): "the demo builds its own CPU scene end to end from shipped data",
}


def _allowed(rel: str, factory: str, text: str) -> bool:
    return any(rel.startswith(f) and fac in (factory, "*") and snippet in text for (f, fac, snippet) in ALLOWED)


def _factory_calls(path: Path):
    """``(factory, line text, lineno)`` for every ``torch.<factory>(...)`` without ``device=``."""
    lines = path.read_text().splitlines()
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Attribute):
            continue
        func = node.func
        if func.attr not in FACTORIES or not (isinstance(func.value, ast.Name) and func.value.id == "torch"):
            continue
        keywords = {k.arg for k in node.keywords}
        if "device" in keywords or None in keywords:  # device= given, or **kw that carries it
            continue
        if func.attr == "as_tensor" and len(node.args) == 1 and not keywords:
            continue  # torch.as_tensor(x) of a tensor keeps its device; of plain data it is caught below
        yield func.attr, lines[node.lineno - 1].strip(), node.lineno


def test_every_tensor_factory_names_its_device():
    """Under ``torch.set_default_device`` a factory without ``device=`` lands on the default device
    and then fails against the caller's tensors; derive tensors from inputs (``*_like``,
    ``new_*``) or pass ``device=``."""
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = str(path.relative_to(PACKAGE))
        for factory, text, lineno in _factory_calls(path):
            if not _allowed(rel, factory, text):
                offenders.append(f"{rel}:{lineno}: torch.{factory}: {text}")
    assert not offenders, "tensor factories without device=:\n" + "\n".join(offenders)


def test_the_factory_audit_sees_a_missing_device(tmp_path, monkeypatch):
    bad = tmp_path / "bad.py"
    bad.write_text("import torch\nx = torch.zeros(3)\ny = torch.ones(2, device=z.device)\nw = torch.ones(1, **kw)\n")
    assert [c[0] for c in _factory_calls(bad)] == ["zeros"]


@pytest.mark.parametrize("reason", list(ALLOWED.values()) or ["(empty allow-list)"])
def test_allow_list_entries_have_a_one_line_reason(reason):
    assert "\n" not in reason and len(reason) > 10
