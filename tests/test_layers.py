"""The layering rule beyond what the import-linter contract in pyproject.toml checks: no
module of the package imports another of its modules inside a function (an import hidden
from the module's top to dodge a cycle), except the command line's sub-commands, which
import their workflow lazily so that ``ptsmc --help`` answers without JAX."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ptsmc_jax"
LAZY_ALLOWED = {PACKAGE / "cli.py", *(PACKAGE / "_cli").glob("*.py")}


def _hidden_package_imports(path: Path, root: Path = PACKAGE.parent) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for function in ast.walk(tree):
        if not isinstance(function, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        for node in ast.walk(function):
            if isinstance(node, ast.ImportFrom) and (
                node.level > 0 or (node.module or "").split(".")[0] == "ptsmc_jax"
            ):
                found.append(f"{path.relative_to(root)}:{node.lineno}")
            elif isinstance(node, ast.Import) and any(
                alias.name.split(".")[0] == "ptsmc_jax" for alias in node.names
            ):
                found.append(f"{path.relative_to(root)}:{node.lineno}")
    return found


@pytest.mark.parametrize(
    "path",
    sorted(set(PACKAGE.rglob("*.py")) - LAZY_ALLOWED),
    ids=lambda path: str(path.relative_to(PACKAGE)),
)
def test_no_package_import_inside_a_function(path):
    assert _hidden_package_imports(path) == []


def test_the_check_sees_a_hidden_import(tmp_path):
    source = tmp_path / "module.py"
    source.write_text(
        "import numpy\n\n"
        "def f():\n    from ._sweep import sweep\n    return sweep\n\n"
        "def g():\n    import ptsmc_jax.plotting\n    import numpy\n"
    )
    assert _hidden_package_imports(source, tmp_path) == ["module.py:4", "module.py:8"]
