"""``ptsmc sweep``: a Monte-Carlo settling-time sweep of the paper's example (docs/sweeps.md)."""

import argparse
import json
import math
import sys
from pathlib import Path

from .._core._names import APPROXIMATORS, CONTROLLERS, SAMPLER_NAMES
from ._format import HelpFormatter
from ._scenario import (
    add_scenario_arguments,
    add_x0_range_argument,
    box_ranges,
    build_parameter_sampler,
    build_system,
    check_scenario_arguments,
    check_x0,
    law_options,
    parse_x0,
    parse_x0_ranges,
)


def register(subparsers) -> None:
    """Add the ``sweep`` sub-command."""
    parser = subparsers.add_parser(
        "sweep",
        formatter_class=HelpFormatter,
        help="settling time over many scenarios (results.csv, meta.json, figures)",
        description="Simulate the paper's closed loop over N scenarios (initial states, and "
        "with --vary leaves of the true loop; vmapped, chunked, spread over all devices, "
        "resumable) and write DIR/results.csv, DIR/meta.json and two figures. Restarting "
        "with the same --out continues an interrupted sweep.",
    )
    parser.add_argument("--controller", choices=CONTROLLERS, default="ptntsmc", help="controller")
    parser.add_argument(
        "--approximator", choices=APPROXIMATORS, default="enn", help="approximator of f"
    )
    parser.add_argument("--n", type=int, required=True, metavar="N", help="number of scenarios")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="sampling seed")
    parser.add_argument(
        "--sampler", choices=SAMPLER_NAMES, default=None, help="initial states (default box)"
    )
    parser.add_argument(
        "--x1-range", type=float, nargs=2, metavar=("A", "B"), help="box/grid: x1(0) range"
    )
    parser.add_argument(
        "--x2-range", type=float, nargs=2, metavar=("A", "B"), help="box/grid: x2(0) range"
    )
    add_x0_range_argument(parser)
    parser.add_argument("--radius-min", type=float, metavar="R", help="log-radius: min |e(0)|")
    parser.add_argument("--radius-max", type=float, metavar="R", help="log-radius: max |e(0)|")
    parser.add_argument("--params", metavar="FILE", help="params.json overriding the gains")
    parser.add_argument("--chunk", type=int, default=4096, metavar="C", help="states per chunk")
    parser.add_argument("--t1", type=float, default=2.0, metavar="T", help="horizon [s]")
    parser.add_argument(
        "--dt", type=float, default=1e-3, metavar="DT", help="step [s] (reproduce's is 1e-4)"
    )
    parser.add_argument(
        "--tolerance", type=float, default=1e-2, help="band of |e| of the settling time"
    )
    parser.add_argument(
        "--sliding-tolerance",
        type=float,
        default=0.1,
        help="band of |s| for the reaching time (default 0.1: at dt = 1e-3 the discrete-time "
        "chattering of s in sliding reaches about 0.05)",
    )
    parser.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--no-figures", action="store_true", help="skip the two figures")
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="W",
        help="compute the chunks in W worker processes, one CPU each (Linux; same results, "
        "faster on a CPU: docs/sweeps.md)",
    )
    add_scenario_arguments(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.set_defaults(run=run)


def _check_arguments(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` (exit code 2) for arguments that cannot give a sweep."""
    if args.n <= 0:
        raise ValueError(f"--n {args.n} is not allowed: the number of states must be >= 1")
    if args.chunk <= 0:
        raise ValueError(f"--chunk {args.chunk} is not allowed: it must be >= 1")
    if args.seed < 0:
        raise ValueError(f"--seed {args.seed} is not allowed: it must be >= 0")
    for name in ("t1", "dt", "tolerance", "sliding_tolerance", "radius_min", "radius_max"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            flag = "--" + name.replace("_", "-")
            raise ValueError(f"{flag} {value} is not allowed: it must be a positive number")
    check_scenario_arguments(args)
    if args.x0 is not None:
        given = [
            flag
            for flag, value in (
                ("--sampler", args.sampler),
                ("--x1-range", args.x1_range),
                ("--x2-range", args.x2_range),
                ("--x0-range", args.x0_range),
                ("--radius-min", args.radius_min),
                ("--radius-max", args.radius_max),
            )
            if value is not None
        ]
        if given:
            raise ValueError(
                f"--x0 fixes the initial state: it cannot be used with {' and '.join(given)}"
            )
    if args.radius_min is not None or args.radius_max is not None:
        from .._scenarios._samplers import LogRadiusSampler

        # A flag not given stands for the sampler's default, named as such.
        given = {"min": args.radius_min, "max": args.radius_max}
        shown = {
            end: f"--radius-{end} {value}"
            if value is not None
            else f"the default radius-{end} {getattr(LogRadiusSampler, f'radius_{end}')}"
            for end, value in given.items()
        }
        low = LogRadiusSampler.radius_min if args.radius_min is None else args.radius_min
        high = LogRadiusSampler.radius_max if args.radius_max is None else args.radius_max
        if not low < high:
            raise ValueError(
                f"{shown['min']} and {shown['max']} are not allowed: radius-min must be "
                "smaller than radius-max"
            )


def run(args: argparse.Namespace) -> int:
    """Run ``ptsmc sweep``."""
    _check_arguments(args)
    if args.x0 is not None:
        parse_x0(args.x0)
    ranges = parse_x0_ranges(args.x0_range)
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    from .._loop._params import load_parameters
    from .._scenarios._samplers import FixedState, make_sampler
    from .._scenarios._scenario import ScenarioSampler

    state_names = build_system(args, args.controller, args.approximator).state_names
    initial = (
        FixedState(check_x0(args.x0, state_names))
        if args.x0 is not None
        else make_sampler(
            args.sampler or "box",
            x1_range=args.x1_range,
            x2_range=args.x2_range,
            ranges=None if ranges is None else box_ranges(ranges, state_names),
            radius_min=args.radius_min,
            radius_max=args.radius_max,
        )
    )
    sampler = ScenarioSampler(initial, build_parameter_sampler(args))
    sampler.check_size(args.n)
    parameters: dict[str, float] = {}
    if args.params is not None:
        named, parameters = load_parameters(args.params)
        if named is not None and named != args.controller:
            raise ValueError(
                f"params file {args.params!r} holds gains of controller {named!r}, not of "
                f"--controller {args.controller}"
            )

    from .._loop._options import RolloutOptions
    from .._loop._params import with_parameters
    from .._workflows._sweep import sweep

    system = build_system(args, args.controller, args.approximator)
    system = with_parameters(system, parameters)
    sampler.check_system(system)
    command = {
        "command": "ptsmc sweep",
        "argv": sys.argv[1:],
        "controller": args.controller,
        "approximator": args.approximator,
        "disturbance": args.disturbance,
        "vary": args.vary,
        "params_file": args.params,
        **law_options(args),
    }
    try:
        result = sweep(
            system,
            sampler,
            n=args.n,
            seed=args.seed,
            options=RolloutOptions(
                t1=args.t1,
                dt=args.dt,
                tolerance=args.tolerance,
                sliding_tolerance=args.sliding_tolerance,
            ),
            dtype="float32" if args.float32 else "float64",
            chunk_size=args.chunk,
            out=args.out,
            progress=not args.no_progress,
            config=command,
            workers=args.workers,
        )
    except KeyboardInterrupt:
        print(
            f"ptsmc sweep: interrupted; the finished chunks are in {args.out}/chunks, run the "
            "same command again to continue",
            file=sys.stderr,
        )
        return 130
    if jax.process_index() != 0:
        return 0
    out = Path(args.out)
    if not args.no_figures:
        from ..plotting import save_sweep_figures

        label = f"{args.controller} ({args.approximator}, {args.disturbance})"
        save_sweep_figures(result, out, label=label)
    settled = result.settling_time[~result.diverged]
    finite = settled[[math.isfinite(t) for t in settled]]
    meta = result.meta
    summary = {
        "states": len(result),
        "diverged": int(result.diverged.sum()),
        "not_settled": int(len(settled) - len(finite)),
        "largest_settling_time": float(finite.max()) if len(finite) else None,
        "predefined_bound": meta["predefined_bound"],
        "wall_time_s": round(meta["wall_time_s"], 3),
        "devices": meta["device_count"],
    }
    written = "results.csv and meta.json" + ("" if args.no_figures else " and two figures")
    print(json.dumps(summary) + f"\n{written} written to {out}")
    return 0
