"""Gradient-based gain tuning through the rollout: `tune`, its loss, configuration and result.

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

import csv
import dataclasses
import functools
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, ArrayLike, Float

from .._core._names import TUNE_METHODS as _TUNE_METHODS
from .._core._validation import (
    check_callable,
    check_float_dtype,
    check_instance,
    check_integer,
    check_interval,
    check_nonnegative,
    check_positive,
    check_real,
    warn_if_implicit_float32,
)
from .._execute import (
    AbstractBackend,
    AbstractEvaluation,
    AbstractProgress,
    ChunkStore,
    Devices,
    Workers,
    check_workers,
    dumps,
    execute,
    fingerprint as run_fingerprint,
    read_arrays,
    write_arrays,
    write_json,
)
from .._loop._closed_loop import ClosedLoop, Observation
from .._loop._describe import describe_system
from .._loop._integrate import Metrics, integrate, step_count
from .._loop._options import RolloutOptions
from .._loop._paper import paper_example
from .._loop._params import (
    controller_name,
    get_parameters,
    parameter_constraint as parameter_constraint,
    resolve_lower_bounds,
    resolve_parameters,
    save_parameters,
    to_constrained,
    to_unconstrained,
    with_parameters,
)
from .._loop._smoothing import smooth_surrogate as smooth_surrogate
from .._physics._constraints import (
    ABOVE_ONE as ABOVE_ONE,
    POSITIVE as POSITIVE,
    UNIT_INTERVAL as UNIT_INTERVAL,
    Constraint as Constraint,
    above as above,
)
from .._scenarios._samplers import AbstractSampler, BoxSampler
from .._scenarios._scenario import (
    SINGLE_JOINT_STATE,
    ParameterSampler,
    Scenario,
    ScenarioSampler,
    apply_scenario,
    as_scenario_sampler,
    check_leaf_name,
    seed_paths,
    with_nominal_model,
)
from .._search import METHODS
from ._risk import cvar, cvar_weights, parse_risk, risk_value
from ._tune_methods import adversarial_scenarios, cmaes, nelder_mead
from ._worst_case import OBJECTIVES, SearchSpace

# ---------------------------------------------------------------------------------------------
# The loss.


class LossTerms(NamedTuple):
    """The per-trajectory terms of the tuning loss (docs/tuning.md).

    ``hidden_chattering`` is the chattering the hard ``sign(s)`` would add where the loop's
    switching function is smooth (`AbstractController.hidden_chattering_rate`): zero for the
    discontinuous loop, the surrogate's estimate of what it does not show otherwise.
    """

    itae: Array
    effort: Array
    chattering: Array
    late_settling: Array
    hidden_chattering: Array


@dataclasses.dataclass(frozen=True)
class TuningLoss:
    """The tuning loss: a batch mean over initial states ``x0_b`` of

        J_b = w_itae ITAE_b + w_effort E_b + w_chattering (C_b + H_b) + w_settling P_b

    with ``ITAE = int t |e| dt``, ``E = int u^2 dt``, ``C = sum_k |u_k - u_(k-1)|`` (the
    metrics of the Theory page), ``H = int 2 k q(s) / (|g| dt) dt`` the chattering the hard
    ``sign(s)`` would add where the switching function is smooth (zero for the discontinuous
    loop; ``k`` the switching gain, ``q`` `AbstractSwitching.hard_flip_fraction`;
    ``hidden_chattering = False`` leaves it out) and the smooth late-settling penalty

        P = (1/tol) int_{t > target_time} tau softplus((|e| - tol) / tau) dt,  tau = tol/sharpness

    which is about the time ``|e|`` spends outside the band ``tol`` after ``target_time``,
    weighted by how far outside (zero once ``e`` settles before ``target_time``). The
    settling time itself is piecewise constant in the gains, so it has no useful gradient;
    ``P`` does. Defaults: weights that make each term count at the paper's gains (measured in
    docs/tuning.md); ``target_time = 0.2`` s, the settling the paper reports for PT-NTSMC.
    """

    itae: float = 1.0
    effort: float = 1e-5
    chattering: float = 1e-7
    settling: float = 0.1
    target_time: float = 0.2
    tolerance: float = 1e-2
    sharpness: float = 10.0
    hidden_chattering: bool = True

    def __post_init__(self):
        for name in ("itae", "effort", "chattering", "settling", "target_time"):
            check_real(name, getattr(self, name))
            check_nonnegative(name, getattr(self, name))
        for name in ("tolerance", "sharpness"):
            check_real(name, getattr(self, name))
        if not isinstance(self.hidden_chattering, bool):
            raise ValueError(
                f"hidden_chattering = {self.hidden_chattering!r} is not allowed: it must be "
                "true or false"
            )
        check_positive("tolerance", self.tolerance)
        check_positive("sharpness", self.sharpness)

    def late_settling_rate(self, t: ArrayLike, e: ArrayLike) -> Array:
        """The integrand of ``P`` at time ``t`` for the tracking error ``e``."""
        tau = self.tolerance / self.sharpness
        excess = jnp.abs(jnp.asarray(e)) - self.tolerance
        rate = tau * jax.nn.softplus(excess / tau) / self.tolerance
        return jnp.where(jnp.asarray(t) > self.target_time, rate, jnp.zeros_like(rate))

    def combine(self, terms: LossTerms) -> Array:
        """``J_b`` from the per-trajectory terms."""
        chattering = terms.chattering
        if self.hidden_chattering:
            chattering = chattering + terms.hidden_chattering
        return (
            self.itae * terms.itae
            + self.effort * terms.effort
            + self.chattering * chattering
            + self.settling * terms.late_settling
        )


# ---------------------------------------------------------------------------------------------
# The smooth surrogate and the rollout of the loss.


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

    def vector_field(t, y, args):
        derivative, observation = system.evaluate(t, y[0])
        return derivative, integrands(t, y[0], observation, y[1][5])

    observe = (lambda t, y: system.observe(t, y[0])) if with_metrics else _zero_observation
    state0 = system.initial_state(x0)
    y0 = (state0, tuple(jnp.zeros((), x0.dtype) for _ in range(6)))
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
    first = jnp.stack(integrands(zero, state0, system.observe(zero, state0), zero))
    last = jnp.stack(
        integrands(zero + t1, final_state, system.observe(zero + t1, final_state), sums[5])
    )
    trapezoid = sums[:5] + 0.5 * dt * (last[:5] - first[:5])
    # The last sample's jump |u_N - u_(N-1)| has no step after it; add it in full.
    chattering = sums[2] + dt * last[2]
    terms = LossTerms(
        itae=trapezoid[0],
        effort=trapezoid[1],
        chattering=chattering,
        late_settling=trapezoid[3],
        hidden_chattering=trapezoid[4],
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


def check_box_size(name: str, corner: Sequence[float], state_names: Sequence[str]) -> None:
    """Raise unless a box corner has one value per component of the plant's state."""
    if len(corner) != len(state_names):
        raise ValueError(
            f"{name} has {len(corner)} values per corner, but the plant's state "
            f"{tuple(state_names)} has {len(state_names)} components"
        )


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


# ---------------------------------------------------------------------------------------------
# Configuration, result and the entry point.

OPTIMIZERS: dict[str, Callable[[float], optax.GradientTransformation]] = {
    "adam": optax.adam,
    "sgd": optax.sgd,
    "rmsprop": optax.rmsprop,
    "adabelief": optax.adabelief,
}
GRADIENTS = ("reverse", "forward")
#: The box of initial plant states ``(x1, x2)`` sampled by default: ``[-1, 1] x [-1, 1]``,
#: inside the box the default ENN covers (`ENN_BOX`) and around the reference's range.
DEFAULT_BOX = ((-1.0, -1.0), (1.0, 1.0))


#: The tuners of `TuneConfig.method`: gradient descent through the smooth surrogate, and two
#: gradient-free searches on the discontinuous loop (evosax's CMA-ES, scipy's Nelder-Mead).
TUNE_METHODS = _TUNE_METHODS


@dataclasses.dataclass(frozen=True)
class AdversarialConfig:
    """Adversarial tuning (`TuneConfig.adversarial`): before gradient step ``0``, ``every``,
    ``2 every``, ... a worst-case search (`worst_case`, ``method`` with ``budget`` rollouts of
    the discontinuous loop, ``batch_size`` candidates per batch, maximising ``objective``)
    over the scenario space of the run looks for the scenarios that break the current gains,
    and the ``add`` worst distinct ones found are added to the training batch for the rest of
    the run. Search ``k`` has seed ``TuneConfig.seed + k``; its horizon and step are the
    evaluation's (``evaluation_t1``, ``evaluation_dt``), its band the loss's ``tolerance``.
    """

    every: int = 10
    method: str = "cmaes"
    budget: int = 128
    batch_size: int = 16
    add: int = 2
    objective: str = "settling_time"

    def __post_init__(self):
        check_integer("adversarial every", self.every, lower=1)
        check_integer("adversarial budget", self.budget, lower=1)
        check_integer("adversarial batch_size", self.batch_size, lower=1)
        check_integer("adversarial add", self.add, lower=1)
        if self.method not in METHODS:
            raise ValueError(
                f"adversarial method = {self.method!r} is not allowed: use one of "
                f"{', '.join(METHODS)}"
            )
        if self.objective not in OBJECTIVES:
            raise ValueError(
                f"adversarial objective = {self.objective!r} is not allowed: use one of "
                f"{', '.join(OBJECTIVES)}"
            )
        if self.add > 6:
            raise ValueError(
                f"adversarial add = {self.add!r} is not allowed: a search reports at most 6 "
                "distinct worst scenarios"
            )


#: The fields of `TuneConfig` that hold one real number.
_REAL_FIELDS = (
    "t1",
    "dt",
    "learning_rate",
    "epsilon_start",
    "epsilon_end",
    "anneal_fraction",
    "friction_smoothing",
    "evaluation_t1",
    "evaluation_dt",
)


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything `tune` does, as data (saved into report.json).

    Tuning: ``steps`` optimiser steps of ``optimizer`` (an optax alias by name) with
    ``learning_rate`` on a training batch of ``batch_size`` initial states; ``heldout_size``
    further states are drawn from an independent key and never enter a gradient. States are
    uniform in ``initial_box = ((x1_lo, x2_lo), (x1_hi, x2_hi))``, from ``seed``. Each step
    rolls the smooth surrogate out over ``[0, t1]`` with step ``dt``; ``epsilon`` of
    ``tanh(s / epsilon)`` decays geometrically from ``epsilon_start`` to ``epsilon_end`` over
    the first ``anneal_fraction`` of the steps and stays there (the rest of the budget then
    minimises one fixed objective, the one ``*_loss_*`` of the result report).
    ``gradient``: ``"reverse"`` (two-level checkpointed reverse mode, block length
    ``checkpoint_every`` or about ``sqrt(t1/dt)``) or ``"forward"`` (one jvp per parameter).
    A training state whose gradient norm exceeds ``spike_factor`` times the batch median is
    left out of that step's gradient (``None``: never; history column ``dropped``); a step
    with a non-finite loss (a diverged rollout) is skipped.
    ``chunk_size``: the training gradient is computed ``chunk_size`` states at a time, one
    compiled program per chunk shape (``None``: the whole batch at once, or an equal share
    per worker of `tune`). XLA vectorises a batch by its shape, so the last bits of a state's
    result depend on the chunk it is computed in; fixing ``chunk_size`` makes a run give the
    same result for any number of workers.
    ``lower_bounds``: gains kept above a bound by their reparametrisation
    (`resolve_lower_bounds`; default: the switching gain above the plant's disturbance
    bound, ``{}``: none).
    Evaluation: the true discontinuous loop over ``[0, evaluation_t1]`` with
    ``evaluation_dt``, on the held-out states, before and after.
    ``risk``: the batch loss minimised, ``"mean"`` or ``"cvar:ALPHA"``, the mean of the worst
    ``ALPHA`` fraction of the batch (`cvar_weights`; ``ALPHA`` in ``(0, 1]``).
    ``method``: ``"gradient"`` (the above), ``"cmaes"`` (``steps`` generations of
    ``population_size``, initial width ``sigma`` in the unconstrained parameters) or
    ``"nelder-mead"`` (at most ``steps`` iterations from the simplex ``u0``,
    ``u0 + sigma e_i``), both on the discontinuous loop (`tune`).
    ``adversarial``: an `AdversarialConfig` (gradient method only), or ``None``.
    """

    parameters: tuple[str, ...] | None = None
    lower_bounds: Mapping[str, float] | None = None
    steps: int = 100
    batch_size: int = 8
    heldout_size: int = 32
    seed: int = 0
    initial_box: tuple[tuple[float, float], tuple[float, float]] = DEFAULT_BOX
    t1: float = 1.0
    dt: float = 1e-4
    optimizer: str = "adam"
    learning_rate: float = 0.05
    epsilon_start: float = 0.1
    epsilon_end: float = 0.03
    anneal_fraction: float = 0.5
    friction_smoothing: float = 2.5e-3
    gradient: str = "reverse"
    spike_factor: float | None = 100.0
    checkpoint_every: int | None = None
    chunk_size: int | None = None
    evaluation_t1: float = 2.0
    evaluation_dt: float = 1e-4
    loss: TuningLoss = dataclasses.field(default_factory=TuningLoss)
    risk: str = "mean"
    method: str = "gradient"
    population_size: int = 16
    sigma: float = 0.5
    adversarial: "AdversarialConfig | None" = None

    def __post_init__(self):
        check_integer("steps", self.steps, lower=0)
        check_integer("batch_size", self.batch_size, lower=1)
        check_integer("heldout_size", self.heldout_size, lower=1)
        check_integer("seed", self.seed, lower=0)
        for name in _REAL_FIELDS:
            check_real(name, getattr(self, name))
        if self.spike_factor is not None:
            check_real("spike_factor", self.spike_factor)
        if self.parameters is not None:
            if isinstance(self.parameters, str) or not all(
                isinstance(name, str) for name in self.parameters
            ):
                raise ValueError(
                    f"parameters = {self.parameters!r} is not allowed: it must be a list of "
                    'parameter names, e.g. ["K", "eta1"]'
                )
            object.__setattr__(self, "parameters", tuple(self.parameters))
        if self.lower_bounds is not None:
            if not isinstance(self.lower_bounds, Mapping):
                raise ValueError(
                    f"lower_bounds = {self.lower_bounds!r} is not allowed: it must map "
                    "parameter names to numbers"
                )
            bounds = {}
            for name, bound in self.lower_bounds.items():
                # finite and >= 0; resolve_lower_bounds checks the gain takes a lower bound
                check_real(f"lower bound of {name}", bound)
                check_nonnegative(f"lower bound of {name}", bound)
                bounds[str(name)] = float(bound)
            object.__setattr__(self, "lower_bounds", bounds)
        box_error = ValueError(
            f"initial_box = {self.initial_box!r} is not allowed: it must be "
            "((x1_lo, x2_lo, ...), (x1_hi, x2_hi, ...)), one finite lo < hi per state component"
        )
        try:
            lower, upper = (np.asarray(corner, float) for corner in self.initial_box)
        except (TypeError, ValueError):
            raise box_error from None
        if (
            lower.ndim != 1
            or lower.shape != upper.shape
            or lower.size < 1
            or not np.all(np.isfinite(lower) & np.isfinite(upper) & (lower < upper))
        ):
            raise box_error
        object.__setattr__(
            self, "initial_box", (tuple(map(float, lower)), tuple(map(float, upper)))
        )
        steps = step_count(0.0, self.t1, self.dt)
        evaluation = ("t0", "evaluation_t1", "evaluation_dt")
        step_count(0.0, self.evaluation_t1, self.evaluation_dt, names=evaluation)
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(
                f"optimizer = {self.optimizer!r} is not allowed: use one of {sorted(OPTIMIZERS)}"
            )
        check_positive("learning_rate", self.learning_rate)
        if self.spike_factor is not None:
            check_interval("spike_factor", self.spike_factor, lower=1.0, lower_open=False)
        check_positive("epsilon_start", self.epsilon_start)
        check_interval(
            "epsilon_end", self.epsilon_end, lower=0.0, upper=self.epsilon_start, upper_open=False
        )
        check_interval(
            "anneal_fraction", self.anneal_fraction, lower=0.0, upper=1.0, upper_open=False
        )
        check_positive("friction_smoothing", self.friction_smoothing)
        if self.gradient not in GRADIENTS:
            raise ValueError(f"gradient = {self.gradient!r} is not allowed: use one of {GRADIENTS}")
        if self.checkpoint_every is not None:
            check_integer("checkpoint_every", self.checkpoint_every, lower=1)
            if steps % self.checkpoint_every:
                raise ValueError(
                    f"checkpoint_every = {self.checkpoint_every!r} is not allowed: it must "
                    f"divide the number of steps {steps}"
                )
        if self.chunk_size is not None:
            check_integer("chunk_size", self.chunk_size, lower=1)
            if self.chunk_size > self.batch_size:
                raise ValueError(
                    f"chunk_size = {self.chunk_size!r} is not allowed: it must be at most the "
                    f"batch size, batch_size = {self.batch_size}"
                )
        if isinstance(self.loss, Mapping):
            object.__setattr__(self, "loss", TuningLoss(**self.loss))
        if not isinstance(self.loss, TuningLoss):
            raise ValueError(
                f"loss = {self.loss!r} is not allowed: it must be a TuningLoss or a mapping of "
                "its fields"
            )
        parse_risk(self.risk)
        if self.method not in TUNE_METHODS:
            raise ValueError(
                f"method = {self.method!r} is not allowed: use one of {', '.join(TUNE_METHODS)}"
            )
        check_integer("population_size", self.population_size, lower=2)
        check_real("sigma", self.sigma)
        check_positive("sigma", self.sigma)
        if isinstance(self.adversarial, Mapping):
            object.__setattr__(self, "adversarial", AdversarialConfig(**self.adversarial))
        if self.adversarial is not None:
            if not isinstance(self.adversarial, AdversarialConfig):
                raise ValueError(
                    f"adversarial = {self.adversarial!r} is not allowed: it must be an "
                    "AdversarialConfig, a mapping of its fields, or None"
                )
            if self.method != "gradient":
                raise ValueError(
                    f"adversarial tuning is not allowed with method = {self.method!r}: it "
                    "alternates gradient steps with worst-case searches (method='gradient')"
                )

    def training_options(self) -> RolloutOptions:
        """The rollout of every training step: ``[0, t1]`` with step ``dt``, the loss's band."""
        return RolloutOptions(t1=self.t1, dt=self.dt, tolerance=self.loss.tolerance)

    def evaluation_options(self) -> RolloutOptions:
        """The rollout of the evaluations before and after tuning (and of the adversary's
        search): ``[0, evaluation_t1]`` with step ``evaluation_dt``, the loss's band."""
        return RolloutOptions(
            t1=self.evaluation_t1, dt=self.evaluation_dt, tolerance=self.loss.tolerance
        )

    def to_dict(self) -> dict[str, Any]:
        """The configuration as JSON-friendly data (`from_dict` inverts it)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TuneConfig":
        """Rebuild a configuration from `to_dict` output; unknown keys raise ``ValueError``."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - fields)
        if unknown:
            raise ValueError(f"unknown TuneConfig key(s) {unknown}; allowed: {sorted(fields)}")
        data = dict(data)
        if isinstance(data.get("loss"), Mapping):
            data["loss"] = TuningLoss(**data["loss"])
        if isinstance(data.get("adversarial"), Mapping):
            data["adversarial"] = AdversarialConfig(**data["adversarial"])
        if "initial_box" in data:
            data["initial_box"] = tuple(tuple(corner) for corner in data["initial_box"])
        return cls(**data)

    def box_sampler(self, state_names: Sequence[str] = SINGLE_JOINT_STATE) -> BoxSampler:
        """The initial states of ``initial_box`` as a `BoxSampler` over the plant's
        ``state_names`` (scenario tuning's default initial-state sampler)."""
        lower, upper = self.initial_box
        check_box_size("initial_box", lower, state_names)
        ranges = {name: (lo, hi) for name, lo, hi in zip(state_names, lower, upper, strict=True)}
        return BoxSampler(ranges=ranges)

    def epsilon_schedule(self) -> optax.Schedule:
        """``epsilon_k = max(epsilon_start (epsilon_end / epsilon_start)^(k / m), epsilon_end)``
        with ``m = anneal_fraction * steps`` (at least 1)."""
        return optax.exponential_decay(
            init_value=self.epsilon_start,
            transition_steps=max(round(self.anneal_fraction * self.steps), 1),
            decay_rate=self.epsilon_end / self.epsilon_start,
            end_value=self.epsilon_end,
        )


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


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """What `tune` returns.

    ``system``: the tuned closed loop with its original, discontinuous law and plant.
    ``parameters`` / ``initial_parameters``: the tuned names and their values after/before.
    ``history``: per step ``step``, ``loss`` (training batch, surrogate at that step's
    ``epsilon``), ``gradient_norm`` (of the unconstrained gradient), ``epsilon``, ``skipped``,
    ``dropped`` (training states left out of the gradient) and each tuned parameter, with a
    last row at the final gains. For CMA-ES and Nelder-Mead a row is a generation or an
    iteration: ``loss`` is the best discontinuous batch loss so far and the parameters are
    that candidate's; ``gradient_norm`` and ``epsilon`` are NaN (no gradient, no surrogate).
    ``train_loss_*`` and ``heldout_loss_*``: the surrogate loss (its batch risk, `risk_value`)
    at ``epsilon_end`` before/after.
    ``evaluation``: the discontinuous loop on the held-out states, ``"before"`` and
    ``"after"`` (`TrajectoryEvaluation.summary`); ``surrogate_evaluation`` the same for the
    smooth surrogate at ``epsilon_end`` (its ``chattering + hidden_chattering`` is its
    estimate of the discontinuous loop's ``chattering``). ``stats``: timings, skipped steps,
    the lower bounds kept, the method and risk, the number of training scenarios, the
    scenario sampler and each adversarial round (``adversarial_rounds``: the step, the worst
    value found and the scenarios added).
    """

    system: ClosedLoop
    controller: str
    parameters: dict[str, float]
    initial_parameters: dict[str, float]
    history: dict[str, np.ndarray]
    train_loss_before: float
    train_loss_after: float
    heldout_loss_before: float
    heldout_loss_after: float
    evaluation: dict[str, dict[str, Any]]
    surrogate_evaluation: dict[str, dict[str, Any]]
    stats: dict[str, Any]
    config: TuneConfig

    def report(self) -> dict[str, Any]:
        """The content of report.json."""
        config = self.config
        return {
            "controller": self.controller,
            "tuned_parameters": list(self.parameters),
            "initial_parameters": self.initial_parameters,
            "parameters": self.parameters,
            "train_loss_before": self.train_loss_before,
            "train_loss_after": self.train_loss_after,
            "heldout_loss_before": self.heldout_loss_before,
            "heldout_loss_after": self.heldout_loss_after,
            "surrogate": {
                "loss_at_epsilon": config.epsilon_end,
                "friction_smoothing": config.friction_smoothing,
                "t1": config.t1,
                "dt": config.dt,
                "heldout_evaluation": {
                    "t1": config.evaluation_t1,
                    "dt": config.evaluation_dt,
                    **self.surrogate_evaluation,
                },
            },
            "discontinuous": {
                "t1": config.evaluation_t1,
                "dt": config.evaluation_dt,
                "heldout_loss_before": self.evaluation["before"]["loss"],
                "heldout_loss_after": self.evaluation["after"]["loss"],
                **self.evaluation,
            },
            "stats": self.stats,
            "config": config.to_dict(),
            "x64": bool(jax.config.read("jax_enable_x64")),
        }


#: The file in ``tune(..., resume=DIR)`` that holds the state of the run after each step.
TUNE_STATE_FILE = "tune_state.npz"


def _run_config(system, config, optimizer, epsilon_schedule) -> dict[str, Any]:
    """What a resumed run must share with the interrupted one (with the system's leaves)."""

    return {
        "config": config.to_dict(),
        "custom_optimizer": optimizer is not None,
        "custom_epsilon_schedule": epsilon_schedule is not None,
        "x64": bool(jax.config.read("jax_enable_x64")),
        "system": describe_system(system),
    }


def _write_tune_state(path: Path, fingerprint: str, **fields: Any) -> None:
    arrays = {
        "fingerprint": np.asarray(fingerprint),
        "next_step": np.asarray(fields["next_step"]),
        "u": np.asarray(fields["u"]),
        "skipped_steps": np.asarray(fields["skipped_steps"]),
        "step_times": np.asarray(fields["step_times"], dtype=float),
        "compile_time": np.asarray(
            np.nan if fields["compile_time"] is None else fields["compile_time"]
        ),
        "history_keys": np.asarray(list(fields["history"])),
    }
    for i, leaf in enumerate(jax.tree.leaves(fields["optimizer_state"])):
        arrays[f"optimizer_{i}"] = np.asarray(leaf)
    for i, values in enumerate(fields["history"].values()):
        arrays[f"history_{i}"] = np.asarray(values, dtype=float)
    for key, value in fields.get("extra", {}).items():
        arrays[f"extra_{key}"] = np.asarray(value)
    write_arrays(path, arrays)


def _read_tune_state(path: Path, fingerprint: str, optimizer_state: Any) -> dict[str, Any]:
    """The saved run state; ``ValueError`` if it belongs to another system or configuration."""
    try:
        saved = read_arrays(path)
    except ValueError as error:
        raise ValueError(f"tuning state: {error}") from None
    if str(saved.get("fingerprint")) != fingerprint:
        raise ValueError(
            f"tuning state {str(path)!r} belongs to another system or configuration; use "
            "another folder (or delete the file) to start afresh"
        )
    leaves, treedef = jax.tree.flatten(optimizer_state)
    restored = [
        jnp.asarray(saved[f"optimizer_{i}"], dtype=jnp.asarray(leaf).dtype)
        for i, leaf in enumerate(leaves)
    ]
    keys = [str(key) for key in saved["history_keys"]]
    history = {
        key: [int(v) if key in ("step", "dropped") else float(v) for v in saved[f"history_{i}"]]
        for i, key in enumerate(keys)
    }
    compile_time = float(saved["compile_time"])
    return {
        "next_step": int(saved["next_step"]),
        "u": jnp.asarray(saved["u"]),
        "optimizer_state": jax.tree.unflatten(treedef, restored),
        "history": history,
        "skipped_steps": int(saved["skipped_steps"]),
        "step_times": [float(v) for v in saved["step_times"]],
        "compile_time": None if math.isnan(compile_time) else compile_time,
        "extra": {key[6:]: value for key, value in saved.items() if key.startswith("extra_")},
    }


def sample_scenarios(
    sampler: ScenarioSampler, config: TuneConfig, system: ClosedLoop
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(training, held_out)`` scenarios of ``sampler``: indices ``0 .. batch_size - 1`` and
    the next ``heldout_size`` of the same design and seed (``config.seed``), so the held-out
    scenarios are drawn from the same distribution and never trained on. Initial points in
    error coordinates become plant states with the reference at ``t = 0``."""
    count = config.batch_size + config.heldout_size
    drawn = sampler.sample(config.seed, np.arange(count), count)
    points = np.asarray(drawn.initial_state, dtype=np.float64)
    if drawn.coordinates != "state":
        reference = system.reference(0.0)
        points = points + np.asarray([reference.position, reference.velocity], np.float64)

    def part(start: int, stop: int) -> dict[str, Any]:
        return {
            "initial_states": np.asarray(points[start:stop]),
            "parameters": {
                name: np.asarray(values[start:stop], dtype=np.float64)
                for name, values in drawn.leaves.items()
            },
            "seeds": np.asarray(drawn.seed[start:stop], dtype=np.int32),
        }

    return part(0, config.batch_size), part(config.batch_size, count)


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


def tune(
    system: ClosedLoop | str,
    *,
    config: TuneConfig | None = None,
    scenarios: Any = None,
    optimizer: optax.GradientTransformation | None = None,
    epsilon_schedule: optax.Schedule | None = None,
    callback: Callable[[int, float, dict[str, float]], None] | None = None,
    resume: str | Path | None = None,
    workers: int | None = None,
    progress: AbstractProgress | None = None,
) -> TuneResult:
    """Tune the gains of ``system`` on the `TuningLoss` of its rollout: by gradient descent
    through the smooth surrogate, or by CMA-ES or Nelder-Mead on the discontinuous loop.

    By default PT-NTSMC tunes ``K``, ``eta1``, ``eta2`` of (7), (25) and the ENN rates
    ``lambda1..lambda4`` of (34)-(37); the fixed-time SMC ``xi1..xi4`` and ``D2`` of (50)-(51)
    and the same rates: what the modules declare tuned by default (`parameter`);
    ``config.parameters`` names others (``alpha``, ``beta``, ``h``, ``z1``, ...), never
    ``T1``/``T2``. The switching gain (``K``, ``D2``) stays above the disturbance bound of the
    controller's model of the plant unless ``config.lower_bounds`` says otherwise
    (`resolve_lower_bounds`). The batch loss is the mean of the per-scenario losses or their
    CVaR (``config.risk``, `cvar_weights`).

    ``config.method = "gradient"``: each step differentiates the smooth surrogate
    (`smooth_surrogate`) on the training batch and applies the optimiser to the unconstrained
    parameters; a training state whose gradient is an outlier (``config.spike_factor``) is
    left out of that step's gradient, a step with a non-finite loss is skipped
    (``optax.apply_if_finite``). ``config.adversarial`` alternates the steps with worst-case
    searches whose worst scenarios join the training batch (`AdversarialConfig`).
    ``"cmaes"``: ``config.steps`` generations of ``config.population_size`` candidates around
    the initial gains (width ``config.sigma`` in the unconstrained parameters), each a batch
    rollout of the discontinuous loop. ``"nelder-mead"``: at most ``config.steps`` iterations
    of scipy's Nelder-Mead from the simplex ``u0``, ``u0 + sigma e_i``. Every method moves the
    same unconstrained parameters, so the constraints hold for all of them.

    Args:
        system: a [`ClosedLoop`][ptsmc_jax.ClosedLoop], or a controller name for
            [`paper_example`][ptsmc_jax.paper_example] (``"ptntsmc"``, ``"fixed_time"``, ...).
        config: a [`TuneConfig`][ptsmc_jax.TuneConfig] (or a mapping of its fields).
        scenarios: tune over scenarios instead of the nominal loop: a `ScenarioSampler`
            (initial states times true-plant, disturbance, ... leaves), a `ParameterSampler`
            (initial states uniform in ``config.initial_box``) or an initial-state sampler.
            Training scenarios are its indices ``0 .. batch_size - 1``, held-out ones the next
            ``heldout_size``; varying ``plant.*`` varies the true plant only (the controller's
            model stays nominal).
        optimizer: an optax transformation (default: the ``config.optimizer`` alias with
            ``config.learning_rate``).
        epsilon_schedule: overrides the annealing of the surrogate's ``epsilon``.
        callback: ``callback(step, loss, parameters)``, called after every step (generation,
            iteration).
        resume: a folder where the state of the run is written after every step
            (``tune_state.npz``, or the gradient-free methods' evaluations); a run started
            again with the same folder, system, scenarios and configuration continues after
            the last finished step and gives the result of an uninterrupted run (a different
            system or configuration raises ``ValueError`` naming the settings that differ; a
            custom ``optimizer`` or ``epsilon_schedule`` is the caller's to keep the same).
            ``ptsmc tune`` passes its ``--out``.
        workers: compute the training batch in that many worker processes, each pinned to
            one CPU and given an equal share of the batch (the executor's `Workers` backend,
            which `sweep` uses too); ``None`` computes it in this process (docs/tuning.md,
            "Several CPUs"). With a fixed ``TuneConfig.chunk_size`` the result is the same bit
            for bit for any number of workers, none included.
        progress: receives a note when a run resumes (`AbstractProgress.note`).

    Returns:
        A [`TuneResult`][ptsmc_jax.TuneResult]: the tuned system and gains, the history, the
        surrogate's and the discontinuous loop's held-out evaluations, and stats.

    Raises:
        ValueError: for bad input (unknown or predefined names, invalid initial gains, bad
            configuration or scenarios), naming it.
    """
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
    if workers is not None:
        check_workers(workers)
    if isinstance(system, str):
        system = paper_example(system)
    check_instance("system", system, ClosedLoop, hint="or a controller name of paper_example")
    warn_if_implicit_float32()
    check_float_dtype("system", system)
    names = resolve_parameters(system, config.parameters)
    bounds = resolve_lower_bounds(system, names, config.lower_bounds)
    name = controller_name(system)
    initial_values = {key: float(value) for key, value in get_parameters(system).items()}
    u = to_unconstrained(system, names, initial_values, bounds)
    alpha = parse_risk(config.risk)
    sampler = _as_scenario_sampler(scenarios, config, system.state_names)
    adversarial = config.adversarial
    seeded = False
    train_states: Any
    heldout_states: Any
    if sampler is None:
        train_states, heldout_states = _nominal_batches(config, adversarial is not None)
    else:
        sampler.check_system(system)
        sampler.check_size(config.batch_size + config.heldout_size)
        if any(leaf.startswith("plant.") for leaf in sampler.names):
            system = cast(ClosedLoop, with_nominal_model(system))
        seeded = bool(seed_paths(system))
        train_states, heldout_states = sample_scenarios(sampler, config, system)
    space = None
    if adversarial is not None:
        space = (
            ScenarioSampler(config.box_sampler(system.state_names)) if sampler is None else sampler
        )
        SearchSpace.from_sampler(space)  # refuses a space a search cannot explore
    chunk_size = config.chunk_size
    if adversarial is not None and chunk_size is None:
        # the batch grows by `add` per search: chunks of a divisor of both keep one program
        chunk_size = math.gcd(config.batch_size, adversarial.add)
    num_steps = step_count(0.0, config.t1, config.dt)
    block = config.checkpoint_every or checkpoint_block(num_steps)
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
    schedule = config.epsilon_schedule() if epsilon_schedule is None else epsilon_schedule
    transformation = OPTIMIZERS[config.optimizer](config.learning_rate)
    transformation = transformation if optimizer is None else optimizer
    transformation = optax.apply_if_finite(transformation, max_consecutive_errors=2**31 - 1)
    # optax's bias corrections mix int32 counts with floats: they need standard promotion,
    # whatever the caller chose (jax_numpy_dtype_promotion="strict" is a valid choice).
    with jax.numpy_dtype_promotion("standard"):
        state = transformation.init(u)
    smoothing = jnp.asarray(config.friction_smoothing, dtype=float)

    history: dict[str, list[float]] = {
        key: []
        for key in ("step", "loss", "gradient_norm", "epsilon", "skipped", "dropped", *names)
    }

    def record(step: int, epsilon: float, value, norm: float, skipped: bool, dropped: int, at):
        history["step"].append(step)
        history["dropped"].append(dropped)
        history["loss"].append(float(value))
        history["gradient_norm"].append(norm)
        history["epsilon"].append(epsilon)
        history["skipped"].append(float(skipped))
        for key, parameter in to_constrained(system, names, jnp.asarray(at), bounds).items():
            history[key].append(float(parameter))

    def current_values(vector) -> dict[str, float]:
        constrained = to_constrained(system, names, jnp.asarray(vector), bounds)
        return {key: float(v) for key, v in constrained.items()}

    step_times: list[float] = []
    skipped_steps = 0
    compile_time = None
    first_step, resumed_from = 0, None
    rounds: list[dict[str, Any]] = []
    state_path = None if resume is None else Path(resume) / TUNE_STATE_FILE
    run_config = _run_config(system, config, optimizer, epsilon_schedule)
    run_config["scenarios"] = None if sampler is None else sampler.describe()
    fingerprint = run_fingerprint(run_config, system)
    store = None
    if resume is not None:  # claims the folder, or names the settings that differ
        store = ChunkStore(
            resume,
            record="tune.json",
            config=run_config,
            fingerprint=fingerprint,
            progress=progress,
        )
    if config.method == "gradient" and state_path is not None and state_path.exists():
        saved = _read_tune_state(state_path, fingerprint, state)
        if progress is not None:
            progress.note(
                f"resuming: steps 1 to {saved['next_step']} of {config.steps} reused from "
                f"{state_path}"
            )
        u, state, history = saved["u"], saved["optimizer_state"], saved["history"]
        first_step = resumed_from = saved["next_step"]
        skipped_steps, step_times = saved["skipped_steps"], saved["step_times"]
        compile_time = saved["compile_time"]
        if adversarial is not None:
            train_states, rounds = _restore_training(saved["extra"], train_states)
    compiled_here = False
    backend = Devices(jax.devices()[:1]) if workers is None else Workers(workers)
    runners: dict = {}
    gradient_free = None
    with backend:

        def batch_gradient(vector: Array, epsilon: float):
            return _loss_and_gradient(
                vector,
                jnp.asarray(epsilon, dtype=float),
                smoothing,
                system,
                train_states,
                spec,
                backend,
                chunk_size,
                runners,
                alpha,
            )

        def batch_losses(candidates: np.ndarray) -> np.ndarray:
            """The discontinuous batch loss of each candidate row (gradient-free tuners)."""
            (losses,) = _per_state(
                "population",
                jnp.asarray(candidates, dtype=u.dtype),
                jnp.asarray(config.epsilon_end, dtype=float),
                smoothing,
                system,
                train_states,
                spec._replace(smooth=False),
                backend,
                chunk_size,
                runners,
            )
            # (states, candidates): the risk of each candidate's column
            return np.asarray(jax.vmap(lambda column: cvar(column, alpha), in_axes=1)(losses))

        if config.method == "gradient":
            for step in range(first_step, config.steps):
                if adversarial is not None and step % adversarial.every == 0:
                    assert space is not None
                    if len(rounds) <= step // adversarial.every:
                        found_states, found_values, info = adversarial_scenarios(
                            with_parameters(system, current_values(u)),
                            space,
                            adversarial=adversarial,
                            seed=config.seed + len(rounds),
                            options=config.evaluation_options(),
                        )
                        train_states = _append_scenarios(train_states, found_states, found_values)
                        rounds.append({"step": step, **info})
                epsilon = float(jnp.asarray(schedule(step)))
                start = time.perf_counter()
                value, gradient, dropped = batch_gradient(u, epsilon)
                value = jax.block_until_ready(value)
                elapsed = time.perf_counter() - start
                if not compiled_here:  # the first call of this process compiles
                    compiled_here = True
                    compile_time = elapsed if compile_time is None else compile_time
                else:
                    step_times.append(elapsed)
                norm = float(jnp.linalg.norm(gradient))
                skipped = not (math.isfinite(float(value)) and math.isfinite(norm))
                skipped_steps += skipped
                record(step, epsilon, value, norm, skipped, int(dropped), u)
                with jax.numpy_dtype_promotion("standard"):
                    updates, state = transformation.update(gradient, state, u)
                    u = jnp.asarray(optax.apply_updates(u, updates))
                if state_path is not None:
                    _write_tune_state(
                        state_path,
                        fingerprint,
                        next_step=step + 1,
                        u=u,
                        optimizer_state=state,
                        history=history,
                        skipped_steps=skipped_steps,
                        step_times=step_times,
                        compile_time=compile_time,
                        extra=_training_extra(train_states, rounds) if adversarial else {},
                    )
                if callback is not None:
                    callback(step, float(value), current_values(u))
        else:
            last = {"time": time.perf_counter()}

            def on_step(step: int, loss: float, best: np.ndarray) -> None:
                nonlocal compile_time
                now = time.perf_counter()
                if step == 0:
                    compile_time = now - last["time"]
                else:
                    step_times.append(now - last["time"])
                last["time"] = now
                record(step, math.nan, loss, math.nan, False, 0, best)
                if callback is not None:
                    callback(step, float(loss), current_values(best))

            u0 = np.asarray(u, dtype=np.float64)
            if config.method == "cmaes":
                gradient_free = cmaes(
                    batch_losses,
                    u0,
                    generations=config.steps,
                    population_size=config.population_size,
                    sigma=config.sigma,
                    seed=config.seed,
                    store=store,
                    on_step=on_step,
                )
            else:
                gradient_free = nelder_mead(
                    batch_losses,
                    u0,
                    iterations=config.steps,
                    sigma=config.sigma,
                    store=store,
                    on_step=on_step,
                )
            if gradient_free.resumed and progress is not None:
                progress.note(f"resuming: {gradient_free.resumed} evaluations reused from {resume}")
            u = jnp.asarray(gradient_free.u, dtype=u.dtype)

        epsilon_end = config.epsilon_end
        if epsilon_schedule is not None:
            epsilon_end = float(jnp.asarray(epsilon_schedule(config.steps)))
        if config.method == "gradient":
            final_value, final_gradient, final_dropped = batch_gradient(u, epsilon_end)
            final_norm = float(jnp.linalg.norm(final_gradient))
            record(config.steps, epsilon_end, final_value, final_norm, False, int(final_dropped), u)
        else:
            assert gradient_free is not None
            record(config.steps, math.nan, gradient_free.loss, math.nan, False, 0, u)

        u0 = to_unconstrained(system, names, initial_values, bounds)
        end = jnp.asarray(epsilon_end, dtype=float)

        def surrogate_loss(vector, states):
            (values,) = _per_state(
                "loss",
                vector,
                end,
                smoothing,
                system,
                states,
                spec,
                backend,
                chunk_size,
                runners,
            )
            return risk_value(np.asarray(values), alpha)

        surrogate_losses = {
            f"{label}_loss_{when}": surrogate_loss(vector, states)
            for label, states in (("train", train_states), ("heldout", heldout_states))
            for when, vector in (("before", u0), ("after", u))
        }

    tuned_values = current_values(u)
    tuned = with_parameters(system, tuned_values)

    def held_out(candidate: ClosedLoop) -> dict[str, Any]:
        scenarios = heldout_states if isinstance(heldout_states, Mapping) else None
        evaluation = evaluate_gains(
            candidate,
            _states_of(heldout_states),
            options=config.evaluation_options(),
            loss=config.loss,
            parameters=None if scenarios is None else scenarios["parameters"],
            seeds=scenarios["seeds"] if scenarios is not None and seeded else None,
        )
        summary = evaluation.summary()
        if alpha != 1.0:
            summary["risk"] = risk_value(np.asarray(evaluation.loss), alpha)
        return summary

    candidates = (("before", system), ("after", tuned))
    evaluation = {label: held_out(candidate) for label, candidate in candidates}
    surrogate_evaluation = {
        label: held_out(smooth_surrogate(candidate, end, smoothing))
        for label, candidate in candidates
    }
    stats = {
        "method": config.method,
        "risk": config.risk,
        "gradient": config.gradient if config.method == "gradient" else None,
        "checkpoint_block": block
        if config.method == "gradient" and config.gradient == "reverse"
        else None,
        "rollout_steps": num_steps,
        "workers": workers,
        "first_step_seconds": compile_time,
        "mean_step_seconds": float(np.mean(step_times)) if step_times else None,
        "step_seconds": [float(v) for v in step_times],
        "skipped_steps": int(skipped_steps),
        "lower_bounds": bounds,
        "resumed_from_step": resumed_from,
        "dropped_state_gradients": int(sum(history["dropped"][:-1])),
        "batch_evaluations": None if gradient_free is None else gradient_free.evaluations,
        "training_scenarios": int(np.shape(_states_of(train_states))[0]),
        "scenarios": None if sampler is None else sampler.describe(),
        "adversarial_rounds": rounds if adversarial is not None else None,
    }
    return TuneResult(
        system=tuned,
        controller=name,
        parameters=tuned_values,
        initial_parameters={key: initial_values[key] for key in names},
        history={key: np.asarray(values) for key, values in history.items()},
        **surrogate_losses,
        evaluation=evaluation,
        surrogate_evaluation=surrogate_evaluation,
        stats=stats,
        config=config,
    )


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


def _training_extra(batch: dict[str, Any], rounds: list[dict[str, Any]]) -> dict[str, Any]:
    """The adversarial run's training batch and rounds, for tune_state.npz."""
    arrays = {
        "train_states": np.asarray(batch["initial_states"]),
        "train_seeds": np.asarray(batch["seeds"]),
        "train_names": np.asarray(list(batch["parameters"]), dtype=str),
        "rounds": np.asarray(dumps(rounds)),
    }
    for i, column in enumerate(batch["parameters"].values()):
        arrays[f"train_parameter_{i}"] = np.asarray(column)
    return arrays


def _restore_training(extra: dict[str, Any], batch: dict[str, Any]):
    """Inverse of `_training_extra`."""
    names = [str(name) for name in extra["train_names"]]
    restored = {
        "initial_states": np.asarray(extra["train_states"]),
        "parameters": {
            name: np.asarray(extra[f"train_parameter_{i}"]) for i, name in enumerate(names)
        },
        "seeds": np.asarray(extra["train_seeds"]).astype(np.int32),
    }
    return restored, json.loads(str(extra["rounds"]))


# ---------------------------------------------------------------------------------------------
# Files.


def write_history(path: str | Path, history: Mapping[str, np.ndarray]) -> None:
    """Write the tuning history as CSV: one row per step, one column per quantity."""
    keys = list(history)
    with Path(path).open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(keys)
        for row in zip(*(history[key] for key in keys), strict=True):
            writer.writerow(
                [
                    int(v) if key in ("step", "skipped", "dropped") else repr(float(v))
                    for key, v in zip(keys, row, strict=True)
                ]
            )


def read_history(path: str | Path) -> dict[str, np.ndarray]:
    """Read a history.csv written by `write_history`."""
    with Path(path).open(newline="") as file:
        rows = list(csv.DictReader(file))
    if not rows:
        raise ValueError(f"history file {str(path)!r} has no rows")
    return {key: np.asarray([float(row[key]) for row in rows]) for key in rows[0]}


def save_tuning(out_dir: str | Path, result: TuneResult) -> dict[str, Path]:
    """Write ``params.json`` (via `save_parameters`, loadable by ``ptsmc reproduce --params``
    and ``ptsmc sweep --params``), ``history.csv`` and ``report.json`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "params": out / "params.json",
        "history": out / "history.csv",
        "report": out / "report.json",
    }
    save_parameters(
        paths["params"],
        result.system,
        source="ptsmc tune",
        tuned=list(result.parameters),
        heldout_loss_before=result.heldout_loss_before,
        heldout_loss_after=result.heldout_loss_after,
    )
    write_history(paths["history"], result.history)
    write_json(paths["report"], result.report())
    return paths
