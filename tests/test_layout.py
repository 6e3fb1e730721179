"""The package's shape: imports run one way (core -> io -> modes -> scene -> rendering ->
checks -> assets -> present -> cli), with no circle, and an import inside a function says
why it is deferred."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "nmcompare"
LAYERS = ("core", "data", "io", "modes", "scene", "rendering", "checks", "assets", "present",
          "cli")  # fmt: skip
"""Each subpackage may import from itself and the ones before it, never from one after."""


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path):
    """(imported module, line number, top level?, the statement's last line) per import of
    an nmcompare module; `from nmcompare.x import y` counts as importing nmcompare.x.y when
    that is a module."""
    text = path.read_text()
    lines = text.split("\n")
    tree = ast.parse(text)
    top = {id(node) for node in tree.body}
    for node in tree.body:  # `if TYPE_CHECKING:` imports are module level too
        if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING":
            top |= {id(child) for child in node.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
            names += [
                f"{node.module}.{a.name}"
                for a in node.names
                if is_module(f"{node.module}.{a.name}")
            ]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            if isinstance(node, ast.ImportFrom):
                raise AssertionError(f"{path}:{node.lineno}: a relative import; write it absolute")
            continue
        for name in names:
            if name == "nmcompare" or name.startswith("nmcompare."):
                yield name, node.lineno, id(node) in top, lines[node.end_lineno - 1]


def is_module(name: str) -> bool:
    path = PACKAGE.parent.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer(name: str) -> int | None:
    parts = name.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def test_every_module_lives_in_a_layer():
    loose = [
        n for n in modules() if n != "nmcompare" and n != "nmcompare.__main__" and layer(n) is None
    ]
    assert not loose, f"modules outside the subpackages: {loose}"


def test_imports_run_one_way():
    wrong = []
    for name, path in modules().items():
        here = layer(name)
        if here is None:
            continue  # nmcompare/__init__ (the API, lazy) and __main__ may import any layer
        for target, line, _, _ in imports(path):
            there = layer(target)
            if there is not None and there > here:
                wrong.append(f"{name}:{line} imports {target}")
    assert not wrong, "imports against the layer order:\n" + "\n".join(wrong)


def test_no_import_circle():
    """Tarjan's strongly connected components over every import, deferred ones too."""
    graph = {name: set() for name in modules()}
    for name, path in modules().items():
        for target, _, _, _ in imports(path):
            while target not in graph and "." in target:
                target = target.rsplit(".", 1)[0]  # a name imported from a module
            if target in graph and target != name:
                graph[name].add(target)
    index, low, stack, on_stack, circles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    assert not circles, f"import circles: {circles}"


def test_deferred_imports_say_why():
    """An import of the package's own modules inside a function carries `# deferred:` and
    its reason (Mitsuba loaded late, the CLI loading only the command it runs)."""
    silent = [
        f"{name}:{line}"
        for name, path in modules().items()
        for _, line, top, last in imports(path)
        if not top and "# deferred:" not in last
    ]
    assert not silent, f"in-function imports without a stated reason: {silent}"
