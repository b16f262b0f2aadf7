"""Figures of closed-loop responses: the paper's figures 1-6 (python-control's plot style).

Every function is ``thing_plot(data, *, ax=None, label=None, **kwargs) -> handle``: it draws
on ``ax`` (a new figure if ``None``), passes ``kwargs`` to matplotlib and raises ``TypeError``
on a keyword matplotlib does not know.
"""

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.lines import Line2D

from .._loop._simulate import Response


def _axes(ax: Axes | None) -> Axes:
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
    return ax


def _plot(ax: Axes, x, y, label, kwargs) -> list[Line2D]:
    try:
        return ax.plot(np.asarray(x), np.asarray(y), label=label, **kwargs)
    except AttributeError as error:  # matplotlib's message for an unknown property
        raise TypeError(f"unknown plot keyword: {error}") from None


def tracking_plot(
    response: Response,
    *,
    ax: Axes | None = None,
    label: str | None = None,
    reference: bool = True,
    **kwargs,
) -> list[Line2D]:
    """Figure 1: the joint angle ``x1`` and, if ``reference``, the desired ``xd``."""
    ax = _axes(ax)
    lines = _plot(ax, response.time, response.states[:, 0], label, kwargs)
    if reference:
        lines += ax.plot(
            np.asarray(response.time), np.asarray(response.reference), "k--", lw=1, label="$x_d$"
        )
    ax.set(xlabel="time [s]", ylabel="$x_1$ [rad]")
    return lines


def error_plot(
    response: Response, *, ax: Axes | None = None, label: str | None = None, **kwargs
) -> list[Line2D]:
    """Figure 2: the tracking error ``e = x1 - xd`` (6)."""
    ax = _axes(ax)
    lines = _plot(ax, response.time, response.tracking_error, label, kwargs)
    ax.set(xlabel="time [s]", ylabel="$e$ [rad]")
    return lines


def sliding_plot(
    response: Response, *, ax: Axes | None = None, label: str | None = None, **kwargs
) -> list[Line2D]:
    """Figure 3: the sliding variable ``s`` ((7) or (50)); ``s = e' + sigma(e)``, in rad/s."""
    ax = _axes(ax)
    lines = _plot(ax, response.time, response.sliding_variable, label, kwargs)
    ax.set(xlabel="time [s]", ylabel="$s$ [rad/s]")
    return lines


def control_plot(
    response: Response, *, ax: Axes | None = None, label: str | None = None, **kwargs
) -> list[Line2D]:
    """The control input ``u`` (24)."""
    ax = _axes(ax)
    lines = _plot(ax, response.time, response.inputs, label, kwargs)
    ax.set(xlabel="time [s]", ylabel="$u$ [N m]")
    return lines


def weights_plot(
    time: Sequence[float] | np.ndarray,
    weights: np.ndarray,
    *,
    ax: Axes | None = None,
    label: str | None = None,
    **kwargs,
) -> list[Line2D]:
    """Figures 5-6: every component of a weight vector over time (``weights``: time x j)."""
    ax = _axes(ax)
    weights = np.asarray(weights)
    lines = _plot(ax, time, weights, None, kwargs)
    if label is not None and lines:
        lines[0].set_label(label)
    ax.set(xlabel="time [s]")
    return lines


#: The default caption of `convergence_time_plot`: what a time measures, and why the time of
#: a tight band on ``s`` can lie beyond the bounds without breaking them.
CONVERGENCE_CAPTION = (
    "Each time: the first sample after the last exit from the band named in the legend.\n"
    "After reaching, s chatters in a residual set around 0 and re-leaves a tight band (e.g. "
    "at the velocity reversals),\nso the time of a tight band on s can lie beyond the "
    "bounds; the wider band shows when s stays near 0."
)


def convergence_time_plot(
    times: Mapping[str, Mapping[str, float]],
    *,
    bounds: Mapping[str, float],
    ax: Axes | None = None,
    caption: str | None = CONVERGENCE_CAPTION,
    **kwargs,
):
    """Figure 4: measured convergence times per controller against the predefined bounds.

    ``times`` maps a controller label to ``{"reaching of s, band 0.01": t, "settling of e,
    band 0.01": t, ...}`` (name the band in the label: the figure shows it in the legend);
    ``bounds`` maps a bound's label (e.g. ``"T2"``, ``"T1 + T2"``) to its value. Times that
    are ``inf`` (not converged within the horizon) are drawn as hatched bars at the top; a
    finite time beyond every bound says "last exit from the band" beside its value.
    ``caption`` (default `CONVERGENCE_CAPTION`; ``None``: none) is written under the axes.
    """
    ax = _axes(ax)
    controllers = list(times)
    quantities = list(next(iter(times.values())))
    width = 0.8 / len(quantities)
    finite = [v for c in controllers for v in times[c].values() if np.isfinite(v)]
    ceiling = max([*finite, *bounds.values()]) * 1.15
    containers = []
    for i, quantity in enumerate(quantities):
        values = np.array([times[c][quantity] for c in controllers], dtype=float)
        positions = np.arange(len(controllers)) + (i - (len(quantities) - 1) / 2) * width
        drawn = np.where(np.isfinite(values), values, ceiling)
        try:
            bars = ax.bar(positions, drawn, width, label=quantity, **kwargs)
        except AttributeError as error:
            raise TypeError(f"unknown bar keyword: {error}") from None
        for bar, value in zip(bars, values, strict=True):
            text = f"{value:.3f} s" if np.isfinite(value) else "not within horizon"
            if np.isfinite(value) and bounds and value > max(bounds.values()):
                text += "\nlast exit\nfrom the band"
            if not np.isfinite(value):
                bar.set_hatch("//")
            ax.annotate(
                text,
                (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                ha="center",
                va="bottom",
                fontsize=8,
                bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 0.5},
            )
        containers.append(bars)
    for j, (name, value) in enumerate(bounds.items()):
        ax.axhline(
            value,
            color="k",
            ls=["--", ":", "-."][j % 3],
            lw=1,
            label=f"predefined bound {name} = {value:g} s",
        )
    ax.set_xticks(np.arange(len(controllers)), controllers)
    # Headroom above the tallest bar's note for a legend in an upper corner.
    ax.set(ylabel="time [s]", ylim=(0, ceiling * 1.55))
    if caption:
        ax.set_xlabel(caption, fontsize=7, loc="left", labelpad=8)
    return containers
