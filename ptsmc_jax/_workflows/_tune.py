"""`tune`: the gains of a closed loop tuned on the `TuningLoss` of its rollout by a search method
of the one family (`ptsmc_jax._search`), driven by the one loop `run_search`.

`tune` checks its arguments, sets up the tuning problem (`TuningProblem`: gains, batches, the
loss rollout), picks the method (`tuning_search`), runs the loop through the run's store and
wraps the result (`TuneResult`). What a batch costs for each kind of method is in
`ptsmc_jax._workflows._tune_methods`; the loss itself in `ptsmc_jax._workflows._tuning_loss`.
"""

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._core._validation import (
    check_callable,
    check_float_dtype,
    check_instance,
    warn_if_implicit_float32,
)
from .._execute import (
    AbstractProgress,
    ChunkStore,
    Devices,
    Workers,
    check_workers,
    fingerprint as run_fingerprint,
    make_backend,
)
from .._loop._closed_loop import ClosedLoop
from .._loop._describe import describe_system
from .._loop._integrate import step_count
from .._loop._paper import paper_example
from .._loop._params import (
    controller_name,
    get_parameters,
    resolve_lower_bounds,
    resolve_parameters,
    to_unconstrained,
    with_parameters,
)
from .._loop._smoothing import smooth_surrogate
from .._scenarios._scenario import ScenarioSampler, seed_paths, with_nominal_model
from .._search import AbstractSearch, run_search
from ._risk import parse_risk, risk_value
from ._tune_batches import (
    _as_scenario_sampler,
    _nominal_batches,
    _states_of,
    sample_scenarios,
)
from ._tune_config import TuneConfig
from ._tune_methods import (
    TuningProblem,
    tuning_search,
)
from ._tune_result import TuneResult
from ._tune_run import TuningRun
from ._tuning_loss import _RolloutSpec, checkpoint_block, evaluate_gains
from ._worst_case import SearchSpace

#: ``callback(step, loss, parameters)``, called after every step (generation, iteration).
Callback = Callable[[int, float, dict[str, float]], None]


def tune(
    system: ClosedLoop | str,
    *,
    config: TuneConfig | None = None,
    method: str | AbstractSearch | None = None,
    scenarios: Any = None,
    optimizer: optax.GradientTransformation | None = None,
    epsilon_schedule: optax.Schedule | None = None,
    callback: Callback | None = None,
    resume: str | Path | None = None,
    workers: int | Workers | None = None,
    progress: AbstractProgress | None = None,
) -> TuneResult:
    """Tune the gains of ``system`` on the `TuningLoss` of its rollout (docs/tuning.md).

    The gains tuned are what the modules declare tuned by default, or ``config.parameters``
    (never ``T1``/``T2``); the switching gain stays above the disturbance bound unless
    ``config.lower_bounds`` says otherwise. The batch loss is the mean of the per-scenario
    losses or their CVaR (``config.risk``). Every method moves the same unconstrained
    parameters, so the constraints hold for all of them.

    Args:
        system: a `ClosedLoop`, or a controller name for `paper_example`.
        config: a `TuneConfig` (or a mapping of its fields).
        method: the search method (default ``config.method``): ``"gradient"`` (`Descent`
            through the smooth surrogate), ``"cmaes"``, ``"nelder-mead"`` (the discontinuous
            loop), ``"random"``, ``"sobol"``, ``"gradient-ascent"``, ``"hybrid"`` (the box
            ``u0 ± config.sigma``), or any `AbstractSearch`.
        scenarios: a `ScenarioSampler`, `ParameterSampler` or initial-state sampler to tune
            over (training: its indices ``0 .. batch_size - 1``, held out: the next
            ``heldout_size``); ``None``: the nominal loop from ``config.initial_box``.
        optimizer: an optax transformation for the gradient method (default the
            ``config.optimizer`` alias with ``config.learning_rate``).
        epsilon_schedule: overrides the annealing of the surrogate's ``epsilon``.
        callback: ``callback(step, loss, parameters)``, called after every step.
        resume: a folder where every batch is stored as it is evaluated; a run started again
            with the same folder, system, scenarios and configuration replays them and gives
            the result of an uninterrupted run (another configuration raises ``ValueError``).
        workers: compute the training batch in that many pinned worker processes (or in
            those of a `Workers` backend).
        progress: receives a note when a run resumes.

    Returns:
        A `TuneResult`.

    Raises:
        ValueError: for bad input, naming it.
    """
    config, system = _checked(system, config, optimizer, epsilon_schedule, callback, workers)
    problem = _problem(system, config, scenarios)
    chosen = config.method if method is None else method
    search = tuning_search(chosen, config, problem.u0, optimizer, epsilon_schedule)
    if config.adversarial is not None and not search.descends:
        raise ValueError("adversarial tuning alternates gradient steps: it needs a descent")
    store = _store(resume, problem, optimizer, epsilon_schedule, method, search, progress)
    run = TuningRun(problem, search, callback)
    backend = Devices(jax.devices()[:1]) if workers is None else make_backend(None, workers)
    with backend:
        problem.backend = backend
        solution = run_search(
            search.method, run.evaluate, dims=len(problem.u0), budget=search.budget,
            seed=config.seed, store=store, sense=-1, description=search.method.name,
            on_batch=run.on_batch,
        )  # fmt: skip
        if run.replayed_evaluations and progress is not None:
            progress.note(
                f"resuming: {run.replayed_evaluations} evaluations reused from {resume} "
                f"({run.replayed_steps} steps)"
            )
        u, epsilon_end = run.finish(solution, epsilon_schedule)
        end = jnp.asarray(epsilon_end, dtype=float)
        surrogate_losses = _surrogate_losses(problem, u, end)
    return _result(problem, search, run, solution, u, end, surrogate_losses, workers)


def _store(resume, problem, optimizer, epsilon_schedule, method, search, progress):
    """The run's `ChunkStore` in ``resume`` (``None``: no store): it claims the folder, or
    names the settings that differ from the run stored there."""
    if resume is None:
        return None
    run_config = _run_config(problem, optimizer, epsilon_schedule, method, search.method)
    return ChunkStore(
        resume,
        record="tune.json",
        config=run_config,
        fingerprint=run_fingerprint(run_config, problem.system),
        progress=progress,
    )


def _surrogate_losses(problem: TuningProblem, u: Any, end: Any) -> dict[str, float]:
    """``train_loss_before`` ... ``heldout_loss_after``: the surrogate's risk at ``end``."""
    u0 = to_unconstrained(problem.system, problem.names, problem.initial_values, problem.bounds)
    return {
        f"{label}_loss_{when}": problem.surrogate_loss(vector, states, end)
        for label, states in (("train", problem.train), ("heldout", problem.heldout))
        for when, vector in (("before", u0), ("after", u))
    }


def _checked(system, config, optimizer, epsilon_schedule, callback, workers):
    config = TuneConfig() if config is None else config
    if isinstance(config, Mapping):
        config = TuneConfig.from_dict(config)
    check_instance("config", config, TuneConfig, hint="or a mapping of its fields")
    if optimizer is not None:
        check_instance(
            "optimizer",
            optimizer,
            optax.GradientTransformation,
            hint="e.g. optax.adam(0.05); an alias by name goes in TuneConfig.optimizer",
        )
    if epsilon_schedule is not None:
        check_callable("epsilon_schedule", epsilon_schedule)
    if callback is not None:
        check_callable("callback", callback)
    if workers is not None and not isinstance(workers, Workers):
        check_workers(workers)
    if isinstance(system, str):
        system = paper_example(system)
    check_instance("system", system, ClosedLoop, hint="or a controller name of paper_example")
    warn_if_implicit_float32()
    check_float_dtype("system", system)
    return config, system


def _problem(system: ClosedLoop, config: TuneConfig, scenarios: Any) -> TuningProblem:
    """The tuning problem of ``system``: gains, bounds, batches and the loss's rollout."""
    names = resolve_parameters(system, config.parameters)
    bounds = resolve_lower_bounds(system, names, config.lower_bounds)
    initial_values = {key: float(value) for key, value in get_parameters(system).items()}
    u0 = to_unconstrained(system, names, initial_values, bounds)
    sampler = _as_scenario_sampler(scenarios, config, system.state_names)
    adversarial = config.adversarial
    seeded = False
    if sampler is None:
        train, heldout = _nominal_batches(config, adversarial is not None)
    else:
        sampler.check_system(system)
        sampler.check_size(config.batch_size + config.heldout_size)
        if any(leaf.startswith("plant.") for leaf in sampler.names):
            system = cast(ClosedLoop, with_nominal_model(system))
        seeded = bool(seed_paths(system))
        train, heldout = sample_scenarios(sampler, config, system)
    space = None
    chunk_size = config.chunk_size
    if adversarial is not None:
        space = (
            ScenarioSampler(config.box_sampler(system.state_names)) if sampler is None else sampler
        )
        SearchSpace.from_sampler(space)  # refuses a space a search cannot explore
        if chunk_size is None:
            # the batch grows by `add` per search: chunks of a divisor of both keep one program
            chunk_size = math.gcd(config.batch_size, adversarial.add)
    block = config.checkpoint_every or checkpoint_block(step_count(0.0, config.t1, config.dt))
    spec = _RolloutSpec(
        names,
        float(config.t1),
        float(config.dt),
        config.loss,
        config.gradient,
        block,
        None if config.spike_factor is None else float(config.spike_factor),
        lower_bounds=tuple(bounds.items()),
        seeded=seeded,
    )
    return TuningProblem(
        system, config, names, bounds, initial_values, u0, parse_risk(config.risk),
        train, heldout, spec, chunk_size, sampler=sampler, space=space,
    )  # fmt: skip


def _run_config(problem, optimizer, epsilon_schedule, method, search_method) -> dict[str, Any]:
    """What a resumed run must share with the interrupted one (with the system's leaves)."""
    run_config = {
        "config": problem.config.to_dict(),
        "custom_optimizer": optimizer is not None,
        "custom_epsilon_schedule": epsilon_schedule is not None,
        "x64": bool(jax.config.read("jax_enable_x64")),
        "system": describe_system(problem.system),
        "scenarios": None if problem.sampler is None else problem.sampler.describe(),
    }
    if method is not None:  # an explicit method: its options too
        run_config["method"] = search_method.describe()
    return run_config


def _result(problem, search, run, solution, u, end, surrogate_losses, workers) -> TuneResult:
    """The `TuneResult` of a finished run: held-out evaluations and stats."""
    config, system, heldout = problem.config, problem.system, problem.heldout
    tuned_values = problem.values(u)
    tuned = with_parameters(system, tuned_values)
    scenarios = heldout if isinstance(heldout, Mapping) else None

    def held_out(candidate: ClosedLoop) -> dict[str, Any]:
        evaluation = evaluate_gains(
            candidate,
            _states_of(heldout),
            options=config.evaluation_options(),
            loss=config.loss,
            parameters=None if scenarios is None else scenarios["parameters"],
            seeds=scenarios["seeds"] if scenarios is not None and problem.spec.seeded else None,
        )
        summary = evaluation.summary()
        if problem.alpha != 1.0:
            summary["risk"] = risk_value(np.asarray(evaluation.loss), problem.alpha)
        return summary

    candidates = (("before", system), ("after", tuned))
    smoothing = problem.smoothing
    descends = search.descends
    stats = {
        "method": search.method.name,
        "risk": config.risk,
        "gradient": config.gradient if descends else None,
        "checkpoint_block": problem.spec.block
        if descends and config.gradient == "reverse"
        else None,
        "rollout_steps": step_count(0.0, config.t1, config.dt),
        "workers": workers.count if isinstance(workers, Workers) else workers,
        "first_step_seconds": run.compile_time,
        "mean_step_seconds": float(np.mean(run.step_times)) if run.step_times else None,
        "step_seconds": [float(v) for v in run.step_times],
        "skipped_steps": int(run.skipped_steps),
        "lower_bounds": problem.bounds,
        "resumed_from_step": run.replayed_steps or None,
        "dropped_state_gradients": int(sum(run.history["dropped"][:-1])),
        "batch_evaluations": None if descends else solution.evaluations,
        "training_scenarios": int(np.shape(_states_of(problem.train))[0]),
        "scenarios": None if problem.sampler is None else problem.sampler.describe(),
        "adversarial_rounds": run.rounds if config.adversarial is not None else None,
    }
    return TuneResult(
        system=tuned,
        controller=controller_name(system),
        parameters=tuned_values,
        initial_parameters={key: problem.initial_values[key] for key in problem.names},
        history={key: np.asarray(values) for key, values in run.history.items()},
        **surrogate_losses,
        evaluation={label: held_out(candidate) for label, candidate in candidates},
        surrogate_evaluation={
            label: held_out(smooth_surrogate(candidate, end, smoothing))
            for label, candidate in candidates
        },
        stats=stats,
        config=config,
    )
