"""The search methods of `tune` on its tuning problem, and its adversary.

Every tuner is a method of the one search family (`ptsmc_jax._search`), driven by the one
loop `run_search` over the unconstrained parameters ``u`` (so every candidate satisfies the
same constraints); this module says what a batch of candidates costs:

- `Descent` (``method="gradient"``): the candidate is the current ``u``; its evaluation is the
  smooth surrogate's batch loss at the step's ``epsilon`` and its gradient (per-state
  gradients, the spike filter and the risk combined in `_loss_and_gradient`); ``tell``
  applies the optax update behind ``optax.apply_if_finite``.
- `CMAES` off the unit cube (``"cmaes"``) and `NelderMead` (``"nelder-mead"``): candidates are
  ``u`` themselves, each evaluated by the batch loss of the *discontinuous* loop (no gradient,
  hence no surrogate), a whole population in one vmapped rollout.
- A unit-cube method (`RandomSearch` ``"random"`` / ``"sobol"``, `GradientAscent`
  ``"gradient-ascent"``, `Hybrid` ``"hybrid"``, or any method with ``unit_cube=True``) searches
  the box ``u0 ± sigma`` (``TuneConfig.sigma``) around the initial parameters: a point ``c`` of
  the cube is ``u = u0 + sigma (2 c - 1)``; a gradient it asks for is the surrogate's at
  ``epsilon_end``.

The adversary (`adversarial_scenarios`) is `worst_case` against the current gains.
"""

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._execute import AbstractBackend
from .._loop._closed_loop import ClosedLoop
from .._loop._options import RolloutOptions
from .._loop._params import to_constrained
from .._scenarios._scenario import scenario_from_record
from .._search import (
    CMAES,
    FINITE_WORST,
    AbstractSearch,
    Descent,
    GradientAscent,
    Hybrid,
    NelderMead,
    RandomSearch,
)
from ._risk import cvar, risk_value
from ._tune_config import OPTIMIZERS, TuneConfig
from ._tuning_loss import _loss_and_gradient, _per_state, _RolloutSpec
from ._worst_case import worst_case

#: The names `tune` knows (``method=``); ``TuneConfig.method`` holds the first three.
TUNE_SEARCHES = ("gradient", "cmaes", "nelder-mead", "random", "sobol", "gradient-ascent", "hybrid")


def finite_loss(values: np.ndarray) -> np.ndarray:
    """Losses with NaN (a diverged rollout) and inf made the worst finite value, so that
    rankings and simplex arithmetic stay defined."""
    values = np.asarray(values, dtype=np.float64)
    return np.where(np.isfinite(values), values, FINITE_WORST)


@dataclasses.dataclass
class TuningProblem:
    """The losses of one tuning run: the system, its tuned ``names``, their ``bounds`` and
    ``initial_values`` (``u0`` unconstrained), the training ``train`` (it grows with
    adversarial rounds) and held-out batches, the static ``spec`` of the loss rollout, the
    CVaR level ``alpha`` and where it is computed (``backend``, ``chunk_size``; ``runners``
    keeps the compiled evaluations)."""

    system: ClosedLoop
    config: TuneConfig
    names: tuple[str, ...]
    bounds: dict[str, float]
    initial_values: dict[str, float]
    u0: Any
    alpha: float
    train: Any
    heldout: Any
    spec: _RolloutSpec
    chunk_size: int | None
    sampler: Any = None  # the ScenarioSampler of a scenario run
    space: Any = None  # where the adversary searches
    backend: AbstractBackend | None = None
    runners: dict = dataclasses.field(default_factory=dict)

    @property
    def smoothing(self) -> Any:
        return jnp.asarray(self.config.friction_smoothing, dtype=float)

    def values(self, u: Any) -> dict[str, float]:
        """The constrained gains of ``u``."""
        constrained = to_constrained(self.system, self.names, jnp.asarray(u), self.bounds)
        return {key: float(v) for key, v in constrained.items()}

    def gradient(self, u: Any, epsilon: float, train: Any = None):
        """``(batch loss, gradient, states dropped)`` of the surrogate at ``epsilon``."""
        return _loss_and_gradient(
            u,
            jnp.asarray(epsilon, dtype=float),
            self.smoothing,
            self.system,
            self.train if train is None else train,
            self.spec,
            self.backend,
            self.chunk_size,
            self.runners,
            self.alpha,
        )

    def losses(self, candidates: np.ndarray) -> np.ndarray:
        """The discontinuous batch loss (its risk) of each candidate row of ``u``."""
        (losses,) = _per_state(
            "population",
            jnp.asarray(candidates, dtype=jnp.asarray(self.u0).dtype),
            jnp.asarray(self.config.epsilon_end, dtype=float),
            self.smoothing,
            self.system,
            self.train,
            self.spec._replace(smooth=False),
            self.backend,
            self.chunk_size,
            self.runners,
        )
        # (states, candidates): the risk of each candidate's column
        alpha = self.alpha
        return np.asarray(jax.vmap(lambda column: cvar(column, alpha), in_axes=1)(losses))

    def surrogate_loss(self, u: Any, states: Any, epsilon: Any) -> float:
        """The surrogate's batch risk at ``epsilon`` on ``states``."""
        (values,) = _per_state(
            "loss",
            u,
            epsilon,
            self.smoothing,
            self.system,
            states,
            self.spec,
            self.backend,
            self.chunk_size,
            self.runners,
        )
        return risk_value(np.asarray(values), self.alpha)


@dataclasses.dataclass(frozen=True)
class TuningSearch:
    """A search method set up on a tuning problem: ``method``, its ``budget`` (``None``: the
    method terminates) and, for a unit-cube method, the half-width ``box`` of the box
    ``u0 ± box`` it searches (``None``: it moves ``u`` itself)."""

    method: AbstractSearch
    budget: int | None
    box: float | None = None

    @property
    def descends(self) -> bool:
        """Whether this is the gradient tuner (`Descent`): rows are its steps."""
        return isinstance(self.method, Descent)

    def to_u(self, candidates: np.ndarray, u0: Any) -> np.ndarray:
        """The unconstrained parameters of candidate rows."""
        if self.box is None:
            return np.asarray(candidates, dtype=np.float64)
        return np.asarray(u0, np.float64) + self.box * (2.0 * np.asarray(candidates) - 1.0)


def _batch_cost(method: AbstractSearch) -> int:
    """The evaluations of one batch of ``method`` (a gradient batch costs two)."""
    if isinstance(method, CMAES):
        return method.population_size
    if isinstance(method, RandomSearch):
        return method.batch_size
    if isinstance(method, GradientAscent):
        return 2 * method.starts
    return 1


def tuning_search(
    method: str | AbstractSearch,
    config: TuneConfig,
    u0: Any,
    optimizer: optax.GradientTransformation | None = None,
    epsilon_schedule: optax.Schedule | None = None,
) -> TuningSearch:
    """The search of ``tune(..., method=...)``: a name of `TUNE_SEARCHES` with the options
    of ``config`` (``steps``, ``population_size``, ``sigma``, the optimiser and the
    ``epsilon`` schedule), or a method object, whose unset start (`Descent.initial`,
    `CMAES.mean`, `NelderMead.initial`) becomes ``u0``."""
    steps, population, sigma = config.steps, config.population_size, float(config.sigma)
    schedule = config.epsilon_schedule() if epsilon_schedule is None else epsilon_schedule
    start = tuple(float(v) for v in np.asarray(u0, dtype=np.float64))
    if isinstance(method, str):
        if method not in TUNE_SEARCHES:
            raise ValueError(
                f"method = {method!r} is not allowed: use one of {', '.join(TUNE_SEARCHES)}, "
                "or a search method (ptsmc_jax.CMAES(...), ...)"
            )
        base = OPTIMIZERS[config.optimizer](config.learning_rate)
        named: dict[str, Any] = {
            "gradient": lambda: Descent(
                steps=steps, optimizer=base if optimizer is None else optimizer, name="gradient"
            ),
            "cmaes": lambda: CMAES(
                population_size=population, sigma=sigma, unit_cube=False, name="cmaes"
            ),
            "nelder-mead": lambda: NelderMead(iterations=steps, sigma=sigma),
            "random": lambda: RandomSearch(batch_size=population),
            "sobol": lambda: RandomSearch(batch_size=population, design="sobol", name="sobol"),
            "gradient-ascent": lambda: GradientAscent(starts=population),
            "hybrid": lambda: Hybrid(budget=max(steps, 1) * population, batch_size=population),
        }
        method = named[method]()
    if not isinstance(method, AbstractSearch):
        raise ValueError(
            f"method = {method!r} is not allowed: give a name ({', '.join(TUNE_SEARCHES)}) or "
            "a search method of ptsmc_jax (CMAES, NelderMead, Descent, ...)"
        )
    cube = getattr(method, "unit_cube", True)
    if isinstance(method, Descent) and method.epsilon is None:
        method = dataclasses.replace(method, epsilon=schedule)
    if isinstance(method, Descent | NelderMead) and method.initial is None and not cube:
        method = dataclasses.replace(method, initial=jnp.asarray(u0))
    if isinstance(method, CMAES) and method.mean is None and not cube:
        method = dataclasses.replace(method, mean=start)
    if isinstance(method, NelderMead) and method.iterations is None:
        method = dataclasses.replace(method, iterations=steps)
    budget = None
    if isinstance(method, Hybrid):
        budget = method.budget
    elif not isinstance(method, Descent | NelderMead):
        budget = max(steps, 1) * _batch_cost(method)
    return TuningSearch(method, budget, box=sigma if cube else None)


def adversarial_scenarios(
    system: Any,
    space: Any,
    *,
    adversarial: Any,
    seed: int,
    options: RolloutOptions,
) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, Any]]:
    """The ``adversarial.add`` worst distinct scenarios `worst_case` finds against ``system``
    (the current gains, discontinuous) in ``space`` (a `ScenarioSampler`): ``(initial states
    (k, state), {leaf: (k,) values}, what the search found)``."""
    result = worst_case(
        system,
        space,
        objective=adversarial.objective,
        method=adversarial.method,
        budget=adversarial.budget,
        seed=int(seed),
        batch_size=adversarial.batch_size,
        options=options,
    )
    found = [result.scenario] + [entry["scenario"] for entry in result.next_worst]
    found = found[: adversarial.add]
    parsed = [scenario_from_record(point, system.state_names) for point in found]
    states = np.stack([state for state, _ in parsed]).astype(np.float64)
    names = list(parsed[0][1])
    values = {
        name: np.asarray([leaves[name] for _, leaves in parsed], np.float64) for name in names
    }
    info = {
        "objective": result.objective,
        "value": result.value,
        "diverged": result.diverged,
        "evaluations": result.evaluations,
        "scenarios": found,
    }
    return states, values, info


def round_arrays(states: np.ndarray, values: Mapping[str, np.ndarray], info: str) -> dict:
    """An adversarial round as the arrays stored with its step's batch (`restore_round`
    inverts it): the found states, each leaf's values, and the round's record as JSON."""
    arrays: dict[str, np.ndarray] = {
        "adversary_states": np.asarray(states),
        "adversary_names": np.asarray(list(values), dtype=str),
        "adversary_round": np.asarray(info),
    }
    for i, column in enumerate(values.values()):
        arrays[f"adversary_parameter_{i}"] = np.asarray(column, dtype=np.float64)
    return arrays


def restore_round(outputs: Mapping[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The found states and leaf values of a stored round."""
    names = [str(name) for name in np.atleast_1d(outputs["adversary_names"])]
    values = {name: np.asarray(outputs[f"adversary_parameter_{i}"]) for i, name in enumerate(names)}
    return np.asarray(outputs["adversary_states"]), values
