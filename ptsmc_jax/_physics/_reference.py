"""Reference trajectories ``xd(t)`` with the derivatives the controller needs (6), (24)."""

import abc
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._core._validation import check_finite, real_array


class ReferenceSample(NamedTuple):
    """``(xd, xd', xd'')`` at one time."""

    position: Array
    velocity: Array
    acceleration: Array


class AbstractReference(eqx.Module):
    """A twice-differentiable reference for ``x1``."""

    @abc.abstractmethod
    def __call__(self, t: ArrayLike) -> ReferenceSample:
        """Return ``(xd, xd', xd'')`` at time ``t``."""


class SinusoidalReference(AbstractReference):
    """``xd = offset + amplitude sin(frequency t + phase)``; the paper's is ``sin(pi t / 3)``."""

    amplitude: Array = eqx.field(converter=real_array("amplitude"), default=1.0)
    frequency: Array = eqx.field(converter=real_array("frequency"), default=jnp.pi / 3)
    phase: Array = eqx.field(converter=real_array("phase"), default=0.0)
    offset: Array = eqx.field(converter=real_array("offset"), default=0.0)

    def __check_init__(self):
        check_finite("amplitude", self.amplitude)
        check_finite("frequency", self.frequency)
        check_finite("phase", self.phase)
        check_finite("offset", self.offset)

    def __call__(self, t: ArrayLike) -> ReferenceSample:
        """Return ``(xd, xd', xd'')`` at time ``t``."""
        angle = self.frequency * t + self.phase
        sin, cos = jnp.sin(angle), jnp.cos(angle)
        return ReferenceSample(
            position=self.offset + self.amplitude * sin,
            velocity=self.amplitude * self.frequency * cos,
            acceleration=-self.amplitude * self.frequency**2 * sin,
        )


class ConstantReference(AbstractReference):
    """A set point ``xd = value`` (regulation)."""

    value: Array = eqx.field(converter=real_array("value"), default=0.0)

    def __check_init__(self):
        check_finite("value", self.value)

    def __call__(self, t: ArrayLike) -> ReferenceSample:
        """Return ``(value, 0, 0)``."""
        zero = jnp.zeros_like(self.value * jnp.asarray(t, dtype=float))
        return ReferenceSample(self.value + zero, zero, zero)
