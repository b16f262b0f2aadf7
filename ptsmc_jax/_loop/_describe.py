"""What a run records about its closed loop: the classes of its parts, its implementation
settings, its named gains, and the predefined bound its controller declares."""

from typing import Any

from ._closed_loop import ClosedLoop
from ._params import controller_name, get_parameters


def predefined_bound(system: ClosedLoop) -> float | None:
    """``T1 + T2``, the predefined bound on the ideal settling time (docs: Theory, the
    predefined bound), as the loop's controller declares it
    (`AbstractController.predefined_bound`).

    ``None`` for a controller that declares none (all but the PT-NTSMC, (7) with (25)).
    """
    return system.controller.predefined_bound


def describe_system(system: ClosedLoop) -> dict[str, Any]:
    """The loop's description in a run's record (``meta.json``, ``worst.json``, a tuning's
    report): its parts' classes, the actuator and sampling settings, and its named gains
    (``controller`` is ``None`` for a controller without a name)."""
    description: dict[str, Any] = {
        "controller_class": type(system.controller).__name__,
        "approximator_class": type(system.approximator).__name__,
        "plant_class": type(system.plant).__name__,
        "friction_class": type(getattr(system.plant, "friction", None)).__name__,
        "reference_class": type(system.reference).__name__,
        "disturbance_class": type(system.disturbance).__name__,
        "approximator_input": system.approximator_input,
        "actuator_limit": float(system.actuator.limit),
        "rate_limit": float(system.actuator.rate_limit),
        "sample_period": None if system.sampling is None else float(system.sampling.period),
        "measurement_noise": None if system.sampling is None else float(system.sampling.noise),
    }
    # Recorded only where not the default, so that older records still compare.
    if system.discretisation != "explicit":
        description["discretisation"] = system.discretisation
    if system.anti_windup != "none":
        description["anti_windup"] = system.anti_windup
    try:
        description["controller"] = controller_name(system)
        description["parameters"] = {
            name: float(value) for name, value in get_parameters(system).items()
        }
    except ValueError:
        description["controller"] = None
    return description
