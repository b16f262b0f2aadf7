"""What `tune` returns and writes: `TuneResult`, history.csv, params.json, report.json."""

import csv
import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .._execute import write_json
from .._loop._closed_loop import ClosedLoop
from .._loop._params import save_parameters
from ._tune_config import TuneConfig


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """What `tune` returns.

    ``system``: the tuned closed loop with its original, discontinuous law and plant.
    ``parameters`` / ``initial_parameters``: the tuned names and their values after/before.
    ``history``: per step ``step``, ``loss`` (training batch, surrogate at that step's
    ``epsilon``), ``gradient_norm`` (of the unconstrained gradient), ``epsilon``, ``skipped``,
    ``dropped`` (training states left out of the gradient) and each tuned parameter, with a
    last row at the final gains. For CMA-ES and Nelder-Mead a row is a generation or an
    iteration: ``loss`` is the best discontinuous batch loss so far and the parameters are
    that candidate's; ``gradient_norm`` and ``epsilon`` are NaN (no gradient, no surrogate).
    ``train_loss_*`` and ``heldout_loss_*``: the surrogate loss (its batch risk, `risk_value`)
    at ``epsilon_end`` before/after.
    ``evaluation``: the discontinuous loop on the held-out states, ``"before"`` and
    ``"after"`` (`TrajectoryEvaluation.summary`); ``surrogate_evaluation`` the same for the
    smooth surrogate at ``epsilon_end`` (its ``chattering + hidden_chattering`` is its
    estimate of the discontinuous loop's ``chattering``). ``stats``: timings, skipped steps,
    the lower bounds kept, the method and risk, the number of training scenarios, the
    scenario sampler and each adversarial round (``adversarial_rounds``: the step, the worst
    value found and the scenarios added).
    """

    system: ClosedLoop
    controller: str
    parameters: dict[str, float]
    initial_parameters: dict[str, float]
    history: dict[str, np.ndarray]
    train_loss_before: float
    train_loss_after: float
    heldout_loss_before: float
    heldout_loss_after: float
    evaluation: dict[str, dict[str, Any]]
    surrogate_evaluation: dict[str, dict[str, Any]]
    stats: dict[str, Any]
    config: TuneConfig

    def report(self) -> dict[str, Any]:
        """The content of report.json."""
        config = self.config
        return {
            "controller": self.controller,
            "tuned_parameters": list(self.parameters),
            "initial_parameters": self.initial_parameters,
            "parameters": self.parameters,
            "train_loss_before": self.train_loss_before,
            "train_loss_after": self.train_loss_after,
            "heldout_loss_before": self.heldout_loss_before,
            "heldout_loss_after": self.heldout_loss_after,
            "surrogate": {
                "loss_at_epsilon": config.epsilon_end,
                "friction_smoothing": config.friction_smoothing,
                "t1": config.t1,
                "dt": config.dt,
                "heldout_evaluation": {
                    "t1": config.evaluation_t1,
                    "dt": config.evaluation_dt,
                    **self.surrogate_evaluation,
                },
            },
            "discontinuous": {
                "t1": config.evaluation_t1,
                "dt": config.evaluation_dt,
                "heldout_loss_before": self.evaluation["before"]["loss"],
                "heldout_loss_after": self.evaluation["after"]["loss"],
                **self.evaluation,
            },
            "stats": self.stats,
            "config": config.to_dict(),
            "x64": bool(jax.config.read("jax_enable_x64")),
        }


def write_history(path: str | Path, history: Mapping[str, np.ndarray]) -> None:
    """Write the tuning history as CSV: one row per step, one column per quantity."""
    keys = list(history)
    with Path(path).open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(keys)
        for row in zip(*(history[key] for key in keys), strict=True):
            writer.writerow(
                [
                    int(v) if key in ("step", "skipped", "dropped") else repr(float(v))
                    for key, v in zip(keys, row, strict=True)
                ]
            )


def read_history(path: str | Path) -> dict[str, np.ndarray]:
    """Read a history.csv written by `write_history`."""
    with Path(path).open(newline="") as file:
        rows = list(csv.DictReader(file))
    if not rows:
        raise ValueError(f"history file {str(path)!r} has no rows")
    return {key: np.asarray([float(row[key]) for row in rows]) for key in rows[0]}


def save_tuning(out_dir: str | Path, result: TuneResult) -> dict[str, Path]:
    """Write ``params.json`` (via `save_parameters`, loadable by ``ptsmc reproduce --params``
    and ``ptsmc sweep --params``), ``history.csv`` and ``report.json`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "params": out / "params.json",
        "history": out / "history.csv",
        "report": out / "report.json",
    }
    save_parameters(
        paths["params"],
        result.system,
        source="ptsmc tune",
        tuned=list(result.parameters),
        heldout_loss_before=result.heldout_loss_before,
        heldout_loss_after=result.heldout_loss_after,
    )
    write_history(paths["history"], result.history)
    write_json(paths["report"], result.report())
    return paths
