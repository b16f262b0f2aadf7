"""The metrics from sampled signals, with the same fold as the online rollout.

Settling and reaching times, ISE/IAE/ITAE, effort, chattering and peak: see the Theory page of
the docs, section "The metrics".
"""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._core._validation import check_positive, check_state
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
    requirement_start: float | None = None,
    chattering_start: float | None = None,
) -> Metrics:
    """Settling and reaching times, ISE/IAE/ITAE, effort, chattering, peak and the robustness
    of the predefined-time requirement (from ``requirement_start``, default the first sample)
    of sampled signals; ``chattering_sliding`` counts from ``chattering_start`` (default
    ``requirement_start``).

    ``time`` must be uniformly spaced and increasing, with at least two samples, and the
    signals of its shape; ``ValueError`` otherwise. This folds the samples with exactly the
    update the rollout uses online (`integrate`), so both give the same numbers for the same
    samples. A non-finite sample of a signal is a divergence, as in a rollout: the metrics
    stop before it, ``divergence_time`` is its time, and the settling and reaching times are
    ``inf``.
    """
    samples = np.asarray(time, dtype=float)
    if samples.ndim != 1 or samples.size < 2:
        raise ValueError(
            f"time has shape {samples.shape}; expected a 1-D array of at least 2 samples"
        )
    check_state("time", samples, samples.shape)
    steps = np.diff(samples)
    if not (np.all(steps > 0) and np.allclose(steps, steps[0], rtol=1e-6, atol=0.0)):
        raise ValueError(
            "time is not allowed: it must be uniformly spaced and increasing (steps from "
            f"{steps.min():g} to {steps.max():g})"
        )
    for name, signal in (
        ("tracking_error", tracking_error),
        ("sliding", sliding),
        ("control", control),
    ):
        if np.shape(signal) != samples.shape:
            raise ValueError(
                f"{name} has shape {np.shape(signal)}; expected the shape of time, {samples.shape}"
            )
    check_positive("tolerance", tolerance)
    if sliding_tolerance is not None:
        check_positive("sliding_tolerance", sliding_tolerance)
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
    finite = (
        jnp.isfinite(observations.tracking_error)
        & jnp.isfinite(observations.sliding)
        & jnp.isfinite(observations.control)
    )
    alive = jnp.cumprod(finite).astype(bool)  # every sample up to this one is finite
    sliding_tolerance = tolerance if sliding_tolerance is None else sliding_tolerance
    start = float(time[0]) if requirement_start is None else float(requirement_start)
    sliding_start = start if chattering_start is None else float(chattering_start)

    def fold(acc, sample):
        k, t, observation, alive = sample
        acc = _accumulate(
            acc, k, t, dt, observation, tolerance, sliding_tolerance, alive, start, sliding_start
        )
        return acc, None

    indices = jnp.arange(time.shape[0])
    acc, _ = jax.lax.scan(
        fold, _initial_accumulator(float(time[0]), dtype), (indices, time, observations, alive)
    )
    first_bad = jnp.argmin(alive)
    acc = acc._replace(divergence_time=jnp.where(alive[-1], jnp.inf, time[first_bad]))
    last: Array = jnp.where(
        alive[-1],
        _integrands(time[-1], observations.tracking_error[-1], observations.control[-1]),
        0.0,
    )
    return _finalise(acc, last, float(time[-1]), dt)
