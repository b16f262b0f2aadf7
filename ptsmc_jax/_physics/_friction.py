"""Friction models for the single-joint arm, (48)-(49)."""

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._core._validation import check_bool, check_nonnegative, check_positive, real_array


class AbstractFriction(eqx.Module):
    """A friction torque ``psi_d(x2)`` that depends on the joint velocity only."""

    @abc.abstractmethod
    def __call__(self, velocity: ArrayLike) -> Array:
        """Return the friction torque at joint velocity ``velocity``."""

    @abc.abstractmethod
    def bound(self) -> Array:
        """A bound on ``|psi_d|`` over all velocities (Assumption 1)."""

    def smoothed(self, smoothing: ArrayLike) -> "AbstractFriction":
        """The differentiable stand-in that gradient methods use in its place, with its
        discontinuities smoothed over a velocity width ``smoothing``: itself, for a friction
        that is smooth already (the default), `SmoothStribeckFriction` for (48)-(49)."""
        return self


class NoFriction(AbstractFriction):
    """``psi_d = 0``: the disturbance-free plant."""

    def __call__(self, velocity: ArrayLike) -> Array:
        """Return 0."""
        return jnp.zeros_like(jnp.asarray(velocity, dtype=float))

    def bound(self) -> Array:
        """Return 0."""
        return jnp.asarray(0.0)


class StribeckFriction(AbstractFriction):
    """The paper's friction (48)-(49), discontinuous at ``x2 = 0`` and ``|x2| = De``.

        psi_d = sigma(x2) Fc(x2) + (1 - sigma(x2)) Fs(x2),  sigma = 1 if |x2| >= De else 0
        Fc(x2) = Fc_bar exp(-decay |x2|) sign(x2),   Fs(x2) = Fs_bar sign(x2)

    Departure from the print: the paper prints ``Fc = 0.6 exp(-3.5 |x2| sign(x2))`` with no
    outer ``sign(x2)``, which grows without bound for ``x2 < 0`` and contradicts its own bound
    0.6; the exponent here is ``-decay |x2|`` and the sign is outside (docs/theory.md,
    docs/departures.md). ``printed=True`` gives the literal print in the Coulomb branch
    (``|x2| >= De``): ``Fc_bar exp(-decay |x2| sign(x2))``, positive for either sign of ``x2``
    (``+0.6 exp(3.5) = 19.87`` at ``x2 = -1``); the static branch is unchanged.
    """

    coulomb: Array = eqx.field(converter=real_array("coulomb"), default=0.6)
    static: Array = eqx.field(converter=real_array("static"), default=1.0)
    decay: Array = eqx.field(converter=real_array("decay"), default=3.5)
    threshold: Array = eqx.field(converter=real_array("threshold"), default=0.025)
    printed: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        check_nonnegative("coulomb", self.coulomb)
        check_nonnegative("static", self.static)
        check_nonnegative("decay", self.decay)
        check_positive("threshold", self.threshold)
        check_bool("printed", self.printed)

    def __call__(self, velocity: ArrayLike) -> Array:
        """Return ``psi_d(x2)`` of (48)."""
        v = jnp.asarray(velocity)
        if self.printed:  # the literal (48): exp(-decay |x2| sign(x2)), no outer sign
            coulomb = self.coulomb * jnp.exp(-self.decay * jnp.abs(v) * jnp.sign(v))
        else:
            coulomb = self.coulomb * jnp.exp(-self.decay * jnp.abs(v)) * jnp.sign(v)
        static = self.static * jnp.sign(v)
        return jnp.where(jnp.abs(v) >= self.threshold, coulomb, static)

    def bound(self) -> Array:
        """``max(Fc_bar, Fs_bar)`` (infinite for the printed form with ``decay > 0``)."""
        if self.printed:
            return jnp.asarray(jnp.inf)
        return jnp.maximum(self.coulomb, self.static)

    def smoothed(self, smoothing: ArrayLike) -> AbstractFriction:
        """`SmoothStribeckFriction` with the same coefficients; the literal print
        (``printed=True``) has no smooth form here and stays as it is."""
        if self.printed:
            return self
        return SmoothStribeckFriction(
            coulomb=self.coulomb,
            static=self.static,
            decay=self.decay,
            threshold=self.threshold,
            smoothing=smoothing,
        )


class SmoothStribeckFriction(AbstractFriction):
    """A differentiable stand-in for (48)-(49), for gradient-based tuning.

    ``sign`` becomes ``tanh(x2 / smoothing)`` and the switch ``sigma`` a logistic step of width
    ``smoothing`` around ``De``; it tends to `StribeckFriction` as ``smoothing -> 0``.
    """

    coulomb: Array = eqx.field(converter=real_array("coulomb"), default=0.6)
    static: Array = eqx.field(converter=real_array("static"), default=1.0)
    decay: Array = eqx.field(converter=real_array("decay"), default=3.5)
    threshold: Array = eqx.field(converter=real_array("threshold"), default=0.025)
    smoothing: Array = eqx.field(converter=real_array("smoothing"), default=2.5e-3)

    def __check_init__(self):
        check_nonnegative("coulomb", self.coulomb)
        check_nonnegative("static", self.static)
        check_nonnegative("decay", self.decay)
        check_positive("threshold", self.threshold)
        check_positive("smoothing", self.smoothing)

    def __call__(self, velocity: ArrayLike) -> Array:
        """Return the smoothed friction torque."""
        v = jnp.asarray(velocity)
        smooth_sign = jnp.tanh(v / self.smoothing)
        sigma = jnp.reciprocal(1 + jnp.exp(-(jnp.abs(v) - self.threshold) / self.smoothing))
        coulomb = self.coulomb * jnp.exp(-self.decay * jnp.abs(v)) * smooth_sign
        return sigma * coulomb + (1 - sigma) * self.static * smooth_sign

    def bound(self) -> Array:
        """``max(Fc_bar, Fs_bar)``."""
        return jnp.maximum(self.coulomb, self.static)
