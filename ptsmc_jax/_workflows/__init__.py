"""Workflows: sweep, tuning and the worst-case search."""

from . import _tune_batches, _tuning_loss
from ._risk import parse_risk as parse_risk
from ._sweep import CSV_COLUMNS as CSV_COLUMNS, read_csv as read_csv
from ._tune_batches import (
    sample_initial_states as sample_initial_states,
    sample_scenarios as sample_scenarios,
)
from ._tune_methods import TUNE_SEARCHES as TUNE_SEARCHES
from ._tune_result import read_history as read_history, save_tuning as save_tuning
from ._tuning_loss import checkpoint_block as checkpoint_block
from ._worst_case import SurrogateEvaluation as SurrogateEvaluation

#: Helpers private to their module, under the names the tests use (a rename changes only these).
combine_state_gradients = _tuning_loss._combine_state_gradients
tuning_loss_and_gradient = _tuning_loss._loss_and_gradient
tuning_loss_value = _tuning_loss._loss_value
tuning_scenario_sampler = _tune_batches._as_scenario_sampler
TuningRolloutSpec = _tuning_loss._RolloutSpec
