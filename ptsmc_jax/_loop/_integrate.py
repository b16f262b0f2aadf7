"""The fixed-step rollout engine: diffrax solver steps in ``lax.scan`` with online metrics.

Why not ``diffrax.diffeqsolve``: the switching term ``K sign(s)`` makes the right-hand side
discontinuous on ``s = 0``, where the loop slides by chattering through zero at every step.
An adaptive step-size controller then rejects step after step at each sign change and
grinds to its minimum step; error estimates of higher-order pairs are meaningless across the
discontinuity. A fixed step is what sliding-mode practice uses, and it gives a fixed number of
steps, so the rollout is one ``lax.scan``: memory is independent of the horizon unless states
are saved, every metric (docs: Theory, the metrics) is accumulated online from the samples
(the settling and reaching times located within their step on the step's linear interpolant),
and reverse-mode differentiation needs no ``diffeqsolve`` adjoint machinery. The step itself is
any diffrax solver's ``step`` (``Euler`` by default), so the integrator stays an option. The
chattering of explicit Euler through ``s = 0`` is the integrator's, not the controller's; the
implicit discretisation of the reaching law (`ClosedLoop`'s ``discretisation``) removes it.
"""

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, PyTree

from .._core._validation import check_integer, check_positive, check_real


class RolloutResult(eqx.Enumeration):
    """Why a rollout stopped updating its state (per trajectory)."""

    successful = ""
    nonfinite = "the state became NaN or infinite (the rollout diverged)"
    state_bound_exceeded = "a state component exceeded state_bound (the rollout diverged)"
    solver_failed = "the diffrax solver reported a failure in a step"


class Metrics(eqx.Module):
    """Performance measures (docs: Theory, the metrics), computed online over the rollout.

    - ``settling_time``: the last time ``|e|`` leaves the band ``tolerance``, located within
      its step on the step's linear interpolant (the Euler step's own path): between the last
      sample ``t_k`` with ``|e_k| > tolerance`` and the next one,
      ``t_k + theta dt`` with ``theta = (|e_k| - tolerance) / (|e_k| - sign(e_k) e_(k+1))``
      (``t0`` if ``|e|`` never leaves the band, ``inf`` if it is outside at the end or the
      trajectory diverged).
    - ``reaching_time``: the same on ``s``, with the band ``sliding_tolerance``.
    - ``ise``, ``iae``, ``itae``: integrals of ``e^2``, ``|e|``, ``t|e|``; ``control_effort``:
      integral of ``u^2`` (trapezoidal rule on the step grid).
    - ``chattering``: total variation ``sum |u_k - u_(k-1)|``; ``peak_control``: ``max |u|``.
    - ``chattering_sliding``: the same sum over the steps that start at or after
      ``chattering_start`` (``T1 + T2`` in a sweep of a predefined-time controller): the
      chattering of the sliding phase alone, without the reaching transient.
    - ``divergence_time``: the first step end at which the state was non-finite or out of
      bounds (``inf`` if never); metrics stop accumulating there.
    - ``robustness``: the robustness of the predefined-time requirement "from
      ``requirement_start`` on, ``|e|`` stays below the band" in signal temporal logic,
      ``rho = min over samples t_k >= requirement_start of (tolerance - |e(t_k)|)``: positive
      when it holds (by that margin), negative when it is falsified; ``+inf`` if no sample
      lies in the window, ``-inf`` if the trajectory diverged.
    """

    settling_time: Array
    reaching_time: Array
    ise: Array
    iae: Array
    itae: Array
    control_effort: Array
    chattering: Array
    peak_control: Array
    divergence_time: Array
    robustness: Array
    chattering_sliding: Array

    @property
    def diverged(self) -> Array:
        """``True`` where the rollout diverged."""
        return jnp.isfinite(self.divergence_time)

    def as_dict(self) -> dict[str, Any]:
        """The metrics as a dict of arrays (JSON-friendly after ``.tolist()``)."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__} | {
            "diverged": self.diverged
        }


class _Accumulator(NamedTuple):
    error_exit: Array
    sliding_exit: Array
    ise: Array
    iae: Array
    itae: Array
    effort: Array
    first: Array  # (e0^2, |e0|, t0|e0|, u0^2) for the trapezoidal end correction
    chattering: Array
    peak: Array
    previous_control: Array
    divergence_time: Array
    robustness: Array
    previous_error: Array
    previous_sliding: Array
    chattering_sliding: Array


def _initial_accumulator(t0: float, dtype) -> _Accumulator:
    zero = jnp.zeros((), dtype)
    return _Accumulator(
        error_exit=jnp.asarray(t0, dtype),
        sliding_exit=jnp.asarray(t0, dtype),
        ise=zero,
        iae=zero,
        itae=zero,
        effort=zero,
        first=jnp.zeros((4,), dtype),
        chattering=zero,
        peak=zero,
        previous_control=zero,
        divergence_time=jnp.asarray(jnp.inf, dtype),
        robustness=jnp.asarray(jnp.inf, dtype),
        previous_error=zero,
        previous_sliding=zero,
        chattering_sliding=zero,
    )


def _exit_time(exit_time, previous, value, band, t, dt):
    """The running last exit of ``|value|`` from ``band``: provisionally the end of a step
    that starts outside (``t + dt``); where the sample after such a step is inside, moved back
    to the crossing of the step's linear interpolant, ``t_(k-1) + theta dt``, which lies within
    that step (``0 < theta <= 1``)."""
    outside = jnp.abs(value) > band
    entered = (jnp.abs(previous) > band) & ~outside
    # |previous| > band >= sign(previous) value, so the denominator exceeds |previous| - band.
    denominator = jnp.where(entered, jnp.abs(previous) - jnp.sign(previous) * value, 1.0)
    theta = (jnp.abs(previous) - band) / denominator
    located = exit_time - (1 - theta) * dt
    return jnp.where(outside, t + dt, jnp.where(entered, located, exit_time))


def _integrands(t, e, u) -> Array:
    return jnp.stack([e * e, jnp.abs(e), t * jnp.abs(e), u * u])


def _accumulate(
    acc: _Accumulator,
    k,
    t,
    dt,
    observation,
    tolerance,
    sliding_tolerance,
    alive,
    requirement_start=-jnp.inf,
    chattering_start=-jnp.inf,
) -> _Accumulator:
    """Fold the sample ``k`` at time ``t`` into the running metrics (masked by ``alive``)."""
    e, s, u = observation.tracking_error, observation.sliding, observation.control
    values = _integrands(t, e, u)
    # Half a step of slack, so that a window starting on the grid includes that sample.
    inside = t >= requirement_start - 0.5 * dt
    margin = jnp.where(inside, tolerance - jnp.abs(e), jnp.inf)
    jump = jnp.where(k == 0, 0.0, jnp.abs(u - acc.previous_control))
    # The jump from the previous sample, counted if that sample lies in the window.
    sliding_phase = t - dt >= chattering_start - 0.5 * dt
    updated = _Accumulator(
        error_exit=_exit_time(acc.error_exit, acc.previous_error, e, tolerance, t, dt),
        sliding_exit=_exit_time(
            acc.sliding_exit, acc.previous_sliding, s, sliding_tolerance, t, dt
        ),
        ise=acc.ise + dt * values[0],
        iae=acc.iae + dt * values[1],
        itae=acc.itae + dt * values[2],
        effort=acc.effort + dt * values[3],
        first=jnp.where(k == 0, values, acc.first),
        chattering=acc.chattering + jump,
        peak=jnp.maximum(acc.peak, jnp.abs(u)),
        previous_control=u,
        divergence_time=acc.divergence_time,
        robustness=jnp.minimum(acc.robustness, margin),
        previous_error=e,
        previous_sliding=s,
        chattering_sliding=acc.chattering_sliding + jnp.where(sliding_phase, jump, 0.0),
    )
    return jax.tree.map(lambda new, old: jnp.where(alive, new, old), updated, acc)


def _finalise(acc: _Accumulator, last_values: Array, t1: float, dt: float) -> Metrics:
    # The running sums are left Riemann sums over samples 0..N; the trapezoidal rule subtracts
    # half of the two end samples.
    correction = 0.5 * dt * (acc.first + last_values)
    not_settled = t1 + 0.5 * dt
    # A trajectory that diverged has not settled, whatever its error did before.
    diverged = jnp.isfinite(acc.divergence_time)
    return Metrics(
        settling_time=jnp.where(diverged | (acc.error_exit > not_settled), jnp.inf, acc.error_exit),
        reaching_time=jnp.where(
            diverged | (acc.sliding_exit > not_settled), jnp.inf, acc.sliding_exit
        ),
        ise=acc.ise - correction[0],
        iae=acc.iae - correction[1],
        itae=acc.itae - correction[2],
        control_effort=acc.effort - correction[3],
        chattering=acc.chattering,
        peak_control=acc.peak,
        divergence_time=acc.divergence_time,
        robustness=jnp.where(diverged, -jnp.inf, acc.robustness),
        chattering_sliding=acc.chattering_sliding,
    )


class Rollout(eqx.Module):
    """What `integrate` returns: saved samples, the final state, metrics and a result code."""

    ts: Array
    ys: PyTree
    observations: PyTree
    final_state: PyTree
    metrics: Metrics
    result: RolloutResult
    num_steps: int = eqx.field(static=True)


def step_count(
    t0: float, t1: float, dt: float, *, names: tuple[str, str, str] = ("t0", "t1", "dt")
) -> int:
    """The number of steps ``N = (t1 - t0) / dt``; raise unless it is a positive integer.

    ``names`` are the caller's names of ``(t0, t1, dt)`` for the error messages (e.g.
    ``evaluation_t1``).
    """
    t0_name, t1_name, dt_name = names
    for name, value in zip(names, (t0, t1, dt), strict=True):
        check_real(name, value)
        if not math.isfinite(float(value)):
            raise ValueError(f"{name} = {value!r} is not allowed: {name} must be finite")
    check_positive(dt_name, dt)
    if not t1 > t0:
        raise ValueError(
            f"{t1_name} = {t1!r} is not allowed: {t1_name} must be greater than {t0_name} = {t0!r}"
        )
    ratio = (t1 - t0) / dt
    steps = round(ratio)
    if steps < 1 or not math.isclose(ratio, steps, rel_tol=1e-9, abs_tol=1e-9):
        raise ValueError(
            f"{dt_name} = {dt!r} is not allowed: ({t1_name} - {t0_name}) / {dt_name} = "
            f"{ratio!r} must be a positive integer"
        )
    return steps


def integrate(
    vector_field: Callable[[Array, PyTree, Any], PyTree],
    observe: Callable[[Array, PyTree], Any],
    y0: PyTree,
    *,
    t0: float,
    t1: float,
    dt: float,
    args: Any = None,
    solver: diffrax.AbstractSolver | None = None,
    save_every: int | None = 1,
    tolerance: float = 1e-2,
    sliding_tolerance: float | None = None,
    state_bound: float = 1e8,
    requirement_start: float | None = None,
    chattering_start: float | None = None,
    monitor: Callable[[PyTree], PyTree] | None = None,
    update: Callable[[Array, Array, PyTree], PyTree] | None = None,
    checkpoint: bool = False,
    unroll: int = 1,
) -> Rollout:
    """Integrate ``y' = vector_field(t, y, args)`` with a fixed step and online metrics.

    Pure and traceable: ``jit``, ``vmap`` and ``grad`` apply. A state that becomes non-finite or
    exceeds ``state_bound`` is frozen at its last good value, its metrics stop accumulating and
    ``result`` says why.

    Args:
        vector_field: ``(t, y, args) -> y'`` (diffrax's convention).
        observe: ``(t, y) ->`` an object with ``tracking_error``, ``sliding`` and ``control``
            fields (an [`Observation`][ptsmc_jax.Observation]); the metrics are accumulated
            from it at every step.
        y0: the initial state (any pytree).
        t0: the start of the horizon.
        t1: the end of the horizon; ``(t1 - t0) / dt`` must be a whole number of steps.
        dt: the fixed step.
        args: passed to ``vector_field``.
        solver: the diffrax solver of each step (default ``diffrax.Euler()``).
        save_every: save the state and observation every ``k``-th step and at ``t1``; ``None``
            saves only the end, so memory does not grow with the horizon.
        tolerance: the band of ``e`` of the settling time.
        sliding_tolerance: the band of ``s`` of the reaching time (default ``tolerance``).
        state_bound: the magnitude beyond which the rollout has diverged.
        requirement_start: where the window of [`Metrics.robustness`][ptsmc_jax.Metrics]
            begins (default ``t0``; ``T1 + T2`` for the predefined-time requirement).
        chattering_start: where the window of ``Metrics.chattering_sliding`` begins (default
            ``requirement_start``).
        monitor: selects the part of the state checked for divergence (default all of it);
            checking a closed loop's plant state alone is faster per step (docs/benchmarks.md)
            and still catches a diverging approximator one step later, through its control.
        update: ``(t, dt, y) -> y``, a discrete-time map applied at the start of every step
            (and at ``t1``) before the state is observed and integrated: what a sampled-data
            controller's zero-order hold needs (`ClosedLoop.update`).
        checkpoint: rematerialise each step in reverse mode, and each block of
            ``save_every > 1`` steps too, so reverse mode stores ``N / save_every +
            save_every`` carries (``save_every`` near ``sqrt(N)``: bounded memory).
        unroll: steps per iteration of the time loop (``lax.scan``'s ``unroll``; states and
            event times the same bit for bit, sums to rounding). `sweep` runs 2, with which
            XLA:CPU updates the ENN's centres and widths in place (docs/sweeps.md); under
            reverse mode keep 1 (docs/tuning.md).

    Returns:
        A [`Rollout`][ptsmc_jax.Rollout]: saved times, states and observations, the final
        state, the [`Metrics`][ptsmc_jax.Metrics] and a
        [`RolloutResult`][ptsmc_jax.RolloutResult] per trajectory.
    """
    num_steps = step_count(t0, t1, dt)
    check_positive("tolerance", tolerance)
    sliding_tolerance = tolerance if sliding_tolerance is None else sliding_tolerance
    check_positive("sliding_tolerance", sliding_tolerance)
    check_positive("state_bound", state_bound)
    check_integer("unroll", unroll, lower=1)
    start = t0 if requirement_start is None else requirement_start
    check_real("requirement_start", start)
    sliding_start = start if chattering_start is None else chattering_start
    check_real("chattering_start", sliding_start)
    if save_every is not None:
        check_integer("save_every", save_every, lower=1)
        if num_steps % save_every != 0:
            raise ValueError(
                f"save_every = {save_every!r} is not allowed: it must divide the number of "
                f"steps {num_steps}"
            )
    solver = diffrax.Euler() if solver is None else solver
    terms = diffrax.ODETerm(vector_field)  # pyright: ignore[reportArgumentType]
    leaves = jax.tree.leaves(y0)
    dtype = jnp.result_type(*leaves) if leaves else jnp.result_type(float)
    time = lambda k: jnp.asarray(t0, dtype) + jnp.asarray(k, dtype) * jnp.asarray(dt, dtype)

    def step(carry, _):
        k, y, solver_state, acc, result = carry
        t = time(k)
        alive = result == RolloutResult.successful
        if update is not None:
            y = update(t, jnp.asarray(dt, dtype), y)
        observation = observe(t, y)
        acc = _accumulate(
            acc, k, t, dt, observation, tolerance, sliding_tolerance, alive, start, sliding_start
        )
        y1, _, _, solver_state, solver_result = solver.step(
            terms, t, t + dt, y, args, solver_state, made_jump=False
        )
        checked = jax.tree.leaves(y1 if monitor is None else monitor(y1))
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in checked]))
        bounded = jnp.all(jnp.stack([jnp.all(jnp.abs(leaf) <= state_bound) for leaf in checked]))
        solver_ok = solver_result == diffrax.RESULTS.successful
        new_result = RolloutResult.where(
            finite,
            RolloutResult.where(
                bounded,
                RolloutResult.where(solver_ok, result, RolloutResult.solver_failed),
                RolloutResult.state_bound_exceeded,
            ),
            RolloutResult.nonfinite,
        )
        new_result = RolloutResult.where(alive, new_result, result)
        still_alive = new_result == RolloutResult.successful
        y_next = jax.tree.map(lambda a, b: jnp.where(still_alive, a, b), y1, y)
        acc = acc._replace(
            divergence_time=jnp.where(alive & ~still_alive, t + dt, acc.divergence_time)
        )
        return (k + 1, y_next, solver_state, acc, new_result), (t, y, observation)

    if checkpoint:
        step = jax.checkpoint(step)  # pyright: ignore[reportAssignmentType]

    solver_state = solver.init(terms, t0, t1, y0, args)
    carry = (
        jnp.asarray(0, jnp.int32),
        y0,
        solver_state,
        _initial_accumulator(t0, dtype),
        RolloutResult.where(jnp.asarray(True), RolloutResult.successful, RolloutResult.successful),
    )

    def silent(carry, _):
        return step(carry, None)[0], None

    if save_every is None:
        carry, _ = jax.lax.scan(silent, carry, length=num_steps, unroll=unroll)
        saved = None
    else:

        def block(carry, _):
            carry, sample = step(carry, None)
            carry, _ = jax.lax.scan(silent, carry, length=save_every - 1, unroll=unroll)
            return carry, sample

        if checkpoint and save_every > 1:
            block = jax.checkpoint(block)  # pyright: ignore[reportAssignmentType]
        carry, saved = jax.lax.scan(block, carry, length=num_steps // save_every)

    k, y, _, acc, result = carry
    t_end = time(k)
    alive = result == RolloutResult.successful
    if update is not None:
        y = update(t_end, jnp.asarray(dt, dtype), y)
    last_observation = observe(t_end, y)
    acc = _accumulate(
        acc,
        k,
        t_end,
        dt,
        last_observation,
        tolerance,
        sliding_tolerance,
        alive,
        start,
        sliding_start,
    )
    last_values = jnp.where(
        alive,
        _integrands(t_end, last_observation.tracking_error, last_observation.control),
        jnp.zeros((4,), dtype),
    )
    # A sample folded in at k = N adds a left-Riemann term too; _finalise removes half of it.
    metrics = _finalise(acc, last_values, t1, dt)
    if saved is None:
        ts = t_end[None]
        ys = jax.tree.map(lambda leaf: leaf[None], y)
        observations = jax.tree.map(lambda leaf: jnp.asarray(leaf)[None], last_observation)
    else:
        append = lambda history, last: jnp.concatenate([history, jnp.asarray(last)[None]])
        ts = append(saved[0], t_end)
        ys = jax.tree.map(append, saved[1], y)
        observations = jax.tree.map(append, saved[2], last_observation)
    return Rollout(
        ts=ts,
        ys=ys,
        observations=observations,
        final_state=y,
        metrics=metrics,
        result=result,
        num_steps=num_steps,
    )
