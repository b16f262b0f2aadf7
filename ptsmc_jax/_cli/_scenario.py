"""Command-line options of what a batch varies and of the true loop's implementation effects,
shared by ``ptsmc sweep`` and ``ptsmc tune`` (docs/sweeps.md, "Scenarios").

Nothing here imports JAX at parser-build time: ``--help`` answers at once.
"""

import argparse
import dataclasses
import math
from typing import Any

from .._core._names import LAW_NAMES

DESIGN_CHOICES = ("random", "sobol", "lhs", "grid")


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """``--disturbance``, ``--vary``, ``--design``, ``--x0`` and the implementation effects."""
    parser.add_argument(
        "--disturbance",
        default="friction",
        metavar="SPEC",
        help="the true loop's disturbances, '+'-separated: friction (the arm's Stribeck "
        "friction), sine, step, random, noise, each with NAME:key=value,... (e.g. "
        "friction+sine:amplitude=10,frequency=2), or none (default: friction)",
    )
    for option, where, names in (
        ("--surface-law", "the surface (7)", "T1, q1, a1, ..."),
        ("--reaching-law", "the reaching law (25)", "T2, q2, a2, ..."),
    ):
        parser.add_argument(
            option,
            default=None,
            metavar="NAME[:key=value,...]",
            help=f"--controller ptntsmc only: the predefined-time law of {where} in place of "
            f"Lemma 1's, one of {', '.join(LAW_NAMES)}, with parameters as in "
            "exponential:q=0.5,predefined_time=0.5 (docs/families.md); its parameters are then "
            f"named {names} (--params, tune --parameters)",
        )
    parser.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH[:log]",
        help="vary a leaf of the closed loop per scenario, named by its dotted path as "
        "print(system) shows it (plant.mass, plant.friction.coulomb, reference.amplitude, "
        "controller.reaching_law.K, disturbance.amplitude, ...); repeatable. Varying plant.* "
        "changes the true plant only: the controller's model stays nominal",
    )
    parser.add_argument(
        "--design",
        choices=DESIGN_CHOICES,
        default="random",
        help="how --vary ranges are sampled: independent uniforms (random, the default), a "
        "scrambled Sobol sequence, a Latin hypercube, or a grid (--grid-points per range)",
    )
    parser.add_argument(
        "--grid-points",
        type=int,
        default=None,
        metavar="P",
        help="--design grid: values per varied range (N = repeats x P^ranges)",
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        metavar="R",
        help="--design grid: scenarios per grid point, each with its own initial state (default 1)",
    )
    parser.add_argument(
        "--x0",
        default=None,
        metavar="X1,X2",
        help="start every scenario from this plant state (a pure parameter sweep)",
    )
    parser.add_argument(
        "--actuator-limit",
        type=float,
        default=None,
        metavar="UMAX",
        help="saturate the applied input, |u| <= UMAX [N m] (default: none)",
    )
    parser.add_argument(
        "--rate-limit",
        type=float,
        default=None,
        metavar="R",
        help="limit the input's rate, |du/dt| <= R [N m/s] (sampled-data: at --sample-period, "
        "by default dt)",
    )
    parser.add_argument(
        "--sample-period",
        type=float,
        default=None,
        metavar="TS",
        help="sampled-data control: compute the input every TS seconds (a multiple of --dt) "
        "and hold it (default: continuous)",
    )
    parser.add_argument(
        "--measurement-noise",
        type=float,
        default=None,
        metavar="SIGMA",
        help="sampled-data control on x + SIGMA n, n standard normal per state component and "
        "sample, seeded per scenario (default: none)",
    )
    parser.add_argument(
        "--discretisation",
        choices=("explicit", "implicit"),
        default="explicit",
        help="the reaching law on the time grid: explicit (r(s) at the sample, the default) or "
        "implicit (backward Euler of the set-valued sign, step dt or the sample period: no "
        "numerical chattering; docs/numerics.md)",
    )
    parser.add_argument(
        "--anti-windup",
        choices=("none", "freeze"),
        default="none",
        help="freeze the adaptive law while the actuator saturates (with --actuator-limit; "
        "default none)",
    )


def _positive(flag: str, value: float | None) -> None:
    if value is not None and not (value > 0 and not math.isnan(value)):
        raise ValueError(f"{flag} {value} is not allowed: it must be > 0")


def check_scenario_arguments(args: argparse.Namespace) -> None:
    """Raise ``ValueError`` (exit code 2) for scenario options that cannot be right."""
    _positive("--actuator-limit", args.actuator_limit)
    _positive("--rate-limit", args.rate_limit)
    if args.sample_period is not None:
        _positive("--sample-period", args.sample_period)
        if not math.isfinite(args.sample_period):
            raise ValueError(f"--sample-period {args.sample_period} is not allowed: give seconds")
        ratio = args.sample_period / args.dt
        if round(ratio) < 1 or not math.isclose(ratio, round(ratio), rel_tol=1e-9, abs_tol=1e-9):
            raise ValueError(
                f"--sample-period {args.sample_period} is not allowed: it must be a multiple of "
                f"--dt {args.dt} (ratio {ratio:.6g})"
            )
    noise = args.measurement_noise
    if noise is not None and not (noise >= 0 and math.isfinite(noise)):
        raise ValueError(f"--measurement-noise {noise} is not allowed: it must be >= 0")
    if args.design != "grid" and args.grid_points is not None:
        raise ValueError("--grid-points is only allowed with --design grid")
    if args.design == "grid" and args.grid_points is None:
        raise ValueError("--design grid needs --grid-points P (values per varied range)")
    if args.repeats < 1:
        raise ValueError(f"--repeats {args.repeats} is not allowed: it must be >= 1")
    if args.repeats != 1 and args.design != "grid":
        raise ValueError("--repeats is only allowed with --design grid")
    if args.design != "random" and not args.vary:
        raise ValueError(f"--design {args.design} needs at least one --vary NAME=LOW:HIGH")


def parse_x0(text: str) -> tuple[float, ...]:
    """``"0.5,0"`` -> ``(0.5, 0.0)``: one number per state component (`check_x0`)."""
    parts = text.split(",")
    try:
        values = tuple(float(part) for part in parts)
    except ValueError:
        raise ValueError(
            f"--x0 {text!r} is not allowed: give numbers X1,X2,... (one per state component)"
        ) from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"--x0 {text!r} is not allowed: give finite numbers X1,X2,...")
    return values


def check_x0(text: str, state_names: tuple[str, ...]) -> tuple[float, ...]:
    """`parse_x0` of ``text``, with one number per component of the plant's state."""
    values = parse_x0(text)
    if len(values) != len(state_names):
        raise ValueError(
            f"--x0 {text!r} is not allowed: give {len(state_names)} numbers, one per state "
            f"component {','.join(state_names)}"
        )
    return values


def add_x0_range_argument(parser: argparse.ArgumentParser) -> None:
    """``--x0-range NAME=LOW:HIGH`` (repeatable): the box of initial states, by the plant's
    state names."""
    parser.add_argument(
        "--x0-range",
        action="append",
        default=None,
        metavar="NAME=LOW:HIGH",
        help="box: the range of one state component, by its name (x1, x2 for the single "
        "joint; repeat for each; --x1-range and --x2-range are the single joint's spellings)",
    )


def parse_x0_ranges(items: list[str] | None) -> dict[str, tuple[float, float]] | None:
    """``["x1=-2:2", "x2=-3:3"]`` -> ``{"x1": (-2.0, 2.0), "x2": (-3.0, 3.0)}``."""
    if not items:
        return None
    ranges: dict[str, tuple[float, float]] = {}
    for text in items:
        name, _, spec = text.partition("=")
        parts = spec.split(":")
        try:
            low, high = (float(part) for part in parts)
        except ValueError:
            raise ValueError(
                f"--x0-range {text!r} is not allowed: write NAME=LOW:HIGH, e.g. x1=-1.5:1.5"
            ) from None
        name = name.strip()
        if not name.isidentifier():
            raise ValueError(f"--x0-range {text!r} is not allowed: NAME must name a component")
        if name in ranges:
            raise ValueError(f"--x0-range {text!r} is not allowed: {name} is given twice")
        ranges[name] = (low, high)
    return ranges


def box_ranges(
    ranges: dict[str, tuple[float, float]], state_names: tuple[str, ...]
) -> dict[str, tuple[float, float]]:
    """``--x0-range``'s ranges in the plant's order; a component without one keeps the range
    of `BoxSampler`'s default box (the single joint's ``x1``, ``x2``), or is named as
    missing."""
    from .._scenarios._samplers import BoxSampler

    defaults = dict(BoxSampler().ranges)
    unknown = [name for name in ranges if name not in state_names]
    if unknown:
        raise ValueError(
            f"--x0-range {', '.join(unknown)} is not allowed: the plant's state components "
            f"are {', '.join(state_names)}"
        )
    missing = [name for name in state_names if name not in ranges and name not in defaults]
    if missing:
        raise ValueError(f"--x0-range gives no range for {', '.join(missing)}")
    return {name: ranges.get(name, defaults.get(name)) for name in state_names}  # pyright: ignore


def law_options(args: argparse.Namespace) -> dict[str, str]:
    """``{"surface_law": spec, "reaching_law": spec}`` for the law options given (none: ``{}``,
    so that the default command's records stay as they were)."""
    keys = ("surface_law", "reaching_law")
    return {key: getattr(args, key) for key in keys if getattr(args, key, None) is not None}


def build_system(args: argparse.Namespace, controller: str, approximator: str) -> Any:
    """The paper's closed loop with ``--disturbance`` and the implementation effects."""
    import equinox as eqx

    from .._loop._paper import paper_example
    from .._physics._disturbance import parse_disturbance
    from .._physics._implementation import Actuator, SampledData

    friction, disturbance = parse_disturbance(args.disturbance)
    system = paper_example(controller, approximator, friction=friction)
    laws = law_options(args)
    if laws:
        from .._physics._controller import ptntsmc
        from .._physics._laws import parse_law

        if controller != "ptntsmc":
            given = " and ".join(f"--{key.replace('_', '-')}" for key in laws)
            raise ValueError(
                f"{given} is not allowed with --controller {controller}: only ptntsmc has "
                "predefined-time laws"
            )
        parsed = {key: parse_law(spec, f"--{key.replace('_', '-')}") for key, spec in laws.items()}
        with_laws = ptntsmc(
            surface_law=parsed.get("surface_law"), reaching_law=parsed.get("reaching_law")
        )
        system = eqx.tree_at(lambda loop: loop.controller, system, with_laws)
    limit = math.inf if args.actuator_limit is None else args.actuator_limit
    rate = math.inf if args.rate_limit is None else args.rate_limit
    sampled = (
        args.sample_period is not None
        or args.measurement_noise is not None
        or args.rate_limit is not None
    )
    sampling = None
    if sampled:
        period = args.dt if args.sample_period is None else args.sample_period
        noise = 0.0 if args.measurement_noise is None else args.measurement_noise
        sampling = SampledData(period=period, noise=noise, seed=0)
    system = eqx.tree_at(
        lambda loop: (loop.disturbance, loop.actuator, loop.sampling),
        system,
        (disturbance, Actuator(limit=limit, rate_limit=rate), sampling),
        is_leaf=lambda node: node is None,
    )
    numerics = {"discretisation": args.discretisation, "anti_windup": args.anti_windup}
    if numerics == {"discretisation": "explicit", "anti_windup": "none"}:
        return system
    return dataclasses.replace(system, **numerics)


def build_parameter_sampler(args: argparse.Namespace) -> Any:
    """The `ParameterSampler` of ``--vary`` and ``--design`` (``None`` without ``--vary``)."""
    if not args.vary:
        return None
    from .._scenarios._scenario import ParameterSampler, parse_range

    ranges = tuple(parse_range(text) for text in args.vary)
    return ParameterSampler(
        ranges,
        design=args.design,
        points=args.grid_points,
        repeats=args.repeats,
    )
