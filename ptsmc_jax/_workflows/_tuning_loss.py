"""The tuning loss through the rollout: per-trajectory terms, per-state losses and their
gradients, and the executor's evaluations of a training batch.

The loss is a closed-loop performance measure of the one `ClosedLoop` vector field, rolled out
by `integrate` from a batch of initial states; its gradient with respect to the gains flows
through every Euler step. Three things make that gradient meaningful (docs/tuning.md):

- ``sign`` has zero derivative almost everywhere, and once the loop slides (``s`` chattering
  through zero at every step) reverse-mode gradients through it are finite but meaningless.
  Tuning therefore differentiates a *smooth surrogate* of the loop: ``K sign(s)`` becomes
  ``K tanh(s / epsilon)`` (`SmoothSign`, ``epsilon`` annealed over the steps) and the plant's
  friction (48)-(49) becomes `SmoothStribeckFriction`. The final evaluation uses the true,
  discontinuous law and plant, and both are reported.
- Constraints hold by reparametrisation, never by clipping after a step: the optimiser moves
  an unconstrained vector ``u`` and each gain is a smooth bijection of its entry onto the
  allowed open set (``eta`` in (0, 1), positive gains).
- Memory stays bounded for long horizons: reverse mode rematerialises the rollout in blocks
  of about ``sqrt(N)`` steps (``checkpoint=True`` of `integrate`); forward mode
  (``jax.jvp`` per parameter, as ``jax.jacfwd``) needs no storage at all. Both are offered;
  docs/tuning.md has the measurements behind the default.
"""

import functools
import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._core._validation import check_instance
from .._execute import AbstractBackend, AbstractEvaluation, Devices, execute
from .._loop._closed_loop import ClosedLoop, Observation
from .._loop._integrate import Metrics, integrate, step_count as step_count
from .._loop._options import RolloutOptions
from .._loop._params import to_constrained, with_parameters
from .._loop._smoothing import smooth_surrogate
from .._scenarios._scenario import Scenario, apply_scenario, check_leaf_name
from ._risk import cvar, cvar_weights
from ._tune_config import LossTerms, TuningLoss


def checkpoint_block(num_steps: int) -> int:
    """The divisor of ``num_steps`` nearest ``sqrt(num_steps)``: the block length of the
    two-level checkpointing, which stores about ``2 sqrt(N)`` carries instead of ``N``."""
    root = math.sqrt(num_steps)
    divisors = [d for d in range(1, math.isqrt(num_steps) + 1) if num_steps % d == 0]
    divisors += [num_steps // d for d in divisors]
    return min(divisors, key=lambda d: (abs(d - root), d))


class TrajectoryEvaluation(eqx.Module):
    """Per-trajectory results of one batch rollout: ``loss`` ``J_b``, its ``terms``, the
    ``metrics`` (Theory page, the metrics) and ``diverged`` (each leaf has a leading batch axis)."""

    loss: Float[Array, " batch"]
    terms: LossTerms
    metrics: Metrics
    diverged: Array

    def summary(self) -> dict[str, Any]:
        """Batch statistics as plain floats: mean loss and terms, settling-time statistics
        (``inf`` when a trajectory never settles or diverged: counted in ``unsettled``),
        divergences."""
        settling = np.asarray(self.metrics.settling_time, dtype=float)
        settled = settling[np.isfinite(settling)]
        loss = np.asarray(self.loss, dtype=float)
        return {
            "loss": float(np.mean(loss)),
            "settling_time_mean": float(np.mean(settled)) if settled.size else None,
            "settling_time_median": float(np.median(settled)) if settled.size else None,
            "settling_time_max": float(np.max(settled)) if settled.size else None,
            "unsettled": int(settling.size - settled.size),
            "itae": float(np.mean(np.asarray(self.terms.itae))),
            "control_effort": float(np.mean(np.asarray(self.terms.effort))),
            "chattering": float(np.mean(np.asarray(self.terms.chattering))),
            "hidden_chattering": float(np.mean(np.asarray(self.terms.hidden_chattering))),
            "late_settling": float(np.mean(np.asarray(self.terms.late_settling))),
            **(
                {}
                if self.terms.peak_control is None
                else {"peak_control_max": float(np.max(np.asarray(self.terms.peak_control)))}
            ),
            "diverged": int(np.sum(np.asarray(self.diverged))),
            "states": int(settling.size),
        }


def _zero_observation(t, y) -> Observation:
    zero = jnp.zeros_like(y[1][0])
    return Observation(zero, zero, zero, zero, zero, zero)


def _trajectory(
    system: ClosedLoop,
    x0: Array,
    t1: float,
    dt: float,
    loss: TuningLoss,
    block: int | None,
    with_metrics: bool,
) -> tuple[LossTerms, Metrics, Array]:
    """Loss terms, the metrics (only if ``with_metrics``) and the divergence flag.

    The five integrals of the loss ride along as extra state components, fed by the one
    evaluation of the loop per step that the vector field makes anyway; a sixth component
    holds the previous sample's ``u`` (explicit Euler, the engine's solver: a component with
    derivative ``(u - v)/dt`` steps to ``v = u``), so the total variation needs no second
    evaluation either. Without metrics, ``integrate`` observes nothing: the gradient pass
    then differentiates one evaluation per step instead of two (about 10% of its cost).
    The sums are left Riemann sums; the trapezoidal end correction of `integrate` is applied
    afterwards from the first and last samples, so the terms equal the metrics' definitions.
    """

    def integrands(t, state, observation, previous):
        e, u, s = observation.tracking_error, observation.control, observation.sliding
        gain = system.plant.input_gain(state.plant)
        # Six scalar leaves, not one stacked array: batched, a stack is a (batch, 6) array
        # that XLA:CPU fills element by element, recomputing the control for each column
        # (27 % of a forward step in a profiler trace; docs/tuning.md).
        return (
            t * jnp.abs(e),
            u * u,
            jnp.where(t > 0, jnp.abs(u - previous), jnp.zeros_like(u)) / dt,
            loss.late_settling_rate(t, e),
            system.controller.hidden_chattering_rate(s, gain, dt),
            (u - previous) / dt,
        )

    # With a peak budget a seventh component holds the running max_k |u_k| (its derivative
    # (max(|u|, m) - m)/dt steps it to max(|u|, m)); without one the rollout is unchanged.
    peak = loss.peak_control_budget is not None

    def vector_field(t, y, args):
        derivative, observation = system.evaluate(t, y[0], dt)
        rates = integrands(t, y[0], observation, y[1][5])
        if peak:
            running = y[1][6]
            rates = (*rates, (jnp.maximum(jnp.abs(observation.control), running) - running) / dt)
        return derivative, rates

    observe = (lambda t, y: system.observe(t, y[0], dt)) if with_metrics else _zero_observation
    state0 = system.initial_state(x0)
    y0 = (state0, tuple(jnp.zeros((), x0.dtype) for _ in range(7 if peak else 6)))
    rollout = integrate(
        vector_field,
        observe,
        y0,
        t0=0.0,
        t1=t1,
        dt=dt,
        save_every=block,
        tolerance=loss.tolerance,
        # Divergence is checked on the plant state, as `ClosedLoop.rollout` does (a diverging
        # approximator shows in the plant one step later): 24 % off the gradient step.
        monitor=lambda y: system.monitored(y[0]),
        checkpoint=block is not None,
    )
    final_state, sums = rollout.final_state
    sums = jnp.stack(sums)
    zero = jnp.zeros((), x0.dtype)
    first = jnp.stack(integrands(zero, state0, system.observe(zero, state0, dt), zero))
    last_observation = system.observe(zero + t1, final_state, dt)
    last = jnp.stack(integrands(zero + t1, final_state, last_observation, sums[5]))
    trapezoid = sums[:5] + 0.5 * dt * (last[:5] - first[:5])
    # The last sample's jump |u_N - u_(N-1)| has no step after it; add it in full.
    chattering = sums[2] + dt * last[2]
    terms = LossTerms(
        itae=trapezoid[0],
        effort=trapezoid[1],
        chattering=chattering,
        late_settling=trapezoid[3],
        hidden_chattering=trapezoid[4],
        # the running max over samples 0..N-1, and the last sample N
        peak_control=jnp.maximum(sums[6], jnp.abs(last_observation.control)) if peak else None,
    )
    return terms, rollout.metrics, rollout.metrics.diverged


def _scenario(system: ClosedLoop, item: Any, seeded: bool) -> tuple[ClosedLoop, Array]:
    """``(system, x0)`` of one training or held-out item: a bare initial state (the nominal
    loop), or a scenario ``{"initial_states", "parameters", "seeds"}`` whose leaves (true
    plant, disturbance, ...) are set on ``system`` and, if ``seeded``, whose seed is combined
    into every ``seed`` leaf (`with_scenario_seed`). Traceable: it runs per item under vmap."""
    if not isinstance(item, Mapping):
        return system, item
    scenario = Scenario(item["initial_states"], item["parameters"], item["seeds"])
    return apply_scenario(system, scenario, seeded=seeded)


def _evaluate(
    system: ClosedLoop,
    initial_states: Any,
    t1: float,
    dt: float,
    loss: TuningLoss,
    block: int | None,
    with_metrics: bool = True,
    seeded: bool = False,
) -> TrajectoryEvaluation:
    def one(item):
        scenario, x0 = _scenario(system, item, seeded)
        return _trajectory(scenario, x0, t1, dt, loss, block, with_metrics)

    terms, metrics, diverged = jax.vmap(one)(initial_states)
    per_state = loss.combine(terms)
    return TrajectoryEvaluation(loss=per_state, terms=terms, metrics=metrics, diverged=diverged)


_evaluate_jit = eqx.filter_jit(_evaluate)


def evaluate_gains(
    system: ClosedLoop,
    initial_states: Float[ArrayLike, "batch 2"],
    *,
    options: RolloutOptions | None = None,
    loss: TuningLoss | None = None,
    parameters: Mapping[str, ArrayLike] | None = None,
    seeds: ArrayLike | None = None,
) -> TrajectoryEvaluation:
    """Roll ``system`` out from each initial state and return the loss ``J_b`` of `TuningLoss`
    and the metrics (Theory page) per trajectory (no gradient; compiled once per shape).

    Pass the true system for the discontinuous evaluation, or `smooth_surrogate` of it.
    ``parameters`` (``{dotted leaf name: (batch,) values}``, as a `ScenarioSampler` draws them)
    and ``seeds`` (``(batch,)`` integers combined into every ``seed`` leaf) make each initial
    state a scenario: its own true plant, disturbance, ... (the controller's model stays
    what ``system.model`` is; `with_nominal_model` fixes it to the nominal plant).

    ``options`` (`RolloutOptions`, default ``RolloutOptions(tolerance=loss.tolerance)``: the
    horizon ``[0, 2]`` s at the default step) give the horizon and step; the rollout starts at
    ``t0 = 0`` with explicit Euler, on whose steps the loss's integrals ride, and the band of
    the metrics is the loss's ``tolerance``.
    """
    loss = TuningLoss() if loss is None else loss
    check_instance("loss", loss, TuningLoss)
    check_instance("system", system, ClosedLoop)
    options = RolloutOptions(tolerance=loss.tolerance) if options is None else options
    check_tuning_options("options", options, loss)
    t1, dt = options.t1, options.dt
    states = _check_states(initial_states, system.state_names)
    if parameters is None and seeds is None:
        return _evaluate_jit(system, states, float(t1), float(dt), loss, None)
    batch = _scenario_batch(system, states, parameters, seeds)
    seeded = seeds is not None
    return _evaluate_jit(system, batch, float(t1), float(dt), loss, None, True, seeded)


def check_tuning_options(name: str, options: Any, loss: TuningLoss) -> None:
    """Raise unless ``options`` is a `RolloutOptions` a tuning loss can be computed with: from
    ``t0 = 0``, explicit Euler (the loss's integrals ride on its steps), the band of the
    loss's ``tolerance``, and nothing the loss's rollout does not use."""
    check_instance(name, options, RolloutOptions, hint="e.g. RolloutOptions(t1=1.0)")
    default = RolloutOptions(t1=options.t1, dt=options.dt, tolerance=loss.tolerance)
    for field in ("t0", "solver", "tolerance", "sliding_tolerance", "state_bound"):
        value, allowed = getattr(options, field), getattr(default, field)
        if value != allowed:
            raise ValueError(
                f"{name}.{field} = {value!r} is not allowed: a tuning loss's rollout has "
                f"{field} = {allowed!r} (the loss's own band is loss.tolerance)"
            )
    if options.requirement_start is not None:
        raise ValueError(
            f"{name}.requirement_start = {options.requirement_start!r} is not allowed: a tuning "
            "loss has no requirement window (its late-settling term starts at loss.target_time)"
        )


def _scenario_batch(system, states, parameters, seeds) -> dict[str, Any]:
    """The scenario items of `evaluate_gains` and `tune`, checked against ``system``."""
    count = int(states.shape[0])
    values = {}
    for name, column in dict(parameters or {}).items():
        check_leaf_name(system, name)
        column = np.asarray(column, dtype=float)
        if column.shape != (count,):
            raise ValueError(
                f"parameters[{name!r}] has shape {column.shape}; expected ({count},), one value "
                "per initial state"
            )
        values[name] = jnp.asarray(column, dtype=float)
    seeds = np.zeros(count, np.int32) if seeds is None else np.asarray(seeds)
    if seeds.shape != (count,) or not np.issubdtype(seeds.dtype, np.integer):
        raise ValueError(
            f"seeds has shape {seeds.shape} and dtype {seeds.dtype}; expected ({count},) integers"
        )
    return {"initial_states": states, "parameters": values, "seeds": jnp.asarray(seeds, jnp.int32)}


def _check_states(initial_states: ArrayLike, state_names: Sequence[str]) -> Array:
    states = np.asarray(initial_states, dtype=float)
    dims = len(state_names)
    if states.ndim != 2 or states.shape[1] != dims or states.shape[0] < 1:
        raise ValueError(
            f"initial_states has shape {states.shape}; expected (batch, {dims}), one column "
            f"per component of the plant's state {tuple(state_names)}"
        )
    if not np.all(np.isfinite(states)):
        raise ValueError("initial_states must be finite (no NaN/inf)")
    return jnp.asarray(states, dtype=float)


class _RolloutSpec(NamedTuple):
    """The static part of the tuning loss (hashable: one compilation per spec)."""

    names: tuple[str, ...]
    t1: float
    dt: float
    loss: TuningLoss
    gradient: str
    block: int
    spike_factor: float | None = 100.0
    smooth: bool = True  # False: the discontinuous loop (gradient-free tuners; comparisons)
    lower_bounds: tuple[tuple[str, float], ...] = ()
    seeded: bool = False  # scenarios combine their own seed into every seed leaf


def _state_loss(
    u: Array,
    epsilon: Array,
    friction_smoothing: Array,
    system: ClosedLoop,
    x0: Any,
    spec: _RolloutSpec,
    block: int | None,
) -> Array:
    """``J_b`` of one initial state or scenario (`_scenario`) for the unconstrained
    parameters ``u`` (NaN if diverged)."""
    system, x0 = _scenario(system, x0, spec.seeded)
    values = to_constrained(system, spec.names, u, dict(spec.lower_bounds))
    tuned = with_parameters(system, values)
    surrogate = smooth_surrogate(tuned, epsilon, friction_smoothing) if spec.smooth else tuned
    terms, _, diverged = _trajectory(surrogate, x0, spec.t1, spec.dt, spec.loss, block, False)
    # A diverged rollout stops accumulating its loss terms, which would *lower* its loss: make
    # it NaN instead, so that the step is skipped (optax.apply_if_finite) and counted.
    return jnp.where(diverged, jnp.nan, spec.loss.combine(terms))


def _state_losses(u, epsilon, friction_smoothing, system, initial_states, spec, block):
    return jax.vmap(
        lambda x0: _state_loss(u, epsilon, friction_smoothing, system, x0, spec, block)
    )(initial_states)


@eqx.filter_jit
def _loss_value(u, epsilon, friction_smoothing, system, initial_states, spec: _RolloutSpec):
    return jnp.mean(
        _state_losses(u, epsilon, friction_smoothing, system, initial_states, spec, None)
    )


@eqx.filter_jit
def _state_loss_values(u, epsilon, friction_smoothing, system, initial_states, spec):
    """``(J_b,)`` of every initial state: the per-state forward rollout of the loss."""
    return (_state_losses(u, epsilon, friction_smoothing, system, initial_states, spec, None),)


def _population_losses(population, epsilon, friction_smoothing, system, initial_states, spec):
    """``J_b`` of every state for every candidate row of ``population``, as ``(batch,
    candidates)``: what a gradient-free tuner asks for (one compiled program per shape)."""
    losses = jax.vmap(
        lambda u: _state_losses(u, epsilon, friction_smoothing, system, initial_states, spec, None)
    )(population)
    return (losses.T,)


@eqx.filter_jit
def _state_values_and_gradients(u, epsilon, friction_smoothing, system, initial_states, spec):
    """``(J_b, dJ_b/du)`` of every initial state (``(batch,)`` and ``(batch, parameters)``).

    Per-state gradients cost what the batch gradient costs (the batch is vmapped either
    way).
    """
    if spec.gradient == "reverse":
        per_state = jax.value_and_grad(
            lambda v, x0: _state_loss(v, epsilon, friction_smoothing, system, x0, spec, spec.block)
        )
        return jax.vmap(per_state, in_axes=(None, 0))(u, initial_states)
    # Forward mode, one jvp per parameter (what jax.jacfwd does), keeping the values.
    losses = lambda v: _state_losses(
        v, epsilon, friction_smoothing, system, initial_states, spec, None
    )
    basis = jnp.eye(u.shape[0], dtype=u.dtype)
    values, tangents = jax.vmap(lambda v: jax.jvp(losses, (u,), (v,)))(basis)
    return values[0], tangents.T


@functools.partial(jax.jit, static_argnums=(2, 3))
def _combine_state_gradients(values, gradients, spike_factor: float | None, alpha: float = 1.0):
    """``(batch loss, gradient, states dropped)`` from the per-state results.

    The batch loss is the mean of the ``J_b`` (``alpha = 1``) or their ``CVaR_alpha``
    (`cvar_weights`), and the gradient the same weighted sum of the per-state gradients. A
    state whose gradient norm exceeds ``spike_factor`` times the batch median slid through a
    discontinuity the surrogate does not smooth (docs/tuning.md, "Gradients"); it is left out
    of this step's gradient (the other weights renormalised), not of the reported loss.
    """
    finite = jnp.isfinite(values) & jnp.all(jnp.isfinite(gradients), axis=1)
    norms = jnp.where(finite, jnp.linalg.norm(gradients, axis=1), jnp.nan)
    keep = finite
    if spike_factor is not None:
        keep = keep & (norms <= spike_factor * jnp.nanmedian(norms))
    value = cvar(values, alpha)
    if alpha == 1.0:
        weights = jnp.ones_like(values)
    else:
        weights = cvar_weights(jnp.where(jnp.isnan(values), jnp.inf, values), alpha)
    kept_weights = jnp.where(keep, weights, 0.0)
    total = jnp.sum(kept_weights)
    gradient = jnp.sum(jnp.where(keep[:, None], kept_weights[:, None] * gradients, 0.0), axis=0)
    gradient = gradient / jnp.where(total > 0, total, 1.0)
    # NaN gradients with a NaN loss, so that optax.apply_if_finite skips the update.
    gradient = jnp.where(jnp.isfinite(value) & (total > 0), gradient, jnp.nan)
    return value, gradient, jnp.sum((weights > 0) & ~keep)


_PER_STATE = {
    "loss": _state_loss_values,
    "gradient": _state_values_and_gradients,
    "population": eqx.filter_jit(_population_losses),
}


class TuningEvaluation(AbstractEvaluation):
    """The per-state results of one chunk of training states or scenarios, for the executor:
    ``(J_b,)`` (``kind="loss"``), ``(J_b, dJ_b/du)`` (``kind="gradient"``), with ``shared = (u,
    epsilon, friction_smoothing)`` of the step, or ``(J_b per candidate,)`` (``kind =
    "population"``, ``shared = (candidates, epsilon, friction_smoothing)``)."""

    system: ClosedLoop
    spec: _RolloutSpec = eqx.field(static=True)
    kind: str = eqx.field(static=True)

    def __call__(self, shared, batch) -> dict[str, Array]:
        """``batch = {"initial_states": (chunk, 2)}``, with ``"parameters"`` and ``"seeds"``
        for scenarios."""
        u, epsilon, friction_smoothing = shared
        items = batch if "parameters" in batch else batch["initial_states"]
        system, spec = self.system, self.spec
        if self.kind == "loss":
            losses = _state_losses(u, epsilon, friction_smoothing, system, items, spec, None)
            return {"loss": losses}
        if self.kind == "population":
            (losses,) = _population_losses(u, epsilon, friction_smoothing, system, items, spec)
            return {"loss": losses}
        values, gradients = _state_values_and_gradients(
            u, epsilon, friction_smoothing, system, items, spec
        )
        return {"loss": values, "gradient": gradients}


def _per_state(
    kind: str,
    u,
    epsilon,
    friction_smoothing,
    system,
    initial_states,
    spec,
    backend: AbstractBackend | None = None,
    chunk_size: int | None = None,
    runners: dict | None = None,
) -> tuple[Array, ...]:
    """The per-state results of `_PER_STATE` ``[kind]``: in one call for the whole batch
    (no ``backend`` and no ``chunk_size``: what benchmarks compile whole), else through the
    executor, ``chunk_size`` states at a time (default: an equal share per device or worker)
    on ``backend`` (default: this process's first device). ``runners`` keeps the compiled
    evaluations across the steps of a run. ``initial_states`` is a ``(batch, 2)`` array or a
    batch of scenarios (`_scenario`).

    Each state's result depends on that state and on the shape of its chunk alone, so for a
    given ``chunk_size`` the results are the same for any backend and worker count.
    """
    if backend is None and chunk_size is None:
        return _PER_STATE[kind](u, epsilon, friction_smoothing, system, initial_states, spec)
    backend = Devices(jax.devices()[:1]) if backend is None else backend
    if isinstance(initial_states, Mapping):
        batch = jax.tree.map(np.asarray, dict(initial_states))
    else:
        batch = {"initial_states": np.asarray(initial_states)}
    count = int(batch["initial_states"].shape[0])
    chunk = -(-count // backend.parallelism) if chunk_size is None else int(chunk_size)
    evaluation = TuningEvaluation(system=system, spec=spec, kind=kind)
    shared = (jnp.asarray(u), jnp.asarray(epsilon), jnp.asarray(friction_smoothing))
    key = (kind, id(system), spec, min(chunk, count), tuple(np.shape(u)))
    runner = None if runners is None else runners.get(key)
    execution = execute(
        evaluation,
        lambda start, stop: (jax.tree.map(lambda leaf: leaf[start:stop], batch), {}),
        count=count,
        chunk_size=chunk,
        backend=backend,
        shared=shared,
        runner=runner,
    )
    if runners is not None and runner is None:
        runners[key] = execution.runner
    names = ("loss", "gradient") if kind == "gradient" else ("loss",)
    return tuple(jnp.asarray(execution.arrays[name]) for name in names)


def _loss_and_gradient(
    u,
    epsilon,
    friction_smoothing,
    system,
    initial_states,
    spec,
    backend: AbstractBackend | None = None,
    chunk_size: int | None = None,
    runners: dict | None = None,
    alpha: float = 1.0,
):
    """``(batch loss, gradient, states dropped)`` of the training batch: the per-state results
    of `_state_values_and_gradients` (`_per_state`), then `_combine_state_gradients` with the
    CVaR level ``alpha`` (1: the mean). Benchmarks compile it whole with ``eqx.filter_jit``."""
    values, gradients = _per_state(
        "gradient",
        u,
        epsilon,
        friction_smoothing,
        system,
        initial_states,
        spec,
        backend,
        chunk_size,
        runners,
    )
    return _combine_state_gradients(values, gradients, spec.spike_factor, alpha)
