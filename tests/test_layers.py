"""The layers of the code: the import graph of the packages, module-level and lazy imports alike, has no circle,
and every import goes down (or stays within a layer), as ``docs/design.md`` draws it.

The graph is read from the source (:mod:`ast`: every ``import`` and ``from ... import`` statement, at any depth,
inside functions too), so an import inside a function counts as much as one at the top of the module. An
import of ``a.b`` is an edge to module ``a.b`` (or to the package ``a.b``), not to every package above it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("cbf_gym", "envs", "shields", "agents")

#: The layers, bottom first: a module imports modules of its own layer or of lower ones only.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("data", ("cbf_gym.config", "cbf_gym.modes")),
    ("kernels", ("cbf_gym.kernels",)),
    ("paper math", ("cbf_gym.core",)),
    ("look-ahead", ("cbf_gym.lookahead",)),
    ("shield", ("cbf_gym.shield",)),
    ("scenarios, metrics, overrides", ("cbf_gym.scenarios", "cbf_gym.metrics", "cbf_gym.overrides")),
    ("world and envs", ("envs",)),
    ("shield wrappers", ("shields",)),
    ("RL edge", ("cbf_gym.rl",)),
    ("agents", ("agents",)),
    ("rollout edge, registration", ("cbf_gym.rollout", "cbf_gym.registration", "cbf_gym")),
)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for package in PACKAGES for p in (ROOT / package).rglob("*.py")}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules that module ``name`` imports anywhere in its source (resolved to known modules)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()

    def add(target: str) -> None:
        while target and target not in known:  # an attribute of a module: the module
            target = target.rpartition(".")[0]
        if target and target != name:
            out.add(target)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parent + ([base] if base else []))
            for alias in node.names:
                full = f"{base}.{alias.name}"
                add(full if full in known else base)
    return out


def _layer(name: str) -> int:
    best, rank = -1, None
    for i, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (name == prefix or name.startswith(prefix + ".")) and len(prefix) > best:
                best, rank = len(prefix), i
    assert rank is not None, f"module {name} belongs to no layer of LAYERS"
    return rank


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = _modules()
    known = set(modules)
    return {name: _imports(name, path, known) for name, path in modules.items()}


def test_the_import_graph_has_no_circle(graph):
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(nxt):] + [nxt]))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_every_import_goes_down_the_layers(graph):
    upward = sorted(f"{a} ({LAYERS[_layer(a)][0]}) -> {b} ({LAYERS[_layer(b)][0]})"
                    for a, targets in graph.items() for b in targets if _layer(b) > _layer(a))
    assert not upward, "imports that go up a layer:\n" + "\n".join(upward)


def test_envs_use_only_public_names_of_cbf_gym():
    private = []
    for path in (ROOT / "envs").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("cbf_gym"):
                module_parts = node.module.split(".")
                names = [a.name for a in node.names]
                if any(p.startswith("_") for p in module_parts) or any(n.startswith("_") for n in names):
                    private.append(f"{path.relative_to(ROOT)}:{node.lineno}: from {node.module} import {names}")
    assert not private, "envs/ imports private names of cbf_gym:\n" + "\n".join(private)


def test_the_checker_sees_lazy_imports_relative_ones_and_attributes(tmp_path):
    """The graph builder itself: an import inside a function is an edge, as are a relative import and a module
    imported as an attribute of its package; outside modules are not."""
    (tmp_path / "a.py").write_text("import numpy\n\ndef f():\n    import pkg.b\n")
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "b.py").write_text("from . import c\n")
    (tmp_path / "pkg" / "c.py").write_text("from a import f\n")
    known = {"a", "pkg", "pkg.b", "pkg.c"}
    assert _imports("a", tmp_path / "a.py", known) == {"pkg.b"}
    assert _imports("pkg.b", tmp_path / "pkg" / "b.py", known) == {"pkg.c"}
    assert _imports("pkg.c", tmp_path / "pkg" / "c.py", known) == {"a"}
