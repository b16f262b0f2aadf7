"""The ``ptsmc`` command line: one sub-command per research workflow.

Each sub-command lives in its own module that exposes ``register(subparsers)`` (adding a
parser whose defaults set ``run``) and ``run(args) -> int``. Only the module of the
sub-command on the command line is imported (``ptsmc --help`` imports none), so the help
answers without starting JAX. Bad arguments exit with code 2 and a message naming the
argument, as argparse does; so do bad values found by the input checks (``ValueError``, and
the ``TypeError`` of an object of the wrong class) and a path that cannot be written or read
(``OSError``: one line naming the path and the problem).
"""

import argparse
import importlib
import os
import sys
import warnings
from collections.abc import Sequence

from ._cli._format import HelpFormatter as HelpFormatter
from ._core._names import CACHE_VARIABLE

#: Sub-command -> (its module, the one-line help ``ptsmc --help`` lists).
COMMANDS: dict[str, tuple[str, str]] = {
    "reproduce": (
        "ptsmc_jax._cli._reproduce",
        "reproduce the paper's example: six figures and summary.json",
    ),
    "sweep": (
        "ptsmc_jax._cli._sweep",
        "settling time over many initial states (results.csv, meta.json, figures)",
    ),
    "tune": (
        "ptsmc_jax._cli._tune",
        "tune a controller's gains by gradient descent through the rollout",
    ),
    "worst-case": (
        "ptsmc_jax._cli._worst_case",
        "search a box of scenarios for the one that breaks the predefined-time bound",
    ),
}

#: The sub-command modules, in the order of ``ptsmc --help``.
COMMAND_MODULES: list[str] = [module for module, _ in COMMANDS.values()]


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``ptsmc`` argument parser.

    With ``command=None`` every sub-command is registered by its module. With a sub-command
    name only that module is imported and registers its parser; the others are listed by name
    and help only (enough for ``ptsmc --help`` and for argparse's choice of sub-command).
    """
    parser = argparse.ArgumentParser(
        prog="ptsmc", description="Predefined-time sliding mode control research toolkit."
    )
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in COMMANDS.items():
        if command is None or name == command:
            importlib.import_module(module).register(subparsers)
            subparsers.choices[name].add_argument(
                "--no-cache",
                action="store_true",
                help="compile every program anew: do not use the persistent compilation cache "
                f"(the per-user cache folder, or ${CACHE_VARIABLE}; {CACHE_VARIABLE}=off "
                "turns it off too)",
            )
        else:
            subparsers.add_parser(name, help=help_text)
    return parser


def _command_in(argv: Sequence[str]) -> str:
    """The sub-command named on the command line, or ``""`` (the top-level options take no
    values, so it is the first word that is not an option)."""
    word = next((item for item in argv if not item.startswith("-")), "")
    return word if word in COMMANDS else ""


def _select_file_backend() -> None:
    """Draw with Agg: the sub-commands write figures to files and assume no display. Only the
    command line does this; the library leaves the user's matplotlib backend alone."""
    import matplotlib

    matplotlib.use("Agg")


def _describe_os_error(error: OSError) -> str:
    problem = error.strerror or str(error) or type(error).__name__
    if error.filename is None:
        return f"{problem} ({type(error).__name__})"
    path = os.fsdecode(error.filename)
    if error.filename2 is not None:
        path += f"' -> '{os.fsdecode(error.filename2)}"
    return f"cannot access '{path}': {problem}"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ptsmc`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_in(argv))
    args = parser.parse_args(argv)
    _select_file_backend()
    if not args.no_cache:
        from ._execute import enable_compilation_cache

        enable_compilation_cache()
    try:
        with warnings.catch_warnings():
            if getattr(args, "float32", False):  # asked for: no warning that it is float32
                warnings.filterwarnings("ignore", message="jax_enable_x64")
            return int(args.run(args) or 0)
    except ValueError as error:
        message = str(error)
    except TypeError as error:
        from ._core._validation import InputTypeError

        if not isinstance(error, InputTypeError):  # a bug, not a bad input: keep the traceback
            raise
        message = str(error)
    except OSError as error:
        message = _describe_os_error(error)
    print(f"ptsmc {args.command}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
