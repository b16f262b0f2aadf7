"""Figures of a tuning run: the loss curve and the parameters against the optimiser step.

Same conventions as the response figures: ``thing_plot(data, *, ax=None, label=None,
**kwargs) -> handle``, keywords passed to matplotlib, ``TypeError`` on an unknown keyword.
``history`` is the mapping `ptsmc_jax.tune` returns in ``TuneResult.history`` (or
``read_history`` of a history.csv).
"""

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import ArrayLike

#: Columns of a history that are not parameters.
HISTORY_COLUMNS = ("step", "loss", "gradient_norm", "epsilon", "skipped", "dropped")


def _gradient_free(history: Mapping[str, ArrayLike]) -> bool:
    """A CMA-ES or Nelder-Mead history: its rows have no surrogate (``epsilon`` all NaN)."""
    epsilon = np.asarray(history.get("epsilon", [0.0]), dtype=float)
    return bool(epsilon.size) and bool(np.all(np.isnan(epsilon)))


def _step_label(history: Mapping[str, ArrayLike]) -> str:
    return "generation / iteration" if _gradient_free(history) else "optimiser step"


def _axes(ax: Axes | None) -> Axes:
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 3.8), layout="constrained")
    return ax


def tuning_loss_plot(
    history: Mapping[str, ArrayLike],
    *,
    ax: Axes | None = None,
    label: str | None = None,
    **kwargs,
) -> list[Line2D]:
    """The training loss against the step: the smooth surrogate at each step's ``epsilon``
    (gradient tuning), or the discontinuous loop's best loss so far (CMA-ES, Nelder-Mead)."""
    ax = _axes(ax)
    try:
        lines = ax.semilogy(
            np.asarray(history["step"]), np.asarray(history["loss"]), label=label, **kwargs
        )
    except AttributeError as error:
        raise TypeError(f"unknown plot keyword: {error}") from None
    ylabel = (
        "training loss, discontinuous (best so far)"
        if _gradient_free(history)
        else "training loss (surrogate)"
    )
    ax.set(xlabel=_step_label(history), ylabel=ylabel)
    return lines


def tuning_parameters_plot(
    history: Mapping[str, ArrayLike],
    *,
    ax: Axes | None = None,
    names: Sequence[str] | None = None,
    initial: Mapping[str, float] | None = None,
    **kwargs,
) -> list[Line2D]:
    """Each tuned parameter relative to its initial value (``initial``, e.g.
    ``TuneResult.initial_parameters``; default the history's first row), against the step."""
    ax = _axes(ax)
    names = [n for n in history if n not in HISTORY_COLUMNS] if names is None else list(names)
    step = np.asarray(history["step"])
    lines = []
    for name in names:
        values = np.asarray(history[name], dtype=float)
        start = values[0] if initial is None else float(initial[name])
        try:
            lines += ax.semilogy(step, values / start, label=name, **kwargs)
        except AttributeError as error:
            raise TypeError(f"unknown plot keyword: {error}") from None
    ylabel = "parameter / first row" if initial is None else "parameter / initial value"
    if initial is None and not _gradient_free(history):
        ylabel = "parameter / initial value"  # a gradient history's first row is the start
    ax.set(xlabel=_step_label(history), ylabel=ylabel)
    return lines


def tuning_history_figure(
    history: Mapping[str, ArrayLike],
    *,
    title: str | None = None,
    initial: Mapping[str, float] | None = None,
) -> Figure:
    """A two-panel figure: `tuning_loss_plot` and `tuning_parameters_plot` (relative to
    ``initial`` if given)."""
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained")
    tuning_loss_plot(history, ax=left)
    tuning_parameters_plot(history, ax=right, initial=initial)
    for ax in (left, right):
        ax.grid(alpha=0.3, which="both")
    right.legend(fontsize=7, ncol=2)
    if title is not None:
        figure.suptitle(title)
    return figure
