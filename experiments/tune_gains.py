"""Fair and robust tuning: PT-NTSMC and the fixed-time SMC, nominal, over scenarios, adversarial.

The experiment of docs/tuning.md. Both controllers start from their documented defaults on the
paper's arm with friction and the ENN, and `ptsmc_jax.tune` runs the same `TuneConfig` for
each (the same training and held-out draws, loss, optimiser, learning rate, number of steps
and epsilon annealing); only the tuned parameters differ, each controller's defaults (what its
modules declare). Each controller is tuned from every seed of ``seeds`` in three ways:

- **nominal**: initial states uniform in the box, the nominal arm (the issue-10 tuning);
- **scenario**: scenarios of the same box times the true arm's mass and length within
  +-``mismatch`` of the model's and a sinusoidal disturbance of amplitude inside the margin
  ``K - ell`` of (39)-(40) at the default gains (any frequency in a range, any phase);
- **adversarial**: the scenario tuning, with a worst-case search (`AdversarialConfig`) every
  ``adversarial.every`` steps whose worst scenarios join the training batch.

Every tuned system, and the defaults, is then evaluated on the discontinuous loop (a) on
``evaluation_scenarios`` held-out scenarios of that space (one seed for all, never trained
on), and (b) by a worst-case search of the settling time with the same method, budget and
seed for every system. The tables give the mean and the spread (standard deviation, and the
range) over the seeds of every entry, so that no ranking rests on one draw.

It writes

- the tables between the ``tune-gains-table`` and ``robust-tuning-table`` markers of
  ``docs/tuning.md``;
- ``docs/figures/tuning_<controller>.png`` (seed 0, nominal: loss and parameters against
  the step), ``docs/figures/tuning_loss_curves.png`` (every nominal run) and
  ``docs/figures/robust_tuning.png`` (held-out and worst-case settling per way and seed);
- ``docs/figures/tune_gains.json``: this configuration and every number of the tables;
- ``docs/figures/tuned_<controller>_params.json``: seed 0's nominal gains, loadable by
  ``ptsmc reproduce --params`` and ``ptsmc sweep --params``;
- ``results/tune_gains/<controller>/<way>_seed<k>/``: params.json, history.csv, report.json
  and evaluation.json of every run. A run whose evaluation.json exists is not run again, so an
  interrupted experiment continues where it stopped.

Usage: ``python experiments/tune_gains.py [--jobs 2] [--seeds 0,1,2,3,4]``; ``--jobs 2`` runs
the two controllers in two processes, each pinned to one CPU (about 25 minutes on two cores);
``--report`` only rewrites the docs from the stored results.
"""

import argparse
import dataclasses
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import ptsmc_jax as pt  # noqa: E402
from ptsmc_jax._execute import read_json, to_json, write_json  # noqa: E402
from ptsmc_jax._workflows._tune_result import save_tuning  # noqa: E402
from ptsmc_jax.plotting import tuning_history_figure, tuning_loss_plot  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LABELS = {"ptntsmc": "PT-NTSMC (24)", "fixed_time": "fixed-time SMC (51)"}
WAYS = ("nominal", "scenario", "adversarial")
MARKERS = {
    "nominal": ("<!-- tune-gains-table:begin -->", "<!-- tune-gains-table:end -->"),
    "robust": ("<!-- robust-tuning-table:begin -->", "<!-- robust-tuning-table:end -->"),
}


@dataclasses.dataclass(frozen=True)
class TuneGainsConfig:
    """Everything the experiment runs; saved into ``docs/figures/tune_gains.json``."""

    controllers: tuple[str, ...] = ("ptntsmc", "fixed_time")
    approximator: str = "enn"
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    tune: pt.TuneConfig = dataclasses.field(
        default_factory=lambda: pt.TuneConfig(steps=60, batch_size=8, heldout_size=64, seed=0)
    )
    #: Mass and length of the true arm within (1 -+ mismatch) x the model's.
    mismatch: float = 0.3
    #: The sinusoid's amplitude up to this fraction of the margin K - ell (default gains).
    amplitude_fraction: float = 1.0
    frequency_range: tuple[float, float] = (0.5, 5.0)
    phase_range: tuple[float, float] = (0.0, 2 * math.pi)
    adversarial: pt.AdversarialConfig = dataclasses.field(
        default_factory=lambda: pt.AdversarialConfig(
            every=15, method="cmaes", budget=128, batch_size=16, add=2
        )
    )
    #: (a) held-out scenarios: how many, from which sampler seed (no training run uses it).
    evaluation_scenarios: int = 128
    evaluation_seed: int = 1000
    #: (b) the worst-case search of the settling time, the same for every system.
    search_method: str = "cmaes"
    search_budget: int = 256
    search_batch: int = 16
    search_seed: int = 0
    docs_page: str = "docs/tuning.md"
    figures: str = "docs/figures"
    results: str = "results/tune_gains"

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly data."""
        data = dataclasses.asdict(self)
        return {**data, "tune": self.tune.to_dict()}


# ------------------------------------------------------------------------------ the space


def with_sinusoid(system: pt.ClosedLoop) -> pt.ClosedLoop:
    """``system`` with a sinusoidal disturbance of amplitude 0, whose leaves the scenarios
    vary (zero amplitude: the nominal loop)."""
    return eqx.tree_at(
        lambda loop: loop.disturbance,
        system,
        pt.SinusoidalDisturbance(amplitude=0.0, frequency=1.0, phase=0.0),
    )


def scenario_sampler(config: TuneGainsConfig, system: pt.ClosedLoop) -> pt.ScenarioSampler:
    """The box of the tuning times the arm's mismatch and the disturbance inside the margin."""
    plant = system.plant
    assert isinstance(plant, pt.SingleJointArm)
    m0, l0 = float(plant.mass), float(plant.length)
    gain = float(system.controller.reaching_law.switching_gain)
    margin = gain - float(plant.disturbance_bound())
    low, high = 1 - config.mismatch, 1 + config.mismatch
    ranges = (
        pt.ParameterRange("plant.mass", m0 * low, m0 * high),
        pt.ParameterRange("plant.length", l0 * low, l0 * high),
        pt.ParameterRange("disturbance.amplitude", 0.0, config.amplitude_fraction * margin),
        pt.ParameterRange("disturbance.frequency", *config.frequency_range, log=True),
        pt.ParameterRange("disturbance.phase", *config.phase_range),
    )
    return pt.ScenarioSampler(config.tune.box_sampler(), pt.ParameterSampler(ranges))


# ------------------------------------------------------------------------------ one run


def evaluate(config: TuneGainsConfig, system: pt.ClosedLoop, sampler) -> dict[str, Any]:
    """(a) the held-out scenarios and (b) the worst-case search, on the discontinuous loop."""
    tune = config.tune
    count = config.evaluation_scenarios
    drawn = sampler.sample(config.evaluation_seed, np.arange(count), count)
    evaluation = pt.evaluate_gains(
        system,
        drawn.initial_state,
        options=pt.RolloutOptions(t1=tune.evaluation_t1, dt=tune.evaluation_dt),
        loss=tune.loss,
        parameters=drawn.leaves,
    )
    settling = np.asarray(evaluation.metrics.settling_time, dtype=float)
    heldout = {
        "settling_time_mean": float(np.mean(settling[np.isfinite(settling)]))
        if np.any(np.isfinite(settling))
        else None,
        "settling_time_max": float(np.max(settling)),
        "unsettled": int(np.sum(~np.isfinite(settling))),
        "itae": float(np.mean(np.asarray(evaluation.terms.itae))),
        "control_effort": float(np.mean(np.asarray(evaluation.terms.effort))),
        "chattering": float(np.mean(np.asarray(evaluation.terms.chattering))),
        "loss": float(np.mean(np.asarray(evaluation.loss))),
        "diverged": int(np.sum(np.asarray(evaluation.diverged))),
    }
    worst = pt.worst_case(
        system,
        sampler,
        objective="settling_time",
        method=config.search_method,
        budget=config.search_budget,
        batch_size=config.search_batch,
        seed=config.search_seed,
        options=pt.RolloutOptions(
            t1=tune.evaluation_t1, dt=tune.evaluation_dt, tolerance=tune.loss.tolerance
        ),
    )
    return {
        "heldout_scenarios": heldout,
        "worst_case": {
            "settling_time": math.inf if worst.diverged else worst.value,
            "diverged": worst.diverged,
            "scenario": worst.scenario,
            "evaluations": worst.evaluations,
        },
    }


def run_one(config: TuneGainsConfig, controller: str, way: str, seed: int) -> dict[str, Any]:
    """Tune (unless ``way == "default"``) and evaluate; stored, and reused if stored."""
    folder = ROOT / config.results / controller / f"{way}_seed{seed}"
    done = folder / "evaluation.json"
    if done.exists():
        return read_json(done)
    start = time.perf_counter()
    nominal = pt.paper_example(controller, config.approximator)
    disturbed = pt.with_nominal_model(with_sinusoid(nominal))
    sampler = scenario_sampler(config, disturbed)
    tune_config = dataclasses.replace(config.tune, seed=seed)
    record: dict[str, Any] = {"controller": controller, "way": way, "seed": seed}
    if way == "default":
        tuned = disturbed
    else:
        if way == "nominal":
            result = pt.tune(nominal, config=tune_config)
        else:
            adversarial = config.adversarial if way == "adversarial" else None
            tune_config = dataclasses.replace(tune_config, adversarial=adversarial)
            result = pt.tune(disturbed, config=tune_config, scenarios=sampler)
        save_tuning(folder, result)
        tuned = pt.with_parameters(disturbed, result.parameters)
        record |= {
            "parameters": result.parameters,
            "initial_parameters": result.initial_parameters,
            "report": to_json(result.report()),
            "history": {key: np.asarray(v).tolist() for key, v in result.history.items()},
        }
    record |= evaluate(config, tuned, sampler)
    record["seconds"] = time.perf_counter() - start
    write_json(done, record)
    print(
        f"{controller} {way} seed {seed}: {record['seconds']:.0f} s, worst-case settling "
        f"{record['worst_case']['settling_time']:.4g} s",
        flush=True,
    )
    return record


def run_controller(config: TuneGainsConfig, controller: str) -> None:
    """Every way and seed of one controller, and its defaults."""
    run_one(config, controller, "default", 0)
    for seed in config.seeds:
        for way in WAYS:
            run_one(config, controller, way, seed)


# ------------------------------------------------------------------------------ the report


def spread(values: list[float], digits: int = 3) -> str:
    """``mean ± std (min-max)`` of the finite values; ``∞`` counted apart."""
    array = np.asarray([np.nan if v is None else v for v in values], dtype=float)
    finite = array[np.isfinite(array)]
    infinite = int(np.sum(np.isinf(array)))
    if finite.size == 0:
        return "∞" if infinite else "–"
    text = f"{np.mean(finite):.{digits}g}"
    if finite.size > 1:
        low, high = np.min(finite), np.max(finite)
        text += f" ± {np.std(finite, ddof=1):.2g} ({low:.{digits}g}–{high:.{digits}g})"
    if infinite:
        text += f"; ∞ in {infinite}"
    return text


def load(config: TuneGainsConfig) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """Every stored run: ``{controller: {way: [record per seed]}}``."""
    out: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for controller in config.controllers:
        out[controller] = {"default": [run_one(config, controller, "default", 0)]}
        for way in WAYS:
            out[controller][way] = [run_one(config, controller, way, s) for s in config.seeds]
    return out


def nominal_table(config: TuneGainsConfig, runs) -> str:
    """The nominal tuning's before/after table on the nominal held-out states, over seeds."""
    tune = config.tune
    lines = [
        f"Seeds {', '.join(map(str, config.seeds))}: each draws its own training batch "
        f"({tune.batch_size} states) and held-out states ({tune.heldout_size}), uniform in the "
        f"box x1 x x2 = {list(tune.initial_box[0])} .. {list(tune.initial_box[1])}; "
        f"{tune.steps} {tune.optimizer} steps with learning rate {tune.learning_rate:g}; "
        f"epsilon {tune.epsilon_start:g} -> {tune.epsilon_end:g}; tuning horizon {tune.t1:g} s "
        f"at dt = {tune.dt:g}. Evaluation: the discontinuous law and plant over "
        f"{tune.evaluation_t1:g} s at dt = {tune.evaluation_dt:g}, means over each seed's "
        "held-out states. Every cell: mean ± standard deviation (min–max) over the seeds.",
        "",
        "| controller | gains | settling time mean [s] | settling time max [s] | unsettled "
        "| ITAE | effort | chattering | loss (discontinuous) | loss (surrogate, held-out) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for controller, ways in runs.items():
        reports = [record["report"] for record in ways["nominal"]]
        for label in ("before", "after"):
            rows = [r["discontinuous"][label] for r in reports]
            cells = [
                spread([row["settling_time_mean"] for row in rows]),
                spread([row["settling_time_max"] for row in rows]),
                spread([row["unsettled"] for row in rows]),
                spread([row["itae"] for row in rows]),
                spread([row["control_effort"] for row in rows]),
                spread([row["chattering"] for row in rows]),
                spread([row["loss"] for row in rows]),
                spread([r[f"heldout_loss_{label}"] for r in reports]),
            ]
            gains = "default" if label == "before" else "tuned"
            lines.append(f"| {LABELS[controller]} | {gains} | " + " | ".join(cells) + " |")
    lines += ["", "| controller | parameter | default | tuned (over seeds) |", "|---|---|---|---|"]
    for controller, ways in runs.items():
        records = ways["nominal"]
        for key, initial in records[0]["initial_parameters"].items():
            values = [record["parameters"][key] for record in records]
            lines.append(f"| {LABELS[controller]} | {key} | {initial:.4g} | {spread(values, 4)} |")
    lines += [
        "",
        "| controller | mean step [s] | first step of seed 0 (compiles; later seeds reuse it) [s] "
        "|",
        "|---|---|---|",
    ]
    for controller, ways in runs.items():
        stats = [record["report"]["stats"] for record in ways["nominal"]]
        first = ways["nominal"][0]["report"]["stats"]["first_step_seconds"]
        lines.append(
            f"| {LABELS[controller]} | {spread([s['mean_step_seconds'] for s in stats])} "
            f"| {first:.3g} |"
        )
    return "\n".join(lines)


def robust_table(config: TuneGainsConfig, runs) -> str:
    """Nominal, scenario and adversarial gains on held-out scenarios and under the search."""
    adversarial = config.adversarial
    lines = [
        f"Scenarios: the tuning box times the true arm's mass and length within "
        f"±{config.mismatch:.0%} of the model's and a sinusoidal disturbance of amplitude 0 .. "
        f"{config.amplitude_fraction:g} x the margin K - ell at the default gains, frequency "
        f"{config.frequency_range[0]:g} .. {config.frequency_range[1]:g} Hz (log), any phase. "
        f"Adversarial: a {adversarial.method} search of the {adversarial.objective} "
        f"({adversarial.budget} rollouts) every {adversarial.every} steps adds its "
        f"{adversarial.add} worst scenarios to the batch. Evaluation (a): "
        f"{config.evaluation_scenarios} held-out scenarios of the same space (sampler seed "
        f"{config.evaluation_seed}, never trained on); (b): a {config.search_method} search "
        f"of the settling time with {config.search_budget} rollouts and seed "
        f"{config.search_seed}, the same for every system. Every cell: mean ± standard "
        "deviation (min–max) over the seeds; the defaults are one system.",
        "",
        "| controller | gains | (a) settling mean [s] | (a) settling max [s] | (a) ITAE "
        "| (a) effort | (a) chattering | (a) loss | (b) worst-case settling [s] "
        "| switching gain (K, D2) | run, evaluation included [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for controller, ways in runs.items():
        for way in ("default", *WAYS):
            records = ways[way]
            held = [record["heldout_scenarios"] for record in records]
            cells = [
                spread([h["settling_time_mean"] for h in held]),
                spread([h["settling_time_max"] for h in held]),
                spread([h["itae"] for h in held]),
                spread([h["control_effort"] for h in held]),
                spread([h["chattering"] for h in held]),
                spread([h["loss"] for h in held]),
                spread([record["worst_case"]["settling_time"] for record in records]),
                spread([switching_gain(controller, record) for record in records]),
                spread([record["seconds"] for record in records]),
            ]
            lines.append(f"| {LABELS[controller]} | {way} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def beyond_the_bound(config: TuneGainsConfig, runs) -> list[dict[str, Any]]:
    """Every PT-NTSMC worst case found beyond ``T1 + T2``, simulated again with the tuned and
    the default gains, with the ENN and with the exact model of the *true* arm (``fhat = f``
    and ``g`` of the scenario's arm): whether the law or the network's learning is slow."""
    found = []
    for controller, ways in runs.items():
        nominal = pt.paper_example(controller, config.approximator)
        bound = pt.predefined_bound(nominal)
        if bound is None:
            continue
        for way in WAYS:
            for record in ways[way]:
                worst = record["worst_case"]
                if not worst["settling_time"] > bound:
                    continue
                x0, scenario = pt.scenario_from_record(worst["scenario"], nominal.state_names)
                row = {"controller": controller, "way": way, "seed": record["seed"]}
                row["found"] = worst["settling_time"]
                row["parameters"] = record["parameters"]
                row["scenario"] = worst["scenario"]
                for approximator in (config.approximator, "exact"):
                    base = with_sinusoid(pt.paper_example(controller, approximator))
                    base = pt.with_nominal_model(base)
                    known = pt.parameter_names(base)
                    for label, gains in (("tuned", record["parameters"]), ("default", {})):
                        gains = {k: v for k, v in gains.items() if k in known}
                        system = pt.set_leaves(pt.with_parameters(base, gains), scenario)
                        if approximator == "exact":  # the model is the true arm
                            true_arm = {
                                f"model.{name[6:]}": value
                                for name, value in scenario.items()
                                if name.startswith("plant.")
                            }
                            system = pt.set_leaves(system, true_arm)
                        response = pt.simulate(system, x0, t1=3.0, dt=config.tune.evaluation_dt)
                        key = f"{label}_{approximator}"
                        row[key] = float(response.metrics.settling_time)
                found.append(row)
    return found


def beyond_table(rows: list[dict[str, Any]]) -> str:
    """The re-simulated worst cases beyond the bound, as markdown."""
    if not rows:
        return "No worst case found beyond T1 + T2."
    lines = [
        "Worst cases found beyond T1 + T2 = 1 s, simulated again over 3 s (settling time [s]; "
        "exact: the controller's model is the true arm):",
        "",
        "| controller | way | seed | scenario | tuned gains | found | tuned, ENN | tuned, exact "
        "| default, ENN | default, exact |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        scenario = ", ".join(f"{k} = {v:.3g}" for k, v in row["scenario"].items())
        gains = ", ".join(f"{k} = {v:.4g}" for k, v in row["parameters"].items())
        lines.append(
            f"| {LABELS[row['controller']]} | {row['way']} | {row['seed']} | {scenario} | {gains} "
            f"| {row['found']:.3g} | {row['tuned_enn']:.3g} | {row['tuned_exact']:.3g} "
            f"| {row['default_enn']:.3g} | {row['default_exact']:.3g} |"
        )
    return "\n".join(lines)


def switching_gain(controller: str, record: dict[str, Any]) -> float:
    """The switching gain (``K`` of (25), ``D2`` of (51)) a run ended with (default: its own)."""
    system = pt.paper_example(controller)
    name = pt.switching_gain_name(system)
    assert name is not None
    return record.get("parameters", {}).get(name, float(pt.get_parameters(system)[name]))


def write_between(page: Path, markers: tuple[str, str], text: str) -> None:
    """Replace what lies between ``markers`` in ``page`` (append them if missing)."""
    begin, end = markers
    content = page.read_text() if page.exists() else ""
    block = f"{begin}\n{text}\n{end}"
    if begin in content and end in content:
        pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
        content = pattern.sub(lambda _: block, content)
    else:
        content = content.rstrip() + "\n\n" + block + "\n"
    page.write_text(content)


def figures(config: TuneGainsConfig, runs) -> None:
    """The figures listed in the module docs."""
    folder = ROOT / config.figures
    folder.mkdir(parents=True, exist_ok=True)
    figure, ax = plt.subplots(figsize=(6.4, 3.8), layout="constrained")
    for index, (controller, ways) in enumerate(runs.items()):
        for k, record in enumerate(ways["nominal"]):
            history = {key: np.asarray(v) for key, v in record["history"].items()}
            label = f"{LABELS[controller]}" if k == 0 else None
            tuning_loss_plot(history, ax=ax, label=label, color=f"C{index}", alpha=0.7)
            if record["seed"] == 0:
                seed_figure = tuning_history_figure(
                    history, title=f"tuning {LABELS[controller]} (seed 0)"
                )
                seed_figure.savefig(folder / f"tuning_{controller}.png", dpi=120)
                plt.close(seed_figure)
                write_json(
                    folder / f"tuned_{controller}_params.json",
                    read_json(ROOT / config.results / controller / "nominal_seed0" / "params.json"),
                )
    ax.set_title(f"training loss (surrogate at each step's epsilon), {len(config.seeds)} seeds")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    figure.savefig(folder / "tuning_loss_curves.png", dpi=120)
    plt.close(figure)

    figure, axes = plt.subplots(1, 2, figsize=(9.6, 3.8), layout="constrained", sharey=False)
    ways = ("default", *WAYS)
    for index, (controller, by_way) in enumerate(runs.items()):
        for j, way in enumerate(ways):
            records = by_way[way]
            held = [r["heldout_scenarios"]["settling_time_max"] for r in records]
            worst = [r["worst_case"]["settling_time"] for r in records]
            x = j + 0.3 * (index - 0.5)
            cap = lambda v: min(v, config.tune.evaluation_t1)  # never settled: at the horizon
            axes[0].scatter(
                [x] * len(held),
                [cap(v) for v in held],
                color=f"C{index}",
                s=18,
                label=LABELS[controller] if j == 0 else None,
            )
            axes[1].scatter(
                [x] * len(worst),
                [cap(v) for v in worst],
                color=f"C{index}",
                s=18,
                label=LABELS[controller] if j == 0 else None,
            )
    bound = pt.predefined_bound(pt.paper_example("ptntsmc"))
    if bound is not None:  # the held-out scenarios all settle far below it
        axes[1].axhline(bound, color="C0", ls="--", lw=0.8, label="T1 + T2 of PT-NTSMC")
    for ax, title in zip(
        axes,
        ("(a) slowest of the held-out scenarios", "(b) worst case found by the search"),
        strict=True,
    ):
        ax.set_xticks(range(len(ways)), ways)
        ax.set_ylabel("settling time [s] (at the horizon: never settled)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    figure.savefig(folder / "robust_tuning.png", dpi=120)
    plt.close(figure)


def report(config: TuneGainsConfig) -> None:
    """Tables, figures and the JSON summary from the stored runs."""
    runs = load(config)
    page = ROOT / config.docs_page
    write_between(page, MARKERS["nominal"], nominal_table(config, runs))
    beyond = beyond_the_bound(config, runs)
    robust = robust_table(config, runs) + "\n\n" + beyond_table(beyond)
    write_between(page, MARKERS["robust"], robust)
    figures(config, runs)
    summary = {
        "config": config.to_dict(),
        "beyond_the_bound": beyond,
        "runs": {
            controller: {
                way: [
                    {
                        key: record.get(key)
                        for key in (
                            "seed",
                            "parameters",
                            "heldout_scenarios",
                            "worst_case",
                            "seconds",
                        )
                    }
                    | {"report": record.get("report")}
                    for record in records
                ]
                for way, records in ways.items()
            }
            for controller, ways in runs.items()
        },
    }
    write_json(ROOT / config.figures / "tune_gains.json", summary)


def main() -> None:
    """Command line: seeds, parallel jobs, or the report alone."""
    assert __doc__ is not None
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default=None, help="comma-separated seeds (default 0..4)")
    parser.add_argument("--jobs", type=int, default=1, help="processes (one per controller)")
    parser.add_argument("--only", default=None, help="run one controller (used by --jobs)")
    parser.add_argument("--cpu", type=int, default=None, help="pin this process to one CPU")
    parser.add_argument("--report", action="store_true", help="only write the docs")
    args = parser.parse_args()
    if args.cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[args.cpu]})
    config = TuneGainsConfig()
    if args.seeds is not None:
        seeds = tuple(int(s) for s in args.seeds.split(","))
        config = dataclasses.replace(config, seeds=seeds)
    start = time.perf_counter()
    if args.only is not None:
        run_controller(config, args.only)
        return
    if not args.report:
        if args.jobs > 1:
            cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
            jobs = []
            for index, controller in enumerate(config.controllers):
                command = [sys.executable, __file__, "--only", controller]
                command += [] if args.seeds is None else ["--seeds", args.seeds]
                if cpus >= len(config.controllers):
                    command += ["--cpu", str(index)]
                jobs.append(subprocess.Popen(command))
            if any(job.wait() for job in jobs):
                raise SystemExit("a controller's runs failed; rerun to continue where it stopped")
        else:
            for controller in config.controllers:
                run_controller(config, controller)
    report(config)
    print(f"total {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
