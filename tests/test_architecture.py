"""The layout of the package: the pipeline's modules import each other without a cycle, and the
rigorous-numerics layer knows nothing of the domain."""

import ast
from pathlib import Path

import dob_design

ROOT = Path(dob_design.__file__).parent


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> list[str]:
    base = module.split(".") if is_package else module.split(".")[:-1]
    if node.level:
        base = base[:len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    names = [f"{target}.{a.name}" for a in node.names]
    return [target] + names


def import_graph() -> dict[str, set[str]]:
    """Every import between the package's modules, at module level and inside functions.
    Package ``__init__`` modules are facades (they re-export) and are left out as targets."""
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    modules = {m for m, p in files.items() if p.name != "__init__.py"}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for m, p in files.items():
        tree = ast.parse(p.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            targets = []
            if isinstance(node, ast.ImportFrom):
                targets = _resolve(m, p.name == "__init__.py", node)
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            for t in targets:
                if t in modules and t != m:
                    graph[m].add(t)
    return graph


def _cycles(graph):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_the_walker_finds_imports_and_cycles():
    g = import_graph()
    assert "dob_design.report.format" in g["dob_design.figures"]
    assert "dob_design.rigorous.sx" in g["dob_design.rigorous.affine"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle():
    assert _cycles(import_graph()) == []


def test_the_rigorous_layer_is_domain_free():
    g = import_graph()
    for m, targets in g.items():
        if m.startswith("dob_design.rigorous"):
            outside = {t for t in targets if not t.startswith("dob_design.rigorous")
                       and t != "dob_design.errors"}   # the package's exception family
            assert not outside, (m, outside)
