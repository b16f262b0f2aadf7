"""Multi-start gradient ascent (optax's Adam) on the smooth surrogate's badness."""

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._core._validation import check_integer, check_positive
from ._iterate import AbstractSearch
from ._random import unit_points


class GradientAscentState(NamedTuple):
    points: np.ndarray
    opt: Any  # Adam's state


@dataclasses.dataclass
class GradientAscent(AbstractSearch):
    """Multi-start gradient ascent with optax's Adam on the smooth surrogate's badness,
    projected onto the unit cube after every step: ``starts`` points (uniform, or given as
    ``initial``) each take one step per batch."""

    starts: int = 16
    learning_rate: float = 0.05
    initial: np.ndarray | None = None
    needs_gradient: bool = True
    name: str = "gradient"

    def __post_init__(self):
        check_integer("starts", self.starts, lower=1)
        check_positive("learning_rate", self.learning_rate)

    def init(self, seed: int, dims: int) -> GradientAscentState:
        """The starting points and Adam's state."""
        if self.initial is not None:
            points = np.clip(np.asarray(self.initial, dtype=np.float64), 0.0, 1.0)
        else:
            points = unit_points(int(seed), np.arange(self.starts), dims, "uniform")
        optimizer = optax.adam(self.learning_rate)
        with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counts and floats
            return GradientAscentState(points, optimizer.init(jnp.asarray(points)))

    def ask(self, state: GradientAscentState, generation: int):
        """The current points."""
        return state.points, state

    def tell(self, state: GradientAscentState, generation, candidates, badness, gradients):
        """One Adam step up the gradient of the badness, then projection onto the cube (a
        point with a non-finite gradient stays where it is)."""
        assert gradients is not None
        gradients = np.where(np.isfinite(gradients), gradients, 0.0)
        optimizer = optax.adam(self.learning_rate)
        with jax.numpy_dtype_promotion("standard"):
            updates, opt = optimizer.update(jnp.asarray(-gradients), state.opt)
        points = np.clip(np.asarray(candidates) + np.asarray(updates), 0.0, 1.0)
        return GradientAscentState(points, opt)
