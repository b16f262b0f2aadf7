"""The closed loop and its integration: the rollout, its online metrics, `simulate`, the
paper's example and the declared parameters.
"""

from ._paper import default_controller as default_controller
from ._params import (
    controller_name as controller_name,
    parameter_constraint as parameter_constraint,
    resolve_parameters as resolve_parameters,
    to_constrained as to_constrained,
    to_unconstrained as to_unconstrained,
)
