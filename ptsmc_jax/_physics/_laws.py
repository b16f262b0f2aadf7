"""The family of predefined-time functions: ``z' = -Phi(|z|) sign(z)`` reaches 0 before ``Tc``.

Every member has an exact settling-time function ``T(z0) = integral_0^|z0| dr / Phi(r)``
whose least upper bound over all initial values is its predefined time ``Tc``
(docs/families.md). The arctan member is the law of Lemma 1 (2) that the paper uses in (7)
and (25), computed by the very functions of ``_predefined_time.py``, so it gives today's
numbers bit for bit.

A law's parameters are declared where its fields are declared, with `law_parameter`; the
surface or reaching law that holds the law names them (``eta1`` in the surface, ``q2`` in the
reaching law, ...), so that two laws of one class can sit in one controller.
"""

import abc
import dataclasses
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jax.scipy.special import betainc, gammainc, gammaln
from jaxtyping import Array, ArrayLike

from .._core._validation import check_exponent, check_interval, check_positive, real_array
from ._constraints import (
    ABOVE_ONE,
    POSITIVE,
    PREDEFINED_TIMES,
    UNIT_INTERVAL,
    Constraint,
    Declarations,
    ParameterInfo,
)
from ._disturbance import parse_term
from ._functions import abs_power, signed_power
from ._predefined_time import (
    predefined_time_law,
    predefined_time_law_slope,
    predefined_time_settling_time,
)

#: The metadata key of `law_parameter` (not ``"parameter"``: the law's host names them).
LAW_PARAMETER = "law_parameter"
LAW_HINT = "e.g. ArctanLaw(), ExponentialLaw(q=0.5) or RationalLaw(q=0.5, a=1.0)"


if TYPE_CHECKING:
    from equinox import field as law_parameter
else:

    def law_parameter(
        *,
        constraint: Constraint = POSITIVE,
        tuned_by_default: bool = False,
        fixed: str | None = None,
        **field_kwargs: Any,
    ) -> Any:
        """An ``eqx.field`` that declares a law's (array) leaf a tunable parameter.

        The host (`LawSurface`, `LawReachingLaw`) gives it its public name; the keywords are
        those of `ParameterInfo`.
        """
        info = ParameterInfo(constraint=constraint, tuned_by_default=tuned_by_default, fixed=fixed)
        metadata = dict(field_kwargs.pop("metadata", {}))
        metadata[LAW_PARAMETER] = info
        return eqx.field(metadata=metadata, **field_kwargs)


def law_declarations(
    law: "AbstractPredefinedTimeLaw",
    get_law: Callable[[Any], "AbstractPredefinedTimeLaw"],
    *,
    suffix: str,
    rank: int,
) -> Declarations:
    """The declarations (``parameter_declarations``) of the law that ``get_law`` selects from
    its host: ``predefined_time`` as ``T<suffix>``, every other parameter as
    ``<field><suffix>``, listed at ``rank`` (the predefined time) and ``rank + 1``."""
    declarations: Declarations = {}
    for local, info in law.parameters().items():
        public = f"T{suffix}" if local == "predefined_time" else f"{local}{suffix}"
        placed = info._replace(rank=rank if local == "predefined_time" else rank + 1)
        declarations[public] = (_law_leaf(get_law, local), placed)
    return declarations


def _law_leaf(get_law: Callable[[Any], Any], local: str) -> Callable[[Any], Array]:
    return lambda host: getattr(get_law(host), local)


class LawSlope(NamedTuple):
    """``Phi'(|z|) = singular_coefficient |z|^(-singular_exponent) + regular``.

    ``singular_coefficient`` is bounded near ``z = 0``; the surface multiplies it by ``e'`` and
    ``|e|^(-singular_exponent)`` inside the saturation (10) (`saturated_singular_product`), as
    for the law of Lemma 1 (8). ``regular`` is finite everywhere.
    """

    singular_coefficient: Array
    singular_exponent: Array
    regular: Array


def _float(z0: ArrayLike) -> Array:
    real_array("z0")(z0)  # only the check: z0 must be real numbers
    z0 = jnp.asarray(z0)
    if not jnp.issubdtype(z0.dtype, jnp.floating):
        z0 = z0.astype(jnp.result_type(float))
    return z0


def _broadcast(value: ArrayLike, like: Array) -> Array:
    return jnp.broadcast_to(jnp.asarray(value), jnp.broadcast_shapes(jnp.shape(value), like.shape))


class AbstractPredefinedTimeLaw(eqx.Module):
    """A predefined-time function ``Phi``: ``z' = -Phi(|z|) sign(z)`` reaches 0 from any
    ``z0`` at ``T(z0) = integral_0^|z0| dr / Phi(r) < Tc``, and ``sup T = Tc``.

    Members: `ArctanLaw` (Lemma 1), `ExponentialLaw`, `RationalLaw`, `GammaLaw`,
    `AldanaLopezLaw`, and `FixedTimeLaw` (Polyakov's fixed-time function, whose ``Tc`` is its
    least upper bound). Values and gradients are finite at ``z = 0``.
    """

    @property
    @abc.abstractmethod
    def predefined_time(self) -> Array:
        """``Tc``: the least upper bound of the settling time (a field of every law but
        `FixedTimeLaw`, where it follows from the gains)."""

    @abc.abstractmethod
    def __call__(self, z: ArrayLike) -> Array:
        """``Phi(|z|) sign(z)``."""

    @abc.abstractmethod
    def settling_time(self, z0: ArrayLike) -> Array:
        """The exact time at which ``z' = -Phi(|z|) sign(z)`` reaches 0 from ``z0``."""

    @abc.abstractmethod
    def slope(self, z: ArrayLike) -> LawSlope:
        """``Phi'(|z|)`` split into its singular and regular parts (`LawSlope`)."""

    def check(self) -> None:
        """Run the law's range checks (its ``__check_init__``) again: what its host runs
        when `with_parameters` sets one of the law's parameters."""
        for cls in type(self).__mro__:
            check = cls.__dict__.get("__check_init__")
            if check is not None:
                check(self)

    def parameters(self) -> dict[str, ParameterInfo]:
        """The law's tunable parameters by field name, as its fields declare them
        (`law_parameter`)."""
        return {
            field.name: field.metadata[LAW_PARAMETER]
            for field in dataclasses.fields(self)
            if LAW_PARAMETER in field.metadata
        }


class ArctanLaw(AbstractPredefinedTimeLaw):
    """The law of Lemma 1 (2), used in (7), (25), (44):

        Phi(r) = k [alpha (1/2)^(1-eta/2) r^(1-eta) + beta (1/2)^(1+eta/2) r^(1+eta)],
        k = pi / (eta Tc sqrt(alpha beta)),
        T(z0) = (2 Tc/pi) arctan( sqrt(beta/alpha) (z0^2/2)^(eta/2) ).

    The normalisation ``Phi(r) = (pi/(2 eta Tc)) (r^(1-eta) + r^(1+eta))``, ``T(z0) =
    (2 Tc/pi) arctan(|z0|^eta)`` is ``alpha = 2^(-eta) beta``. Computed by `predefined_time_law`,
    `predefined_time_law_slope` and `predefined_time_settling_time`: the paper's numbers.

    Attributes:
        predefined_time: ``Tc > 0`` (``T1`` of (7), ``T2`` of (25)).
        eta: Exponent ``0 < eta < 1``.
        alpha: Coefficient ``> 0`` of the low power.
        beta: Coefficient ``> 0`` of the high power.
    """

    predefined_time: Array = law_parameter(  # pyright: ignore[reportIncompatibleMethodOverride]
        converter=real_array("predefined_time"), default=0.5, fixed=PREDEFINED_TIMES
    )
    eta: Array = law_parameter(
        converter=real_array("eta"), default=0.2, constraint=UNIT_INTERVAL, tuned_by_default=True
    )
    alpha: Array = law_parameter(converter=real_array("alpha"), default=1.0)
    beta: Array = law_parameter(converter=real_array("beta"), default=1.0)

    def __check_init__(self):
        check_positive("predefined_time", self.predefined_time)
        check_exponent("eta", self.eta)
        check_positive("alpha", self.alpha)
        check_positive("beta", self.beta)

    def _law(self) -> dict[str, Array]:
        return {"T": self.predefined_time, "eta": self.eta, "alpha": self.alpha, "beta": self.beta}

    def __call__(self, z: ArrayLike) -> Array:
        """``phi(z; Tc, eta)`` of Lemma 1 (2)."""
        return predefined_time_law(z, **self._law())

    def settling_time(self, z0: ArrayLike) -> Array:
        """``(2 Tc/pi) arctan(sqrt(beta/alpha) 2^(-eta/2) |z0|^eta)`` (Lemma 1)."""
        return predefined_time_settling_time(z0, **self._law())

    def slope(self, z: ArrayLike) -> LawSlope:
        """``k alpha (1/2)^(1-eta/2) (1-eta) |z|^(-eta)`` and
        ``k beta (1/2)^(1+eta/2) (1+eta) |z|^eta`` (8)."""
        singular, regular = predefined_time_law_slope(z, **self._law())
        return LawSlope(singular, _broadcast(self.eta, regular), regular)


class ExponentialLaw(AbstractPredefinedTimeLaw):
    """The exponential law (Sanchez-Torres et al. 2018):

        Phi(r) = (1/(q Tc)) exp(r^q) r^(1-q),      T(z0) = Tc (1 - exp(-|z0|^q)),

    ``0 < q < 1`` (``q = 1`` makes ``Phi(0) != 0``, a switching term). The settling time is
    computed as ``-Tc expm1(-|z0|^q)``, exact for tiny ``z0``. ``Phi`` grows like
    ``exp(r^q)``: it overflows for ``|z|^q`` above about 88 (float32) or 709 (float64).

    Attributes:
        predefined_time: ``Tc > 0``.
        q: Exponent ``0 < q < 1``.
    """

    predefined_time: Array = law_parameter(  # pyright: ignore[reportIncompatibleMethodOverride]
        converter=real_array("predefined_time"), default=0.5, fixed=PREDEFINED_TIMES
    )
    q: Array = law_parameter(
        converter=real_array("q"), default=0.5, constraint=UNIT_INTERVAL, tuned_by_default=True
    )

    def __check_init__(self):
        check_positive("predefined_time", self.predefined_time)
        check_exponent("q", self.q)

    def __call__(self, z: ArrayLike) -> Array:
        """``(1/(q Tc)) exp(|z|^q) |z|^(1-q) sign(z)``."""
        z = jnp.asarray(z)
        gain = 1 / (self.q * self.predefined_time)
        return gain * jnp.exp(abs_power(z, self.q)) * signed_power(z, 1 - self.q)

    def settling_time(self, z0: ArrayLike) -> Array:
        """``Tc (1 - exp(-|z0|^q))``."""
        w = abs_power(_float(z0), self.q)
        return -self.predefined_time * jnp.expm1(-w)

    def slope(self, z: ArrayLike) -> LawSlope:
        """``Phi' = c exp(r^q) [(1-q) r^(-q) + q]``, ``c = 1/(q Tc)``."""
        z = jnp.asarray(z)
        scale = jnp.exp(abs_power(z, self.q)) / (self.q * self.predefined_time)
        return LawSlope(scale * (1 - self.q), _broadcast(self.q, scale), scale * self.q)


class RationalLaw(AbstractPredefinedTimeLaw):
    """The rational law:

        Phi(r) = (1/(a q Tc)) (r^q + a)^2 r^(1-q),     T(z0) = Tc |z0|^q / (|z0|^q + a),

    ``a > 0``, ``0 < q < 1``. It grows only polynomially (like ``r^(1+q)``).

    Attributes:
        predefined_time: ``Tc > 0``.
        q: Exponent ``0 < q < 1``.
        a: Offset ``a > 0``: ``T(z0) = Tc/2`` at ``|z0|^q = a``.
    """

    predefined_time: Array = law_parameter(  # pyright: ignore[reportIncompatibleMethodOverride]
        converter=real_array("predefined_time"), default=0.5, fixed=PREDEFINED_TIMES
    )
    q: Array = law_parameter(
        converter=real_array("q"), default=0.5, constraint=UNIT_INTERVAL, tuned_by_default=True
    )
    a: Array = law_parameter(converter=real_array("a"), default=1.0)

    def __check_init__(self):
        check_positive("predefined_time", self.predefined_time)
        check_exponent("q", self.q)
        check_positive("a", self.a)

    def __call__(self, z: ArrayLike) -> Array:
        """``(1/(a q Tc)) (|z|^q + a)^2 |z|^(1-q) sign(z)``."""
        z = jnp.asarray(z)
        gain = 1 / (self.a * self.q * self.predefined_time)
        return gain * (abs_power(z, self.q) + self.a) ** 2 * signed_power(z, 1 - self.q)

    def settling_time(self, z0: ArrayLike) -> Array:
        """``Tc w / (w + a)``, ``w = |z0|^q`` (``Tc`` for ``w = inf``)."""
        w = abs_power(_float(z0), self.q)
        infinite = jnp.isinf(w)
        safe = jnp.where(infinite, jnp.ones_like(w), w)
        ratio = jnp.where(infinite, jnp.ones_like(w), safe / (safe + self.a))
        return self.predefined_time * ratio

    def slope(self, z: ArrayLike) -> LawSlope:
        """``Phi' = c [a^2 (1-q) r^(-q) + (1+q) r^q + 2a]``, ``c = 1/(a q Tc)``."""
        z = jnp.asarray(z)
        gain = 1 / (self.a * self.q * self.predefined_time)
        regular = gain * ((1 + self.q) * abs_power(z, self.q) + 2 * self.a)
        singular = gain * self.a**2 * (1 - self.q)
        return LawSlope(_broadcast(singular, regular), _broadcast(self.q, regular), regular)


class GammaLaw(AbstractPredefinedTimeLaw):
    """The incomplete-Gamma law:

        Phi(r) = (Gamma(a)/(q Tc)) exp(r^q) r^(1-a q),     T(z0) = Tc P(a, |z0|^q),

    ``P`` the regularised lower incomplete Gamma function; ``0 < a < 1``, ``0 < q < 1``. (The
    family holds for ``a q <= 1``; ``a >= 1`` makes ``Phi'``'s second term singular as well,
    and ``a = 1`` is `ExponentialLaw`.)

    Attributes:
        predefined_time: ``Tc > 0``.
        q: Exponent ``0 < q < 1``.
        a: Shape ``0 < a < 1`` of the Gamma function.
    """

    predefined_time: Array = law_parameter(  # pyright: ignore[reportIncompatibleMethodOverride]
        converter=real_array("predefined_time"), default=0.5, fixed=PREDEFINED_TIMES
    )
    q: Array = law_parameter(
        converter=real_array("q"), default=0.5, constraint=UNIT_INTERVAL, tuned_by_default=True
    )
    a: Array = law_parameter(converter=real_array("a"), default=0.5, constraint=UNIT_INTERVAL)

    def __check_init__(self):
        check_positive("predefined_time", self.predefined_time)
        check_exponent("q", self.q)
        check_exponent("a", self.a)

    def _gain(self) -> Array:
        return jnp.exp(gammaln(self.a)) / (self.q * self.predefined_time)

    def __call__(self, z: ArrayLike) -> Array:
        """``(Gamma(a)/(q Tc)) exp(|z|^q) |z|^(1-aq) sign(z)``."""
        z = jnp.asarray(z)
        return self._gain() * jnp.exp(abs_power(z, self.q)) * signed_power(z, 1 - self.a * self.q)

    def settling_time(self, z0: ArrayLike) -> Array:
        """``Tc P(a, |z0|^q)``."""
        w = abs_power(_float(z0), self.q)
        return self.predefined_time * gammainc(jnp.asarray(self.a, w.dtype), w)

    def slope(self, z: ArrayLike) -> LawSlope:
        """``Phi' = c exp(r^q) [(1-aq) r^(-aq) + q r^(q(1-a))]``, ``c = Gamma(a)/(q Tc)``."""
        z = jnp.asarray(z)
        scale = self._gain() * jnp.exp(abs_power(z, self.q))
        regular = scale * self.q * abs_power(z, self.q * (1 - self.a))
        exponent = _broadcast(self.a * self.q, regular)
        return LawSlope(scale * (1 - self.a * self.q), exponent, regular)


def _weighted_beta(
    alpha: ArrayLike, beta: ArrayLike, p: ArrayLike, q: ArrayLike, k: ArrayLike
) -> tuple[Array, Array, Array]:
    """``(m_p, m_q, gamma)`` of the Aldana-Lopez class: ``integral_0^inf dr/(alpha r^p +
    beta r^q)^k = gamma``."""
    alpha, beta, p, q, k = (jnp.asarray(x) for x in (alpha, beta, p, q, k))
    m_p = (1 - k * p) / (q - p)
    m_q = (k * q - 1) / (q - p)
    log_gamma = (
        gammaln(m_p)
        + gammaln(m_q)
        - gammaln(k)
        - k * jnp.log(alpha)
        - jnp.log(q - p)
        + m_p * (jnp.log(alpha) - jnp.log(beta))
    )
    return m_p, m_q, jnp.exp(log_gamma)


def _weighted_settling_fraction(
    z0: Array, alpha: Array, beta: Array, p: Array, q: Array, m_p: Array, m_q: Array
) -> Array:
    """``I_x(m_p, m_q)``, ``x = beta w / (alpha + beta w)``, ``w = |z0|^(q-p)``.

    Through the complement ``1 - I_(1-x)(m_q, m_p)`` where ``x > 1/2``, so that it tends to 1
    without cancellation; and where ``x`` is below ``1e-20`` (it underflows to 0 long before
    the settling time does), by its leading term ``x^(m_p) / (m_p B(m_p, m_q))``, taken in
    logarithms (the next term is ``x`` times smaller).
    """
    m_p, m_q = jnp.asarray(m_p, z0.dtype), jnp.asarray(m_q, z0.dtype)
    log_ratio = jnp.log(beta / alpha) + (q - p) * jnp.log(
        jnp.where(z0 == 0, jnp.ones_like(z0), jnp.abs(z0))
    )
    tiny = (log_ratio < math.log(1e-20)) | (z0 == 0)
    log_beta = gammaln(m_p) + gammaln(m_q) - gammaln(m_p + m_q)
    leading = jnp.exp(m_p * jnp.where(tiny, log_ratio, 0.0) - jnp.log(m_p) - log_beta)
    leading = jnp.where(z0 == 0, jnp.zeros_like(leading), leading)
    ratio = jnp.exp(jnp.where(tiny, 0.0, log_ratio))
    small = ratio <= 1
    safe_small = jnp.where(small, ratio, jnp.zeros_like(ratio))
    safe_large = jnp.where(small, jnp.ones_like(ratio), ratio)
    x = safe_small / (1 + safe_small)
    complement = 1 / (1 + safe_large)  # 0 for ratio = inf
    direct = jnp.where(small, betainc(m_p, m_q, x), 1 - betainc(m_q, m_p, complement))
    return jnp.where(tiny, leading, direct)


class AldanaLopezLaw(AbstractPredefinedTimeLaw):
    """The class of Aldana-Lopez et al. (2019):

        Phi(r) = (gamma/Tc) (alpha r^p + beta r^q)^k,            k p < 1 < k q,
        gamma  = Gamma(m_p) Gamma(m_q) / (alpha^k Gamma(k) (q-p)) (alpha/beta)^(m_p),
        m_p = (1 - k p)/(q - p),   m_q = (k q - 1)/(q - p),
        T(z0) = Tc I_x(m_p, m_q),  x = beta |z0|^(q-p) / (alpha + beta |z0|^(q-p)),

    ``I`` the regularised incomplete Beta function. ``k = 1`` is Polyakov's fixed-time
    function scaled to the predefined time (`FixedTimeLaw`). Admissible: ``alpha, beta, k >
    0``, ``0 < p < q``, ``k p < 1 < k q``, and ``k p - 1 + q - p > 0`` (so that the second
    term of ``Phi'`` is regular at 0; always so for ``k <= 1``).

    Attributes:
        predefined_time: ``Tc > 0``.
        alpha: Coefficient ``> 0`` of the low power.
        beta: Coefficient ``> 0`` of the high power.
        p: Low exponent, ``k p < 1``.
        q: High exponent, ``k q > 1``.
        k: The outer exponent.
    """

    predefined_time: Array = law_parameter(  # pyright: ignore[reportIncompatibleMethodOverride]
        converter=real_array("predefined_time"), default=0.5, fixed=PREDEFINED_TIMES
    )
    alpha: Array = law_parameter(converter=real_array("alpha"), default=1.0, tuned_by_default=True)
    beta: Array = law_parameter(converter=real_array("beta"), default=1.0, tuned_by_default=True)
    p: Array = law_parameter(converter=real_array("p"), default=0.5, constraint=UNIT_INTERVAL)
    q: Array = law_parameter(converter=real_array("q"), default=1.5, constraint=ABOVE_ONE)
    k: Array = law_parameter(converter=real_array("k"), default=1.0)

    def __check_init__(self):
        check_positive("predefined_time", self.predefined_time)
        check_positive("alpha", self.alpha)
        check_positive("beta", self.beta)
        check_positive("k", self.k)
        check_positive("p", self.p)
        check_interval("k p", self.k * self.p, lower=0.0, upper=1.0)
        check_interval("k q", self.k * self.q, lower=1.0)
        check_interval("k p - 1 + q - p", self.k * self.p - 1 + self.q - self.p, lower=0.0)

    def gamma(self) -> Array:
        """``gamma = integral_0^inf dr / (alpha r^p + beta r^q)^k``."""
        return _weighted_beta(self.alpha, self.beta, self.p, self.q, self.k)[2]

    def __call__(self, z: ArrayLike) -> Array:
        """``(gamma/Tc) (alpha |z|^p + beta |z|^q)^k sign(z)``."""
        z = jnp.asarray(z)
        inner = self.alpha * abs_power(z, self.p) + self.beta * abs_power(z, self.q)
        return self.gamma() / self.predefined_time * jnp.sign(z) * abs_power(inner, self.k)

    def settling_time(self, z0: ArrayLike) -> Array:
        """``Tc I_x(m_p, m_q)``. Not differentiable in ``p``, ``q``, ``k`` (JAX's ``betainc``
        has no gradient in its shape parameters); the law itself is."""
        m_p, m_q, _ = _weighted_beta(self.alpha, self.beta, self.p, self.q, self.k)
        fraction = _weighted_settling_fraction(
            _float(z0), self.alpha, self.beta, self.p, self.q, m_p, m_q
        )
        return self.predefined_time * fraction

    def slope(self, z: ArrayLike) -> LawSlope:
        """``Phi' = G k (alpha + beta r^(q-p))^(k-1) r^(kp-1) (alpha p + beta q r^(q-p))``,
        ``G = gamma/Tc``: singular exponent ``1 - kp``."""
        z = jnp.asarray(z)
        scale = self.gamma() / self.predefined_time * self.k
        # alpha + beta r^(q-p) >= alpha > 0: its power k - 1 is safe for either sign of k - 1.
        base = self.alpha + self.beta * abs_power(z, self.q - self.p)
        weight = scale * jnp.exp((self.k - 1) * jnp.log(base))
        regular_power = abs_power(z, self.k * self.p - 1 + self.q - self.p)
        regular = weight * self.beta * self.q * regular_power
        exponent = _broadcast(1 - self.k * self.p, regular)
        return LawSlope(weight * self.alpha * self.p, exponent, regular)


class FixedTimeLaw(AbstractPredefinedTimeLaw):
    """Polyakov's fixed-time function ``Phi(r) = alpha r^p + beta r^q``, ``0 < p < 1 < q``.

    Its settling time is bounded for every ``z0``; the least upper bound
    (`predefined_time`) is ``Gamma(m_p) Gamma(m_q) / (alpha (q-p)) (alpha/beta)^(m_p)``,
    ``m_p = (1-p)/(q-p)``, ``m_q = (q-1)/(q-p)`` (`AldanaLopezLaw` with ``k = 1``), while the
    bound usually quoted, `classical_bound` ``1/(alpha (1-p)) + 1/(beta (q-1))``, is
    conservative: 4 against pi at ``alpha = beta = 1``, ``p = 1/2``, ``q = 3/2``.
    """

    alpha: Array = law_parameter(converter=real_array("alpha"), default=1.0, tuned_by_default=True)
    beta: Array = law_parameter(converter=real_array("beta"), default=1.0, tuned_by_default=True)
    p: Array = law_parameter(converter=real_array("p"), default=0.5, constraint=UNIT_INTERVAL)
    q: Array = law_parameter(converter=real_array("q"), default=1.5, constraint=ABOVE_ONE)

    def __check_init__(self):
        check_positive("alpha", self.alpha)
        check_positive("beta", self.beta)
        check_exponent("p", self.p)
        check_interval("q", self.q, lower=1.0)

    @property
    def predefined_time(self) -> Array:
        """The least upper bound of the settling time."""
        return _weighted_beta(self.alpha, self.beta, self.p, self.q, 1.0)[2]

    @property
    def classical_bound(self) -> Array:
        """``1/(alpha (1-p)) + 1/(beta (q-1))``, the bound usually quoted (conservative)."""
        return 1 / (self.alpha * (1 - self.p)) + 1 / (self.beta * (self.q - 1))

    def __call__(self, z: ArrayLike) -> Array:
        """``alpha |z|^p sign(z) + beta |z|^q sign(z)``."""
        return self.alpha * signed_power(z, self.p) + self.beta * signed_power(z, self.q)

    def settling_time(self, z0: ArrayLike) -> Array:
        """``Tbar I_x(m_p, m_q)``, ``Tbar`` the least upper bound."""
        m_p, m_q, bound = _weighted_beta(self.alpha, self.beta, self.p, self.q, 1.0)
        fraction = _weighted_settling_fraction(
            _float(z0), self.alpha, self.beta, self.p, self.q, m_p, m_q
        )
        return bound * fraction

    def slope(self, z: ArrayLike) -> LawSlope:
        """``alpha p r^(p-1) + beta q r^(q-1)``: singular exponent ``1 - p``."""
        z = jnp.asarray(z)
        regular = self.beta * self.q * abs_power(z, self.q - 1)
        singular = _broadcast(self.alpha * self.p, regular)
        return LawSlope(singular, _broadcast(1 - self.p, regular), regular)


#: The laws by command-line name (``--surface-law NAME:key=value,...``), the names of
#: ``LAW_NAMES``.
LAWS: dict[str, type[AbstractPredefinedTimeLaw]] = {
    "arctan": ArctanLaw,
    "exponential": ExponentialLaw,
    "rational": RationalLaw,
    "gamma": GammaLaw,
    "aldana_lopez": AldanaLopezLaw,
}


def parse_law(spec: str, option: str = "law") -> AbstractPredefinedTimeLaw:
    """Read ``NAME`` or ``NAME:key=value,...`` (the ``--disturbance`` style) into a law, e.g.
    ``"exponential:q=0.5,predefined_time=0.4"`` -> ``ExponentialLaw(predefined_time=0.4,
    q=0.5)``. NAME is a key of `LAWS`, the keys are the fields of its class.

    Raises:
        ValueError: Naming ``option`` and ``spec``, for an unknown name or key, a value that
            is not a number, or one outside the law's admissible range.
    """
    if not isinstance(spec, str):
        raise ValueError(
            f"{option} = {spec!r} is not allowed: it must be a string such as {_EXAMPLE!r}"
        )
    try:
        name, values = parse_term(spec.strip())
    except ValueError as error:
        raise ValueError(f"{option} = {spec!r} is not allowed: {error}") from None
    if name not in LAWS:
        raise ValueError(
            f"{option} = {spec!r} is not allowed: the law {name!r} is not one of "
            f"{sorted(LAWS)} (e.g. {_EXAMPLE!r})"
        )
    cls: Any = LAWS[name]
    fields = [field.name for field in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(
            f"{option} = {spec!r} is not allowed: {', '.join(unknown)} is not a parameter of "
            f"the {name} law; its parameters are {fields}"
        )
    try:
        return cls(**values)
    except ValueError as error:
        raise ValueError(f"{option} = {spec!r} is not allowed: {error}") from None


_EXAMPLE = "exponential:q=0.5,predefined_time=0.5"
