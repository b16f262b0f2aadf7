"""Figures (the only part of ptsmc_jax that imports matplotlib)."""

from ._files import save_figure as save_figure
from ._paper import save_paper_figures as save_paper_figures
from ._response import (
    control_plot as control_plot,
    convergence_time_plot as convergence_time_plot,
    error_plot as error_plot,
    sliding_plot as sliding_plot,
    tracking_plot as tracking_plot,
    weights_plot as weights_plot,
)
from ._sweep import (
    DENSITY_THRESHOLD as DENSITY_THRESHOLD,
    save_sweep_figures as save_sweep_figures,
    settling_time_histogram as settling_time_histogram,
    settling_time_plot as settling_time_plot,
    sliding_phase_settling_plot as sliding_phase_settling_plot,
    sweep_title as sweep_title,
)
from ._tune import (
    tuning_history_figure as tuning_history_figure,
    tuning_loss_plot as tuning_loss_plot,
    tuning_parameters_plot as tuning_parameters_plot,
)
from ._worst_case import (
    convergence_figure as convergence_figure,
    worst_trajectory_figure as worst_trajectory_figure,
)
