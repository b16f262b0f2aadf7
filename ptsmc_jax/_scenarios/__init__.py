"""Scenarios: initial-state samplers, leaf paths and parameter samplers."""

from ._samplers import make_sampler as make_sampler, uniform_samples as uniform_samples
from ._scenario import check_leaf_name as check_leaf_name, initial_columns as initial_columns
