"""Figures of a worst-case search: convergence (best value against rollouts and wall time, per
method) and the worst trajectory (x1 with xd, e, s, u)."""

from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from .._loop._simulate import Response
from ._response import control_plot, error_plot, sliding_plot, tracking_plot


def convergence_figure(
    histories: Mapping[str, Mapping[str, np.ndarray]],
    *,
    objective: str,
    title: str | None = None,
    threshold: float | None = None,
) -> Figure:
    """Best value so far against rollouts (left) and against wall time (right), one line per
    method (``histories[method]`` has ``evaluations``, ``wall_time_s``, ``best_value``);
    ``threshold`` (0 for the robustness, ``T1 + T2`` for a settling time) is marked."""
    figure, (by_count, by_time) = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    for method, history in histories.items():
        values = np.asarray(history["best_value"], dtype=float)
        shown = np.where(np.isfinite(values), values, np.nan)
        by_count.step(history["evaluations"], shown, where="post", label=method)
        by_time.step(history["wall_time_s"], shown, where="post", label=method)
    for ax, label in ((by_count, "rollouts"), (by_time, "wall time [s]")):
        ax.set_xlabel(label)
        ax.set_ylabel(f"best {objective} so far" + (" [s]" if "time" in objective else ""))
        if threshold is not None:
            ax.axhline(
                threshold, color="k", lw=0.8, ls="--", label=f"falsified beyond {threshold:g}"
            )
        ax.grid(alpha=0.3)
    by_count.legend(fontsize="small")
    figure.suptitle(title or f"worst-case search: {objective}")
    return figure


def worst_trajectory_figure(
    response: Response,
    *,
    title: str | None = None,
    bound: float | None = None,
    band: float | None = None,
) -> Figure:
    """The worst scenario's response: ``x1`` and ``xd``, ``e`` (with the band), ``s`` and
    ``u`` against time, with ``T1 + T2`` marked where given."""
    figure, axes = plt.subplots(4, 1, figsize=(7, 8.5), sharex=True, layout="constrained")
    tracking_plot(response, ax=axes[0])
    error_plot(response, ax=axes[1])
    sliding_plot(response, ax=axes[2])
    control_plot(response, ax=axes[3])
    if band is not None:
        for sign in (1, -1):
            axes[1].axhline(sign * band, color="tab:red", lw=0.8, ls=":")
    if bound is not None:
        for ax in axes:
            ax.axvline(bound, color="k", lw=0.8, ls="--")
        axes[0].text(bound, 1.0, " T1 + T2", transform=axes[0].get_xaxis_transform(), va="top")
    for ax in axes[:-1]:
        ax.set_xlabel("")  # one time axis, at the bottom
    axes[-1].set_xlabel("time [s]")
    figure.suptitle(title or "worst scenario")
    return figure
