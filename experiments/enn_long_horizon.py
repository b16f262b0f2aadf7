"""Why a few ENN trajectories run away after several seconds at dt = 1e-3 (docs/benchmarks.md).

The benchmark's initial states (``benchmarks/closed_loop_common.initial_states``: 2048 states
around the paper's ``(pi/6, 0)``) rolled out over 10 s with the paper's example (PT-NTSMC,
ENN, arm with friction) at ``dt = 1e-3``: it prints which states diverge and when, then
follows the first of them at ``dt = 1e-3`` and at ``dt = 1e-4`` (the default of `simulate`,
``ptsmc reproduce`` and ``ptsmc tune``): tracking error, sliding variable, control, the ENN's
estimate and the extremes of its weights, widths and centres over time.

Usage: ``python experiments/enn_long_horizon.py`` (about 20 s).
"""

import argparse
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ptsmc_jax as pt  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from closed_loop_common import initial_states  # noqa: E402

TIMES = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 6.4, 10.0)


def main() -> None:
    """Print the divergent states and the two trajectories of the module docstring."""
    assert __doc__ is not None
    # no options: --help prints the usage, an unknown argument is refused
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    system = pt.paper_example("ptntsmc")
    states = initial_states(2048, 0)

    def final(x0):
        rollout = system.rollout(x0, t0=0.0, t1=10.0, dt=1e-3, save_every=None)
        return rollout.metrics.divergence_time

    divergence = np.asarray(eqx.filter_jit(jax.vmap(final))(jnp.asarray(states)))
    bad = np.flatnonzero(np.isfinite(divergence))
    print(f"dt = 1e-3, 10 s: {bad.size} of {len(states)} states diverge")
    for i in bad:
        print(f"  state {i}: x0 = {states[i]}, diverged at t = {divergence[i]:.3f} s")
    if not bad.size:
        return
    x0 = states[bad[0]]
    for dt in (1e-3, 1e-4):
        response = pt.simulate(system, x0, t1=10.0, dt=dt, save_every=round(0.01 / dt), throw=False)
        enn = response.approximator
        assert isinstance(enn, pt.EmotionalNN)
        time = np.asarray(response.time)
        print(
            f"\nstate {bad[0]} at dt = {dt:g}: divergence time {response.metrics.divergence_time}"
        )
        print(
            "| t [s] | e | s | u | fhat | max abs V | max abs W | widths min / max "
            "| centres min / max |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for t in TIMES:
            k = min(int(np.searchsorted(time, t)), len(time) - 1)
            widths, centres = np.asarray(enn.widths[k]), np.asarray(enn.centres[k])
            print(
                f"| {time[k]:.2f} | {float(response.tracking_error[k]):.3g} "
                f"| {float(response.sliding_variable[k]):.3g} | {float(response.inputs[k]):.3g} "
                f"| {float(response.estimate[k]):.3g} "
                f"| {np.abs(np.asarray(enn.amygdala_weights[k])).max():.3g} "
                f"| {np.abs(np.asarray(enn.orbitofrontal_weights[k])).max():.3g} "
                f"| {widths.min():.3g} / {widths.max():.3g} "
                f"| {centres.min():.3g} / {centres.max():.3g} |"
            )


if __name__ == "__main__":
    main()
