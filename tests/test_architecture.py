"""The layout of the package: the pipeline's modules import each other without a cycle, the
rigorous-numerics layer knows nothing of the domain, no module is longer than MAX_LINES and no
module reaches a private name (``_x``) of another."""

import ast
from pathlib import Path

import dob_design

ROOT = Path(dob_design.__file__).parent
#: the longest a module may be (the house keeps them under about 600 lines)
MAX_LINES = 650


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



def _lines(path: Path) -> int:
    return len(path.read_text(encoding="utf-8").splitlines())


def test_no_module_is_longer_than_max_lines():
    long = {str(p.relative_to(ROOT)): _lines(p) for p in ROOT.rglob("*.py")}
    assert {m: n for m, n in long.items() if n > MAX_LINES} == {}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_uses(path: Path, module: str, modules: set[str]) -> list[str]:
    """Where the module ``module`` (source ``path``) reaches a private name of another module
    of the package: ``from .m import _x``, or ``m._x`` with ``m`` a package module it imported
    (``import dob_design.m as m``, ``from . import m``), at module level or in a function."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_package = path.name == "__init__.py"
    aliases, out = {}, []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _resolve(module, is_package, node)[0]
            for a in node.names:
                if f"{target}.{a.name}" in modules:
                    aliases[a.asname or a.name] = f"{target}.{a.name}"
                elif target in modules | {"dob_design"} and _private(a.name):
                    out.append(f"{module}:{node.lineno} imports {target}.{a.name}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in modules and a.asname:
                    aliases[a.asname] = a.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and _private(node.attr)
                and isinstance(node.value, ast.Name) and node.value.id in aliases):
            out.append(f"{module}:{node.lineno} uses {aliases[node.value.id]}.{node.attr}")
    return out


def test_the_private_name_finder_finds_both_forms(tmp_path):
    src = tmp_path / "user.py"
    src.write_text("from .bounds import constants as c\nfrom .bounds.kappa2_kernel import "
                   "_C_SOURCE\nfrom .rigorous.compiled import DOUBLE_P as _dp\n\n\n"
                   "def f():\n    return c._grid(_dp), c.Bound\n", encoding="utf-8")
    modules = {"dob_design.bounds.constants", "dob_design.bounds.kappa2_kernel",
               "dob_design.rigorous.compiled"}
    assert private_uses(src, "dob_design.user", modules) == [
        "dob_design.user:2 imports dob_design.bounds.kappa2_kernel._C_SOURCE",
        "dob_design.user:7 uses dob_design.bounds.constants._grid"]


def test_no_module_reaches_a_private_name_of_another():
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    found = [u for m, p in files.items() for u in private_uses(p, m, set(files))]
    assert found == []
