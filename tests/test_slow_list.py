"""The slow list in tests/conftest.py names tests that exist: a renamed test would silently join the quick
subset (`pytest -m "not slow"`) otherwise."""
import ast
from pathlib import Path

from .conftest import SLOW_MODULES, SLOW_TESTS

TESTS = Path(__file__).parent


def _functions(module: str) -> set[str]:
    tree = ast.parse((TESTS / module).read_text())
    return {n.name for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}


def test_every_slow_test_and_module_exists():
    missing = [m for m in SLOW_MODULES if not (TESTS / m).is_file()]
    for name in SLOW_TESTS:
        module, _, test = name.partition("::")
        if not (TESTS / module).is_file() or test.split("::")[-1] not in _functions(module):
            missing.append(name)
    assert not missing, missing
