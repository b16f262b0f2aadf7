"""Adaptive laws (34)-(37), obtained generically from the gradient of ``fhat``."""

import functools
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, PyTree

from .._core._validation import check_bool, check_nonnegative
from ._approximator import AbstractApproximator, EmotionalNN
from ._constraints import Declarations, ParameterInfo

Gate = Literal["s", "positive_part", "negated"]
_GATES = ("s", "positive_part", "negated")

#: The ENN's learning rates lambda1..lambda4 of (34)-(37), by approximator field.
ENN_RATES = {
    "amygdala_weights": "lambda1",
    "orbitofrontal_weights": "lambda2",
    "centres": "lambda3",
    "widths": "lambda4",
}


def _gate(kind: str, s: Array) -> Array:
    if kind == "s":
        return s
    if kind == "positive_part":
        return jnp.maximum(s, 0.0)
    return -s


class GradientAdaptation(eqx.Module):
    """``theta' = lambda_theta * gate(s) * dfhat/dtheta`` for each named parameter field.

    With ``fhat = (V - W)^T g(delta; gamma, b)`` this is exactly

        V'     = lambda1 max(s, 0) g                                   (34)
        W'     = lambda2 s (-g) = -lambda2 g s                         (35), consistent sign
        gamma' = lambda3 s Dg_gamma^T (V - W)                          (36), (20)
        b'     = lambda4 s Dg_b^T (V - W)                              (37), (21)

    (`EmotionalNN` gates: ``positive_part`` for V, ``s`` for the rest). The gradient is a
    reverse-mode product with the scalar ``fhat``, so the block-diagonal ``Dg_gamma`` of (20)
    is never formed densely. ``rates`` maps field names of the approximator to ``lambda``
    (array leaves, tunable); fields not named are not adapted.

    Departure from the print: (35) prints ``W' = +lambda2 g s``. The Lyapunov step
    (33)->(38) cancels ``-s W~^T g`` only with ``W' = -lambda2 g s``; the printed sign is the
    ``negated`` gate (`EmotionalNN` adaptation with ``printed_ofc_sign=True``).
    """

    rates: dict[str, Array]
    gates: dict[str, str] = eqx.field(static=True)

    def __init__(self, rates: dict[str, ArrayLike], gates: dict[str, str] | None = None):
        gates = {} if gates is None else dict(gates)
        for name, rate in rates.items():
            check_nonnegative(f"rate of {name!r}", rate)
        for name, gate in gates.items():
            if gate not in _GATES:
                raise ValueError(f"gate of {name!r} = {gate!r} is not allowed: use one of {_GATES}")
            if name not in rates:
                raise ValueError(f"gate given for {name!r}, which has no rate")
        self.rates = {name: jnp.asarray(rate, dtype=float) for name, rate in rates.items()}
        self.gates = {name: gates.get(name, "s") for name in rates}

    def __check_init__(self):
        # Checks the rates again after `with_parameters` sets one, by its public name.
        for field, rate in self.rates.items():
            check_nonnegative(ENN_RATES.get(field, f"rate of {field!r}"), rate)

    def parameter_declarations(self) -> Declarations:
        """The rates of the ENN's fields, ``lambda1..lambda4`` of (34)-(37), as positive,
        tuned-by-default parameters; the rates of other fields are not parameters."""
        return {
            name: (lambda a, field=field: a.rates[field], ParameterInfo())
            for field, name in ENN_RATES.items()
            if field in self.rates
        }

    def check_fields(self, approximator: AbstractApproximator) -> None:
        """Raise ``ValueError`` if a rate names a field the approximator does not have."""
        fields = [f for f in approximator.__dataclass_fields__]
        for name in self.rates:
            if name not in fields:
                raise ValueError(
                    f"adaptation rate named {name!r} is not a parameter of "
                    f"{type(approximator).__name__}; its parameters are {fields}"
                )

    def __call__(self, approximator: AbstractApproximator, s: ArrayLike, delta: Array) -> PyTree:
        """The time derivative of the approximator's inexact-array leaves (``None`` elsewhere)."""
        return self.from_gradient(eqx.filter_grad(lambda a: a(delta))(approximator), s)

    def from_gradient(self, gradient: PyTree, s: ArrayLike) -> PyTree:
        """The same derivative from a precomputed ``dfhat/dtheta`` (as `ClosedLoop` does)."""
        s = jnp.asarray(s)
        derivative = jax.tree.map(jnp.zeros_like, gradient)
        names = list(self.rates)
        if not names:
            return derivative
        scales = [self.rates[name] * _gate(self.gates[name], s) for name in names]
        adapted = [
            jax.tree.map(functools.partial(jnp.multiply, scale), getattr(gradient, name))
            for name, scale in zip(names, scales, strict=True)
        ]
        return eqx.tree_at(
            lambda tree: [getattr(tree, name) for name in names], derivative, adapted
        )


def enn_adaptation(
    *,
    lambda1: ArrayLike = 5000.0,
    lambda2: ArrayLike = 5000.0,
    lambda3: ArrayLike = 0.1,
    lambda4: ArrayLike = 0.1,
    printed_ofc_sign: bool = False,
) -> GradientAdaptation:
    """The ENN's adaptive laws (34)-(37) with rates ``lambda1..lambda4``.

    ``printed_ofc_sign=True`` uses the printed ``W' = +lambda2 g s`` of (35) instead of the
    Lyapunov-consistent ``-lambda2 g s``. Defaults (docs/defaults.md): the weight rates are
    large because ``f`` of the arm is of order 100 (``m g0 l / I = 100``) and must be learnt
    within a fraction of ``T2``; centres and widths adapt slowly so the basis stays spread.
    """
    check_bool("printed_ofc_sign", printed_ofc_sign)
    for name, rate in (
        ("lambda1", lambda1),
        ("lambda2", lambda2),
        ("lambda3", lambda3),
        ("lambda4", lambda4),
    ):
        check_nonnegative(name, rate)
    fields = EmotionalNN.__dataclass_fields__
    assert all(name in fields for name in ENN_RATES)
    return GradientAdaptation(
        rates={
            "amygdala_weights": lambda1,
            "orbitofrontal_weights": lambda2,
            "centres": lambda3,
            "widths": lambda4,
        },
        gates={
            "amygdala_weights": "positive_part",
            "orbitofrontal_weights": "negated" if printed_ofc_sign else "s",
            "centres": "s",
            "widths": "s",
        },
    )


def rbf_adaptation(*, rate: ArrayLike = 5000.0) -> GradientAdaptation:
    """``w' = rate * s * g``: the classical RBF adaptive law, the same generic mechanism."""
    return GradientAdaptation(rates={"weights": rate})


def mlp_adaptation(*, rate: ArrayLike = 0.5) -> GradientAdaptation:
    """``theta' = rate * s * dfhat/dtheta`` for every weight of an `MLPApproximator`."""
    return GradientAdaptation(rates={"mlp": rate})
