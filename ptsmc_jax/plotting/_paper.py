"""The paper's figures 1-6, written to files."""

from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from .._loop._simulate import Response
from ._files import save_figure
from ._response import (
    convergence_time_plot,
    error_plot,
    sliding_plot,
    tracking_plot,
    weights_plot,
)


def save_paper_figures(
    responses: Mapping[str, Response],
    times: Mapping[str, Mapping[str, float]],
    *,
    bounds: Mapping[str, float],
    out_dir: str | Path,
    weights: Response | None = None,
) -> list[Path]:
    """Figures 1-6 of the paper as PNG files in ``out_dir``: tracking, tracking error and
    sliding variable of every response (by its label; each figure also zoomed on the first
    second), the measured convergence ``times`` (label -> name -> seconds) against the
    predefined ``bounds`` (Fig. 4), and the ENN's weights of ``weights`` (Figs. 5-6, where
    its approximator has them). Returns the paths written."""
    out = Path(out_dir)
    paths = []

    def save(fig, name):
        paths.append(save_figure(fig, out / name))

    for filename, draw, title in (
        ("fig1_tracking.png", tracking_plot, "Fig. 1: position tracking"),
        ("fig2_tracking_error.png", error_plot, "Fig. 2: tracking error"),
        ("fig3_sliding_variable.png", sliding_plot, "Fig. 3: sliding variable"),
    ):
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
        for ax, zoom in zip(axes, (None, 1.0), strict=True):
            for i, (label, response) in enumerate(responses.items()):
                kwargs = {"reference": i == 0} if draw is tracking_plot else {}
                draw(response, ax=ax, label=label, **kwargs)
            if zoom is not None:
                ax.set_xlim(0, zoom)
                ax.set_title("first second")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.suptitle(title)
        save(fig, filename)

    fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
    convergence_time_plot(times, bounds=dict(bounds), ax=ax)
    ax.set_title("Fig. 4: measured convergence times against the predefined bounds")
    ax.legend(fontsize=7, loc="upper left")
    save(fig, "fig4_convergence_time.png")

    if weights is not None:
        approximator = weights.approximator
        for filename, field, title in (
            ("fig5_ofc_weights.png", "orbitofrontal_weights", "Fig. 5: OFC weights W"),
            ("fig6_amygdala_weights.png", "amygdala_weights", "Fig. 6: amygdala weights V"),
        ):
            values = getattr(approximator, field, None)
            if values is None:
                continue
            fig, ax = plt.subplots(figsize=(6.4, 3.8), layout="constrained")
            weights_plot(np.asarray(weights.time), np.asarray(values), ax=ax, lw=0.8)
            ax.set(title=title + " (PT-NTSMC, every node)", ylabel=field.replace("_", " "))
            ax.grid(alpha=0.3)
            save(fig, filename)
    return paths
