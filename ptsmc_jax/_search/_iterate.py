"""The abstract search method and the one loop that drives every method (optimistix's
``_iterate.py`` for searches).

A method is an object with ``init / ask / tell / terminate`` over a typed state: ``ask``
proposes a batch of candidates, ``tell`` takes their badness (the objective oriented so that
larger is worse: the loop maximises it) and, for gradient methods, its gradient with respect to
the candidate; ``terminate`` says whether the method has finished before the budget is spent.
`run_search` asks, evaluates through a caller-given ``evaluate``, stores each batch in a
`ChunkStore`, tells, and returns a `Solution`. Every method is deterministic given its seed and
its told values, so an interrupted run is resumed by replaying the stored batches through
``ask``/``tell`` (the loop checks the replayed candidates are the stored ones) instead of
evaluating them again: one way to resume for every method and every workflow (the worst-case
search, every tuner).
"""

import abc
import dataclasses
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from .._core._validation import check_integer
from .._execute import AbstractProgress, ChunkStore, NoProgress, read_arrays

#: Badness used in place of ``inf`` (a divergence, a never-settled state) where arithmetic
#: needs a finite number (CMA-ES's ranking, a simplex, a gradient step's selection).
FINITE_WORST = 1e12


def finite_badness(badness: np.ndarray) -> np.ndarray:
    """``badness`` with NaN the best finite value (``-FINITE_WORST``) and ``±inf`` finite."""
    return np.nan_to_num(
        np.asarray(badness, dtype=np.float64),
        nan=-FINITE_WORST,
        posinf=FINITE_WORST,
        neginf=-FINITE_WORST,
    )


class AbstractSearch(abc.ABC):
    """A search method (`run_search` drives it). ``needs_gradient``: `tell` wants the
    gradient of the (smooth surrogate's) badness. States are NamedTuples of arrays and
    numbers; ``generation`` counts the batches told so far."""

    needs_gradient: bool = False
    name: str = "search"

    def wants_gradient(self, state: Any) -> bool:
        """Whether the next batch's `tell` needs gradients (``needs_gradient``, unless a
        method decides per batch, as `Hybrid` does)."""
        return self.needs_gradient

    @abc.abstractmethod
    def init(self, seed: int, dims: int) -> Any:
        """The method's state before the first batch."""

    @abc.abstractmethod
    def ask(self, state: Any, generation: int) -> tuple[np.ndarray, Any]:
        """The next batch of candidates, shape ``(batch, dims)``."""

    def clock(self, state: Any, elapsed_s: float) -> Any:
        """The state told the search's wall time before a batch is asked (``elapsed_s``
        seconds since the search started, summed over an interrupted run and its resumption).
        Ignored by default; `Hybrid` with a ``time_limit`` splits its stages by it. On a
        resumed run `run_search` passes the time each stored batch was asked at, so a method
        that decides by the clock asks the stored batches again."""
        return state

    def hints(self, state: Any, generation: int) -> dict[str, Any]:
        """What ``evaluate`` needs beyond the candidates (keyword arguments; none by default,
        `Descent` passes its step and the surrogate's ``epsilon``)."""
        return {}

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

    def terminate(self, state: Any) -> bool:
        """Whether the method has finished (before the budget is spent): never by default."""
        return False

    def step_finished(self, state: Any) -> bool:
        """Whether the last `tell` ended one step of the method (a generation, an iteration of
        the simplex, an optimiser step): a tuning history has one row per step."""
        return True

    def describe(self) -> dict[str, Any]:
        """The method and its options, for worst.json."""
        fields = dataclasses.asdict(self) if dataclasses.is_dataclass(self) else {}  # pyright: ignore
        return {"method": self.name, **fields}


#: The columns of a stored batch that hold the search's clock when it was asked and when its
#: evaluation ended (`AbstractSearch.clock`; a resumed run's clock and time limit go on from
#: the stored times).
CLOCK = ("asked_at_s", "evaluated_at_s")

#: The result codes of `Solution.result` and what they mean.
RESULTS = {
    "budget": "the budget of evaluations was spent",
    "terminated": "the method finished before the budget was spent",
    "time_limit": "the time limit passed",
}


@dataclasses.dataclass(frozen=True)
class Solution:
    """What `run_search` returns (optimistix's ``Solution``): ``value``, the best objective
    value found (in the objective's own sense) at ``candidate``; ``result``, a key of
    `RESULTS`; every candidate evaluated, its badness (larger is worse) and objective value,
    in order; the history of the best value after each batch (``evaluations``,
    ``wall_time_s``, ``best_value``); ``stats`` (evaluations, batches, batches replayed from
    the store) and the method's final ``state``."""

    value: float
    candidate: np.ndarray
    result: str
    candidates: np.ndarray
    badness: np.ndarray
    values: np.ndarray
    history: dict[str, np.ndarray]
    stats: dict[str, int]
    state: Any

    @property
    def evaluations(self) -> int:
        """The evaluations used (a gradient batch costs two per candidate)."""
        return self.stats["evaluations"]

    @property
    def resumed_batches(self) -> int:
        """The batches replayed from the store instead of evaluated."""
        return self.stats["resumed_batches"]


#: The name under which the worst-case search first knew `Solution`.
SearchRun = Solution

#: ``evaluate(candidates, with_gradient, **hints)``: one row of outputs per candidate.
Evaluate = Callable[..., Mapping[str, np.ndarray]]
#: ``on_batch(generation, candidates, outputs, state)``, after each batch is told.
OnBatch = Callable[[int, np.ndarray, Mapping[str, np.ndarray], Any], None]


def stored_batches(store: ChunkStore) -> dict[int, dict[str, np.ndarray]]:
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
    evaluate: Evaluate,
    *,
    dims: int,
    budget: int | None,
    seed: int = 0,
    store: ChunkStore | None = None,
    progress: AbstractProgress | None = None,
    time_limit: float | None = None,
    sense: int = 1,
    description: str = "search",
    on_batch: OnBatch | None = None,
) -> Solution:
    """The one loop of every search method: ``ask`` a batch, evaluate it, store it, ``tell``
    it, until the method terminates, ``budget`` evaluations are used (``None``: no budget,
    the method must terminate) or ``time_limit`` seconds passed.

    ``evaluate(candidates, with_gradient, **hints)`` (``hints``: `AbstractSearch.hints`)
    returns a dict of arrays with one row per candidate, holding at least ``badness``
    (larger is worse) and ``value`` (the objective reported) and, when asked, ``gradient`` (of
    the badness); anything else it returns is stored with the batch. A batch that needs
    gradients costs two evaluations per candidate. With a `ChunkStore` every batch is written
    as it comes, and a restarted run replays the stored batches through ``ask``/``tell``
    (checking the candidates are the stored ones) instead of evaluating them again, so it
    ends where an uninterrupted run would. The search's clock, which ``time_limit`` bounds
    and `AbstractSearch.clock` tells the method, counts the interrupted run's time too (stored
    with every batch). ``on_batch(generation, candidates, outputs,
    state)`` is called after each batch is told (evaluated or replayed), with the state
    after the tell.
    """
    if budget is not None:
        check_integer("budget", budget, lower=1)
    progress = NoProgress() if progress is None else progress
    start = time.perf_counter()
    state = method.init(int(seed), int(dims))
    stored = {} if store is None else stored_batches(store)
    columns: dict[str, list[np.ndarray]] = {"candidates": [], "badness": [], "values": []}
    history: dict[str, list[float]] = {"evaluations": [], "wall_time_s": [], "best_value": []}
    evaluations, generation, best, replayed = 0, 0, -np.inf, 0
    elapsed = 0.0  # the search's clock at this run's start: an interrupted run's time
    result = "budget"
    progress.start(0 if budget is None else int(budget), 0, description)
    try:
        while budget is None or evaluations < budget:
            if method.terminate(state):
                result = "terminated"
                break
            now = elapsed + time.perf_counter() - start
            if time_limit is not None and now > time_limit:
                result = "time_limit"
                break
            replay = stored.get(generation, {})
            if CLOCK[0] in replay:
                # the interrupted run's clock, so that a method deciding by it asks the stored
                # batch again
                now = float(replay[CLOCK[0]][0])
            state = method.clock(state, now)
            candidates, state = method.ask(state, generation)
            gradient_step = method.wants_gradient(state)
            cost = 2 if gradient_step else 1
            room = len(candidates) if budget is None else (budget - evaluations) // cost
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
                replayed += 1
                if CLOCK[1] in outputs:  # the search's clock goes on from the stored batch's end
                    elapsed = float(outputs[CLOCK[1]][0]) - (time.perf_counter() - start)
            else:
                hints = method.hints(state, generation)
                outputs = dict(evaluate(candidates, gradient_step, **hints))
                outputs["candidates"] = candidates
                outputs[CLOCK[0]] = np.full(len(candidates), now)
                outputs[CLOCK[1]] = np.full(len(candidates), elapsed + time.perf_counter() - start)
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
            if not truncated:
                state = method.tell(state, generation, candidates, badness, gradients)
            if on_batch is not None:
                on_batch(generation, candidates, outputs, state)
            if truncated:
                break
            generation += 1
    finally:
        progress.close()
    if not columns["candidates"]:
        raise ValueError(f"{description}: the method stopped before its first batch")
    all_candidates = np.concatenate(columns["candidates"])
    all_badness = np.concatenate(columns["badness"])
    all_values = np.concatenate(columns["values"])
    worst = int(np.argmax(np.nan_to_num(all_badness, nan=-np.inf)))
    return Solution(
        value=float(all_values[worst]),
        candidate=all_candidates[worst],
        result=result,
        candidates=all_candidates,
        badness=all_badness,
        values=all_values,
        history={key: np.asarray(v) for key, v in history.items()},
        stats={
            "evaluations": int(evaluations),
            "batches": len(columns["candidates"]),
            "resumed_batches": replayed,
        },
        state=state,
    )
