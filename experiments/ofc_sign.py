"""What the printed sign of (35) does: W' = +lambda2 g s against the consistent -lambda2 g s.

Runs the paper's example (PT-NTSMC, ENN, defaults) with both signs of the orbitofrontal
law, writes ``docs/figures/ofc_sign.png`` and the table between the ``ofc-sign`` markers of
``docs/departures.md``.

Usage: ``python experiments/ofc_sign.py``
"""

import argparse
import math
import re
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

import ptsmc_jax as pt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    """Simulate both signs and write the figure and the table."""
    assert __doc__ is not None
    # no options: --help prints the usage, an unknown argument is refused
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    import matplotlib.pyplot as plt

    from ptsmc_jax import plotting

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    rows = [
        "| OFC law | settling time of e [s] | max abs(e) after 1 s [rad] | ISE | "
        "max abs(W) at the end | result |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for printed in (False, True):
        base = pt.paper_example("ptntsmc", "enn")
        adaptation = pt.enn_adaptation(printed_ofc_sign=printed)
        system = eqx.tree_at(lambda s: s.adaptation, base, adaptation)
        response = pt.simulate(
            system, pt.PAPER_INITIAL_STATE, t1=6.0, dt=1e-4, save_every=10, throw=False
        )
        label = "printed W' = +lambda2 g s" if printed else "consistent W' = -lambda2 g s"
        plotting.error_plot(response, ax=axes[0], label=label)
        approximator = response.approximator
        assert isinstance(approximator, pt.EmotionalNN)
        w_norm = np.max(np.abs(np.asarray(approximator.orbitofrontal_weights)), axis=1)
        axes[1].semilogy(np.asarray(response.time), w_norm, label=label)
        late = np.asarray(response.time) > 1.0
        settling = float(response.metrics.settling_time)
        rows.append(
            f"| {label} | {settling:.4f} |" if math.isfinite(settling) else f"| {label} | never |"
        )
        rows[-1] += (
            f" {np.max(np.abs(np.asarray(response.tracking_error)[late])):.3g} |"
            f" {float(response.metrics.ise):.3g} | {w_norm[-1]:.3g} |"
            f" {response.result._value} |"
        )
        print(rows[-1], flush=True)
    axes[0].set_title("tracking error")
    axes[1].set(title="max abs(W) over the nodes", xlabel="time [s]")
    for ax in axes:
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.savefig(ROOT / "docs" / "figures" / "ofc_sign.png", dpi=120)
    table = "\n".join(rows)
    block = (
        "<!-- ofc-sign:start -->\nProduced by `python experiments/ofc_sign.py` (result 0 = "
        "successful):\n\n" + table + "\n<!-- ofc-sign:end -->"
    )
    doc = ROOT / "docs" / "departures.md"
    text = doc.read_text()
    pattern = re.compile(r"<!-- ofc-sign:start -->.*?<!-- ofc-sign:end -->", re.S)
    text = pattern.sub(block, text) if pattern.search(text) else text + "\n" + block + "\n"
    doc.write_text(text)


if __name__ == "__main__":
    main()
