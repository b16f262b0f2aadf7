"""Input checks that raise a ValueError naming the parameter, its value and what is allowed
(`check_instance`, for an object of the wrong class, raises a TypeError in the same form).

Checks run on concrete values only: a traced value (inside ``jit``/``vmap``/``grad``) has no
value to check at construction time, so it passes through; rollouts flag what goes wrong
numerically instead (see ``RolloutResult``).
"""

import math
import warnings
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.core import Tracer


class InputTypeError(TypeError):
    """The ``TypeError`` of `check_instance` and `check_callable`: an argument of the wrong
    kind (the command line turns it into a one-line message and exit code 2)."""


def _concrete(name: str, value) -> np.ndarray | None:
    if isinstance(value, Tracer):
        return None
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} = {_short_repr(value)} is not allowed: {name} must be a real number or an "
            "array of them"
        ) from None


def _short_repr(value, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _fmt(array: np.ndarray) -> str:
    return repr(array.item()) if array.ndim == 0 else np.array2string(array, precision=6)


def check_interval(
    name: str,
    value,
    *,
    lower: float = -math.inf,
    upper: float = math.inf,
    lower_open: bool = True,
    upper_open: bool = True,
) -> None:
    """Raise ``ValueError`` unless every element of ``value`` lies in the interval."""
    array = _concrete(name, value)
    if array is None:
        return
    if array.size == 0:
        raise ValueError(f"{name} is empty; it must hold at least one value")
    lo_ok = array > lower if lower_open else array >= lower
    hi_ok = array < upper if upper_open else array <= upper
    # NaN fails both comparisons, and inf fails the open upper bound inf: both are rejected.
    if not np.all(lo_ok & hi_ok):
        interval = f"{'(' if lower_open else '['}{lower:g}, {upper:g}{')' if upper_open else ']'}"
        raise ValueError(f"{name} = {_fmt(array)} is not allowed: {name} must lie in {interval}")


def check_positive(name: str, value) -> None:
    """Raise ``ValueError`` unless ``value > 0`` (elementwise, finite)."""
    check_interval(name, value, lower=0.0, lower_open=True)


def check_nonnegative(name: str, value) -> None:
    """Raise ``ValueError`` unless ``value >= 0`` (elementwise, finite)."""
    check_interval(name, value, lower=0.0, lower_open=False)


def check_exponent(name: str, value) -> None:
    """Raise ``ValueError`` unless ``0 < value < 1`` (the eta of Lemma 1)."""
    check_interval(name, value, lower=0.0, upper=1.0)


def check_finite(name: str, value) -> None:
    """Raise ``ValueError`` unless every element of ``value`` is a finite number (no NaN/inf)."""
    array = _concrete(name, value)
    if array is None:
        return
    if array.size == 0:
        raise ValueError(f"{name} is empty; it must hold at least one value")
    if not np.all(np.isfinite(array)):
        raise ValueError(
            f"{name} = {_fmt(array)} is not allowed: {name} must be finite (no NaN/inf)"
        )


def check_instance(name: str, value, allowed: type | tuple[type, ...], *, hint: str = "") -> None:
    """Raise ``TypeError`` unless ``value`` is an instance of ``allowed``; ``hint`` (e.g.
    ``"e.g. HardSign() or SmoothSign(epsilon=0.01)"``) is appended to the message."""
    if isinstance(value, allowed):
        return
    classes = allowed if isinstance(allowed, tuple) else (allowed,)
    # (the last component: jax.Array's __name__ is "jaxlib._jax.Array")
    names = " or ".join(cls.__name__.rsplit(".", 1)[-1] for cls in classes)
    raise InputTypeError(
        f"{name} = {_short_repr(value)} is not allowed: {name} must be an instance of {names}"
        + (f" ({hint})" if hint else "")
        + f", not {type(value).__name__}"
    )


def check_state(name: str, value, shape: tuple[int, ...]) -> None:
    """Raise ``ValueError`` unless ``value`` has ``shape`` and holds only finite numbers."""
    if isinstance(value, Tracer):
        if value.shape != shape:
            raise ValueError(f"{name} has shape {value.shape}; expected shape {shape}")
        return
    kind = value.dtype.kind if isinstance(value, jax.Array) else None
    if kind is None and not isinstance(value, str | bytes):
        try:
            kind = np.asarray(value).dtype.kind
        except (TypeError, ValueError):  # e.g. a ragged nesting
            kind = None
    if kind not in ("i", "u", "f"):  # not strings, bools, complex numbers, None or objects
        raise ValueError(
            f"{name} = {_short_repr(value)} is not allowed: {name} must be real numbers of "
            f"shape {shape}"
        )
    array = np.asarray(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f"{name} has shape {array.shape}; expected shape {shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(
            f"{name} = {_fmt(array)} is not allowed: {name} must be finite (no NaN/inf)"
        )


def real_array(name: str) -> Callable[[Any], jax.Array]:
    """A field converter to a (non-weakly-typed) floating array leaf of the default float dtype.

    Raises ``ValueError`` naming ``name`` for what is not real numbers: a string, a bool,
    ``None``, a complex number or an object (array-valued gains, a batch, pass).
    """
    import jax.numpy as jnp

    def convert(value) -> jax.Array:
        if isinstance(value, Tracer):
            return value
        kind = value.dtype.kind if isinstance(value, jax.Array) else None
        if kind is None and not isinstance(value, str | bytes):
            try:
                kind = np.asarray(value).dtype.kind
            except (TypeError, ValueError):
                kind = None
        if kind not in ("i", "u", "f"):
            raise ValueError(
                f"{name} = {_short_repr(value)} is not allowed: {name} must be a real number "
                "(or an array of them)"
            )
        return jnp.asarray(value, dtype=jnp.result_type(float))

    return convert


_INT32_MAX = 2**31 - 1


def seed_array(name: str) -> Callable[[Any], jax.Array]:
    """A field converter to an ``int32`` array leaf holding seeds in ``[0, 2^31 - 1]``.

    Accepts a Python or NumPy integer, or an integer array (a batch of seeds, to be mapped with
    ``jax.vmap``); a traced integer passes through (cast to ``int32``). Raises ``ValueError``
    naming ``name`` for anything else: a float (even ``2.0``), a bool, a string, ``None``, or
    an integer outside ``[0, 2^31 - 1]``.
    """

    import jax.numpy as jnp

    def refuse(value) -> ValueError:
        return ValueError(
            f"{name} = {_short_repr(value)} is not allowed: {name} must be an integer in "
            f"[0, {_INT32_MAX}] (or an array of them)"
        )

    def convert(value) -> jax.Array:
        if isinstance(value, Tracer):
            if value.dtype.kind not in ("i", "u"):
                raise refuse(value)
            return value.astype(jnp.int32)
        if isinstance(value, bool | np.bool_ | str | bytes) or value is None:
            raise refuse(value)
        try:
            array = np.asarray(value)
        except (TypeError, ValueError):
            raise refuse(value) from None
        if array.dtype.kind not in ("i", "u"):
            raise refuse(value)
        if array.size and (array.min() < 0 or array.max() > _INT32_MAX):
            raise refuse(value)
        return jnp.asarray(array, dtype=jnp.int32)

    return convert


def check_real(name: str, value) -> None:
    """Raise ``ValueError`` unless ``value`` is one real number (not a bool, string or array)."""
    if isinstance(value, Tracer):
        return
    if value is not None and not isinstance(value, bool | str | bytes):
        try:
            if np.asarray(value, dtype=float).ndim == 0:
                return
        except (TypeError, ValueError):
            pass
    raise ValueError(f"{name} = {value!r} is not allowed: {name} must be a real number")


def check_bool(name: str, value) -> None:
    """Raise ``ValueError`` unless ``value`` is ``True`` or ``False`` (a string such as
    ``'no'`` would otherwise count as true)."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} = {value!r} is not allowed: {name} must be True or False")


def check_callable(name: str, value) -> None:
    """Raise ``TypeError`` unless ``value`` is callable."""
    if not callable(value):
        raise InputTypeError(
            f"{name} = {_short_repr(value)} is not allowed: {name} must be callable, "
            f"not {type(value).__name__}"
        )


def check_integer(name: str, value, *, lower: int | None = None) -> None:
    """Raise ``ValueError`` unless ``value`` is an integer (not a bool), at least ``lower``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} = {value!r} is not allowed: {name} must be an integer")
    if lower is not None and value < lower:
        raise ValueError(f"{name} = {value!r} is not allowed: {name} must be >= {lower}")


_FLOAT32_WARNED = False


def warn_if_implicit_float32(*, stacklevel: int = 3) -> None:
    """Once per process, a ``UserWarning`` if ``jax_enable_x64`` is off (JAX's default), so
    that a computation does not silently run in float32.

    The message starts with ``"jax_enable_x64"``: who runs in float32 on purpose silences it
    with ``warnings.filterwarnings("ignore", message="jax_enable_x64")``. ``stacklevel`` 3
    points the warning at the caller of the public function that calls this one.
    """
    global _FLOAT32_WARNED
    if _FLOAT32_WARNED or jax.config.read("jax_enable_x64"):
        return
    _FLOAT32_WARNED = True
    warnings.warn(
        "jax_enable_x64 is off, so ptsmc_jax computes in float32 (JAX's default). For float64, "
        "the precision the toolkit's defaults and documented results assume, call "
        'jax.config.update("jax_enable_x64", True) at the start of the program (or set '
        "JAX_ENABLE_X64=1), before building any module (paper_example, plants, controllers, "
        "approximators); to run in float32 on purpose, silence this warning with "
        'warnings.filterwarnings("ignore", message="jax_enable_x64").',
        UserWarning,
        stacklevel=stacklevel,
    )


def check_float_dtype(name: str, tree) -> None:
    """Raise ``ValueError`` if ``tree`` (e.g. a closed loop) holds float32 arrays while the
    default float is float64, or float64 arrays while it is float32.

    The gains and weights take the default float dtype when a module is built, so such a tree
    was built before ``jax_enable_x64`` changed; a rollout would fail deep inside with a
    dtype mismatch of its scan carry.
    """
    import jax.numpy as jnp

    default = np.dtype(jnp.result_type(float))
    other = np.dtype(np.float32 if default == np.float64 else np.float64)
    leaves = [leaf for leaf in jax.tree.leaves(tree) if isinstance(leaf, jax.Array)]
    stale = sum(leaf.dtype == other for leaf in leaves)
    if stale:
        enabled = bool(jax.config.read("jax_enable_x64"))
        raise ValueError(
            f"{name} holds {stale} {other} array(s) while the default float is {default} "
            f"(jax_enable_x64 is {enabled}): its modules were built before jax_enable_x64 "
            "changed. Rebuild them after the change, or better, call "
            f'jax.config.update("jax_enable_x64", {enabled}) once at the start of the program, '
            "before building any module."
        )
