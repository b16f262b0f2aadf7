"""Initial-state samplers for Monte-Carlo sweeps: box, log-radius and grid.

Every sampler maps the index ``i`` of an initial state to a point, and nothing else: sample
``i`` is drawn from its own key ``fold_in(key(seed), i)`` (threefry, integer arithmetic), and
the uniform bits are turned into numbers with NumPy in float64 on the host. So the points are
the same whatever the chunk size, the number of devices or processes, or the order in which
chunks are computed, which is what makes an interrupted sweep resumable (docs/sweeps.md).
"""

import abc
import functools
import math
from collections.abc import Mapping
from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._core._validation import check_integer, check_interval, check_positive, check_real

Coordinates = Literal["state", "error"]

# 2^-53: turns 53 random bits into a float64 in [0, 1) exactly (NumPy's own construction).
_TWO_TO_MINUS_53 = 1.0 / 9007199254740992.0


@functools.partial(jax.jit, static_argnums=3)
def _bits(key_data: jax.Array, high: jax.Array, low: jax.Array, words: int) -> jax.Array:
    key = jax.random.wrap_key_data(key_data, impl="threefry2x32")
    return _bits_of(key, high, low, words)


@functools.partial(jax.jit, static_argnums=4)
def _stream_bits(
    key_data: jax.Array, stream: jax.Array, high: jax.Array, low: jax.Array, words: int
):
    key = jax.random.fold_in(jax.random.wrap_key_data(key_data, impl="threefry2x32"), stream)
    return _bits_of(key, high, low, words)


def _bits_of(key: jax.Array, high: jax.Array, low: jax.Array, words: int) -> jax.Array:

    def one(high, low):
        subkey = jax.random.fold_in(jax.random.fold_in(key, high), low)
        return jax.random.bits(subkey, (max(words, 4),), dtype=jnp.uint32)

    return jax.vmap(one)(high, low)


def uniform_samples(
    seed: int, indices: np.ndarray, *, stream: int = 0, count: int = 2
) -> np.ndarray:
    """``count`` float64 uniforms in ``[0, 1)`` per index, shape ``(len(indices), count)``
    (two by default, one per component of a two-component state).

    Sample ``i`` depends only on ``(seed, i)``: it comes from the key ``fold_in(key(seed), i)``
    (the index is folded in as two 31-bit halves, so any non-negative ``int64`` index works,
    with or without ``jax_enable_x64``). ``stream > 0`` draws from the independent key
    ``fold_in(key(seed), stream)`` instead (the scenario parameters' and seeds' streams);
    stream 0 is what the initial-state samplers draw.
    """
    indices = np.asarray(indices, dtype=np.int64)
    high = (indices >> 31).astype(np.uint32)
    low = (indices & 0x7FFFFFFF).astype(np.uint32)
    key_data = jax.random.key_data(jax.random.key(int(seed), impl="threefry2x32"))
    words = 2 * max(int(count), 1)  # two 32-bit words per 53-bit uniform
    if stream:
        stream_id = np.asarray(stream, dtype=np.uint32)
        bits = np.asarray(_stream_bits(key_data, stream_id, high, low, words), dtype=np.uint64)
    else:
        bits = np.asarray(_bits(key_data, high, low, words), dtype=np.uint64)
    high_bits, low_bits = bits[:, 0::2] >> np.uint64(5), bits[:, 1::2] >> np.uint64(6)
    uniforms = (high_bits * np.uint64(67108864) + low_bits).astype(np.float64) * _TWO_TO_MINUS_53
    return uniforms[:, : int(count)]


def _check_range(name: str, bounds: tuple[float, float]) -> None:
    pair = not isinstance(bounds, str | bytes) and hasattr(bounds, "__len__")
    if not pair or len(bounds) != 2:
        raise ValueError(f"{name} = {bounds!r} is not allowed: give two finite numbers A B")
    for i, bound in enumerate(bounds):
        check_real(f"{name}[{i}]", bound)
    if not all(math.isfinite(float(b)) for b in bounds):
        raise ValueError(f"{name} = {bounds!r} is not allowed: give two finite numbers A B")
    if not float(bounds[0]) < float(bounds[1]):
        raise ValueError(f"{name} = {tuple(bounds)!r} is not allowed: it needs A < B")


class AbstractSampler(eqx.Module):
    """Maps state indices to initial points, deterministically from a seed.

    ``coordinates`` says what the two columns are: ``"state"`` (the plant state
    ``(x1(0), x2(0))``) or ``"error"`` (the tracking error ``(e(0), e'(0))`` of (6)); the sweep
    converts one into the other with the reference at ``t0``: ``x = xd(t0) + e``,
    ``x2 = xd'(t0) + e'``.
    """

    coordinates: eqx.AbstractClassVar[Coordinates]

    @abc.abstractmethod
    def sample(self, seed: int, indices: np.ndarray, n: int) -> np.ndarray:
        """The points of the given indices (of ``n`` in all), shape ``(len(indices), 2)``.

        ``seed`` is an integer >= 0, ``n`` a size the sampler can draw (`check_size`) and
        ``indices`` a one-dimensional array of integers in ``[0, n)``; other values raise
        ``ValueError``.
        """

    def _check_sample(self, seed: int, indices: np.ndarray, n: int) -> np.ndarray:
        """Check the arguments of `sample`; return ``indices`` as an array."""
        check_integer("seed", seed, lower=0)
        self.check_size(n)
        try:
            array = np.asarray(indices)
        except (TypeError, ValueError):
            array = None
        if array is None or array.ndim != 1 or array.dtype.kind not in "iu":
            shown = repr(indices)
            shown = shown if len(shown) <= 80 else shown[:77] + "..."
            raise ValueError(
                f"indices = {shown} is not allowed: indices must be a one-dimensional "
                "array of integers, e.g. np.arange(n)"
            )
        if array.size:
            check_interval("indices", array, lower=0, upper=n, lower_open=False)
        return array

    def check_size(self, n: int) -> None:
        """Raise ``ValueError`` if the sampler cannot draw ``n`` points."""
        check_integer("n", n, lower=1)

    def check_state_names(self, names: tuple[str, ...]) -> None:
        """Raise ``ValueError`` unless its points have one component per name of the plant's
        state (`AbstractPlant.state_names`); a sampler that cannot tell accepts any."""

    def describe(self) -> dict:
        """The sampler as JSON-friendly data (saved in meta.json)."""
        fields = {name: getattr(self, name) for name in self.__dataclass_fields__}
        return {"sampler": self.name(), "coordinates": self.coordinates, **fields}

    @classmethod
    def name(cls) -> str:
        """The sampler's name on the command line."""
        return _NAMES[cls]


#: The single joint's default box: the region ``[-1.5, 1.5] x [-3, 3]`` covered by the
#: default ENN's centres (``ENN_BOX`` of the paper example), where the network can learn ``f``.
_DEFAULT_RANGES: dict[str, tuple[float, float]] = {"x1": (-1.5, 1.5), "x2": (-3.0, 3.0)}


def _named_ranges(
    x1_range: tuple[float, float] | None,
    x2_range: tuple[float, float] | None,
    ranges: Mapping[str, tuple[float, float]] | None,
) -> tuple[tuple[str, tuple[float, float]], ...]:
    """The ranges of a box or grid sampler by state component: ``ranges``, or the single
    joint's spellings ``x1_range`` and ``x2_range`` (each defaulting to the default box)."""
    if ranges is None:
        chosen = {
            "x1": _DEFAULT_RANGES["x1"] if x1_range is None else x1_range,
            "x2": _DEFAULT_RANGES["x2"] if x2_range is None else x2_range,
        }
        return tuple(chosen.items())
    if x1_range is not None or x2_range is not None:
        raise ValueError(
            "ranges and x1_range/x2_range are not allowed together: x1_range and x2_range are "
            "the single joint's spellings of ranges={'x1': ..., 'x2': ...}"
        )
    if not isinstance(ranges, Mapping) or not ranges:
        raise ValueError(
            f"ranges = {ranges!r} is not allowed: give one (LOW, HIGH) per state component "
            "by name, e.g. {'x1': (-1.5, 1.5), 'x2': (-3.0, 3.0)}"
        )
    for name in ranges:
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"ranges key {name!r} is not allowed: name a state component")
    return tuple(ranges.items())


class _NamedBox(AbstractSampler):
    """A sampler over a box of plant states with one ``(low, high)`` range per named state
    component, in the plant's order (`AbstractPlant.state_names`)."""

    ranges: eqx.AbstractVar[tuple[tuple[str, tuple[float, float]], ...]]
    coordinates: ClassVar[Coordinates] = "state"

    def __check_init__(self):
        for name, bounds in self.ranges:
            _check_range(f"{name}_range", bounds)

    @property
    def names(self) -> tuple[str, ...]:
        """The state components it draws, in order."""
        return tuple(name for name, _ in self.ranges)

    def range_of(self, name: str) -> tuple[float, float]:
        """The ``(low, high)`` range of the component ``name``."""
        return dict(self.ranges)[name]

    @property
    def x1_range(self) -> tuple[float, float]:
        """The range of ``x1`` (the single joint's position)."""
        return self.range_of("x1")

    @property
    def x2_range(self) -> tuple[float, float]:
        """The range of ``x2`` (the single joint's velocity)."""
        return self.range_of("x2")

    def check_state_names(self, names: tuple[str, ...]) -> None:
        """Its components must be the plant's, in the plant's order."""
        if self.names != tuple(names):
            raise ValueError(
                f"the {self.name()} sampler draws the components {self.names}, but the "
                f"plant's state is {tuple(names)}: give one range per component, e.g. "
                f"ranges={{{', '.join(repr(n) + ': (LOW, HIGH)' for n in names)}}}"
            )

    def describe(self) -> dict:
        """The sampler as JSON-friendly data: ``{name}_range`` per component."""
        fields = {f"{name}_range": bounds for name, bounds in self.ranges}
        return {"sampler": self.name(), "coordinates": self.coordinates, **fields}


class BoxSampler(_NamedBox):
    """Plant states uniform in a box: one ``(low, high)`` range per state component,
    ``ranges={"x1": (-1.5, 1.5), "x2": (-3.0, 3.0)}`` (any plant: the names are the plant's
    `state_names`), or, for the single joint, ``x1_range x x2_range``.

    Default box: the region ``[-1.5, 1.5] x [-3, 3]`` covered by the default ENN's centres
    (``ENN_BOX`` of the paper example), where the network can learn ``f``.
    """

    ranges: tuple[tuple[str, tuple[float, float]], ...]

    def __init__(
        self,
        x1_range: tuple[float, float] | None = None,
        x2_range: tuple[float, float] | None = None,
        *,
        ranges: Mapping[str, tuple[float, float]] | None = None,
    ):
        self.ranges = _named_ranges(x1_range, x2_range, ranges)

    def sample(self, seed: int, indices: np.ndarray, n: int) -> np.ndarray:
        """``lower + (upper - lower) * U`` per axis."""
        indices = self._check_sample(seed, indices, n)
        u = uniform_samples(seed, indices, count=len(self.ranges))
        lower = np.array([bounds[0] for _, bounds in self.ranges], dtype=np.float64)
        upper = np.array([bounds[1] for _, bounds in self.ranges], dtype=np.float64)
        return lower + (upper - lower) * u


class LogRadiusSampler(AbstractSampler):
    """Tracking errors ``(e(0), e'(0)) = r (cos theta, sin theta)``, ``log r`` and ``theta``
    uniform: ``r`` log-uniform in ``[radius_min, radius_max)``, ``theta`` uniform in
    ``[0, 2 pi)``. Every decade of ``|(e(0), e'(0))|`` gets the same share of the states,
    so six or more decades are covered evenly.
    """

    radius_min: float = 1e-3
    radius_max: float = 1e3
    coordinates: ClassVar[Coordinates] = "error"

    def __check_init__(self):
        check_real("radius_min", self.radius_min)
        check_real("radius_max", self.radius_max)
        check_positive("radius_min", self.radius_min)
        check_positive("radius_max", self.radius_max)
        if not float(self.radius_min) < float(self.radius_max):
            raise ValueError(
                f"radius_min = {self.radius_min!r} and radius_max = {self.radius_max!r} are "
                "not allowed: radius_min must be smaller than radius_max"
            )

    def check_state_names(self, names: tuple[str, ...]) -> None:
        """Its errors ``(e, e')`` are polar draws of two components: the plant's state must
        have two (a plant of the form (5))."""
        if len(names) != 2:
            raise ValueError(
                f"the log-radius sampler draws two-component errors (e, e'), but the plant's "
                f"state is {tuple(names)}: use BoxSampler(ranges=...) or FixedState(x0)"
            )

    def sample(self, seed: int, indices: np.ndarray, n: int) -> np.ndarray:
        """``r = radius_min (radius_max / radius_min)^U1``, ``theta = 2 pi U2``."""
        indices = self._check_sample(seed, indices, n)
        u = uniform_samples(seed, indices)
        log_min, log_max = math.log(self.radius_min), math.log(self.radius_max)
        radius = np.exp(log_min + (log_max - log_min) * u[:, 0])
        angle = 2.0 * np.pi * u[:, 1]
        return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)


class GridSampler(_NamedBox):
    """Plant states on the regular grid of ``m`` points per component over the box (``N =
    m^d`` for ``d`` components), both ends included, ordered row by row (the first component
    slowest; for the single joint ``x1`` slowest). The seed is not used.
    """

    ranges: tuple[tuple[str, tuple[float, float]], ...]

    def __init__(
        self,
        x1_range: tuple[float, float] | None = None,
        x2_range: tuple[float, float] | None = None,
        *,
        ranges: Mapping[str, tuple[float, float]] | None = None,
    ):
        self.ranges = _named_ranges(x1_range, x2_range, ranges)

    def _side(self, n: int) -> int:
        dims = len(self.ranges)
        side = round(n ** (1.0 / dims))
        for candidate in (side - 1, side, side + 1):
            if candidate >= 1 and candidate**dims == n:
                return candidate
        return 0

    def check_size(self, n: int) -> None:
        """``N`` must be a perfect power ``m^d``."""
        super().check_size(n)
        dims = len(self.ranges)
        if self._side(n) == 0:
            side = math.isqrt(n) if dims == 2 else max(1, int(n ** (1.0 / dims)))
            power = "perfect square m^2" if dims == 2 else f"perfect power m^{dims}"
            raise ValueError(
                f"N = {n} is not allowed with the grid sampler: N must be a {power} "
                f"(m points per axis), e.g. {side**dims} or {(side + 1) ** dims}"
            )

    def sample(self, seed: int, indices: np.ndarray, n: int) -> np.ndarray:
        """Point ``i`` has the mixed-radix digits of ``i`` in base ``m`` as its axis indices,
        on ``linspace`` axes (for two components ``(x1[i // m], x2[i % m])``)."""
        indices = np.asarray(self._check_sample(seed, indices, n), dtype=np.int64)
        side = self._side(n)
        axis = lambda bounds, j: (
            bounds[0] + (bounds[1] - bounds[0]) * j / (side - 1) if side > 1 else bounds[0]
        )
        digits, rest = [], indices
        for _ in self.ranges:
            digits.append(rest % side)
            rest = rest // side
        digits.reverse()  # the first component varies slowest
        return np.stack(
            [
                np.broadcast_to(axis(bounds, digit.astype(np.float64)), indices.shape)
                for (_, bounds), digit in zip(self.ranges, digits, strict=True)
            ],
            axis=-1,
        ).astype(np.float64)


class FixedState(AbstractSampler):
    """Every scenario starts from the same plant state ``x0`` (a pure parameter sweep)."""

    x0: tuple[float, ...] = (0.5235987755982988, 0.0)
    coordinates: ClassVar[Coordinates] = "state"

    def __check_init__(self):
        pair = not isinstance(self.x0, str | bytes) and hasattr(self.x0, "__len__")
        if not pair or len(self.x0) < 1:
            raise ValueError(f"x0 = {self.x0!r} is not allowed: give the initial state X1,X2")
        for i, value in enumerate(self.x0):
            check_real(f"x0[{i}]", value)
            if not math.isfinite(float(value)):
                raise ValueError(f"x0 = {self.x0!r} is not allowed: x0 must be finite")

    def check_state_names(self, names: tuple[str, ...]) -> None:
        """``x0`` must have one value per component of the plant's state."""
        if len(self.x0) != len(names):
            raise ValueError(
                f"x0 = {tuple(self.x0)!r} is not allowed: the plant's state {tuple(names)} has "
                f"{len(names)} components"
            )

    def sample(self, seed: int, indices: np.ndarray, n: int) -> np.ndarray:
        """``x0`` for every index."""
        indices = self._check_sample(seed, indices, n)
        state = np.asarray(self.x0, dtype=np.float64)
        return np.broadcast_to(state, (len(indices), state.shape[0])).copy()


_NAMES: dict[type, str] = {
    BoxSampler: "box",
    LogRadiusSampler: "log-radius",
    GridSampler: "grid",
    FixedState: "fixed",
}
#: Command-line name -> sampler class.
SAMPLERS: dict[str, type[AbstractSampler]] = {
    name: cls for cls, name in _NAMES.items() if cls is not FixedState
}


def make_sampler(
    name: str,
    *,
    x1_range: tuple[float, float] | None = None,
    x2_range: tuple[float, float] | None = None,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    radius_min: float | None = None,
    radius_max: float | None = None,
) -> AbstractSampler:
    """The sampler called ``name`` (``box``, ``log-radius``, ``grid``) with the given options:
    the box's ``ranges`` by state component (``--x0-range NAME=LOW:HIGH``), or the single
    joint's ``x1_range`` and ``x2_range``, or the log-radius sampler's radii.

    Options that do not apply to the sampler raise ``ValueError`` rather than being ignored.
    """
    if name not in SAMPLERS:
        raise ValueError(f"sampler = {name!r} is not allowed: use one of {sorted(SAMPLERS)}")
    given = {
        "x1_range": x1_range,
        "x2_range": x2_range,
        "x0_range": ranges,
        "radius_min": radius_min,
        "radius_max": radius_max,
    }
    own = ("radius_min", "radius_max") if name == "log-radius" else ("x1_range", "x2_range")
    own = own if name == "log-radius" else (*own, "x0_range")
    stray = ["--" + key.replace("_", "-") for key, v in given.items() if v is not None]
    stray = [flag for flag in stray if flag[2:].replace("-", "_") not in own]
    if stray:
        allowed = " and ".join("--" + key.replace("_", "-") for key in own)
        raise ValueError(
            f"{' and '.join(stray)} cannot be used with the {name} sampler (it takes {allowed})"
        )
    # The values are checked before float() converts them (float('a') would name nothing);
    # the samplers check them again, as they do for any caller.
    if name == "log-radius":
        radii = {"radius_min": radius_min, "radius_max": radius_max}
        for key, value in radii.items():
            if value is not None:
                check_real(key, value)
        return LogRadiusSampler(**{k: float(v) for k, v in radii.items() if v is not None})
    cls = BoxSampler if name == "box" else GridSampler
    if ranges is not None:
        if x1_range is not None or x2_range is not None:
            raise ValueError(
                "--x0-range cannot be used with --x1-range or --x2-range (they are the single "
                "joint's spellings of --x0-range x1=LOW:HIGH and x2=LOW:HIGH)"
            )
        for key, value in ranges.items():
            _check_range(f"{key}_range", value)
        return cls(ranges={k: (float(v[0]), float(v[1])) for k, v in ranges.items()})
    single = {"x1_range": x1_range, "x2_range": x2_range}
    for key, value in single.items():
        if value is not None:
            _check_range(key, value)
    pair = lambda v: None if v is None else (float(v[0]), float(v[1]))
    return cls(x1_range=pair(x1_range), x2_range=pair(x2_range))


__all__ = [
    "AbstractSampler",
    "BoxSampler",
    "FixedState",
    "GridSampler",
    "LogRadiusSampler",
    "make_sampler",
    "uniform_samples",
]
