"""Worker processes, one per CPU, each with its own one-CPU JAX runtime.

Why processes: XLA:CPU splits every kernel of a program over all the CPUs its process may
use. The kernels of a rollout's step are small (arrays of a few hundred to a few thousand
elements), so on a small machine the hand-off costs more than the second core gains: the
tuning gradient of 256 states runs twice as fast pinned to one core as on two
(docs/tuning.md, "One core is faster than two"). Several host devices in one process do not
help either, because they share the one thread pool. What does use several CPUs is several
processes, each pinned to one CPU and given a share of the batch: the trajectories are
independent, so the shares add up to the batch result.

A worker is a fresh ``python -c`` process that pins itself to its CPU before anything
imports JAX, so its XLA client sees one CPU from the start; it runs module-level functions
sent to it through a pipe and returns their results as NumPy arrays. It starts with the
parent's ``sys.path``, so it imports what the parent imports: the toolkit from a source
checkout, or a benchmark's helper module beside its script.
"""

import itertools
import os
import subprocess
import sys
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from types import TracebackType
from typing import Any, NamedTuple

import numpy as np

from .._core._validation import check_integer


def available_cpus() -> list[int]:
    """The CPUs this process may run on (``os.sched_getaffinity``), sorted."""
    if not hasattr(os, "sched_getaffinity"):
        raise ValueError(
            "worker processes pinned to CPUs are not supported on this platform "
            "(no os.sched_setaffinity)"
        )
    return sorted(os.sched_getaffinity(0))


def check_workers(workers: int) -> None:
    """Raise ``ValueError`` unless ``workers`` is 1 to the number of CPUs available."""
    check_integer("workers", workers, lower=1)
    if workers > len(available_cpus()):
        raise ValueError(
            f"workers = {workers!r} is not allowed: this process may use "
            f"{len(available_cpus())} CPU(s), one per worker"
        )


def _to_numpy(leaf: Any) -> Any:
    import jax

    return np.asarray(leaf) if isinstance(leaf, jax.Array) else leaf


class Stored(NamedTuple):
    """An argument of `CpuWorkers.map` that stands for the value `CpuWorkers.store` left in
    every worker under ``key``."""

    key: str


def _serve(enable_x64: bool, read_fd: int, write_fd: int) -> None:
    """The worker's loop: store values and run ``(function, args)`` messages until ``None``
    (the process pinned itself, if asked, before importing this module, see `_WORKER`)."""
    import jax

    jax.config.update("jax_enable_x64", enable_x64)
    connection = Connection(read_fd, writable=False)
    reply = Connection(write_fd, readable=False)
    stored: dict[str, Any] = {}
    while True:
        try:
            message = connection.recv()
        except EOFError:  # the parent is gone
            break
        if message is None:
            break
        function, args = message
        if function is None:  # store(key, value): args = (key, value)
            stored[args[0]] = args[1]
            continue
        args = [stored[arg.key] if isinstance(arg, Stored) else arg for arg in args]
        try:
            result = jax.tree.map(_to_numpy, function(*args))
        except BaseException:  # report every failure to the parent, then keep serving
            reply.send(("error", traceback.format_exc()))
        else:
            reply.send(("ok", result))


# Run with ``python -c``, not by multiprocessing's spawn, which would re-run the caller's
# main script in every worker. ``{pin}`` is empty or ``os.sched_setaffinity(0, {cpu});``.
_WORKER = (
    "import os, sys; sys.path[:] = {path!r}; {pin}"
    "from ptsmc_jax._execute._workers import _serve; _serve({x64}, {read}, {write})"
)


class CpuWorkers:
    """``count`` worker processes, the i-th pinned to the i-th CPU this process may use.

    ``pinned=False`` leaves each worker on all the CPUs of this process (for a comparison
    with XLA's own threads: a benchmark's row, not what `tune` and `sweep` run; ``cpus`` is
    then ``None`` for each). ``enable_x64`` is the workers' ``jax_enable_x64`` (default:
    this process's).

    ``map(function, shares)`` sends ``function(*shares[i])`` to worker ``i`` (all at once, so
    they run in parallel) and returns the results in order; ``function`` must be a
    module-level function and its arguments and results picklable (JAX arrays arrive as
    NumPy arrays; `Stored` arguments stand for values sent once with `store`). Each worker
    compiles what it runs once and keeps it, like any JAX process. A failure in a worker
    raises ``RuntimeError`` with the worker's traceback. Use as a context manager, or call
    `close`.
    """

    def __init__(self, count: int, *, pinned: bool = True, enable_x64: bool | None = None):
        import jax

        if pinned:
            check_workers(count)
            self.cpus: tuple[int | None, ...] = tuple(available_cpus()[:count])
        else:
            check_integer("count", count, lower=1)
            self.cpus = (None,) * count
        #: What `store` has sent, by key (to decide whether to send again).
        self.stored: dict[str, Any] = {}
        x64 = bool(jax.config.read("jax_enable_x64") if enable_x64 is None else enable_x64)
        self._processes: list[subprocess.Popen] = []
        self._requests: list[Connection] = []
        self._replies: list[Connection] = []
        try:
            for cpu in self.cpus:
                request_read, request_write = os.pipe()
                reply_read, reply_write = os.pipe()
                pin = "" if cpu is None else f"os.sched_setaffinity(0, {{{cpu}}}); "
                code = _WORKER.format(
                    path=sys.path, pin=pin, x64=x64, read=request_read, write=reply_write
                )
                process = subprocess.Popen(
                    [sys.executable, "-c", code], pass_fds=(request_read, reply_write)
                )
                os.close(request_read)
                os.close(reply_write)
                self._processes.append(process)
                self._requests.append(Connection(request_write, readable=False))
                self._replies.append(Connection(reply_read, writable=False))
        except BaseException:
            self.close()
            raise

    def __len__(self) -> int:
        return len(self._processes)

    def store(self, key: str, value: Any) -> None:
        """Leave ``value`` in every worker under ``key``, for `Stored` arguments of `map`.

        For arguments that stay the same over many calls (a closed loop, a rollout
        specification): they are not pickled again at every call, and a worker sees the same
        object each time, so it can keep what it built from it (the sweep's compiled runner).
        """
        for request in self._requests:
            request.send((None, (key, value)))
        self.stored[key] = value

    def map(self, function: Callable[..., Any], shares: Sequence[tuple[Any, ...]]) -> list[Any]:
        """``[function(*share) for share in shares]``, share ``i`` on worker ``i`` (at most one
        share per worker; workers without a share stay idle)."""
        if len(shares) > len(self._requests):
            raise ValueError(
                f"{len(shares)} shares for {len(self._requests)} workers: at most one each"
            )
        for request, share in zip(self._requests, shares, strict=False):
            request.send((function, tuple(share)))
        results, failures = [], []
        for cpu, reply, _ in zip(self.cpus, self._replies, shares, strict=False):
            try:
                status, payload = reply.recv()
            except EOFError:
                status, payload = "error", "the worker process exited"
            if status == "error":
                where = "worker" if cpu is None else f"worker on CPU {cpu}"
                failures.append(f"{where}:\n{payload}")
            results.append(payload)
        if failures:
            raise RuntimeError("a worker failed:\n" + "\n".join(failures))
        return results

    def close(self) -> None:
        """Stop the workers (idempotent)."""
        for request in self._requests:
            try:
                request.send(None)
                request.close()
            except OSError:
                pass
        for process in self._processes:
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for reply in self._replies:
            reply.close()
        self._processes, self._requests, self._replies = [], [], []

    def __enter__(self) -> "CpuWorkers":
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        self.close()


def split(count: int, parts: int) -> list[slice]:
    """``parts`` contiguous slices of ``range(count)``, sizes differing by at most one."""
    bounds = np.linspace(0, count, parts + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(bounds)]
