"""Initial-state samplers for Monte-Carlo sweeps: box, log-radius and grid.

Every sampler maps the index ``i`` of an initial state to a point, and nothing else: sample
``i`` is drawn from its own key ``fold_in(key(seed), i)`` (threefry, integer arithmetic), and
the uniform bits are turned into numbers with NumPy in float64 on the host. So the points are
the same whatever the chunk size, the number of devices or processes, or the order in which
chunks are computed, which is what makes an interrupted sweep resumable (docs/sweeps.md).
"""

import abc
import math
from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._core._validation import check_integer, check_interval, check_positive, check_real

Coordinates = Literal["state", "error"]

# 2^-53: turns 53 random bits into a float64 in [0, 1) exactly (NumPy's own construction).
_TWO_TO_MINUS_53 = 1.0 / 9007199254740992.0


@jax.jit
def _bits(key_data: jax.Array, high: jax.Array, low: jax.Array) -> jax.Array:
    key = jax.random.wrap_key_data(key_data, impl="threefry2x32")
    return _bits_of(key, high, low)


@jax.jit
def _stream_bits(key_data: jax.Array, stream: jax.Array, high: jax.Array, low: jax.Array):
    key = jax.random.fold_in(jax.random.wrap_key_data(key_data, impl="threefry2x32"), stream)
    return _bits_of(key, high, low)


def _bits_of(key: jax.Array, high: jax.Array, low: jax.Array) -> jax.Array:

    def one(high, low):
        subkey = jax.random.fold_in(jax.random.fold_in(key, high), low)
        return jax.random.bits(subkey, (4,), dtype=jnp.uint32)

    return jax.vmap(one)(high, low)


def uniform_samples(seed: int, indices: np.ndarray, *, stream: int = 0) -> np.ndarray:
    """Two float64 uniforms in ``[0, 1)`` per index, shape ``(len(indices), 2)``.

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
    if stream:
        stream_id = np.asarray(stream, dtype=np.uint32)
        bits = np.asarray(_stream_bits(key_data, stream_id, high, low), dtype=np.uint64)
    else:
        bits = np.asarray(_bits(key_data, high, low), dtype=np.uint64)
    high_bits, low_bits = bits[:, 0::2] >> np.uint64(5), bits[:, 1::2] >> np.uint64(6)
    return (high_bits * np.uint64(67108864) + low_bits).astype(np.float64) * _TWO_TO_MINUS_53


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

    def describe(self) -> dict:
        """The sampler as JSON-friendly data (saved in meta.json)."""
        fields = {name: getattr(self, name) for name in self.__dataclass_fields__}
        return {"sampler": self.name(), "coordinates": self.coordinates, **fields}

    @classmethod
    def name(cls) -> str:
        """The sampler's name on the command line."""
        return _NAMES[cls]


class BoxSampler(AbstractSampler):
    """Plant states ``(x1(0), x2(0))`` uniform in the box ``x1_range x x2_range``.

    Default box: the region ``[-1.5, 1.5] x [-3, 3]`` covered by the default ENN's centres
    (``ENN_BOX`` of the paper example), where the network can learn ``f``.
    """

    x1_range: tuple[float, float] = (-1.5, 1.5)
    x2_range: tuple[float, float] = (-3.0, 3.0)
    coordinates: ClassVar[Coordinates] = "state"

    def __check_init__(self):
        _check_range("x1_range", self.x1_range)
        _check_range("x2_range", self.x2_range)

    def sample(self, seed: int, indices: np.ndarray, n: int) -> np.ndarray:
        """``lower + (upper - lower) * U`` per axis."""
        indices = self._check_sample(seed, indices, n)
        u = uniform_samples(seed, indices)
        lower = np.array([self.x1_range[0], self.x2_range[0]], dtype=np.float64)
        upper = np.array([self.x1_range[1], self.x2_range[1]], dtype=np.float64)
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

    def sample(self, seed: int, indices: np.ndarray, n: int) -> np.ndarray:
        """``r = radius_min (radius_max / radius_min)^U1``, ``theta = 2 pi U2``."""
        indices = self._check_sample(seed, indices, n)
        u = uniform_samples(seed, indices)
        log_min, log_max = math.log(self.radius_min), math.log(self.radius_max)
        radius = np.exp(log_min + (log_max - log_min) * u[:, 0])
        angle = 2.0 * np.pi * u[:, 1]
        return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)


class GridSampler(AbstractSampler):
    """Plant states on the regular ``m x m`` grid over ``x1_range x x2_range`` (``N = m^2``),
    both ends included, ordered row by row (``x1`` slowest). The seed is not used.
    """

    x1_range: tuple[float, float] = (-1.5, 1.5)
    x2_range: tuple[float, float] = (-3.0, 3.0)
    coordinates: ClassVar[Coordinates] = "state"

    def __check_init__(self):
        _check_range("x1_range", self.x1_range)
        _check_range("x2_range", self.x2_range)

    def check_size(self, n: int) -> None:
        """``N`` must be a perfect square ``m^2``."""
        super().check_size(n)
        side = math.isqrt(n)
        if side * side != n:
            raise ValueError(
                f"N = {n} is not allowed with the grid sampler: N must be a perfect square "
                f"m^2 (m points per axis), e.g. {side * side} or {(side + 1) ** 2}"
            )

    def sample(self, seed: int, indices: np.ndarray, n: int) -> np.ndarray:
        """Point ``i`` is ``(x1[i // m], x2[i % m])`` of two ``linspace`` axes."""
        indices = np.asarray(self._check_sample(seed, indices, n), dtype=np.int64)
        side = math.isqrt(n)
        axis = lambda bounds, j: (
            bounds[0] + (bounds[1] - bounds[0]) * j / (side - 1) if side > 1 else bounds[0]
        )
        rows, columns = indices // side, indices % side
        return np.stack(
            [
                np.broadcast_to(axis(self.x1_range, rows.astype(np.float64)), indices.shape),
                np.broadcast_to(axis(self.x2_range, columns.astype(np.float64)), indices.shape),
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
    radius_min: float | None = None,
    radius_max: float | None = None,
) -> AbstractSampler:
    """The sampler called ``name`` (``box``, ``log-radius``, ``grid``) with the given options.

    Options that do not apply to the sampler raise ``ValueError`` rather than being ignored.
    """
    if name not in SAMPLERS:
        raise ValueError(f"sampler = {name!r} is not allowed: use one of {sorted(SAMPLERS)}")
    given = {
        "x1_range": x1_range,
        "x2_range": x2_range,
        "radius_min": radius_min,
        "radius_max": radius_max,
    }
    own = ("radius_min", "radius_max") if name == "log-radius" else ("x1_range", "x2_range")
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
    ranges = {"x1_range": x1_range, "x2_range": x2_range}
    for key, value in ranges.items():
        if value is not None:
            _check_range(key, value)
    options = {k: (float(v[0]), float(v[1])) for k, v in ranges.items() if v is not None}
    return BoxSampler(**options) if name == "box" else GridSampler(**options)


__all__ = [
    "AbstractSampler",
    "BoxSampler",
    "FixedState",
    "GridSampler",
    "LogRadiusSampler",
    "make_sampler",
    "uniform_samples",
]
