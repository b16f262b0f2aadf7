"""Scenarios: everything that may differ between the trajectories of one batch.

A scenario is an initial state and values of named leaves of the closed loop: the *true*
plant (``plant.mass``, ``plant.friction.coulomb``, ...), the external disturbance
(``disturbance.amplitude``), the reference (``reference.amplitude``), the controller's gains
(``controller.reaching_law.K``), the actuator (``actuator.limit``) and the sampled-data
implementation (``sampling.period``, ``sampling.noise``). A leaf is named by its dotted path
as ``print(system)`` shows it (``disturbance.terms[0].amplitude`` inside a sum).

The controller's *model* stays nominal: a sweep that varies a leaf of ``plant`` first fixes
``system.model`` to the nominal plant (`with_nominal_model`), so the ``g`` the controller
divides by, the plant inside `ExactModel` and the bound behind K's lower bound keep their
nominal values and the mismatch between model and truth is what the sweep measures. Name
``model.mass`` to vary the model as well.

Samplers map an index to a scenario and nothing else (docs/sweeps.md): the initial-state
samplers of `ptsmc_jax._scenarios._samplers`, and a `ParameterSampler` of named ranges with a
uniform (``random``), Sobol, Latin-hypercube or grid design; `ScenarioSampler` is their product.
"""

import dataclasses
import difflib
import functools
import math
import re
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._core._validation import check_integer, check_real
from .._physics._implementation import hold_steps
from ._samplers import AbstractSampler, uniform_samples

Design = Literal["random", "sobol", "lhs", "grid"]
DESIGNS: tuple[str, ...] = ("random", "sobol", "lhs", "grid")

# --------------------------------------------------------------------------- leaves by path

_STEP = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]|\.(\d+)")


def _parse_path(name: str) -> list[str | int]:
    if not isinstance(name, str) or not name:
        raise ValueError(
            f"leaf name {name!r} is not allowed: give a dotted path such as plant.mass"
        )
    steps: list[str | int] = []
    position = 0
    while position < len(name):
        match = _STEP.match(name, position)
        if match is None or (position == 0 and name.startswith(".")):
            raise ValueError(
                f"leaf name {name!r} is not allowed: give a dotted path such as plant.mass or "
                "disturbance.terms[0].amplitude"
            )
        attribute, index, dotted_index = match.groups()
        steps.append(attribute if attribute is not None else int(index or dotted_index))
        position = match.end()
    return steps


def _format_path(steps: Sequence[Any]) -> str:
    text = ""
    for step in steps:
        text += f"[{step}]" if isinstance(step, int) else (f".{step}" if text else str(step))
    return text


def leaf_paths(system: Any) -> dict[str, Array]:
    """Every array leaf of ``system`` by its dotted path (``plant.mass``, ...)."""
    paths = {}
    for key_path, leaf in jax.tree_util.tree_flatten_with_path(system)[0]:
        if not eqx.is_array(leaf):
            continue
        steps: list[str | int] = []
        for key in key_path:
            if isinstance(key, jax.tree_util.GetAttrKey):
                steps.append(key.name)
            elif isinstance(key, jax.tree_util.SequenceKey):
                steps.append(key.idx)
            else:  # a dict key: not addressable by a dotted path
                steps = []
                break
        if steps:
            paths[_format_path(steps)] = leaf
    return paths


def _static_field(node: Any, attribute: str) -> bool:
    if not dataclasses.is_dataclass(node):
        return False
    for field in dataclasses.fields(node):
        if field.name == attribute:
            return bool(field.metadata.get("static", False))
    return False


def check_leaf_name(system: Any, name: str) -> str:
    """The canonical path of the scalar array leaf ``name`` of ``system``; ``ValueError``
    naming it for an unknown path, a static field, a sub-module or a non-scalar leaf."""
    steps = _parse_path(name)
    canonical = _format_path(steps)
    paths = leaf_paths(system)
    if canonical in paths:
        if np.shape(paths[canonical]) != ():
            raise ValueError(
                f"leaf {name!r} has shape {np.shape(paths[canonical])}: only scalar leaves can "
                "be varied"
            )
        return canonical
    node: Any = system
    for depth, step in enumerate(steps):
        where = _format_path(steps[:depth]) or type(system).__name__
        if isinstance(step, int):
            if not isinstance(node, list | tuple) or step >= len(node):
                break
            node = node[step]
            continue
        if _static_field(node, step):
            raise ValueError(
                f"leaf {name!r} is not allowed: {step} of {where} is a static field (it fixes "
                "the shape of the computation), not an array leaf that can vary per scenario"
            )
        if not hasattr(node, step) or not dataclasses.is_dataclass(node):
            break
        node = getattr(node, step)
    else:
        inside = sorted(
            path
            for path in paths
            if path.startswith(canonical + ".") or path.startswith(canonical + "[")
        )
        if inside:
            raise ValueError(
                f"leaf {name!r} is not allowed: it is a module, not a leaf; its leaves are "
                f"{', '.join(inside[:8])}{', ...' if len(inside) > 8 else ''}"
            )
        raise ValueError(f"leaf {name!r} is not allowed: it is not an array leaf of the system")
    close = difflib.get_close_matches(canonical, list(paths), n=3, cutoff=0.6)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    scalar = [path for path, leaf in paths.items() if np.shape(leaf) == ()]
    shown = ", ".join(path for path in scalar if not path.startswith("approximator."))
    raise ValueError(
        f"leaf {name!r} is not allowed: the system has no leaf of that name{hint} "
        f"(scalar leaves: {shown})"
    )


def check_leaf_value(system: Any, name: str, value: float) -> None:
    """Raise ``ValueError`` if the module that holds leaf ``name`` refuses ``value`` (a
    negative mass, a zero threshold): the module is rebuilt with it, so its own checks run."""
    steps = _parse_path(name)
    parent = _getter(steps[:-1])(system)
    attribute = steps[-1]
    if isinstance(attribute, int) or not dataclasses.is_dataclass(parent):
        return
    try:
        dataclasses.replace(parent, **{attribute: value})  # pyright: ignore[reportArgumentType]
    except TypeError:  # a module with its own __init__: nothing to check here
        return
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None


def _getter(steps: Sequence[str | int]):
    def get(tree):
        for step in steps:
            tree = tree[step] if isinstance(step, int) else getattr(tree, step)
        return tree

    return get


def set_leaves(system: Any, values: Mapping[str, Any]) -> Any:
    """``system`` with the leaves named in ``values`` replaced (each cast to the leaf's
    dtype; traceable, so it runs per scenario under ``vmap``)."""
    if not values:
        return system
    getters = [_getter(_parse_path(name)) for name in values]
    old = [getter(system) for getter in getters]
    new = [
        jnp.asarray(value, dtype=jnp.asarray(leaf).dtype)
        for value, leaf in zip(values.values(), old, strict=True)
    ]
    return eqx.tree_at(lambda tree: [getter(tree) for getter in getters], system, new)


def seed_paths(system: Any) -> tuple[str, ...]:
    """The integer leaves named ``seed`` (random disturbances, measurement noise): a scenario
    combines each with its own seed, so every trajectory has its own reproducible noise."""
    return tuple(
        path
        for path, leaf in leaf_paths(system).items()
        if (path == "seed" or path.endswith(".seed")) and jnp.issubdtype(leaf.dtype, jnp.integer)
    )


def with_scenario_seed(system: Any, seed: Any) -> Any:
    """``system`` with every `seed_paths` leaf replaced by ``leaf XOR seed`` (traceable)."""
    paths = seed_paths(system)
    if not paths:
        return system
    current = leaf_paths(system)
    return set_leaves(
        system,
        {
            path: jnp.bitwise_xor(current[path], jnp.asarray(seed).astype(current[path].dtype))
            for path in paths
        },
    )


def with_nominal_model(system: Any) -> Any:
    """``system`` with ``model`` fixed to its nominal plant (``model = plant`` where unset), so
    that varying ``plant.*`` changes the truth and not the controller's model."""
    if getattr(system, "model", None) is None and hasattr(system, "plant"):
        return eqx.tree_at(
            lambda loop: loop.model, system, system.plant, is_leaf=lambda x: x is None
        )
    return system


# ------------------------------------------------------------------------------------ ranges


@dataclasses.dataclass(frozen=True)
class ParameterRange:
    """A leaf varied over ``[low, high]``, uniformly or, with ``log=True``, log-uniformly
    (``0 < low``). ``low == high`` pins the leaf to that value."""

    name: str
    low: float
    high: float
    log: bool = False

    def __post_init__(self):
        _parse_path(self.name)
        check_real(f"{self.name} low", self.low)
        check_real(f"{self.name} high", self.high)
        low, high = float(self.low), float(self.high)
        if not (math.isfinite(low) and math.isfinite(high)):
            raise ValueError(
                f"range of {self.name} = {low}:{high} is not allowed: give finite numbers"
            )
        if low > high:
            raise ValueError(
                f"range of {self.name} = {low}:{high} is not allowed: LOW must not exceed HIGH"
            )
        if self.log and not low > 0:
            raise ValueError(
                f"range of {self.name} = {low}:{high}:log is not allowed: a log range needs "
                "0 < LOW (it cannot pass through or below zero)"
            )

    def scale(self, u: np.ndarray) -> np.ndarray:
        """Map uniforms in ``[0, 1]`` onto the range (in log space for a log range)."""
        if self.log:
            log_low, log_high = math.log(self.low), math.log(self.high)
            return np.exp(log_low + (log_high - log_low) * u)
        return self.low + (self.high - self.low) * u

    def describe(self) -> dict[str, Any]:
        """``{"low", "high", "scale"}`` for meta.json."""
        return {
            "low": float(self.low),
            "high": float(self.high),
            "scale": "log" if self.log else "linear",
        }


def parse_range(text: str) -> ParameterRange:
    """``NAME=LOW:HIGH`` or ``NAME=LOW:HIGH:log`` (the ``--vary`` syntax), or ``NAME=VALUE``."""
    if not isinstance(text, str) or "=" not in text:
        raise ValueError(
            f"--vary {text!r} is not allowed: write NAME=LOW:HIGH or NAME=LOW:HIGH:log"
        )
    name, _, spec = text.partition("=")
    parts = spec.split(":")
    log = False
    if parts and parts[-1] == "log":
        log, parts = True, parts[:-1]
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2:
        raise ValueError(
            f"--vary {text!r} is not allowed: write NAME=LOW:HIGH or NAME=LOW:HIGH:log"
        )
    try:
        low, high = (float(part) for part in parts)
    except ValueError:
        raise ValueError(f"--vary {text!r} is not allowed: LOW and HIGH must be numbers") from None
    return ParameterRange(name.strip(), low, high, log)


# ---------------------------------------------------------------------------------- samplers


def _stream_uniforms(seed: int, indices: np.ndarray, dims: int, stream: int) -> np.ndarray:
    """``dims`` independent uniforms per index, from streams ``stream, stream + 1, ...``
    (two uniforms each) that differ from the initial-state samplers' stream 0."""
    columns = [uniform_samples(seed, indices, stream=stream + j) for j in range((dims + 1) // 2)]
    return np.concatenate(columns, axis=1)[:, :dims] if columns else np.zeros((len(indices), 0))


@functools.lru_cache(maxsize=4)
def _latin_hypercube(dims: int, seed: int, n: int) -> np.ndarray:
    from scipy.stats import qmc

    return qmc.LatinHypercube(d=dims, rng=seed).random(n)


def _sobol(dims: int, seed: int, indices: np.ndarray) -> np.ndarray:
    from scipy.stats import qmc

    start, stop = int(indices.min()), int(indices.max()) + 1
    engine = qmc.Sobol(d=dims, scramble=True, rng=seed)
    if start:
        engine.fast_forward(start)
    with warnings.catch_warnings():  # balance needs n = 2^m; any n is still low-discrepancy
        warnings.simplefilter("ignore", UserWarning)
        points = engine.random(stop - start)
    return points[indices - start]


@dataclasses.dataclass(frozen=True)
class ParameterSampler:
    """Values of named leaves per scenario index, from ``ranges`` and a ``design``:

    - ``random``: independent uniforms per index and range (threefry, from ``(seed, i)``);
    - ``sobol``: a scrambled Sobol sequence (``scipy.stats.qmc.Sobol``), point ``i``;
    - ``lhs``: a Latin hypercube of all ``n`` points (``scipy.stats.qmc.LatinHypercube``);
    - ``grid``: ``points`` values per range, both ends included, every combination (the
      first range slowest), each repeated ``repeats`` times in a row, so ``n`` must be
      ``repeats * points^len(ranges)`` (a heat map with ``repeats`` initial states per cell).
    """

    ranges: tuple[ParameterRange, ...]
    design: Design = "random"
    points: int | None = None
    repeats: int = 1

    def __post_init__(self):
        object.__setattr__(self, "ranges", tuple(self.ranges))
        if not self.ranges:
            raise ValueError("ranges is empty: give at least one ParameterRange")
        names = [r.name for r in self.ranges]
        if len(set(names)) != len(names):
            raise ValueError(f"ranges = {names} is not allowed: each leaf may be varied once")
        if self.design not in DESIGNS:
            raise ValueError(f"design = {self.design!r} is not allowed: use one of {DESIGNS}")
        check_integer("repeats", self.repeats, lower=1)
        if self.design == "grid":
            if self.points is None:
                raise ValueError("design = 'grid' needs points (values per range), e.g. points=8")
            check_integer("points", self.points, lower=1)
        elif self.points is not None:
            raise ValueError(f"points = {self.points!r} is only allowed with design = 'grid'")

    @property
    def names(self) -> tuple[str, ...]:
        """The varied leaves, in order."""
        return tuple(r.name for r in self.ranges)

    def check_size(self, n: int) -> None:
        """A grid needs ``n = repeats * points^len(ranges)``."""
        check_integer("n", n, lower=1)
        if self.design == "grid":
            assert self.points is not None
            expected = self.repeats * self.points ** len(self.ranges)
            if n != expected:
                raise ValueError(
                    f"N = {n} is not allowed with a grid of {self.points} points over "
                    f"{len(self.ranges)} ranges repeated {self.repeats} times: N must be {expected}"
                )

    def uniforms(self, seed: int, indices: np.ndarray, n: int) -> np.ndarray:
        """Points in the unit cube, shape ``(len(indices), len(ranges))``."""
        dims = len(self.ranges)
        if self.design == "random":
            return _stream_uniforms(seed, indices, dims, stream=1)
        if self.design == "sobol":
            return _sobol(dims, seed, indices)
        if self.design == "lhs":
            return _latin_hypercube(dims, seed, n)[indices]
        assert self.points is not None
        cell = indices // self.repeats
        digits = []
        for _ in range(dims):
            digits.append(cell % self.points)
            cell = cell // self.points
        axis = np.stack(digits[::-1], axis=1).astype(np.float64)
        return axis / (self.points - 1) if self.points > 1 else np.zeros_like(axis)

    def sample(self, seed: int, indices: np.ndarray, n: int) -> dict[str, np.ndarray]:
        """``{name: values}`` of the given indices (of ``n`` in all), float64."""
        indices = np.asarray(indices, dtype=np.int64)
        u = self.uniforms(int(seed), indices, int(n))
        return {r.name: r.scale(u[:, j]) for j, r in enumerate(self.ranges)}

    def describe(self) -> dict[str, Any]:
        """The design and every range, for meta.json."""
        return {
            "design": self.design,
            "points": self.points,
            "repeats": self.repeats,
            "ranges": {r.name: r.describe() for r in self.ranges},
        }


class Scenario(eqx.Module):
    """What one trajectory of a batch has of its own, as a pytree: its ``initial_state`` (in
    ``coordinates``: the plant state, or the tracking error (6) for a sampler that draws
    errors), the values of the varied ``leaves`` of the true loop by dotted path, and its
    own ``seed`` (combined into every ``seed`` leaf: random disturbances, measurement
    noise). A batch of scenarios is the same object with a leading axis on every leaf, as a
    `ScenarioSampler` draws it and as ``vmap`` slices it; `apply_scenario` applies one.
    """

    initial_state: Any
    leaves: dict[str, Any]
    seed: Any
    coordinates: str = eqx.field(static=True, default="state")

    def __len__(self) -> int:
        return int(np.shape(self.initial_state)[0])


def apply_scenario(
    system: Any, scenario: Scenario, *, seeded: bool, t0: float = 0.0
) -> tuple[Any, Any]:
    """``(system, x0)`` of one scenario: ``system`` with the scenario's leaves set
    (`set_leaves`) and, if ``seeded``, its seed combined into every ``seed`` leaf
    (`with_scenario_seed`), and the initial plant state, ``x0 = xd(t0) + e`` for a scenario
    in error coordinates (`ClosedLoop.reference_state` of the scenario's own loop).
    Traceable: it runs per scenario under ``vmap``. The one place a scenario meets a loop."""
    system = set_leaves(system, scenario.leaves)
    if seeded:
        system = with_scenario_seed(system, scenario.seed)
    x0 = scenario.initial_state
    if scenario.coordinates != "state":
        x0 = x0 + system.reference_state(t0, x0.dtype)
    return system, x0


def leaves_as_run(leaves: Mapping[str, Any], dt: float) -> dict[str, Any]:
    """Drawn leaf values (arrays, by path) as the loop runs them at step ``dt``: a varied
    ``sampling.period`` becomes the period that runs, a whole number of steps
    (``SampledData.hold_steps(dt) * dt``); every other leaf as drawn. Sweeps, searches and
    tuning apply and record these values, so a result file says what ran (applying the rounded
    period gives the same number of steps, so the rollout is the same)."""
    run = dict(leaves)
    if "sampling.period" in run:
        period = np.asarray(run["sampling.period"])
        run["sampling.period"] = (hold_steps(period, dt, np) * dt).astype(period.dtype)
    return run


#: The single joint's state: its result files keep the columns they always had.
SINGLE_JOINT_STATE: tuple[str, ...] = ("x1", "x2")


def initial_columns(state_names: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The result-file columns of an initial state and its tracking error: ``<name>_0`` per
    state component, and ``e_<name>_0`` for its error, except for the single joint's
    ``(x1, x2)``, whose error columns stay ``e0`` and ``edot0``."""
    names = tuple(state_names)
    errors = ("e0", "edot0") if names == SINGLE_JOINT_STATE else tuple(f"e_{n}_0" for n in names)
    return tuple(f"{name}_0" for name in names), errors


def scenario_record(
    state_names: Sequence[str], initial_state: Any, leaves: Mapping[str, Any]
) -> dict[str, float]:
    """One scenario as the flat record of the result files (worst.json, a tuning report):
    ``{"<name>_0": value}`` per state component, then the leaves by path."""
    state = np.asarray(initial_state, dtype=np.float64).reshape(-1)
    record = {f"{name}_0": float(value) for name, value in zip(state_names, state, strict=True)}
    return record | {name: float(np.asarray(value)) for name, value in leaves.items()}


def scenario_from_record(
    record: Mapping[str, Any], state_names: Sequence[str]
) -> tuple[np.ndarray, dict[str, float]]:
    """``(initial state, leaves)`` of a `scenario_record`; ``ValueError`` naming a missing
    state component."""
    missing = [f"{name}_0" for name in state_names if f"{name}_0" not in record]
    if missing:
        raise ValueError(
            f"the scenario {dict(record)!r} has no {', '.join(missing)}: it is not a scenario "
            f"of a plant with the state {tuple(state_names)}"
        )
    state = np.asarray([float(record[f"{name}_0"]) for name in state_names], dtype=np.float64)
    names = {f"{name}_0" for name in state_names}
    return state, {key: float(value) for key, value in record.items() if key not in names}


@dataclasses.dataclass(frozen=True)
class ScenarioSampler:
    """The product of an initial-state sampler and (optionally) a `ParameterSampler`: index
    ``i`` gets the initial state ``initial.sample(seed, [i], n)`` and the leaf values
    ``parameters.sample(seed, [i], n)``, from independent streams of the same seed."""

    initial: AbstractSampler
    parameters: ParameterSampler | None = None

    def __post_init__(self):
        if not isinstance(self.initial, AbstractSampler):
            raise ValueError(
                f"initial = {self.initial!r} is not allowed: give an initial-state sampler "
                "(BoxSampler(), LogRadiusSampler(), GridSampler(), FixedState(x0))"
            )
        if self.parameters is not None and not isinstance(self.parameters, ParameterSampler):
            raise ValueError(
                f"parameters = {self.parameters!r} is not allowed: give a ParameterSampler"
            )

    @property
    def names(self) -> tuple[str, ...]:
        """The varied leaves."""
        return () if self.parameters is None else self.parameters.names

    def check_size(self, n: int) -> None:
        """Both factors must be able to draw ``n`` scenarios."""
        self.initial.check_size(n)
        if self.parameters is not None:
            self.parameters.check_size(n)

    def check_system(self, system: Any) -> None:
        """Raise ``ValueError`` unless every varied name is a scalar leaf of ``system`` and
        both ends of its range are values its module accepts."""
        self.initial.check_state_names(system.state_names)
        for name in self.names:
            check_leaf_name(system, name)
        if self.parameters is not None:
            for bounds in self.parameters.ranges:
                for value in {float(bounds.low), float(bounds.high)}:
                    check_leaf_value(system, bounds.name, value)

    def sample(self, seed: int, indices: np.ndarray, n: int) -> Scenario:
        """The scenarios of ``indices`` (of ``n``), as one batched `Scenario` of NumPy
        arrays."""
        points = self.initial.sample(seed, indices, n)
        parameters = {} if self.parameters is None else self.parameters.sample(seed, indices, n)
        bits = uniform_samples(seed, np.asarray(indices, dtype=np.int64), stream=0x5EED)[:, 0]
        seeds = (bits * 2.0**31).astype(np.int64).astype(np.int32)
        return Scenario(points, parameters, seeds, self.initial.coordinates)

    def describe(self) -> dict[str, Any]:
        """Both factors, for meta.json."""
        return {
            "initial": self.initial.describe(),
            "parameters": None if self.parameters is None else self.parameters.describe(),
        }


def as_scenario_sampler(sampler: Any) -> ScenarioSampler:
    """A `ScenarioSampler` from one (as is) or from an initial-state sampler alone."""
    if isinstance(sampler, ScenarioSampler):
        return sampler
    return ScenarioSampler(sampler)
