"""Metrics of SPEC section 7 from sampled signals, with the same fold as the online rollout."""

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._closed_loop import Observation
from ._integrate import Metrics, _accumulate, _finalise, _initial_accumulator, _integrands


def metrics_from_signals(
    time: Float[ArrayLike, " time"],
    tracking_error: Float[ArrayLike, " time"],
    sliding: Float[ArrayLike, " time"],
    control: Float[ArrayLike, " time"],
    *,
    tolerance: float = 1e-2,
    sliding_tolerance: float | None = None,
) -> Metrics:
    """Settling and reaching times, ISE/IAE/ITAE, effort, chattering and peak of sampled signals.

    ``time`` must be uniformly spaced. This folds the samples with exactly the update the
    rollout uses online (`integrate`), so both give the same numbers for the same samples.
    """
    time = jnp.asarray(time)
    dt = float(time[1] - time[0])
    dtype = time.dtype
    zero = jnp.zeros_like(time)
    observations = Observation(
        reference=zero,
        tracking_error=jnp.asarray(tracking_error, dtype),
        error_rate=zero,
        sliding=jnp.asarray(sliding, dtype),
        control=jnp.asarray(control, dtype),
        estimate=zero,
    )
    alive = jnp.asarray(True)
    sliding_tolerance = tolerance if sliding_tolerance is None else sliding_tolerance

    def fold(acc, sample):
        k, t, observation = sample
        return _accumulate(acc, k, t, dt, observation, tolerance, sliding_tolerance, alive), None

    indices = jnp.arange(time.shape[0])
    acc, _ = jax.lax.scan(
        fold, _initial_accumulator(float(time[0]), dtype), (indices, time, observations)
    )
    last: Array = _integrands(time[-1], observations.tracking_error[-1], observations.control[-1])
    return _finalise(acc, last, float(time[-1]), dt)
