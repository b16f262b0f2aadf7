"""Figures of settling-time sweeps: settling time against the initial error, and a histogram.

Same conventions as the response figures: ``thing_plot(data, *, ax=None, label=None,
**kwargs) -> handle``, keywords passed to matplotlib, ``TypeError`` on an unknown keyword.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # figures are written to files; no display is assumed

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import PathCollection
from matplotlib.container import BarContainer
from matplotlib.lines import Line2D

from .._predefined_time import predefined_time_settling_time
from .._sweep import SweepResult


def _axes(ax: Axes | None) -> Axes:
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    return ax


def _unknown_keyword(error: AttributeError) -> TypeError:
    return TypeError(f"unknown plot keyword: {error}")


def _bound_line(ax: Axes, bound: float | None) -> None:
    if bound is not None:
        ax.axhline(bound, color="k", ls="--", lw=1, label=f"$T_1 + T_2$ = {bound:g} s")


def settling_time_plot(
    result: SweepResult,
    *,
    ax: Axes | None = None,
    label: str | None = None,
    bound: bool = True,
    **kwargs,
) -> PathCollection:
    """Settling time of ``e`` (SPEC section 7) against ``|(e(0), e'(0))|``, log-log axes.

    States that did not settle within the horizon (or diverged) are not drawn; their number is
    appended to ``label``. States inside the band from the start (settling time 0) cannot be
    drawn on log axes and are left out too. With ``bound``, the predefined bound ``T1 + T2``
    (SPEC section 4) of a PT-NTSMC sweep is drawn as a dashed line.
    """
    ax = _axes(ax)
    norm = result.initial_error_norm
    settled = np.isfinite(result.settling_time) & (result.settling_time > 0) & (norm > 0)
    missing = int(np.sum(~np.isfinite(result.settling_time)))
    if label is not None and missing:
        label = f"{label} ({missing} not settled)"
    options = {"s": 6, "alpha": 0.6, "linewidths": 0} | kwargs
    try:
        handle = ax.scatter(norm[settled], result.settling_time[settled], label=label, **options)
    except AttributeError as error:
        raise _unknown_keyword(error) from None
    ax.set(xscale="log", yscale="log", xlabel="$|(e(0), \\dot e(0))|$", ylabel="settling time [s]")
    if bound:
        _bound_line(ax, result.predefined_bound)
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
    """Histogram of the finite settling times of a sweep, with ``T1 + T2`` if ``bound``."""
    ax = _axes(ax)
    finite = result.settling_time[np.isfinite(result.settling_time)]
    options = {"histtype": "stepfilled", "alpha": 0.6} | kwargs
    try:
        _, _, handle = ax.hist(finite, bins=bins, label=label, **options)
    except AttributeError as error:
        raise _unknown_keyword(error) from None
    ax.set(xlabel="settling time [s]", ylabel="states")
    if bound and result.predefined_bound is not None:
        ax.axvline(result.predefined_bound, color="k", ls="--", lw=1, label="$T_1 + T_2$")
    return list(handle) if isinstance(handle, list | BarContainer) else [handle]


def sliding_phase_settling_plot(
    initial_error,
    *,
    T: float,
    eta: float,
    alpha: float = 1.0,
    beta: float = 1.0,
    ax: Axes | None = None,
    label: str | None = "sliding phase, closed form (SPEC 2)",
    **kwargs,
) -> list[Line2D]:
    """The closed form ``t*(e0) = (2T/pi) arctan(sqrt(beta/alpha) (e0^2/2)^(eta/2))``.

    The time ``e' = -phi(e; T1, eta1)`` (on ``s = 0``, (44)) takes to bring ``e`` from
    ``e0`` to 0 (Lemma 1, SPEC section 2), plotted against ``|e0|``.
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
    """Write ``settling_time.png`` and ``settling_histogram.png`` of ``result`` to ``out``."""
    out = Path(out)
    paths = (out / "settling_time.png", out / "settling_histogram.png")
    for path, plot in zip(paths, (settling_time_plot, settling_time_histogram), strict=True):
        figure, ax = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
        plot(result, ax=ax, label=label)
        ax.legend(loc="best", fontsize="small")
        figure.savefig(path, dpi=150)
        plt.close(figure)
    return paths
