"""The ``ptsmc`` command line: one sub-command per research workflow.

Each sub-command lives in its own module that exposes ``register(subparsers)`` (adding a
parser whose defaults set ``run``) and ``run(args) -> int``. Bad arguments exit with code 2
and a message naming the argument, as argparse does.
"""

import argparse
import importlib
import sys
from collections.abc import Sequence

COMMAND_MODULES: list[str] = [
    "ptsmc_jax._cli_reproduce",
    "ptsmc_jax._cli_sweep",
    "ptsmc_jax._cli_tune",
]


def build_parser() -> argparse.ArgumentParser:
    """The ``ptsmc`` argument parser with every registered sub-command."""
    parser = argparse.ArgumentParser(
        prog="ptsmc", description="Predefined-time sliding mode control research toolkit."
    )
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ptsmc`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except ValueError as error:
        print(f"ptsmc {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
