"""The tuning side of one run of the search loop: what `run_search` evaluates for `tune` and
what `tune` keeps of each batch (history, best candidate, adversarial rounds, timings)."""

import json
import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._execute import dumps, from_json
from .._loop._params import with_parameters
from .._search import Solution
from ._tune_batches import _append_scenarios
from ._tune_methods import (
    TuningProblem,
    TuningSearch,
    adversarial_scenarios,
    finite_loss,
    restore_round,
    round_arrays,
)


class TuningRun:
    """The tuning side of one run of the loop: ``evaluate`` (the batch's losses, gradients
    and adversarial round) and ``on_batch`` (the history, the best candidate, the callback);
    both see an evaluated and a replayed batch alike, so a resumed run rebuilds what an
    uninterrupted one holds."""

    def __init__(self, problem: TuningProblem, search: TuningSearch, callback):
        self.problem, self.search, self.callback = problem, search, callback
        keys = ("step", "loss", "gradient_norm", "epsilon", "skipped", "dropped", *problem.names)
        self.history: dict[str, list[float]] = {key: [] for key in keys}
        self.rounds: list[dict[str, Any]] = []
        self.best_loss, self.best_u = math.inf, np.asarray(problem.u0, dtype=np.float64)
        self.skipped_steps, self.replayed_steps, self.replayed_evaluations = 0, 0, 0
        self.step_times: list[float] = []
        self.compile_time: float | None = None
        self._elapsed, self._evaluated = 0.0, False

    def record(self, step, epsilon, value, norm, skipped, dropped, at) -> None:
        history = self.history
        history["step"].append(step)
        history["dropped"].append(dropped)
        history["loss"].append(float(value))
        history["gradient_norm"].append(norm)
        history["epsilon"].append(epsilon)
        history["skipped"].append(float(skipped))
        for key, parameter in self.problem.values(at).items():
            history[key].append(parameter)

    def _u(self, candidates: np.ndarray) -> np.ndarray:
        return self.search.to_u(candidates, self.problem.u0)

    def evaluate(self, candidates: np.ndarray, with_gradient: bool, **hints):
        start = time.perf_counter()
        problem, search = self.problem, self.search
        u = self._u(candidates)
        if search.descends:
            outputs = self._descent_outputs(u[0], hints["step"], hints["epsilon"])
        else:
            values = problem.losses(u)
            outputs = {"badness": -finite_loss(values), "value": values}
            if with_gradient:  # a unit-cube method's gradient step: du/dc = 2 box
                assert search.box is not None
                end = problem.config.epsilon_end
                gradients = [np.asarray(problem.gradient(jnp.asarray(v), end)[1]) for v in u]
                outputs["gradient"] = -2.0 * search.box * np.stack(gradients)
        self._elapsed += time.perf_counter() - start
        self._evaluated = True
        return outputs

    def _descent_outputs(self, u: np.ndarray, step: int, epsilon: float) -> dict[str, Any]:
        problem, adversarial = self.problem, self.problem.config.adversarial
        outputs: dict[str, Any] = {}
        train = problem.train
        if adversarial is not None and step % adversarial.every == 0:
            assert problem.space is not None
            states, values, info = adversarial_scenarios(
                with_parameters(problem.system, problem.values(u)),
                problem.space,
                adversarial=adversarial,
                seed=problem.config.seed + len(self.rounds),
                options=problem.config.evaluation_options(),
            )
            outputs |= round_arrays(states, values, dumps(info))
            train = _append_scenarios(train, states, values)
        vector = jnp.asarray(u, dtype=jnp.asarray(problem.u0).dtype)
        value, gradient, dropped = problem.gradient(vector, epsilon, train)
        value = jax.block_until_ready(value)
        badness_gradient = -np.asarray(gradient)
        if self.search.box is not None:
            badness_gradient = 2.0 * self.search.box * badness_gradient
        return outputs | {
            "value": np.asarray(value)[None],
            "badness": -np.asarray(value, dtype=np.float64)[None],
            "gradient": badness_gradient[None],
            "gradient_norm": np.asarray([float(jnp.linalg.norm(gradient))]),
            "epsilon": np.asarray([epsilon]),
            "dropped": np.asarray([int(dropped)]),
        }

    def on_batch(self, generation: int, candidates, outputs, state) -> None:
        problem, evaluated = self.problem, self._evaluated
        self._evaluated = False
        if not evaluated:
            self.replayed_evaluations += len(candidates)
        if "adversary_states" in outputs:
            states, values = restore_round(outputs)
            problem.train = _append_scenarios(problem.train, states, values)
            found = from_json(json.loads(str(outputs["adversary_round"])))
            self.rounds.append({"step": generation, **found})
        u = self._u(candidates)
        if self.search.descends:
            value, norm = float(outputs["value"][0]), float(outputs["gradient_norm"][0])
            skipped = not (math.isfinite(value) and math.isfinite(norm))
            self.skipped_steps += skipped
            epsilon, dropped = float(outputs["epsilon"][0]), int(outputs["dropped"][0])
            self.record(generation, epsilon, value, norm, skipped, dropped, u[0])
            after = self._u(np.asarray(state.u)[None, :])[0]
            self._step_done(evaluated, generation, value, after)
            return
        values = finite_loss(outputs["value"])
        j = int(np.argmin(values))
        if values[j] < self.best_loss:
            self.best_loss, self.best_u = float(values[j]), np.asarray(u[j])
        if self.search.method.step_finished(state):
            row = len(self.history["step"])
            self.record(row, math.nan, self.best_loss, math.nan, False, 0, self.best_u)
            self._step_done(evaluated, row, self.best_loss, self.best_u)

    def _step_done(self, evaluated: bool, step: int, loss: float, u: np.ndarray) -> None:
        if not evaluated:
            self.replayed_steps += 1
        elif self.compile_time is None:  # the first step of this process compiles
            self.compile_time = self._elapsed
        else:
            self.step_times.append(self._elapsed)
        self._elapsed = 0.0
        if self.callback is not None:
            self.callback(step, float(loss), self.problem.values(u))

    def finish(self, solution: Solution, epsilon_schedule) -> tuple[Any, float]:
        """The tuned ``u`` and the last history row, at the final gains."""
        problem, config = self.problem, self.problem.config
        dtype = jnp.asarray(problem.u0).dtype
        epsilon_end = config.epsilon_end
        if epsilon_schedule is not None:
            epsilon_end = float(jnp.asarray(epsilon_schedule(config.steps)))
        if self.search.descends:
            u = jnp.asarray(self._u(np.asarray(solution.state.u)[None, :])[0], dtype=dtype)
            value, gradient, dropped = problem.gradient(u, epsilon_end)
            norm = float(jnp.linalg.norm(gradient))
            self.record(config.steps, epsilon_end, value, norm, False, int(dropped), u)
        else:
            u = jnp.asarray(self.best_u, dtype=dtype)
            self.record(config.steps, math.nan, self.best_loss, math.nan, False, 0, u)
        return u, epsilon_end
