"""Reproduce the paper's example (section IV): six figures and ``summary.json``."""

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax

from . import plotting
from ._core._validation import check_bool, check_integer
from ._execute import write_json
from ._loop._integrate import step_count
from ._loop._metrics import metrics_from_signals
from ._loop._paper import PAPER_INITIAL_STATE, paper_example
from ._loop._params import get_parameters, with_parameters
from ._loop._simulate import Response, simulate

#: What the paper reports for the settling of e (section IV, text under Fig. 2).
PAPER_SETTLING_TIMES = {"ptntsmc": 0.2, "fixed_time": 0.42}
LABELS = {"ptntsmc": "PT-NTSMC (24)", "fixed_time": "fixed-time SMC (51)"}


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """Everything `reproduce` runs; saved into ``summary.json``.

    ``tolerance`` is the band of the settling and reaching times (see the Theory page of the
    docs, section "The metrics").
    ``residual_tolerance`` is a second, wider band for ``s`` shown in figure 4: with the ENN
    and the friction's jumps at velocity reversals, ``s`` converges to a residual set (42)
    rather than to 0, and leaves a 0.01 band briefly at each reversal (t = 1.5 s, 4.5 s).
    """

    t1: float = 6.0
    dt: float = 1e-4
    save_every: int = 10
    tolerance: float = 1e-2
    residual_tolerance: float = 0.2
    approximator: str = "enn"
    friction: bool = True
    initial_state: tuple[float, float] = PAPER_INITIAL_STATE
    controllers: tuple[str, ...] = ("ptntsmc", "fixed_time")

    def __post_init__(self):
        steps = step_count(0.0, self.t1, self.dt)
        check_integer("save_every", self.save_every, lower=1)
        check_bool("friction", self.friction)
        if steps % self.save_every:
            raise ValueError(
                f"t1 = {self.t1!r} with dt = {self.dt!r} is not allowed: it gives {steps} "
                f"steps, and the figures sample every save_every = {self.save_every}th step, "
                f"so the number of steps must be a multiple of {self.save_every}"
            )


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def run_paper_example(
    config: ReproduceConfig, parameters: Mapping[str, Mapping[str, float]] | None = None
) -> dict[str, tuple[Response, dict[str, float]]]:
    """Simulate each controller of ``config``; ``parameters[name]`` overrides its gains."""
    parameters = {} if parameters is None else parameters
    unknown = sorted(set(parameters) - set(config.controllers))
    if unknown:
        raise ValueError(
            f"parameters given for controller(s) {unknown}, which are not reproduced; "
            f"allowed: {list(config.controllers)}"
        )
    runs = {}
    for name in config.controllers:
        system = paper_example(name, config.approximator, friction=config.friction)
        system = with_parameters(system, parameters.get(name, {}))
        response = simulate(
            system,
            config.initial_state,
            t1=config.t1,
            dt=config.dt,
            save_every=config.save_every,
            tolerance=config.tolerance,
            throw=False,
        )
        gains = {key: float(value) for key, value in get_parameters(system).items()}
        runs[name] = (response, gains)
    return runs


def _residual_reaching(response: Response, config: ReproduceConfig) -> float:
    """Reaching time of ``s`` for the band ``residual_tolerance``, from the saved samples."""
    metrics = metrics_from_signals(
        response.time,
        response.tracking_error,
        response.sliding_variable,
        response.inputs,
        tolerance=config.tolerance,
        sliding_tolerance=config.residual_tolerance,
    )
    return float(metrics.reaching_time)


def summarise(runs: Mapping[str, tuple[Response, dict[str, float]]], config: ReproduceConfig):
    """The ``summary.json`` content: bound, per-controller metrics, paper values, config."""
    controllers: dict[str, Any] = {}
    bound = None
    for name, (response, gains) in runs.items():
        metrics = response.metrics
        if name == "ptntsmc":
            bound = gains["T1"] + gains["T2"]
        controllers[name] = {
            "settling_time": _finite_or_none(float(metrics.settling_time)),
            "reaching_time": _finite_or_none(float(metrics.reaching_time)),
            "reaching_time_residual_band": _finite_or_none(_residual_reaching(response, config)),
            "ise": float(metrics.ise),
            "itae": float(metrics.itae),
            "control_effort": float(metrics.control_effort),
            "chattering": float(metrics.chattering),
            "peak_u": float(metrics.peak_control),
            "diverged": bool(metrics.diverged),
            "paper_settling_time": PAPER_SETTLING_TIMES.get(name),
            "parameters": gains,
        }
    return {
        "predefined_bound": bound,
        "controllers": controllers,
        "config": dataclasses.asdict(config),
        "x64": bool(jax.config.read("jax_enable_x64")),
    }


def write_figures(runs, summary, config: ReproduceConfig, out_dir: Path) -> list[Path]:
    """Figures 1-6 of the paper as PNG files in ``out_dir`` (`plotting.save_paper_figures`),
    with the measured convergence times of Fig. 4 in both bands of ``config``."""
    times = {
        (LABELS.get(name) or name): {
            f"reaching of s, band {config.tolerance:g}": float(response.metrics.reaching_time),
            f"reaching of s, band {config.residual_tolerance:g}": _residual_reaching(
                response, config
            ),
            f"settling of e, band {config.tolerance:g}": float(response.metrics.settling_time),
        }
        for name, (response, _) in runs.items()
    }
    bound = summary["predefined_bound"]
    gains = runs["ptntsmc"][1] if "ptntsmc" in runs else {"T2": bound / 2}
    return plotting.save_paper_figures(
        {(LABELS.get(name) or name): response for name, (response, _) in runs.items()},
        times,
        bounds={"T2": gains["T2"], "T1 + T2": bound},
        out_dir=out_dir,
        weights=runs["ptntsmc"][0] if "ptntsmc" in runs else None,
    )


def reproduce(
    out_dir: str | Path,
    *,
    config: ReproduceConfig | None = None,
    parameters: Mapping[str, Mapping[str, float]] | None = None,
) -> dict[str, Any]:
    """Run the paper's example, write figures 1-6 and ``summary.json`` to ``out_dir``.

    Returns the summary. ``parameters`` maps a controller name to gains overriding its
    defaults (as loaded from a params.json).
    """
    config = ReproduceConfig() if config is None else config
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = run_paper_example(config, parameters)
    summary = summarise(runs, config)
    write_json(out / "summary.json", summary)
    write_figures(runs, summary, config, out)
    return summary
