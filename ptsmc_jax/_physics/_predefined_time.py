"""The predefined-time law of Lemma 1, one function used by every surface and reaching law."""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._core._validation import check_exponent, check_positive, real_array
from ._functions import abs_power, signed_power


def _check(T, eta, alpha, beta) -> None:
    check_positive("T", T)
    check_exponent("eta", eta)
    check_positive("alpha", alpha)
    check_positive("beta", beta)


def predefined_time_gain(
    *, T: ArrayLike, eta: ArrayLike, alpha: ArrayLike, beta: ArrayLike
) -> Array:
    """``k = pi / (eta T sqrt(alpha beta))``, the gain of Lemma 1 (2)."""
    _check(T, eta, alpha, beta)
    return jnp.asarray(jnp.pi / (eta * T * jnp.sqrt(alpha * beta)))


def predefined_time_law(
    z: ArrayLike, *, T: ArrayLike, eta: ArrayLike, alpha: ArrayLike, beta: ArrayLike
) -> Array:
    """The predefined-time law ``phi(z)`` of Lemma 1, as used in (7), (25) and (44).

        phi(z) = k [alpha (1/2)^(1-eta/2) |z|^(1-eta) + beta (1/2)^(1+eta/2) |z|^(1+eta)] sign(z)

    with ``k = pi / (eta T sqrt(alpha beta))``. ``z' = -phi(z)`` reaches 0 from any ``z0``
    before ``T`` (see `predefined_time_settling_time`). Departure from the print: (7) prints
    both coefficients as ``alpha^(1/2) beta^(1/2)``; (44) and the lemma give
    ``alpha^(1/2) beta^(-1/2)`` and ``alpha^(-1/2) beta^(1/2)``, which is what ``k alpha`` and
    ``k beta`` are here (the two coincide for ``alpha = beta``). Broadcasts over all arguments;
    finite in value and gradient (including in ``eta``) at ``z = 0``.
    """
    _check(T, eta, alpha, beta)
    k = predefined_time_gain(T=T, eta=eta, alpha=alpha, beta=beta)
    low = alpha * 0.5 ** (1 - eta / 2) * signed_power(z, 1 - eta)
    high = beta * 0.5 ** (1 + eta / 2) * signed_power(z, 1 + eta)
    return k * (low + high)


def predefined_time_law_slope(
    z: ArrayLike, *, T: ArrayLike, eta: ArrayLike, alpha: ArrayLike, beta: ArrayLike
) -> tuple[Array, Array]:
    """The two parts of ``phi'(z) = singular + regular`` (8), without the factor ``z'``.

        singular(z) = k alpha (1/2)^(1-eta/2) (1-eta) |z|^(-eta)     (unbounded at z = 0)
        regular(z)  = k beta  (1/2)^(1+eta/2) (1+eta) |z|^(eta)

    Returns ``(singular_coefficient, regular)``, where the singular part is returned as its
    coefficient ``k alpha (1/2)^(1-eta/2) (1-eta)``: the caller multiplies by ``z'`` and
    ``|z|^(-eta)`` inside the saturation (10) so the product never overflows
    (`saturated_singular_product`).
    """
    _check(T, eta, alpha, beta)
    k = predefined_time_gain(T=T, eta=eta, alpha=alpha, beta=beta)
    singular_coefficient = k * alpha * 0.5 ** (1 - eta / 2) * (1 - eta)
    regular = k * beta * 0.5 ** (1 + eta / 2) * (1 + eta) * abs_power(z, eta)
    return jnp.broadcast_to(singular_coefficient, jnp.shape(regular)), regular


def predefined_time_settling_time(
    z0: ArrayLike, *, T: ArrayLike, eta: ArrayLike, alpha: ArrayLike, beta: ArrayLike
) -> Array:
    """Exact time at which ``z' = -phi(z)`` (Lemma 1, (2) with Omega = 0) reaches 0 from ``z0``.

        t*(z0) = (2T/pi) arctan( sqrt(beta/alpha) (z0^2/2)^(eta/2) )  <  T

    Derivation: ``V = z^2/2`` gives ``V' = -k (alpha V^(1-eta/2) + beta V^(1+eta/2))``; with
    ``w = V^(eta/2)``, ``w' = -(eta k / 2)(alpha + beta w^2)``, which integrates to the arctan.
    The supremum over all ``z0`` is ``T`` itself, the predefined time.

    ``(z0^2/2)^(eta/2)`` is evaluated as ``2^(-eta/2) |z0|^eta``, never forming ``z0^2``, which
    would underflow to 0 for ``|z0| < 1e-154`` (float64) or ``1e-19`` (float32) and overflow to
    ``inf`` (giving exactly ``T``) for ``|z0| > 1e19`` in float32. With Python numbers as
    parameters the result has the dtype of ``z0`` (integers: the default float).
    """
    _check(T, eta, alpha, beta)
    real_array("z0")(z0)  # only the check: z0 must be real numbers (inf gives T)
    z0 = jnp.asarray(z0)
    if not jnp.issubdtype(z0.dtype, jnp.floating):
        z0 = z0.astype(jnp.result_type(float))
    w0 = 2.0 ** (-jnp.asarray(eta) / 2) * abs_power(z0, eta)
    ratio = jnp.sqrt(jnp.asarray(beta) / jnp.asarray(alpha))
    return jnp.asarray(2 * T / jnp.pi) * jnp.arctan(ratio * w0)


def predefined_time_flow(
    z: ArrayLike,
    step: ArrayLike,
    *,
    T: ArrayLike,
    eta: ArrayLike,
    alpha: ArrayLike,
    beta: ArrayLike,
) -> Array:
    """The exact map of ``z' = -phi(z)`` (Lemma 1) over a time ``step``: the law's own
    discretisation, equal to the continuous solution at every sample.

        w = 2^(-eta/2) |z|^eta,    theta = arctan( sqrt(beta/alpha) w )
        w_next = sqrt(alpha/beta) tan( max(theta - pi step / (2T), 0) )
        z_next = sign(z) (2^(eta/2) w_next)^(1/eta)

    The derivation of `predefined_time_settling_time` gives ``theta' = -pi / (2T)``: the
    angle falls linearly and the map is exact, whatever the step; ``z_next`` is exactly 0 from
    ``t*(z)`` on. Composing it ``n`` times gives the map over ``n step`` (to rounding).
    """
    _check(T, eta, alpha, beta)
    z, eta = jnp.asarray(z), jnp.asarray(eta)
    ratio = jnp.sqrt(jnp.asarray(beta) / jnp.asarray(alpha))
    angle = jnp.arctan(ratio * 2.0 ** (-eta / 2) * abs_power(z, eta))
    remaining = jnp.maximum(angle - jnp.pi * jnp.asarray(step) / (2 * jnp.asarray(T)), 0.0)
    w_next = jnp.tan(remaining) / ratio
    return jnp.sign(z) * abs_power(2.0 ** (eta / 2) * w_next, 1 / eta)
