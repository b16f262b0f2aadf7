"""Reaching laws: the switching part of the control that drives ``s`` to 0, (25) and (51)."""

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._core._validation import (
    check_exponent,
    check_instance,
    check_interval,
    check_nonnegative,
    check_positive,
    real_array,
)
from ._constraints import ABOVE_ONE, PREDEFINED_TIMES, UNIT_INTERVAL, Declarations, parameter
from ._functions import AbstractSwitching, HardSign, signed_power, switching_exponent
from ._laws import LAW_HINT, AbstractPredefinedTimeLaw, ArctanLaw, law_declarations
from ._predefined_time import predefined_time_flow, predefined_time_law

SWITCHING_HINT = "e.g. HardSign() or SmoothSign(epsilon=0.01)"


class AbstractReachingLaw(eqx.Module):
    """``r(s)`` such that the closed loop gives ``s' = -r(s) + (f - fhat) + psi``."""

    switching: eqx.AbstractVar[AbstractSwitching]

    def __check_init__(self):
        check_instance("switching", self.switching, AbstractSwitching, hint=SWITCHING_HINT)

    @abc.abstractmethod
    def continuous(self, s: ArrayLike) -> Array:
        """``c(s) = r(s) - k sign(s)``: the reaching term without its switching part, odd and
        nondecreasing in ``s`` (what the implicit discretisation's scalar root needs,
        `implicit_reaching_term`)."""

    def __call__(self, s: ArrayLike) -> Array:
        """The reaching term ``r(s) = c(s) + k switching(s)``, ``k`` the switching gain."""
        return self.continuous(s) + self.switching_gain * self.switching(s)

    @property
    @abc.abstractmethod
    def switching_gain(self) -> Array:
        """The gain of the switching term (``K`` of (25), ``D2`` of (51)): what must exceed
        the bound on approximation error plus disturbance, (39)-(40)."""

    @property
    def predefined_time(self) -> Array | None:
        """The time within which ``s' = -r(s)`` brings ``s`` to 0 from any initial value,
        where the law guarantees one (``T2`` of (25)); ``None`` for the others."""
        return None


class PredefinedTimeReachingLaw(AbstractReachingLaw):
    """``r(s) = phi(s; T2, eta2) + K sign(s)`` (25).

    With an exact model (``fhat = f``, ``psi = 0``), ``s`` reaches 0 before ``T2``; ``K`` must
    exceed the bound on approximation error plus disturbance (39)-(40).
    """

    # The ranks interleave these with the surface's (`PredefinedTimeSurface`). ``alpha`` and
    # ``beta`` are not parameters: the parameters alpha, beta are the surface's.
    T2: Array = parameter(converter=real_array("T2"), default=0.5, fixed=PREDEFINED_TIMES, rank=-4)
    eta2: Array = parameter(
        converter=real_array("eta2"), default=0.2, constraint=UNIT_INTERVAL, rank=-3
    )
    alpha: Array = eqx.field(converter=real_array("alpha"), default=1.0)
    beta: Array = eqx.field(converter=real_array("beta"), default=1.0)
    K: Array = parameter(converter=real_array("K"), default=30.0, switching_gain=True, rank=-1)
    switching: AbstractSwitching = eqx.field(default_factory=HardSign)

    def __check_init__(self):
        check_positive("T2", self.T2)
        check_exponent("eta2", self.eta2)
        check_positive("alpha", self.alpha)
        check_positive("beta", self.beta)
        check_nonnegative("K", self.K)

    def continuous(self, s: ArrayLike) -> Array:
        """``phi(s; T2, eta2)`` of (25)."""
        return predefined_time_law(s, T=self.T2, eta=self.eta2, alpha=self.alpha, beta=self.beta)

    def flow(self, s: ArrayLike, step: ArrayLike) -> Array:
        """The exact map of ``s' = -phi(s; T2, eta2)`` over ``step`` (`predefined_time_flow`):
        the law's own discretisation without its switching term, equal to the continuous
        solution at every sample and exactly 0 from the closed-form time of Lemma 1 on."""
        return predefined_time_flow(
            s, step, T=self.T2, eta=self.eta2, alpha=self.alpha, beta=self.beta
        )

    @property
    def switching_gain(self) -> Array:
        """``K`` of (25)."""
        return self.K

    @property
    def predefined_time(self) -> Array:
        """``T2``: ``s' = -r(s)`` brings ``s`` to 0 before it (Lemma 1)."""
        return self.T2

    @property
    def law(self) -> ArctanLaw:
        """The law of (25) as an [ArctanLaw][ptsmc_jax.ArctanLaw] (the same numbers)."""
        return ArctanLaw(predefined_time=self.T2, eta=self.eta2, alpha=self.alpha, beta=self.beta)


class LawReachingLaw(AbstractReachingLaw):
    """``r(s) = Phi(|s|) sign(s) + K sign(s)``: (25) with any predefined-time law ``Phi`` in
    place of Lemma 1's.

    With an exact model, ``s`` reaches 0 before the law's predefined time; ``K`` must exceed
    the bound on approximation error plus disturbance (39)-(40). The law's parameters are this
    reaching law's, named with the suffix 2 (``T2`` for its predefined time, ``q2``, ...).

    Attributes:
        law: The predefined-time law, e.g. ``RationalLaw(predefined_time=0.5, q=0.5)``.
        K: The switching gain ``>= 0``.
        switching: The switching function in ``K sign(s)``.
    """

    law: AbstractPredefinedTimeLaw
    K: Array = parameter(converter=real_array("K"), default=30.0, switching_gain=True, rank=-1)
    switching: AbstractSwitching = eqx.field(default_factory=HardSign)

    def __check_init__(self):
        check_instance("law", self.law, AbstractPredefinedTimeLaw, hint=LAW_HINT)
        self.law.check()  # again here: with_parameters re-checks the host, not the law
        check_nonnegative("K", self.K)

    def parameter_declarations(self) -> Declarations:
        """The law's parameters, named ``T2`` (its predefined time) and ``<name>2``."""
        return law_declarations(self.law, lambda reaching: reaching.law, suffix="2", rank=-4)

    def continuous(self, s: ArrayLike) -> Array:
        """``Phi(|s|) sign(s)``."""
        return self.law(s)

    @property
    def switching_gain(self) -> Array:
        """``K``, as in (25)."""
        return self.K

    @property
    def predefined_time(self) -> Array:
        """The law's predefined time: ``s' = -r(s)`` brings ``s`` to 0 before it."""
        return self.law.predefined_time


class FixedTimeReachingLaw(AbstractReachingLaw):
    """``r(s) = xi3 |s|^l3 sign(s) + xi4 |s|^l4 sign(s) + D2 sign(s)`` (51).

    ``l3``, ``l4`` switch between ``v1``/``v2`` inside ``|s| < 1`` and 1 outside, like (50).
    """

    xi3: Array = parameter(converter=real_array("xi3"), default=10.0)
    xi4: Array = parameter(converter=real_array("xi4"), default=10.0)
    v1: Array = parameter(
        converter=real_array("v1"), default=0.6, constraint=UNIT_INTERVAL, tuned_by_default=False
    )
    v2: Array = parameter(
        converter=real_array("v2"), default=1.4, constraint=ABOVE_ONE, tuned_by_default=False
    )
    D2: Array = parameter(converter=real_array("D2"), default=30.0, switching_gain=True)
    switching: AbstractSwitching = eqx.field(default_factory=HardSign)

    def __check_init__(self):
        check_positive("xi3", self.xi3)
        check_positive("xi4", self.xi4)
        check_exponent("v1", self.v1)
        check_interval("v2", self.v2, lower=1.0)
        check_nonnegative("D2", self.D2)

    def continuous(self, s: ArrayLike) -> Array:
        """``xi3 |s|^l3 sign(s) + xi4 |s|^l4 sign(s)`` of (51)."""
        s_abs = jnp.abs(jnp.asarray(s))
        l3 = switching_exponent(s_abs, self.v1)
        l4 = switching_exponent(s_abs, self.v2)
        return self.xi3 * signed_power(s, l3) + self.xi4 * signed_power(s, l4)

    @property
    def switching_gain(self) -> Array:
        """``D2`` of (51)."""
        return self.D2


class ConstantRateReachingLaw(AbstractReachingLaw):
    """``r(s) = k s + K sign(s)``: the conventional exponential reaching law."""

    rate: Array = parameter(converter=real_array("rate"), default=10.0)
    K: Array = parameter(converter=real_array("K"), default=30.0, switching_gain=True)
    switching: AbstractSwitching = eqx.field(default_factory=HardSign)

    def __check_init__(self):
        check_nonnegative("rate", self.rate)
        check_nonnegative("K", self.K)

    def continuous(self, s: ArrayLike) -> Array:
        """``k s``."""
        return self.rate * jnp.asarray(s)

    @property
    def switching_gain(self) -> Array:
        """``K``."""
        return self.K
