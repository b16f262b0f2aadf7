"""Sweep throughput of this checkout against another one (e.g. the commit before a change).

Runs the same initial-state sweep of ``paper_example("ptntsmc", "enn")`` with ``ptsmc_jax``
imported from this checkout and from ``--reference`` (a folder holding another checkout, e.g.
``git worktree add /tmp/base HEAD~1``), each in its own fresh process, in interleaved rounds
so that load on a shared machine hits both alike, and prints the run time (compilation
excluded: the second of two sweeps in each process) and the ratio of throughputs
(``this / reference``; above 1: this checkout is faster). Also checks that both give the same
settling times, bit for bit.

Run from the repository root:
``python benchmarks/bench_sweep_commits.py --reference /tmp/base [--n 8192 --t1 1 --workers 2]``.
"""

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

_CHILD = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import ptsmc_jax as pt
config = json.loads(sys.argv[2])
system = pt.paper_example("ptntsmc", "enn")
sampler = pt.BoxSampler()
kwargs = dict(n=config["n"], seed=0, chunk_size=config["chunk"], progress=False,
              workers=config["workers"])
rollout = dict(t1=config["t1"], dt=config["dt"])
if hasattr(pt, "RolloutOptions"):  # (a checkout from before the options object: flat keywords)
    kwargs["options"] = pt.RolloutOptions(**rollout)
else:
    kwargs.update(rollout)
pt.sweep(system, sampler, **kwargs)  # compiles
start = time.perf_counter()
result = pt.sweep(system, sampler, **kwargs)
wall = time.perf_counter() - start
print(json.dumps({"file": pt.__file__, "run_time_s": result.meta["run_time_s"], "wall_s": wall,
                  "digest": float(np.nansum(np.where(np.isfinite(result.settling_time),
                                                     result.settling_time, 0.0))),
                  "settled": int(np.isfinite(result.settling_time).sum())}))
"""


def _run(tree: Path, config: dict) -> dict:
    output = subprocess.run(
        [sys.executable, "-c", _CHILD, str(tree), json.dumps(config)],
        capture_output=True,
        text=True,
        check=False,
    )
    if output.returncode != 0:
        raise SystemExit(f"the sweep in {tree} failed:\n{output.stderr[-3000:]}")
    return json.loads(output.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    """Print both run times per round and the median throughput ratio."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--reference", type=Path, required=True, help="the other checkout")
    parser.add_argument("--n", type=int, default=8192, help="initial states (default 8192)")
    parser.add_argument("--t1", type=float, default=1.0, help="horizon in seconds (default 1)")
    parser.add_argument("--dt", type=float, default=1e-3, help="step (default 1e-3)")
    parser.add_argument("--chunk", type=int, default=4096, help="chunk size (default 4096)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    args = parser.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    config = {"n": args.n, "t1": args.t1, "dt": args.dt, "chunk": args.chunk}
    config["workers"] = args.workers
    ratios = []
    print(f"sweep of {args.n} states, t1 = {args.t1} s, dt = {args.dt}, workers {args.workers}")
    print(f"{'round':>5} {'this [s]':>10} {'reference [s]':>14} {'ratio':>7}")
    for round_index in range(args.rounds):
        this = _run(here, config)
        other = _run(args.reference.resolve(), config)
        if Path(this["file"]).resolve() == Path(other["file"]).resolve():
            raise SystemExit(f"both runs imported {this['file']}: is --reference another tree?")
        if (this["digest"], this["settled"]) != (other["digest"], other["settled"]):
            print(f"  settling times differ: {this} against {other}")
        ratio = other["run_time_s"] / this["run_time_s"]
        ratios.append(ratio)
        times = f"{this['run_time_s']:>10.3f} {other['run_time_s']:>14.3f}"
        print(f"{round_index:>5} {times} {ratio:>7.3f}")
    print(f"median throughput ratio (this / reference): {statistics.median(ratios):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
