"""Elementary nonlinearities, finite in value and gradient everywhere.

``|z|^p`` and ``sign(z)|z|^p`` have infinite slope at ``z = 0`` for ``p < 1``, and
``d/dp |z|^p = |z|^p log|z|`` is ``0 * -inf`` there. Each function below uses the
double-``where`` pattern: the unsafe branch is evaluated at a harmless stand-in input where it
would not be selected, so neither the value nor the cotangent of the unselected branch can be
inf or NaN (see the JAX FAQ, "gradients contain NaN where using where").
"""

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._core._validation import check_nonnegative, check_positive, real_array


def abs_power(z: ArrayLike, p: ArrayLike) -> Array:
    """``|z|^p`` for ``p > 0``, with value 0 and zero gradients (in z and p) at ``z = 0``."""
    if jnp.size(p):  # (an empty exponent, e.g. of an empty batch, has nothing to check)
        check_positive("p", p)
    z = jnp.asarray(z)
    is_zero = z == 0
    safe = jnp.where(is_zero, jnp.ones_like(z), jnp.abs(z))
    # exp(p log|z|) rather than |z|**p: XLA on CPU lowers pow to a scalar library call, about
    # 5x slower than its vectorised exp and log (docs/benchmarks.md); the relative difference
    # is a few ulp times |p log|z||.
    return jnp.where(is_zero, jnp.zeros_like(z), jnp.exp(p * jnp.log(safe)))


def signed_power(z: ArrayLike, p: ArrayLike) -> Array:
    """The safe signed power ``sign(z) |z|^p`` (``p > 0``), used by (7), (25), (44), (50)."""
    z = jnp.asarray(z)
    return jnp.sign(z) * abs_power(z, p)  # (abs_power checks p)


def saturation(x: ArrayLike, h: ArrayLike) -> Array:
    """Saturation (10): ``x`` if ``|x| <= h`` else ``h sign(x)``.

    The print reads ``x <= h``; the function is meant symmetric, ``|x| <= h``. ``h`` must be
    ``>= 0``.
    """
    check_nonnegative("h", h)
    h = jnp.asarray(h)
    return jnp.clip(x, -h, h)


def saturated_singular_product(
    coefficient: ArrayLike, rate: ArrayLike, z: ArrayLike, p: ArrayLike, h: ArrayLike
) -> Array:
    """``sat_h(c * rate * |z|^(-p))`` for ``p >= 0``, finite at ``z = 0`` (terms of (11), (51)).

    This is the singular term of the equivalent control, ``c (1-eta) e' |e|^(-eta)``. Where the
    product would exceed ``h`` (always the case at ``e = 0``, ``e' != 0``), the saturated value
    ``h sign(rate)`` is used and the unsaturated branch is evaluated at a safe input. The test
    ``|c rate| > h |z|^p`` involves only the non-negative power, so it is exact at ``z = 0``.
    """
    if jnp.size(p):
        check_nonnegative("p", p)
    z, p, h = jnp.asarray(z), jnp.asarray(p), jnp.asarray(h)
    numerator = jnp.asarray(coefficient) * jnp.asarray(rate)
    # |z|^0 = 1 even at z = 0 (abs_power returns 0 there, which is right only for p > 0).
    z_to_p = jnp.where(p == 0, jnp.ones_like(z), abs_power(z, jnp.where(p == 0, 1.0, p)))
    saturated = jnp.abs(numerator) > h * z_to_p
    # Divide by |z|^p instead of multiplying by |z|^(-p): d/dz |z|^(-p) = -p |z|^(-p-1)
    # overflows to inf for tiny |z| (~1e-257), and 0 * inf made the gradient NaN at rate = 0.
    safe_z_to_p = jnp.where(saturated | (z == 0), jnp.ones_like(z_to_p), z_to_p)
    unsaturated = numerator / safe_z_to_p
    return jnp.where(saturated, h * jnp.sign(numerator), saturation(unsaturated, h))


def switching_exponent(magnitude: ArrayLike, exponent: ArrayLike) -> Array:
    """``(z+1)/2 + ((1-z)/2) sign(|x| - 1)`` of (50)-(51): ``z`` inside ``|x| < 1``, 1 outside.

    Selected rather than computed, so that it is exactly 1 outside (the formula can round to
    ``1 - 1.1e-16``, which left the fixed-time surface's ``l - 1`` a tiny negative power) and
    exactly ``z`` inside; ``(z+1)/2`` on ``|x| = 1``, where ``sign`` is 0.
    """
    exponent, magnitude = jnp.asarray(exponent), jnp.asarray(magnitude)
    middle = (exponent + 1) / 2
    inside = jnp.where(magnitude < 1, exponent, middle)
    return jnp.where(magnitude > 1, jnp.ones_like(middle), inside)


class AbstractSwitching(eqx.Module):
    """The switching function applied to the sliding variable in ``K sign(s)`` (25)."""

    @abc.abstractmethod
    def __call__(self, s: ArrayLike) -> Array:
        """Return the switching function at ``s``."""

    @abc.abstractmethod
    def hard_flip_fraction(self, s: ArrayLike) -> Array:
        """The fraction of explicit-Euler steps on which the hard ``sign(s)`` of (25) would
        flip, were it in place of this function while the loop holds ``s`` where it is.

        Zero for the hard sign itself (its flips are in its control signal already); what a
        smooth surrogate uses to estimate the chattering it hides (docs/tuning.md).
        """

    def smoothed(self, epsilon: ArrayLike) -> "AbstractSwitching":
        """The differentiable stand-in that gradient methods use in its place:
        ``tanh(s / epsilon)`` (`SmoothSign`) for every switching function, itself included
        (``epsilon`` replaces its own). A switching function with a smooth form of its own
        overrides this."""
        return SmoothSign(epsilon)


class HardSign(AbstractSwitching):
    """``sign(s)``, the discontinuous law of (25). Zero derivative almost everywhere."""

    def __call__(self, s: ArrayLike) -> Array:
        """Return ``sign(s)``."""
        return jnp.sign(s)

    def hard_flip_fraction(self, s: ArrayLike) -> Array:
        """Zero: the hard sign's own flips are in the control it produces."""
        return jnp.zeros_like(jnp.asarray(s))


class SmoothSign(AbstractSwitching):
    """``tanh(s / epsilon)``: a smooth surrogate of ``sign`` for gradient-based tuning.

    ``epsilon`` is an array leaf so it can be annealed or vmapped without recompiling.
    """

    epsilon: Array = eqx.field(converter=real_array("epsilon"))

    def __check_init__(self):
        check_positive("epsilon", self.epsilon)

    def __call__(self, s: ArrayLike) -> Array:
        """Return ``tanh(s / epsilon)``."""
        return jnp.tanh(jnp.asarray(s) / self.epsilon)

    def hard_flip_fraction(self, s: ArrayLike) -> Array:
        """``1 - |tanh(s / epsilon)|``.

        Sliding under ``K tanh(s/epsilon)`` against a residual disturbance ``d`` (``|d| < K``),
        ``s`` rests where ``K tanh(s/epsilon) = d``, so this is ``1 - |d|/K``. The hard law
        against the same ``d`` with step ``dt`` moves ``s`` by ``(K + |d|) dt`` one way and
        ``(K - |d|) dt`` the other: one step across zero, ``(K + |d|)/(K - |d|)`` steps back,
        two flips per cycle of ``2K/(K - |d|)`` steps, i.e. a flip on a fraction
        ``1 - |d|/K`` of the steps: the same number. Far from ``s = 0`` (reaching) it is
        ``2 exp(-2|s|/epsilon)``, about zero, as for the hard law.
        """
        return 1 - jnp.abs(self(s))
