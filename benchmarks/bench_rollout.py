"""Side-by-side benchmark of the paper's closed loop: ptsmc_jax against hand-written rollouts.

Runs the closed loop of ``ptsmc_jax.paper_example("ptntsmc", "enn")`` (arm with friction,
PT-NTSMC, ENN with its adaptive laws, fixed step ``dt``) from the same initial states, float64
unless said otherwise, written several ways, and prints one table:

* ``ptsmc_jax``: ``jax.vmap`` of `ptsmc_jax.integrate` (``diffrax.Euler``) over the states,
  called as ``ptsmc_jax.sweep`` calls it (``save_every=None``, ``monitor=system.monitored``,
  gains as arguments; closed_loop_toolkit), one process (XLA spreads each kernel over the CPUs);
* ``... 1 proc/CPU``: one worker process per CPU, pinned to it, each on a slice of the states;
* ``ptsmc_jax f32``: the toolkit in float32 (a worker process with ``jax_enable_x64`` off);
* ``numba prange``: a compiled scalar loop per state, parallel over states (closed_loop_numba);
* ``NumPy vectorised``: a Python time loop over arrays of states (closed_loop_numpy);
* ``Python loop/state``: explicit Euler per state, NumPy on 25-vectors (closed_loop_scipy);
* ``scipy solve_ivp/state``: ``solve_ivp(method="RK23")`` per state at the fixed step ``dt``
  (closed_loop_scipy). RK23 is the Bogacki-Shampine tableau, not Euler, so this row is compared
  with ``ptsmc_jax Bosh3`` (the toolkit with ``solver=diffrax.Bosh3()``, the same tableau).

Throughput is trajectory-steps per second (states x steps / wall seconds), best of
``--repeats`` runs taken in interleaved rounds so that load on a shared machine hits every
implementation alike. ``ptsmc_jax x`` is the throughput of the ptsmc_jax row of the same scheme
divided by this row's (above 1: ptsmc_jax is faster). Compile time is separate: ``lower`` +
``compile`` for JAX, the first call on a tiny input for numba. Disagreement is measured against
the ptsmc_jax row of the same scheme: largest difference of the final plant state and of the
settling time, and the share of states whose settling and reaching times agree within one step.

``--ratio-sizes 512,2048,...`` adds a second table after the first: the float32/float64 throughput
of the ptsmc_jax rollout against the batch size (`ratio_by_size`), both dtypes in worker
processes, on all CPUs and pinned to one, so that the effect of XLA's threads shows apart from
that of the kernels.

Run from the repository root: ``python benchmarks/bench_rollout.py [--n N --horizon T --dt DT]``.
"""

import argparse
import json
import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from closed_loop_common import check_against_toolkit, initial_states
from closed_loop_numpy import BatchResult, rollout_numpy, step_count
from closed_loop_toolkit import worker_prepare, worker_result, worker_run

# ------------------------------------------------------------------------ worker processes


class WorkerGroup:
    """ptsmc_jax rollouts in worker processes that run together (`ptsmc_jax._execute._workers.
    CpuWorkers`, the mechanism ``sweep`` and ``tune`` use): one on all CPUs or pinned to the
    first, or one pinned per CPU on a slice of the states each; each its own process so that
    x64 can be off (float32).

    ``run`` starts all of them at once and returns the wall seconds until the last is done;
    ``result`` gathers their results in state order.
    """

    def __init__(self, args, dtype: str, per_cpu: bool = False, pinned: bool = False):
        from ptsmc_jax._execute._workers import CpuWorkers

        count = len(os.sched_getaffinity(0)) if per_cpu else 1
        self.workers = CpuWorkers(count, pinned=per_cpu or pinned, enable_x64=dtype == "float64")
        shares = [(args.n, args.seed, part, count, args.horizon, args.dt) for part in range(count)]
        try:
            # The workers compile side by side: the wall time of the slowest.
            self.compile_seconds = max(self.workers.map(worker_prepare, shares))
        except BaseException:
            self.workers.close()
            raise

    def run(self) -> float:
        start = time.perf_counter()
        self.workers.map(worker_run, [()] * len(self.workers))
        return time.perf_counter() - start

    def result(self) -> BatchResult:
        parts = self.workers.map(worker_result, [()] * len(self.workers))
        return BatchResult(
            *(np.concatenate([part[k] for part in parts]) for k in range(len(BatchResult._fields)))
        )

    def close(self) -> None:
        self.workers.close()


# ------------------------------------------------------------------------------ the benchmark


@dataclass
class Row:
    """One implementation in the table."""

    name: str
    scheme: str
    dtype: str
    states: int
    reference: str | None  # the row it is compared with (same scheme, float64)
    run: object = None  # callable returning the wall seconds of one timed run
    result: BatchResult | None = None
    seconds: list[float] = field(default_factory=list)
    compile_seconds: float | None = None

    def throughput(self, steps: int) -> float:
        return self.states * steps / min(self.seconds)


def _timed(function, *args):
    start = time.perf_counter()
    result = function(*args)
    return time.perf_counter() - start, result


def _agreement(result: BatchResult, reference: BatchResult, dt: float) -> dict:
    n = len(result.settling_time)
    ref = BatchResult(*(np.asarray(a)[:n] for a in reference))
    both = ~result.diverged & ~ref.diverged
    delta = np.abs(result.final_state - ref.final_state)[both]

    def times(a, b):
        a, b = np.asarray(a, float), np.asarray(b, float)
        same_inf = np.isinf(a) & np.isinf(b)
        finite = np.isfinite(a) & np.isfinite(b)
        with np.errstate(invalid="ignore"):
            gap = np.where(finite, np.abs(a - b), np.where(same_inf, 0.0, np.inf))
        # The times lie on the step grid t0 + k dt up to the rounding of their dtype (float32:
        # about 1e-7 relative, 1e-6 s at t = 10 s, far above dt * 1e-6), so "within one step"
        # is compared as a difference of at most one in the step index k.
        return gap, float(np.mean(np.rint(gap / dt) <= 1))

    settling_gap, settling_within = times(result.settling_time, ref.settling_time)
    _, reaching_within = times(result.reaching_time, ref.reaching_time)
    return {
        "x1": float(delta[:, 0].max()) if delta.size else math.nan,
        "x2": float(delta[:, 1].max()) if delta.size else math.nan,
        "settling": float(settling_gap.max()),
        "settling_within": settling_within,
        "reaching_within": reaching_within,
        "diverged": int(result.diverged.sum()),
    }


def _format_table(rows: list[Row], steps: int, dt: float) -> str:
    by_name = {row.name: row for row in rows}
    header = (
        "| implementation | scheme | dtype | states | M steps/s | ptsmc_jax x | compile s "
        "| max dx1(T) | max dx2(T) | max d settling | settling <= 1 step | reaching <= 1 step |"
    )
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for row in rows:
        speed = row.throughput(steps)
        compile_text = "-" if row.compile_seconds is None else f"{row.compile_seconds:.1f}"
        if row.reference is None:
            ratio, cells = "1", ["(reference)"] + [""] * 4
        else:
            ref = by_name[row.reference]
            ratio = f"{ref.throughput(steps) / speed:.3g}"
            a = _agreement(row.result, ref.result, dt)  # pyright: ignore[reportArgumentType]
            cells = [
                f"{a['x1']:.1e}",
                f"{a['x2']:.1e}",
                f"{a['settling']:.1e}",
                f"{100 * a['settling_within']:.1f}%",
                f"{100 * a['reaching_within']:.1f}%",
            ]
        lines.append(
            f"| {row.name} | {row.scheme} | {row.dtype} | {row.states} | {speed / 1e6:.3g} "
            f"| {ratio} | {compile_text} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def ratio_by_size(args) -> tuple[str, list[dict]]:
    """float32 against float64 throughput of the ptsmc_jax rollout for each of ``--ratio-sizes``.

    Every (size, CPUs, dtype) is a worker process (`_worker`, the same rollout as the table's
    rows, on the first ``size`` of the same initial states), started before the first timing
    and timed in interleaved rounds (alternating order, best of ``--repeats``). The horizon of
    each size is ``--ratio-state-steps / size`` steps (at least 10), so every run takes about
    as long. ``CPUs`` is all the process may use (XLA splits each kernel over them) or one CPU
    (the worker pinned to it, XLA runs single-threaded): their difference is the cost or gain
    of XLA's threads, apart from the kernels. Returns the table and its rows.
    """
    sizes = [int(size) for size in args.ratio_sizes.split(",") if size.strip()]
    affinity = sorted(os.sched_getaffinity(0))
    placements = [None] + ([affinity[0]] if len(affinity) > 1 else [])
    groups: dict[tuple, WorkerGroup] = {}
    steps_of = {}
    for n in sizes:
        steps_of[n] = max(10, round(args.ratio_state_steps / n))
        sub = argparse.Namespace(n=n, horizon=steps_of[n] * args.dt, dt=args.dt, seed=args.seed)
        for cpu in placements:
            for dtype in ("float64", "float32"):
                groups[(n, cpu, dtype)] = WorkerGroup(sub, dtype, pinned=cpu is not None)
    best = dict.fromkeys(groups, math.inf)
    keys = list(groups)
    for round_ in range(args.repeats):
        for key in keys if round_ % 2 == 0 else keys[::-1]:
            best[key] = min(best[key], groups[key].run())
    header = (
        "| states | steps | CPUs | float64 M steps/s | float32 M steps/s | f32 / f64 "
        "| settling <= 1 step |"
    )
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    rows = []
    for n in sizes:
        for cpu in placements:
            f64, f32 = groups[(n, cpu, "float64")], groups[(n, cpu, "float32")]
            a = _agreement(f32.result(), f64.result(), args.dt)
            speed = {d: n * steps_of[n] / best[(n, cpu, d)] for d in ("float64", "float32")}
            ratio = speed["float32"] / speed["float64"]
            cpus = len(affinity) if cpu is None else 1
            rows.append(
                {
                    "states": n,
                    "steps": steps_of[n],
                    "cpus": cpus,
                    "pinned_cpu": cpu,
                    "steps_per_second": speed,
                    "speedup": ratio,
                    "settling_within_one_step": a["settling_within"],
                }
            )
            lines.append(
                f"| {n} | {steps_of[n]} | {cpus if cpu is None else '1 (pinned)'} "
                f"| {speed['float64'] / 1e6:.3g} | {speed['float32'] / 1e6:.3g} | {ratio:.2f} "
                f"| {100 * a['settling_within']:.1f}% |"
            )
    for group in groups.values():
        group.close()
    return "\n".join(lines), rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--n", type=int, default=2048, help="initial states (default 2048)")
    parser.add_argument("--horizon", type=float, default=1.0, help="t1 in seconds (default 1)")
    parser.add_argument("--dt", type=float, default=1e-3, help="fixed step (default 1e-3)")
    parser.add_argument(
        "--per-state-n", type=int, default=4, help="states run one at a time (default 4)"
    )
    parser.add_argument(
        "--bosh3-n", type=int, default=256, help="states of the ptsmc_jax Bosh3 row (256)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="timed runs each (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the initial states")
    parser.add_argument(
        "--skip",
        default="",
        help="rows to leave out, comma-separated: per-cpu, float32, bosh3, numba, numpy, "
        "python, scipy",
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    parser.add_argument(
        "--ratio-sizes",
        default="",
        help="batch sizes, comma-separated (e.g. 512,2048,4096,8192,32768): add a table of the "
        "float32/float64 ratio against the batch size (default: none)",
    )
    parser.add_argument(
        "--ratio-state-steps",
        type=float,
        default=1.5e6,
        help="states x steps of each run of the --ratio-sizes table (default 1.5e6)",
    )
    args = parser.parse_args(argv)
    if args.n < 1 or args.per_state_n < 0 or args.repeats < 1 or not args.dt > 0:
        parser.error("--n and --repeats must be >= 1, --per-state-n >= 0, --dt > 0")
    skip = {name.strip() for name in args.skip.split(",") if name.strip()}
    known = {"per-cpu", "float32", "bosh3", "numba", "numpy", "python", "scipy"}
    if skip - known:
        parser.error(f"--skip: unknown rows {sorted(skip - known)}; use {sorted(known)}")
    try:
        ratio_sizes = [int(size) for size in args.ratio_sizes.split(",") if size.strip()]
    except ValueError:
        ratio_sizes = [0]
    if any(size < 1 for size in ratio_sizes) or not args.ratio_state_steps > 0:
        parser.error("--ratio-sizes must be positive integers and --ratio-state-steps > 0")
    try:
        step_count(args.horizon, args.dt)
    except ValueError as error:
        parser.error(f"--horizon {args.horizon} and --dt {args.dt}: {error}")

    from closed_loop_toolkit import CompiledRollout, enable_x64, paper_system

    enable_x64(True)
    import diffrax
    import jax

    import ptsmc_jax

    check_against_toolkit()
    steps = round(args.horizon / args.dt)
    x0 = initial_states(args.n, args.seed)
    per_state = x0[: min(args.per_state_n, args.n)]
    load_before = os.getloadavg()
    print(
        f"# {args.n} states x {steps} steps (t1 = {args.horizon} s, dt = {args.dt}), "
        f"{len(os.sched_getaffinity(0))} of {os.cpu_count()} CPUs, load average "
        f"{load_before[0]:.1f}; ptsmc_jax "
        f"{ptsmc_jax.__version__}, jax {jax.__version__}, numpy {np.__version__}, "
        f"python {platform.python_version()}",
        flush=True,
    )

    rows: list[Row] = []
    system = paper_system()
    euler = CompiledRollout(system, x0, args.horizon, args.dt)
    jax_row = Row("ptsmc_jax", "Euler", "float64", args.n, None)
    jax_row.compile_seconds = euler.trace_seconds + euler.compile_seconds
    jax_row.result = euler()
    jax_row.run = lambda: _timed(euler)[0]
    rows.append(jax_row)

    workers: dict[str, WorkerGroup] = {}

    def worker_row(name, dtype, per_cpu=False):
        try:
            group = WorkerGroup(args, dtype, per_cpu)
        except RuntimeError as error:
            print(f"# row {name!r} left out: {error}")
            return
        workers[name] = group
        row = Row(name, "Euler", dtype, args.n, "ptsmc_jax")
        row.compile_seconds = group.compile_seconds
        row.run = group.run
        rows.append(row)

    if "per-cpu" not in skip and len(os.sched_getaffinity(0)) > 1:
        worker_row("ptsmc_jax 1 proc/CPU", "float64", per_cpu=True)
    if "float32" not in skip:
        worker_row("ptsmc_jax f32", "float32")
    if "numba" not in skip:
        from closed_loop_numba import rollout_numba

        row = Row("numba prange", "Euler", "float64", args.n, "ptsmc_jax")
        row.compile_seconds, _ = _timed(rollout_numba, x0[:2], 2 * args.dt, args.dt)
        row.run = lambda: _timed(rollout_numba, x0, args.horizon, args.dt)
        rows.append(row)
    if "numpy" not in skip:
        row = Row("NumPy vectorised", "Euler", "float64", args.n, "ptsmc_jax")
        row.run = lambda: _timed(rollout_numpy, x0, args.horizon, args.dt)
        rows.append(row)
    bosh3 = None
    if "scipy" not in skip and "bosh3" not in skip and len(per_state):
        # diffrax's Runge-Kutta step is an order of magnitude slower than Euler per stage on
        # CPU (docs/benchmarks.md), so this reference row runs on a smaller batch.
        bosh3_x0 = x0[: max(min(args.bosh3_n, args.n), len(per_state))]
        bosh3 = CompiledRollout(system, bosh3_x0, args.horizon, args.dt, diffrax.Bosh3())
        row = Row("ptsmc_jax Bosh3", "RK23", "float64", len(bosh3_x0), None)
        row.compile_seconds = bosh3.trace_seconds + bosh3.compile_seconds
        row.result = bosh3()
        row.run = lambda: _timed(bosh3)[0]
        rows.append(row)

    # Interleaved rounds: every batch implementation once per round, best time kept.
    for _ in range(args.repeats):
        for row in rows:
            outcome = row.run()  # pyright: ignore[reportCallIssue]
            if isinstance(outcome, tuple):
                seconds, row.result = outcome
            else:
                seconds = outcome
            row.seconds.append(seconds)
    for row in rows:
        if row.name in workers:
            row.result = workers[row.name].result()
            workers[row.name].close()

    if len(per_state):
        from closed_loop_scipy import rollout_python_euler, rollout_solve_ivp

        if "python" not in skip:
            row = Row("Python loop/state", "Euler", "float64", len(per_state), "ptsmc_jax")
            seconds, row.result = _timed(rollout_python_euler, per_state, args.horizon, args.dt)
            row.seconds.append(seconds)
            rows.append(row)
        if "scipy" not in skip:
            reference = "ptsmc_jax Bosh3" if bosh3 is not None else None
            row = Row("scipy solve_ivp/state", "RK23", "float64", len(per_state), reference)
            seconds, row.result = _timed(rollout_solve_ivp, per_state, args.horizon, args.dt)
            row.seconds.append(seconds)
            rows.append(row)

    order = [
        "ptsmc_jax",
        "ptsmc_jax 1 proc/CPU",
        "ptsmc_jax f32",
        "numba prange",
        "NumPy vectorised",
        "Python loop/state",
        "ptsmc_jax Bosh3",
        "scipy solve_ivp/state",
    ]
    rows.sort(key=lambda row: order.index(row.name))
    print(_format_table(rows, steps, args.dt))
    print()
    by_name = {row.name: row for row in rows}
    summary = {}
    for f32_name, f64_name in (("ptsmc_jax f32", "ptsmc_jax"),):
        if f32_name not in by_name or f64_name not in by_name:
            continue
        f32, f64 = by_name[f32_name], by_name[f64_name]
        a = _agreement(f32.result, f64.result, args.dt)  # pyright: ignore[reportArgumentType]
        speed = f32.throughput(steps) / f64.throughput(steps)
        summary[f32_name] = {"speedup": speed, "settling_within_one_step": a["settling_within"]}
        print(
            f"{f32_name!r} is {speed:.2f}x the speed of {f64_name!r}; settling times within one "
            f"step of it for {100 * a['settling_within']:.1f}% of states (largest gap "
            f"{a['settling']:.3g} s)."
        )
    load_after = os.getloadavg()
    print(
        f"load average {load_before[0]:.1f} before, {load_after[0]:.1f} after "
        f"(shared machine: compare the ratios, measured side by side)."
    )
    ratio_rows = None
    if args.ratio_sizes:
        table, ratio_rows = ratio_by_size(args)
        print()
        print(
            f"float32 against float64 by batch size (worker processes, interleaved, best of "
            f"{args.repeats}; about {args.ratio_state_steps:.2g} state-steps per run):"
        )
        print(table)
        print(f"load average {os.getloadavg()[0]:.1f} after.")
    if args.json is not None:
        payload = {
            "arguments": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
            "load_average": [load_before[0], load_after[0]],
            "rows": [
                {
                    "name": row.name,
                    "scheme": row.scheme,
                    "dtype": row.dtype,
                    "states": row.states,
                    "seconds": row.seconds,
                    "steps_per_second": row.throughput(steps),
                    "compile_seconds": row.compile_seconds,
                    "reference": row.reference,
                    "agreement": None
                    if row.reference is None
                    else _agreement(row.result, by_name[row.reference].result, args.dt),  # pyright: ignore[reportArgumentType]
                }
                for row in rows
            ],
            **summary,
        }
        if ratio_rows is not None:
            payload["ratio_by_size"] = ratio_rows
        args.json.write_text(json.dumps(payload, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
