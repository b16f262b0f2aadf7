"""The one executor: a chunked map of a per-item evaluation, on a backend, with a store.

Sweeps, tuning steps and the worst-case search are clients of `execute`: they say what one
item is (`AbstractEvaluation`) and how to make the items of a range (``items``); the executor
cuts the range into chunks of one size (bounded memory for any count), pads the last chunk,
deals one chunk per device or worker at a time, writes each finished chunk to the store and
reports progress. With a store, a run started again continues from the chunks it finds.
"""

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
from jaxtyping import PyTree

from .._core._validation import check_integer
from ._backend import AbstractBackend, AbstractEvaluation, Runner
from ._progress import AbstractProgress, NoProgress
from ._store import ChunkStore

#: ``items(start, stop) -> (batch, record)``: the device inputs of items ``start:stop`` (a
#: pytree of host arrays with leading axis ``stop - start``) and what is kept of them beside
#: the results (a dict of host arrays, the same leading axis; may be empty).
Items = Callable[[int, int], tuple[PyTree, dict[str, np.ndarray]]]


@dataclasses.dataclass(frozen=True)
class Execution:
    """What `execute` returns: every item's results and records, in item order, and stats.

    ``arrays`` maps each name of the evaluation's results and of the items' records to an
    array with one row per item. ``resumed_chunks`` were read from the store,
    ``computed_items`` computed now; ``compile_time`` is ``None`` when nothing was computed.
    """

    arrays: dict[str, np.ndarray]
    num_chunks: int
    resumed_chunks: int
    computed_items: int
    compile_time: float | None
    run_time: float
    runner: Runner | None = None


def chunk_bounds(count: int, chunk_size: int) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` of the chunks of ``chunk_size`` items covering ``count``."""
    return [(i, min(i + chunk_size, count)) for i in range(0, count, chunk_size)]


def _pad(batch: PyTree, size: int) -> PyTree:
    import jax

    def pad(leaf):
        leaf = np.asarray(leaf)
        missing = size - leaf.shape[0]
        return leaf if missing == 0 else np.concatenate([leaf, np.repeat(leaf[-1:], missing, 0)])

    return jax.tree.map(pad, batch)


def execute(
    evaluation: AbstractEvaluation,
    items: Items,
    *,
    count: int,
    chunk_size: int,
    backend: AbstractBackend,
    shared: PyTree = None,
    store: ChunkStore | None = None,
    progress: AbstractProgress | None = None,
    description: str = "run",
    runner: Runner | None = None,
) -> Execution:
    """``evaluation(shared, batch)`` over ``count`` items, ``chunk_size`` at a time.

    Every chunk is padded to ``chunk_size`` items (the last one repeats its last item, also
    when ``count`` is smaller than one chunk), so
    one program serves all of them and an item's result does not depend on where its chunk
    boundaries fall beyond the chunk size. With ``store``, finished chunks are written as
    they come and reused when found (`ChunkStore.load`), and the reuse is noted. ``runner``
    reuses a compiled evaluation across calls (a tuning run's steps; it keeps the arrays of the
    evaluation it was compiled with, so what changes between calls goes in ``shared``);
    otherwise the backend compiles one (from its own cache when the structure was seen
    before). The backend must be entered by the caller if it needs it (`Workers`).
    """
    check_integer("count", count, lower=1)
    check_integer("chunk_size", chunk_size, lower=1)
    # No min(chunk_size, count): a call with fewer items than a chunk is padded to the chunk's
    # shape, so it reuses the program of full chunks (a search's last, shorter batch).
    chunk_size = int(chunk_size)
    progress = NoProgress() if progress is None else progress
    bounds = chunk_bounds(int(count), chunk_size)
    finished: dict[int, dict[str, np.ndarray]] = {}
    # Chunks made early (the store needs the record's names, the compiler an example) are kept
    # for the loop, so that no chunk's items are made twice.
    early: dict[int, tuple[PyTree, dict[str, np.ndarray]]] = {}

    def peek(i: int) -> tuple[PyTree, dict[str, np.ndarray]]:
        if i not in early:
            early[i] = items(*bounds[i])
        return early[i]

    if store is not None:
        _, first_record = peek(0)
        finished = store.load(bounds, list(first_record))
        finished = _agree_on_finished(finished, len(bounds))
        if finished:
            reused = sum(stop - start for i, (start, stop) in enumerate(bounds) if i in finished)
            progress.note(
                f"resuming: {len(finished)} of {len(bounds)} chunks ({reused} items) reused "
                f"from {store.folder}"
            )
    todo = [i for i in range(len(bounds)) if i not in finished]
    done = sum(stop - start for i, (start, stop) in enumerate(bounds) if i in finished)
    progress.start(int(count), done, description)
    collected = dict(finished)
    computed = 0
    compile_time = None
    try:
        if todo and runner is None:
            example, _ = peek(todo[0])
            runner = backend.compile(evaluation, shared, _pad(example, chunk_size))
            compile_time = runner.compile_time
        elif runner is not None:
            compile_time = 0.0
        start_time = time.perf_counter()  # the run time excludes compilation
        parallel = backend.parallelism
        for first in range(0, len(todo), parallel):
            group = todo[first : first + parallel]
            made = [early.pop(i) if i in early else items(*bounds[i]) for i in group]
            assert runner is not None
            results = runner(shared, [_pad(batch, chunk_size) for batch, _ in made])
            for i, (_, record), result in zip(group, made, results, strict=True):
                start, stop = bounds[i]
                arrays = {name: value[: stop - start] for name, value in result.items()}
                arrays |= {name: np.asarray(value) for name, value in record.items()}
                if store is not None:
                    store.save(i, start, stop, arrays)
                collected[i] = arrays
                computed += stop - start
                progress.update(stop - start)
    finally:
        progress.close()
    run_time = time.perf_counter() - start_time if todo else 0.0
    names = list(collected[0])
    arrays = {
        name: np.concatenate([collected[i][name] for i in range(len(bounds))]) for name in names
    }
    return Execution(
        arrays=arrays,
        num_chunks=len(bounds),
        resumed_chunks=len(finished),
        computed_items=computed,
        compile_time=compile_time,
        run_time=run_time,
        runner=runner,
    )


def _agree_on_finished(finished: dict, num_chunks: int) -> dict:
    """In a multi-process run, use the chunks process 0 found, so all processes agree."""
    import jax

    if jax.process_count() == 1:
        return finished
    from jax.experimental import multihost_utils

    mask = np.zeros(num_chunks, dtype=np.int32)
    mask[list(finished)] = 1
    mask = np.asarray(multihost_utils.broadcast_one_to_all(mask))
    return {i: arrays for i, arrays in finished.items() if mask[i]}


def items_per_second(execution: Execution) -> float | None:
    """Computed items per second of run time (``None`` if nothing was computed)."""
    if not execution.computed_items or not math.isfinite(execution.run_time):
        return None
    return execution.computed_items / execution.run_time
