"""``simulate``: one closed-loop rollout from one initial state, as a response object."""

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jax.core import Tracer
from jaxtyping import Array, Float

from .._core._custom_types import BoxCorner
from .._core._validation import (
    check_float_dtype,
    check_instance,
    check_state,
    warn_if_implicit_float32,
)
from .._physics._approximator import AbstractApproximator
from ._closed_loop import ClosedLoop
from ._integrate import Metrics, RolloutResult, step_count
from ._options import DEFAULT_STEP


class Response(eqx.Module):
    """A closed-loop time response (after python-control's ``TimeResponseData``).

    ``time`` holds the saved sample times; every signal is sampled there. ``approximator`` is
    the approximator module with a leading time axis on its adapted leaves (e.g.
    ``response.approximator.orbitofrontal_weights`` has shape ``(time, j)``). ``metrics`` are
    computed at every step, not only at saved samples. ``result`` is a `RolloutResult`.
    """

    time: Float[Array, " time"]
    states: Float[Array, "time 2"]
    reference: Float[Array, " time"]
    tracking_error: Float[Array, " time"]
    error_rate: Float[Array, " time"]
    sliding_variable: Float[Array, " time"]
    inputs: Float[Array, " time"]
    estimate: Float[Array, " time"]
    approximator: AbstractApproximator
    metrics: Metrics
    result: RolloutResult

    @property
    def successful(self) -> Array:
        """``True`` where the rollout did not diverge."""
        return self.result == RolloutResult.successful


@eqx.filter_jit
def _simulate(
    system: ClosedLoop,
    x0: Array,
    t0: float,
    t1: float,
    dt: float,
    solver: diffrax.AbstractSolver,
    save_every: int | None,
    tolerance: float,
    sliding_tolerance: float | None,
    state_bound: float,
    requirement_start: float | None,
    chattering_start: float | None,
    checkpoint: bool,
    throw: bool,
) -> Response:
    rollout = system.rollout(
        x0,
        t0=t0,
        t1=t1,
        dt=dt,
        solver=solver,
        save_every=save_every,
        tolerance=tolerance,
        sliding_tolerance=sliding_tolerance,
        state_bound=state_bound,
        requirement_start=requirement_start,
        chattering_start=chattering_start,
        checkpoint=checkpoint,
    )
    observation = rollout.observations
    static = eqx.partition(system.approximator, eqx.is_inexact_array)[1]
    response = Response(
        time=rollout.ts,
        states=rollout.ys.plant,
        reference=observation.reference,
        tracking_error=observation.tracking_error,
        error_rate=observation.error_rate,
        sliding_variable=observation.sliding,
        inputs=observation.control,
        estimate=observation.estimate,
        approximator=eqx.combine(rollout.ys.approximator, static),
        metrics=rollout.metrics,
        result=rollout.result,
    )
    if throw:
        response = rollout.result.error_if(response, rollout.result != RolloutResult.successful)
    return response


def simulate(
    system: ClosedLoop,
    x0: BoxCorner,
    *,
    t0: float = 0.0,
    t1: float = 2.0,
    dt: float = DEFAULT_STEP,
    solver: diffrax.AbstractSolver | None = None,
    save_every: int | None = 1,
    tolerance: float = 1e-2,
    sliding_tolerance: float | None = None,
    state_bound: float = 1e8,
    requirement_start: float | None = None,
    chattering_start: float | None = None,
    discretisation: str | None = None,
    checkpoint: bool = False,
    throw: bool = True,
) -> Response:
    """Simulate the closed loop (5)+(24)+(34)-(37) from the plant state ``x0`` over ``[t0, t1]``.

    The step is fixed because the switching term ``K sign(s)`` makes the vector field
    discontinuous on ``s = 0`` (see [integrate][ptsmc_jax.integrate]). Compiled once per
    ``system`` structure and set of options: new gains or a new ``x0`` of the same shape reuse
    the compiled rollout. Warns once per process if ``jax_enable_x64`` is off (float32).

    Args:
        system: The closed loop (plant, controller, approximator, adaptation, reference), e.g.
            from [paper_example][ptsmc_jax.paper_example]; see
            [ClosedLoop][ptsmc_jax.ClosedLoop].
        x0: The initial plant state ``(x1, x2)``. The approximator starts from the parameters
            held in ``system``.
        t0: Start time [s].
        t1: End time [s]; ``(t1 - t0) / dt`` must be a whole number of steps.
        dt: The fixed step [s].
        solver: A diffrax solver whose ``step`` advances the state; ``None`` gives
            ``diffrax.Euler()``. Any explicit diffrax solver works.
        save_every: Save every ``save_every``-th step (and the end); ``None`` saves only the
            end, so memory does not grow with the horizon. The metrics are computed at every
            step either way.
        tolerance: The band ``epsilon`` of the settling time of ``e``.
        sliding_tolerance: The band of the reaching time of ``s``; ``None``: ``tolerance``.
        state_bound: The magnitude of a state component beyond which the rollout is declared
            diverged.
        requirement_start: Where the window of the robustness of the predefined-time
            requirement begins (``metrics.robustness``); ``None``: ``t0``.
        chattering_start: Where the window of ``metrics.chattering_sliding`` begins;
            ``None``: ``requirement_start``.
        discretisation: ``"explicit"`` or ``"implicit"``, the treatment of the reaching law
            on the time grid (`ClosedLoop`'s ``discretisation``); ``None``: the system's own.
        checkpoint: Rematerialise the steps in reverse mode (bounded memory for gradients
            through long horizons; see [integrate][ptsmc_jax.integrate]).
        throw: Raise if the rollout diverged. With ``False`` the response's ``result`` and
            ``metrics.divergence_time`` say so instead (what a ``vmap`` over states needs).

    Returns:
        The time response, a [Response][ptsmc_jax.Response] with the saved states, reference,
            error, sliding variable, inputs, the estimate ``fhat`` and the approximator's
            parameters over time, the [Metrics][ptsmc_jax.Metrics] of the whole rollout (see
            the Theory page of the docs, section "The metrics") and its
            [RolloutResult][ptsmc_jax.RolloutResult].

    Raises:
        ValueError: For an argument that is not allowed (named in the message), or a
            ``system`` built before ``jax_enable_x64`` changed (its arrays of the other float
            width).
    """
    check_instance("system", system, ClosedLoop, hint='e.g. paper_example("ptntsmc")')
    if discretisation is not None and discretisation != system.discretisation:
        system = dataclasses.replace(system, discretisation=discretisation)  # (checks it)
    warn_if_implicit_float32()
    check_float_dtype("system", system)  # built before jax_enable_x64 changed?
    check_state("x0", x0, (len(system.state_names),))
    system.controller.check_scalar_gains()  # here, outside jit, the message shows the values
    step_count(t0, t1, dt)  # t0, t1, dt: finite real numbers, dt > 0, (t1 - t0) / dt steps
    system.check_rollout(float(dt))  # a sample period must be a multiple of dt
    solver = diffrax.Euler() if solver is None else solver
    check_instance(
        "solver", solver, diffrax.AbstractSolver, hint="e.g. diffrax.Euler() or diffrax.Heun()"
    )
    # Outside a trace the divergence check runs here, on the host, after the rollout: the
    # in-graph check (`eqx.error_if`) is a host callback, and a program with one is not kept
    # by JAX's persistent compilation cache. Inside a trace (the caller's jit or vmap) only
    # the in-graph check can raise.
    traced = any(isinstance(leaf, Tracer) for leaf in jax.tree.leaves((system, x0)))
    response = _simulate(
        system,
        jnp.asarray(x0, dtype=float),
        float(t0),
        float(t1),
        float(dt),
        solver,
        save_every,
        float(tolerance),
        None if sliding_tolerance is None else float(sliding_tolerance),
        float(state_bound),
        None if requirement_start is None else float(requirement_start),
        None if chattering_start is None else float(chattering_start),
        checkpoint,
        throw and traced,
    )
    if throw and not traced and response.result != RolloutResult.successful:
        message = RolloutResult[response.result]
        raise eqx.EquinoxRuntimeError(f"simulate: {message} (throw=False returns the response)")
    return response
