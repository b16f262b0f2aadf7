"""The gradient-free tuners of `tune` and its adversary.

``TuneConfig.method = "cmaes"`` and ``"nelder-mead"`` minimise the same batch loss as the
gradient method (the mean or CVaR of the `TuningLoss` over the training scenarios) on the same
unconstrained parameters ``u`` (so every candidate satisfies the same constraints), but of the
*discontinuous* loop: they need no gradient, hence no smooth surrogate.

- CMA-ES is the worst-case search's `CMAES` (evosax) off the unit cube, driven by the one
  search loop `run_search`: one generation evaluates its whole population on the whole batch
  in one vmapped rollout, and a run resumes by replaying its stored generations.
- Nelder-Mead is ``scipy.optimize.minimize(method="Nelder-Mead")``, one batch rollout per
  evaluation of the simplex; a run resumes by replaying its stored evaluations (scipy is
  deterministic given them).

The adversary (`adversarial_scenarios`) is `worst_case` against the current gains.
"""

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .._loop._options import RolloutOptions
from .._scenarios._scenario import scenario_from_record
from .._search._methods import CMAES, FINITE_WORST, _stored_batches, run_search
from ._worst_case import worst_case

#: ``losses(candidates)``: the batch loss of each row of ``(k, n)`` unconstrained candidates.
BatchLoss = Callable[[np.ndarray], np.ndarray]
#: ``on_step(step, best_loss, best_u)``, called once per generation or iteration.
StepHook = Callable[[int, float, np.ndarray], None]


@dataclasses.dataclass(frozen=True)
class GradientFreeRun:
    """What a gradient-free tuner returns: the best candidate and its loss, the evaluations
    (batch rollouts) it used, and the evaluations reused from a stored run."""

    u: np.ndarray
    loss: float
    evaluations: int
    resumed: int


def _finite_loss(values: np.ndarray) -> np.ndarray:
    """Losses with NaN (a diverged rollout) and inf made the worst finite value, so that
    rankings and simplex arithmetic stay defined."""
    values = np.asarray(values, dtype=np.float64)
    return np.where(np.isfinite(values), values, FINITE_WORST)


def cmaes(
    losses: BatchLoss,
    u0: np.ndarray,
    *,
    generations: int,
    population_size: int,
    sigma: float,
    seed: int,
    store: Any = None,
    on_step: StepHook | None = None,
) -> GradientFreeRun:
    """CMA-ES from the mean ``u0`` with width ``sigma`` (in the units of ``u``: log-gains for
    positive gains), ``generations`` populations of ``population_size``. evosax's CMA-ES
    ranks by the loss; the best candidate ever evaluated is returned."""
    method = CMAES(
        population_size=population_size,
        sigma=float(sigma),
        mean=tuple(float(v) for v in u0),
        name="cmaes",
        unit_cube=False,
    )
    best = {"loss": math.inf, "u": np.asarray(u0, dtype=np.float64)}

    def evaluate(candidates: np.ndarray, with_gradient: bool) -> dict[str, np.ndarray]:
        values = np.asarray(losses(candidates), dtype=np.float64)
        return {"badness": -_finite_loss(values), "value": values}

    def on_batch(generation: int, candidates: np.ndarray, outputs: dict[str, np.ndarray]):
        values = _finite_loss(outputs["value"])
        j = int(np.argmin(values))
        if values[j] < best["loss"]:
            best["loss"], best["u"] = float(values[j]), np.asarray(candidates[j])
        if on_step is not None:
            on_step(generation, best["loss"], best["u"])

    run = run_search(
        method,
        evaluate,
        dims=len(u0),
        budget=int(generations) * int(population_size),
        seed=int(seed),
        store=store,
        sense=-1,
        description="cmaes",
        on_batch=on_batch,
    )
    return GradientFreeRun(best["u"], best["loss"], run.evaluations, run.resumed_batches)


def nelder_mead(
    losses: BatchLoss,
    u0: np.ndarray,
    *,
    iterations: int,
    sigma: float,
    store: Any = None,
    on_step: StepHook | None = None,
) -> GradientFreeRun:
    """scipy's Nelder-Mead from the simplex ``u0``, ``u0 + sigma e_i`` for at most
    ``iterations`` iterations (the tolerances are tiny, so the budget is what stops it). Each
    evaluation is one batch rollout; with a ``store`` each is written as it comes and a
    restarted run replays them."""
    from scipy.optimize import minimize

    u0 = np.asarray(u0, dtype=np.float64)
    stored = {} if store is None else _stored_batches(store)
    state = {"count": 0, "resumed": 0, "loss": math.inf, "u": u0, "iteration": 0}

    def objective(u: np.ndarray) -> float:
        index = state["count"]
        state["count"] += 1
        candidate = np.asarray(u, dtype=np.float64)[None, :]
        if index in stored and np.allclose(stored[index]["candidates"], candidate, 0, 1e-12):
            value = np.asarray(stored[index]["value"], dtype=np.float64)
            state["resumed"] += 1
        else:
            value = np.asarray(losses(candidate), dtype=np.float64)
            if store is not None:
                store.save(index, 0, 1, {"candidates": candidate, "value": value})
        loss = float(_finite_loss(value)[0])
        if loss < state["loss"]:
            state["loss"], state["u"] = loss, candidate[0]
        return loss

    def callback(intermediate_result: Any) -> None:
        if on_step is not None:
            on_step(state["iteration"], state["loss"], state["u"])
        state["iteration"] += 1

    simplex = np.vstack([u0, u0 + float(sigma) * np.eye(u0.size)])
    minimize(
        objective,
        u0,
        method="Nelder-Mead",
        callback=callback,
        options={
            "maxiter": int(iterations),
            "maxfev": 10**9,
            "xatol": 1e-12,
            "fatol": 1e-14,
            "initial_simplex": simplex,
        },
    )
    return GradientFreeRun(state["u"], state["loss"], state["count"], state["resumed"])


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
