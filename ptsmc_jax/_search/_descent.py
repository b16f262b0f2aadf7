"""Descent with an optax transformation: the gradient tuner of `tune` as a search method."""

import dataclasses
import functools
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


@functools.partial(jax.jit, static_argnums=0)
def _update(transformation: optax.GradientTransformation, gradient, opt, u):
    """One step of ``transformation`` at ``u``, compiled once per transformation and shape:
    run eagerly, ``optax.apply_if_finite``'s ``lax.cond`` was compiled anew at every step
    (its branches are new functions each time)."""
    with jax.numpy_dtype_promotion("standard"):
        updates, opt = transformation.update(gradient, opt, u)
        return jnp.asarray(optax.apply_updates(u, updates)), opt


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
    _transformation: optax.GradientTransformation | None = dataclasses.field(
        default=None, init=False, repr=False, compare=False
    )

    def __post_init__(self):
        check_integer("steps", self.steps, lower=0)

    def transformation(self) -> optax.GradientTransformation:
        """The optimiser behind the finite-value guard (one object per search, so that its
        compiled update is reused from step to step)."""
        if self._transformation is None:
            optimizer = optax.adam(0.05) if self.optimizer is None else self.optimizer
            guarded = optax.apply_if_finite(optimizer, max_consecutive_errors=2**31 - 1)
            self._transformation = guarded
        return self._transformation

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
        u, opt = _update(self.transformation(), gradient, state.opt, state.u)
        if self.unit_cube:
            u = jnp.clip(u, 0.0, 1.0)
        return DescentState(u, opt, state.step + 1)

    def terminate(self, state: DescentState) -> bool:
        """After ``steps`` steps."""
        return state.step >= self.steps

    def describe(self) -> dict[str, Any]:
        """The method and its step count (the optimiser is the caller's)."""
        return {"method": self.name, "steps": self.steps, "unit_cube": self.unit_cube}
