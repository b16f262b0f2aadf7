"""Shared test helpers, after diffrax's ``test/helpers.py``."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import ptsmc_jax as pj


def tree_allclose(x, y, *, rtol: float, atol: float, equal_nan: bool = False) -> bool:
    """``True`` if the pytrees ``x`` and ``y`` have the same structure and close leaves.

    Tolerances are mandatory so that every comparison states how close is close.
    """
    x_leaves, x_def = jax.tree.flatten(x)
    y_leaves, y_def = jax.tree.flatten(y)
    if x_def != y_def:
        return False
    for a, b in zip(x_leaves, y_leaves, strict=True):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or not np.allclose(a, b, rtol=rtol, atol=atol, equal_nan=equal_nan):
            return False
    return True


def tree_isfinite(tree) -> bool:
    """``True`` if every array leaf of ``tree`` is finite (no NaN, no inf)."""
    leaves = [leaf for leaf in jax.tree.leaves(tree) if eqx.is_array(leaf)]
    return all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in leaves)


def scalar_observation(z, control=None) -> pj.Observation:
    """An `Observation` for a scalar ODE whose state ``z`` plays both ``e`` and ``s``."""
    z = jnp.asarray(z)
    zero = jnp.zeros_like(z)
    return pj.Observation(
        reference=zero,
        tracking_error=z,
        error_rate=zero,
        sliding=z,
        control=zero if control is None else jnp.asarray(control),
        estimate=zero,
    )


#: The short tuning of the tuning tests: horizon 0.3 s at dt = 1e-3, 4 states. dt = 1e-3 needs a
#: wide boundary layer for the surrogate to be smooth on the step grid: K dt / epsilon and
#: (1/I) dt / friction_smoothing both below 1 (docs/tuning.md).
SHORT_TUNE_CONFIG = pj.TuneConfig(
    steps=4,
    batch_size=4,
    heldout_size=4,
    seed=1,
    t1=0.3,
    dt=1e-3,
    epsilon_start=0.1,
    epsilon_end=0.05,
    friction_smoothing=0.025,
    evaluation_t1=0.3,
    evaluation_dt=1e-3,
)
