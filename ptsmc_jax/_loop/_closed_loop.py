"""The one closed-loop vector field where plant, controller and adaptation meet."""

from typing import Any, Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, PyTree

from .._core._custom_types import State
from .._core._validation import check_instance
from .._physics._adaptation import GradientAdaptation
from .._physics._approximator import AbstractApproximator, ExactModel
from .._physics._controller import AbstractController
from .._physics._disturbance import AbstractDisturbance, NoDisturbance
from .._physics._implementation import Actuator, SampledData
from .._physics._plant import AbstractPlant
from .._physics._reference import AbstractReference, SinusoidalReference
from ._integrate import Rollout, integrate


class Held(NamedTuple):
    """What a sampled-data controller holds between samples (zero-order hold): the applied
    input, the sliding variable, the estimate and the adaptive law's rates of the last
    sample, the integration steps left until the next one and the samples taken."""

    control: Array
    sliding: Array
    estimate: Array
    rates: PyTree
    countdown: Array
    count: Array


class ClosedLoopState(NamedTuple):
    """The integrated state: the plant state ``x``, the approximator's adaptable leaves and,
    for sampled-data control, what the controller holds (`Held`; ``None`` otherwise)."""

    plant: State
    approximator: PyTree
    held: Held | None = None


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

    ``plant`` is the *true* plant. ``model`` is the controller's model of it, whose ``g`` the
    law (24) divides by (``None``: the true plant, a perfect model); a sweep that varies the
    true plant's leaves fixes ``model`` to the nominal plant first. ``disturbance`` is an
    external disturbance added to the true plant's acceleration (in rad/s^2, the units of
    ``psi`` in (5)), on top of the plant's own ``psi`` (the arm's friction). ``actuator``
    saturates (and rate-limits) the applied input; ``sampling`` makes the controller
    sampled-data (zero-order hold, measurement noise; `SampledData`). Metrics and the
    observed ``control`` are those of the true plant and the applied input.

    ``discretisation`` is how the controller's reaching law meets the time grid:
    ``"explicit"`` (the default) evaluates ``r(s)`` at the sample, ``"implicit"`` applies the
    backward-Euler term ``r_h(s)`` of a step ``h`` (`implicit_reaching_term`), with ``h`` the
    integration step, or the sample period under sampled-data control. The step reaches the
    controller as the ``step`` argument of `evaluate` and `update`, which the rollout gives.
    ``anti_windup = "freeze"`` stops the adaptive law while the actuator saturates the
    commanded input (conditional integration; docs: Numerics); ``"none"`` adapts throughout.

    Every gain is an array leaf, so a ``ClosedLoop`` can be vmapped over or differentiated
    with respect to without recompiling the rollout.
    """

    plant: AbstractPlant
    controller: AbstractController
    approximator: AbstractApproximator
    adaptation: GradientAdaptation
    reference: AbstractReference = eqx.field(default_factory=SinusoidalReference)
    approximator_input: Literal["state", "error"] = eqx.field(static=True, default="state")
    model: AbstractPlant | None = None
    disturbance: AbstractDisturbance = eqx.field(default_factory=NoDisturbance)
    actuator: Actuator = eqx.field(default_factory=Actuator)
    sampling: SampledData | None = None
    discretisation: Literal["explicit", "implicit"] = eqx.field(static=True, default="explicit")
    anti_windup: Literal["none", "freeze"] = eqx.field(static=True, default="none")

    def __check_init__(self):
        for name, part, kind, hint in (
            ("plant", self.plant, AbstractPlant, "e.g. SingleJointArm()"),
            ("controller", self.controller, AbstractController, "e.g. ptntsmc()"),
            ("approximator", self.approximator, AbstractApproximator, "e.g. EmotionalNN.grid(...)"),
            ("adaptation", self.adaptation, GradientAdaptation, "e.g. enn_adaptation()"),
            ("reference", self.reference, AbstractReference, "e.g. SinusoidalReference()"),
            ("disturbance", self.disturbance, AbstractDisturbance, "e.g. NoDisturbance()"),
            ("actuator", self.actuator, Actuator, "e.g. Actuator(limit=50.0)"),
        ):
            check_instance(name, part, kind, hint=hint)
        if self.model is not None:
            check_instance("model", self.model, AbstractPlant, hint="e.g. SingleJointArm()")
        if self.sampling is not None:
            check_instance("sampling", self.sampling, SampledData, hint="e.g. SampledData(1e-3)")
        self._check_rate_limit()

    def _check_rate_limit(self) -> None:
        if self.sampling is None and self.actuator.rate_limited:
            raise ValueError(
                "actuator.rate_limit is not allowed without sampling: a rate limit acts between "
                "control samples; give sampling=SampledData(period=dt) for a controller at the "
                "integration rate"
            )
        if self.discretisation not in ("explicit", "implicit"):
            raise ValueError(
                f"discretisation = {self.discretisation!r} is not allowed: use 'explicit' or "
                "'implicit'"
            )
        if self.anti_windup not in ("none", "freeze"):
            raise ValueError(
                f"anti_windup = {self.anti_windup!r} is not allowed: use 'none' or 'freeze'"
            )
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

    @property
    def nominal_plant(self) -> AbstractPlant:
        """The controller's model of the plant: ``model``, or the true plant if unset."""
        return self.plant if self.model is None else self.model

    @property
    def state_names(self) -> tuple[str, ...]:
        """The names of the plant state's components (`AbstractPlant.state_names`)."""
        return self.plant.state_names

    def reference_state(self, t: ArrayLike, dtype=None) -> Array:
        """The plant state the reference asks for at ``t``: ``(xd, xd')`` for a plant of the
        form (5), so that a tracking error ``e`` of (6) is the state ``reference_state(t) +
        e`` (how a sampler's points in error coordinates become initial states)."""
        reference = self.reference(t)
        offset = jnp.stack([reference.position, reference.velocity])
        return offset if dtype is None else offset.astype(dtype)

    def initial_state(self, x0: ArrayLike) -> ClosedLoopState:
        """``ClosedLoopState(x0, theta0, held0)`` with ``theta0`` the approximator's initial
        leaves and, for sampled-data control, nothing held yet (the first step samples)."""
        parameters = eqx.filter(self.approximator, eqx.is_inexact_array)
        x0 = jnp.asarray(x0)
        held = None
        if self.sampling is not None:
            zero = jnp.zeros((), x0.dtype)
            held = Held(
                control=zero,
                sliding=zero,
                estimate=zero,
                rates=jax.tree.map(jnp.zeros_like, parameters),
                countdown=zero,
                count=zero,
            )
        return ClosedLoopState(plant=x0, approximator=parameters, held=held)

    def _control(self, t: ArrayLike, measured: State, parameters: PyTree, step=None):
        """The controller (24) and the adaptive law (34)-(37) on the state ``measured``:
        ``(reference, output, fhat, rates)``; ``step`` is the implicit discretisation's ``h``
        (ignored, and the law explicit, for ``discretisation = "explicit"``)."""
        approximator = eqx.combine(parameters, self._static_approximator())
        reference = self.reference(t)
        e = measured[0] - reference.position
        edot = measured[1] - reference.velocity
        delta = measured if self.approximator_input == "state" else jnp.stack([e, edot])
        # One forward-and-reverse pass gives fhat and dfhat/dtheta for the adaptive law.
        fhat, gradient = eqx.filter_value_and_grad(lambda a: a(delta))(approximator)
        gain = self.nominal_plant.input_gain(measured)
        keywords: dict[str, Any] = {}
        if self.discretisation == "implicit" and step is not None:
            keywords["step"] = step
        if self.controller.time_varying:
            keywords["t"] = t
        output = self.controller(e, edot, reference.acceleration, fhat, gain, **keywords)
        rates = eqx.filter(self.adaptation.from_gradient(gradient, output.sliding), eqx.is_array)
        if self.anti_windup == "freeze":
            saturated = jnp.abs(output.control) > self.actuator.limit
            rates = jax.tree.map(lambda rate: jnp.where(saturated, 0.0, rate), rates)
        return reference, output, fhat, rates

    def _plant_rate(self, t: ArrayLike, x: State, control: ArrayLike) -> State:
        """The true plant (5) under the applied input, with the external disturbance."""
        if isinstance(self.disturbance, NoDisturbance):
            return self.plant.vector_field(t, x, control)
        return self.plant.vector_field(t, x, control, external=self.disturbance(t, x))

    def evaluate(
        self, t: ArrayLike, state: ClosedLoopState, step: ArrayLike | None = None
    ) -> tuple[ClosedLoopState, Observation]:
        """Return the state derivative and the observed signals at ``(t, state)``.

        Continuous control computes (24) at ``(t, x)``, with ``step`` the integration step
        ``h`` of the implicit discretisation (unused by the explicit one); sampled-data
        control applies what it holds (`update` takes the samples). Raises ``ValueError`` if a
        controller gain is not a scalar (`AbstractController.check_scalar_gains`).
        """
        self.controller.check_scalar_gains()
        x = state.plant
        if state.held is None:
            reference, output, fhat, rates = self._control(t, x, state.approximator, step)
            control, sliding = self.actuator.saturate(output.control), output.sliding
            held_rate = None
        else:
            reference = self.reference(t)
            held = state.held
            control, sliding, fhat, rates = held.control, held.sliding, held.estimate, held.rates
            held_rate = jax.tree.map(jnp.zeros_like, held)
        dx = self._plant_rate(t, x, control)
        observation = Observation(
            reference=reference.position,
            tracking_error=x[0] - reference.position,
            error_rate=x[1] - reference.velocity,
            sliding=sliding,
            control=control,
            estimate=fhat,
        )
        return ClosedLoopState(plant=dx, approximator=rates, held=held_rate), observation

    def update(self, t: ArrayLike, dt: ArrayLike, state: ClosedLoopState) -> ClosedLoopState:
        """Sampled-data control's discrete step at the start of every integration step: at a
        sample instant (every `SampledData.hold_steps` steps) compute (24) from the noisy
        measurement, rate-limit and saturate it, and hold it; otherwise count down. The
        implicit discretisation's step is the sample period."""
        sampling, held = self.sampling, state.held
        if sampling is None or held is None:
            return state
        x = state.plant
        steps = sampling.hold_steps(dt).astype(x.dtype)
        key = jax.random.fold_in(jax.random.key(sampling.seed), held.count.astype(jnp.int32))
        noise = jax.random.normal(key, x.shape, x.dtype)
        measured = x + sampling.noise * noise
        _, output, fhat, rates = self._control(t, measured, state.approximator, steps * dt)
        control = self.actuator.limit_rate(output.control, held.control, steps * dt)
        sampled = Held(
            control=self.actuator.saturate(control),
            sliding=output.sliding,
            estimate=fhat,
            rates=rates,
            countdown=steps - 1,
            count=held.count + 1,
        )
        waiting = held._replace(countdown=held.countdown - 1)
        # Not a lax.cond, though a single rollout would then compute the law at sample
        # instants only: its branch compiles to other roundings, and a sampled rollout would
        # no longer equal the batched one and, at Ts = dt, the continuous loop, bit for bit.
        take = held.countdown <= 0.5
        new = jax.tree.map(lambda a, b: jnp.where(take, a, b), sampled, waiting)
        return state._replace(held=new)

    def check_rollout(self, dt: float) -> None:
        """Raise ``ValueError`` unless a (concrete) sample period is a multiple of ``dt`` and
        a rate limit comes with sampled-data control (also for a loop assembled with
        ``eqx.tree_at``, which skips ``__check_init__``)."""
        if self.sampling is not None:
            self.sampling.check_step(dt)
        else:
            self._check_rate_limit()

    def vector_field(self, t: ArrayLike, state: ClosedLoopState, args=None) -> ClosedLoopState:
        """The closed-loop right-hand side, in diffrax's ``(t, y, args)`` convention; ``args``
        is the integration step ``h`` of the implicit discretisation (or ``None``)."""
        return self.evaluate(t, state, args)[0]

    @staticmethod
    def monitored(state: ClosedLoopState) -> State:
        """The part of the state a rollout checks for divergence: the plant state ``x``."""
        return state.plant

    def observe(
        self, t: ArrayLike, state: ClosedLoopState, step: ArrayLike | None = None
    ) -> Observation:
        """The observed signals at ``(t, state)`` (``step`` as in `evaluate`)."""
        return self.evaluate(t, state, step)[1]

    def rollout(self, x0: ArrayLike, **options: Any) -> Rollout:
        """`integrate` this closed loop from the plant state ``x0`` (``options`` as there).

        The one place where a closed loop meets the engine: `simulate` and `sweep` both call
        it, so both check divergence on the plant state (`monitored`).
        """
        step = options.get("dt") if self.discretisation == "implicit" else None
        return integrate(
            self.vector_field,
            lambda t, state: self.observe(t, state, step),
            self.initial_state(x0),
            args=step,
            monitor=self.monitored,
            update=None if self.sampling is None else self.update,
            **options,
        )
