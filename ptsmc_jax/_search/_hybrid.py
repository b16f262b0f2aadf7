"""Screen by sampling, then refine with CMA-ES, then with gradient ascent."""

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from .._core._validation import check_integer, check_positive
from ._cmaes import CMAES
from ._gradient_ascent import GradientAscent
from ._iterate import AbstractSearch, finite_badness
from ._random import RandomSearch


class HybridState(NamedTuple):
    seed: int
    dims: int
    stage: str  # "screen", "cmaes" or "gradient"
    used: int  # evaluations used so far
    sub: AbstractSearch  # the current stage's method
    sub_state: Any
    sub_generation: int
    seen: np.ndarray  # every point told so far
    seen_badness: np.ndarray
    elapsed_s: float = 0.0  # the search's wall time when the next batch is asked


@dataclasses.dataclass
class Hybrid(AbstractSearch):
    """Screen by sampling, then refine: ``screen`` of the budget on uniform batches of
    ``batch_size``, ``cmaes`` on CMA-ES started at the best screened point (``sigma``), the
    rest on gradient ascent from the ``starts`` best points found so far (default
    ``batch_size``, so every stage evaluates batches of one shape and compiles once).

    With a ``time_limit`` (seconds; ``worst_case(time_limit=...)`` and ``ptsmc worst-case
    --time-limit`` pass theirs) the shares are also shares of that wall time: a stage ends when
    its share of the budget *or* of the time is used, whichever comes first, so a search
    stopped by the clock still refines instead of screening for most of it. Its stages then
    depend on how fast the batches ran; an interrupted search resumes to the same stages all
    the same (`AbstractSearch.clock`)."""

    budget: int = 1024
    batch_size: int = 64
    screen: float = 0.5
    cmaes: float = 0.3
    sigma: float = 0.1
    starts: int | None = None
    learning_rate: float = 0.02
    time_limit: float | None = None
    name: str = "hybrid"

    def __post_init__(self):
        check_integer("budget", self.budget, lower=1)
        check_integer("batch_size", self.batch_size, lower=2)
        if not (0 < self.screen <= 1 and 0 <= self.cmaes <= 1 - self.screen + 1e-12):
            raise ValueError(
                f"screen = {self.screen}, cmaes = {self.cmaes} are not allowed: they are shares "
                "of the budget with 0 < screen and screen + cmaes <= 1"
            )
        if self.time_limit is not None:
            check_positive("time_limit", self.time_limit)

    def init(self, seed: int, dims: int) -> HybridState:
        """Stage 1's state; the best points seen are kept for the later stages."""
        screen = RandomSearch(batch_size=self.batch_size)
        return HybridState(
            seed=int(seed),
            dims=dims,
            stage="screen",
            used=0,
            sub=screen,
            sub_state=screen.init(seed, dims),
            sub_generation=0,
            seen=np.zeros((0, dims)),
            seen_badness=np.zeros((0,)),
        )

    def wants_gradient(self, state: HybridState) -> bool:
        """Only the last stage's batches are gradient steps."""
        return state.stage == "gradient"

    def clock(self, state: HybridState, elapsed_s: float) -> HybridState:
        """Remember the search's wall time (only a ``time_limit`` makes it matter)."""
        return state._replace(elapsed_s=float(elapsed_s))

    def _spent(self, state: HybridState, share: float) -> bool:
        """Whether ``share`` of the budget, or of the time limit, is used."""
        if state.used >= share * self.budget:
            return True
        return self.time_limit is not None and state.elapsed_s >= share * self.time_limit

    def ask(self, state: HybridState, generation: int):
        """The current stage's batch (moving on to the next stage when its share is used)."""
        state = self._advance(state)
        candidates, sub_state = state.sub.ask(state.sub_state, state.sub_generation)
        return candidates, state._replace(sub_state=sub_state)

    def _advance(self, state: HybridState) -> HybridState:
        if state.stage == "screen" and self._spent(state, self.screen):
            best = state.seen[int(np.argmax(finite_badness(state.seen_badness)))]
            if self.cmaes > 0:
                method: AbstractSearch = CMAES(
                    population_size=self.batch_size, sigma=self.sigma, mean=tuple(best.tolist())
                )
                return self._start(state, "cmaes", method)
            state = state._replace(stage="cmaes")
        if state.stage == "cmaes" and self._spent(state, self.screen + self.cmaes):
            starts = self.batch_size if self.starts is None else self.starts
            order = np.argsort(-finite_badness(state.seen_badness))[:starts]
            method = GradientAscent(
                starts=len(order),
                learning_rate=self.learning_rate,
                initial=state.seen[order],
            )
            return self._start(state, "gradient", method)
        return state

    def _start(self, state: HybridState, stage: str, method: AbstractSearch) -> HybridState:
        seed = state.seed + {"cmaes": 1, "gradient": 2}[stage]
        return state._replace(
            stage=stage, sub=method, sub_state=method.init(seed, state.dims), sub_generation=0
        )

    def tell(self, state: HybridState, generation, candidates, badness, gradients):
        """Tell the current stage; remember every point and its badness."""
        sub_state = state.sub.tell(
            state.sub_state, state.sub_generation, candidates, badness, gradients
        )
        return state._replace(
            sub_state=sub_state,
            sub_generation=state.sub_generation + 1,
            used=state.used + len(candidates) * (2 if gradients is not None else 1),
            seen=np.concatenate([state.seen, candidates]),
            seen_badness=np.concatenate([state.seen_badness, badness]),
        )

    def describe(self) -> dict[str, Any]:
        """The stages' shares and options."""
        return {
            "method": self.name,
            **{k: getattr(self, k) for k in ("budget", "batch_size", "screen", "cmaes", "sigma")},
            "starts": self.starts,
            "learning_rate": self.learning_rate,
        } | ({} if self.time_limit is None else {"time_limit": self.time_limit})
