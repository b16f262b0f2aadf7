"""The paper's example (section IV): the single-joint arm with friction and its defaults."""

from typing import Literal

import jax.numpy as jnp

from .._core._validation import check_bool
from .._physics._adaptation import GradientAdaptation, enn_adaptation, rbf_adaptation
from .._physics._approximator import (
    AbstractApproximator,
    EmotionalNN,
    ExactModel,
    RBFNetwork,
    ZeroApproximator,
)
from .._physics._controller import (
    AbstractController,
    finite_time_smc,
    fixed_time_smc,
    linear_smc,
    prescribed_time_smc,
    ptntsmc,
)
from .._physics._friction import NoFriction, StribeckFriction
from .._physics._plant import SingleJointArm
from .._physics._reference import SinusoidalReference
from ._closed_loop import ClosedLoop

ControllerName = Literal["ptntsmc", "fixed_time", "finite_time", "linear", "prescribed_time"]
ApproximatorName = Literal["enn", "rbf", "exact", "none"]
from .._core._names import APPROXIMATORS as APPROXIMATORS, CONTROLLERS as CONTROLLERS  # noqa: E402

#: The paper's initial state ``x(0) = (pi/6, 0)``.
PAPER_INITIAL_STATE = (float(jnp.pi / 6), 0.0)
#: The box of network inputs the default ENN's centres cover: ``x1`` in [-1.5, 1.5] rad,
#: ``x2`` in [-3, 3] rad/s (the reference spans [-1, 1] x [-1.05, 1.05]).
ENN_BOX = ((-1.5, -3.0), (1.5, 3.0))
ENN_NODES_PER_DIM = 5


def default_approximator(
    name: str, plant: SingleJointArm
) -> tuple[AbstractApproximator, GradientAdaptation]:
    """The default approximator for ``name`` and its adaptive law (docs/defaults.md)."""
    if name == "enn":
        return EmotionalNN.grid(*ENN_BOX, ENN_NODES_PER_DIM), enn_adaptation()
    if name == "rbf":
        return RBFNetwork.grid(*ENN_BOX, ENN_NODES_PER_DIM), rbf_adaptation()
    if name == "exact":
        return ExactModel(plant), GradientAdaptation(rates={})
    if name == "none":
        return ZeroApproximator(), GradientAdaptation(rates={})
    raise ValueError(f"approximator = {name!r} is not allowed: use one of {APPROXIMATORS}")


def default_controller(name: str) -> AbstractController:
    """The default controller for ``name`` (docs/defaults.md)."""
    if name == "ptntsmc":
        return ptntsmc()
    if name == "fixed_time":
        return fixed_time_smc()
    if name == "finite_time":
        return finite_time_smc()
    if name == "linear":
        return linear_smc()
    if name == "prescribed_time":
        return prescribed_time_smc()
    raise ValueError(f"controller = {name!r} is not allowed: use one of {CONTROLLERS}")


def paper_example(
    controller: str = "ptntsmc",
    approximator: str = "enn",
    *,
    friction: bool = True,
) -> ClosedLoop:
    """The closed loop of section IV: arm (47), friction (48)-(49), ``xd = sin(pi t / 3)``.

    Every part has its default (the docs' Defaults page says why); start it from
    ``PAPER_INITIAL_STATE``, ``x(0) = (pi/6, 0)``. The equations are on the Theory page of the
    docs, section "The paper's arm (47)-(49)".

    Args:
        controller: ``"ptntsmc"`` (24), [ptntsmc][ptsmc_jax.ptntsmc]; ``"fixed_time"``
            (50)-(51), [fixed_time_smc][ptsmc_jax.fixed_time_smc]; ``"finite_time"`` (the
            non-singular terminal SMC), [finite_time_smc][ptsmc_jax.finite_time_smc];
            ``"linear"``, [linear_smc][ptsmc_jax.linear_smc]; or ``"prescribed_time"``
            (time-varying gains), [prescribed_time_smc][ptsmc_jax.prescribed_time_smc].
        approximator: ``"enn"``, the emotional network (12)-(18) on a 5 x 5 grid with its
            adaptive laws (34)-(37) ([EmotionalNN][ptsmc_jax.EmotionalNN],
            [enn_adaptation][ptsmc_jax.enn_adaptation]); ``"rbf"``, a plain RBF network
            ([RBFNetwork][ptsmc_jax.RBFNetwork]); ``"exact"``, ``fhat = f``
            ([ExactModel][ptsmc_jax.ExactModel]); or ``"none"``, ``fhat = 0``
            ([ZeroApproximator][ptsmc_jax.ZeroApproximator]).
        friction: ``False`` removes the friction (48)-(49), the arm's only disturbance.

    Returns:
        A [ClosedLoop][ptsmc_jax.ClosedLoop] of the [SingleJointArm][ptsmc_jax.SingleJointArm],
            the controller, the approximator with its adaptation and the
            [SinusoidalReference][ptsmc_jax.SinusoidalReference], ready for
            [simulate][ptsmc_jax.simulate].

    Raises:
        ValueError: For a ``controller`` or ``approximator`` name not listed above.
    """
    check_bool("friction", friction)
    plant = SingleJointArm(friction=StribeckFriction() if friction else NoFriction())
    approx, adaptation = default_approximator(approximator, plant)
    return ClosedLoop(
        plant=plant,
        controller=default_controller(controller),
        approximator=approx,
        adaptation=adaptation,
        reference=SinusoidalReference(),
    )
