"""The one JSON encoder of every file the toolkit writes (meta.json, report.json, ...).

JSON has no infinity or NaN. A non-finite float is written as the string ``"inf"``,
``"-inf"`` or ``"nan"`` everywhere, so that a settling time that never came (``inf``) stays
distinguishable from a missing value (``null``); `decode_float` reads them back. NumPy and JAX
arrays become (nested) lists, scalars their Python value, and anything else its ``repr``.
"""

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def to_json(value: Any) -> Any:
    """``value`` as JSON-ready data: non-finite floats as ``"inf"``/``"-inf"``/``"nan"``."""
    if isinstance(value, Mapping):
        return {str(key): to_json(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [to_json(item) for item in value]
    if value is None or isinstance(value, str | bool | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if hasattr(value, "__array__") or np.isscalar(value):
        array = np.asarray(value)
        if array.ndim:
            return [to_json(item) for item in array.tolist()]
        return to_json(array.item())
    return repr(value)


def dumps(value: Any) -> str:
    """``value`` as indented JSON text (through `to_json`), ending in a newline."""
    import json

    return json.dumps(to_json(value), indent=2, allow_nan=False) + "\n"


def decode_float(value: Any) -> float | None:
    """A float written by `to_json` (a number, ``"inf"``, ``"-inf"``, ``"nan"``) or ``None``."""
    if value is None:
        return None
    if isinstance(value, str):
        if value not in _NON_FINITE:
            raise ValueError(f"{value!r} is not a number written by the toolkit")
        return _NON_FINITE[value]
    return float(value)


def from_json(value: Any) -> Any:
    """Inverse of `to_json` for numbers: every ``"inf"``/``"-inf"``/``"nan"`` string in nested
    dicts and lists becomes its float (other strings stay)."""
    if isinstance(value, dict):
        return {key: from_json(item) for key, item in value.items()}
    if isinstance(value, list):
        return [from_json(item) for item in value]
    if isinstance(value, str) and value in _NON_FINITE:
        return _NON_FINITE[value]
    return value
