"""Which leaves of a module are tunable parameters, and the set each must stay in.

A module declares a gain a parameter where it declares the field, with `parameter` (an
``eqx.field`` that carries a `ParameterInfo`), or, for leaves that field metadata cannot
annotate (the rates in `GradientAdaptation`'s dict), with a method
``parameter_declarations(self)``. `ptsmc_jax.declared_parameters` collects the declarations of
a closed loop; reading, setting, saving and tuning parameters all go through it, so a
controller written outside the package tunes like the built-in ones.

Constraints hold by reparametrisation (docs/tuning.md): a `Constraint` is a smooth bijection
from the real line onto a parameter's allowed open set, so the optimiser moves an
unconstrained vector and no step, however large, leaves the set.
"""

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from .._core._validation import check_instance

#: Log-gains are squashed smoothly into [-30, 30]: every float of ``u`` maps to a gain in
#: (1e-13, 1e13), so no step, however large, produces 0 or inf.
LOG_GAIN_BOUND = 30.0
#: Exponents in (0, 1) stay this far inside the interval, so that they stay strictly inside in
#: float32 too (``sigmoid`` rounds to exactly 1 for ``u > 17``).
INTERVAL_MARGIN = 1e-6


class Constraint(NamedTuple):
    """A smooth bijection from the real line onto a parameter's allowed open set.

    ``to_constrained(u)`` is what the loop sees; ``to_unconstrained(value)`` is its inverse,
    used once for the initial gains. ``allowed`` describes the set for error messages.
    """

    to_constrained: Callable[[Array], Array]
    to_unconstrained: Callable[[Array], Array]
    allowed: str


def _positive_forward(u):
    return jnp.exp(LOG_GAIN_BOUND * jnp.tanh(u / LOG_GAIN_BOUND))


def _positive_inverse(value):
    return LOG_GAIN_BOUND * jnp.arctanh(jnp.log(value) / LOG_GAIN_BOUND)


def _unit_forward(u):
    return INTERVAL_MARGIN + (1 - 2 * INTERVAL_MARGIN) * jax.nn.sigmoid(u)


def _unit_inverse(value):
    p = (value - INTERVAL_MARGIN) / (1 - 2 * INTERVAL_MARGIN)
    return jnp.log(p) - jnp.log1p(-p)


#: Positive gains: ``exp(30 tanh(u/30))``, in (1e-13, 1e13).
POSITIVE = Constraint(_positive_forward, _positive_inverse, "(1e-13, 1e13), log-parametrised")
#: Exponents in (0, 1) (``eta`` of Lemma 1): ``d + (1 - 2d) sigmoid(u)``, ``d = 1e-6``.
UNIT_INTERVAL = Constraint(_unit_forward, _unit_inverse, "(0, 1), logit-parametrised")
#: Exponents above 1 (``z2``, ``v2`` of (50)-(51)): ``1 + d + exp(30 tanh(u/30))``.
ABOVE_ONE = Constraint(
    lambda u: 1 + INTERVAL_MARGIN + _positive_forward(u),
    lambda value: _positive_inverse(value - 1 - INTERVAL_MARGIN),
    "(1, 1e13), log(value - 1)-parametrised",
)


def above(bound: float) -> Constraint:
    """Gains above ``bound``: ``b + exp(30 tanh(u/30))`` with ``b = bound (1 + 1e-6)``, for a
    gain that a stability condition keeps above ``bound`` (`TuneConfig.lower_bounds`; the
    switching gain above the disturbance bound, (39)-(40)).

    The relative margin keeps the value strictly above ``bound`` in float32 too, where
    ``bound + exp(-30)`` rounds to ``bound``.
    """
    floor = bound * (1 + INTERVAL_MARGIN)
    return Constraint(
        lambda u: floor + _positive_forward(u),
        lambda value: _positive_inverse(value - floor),
        f"({bound:.6g}, {bound:.6g} + 1e13), log(value - {bound:.6g})-parametrised",
    )


#: The reason `ParameterInfo.fixed` gives for ``T1`` and ``T2``.
PREDEFINED_TIMES = "T1 and T2 are the predefined times the user chooses (the bound T1 + T2 of (24))"


class ParameterInfo(NamedTuple):
    """What a module declares about one of its leaves as a named, tunable parameter.

    Attributes:
        constraint: The open set the parameter is tuned in, as a `Constraint`
            (`POSITIVE`, `UNIT_INTERVAL`, `ABOVE_ONE`, ...). Only `POSITIVE` gains take a
            lower bound (`TuneConfig.lower_bounds`).
        name: The public name (``"h"`` for ``saturation_bound``); ``None``: the field's
            name. Names must be unique within a closed loop.
        tuned_by_default: Whether `tune` tunes the parameter when no parameters are named.
        fixed: ``None``, or why the parameter can never be tuned (e.g. ``T1``, ``T2``: the
            predefined times of (24)); naming it raises ``ValueError`` with this reason, and
            it is not tuned by default whatever ``tuned_by_default`` says. It can still be set
            (`with_parameters`, ``--params``).
        switching_gain: Whether this is the switching gain that (39)-(40) keep above the
            bound on approximation error plus disturbance (``K`` of (25), ``D2`` of (51));
            `tune` keeps it above ``nominal_plant.disturbance_bound()`` by default. At most
            one per closed loop.
        rank: Where the parameter is listed: a closed loop's parameters are listed by rank,
            then in the order they are declared (fields in order, depth first, the controller
            before the adaptation). Leave it at 0; the predefined-time surface and reaching
            law use negative ranks to keep their listing ``T1, T2, eta1, eta2, ...``.
    """

    constraint: Constraint = POSITIVE
    name: str | None = None
    tuned_by_default: bool = True
    fixed: str | None = None
    switching_gain: bool = False
    rank: int = 0


#: What a module's optional ``parameter_declarations(self)`` method returns, for leaves that
#: field metadata cannot annotate: ``{local name: (accessor from the module to the leaf,
#: ParameterInfo)}``. The public name is ``ParameterInfo.name``, else the local name.
Declarations = dict[str, tuple[Callable[[Any], Array], ParameterInfo]]


if TYPE_CHECKING:
    # Type checkers see `eqx.field` itself, a field specifier of the Module dataclass
    # transform: so the ``__init__`` of a module takes what the field's converter takes
    # (ArrayLike), not the annotation (Array).
    from equinox import field as parameter
else:

    def parameter(
        *,
        constraint: Constraint = POSITIVE,
        name: str | None = None,
        tuned_by_default: bool = True,
        fixed: str | None = None,
        switching_gain: bool = False,
        rank: int = 0,
        **field_kwargs: Any,
    ) -> Any:
        """An ``eqx.field`` that declares its (array) leaf a named, tunable parameter.

        The keywords of `ParameterInfo` say how it is tuned; every other keyword (``converter``,
        ``default``, ``default_factory``, ...) goes to ``eqx.field``, e.g.

            K: Array = parameter(converter=jnp.asarray, default=30.0, switching_gain=True)

        The module's ``__check_init__`` checks the value's range: `with_parameters` runs it again
        after setting a value.

        Raises:
            ValueError: For ``static=True`` (a parameter is an array leaf).
        """
        check_instance("constraint", constraint, Constraint, hint="e.g. POSITIVE or UNIT_INTERVAL")
        if field_kwargs.get("static", False):
            raise ValueError(
                "static = True is not allowed for a parameter: it must be an array leaf"
            )
        info = ParameterInfo(
            constraint=constraint,
            name=name,
            tuned_by_default=tuned_by_default,
            fixed=fixed,
            switching_gain=switching_gain,
            rank=rank,
        )
        metadata = dict(field_kwargs.pop("metadata", {}))
        metadata["parameter"] = info
        return eqx.field(metadata=metadata, **field_kwargs)
