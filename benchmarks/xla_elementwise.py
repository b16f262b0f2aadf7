"""Cost of XLA's elementwise transcendentals on this CPU, per element (wall time, all threads).

The rollout's kernels are elementwise loops over ``(states, 25)`` or ``(states,)`` arrays; what
they cost depends on whether XLA vectorises the operation (``exp`` is an inlined polynomial,
``pow`` in float64 a scalar libm call per element) and on the layout (batch on the leading or
the trailing axis). Each operation is applied 100 times inside a ``fori_loop`` so that dispatch
does not count; best of ``--repeats``.

Run from the repository root: ``python benchmarks/xla_elementwise.py``.
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

OPERATIONS = {
    "add": lambda a: a + 1.0,
    "exp": jnp.exp,
    "exp(a / (a^2 + 1))": lambda a: jnp.exp(a / (a * a + 1)),
    "log": lambda a: jnp.log(-a),
    "|a|^0.2 (pow)": lambda a: jnp.abs(a) ** 0.2,
    "exp(0.2 log|a|)": lambda a: jnp.exp(0.2 * jnp.log(jnp.abs(a))),
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--states", type=int, default=2048)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    shapes = {"(states, 25)": (args.states, 25), "(25, states)": (25, args.states)}
    print("dtype    layout        operation             ns/element")
    for dtype in (jnp.float64, jnp.float32):
        for layout, shape in shapes.items():
            values = np.random.default_rng(0).normal(size=shape)
            x = -jnp.abs(jnp.asarray(values, dtype)) - 0.1
            for name, operation in OPERATIONS.items():

                def loop(a, operation=operation):
                    return jax.lax.fori_loop(0, 100, lambda i, c: operation(c) * 0.5 + a, a)

                compiled = jax.jit(loop).lower(x).compile()
                jax.block_until_ready(compiled(x))
                best = float("inf")
                for _ in range(args.repeats):
                    start = time.perf_counter()
                    jax.block_until_ready(compiled(x))
                    best = min(best, time.perf_counter() - start)
                print(
                    f"{jnp.dtype(dtype).name:8s} {layout:13s} {name:21s} "
                    f"{best / 100 / x.size * 1e9:8.2f}"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
