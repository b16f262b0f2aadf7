"""Named tunable parameters of a closed loop, and the params.json files that carry them.

One table maps each public parameter name (``K``, ``eta1``, ``lambda1``, ...) to the array leaf
of a `ClosedLoop` that holds it. Reading, setting (differentiably, with ``eqx.tree_at``) and
saving parameters all go through it, so ``ptsmc reproduce --params``, ``ptsmc sweep --params``
and ``ptsmc tune`` agree on names and checks.
"""

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import equinox as eqx
import jax.numpy as jnp
from jax.core import Tracer
from jaxtyping import Array, ArrayLike

from ._adaptation import enn_adaptation
from ._closed_loop import ClosedLoop
from ._controller import (
    TerminalSlidingModeController,
    finite_time_smc,
    fixed_time_smc,
    linear_smc,
    ptntsmc,
)
from ._execute import write_json
from ._surface import FixedTimeSurface, LinearSurface, PredefinedTimeSurface
from ._validation import check_instance

Accessor = Callable[[ClosedLoop], Array]


def _controller_attr(*path: str) -> Accessor:
    def get(system: ClosedLoop) -> Array:
        node: Any = system.controller
        for name in path:
            node = getattr(node, name)
        return node

    return get


#: name -> (factory that validates the values, {parameter name: accessor}).
CONTROLLER_PARAMETERS: dict[str, tuple[Callable[..., Any], dict[str, Accessor]]] = {
    "ptntsmc": (
        ptntsmc,
        {
            "T1": _controller_attr("surface", "T1"),
            "T2": _controller_attr("reaching_law", "T2"),
            "eta1": _controller_attr("surface", "eta1"),
            "eta2": _controller_attr("reaching_law", "eta2"),
            "alpha": _controller_attr("surface", "alpha"),
            "beta": _controller_attr("surface", "beta"),
            "K": _controller_attr("reaching_law", "K"),
            "h": _controller_attr("saturation_bound"),
        },
    ),
    "fixed_time": (
        fixed_time_smc,
        {
            **{name: _controller_attr("surface", name) for name in ("xi1", "xi2", "z1", "z2")},
            **{
                name: _controller_attr("reaching_law", name)
                for name in ("xi3", "xi4", "v1", "v2", "D2")
            },
            "h": _controller_attr("saturation_bound"),
        },
    ),
    "linear": (
        linear_smc,
        {
            "slope": _controller_attr("surface", "slope"),
            "rate": _controller_attr("reaching_law", "rate"),
            "K": _controller_attr("reaching_law", "K"),
        },
    ),
    "finite_time": (
        finite_time_smc,
        {
            "beta": _controller_attr("beta"),
            "p": _controller_attr("p"),
            "q": _controller_attr("q"),
            "rate": _controller_attr("reaching_law", "rate"),
            "K": _controller_attr("reaching_law", "K"),
        },
    ),
}

#: The ENN's learning rates lambda1..lambda4 of (34)-(37), by approximator field.
ADAPTATION_PARAMETERS: dict[str, str] = {
    "lambda1": "amygdala_weights",
    "lambda2": "orbitofrontal_weights",
    "lambda3": "centres",
    "lambda4": "widths",
}


def controller_name(system: ClosedLoop) -> str:
    """The registry name of the system's controller (``"ptntsmc"``, ``"fixed_time"``, ...)."""
    # Every function of this module that takes a system comes through here.
    check_instance("system", system, ClosedLoop, hint="e.g. paper_example()")
    surface = getattr(system.controller, "surface", None)
    for kind, name in (
        (PredefinedTimeSurface, "ptntsmc"),
        (FixedTimeSurface, "fixed_time"),
        (LinearSurface, "linear"),
    ):
        if isinstance(surface, kind):
            return name
    if isinstance(system.controller, TerminalSlidingModeController):
        return "finite_time"
    raise ValueError(f"no parameter table for controller {type(system.controller).__name__}")


#: The name of each controller's switching gain (`AbstractReachingLaw.switching_gain`).
SWITCHING_GAINS: dict[str, str] = {
    "ptntsmc": "K",
    "fixed_time": "D2",
    "linear": "K",
    "finite_time": "K",
}


def switching_gain_name(system: ClosedLoop) -> str:
    """The parameter name of the system's switching gain: ``K`` of (25), ``D2`` of (51)."""
    return SWITCHING_GAINS[controller_name(system)]


def _accessors(system: ClosedLoop) -> dict[str, Accessor]:
    accessors = dict(CONTROLLER_PARAMETERS[controller_name(system)][1])
    for name, field in ADAPTATION_PARAMETERS.items():
        if field in system.adaptation.rates:
            accessors[name] = lambda s, field=field: s.adaptation.rates[field]
    return accessors


def parameter_names(system: ClosedLoop) -> tuple[str, ...]:
    """The names `get_parameters` returns and `with_parameters` accepts for ``system``."""
    return tuple(_accessors(system))


def get_parameters(system: ClosedLoop) -> dict[str, Array]:
    """The system's named parameters: controller gains and adaptation rates."""
    return {name: get(system) for name, get in _accessors(system).items()}


def _is_concrete(value: Any) -> bool:
    return not isinstance(value, Tracer)


def with_parameters(system: ClosedLoop, parameters: Mapping[str, ArrayLike]) -> ClosedLoop:
    """A copy of ``system`` with the named parameters replaced (differentiable in the values).

    Raises ``ValueError`` for an unknown name or, for concrete values, for a value outside its
    allowed range (checked by the same constructors that build the controller).
    """
    accessors = _accessors(system)
    check_instance("parameters", parameters, Mapping, hint='e.g. {"K": 30.0}')
    unknown = sorted(set(parameters) - set(accessors))
    if unknown:
        raise ValueError(
            f"unknown parameter name(s) {unknown} for controller "
            f"{controller_name(system)!r}; allowed: {sorted(accessors)}"
        )
    if all(_is_concrete(value) for value in parameters.values()):
        merged = {name: get(system) for name, get in accessors.items()} | dict(parameters)
        factory, controller_accessors = CONTROLLER_PARAMETERS[controller_name(system)]
        factory(**{name: merged[name] for name in controller_accessors})
        rates = {name: merged[name] for name in ADAPTATION_PARAMETERS if name in merged}
        if rates:
            enn_adaptation(**rates)  # pyright: ignore[reportArgumentType]
    names = list(parameters)
    if not names:
        return system
    values = [jnp.asarray(parameters[name], dtype=accessors[name](system).dtype) for name in names]
    return eqx.tree_at(lambda s: [accessors[name](s) for name in names], system, values)


def save_parameters(path: str | Path, system: ClosedLoop, **metadata: Any) -> None:
    """Write ``{"controller": name, "parameters": {...}, **metadata}`` as JSON to ``path``."""
    parameters = {name: float(value) for name, value in get_parameters(system).items()}
    content = {"controller": controller_name(system), "parameters": parameters, **metadata}
    write_json(Path(path), content)


def load_parameters(path: str | Path) -> tuple[str | None, dict[str, float]]:
    """Read a params.json file: ``(controller name or None, {name: value})``.

    Accepts the format `save_parameters` writes, or a flat ``{name: value}`` mapping. Raises
    ``ValueError`` naming the file if it cannot be read or parsed.
    """
    try:
        content = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"params file {str(path)!r} cannot be read: {error}") from None
    if not isinstance(content, dict):
        raise ValueError(f"params file {str(path)!r} must hold a JSON object")
    if "controller" in content and "parameters" not in content:
        raise ValueError(
            f'params file {str(path)!r} names a controller but has no "parameters" object; '
            'expected {"controller": NAME, "parameters": {NAME: NUMBER, ...}}'
        )
    parameters = content.get("parameters", content)
    controller = content.get("controller") if "parameters" in content else None
    if controller is not None and not isinstance(controller, str):
        raise ValueError(
            f"params file {str(path)!r}: controller = {controller!r} is not allowed: it must be "
            "a controller name"
        )
    if not isinstance(parameters, dict):
        raise ValueError(f"params file {str(path)!r}: parameters must map names to numbers")
    for name, value in parameters.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(
                f"params file {str(path)!r}: {name} = {value!r} is not allowed: parameters "
                "must map names to numbers"
            )
    return controller, {str(name): float(value) for name, value in parameters.items()}
