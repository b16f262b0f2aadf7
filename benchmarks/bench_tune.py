"""Cost and correctness of the tuning gradient (docs/tuning.md, "Gradients").

``cost``: for a batch of initial states (default 256 states x 2 s at dt = 1e-4, i.e. 2e4
Euler steps, PT-NTSMC with the ENN, smooth surrogate, float64) it measures, each in its own
process so that peak memory is its own:

* ``forward``: the batch loss alone (a forward rollout of the same batch, no gradient);
* ``reverse``: ``value_and_grad`` with two-level checkpointing (blocks of about sqrt(N)
  steps, ``checkpoint=True`` of `integrate`), the default of `tune`;
* ``forward-mode``: one ``jax.jvp`` per tuned parameter (what ``jax.jacfwd`` does);
* ``reverse, per-step checkpoint``: only every step rematerialised (N carries stored);
  compiled, not run by default, its memory taken from XLA's buffer assignment.

It reports compile time (``lower`` + ``compile``, wall and CPU), the wall time of one call
after a warm-up call, XLA's temporary buffer size and the process's peak resident memory.
Then, in one process, the best of ``--rounds`` interleaved calls of forward, reverse, forward
mode, the loss with the metrics (``evaluate_gains``) and the rollout
``simulate`` and ``sweep`` run (``ClosedLoop.rollout`` with its metrics, vmapped), and their
ratios to the forward rollout: interleaving lets load from other processes hit every mode
alike. With
``--workers N``, also the forward loss and the gradient computed by N worker processes, one
CPU each (``tune(..., workers=N)``, ``ptsmc tune --workers N``), and the gradient-to-forward
ratio with the same workers for both.

``agreement``: reverse- and forward-mode gradients against central finite differences of the
same discretised loss (float64, h = 1e-4, 1e-5, 1e-6), for the hard ``sign`` and for
``tanh(s / epsilon)`` with several epsilon: relative error ``|g - g_fd| / |g_fd|``.

Run from the repository root: ``python benchmarks/bench_tune.py cost`` (about 5 minutes on
two cores; ``ratios`` runs its interleaved timings alone, with ``--run-per-step`` the
reverse-per-step mode among them, for short horizons) or
``python benchmarks/bench_tune.py agreement``; ``--out`` writes the JSON.
"""

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

MODES = ("forward", "reverse", "forward-mode", "reverse-per-step")


def _setup(args):
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    import jax.numpy as jnp

    import ptsmc_jax as pj
    from ptsmc_jax._loop._params import (
        get_parameters,
        resolve_lower_bounds,
        resolve_parameters,
        to_unconstrained,
    )
    from ptsmc_jax._workflows._tune_batches import sample_initial_states
    from ptsmc_jax._workflows._tuning_loss import _RolloutSpec, checkpoint_block, step_count

    system = pj.paper_example(args.controller)
    names = resolve_parameters(system, None)
    bounds = resolve_lower_bounds(system, names, None)  # what `tune` keeps by default
    values = {k: float(v) for k, v in get_parameters(system).items()}
    u0 = to_unconstrained(system, names, values, bounds)
    config = pj.TuneConfig(batch_size=args.batch, heldout_size=1, seed=args.seed)
    states, _ = sample_initial_states(config)
    steps = step_count(0.0, args.t1, args.dt)
    spec = _RolloutSpec(
        names,
        args.t1,
        args.dt,
        pj.TuningLoss(),
        "reverse",
        checkpoint_block(steps),
        lower_bounds=tuple(bounds.items()),
    )
    epsilon, smoothing = jnp.asarray(args.epsilon), jnp.asarray(args.friction_smoothing)
    return system, u0, states, spec, epsilon, smoothing, steps


def _rss_mib() -> float:
    """Peak resident memory of this process so far (compilation included)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _current_rss_mib() -> float:
    with open("/proc/self/statm") as file:
        return int(file.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _run_with_memory(call) -> tuple[float, float, float, float]:
    """``(seconds, CPU seconds, resident MiB before, peak resident MiB during)`` of one call,
    the peak sampled every millisecond by a thread (compilation is over: the step's own)."""
    import threading

    before = _current_rss_mib()
    cpu = time.process_time()
    peak = [before]
    done = threading.Event()

    def poll():
        while not done.is_set():
            peak[0] = max(peak[0], _current_rss_mib())
            time.sleep(1e-3)

    thread = threading.Thread(target=poll, daemon=True)
    thread.start()
    start = time.perf_counter()
    call()
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    done.set()
    thread.join()
    return seconds, cpu, before, max(peak[0], _current_rss_mib())


def _measure(args) -> dict:
    """One mode in this process: compile, warm up, time one call (the functions `tune` runs)."""
    import equinox as eqx
    import jax

    from ptsmc_jax._workflows._tuning_loss import _loss_and_gradient, _loss_value

    system, u0, states, spec, epsilon, smoothing, _ = _setup(args)
    baseline = _rss_mib()
    mode = args.mode
    function = _loss_value if mode == "forward" else eqx.filter_jit(_loss_and_gradient)
    if mode == "forward-mode":
        spec = spec._replace(gradient="forward")
    elif mode == "reverse-per-step":
        spec = spec._replace(block=1)
    elif args.block is not None:
        spec = spec._replace(block=args.block)
    operands = (u0, epsilon, smoothing, system, states, spec)
    start, cpu = time.perf_counter(), time.process_time()
    compiled = function.lower(*operands).compile()
    compile_seconds, compile_cpu = time.perf_counter() - start, time.process_time() - cpu
    analysis = compiled.compiled.memory_analysis()
    result = {
        "mode": mode,
        "block": spec.block if mode.startswith("reverse") else None,
        "compile_seconds": compile_seconds,
        "compile_cpu_seconds": compile_cpu,
        "temp_mib": analysis.temp_size_in_bytes / 2**20,
        "baseline_rss_mib": baseline,
    }
    if mode == "reverse-per-step" and not args.run_per_step:
        return result
    jax.block_until_ready(compiled(*operands))
    seconds, cpu, before, peak = _run_with_memory(
        lambda: jax.block_until_ready(compiled(*operands))
    )
    result |= {
        "run_seconds": seconds,
        "run_cpu_seconds": cpu,
        "rss_before_run_mib": before,
        "peak_rss_during_run_mib": peak,
        "run_rss_increase_mib": peak - before,
        "peak_rss_with_compile_mib": _rss_mib(),
    }
    return result


def _interleaved(args) -> dict:
    """Best-of-``rounds`` wall times of forward, reverse and forward mode in one process, the
    rounds interleaved so that load from other processes hits every mode alike; with
    ``--workers N`` also the forward loss and the reverse gradient computed by N worker
    processes pinned to one CPU each (`tune`'s ``workers``), the batch shared between them."""
    import contextlib

    import equinox as eqx
    import jax
    import jax.numpy as jnp

    import ptsmc_jax as pt
    from ptsmc_jax._execute import Workers
    from ptsmc_jax._workflows._sweep import SweepEvaluation
    from ptsmc_jax._workflows._tuning_loss import _loss_and_gradient, _loss_value, _per_state

    system, u0, states, spec, epsilon, smoothing, _ = _setup(args)
    calls = {}
    gradient = eqx.filter_jit(_loss_and_gradient)
    modes = [
        ("forward", _loss_value, spec),
        ("reverse", gradient, spec),
        ("forward-mode", gradient, spec._replace(gradient="forward")),
    ]
    if args.run_per_step:
        # Every carry stored, no block recomputed: the fewest forward evaluations an exact
        # reverse mode can make (the forward once, then every step's VJP with its forward;
        # memory grows with the horizon: for short horizons only).
        modes.append(("reverse-per-step", gradient, spec._replace(block=1)))
    for mode, function, mode_spec in modes:
        operands = (u0, epsilon, smoothing, system, states, mode_spec)
        compiled = function.lower(*operands).compile()
        jax.block_until_ready(compiled(*operands))
        calls[mode] = lambda compiled=compiled, operands=operands: jax.block_until_ready(
            compiled(*operands)
        )
    # The loss with the metrics at every step (`evaluate_gains`, what
    # `tune` reports for the held-out states).
    surrogate = pt.smooth_surrogate(system, epsilon, smoothing)
    horizon = pt.RolloutOptions(t1=args.t1, dt=args.dt)
    pt.evaluate_gains(surrogate, states, options=horizon)
    calls["rollout with metrics"] = lambda: jax.block_until_ready(
        pt.evaluate_gains(surrogate, states, options=horizon).loss
    )
    # What `simulate` and `sweep` run: `ClosedLoop.rollout` with its metrics, vmapped.
    options = pt.RolloutOptions(t1=args.t1, dt=args.dt)
    evaluation = SweepEvaluation(surrogate, options, "state", False)
    no_parameters: dict = {}
    sweep_rollout = jax.jit(
        lambda x: evaluation(
            None, {"points": x, "parameters": no_parameters, "seeds": jnp.zeros(x.shape[:1], int)}
        )
    )
    jax.block_until_ready(sweep_rollout(states))
    calls["sweep rollout"] = lambda: jax.block_until_ready(sweep_rollout(states))
    with contextlib.ExitStack() as stack:
        if args.workers:
            workers = stack.enter_context(Workers(args.workers))
            # the compiled evaluations are kept across calls, as tune keeps them over its steps
            operands = (u0, epsilon, smoothing, system, states, spec, workers, None, {})
            label = f"{args.workers} workers"
            calls[f"forward, {label}"] = lambda: _per_state("loss", *operands)
            calls[f"reverse, {label}"] = lambda: _loss_and_gradient(*operands)
            for mode in (f"forward, {label}", f"reverse, {label}"):
                calls[mode]()  # the workers compile
        best = dict.fromkeys(calls, float("inf"))
        for _ in range(args.rounds):
            for mode, call in calls.items():
                start = time.perf_counter()
                call()
                best[mode] = min(best[mode], time.perf_counter() - start)
        worker_rss = []
        if args.workers:
            assert workers.pool is not None
            shares = [(resource.RUSAGE_SELF,)] * args.workers
            usage = workers.pool.map(resource.getrusage, shares)
            worker_rss = [entry.ru_maxrss / 1024 for entry in usage]
    result = {
        "best_seconds": best,
        "ratio": {mode: best[mode] / best["forward"] for mode in best},
        "rounds": args.rounds,
    }
    if args.workers:
        label = f"{args.workers} workers"
        result["ratio_same_workers"] = best[f"reverse, {label}"] / best[f"forward, {label}"]
        result["worker_peak_rss_mib"] = worker_rss
    return result


def cost(args) -> dict:
    """Memory and compile time per mode (each in its own process), then the cost ratios."""
    rows = []
    for mode in MODES:
        command = [sys.executable, __file__, "_measure", "--mode", mode, *_common(args)]
        if args.run_per_step:
            command.append("--run-per-step")
        completed = subprocess.run(command, capture_output=True, text=True, check=False)
        if completed.returncode != 0:
            raise RuntimeError(f"mode {mode} failed:\n{completed.stderr[-3000:]}")
        rows.append(json.loads(completed.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), flush=True)
    ratios = _interleaved(args)
    print(json.dumps(ratios), flush=True)
    verdict = budget(rows, ratios)
    for item, entry in verdict.items():
        state = "met" if entry["met"] else "NOT met"
        print(f"budget {item}: {entry['measured']:.3g} against {entry['budget']} ({state})")
    return {"rows": rows, "interleaved": ratios, "budget": verdict, **_context(args)}


#: The budget of a tuning step (docs/tuning.md): the gradient at most 8x the forward rollout
#: of the same batch at equal resources, compiled within 30 s, within 1 GiB (256 states x 2 s).
BUDGET = {"ratio": 8.0, "compile_seconds": 30.0, "peak_rss_mib": 1024.0}


def budget(rows: list[dict], ratios: dict) -> dict:
    """The default gradient (two-level reverse mode) against `BUDGET`: its interleaved time
    over the forward's, its compile time, its process's peak resident memory."""
    reverse = next(row for row in rows if row["mode"] == "reverse")
    measured = {
        "ratio": ratios["ratio"]["reverse"],
        "compile_seconds": reverse["compile_seconds"],
        "peak_rss_mib": reverse["peak_rss_with_compile_mib"],
    }
    return {
        item: {"measured": value, "budget": BUDGET[item], "met": value <= BUDGET[item]}
        for item, value in measured.items()
    }


def agreement(args) -> dict:
    """Gradients of the hard and the smoothed loop against central finite differences."""
    import jax.numpy as jnp
    import numpy as np

    from ptsmc_jax._workflows._tuning_loss import _loss_and_gradient, _loss_value

    system, u0, states, spec, _, smoothing, _ = _setup(args)
    rows = []
    for switching in args.switching.split(","):
        smooth = switching != "hard"
        epsilon = jnp.asarray(float(switching) if smooth else 1.0)
        case = spec._replace(smooth=smooth, spike_factor=None)
        start = time.perf_counter()
        _, reverse, _ = _loss_and_gradient(u0, epsilon, smoothing, system, states, case)
        _, forward, _ = _loss_and_gradient(
            u0, epsilon, smoothing, system, states, case._replace(gradient="forward")
        )
        reverse, forward = np.asarray(reverse), np.asarray(forward)
        loss = lambda u, epsilon=epsilon, case=case: float(
            _loss_value(u, epsilon, smoothing, system, states, case)
        )
        row = {
            "switching": "sign" if not smooth else f"tanh(s/{switching})",
            "friction": "Stribeck (48)-(49)" if not smooth else "SmoothStribeck",
            "loss": loss(u0),
            "reverse_norm": float(np.linalg.norm(reverse)),
            "reverse_vs_forward": float(
                np.linalg.norm(reverse - forward) / np.linalg.norm(forward)
            ),
        }
        for h in (1e-4, 1e-5, 1e-6):
            basis = np.eye(u0.shape[0])
            central = np.array([(loss(u0 + h * e) - loss(u0 - h * e)) / (2 * h) for e in basis])
            row[f"fd_norm_h{h:g}"] = float(np.linalg.norm(central))
            row[f"error_h{h:g}"] = float(
                np.linalg.norm(reverse - central) / np.linalg.norm(central)
            )
        row["seconds"] = time.perf_counter() - start
        rows.append(row)
        print(json.dumps(row), flush=True)
    return {"rows": rows, "parameters": list(spec.names), **_context(args)}


def _context(args) -> dict:
    import jax

    return {
        "controller": args.controller,
        "batch": args.batch,
        "t1": args.t1,
        "dt": args.dt,
        "steps": round(args.t1 / args.dt),
        "epsilon": args.epsilon,
        "float64": not args.float32,
        "jax": jax.__version__,
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
    }


def _common(args) -> list[str]:
    options = [
        "--controller", args.controller,
        "--batch", str(args.batch),
        "--t1", str(args.t1),
        "--dt", str(args.dt),
        "--epsilon", str(args.epsilon),
        "--friction-smoothing", str(args.friction_smoothing),
        "--seed", str(args.seed),
        "--workers", str(args.workers),
    ]  # fmt: skip
    return [*options, "--float32"] if args.float32 else options


def main() -> None:
    """Command line of the benchmark."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("what", choices=("cost", "ratios", "agreement", "_measure"))
    parser.add_argument("--mode", choices=MODES)
    parser.add_argument("--controller", default="ptntsmc")
    parser.add_argument("--batch", type=int, default=None)
    parser.add_argument("--t1", type=float, default=None)
    parser.add_argument("--dt", type=float, default=1e-4)
    parser.add_argument("--epsilon", type=float, default=0.01)
    parser.add_argument("--switching", default="hard,0.1,0.03,0.01")
    parser.add_argument("--friction-smoothing", type=float, default=2.5e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--block", type=int, default=None, help="reverse: checkpoint block")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds")
    parser.add_argument(
        "--workers", type=int, default=0, help="also time N worker processes (one CPU each)"
    )
    parser.add_argument("--float32", action="store_true")
    parser.add_argument(
        "--run-per-step",
        action="store_true",
        help="also run the reverse-per-step mode (cost: its own process; ratios: interleaved)",
    )
    parser.add_argument("--out", default=None, help="write the JSON here")
    args = parser.parse_args()
    if args.what == "agreement":
        args.batch = 4 if args.batch is None else args.batch
        args.t1 = 1.0 if args.t1 is None else args.t1
    else:
        args.batch = 256 if args.batch is None else args.batch
        args.t1 = 2.0 if args.t1 is None else args.t1
    if args.what == "_measure":
        print(json.dumps(_measure(args)), flush=True)
        return
    if args.what == "ratios":  # the interleaved timings of `cost` alone
        result = {"interleaved": _interleaved(args), **_context(args)}
        print(json.dumps(result["interleaved"]), flush=True)
    else:
        result = cost(args) if args.what == "cost" else agreement(args)
    if args.out is not None:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
