"""Risk measures of a batch of losses: the mean and the conditional value at risk (CVaR).

``tune`` minimises one of them over its training scenarios (``TuneConfig.risk``). The CVaR of
level ``alpha`` is the mean of the worst ``alpha`` fraction of the batch, on the empirical
distribution of the ``B`` losses sorted worst first, ``L_(0) >= L_(1) >= ...``:

    CVaR_alpha = (1 / (alpha B)) sum_j min(1, max(0, alpha B - j)) L_(j)

(Rockafellar and Uryasev's definition on ``B`` equally likely outcomes): the ``floor(alpha B)``
worst count in full, the next one with the fraction left over, so ``CVaR_1`` is the mean and
``CVaR_alpha`` of a batch is continuous in ``alpha``. Its gradient is the same weighted sum of
the per-scenario gradients.
"""

import math

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

#: What ``risk`` accepts, for error messages.
RISK_FORMS = "'mean' or 'cvar:ALPHA' with ALPHA in (0, 1], e.g. 'cvar:0.1'"


def parse_risk(risk: str) -> float:
    """The CVaR level ``alpha`` of a risk name: ``"mean"`` is ``1``, ``"cvar:0.1"`` is ``0.1``.

    Raises ``ValueError`` naming ``risk`` for anything else, or a level outside ``(0, 1]``.
    """
    if not isinstance(risk, str):
        raise ValueError(f"risk = {risk!r} is not allowed: use {RISK_FORMS}")
    text = risk.strip().lower()
    if text == "mean":
        return 1.0
    kind, sep, level = text.partition(":")
    if kind != "cvar" or not sep:
        raise ValueError(f"risk = {risk!r} is not allowed: use {RISK_FORMS}")
    try:
        alpha = float(level)
    except ValueError:
        raise ValueError(
            f"risk = {risk!r} is not allowed: ALPHA {level!r} is not a number; use {RISK_FORMS}"
        ) from None
    if not (0.0 < alpha <= 1.0) or math.isnan(alpha):
        raise ValueError(
            f"risk = {risk!r} is not allowed: alpha = {alpha!r} must lie in (0, 1]; use "
            f"{RISK_FORMS}"
        )
    return alpha


def cvar_weights(values: ArrayLike, alpha: float) -> Array:
    """The weight of each loss in ``CVaR_alpha`` (they sum to 1): ``min(1, max(0, alpha B -
    rank)) / (alpha B)``, ``rank`` 0 for the largest loss. Ties are broken by position, which
    leaves the value unchanged. Traceable (``jnp``)."""
    values = jnp.asarray(values)
    count = values.shape[0]
    mass = alpha * count
    order = jnp.argsort(-values, stable=True)
    rank = jnp.empty_like(order).at[order].set(jnp.arange(count, dtype=order.dtype))
    weights = jnp.clip(mass - rank.astype(values.dtype), 0.0, 1.0) / mass
    return weights


def cvar(values: ArrayLike, alpha: float) -> Array:
    """``CVaR_alpha`` of a batch of losses (traceable: `_combine_state_gradients` jits it, the
    gradient-free tuners vmap it over candidates): ``sum_b w_b J_b`` with `cvar_weights`, the
    mean for ``alpha = 1``; NaN if any loss is NaN, as a diverged scenario makes it."""
    values = jnp.asarray(values)
    if alpha == 1.0:
        return jnp.mean(values)
    weights = cvar_weights(jnp.where(jnp.isnan(values), jnp.inf, values), alpha)
    value = jnp.sum(jnp.where(weights > 0, weights * values, 0.0))
    return jnp.where(jnp.any(jnp.isnan(values)), jnp.nan, value)


def risk_value(values: ArrayLike, alpha: float) -> float:
    """`cvar` of a batch of losses as a float (``alpha = 1``: NumPy's mean, the number `tune`
    reported before the CVaR existed)."""
    losses = np.asarray(values, dtype=np.float64)
    if alpha == 1.0:
        return float(np.mean(losses))
    return float(cvar(losses, alpha))
