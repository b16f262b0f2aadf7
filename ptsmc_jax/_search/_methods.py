"""Search methods of the worst-case search, in the manner of optimistix's solvers.

A method is an object with ``init / ask / tell``: ``ask`` proposes a batch of candidates in the
unit cube ``[0, 1]^d`` (the search space scaled to it), ``tell`` takes their badness (the
objective oriented so that larger is worse: the search maximises it) and, for gradient
methods, its gradient with respect to the candidate. One driver (`ptsmc_jax.worst_case`) runs
any method: it evaluates each batch with the executor and never looks inside the method.

Every method is deterministic given its seed, so an interrupted search is resumed by replaying
the stored batches through ``ask``/``tell`` (the driver checks the replayed candidates are the
stored ones) instead of storing the method's state.
"""

import abc
import dataclasses
import functools
import time
import types
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._core._names import SEARCH_METHODS
from .._core._validation import check_integer, check_positive
from .._execute import NoProgress, read_arrays
from .._scenarios._scenario import _sobol, _stream_uniforms

#: Badness used in place of ``inf`` (a divergence, a never-settled state) where arithmetic
#: needs a finite number (CMA-ES's ranking, a gradient step's selection).
FINITE_WORST = 1e12


def _finite(badness: np.ndarray) -> np.ndarray:
    return np.nan_to_num(
        np.asarray(badness, dtype=np.float64),
        nan=-FINITE_WORST,
        posinf=FINITE_WORST,
        neginf=-FINITE_WORST,
    )


class AbstractSearch(abc.ABC):
    """A search method over the unit cube. ``needs_gradient``: `tell` wants the gradient of
    the (smooth surrogate's) badness."""

    needs_gradient: bool = False

    def wants_gradient(self, state: Any) -> bool:
        """Whether the next batch's `tell` needs gradients (``needs_gradient``, unless a
        method decides per batch, as `Hybrid` does)."""
        return self.needs_gradient

    @abc.abstractmethod
    def init(self, seed: int, dims: int) -> Any:
        """The method's state before the first batch."""

    @abc.abstractmethod
    def ask(self, state: Any, generation: int) -> tuple[np.ndarray, Any]:
        """The next batch of candidates, shape ``(batch, dims)`` in ``[0, 1]``."""

    @abc.abstractmethod
    def tell(
        self,
        state: Any,
        generation: int,
        candidates: np.ndarray,
        badness: np.ndarray,
        gradients: np.ndarray | None,
    ) -> Any:
        """The state after the batch's badness (and gradients) are known."""

    def describe(self) -> dict[str, Any]:
        """The method and its options, for worst.json."""
        fields = dataclasses.asdict(self) if dataclasses.is_dataclass(self) else {}  # pyright: ignore
        return {"method": self.name, **fields}

    name: str = "search"


@dataclasses.dataclass
class RandomSearch(AbstractSearch):
    """Batches of ``batch_size`` points, independent uniforms (``design="uniform"``) or the
    successive points of one scrambled Sobol sequence (``"sobol"``): the baseline."""

    batch_size: int = 256
    design: str = "uniform"
    name: str = "random"

    def __post_init__(self):
        check_integer("batch_size", self.batch_size, lower=1)
        if self.design not in ("uniform", "sobol"):
            raise ValueError(f"design = {self.design!r} is not allowed: use 'uniform' or 'sobol'")

    def init(self, seed: int, dims: int) -> Any:
        """``(seed, dims)``."""
        return {"seed": int(seed), "dims": int(dims)}

    def ask(self, state, generation):
        """Points ``generation * batch_size`` to ``(generation + 1) * batch_size - 1``."""
        start = generation * self.batch_size
        indices = np.arange(start, start + self.batch_size)
        return unit_points(state["seed"], indices, state["dims"], self.design), state

    def tell(self, state, generation, candidates, badness, gradients):
        """Nothing to learn."""
        return state


def unit_points(seed: int, indices: np.ndarray, dims: int, design: str) -> np.ndarray:
    """Points ``indices`` of a uniform (threefry, per index, streams independent of the
    scenario samplers') or scrambled Sobol design: the scenario layer's own designs."""
    if design == "sobol":
        return _sobol(dims, seed, np.asarray(indices))
    return _stream_uniforms(seed, np.asarray(indices), dims, stream=101)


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

    def init(self, seed: int, dims: int) -> Any:
        """evosax's initial state around ``mean``."""
        strategy, params = self._strategy(dims)
        mean = jnp.full((dims,), 0.5) if self.mean is None else jnp.asarray(self.mean, float)
        key = jax.random.key(int(seed))
        with jax.numpy_dtype_promotion("standard"):
            es_state = strategy.init(key, mean, params)
        # evosax's initial state has weakly typed leaves, the state after a tell does not:
        # strong types here, or the jitted ask and tell compile again on generations 1 and 2.
        es_state = jax.tree.map(lambda leaf: jnp.asarray(leaf, dtype=leaf.dtype), es_state)
        return {"seed": int(seed), "dims": dims, "es": es_state}

    def ask(self, state, generation):
        """A population drawn from the current distribution, projected onto the cube."""
        strategy, params = self._strategy(state["dims"])
        key = jax.random.fold_in(jax.random.key(state["seed"]), 2 * generation)
        with jax.numpy_dtype_promotion("standard"):
            population, es_state = strategy.ask(key, state["es"], params)
        candidates = np.asarray(population, dtype=np.float64)
        if self.unit_cube:
            candidates = np.clip(candidates, 0.0, 1.0)
        return candidates, {**state, "es": es_state}

    def tell(self, state, generation, candidates, badness, gradients):
        """evosax minimises: it is told ``-badness`` (``inf`` made finite)."""
        strategy, params = self._strategy(state["dims"])
        key = jax.random.fold_in(jax.random.key(state["seed"]), 2 * generation + 1)
        fitness = jnp.asarray(-_finite(badness))
        with jax.numpy_dtype_promotion("standard"):
            population = jnp.asarray(candidates)
            es_state, _ = strategy.tell(key, population, fitness, state["es"], params)
        return {**state, "es": es_state}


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

    def init(self, seed: int, dims: int) -> Any:
        """The starting points and Adam's state."""
        if self.initial is not None:
            points = np.clip(np.asarray(self.initial, dtype=np.float64), 0.0, 1.0)
        else:
            points = unit_points(int(seed), np.arange(self.starts), dims, "uniform")
        optimizer = optax.adam(self.learning_rate)
        with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counts and floats
            return {"points": points, "opt": optimizer.init(jnp.asarray(points))}

    def ask(self, state, generation):
        """The current points."""
        return state["points"], state

    def tell(self, state, generation, candidates, badness, gradients):
        """One Adam step up the gradient of the badness, then projection onto the cube (a
        point with a non-finite gradient stays where it is)."""
        assert gradients is not None
        gradients = np.where(np.isfinite(gradients), gradients, 0.0)
        optimizer = optax.adam(self.learning_rate)
        with jax.numpy_dtype_promotion("standard"):
            updates, opt = optimizer.update(jnp.asarray(-gradients), state["opt"])
        points = np.clip(np.asarray(candidates) + np.asarray(updates), 0.0, 1.0)
        return {"points": points, "opt": opt}


@dataclasses.dataclass
class Hybrid(AbstractSearch):
    """Screen by sampling, then refine: ``screen`` of the budget on uniform batches of
    ``batch_size``, ``cmaes`` on CMA-ES started at the best screened point (``sigma``), the
    rest on gradient ascent from the ``starts`` best points found so far (default
    ``batch_size``, so every stage evaluates batches of one shape and compiles once)."""

    budget: int = 1024
    batch_size: int = 64
    screen: float = 0.5
    cmaes: float = 0.3
    sigma: float = 0.1
    starts: int | None = None
    learning_rate: float = 0.02
    name: str = "hybrid"

    def __post_init__(self):
        check_integer("budget", self.budget, lower=1)
        check_integer("batch_size", self.batch_size, lower=2)
        if not (0 < self.screen <= 1 and 0 <= self.cmaes <= 1 - self.screen + 1e-12):
            raise ValueError(
                f"screen = {self.screen}, cmaes = {self.cmaes} are not allowed: they are shares "
                "of the budget with 0 < screen and screen + cmaes <= 1"
            )

    def init(self, seed: int, dims: int) -> Any:
        """Stage 1's state; the best points seen are kept for the later stages."""
        screen = RandomSearch(batch_size=self.batch_size)
        return {
            "seed": int(seed),
            "dims": dims,
            "stage": "screen",
            "used": 0,
            "sub": screen,
            "sub_state": screen.init(seed, dims),
            "sub_generation": 0,
            "seen": np.zeros((0, dims)),
            "seen_badness": np.zeros((0,)),
        }

    def wants_gradient(self, state) -> bool:
        """Only the last stage's batches are gradient steps."""
        return state["stage"] == "gradient"

    def ask(self, state, generation):
        """The current stage's batch (moving on to the next stage when its share is used)."""
        state = self._advance(state)
        candidates, sub_state = state["sub"].ask(state["sub_state"], state["sub_generation"])
        return candidates, {**state, "sub_state": sub_state}

    def _advance(self, state):
        used, budget = state["used"], self.budget
        if state["stage"] == "screen" and used >= self.screen * budget:
            best = state["seen"][int(np.argmax(_finite(state["seen_badness"])))]
            if self.cmaes > 0:
                method: AbstractSearch = CMAES(
                    population_size=self.batch_size, sigma=self.sigma, mean=tuple(best.tolist())
                )
                return self._start(state, "cmaes", method)
            state = {**state, "stage": "cmaes"}
        if state["stage"] == "cmaes" and used >= (self.screen + self.cmaes) * budget:
            starts = self.batch_size if self.starts is None else self.starts
            order = np.argsort(-_finite(state["seen_badness"]))[:starts]
            method = GradientAscent(
                starts=len(order),
                learning_rate=self.learning_rate,
                initial=state["seen"][order],
            )
            return self._start(state, "gradient", method)
        return state

    def _start(self, state, stage: str, method: AbstractSearch):
        seed = state["seed"] + {"cmaes": 1, "gradient": 2}[stage]
        return {
            **state,
            "stage": stage,
            "sub": method,
            "sub_state": method.init(seed, state["dims"]),
            "sub_generation": 0,
        }

    def tell(self, state, generation, candidates, badness, gradients):
        """Tell the current stage; remember every point and its badness."""
        sub_state = state["sub"].tell(
            state["sub_state"], state["sub_generation"], candidates, badness, gradients
        )
        return {
            **state,
            "sub_state": sub_state,
            "sub_generation": state["sub_generation"] + 1,
            "used": state["used"] + len(candidates) * (2 if gradients is not None else 1),
            "seen": np.concatenate([state["seen"], candidates]),
            "seen_badness": np.concatenate([state["seen_badness"], badness]),
        }

    def describe(self) -> dict[str, Any]:
        """The stages' shares and options."""
        return {
            "method": self.name,
            **{k: getattr(self, k) for k in ("budget", "batch_size", "screen", "cmaes", "sigma")},
            "starts": self.starts,
            "learning_rate": self.learning_rate,
        }


METHODS = SEARCH_METHODS


def make_method(name: str, *, budget: int, batch_size: int) -> AbstractSearch:
    """The method called ``name`` with ``batch_size`` candidates per batch."""
    if name == "random":
        return RandomSearch(batch_size=batch_size)
    if name == "sobol":
        return RandomSearch(batch_size=batch_size, design="sobol")
    if name == "cmaes":
        return CMAES(population_size=max(2, batch_size))
    if name == "gradient":
        return GradientAscent(starts=batch_size)
    if name == "hybrid":
        return Hybrid(budget=budget, batch_size=max(2, batch_size))
    raise ValueError(f"method = {name!r} is not allowed: use one of {', '.join(METHODS)}")


@dataclasses.dataclass(frozen=True)
class SearchRun:
    """What `run_search` returns: every candidate evaluated (unit cube), its badness (larger
    is worse) and objective value, in order; the history of the best value after each batch
    (``evaluations``, ``wall_time_s``, ``best_value`` in the objective's own sense), the
    evaluations used and the batches reused from the store."""

    candidates: np.ndarray
    badness: np.ndarray
    values: np.ndarray
    history: dict[str, np.ndarray]
    evaluations: int
    resumed_batches: int


def _stored_batches(store: Any) -> dict[int, dict[str, np.ndarray]]:
    """The batches a previous run stored, by batch number, up to the first missing or
    unreadable one (noted: the search recomputes from there)."""
    found: dict[int, dict[str, np.ndarray]] = {}
    generation = 0
    while store.chunk_path(generation).exists():
        try:
            arrays = read_arrays(store.chunk_path(generation))
        except ValueError as error:
            store.progress.note(f"{error}; recomputing from batch {generation}")
            break
        arrays.pop("bounds", None)
        found[generation] = arrays
        generation += 1
    if found:
        store.progress.note(f"resuming: {len(found)} batches reused from {store.folder}")
    return found


def run_search(
    method: AbstractSearch,
    evaluate: Any,
    *,
    dims: int,
    budget: int,
    seed: int = 0,
    store: Any = None,
    progress: Any = None,
    time_limit: float | None = None,
    sense: int = 1,
    description: str = "search",
    on_batch: Any = None,
) -> SearchRun:
    """The one loop of every search method (optimistix's ``iterative_solve`` for searches):
    ``ask`` a batch, evaluate it, store it, ``tell`` it, until ``budget`` evaluations are
    used (or ``time_limit`` seconds passed).

    ``evaluate(candidates, with_gradient)`` returns a dict of arrays with one row per
    candidate, holding at least ``badness`` (larger is worse) and ``value`` (the objective
    reported) and, when asked, ``gradient`` (of the badness, for gradient methods). A batch
    that needs gradients costs two evaluations per candidate. With a `ChunkStore` every batch
    is written as it comes, and a restarted search replays the stored batches through
    ``ask``/``tell`` (checking the candidates are the stored ones) instead of evaluating
    them again, so it ends where an uninterrupted search would. ``on_batch(generation,
    candidates, outputs)`` is called after each batch (evaluated or replayed).
    """
    check_integer("budget", budget, lower=1)
    progress = NoProgress() if progress is None else progress
    start = time.perf_counter()
    state = method.init(int(seed), int(dims))
    stored = {} if store is None else _stored_batches(store)
    columns: dict[str, list[np.ndarray]] = {"candidates": [], "badness": [], "values": []}
    history: dict[str, list[float]] = {"evaluations": [], "wall_time_s": [], "best_value": []}
    evaluations, generation, best = 0, 0, -np.inf
    progress.start(int(budget), 0, description)
    try:
        while evaluations < budget:
            if time_limit is not None and time.perf_counter() - start > time_limit:
                break
            candidates, state = method.ask(state, generation)
            gradient_step = method.wants_gradient(state)
            cost = 2 if gradient_step else 1
            room = (budget - evaluations) // cost
            if room < 1:
                break
            truncated = room < len(candidates)
            candidates = np.asarray(candidates[:room], dtype=np.float64)
            if generation in stored:
                outputs = stored[generation]
                assert store is not None
                if not np.allclose(outputs["candidates"], candidates, rtol=0, atol=1e-12):
                    raise ValueError(
                        f"the stored batch {generation} in {store.folder} is not what this "
                        "search proposes: use another --out or delete the folder"
                    )
            else:
                outputs = dict(evaluate(candidates, gradient_step))
                outputs["candidates"] = candidates
                if store is not None:
                    store.save(generation, 0, len(candidates), outputs)
            badness = np.asarray(outputs["badness"], dtype=np.float64)
            gradients = np.asarray(outputs["gradient"]) if gradient_step else None
            evaluations += cost * len(candidates)
            columns["candidates"].append(candidates)
            columns["badness"].append(badness)
            columns["values"].append(np.asarray(outputs["value"], dtype=np.float64))
            best = max(best, float(np.max(badness)))
            history["evaluations"].append(evaluations)
            history["wall_time_s"].append(time.perf_counter() - start)
            history["best_value"].append(sense * best)
            progress.update(cost * len(candidates))
            if on_batch is not None:
                on_batch(generation, candidates, outputs)
            if truncated:
                break
            state = method.tell(state, generation, candidates, badness, gradients)
            generation += 1
    finally:
        progress.close()
    return SearchRun(
        candidates=np.concatenate(columns["candidates"]),
        badness=np.concatenate(columns["badness"]),
        values=np.concatenate(columns["values"]),
        history={key: np.asarray(v) for key, v in history.items()},
        evaluations=int(evaluations),
        resumed_batches=len([g for g in stored if g < generation + 1]),
    )
