"""``ptsmc tune``: gradient-based gain tuning through the rollout (docs/tuning.md)."""

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

from .._core._names import APPROXIMATORS, CONTROLLERS, SEARCH_METHODS, TUNE_METHODS
from ._format import HelpFormatter
from ._scenario import (
    add_scenario_arguments,
    build_parameter_sampler,
    build_system,
    check_scenario_arguments,
    check_x0,
)


def _nonnegative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is not allowed: it must be >= 0")
    return value


def _positive_int(text: str) -> int:
    value = _nonnegative_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not allowed: it must be >= 1")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{value} is not allowed: it must be positive")
    return value


_BOOLEANS = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}


def _name_values(flag: str, text: str) -> list[tuple[str, str]]:
    pairs = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"{flag} item {item!r} is not of the form name=value")
        pairs.append((key.strip(), value.strip()))
    return pairs


def _number(flag: str, key: str, value: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise ValueError(f"{flag}: {key} = {value!r} is not a number") from None


def parse_loss(text: str) -> dict[str, float | bool]:
    """``"itae=1,effort=1e-5"`` -> ``{"itae": 1.0, "effort": 1e-5}`` (fields of `TuningLoss`;
    ``hidden_chattering=false`` for the switch)."""
    from .._workflows._tune_config import TuningLoss

    fields = {field.name: field.type for field in dataclasses.fields(TuningLoss)}
    values: dict[str, float | bool] = {}
    for key, value in _name_values("--loss", text):
        if key not in fields:
            raise ValueError(f"--loss: unknown loss field {key!r}; allowed: {list(fields)}")
        if fields[key] in (bool, "bool"):
            if value.lower() not in _BOOLEANS:
                raise ValueError(f"--loss: {key} = {value!r} is not allowed: use true or false")
            values[key] = _BOOLEANS[value.lower()]
        else:
            values[key] = _number("--loss", key, value)
    return values


def parse_lower_bounds(text: str) -> dict[str, float]:
    """``"K=22.2,xi3=1"`` -> ``{"K": 22.2, "xi3": 1.0}``; ``"none"`` -> ``{}`` (no bounds)."""
    if text.strip().lower() == "none":
        return {}
    return {
        key: _number("--lower-bounds", key, value)
        for key, value in _name_values("--lower-bounds", text)
    }


#: `TuneConfig`'s defaults of the flags below, for ``--help`` without importing JAX; the test
#: suite checks them against `TuneConfig` itself.
TUNE_DEFAULTS: dict[str, object] = {
    "steps": 100,
    "batch_size": 8,
    "heldout_size": 32,
    "seed": 0,
    "t1": 1.0,
    "dt": 1e-4,
    "learning_rate": 0.05,
    "optimizer": "adam",
    "gradient": "reverse",
    "risk": "mean",
    "method": "gradient",
    "population_size": 16,
    "sigma": 0.5,
}

#: `AdversarialConfig`'s defaults, for ``--help`` (checked against it by the test suite).
ADVERSARIAL_DEFAULTS: dict[str, object] = {
    "every": 10,
    "method": "cmaes",
    "budget": 128,
    "batch_size": 16,
    "add": 2,
    "objective": "settling_time",
}


def _default(field: str) -> str:
    return f" (default: {TUNE_DEFAULTS[field]}, TuneConfig's)"


def register(subparsers) -> None:
    """Add the ``tune`` sub-command."""
    parser = subparsers.add_parser(
        "tune",
        formatter_class=HelpFormatter,
        help="tune a controller's gains by gradient descent through the rollout (or CMA-ES, "
        "Nelder-Mead), nominally, over scenarios or against a worst-case search",
        description="Tune gains (PT-NTSMC: K, eta1, eta2, lambda1..4 by default) on a batch of "
        "initial states, or of scenarios (--vary, --disturbance, ...), with a smooth surrogate "
        "of sign (--method gradient) or on the discontinuous loop (--method cmaes, "
        "nelder-mead), minimising the mean loss or its CVaR (--risk cvar:0.1); --adversarial "
        "adds the worst scenarios a search finds against the current gains to the batch. "
        "Then evaluate the discontinuous controller on held-out states or scenarios. Writes "
        "params.json, history.csv, report.json and loss_curve.png to --out; an interrupted run "
        "started again with the same --out continues after its last finished step.",
    )
    parser.add_argument("--controller", choices=CONTROLLERS, default="ptntsmc", help="controller")
    parser.add_argument(
        "--approximator", choices=APPROXIMATORS, default="enn", help="approximator of f"
    )
    parser.add_argument(
        "--steps",
        type=_positive_int,
        default=None,
        help="optimiser steps (at least 1: to evaluate gains without tuning, use "
        "ptsmc sweep --params or ptsmc reproduce --params)" + _default("steps"),
    )
    parser.add_argument(
        "--batch", type=_positive_int, default=None, help="training states" + _default("batch_size")
    )
    parser.add_argument(
        "--heldout",
        type=_positive_int,
        default=None,
        help="held-out states" + _default("heldout_size"),
    )
    parser.add_argument(
        "--seed", type=_nonnegative_int, default=None, help="sampling seed" + _default("seed")
    )
    parser.add_argument("--params", metavar="FILE", help="params.json with the initial gains")
    parser.add_argument(
        "--parameters",
        metavar="NAMES",
        help="comma-separated parameters to tune (default: the controller's defaults)",
    )
    parser.add_argument(
        "--loss",
        metavar="NAME=VALUE,...",
        default="",
        help="loss fields: itae, effort, chattering, settling (weights), target_time, "
        "tolerance, sharpness, hidden_chattering (true/false)",
    )
    parser.add_argument(
        "--lower-bounds",
        metavar="NAME=VALUE,...|none",
        default=None,
        help="keep tuned gains above these values (default: the switching gain K or D2 above "
        "the plant's disturbance bound; 'none': no bounds)",
    )
    parser.add_argument("--config", metavar="FILE", help="TuneConfig as JSON (flags override)")
    parser.add_argument(
        "--t1", type=_positive_float, default=None, help="tuning horizon [s]" + _default("t1")
    )
    parser.add_argument(
        "--dt", type=_positive_float, default=None, help="tuning step [s]" + _default("dt")
    )
    parser.add_argument(
        "--learning-rate",
        type=_positive_float,
        default=None,
        help="optimiser step size" + _default("learning_rate"),
    )
    parser.add_argument(
        "--optimizer", default=None, help="optax alias: adam, sgd, ..." + _default("optimizer")
    )
    parser.add_argument(
        "--gradient",
        choices=("reverse", "forward"),
        default=None,
        help="reverse or forward mode" + _default("gradient"),
    )
    parser.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    parser.add_argument(
        "--cpus",
        type=_positive_int,
        default=None,
        help="run on this many CPUs only (Linux; on a small CPU one is about twice as fast "
        "as two for the gradient: docs/tuning.md)",
    )
    parser.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        help="compute the gradient in this many worker processes, one CPU each, the batch "
        "shared between them (Linux; docs/tuning.md, 'Several CPUs')",
    )
    parser.add_argument(
        "--chunk-size",
        type=_positive_int,
        default=None,
        help="states per compiled gradient call (default: the batch, or an equal share per "
        "worker); fix it to get the same result for any --workers",
    )
    parser.add_argument(
        "--method",
        choices=TUNE_METHODS,
        default=None,
        help="gradient: descent through the smooth surrogate; cmaes, nelder-mead: "
        "gradient-free on the discontinuous loop, --steps generations or iterations"
        + _default("method"),
    )
    parser.add_argument(
        "--risk",
        default=None,
        metavar="mean|cvar:ALPHA",
        help="the batch loss: the mean, or the CVaR, the mean of the worst ALPHA fraction of "
        "the batch, ALPHA in (0, 1]" + _default("risk"),
    )
    parser.add_argument(
        "--population-size",
        type=_positive_int,
        default=None,
        help="--method cmaes: candidates per generation" + _default("population_size"),
    )
    parser.add_argument(
        "--sigma",
        type=_positive_float,
        default=None,
        help="--method cmaes, nelder-mead: initial width in the unconstrained parameters "
        "(log-gains)" + _default("sigma"),
    )
    parser.add_argument(
        "--adversarial",
        action="store_true",
        help="before every --adversarial-every steps, search the scenario space for the "
        "worst scenarios against the current gains and add them to the training batch",
    )
    for flag, kind, help_text in (
        ("every", _positive_int, "gradient steps between searches"),
        ("budget", _positive_int, "rollouts per search"),
        ("batch-size", _positive_int, "candidates per batch of a search"),
        ("add", _positive_int, "worst distinct scenarios added per search (at most 6)"),
    ):
        key = flag.replace("-", "_")
        parser.add_argument(
            f"--adversarial-{flag}",
            type=kind,
            default=None,
            help=f"--adversarial: {help_text} (default: {ADVERSARIAL_DEFAULTS[key]})",
        )
    parser.add_argument(
        "--adversarial-method",
        choices=SEARCH_METHODS,
        default=None,
        help=f"--adversarial: the search (default: {ADVERSARIAL_DEFAULTS['method']})",
    )
    parser.add_argument(
        "--adversarial-objective",
        default=None,
        help="--adversarial: what the search maximises: settling_time, ise, ... or robustness "
        f"(minimised) (default: {ADVERSARIAL_DEFAULTS['objective']})",
    )
    add_scenario_arguments(parser)
    parser.add_argument("--out", required=True, help="output folder")
    parser.set_defaults(run=run)


def build_config(args: argparse.Namespace):
    """The `TuneConfig` from ``--config`` and the flags (raises ``ValueError`` on bad input)."""
    from .._workflows._tune_config import TuneConfig

    data = {}
    if args.config is not None:
        try:
            data = json.loads(Path(args.config).read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"config file {args.config!r} cannot be read: {error}") from None
        if not isinstance(data, dict):
            raise ValueError(f"config file {args.config!r} must hold a JSON object")
    flags = {
        "steps": args.steps,
        "batch_size": args.batch,
        "heldout_size": args.heldout,
        "seed": args.seed,
        "t1": args.t1,
        "dt": args.dt,
        "learning_rate": args.learning_rate,
        "optimizer": args.optimizer,
        "gradient": args.gradient,
        "chunk_size": args.chunk_size,
        "method": args.method,
        "risk": args.risk,
        "population_size": args.population_size,
        "sigma": args.sigma,
    }
    data |= {key: value for key, value in flags.items() if value is not None}
    adversarial = {
        "every": args.adversarial_every,
        "budget": args.adversarial_budget,
        "batch_size": args.adversarial_batch_size,
        "add": args.adversarial_add,
        "method": args.adversarial_method,
        "objective": args.adversarial_objective,
    }
    given = {key: value for key, value in adversarial.items() if value is not None}
    if given and not args.adversarial:
        flags_given = ", ".join(f"--adversarial-{key.replace('_', '-')}" for key in given)
        raise ValueError(f"{flags_given} need --adversarial")
    if args.adversarial:
        data["adversarial"] = dict(data.get("adversarial") or {}) | given
    if args.parameters is not None:
        data["parameters"] = tuple(n.strip() for n in args.parameters.split(",") if n.strip())
    if args.lower_bounds is not None:
        data["lower_bounds"] = parse_lower_bounds(args.lower_bounds)
    loss = dict(data.get("loss") or {}) | parse_loss(args.loss)
    if loss:
        data["loss"] = loss
    try:
        return TuneConfig.from_dict(data)
    except TypeError as error:  # a wrong type in the JSON file
        raise ValueError(f"bad configuration: {error}") from None


def restrict_cpus(count: int) -> None:
    """Keep this process on the first ``count`` CPUs it may use (before XLA starts its CPU
    client, which sizes its thread pool by the affinity mask); ``ValueError`` if impossible."""
    if not hasattr(os, "sched_setaffinity"):
        raise ValueError("--cpus is not supported on this platform (no sched_setaffinity)")
    available = sorted(os.sched_getaffinity(0))
    if count > len(available):
        raise ValueError(
            f"--cpus {count} is not allowed: this process may use {len(available)} CPU(s)"
        )
    os.sched_setaffinity(0, set(available[:count]))


def run(args: argparse.Namespace) -> int:
    """Run ``ptsmc tune``."""
    if args.cpus is not None:
        restrict_cpus(args.cpus)
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    from .._execute import TextProgress
    from .._loop._params import load_parameters, with_parameters

    config = build_config(args)
    args.dt = config.dt  # what --sample-period must be a multiple of
    check_scenario_arguments(args)
    system = build_system(args, args.controller, args.approximator)
    scenarios = build_scenarios(args, config, system.state_names)
    if args.params is not None:
        named, values = load_parameters(args.params)
        if named is not None and named != args.controller:
            raise ValueError(
                f"params file {args.params!r} holds gains of controller {named!r}, not of "
                f"--controller {args.controller!r}"
            )
        system = with_parameters(system, values)
    every = max(1, config.steps // 10)

    def progress(step: int, loss: float, parameters: dict[str, float]) -> None:
        if step % every == 0 or step == config.steps - 1:
            gains = ", ".join(f"{k}={v:.4g}" for k, v in parameters.items())
            print(f"step {step + 1}/{config.steps}: loss {loss:.5g}; {gains}", flush=True)

    out = Path(args.out)
    notes = TextProgress(enabled=False, file=sys.stdout)
    try:
        return _tune_and_report(args, system, config, scenarios, progress, notes, out)
    except KeyboardInterrupt:
        print(
            f"ptsmc tune: interrupted; the finished steps are kept in {out / 'chunks'}, "
            "run the same command again to continue",
            file=sys.stderr,
        )
        return 130


def build_scenarios(
    args: argparse.Namespace, config, state_names: tuple[str, ...]
) -> object | None:
    """The `ScenarioSampler` of ``--vary`` and ``--x0`` (initial states uniform in the
    configuration's box over the plant's ``state_names`` unless ``--x0``); ``None`` without
    either (the nominal batch)."""
    parameters = build_parameter_sampler(args)
    if parameters is None and args.x0 is None:
        return None
    from .._scenarios._samplers import FixedState
    from .._scenarios._scenario import ScenarioSampler

    box = config.box_sampler(state_names)
    initial = FixedState(check_x0(args.x0, state_names)) if args.x0 is not None else box
    return ScenarioSampler(initial, parameters)


def _tune_and_report(args, system, config, scenarios, progress, notes, out: Path) -> int:
    """Tune, write the files and the figure, print the summary."""
    from .._workflows._tune import tune
    from .._workflows._tune_result import save_tuning

    result = tune(
        system,
        config=config,
        scenarios=scenarios,
        callback=progress,
        resume=out,
        workers=args.workers,
        progress=notes,
    )
    paths = save_tuning(out, result)

    from ..plotting import save_figure, tuning_history_figure

    figure = tuning_history_figure(
        result.history,
        title=f"ptsmc tune --controller {args.controller} --method {config.method}",
        initial=result.initial_parameters,
    )
    save_figure(figure, out / "loss_curve.png")

    before, after = result.evaluation["before"], result.evaluation["after"]
    print(
        f"surrogate loss: train {result.train_loss_before:.5g} -> {result.train_loss_after:.5g}, "
        f"held-out {result.heldout_loss_before:.5g} -> {result.heldout_loss_after:.5g}"
    )
    seconds = lambda value: "none settled" if value is None else f"{value:.4g} s"
    print(
        f"discontinuous, held-out: loss {before['loss']:.5g} -> {after['loss']:.5g}, mean "
        f"settling time {seconds(before['settling_time_mean'])} -> "
        f"{seconds(after['settling_time_mean'])}"
    )
    names = ", ".join(str(path) for path in [*paths.values(), out / "loss_curve.png"])
    print(f"written: {names}")
    return 0
