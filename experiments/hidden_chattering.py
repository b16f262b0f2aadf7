"""How often the hard sign flips, against the surrogate's estimate (docs/tuning.md).

One trajectory of the paper's example (PT-NTSMC with the ENN, arm with friction, the paper's
initial state, 2 s at dt = 1e-4): the discontinuous loop, and its smooth surrogate
(`ptsmc_jax.smooth_surrogate`) at two ``epsilon``. Per time window it prints

- the fraction of steps on which ``sign(s)`` of the hard loop flips,
- the hard loop's ``|u_k - u_(k-1)|`` per step in units of ``2K/|g|`` (a flip's jump),
- the surrogate's ``q = 1 - |tanh(s/epsilon)|`` (`SmoothSign.hard_flip_fraction`), the
  flip fraction its hidden-chattering term ``H`` assumes.

Usage: ``python experiments/hidden_chattering.py`` (about 10 s).
"""

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ptsmc_jax as pt  # noqa: E402

WINDOWS = ((0.0, 0.2), (0.2, 0.5), (0.5, 1.0), (1.0, 1.5), (1.5, 2.0))


def main() -> None:
    """Print the table of the module docstring."""
    assert __doc__ is not None
    # no options: --help prints the usage, an unknown argument is refused
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    system = pt.paper_example("ptntsmc")
    dt, t1 = 1e-4, 2.0
    hard = pt.simulate(system, pt.PAPER_INITIAL_STATE, t1=t1, dt=dt)
    time = np.asarray(hard.time)[1:]
    s, u = np.asarray(hard.sliding_variable), np.asarray(hard.inputs)
    flips = np.sign(s[1:]) != np.sign(s[:-1])
    k = float(system.controller.reaching_law.switching_gain)
    g = float(system.plant.input_gain(jnp.zeros(2)))
    jumps = np.abs(np.diff(u)) / (2 * k / abs(g))
    surrogates = {}
    for epsilon in (0.03, 0.01):
        smooth = pt.simulate(
            pt.smooth_surrogate(system, epsilon), pt.PAPER_INITIAL_STATE, t1=t1, dt=dt
        )
        switching = pt.SmoothSign(epsilon)
        surrogates[epsilon] = np.asarray(switching.hard_flip_fraction(smooth.sliding_variable))[1:]
    header = "| window [s] | hard: flip fraction | hard: jump per step / (2K/g) | "
    header += " | ".join(f"surrogate q, epsilon = {e:g}" for e in surrogates) + " |"
    print(header)
    print("|---" * (3 + len(surrogates)) + "|")
    for lo, hi in WINDOWS:
        inside = (time > lo) & (time <= hi)
        cells = [f"{flips[inside].mean():.3f}", f"{jumps[inside].mean():.3f}"]
        cells += [f"{q[inside].mean():.3f}" for q in surrogates.values()]
        print(f"| {lo:g}-{hi:g} | " + " | ".join(cells) + " |")
    print(
        f"jump at a flip / (2K/g): {jumps[flips].mean():.4f}; elsewhere {jumps[~flips].mean():.4f}"
    )


if __name__ == "__main__":
    main()
