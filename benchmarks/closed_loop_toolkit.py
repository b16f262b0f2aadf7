"""The benchmark's closed loop with ptsmc_jax: `integrate` over the toolkit's `ClosedLoop`, vmapped.

This is the rollout ``ptsmc_jax.sweep`` runs on each chunk (``_sweep.SweepEvaluation``;
``ptsmc_jax.simulate`` runs it for one state with ``unroll=1``): ``integrate(
system.vector_field, system.observe, system.initial_state(x0), ...)`` with ``save_every=None``
(metrics online, memory independent of the horizon), ``monitor=system.monitored`` (the
divergence check on the plant state), ``diffrax.Euler`` by default, two steps per loop
iteration (``unroll=2``, as ``sweep``) and the library's default tolerances and state bound,
``jax.vmap``-ed over the initial states and ``jax.jit``-ed with the gains as arguments (not
constants), as ``sweep`` compiles it. Call `enable_x64` (or set ``JAX_ENABLE_X64``) before
building the system for float64.
"""

import time
from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from closed_loop_numpy import BatchResult


def enable_x64(enabled: bool) -> None:
    """Switch JAX's default float to float64 (``True``) or float32; call before building modules."""
    jax.config.update("jax_enable_x64", enabled)


def paper_system():
    """``ptsmc_jax.paper_example("ptntsmc", "enn")`` in the current default float dtype."""
    import ptsmc_jax

    return ptsmc_jax.paper_example("ptntsmc", "enn")


def batched_rollout(
    system,
    t1: float,
    dt: float,
    solver: diffrax.AbstractSolver | None = None,
    monitor="plant",
    unroll: int = 2,
) -> tuple[Callable, object]:
    """``(gains, x0 (n, 2)) -> (final plant state, settling, reaching, diverged)``, and the gains.

    ``monitor="plant"`` checks divergence as ``sweep`` does (``system.monitored``); ``"all"``
    checks every leaf of the state (``integrate``'s default, for the profile's comparison).
    ``unroll`` is ``integrate``'s (2, as ``sweep`` runs it).
    """
    from ptsmc_jax import RolloutResult, integrate

    dynamic, static = eqx.partition(system, eqx.is_array)

    def one(closed_loop, x0):
        rollout = integrate(
            closed_loop.vector_field,
            closed_loop.observe,
            closed_loop.initial_state(x0),
            t0=0.0,
            t1=t1,
            dt=dt,
            solver=diffrax.Euler() if solver is None else solver,
            save_every=None,
            tolerance=1e-2,
            sliding_tolerance=None,
            state_bound=1e8,
            monitor={"plant": closed_loop.monitored, "all": None}[monitor],
            unroll=unroll,
        )
        metrics = rollout.metrics
        diverged = rollout.result != RolloutResult.successful
        return rollout.final_state.plant, metrics.settling_time, metrics.reaching_time, diverged

    def run(dynamic, x0):
        closed_loop = eqx.combine(dynamic, static)
        return jax.vmap(lambda x: one(closed_loop, x))(x0)

    return jax.jit(run), dynamic


class CompiledRollout:
    """A rollout compiled ahead of time for one batch shape, with its compile time measured."""

    def __init__(
        self,
        system,
        x0: np.ndarray,
        t1: float,
        dt: float,
        solver=None,
        monitor="plant",
        unroll: int = 2,
    ):
        dtype = jnp.result_type(float)
        self.x0 = jnp.asarray(x0, dtype=dtype)
        function, self.gains = batched_rollout(system, t1, dt, solver, monitor, unroll)
        start = time.perf_counter()
        self.lowered = function.lower(self.gains, self.x0)
        self.trace_seconds = time.perf_counter() - start
        start = time.perf_counter()
        self.compiled = self.lowered.compile()
        self.compile_seconds = time.perf_counter() - start

    def __call__(self) -> BatchResult:
        final_state, settling, reaching, diverged = jax.block_until_ready(
            self.compiled(self.gains, self.x0)
        )
        return BatchResult(
            final_state=np.asarray(final_state, dtype=np.float64),
            settling_time=np.asarray(settling, dtype=np.float64),
            reaching_time=np.asarray(reaching, dtype=np.float64),
            diverged=np.asarray(diverged),
        )

    def hlo_text(self) -> str:
        """The optimised HLO of the compiled rollout."""
        return self.compiled.as_text()


# Worker-process side of bench_rollout's worker rows (`ptsmc_jax._execute._workers.CpuWorkers` runs
# these module-level functions; the rollout a worker compiled stays here between calls).
_WORKER_ROLLOUT: dict[str, tuple[CompiledRollout, BatchResult]] = {}


def worker_prepare(n: int, seed: int, part: int, parts: int, t1: float, dt: float) -> float:
    """Compile the rollout of share ``part`` of ``parts`` of ``initial_states(n, seed)`` in
    this worker and run it once; return the trace and compile seconds."""
    from closed_loop_common import initial_states

    x0 = np.array_split(initial_states(n, seed), parts)[part]
    rollout = CompiledRollout(paper_system(), x0, t1, dt)
    _WORKER_ROLLOUT["rollout"] = (rollout, rollout())
    return rollout.trace_seconds + rollout.compile_seconds


def worker_run() -> None:
    """Run this worker's compiled rollout once (the parent times it)."""
    rollout, _ = _WORKER_ROLLOUT["rollout"]
    _WORKER_ROLLOUT["rollout"] = (rollout, rollout())


def worker_result() -> BatchResult:
    """The result of this worker's last run."""
    return _WORKER_ROLLOUT["rollout"][1]
