"""``ptsmc worst-case``: search a box of scenarios for the one that falsifies the predefined-time
bound (docs/worst_case.md)."""

import argparse
import json
import math
import sys
from pathlib import Path

from .._core._names import APPROXIMATORS, CONTROLLERS, SEARCH_METHODS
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
    parse_x0_ranges,
)

OBJECTIVE_NAMES = ("robustness", "settling_time", "reaching_time", "ise", "peak_u", "chattering")
METHOD_NAMES = SEARCH_METHODS


def register(subparsers) -> None:
    """Add the ``worst-case`` sub-command."""
    parser = subparsers.add_parser(
        "worst-case",
        formatter_class=HelpFormatter,
        help="search a box of scenarios for the one that breaks the predefined-time bound",
        description="Search initial states (and --vary leaves of the true loop) for the "
        "scenario that falsifies 'from T1 + T2 on, |e| stays below the band' (robustness) or "
        "maximises a metric, with batched rollouts; write DIR/worst.json, DIR/history.csv and "
        "two figures. Several --method values run one after the other with the same budget. "
        "Restarting with the same --out continues an interrupted search.",
    )
    parser.add_argument("--controller", choices=CONTROLLERS, default="ptntsmc", help="controller")
    parser.add_argument(
        "--approximator", choices=APPROXIMATORS, default="enn", help="approximator of f"
    )
    parser.add_argument(
        "--sampler", choices=("box",), default="box", help="the search space's initial states"
    )
    parser.add_argument(
        "--x1-range",
        type=float,
        nargs=2,
        default=None,
        metavar=("A", "B"),
        help="x1(0) range [rad] (default: -1.5 1.5)",
    )
    parser.add_argument(
        "--x2-range",
        type=float,
        nargs=2,
        default=None,
        metavar=("A", "B"),
        help="x2(0) range [rad/s] (default: -3 3)",
    )
    add_x0_range_argument(parser)
    parser.add_argument("--objective", default="robustness", help=f"one of {OBJECTIVE_NAMES}")
    parser.add_argument(
        "--method",
        default="cmaes",
        help=f"one or several (comma-separated) of {METHOD_NAMES} (default cmaes: the soonest "
        "to psy-taliro's best on both benchmark loops, docs/benchmarks.md)",
    )
    parser.add_argument("--budget", type=int, default=1024, metavar="N", help="rollouts per method")
    parser.add_argument("--batch", type=int, default=64, metavar="B", help="candidates per batch")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="search seed")
    parser.add_argument("--t1", type=float, default=2.0, metavar="H", help="horizon [s]")
    parser.add_argument("--dt", type=float, default=1e-3, metavar="DT", help="step [s]")
    parser.add_argument("--tolerance", type=float, default=1e-2, help="band of |e| [rad]")
    parser.add_argument(
        "--requirement-start",
        type=float,
        default=None,
        metavar="T",
        help="where the requirement's window starts [s] (default: T1 + T2 of the PT-NTSMC; "
        "needed for the other controllers, which have no predefined bound)",
    )
    parser.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop each method after this many seconds; hybrid also splits its stages by "
        "this time (default: none)",
    )
    parser.add_argument("--params", metavar="FILE", help="params.json overriding the gains")
    parser.add_argument("--workers", type=int, default=None, metavar="W", help="CPU workers")
    parser.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--no-figures", action="store_true", help="skip the two figures")
    add_scenario_arguments(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.set_defaults(run=run)


def _check(args: argparse.Namespace) -> list[str]:
    if args.objective not in OBJECTIVE_NAMES:
        raise ValueError(
            f"--objective {args.objective!r} is not allowed: use one of "
            f"{', '.join(OBJECTIVE_NAMES)}"
        )
    methods = [m.strip() for m in args.method.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHOD_NAMES]
    if not methods or unknown:
        raise ValueError(
            f"--method {args.method!r} is not allowed: use one or several of "
            f"{', '.join(METHOD_NAMES)}"
        )
    if args.budget < 1:
        raise ValueError(f"--budget {args.budget} is not allowed: it must be >= 1")
    if args.batch < 1:
        raise ValueError(f"--batch {args.batch} is not allowed: it must be >= 1")
    if args.seed < 0:
        raise ValueError(f"--seed {args.seed} is not allowed: it must be >= 0")
    if args.x0_range is not None and (args.x1_range is not None or args.x2_range is not None):
        raise ValueError(
            "--x0-range cannot be used with --x1-range or --x2-range (they are the single "
            "joint's spellings of --x0-range x1=LOW:HIGH and x2=LOW:HIGH)"
        )
    ranges = parse_x0_ranges(args.x0_range) or {}
    if args.x1_range is not None:
        ranges["x1"] = tuple(args.x1_range)
    if args.x2_range is not None:
        ranges["x2"] = tuple(args.x2_range)
    for name, (low, high) in ranges.items():
        flag = f"--{name}-range" if args.x0_range is None else f"--x0-range {name}="
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise ValueError(f"{flag} {low} {high} is not allowed: the box is empty (need A <= B)")
    args.box = ranges
    for name in ("t1", "dt", "tolerance", "time_limit"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"--{name.replace('_', '-')} {value} is not allowed: it must be > 0")
    check_scenario_arguments(args)
    return methods


def run(args: argparse.Namespace) -> int:
    """Run ``ptsmc worst-case``."""
    methods = _check(args)
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    from .._loop._options import RolloutOptions
    from .._loop._params import load_parameters, with_parameters
    from .._scenarios._samplers import BoxSampler, FixedState
    from .._scenarios._scenario import ScenarioSampler
    from .._workflows._worst_case import worst_case

    system = build_system(args, args.controller, args.approximator)
    names = system.state_names
    initial = (
        FixedState(check_x0(args.x0, names))
        if args.x0 is not None
        else BoxSampler(ranges=box_ranges(args.box, names))
    )
    space = ScenarioSampler(initial, build_parameter_sampler(args))
    if args.params is not None:
        _, values = load_parameters(args.params)
        system = with_parameters(system, values)
    command = {
        "command": "ptsmc worst-case",
        "argv": sys.argv[1:],
        **{key: getattr(args, key) for key in _REPLAYED},
        # Recorded only where not the default, so that older records still compare.
        **{key: getattr(args, key) for key, default in _NUMERICS if getattr(args, key) != default},
        **law_options(args),
    }
    out = Path(args.out)
    results = {}
    try:
        for method in methods:
            folder = out if len(methods) == 1 else out / method
            results[method] = worst_case(
                system,
                space,
                objective=args.objective,
                method=method,
                budget=args.budget,
                seed=args.seed,
                batch_size=args.batch,
                options=RolloutOptions(
                    t1=args.t1,
                    dt=args.dt,
                    tolerance=args.tolerance,
                    requirement_start=args.requirement_start,
                ),
                time_limit=args.time_limit,
                out=folder,
                workers=args.workers,
                progress=not args.no_progress,
                config=command,
            )
    except KeyboardInterrupt:
        print(
            f"ptsmc worst-case: interrupted; the finished batches are in {out}, run the same "
            "command again to continue",
            file=sys.stderr,
        )
        return 130
    best_method = max(results, key=lambda m: results[m].badness)
    best = results[best_method]
    if len(methods) > 1:
        from .._execute import write_json, write_text

        lines = ["method,evaluations,wall_time_s,best_value"]
        for name, found in results.items():
            history = found.history
            for count, seconds, value in zip(
                history["evaluations"], history["wall_time_s"], history["best_value"], strict=True
            ):
                lines.append(f"{name},{int(count)},{float(seconds)!r},{float(value)!r}")
        write_text(out / "history.csv", "\n".join(lines) + "\n")

        write_json(
            out / "worst.json",
            best.report()
            | {
                "methods": {
                    m: {"value": r.value, "scenario": r.scenario, "evaluations": r.evaluations}
                    for m, r in results.items()
                }
            },
        )
    if not args.no_figures:
        _figures(out, results, best, args)
    summary = {
        "method": best_method,
        "objective": best.objective,
        "value": best.value,
        "falsified": best.falsified,
        "scenario": best.scenario,
        "evaluations": {m: r.evaluations for m, r in results.items()},
    }
    print(json.dumps(summary))
    print(f"worst.json and history.csv written to {out}")
    return 0


#: What worst.json records of the command line, for ``ptsmc reproduce --scenario``.
_REPLAYED = (
    "controller",
    "approximator",
    "disturbance",
    "actuator_limit",
    "rate_limit",
    "sample_period",
    "measurement_noise",
    "params",
    "t1",
    "dt",
    "tolerance",
    "requirement_start",
    "float32",
)
#: The numerical options of the loop, replayed with these defaults where not recorded.
_NUMERICS = (("discretisation", "explicit"), ("anti_windup", "none"))


def _figures(out: Path, results: dict, best, args: argparse.Namespace) -> None:
    from ..plotting import convergence_figure, save_figure, worst_trajectory_figure

    threshold = 0.0 if best.objective == "robustness" else best.bound
    figure = convergence_figure(
        {m: r.history for m, r in results.items()},
        objective=best.objective,
        threshold=threshold,
        title=f"ptsmc worst-case --controller {args.controller} ({args.approximator})",
    )
    save_figure(figure, out / "convergence.png")
    response = replay(out / "worst.json")
    figure = worst_trajectory_figure(
        response,
        bound=best.bound,
        band=args.tolerance,
        title=f"worst scenario: {best.objective} = {best.value:.4g}",
    )
    save_figure(figure, out / "worst_trajectory.png")


def replay(path: str | Path):
    """The `Response` of the scenario in a worst.json written by ``ptsmc worst-case``: the
    same loop, leaves and initial state (``ptsmc reproduce --scenario`` runs it)."""
    from .._loop._params import load_parameters, with_parameters
    from .._loop._simulate import simulate
    from .._scenarios._scenario import scenario_from_record, set_leaves, with_nominal_model

    try:
        report = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"--scenario {str(path)!r} cannot be read: {error}") from None
    command = (report.get("config") or {}).get("extra") or {}
    if command.get("command") != "ptsmc worst-case":
        raise ValueError(
            f"--scenario {str(path)!r} was not written by ptsmc worst-case (no command line to "
            "rebuild the loop from)"
        )
    args = argparse.Namespace(
        **{key: command.get(key) for key in (*_REPLAYED, "surface_law", "reaching_law")},
        **{key: command.get(key, default) for key, default in _NUMERICS},
    )
    system = build_system(args, args.controller, args.approximator)
    if args.params:
        _, values = load_parameters(args.params)
        system = with_parameters(system, values)
    x0, scenario = scenario_from_record(report["scenario"], system.state_names)
    if scenario:
        system = set_leaves(with_nominal_model(system), scenario)
    start = report.get("config", {}).get("requirement_start")
    return simulate(
        system,
        x0,
        t1=args.t1,
        dt=args.dt,
        tolerance=args.tolerance,
        requirement_start=start,
        throw=False,
    )
