"""The packages layer without cycles: hil.links <- controllers; hil.links <- faults <- hil (the rest); hil
never imports controllers. Every import statement counts, TYPE_CHECKING and function-local ones included
(a type hint against the Runner is a dependency on it too)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("hil", "controllers", "faults")
#: layer -> the layers it may import
ALLOWED = {
    "hil.links": {"hil.links"},
    "controllers": {"controllers", "hil.links"},
    "faults": {"faults", "hil.links"},
    "hil": {"hil", "hil.links", "faults"},
}


def _layer(module: str) -> str | None:
    if module == "hil.links" or module.startswith("hil.links."):
        return "hil.links"
    top = module.split(".")[0]
    return top if top in PACKAGES else None


def _module(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports (absolute names; ``from hil import topics`` -> hil.topics)."""
    mod = _module(path)
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".")[: -node.level + (1 if path.name == "__init__.py" else 0) or None]
                name = ".".join([*base, *([node.module] if node.module else [])])
            else:
                name = node.module or ""
            out.add(name)
            out.update(f"{name}.{a.name}" for a in node.names)
    return out


def _edges() -> dict[str, set[str]]:
    known = {_module(p) for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")}
    edges: dict[str, set[str]] = {}
    for pkg in PACKAGES:
        for p in (REPO / pkg).rglob("*.py"):
            edges[_module(p)] = {m for m in _imports(p) if m in known and m != _module(p)}
    return edges


def test_every_import_respects_the_layers() -> None:
    bad = []
    for mod, deps in sorted(_edges().items()):
        layer = _layer(mod)
        assert layer is not None
        for dep in sorted(deps):
            target = _layer(dep)
            if target is not None and target not in ALLOWED[layer]:
                bad.append(f"{mod} imports {dep} ({layer} may import only {sorted(ALLOWED[layer])})")
    assert not bad, "\n".join(bad)


def test_no_import_cycle_between_packages() -> None:
    graph: dict[str, set[str]] = {}
    for mod, deps in _edges().items():
        a = _layer(mod)
        for dep in deps:
            b = _layer(dep)
            if a and b and a != b:
                graph.setdefault(a, set()).add(b)
    seen: set[str] = set()
    stack: list[str] = []

    def visit(node: str) -> None:
        assert node not in stack, f"import cycle: {' -> '.join([*stack[stack.index(node) :], node])}"
        if node in seen:
            return
        stack.append(node)
        for nxt in graph.get(node, ()):
            visit(nxt)
        stack.pop()
        seen.add(node)

    for node in list(graph):
        visit(node)


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def test_no_module_outside_the_runner_touches_a_private_runner_name() -> None:
    private = set()
    runner = ast.parse((REPO / "hil/runner.py").read_text())
    for node in ast.walk(runner):
        if isinstance(node, ast.ClassDef) and node.name == "Runner":
            for item in ast.walk(node):
                if isinstance(item, ast.FunctionDef) and _private(item.name):
                    private.add(item.name)
                is_self = isinstance(item, ast.Attribute) and isinstance(item.value, ast.Name)
                if is_self and item.value.id == "self" and _private(item.attr):  # type: ignore[attr-defined]
                    private.add(item.attr)  # type: ignore[attr-defined]
    assert "_handle" in private  # the walk found the runner's private names
    bad = []
    for pkg in PACKAGES:
        for p in (REPO / pkg).rglob("*.py"):
            if p == REPO / "hil/runner.py":
                continue
            for node in ast.walk(ast.parse(p.read_text())):
                if (
                    isinstance(node, ast.Attribute)
                    and node.attr in private
                    and isinstance(node.value, ast.Name)
                    and node.value.id in ("runner", "run", "r", "host", "view")
                ):
                    bad.append(f"{p.relative_to(REPO)}:{node.lineno}: {node.value.id}.{node.attr}")
    assert not bad, "\n".join(bad)
