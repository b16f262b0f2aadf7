"""CMA-ES (evosax): one population is one batch."""

import dataclasses
import functools
import types
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._core._validation import check_integer, check_positive
from ._iterate import AbstractSearch, finite_badness


@functools.cache
def _cma_es(population_size: int, dims: int):
    """evosax's CMA-ES with jitted ``ask``/``tell`` (built once per shape), and its default
    params (the initial width goes in as a parameter, so every width shares the programs)."""
    try:
        from evosax.algorithms import CMA_ES
    except ImportError:  # pragma: no cover (evosax is in the dev and search extras)
        raise ValueError("method 'cmaes' needs evosax: pip install 'ptsmc_jax[search]'") from None
    with jax.numpy_dtype_promotion("standard"):  # evosax mixes bools, ints and floats
        strategy = CMA_ES(population_size=population_size, solution=jnp.zeros(dims))
        params = strategy.default_params
    jitted = types.SimpleNamespace(
        init=jax.jit(strategy.init), ask=jax.jit(strategy.ask), tell=jax.jit(strategy.tell)
    )
    return jitted, params


class CMAESState(NamedTuple):
    seed: int
    dims: int
    es: Any  # evosax's state


@dataclasses.dataclass
class CMAES(AbstractSearch):
    """CMA-ES (``evosax.algorithms.CMA_ES``): one population is one batch. Candidates are
    projected onto the unit cube before they are evaluated and told (``unit_cube=False``:
    they are not, for a search over the real line, as gain tuning's unconstrained
    parameters). ``mean`` (default the cube's centre) and ``sigma`` (in unit-cube lengths)
    set the initial search distribution."""

    population_size: int = 64
    sigma: float = 0.3
    mean: tuple[float, ...] | None = None
    name: str = "cmaes"
    unit_cube: bool = True

    def __post_init__(self):
        check_integer("population_size", self.population_size, lower=2)
        check_positive("sigma", self.sigma)

    def _strategy(self, dims: int):
        strategy, params = _cma_es(self.population_size, dims)
        return strategy, params.replace(std_init=jnp.asarray(float(self.sigma)))

    def init(self, seed: int, dims: int) -> CMAESState:
        """evosax's initial state around ``mean``."""
        strategy, params = self._strategy(dims)
        mean = jnp.full((dims,), 0.5) if self.mean is None else jnp.asarray(self.mean, float)
        key = jax.random.key(int(seed))
        with jax.numpy_dtype_promotion("standard"):
            es_state = strategy.init(key, mean, params)
        # evosax's initial state has weakly typed leaves, the state after a tell does not:
        # strong types here, or the jitted ask and tell compile again on generations 1 and 2.
        es_state = jax.tree.map(lambda leaf: jnp.asarray(leaf, dtype=leaf.dtype), es_state)
        return CMAESState(int(seed), dims, es_state)

    def ask(self, state: CMAESState, generation: int) -> tuple[np.ndarray, CMAESState]:
        """A population drawn from the current distribution, projected onto the cube."""
        strategy, params = self._strategy(state.dims)
        key = jax.random.fold_in(jax.random.key(state.seed), 2 * generation)
        with jax.numpy_dtype_promotion("standard"):
            population, es_state = strategy.ask(key, state.es, params)
        candidates = np.asarray(population, dtype=np.float64)
        if self.unit_cube:
            candidates = np.clip(candidates, 0.0, 1.0)
        return candidates, state._replace(es=es_state)

    def tell(self, state: CMAESState, generation, candidates, badness, gradients) -> CMAESState:
        """evosax minimises: it is told ``-badness`` (``inf`` made finite)."""
        strategy, params = self._strategy(state.dims)
        key = jax.random.fold_in(jax.random.key(state.seed), 2 * generation + 1)
        fitness = jnp.asarray(-finite_badness(badness))
        with jax.numpy_dtype_promotion("standard"):
            population = jnp.asarray(candidates)
            es_state, _ = strategy.tell(key, population, fitness, state.es, params)
        return state._replace(es=es_state)
