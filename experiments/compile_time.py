"""Trace, lower and compile time of one rollout of the paper's example (2 s at dt = 1e-4).

Usage: ``python experiments/compile_time.py``
"""

import argparse
import time

import diffrax
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import ptsmc_jax as pt  # noqa: E402
from ptsmc_jax._loop._simulate import _simulate  # noqa: E402


def main() -> None:
    """Print the trace+lower and the compile time for each controller."""
    assert __doc__ is not None
    # no options: --help prints the usage, an unknown argument is refused
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    for controller in ("ptntsmc", "fixed_time"):
        system = pt.paper_example(controller, "enn")
        x0 = jnp.asarray(pt.PAPER_INITIAL_STATE)
        options = (0.0, 2.0, 1e-4, diffrax.Euler(), 1, 1e-2, None, 1e8, False, False)
        start = time.perf_counter()
        lowered = _simulate.lower(system, x0, *options)
        traced = time.perf_counter()
        lowered.compile()
        compiled = time.perf_counter()
        print(
            f"{controller}: trace+lower {traced - start:.2f} s, compile {compiled - traced:.2f} s"
        )


if __name__ == "__main__":
    main()
