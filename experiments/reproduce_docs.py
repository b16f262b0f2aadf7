"""Regenerate the figures and the result table of docs/reproduction.md.

Runs ``ptsmc_jax`` 's ``reproduce`` with its defaults into ``docs/figures/paper`` and writes
the numbers of its ``summary.json`` between the ``reproduce`` markers of the page.

Usage: ``python experiments/reproduce_docs.py``
"""

import argparse
import re
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from ptsmc_jax._reproduce import reproduce  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def fmt(value: float | None) -> str:
    """Seconds, or 'not within the horizon' for ``None`` (JSON for inf)."""
    return "not within the horizon" if value is None else f"{value:.4f}"


def main() -> None:
    """Reproduce and write the table."""
    assert __doc__ is not None
    # no options: --help prints the usage, an unknown argument is refused
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    summary = reproduce(ROOT / "docs" / "figures" / "paper")
    rows = [
        "| controller | settling time of e [s] | paper [s] | reaching time of s, band 0.01 [s] "
        "| band 0.2 [s] | ISE | peak abs(u) [N m] |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, values in summary["controllers"].items():
        rows.append(
            f"| {name} | {fmt(values['settling_time'])} | {values['paper_settling_time']} | "
            f"{fmt(values['reaching_time'])} | {fmt(values['reaching_time_residual_band'])} | "
            f"{values['ise']:.3g} | {values['peak_u']:.3g} |"
        )
    table = "\n".join(rows)
    block = (
        "<!-- reproduce:start -->\nProduced by `python experiments/reproduce_docs.py` "
        f"(predefined bound T1 + T2 = {summary['predefined_bound']:g} s):\n\n"
        + table
        + "\n<!-- reproduce:end -->"
    )
    doc = ROOT / "docs" / "reproduction.md"
    text = re.sub(
        r"<!-- reproduce:start -->.*?<!-- reproduce:end -->", block, doc.read_text(), flags=re.S
    )
    doc.write_text(text)
    print(table)


if __name__ == "__main__":
    main()
