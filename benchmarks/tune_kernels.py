"""Kernels per step of the tuning loss and of its gradient (docs/tuning.md, "One core is
faster than two").

Compiles `ptsmc_jax._workflows._tuning_loss._loss_value` (the batch loss, a forward rollout) and
`_loss_and_gradient` (two-level checkpointed reverse mode, the default of `tune`) for the
paper's PT-NTSMC with the ENN, and counts the fused kernels in each loop body of the optimised
HLO that XLA runs per step (bodies with more than ten fusions), with the shapes they produce.

Usage: ``python benchmarks/tune_kernels.py [--batch 256] [--t1 0.2]`` (about 30 s).
"""

import argparse
import collections
import re
from types import SimpleNamespace

import equinox as eqx
from bench_tune import _setup

from ptsmc_jax._workflows._tuning_loss import _loss_and_gradient, _loss_value


def loop_bodies(hlo: str) -> list[tuple[str, int, list[tuple[str, int]]]]:
    """``(computation name, fusions, most common output shapes)`` of every computation of the
    optimised HLO text with more than ten fusions."""
    rows = []
    for computation in re.split(r"\n(?=\S.*\{\n)", hlo):
        shapes = re.findall(r"= (\S+) fusion\(", computation)
        if len(shapes) > 10:
            name = computation.split(" ", 1)[0].lstrip("%")
            rows.append((name, len(shapes), collections.Counter(shapes).most_common(4)))
    return rows


def main() -> None:
    """Print the fusion counts of the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--t1", type=float, default=0.2)
    args = parser.parse_args()
    # The same loop, states and spec as `bench_tune.py cost` (float64, epsilon = 0.01).
    setup = SimpleNamespace(
        controller="ptntsmc",
        float32=False,
        batch=args.batch,
        seed=0,
        t1=args.t1,
        dt=1e-4,
        epsilon=0.01,
        friction_smoothing=2.5e-3,
    )
    system, u0, states, spec, epsilon, smoothing, _ = _setup(setup)
    operands = (u0, epsilon, smoothing, system, states, spec)
    gradient = eqx.filter_jit(_loss_and_gradient)
    for label, function in (("loss (forward)", _loss_value), ("gradient", gradient)):
        hlo = function.lower(*operands).compile().compiled.as_text()
        print(f"{label}:")
        for name, count, shapes in loop_bodies(hlo):
            print(f"  {name}: {count} fusions; outputs {shapes}")


if __name__ == "__main__":
    main()
