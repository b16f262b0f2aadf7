"""Workflows: sweep, tuning and the worst-case search."""

from . import _tune
from ._risk import parse_risk as parse_risk
from ._sweep import CSV_COLUMNS as CSV_COLUMNS, read_csv as read_csv
from ._tune import (
    TUNE_STATE_FILE as TUNE_STATE_FILE,
    checkpoint_block as checkpoint_block,
    read_history as read_history,
    sample_initial_states as sample_initial_states,
    sample_scenarios as sample_scenarios,
    save_tuning as save_tuning,
)
from ._worst_case import SurrogateEvaluation as SurrogateEvaluation

#: Helpers private to their module, under the names the tests use (a rename changes only these).
combine_state_gradients = _tune._combine_state_gradients
tuning_loss_and_gradient = _tune._loss_and_gradient
tuning_loss_value = _tune._loss_value
tuning_scenario_sampler = _tune._as_scenario_sampler
TuningRolloutSpec = _tune._RolloutSpec
