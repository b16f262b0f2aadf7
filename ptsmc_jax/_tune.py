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
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, ArrayLike, Float

from ._closed_loop import ClosedLoop, Observation
from ._execute import (
    AbstractBackend,
    AbstractEvaluation,
    AbstractProgress,
    ChunkStore,
    Devices,
    Workers,
    check_workers,
    execute,
    fingerprint as run_fingerprint,
    read_arrays,
    write_arrays,
    write_json,
)
from ._friction import SmoothStribeckFriction, StribeckFriction
from ._functions import AbstractSwitching, SmoothSign
from ._integrate import Metrics, integrate, step_count
from ._paper import paper_example
from ._params import (
    controller_name,
    get_parameters,
    parameter_names,
    save_parameters,
    switching_gain_name,
    with_parameters,
)
from ._validation import (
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

# ---------------------------------------------------------------------------------------------
# Which parameters are tuned, and how each is kept inside its allowed set.

#: Parameters the user predefines and `tune` never changes (the predefined times of (7), (25)).
PREDEFINED_PARAMETERS: tuple[str, ...] = ("T1", "T2")

_ENN_RATES = ("lambda1", "lambda2", "lambda3", "lambda4")

#: What `tune` tunes when ``parameters`` is not given (names absent from a system are dropped).
DEFAULT_TUNED_PARAMETERS: dict[str, tuple[str, ...]] = {
    "ptntsmc": ("K", "eta1", "eta2", *_ENN_RATES),
    "fixed_time": ("xi1", "xi2", "xi3", "xi4", "D2", *_ENN_RATES),
    "linear": ("slope", "rate", "K", *_ENN_RATES),
    "finite_time": ("beta", "rate", "K", *_ENN_RATES),
}

#: Parameters whose allowed set couples them with another, which a reparametrisation of each
#: alone cannot keep: the terminal SMC's ``1 < p/q < 2`` (`TerminalSlidingModeController`).
COUPLED_PARAMETERS: dict[str, str] = {
    "p": "p and q of the terminal SMC must keep 1 < p/q < 2 together",
    "q": "p and q of the terminal SMC must keep 1 < p/q < 2 together",
}

#: Log-gains are squashed smoothly into [-30, 30]: every float of ``u`` maps to a gain in
#: (1e-13, 1e13), so no step, however large, produces 0 or inf.
LOG_GAIN_BOUND = 30.0
#: Exponents in (0, 1) stay this far inside the interval, so that they stay strictly inside in
#: float32 too (``sigmoid`` rounds to exactly 1 for ``u > 17``).
INTERVAL_MARGIN = 1e-6


class Constraint(NamedTuple):
    """A smooth bijection from the real line onto a parameter's allowed open set.

    ``to_constrained(u)`` is what the loop sees; ``to_unconstrained(value)`` is its inverse,
    used once for the initial gains. ``allowed`` describes the set for error messages.
    """

    to_constrained: Callable[[Array], Array]
    to_unconstrained: Callable[[Array], Array]
    allowed: str


def _positive_forward(u):
    return jnp.exp(LOG_GAIN_BOUND * jnp.tanh(u / LOG_GAIN_BOUND))


def _positive_inverse(value):
    return LOG_GAIN_BOUND * jnp.arctanh(jnp.log(value) / LOG_GAIN_BOUND)


def _unit_forward(u):
    return INTERVAL_MARGIN + (1 - 2 * INTERVAL_MARGIN) * jax.nn.sigmoid(u)


def _unit_inverse(value):
    p = (value - INTERVAL_MARGIN) / (1 - 2 * INTERVAL_MARGIN)
    return jnp.log(p) - jnp.log1p(-p)


POSITIVE = Constraint(_positive_forward, _positive_inverse, "(1e-13, 1e13), log-parametrised")
UNIT_INTERVAL = Constraint(_unit_forward, _unit_inverse, "(0, 1), logit-parametrised")
ABOVE_ONE = Constraint(
    lambda u: 1 + INTERVAL_MARGIN + _positive_forward(u),
    lambda value: _positive_inverse(value - 1 - INTERVAL_MARGIN),
    "(1, 1e13), log(value - 1)-parametrised",
)

#: Constraint of each parameter name; every name not listed is a positive gain.
PARAMETER_CONSTRAINTS: dict[str, Constraint] = {
    "eta1": UNIT_INTERVAL,
    "eta2": UNIT_INTERVAL,
    "z1": UNIT_INTERVAL,
    "v1": UNIT_INTERVAL,
    "z2": ABOVE_ONE,
    "v2": ABOVE_ONE,
}


def above(bound: float) -> Constraint:
    """Gains above ``bound``: ``b + exp(30 tanh(u/30))`` with ``b = bound (1 + 1e-6)``, for a
    gain that a stability condition keeps above ``bound`` (`TuneConfig.lower_bounds`).

    The relative margin keeps the value strictly above ``bound`` in float32 too, where
    ``bound + exp(-30)`` rounds to ``bound``.
    """
    floor = bound * (1 + INTERVAL_MARGIN)
    return Constraint(
        lambda u: floor + _positive_forward(u),
        lambda value: _positive_inverse(value - floor),
        f"({bound:.6g}, {bound:.6g} + 1e13), log(value - {bound:.6g})-parametrised",
    )


def parameter_constraint(name: str, lower_bound: float | None = None) -> Constraint:
    """The `Constraint` that keeps parameter ``name`` valid (positive unless listed), above
    ``lower_bound`` if one is given (positive gains only)."""
    if lower_bound is None:
        return PARAMETER_CONSTRAINTS.get(name, POSITIVE)
    if name in PARAMETER_CONSTRAINTS:
        raise ValueError(
            f"lower bound for {name!r} is not allowed: {name} lies in "
            f"{PARAMETER_CONSTRAINTS[name].allowed}; only positive gains take a lower bound"
        )
    return above(lower_bound)


def to_constrained(
    names: Sequence[str],
    u: Float[Array, " n"],
    lower_bounds: Mapping[str, float] | None = None,
) -> dict[str, Array]:
    """Map the unconstrained vector ``u`` to named gains, entry ``i`` to ``names[i]``."""
    bounds = {} if lower_bounds is None else lower_bounds
    return {
        name: parameter_constraint(name, bounds.get(name)).to_constrained(u[i])
        for i, name in enumerate(names)
    }


def to_unconstrained(
    names: Sequence[str],
    values: Mapping[str, ArrayLike],
    lower_bounds: Mapping[str, float] | None = None,
) -> Array:
    """Inverse of `to_constrained`; raises ``ValueError`` for a value outside its set."""
    bounds = {} if lower_bounds is None else lower_bounds
    entries = []
    for name in names:
        constraint = parameter_constraint(name, bounds.get(name))
        value = np.asarray(values[name], dtype=float)
        shown = repr(float(value)) if value.shape == () else np.array2string(value)
        if value.shape != ():
            raise ValueError(f"{name} = {shown} cannot be tuned: it must be one number")
        bound = bounds.get(name)
        if bound is not None and not value > bound * (1 + INTERVAL_MARGIN):
            raise ValueError(
                f"{name} = {shown} cannot be tuned: it starts at or below its lower bound "
                f"{bound:.6g} (TuneConfig.lower_bounds; by default the switching gain's bound "
                "is the plant's disturbance bound). Start above the bound, or pass "
                "lower_bounds={} (ptsmc tune --lower-bounds none) to tune without it"
            )
        u = np.asarray(constraint.to_unconstrained(jnp.asarray(value, dtype=float)))
        if not np.isfinite(u):
            raise ValueError(
                f"{name} = {shown} cannot be tuned: under its reparametrisation it must lie "
                f"in {constraint.allowed}. To keep {name} at this value, leave it out of the "
                "tuned parameters (TuneConfig.parameters, ptsmc tune --parameters)"
            )
        entries.append(u)
    return jnp.asarray(np.stack(entries) if entries else np.zeros((0,)), dtype=float)


def resolve_lower_bounds(
    system: ClosedLoop, names: Sequence[str], lower_bounds: Mapping[str, float] | None
) -> dict[str, float]:
    """The lower bounds `tune` keeps for the tuned ``names``.

    ``None`` (the default of `TuneConfig`): the switching gain (``K`` of (25), ``D2`` of
    (51)) stays above the plant's disturbance bound ``ell`` of Assumption 1
    (``disturbance_bound``, 22.2 for the arm with friction), the least that (39)-(40) ask
    of it, if it is tuned and ``ell`` is positive and finite. A mapping names the bounds
    (``{}``: none); each name must be tuned, each bound finite and >= 0.
    """
    if lower_bounds is None:
        name = switching_gain_name(system)
        ell = float(system.nominal_plant.disturbance_bound())
        if name in names and 0 < ell < math.inf:
            return {name: ell}
        return {}
    bounds = {}
    for name, bound in lower_bounds.items():
        if name not in names:
            raise ValueError(
                f"lower bound given for {name!r}, which is not tuned; tuned: {list(names)}"
            )
        check_nonnegative(f"lower bound of {name}", bound)
        if not math.isfinite(float(bound)):
            raise ValueError(f"lower bound of {name} = {bound!r} is not allowed: it must be finite")
        parameter_constraint(name, float(bound))
        bounds[name] = float(bound)
    return bounds


def resolve_parameters(system: ClosedLoop, parameters: Sequence[str] | None) -> tuple[str, ...]:
    """The names `tune` tunes for ``system``; raise ``ValueError`` for unknown or fixed names."""
    available = parameter_names(system)
    if parameters is None:
        name = controller_name(system)
        default = DEFAULT_TUNED_PARAMETERS.get(name)
        if default is None:
            default = tuple(n for n in available if n not in PREDEFINED_PARAMETERS)
        return tuple(n for n in default if n in available)
    names = tuple(parameters)
    predefined = sorted(set(names) & set(PREDEFINED_PARAMETERS))
    if predefined:
        raise ValueError(
            f"parameter(s) {predefined} cannot be tuned: T1 and T2 are the predefined times "
            "the user chooses (the bound T1 + T2 of (24))"
        )
    unknown = sorted(set(names) - set(available))
    coupled = sorted(set(names) & set(COUPLED_PARAMETERS) - set(unknown))
    if coupled:
        reasons = sorted({COUPLED_PARAMETERS[n] for n in coupled})
        raise ValueError(
            f"parameter(s) {coupled} cannot be tuned: {'; '.join(reasons)}, which tuning each "
            "by its own reparametrisation cannot guarantee; keep them fixed (set them with "
            "with_parameters or --params)"
        )
    if unknown:
        tunable = [
            n for n in available if n not in PREDEFINED_PARAMETERS and n not in COUPLED_PARAMETERS
        ]
        raise ValueError(
            f"unknown parameter name(s) {unknown} for controller {controller_name(system)!r}; "
            f"tunable: {tunable}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"parameters = {list(names)} names a parameter twice")
    if not names:
        raise ValueError("parameters is empty: name at least one parameter to tune")
    return names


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


def smooth_surrogate(
    system: ClosedLoop, epsilon: ArrayLike, friction_smoothing: ArrayLike = 2.5e-3
) -> ClosedLoop:
    """The same closed loop with every switching function ``tanh(s / epsilon)`` (`SmoothSign`)
    and the Stribeck friction (48)-(49) replaced by `SmoothStribeckFriction`.

    Only what gradients cannot pass through is replaced; gains, approximator, reference and
    everything else are shared. ``epsilon`` may be traced (annealing recompiles nothing).
    """

    def replace(node):
        if isinstance(node, AbstractSwitching):
            return SmoothSign(epsilon)
        if isinstance(node, StribeckFriction) and not node.printed:
            return SmoothStribeckFriction(
                coulomb=node.coulomb,
                static=node.static,
                decay=node.decay,
                threshold=node.threshold,
                smoothing=friction_smoothing,
            )
        return node

    is_node = lambda node: isinstance(node, AbstractSwitching | StribeckFriction)
    return jax.tree.map(replace, system, is_leaf=is_node)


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


def _evaluate(
    system: ClosedLoop,
    initial_states: Array,
    t1: float,
    dt: float,
    loss: TuningLoss,
    block: int | None,
    with_metrics: bool = True,
) -> TrajectoryEvaluation:
    terms, metrics, diverged = jax.vmap(
        lambda x0: _trajectory(system, x0, t1, dt, loss, block, with_metrics)
    )(initial_states)
    per_state = loss.combine(terms)
    return TrajectoryEvaluation(loss=per_state, terms=terms, metrics=metrics, diverged=diverged)


_evaluate_jit = eqx.filter_jit(_evaluate)


def evaluate_gains(
    system: ClosedLoop,
    initial_states: Float[ArrayLike, "batch 2"],
    *,
    t1: float = 2.0,
    dt: float = 1e-4,
    loss: TuningLoss | None = None,
) -> TrajectoryEvaluation:
    """Roll ``system`` out from each initial state and return the loss ``J_b`` of `TuningLoss`
    and the metrics (Theory page) per trajectory (no gradient; compiled once per shape).

    Pass the true system for the discontinuous evaluation, or `smooth_surrogate` of it.
    """
    loss = TuningLoss() if loss is None else loss
    check_instance("loss", loss, TuningLoss)
    check_instance("system", system, ClosedLoop)
    states = _check_states(initial_states)
    step_count(0.0, t1, dt)
    return _evaluate_jit(system, states, float(t1), float(dt), loss, None)


def _check_states(initial_states: ArrayLike) -> Array:
    states = np.asarray(initial_states, dtype=float)
    if states.ndim != 2 or states.shape[1] != 2 or states.shape[0] < 1:
        raise ValueError(f"initial_states has shape {states.shape}; expected (batch, 2)")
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
    smooth: bool = True  # False differentiates the discontinuous loop (for comparison only)
    lower_bounds: tuple[tuple[str, float], ...] = ()


def _state_loss(
    u: Array,
    epsilon: Array,
    friction_smoothing: Array,
    system: ClosedLoop,
    x0: Array,
    spec: _RolloutSpec,
    block: int | None,
) -> Array:
    """``J_b`` of one initial state for the unconstrained parameters ``u`` (NaN if diverged)."""
    tuned = with_parameters(system, to_constrained(spec.names, u, dict(spec.lower_bounds)))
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


@functools.partial(jax.jit, static_argnums=2)
def _combine_state_gradients(values, gradients, spike_factor: float | None):
    """``(batch loss, gradient, states dropped)`` from the per-state results.

    A state whose gradient norm exceeds ``spike_factor`` times the batch median slid
    through a discontinuity the surrogate does not smooth (docs/tuning.md, "Gradients"); it is
    left out of this step's mean gradient, not of the reported loss.
    """
    value = jnp.mean(values)
    finite = jnp.isfinite(values) & jnp.all(jnp.isfinite(gradients), axis=1)
    norms = jnp.where(finite, jnp.linalg.norm(gradients, axis=1), jnp.nan)
    keep = finite
    if spike_factor is not None:
        keep = keep & (norms <= spike_factor * jnp.nanmedian(norms))
    kept = jnp.sum(keep)
    denominator = jnp.maximum(kept, 1).astype(gradients.dtype)
    gradient = jnp.sum(jnp.where(keep[:, None], gradients, 0.0), axis=0) / denominator
    # NaN gradients with a NaN loss, so that optax.apply_if_finite skips the update.
    gradient = jnp.where(jnp.isfinite(value) & (kept > 0), gradient, jnp.nan)
    return value, gradient, values.shape[0] - kept


_PER_STATE = {"loss": _state_loss_values, "gradient": _state_values_and_gradients}


class TuningEvaluation(AbstractEvaluation):
    """The per-state results of one chunk of training states, for the executor: ``(J_b,)``
    (``kind="loss"``) or ``(J_b, dJ_b/du)`` (``kind="gradient"``), with ``shared = (u,
    epsilon, friction_smoothing)`` of the step."""

    system: ClosedLoop
    spec: _RolloutSpec = eqx.field(static=True)
    kind: str = eqx.field(static=True)

    def __call__(self, shared, batch) -> dict[str, Array]:
        """``batch = {"initial_states": (chunk, 2)}``."""
        u, epsilon, friction_smoothing = shared
        states = batch["initial_states"]
        if self.kind == "loss":
            system, spec = self.system, self.spec
            losses = _state_losses(u, epsilon, friction_smoothing, system, states, spec, None)
            return {"loss": losses}
        values, gradients = _state_values_and_gradients(
            u, epsilon, friction_smoothing, self.system, states, self.spec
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
    evaluations across the steps of a run.

    Each state's result depends on that state and on the shape of its chunk alone, so for a
    given ``chunk_size`` the results are the same for any backend and worker count.
    """
    if backend is None and chunk_size is None:
        return _PER_STATE[kind](u, epsilon, friction_smoothing, system, initial_states, spec)
    backend = Devices(jax.devices()[:1]) if backend is None else backend
    count = int(initial_states.shape[0])
    chunk = -(-count // backend.parallelism) if chunk_size is None else int(chunk_size)
    states = np.asarray(initial_states)
    evaluation = TuningEvaluation(system=system, spec=spec, kind=kind)
    shared = (jnp.asarray(u), jnp.asarray(epsilon), jnp.asarray(friction_smoothing))
    key = (kind, id(system), spec, min(chunk, count))
    runner = None if runners is None else runners.get(key)
    execution = execute(
        evaluation,
        lambda start, stop: ({"initial_states": states[start:stop]}, {}),
        count=count,
        chunk_size=chunk,
        backend=backend,
        shared=shared,
        runner=runner,
    )
    if runners is not None and runner is None:
        runners[key] = execution.runner
    names = ("loss",) if kind == "loss" else ("loss", "gradient")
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
):
    """``(batch loss, gradient, states dropped)`` of the training batch: the per-state results
    of `_state_values_and_gradients` (`_per_state`), then `_combine_state_gradients`.
    Benchmarks compile it whole with ``eqx.filter_jit``."""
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
    return _combine_state_gradients(values, gradients, spec.spike_factor)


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
                # what resolve_lower_bounds allows: finite, >= 0, of a positive gain
                check_real(f"lower bound of {name}", bound)
                check_nonnegative(f"lower bound of {name}", bound)
                parameter_constraint(str(name), float(bound))
                bounds[str(name)] = float(bound)
            object.__setattr__(self, "lower_bounds", bounds)
        box_error = ValueError(
            f"initial_box = {self.initial_box!r} is not allowed: it must be "
            "((x1_lo, x2_lo), (x1_hi, x2_hi)) with finite lo < hi"
        )
        try:
            lower, upper = (np.asarray(corner, float) for corner in self.initial_box)
        except (TypeError, ValueError):
            raise box_error from None
        if (
            lower.shape != (2,)
            or upper.shape != (2,)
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
        if "initial_box" in data:
            data["initial_box"] = tuple(tuple(corner) for corner in data["initial_box"])
        return cls(**data)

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
        return jax.random.uniform(key, (n, 2), dtype=lower.dtype, minval=lower, maxval=upper)

    return draw(train_key, config.batch_size), draw(heldout_key, config.heldout_size)


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """What `tune` returns.

    ``system``: the tuned closed loop with its original, discontinuous law and plant.
    ``parameters`` / ``initial_parameters``: the tuned names and their values after/before.
    ``history``: per step ``step``, ``loss`` (training batch, surrogate at that step's
    ``epsilon``), ``gradient_norm`` (of the unconstrained gradient), ``epsilon``, ``skipped``,
    ``dropped`` (training states left out of the gradient) and each tuned parameter, with a
    last row at the final gains. ``train_loss_*`` and ``heldout_loss_*``: the surrogate loss
    at ``epsilon_end`` before/after.
    ``evaluation``: the discontinuous loop on the held-out states, ``"before"`` and
    ``"after"`` (`TrajectoryEvaluation.summary`); ``surrogate_evaluation`` the same for the
    smooth surrogate at ``epsilon_end`` (its ``chattering + hidden_chattering`` is its
    estimate of the discontinuous loop's ``chattering``). ``stats``: timings, skipped steps,
    the lower bounds kept.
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
    from ._sweep import _describe_system

    return {
        "config": config.to_dict(),
        "custom_optimizer": optimizer is not None,
        "custom_epsilon_schedule": epsilon_schedule is not None,
        "x64": bool(jax.config.read("jax_enable_x64")),
        "system": _describe_system(system),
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
    }


def tune(
    system: ClosedLoop | str,
    *,
    config: TuneConfig | None = None,
    optimizer: optax.GradientTransformation | None = None,
    epsilon_schedule: optax.Schedule | None = None,
    callback: Callable[[int, float, dict[str, float]], None] | None = None,
    resume: str | Path | None = None,
    workers: int | None = None,
    progress: AbstractProgress | None = None,
) -> TuneResult:
    """Tune the gains of ``system`` by gradient descent on the `TuningLoss` of its rollout.

    By default PT-NTSMC tunes ``K``, ``eta1``, ``eta2`` of (7), (25) and the ENN rates
    ``lambda1..lambda4`` of (34)-(37); the fixed-time SMC ``xi1..xi4`` and ``D2`` of (50)-(51)
    and the same rates (`DEFAULT_TUNED_PARAMETERS`); ``config.parameters`` names others
    (``alpha``, ``beta``, ``h``, ``z1``, ...), never ``T1``/``T2``. The switching gain (``K``,
    ``D2``) stays above the disturbance bound of the controller's model of the plant unless
    ``config.lower_bounds`` says otherwise (`resolve_lower_bounds`). Each step differentiates
    the smooth surrogate (`smooth_surrogate`) on the training batch and applies the optimiser
    to the unconstrained parameters; a training state whose gradient is an outlier
    (``config.spike_factor``) is left out of that step's gradient, a step with a non-finite
    loss is skipped (``optax.apply_if_finite``).

    Args:
        system: a [`ClosedLoop`][ptsmc_jax.ClosedLoop], or a controller name for
            [`paper_example`][ptsmc_jax.paper_example] (``"ptntsmc"``, ``"fixed_time"``, ...).
        config: a [`TuneConfig`][ptsmc_jax.TuneConfig] (or a mapping of its fields).
        optimizer: an optax transformation (default: the ``config.optimizer`` alias with
            ``config.learning_rate``).
        epsilon_schedule: overrides the annealing of the surrogate's ``epsilon``.
        callback: ``callback(step, loss, parameters)``, called after every step.
        resume: a folder where the state of the run (parameters, optimiser state, history) is
            written atomically after every step (``tune_state.npz``); a run started again with
            the same folder, system and configuration continues after the last finished step
            and gives the result of an uninterrupted run (a different system or configuration
            raises ``ValueError`` naming the settings that differ; a custom ``optimizer`` or
            ``epsilon_schedule`` is the caller's to keep the same). ``ptsmc tune`` passes its
            ``--out``.
        workers: compute the training gradient in that many worker processes, each pinned to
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
            configuration), naming it.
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
    u = to_unconstrained(names, initial_values, bounds)
    train_states, heldout_states = sample_initial_states(config)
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

    def record(step: int, epsilon: float, value, norm: float, skipped: bool, dropped: int):
        history["step"].append(step)
        history["dropped"].append(dropped)
        history["loss"].append(float(value))
        history["gradient_norm"].append(norm)
        history["epsilon"].append(epsilon)
        history["skipped"].append(float(skipped))
        for key, parameter in to_constrained(names, u, bounds).items():
            history[key].append(float(parameter))

    step_times: list[float] = []
    skipped_steps = 0
    compile_time = None
    first_step, resumed_from = 0, None
    state_path = None if resume is None else Path(resume) / TUNE_STATE_FILE
    run_config = _run_config(system, config, optimizer, epsilon_schedule)
    fingerprint = run_fingerprint(run_config, system)
    if resume is not None:  # claims the folder, or names the settings that differ
        ChunkStore(resume, record="tune.json", config=run_config, fingerprint=fingerprint)
    if state_path is not None and state_path.exists():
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
    compiled_here = False
    backend = Devices(jax.devices()[:1]) if workers is None else Workers(workers)
    runners: dict = {}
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
                config.chunk_size,
                runners,
            )

        for step in range(first_step, config.steps):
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
            record(step, epsilon, value, norm, skipped, int(dropped))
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
                )
            if callback is not None:
                current = {key: float(v) for key, v in to_constrained(names, u, bounds).items()}
                callback(step, float(value), current)

        epsilon_end = config.epsilon_end
        if epsilon_schedule is not None:
            epsilon_end = float(jnp.asarray(epsilon_schedule(config.steps)))
        final_value, final_gradient, final_dropped = batch_gradient(u, epsilon_end)
        final_norm = float(jnp.linalg.norm(final_gradient))
        record(config.steps, epsilon_end, final_value, final_norm, False, int(final_dropped))

        u0 = to_unconstrained(names, initial_values, bounds)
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
                config.chunk_size,
                runners,
            )
            return float(np.mean(np.asarray(values)))

        surrogate_losses = {
            f"{label}_loss_{when}": surrogate_loss(vector, states)
            for label, states in (("train", train_states), ("heldout", heldout_states))
            for when, vector in (("before", u0), ("after", u))
        }

    tuned_values = {key: float(v) for key, v in to_constrained(names, u, bounds).items()}
    tuned = with_parameters(system, tuned_values)

    def held_out(candidate: ClosedLoop) -> dict[str, Any]:
        return evaluate_gains(
            candidate,
            heldout_states,
            t1=config.evaluation_t1,
            dt=config.evaluation_dt,
            loss=config.loss,
        ).summary()

    candidates = (("before", system), ("after", tuned))
    evaluation = {label: held_out(candidate) for label, candidate in candidates}
    surrogate_evaluation = {
        label: held_out(smooth_surrogate(candidate, end, smoothing))
        for label, candidate in candidates
    }
    stats = {
        "gradient": config.gradient,
        "checkpoint_block": block if config.gradient == "reverse" else None,
        "rollout_steps": num_steps,
        "workers": workers,
        "first_step_seconds": compile_time,
        "mean_step_seconds": float(np.mean(step_times)) if step_times else None,
        "skipped_steps": int(skipped_steps),
        "lower_bounds": bounds,
        "resumed_from_step": resumed_from,
        "dropped_state_gradients": int(sum(history["dropped"][:-1])),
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
