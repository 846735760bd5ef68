"""The suite's own lists in tests/conftest.py name what exists: every file of LONG_FILES and
SLOW_TESTS is a test file here, and every test SLOW_TESTS marks ``slow`` is a test function of
its file (a renamed or removed test would otherwise drop out of the list silently)."""

import ast
from pathlib import Path

from conftest import LONG_FILES, SLOW_TESTS

TESTS = Path(__file__).resolve().parent


def _test_functions(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {n.name for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.name.startswith("test")}


def test_the_long_files_exist():
    assert [f for f in LONG_FILES if not (TESTS / f).is_file()] == []


def test_every_slow_test_is_a_test_of_its_file():
    missing = {f: sorted(names - _test_functions(TESTS / f)) for f, names in SLOW_TESTS.items()
               if not (TESTS / f).is_file() or names - _test_functions(TESTS / f)}
    assert missing == {}


def test_the_finder_sees_test_functions(tmp_path):
    p = tmp_path / "test_x.py"
    p.write_text("def test_a():\n    pass\n\n\nclass T:\n    def test_b(self):\n        pass\n"
                 "\n\ndef helper():\n    pass\n")
    assert _test_functions(p) == {"test_a", "test_b"}
