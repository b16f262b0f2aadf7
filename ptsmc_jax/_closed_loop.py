"""The one closed-loop vector field where plant, controller and adaptation meet."""

from typing import Any, Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, PyTree

from ._adaptation import GradientAdaptation
from ._approximator import AbstractApproximator, ExactModel
from ._controller import AbstractController
from ._custom_types import State
from ._integrate import Rollout, integrate
from ._plant import AbstractPlant
from ._reference import AbstractReference, SinusoidalReference
from ._validation import check_instance


class ClosedLoopState(NamedTuple):
    """The integrated state: the plant state ``x`` and the approximator's adaptable leaves."""

    plant: State
    approximator: PyTree


class Observation(NamedTuple):
    """Signals of the loop at one instant (what metrics and figures are made of)."""

    reference: Array
    tracking_error: Array
    error_rate: Array
    sliding: Array
    control: Array
    estimate: Array


class ClosedLoop(eqx.Module):
    """Plant (5), reference, controller (24), approximator (18) and adaptive law (34)-(37).

    The state is ``ClosedLoopState(x, theta)`` where ``theta`` holds the approximator's
    inexact-array leaves; ``x`` follows (5) under the control and ``theta`` follows the
    adaptive law driven by the sliding variable. The network input ``delta`` is the plant
    state ``x`` (``approximator_input="state"``, the default, since ``f`` is a function of
    ``x``) or the tracking error ``(e, e')`` (``"error"``).

    Every gain is an array leaf, so a ``ClosedLoop`` can be vmapped over or differentiated
    with respect to without recompiling the rollout.
    """

    plant: AbstractPlant
    controller: AbstractController
    approximator: AbstractApproximator
    adaptation: GradientAdaptation
    reference: AbstractReference = eqx.field(default_factory=SinusoidalReference)
    approximator_input: Literal["state", "error"] = eqx.field(static=True, default="state")

    def __check_init__(self):
        for name, part, kind, hint in (
            ("plant", self.plant, AbstractPlant, "e.g. SingleJointArm()"),
            ("controller", self.controller, AbstractController, "e.g. ptntsmc()"),
            ("approximator", self.approximator, AbstractApproximator, "e.g. EmotionalNN.grid(...)"),
            ("adaptation", self.adaptation, GradientAdaptation, "e.g. enn_adaptation()"),
            ("reference", self.reference, AbstractReference, "e.g. SinusoidalReference()"),
        ):
            check_instance(name, part, kind, hint=hint)
        if self.approximator_input not in ("state", "error"):
            raise ValueError(
                f"approximator_input = {self.approximator_input!r} is not allowed: "
                "use 'state' or 'error'"
            )
        if isinstance(self.approximator, ExactModel) and self.approximator_input != "state":
            raise ValueError(
                "approximator_input = 'error' is not allowed with ExactModel: f is a function "
                "of the plant state"
            )
        self.adaptation.check_fields(self.approximator)
        self._check_approximator_shapes()

    def _check_approximator_shapes(self) -> None:
        """Raise ``ValueError`` unless the approximator maps the network input ``delta`` (two
        entries: the plant state or ``(e, e')``) to a scalar ``fhat``."""
        delta = jax.ShapeDtypeStruct((2,), jnp.result_type(float))
        # A ValueError is the approximator's own message (e.g. gaussian_basis's) and passes.
        try:
            fhat = jax.eval_shape(self.approximator, delta)
        except TypeError as error:
            raise ValueError(
                f"approximator {type(self.approximator).__name__} does not accept the network "
                f"input delta of shape (2,) ({self.approximator_input!r}): {error}"
            ) from error
        if fhat.shape != ():
            raise ValueError(
                f"approximator {type(self.approximator).__name__} returns fhat of shape "
                f"{fhat.shape}; it must return a scalar"
            )

    def _static_approximator(self) -> AbstractApproximator:
        return eqx.partition(self.approximator, eqx.is_inexact_array)[1]

    def initial_state(self, x0: ArrayLike) -> ClosedLoopState:
        """``ClosedLoopState(x0, theta0)`` with ``theta0`` the approximator's initial leaves."""
        parameters = eqx.filter(self.approximator, eqx.is_inexact_array)
        return ClosedLoopState(plant=jnp.asarray(x0), approximator=parameters)

    def evaluate(self, t: ArrayLike, state: ClosedLoopState) -> tuple[ClosedLoopState, Observation]:
        """Return the state derivative and the observed signals at ``(t, state)``.

        Raises ``ValueError`` if a controller gain is not a scalar
        (`AbstractController.check_scalar_gains`).
        """
        self.controller.check_scalar_gains()
        x = state.plant
        approximator = eqx.combine(state.approximator, self._static_approximator())
        reference = self.reference(t)
        e = x[0] - reference.position
        edot = x[1] - reference.velocity
        delta = x if self.approximator_input == "state" else jnp.stack([e, edot])
        # One forward-and-reverse pass gives fhat and dfhat/dtheta for the adaptive law.
        fhat, gradient = eqx.filter_value_and_grad(lambda a: a(delta))(approximator)
        output = self.controller(e, edot, reference.acceleration, fhat, self.plant.input_gain(x))
        dx = self.plant.vector_field(t, x, output.control)
        dtheta = eqx.filter(self.adaptation.from_gradient(gradient, output.sliding), eqx.is_array)
        observation = Observation(
            reference=reference.position,
            tracking_error=e,
            error_rate=edot,
            sliding=output.sliding,
            control=output.control,
            estimate=fhat,
        )
        return ClosedLoopState(plant=dx, approximator=dtheta), observation

    def vector_field(self, t: ArrayLike, state: ClosedLoopState, args=None) -> ClosedLoopState:
        """The closed-loop right-hand side, in diffrax's ``(t, y, args)`` convention."""
        return self.evaluate(t, state)[0]

    @staticmethod
    def monitored(state: ClosedLoopState) -> State:
        """The part of the state a rollout checks for divergence: the plant state ``x``."""
        return state.plant

    def observe(self, t: ArrayLike, state: ClosedLoopState) -> Observation:
        """The observed signals at ``(t, state)``."""
        return self.evaluate(t, state)[1]

    def rollout(self, x0: ArrayLike, **options: Any) -> Rollout:
        """`integrate` this closed loop from the plant state ``x0`` (``options`` as there).

        The one place where a closed loop meets the engine: `simulate` and `sweep` both call
        it, so both check divergence on the plant state (`monitored`).
        """
        return integrate(
            self.vector_field,
            self.observe,
            self.initial_state(x0),
            monitor=self.monitored,
            **options,
        )
