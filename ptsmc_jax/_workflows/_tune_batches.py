"""The training and held-out batches of `tune`: initial states or scenarios, and the
scenarios an adversarial round adds."""

from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._loop._closed_loop import ClosedLoop
from .._scenarios._samplers import AbstractSampler
from .._scenarios._scenario import (
    SINGLE_JOINT_STATE,
    ParameterSampler,
    ScenarioSampler,
    as_scenario_sampler,
    leaves_as_run,
)
from ._tune_config import TuneConfig


def sample_initial_states(config: TuneConfig) -> tuple[Array, Array]:
    """``(training, held_out)`` initial states, uniform in ``config.initial_box``, from two
    independent keys split off ``config.seed`` (the held-out set never enters a gradient)."""
    train_key, heldout_key = jax.random.split(jax.random.PRNGKey(config.seed))
    lower = jnp.asarray(config.initial_box[0], dtype=float)
    upper = jnp.asarray(config.initial_box[1], dtype=float)

    def draw(key, n):
        shape = (n, lower.shape[0])
        return jax.random.uniform(key, shape, dtype=lower.dtype, minval=lower, maxval=upper)

    return draw(train_key, config.batch_size), draw(heldout_key, config.heldout_size)


def sample_scenarios(
    sampler: ScenarioSampler, config: TuneConfig, system: ClosedLoop
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(training, held_out)`` scenarios of ``sampler``: indices ``0 .. batch_size - 1`` and
    the next ``heldout_size`` of the same design and seed (``config.seed``), so the held-out
    scenarios are drawn from the same distribution and never trained on. Initial points in
    error coordinates become plant states with the reference at ``t = 0``. The leaves are
    the values that run (`leaves_as_run`): at the training step ``dt`` for the training
    scenarios, at ``evaluation_dt`` for the held-out ones."""
    count = config.batch_size + config.heldout_size
    drawn = sampler.sample(config.seed, np.arange(count), count)
    points = np.asarray(drawn.initial_state, dtype=np.float64)
    if drawn.coordinates != "state":
        points = points + np.asarray(system.reference_state(0.0), np.float64)

    def part(start: int, stop: int, dt: float) -> dict[str, Any]:
        leaves = {name: values[start:stop] for name, values in drawn.leaves.items()}
        return {
            "initial_states": np.asarray(points[start:stop]),
            "parameters": {
                name: np.asarray(values, dtype=np.float64)
                for name, values in leaves_as_run(leaves, dt).items()
            },
            "seeds": np.asarray(drawn.seed[start:stop], dtype=np.int32),
        }

    return part(0, config.batch_size, config.dt), part(
        config.batch_size, count, config.evaluation_dt
    )


def _as_scenario_sampler(
    scenarios: Any, config: TuneConfig, state_names: Sequence[str] = SINGLE_JOINT_STATE
) -> ScenarioSampler | None:
    """The run's `ScenarioSampler`: as given, or a `ParameterSampler` with initial states
    uniform in ``config.initial_box``; ``None`` for the nominal run."""
    if scenarios is None:
        return None
    if isinstance(scenarios, ParameterSampler):
        return ScenarioSampler(config.box_sampler(state_names), scenarios)
    if isinstance(scenarios, ScenarioSampler | AbstractSampler):
        return as_scenario_sampler(scenarios)
    raise ValueError(
        f"scenarios = {scenarios!r} is not allowed: give a ScenarioSampler, a "
        "ParameterSampler or an initial-state sampler (BoxSampler(), ...)"
    )


def _nominal_batches(config: TuneConfig, as_scenarios: bool):
    train, heldout = sample_initial_states(config)
    if not as_scenarios:
        return train, heldout

    def scenarios(states):
        states = np.asarray(states)
        return {
            "initial_states": states,
            "parameters": {},
            "seeds": np.zeros(len(states), np.int32),
        }

    return scenarios(train), scenarios(heldout)


def _states_of(batch: Any) -> Any:
    return batch["initial_states"] if isinstance(batch, Mapping) else batch


def _append_scenarios(batch: dict[str, Any], states: np.ndarray, values: dict[str, np.ndarray]):
    """The training scenarios with the adversary's found ones appended (seed 0: the search
    rolls the loop out as it is)."""
    parameters = {
        name: np.concatenate([column, np.asarray(values[name], dtype=np.float64)])
        for name, column in batch["parameters"].items()
    }
    return {
        "initial_states": np.concatenate([np.asarray(batch["initial_states"]), states]),
        "parameters": parameters,
        "seeds": np.concatenate([np.asarray(batch["seeds"]), np.zeros(len(states), np.int32)]),
    }
