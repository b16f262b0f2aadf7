"""Tuning-step time of this checkout against another one (e.g. the commit before a change),
the tuning counterpart of ``bench_sweep_commits.py``.

Runs the same 12-step gradient tuning of ``paper_example("ptntsmc")`` with ``ptsmc_jax``
imported from this checkout and from ``--reference`` (a folder holding another checkout, e.g.
``git worktree add /tmp/base HEAD~1``), each in its own fresh process, in rounds whose order
alternates (ABBA, so that a first-run penalty falls on both), and prints the mean step time
of each (compilation excluded: ``TuneResult.stats["mean_step_seconds"]``) and the ratio of
throughputs (``reference step / this step``; above 1: this checkout is faster). Also checks
that both tune to the same gains, bit for bit.

Run from the repository root:
``python benchmarks/bench_tune_commits.py --reference /tmp/base [--rounds 4]``.
"""

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

_CHILD = """
import json, sys
sys.path.insert(0, sys.argv[1])
import jax
jax.config.update("jax_enable_x64", True)
import ptsmc_jax as pt
config = pt.TuneConfig(steps=12, batch_size=8, heldout_size=2, t1=0.5, dt=1e-3,
                       evaluation_t1=0.5, evaluation_dt=1e-3)
result = pt.tune("ptntsmc", config=config)
print(json.dumps({"file": pt.__file__, "step": result.stats["mean_step_seconds"],
                  "parameters": result.parameters}))
"""


def _run(tree: Path) -> dict:
    output = subprocess.run(
        [sys.executable, "-c", _CHILD, str(tree)], capture_output=True, text=True, check=False
    )
    if output.returncode != 0:
        raise SystemExit(f"the tuning in {tree} failed:\n{output.stderr[-3000:]}")
    return json.loads(output.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    """Print both step times per round and the median throughput ratio."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--reference", type=Path, required=True, help="the other checkout")
    parser.add_argument("--rounds", type=int, default=4, help="rounds (default 4)")
    args = parser.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    print("round   this [ms/step]  reference [ms/step]   ratio")
    ratios = []
    for round_ in range(args.rounds):
        if round_ % 2 == 0:
            this, reference = _run(here), _run(args.reference)
        else:
            reference, this = _run(args.reference), _run(here)
        if this["parameters"] != reference["parameters"]:
            raise SystemExit(
                f"the tuned gains differ: {this['parameters']} {reference['parameters']}"
            )
        ratios.append(reference["step"] / this["step"])
        print(
            f"{round_:5d}   {1e3 * this['step']:14.1f}  {1e3 * reference['step']:19.1f}"
            f"   {ratios[-1]:.3f}",
            flush=True,
        )
    print(f"median throughput ratio (this / reference): {statistics.median(ratios):.3f}")
    print("the tuned gains agree bit for bit")
    return 0


if __name__ == "__main__":
    sys.exit(main())
