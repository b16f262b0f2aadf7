"""Fair tuning: PT-NTSMC and the fixed-time SMC tuned with the same loss, batch, budget, optimiser.

The experiment of docs/tuning.md. Both controllers start from their documented defaults on the
paper's arm with friction and the ENN, and `ptsmc_jax.tune` runs the same `TuneConfig` for
each (the same training and held-out initial states, the same loss, optimiser, learning rate,
number of steps and epsilon annealing); only the tuned parameters differ, each controller's
defaults (`DEFAULT_TUNED_PARAMETERS`). It writes

- the before/after table between the ``tune-gains-table`` markers of ``docs/tuning.md``
  (held-out states, the true discontinuous law and plant: settling time, ITAE, effort,
  chattering, loss; and the surrogate loss the optimiser saw);
- ``docs/figures/tuning_<controller>.png`` (loss curve and parameters against the step) and
  ``docs/figures/tuning_loss_curves.png`` (both loss curves);
- ``docs/figures/tune_gains.json``: this configuration and both reports;
- ``docs/figures/tuned_<controller>_params.json``: the tuned gains, loadable by
  ``ptsmc reproduce --params`` and ``ptsmc sweep --params`` (to rerun the settling sweep with
  tuned gains for both controllers);
- ``results/tune_gains/<controller>/``: params.json, history.csv, report.json.

Usage: ``python experiments/tune_gains.py [--steps 60] [--batch 8] [--heldout 64]``. Sized to
finish within about ten minutes on two CPU cores.
"""

import argparse
import dataclasses
import json
import re
import shutil
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib.pyplot as plt  # noqa: E402

import ptsmc_jax as pt  # noqa: E402
from ptsmc_jax._execute import to_json  # noqa: E402
from ptsmc_jax._tune import save_tuning  # noqa: E402
from ptsmc_jax.plotting import tuning_history_figure, tuning_loss_plot  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LABELS = {"ptntsmc": "PT-NTSMC (24)", "fixed_time": "fixed-time SMC (51)"}
BEGIN, END = "<!-- tune-gains-table:begin -->", "<!-- tune-gains-table:end -->"


@dataclasses.dataclass(frozen=True)
class TuneGainsConfig:
    """Everything the experiment runs; saved into ``docs/figures/tune_gains.json``."""

    controllers: tuple[str, ...] = ("ptntsmc", "fixed_time")
    approximator: str = "enn"
    tune: pt.TuneConfig = dataclasses.field(
        default_factory=lambda: pt.TuneConfig(steps=60, batch_size=8, heldout_size=64, seed=0)
    )
    docs_page: str = "docs/tuning.md"
    figures: str = "docs/figures"
    results: str = "results/tune_gains"

    def to_dict(self) -> dict:
        """JSON-friendly data."""
        return {**dataclasses.asdict(self), "tune": self.tune.to_dict()}


def _number(value, digits: int = 3) -> str:
    if value is None:
        return "—"
    return f"{value:.{digits}g}"


def table(reports: dict[str, dict], config: TuneGainsConfig) -> str:
    """The markdown written between the markers of the docs page."""
    tune = config.tune
    lines = [
        f"Held-out initial states: {tune.heldout_size}, uniform in the box "
        f"x1 x x2 = {list(tune.initial_box[0])} .. {list(tune.initial_box[1])}, never used for "
        f"tuning; training batch {tune.batch_size} states; {tune.steps} {tune.optimizer} steps "
        f"with learning rate {tune.learning_rate:g}; epsilon {tune.epsilon_start:g} -> "
        f"{tune.epsilon_end:g}; tuning horizon {tune.t1:g} s at dt = {tune.dt:g}. Evaluation: "
        f"the discontinuous law and plant over {tune.evaluation_t1:g} s at dt = "
        f"{tune.evaluation_dt:g}; means over the held-out states. Lower bounds kept: "
        + "; ".join(
            f"{LABELS.get(name, name)} "
            + (", ".join(f"{k} > {v:.4g}" for k, v in r["stats"]["lower_bounds"].items()) or "none")
            for name, r in reports.items()
        )
        + ".",
        "",
        "| controller | gains | settling time mean / max [s] | unsettled | ITAE | effort "
        "| chattering | chattering estimate C + H (surrogate) | loss (discontinuous) "
        "| loss (surrogate, held-out) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, report in reports.items():
        discontinuous = report["discontinuous"]
        smooth = report["surrogate"]["heldout_evaluation"]
        for label in ("before", "after"):
            row = discontinuous[label]
            surrogate = report[f"heldout_loss_{label}"]
            estimate = smooth[label]["chattering"] + smooth[label]["hidden_chattering"]
            lines.append(
                f"| {LABELS.get(name, name)} | {'default' if label == 'before' else 'tuned'} "
                f"| {_number(row['settling_time_mean'])} / {_number(row['settling_time_max'])} "
                f"| {row['unsettled']} | {_number(row['itae'])} | {_number(row['control_effort'])} "
                f"| {_number(row['chattering'])} | {_number(estimate)} | {_number(row['loss'])} "
                f"| {_number(surrogate)} |"
            )
    lines += ["", "| controller | parameter | default | tuned |", "|---|---|---|---|"]
    for name, report in reports.items():
        for key, value in report["parameters"].items():
            initial = report["initial_parameters"][key]
            lines.append(f"| {LABELS.get(name, name)} | {key} | {initial:.4g} | {value:.4g} |")
    lines += [
        "",
        "| controller | train loss before -> after | held-out loss before -> after "
        "| mean step [s] | first step (compile) [s] |",
        "|---|---|---|---|---|",
    ]
    for name, report in reports.items():
        stats = report["stats"]
        lines.append(
            f"| {LABELS.get(name, name)} | {_number(report['train_loss_before'], 4)} -> "
            f"{_number(report['train_loss_after'], 4)} | "
            f"{_number(report['heldout_loss_before'], 4)} -> "
            f"{_number(report['heldout_loss_after'], 4)} | {_number(stats['mean_step_seconds'])} "
            f"| {_number(stats['first_step_seconds'])} |"
        )
    return "\n".join(lines)


def write_table(page: Path, text: str) -> None:
    """Replace what lies between the markers of ``page`` (append the markers if missing)."""
    content = page.read_text() if page.exists() else ""
    block = f"{BEGIN}\n{text}\n{END}"
    if BEGIN in content and END in content:
        pattern = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
        content = pattern.sub(lambda _: block, content)
    else:
        content = content.rstrip() + "\n\n" + block + "\n"
    page.write_text(content)


def run(config: TuneGainsConfig) -> dict[str, dict]:
    """Tune every controller of ``config`` and write the outputs listed in the module docs."""
    figures = ROOT / config.figures
    figures.mkdir(parents=True, exist_ok=True)
    results = ROOT / config.results
    reports, histories = {}, {}
    for name in config.controllers:
        start = time.perf_counter()
        system = pt.paper_example(name, config.approximator)
        every = max(1, config.tune.steps // 6)

        def progress(step, loss, parameters, name=name, every=every):
            if step % every == 0:
                print(f"  {name} step {step}: loss {loss:.5g}", flush=True)

        result = pt.tune(system, config=config.tune, callback=progress)
        paths = save_tuning(results / name, result)
        shutil.copyfile(paths["params"], figures / f"tuned_{name}_params.json")
        figure = tuning_history_figure(result.history, title=f"tuning {LABELS.get(name, name)}")
        figure.savefig(figures / f"tuning_{name}.png", dpi=120)
        plt.close(figure)
        reports[name] = to_json(result.report())
        histories[name] = result.history
        print(f"{name}: {time.perf_counter() - start:.0f} s", flush=True)

    figure, ax = plt.subplots(figsize=(6.4, 3.8), layout="constrained")
    for name, history in histories.items():
        tuning_loss_plot(history, ax=ax, label=LABELS.get(name, name))
    ax.set_title("training loss (surrogate at each step's epsilon)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    figure.savefig(figures / "tuning_loss_curves.png", dpi=120)
    plt.close(figure)

    summary = {"config": config.to_dict(), "reports": reports}
    (figures / "tune_gains.json").write_text(json.dumps(summary, indent=2) + "\n")
    results.mkdir(parents=True, exist_ok=True)
    (results / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    write_table(ROOT / config.docs_page, table(reports, config))
    return reports


def main() -> None:
    """Command line: the budget can be changed; everything else is the configuration."""
    assert __doc__ is not None
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--batch", type=int, default=None)
    parser.add_argument("--heldout", type=int, default=None)
    args = parser.parse_args()
    config = TuneGainsConfig()
    changes = {
        key: value
        for key, value in (
            ("steps", args.steps),
            ("batch_size", args.batch),
            ("heldout_size", args.heldout),
        )
        if value is not None
    }
    config = dataclasses.replace(config, tune=dataclasses.replace(config.tune, **changes))
    start = time.perf_counter()
    reports = run(config)
    for name, report in reports.items():
        before, after = report["discontinuous"]["before"], report["discontinuous"]["after"]
        print(
            f"{name}: held-out settling {_number(before['settling_time_mean'], 4)} -> "
            f"{_number(after['settling_time_mean'], 4)} s, ITAE {before['itae']:.3g} -> "
            f"{after['itae']:.3g}, loss {before['loss']:.3g} -> {after['loss']:.3g}"
        )
    print(f"total {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
