"""Descent with an optax transformation: the gradient tuner of `tune` as a search method."""

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._core._validation import check_integer
from ._iterate import AbstractSearch


class DescentState(NamedTuple):
    u: Any  # the current point (a JAX array)
    opt: Any  # the optimiser's state
    step: int  # steps taken


@dataclasses.dataclass
class Descent(AbstractSearch):
    """``steps`` steps of ``optimizer`` (an optax transformation, default Adam at 0.05) down
    the loss, the negated badness, from ``initial`` (default the unit cube's centre): a batch
    is the current point alone, and ``tell`` applies the update of its gradient.

    ``optax.apply_if_finite`` wraps the transformation, so a step whose gradient is not
    finite (a diverged rollout) leaves the point and the optimiser's moments as they are.
    ``epsilon`` (an optax schedule of the step) is passed to ``evaluate`` with the step
    (`hints`: the smooth surrogate's width of `tune`). ``unit_cube=True`` projects every
    point onto ``[0, 1]^d`` (a worst-case search); `tune` moves the unconstrained
    parameters, which need no projection.
    """

    steps: int = 100
    optimizer: optax.GradientTransformation | None = None
    initial: Any = None
    epsilon: optax.Schedule | None = None
    unit_cube: bool = False
    needs_gradient: bool = True
    name: str = "descent"

    def __post_init__(self):
        check_integer("steps", self.steps, lower=0)

    def transformation(self) -> optax.GradientTransformation:
        """The optimiser behind the finite-value guard."""
        optimizer = optax.adam(0.05) if self.optimizer is None else self.optimizer
        return optax.apply_if_finite(optimizer, max_consecutive_errors=2**31 - 1)

    def init(self, seed: int, dims: int) -> DescentState:
        """The initial point and the optimiser's state."""
        u = jnp.full((dims,), 0.5) if self.initial is None else jnp.asarray(self.initial)
        # optax's bias corrections mix int32 counts with floats: they need standard promotion,
        # whatever the caller chose (jax_numpy_dtype_promotion="strict" is a valid choice).
        with jax.numpy_dtype_promotion("standard"):
            return DescentState(u, self.transformation().init(u), 0)

    def ask(self, state: DescentState, generation: int) -> tuple[np.ndarray, DescentState]:
        """The current point, as a batch of one."""
        return np.asarray(state.u)[None, :], state

    def hints(self, state: DescentState, generation: int) -> dict[str, Any]:
        """The step and, with a schedule, its ``epsilon``."""
        if self.epsilon is None:
            return {"step": generation}
        return {"step": generation, "epsilon": float(jnp.asarray(self.epsilon(generation)))}

    def tell(self, state: DescentState, generation, candidates, badness, gradients):
        """One update of the optimiser with the gradient of the loss (``-gradients``)."""
        assert gradients is not None
        gradient = jnp.asarray(-np.asarray(gradients)[0])
        with jax.numpy_dtype_promotion("standard"):
            updates, opt = self.transformation().update(gradient, state.opt, state.u)
            u = jnp.asarray(optax.apply_updates(state.u, updates))
        if self.unit_cube:
            u = jnp.clip(u, 0.0, 1.0)
        return DescentState(u, opt, state.step + 1)

    def terminate(self, state: DescentState) -> bool:
        """After ``steps`` steps."""
        return state.step >= self.steps

    def describe(self) -> dict[str, Any]:
        """The method and its step count (the optimiser is the caller's)."""
        return {"method": self.name, "steps": self.steps, "unit_cube": self.unit_cube}
