"""Cost of one evaluation of a plant's vector field over a batch of states: the two-link arm
(`TwoLinkArm`, `LumpedTwoLinkArm`: a 2 x 2 linear solve per state) against the single joint
(`SingleJointArm`), float64, ``jax.jit(jax.vmap(vector_field))`` compiled ahead of time.

Each call is applied ``--inner`` times inside a ``fori_loop`` (the state fed back, so that XLA
cannot hoist it) so that dispatch does not count; best of ``--repeats`` rounds, the plants
interleaved in each round. On a shared machine read the ratios, not the absolute numbers.

Run from the repository root: ``python benchmarks/bench_manipulator.py``.
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import ptsmc_jax as pj


def _plants():
    return {
        "SingleJointArm": (pj.SingleJointArm(), 2),
        "TwoLinkArm": (pj.TwoLinkArm(), 4),
        "LumpedTwoLinkArm": (pj.LumpedTwoLinkArm(), 4),
    }


def _compiled(plant, states, inputs, inner):
    def field(x, u):
        return plant.vector_field(0.0, x, u)

    batched = jax.vmap(field)

    def loop(x, u):
        # x + 1e-9 * dx keeps each iteration's input dependent on the last one's output
        return jax.lax.fori_loop(0, inner, lambda i, c: c + 1e-9 * batched(c, u), x)

    return jax.jit(loop).lower(states, inputs).compile()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--states", type=int, default=4096)
    parser.add_argument("--inner", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(0)
    runs = {}
    for name, (plant, size) in _plants().items():
        states = jnp.asarray(rng.uniform(-2.0, 2.0, (args.states, size)))
        shape = (args.states,) if size == 2 else (args.states, size // 2)
        inputs = jnp.asarray(rng.normal(size=shape))
        compiled = _compiled(plant, states, inputs, args.inner)
        jax.block_until_ready(compiled(states, inputs))
        runs[name] = (compiled, states, inputs)
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(args.repeats):
        for name, (compiled, states, inputs) in runs.items():
            start = time.perf_counter()
            jax.block_until_ready(compiled(states, inputs))
            best[name] = min(best[name], time.perf_counter() - start)
    base = best["SingleJointArm"]
    print(f"vector field over {args.states} states, float64, best of {args.repeats}")
    print(f"{'plant':18s} {'us per call':>12s} {'ns per state':>13s} {'ratio':>7s}")
    for name, seconds in best.items():
        per_call = seconds / args.inner
        print(
            f"{name:18s} {per_call * 1e6:12.1f} {per_call / args.states * 1e9:13.2f} "
            f"{seconds / base:7.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
