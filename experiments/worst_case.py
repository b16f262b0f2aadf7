"""Worst cases of the predefined-time requirement: a falsification search, not a sample.

The experiment of docs/worst_case.md. `ptsmc_jax.worst_case` searches boxes of scenarios for
the one that is worst for the requirement "from T1 + T2 on, |e| stays below the band" (its
signal-temporal-logic robustness rho, docs/theory.md, "The predefined-time requirement"), for
PT-NTSMC (24) and the fixed-time SMC (50)-(51), both with the paper's ENN:

- (a) initial plant states in boxes 2, 5 and 10 times (about their centre) the box over which
  docs/defaults.md measured that the ENN controller settles within T1 + T2 (read from that
  page);
- (b) the measured box, with the true arm's mass and length within +-``mismatch`` of the
  model's (the controller's model stays nominal) and a sinusoidal disturbance of amplitude
  inside the margin ``K - ell`` of (39)-(40), any frequency in a range and any phase;
- (c) the same with the amplitude beyond the margin, up to ``beyond`` times it.

Each search minimises rho (``budget`` rollouts: a uniform screen of half of them, then CMA-ES
from the best point, and in (b) and (c), with five more dimensions, gradient ascent of a smooth
surrogate from the best points: the ``hybrid`` method) and a second one maximises the settling
time of e (uniform screen, then CMA-ES). The worst scenario of each is simulated
again with the ENN, with the exact model of the *nominal* arm (``fhat = f``, what the ENN
would learn without a mismatch) and with the exact model of the *true* arm (``fhat = f`` and
``g`` of the scenario's arm): if the last one also breaks the requirement, it is the control
law (its gains against that disturbance) that fails; if only the ENN does, it is the
network's learning. The ENN's worst scenario is also rerun at a finer step, so that a
falsification is not one of explicit Euler. For one case, the search methods are compared at
the same budget.

It writes

- ``OUT/worst_case/convergence.png``: the best rho against rollouts, per case and controller;
- ``OUT/worst_case/methods.png``: the methods compared on one case;
- ``OUT/worst_case/trajectory_<case>.png``: x1 with xd, e, s and u of the worst scenarios;
- ``OUT/worst_case.json``: this configuration and every number of the figures and the page;
- the docs page ``docs/worst_case.md`` (every number in it filled in from the results).

The fixed-time SMC has no predefined bound: it is held to the same window from T1 + T2 = 1 s
on. Usage: ``python experiments/worst_case.py [--out docs/figures] [--docs
docs/worst_case.md] [--quick] [--workers N]``; ``--quick`` is a smoke run of tiny budgets
(give it its own ``--out`` and ``--docs``). Sized to finish within about ten minutes on two
shared CPU cores.
"""

import argparse
import dataclasses
import math
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402

import ptsmc_jax as pt  # noqa: E402
from ptsmc_jax._execute import to_json, write_json  # noqa: E402 (the one JSON encoder)
from ptsmc_jax.plotting import (  # noqa: E402
    control_plot,
    error_plot,
    sliding_plot,
    tracking_plot,
)

ROOT = Path(__file__).resolve().parents[1]
LABELS = {"ptntsmc": "PT-NTSMC (24)", "fixed_time": "fixed-time SMC (51)"}
COLOURS = {"ptntsmc": "C0", "fixed_time": "C1"}
METHOD_COLOURS = {
    "random": "C7",
    "sobol": "C2",
    "cmaes": "C4",
    "gradient": "C5",
    "screen_cmaes": "C9",
    "hybrid": "C3",
}
#: Line styles of the methods (the hybrid's first stages are screen + CMA-ES: drawn wide
#: beneath it so that both show where they coincide).
METHOD_STYLES: dict[str, dict[str, Any]] = {
    "hybrid": {"lw": 3.0, "alpha": 0.55, "zorder": 1},
    "screen_cmaes": {"lw": 1.2, "ls": "--", "zorder": 3},
}
#: How each model at the worst scenario is named in tables and figures.
MODELS = {
    "enn": "ENN",
    "exact_nominal": "exact model of the nominal arm",
    "exact_true": "exact model of the true arm",
}


@dataclasses.dataclass(frozen=True)
class WorstCaseConfig:
    """Everything the experiment runs; saved into ``OUT/worst_case.json``."""

    controllers: tuple[str, ...] = ("ptntsmc", "fixed_time")
    approximator: str = "enn"
    #: The initial-state box measured in docs/defaults.md (None: read from that page).
    box: tuple[tuple[float, float], tuple[float, float]] | None = None
    #: (a): the measured box scaled about its centre by these factors.
    scales: tuple[float, ...] = (2.0, 5.0, 10.0)
    #: (b), (c): mass and length of the true arm within (1 -+ mismatch) x the model's.
    mismatch: float = 0.3
    #: (b), (c): frequency (Hz, log range) and phase (rad) of the sinusoidal disturbance.
    frequency_range: tuple[float, float] = (0.5, 5.0)
    phase_range: tuple[float, float] = (0.0, 2 * math.pi)
    #: (c): amplitude from the margin K - ell to this many times it.
    beyond: float = 3.0
    #: Horizon and step. 2.5e-4 s as in docs/robustness.md: a lighter, shorter true arm has a
    #: larger input gain, which explicit Euler at 1e-3 s follows less well.
    t1: float = 2.0
    dt: float = 2.5e-4
    #: The step at which the ENN's worst scenarios are simulated again.
    confirm_dt: float = 1e-4
    tolerance: float = 1e-2
    seed: int = 0
    #: The search of rho (the requirement's robustness, minimised) in (b) and (c): screen,
    #: CMA-ES, then gradient ascent (`METHODS`).
    method: str = "hybrid"
    #: The search of rho in (a), two dimensions: screen and CMA-ES, no gradient stage (its
    #: compilation costs as much as the rest of the search, for one box only).
    state_method: str = "screen_cmaes"
    budget: int = 1024
    batch_size: int = 64
    #: The search of the settling time (maximised), ``state_method``.
    settling_budget: int = 512
    #: The methods compared, at ``budget``, on one case (the main search reused).
    compare_controller: str = "fixed_time"
    compare_case: str = "c"
    compare_methods: tuple[str, ...] = ("random", "sobol", "cmaes", "screen_cmaes", "hybrid")
    #: Worker processes per search (None: this process; batches of 64 gain nothing from more
    #: on two shared cores, where each worker compiles the rollout again).
    workers: int | None = None
    figures: str = "docs/figures"
    docs_page: str = "docs/worst_case.md"


#: What ``--quick`` changes: tiny budgets and a coarse step (the numbers mean nothing).
QUICK: dict[str, Any] = {
    "scales": (2.0,),
    "t1": 1.5,
    "dt": 1e-3,
    "confirm_dt": 5e-4,
    "budget": 96,
    "batch_size": 16,
    "settling_budget": 32,
    "compare_methods": ("random", "screen_cmaes", "hybrid"),
}

#: The methods by name: ``screen_cmaes`` is `pt.Hybrid` without its gradient stage.
METHODS = {
    "random": "uniform sampling",
    "sobol": "Sobol sampling",
    "cmaes": "CMA-ES",
    "gradient": "gradient ascent",
    "screen_cmaes": "screen + CMA-ES",
    "hybrid": "hybrid: screen + CMA-ES + gradient",
}


def make_method(name: str, budget: int, batch_size: int) -> str | pt.AbstractSearch:
    """A method of `pt.worst_case` by name (``screen_cmaes``: half screen, half CMA-ES)."""
    if name == "screen_cmaes":
        return pt.Hybrid(budget=budget, batch_size=batch_size, screen=0.5, cmaes=0.5)
    if name not in METHODS:
        raise ValueError(f"method {name!r} is not one of {', '.join(METHODS)}")
    return name


@dataclasses.dataclass(frozen=True)
class Case:
    """One box of scenarios: its initial-state box and whether it varies the arm and the
    disturbance (amplitude between ``amplitude[0]`` and ``amplitude[1]`` times the margin)."""

    name: str
    title: str
    short: str
    method: str
    box: tuple[tuple[float, float], tuple[float, float]]
    scale: float
    amplitude: tuple[float, float] | None = None


# ------------------------------------------------------------------------------ helpers


def measured_box(page: Path) -> tuple[tuple[float, float], tuple[float, float]]:
    """The largest box of the ``enn-box`` table of docs/defaults.md."""
    text = page.read_text()
    block = re.search(r"<!-- enn-box:start -->(.*?)<!-- enn-box:end -->", text, re.S)
    number = r"(-?\d+(?:\.\d+)?)"
    row = None
    if block is not None:
        row = re.search(
            r"\| largest box[^|]*\| x1\(0\) in \[" + number + r", " + number + r"\] rad, "
            r"x2\(0\) in \[" + number + r", " + number + r"\] rad/s",
            block.group(1),
        )
    if row is None:
        raise ValueError(f"{page} has no 'largest box' row between the enn-box markers")
    a, b, c, d = (float(v) for v in row.groups())
    return (a, b), (c, d)


def scaled_box(
    box: tuple[tuple[float, float], tuple[float, float]], scale: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """``box`` scaled by ``scale`` about its centre."""

    def one(low: float, high: float) -> tuple[float, float]:
        centre, half = (low + high) / 2, (high - low) / 2
        return centre - scale * half, centre + scale * half

    return one(*box[0]), one(*box[1])


def make_cases(config: WorstCaseConfig, box) -> list[Case]:
    """(a) per scale, (b) and (c)."""
    cases = [
        Case(
            f"a{s:g}",
            f"(a) initial states in {s:g}x the measured box",
            f"(a) {s:g}x box",
            config.state_method,
            scaled_box(box, s),
            s,
        )
        for s in config.scales
    ]
    cases.append(
        Case(
            "b",
            "(b) mismatch and a disturbance inside the margin",
            "(b) inside the margin",
            config.method,
            box,
            1.0,
            (0.0, 1.0),
        )
    )
    cases.append(
        Case(
            "c",
            f"(c) mismatch and a disturbance beyond the margin (up to {config.beyond:g}x)",
            f"(c) up to {config.beyond:g}x the margin",
            config.method,
            box,
            1.0,
            (1.0, config.beyond),
        )
    )
    return cases


def requirement_start() -> float:
    """``T1 + T2`` of the default PT-NTSMC (`ptsmc_jax.predefined_bound`): the window of both
    controllers starts there."""
    bound = pt.predefined_bound(pt.paper_example("ptntsmc", "exact"))
    assert bound is not None
    return bound


def with_sinusoid(system: pt.ClosedLoop) -> pt.ClosedLoop:
    """``system`` with a sinusoidal disturbance of amplitude 0 (every case has the same loop,
    so each controller's rollout is compiled once)."""
    return eqx.tree_at(
        lambda loop: loop.disturbance,
        system,
        pt.SinusoidalDisturbance(amplitude=0.0, frequency=1.0, phase=0.0),
    )


def margin_of(system: pt.ClosedLoop) -> dict[str, Any]:
    """The switching gain (``K`` or ``D2``), the friction's bound ``ell`` and ``K - ell``."""
    gain = float(system.controller.reaching_law.switching_gain)
    plant = system.plant
    assert isinstance(plant, pt.SingleJointArm)
    ell = float(plant.disturbance_bound())
    return {
        "gain_name": pt.switching_gain_name(system),
        "gain": gain,
        "ell": ell,
        "margin": gain - ell,
    }


def ranges_of(
    config: WorstCaseConfig, case: Case, system: pt.ClosedLoop
) -> tuple[pt.ParameterRange, ...]:
    """The varied leaves of a case (none for (a))."""
    if case.amplitude is None:
        return ()
    plant = system.plant
    assert isinstance(plant, pt.SingleJointArm)
    m0, l0 = float(plant.mass), float(plant.length)
    margin = margin_of(system)["margin"]
    low, high = 1 - config.mismatch, 1 + config.mismatch
    return (
        pt.ParameterRange("plant.mass", m0 * low, m0 * high),
        pt.ParameterRange("plant.length", l0 * low, l0 * high),
        pt.ParameterRange(
            "disturbance.amplitude", case.amplitude[0] * margin, case.amplitude[1] * margin
        ),
        pt.ParameterRange("disturbance.frequency", *config.frequency_range, log=True),
        pt.ParameterRange("disturbance.phase", *config.phase_range),
    )


def sampler_of(box, ranges: tuple[pt.ParameterRange, ...]) -> pt.ScenarioSampler:
    """The box searched."""
    initial = pt.BoxSampler(x1_range=box[0], x2_range=box[1])
    return pt.ScenarioSampler(initial, pt.ParameterSampler(ranges) if ranges else None)


def number(value: float | None, digits: int = 3) -> str:
    """``value`` to ``digits`` significant digits; ``–`` for None, ``-∞`` for a divergence."""
    if value is None:
        return "–"
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "∞" if value > 0 else "−∞ (diverged)"
    return f"{value:.{digits}g}"


def seconds(value: float | None, horizon: float) -> str:
    """A settling time; ``not within H s`` for ``inf``."""
    if value is None:
        return "–"
    if not math.isfinite(value):
        return f"not within {horizon:g} s"
    return f"{value:.3g} s"


def describe_scenario(scenario: dict[str, float]) -> str:
    """``x(0) = (1.2, 4.5); m = 1.3 kg, l = 0.23 m; 6.5 rad/s², 2.3 Hz, phase 5.6 rad``."""
    x0, _ = pt.scenario_from_record(scenario, pt.SingleJointArm().state_names)
    text = f"x(0) = ({x0[0]:.3g} rad, {x0[1]:.3g} rad/s)"
    if "plant.mass" in scenario:
        text += (
            f"; m = {scenario['plant.mass']:.3g} kg, l = {scenario['plant.length']:.3g} m; "
            f"ψ = {scenario['disturbance.amplitude']:.3g} rad/s² at "
            f"{scenario['disturbance.frequency']:.3g} Hz, phase {scenario['disturbance.phase']:.2g}"
        )
    return text


def timed(label: str, function: Callable[[], Any]) -> tuple[Any, float]:
    """Run ``function``, print and return its wall time."""
    start = time.perf_counter()
    value = function()
    elapsed = time.perf_counter() - start
    print(f"  {label}: {elapsed:.1f} s", flush=True)
    return value, elapsed


# ------------------------------------------------------------------------------- searches


def search(
    config: WorstCaseConfig,
    system: pt.ClosedLoop,
    sampler: pt.ScenarioSampler,
    start: float,
    *,
    objective: str,
    method: str,
    budget: int,
) -> pt.WorstCaseResult:
    """`pt.worst_case` with the configuration's step, horizon, band, seed and workers."""
    return pt.worst_case(
        system,
        sampler,
        objective=objective,
        method=make_method(method, budget, config.batch_size),
        budget=budget,
        batch_size=config.batch_size,
        seed=config.seed,
        options=pt.RolloutOptions(
            t1=config.t1, dt=config.dt, tolerance=config.tolerance, requirement_start=start
        ),
        workers=config.workers,
    )


def summary(result: pt.WorstCaseResult, method: str, screened: int) -> dict[str, Any]:
    """What the page and the JSON keep of a search."""
    values = np.asarray(result.values, dtype=float)
    first = values[:screened]
    sense = -1.0 if result.objective == "robustness" else 1.0
    return {
        "objective": result.objective,
        "method": method,
        "value": result.value,
        "scenario": result.scenario,
        "diverged": result.diverged,
        "falsified": result.falsified,
        "bound": result.bound,
        "evaluations": result.evaluations,
        "next_worst": result.next_worst,
        "history": result.history,
        "screened": len(first),
        "screen_falsified": int(np.sum(first < 0)) if sense < 0 else None,
        "wall_time_s": float(result.meta["wall_time_s"]),
    }


# ----------------------------------------------------------------------------- replays


def scenario_leaves(scenario: dict[str, float]) -> dict[str, float]:
    """The leaf values of a scenario (without the initial state)."""
    return pt.scenario_from_record(scenario, pt.SingleJointArm().state_names)[1]


def replay_systems(controller: str, scenario: dict[str, float]) -> dict[str, pt.ClosedLoop]:
    """The ENN loop, the exact model of the nominal arm and that of the true arm at
    ``scenario``: the first two keep the controller's model nominal (as the search does), the
    last knows the true arm (its ``f`` in ``fhat`` and its ``g`` in the law)."""
    leaves = scenario_leaves(scenario)
    enn = pt.with_nominal_model(with_sinusoid(pt.paper_example(controller, "enn")))
    exact = with_sinusoid(pt.paper_example(controller, "exact"))
    true_leaves = dict(leaves)
    for name in ("mass", "length"):
        if f"plant.{name}" in leaves:
            true_leaves[f"approximator.plant.{name}"] = leaves[f"plant.{name}"]
    return {
        "enn": pt.set_leaves(enn, leaves),
        "exact_nominal": pt.set_leaves(pt.with_nominal_model(exact), leaves),
        "exact_true": pt.set_leaves(exact, true_leaves),
    }


def outcome(response: pt.Response, start: float, tolerance: float, dt: float) -> dict[str, Any]:
    """Settling time, robustness of the window from ``start`` and ``max |e|`` there, peak
    ``|u|``."""
    diverged = not bool(response.successful)
    t = np.asarray(response.time)
    e = np.abs(np.asarray(response.tracking_error))
    inside = t >= start - 0.5 * dt
    worst_error = math.inf if diverged else float(np.max(e[inside]))
    return {
        "settling_time": float(response.metrics.settling_time),
        "robustness": -math.inf if diverged else tolerance - worst_error,
        "max_abs_error_window": worst_error,
        "peak_u": float(response.metrics.peak_control),
        "diverged": diverged,
    }


def replay(
    config: WorstCaseConfig, controller: str, scenario: dict[str, float], start: float
) -> tuple[dict[str, Any], dict[str, pt.Response]]:
    """Every model at ``scenario`` (and the ENN at ``confirm_dt``), and the responses."""
    x0, _ = pt.scenario_from_record(scenario, pt.SingleJointArm().state_names)
    runs: dict[str, Any] = {}
    responses: dict[str, pt.Response] = {}
    systems = replay_systems(controller, scenario)
    for name, system in systems.items():
        response = pt.simulate(system, x0, t1=config.t1, dt=config.dt, throw=False)
        runs[name] = outcome(response, start, config.tolerance, config.dt)
        responses[name] = response
    fine = pt.simulate(systems["enn"], x0, t1=config.t1, dt=config.confirm_dt, throw=False)
    runs["enn_confirm"] = outcome(fine, start, config.tolerance, config.confirm_dt)
    return runs, responses


def verdict(runs: dict[str, Any], holds: Callable[[dict[str, Any]], bool]) -> str:
    """``held`` (the ENN keeps the requirement), ``control law`` (the exact model of the true
    arm breaks it too) or ``ENN's learning`` (only the ENN breaks it)."""
    if holds(runs["enn"]):
        return "held"
    return "control law" if not holds(runs["exact_true"]) else "ENN's learning"


# ------------------------------------------------------------------------------- figures


def symlog(ax: Axes, threshold: float) -> None:
    """A symmetric log axis, linear within ``threshold`` of 0."""
    ax.set_yscale("symlog", linthresh=threshold)


def convergence_figure(
    config: WorstCaseConfig, cases: list[Case], results: dict[str, Any], path: Path
) -> None:
    """Best rho so far against rollouts, one panel per case, one line per controller."""
    fig, axes = plt.subplots(
        1, len(cases), figsize=(3.2 * len(cases), 3.6), layout="constrained", squeeze=False
    )
    for ax, case in zip(axes[0], cases, strict=True):
        for controller in config.controllers:
            history = results[case.name][controller]["history"]
            best = np.asarray(history["best_value"], dtype=float)
            shown = np.where(np.isfinite(best), best, np.nan)
            ax.step(
                history["evaluations"],
                shown,
                where="post",
                color=COLOURS[controller],
                label=LABELS[controller],
            )
        ax.axhline(0.0, color="k", lw=0.8, ls="--")
        symlog(ax, 1e-3)
        ax.set(title=f"{case.short}\n{METHODS[case.method]}", xlabel="rollouts")
        ax.title.set_fontsize("small")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("best ρ so far [rad]")
    axes[0][0].legend(fontsize="small", loc="lower left")
    fig.suptitle(
        f"Worst-case search, {config.budget} rollouts per search: the lowest robustness ρ "
        "found so far (below the dashed line the requirement is falsified)",
        fontsize="medium",
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)


def methods_figure(
    config: WorstCaseConfig, case: Case, comparison: dict[str, Any], path: Path
) -> None:
    """Best rho against rollouts and wall time per method, on one case."""
    fig, (by_count, by_time) = plt.subplots(1, 2, figsize=(10, 3.9), layout="constrained")
    for method, entry in comparison["methods"].items():
        history = entry["history"]
        best = np.asarray(history["best_value"], dtype=float)
        shown = np.where(np.isfinite(best), best, np.nan)
        style = {"color": METHOD_COLOURS.get(method), **METHOD_STYLES.get(method, {})}
        label = f"{METHODS[method]}: ρ = {number(entry['value'])}"
        by_count.step(history["evaluations"], shown, where="post", label=label, **style)
        by_time.step(history["wall_time_s"], shown, where="post", **style)
    for ax, xlabel in ((by_count, "rollouts"), (by_time, "wall time incl. compilation [s]")):
        ax.axhline(0.0, color="k", lw=0.8, ls="--")
        symlog(ax, 1e-3)
        ax.set(xlabel=xlabel, ylabel="best ρ so far [rad]")
        ax.grid(alpha=0.3)
    by_count.legend(fontsize="small", loc="lower left")
    fig.suptitle(
        f"Search methods at {config.budget} rollouts each: {LABELS[comparison['controller']]}, "
        f"{case.title}",
        fontsize="medium",
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)


def trajectory_figure(
    config: WorstCaseConfig,
    case: Case,
    entries: dict[str, Any],
    responses: dict[str, dict[str, pt.Response]],
    start: float,
    path: Path,
) -> None:
    """x1 with xd, e (with the band), s and u of each controller's worst scenario: the ENN
    and the exact model of the true arm from the same scenario."""
    controllers = list(config.controllers)
    fig, axes = plt.subplots(
        4,
        len(controllers),
        figsize=(5.6 * len(controllers), 9.0),
        sharex=True,
        layout="constrained",
        squeeze=False,
    )
    styles = {
        "exact_true": {"color": "C1", "lw": 0.8, "ls": "--", "alpha": 0.7, "zorder": 2},
        "enn": {"color": "C0", "lw": 1.1, "zorder": 3},
    }
    for column, controller in enumerate(controllers):
        entry = entries[controller]
        runs = entry["replay"]
        for name, style in styles.items():
            response = responses[controller][name]
            label = f"{MODELS[name]}: ρ = {number(runs[name]['robustness'])} rad"
            tracking_plot(
                response, ax=axes[0][column], label=label, reference=name == "enn", **style
            )
            error_plot(response, ax=axes[1][column], **style)
            sliding_plot(response, ax=axes[2][column], **style)
            control_plot(response, ax=axes[3][column], **style)
        for sign in (1, -1):
            axes[1][column].axhline(sign * config.tolerance, color="tab:red", lw=0.8, ls=":")
        symlog(axes[1][column], config.tolerance)
        symlog(axes[2][column], 0.1)
        symlog(axes[3][column], 10.0)
        for row, ax in enumerate(axes[:, column]):
            ax.axvline(start, color="k", lw=0.8, ls="--")
            ax.grid(alpha=0.3)
            if row < len(axes) - 1:
                ax.set_xlabel("")
        axes[0][column].legend(fontsize="x-small", loc="best")
        axes[0][column].set_title(
            f"{LABELS[controller]}: worst ρ\n" + _wrap(describe_scenario(entry["scenario"])),
            fontsize="small",
        )
    fig.suptitle(
        f"{case.title}: worst scenarios (dashed vertical: T1 + T2 = {start:g} s; dotted: the "
        f"band ±{config.tolerance:g} rad; symmetric log axes)",
        fontsize="medium",
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _wrap(text: str) -> str:
    """Break a long scenario description after its first semicolon."""
    return text.replace("; m", ";\nm", 1) if len(text) > 60 else text


# ---------------------------------------------------------------------------------- page


def case_sentences(
    config: WorstCaseConfig, case: Case, entries: dict[str, Any], start: float
) -> str:
    """Two sentences of what a case shows, from the numbers."""
    parts, causes = [], []
    for controller in config.controllers:
        entry = entries[controller]
        runs, settling = entry["replay"], entry["worst_settling"]
        held = entry["verdict"] == "held"
        found = (
            "found"
            if entry["screen_falsified"] is None
            else (
                f"{entry['screen_falsified']} of the {entry['screened']} uniformly screened "
                "scenarios falsify"
            )
        )
        still = ", still falling over the last quarter of the budget" if improving(entry) else ""
        parts.append(
            f"{LABELS[controller]} {'keeps' if held else 'breaks'} it (worst ρ = "
            f"{number(entry['value'])} rad{still}; {found}; worst settling time "
            f"{seconds(settling['value'], config.t1)})"
        )
        enn, exact, nominal = runs["enn"], runs["exact_true"], runs["exact_nominal"]
        difference = exact["robustness"] - enn["robustness"]
        model = (
            f"it settles at {seconds(exact['settling_time'], config.t1)}, the ENN at "
            f"{seconds(enn['settling_time'], config.t1)}"
        )
        text = (
            f"for {LABELS[controller]} the exact model of the true arm has ρ = "
            f"{number(exact['robustness'])} rad at the same scenario"
        )
        if held:
            text += f", {number(abs(difference))} rad " + (
                "more than the ENN" if difference >= 0 else "less than the ENN"
            )
            if nominal["robustness"] < 0:
                text += (
                    f", while the exact model of the nominal arm breaks it (ρ = "
                    f"{number(nominal['robustness'])} rad): the ENN learns the mismatch a fixed "
                    "model cannot"
                )
        elif entry["verdict"] == "ENN's learning":
            text += f" ({model}): it is the ENN's learning that fails"
        else:
            text += ": the control law itself fails there, whatever the model"
        causes.append(text)
    first = f"From {start:g} s on, " + "; ".join(parts) + "."
    second = "; ".join(causes)
    return f"{first} {second[0].upper()}{second[1:]}."


def agreement_text(config: WorstCaseConfig, cases: list[Case], results: dict[str, Any]) -> str:
    """How closely the single-trajectory replays reproduce the searches' values."""
    differences = [
        (results[case.name][c]["replay_difference"], case.name, c)
        for case in cases
        for c in config.controllers
    ]
    largest = max(differences)
    text = (
        "Simulated alone with `simulate`, the ENN's worst scenarios reproduce the searches' "
        f"ρ to within {number(largest[0], 2)} rad"
    )
    if largest[0] > 1e-9:
        text += (
            f" (case {largest[1]}, {LABELS[largest[2]]}: the switching term amplifies the "
            "rounding differences between a batched and a single rollout, so a value this "
            "close to the band edge moves by that much)"
        )
    return text + "."


def improving(entry: dict[str, Any]) -> bool:
    """Whether the best value still improved over the last quarter of the budget."""
    history = entry["history"]
    evaluations = np.asarray(history["evaluations"])
    best = np.asarray(history["best_value"], dtype=float)
    earlier = best[evaluations <= 0.75 * evaluations[-1]]
    if not len(earlier) or not np.isfinite(best[-1]) or not np.isfinite(earlier[-1]):
        return False
    return bool(abs(best[-1] - earlier[-1]) > 0.01 * max(abs(earlier[-1]), 1e-12))


def case_tables(config: WorstCaseConfig, entries: dict[str, Any], start: float) -> list[str]:
    """The robustness search's worst scenario and the settling-time search's, per controller."""

    def pair(run: dict[str, Any]) -> str:
        return f"{seconds(run['settling_time'], config.t1)} / {number(run['robustness'])}"

    lines = [
        "| controller | worst ρ (rad) | falsified | worst scenario | ENN: settling / ρ "
        f"(at dt = {config.confirm_dt:g} s) | exact model, nominal arm: settling / ρ | exact "
        "model, true arm: settling / ρ | what fails |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for controller in config.controllers:
        entry = entries[controller]
        runs = entry["replay"]
        enn = runs["enn"]
        lines.append(
            f"| {LABELS[controller]} | {number(entry['value'])} "
            f"| {'yes' if entry['falsified'] else 'no'} | {describe_scenario(entry['scenario'])} "
            f"| {pair(enn)} ({pair(runs['enn_confirm'])}) "
            f"| {pair(runs['exact_nominal'])} | {pair(runs['exact_true'])} "
            f"| {entry['verdict']} |"
        )
    lines += [
        "",
        f"The worst settling time of e found (the settling-time search, "
        f"{config.settling_budget} rollouts, or the robustness search's worst scenario where "
        "that settles later), and the exact models there:",
        "",
        "| controller | worst settling time (ENN) | found by | scenario | exact model, "
        "nominal arm | exact model, true arm | over 1 s: what fails |",
        "|---|---|---|---|---|---|---|",
    ]
    for controller in config.controllers:
        worst = entries[controller]["worst_settling"]
        runs = worst["replay"]
        lines.append(
            f"| {LABELS[controller]} | {seconds(worst['value'], config.t1)} | {worst['source']} "
            f"| {describe_scenario(worst['scenario'])} "
            f"| {seconds(runs['exact_nominal']['settling_time'], config.t1)} "
            f"| {seconds(runs['exact_true']['settling_time'], config.t1)} | {worst['verdict']} |"
        )
    return lines


def write_page(
    config: WorstCaseConfig,
    cases: list[Case],
    results: dict[str, Any],
    extra: dict[str, Any],
    page: Path,
    figures: Path,
    wall_time: float,
    quick: bool,
    command: str,
) -> None:
    """The docs page, every number filled in from ``results``."""
    relative = Path(os.path.relpath(figures / "worst_case", page.parent)).as_posix()
    json_path = Path(os.path.relpath(figures / "worst_case.json", ROOT)).as_posix()
    start, box, margins = extra["requirement_start"], extra["box"], extra["margins"]
    margin_text = "; ".join(
        f"{LABELS[c]}: {m['gain_name']} − ℓ = {m['gain']:g} − {m['ell']:.3g} = "
        f"{m['margin']:.3g} rad/s²"
        for c, m in margins.items()
    )
    lines = [
        "# Worst-case search",
        "",
        "<!-- Written by experiments/worst_case.py: edit the script, not this page. -->",
        "",
        "A sweep shows that the bound held where it looked; a falsification search looks for "
        "the scenario that breaks it. `ptsmc_jax.worst_case` minimises the robustness "
        "ρ = min over t ∈ [T1 + T2, H] of (ε − |e(t)|) "
        "([Theory: the requirement](theory.md#the-predefined-time-requirement)) "
        f"of the requirement “from T1 + T2 = {start:g} s on, |e| stays below ε = "
        f"{config.tolerance:g} rad” over a box of scenarios: ρ < 0 falsifies it, by that much; "
        f"ρ > 0 is the margin by which it holds (at most ε = {config.tolerance:g} rad, for "
        "e = 0 throughout the window). Both controllers "
        "use the paper's ENN. The fixed-time SMC (50)-(51) has no predefined bound of its own: "
        f"it is held to the same window from {start:g} s on.",
        "",
        f"Produced by `{command}` ({wall_time / 60:.1f} minutes on two shared CPU cores; "
        f"configuration `WorstCaseConfig`, saved with every number in `{json_path}`). Each "
        f"search spends {config.budget} rollouts in batches of {config.batch_size} (seed "
        f"{config.seed}): a uniform screen of half of them, then CMA-ES from the best point "
        f"({METHODS[config.state_method]}, in (a)), and in (b) and (c), with five more "
        "dimensions, a last stage of gradient ascent of a smooth surrogate of ρ from the best "
        f"points ({METHODS[config.method]}); a second search of {config.settling_budget} "
        "rollouts (screen + CMA-ES) maximises the settling time of e. Explicit Euler at "
        f"dt = {config.dt:g} s over H = {config.t1:g} s; each worst scenario is simulated again "
        f"at dt = {config.confirm_dt:g} s. " + agreement_text(config, cases, results),
        "",
        "The initial-state box is the one "
        "[measured](defaults.md#over-which-initial-states-the-enn-controller-settles-within-t1-t2) "
        f"for the ENN controller, x1(0) ∈ [{box[0][0]:g}, {box[0][1]:g}] rad, x2(0) ∈ "
        f"[{box[1][0]:g}, {box[1][1]:g}] rad/s, beyond which no box had been tried. (a) scales "
        "it about its centre; (b) and (c) keep it and add the true arm's mass and length within "
        f"±{config.mismatch:.0%} of the model's (the controller's model stays nominal, "
        "[Theory: scenarios](theory.md#scenarios)) and a sinusoidal disturbance "
        "ψ sin(2π f t + phase) on the acceleration, f ∈ "
        f"[{config.frequency_range[0]:g}, {config.frequency_range[1]:g}] Hz (log-uniform), "
        "phase ∈ [0, 2π), its amplitude ψ inside the margin of "
        "[(39)-(40)](theory.md#with-approximation-error-and-disturbance) in (b) and from 1 to "
        f"{config.beyond:g} times it in (c) ({margin_text}; the mismatch adds to the lumped "
        "disturbance as well, so (b) is inside the margin in ψ only). In (a) the disturbance "
        "has amplitude 0.",
        "",
        "**What fails.** Each worst scenario is simulated with the ENN, with the exact model "
        "of the nominal arm (fhat = f of the model, and the controller's model nominal, as in "
        "the search) and with the exact model of the true arm (fhat = f and the g of the "
        "scenario's arm). If the exact model of the true arm breaks the requirement too, the "
        "control law with its gains fails there (“control law”); if only the ENN does, it is "
        "the network's learning (“ENN's learning”).",
    ]
    if quick:
        lines += [
            "",
            "!!! warning",
            "    A `--quick` smoke run: tiny budgets, the numbers mean nothing.",
        ]
    lines += [
        "",
        "![Best robustness against rollouts per case](" + f"{relative}/convergence.png)",
    ]
    for case in cases:
        entries = results[case.name]
        box_text = (
            f"x1(0) ∈ [{case.box[0][0]:g}, {case.box[0][1]:g}] rad, x2(0) ∈ "
            f"[{case.box[1][0]:g}, {case.box[1][1]:g}] rad/s"
        )
        lines += ["", f"## {case.title}", "", f"Box: {box_text}."]
        if case.amplitude is not None:
            amplitudes = [
                f"{LABELS[c]}: ψ ∈ [{case.amplitude[0] * margins[c]['margin']:.3g}, "
                f"{case.amplitude[1] * margins[c]['margin']:.3g}] rad/s²"
                for c in config.controllers
            ]
            lines[-1] += " " + "; ".join(amplitudes) + "."
        lines += ["", case_sentences(config, case, entries, start), ""]
        lines += case_tables(config, entries, start)
        lines += [
            "",
            f"![Worst trajectories of case {case.name}]({relative}/trajectory_{case.name}.png)",
        ]
    comparison = extra["comparison"]
    compare_case = next(c for c in cases if c.name == comparison["case"])
    rows = [
        f"| {METHODS[method]} | {number(entry['value'])} | "
        f"{'yes' if entry['falsified'] else 'no'} | {describe_scenario(entry['scenario'])} "
        f"| {entry['wall_time_s']:.1f} s |"
        for method, entry in comparison["methods"].items()
    ]
    found = [METHODS[m] for m, e in comparison["methods"].items() if e["falsified"]]
    missed = [METHODS[m] for m, e in comparison["methods"].items() if not e["falsified"]]
    lowest = min(entry["value"] for entry in comparison["methods"].values())
    best = [METHODS[m] for m, e in comparison["methods"].items() if e["value"] == lowest]
    lines += [
        "",
        "## Search methods compared",
        "",
        f"All methods at the same budget of {config.budget} rollouts on {compare_case.title}, "
        f"{LABELS[comparison['controller']]}: "
        + (f"{', '.join(found)} falsify the requirement" if found else "none falsifies it")
        + (f", {', '.join(missed)} do not" if found and missed else "")
        + f"; the lowest ρ = {number(lowest)} rad is found by {' and '.join(best)}. Wall "
        "times include compilation, which searches of one process share (the first search "
        "of a kind pays it, and a box of another shape compiles the gradient stage's "
        "surrogate again).",
        "",
        "| method | worst ρ (rad) | falsified | worst scenario | wall time |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"![Search methods compared]({relative}/methods.png)",
    ]
    page.parent.mkdir(parents=True, exist_ok=True)
    page.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------- main


def settles(start: float) -> Callable[[dict[str, Any]], bool]:
    """Whether a run settled by ``start``."""
    return lambda run: bool(run["settling_time"] <= start)


def run_case(
    config: WorstCaseConfig, case: Case, start: float
) -> tuple[dict[str, Any], dict[str, dict[str, pt.Response]]]:
    """Both searches and the replays, per controller."""
    entries: dict[str, Any] = {}
    responses: dict[str, dict[str, pt.Response]] = {}
    screened = config.budget // 2
    for controller in config.controllers:
        system = with_sinusoid(pt.paper_example(controller, config.approximator))
        sampler = sampler_of(case.box, ranges_of(config, case, system))
        rho, _ = timed(
            f"{case.name} {controller}: rho, {case.method}",
            lambda system=system, sampler=sampler: search(
                config,
                system,
                sampler,
                start,
                objective="robustness",
                method=case.method,
                budget=config.budget,
            ),
        )
        settle, _ = timed(
            f"{case.name} {controller}: settling time, {config.state_method}",
            lambda system=system, sampler=sampler: search(
                config,
                system,
                sampler,
                start,
                objective="settling_time",
                method=config.state_method,
                budget=config.settling_budget,
            ),
        )
        (runs, replayed), _ = timed(
            f"{case.name} {controller}: replays",
            lambda controller=controller, scenario=rho.scenario: replay(
                config, controller, scenario, start
            ),
        )
        entry = summary(rho, case.method, screened)
        entry["replay"] = runs
        entry["verdict"] = verdict(runs, lambda run: run["robustness"] >= 0)
        # The search's value and the replay of the same scenario agree (same loop, same step).
        entry["replay_difference"] = abs(runs["enn"]["robustness"] - rho.value)
        settling = summary(settle, config.state_method, config.settling_budget // 2)
        settle_runs, _ = replay(config, controller, settle.scenario, start)
        settling["replay"] = settle_runs
        entry["settling_search"] = settling
        if runs["enn"]["settling_time"] > settle.value:
            worst = {"value": runs["enn"]["settling_time"], "source": "robustness search"}
            worst |= {"scenario": rho.scenario, "replay": runs}
        else:
            worst = {"value": settle.value, "source": "settling-time search"}
            worst |= {"scenario": settle.scenario, "replay": settle_runs}
        worst["over"] = not worst["value"] <= start
        worst["verdict"] = verdict(worst["replay"], settles(start))
        entry["worst_settling"] = worst
        entries[controller] = entry
        responses[controller] = replayed
    return entries, responses


def run_comparison(
    config: WorstCaseConfig, case: Case, start: float, main: dict[str, Any]
) -> dict[str, Any]:
    """Every method of ``compare_methods`` on one case (the main search reused)."""
    controller = config.compare_controller
    system = with_sinusoid(pt.paper_example(controller, config.approximator))
    sampler = sampler_of(case.box, ranges_of(config, case, system))
    methods: dict[str, Any] = {}
    for method in config.compare_methods:
        if method == case.method:
            methods[method] = main[case.name][controller]
            continue
        result, _ = timed(
            f"compare {case.name} {controller}: {method}",
            lambda method=method: search(
                config,
                system,
                sampler,
                start,
                objective="robustness",
                method=method,
                budget=config.budget,
            ),
        )
        methods[method] = summary(result, method, config.budget)
    return {"controller": controller, "case": case.name, "methods": methods}


def main() -> None:
    """Parse the options, run every case, write the figures, the JSON and the page."""
    assert __doc__ is not None
    defaults = WorstCaseConfig()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=defaults.figures, help="folder of figures and JSON")
    parser.add_argument("--docs", default=defaults.docs_page, help="the docs page to write")
    parser.add_argument("--quick", action="store_true", help="tiny budgets, for a smoke run")
    parser.add_argument("--workers", type=int, default=None, help="worker processes per search")
    args = parser.parse_args()
    start_time = time.perf_counter()
    config = dataclasses.replace(
        defaults, figures=args.out, docs_page=args.docs, workers=args.workers or None
    )
    if args.quick:
        config = dataclasses.replace(config, **QUICK)
    if config.box is None:
        config = dataclasses.replace(config, box=measured_box(ROOT / "docs" / "defaults.md"))
    assert config.box is not None
    figures = ROOT / config.figures
    (figures / "worst_case").mkdir(parents=True, exist_ok=True)
    start = requirement_start()
    cases = make_cases(config, config.box)
    margins = {c: margin_of(pt.paper_example(c, config.approximator)) for c in config.controllers}
    results: dict[str, Any] = {}
    timings: dict[str, float] = {}
    for case in cases:
        print(f"{case.name}: {case.title}", flush=True)
        case_start = time.perf_counter()
        results[case.name], responses = run_case(config, case, start)
        trajectory_figure(
            config,
            case,
            results[case.name],
            responses,
            start,
            figures / "worst_case" / f"trajectory_{case.name}.png",
        )
        timings[case.name] = time.perf_counter() - case_start
    compare_case = next(c for c in cases if c.name == config.compare_case)
    comparison_start = time.perf_counter()
    comparison = run_comparison(config, compare_case, start, results)
    timings["comparison"] = time.perf_counter() - comparison_start
    convergence_figure(config, cases, results, figures / "worst_case" / "convergence.png")
    methods_figure(config, compare_case, comparison, figures / "worst_case" / "methods.png")
    wall_time = time.perf_counter() - start_time
    extra = {
        "requirement_start": start,
        "box": config.box,
        "margins": margins,
        "comparison": comparison,
    }
    command = "python experiments/worst_case.py" + (" --quick" if args.quick else "")
    write_page(
        config,
        cases,
        results,
        extra,
        ROOT / config.docs_page,
        figures,
        wall_time,
        args.quick,
        command,
    )
    record = {
        "config": to_json(dataclasses.asdict(config)),
        "quick": args.quick,
        "requirement_start": start,
        "margins": margins,
        "cases": [to_json(dataclasses.asdict(case)) for case in cases],
        "conventions": {
            "robustness": (
                f"rad; min over t >= {start:g} s of (tolerance - |e(t)|); '-inf': diverged"
            ),
            "settling_time": "s; 'inf': not settled within the horizon",
            "replay": (
                "the worst scenario simulated again: enn (the searched loop), exact_nominal "
                "(fhat = f of the nominal arm, controller's model nominal), exact_true (fhat = f "
                "and g of the true arm), enn_confirm (the ENN at confirm_dt)"
            ),
            "verdict": (
                "held: the ENN keeps the requirement; control law: the exact model of the true "
                "arm breaks it too; ENN's learning: only the ENN breaks it"
            ),
            "screen_falsified": "falsifying scenarios among the first, uniform, 'screened' ones",
            "worst_settling": (
                "the larger of the settling-time search's worst and the settling time at the "
                "robustness search's worst scenario"
            ),
        },
        "results": to_json(results),
        "comparison": to_json(comparison),
        "timings_s": timings,
        "wall_time_s": time.perf_counter() - start_time,
    }
    write_json(figures / "worst_case.json", record)
    print(f"wrote {config.docs_page} and {figures / 'worst_case'} in {wall_time:.0f} s")


if __name__ == "__main__":
    main()
