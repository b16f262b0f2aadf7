"""Figures (the only part of ptsmc_jax that imports matplotlib)."""

from ._response import (
    control_plot as control_plot,
    convergence_time_plot as convergence_time_plot,
    error_plot as error_plot,
    sliding_plot as sliding_plot,
    tracking_plot as tracking_plot,
    weights_plot as weights_plot,
)
