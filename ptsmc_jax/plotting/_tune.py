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
    """The training loss (smooth surrogate at each step's ``epsilon``) against the step."""
    ax = _axes(ax)
    try:
        lines = ax.semilogy(
            np.asarray(history["step"]), np.asarray(history["loss"]), label=label, **kwargs
        )
    except AttributeError as error:
        raise TypeError(f"unknown plot keyword: {error}") from None
    ax.set(xlabel="optimiser step", ylabel="training loss (surrogate)")
    return lines


def tuning_parameters_plot(
    history: Mapping[str, ArrayLike],
    *,
    ax: Axes | None = None,
    names: Sequence[str] | None = None,
    **kwargs,
) -> list[Line2D]:
    """Each tuned parameter relative to its initial value, against the step (log axis)."""
    ax = _axes(ax)
    names = [n for n in history if n not in HISTORY_COLUMNS] if names is None else list(names)
    step = np.asarray(history["step"])
    lines = []
    for name in names:
        values = np.asarray(history[name], dtype=float)
        try:
            lines += ax.semilogy(step, values / values[0], label=name, **kwargs)
        except AttributeError as error:
            raise TypeError(f"unknown plot keyword: {error}") from None
    ax.set(xlabel="optimiser step", ylabel="parameter / initial value")
    return lines


def tuning_history_figure(history: Mapping[str, ArrayLike], *, title: str | None = None) -> Figure:
    """A two-panel figure: `tuning_loss_plot` and `tuning_parameters_plot`."""
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained")
    tuning_loss_plot(history, ax=left)
    tuning_parameters_plot(history, ax=right)
    for ax in (left, right):
        ax.grid(alpha=0.3, which="both")
    right.legend(fontsize=7, ncol=2)
    if title is not None:
        figure.suptitle(title)
    return figure
