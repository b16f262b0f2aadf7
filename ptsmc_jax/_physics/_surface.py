"""Sliding surfaces ``s(e, e')`` and the terms of their derivative, (7)-(8) and (50)."""

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._core._validation import (
    check_exponent,
    check_instance,
    check_interval,
    check_positive,
    real_array,
)
from ._constraints import ABOVE_ONE, PREDEFINED_TIMES, UNIT_INTERVAL, Declarations, parameter
from ._functions import abs_power, saturated_singular_product, signed_power, switching_exponent
from ._laws import LAW_HINT, AbstractPredefinedTimeLaw, ArctanLaw, law_declarations
from ._predefined_time import predefined_time_law, predefined_time_law_slope


class SurfaceRate(NamedTuple):
    """``s' = e'' + sat_h(singular) + regular``: the two parts of the surface's slope term.

    ``singular`` is already passed through the saturation (10).
    """

    singular: Array
    regular: Array


class AbstractSurface(eqx.Module):
    """A sliding variable ``s = e' + sigma(e)`` whose derivative is ``e'' + sigma'(e) e'``.

    Gains declared with `parameter` are named, tunable parameters (`declared_parameters`).
    """

    #: Whether `rate_terms` has a singular part for the controller to saturate (10): only
    #: then is the saturation bound ``h`` of `SlidingModeController` a parameter.
    has_singular_term: ClassVar[bool] = True

    @abc.abstractmethod
    def __call__(self, e: ArrayLike, edot: ArrayLike) -> Array:
        """The sliding variable ``s``."""

    @abc.abstractmethod
    def rate_terms(self, e: ArrayLike, edot: ArrayLike, h: ArrayLike) -> SurfaceRate:
        """``sigma'(e) e'`` split into its saturated singular part and its regular part."""

    @property
    def predefined_time(self) -> Array | None:
        """The time within which ``e`` reaches 0 on ``s = 0`` from any initial error, where
        the surface guarantees one (``T1`` of (7), Lemma 4); ``None`` for the others."""
        return None


class PredefinedTimeSurface(AbstractSurface):
    """The predefined-time non-singular terminal surface (7): ``s = e' + phi(e; T1, eta1)``.

    On ``s = 0``, ``e' = -phi(e)`` (44) and ``e`` reaches 0 before ``T1`` (Lemma 4).
    Its derivative (8) is ``s' = e'' + phi'(e) e'``, with
    ``phi'(e) e' = c1 e' |e|^(-eta1) + c2 |e|^(eta1) e'``; the first term is singular at
    ``e = 0``, ``e' != 0`` and is saturated (10) by the controller. Departure from the print:
    (11) and (24) print the saturation around both terms; the regions M and N (26)-(27) and
    step (32) show that only the singular term needs it, so only it is saturated.
    """

    # Negative ranks list the PT-NTSMC's parameters as T1, T2, eta1, eta2, alpha, beta, K.
    T1: Array = parameter(converter=real_array("T1"), default=0.5, fixed=PREDEFINED_TIMES, rank=-4)
    eta1: Array = parameter(
        converter=real_array("eta1"), default=0.2, constraint=UNIT_INTERVAL, rank=-3
    )
    alpha: Array = parameter(
        converter=real_array("alpha"), default=1.0, tuned_by_default=False, rank=-2
    )
    beta: Array = parameter(
        converter=real_array("beta"), default=1.0, tuned_by_default=False, rank=-2
    )

    def __check_init__(self):
        check_positive("T1", self.T1)
        check_exponent("eta1", self.eta1)
        check_positive("alpha", self.alpha)
        check_positive("beta", self.beta)

    @property
    def predefined_time(self) -> Array:
        """``T1``: on ``s = 0``, ``e`` reaches 0 before it (Lemma 4)."""
        return self.T1

    def __call__(self, e: ArrayLike, edot: ArrayLike) -> Array:
        """``s = e' + phi(e; T1, eta1)`` (7)."""
        return jnp.asarray(edot) + predefined_time_law(
            e, T=self.T1, eta=self.eta1, alpha=self.alpha, beta=self.beta
        )

    def rate_terms(self, e: ArrayLike, edot: ArrayLike, h: ArrayLike) -> SurfaceRate:
        """``(sat_h(c1 e' |e|^(-eta1)), c2 |e|^(eta1) e')`` of (8), (11)."""
        singular_coefficient, regular = predefined_time_law_slope(
            e, T=self.T1, eta=self.eta1, alpha=self.alpha, beta=self.beta
        )
        singular = saturated_singular_product(singular_coefficient, edot, e, self.eta1, h)
        return SurfaceRate(singular=singular, regular=regular * edot)

    @property
    def law(self) -> ArctanLaw:
        """The surface's law as an [ArctanLaw][ptsmc_jax.ArctanLaw] (the same numbers)."""
        return ArctanLaw(predefined_time=self.T1, eta=self.eta1, alpha=self.alpha, beta=self.beta)


class LawSurface(AbstractSurface):
    """The predefined-time surface (7) with any predefined-time law ``Phi`` in place of
    Lemma 1's: ``s = e' + Phi(|e|) sign(e)``.

    On ``s = 0``, ``e' = -Phi(|e|) sign(e)`` and ``e`` reaches 0 at the law's settling time,
    before its predefined time. The derivative's term ``Phi'(|e|) e'`` is split as the law
    says (`AbstractPredefinedTimeLaw.slope`): the part singular at ``e = 0`` is saturated (10),
    the regular part is not, as for (8). The law's parameters are this surface's, named with
    the suffix 1 (``T1`` for its predefined time, ``q1``, ``a1``, ...).

    Attributes:
        law: The predefined-time law, e.g. ``ExponentialLaw(predefined_time=0.5, q=0.5)``.
    """

    law: AbstractPredefinedTimeLaw

    def __check_init__(self):
        check_instance("law", self.law, AbstractPredefinedTimeLaw, hint=LAW_HINT)
        self.law.check()  # again here: with_parameters re-checks the host, not the law

    def parameter_declarations(self) -> Declarations:
        """The law's parameters, named ``T1`` (its predefined time) and ``<name>1``."""
        return law_declarations(self.law, lambda surface: surface.law, suffix="1", rank=-4)

    @property
    def predefined_time(self) -> Array:
        """The law's predefined time: on ``s = 0``, ``e`` reaches 0 before it."""
        return self.law.predefined_time

    def __call__(self, e: ArrayLike, edot: ArrayLike) -> Array:
        """``s = e' + Phi(|e|) sign(e)``, (7) with the law ``Phi``."""
        return jnp.asarray(edot) + self.law(e)

    def rate_terms(self, e: ArrayLike, edot: ArrayLike, h: ArrayLike) -> SurfaceRate:
        """``(sat_h(c(e) e' |e|^(-p)), regular(e) e')``, the law's split of ``Phi'(|e|) e'``."""
        slope = self.law.slope(e)
        singular = saturated_singular_product(
            slope.singular_coefficient, edot, e, slope.singular_exponent, h
        )
        return SurfaceRate(singular=singular, regular=slope.regular * edot)


class FixedTimeSurface(AbstractSurface):
    """The fixed-time surface of the baseline (50).

        s = e' + xi1 |e|^l1 sign(e) + xi2 |e|^l2 sign(e)
        l1 = (z1+1)/2 + ((1-z1)/2) sign(|e|-1),  0 < z1 < 1     (z1 near 0, 1 far away)
        l2 = (z2+1)/2 + ((1-z2)/2) sign(|e|-1),  z2 > 1         (z2 near 0, 1 far away)

    Its rate term is ``sat(xi1 l1 |e|^(l1-1) e') + xi2 l2 |e|^(l2-1) e'`` (51); the first is
    singular at ``e = 0`` since ``l1 - 1 = z1 - 1 < 0`` there.
    """

    xi1: Array = parameter(converter=real_array("xi1"), default=4.0)
    xi2: Array = parameter(converter=real_array("xi2"), default=4.0)
    z1: Array = parameter(
        converter=real_array("z1"), default=0.6, constraint=UNIT_INTERVAL, tuned_by_default=False
    )
    z2: Array = parameter(
        converter=real_array("z2"), default=1.4, constraint=ABOVE_ONE, tuned_by_default=False
    )

    def __check_init__(self):
        check_positive("xi1", self.xi1)
        check_positive("xi2", self.xi2)
        check_exponent("z1", self.z1)
        check_interval("z2", self.z2, lower=1.0)

    def _exponents(self, e: ArrayLike) -> tuple[Array, Array]:
        e_abs = jnp.abs(jnp.asarray(e))
        return switching_exponent(e_abs, self.z1), switching_exponent(e_abs, self.z2)

    def __call__(self, e: ArrayLike, edot: ArrayLike) -> Array:
        """``s`` of (50)."""
        l1, l2 = self._exponents(e)
        return jnp.asarray(edot) + self.xi1 * signed_power(e, l1) + self.xi2 * signed_power(e, l2)

    def rate_terms(self, e: ArrayLike, edot: ArrayLike, h: ArrayLike) -> SurfaceRate:
        """``(sat(xi1 l1 |e|^(l1-1) e'), xi2 l2 |e|^(l2-1) e')`` of (51)."""
        l1, l2 = self._exponents(e)
        singular = saturated_singular_product(self.xi1 * l1, edot, e, 1 - l1, h)
        # |e|^(l2 - 1) with l2 - 1 = 0 (exactly) outside the unit ball, where |e|^0 = 1:
        # abs_power is for positive powers, so it is given a safe one there.
        outside = l2 == 1
        power = jnp.where(outside, 1.0, abs_power(e, jnp.where(outside, 1.0, l2 - 1)))
        return SurfaceRate(singular=singular, regular=self.xi2 * l2 * power * edot)


class LinearSurface(AbstractSurface):
    """The conventional linear surface ``s = e' + c e``: asymptotic convergence on ``s = 0``."""

    has_singular_term: ClassVar[bool] = False

    slope: Array = parameter(converter=real_array("slope"), default=5.0)

    def __check_init__(self):
        check_positive("slope", self.slope)

    def __call__(self, e: ArrayLike, edot: ArrayLike) -> Array:
        """``s = e' + c e``."""
        return jnp.asarray(edot) + self.slope * e

    def rate_terms(self, e: ArrayLike, edot: ArrayLike, h: ArrayLike) -> SurfaceRate:
        """``(0, c e')``: nothing is singular."""
        edot = jnp.asarray(edot)
        return SurfaceRate(singular=jnp.zeros_like(edot), regular=self.slope * edot)
