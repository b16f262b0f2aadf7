"""Monte-Carlo settling-time sweeps: many initial states, one closed loop, bounded memory.

The batch is ``jax.vmap`` of exactly the rollout `simulate` runs (`integrate` over the
`ClosedLoop`'s ``vector_field`` and ``observe`` with ``save_every=None``), so memory per state
does not grow with the horizon and every metric of SPEC section 7 is accumulated online. The
states are processed in chunks of a fixed size, which bounds memory for any ``N``; the chunks
are spread over all visible devices, one whole chunk per device at a time, each device running
the same program compiled for one device (on CPU, four devices give bit for bit the results of
one), and the same code runs on one CPU, several GPUs or several hosts through
``jax.distributed``. With an output folder every finished chunk is written atomically to
``DIR/chunks/``; a sweep restarted with the same folder and configuration skips the chunks it
finds and gives results identical to an uninterrupted run (docs/sweeps.md).
"""

import contextlib
import dataclasses
import hashlib
import json
import math
import platform
import sys
import time
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec, SingleDeviceSharding

from ._closed_loop import ClosedLoop
from ._integrate import RolloutResult, step_count
from ._params import controller_name, get_parameters
from ._persistence import atomic_write, system_fingerprint
from ._reaching import PredefinedTimeReachingLaw
from ._samplers import AbstractSampler, BoxSampler
from ._surface import PredefinedTimeSurface
from ._validation import check_instance, check_integer, check_positive
from ._workers import CpuWorkers, Stored, available_cpus, check_workers

#: The columns of ``results.csv``, in order (docs/sweeps.md describes each).
CSV_COLUMNS: tuple[str, ...] = (
    "x1_0",
    "x2_0",
    "e0",
    "edot0",
    "settling_time",
    "reaching_time",
    "ise",
    "peak_u",
    "chattering",
    "diverged",
)
_METRICS = ("settling_time", "reaching_time", "ise", "peak_u", "chattering", "divergence_time")
_FORMAT_VERSION = 1


def _result_names() -> dict[int, str]:
    return {int(item._value): name for name, item in RolloutResult._name_to_item.items()}


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """What `sweep` returns: per-state initial conditions, metrics and result codes.

    Arrays have one entry per initial state, in index order. ``initial_states`` holds
    ``(x1(0), x2(0))``, ``initial_errors`` ``(e(0), e'(0))`` (6). ``settling_time`` and
    ``reaching_time`` follow SPEC section 7 (resolution one step, ``inf`` if not settled within
    the horizon, and ``inf`` for a diverged state); ``ise`` is the integral of ``e^2``,
    ``peak_u`` is ``max |u|``, ``chattering`` the total variation of ``u``, all accumulated up
    to the divergence time where a state diverged. ``result`` holds `RolloutResult` codes
    (``result_names`` maps them to names, ``diverged`` is ``result != successful``).
    ``meta`` is the content of meta.json.
    """

    initial_states: np.ndarray
    initial_errors: np.ndarray
    settling_time: np.ndarray
    reaching_time: np.ndarray
    ise: np.ndarray
    peak_u: np.ndarray
    chattering: np.ndarray
    divergence_time: np.ndarray
    result: np.ndarray
    meta: dict[str, Any]

    @property
    def diverged(self) -> np.ndarray:
        """``True`` where the rollout diverged (state non-finite, out of bounds, solver error)."""
        return self.result != int(RolloutResult.successful._value)

    @property
    def initial_error_norm(self) -> np.ndarray:
        """``|(e(0), e'(0))|``, the size of the initial tracking error."""
        return np.hypot(self.initial_errors[:, 0], self.initial_errors[:, 1])

    @property
    def predefined_bound(self) -> float | None:
        """``T1 + T2`` of a PT-NTSMC (SPEC section 4); ``None`` for other controllers."""
        return self.meta.get("predefined_bound")

    @property
    def result_names(self) -> np.ndarray:
        """The `RolloutResult` name of each state (``"successful"``, ``"nonfinite"``, ...)."""
        names = _result_names()
        return np.array([names[int(code)] for code in self.result])

    def columns(self) -> dict[str, np.ndarray]:
        """The columns of ``results.csv`` (`CSV_COLUMNS`) as a dict of arrays."""
        return {
            "x1_0": self.initial_states[:, 0],
            "x2_0": self.initial_states[:, 1],
            "e0": self.initial_errors[:, 0],
            "edot0": self.initial_errors[:, 1],
            "settling_time": self.settling_time,
            "reaching_time": self.reaching_time,
            "ise": self.ise,
            "peak_u": self.peak_u,
            "chattering": self.chattering,
            "diverged": self.diverged,
        }

    def __len__(self) -> int:
        return int(self.result.shape[0])


# --------------------------------------------------------------------------- the batched rollout


def _rollout_metrics(system: ClosedLoop, x0: jax.Array, options: "_Options") -> dict:
    """The metrics of one closed-loop rollout: `simulate`'s rollout with ``save_every=None``
    (a diverged state has not settled: its settling and reaching times are ``inf``).

    Two steps per iteration of the time loop (``unroll=2`` of `integrate`): the same states
    and event times, and XLA:CPU updates the ENN's centres and widths in place instead of
    copying them every step (docs/sweeps.md)."""
    rollout = system.rollout(
        x0,
        t0=options.t0,
        t1=options.t1,
        dt=options.dt,
        solver=options.solver,
        save_every=None,
        tolerance=options.tolerance,
        sliding_tolerance=options.sliding_tolerance,
        state_bound=options.state_bound,
        unroll=2,
    )
    metrics = rollout.metrics
    return {
        "settling_time": metrics.settling_time,
        "reaching_time": metrics.reaching_time,
        "ise": metrics.ise,
        "peak_u": metrics.peak_control,
        "chattering": metrics.chattering,
        "divergence_time": metrics.divergence_time,
        "result": rollout.result._value.astype(jnp.int8),
    }


@dataclasses.dataclass(frozen=True)
class _Options:
    t0: float
    t1: float
    dt: float
    solver: diffrax.AbstractSolver
    tolerance: float
    sliding_tolerance: float | None
    state_bound: float


def _cast(tree, dtype):
    def cast(leaf):
        if eqx.is_array(leaf) and jnp.issubdtype(leaf.dtype, jnp.floating):
            return leaf.astype(dtype)
        return leaf

    return jax.tree.map(cast, tree)


def _to_host(tree) -> dict[str, np.ndarray]:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        tree = multihost_utils.process_allgather(tree, tiled=True)
    return {name: np.asarray(value) for name, value in tree.items()}


#: Compiled chunk rollouts, keyed by everything that shapes the computation (see _cache_key).
_COMPILED: dict[Any, Any] = {}


def _cache_key(dynamic, static, options, dtype, chunk_size, device) -> Any:
    static_leaves, static_treedef = jax.tree.flatten(static)
    dynamic_leaves, dynamic_treedef = jax.tree.flatten(dynamic)
    key = (
        static_treedef,
        tuple(static_leaves),
        dynamic_treedef,
        tuple((leaf.shape, str(leaf.dtype)) for leaf in dynamic_leaves),
        options,
        str(dtype),
        chunk_size,
        (device.platform, device.id, device.process_index),
    )
    try:
        hash(key)
    except TypeError:  # an unhashable static field: compile every time
        return None
    return key


class _BatchRunner:
    """The compiled ``vmap`` of the rollout over one padded chunk, on all devices at once.

    Every device computes whole chunks with its own executable of one program: the one XLA
    compiles for a single device and a ``(chunk_size, 2)`` batch. A state's metrics therefore
    do not depend on the device or process count, which a partitioned (SPMD) program, or a
    batch of another shape, would change in the last bits (docs/sweeps.md). The gains are
    arguments, not constants, so a new system of the same structure (another gain, another
    controller instance) reuses the compiled executables.
    """

    def __init__(self, system, options, dtype, chunk_size, devices):
        self.devices = list(devices)
        self.batch = NamedSharding(
            Mesh(np.asarray(self.devices), ("batch",)), PartitionSpec("batch")
        )
        self.dtype = dtype
        self.chunk_size = chunk_size
        dynamic, static = eqx.partition(_cast(system, dtype), eqx.is_array)
        host_leaves = jax.tree.map(np.asarray, dynamic)

        def run(dynamic, x0):
            closed_loop = eqx.combine(dynamic, static)
            return jax.vmap(lambda x: _rollout_metrics(closed_loop, x, options))(x0)

        jitted = jax.jit(run)
        self.dynamic: dict[Any, Any] = {}
        self.compiled: dict[Any, Any] = {}
        self.compile_time = 0.0
        for device in self.devices:
            if device.process_index != jax.process_index():
                continue
            self.dynamic[device] = jax.device_put(host_leaves, device)
            key = _cache_key(dynamic, static, options, dtype, chunk_size, device)
            if key is not None and key in _COMPILED:
                self.compiled[device] = _COMPILED[key]
                continue
            sharding = SingleDeviceSharding(device)
            abstract_x0 = jax.ShapeDtypeStruct((chunk_size, 2), dtype, sharding=sharding)
            start = time.perf_counter()
            self.compiled[device] = jitted.lower(self.dynamic[device], abstract_x0).compile()
            self.compile_time += time.perf_counter() - start
            if key is not None:
                _COMPILED[key] = self.compiled[device]

    def __call__(self, chunks: Sequence[np.ndarray]) -> list[dict[str, np.ndarray]]:
        """The metrics of up to one padded chunk per device, chunk ``j`` on device ``j``."""
        count = len(chunks)
        assert 0 < count <= len(self.devices)
        multiprocess = jax.process_count() > 1
        # All devices take part in a multi-process gather: those without a chunk redo the last.
        slots = len(self.devices) if multiprocess else count
        chunks = [*chunks, *[chunks[-1]] * (slots - count)]
        outputs = {}
        for device, states in zip(self.devices[:slots], chunks, strict=True):
            if device in self.compiled:  # asynchronous dispatch: the devices run concurrently
                x0 = jax.device_put(np.ascontiguousarray(states, dtype=self.dtype), device)
                outputs[device] = self.compiled[device](self.dynamic[device], x0)
        if not multiprocess:
            return [_to_host(outputs[device]) for device in self.devices[:count]]
        shape = (len(self.devices) * self.chunk_size,)
        gathered = _to_host(
            {
                name: jax.make_array_from_single_device_arrays(
                    shape, self.batch, [output[name] for output in outputs.values()]
                )
                for name in (*_METRICS, "result")
            }
        )
        size = self.chunk_size
        return [
            {name: value[j * size : (j + 1) * size] for name, value in gathered.items()}
            for j in range(count)
        ]


#: The `_BatchRunner` of a worker process, for the sweep it was last given (see `_in_worker`).
_WORKER_RUNNER: dict[str, Any] = {}


def _in_worker(sweep_job, states: np.ndarray | None = None):
    """In a worker process: the metrics of one padded chunk (or, for ``states=None``, the
    compile time), by the one-device `_BatchRunner` program built once per sweep."""
    if _WORKER_RUNNER.get("job") is not sweep_job:
        system, options, dtype, chunk_size = sweep_job
        runner = _BatchRunner(system, options, jnp.dtype(dtype), chunk_size, jax.devices()[:1])
        _WORKER_RUNNER.update(job=sweep_job, runner=runner)
    runner = _WORKER_RUNNER["runner"]
    return runner.compile_time if states is None else runner([states])[0]


class _WorkerRunner:
    """`_BatchRunner`'s one-device program in worker processes pinned to one CPU each
    (`CpuWorkers`), one chunk per worker at a time: the same metrics, bit for bit, as one
    process, and on a CPU faster than its kernels split over all cores (docs/sweeps.md)."""

    def __init__(self, system, options, dtype, chunk_size, workers: CpuWorkers):
        self.workers = workers
        workers.store("sweep", (system, options, dtype.name, chunk_size))
        self.compile_time = max(workers.map(_in_worker, [(Stored("sweep"),)] * len(workers)))

    def __call__(self, chunks: Sequence[np.ndarray]) -> list[dict[str, np.ndarray]]:
        """The metrics of up to one padded chunk per worker, chunk ``j`` on worker ``j``."""
        return self.workers.map(_in_worker, [(Stored("sweep"), chunk) for chunk in chunks])


# ------------------------------------------------------------------------- files and resumption


def _write_chunk(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    atomic_write(path, lambda file: np.savez(file, **arrays))  # pyright: ignore[reportArgumentType]


def _read_chunk(path: Path, start: int, stop: int) -> dict[str, np.ndarray] | None:
    """A finished chunk, or ``None`` if the file is missing or does not hold that chunk."""
    try:
        with np.load(path) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError):
        return None
    bounds = arrays.get("bounds")
    if bounds is None or tuple(int(b) for b in bounds) != (start, stop):
        return None
    return arrays


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(key): _jsonable(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(item) for item in value]
    if isinstance(value, np.ndarray | jax.Array) or np.isscalar(value):
        array = np.asarray(value)
        if array.ndim:
            return [_jsonable(item) for item in array.tolist()]
        item = array.item()
        if isinstance(item, float) and not math.isfinite(item):
            return str(item)
        return item
    if value is None or isinstance(value, str | bool | int):
        return value
    return repr(value)


def _versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for package in ("ptsmc_jax", "jax", "jaxlib", "equinox", "diffrax", "numpy"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    return versions


def predefined_bound(system: ClosedLoop) -> float | None:
    """``T1 + T2``, the predefined bound on the ideal settling time (SPEC section 4).

    ``None`` unless the controller is a PT-NTSMC (surface (7) and reaching law (25)).
    """
    surface = getattr(system.controller, "surface", None)
    reaching_law = getattr(system.controller, "reaching_law", None)
    if isinstance(surface, PredefinedTimeSurface) and isinstance(
        reaching_law, PredefinedTimeReachingLaw
    ):
        return float(surface.T1) + float(reaching_law.T2)
    return None


def _describe_system(system: ClosedLoop) -> dict[str, Any]:
    description: dict[str, Any] = {
        "controller_class": type(system.controller).__name__,
        "approximator_class": type(system.approximator).__name__,
        "plant_class": type(system.plant).__name__,
        "friction_class": type(getattr(system.plant, "friction", None)).__name__,
        "reference_class": type(system.reference).__name__,
        "approximator_input": system.approximator_input,
    }
    try:
        description["controller"] = controller_name(system)
        description["parameters"] = {
            name: float(value) for name, value in get_parameters(system).items()
        }
    except ValueError:
        description["controller"] = None
    return description


# ------------------------------------------------------------------------------------ the sweep


def sweep(
    system: ClosedLoop,
    sampler: AbstractSampler | None = None,
    *,
    n: int,
    seed: int = 0,
    t0: float = 0.0,
    t1: float = 2.0,
    dt: float = 1e-3,
    solver: diffrax.AbstractSolver | None = None,
    tolerance: float = 1e-2,
    sliding_tolerance: float | None = None,
    state_bound: float = 1e8,
    dtype: Any = None,
    chunk_size: int = 4096,
    out: str | Path | None = None,
    devices: Sequence[Any] | None = None,
    progress: bool = True,
    config: Mapping[str, Any] | None = None,
    workers: int | None = None,
) -> SweepResult:
    """Simulate ``system`` from ``n`` initial states and return their metrics (SPEC section 7).

    The states come from ``sampler`` (a `BoxSampler` of plant states by default; see
    `LogRadiusSampler`, `GridSampler`) and are fixed by ``seed`` and their index alone.
    Each is rolled out exactly as ``simulate(system, x0, t0=t0, t1=t1, dt=dt, solver=solver,
    tolerance=..., sliding_tolerance=..., state_bound=..., save_every=None, throw=False)`` would:
    plant (5), controller (24) (or another registered one), adaptive laws (34)-(37), with the
    metrics accumulated online, in ``dtype`` (default: the default float type; ``float32``
    casts the system's gains and the states).

    ``chunk_size`` states are computed at once on each of ``devices`` (default: all devices of
    all processes), one chunk per device, so memory is bounded for any ``n``, all devices are
    busy when there are at least as many chunks as devices, and the results do not depend on
    the device count. With ``out``, each finished chunk is written atomically to
    ``out/chunks/`` and, at the end, ``out/results.csv``, ``out/results.npz`` and
    ``out/meta.json``; a sweep restarted with the same ``out`` and
    configuration continues from the chunks it finds (a different configuration raises
    ``ValueError``). ``config`` is extra JSON-able data recorded in meta.json (e.g. the
    command line). ``progress`` shows a tqdm bar with trajectories per second and ETA.

    ``workers``: compute the chunks in that many worker processes, each pinned to one CPU of
    this process (`CpuWorkers`), instead of on ``devices``: one chunk per worker at a time,
    each by the same one-device program, so the results are the same bit for bit. On a CPU
    this is faster than one process, whose XLA splits every small kernel over all cores
    (docs/sweeps.md, "Several CPUs"). Not with several JAX processes.
    """
    wall_start = time.perf_counter()
    check_instance("system", system, ClosedLoop)
    sampler = BoxSampler() if sampler is None else sampler
    check_instance(
        "sampler", sampler, AbstractSampler, hint="e.g. BoxSampler(), LogRadiusSampler()"
    )
    sampler.check_size(n)
    n = int(n)
    check_integer("chunk_size", chunk_size, lower=1)
    chunk_size = min(int(chunk_size), n)
    check_integer("seed", seed, lower=0)
    num_steps = step_count(t0, t1, dt)
    check_positive("tolerance", tolerance)
    if sliding_tolerance is not None:
        check_positive("sliding_tolerance", sliding_tolerance)
    check_positive("state_bound", state_bound)
    try:
        dtype = jnp.dtype(jnp.result_type(float) if dtype is None else dtype)
    except TypeError:
        raise ValueError(
            f"dtype = {dtype!r} is not allowed: use a floating dtype (float32 or float64)"
        ) from None
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(f"dtype = {dtype} is not allowed: use a floating dtype")
    if dtype.itemsize > jnp.dtype(jnp.result_type(float)).itemsize:
        raise ValueError(
            f"dtype = {dtype} needs 64-bit JAX: set jax.config.update('jax_enable_x64', True)"
        )
    solver = diffrax.Euler() if solver is None else solver
    check_instance("solver", solver, diffrax.AbstractSolver, hint="e.g. diffrax.Euler()")
    if workers is not None:
        check_workers(workers)
        if devices is not None:
            raise ValueError("devices and workers are not allowed together: give one of them")
        if jax.process_count() > 1:
            raise ValueError(
                f"workers = {workers!r} is not allowed with {jax.process_count()} JAX processes"
            )
    devices = list(jax.devices()) if devices is None else _check_devices(devices)
    options = _Options(
        t0=float(t0),
        t1=float(t1),
        dt=float(dt),
        solver=solver,
        tolerance=float(tolerance),
        sliding_tolerance=None if sliding_tolerance is None else float(sliding_tolerance),
        state_bound=float(state_bound),
    )

    run_config = {
        "n": n,
        "seed": int(seed),
        "sampler": sampler.describe(),
        "t0": options.t0,
        "t1": options.t1,
        "dt": options.dt,
        "num_steps": num_steps,
        "solver": type(solver).__name__,
        "tolerance": options.tolerance,
        "sliding_tolerance": options.sliding_tolerance,
        "state_bound": options.state_bound,
        "dtype": dtype.name,
        "chunk_size": chunk_size,
        "system": _describe_system(system),
    }
    fingerprint = hashlib.sha256(
        json.dumps(_jsonable(run_config), sort_keys=True).encode()
        + system_fingerprint(system).encode()
    ).hexdigest()
    is_writer = jax.process_index() == 0
    out = None if out is None else Path(out)
    if out is not None:
        _claim_output(out, run_config, fingerprint, is_writer)

    num_chunks = math.ceil(n / chunk_size)
    bounds = [(i * chunk_size, min((i + 1) * chunk_size, n)) for i in range(num_chunks)]
    chunk_path = lambda i: out / "chunks" / f"chunk_{i:05d}.npz"  # type: ignore[operator]
    finished: dict[int, dict[str, np.ndarray]] = {}
    if out is not None:
        for i, (start, stop) in enumerate(bounds):
            arrays = _read_chunk(chunk_path(i), start, stop)
            if arrays is not None:
                finished[i] = arrays
        finished = _agree_on_finished(finished, num_chunks)
    resumed_chunks = len(finished)

    todo = [i for i in range(num_chunks) if i not in finished]
    stack = contextlib.ExitStack()
    runner: _BatchRunner | _WorkerRunner | None = None
    if todo and workers is not None:
        pool = stack.enter_context(CpuWorkers(workers))
        try:
            runner = _WorkerRunner(system, options, dtype, chunk_size, pool)
        except BaseException:
            stack.close()
            raise
    elif todo:
        runner = _BatchRunner(system, options, dtype, chunk_size, devices)
    parallel = len(devices) if workers is None else workers
    reference = system.reference(options.t0)
    offset = np.array([float(reference.position), float(reference.velocity)])

    from tqdm.auto import tqdm

    bar = tqdm(
        total=n,
        initial=sum(stop - start for i, (start, stop) in enumerate(bounds) if i in finished),
        unit="traj",
        unit_scale=n >= 10_000,
        desc="sweep",
        disable=not progress or not is_writer,
        file=sys.stderr,
        smoothing=0.1,
    )
    run_start = time.perf_counter()
    computed_states = 0
    collected = dict(finished)

    def initial_points(i: int) -> tuple[np.ndarray, np.ndarray]:
        start, stop = bounds[i]
        points = sampler.sample(int(seed), np.arange(start, stop), n)
        if sampler.coordinates == "state":
            states, errors = points, points - offset
        else:
            states, errors = points + offset, points
        if not np.all(np.isfinite(states)):
            raise ValueError(
                f"the {sampler.name()} sampler gave non-finite initial states in chunk {i}"
            )
        return states, errors

    with stack, bar:
        # One chunk per device (worker) at a time; every chunk is padded to chunk_size states.
        for first in range(0, len(todo), parallel):
            group = todo[first : first + parallel]
            points = [initial_points(i) for i in group]
            padded = [
                np.concatenate([states, np.repeat(states[-1:], chunk_size - len(states), 0)])
                for states, _ in points
            ]
            assert runner is not None
            for i, (states, errors), metrics in zip(group, points, runner(padded), strict=True):
                start, stop = bounds[i]
                arrays = {name: value[: stop - start] for name, value in metrics.items()}
                arrays |= {
                    "initial_states": states,
                    "initial_errors": errors,
                    "bounds": np.array([start, stop]),
                }
                if out is not None and is_writer:
                    _write_chunk(chunk_path(i), arrays)
                collected[i] = arrays
                computed_states += stop - start
                bar.update(stop - start)
    run_time = time.perf_counter() - run_start

    gathered = {
        name: np.concatenate([collected[i][name] for i in range(num_chunks)])
        for name in (*_METRICS, "result", "initial_states", "initial_errors")
    }
    result_names = _result_names()
    codes, counts = np.unique(gathered["result"], return_counts=True)
    meta = {
        "format_version": _FORMAT_VERSION,
        "config": _jsonable(run_config) | {"extra": _jsonable(dict(config or {}))},
        "fingerprint": fingerprint,
        "seed": int(seed),
        "n": n,
        "predefined_bound": predefined_bound(system),
        "csv_columns": list(CSV_COLUMNS),
        "result_counts": {result_names[int(c)]: int(k) for c, k in zip(codes, counts, strict=True)},
        "diverged": int(np.sum(gathered["result"] != int(RolloutResult.successful._value))),
        "versions": _versions(),
        "backend": jax.default_backend(),
        "device_count": len(devices) if workers is None else workers,
        "process_count": jax.process_count(),
        "workers": workers,
        "devices": [str(device) for device in devices]
        if workers is None
        else [f"worker on CPU {cpu}" for cpu in available_cpus()[:workers]],
        "resumed_chunks": resumed_chunks,
        "computed_states": computed_states,
        "compile_time_s": None if runner is None else runner.compile_time,
        "run_time_s": run_time,
        "state_steps_per_s": computed_states * num_steps / run_time if computed_states else None,
        "wall_time_s": time.perf_counter() - wall_start,
    }
    result = SweepResult(
        initial_states=gathered["initial_states"],
        initial_errors=gathered["initial_errors"],
        settling_time=gathered["settling_time"],
        reaching_time=gathered["reaching_time"],
        ise=gathered["ise"],
        peak_u=gathered["peak_u"],
        chattering=gathered["chattering"],
        divergence_time=gathered["divergence_time"],
        result=gathered["result"],
        meta=meta,
    )
    if out is not None and is_writer:
        save_sweep(out, result)
    return result


def _check_devices(devices: Any) -> list[Any]:
    """``devices`` as a list; raise for what is not a non-empty list of distinct devices."""
    hint = "e.g. jax.devices() or jax.devices()[:2]"
    if isinstance(devices, str | bytes | jax.Device) or not hasattr(devices, "__iter__"):
        check_instance("devices", devices, (list, tuple), hint=hint)
    listed = list(devices)
    if not listed:
        raise ValueError(
            f"devices = {devices!r} is not allowed: devices must hold at least one jax.Device "
            f"({hint}), or be None for all devices"
        )
    for i, device in enumerate(listed):
        check_instance(f"devices[{i}]", device, jax.Device, hint=hint)
    if len(set(listed)) != len(listed):
        # One chunk per device at a time: a device given twice would get two chunks at once.
        raise ValueError(
            f"devices = {listed!r} is not allowed: devices must be distinct (each given once)"
        )
    return listed


def _agree_on_finished(finished: dict, num_chunks: int) -> dict:
    """In a multi-process run, use the chunks process 0 found, so all processes agree."""
    if jax.process_count() == 1:
        return finished
    from jax.experimental import multihost_utils

    mask = np.zeros(num_chunks, dtype=np.int32)
    mask[list(finished)] = 1
    mask = np.asarray(multihost_utils.broadcast_one_to_all(mask))
    return {i: arrays for i, arrays in finished.items() if mask[i]}


def _claim_output(out: Path, run_config: dict, fingerprint: str, is_writer: bool) -> None:
    """Record the configuration in ``out/sweep.json``, or check it against an earlier run."""
    record = out / "sweep.json"
    if record.exists():
        try:
            previous = json.loads(record.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"{str(record)!r} cannot be read: {error}") from None
        if previous.get("fingerprint") != fingerprint:
            raise ValueError(
                f"the output folder {str(out)!r} holds a sweep with a different configuration "
                "(system, sampler, seed, N, horizon, step, tolerances, dtype or chunk size); "
                "use another --out or delete the folder to start afresh"
            )
        return
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r} is a file, not a folder")
    if is_writer:
        content = {"fingerprint": fingerprint, "config": _jsonable(run_config)}
        text = json.dumps(content, indent=2) + "\n"
        atomic_write(record, lambda file: file.write(text.encode()))


# ------------------------------------------------------------------------------ saving, loading


def save_sweep(out: str | Path, result: SweepResult) -> None:
    """Write ``results.csv`` (`CSV_COLUMNS`), ``results.npz`` and ``meta.json`` to ``out``.

    The CSV holds floats with 17 significant digits (exact round trip), ``inf`` for
    not settled, and ``diverged`` as 0/1; ``results.npz`` adds the `RolloutResult` code and
    the divergence time of every state.
    """
    out = Path(out)
    columns = result.columns()
    table = np.column_stack([np.asarray(columns[name], dtype=np.float64) for name in CSV_COLUMNS])

    def write_csv(file):
        # streamed row by row into the (binary) temporary file: no copy of the whole text
        np.savetxt(
            file,
            table,
            delimiter=",",
            header=",".join(CSV_COLUMNS),
            comments="",
            fmt=["%.17g"] * (len(CSV_COLUMNS) - 1) + ["%d"],
        )

    atomic_write(out / "results.csv", write_csv)
    arrays = {
        "initial_states": result.initial_states,
        "initial_errors": result.initial_errors,
        **{name: getattr(result, name) for name in _METRICS},
        "result": result.result,
    }
    atomic_write(out / "results.npz", lambda file: np.savez(file, **arrays))
    text = json.dumps(_jsonable(result.meta), indent=2) + "\n"
    atomic_write(out / "meta.json", lambda file: file.write(text.encode()))


def load_sweep(out: str | Path) -> SweepResult:
    """Read a sweep written by `sweep` or `save_sweep` (results.npz if present, else the CSV)."""
    out = Path(out)
    try:
        meta = json.loads((out / "meta.json").read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"{str(out / 'meta.json')!r} cannot be read: {error}") from None
    if (out / "results.npz").exists():
        with np.load(out / "results.npz") as data:
            arrays = {name: data[name] for name in data.files}
        return SweepResult(**arrays, meta=meta)
    table = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1, ndmin=2)
    column = {name: table[:, i] for i, name in enumerate(CSV_COLUMNS)}
    diverged = column["diverged"].astype(bool)
    return SweepResult(
        initial_states=np.stack([column["x1_0"], column["x2_0"]], axis=-1),
        initial_errors=np.stack([column["e0"], column["edot0"]], axis=-1),
        settling_time=column["settling_time"],
        reaching_time=column["reaching_time"],
        ise=column["ise"],
        peak_u=column["peak_u"],
        chattering=column["chattering"],
        divergence_time=np.full(diverged.shape, np.nan),
        # The CSV keeps only the flag: a diverged state is given the generic code.
        result=np.where(
            diverged,
            int(RolloutResult.nonfinite._value),
            int(RolloutResult.successful._value),
        ).astype(np.int8),
        meta=meta,
    )


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a ``results.csv`` as a dict of arrays (``diverged`` as bool)."""
    path = Path(path)
    with path.open() as file:
        header = file.readline().strip().split(",")
    table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    columns = {name: table[:, i] for i, name in enumerate(header)}
    if "diverged" in columns:
        columns["diverged"] = columns["diverged"].astype(bool)
    return columns


def largest_settling_time_by_decade(
    result: SweepResult,
) -> list[dict[str, Any]]:
    """The largest settling time per decade of ``|(e(0), e'(0))|``, with counts.

    One row per decade ``[10^k, 10^(k+1))`` that holds states: ``decade`` (k), ``states``,
    ``diverged``, ``not_settled`` (settling time ``inf`` without divergence) and
    ``largest_settling_time`` among the settled states (``None`` if none settled).
    """
    norm = result.initial_error_norm
    decades = np.floor(np.log10(np.where(norm > 0, norm, np.nan)))
    rows = []
    for decade in np.unique(decades[np.isfinite(decades)]).astype(int):
        inside = decades == decade
        settled = inside & np.isfinite(result.settling_time)
        rows.append(
            {
                "decade": int(decade),
                "states": int(np.sum(inside)),
                "diverged": int(np.sum(inside & result.diverged)),
                "not_settled": int(
                    np.sum(inside & ~result.diverged & ~np.isfinite(result.settling_time))
                ),
                "largest_settling_time": (
                    float(np.max(result.settling_time[settled])) if np.any(settled) else None
                ),
            }
        )
    return rows
