"""Implementation effects of the controller: actuator limits and sampled-data control.

The paper's controller (24) is a continuous-time law applied exactly. A real one is computed
from sampled, noisy measurements and applied through an actuator that saturates. Each effect
is a leaf of the closed loop, so each can be swept, tuned and searched:

- `Actuator`: the applied input is ``sat(u) = clip(u, -limit, limit)`` (``limit = inf``: none),
  after an optional rate limit ``|u_k - u_(k-1)| <= rate_limit * Ts`` (sampled-data only).
- `SampledData`: the controller runs at ``t = t0 + k Ts`` (``Ts`` a multiple of the
  integration step ``dt``) on the measurement ``x + noise * n_k`` (``n_k`` standard normal,
  seeded by ``seed`` and the sample count), and its outputs (the input ``u`` and the adaptive
  law's rates) are held, zero-order, while the plant is integrated at ``dt``.

With ``Ts = dt``, ``limit = inf``, no rate limit and ``noise = 0``, the sampled loop computes
what the continuous loop computes, step for step (Euler), bit for bit.
"""

import math
from typing import Any

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._core._validation import _concrete, check_nonnegative, real_array, seed_array


class Actuator(eqx.Module):
    """Input saturation ``|u| <= limit`` and an optional rate limit ``|du/dt| <= rate_limit``
    (``inf``: none). The rate limit acts between control samples, so it needs `SampledData`
    (``SampledData(period=dt)`` for a controller at the integration rate)."""

    limit: Array = eqx.field(converter=real_array("limit"), default=math.inf)
    rate_limit: Array = eqx.field(converter=real_array("rate_limit"), default=math.inf)

    def __check_init__(self):
        for name in ("limit", "rate_limit"):
            value = _concrete(name, getattr(self, name))
            if value is not None and not bool((value > 0).all()):
                raise ValueError(
                    f"{name} = {value.item() if value.ndim == 0 else value} is not allowed: "
                    f"{name} must be > 0 (inf for none)"
                )

    @property
    def rate_limited(self) -> bool:
        """Whether a finite rate limit is set (on a concrete value; ``True`` if traced)."""
        value = _concrete("rate_limit", self.rate_limit)
        return value is None or bool(math.isfinite(float(value)))

    def saturate(self, control: ArrayLike) -> Array:
        """``clip(u, -limit, limit)``, exact (``u`` itself) for ``limit = inf``."""
        return jnp.clip(control, -self.limit, self.limit)

    def limit_rate(self, control: ArrayLike, previous: ArrayLike, period: ArrayLike) -> Array:
        """``u_prev + clip(u - u_prev, -r Ts, r Ts)``; ``u`` itself for ``r = inf``."""
        step = self.rate_limit * period
        limited = previous + jnp.clip(jnp.asarray(control) - previous, -step, step)
        return jnp.where(jnp.isfinite(self.rate_limit), limited, control)


def hold_steps(period: Any, dt: Any, xp: Any = jnp) -> Any:
    """The integration steps per sample of a sample ``period``, ``max(1, round(period / dt))``
    (``xp``: ``jax.numpy``, or NumPy for the host's records of what ran): the period that runs
    is ``hold_steps(period, dt) * dt``."""
    return xp.maximum(1.0, xp.round(period / dt))


class SampledData(eqx.Module):
    """Sampled-data control: the controller computed every ``period`` seconds (a multiple of
    the integration step) from ``x + noise * n`` (``n`` standard normal per state component,
    drawn from ``seed`` and the sample count), its outputs held in between (zero-order hold).
    ``noise`` is in the units of the state (rad and rad/s for the arm)."""

    period: Array = eqx.field(converter=real_array("period"), default=1e-3)
    noise: Array = eqx.field(converter=real_array("noise"), default=0.0)
    seed: Array = eqx.field(converter=seed_array("seed"), default=0)

    def __check_init__(self):
        value = _concrete("period", self.period)
        if value is not None and not (bool((value > 0).all()) and bool(jnp.isfinite(value).all())):
            raise ValueError(
                f"period = {value.item() if value.ndim == 0 else value} is not allowed: the "
                "sample period must be a finite number > 0"
            )
        check_nonnegative("noise", self.noise)

    def hold_steps(self, dt: ArrayLike) -> Array:
        """The integration steps per sample, ``max(1, round(period / dt))``."""
        return hold_steps(self.period, dt)

    def check_step(self, dt: float) -> None:
        """Raise ``ValueError`` unless a concrete ``period`` is a multiple of ``dt``."""
        value = _concrete("period", self.period)
        if value is None or value.ndim:
            return
        ratio = float(value) / float(dt)
        if round(ratio) < 1 or not math.isclose(ratio, round(ratio), rel_tol=1e-9, abs_tol=1e-9):
            raise ValueError(
                f"sample period = {float(value)!r} is not allowed: it must be a multiple of the "
                f"integration step dt = {float(dt)!r} (period / dt = {ratio:.6g})"
            )
