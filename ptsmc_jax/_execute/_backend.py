"""Where the chunks of a run are computed: the devices of this process (and of the other
processes of a ``jax.distributed`` run), or worker processes pinned to one CPU each.

Every backend computes whole chunks of one shape, each chunk by the same program: the one XLA
compiles for a single device and a batch of ``chunk_size`` items. An item's result therefore
does not depend on the backend, the number of devices, workers or processes, or the order of
the chunks, which a partitioned (SPMD) program, or a batch of another shape, would change in
the last bits (docs/sweeps.md). Arrays of the evaluation are arguments of the program, not
constants, so a new evaluation of the same structure (another gain, another controller
instance) reuses the compiled program.
"""

import abc
import time
from collections.abc import Sequence
from types import TracebackType
from typing import Any

import equinox as eqx
import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec, SingleDeviceSharding
from jaxtyping import Array, PyTree

from .._core._validation import check_instance
from ._workers import CpuWorkers, Stored, available_cpus, check_workers


class AbstractEvaluation(eqx.Module):
    """A per-item computation that the executor maps over chunks of items.

    ``evaluation(shared, batch)`` receives ``shared`` (the same for every item of a call, e.g.
    the parameters of a tuning step; ``None`` for a sweep) and ``batch``, a pytree of arrays
    with a leading axis of one chunk's items, and returns a dict of arrays with the same
    leading axis. It must be a pure JAX function (it is compiled once per chunk shape), and
    its class defined at module level (worker processes unpickle it).
    """

    @abc.abstractmethod
    def __call__(self, shared: PyTree, batch: PyTree) -> dict[str, Array]:
        """The results of every item of ``batch``."""


def _dtype(leaf: Any) -> np.dtype:
    return np.dtype(leaf.dtype) if hasattr(leaf, "dtype") else np.asarray(leaf).dtype


def _abstract(tree: PyTree, sharding: Any = None) -> PyTree:
    return jax.tree.map(
        lambda leaf: jax.ShapeDtypeStruct(np.shape(leaf), _dtype(leaf), sharding=sharding), tree
    )


def _to_host(tree: PyTree) -> dict[str, np.ndarray]:
    return {name: np.asarray(value) for name, value in tree.items()}


#: Compiled chunk programs, keyed by everything that shapes the computation (`_cache_key`).
_COMPILED: dict[Any, Any] = {}


def _cache_key(dynamic, static, shared, batch, device) -> Any:
    static_leaves, static_treedef = jax.tree.flatten(static)
    shapes = lambda tree: jax.tree.map(lambda leaf: (np.shape(leaf), str(_dtype(leaf))), tree)
    key = (
        static_treedef,
        tuple(static_leaves),
        jax.tree.structure(dynamic),
        tuple(jax.tree.leaves(shapes(dynamic))),
        jax.tree.structure(shared),
        tuple(jax.tree.leaves(shapes(shared))),
        jax.tree.structure(batch),
        tuple(jax.tree.leaves(shapes(batch))),
        (device.platform, device.id, device.process_index),
    )
    try:
        hash(key)
    except TypeError:  # an unhashable static field: compile every time
        return None
    return key


class Runner(abc.ABC):
    """A compiled evaluation on a backend: ``runner(shared, batches)`` computes up to
    `AbstractBackend.parallelism` chunks at once, chunk ``j`` on device (worker) ``j``."""

    compile_time: float

    @abc.abstractmethod
    def __call__(self, shared: PyTree, batches: Sequence[PyTree]) -> list[dict[str, np.ndarray]]:
        """The results of each batch, as NumPy arrays, in order."""


class AbstractBackend(abc.ABC):
    """Where chunks are computed. Use as a context manager around the runs that use it
    (worker processes start on entry and stop on exit); `compile` gives a `Runner`."""

    @property
    @abc.abstractmethod
    def parallelism(self) -> int:
        """How many chunks are computed at once."""

    @abc.abstractmethod
    def compile(self, evaluation: AbstractEvaluation, shared: PyTree, batch: PyTree) -> Runner:
        """A `Runner` of ``evaluation`` for this ``shared`` structure and one chunk
        ``batch`` (arrays or ``jax.ShapeDtypeStruct``, leading axis the chunk size)."""

    @abc.abstractmethod
    def describe(self) -> dict[str, Any]:
        """What meta.json records: the backend, device count and names."""

    def __enter__(self) -> "AbstractBackend":
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        return None


class _DeviceRunner(Runner):
    def __init__(self, evaluation, shared, batch, devices):
        self.devices = list(devices)
        self.mesh = NamedSharding(
            Mesh(np.asarray(self.devices), ("batch",)), PartitionSpec("batch")
        )
        dynamic, static = eqx.partition(evaluation, eqx.is_array)
        host_dynamic = jax.tree.map(np.asarray, dynamic)

        def run(dynamic, shared, batch):
            return eqx.combine(dynamic, static)(shared, batch)

        jitted = jax.jit(run)
        self.dynamic: dict[Any, Any] = {}
        self.compiled: dict[Any, Any] = {}
        self.compile_time = 0.0
        self.output_names: tuple[str, ...] | None = None
        for device in self.devices:
            if device.process_index != jax.process_index():
                continue
            self.dynamic[device] = jax.device_put(host_dynamic, device)
            key = _cache_key(dynamic, static, shared, batch, device)
            if key is not None and key in _COMPILED:
                self.compiled[device] = _COMPILED[key]
                continue
            sharding = SingleDeviceSharding(device)
            start = time.perf_counter()
            self.compiled[device] = jitted.lower(
                self.dynamic[device], _abstract(shared, sharding), _abstract(batch, sharding)
            ).compile()
            self.compile_time += time.perf_counter() - start
            if key is not None:
                _COMPILED[key] = self.compiled[device]

    def __call__(self, shared, batches):
        count = len(batches)
        assert 0 < count <= len(self.devices)
        multiprocess = jax.process_count() > 1
        # All devices take part in a multi-process gather: those without a chunk redo the last.
        slots = len(self.devices) if multiprocess else count
        batches = [*batches, *[batches[-1]] * (slots - count)]
        outputs = {}
        for device, batch in zip(self.devices[:slots], batches, strict=True):
            if device in self.compiled:  # asynchronous dispatch: the devices run concurrently
                on_device = jax.device_put((shared, batch), device)
                outputs[device] = self.compiled[device](self.dynamic[device], *on_device)
        if not multiprocess:
            return [_to_host(outputs[device]) for device in self.devices[:count]]
        from jax.experimental import multihost_utils

        first = next(iter(outputs.values()))
        gathered = {}
        for name, leaf in first.items():
            shape = (len(self.devices) * leaf.shape[0], *leaf.shape[1:])
            array = jax.make_array_from_single_device_arrays(
                shape, self.mesh, [output[name] for output in outputs.values()]
            )
            gathered[name] = np.asarray(multihost_utils.process_allgather(array, tiled=True))
        size = first[next(iter(first))].shape[0]
        return [
            {name: value[j * size : (j + 1) * size] for name, value in gathered.items()}
            for j in range(count)
        ]


def check_devices(devices: Any) -> list[Any]:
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


class Devices(AbstractBackend):
    """The devices of all JAX processes (default ``jax.devices()``), one chunk per device at
    a time; with ``jax.distributed`` every process computes the chunks of its own devices and
    the results are gathered."""

    def __init__(self, devices: Sequence[Any] | None = None):
        self.devices = list(jax.devices()) if devices is None else check_devices(devices)

    @property
    def parallelism(self) -> int:
        """One chunk per device."""
        return len(self.devices)

    def compile(self, evaluation, shared, batch) -> Runner:
        """The evaluation compiled for one device and one chunk, on each local device."""
        return _DeviceRunner(evaluation, shared, batch, self.devices)

    def describe(self) -> dict[str, Any]:
        """Backend, device count and names, process count."""
        return {
            "backend": jax.default_backend(),
            "device_count": len(self.devices),
            "process_count": jax.process_count(),
            "workers": None,
            "devices": [str(device) for device in self.devices],
        }


#: A worker process's runners, for the job it was last given (see `_in_worker`).
_WORKER_RUNNERS: dict[str, Any] = {}


def _in_worker(job, shared, batch=None):
    """In a worker process: the results of one chunk (or, for ``batch=None``, the compile
    time) by the one-device program, built once per job."""
    if _WORKER_RUNNERS.get("job") is not job:
        evaluation, example = job
        runner = _DeviceRunner(evaluation, shared, example, jax.devices()[:1])
        _WORKER_RUNNERS.update(job=job, runner=runner)
    runner = _WORKER_RUNNERS["runner"]
    return runner.compile_time if batch is None else runner(shared, [batch])[0]


class _WorkerRunner(Runner):
    def __init__(self, pool: CpuWorkers, key: str, evaluation, shared, batch):
        self.pool = pool
        self.key = key
        example = _abstract(batch)
        pool.store(key, (evaluation, example))
        times = pool.map(_in_worker, [(Stored(key), shared)] * len(pool))
        self.compile_time = max(times)

    def __call__(self, shared, batches):
        return self.pool.map(_in_worker, [(Stored(self.key), shared, batch) for batch in batches])


class Workers(AbstractBackend):
    """``count`` worker processes, each pinned to one CPU of this process (`CpuWorkers`), one
    chunk per worker at a time, each by the one-device program: the same results, bit for
    bit, as `Devices` on one CPU device, and on a CPU faster than one process, whose XLA splits
    every small kernel over all cores (docs/sweeps.md, "Several CPUs"). Not with several JAX
    processes. The processes start when the backend is entered (``with``) and stop on exit."""

    def __init__(self, count: int, *, pinned: bool = True):
        if pinned:
            check_workers(count)
        if jax.process_count() > 1:
            raise ValueError(
                f"workers = {count!r} is not allowed with {jax.process_count()} JAX processes"
            )
        self.count = int(count)
        self.pinned = pinned
        self.pool: CpuWorkers | None = None
        self._depth = 0
        self._jobs = 0

    @property
    def parallelism(self) -> int:
        """One chunk per worker."""
        return self.count

    def __enter__(self) -> "Workers":
        if self._depth == 0:
            self.pool = CpuWorkers(self.count, pinned=self.pinned)
        self._depth += 1
        return self

    def __exit__(self, kind, value, trace) -> None:
        self._depth -= 1
        if self._depth == 0 and self.pool is not None:
            self.pool.close()
            self.pool = None

    def compile(self, evaluation, shared, batch) -> Runner:
        """Send the evaluation to every worker once; each compiles it for its CPU."""
        if self.pool is None:
            raise RuntimeError("Workers.compile needs the backend entered: use `with backend:`")
        self._jobs += 1
        return _WorkerRunner(self.pool, f"job{self._jobs}", evaluation, shared, batch)

    def describe(self) -> dict[str, Any]:
        """Workers and their CPUs."""
        cpus = available_cpus()[: self.count] if self.pinned else [None] * self.count
        return {
            "backend": "cpu",
            "device_count": self.count,
            "process_count": 1,
            "workers": self.count,
            "devices": [
                "worker on all CPUs" if cpu is None else f"worker on CPU {cpu}" for cpu in cpus
            ],
        }


def make_backend(
    devices: "Sequence[Any] | Devices | None" = None, workers: "int | Workers | None" = None
) -> AbstractBackend:
    """`Workers` for ``workers`` (a count, or a `Workers` as given), else `Devices`
    (``devices``: a list of devices, default all, or a `Devices` as given); not both."""
    if workers is not None:
        if devices is not None:
            raise ValueError("devices and workers are not allowed together: give one of them")
        return workers if isinstance(workers, Workers) else Workers(workers)
    return devices if isinstance(devices, Devices) else Devices(devices)
