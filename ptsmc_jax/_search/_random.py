"""Random search: independent uniforms or one scrambled Sobol sequence, the baseline."""

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from .._core._validation import check_integer
from .._scenarios._scenario import _sobol, _stream_uniforms
from ._iterate import AbstractSearch


def unit_points(seed: int, indices: np.ndarray, dims: int, design: str) -> np.ndarray:
    """Points ``indices`` of a uniform (threefry, per index, streams independent of the
    scenario samplers') or scrambled Sobol design: the scenario layer's own designs."""
    if design == "sobol":
        return _sobol(dims, seed, np.asarray(indices))
    return _stream_uniforms(seed, np.asarray(indices), dims, stream=101)


class RandomState(NamedTuple):
    seed: int
    dims: int


@dataclasses.dataclass
class RandomSearch(AbstractSearch):
    """Batches of ``batch_size`` points of the unit cube, independent uniforms
    (``design="uniform"``) or the successive points of one scrambled Sobol sequence
    (``"sobol"``)."""

    batch_size: int = 256
    design: str = "uniform"
    name: str = "random"

    def __post_init__(self):
        check_integer("batch_size", self.batch_size, lower=1)
        if self.design not in ("uniform", "sobol"):
            raise ValueError(f"design = {self.design!r} is not allowed: use 'uniform' or 'sobol'")

    def init(self, seed: int, dims: int) -> RandomState:
        """``(seed, dims)``."""
        return RandomState(int(seed), int(dims))

    def ask(self, state: RandomState, generation: int) -> tuple[np.ndarray, RandomState]:
        """Points ``generation * batch_size`` to ``(generation + 1) * batch_size - 1``."""
        start = generation * self.batch_size
        indices = np.arange(start, start + self.batch_size)
        return unit_points(state.seed, indices, state.dims, self.design), state

    def tell(self, state: RandomState, generation, candidates, badness, gradients) -> Any:
        """Nothing to learn."""
        return state
