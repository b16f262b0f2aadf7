"""Kernels per step of the tuning loss and of its gradient (docs/tuning.md, "One core is
faster than two").

Compiles `ptsmc_jax._tune._loss_value` (the batch loss, a forward rollout) and
`_loss_and_gradient` (two-level checkpointed reverse mode, the default of `tune`) for the
paper's PT-NTSMC with the ENN, and counts the fused kernels in each loop body of the optimised
HLO that XLA runs per step (bodies with more than ten fusions), with the shapes they produce.

Usage: ``python benchmarks/tune_kernels.py [--batch 256] [--t1 0.2]`` (about 30 s).
"""

import argparse
import collections
import re

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import ptsmc_jax as pj  # noqa: E402
from ptsmc_jax._tune import (  # noqa: E402
    _loss_and_gradient,
    _loss_value,
    _RolloutSpec,
    checkpoint_block,
    resolve_lower_bounds,
    resolve_parameters,
    sample_initial_states,
    step_count,
    to_unconstrained,
)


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
    system = pj.paper_example("ptntsmc")
    names = resolve_parameters(system, None)
    bounds = resolve_lower_bounds(system, names, None)
    values = {k: float(v) for k, v in pj.get_parameters(system).items()}
    u0 = to_unconstrained(names, values, bounds)
    states, _ = sample_initial_states(pj.TuneConfig(batch_size=args.batch, heldout_size=1))
    steps = step_count(0.0, args.t1, 1e-4)
    spec = _RolloutSpec(
        names,
        args.t1,
        1e-4,
        pj.TuningLoss(),
        "reverse",
        checkpoint_block(steps),
        100.0,
        lower_bounds=tuple(bounds.items()),
    )
    operands = (u0, jnp.asarray(0.01), jnp.asarray(2.5e-3), system, states, spec)
    for label, function in (("loss (forward)", _loss_value), ("gradient", _loss_and_gradient)):
        hlo = function.lower(*operands).compile().compiled.as_text()
        print(f"{label}:")
        for name, count, shapes in loop_bodies(hlo):
            print(f"  {name}: {count} fusions; outputs {shapes}")


if __name__ == "__main__":
    main()
