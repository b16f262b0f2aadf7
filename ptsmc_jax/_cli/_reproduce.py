"""``ptsmc reproduce``: the paper's example with defaults (what ``make demo`` runs)."""

import argparse
import json

from ._format import HelpFormatter


def register(subparsers) -> None:
    """Add the ``reproduce`` sub-command."""
    parser = subparsers.add_parser(
        "reproduce",
        formatter_class=HelpFormatter,
        help="reproduce the paper's example: six figures and summary.json",
        description="Simulate PT-NTSMC and the fixed-time SMC on the paper's arm and write "
        "the paper's six figures and summary.json.",
    )
    parser.add_argument("--out", default="results/paper", help="output folder")
    parser.add_argument(
        "--params",
        action="append",
        default=[],
        metavar="FILE",
        help="params.json (from ptsmc tune) overriding a controller's gains; repeatable",
    )
    parser.add_argument("--t1", type=float, default=None, help="horizon [s] (default 6)")
    parser.add_argument("--dt", type=float, default=None, help="step [s] (default 1e-4)")
    parser.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    parser.add_argument(
        "--scenario",
        metavar="WORST_JSON",
        default=None,
        help="replay the scenario of a worst.json written by ptsmc worst-case (its loop, leaves "
        "and initial state) and write its trajectory figure and replay.json to --out",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run ``ptsmc reproduce``."""
    import dataclasses

    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    if args.scenario is not None:
        return _replay(args)
    from .._reproduce import ReproduceConfig, reproduce

    parameters: dict[str, dict[str, float]] = {}
    for path in args.params:
        from .._loop._params import load_parameters

        controller, values = load_parameters(path)
        if controller is None:
            raise ValueError(f"params file {path!r} does not name its controller")
        parameters[controller] = values
    config = ReproduceConfig()
    changes = {key: getattr(args, key) for key in ("t1", "dt") if getattr(args, key) is not None}
    config = dataclasses.replace(config, **changes)
    summary = reproduce(args.out, config=config, parameters=parameters)
    print(json.dumps({k: summary[k] for k in ("predefined_bound",)}, indent=None))
    for name, values in summary["controllers"].items():
        print(
            f"{name:>11}: settling time of e {values['settling_time']} s "
            f"(paper: {values['paper_settling_time']} s), reaching time of s "
            f"{values['reaching_time']} s (band 0.2: {values['reaching_time_residual_band']} s), "
            f"ISE {values['ise']:.3g}, peak |u| {values['peak_u']:.3g}"
        )
    print(f"figures and summary.json written to {args.out}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    """``ptsmc reproduce --scenario DIR/worst.json``."""
    from pathlib import Path

    from .._execute import write_json
    from ..plotting import save_figure, worst_trajectory_figure
    from ._worst_case import replay

    report = json.loads(Path(args.scenario).read_text()) if Path(args.scenario).is_file() else {}
    response = replay(args.scenario)
    metrics = {name: float(value) for name, value in response.metrics.as_dict().items()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tolerance = (report.get("config") or {}).get("tolerance")
    figure = worst_trajectory_figure(
        response,
        bound=report.get("bound"),
        band=tolerance,
        title=f"replay of {args.scenario}",
    )
    save_figure(figure, out / "worst_trajectory.png")
    write_json(out / "replay.json", {"scenario": report.get("scenario"), "metrics": metrics})
    print(
        json.dumps(
            {
                "settling_time": metrics["settling_time"],
                "diverged": bool(metrics["diverged"]),
                "recorded": {report.get("objective"): report.get("value")},
            }
        )
    )
    print(f"worst_trajectory.png and replay.json written to {out}")
    return 0
