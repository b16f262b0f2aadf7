"""Type aliases shared across the package (jaxtyping shapes)."""

from collections.abc import Sequence
from typing import TypeAlias

from jaxtyping import Array, ArrayLike, Bool, Float, Int

Scalar: TypeAlias = Float[Array, ""]
ScalarLike: TypeAlias = Float[ArrayLike, ""]
State: TypeAlias = Float[Array, "2"]
Signal: TypeAlias = Float[Array, " time"]
BoolScalar: TypeAlias = Bool[Array, ""]
IntScalar: TypeAlias = Int[Array, ""]
#: A point given as a sequence of floats or an array (box corners, initial states).
BoxCorner: TypeAlias = Sequence[float] | Float[ArrayLike, " n"]

__all__ = ["BoolScalar", "BoxCorner", "IntScalar", "Scalar", "ScalarLike", "Signal", "State"]
