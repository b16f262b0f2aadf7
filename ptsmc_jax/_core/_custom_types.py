"""Type aliases shared across the package (jaxtyping shapes)."""

from collections.abc import Sequence
from typing import TypeAlias

from jaxtyping import Array, ArrayLike, Bool, Float, Int

Scalar: TypeAlias = Float[Array, ""]
ScalarLike: TypeAlias = Float[ArrayLike, ""]
State: TypeAlias = Float[Array, "2"]
#: A manipulator's joint quantities (q, q', torques), its matrices (M, C) and its state (q, q').
JointVector: TypeAlias = Float[Array, " n"]
JointMatrix: TypeAlias = Float[Array, "n n"]
JointState: TypeAlias = Float[Array, " 2*n"]
Signal: TypeAlias = Float[Array, " time"]
BoolScalar: TypeAlias = Bool[Array, ""]
IntScalar: TypeAlias = Int[Array, ""]
#: A point given as a sequence of floats or an array (box corners, initial states).
BoxCorner: TypeAlias = Sequence[float] | Float[ArrayLike, " n"]

__all__ = [
    "BoolScalar",
    "BoxCorner",
    "IntScalar",
    "JointMatrix",
    "JointState",
    "JointVector",
    "Scalar",
    "ScalarLike",
    "Signal",
    "State",
]
