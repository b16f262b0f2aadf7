"""Why the defaults: the paper's example with one default changed at a time.

Runs PT-NTSMC with the ENN on the paper's arm from x(0) = (pi/6, 0) (float64, Euler,
dt = 1e-4, 6 s) for a few values of K, h and the ENN rates around the defaults, plus the
exact-model and no-model variants, and writes the table between the ``defaults-study``
markers of ``docs/defaults.md``.

Usage: ``python experiments/defaults_study.py``
"""

import argparse
import math
import re
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import ptsmc_jax as pt  # noqa: E402
from ptsmc_jax import with_parameters  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

#: (label, approximator, parameter overrides); the first row is the default.
VARIANTS: list[tuple[str, str, dict[str, float]]] = [
    ("defaults", "enn", {}),
    ("K = 22 (at the friction bound)", "enn", {"K": 22.0}),
    ("K = 60", "enn", {"K": 60.0}),
    ("h = 10", "enn", {"h": 10.0}),
    ("h = 200", "enn", {"h": 200.0}),
    ("lambda1 = lambda2 = 500", "enn", {"lambda1": 500.0, "lambda2": 500.0}),
    ("lambda1 = lambda2 = 0.5", "enn", {"lambda1": 0.5, "lambda2": 0.5}),
    ("lambda3 = lambda4 = 0", "enn", {"lambda3": 0.0, "lambda4": 0.0}),
    ("lambda3 = lambda4 = 1", "enn", {"lambda3": 1.0, "lambda4": 1.0}),
    ("exact model (fhat = f)", "exact", {}),
    ("no model (fhat = 0)", "none", {}),
]


def fmt(value: float) -> str:
    """Seconds with 4 decimals, or 'not settled'."""
    return f"{value:.4f}" if math.isfinite(value) else "not within 6 s"


def main() -> None:
    """Run every variant and write the table."""
    assert __doc__ is not None
    # no options: --help prints the usage, an unknown argument is refused
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    rows = [
        "| variant | settling time of e [s] | reaching time of s [s] | ISE | peak abs(u) "
        "| chattering |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for label, approximator, overrides in VARIANTS:
        system = with_parameters(pt.paper_example("ptntsmc", approximator), overrides)
        metrics = pt.simulate(
            system, pt.PAPER_INITIAL_STATE, t1=6.0, dt=1e-4, save_every=None, throw=False
        ).metrics
        rows.append(
            f"| {label} | {fmt(float(metrics.settling_time))} | "
            f"{fmt(float(metrics.reaching_time))} | {float(metrics.ise):.3g} | "
            f"{float(metrics.peak_control):.3g} | {float(metrics.chattering):.3g} |"
        )
        print(rows[-1], flush=True)
    table = "\n".join(rows)
    block = (
        "<!-- defaults-study:start -->\nProduced by `python experiments/defaults_study.py` "
        "(bands 0.01 for e and s):\n\n" + table + "\n<!-- defaults-study:end -->"
    )
    doc = ROOT / "docs" / "defaults.md"
    text = doc.read_text() if doc.exists() else ""
    pattern = re.compile(r"<!-- defaults-study:start -->.*?<!-- defaults-study:end -->", re.S)
    text = pattern.sub(block, text) if pattern.search(text) else text + "\n" + block + "\n"
    doc.write_text(text)


if __name__ == "__main__":
    main()
