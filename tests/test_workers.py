"""Worker processes pinned to one CPU each (`CpuWorkers` of ``ptsmc_jax._execute``)."""

import math
import operator
import os

import numpy as np
import pytest

from ptsmc_jax._execute import CpuWorkers, Stored, check_workers, split

pytestmark = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity"), reason="CPU pinning needs os.sched_setaffinity (Linux)"
)
WORKERS = min(2, len(os.sched_getaffinity(0))) if hasattr(os, "sched_getaffinity") else 1


@pytest.mark.slow  # worker processes
def test_workers_run_their_share_on_their_own_cpu_and_report_failures():
    with CpuWorkers(WORKERS) as workers:
        assert len(workers) == WORKERS
        assert workers.cpus == tuple(sorted(os.sched_getaffinity(0))[:WORKERS])
        shares = [(np.arange(3.0), float(i)) for i in range(WORKERS)]
        results = workers.map(np.add, shares)
        for i, result in enumerate(results):
            np.testing.assert_array_equal(result, np.arange(3.0) + i)
        # Each worker sees exactly its one CPU.
        affinities = workers.map(os.sched_getaffinity, [(0,)] * WORKERS)
        assert [sorted(a) for a in affinities] == [[cpu] for cpu in workers.cpus]
        # Stored values stand in for arguments sent once.
        workers.store("offset", 10)
        assert workers.map(operator.add, [(Stored("offset"), 5)]) == [15]
        # A failure names the worker and carries its traceback; the workers keep serving.
        with pytest.raises(RuntimeError, match=r"(?s)worker on CPU \d+.*math domain error"):
            workers.map(math.sqrt, [(-1.0,)])
        assert workers.map(math.sqrt, [(4.0,)]) == [2.0]
        with pytest.raises(ValueError, match="at most one each"):
            workers.map(math.sqrt, [(1.0,)] * (WORKERS + 1))
    assert len(workers) == 0  # closed


def _float_dtype() -> str:
    import jax.numpy as jnp

    return str(jnp.asarray(1.0).dtype)


@pytest.mark.slow  # worker processes
def test_unpinned_float32_workers_import_what_the_parent_imports(tmp_path, monkeypatch):
    # A module the parent can import only through its sys.path (as a benchmark's helper
    # beside its script): the workers start with the parent's sys.path.
    (tmp_path / "beside_the_script.py").write_text("def twice(x):\n    return 2 * x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import beside_the_script  # pyright: ignore[reportMissingImports]

    with CpuWorkers(2, pinned=False, enable_x64=False) as workers:
        assert workers.cpus == (None, None)
        assert workers.map(beside_the_script.twice, [(3,), (4,)]) == [6, 8]
        # Not pinned: each worker may use every CPU of this process.
        allowed = sorted(os.sched_getaffinity(0))
        affinities = workers.map(os.sched_getaffinity, [(0,), (0,)])
        assert [sorted(a) for a in affinities] == [allowed, allowed]
        assert workers.map(_float_dtype, [()]) == ["float32"]
        with pytest.raises(RuntimeError, match=r"(?s)^a worker failed:\nworker:\n"):
            workers.map(math.sqrt, [(-1.0,)])
    with CpuWorkers(1, enable_x64=True) as workers:
        assert workers.map(_float_dtype, [()]) == ["float64"]
    with pytest.raises(ValueError, match=r"count = 0 is not allowed"):
        CpuWorkers(0, pinned=False)


def test_bad_worker_counts_are_refused():
    for bad in (0, -1, 1.5, "2", True):
        with pytest.raises(ValueError, match="workers"):
            check_workers(bad)  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match=r"workers = \d+ is not allowed: this process may use"):
        check_workers(len(os.sched_getaffinity(0)) + 1)


def test_split_covers_the_range_in_near_equal_parts():
    assert split(10, 3) == [slice(0, 3), slice(3, 7), slice(7, 10)]
    assert split(4, 4) == [slice(i, i + 1) for i in range(4)]
