"""Approximators ``fhat(delta)`` of the unknown drift ``f``: the ENN (12)-(18) and alternatives.

Every approximator is an equinox module whose inexact-array leaves are its adaptable
parameters; the adaptive laws (34)-(37) are obtained from ``jax.grad`` of ``fhat`` with respect
to them (`GradientAdaptation`), so any module here, or a user's, plugs in the same way.
"""

import abc
import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .._core._custom_types import BoxCorner, Scalar
from .._core._validation import check_finite, check_instance, check_integer, check_positive
from ._plant import AbstractPlant


class AbstractApproximator(eqx.Module):
    """``fhat(delta)``: a scalar estimate of ``f`` from the network input ``delta``."""

    @abc.abstractmethod
    def __call__(self, delta: Float[Array, " n"]) -> Scalar:
        """Return ``fhat(delta)``."""


def _grid(lower: BoxCorner, upper: BoxCorner, nodes_per_dim: int) -> tuple[np.ndarray, float]:
    check_finite("lower", lower)
    check_finite("upper", upper)
    check_integer("nodes_per_dim", nodes_per_dim, lower=1)
    lower_arr, upper_arr = np.atleast_1d(lower).astype(float), np.atleast_1d(upper).astype(float)
    if lower_arr.shape != upper_arr.shape or np.any(upper_arr <= lower_arr):
        raise ValueError(
            f"lower = {lower_arr} and upper = {upper_arr} are not allowed: they must have the "
            "same length and upper > lower elementwise"
        )
    axes = [np.linspace(lo, hi, nodes_per_dim) for lo, hi in zip(lower_arr, upper_arr, strict=True)]
    centres = np.array(list(itertools.product(*axes)))
    spacing = float(np.min((upper_arr - lower_arr) / max(nodes_per_dim - 1, 1)))
    return centres, spacing


def gaussian_basis(
    delta: Float[Array, " n"], centres: Float[Array, "j n"], widths: Float[Array, " j"]
) -> Float[Array, " j"]:
    """The hypothalamus layer (12): ``g_i = exp(-||delta - gamma_i||^2 / b_i^2)``.

    Raises ``ValueError`` unless ``delta`` has one entry per coordinate of the centres.
    """
    if jnp.shape(delta) != centres.shape[-1:]:
        raise ValueError(
            f"the network input delta has shape {jnp.shape(delta)}, but the centres have shape "
            f"{centres.shape}: the box of the grid (lower, upper) must have one dimension per "
            "entry of the input (two: the plant state, or (e, e'))"
        )
    # The sum over the (short) input axis is written out: XLA on CPU sends a jnp.sum fused
    # with exp to a slow library reduction (docs/benchmarks.md); the arithmetic is the same.
    squared_distance = sum(jnp.square(delta[i] - centres[:, i]) for i in range(centres.shape[-1]))
    return jnp.exp(-squared_distance / jnp.square(widths))


class EmotionalNN(AbstractApproximator):
    """The emotional neural network (12)-(18).

    g = hypothalamus(delta)            (12)  Gaussian RBFs, centres gamma_i, widths b_i
    Ea = V^T g, Eo = W^T g             (13)-(14)  amygdala and orbitofrontal outputs
    fhat = Ea - Eo = (V - W)^T g       (15), (18)
    """

    amygdala_weights: Float[Array, " j"]
    orbitofrontal_weights: Float[Array, " j"]
    centres: Float[Array, "j n"]
    widths: Float[Array, " j"]

    def __check_init__(self):
        j = self.amygdala_weights.shape[0]
        if self.orbitofrontal_weights.shape != (j,) or self.widths.shape != (j,):
            raise ValueError(
                f"EmotionalNN shapes disagree: amygdala_weights {self.amygdala_weights.shape}, "
                f"orbitofrontal_weights {self.orbitofrontal_weights.shape}, widths "
                f"{self.widths.shape}; all must be ({j},)"
            )
        if self.centres.ndim != 2 or self.centres.shape[0] != j:
            raise ValueError(f"centres has shape {self.centres.shape}; expected ({j}, n)")
        check_positive("widths", self.widths)

    @classmethod
    def grid(
        cls,
        lower: BoxCorner,
        upper: BoxCorner,
        nodes_per_dim: int,
        *,
        width: float | None = None,
        initial_weight: float = 0.0,
    ) -> "EmotionalNN":
        """An ENN with centres on a regular grid over the box ``[lower, upper]``.

        The ``nodes_per_dim ** n`` centres ``gamma_i`` of (12) are the points of the grid
        (``n`` the length of the corners, the size of the network input ``delta``), all with
        the same width ``b_i``.

        Args:
            lower: The lower corner of the box, finite.
            upper: The upper corner, finite, ``upper > lower`` elementwise.
            nodes_per_dim: Nodes along each axis, an int ``>= 1``.
            width: The width ``b`` of every node. ``None``: the smallest grid spacing, so
                neighbouring nodes overlap at ``exp(-1)`` along the most finely spaced axis
                (and less along the others).
            initial_weight: The initial amygdala weights ``V`` (finite; a scalar or one value
                per node). The orbitofrontal weights ``W`` start at zero.

        Returns:
            The [EmotionalNN][ptsmc_jax.EmotionalNN], to be adapted by
                [enn_adaptation][ptsmc_jax.enn_adaptation] inside a
                [ClosedLoop][ptsmc_jax.ClosedLoop].

        Raises:
            ValueError: For corners of different lengths, ``upper <= lower`` somewhere, or a
                value not allowed (named in the message).
        """
        check_finite("initial_weight", initial_weight)
        centres, spacing = _grid(lower, upper, nodes_per_dim)
        width = spacing if width is None else width
        check_positive("width", width)
        j = centres.shape[0]
        weights = jnp.full((j,), initial_weight, dtype=float)
        return cls(
            amygdala_weights=weights,
            orbitofrontal_weights=jnp.zeros((j,), dtype=float),
            centres=jnp.asarray(centres, dtype=float),
            widths=jnp.full((j,), width, dtype=float),
        )

    def hypothalamus(self, delta: Float[Array, " n"]) -> Float[Array, " j"]:
        """The RBF layer ``g`` (12)."""
        return gaussian_basis(delta, self.centres, self.widths)

    def __call__(self, delta: Float[Array, " n"]) -> Scalar:
        """``fhat = (V - W)^T g`` (15), (18)."""
        return (self.amygdala_weights - self.orbitofrontal_weights) @ self.hypothalamus(delta)


class RBFNetwork(AbstractApproximator):
    """A plain Gaussian RBF network ``fhat = w^T g(delta)``, for comparison with the ENN."""

    weights: Float[Array, " j"]
    centres: Float[Array, "j n"]
    widths: Float[Array, " j"]

    def __check_init__(self):
        check_positive("widths", self.widths)

    @classmethod
    def grid(
        cls, lower: BoxCorner, upper: BoxCorner, nodes_per_dim: int, *, width: float | None = None
    ) -> "RBFNetwork":
        """An RBF network with centres on a grid over ``[lower, upper]`` and zero weights."""
        centres, spacing = _grid(lower, upper, nodes_per_dim)
        width = spacing if width is None else width
        check_positive("width", width)
        j = centres.shape[0]
        return cls(
            weights=jnp.zeros((j,), dtype=float),
            centres=jnp.asarray(centres, dtype=float),
            widths=jnp.full((j,), width, dtype=float),
        )

    def __call__(self, delta: Float[Array, " n"]) -> Scalar:
        """``fhat = w^T g`` with ``g`` as in (12)."""
        return self.weights @ gaussian_basis(delta, self.centres, self.widths)


class MLPApproximator(AbstractApproximator):
    """A small multilayer perceptron ``fhat = mlp(delta)`` (any ``eqx.nn.MLP``)."""

    mlp: eqx.nn.MLP

    @classmethod
    def create(
        cls, *, in_size: int = 2, width: int = 16, depth: int = 2, key: PRNGKeyArray
    ) -> "MLPApproximator":
        """An MLP with a zero last layer, so ``fhat = 0`` at the start like the RBF networks."""
        check_integer("in_size", in_size, lower=1)
        check_integer("width", width, lower=1)
        check_integer("depth", depth, lower=0)
        check_instance("key", key, jax.Array, hint="a PRNG key, e.g. jax.random.key(0)")
        mlp = eqx.nn.MLP(in_size, "scalar", width, depth, activation=jax.nn.tanh, key=key)
        last = mlp.layers[-1]
        mlp = eqx.tree_at(
            lambda m: (m.layers[-1].weight, m.layers[-1].bias),
            mlp,
            (jnp.zeros_like(last.weight), jnp.zeros_like(last.bias)),  # pyright: ignore
        )
        return cls(mlp=mlp)

    def __call__(self, delta: Float[Array, " n"]) -> Scalar:
        """``fhat = mlp(delta)``."""
        return self.mlp(delta)


class ExactModel(AbstractApproximator):
    """``fhat = f``: the model-based controller (needs the network input to be the state)."""

    plant: AbstractPlant

    def __check_init__(self):
        check_instance("plant", self.plant, AbstractPlant, hint="e.g. SingleJointArm()")

    def __call__(self, delta: Float[Array, " n"]) -> Scalar:
        """``fhat(x) = f(x)`` of the plant."""
        return self.plant.drift(delta)


class ZeroApproximator(AbstractApproximator):
    """``fhat = 0``: a purely robust controller; ``K`` must then bound ``|f| + |psi|``."""

    def __call__(self, delta: Float[Array, " n"]) -> Scalar:
        """Return 0."""
        return jnp.zeros((), dtype=jnp.asarray(delta).dtype)
