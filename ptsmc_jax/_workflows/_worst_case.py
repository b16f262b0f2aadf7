"""Worst-case search: falsify the predefined-time bound over a box of scenarios.

Random sampling only shows that the bound held where one looked; a falsification tool searches
for the scenario that violates the requirement. `worst_case` searches a scenario sampler's box
(initial states and named leaves of the true loop, `ptsmc_jax._scenarios._scenario`) with any
method of the search family `ptsmc_jax._search` (uniform or Sobol batches, CMA-ES, multi-start
gradient ascent, a hybrid, Nelder-Mead, a descent of the negated badness), driven by the one
search loop `run_search`, every batch through the one executor (chunks, devices or workers)
and, with ``out``, the one store, so an interrupted search resumes by replaying it.

Objectives (docs: Theory, the predefined-time requirement): the robustness
``rho = min over t in [T1 + T2, H] of (band - |e(t)|)`` of "from T1 + T2 on, |e| stays below
the band" (minimised: negative means falsified), or any per-trajectory metric (maximised:
``settling_time``, ``reaching_time``, ``ise``, ``peak_u``, ``chattering``). A diverged
trajectory is the worst there is. Gradient methods ascend a smooth surrogate (switching by
``tanh``, the friction smoothed, a soft minimum for ``rho``); every value a search reports is
that of the discontinuous loop.
"""

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._core._validation import (
    check_float_dtype,
    check_instance,
    check_integer,
    check_positive,
    warn_if_implicit_float32,
)
from .._execute import (
    AbstractEvaluation,
    AbstractProgress,
    ChunkStore,
    Devices,
    Runner,
    Workers,
    as_progress,
    execute,
    fingerprint,
    make_backend,
    to_json,
    write_json,
    write_text,
)
from .._loop._closed_loop import ClosedLoop
from .._loop._describe import describe_system, predefined_bound
from .._loop._integrate import RolloutResult
from .._loop._options import RolloutOptions
from .._loop._smoothing import smooth_surrogate, soft_robustness
from .._scenarios._samplers import BoxSampler, FixedState
from .._scenarios._scenario import (
    ParameterRange,
    ScenarioSampler,
    leaves_as_run,
    scenario_record,
    set_leaves,
    with_nominal_model,
)
from .._search import METHODS, AbstractSearch, make_method, run_search
from ._sweep import SweepEvaluation

#: The objectives and their sense: +1 maximised (larger is worse), -1 minimised.
OBJECTIVES: dict[str, int] = {
    "robustness": -1,
    "settling_time": 1,
    "reaching_time": 1,
    "ise": 1,
    "peak_u": 1,
    "chattering": 1,
}


# ------------------------------------------------------------------------------- the space


@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """The box a search explores, scaled to the unit cube: the initial state's box (one
    ``(low, high)`` range per named state component, ``state_ranges``, or the fixed ``x0``)
    and the varied leaves' ranges (log ranges in log space). ``state_names`` are the plant's
    (`AbstractPlant.state_names`)."""

    state_names: tuple[str, ...]
    state_ranges: tuple[tuple[float, float], ...] | None
    x0: tuple[float, ...] | None
    ranges: tuple[ParameterRange, ...]

    @classmethod
    def from_sampler(cls, sampler: Any) -> "SearchSpace":
        """The box of a `ScenarioSampler` (or a bare `BoxSampler`/`FixedState`); a fixed
        state's components are named ``x1, x2, ...``."""
        if not isinstance(sampler, ScenarioSampler):
            sampler = ScenarioSampler(sampler)
        initial = sampler.initial
        ranges = () if sampler.parameters is None else sampler.parameters.ranges
        if isinstance(initial, BoxSampler):
            bounds = tuple(tuple(bounds) for _, bounds in initial.ranges)
            return cls(initial.names, bounds, None, ranges)  # pyright: ignore
        if isinstance(initial, FixedState):
            x0 = tuple(float(v) for v in initial.x0)
            return cls(tuple(f"x{i + 1}" for i in range(len(x0))), None, x0, ranges)
        raise ValueError(
            f"space = {type(initial).__name__} is not allowed: a search space is a box of "
            "plant states (BoxSampler) or a fixed state (FixedState), with parameter ranges"
        )

    @property
    def names(self) -> tuple[str, ...]:
        """The coordinates, in order: ``<state>_0`` per state component (unless fixed), then
        the leaves."""
        state = () if self.x0 is not None else tuple(f"{n}_0" for n in self.state_names)
        return (*state, *(r.name for r in self.ranges))

    @property
    def dims(self) -> int:
        """The dimension of the unit cube."""
        return len(self.names)

    def bounds(self) -> tuple[np.ndarray, np.ndarray, tuple[bool, ...]]:
        """``(lower, upper, log)`` per coordinate of the unit cube, log ranges as logarithms:
        coordinate ``j`` is ``lower[j] + (upper[j] - lower[j]) u[j]``, exponentiated where
        ``log[j]``."""
        lower, upper, log = [], [], []
        if self.x0 is None:
            assert self.state_ranges is not None
            for bounds in self.state_ranges:
                lower.append(float(bounds[0]))
                upper.append(float(bounds[1]))
                log.append(False)
        for bounds in self.ranges:
            scale = math.log if bounds.log else float
            lower.append(scale(bounds.low))
            upper.append(scale(bounds.high))
            log.append(bool(bounds.log))
        return np.asarray(lower, np.float64), np.asarray(upper, np.float64), tuple(log)

    def scenario(self, u, xp=np, bounds=None) -> tuple[Any, dict[str, Any]]:
        """``(x0, {name: value})`` of unit-cube points ``u`` (NumPy, or ``jnp``: traceable and
        differentiable). ``bounds`` are `bounds`' ``(lower, upper)``, default this box's: a
        compiled evaluation passes them as arrays, so another box reuses its program."""
        lower, upper, log = self.bounds()
        if bounds is not None:
            lower, upper = bounds
        lower, upper = xp.asarray(lower, dtype=u.dtype), xp.asarray(upper, dtype=u.dtype)
        coordinates = lower + (upper - lower) * u
        if any(log):  # exp of the log axes only (exp of a wide linear axis could overflow)
            is_log = xp.asarray(log)
            coordinates = xp.where(is_log, xp.exp(xp.where(is_log, coordinates, 0.0)), coordinates)
        offset = 0
        if self.x0 is not None:
            shape = (*u.shape[:-1], len(self.x0))
            x0 = xp.broadcast_to(xp.asarray(self.x0, dtype=u.dtype), shape)
        else:
            offset = len(self.state_names)
            x0 = coordinates[..., :offset]
        values = {r.name: coordinates[..., offset + j] for j, r in enumerate(self.ranges)}
        return x0, values

    def unit(self) -> "SearchSpace":
        """The same shape of box over unit ranges (log ranges over ``[1, 2]``): the static
        part of a compiled evaluation, whose bounds come in as arrays."""
        return dataclasses.replace(
            self,
            state_ranges=None
            if self.x0 is not None
            else tuple((0.0, 1.0) for _ in self.state_names),
            ranges=tuple(
                dataclasses.replace(r, low=1.0, high=2.0)
                if r.log
                else dataclasses.replace(r, low=0.0, high=1.0)
                for r in self.ranges
            ),
        )

    def describe(self) -> dict[str, Any]:
        """The box, for worst.json: ``<state>_range`` per state component (``None`` when the
        state is fixed), ``x0`` and the leaves' ranges."""
        state = [None] * len(self.state_names) if self.state_ranges is None else self.state_ranges
        return {
            **{f"{n}_range": bounds for n, bounds in zip(self.state_names, state, strict=True)},
            "x0": self.x0,
            "ranges": {r.name: r.describe() for r in self.ranges},
        }


# ----------------------------------------------------------------------------- evaluations


class SurrogateEvaluation(AbstractEvaluation):
    """The smooth surrogate's badness and its gradient with respect to unit-cube points: the
    soft robustness ``-tau log(mean_k exp(-(band - |e_k|_delta) / tau))`` over the samples in
    ``[start, H]`` of the smoothed loop, ``|e|_delta = sqrt(e^2 + delta^2)``; badness
    ``-soft rho`` (whatever the objective: it is the direction that falsifies)."""

    system: ClosedLoop
    lower: Array
    upper: Array
    space: SearchSpace = eqx.field(static=True)
    options: RolloutOptions = eqx.field(static=True)
    temperature: float = eqx.field(static=True, default=1e-3)
    delta: float = eqx.field(static=True, default=1e-4)

    @classmethod
    def of(cls, system: ClosedLoop, space: SearchSpace, options: RolloutOptions, **kwargs):
        """The surrogate of ``system`` over ``space``: the box's bounds are array leaves, the
        static part is the box's shape (names, log axes), so a new box of the same shape
        reuses the compiled surrogate."""
        lower, upper, _ = space.bounds()
        shape = space.unit()
        return cls(system, jnp.asarray(lower), jnp.asarray(upper), shape, options, **kwargs)

    def badness(self, u: Array) -> Array:
        """``-soft rho`` of one unit-cube point."""
        options = self.options
        x0, values = self.space.scenario(u, jnp, bounds=(self.lower, self.upper))
        system = set_leaves(self.system, values)
        rollout = system.rollout(x0, **options.rollout_options(), save_every=1, checkpoint=True)
        e = rollout.observations.tracking_error
        start = options.t0 if options.requirement_start is None else options.requirement_start
        inside = rollout.ts >= start - 0.5 * options.dt
        return -soft_robustness(e, inside, options.tolerance, self.temperature, self.delta)

    def __call__(self, shared, batch) -> dict[str, Array]:
        """``{"badness", "gradient"}`` of every point of ``batch["u"]``."""
        values, gradients = jax.vmap(jax.value_and_grad(self.badness))(batch["u"])
        return {"surrogate_badness": values, "gradient": gradients}


def _badness(objective: str, outputs: Mapping[str, np.ndarray]) -> np.ndarray:
    """Larger is worse; a diverged trajectory is ``inf``."""
    value = np.asarray(outputs[objective], dtype=np.float64)
    badness = OBJECTIVES[objective] * value
    diverged = np.asarray(outputs["result"]) != int(RolloutResult.successful._value)
    return np.where(diverged, np.inf, badness)


# ---------------------------------------------------------------------------------- result


@dataclasses.dataclass(frozen=True)
class WorstCaseResult:
    """What `worst_case` returns.

    ``value`` is the objective of the worst scenario on the discontinuous loop, ``scenario``
    its coordinates by name (``x1_0``, ``x2_0`` and every varied leaf), ``falsified`` whether
    it breaks the requirement (robustness below 0; a settling time above ``bound``; a
    divergence), ``next_worst`` the next-worst distinct scenarios (at least ``0.05`` apart in
    the unit cube), ``history`` the best value after each batch against evaluations and wall
    time, ``evaluations`` the rollouts used (a gradient step counts two per candidate: the
    surrogate's and the discontinuous loop's).
    """

    objective: str
    value: float
    scenario: dict[str, float]
    diverged: bool
    falsified: bool | None
    bound: float | None
    method: str
    budget: int
    evaluations: int
    next_worst: list[dict[str, Any]]
    history: dict[str, np.ndarray]
    candidates: np.ndarray
    values: np.ndarray
    meta: dict[str, Any]

    @property
    def badness(self) -> float:
        """The value oriented so that larger is worse (``inf`` for a divergence): what ranks
        the results of several searches."""
        return math.inf if self.diverged else OBJECTIVES[self.objective] * self.value

    def report(self) -> dict[str, Any]:
        """The content of worst.json."""
        return {
            "objective": self.objective,
            "value": self.value,
            "scenario": self.scenario,
            "diverged": self.diverged,
            "falsified": self.falsified,
            "bound": self.bound,
            "method": self.method,
            "budget": self.budget,
            "evaluations": self.evaluations,
            "next_worst": self.next_worst,
            **self.meta,
        }


# ------------------------------------------------------------------------------- the search


def _describe_point(space: SearchSpace, u: np.ndarray, dt: float) -> dict[str, float]:
    x0, values = space.scenario(u[None, :])
    values = leaves_as_run(values, dt)
    return scenario_record(space.state_names, x0[0], {name: v[0] for name, v in values.items()})


def _distinct(candidates: np.ndarray, order: np.ndarray, count: int, radius: float) -> list[int]:
    chosen: list[int] = []
    for i in order:
        if all(np.max(np.abs(candidates[i] - candidates[j])) >= radius for j in chosen):
            chosen.append(int(i))
        if len(chosen) == count:
            break
    return chosen


def worst_case(
    system: ClosedLoop,
    space: Any,
    *,
    objective: str = "robustness",
    method: str | AbstractSearch = "cmaes",
    budget: int = 1024,
    seed: int = 0,
    batch_size: int = 64,
    options: RolloutOptions | None = None,
    chunk_size: int | None = None,
    time_limit: float | None = None,
    out: str | Path | None = None,
    devices: Sequence[Any] | Devices | None = None,
    workers: int | Workers | None = None,
    progress: bool | AbstractProgress = False,
    config: Mapping[str, Any] | None = None,
    epsilon: float = 1e-2,
) -> WorstCaseResult:
    """Search ``space`` for the scenario of ``system`` that is worst for ``objective``.

    Args:
        system: the closed loop; varying ``plant.*`` varies the true plant only (the
            controller's model stays nominal).
        space: a `ScenarioSampler` whose initial sampler is a `BoxSampler` (or a
            `FixedState`), with the varied leaves' ranges: the box searched.
        objective: ``"robustness"`` (minimised) of "from ``options.requirement_start`` on,
            ``|e|`` stays below ``options.tolerance``", or a metric maximised: ``"settling_time"``,
            ``"reaching_time"``, ``"ise"``, ``"peak_u"``, ``"chattering"``.
        method: ``"random"``, ``"sobol"``, ``"cmaes"`` (the default: of these, the soonest
            to psy-taliro's best on both loops of ``benchmarks/bench_falsification.py``),
            ``"gradient"``, ``"hybrid"``, ``"nelder-mead"``, ``"descent"`` (one point per
            batch, on the unit cube), or an `AbstractSearch`.
        budget: the rollouts to spend (methods compare at equal cost).
        seed: the seed of the method (the same seed gives the same search).
        batch_size: candidates per batch (CMA-ES's population, gradient starts).
        options: the rollout of every candidate (`RolloutOptions`; default
            ``RolloutOptions()``): horizon ``[t0, t1]``, step, solver, the band ``tolerance``
            of ``|e|``, the divergence bound, and ``requirement_start``, where the
            requirement's window starts (default ``T1 + T2``, the controller's predefined
            bound; required for a controller without one, since from ``t0`` on the initial
            error alone falsifies it).
        chunk_size: candidates per compiled call (default the batch).
        time_limit: stop after this many seconds (after the batch that passes it); a
            ``"hybrid"`` search also splits its stages by this time (`Hybrid`).
        out: a folder: every batch is stored (resumable) and worst.json, history.csv written.
        devices: devices to compute on (default all), or a `Devices` backend.
        workers: pinned CPU worker processes instead of devices (a count, or a `Workers`).
        progress: ``True`` for a bar over the budget, or an `AbstractProgress`.
        config: extra JSON-able data for worst.json (e.g. the command line).
        epsilon: the surrogate's switching width (``tanh(s / epsilon)``).

    Returns:
        A `WorstCaseResult`.

    Raises:
        ValueError: for bad input, naming the argument.
    """
    wall_start = time.perf_counter()
    check_instance("system", system, ClosedLoop)
    warn_if_implicit_float32()
    check_float_dtype("system", system)
    if objective not in OBJECTIVES:
        raise ValueError(
            f"objective = {objective!r} is not allowed: use one of {', '.join(OBJECTIVES)}"
        )
    check_integer("budget", budget, lower=1)
    check_integer("seed", seed, lower=0)
    check_integer("batch_size", batch_size, lower=1)
    if time_limit is not None:
        check_positive("time_limit", time_limit)
    check_positive("epsilon", epsilon)
    search_space = SearchSpace.from_sampler(space)
    sampler = space if isinstance(space, ScenarioSampler) else ScenarioSampler(space)
    sampler.check_system(system)
    if search_space.x0 is not None:  # a fixed state: its components are the plant's
        search_space = dataclasses.replace(search_space, state_names=tuple(system.state_names))
    if search_space.dims == 0:
        raise ValueError(
            "space is empty: it fixes x0 and varies no leaf, so there is nothing to search"
        )
    if isinstance(method, str):
        method_name = method
        method = make_method(
            method, budget=int(budget), batch_size=int(batch_size), time_limit=time_limit
        )
    else:
        check_instance("method", method, AbstractSearch, hint=f"or one of {METHODS}")
        method_name = method.name
    options = RolloutOptions() if options is None else options
    check_instance("options", options, RolloutOptions, hint="e.g. RolloutOptions(dt=1e-3)")
    num_steps = options.num_steps
    t0, t1 = options.t0, options.t1
    system.check_rollout(options.dt)
    bound = predefined_bound(system)
    start = options.requirement_start
    if start is None and bound is None and objective == "robustness":
        raise ValueError(
            "options.requirement_start is needed: the controller has no predefined bound "
            "T1 + T2 to start the requirement's window at (e.g. "
            "RolloutOptions(requirement_start=1.0), the PT-NTSMC's)"
        )
    start = (t0 if bound is None else bound) if start is None else start
    if objective == "robustness" and not t0 <= float(start) <= t1:
        raise ValueError(
            f"requirement_start = {start!r} is not allowed: the requirement's window must start "
            f"within the horizon [{t0!r}, {t1!r}] (a longer t1, or an earlier start)"
        )
    options = dataclasses.replace(options, requirement_start=float(start))
    if any(r.name.startswith("plant.") for r in search_space.ranges):
        system = with_nominal_model(system)
    backend = make_backend(devices, workers)
    reporter = as_progress(progress)
    run_config = {
        "objective": objective,
        "method": method.describe(),
        "budget": int(budget),
        "seed": int(seed),
        "batch_size": int(batch_size),
        "space": search_space.describe(),
        "t0": options.t0,
        "t1": options.t1,
        "dt": options.dt,
        "num_steps": num_steps,
        "tolerance": options.tolerance,
        "requirement_start": options.requirement_start,
        "state_bound": options.state_bound,
        "epsilon": float(epsilon),
        "system": describe_system(system),
    }
    store = None
    if out is not None:
        store = ChunkStore(
            out,
            record="worst_case.json",
            config=run_config,
            fingerprint=fingerprint(run_config, system),
            progress=reporter,
        )

    evaluation = SweepEvaluation(system=system, options=options, coordinates="state", seeded=False)
    surrogate = SurrogateEvaluation.of(smooth_surrogate(system, epsilon), search_space, options)
    names = tuple(r.name for r in search_space.ranges)
    runners: dict[str, Runner] = {}

    def run(kind: str, target: AbstractEvaluation, batch: dict, count: int) -> dict:
        execution = execute(
            target,
            lambda a, b: (jax.tree.map(lambda leaf: leaf[a:b], batch), {}),
            count=count,
            chunk_size=chunk_size or int(batch_size),
            backend=backend,
            runner=runners.get(kind),
        )
        if execution.runner is not None:
            runners[kind] = execution.runner
        return execution.arrays

    def evaluate(candidates: np.ndarray, with_gradient: bool) -> dict[str, np.ndarray]:
        x0, values = search_space.scenario(candidates)
        values = leaves_as_run(values, options.dt)
        count = len(candidates)
        batch = {
            "points": np.asarray(x0, dtype=np.float64),
            "parameters": {name: np.asarray(values[name], np.float64) for name in names},
            "seeds": np.zeros(count, dtype=np.int32),
        }
        outputs = run("rollout", evaluation, batch, count)
        if with_gradient:
            outputs |= run("surrogate", surrogate, {"u": candidates}, count)
        return outputs

    sense = OBJECTIVES[objective]

    def evaluate_batch(candidates: np.ndarray, with_gradient: bool, **hints: Any):
        # hints (a descent's step and epsilon) do not change a worst-case rollout: the
        # surrogate's epsilon is the search's own
        outputs = evaluate(candidates, with_gradient)
        return outputs | {"badness": _badness(objective, outputs), "value": outputs[objective]}

    with backend:
        searched = run_search(
            method,
            evaluate_batch,
            dims=search_space.dims,
            budget=int(budget),
            seed=int(seed),
            store=store,
            progress=reporter,
            time_limit=time_limit,
            sense=sense,
            description=f"worst-case ({method_name})",
        )
    candidates, badness, values = searched.candidates, searched.badness, searched.values
    evaluations, history = searched.evaluations, searched.history
    order = np.argsort(-np.nan_to_num(badness, nan=-np.inf), kind="stable")
    worst = int(order[0])
    chosen = _distinct(candidates, order, 6, 0.05)
    describe = lambda i: {
        "value": float(values[i]),
        "diverged": bool(np.isposinf(badness[i])),
        "scenario": _describe_point(search_space, candidates[i], options.dt),
    }
    diverged = bool(np.isposinf(badness[worst]))
    value = float(values[worst])
    if objective == "robustness":
        falsified: bool | None = diverged or value < 0
    elif objective == "settling_time" and bound is not None:
        falsified = diverged or value > bound
    else:
        falsified = True if diverged else None
    meta = {
        "config": to_json(run_config) | {"extra": to_json(dict(config or {}))},
        "wall_time_s": time.perf_counter() - wall_start,
        "resumed_batches": searched.resumed_batches,
        **backend.describe(),
    }
    result = WorstCaseResult(
        objective=objective,
        value=value,
        scenario=_describe_point(search_space, candidates[worst], options.dt),
        diverged=diverged,
        falsified=falsified,
        bound=bound,
        method=method_name,
        budget=int(budget),
        evaluations=int(evaluations),
        next_worst=[describe(i) for i in chosen[1:]],
        history={key: np.asarray(v) for key, v in history.items()},
        candidates=candidates,
        values=values,
        meta=meta,
    )
    if out is not None:
        save_worst_case(out, result)
    return result


def save_worst_case(out: str | Path, result: WorstCaseResult) -> None:
    """Write ``worst.json`` (`WorstCaseResult.report`) and ``history.csv`` to ``out``."""
    out = Path(out)
    write_json(out / "worst.json", result.report())
    lines = ["evaluations,wall_time_s,best_value"]
    for row in zip(
        *(result.history[k] for k in ("evaluations", "wall_time_s", "best_value")), strict=True
    ):
        lines.append(f"{int(row[0])},{float(row[1])!r},{float(row[2])!r}")
    write_text(out / "history.csv", "\n".join(lines) + "\n")
