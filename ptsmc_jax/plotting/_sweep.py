"""Figures of settling-time sweeps: settling time against the initial error, and a histogram.

Same conventions as the response figures: ``thing_plot(data, *, ax=None, label=None,
**kwargs) -> handle``, keywords passed to matplotlib, ``TypeError`` on an unknown keyword.
The definitions of the settling time and of the bound ``T1 + T2`` are on the Theory page of
the documentation (docs/theory.md).
"""

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import Collection
from matplotlib.colors import LinearSegmentedColormap, to_rgb
from matplotlib.container import BarContainer
from matplotlib.lines import Line2D

from .._physics._predefined_time import predefined_time_settling_time
from .._workflows._sweep import SweepResult

#: Above this many drawn states `settling_time_plot` draws a density (hexagonal bins, log
#: colour scale) instead of one marker per state, which would merge into an opaque blob.
DENSITY_THRESHOLD = 5000

#: `settling_time_histogram` draws the bound ``T1 + T2`` as a line only when it lies within
#: this factor of the largest settling time; beyond, it names it in a note.
BOUND_RANGE_FACTOR = 1.5

_NORM_LABEL = "initial error $\\sqrt{e(0)^2 + \\dot e(0)^2}$  ($e$ in rad, $\\dot e$ in rad/s)"


def _axes(ax: Axes | None) -> Axes:
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    return ax


def _unknown_keyword(error: AttributeError) -> TypeError:
    return TypeError(f"unknown plot keyword: {error}")


def _counts(result: SweepResult) -> tuple[int, int, int]:
    """``(states, diverged, not settled within the horizon but not diverged)``."""
    diverged = np.asarray(result.diverged, dtype=bool)
    unsettled = ~np.isfinite(result.settling_time) & ~diverged
    return len(result), int(diverged.sum()), int(unsettled.sum())


def _with_counts(label: str | None, result: SweepResult) -> str | None:
    """``label`` with the number of states not drawn: not settled, diverged."""
    _, diverged, unsettled = _counts(result)
    notes = [f"{unsettled} not settled"] * bool(unsettled) + [f"{diverged} diverged"] * bool(
        diverged
    )
    if label is None or not notes:
        return label
    return f"{label} ({', '.join(notes)})"


def sweep_title(result: SweepResult) -> str:
    """``"N = 100000 states, box sampler, settling band |e| <= 0.01 rad"``, from ``meta``."""
    config = result.meta.get("config") or {}
    sampler = config.get("sampler")
    name = sampler.get("sampler") if isinstance(sampler, dict) else sampler
    parts = [f"N = {len(result)} states"]
    if name:
        parts.append(f"{name} sampler")
    tolerance = config.get("tolerance")
    if tolerance is not None:
        parts.append(f"settling band $|e| \\leq$ {tolerance:g} rad")
    return ", ".join(parts)


def _all_diverged_note(ax: Axes, result: SweepResult) -> bool:
    """Write "all N diverged" in the middle of ``ax`` if so; ``True`` if it did."""
    states, diverged, _ = _counts(result)
    if states == 0 or diverged < states:
        return False
    ax.text(
        0.5,
        0.5,
        f"all {states} states diverged:\nno settling time to show",
        transform=ax.transAxes,
        ha="center",
        va="center",
        fontsize="large",
        color="C3",
    )
    return True


def _density_colormap(color) -> LinearSegmentedColormap | str:
    if color is None:
        return "viridis"
    rgb = np.asarray(to_rgb(color))
    return LinearSegmentedColormap.from_list("density", [0.85 + 0.15 * rgb, rgb])


def settling_time_plot(
    result: SweepResult,
    *,
    ax: Axes | None = None,
    label: str | None = None,
    bound: bool = True,
    density: bool | None = None,
    **kwargs,
) -> Collection:
    """Settling time of ``e`` against the size of the initial error, log-log axes.

    States that did not settle within the horizon, and diverged states, are not drawn; their
    numbers are appended to ``label`` ("3 not settled, 2 diverged"), and a sweep in which
    every state diverged says so in the axes. States inside the band from the start (settling
    time 0) cannot be drawn on log axes and are left out too. With ``bound``, the predefined
    bound ``T1 + T2`` of a PT-NTSMC sweep is drawn as a dashed line. ``density`` draws
    hexagonal bins coloured by the number of states (log scale) with a colour bar instead of
    one marker per state; ``None`` (the default) does so above `DENSITY_THRESHOLD` states.
    Returns the scatter's `PathCollection` or the hexbin's `PolyCollection`. The definitions
    are on the Theory page (docs/theory.md).
    """
    ax = _axes(ax)
    norm = result.initial_error_norm
    time = result.settling_time
    drawn = np.isfinite(time) & (time > 0) & (norm > 0)
    label = _with_counts(label, result)
    x, y = norm[drawn], time[drawn]
    if density is None:
        density = len(x) > DENSITY_THRESHOLD
    if density and len(x):
        color = kwargs.pop("color", None)
        options = {"gridsize": 60, "bins": "log", "mincnt": 1, "linewidths": 0}
        options |= {"cmap": _density_colormap(color)} | kwargs
        try:
            handle = ax.hexbin(x, y, xscale="log", yscale="log", label=label, **options)
        except AttributeError as error:
            raise _unknown_keyword(error) from None
        colorbar = ax.figure.colorbar(handle, ax=ax, pad=0.01)
        colorbar.set_label("states per bin")
    else:
        options = {"s": 6, "alpha": 0.6, "linewidths": 0} | kwargs
        try:
            handle = ax.scatter(x, y, label=label, **options)
        except AttributeError as error:
            raise _unknown_keyword(error) from None
    ax.set(xscale="log", yscale="log", xlabel=_NORM_LABEL, ylabel="settling time of $e$ [s]")
    _all_diverged_note(ax, result)
    if bound and result.predefined_bound is not None:
        value = result.predefined_bound
        ax.axhline(value, color="k", ls="--", lw=1, label=f"$T_1 + T_2$ = {value:g} s")
    return handle


def settling_time_histogram(
    result: SweepResult,
    *,
    ax: Axes | None = None,
    label: str | None = None,
    bins: int = 50,
    bound: bool = True,
    **kwargs,
) -> list:
    """Histogram of the finite settling times of a sweep.

    The time axis fits the data. With ``bound``, the predefined bound ``T1 + T2`` is drawn as
    a line when it lies within `BOUND_RANGE_FACTOR` times the largest settling time, and
    otherwise named under the axis ("T1 + T2 = 1.5 s lies off the axis, at 5.2x the largest
    settling time"), so the bars are not squeezed into a corner. ``label`` gets the numbers
    not drawn, as in `settling_time_plot`; a sweep in which every state diverged says so in
    the axes.
    """
    ax = _axes(ax)
    finite = result.settling_time[np.isfinite(result.settling_time)]
    options = {"histtype": "stepfilled", "alpha": 0.6} | kwargs
    try:
        _, _, handle = ax.hist(finite, bins=bins, label=_with_counts(label, result), **options)
    except AttributeError as error:
        raise _unknown_keyword(error) from None
    ax.set(xlabel="settling time of $e$ [s]", ylabel="states")
    if not len(finite):
        ax.set_ylim(0, 1)
    _all_diverged_note(ax, result)
    largest = float(finite.max()) if len(finite) else 0.0
    value = result.predefined_bound if bound else None
    if value is not None and largest > 0 and value > BOUND_RANGE_FACTOR * largest:
        ax.set_xlim(0, largest * 1.05)
        ax.set_xlabel(
            "settling time of $e$ [s]\n"
            f"($T_1 + T_2$ = {value:g} s lies off the axis, at {value / largest:.3g}x the "
            f"largest settling time {largest:.3g} s)"
        )
    elif value is not None:
        ax.axvline(value, color="k", ls="--", lw=1, label=f"$T_1 + T_2$ = {value:g} s")
    return list(handle) if isinstance(handle, list | BarContainer) else [handle]


def sliding_phase_settling_plot(
    initial_error,
    *,
    T: float,
    eta: float,
    alpha: float = 1.0,
    beta: float = 1.0,
    ax: Axes | None = None,
    label: str | None = "sliding phase, closed form (Lemma 1)",
    **kwargs,
) -> list[Line2D]:
    """The closed form ``t*(e0) = (2T/pi) arctan(sqrt(beta/alpha) (e0^2/2)^(eta/2))``.

    The time ``e' = -phi(e; T1, eta1)`` (on ``s = 0``, (44)) takes to bring ``e`` from
    ``e0`` to 0 (Lemma 1; derived on the Theory page, docs/theory.md), plotted against
    ``|e0|``.
    """
    ax = _axes(ax)
    initial_error = np.asarray(initial_error, dtype=float)
    time = np.asarray(
        predefined_time_settling_time(initial_error, T=T, eta=eta, alpha=alpha, beta=beta)
    )
    options = {"color": "k", "lw": 1.5} | kwargs
    try:
        lines = ax.plot(np.abs(initial_error), time, label=label, **options)
    except AttributeError as error:
        raise _unknown_keyword(error) from None
    ax.set(xscale="log", yscale="log")
    return lines


def save_sweep_figures(
    result: SweepResult, out: str | Path, *, label: str | None = None
) -> tuple[Path, Path]:
    """Write ``settling_time.png`` and ``settling_histogram.png`` of ``result`` to ``out``,
    titled with `sweep_title` (N, sampler, band)."""
    out = Path(out)
    paths = (out / "settling_time.png", out / "settling_histogram.png")
    for path, plot in zip(paths, (settling_time_plot, settling_time_histogram), strict=True):
        figure, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
        plot(result, ax=ax, label=label)
        ax.set_title(sweep_title(result), fontsize="small")
        if ax.get_legend_handles_labels()[1]:
            # Upper left, above the data: the settling time grows with the initial error, and
            # the settling times lean right in the histogram.
            low, high = ax.get_ylim()
            ax.set_ylim(low, high * 4 if ax.get_yscale() == "log" else high * 1.15)
            ax.legend(loc="upper left", fontsize="small")
        figure.savefig(path, dpi=150)
        plt.close(figure)
    return paths
