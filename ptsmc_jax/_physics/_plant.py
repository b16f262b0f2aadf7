"""Plants of the class (5): ``x1' = x2, x2' = f(x) + g(x) u + psi(x, t)``."""

import abc
from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._core._custom_types import Scalar, State
from .._core._validation import (
    check_callable,
    check_instance,
    check_nonnegative,
    check_positive,
    real_array,
)
from ._friction import AbstractFriction, StribeckFriction


class AbstractPlant(eqx.Module):
    """A second-order SISO plant of the form (5).

    Subclasses give ``drift`` (f, unknown to the controller), ``input_gain`` (g, known) and
    ``disturbance`` (psi, bounded by ``disturbance_bound``, Assumption 1).
    """

    @abc.abstractmethod
    def drift(self, x: State) -> Scalar:
        """``f(x)`` of (5)."""

    @abc.abstractmethod
    def input_gain(self, x: State) -> Scalar:
        """``g(x)`` of (5), nonzero."""

    @abc.abstractmethod
    def disturbance(self, t: ArrayLike, x: State) -> Scalar:
        """``psi(x, t)`` of (5)."""

    @abc.abstractmethod
    def disturbance_bound(self) -> Array:
        """``ell`` of Assumption 1: ``|psi| <= ell``."""

    @property
    def state_names(self) -> tuple[str, ...]:
        """The names of the state's components, in order: ``("x1", "x2")`` for a plant of the
        form (5). Every layer above the physics names the state from here: samplers and
        search spaces (``x1_range``), result files (``x1_0``), the command line
        (``--x0-range x1=LOW:HIGH``)."""
        return ("x1", "x2")

    def vector_field(
        self, t: ArrayLike, x: State, u: ArrayLike, external: ArrayLike | None = None
    ) -> State:
        """``(x2, f(x) + g(x) u + psi(x, t) [+ external])``, the right-hand side of (5);
        ``external`` is an added disturbance of the acceleration (a `ClosedLoop`'s
        ``disturbance``)."""
        acceleration = self.drift(x) + self.input_gain(x) * u + self.disturbance(t, x)
        if external is not None:
            acceleration = acceleration + external
        return jnp.stack([x[1], acceleration])


class SingleJointArm(AbstractPlant):
    """The paper's single-joint arm (47) with a friction torque (48)-(49).

        x2' = -(1/I)(d x2 + m g0 l cos x1) + (1/I) u - (1/I) psi_d(x2),   I = m l^2 / 3

    so ``f(x) = -(d x2 + m g0 l cos x1)/I``, ``g = 1/I`` and ``psi = -psi_d/I``.
    """

    mass: Array = eqx.field(converter=real_array("mass"), default=1.5)
    length: Array = eqx.field(converter=real_array("length"), default=0.3)
    damping: Array = eqx.field(converter=real_array("damping"), default=2.0)
    gravity: Array = eqx.field(converter=real_array("gravity"), default=10.0)
    friction: AbstractFriction = eqx.field(default_factory=StribeckFriction)

    def __check_init__(self):
        check_positive("mass", self.mass)
        check_positive("length", self.length)
        check_nonnegative("damping", self.damping)
        check_positive("gravity", self.gravity)
        check_instance(
            "friction",
            self.friction,
            AbstractFriction,
            hint="e.g. StribeckFriction() or NoFriction() for none",
        )

    @property
    def inertia(self) -> Array:
        """``I = m l^2 / 3`` (47)."""
        return self.mass * self.length**2 / 3

    def drift(self, x: State) -> Scalar:
        """``f(x) = -(d x2 + m g0 l cos x1) / I`` (47)."""
        return -(self.damping * x[1] + self.mass * self.gravity * self.length * jnp.cos(x[0])) / (
            self.inertia
        )

    def input_gain(self, x: State) -> Scalar:
        """``g = 1 / I`` (47)."""
        return jnp.reciprocal(self.inertia) * jnp.ones_like(x[0])

    def disturbance(self, t: ArrayLike, x: State) -> Scalar:
        """``psi = -psi_d(x2) / I`` (47)-(49)."""
        return -self.friction(x[1]) / self.inertia

    def disturbance_bound(self) -> Array:
        """``max(Fc_bar, Fs_bar) / I`` (about 22.2 with the paper's values)."""
        return self.friction.bound() / self.inertia


class FunctionPlant(AbstractPlant):
    """Any plant of the form (5) from three functions, e.g. for a new example system.

    ``drift_fn(x)``, ``gain_fn(x)`` and ``disturbance_fn(t, x)`` must be JAX-traceable;
    ``bound`` is the ``ell`` of Assumption 1 that the user asserts (``|psi| <= bound``), a
    finite number ``>= 0``.
    """

    drift_fn: Callable = eqx.field(static=True)
    gain_fn: Callable = eqx.field(static=True)
    disturbance_fn: Callable = eqx.field(static=True)
    bound: Array = eqx.field(converter=real_array("bound"), default=0.0)

    def __check_init__(self):
        check_callable("drift_fn", self.drift_fn)
        check_callable("gain_fn", self.gain_fn)
        check_callable("disturbance_fn", self.disturbance_fn)
        check_nonnegative("bound", self.bound)

    def drift(self, x: State) -> Scalar:
        """``f(x)``."""
        return self.drift_fn(x)

    def input_gain(self, x: State) -> Scalar:
        """``g(x)``."""
        return self.gain_fn(x)

    def disturbance(self, t: ArrayLike, x: State) -> Scalar:
        """``psi(x, t)``."""
        return self.disturbance_fn(t, x)

    def disturbance_bound(self) -> Array:
        """The asserted ``ell``."""
        return self.bound
