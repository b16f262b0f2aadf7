"""Type aliases shared across the package (jaxtyping shapes)."""

from typing import TypeAlias

from jaxtyping import Array, ArrayLike, Bool, Float, Int

Scalar: TypeAlias = Float[Array, ""]
ScalarLike: TypeAlias = Float[ArrayLike, ""]
State: TypeAlias = Float[Array, "2"]
Signal: TypeAlias = Float[Array, " time"]
BoolScalar: TypeAlias = Bool[Array, ""]
IntScalar: TypeAlias = Int[Array, ""]

__all__ = ["BoolScalar", "IntScalar", "Scalar", "ScalarLike", "Signal", "State"]
