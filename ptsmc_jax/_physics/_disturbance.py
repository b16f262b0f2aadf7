"""External disturbances ``psi(t, x)`` added to the acceleration of a plant of the class (5).

    x1' = x2,   x2' = f(x) + g(x) u + psi(x, t),   |psi| <= ell   (Assumption 1)

Amplitudes are in units of ``x2'`` (rad/s^2 for the arm), so they compare directly with the
switching gain ``K`` (the gain must exceed ``ell`` plus the approximation error, (39)-(40)).

Every disturbance is an equinox module whose gains are array leaves: a batch of scenarios is a
module built from arrays of values (one seed per scenario, say) and mapped with ``jax.vmap``,
and ``eqx.filter_grad`` differentiates with respect to the float leaves. The random members
draw everything from ``jax.random.key(seed)`` inside the call, so a signal is a pure function
of ``(seed, t)``: the same on every device, in every chunk and in every run.

``parse_disturbance`` reads the strings of ``ptsmc sweep --disturbance``, e.g.
``"friction+sine:amplitude=10,frequency=2"``.
"""

import abc
import dataclasses
import math
import re
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from .._core._validation import (
    _short_repr,
    check_finite,
    check_instance,
    check_integer,
    check_interval,
    check_nonnegative,
    check_positive,
    real_array,
    seed_array,
)


def _output_dtype(x: ArrayLike):
    """The dtype of the result: that of the state ``x`` (a float dtype; float if ``x`` is not)."""
    return jnp.result_type(jnp.asarray(x).dtype, float)


class AbstractDisturbance(eqx.Module):
    """An acceleration disturbance ``psi(t, x)`` of (5), bounded by ``bound()`` (Assumption 1).

    ``d(t, x)`` is a scalar with the dtype of the state ``x`` for a scalar time ``t``; the
    members that depend on ``t`` only also accept an array of times and return an array of its
    shape. ``d1 + d2`` is a `DisturbanceSum`.
    """

    @abc.abstractmethod
    def __call__(self, t: ArrayLike, x: ArrayLike) -> Array:
        """Return ``psi(t, x)``, the disturbance added to ``x2'`` at time ``t`` and state ``x``."""

    @abc.abstractmethod
    def bound(self) -> Array:
        """``ell`` of Assumption 1: ``|psi(t, x)| <= ell`` for all ``t`` and ``x``."""

    def __add__(self, other):
        """``psi1 + psi2``: a `DisturbanceSum` whose terms are those of both (nested sums are
        flattened: ``(a + b) + c`` has the three terms ``a, b, c``)."""
        if not isinstance(other, AbstractDisturbance):
            return NotImplemented
        left = self.terms if isinstance(self, DisturbanceSum) else (self,)
        right = other.terms if isinstance(other, DisturbanceSum) else (other,)
        return DisturbanceSum((*left, *right))


class NoDisturbance(AbstractDisturbance):
    """``psi = 0``, bound 0."""

    def __call__(self, t: ArrayLike, x: ArrayLike) -> Array:
        """Return ``psi = 0`` (an array of zeros of the shape of ``t``)."""
        return jnp.zeros(jnp.shape(t), dtype=_output_dtype(x))

    def bound(self) -> Array:
        """Return 0."""
        return jnp.asarray(0.0)


class SinusoidalDisturbance(AbstractDisturbance):
    """``psi(t) = amplitude sin(2 pi frequency t + phase)``, frequency in Hz.

    ``amplitude >= 0`` (a negative sign is a phase shift of pi), ``frequency >= 0``, ``phase``
    (rad) finite; bound ``amplitude``.
    """

    amplitude: Array = eqx.field(converter=real_array("amplitude"), default=1.0)
    frequency: Array = eqx.field(converter=real_array("frequency"), default=1.0)
    phase: Array = eqx.field(converter=real_array("phase"), default=0.0)

    def __check_init__(self):
        check_nonnegative("amplitude", self.amplitude)
        check_nonnegative("frequency", self.frequency)
        check_finite("phase", self.phase)

    def __call__(self, t: ArrayLike, x: ArrayLike) -> Array:
        """Return ``amplitude sin(2 pi frequency t + phase)``."""
        value = self.amplitude * jnp.sin(2 * jnp.pi * self.frequency * t + self.phase)
        return value.astype(_output_dtype(x))

    def bound(self) -> Array:
        """``|amplitude|``."""
        return jnp.abs(self.amplitude)


class StepDisturbance(AbstractDisturbance):
    """``psi(t) = amplitude`` for ``start <= t < start + duration``, else 0.

    A step for ``duration = inf`` (the default), a rectangular pulse otherwise. ``amplitude``
    and ``start`` are finite (``amplitude`` may be negative), ``duration`` lies in
    ``(0, inf]``; bound ``|amplitude|``.
    """

    amplitude: Array = eqx.field(converter=real_array("amplitude"), default=1.0)
    start: Array = eqx.field(converter=real_array("start"), default=0.0)
    duration: Array = eqx.field(converter=real_array("duration"), default=math.inf)

    def __check_init__(self):
        check_finite("amplitude", self.amplitude)
        check_finite("start", self.start)
        check_interval("duration", self.duration, lower=0.0, upper=math.inf, upper_open=False)

    def __call__(self, t: ArrayLike, x: ArrayLike) -> Array:
        """Return ``amplitude`` if ``start <= t < start + duration``, else 0."""
        on = (t >= self.start) & (t < self.start + self.duration)
        value = jnp.where(on, self.amplitude, jnp.zeros_like(self.amplitude))
        return value.astype(_output_dtype(x))

    def bound(self) -> Array:
        """``|amplitude|``."""
        return jnp.abs(self.amplitude)


class RandomPiecewiseConstant(AbstractDisturbance):
    """A random staircase: ``psi(t) = amplitude (2 U_k - 1)`` on ``[k hold, (k + 1) hold)``.

        k = floor(t / hold),   U_k ~ uniform [0, 1) from fold_in(key(seed), k)

    so each interval has its own value, a pure function of ``(seed, k)``. ``amplitude >= 0``,
    ``hold > 0`` (s), ``seed`` an integer in ``[0, 2^31 - 1]`` (an ``int32`` array leaf: a
    batch of scenarios built from an array of seeds is mapped with ``jax.vmap``); bound
    ``amplitude``. ``k`` is an ``int32``, so ``t / hold`` must stay below ``2^31``; for
    ``t < 0`` the negative ``k`` is folded in the same way.
    """

    amplitude: Array = eqx.field(converter=real_array("amplitude"), default=1.0)
    hold: Array = eqx.field(converter=real_array("hold"), default=0.01)
    seed: Array = eqx.field(converter=seed_array("seed"), default=0)

    def __check_init__(self):
        check_nonnegative("amplitude", self.amplitude)
        check_positive("hold", self.hold)

    def level(self, k: ArrayLike) -> Array:
        """``2 U_k - 1`` in ``[-1, 1)``, ``U_k`` uniform from ``fold_in(key(seed), k)``."""
        key = jax.random.key(self.seed)

        def one(k):
            u = jax.random.uniform(jax.random.fold_in(key, k), (), dtype=self.amplitude.dtype)
            return 2 * u - 1

        return jnp.vectorize(one)(jnp.asarray(k, dtype=jnp.int32))

    def __call__(self, t: ArrayLike, x: ArrayLike) -> Array:
        """Return ``amplitude (2 U_k - 1)`` with ``k = floor(t / hold)``."""
        k = jnp.floor(jnp.asarray(t) / self.hold).astype(jnp.int32)
        return (self.amplitude * self.level(k)).astype(_output_dtype(x))

    def bound(self) -> Array:
        """``|amplitude|``."""
        return jnp.abs(self.amplitude)


class BandLimitedNoise(AbstractDisturbance):
    """A random sum of ``components`` sinusoids below ``cutoff`` Hz:

        psi(t) = sum_i a_i sin(2 pi f_i t + phi_i),   a_i = amplitude w_i / sum_j w_j

    with ``f_i`` uniform in ``(0, cutoff]``, ``phi_i`` uniform in ``[0, 2 pi)`` and ``w_i``
    uniform in ``(0, 1]``, all drawn from ``key(seed)`` (`sinusoids`). Since
    ``sum_i |a_i| = amplitude``, the bound is ``amplitude`` by construction, and the spectrum
    has no line above ``cutoff``. ``amplitude >= 0``, ``cutoff > 0`` (Hz), ``seed`` an integer
    in ``[0, 2^31 - 1]`` (``int32`` array leaf, as in `RandomPiecewiseConstant`),
    ``components >= 1`` (static: it sets the shape of the draw).
    """

    amplitude: Array = eqx.field(converter=real_array("amplitude"), default=1.0)
    cutoff: Array = eqx.field(converter=real_array("cutoff"), default=10.0)
    seed: Array = eqx.field(converter=seed_array("seed"), default=0)
    components: int = eqx.field(static=True, default=16)

    def __check_init__(self):
        check_nonnegative("amplitude", self.amplitude)
        check_positive("cutoff", self.cutoff)
        check_integer("components", self.components, lower=1)

    def sinusoids(self) -> tuple[Array, Array, Array]:
        """The drawn ``(a_i, f_i, phi_i)``, each of shape ``(components,)``:

        ``f_i = cutoff (1 - U_i)``, ``phi_i = 2 pi V_i``, ``w_i = 1 - W_i``,
        ``a_i = amplitude w_i / sum_j w_j``, with ``U, V, W`` uniform in ``[0, 1)`` from the
        three keys ``split(key(seed), 3)``.
        """
        k_frequency, k_phase, k_weight = jax.random.split(jax.random.key(self.seed), 3)
        shape, dtype = (self.components,), self.amplitude.dtype
        frequencies = self.cutoff * (1 - jax.random.uniform(k_frequency, shape, dtype=dtype))
        phases = 2 * jnp.pi * jax.random.uniform(k_phase, shape, dtype=dtype)
        weights = 1 - jax.random.uniform(k_weight, shape, dtype=dtype)
        return self.amplitude * weights / jnp.sum(weights), frequencies, phases

    def __call__(self, t: ArrayLike, x: ArrayLike) -> Array:
        """Return ``sum_i a_i sin(2 pi f_i t + phi_i)``."""
        a, f, phi = self.sinusoids()
        t = jnp.asarray(t)[..., None]
        value = jnp.sum(a * jnp.sin(2 * jnp.pi * f * t + phi), axis=-1)
        return value.astype(_output_dtype(x))

    def bound(self) -> Array:
        """``|amplitude|`` (``= sum_i |a_i|``)."""
        return jnp.abs(self.amplitude)


class DisturbanceSum(AbstractDisturbance):
    """``psi = sum_i psi_i(t, x)`` over ``terms`` (at least one), bound ``sum_i ell_i``."""

    terms: tuple[AbstractDisturbance, ...]

    def __check_init__(self):
        check_instance("terms", self.terms, tuple, hint="e.g. (SinusoidalDisturbance(),)")
        if not self.terms:
            raise ValueError("terms = () is not allowed: a DisturbanceSum needs at least one term")
        for i, term in enumerate(self.terms):
            check_instance(
                f"terms[{i}]", term, AbstractDisturbance, hint="e.g. SinusoidalDisturbance()"
            )

    def __call__(self, t: ArrayLike, x: ArrayLike) -> Array:
        """Return ``sum_i psi_i(t, x)``."""
        total = self.terms[0](t, x)
        for term in self.terms[1:]:
            total = total + term(t, x)
        return total

    def bound(self) -> Array:
        """``sum_i ell_i``, the sum of the terms' bounds."""
        total = self.terms[0].bound()
        for term in self.terms[1:]:
            total = total + term.bound()
        return total


#: The disturbances of ``ptsmc sweep --disturbance``, by name.
DISTURBANCES: dict[str, type[AbstractDisturbance]] = {
    "sine": SinusoidalDisturbance,
    "step": StepDisturbance,
    "random": RandomPiecewiseConstant,
    "noise": BandLimitedNoise,
}

_FRICTION, _NONE = "friction", "none"

# A '+' separates terms, except the sign of an exponent (1e+3) or of a value (amplitude=+3).
_TERM_SEPARATOR = re.compile(r"(?<!=)(?<![0-9.][eE])\+")
_INTEGER = re.compile(r"[+-]?[0-9]+")


def _parse_number(text: str) -> int | float | None:
    """``int`` for an integer literal, ``float`` for another number, ``None`` otherwise."""
    if _INTEGER.fullmatch(text):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return None


def parse_term(term: str) -> tuple[str, dict[str, int | float]]:
    """Split ``NAME`` or ``NAME:key=value,...`` into the name and its parameters."""
    name, colon, rest = (part.strip() for part in term.partition(":"))
    if not name:
        raise ValueError(f"term {term!r} is not allowed: it has no name before ':'")
    if colon and not rest:
        raise ValueError(
            f"term {term!r} is not allowed: ':' must be followed by key=value parameters"
        )
    values: dict[str, int | float] = {}
    for item in rest.split(",") if colon else ():
        key, equals, text = (part.strip() for part in item.partition("="))
        if not key:
            raise ValueError(
                f"term {term!r} is not allowed: it has an empty parameter; write key=value, "
                "separated by commas"
            )
        if not equals or not text:
            raise ValueError(
                f"{key} is not allowed without a value in term {term!r}: write {key}=VALUE"
            )
        if key in values:
            raise ValueError(f"{key} is given twice in term {term!r}: give each parameter once")
        value = _parse_number(text)
        if value is None:
            raise ValueError(
                f"{key} = {text!r} is not allowed in term {term!r}: {key} must be a number"
            )
        values[key] = value
    return name, values


def parse_disturbance(spec: str) -> tuple[bool, AbstractDisturbance]:
    """Read a ``--disturbance`` string into ``(friction, disturbance)``.

    The string is ``+``-separated terms, each ``NAME`` or ``NAME:key=value,key=value``, where
    NAME is a key of `DISTURBANCES` and the keys are the field names of its class;
    ``friction`` turns the arm's own Stribeck friction on (the returned bool), and ``none``
    alone means neither friction nor a disturbance. One disturbance term gives that object,
    several a `DisturbanceSum`, none `NoDisturbance`. E.g.

        "friction"                                 -> (True, NoDisturbance())
        "none"                                     -> (False, NoDisturbance())
        "friction+sine:amplitude=10,frequency=2"   -> (True, SinusoidalDisturbance(10, 2))
        "sine:amplitude=3+step:amplitude=-1,start=0.5"
                                                   -> (False, DisturbanceSum((...)))

    Raises ``ValueError`` for an unknown term or parameter, a value that is not a number, a
    parameter given twice, an empty term, ``none`` with other terms, ``friction`` twice or
    with parameters, and a value the class refuses (its own message, after the term).
    """
    if not isinstance(spec, str):
        raise ValueError(
            f"spec = {_short_repr(spec)} is not allowed: spec must be a string such as "
            "'friction+sine:amplitude=10,frequency=2'"
        )
    terms = [term.strip() for term in _TERM_SEPARATOR.split(spec)]
    if any(not term for term in terms):
        raise ValueError(
            f"disturbance = {spec!r} is not allowed: it has an empty term; separate terms by "
            "single '+' signs, e.g. 'friction+sine:amplitude=10'"
        )
    allowed = sorted([_FRICTION, _NONE, *DISTURBANCES])
    friction = False
    disturbances: list[AbstractDisturbance] = []
    for term in terms:
        name, values = parse_term(term)
        if name in (_FRICTION, _NONE):
            if values or ":" in term:
                raise ValueError(f"term {term!r} is not allowed: {name} takes no parameters")
            if name == _NONE:
                if len(terms) > 1:
                    raise ValueError(
                        f"disturbance = {spec!r} is not allowed: 'none' cannot be combined "
                        "with other terms"
                    )
                continue
            if friction:
                raise ValueError(
                    f"disturbance = {spec!r} is not allowed: 'friction' is given twice"
                )
            friction = True
            continue
        if name not in DISTURBANCES:
            raise ValueError(
                f"term {name!r} is not allowed in disturbance = {spec!r}: use one of {allowed}"
            )
        cls = DISTURBANCES[name]
        parameters = [field.name for field in dataclasses.fields(cls)]
        for key in values:
            if key not in parameters:
                raise ValueError(
                    f"{key} is not a parameter of term {name!r}: its parameters are {parameters}"
                )
        try:
            disturbances.append(cls(**values))
        except ValueError as error:
            raise ValueError(f"term {term!r}: {error}") from None
    if not disturbances:
        return friction, NoDisturbance()
    if len(disturbances) == 1:
        return friction, disturbances[0]
    return friction, DisturbanceSum(tuple(disturbances))


def _plain(value) -> Any:
    """A JSON-friendly copy of a field value: arrays become numbers or nested lists."""
    if isinstance(value, jax.Array | np.ndarray | np.generic):
        return np.asarray(value).tolist()
    return value


def describe_disturbance(disturbance: AbstractDisturbance) -> dict:
    """The disturbance as JSON-friendly data (saved in meta.json).

    ``{"class": class name, field: value, ..., "bound": ell}``, arrays as numbers (or lists for
    a batch); a `DisturbanceSum` lists its terms' descriptions under ``"terms"``.
    """
    check_instance(
        "disturbance", disturbance, AbstractDisturbance, hint="e.g. SinusoidalDisturbance()"
    )
    description: dict[str, Any] = {"class": type(disturbance).__name__}
    for field in dataclasses.fields(disturbance):
        value = getattr(disturbance, field.name)
        if isinstance(disturbance, DisturbanceSum) and field.name == "terms":
            description["terms"] = [describe_disturbance(term) for term in value]
        else:
            description[field.name] = _plain(value)
    description["bound"] = _plain(disturbance.bound())
    return description
