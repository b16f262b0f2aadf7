"""Named tunable parameters of a closed loop, and the params.json files that carry them.

The modules declare their parameters (`parameter`, `ParameterInfo`, ``_constraints.py``);
`declared_parameters` collects the declarations of a `ClosedLoop`'s controller and adaptation,
mapping each public name (``K``, ``eta1``, ``lambda1``, ...) to the array leaf that holds it.
Reading, setting (differentiably, with ``eqx.tree_at``), saving and tuning parameters all go
through it, so ``ptsmc reproduce --params``, ``ptsmc sweep --params`` and ``ptsmc tune`` agree
on names and checks, and a controller written outside the package works with all of them.
"""

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.core import Tracer
from jaxtyping import Array, ArrayLike, Float

from .._core._validation import check_instance, check_nonnegative, real_array
from .._execute import write_json
from .._physics._constraints import INTERVAL_MARGIN, POSITIVE, Constraint, ParameterInfo, above
from .._physics._controller import PrescribedTimeController, TerminalSlidingModeController
from .._physics._surface import (
    FixedTimeSurface,
    LawSurface,
    LinearSurface,
    PredefinedTimeSurface,
)
from ._closed_loop import ClosedLoop

Accessor = Callable[[ClosedLoop], Any]


class Declared(NamedTuple):
    """One declared parameter of a closed loop (`declared_parameters`).

    Attributes:
        name: Its public name.
        accessor: ``system -> leaf``, usable as the ``where`` of ``eqx.tree_at``.
        info: What its module declares about it (`ParameterInfo`).
        path: Where it lives, for messages (``"controller.reaching_law.K"``).
        modules: Accessors from the system to each module from the part (controller or
            adaptation) down to the one that declares it, whose ``__check_init__``
            `with_parameters` runs again after setting it.
    """

    name: str
    accessor: Accessor
    info: ParameterInfo
    path: str
    modules: tuple[Accessor, ...]


def _attribute(get: Accessor, name: str) -> Accessor:
    return lambda system: getattr(get(system), name)


def _composed(get: Accessor, local: Callable[[Any], Any]) -> Accessor:
    return lambda system: local(get(system))


def _method_path(module: eqx.Module, local: Callable[[Any], Any], prefix: str, key: str) -> str:
    """The dotted path of the leaf that ``local`` selects, found by applying it to a copy of
    ``module`` whose leaves are their own paths (``prefix + ".rates['centres']"``)."""
    paths = jax.tree_util.tree_map_with_path(
        lambda path, _: prefix + jax.tree_util.keystr(path), module
    )
    try:
        path = local(paths)
    except Exception:  # an accessor that does more than select (then the local name serves)
        path = None
    return path if isinstance(path, str) else f"{prefix}.{key}"


def _walk(
    module: eqx.Module,
    prefix: str,
    get: Accessor,
    modules: tuple[Accessor, ...],
    found: list[Declared],
) -> None:
    modules = (*modules, get)
    for field in dataclasses.fields(module):
        info = field.metadata.get("parameter")
        child = _attribute(get, field.name)
        if info is not None:
            name = field.name if info.name is None else info.name
            found.append(Declared(name, child, info, f"{prefix}.{field.name}", modules))
            continue
        value = getattr(module, field.name, None)
        if isinstance(value, eqx.Module):
            _walk(value, f"{prefix}.{field.name}", child, modules, found)
    method = getattr(module, "parameter_declarations", None)
    if method is None:
        return
    for key, (local, info) in method().items():
        check_instance(f"declaration {key!r} of {prefix}", info, ParameterInfo)
        name = key if info.name is None else info.name
        path = _method_path(module, local, prefix, key)
        found.append(Declared(name, _composed(get, local), info, path, modules))


def declared_parameters(system: ClosedLoop) -> dict[str, Declared]:
    """Every named parameter of ``system``, by public name: the leaves of its controller and
    adaptation that their modules declare (`parameter` fields, ``parameter_declarations``
    methods), found depth first through the modules' fields, listed by `ParameterInfo.rank`
    and then in that order.

    Reads only the structure of ``system`` (which modules, which fields), never a value, so it
    works on a traced system inside ``jit``.

    Raises:
        ValueError: If two declarations share a public name (both paths are named).
    """
    check_instance("system", system, ClosedLoop, hint="e.g. paper_example()")
    found: list[Declared] = []
    _walk(system.controller, "controller", lambda s: s.controller, (), found)
    _walk(system.adaptation, "adaptation", lambda s: s.adaptation, (), found)
    declared: dict[str, Declared] = {}
    for item in sorted(found, key=lambda d: d.info.rank):
        if item.name in declared:
            raise ValueError(
                f"parameter name {item.name!r} is declared twice, by "
                f"{declared[item.name].path} and by {item.path}: give one of them another "
                "name (parameter(name=...))"
            )
        declared[item.name] = item
    return declared


_CONTROLLER_NAMES = (
    (PredefinedTimeSurface, "ptntsmc"),
    (LawSurface, "ptntsmc"),
    (FixedTimeSurface, "fixed_time"),
    (LinearSurface, "linear"),
)


def controller_name(system: ClosedLoop) -> str:
    """The name of the system's controller: ``"ptntsmc"`` (24), ``"fixed_time"`` (50)-(51),
    ``"linear"`` or ``"finite_time"`` for the built-in ones (the names of `paper_example`),
    else the controller's class name."""
    check_instance("system", system, ClosedLoop, hint="e.g. paper_example()")
    surface = getattr(system.controller, "surface", None)
    for kind, name in _CONTROLLER_NAMES:
        if isinstance(surface, kind):
            return name
    if isinstance(system.controller, TerminalSlidingModeController):
        return "finite_time"
    if isinstance(system.controller, PrescribedTimeController):
        return "prescribed_time"
    return type(system.controller).__name__


def switching_gain_name(system: ClosedLoop) -> str | None:
    """The name of the parameter declared the switching gain (``ParameterInfo.switching_gain``):
    ``K`` of (25), ``D2`` of (51), the gain (39)-(40) keep above the bound on approximation
    error plus disturbance; ``None`` if the system declares none.

    Raises:
        ValueError: If the system declares more than one.
    """
    names = [name for name, d in declared_parameters(system).items() if d.info.switching_gain]
    if len(names) > 1:
        raise ValueError(
            f"controller {controller_name(system)!r} declares {len(names)} switching gains "
            f"{names}: at most one parameter may be declared with switching_gain=True"
        )
    return names[0] if names else None


def parameter_names(system: ClosedLoop) -> tuple[str, ...]:
    """The names `get_parameters` returns and `with_parameters` accepts for ``system``."""
    return tuple(declared_parameters(system))


def get_parameters(system: ClosedLoop) -> dict[str, Array]:
    """The system's named parameters: controller gains and adaptation rates."""
    return {name: d.accessor(system) for name, d in declared_parameters(system).items()}


def _is_concrete(value: Any) -> bool:
    return not isinstance(value, Tracer)


def _check_init(module: eqx.Module) -> None:
    """Run every ``__check_init__`` of ``module``'s classes, as its construction does."""
    for cls in type(module).__mro__:
        check = cls.__dict__.get("__check_init__")
        if check is not None:
            check(module)


def with_parameters(system: ClosedLoop, parameters: Mapping[str, ArrayLike]) -> ClosedLoop:
    """A copy of ``system`` with the named parameters replaced (differentiable in the values).

    Raises ``ValueError`` for an unknown name or, for concrete values, for a value outside its
    allowed range: each module that holds a new value (and each module above it) runs its
    ``__check_init__`` again, the checks that its construction runs.
    """
    declared = declared_parameters(system)
    check_instance("parameters", parameters, Mapping, hint='e.g. {"K": 30.0}')
    unknown = sorted(set(parameters) - set(declared))
    if unknown:
        raise ValueError(
            f"unknown parameter name(s) {unknown} for controller "
            f"{controller_name(system)!r}; allowed: {sorted(declared)}"
        )
    names = list(parameters)
    if not names:
        return system
    concrete = all(_is_concrete(value) for value in parameters.values())
    if concrete:
        for name in names:
            real_array(name)(parameters[name])  # names a string, bool, None, ...
    values = [
        jnp.asarray(parameters[name], dtype=declared[name].accessor(system).dtype) for name in names
    ]
    updated = eqx.tree_at(lambda s: [declared[name].accessor(s) for name in names], system, values)
    if concrete:
        checked: set[int] = set()
        for name in names:
            for get in reversed(declared[name].modules):  # the declaring module first
                module = get(updated)
                if id(module) not in checked:
                    checked.add(id(module))
                    _check_init(module)
    return updated


# ---------------------------------------------------------------------------------------------
# Which parameters are tuned, and how each is kept inside its allowed set.


def _declaration(system: ClosedLoop, name: str) -> Declared:
    declared = declared_parameters(system)
    if name not in declared:
        raise ValueError(
            f"unknown parameter name {name!r} for controller {controller_name(system)!r}; "
            f"allowed: {sorted(declared)}"
        )
    return declared[name]


def _constraint(name: str, info: ParameterInfo, lower_bound: float | None) -> Constraint:
    if lower_bound is None:
        return info.constraint
    if info.constraint != POSITIVE:
        raise ValueError(
            f"lower bound for {name!r} is not allowed: {name} lies in "
            f"{info.constraint.allowed}; only positive gains take a lower bound"
        )
    return above(lower_bound)


def parameter_constraint(
    system: ClosedLoop, name: str, lower_bound: float | None = None
) -> Constraint:
    """The `Constraint` that keeps parameter ``name`` of ``system`` valid (the one its module
    declares, `ParameterInfo.constraint`), above ``lower_bound`` if one is given (`above`;
    positive gains only).

    Raises:
        ValueError: For a name ``system`` does not declare, or a lower bound on a parameter
            whose set is not the positive gains'.
    """
    return _constraint(name, _declaration(system, name).info, lower_bound)


def _constraints(
    system: ClosedLoop, names: Sequence[str], lower_bounds: Mapping[str, float] | None
) -> list[Constraint]:
    declared = declared_parameters(system)
    bounds = {} if lower_bounds is None else lower_bounds
    constraints = []
    for name in names:
        if name not in declared:
            _declaration(system, name)  # raises, naming it
        constraints.append(_constraint(name, declared[name].info, bounds.get(name)))
    return constraints


def to_constrained(
    system: ClosedLoop,
    names: Sequence[str],
    u: Float[Array, " n"],
    lower_bounds: Mapping[str, float] | None = None,
) -> dict[str, Array]:
    """Map the unconstrained vector ``u`` to named gains, entry ``i`` to ``names[i]``, each by
    the constraint ``system`` declares for it (`parameter_constraint`).

    Reads only the structure of ``system``: ``u`` may be traced (inside ``jit``).
    """
    constraints = _constraints(system, names, lower_bounds)
    return {
        name: constraint.to_constrained(u[i])
        for i, (name, constraint) in enumerate(zip(names, constraints, strict=True))
    }


def to_unconstrained(
    system: ClosedLoop,
    names: Sequence[str],
    values: Mapping[str, ArrayLike],
    lower_bounds: Mapping[str, float] | None = None,
) -> Array:
    """Inverse of `to_constrained`; raises ``ValueError`` for a value outside its set."""
    bounds = {} if lower_bounds is None else lower_bounds
    entries = []
    for name, constraint in zip(names, _constraints(system, names, bounds), strict=True):
        value = np.asarray(values[name], dtype=float)
        shown = repr(float(value)) if value.shape == () else np.array2string(value)
        if value.shape != ():
            raise ValueError(f"{name} = {shown} cannot be tuned: it must be one number")
        bound = bounds.get(name)
        if bound is not None and not value > bound * (1 + INTERVAL_MARGIN):
            raise ValueError(
                f"{name} = {shown} cannot be tuned: it starts at or below its lower bound "
                f"{bound:.6g} (TuneConfig.lower_bounds; by default the switching gain's bound "
                "is the plant's disturbance bound). Start above the bound, or pass "
                "lower_bounds={} (ptsmc tune --lower-bounds none) to tune without it"
            )
        u = np.asarray(constraint.to_unconstrained(jnp.asarray(value, dtype=float)))
        if not np.isfinite(u):
            raise ValueError(
                f"{name} = {shown} cannot be tuned: under its reparametrisation it must lie "
                f"in {constraint.allowed}. To keep {name} at this value, leave it out of the "
                "tuned parameters (TuneConfig.parameters, ptsmc tune --parameters)"
            )
        entries.append(u)
    return jnp.asarray(np.stack(entries) if entries else np.zeros((0,)), dtype=float)


def resolve_lower_bounds(
    system: ClosedLoop, names: Sequence[str], lower_bounds: Mapping[str, float] | None
) -> dict[str, float]:
    """The lower bounds `tune` keeps for the tuned ``names``.

    ``None`` (the default of `TuneConfig`): the switching gain (`switching_gain_name`: ``K``
    of (25), ``D2`` of (51)) stays above the plant's disturbance bound ``ell`` of Assumption 1
    (``disturbance_bound``, 22.2 for the arm with friction), the least that (39)-(40) ask
    of it, if it is tuned and ``ell`` is positive and finite. A mapping names the bounds
    (``{}``: none); each name must be tuned, each bound finite and >= 0, and only positive
    gains take one.
    """
    if lower_bounds is None:
        name = switching_gain_name(system)
        ell = float(system.nominal_plant.disturbance_bound())
        if name is not None and name in names and 0 < ell < math.inf:
            return {name: ell}
        return {}
    bounds = {}
    for name, bound in lower_bounds.items():
        if name not in names:
            raise ValueError(
                f"lower bound given for {name!r}, which is not tuned; tuned: {list(names)}"
            )
        check_nonnegative(f"lower bound of {name}", bound)
        if not math.isfinite(float(bound)):
            raise ValueError(f"lower bound of {name} = {bound!r} is not allowed: it must be finite")
        parameter_constraint(system, name, float(bound))
        bounds[name] = float(bound)
    return bounds


def resolve_parameters(system: ClosedLoop, parameters: Sequence[str] | None) -> tuple[str, ...]:
    """The names `tune` tunes for ``system``: ``None`` gives those declared tuned by default
    (`ParameterInfo.tuned_by_default`), in the order of `parameter_names`.

    Raises:
        ValueError: For a name ``system`` does not declare, one declared fixed (with the
            reason it declares: ``T1``, ``T2`` are the predefined times of (24)), a name
            given twice, or no name.
    """
    declared = declared_parameters(system)
    if parameters is None:
        return tuple(
            name for name, d in declared.items() if d.info.tuned_by_default and d.info.fixed is None
        )
    names = tuple(parameters)
    fixed = sorted(n for n in set(names) if n in declared and declared[n].info.fixed is not None)
    if fixed:
        reasons = sorted({str(declared[n].info.fixed) for n in fixed})
        raise ValueError(f"parameter(s) {fixed} cannot be tuned: {'; '.join(reasons)}")
    unknown = sorted(set(names) - set(declared))
    if unknown:
        tunable = [n for n, d in declared.items() if d.info.fixed is None]
        raise ValueError(
            f"unknown parameter name(s) {unknown} for controller {controller_name(system)!r}; "
            f"tunable: {tunable}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"parameters = {list(names)} names a parameter twice")
    if not names:
        raise ValueError("parameters is empty: name at least one parameter to tune")
    return names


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
