"""The lowest layer: input checks, shared type aliases and the command line's names (importable
without JAX).
"""

import ast
import importlib
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ._names import CONTROLLERS as CONTROLLERS

if TYPE_CHECKING:  # loaded on first use (`lazy_attributes`): _validation imports JAX
    from ._validation import (
        check_nonnegative as check_nonnegative,
        check_positive as check_positive,
        real_array as real_array,
        warn_if_implicit_float32 as warn_if_implicit_float32,
    )


def lazy_attributes(module: str, file: str) -> Callable[[str], Any]:
    """The ``__getattr__`` (PEP 562) of the face ``module`` (its ``__name__``) in ``file``: the
    names it imports under ``if TYPE_CHECKING:`` (``from ._module import name as name``, which
    type checkers read as ordinary imports) load on first use, as the package's public names
    do, so that importing the face does not import their modules (nor JAX through them)."""
    names: dict[str, str] = {}
    for node in ast.parse(Path(file).read_text()).body:
        if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING":
            for statement in ast.walk(node):
                if isinstance(statement, ast.ImportFrom) and statement.level == 1:
                    for alias in statement.names:
                        names[alias.asname or alias.name] = f".{statement.module}"

    def __getattr__(name: str) -> Any:
        if name not in names:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(names[name], module), name)
        setattr(sys.modules[module], name, value)  # later look-ups do not come back here
        return value

    return __getattr__


__getattr__ = lazy_attributes(__name__, __file__)
