"""`RolloutOptions`: how a closed loop is rolled out, as one object every workflow takes."""

import math
from collections.abc import Callable
from typing import Any

import diffrax
import equinox as eqx

from .._core._validation import check_instance, check_positive, check_real
from ._integrate import step_count

#: The one default step of the toolkit [s]: the paper's example is integrated with it
#: (docs/defaults.md), and so is every rollout that does not choose another.
DEFAULT_STEP = 1e-4


def _number(name: str) -> Callable[[Any], float]:
    """The converter of a field that holds one real number: checked, then a Python float."""

    def convert(value: Any) -> float:
        check_real(name, value)
        return float(value)

    return convert


def _optional_number(name: str) -> Callable[[Any], float | None]:
    """As `_number`, with ``None`` kept (the field's default applies)."""
    number = _number(name)
    return lambda value: None if value is None else number(value)


class RolloutOptions(eqx.Module):
    """The options of a rollout that a workflow's trajectories share, in the manner of
    diffrax's ``SaveAt``: the horizon ``[t0, t1]``, the fixed step ``dt``, the diffrax
    ``solver`` of each step (explicit Euler by default: the switching term makes the vector
    field discontinuous, see [integrate][ptsmc_jax.integrate]), the band ``tolerance`` of
    ``e`` for the settling time, the band ``sliding_tolerance`` of ``s`` for the reaching
    time (default ``tolerance``), the magnitude ``state_bound`` beyond which a trajectory
    has diverged, and ``requirement_start``, where the window of the predefined-time
    requirement "from then on, ``|e|`` stays below the band" begins (docs: Theory, the
    requirement; default ``t0``, or where a workflow says, e.g. ``T1 + T2``), and
    ``chattering_start``, where the window of the sliding-phase chattering begins (default
    ``requirement_start``; a sweep of a predefined-time controller uses ``T1 + T2``).

    `sweep`, `worst_case`, `evaluate_gains` and `tune` take one (``options=``); `simulate`
    keeps the same names as flat keywords. Every field is static: a rollout compiles once
    per set of options, and new gains or initial states reuse the program.

    Example:
        ```python
        options = pt.RolloutOptions(t1=2.0, dt=1e-3)
        pt.sweep(system, sampler, n=1000, options=options)
        ```
    """

    t0: float = eqx.field(static=True, converter=_number("t0"), default=0.0)
    t1: float = eqx.field(static=True, converter=_number("t1"), default=2.0)
    dt: float = eqx.field(static=True, converter=_number("dt"), default=DEFAULT_STEP)
    solver: diffrax.AbstractSolver = eqx.field(static=True, default_factory=diffrax.Euler)
    tolerance: float = eqx.field(static=True, converter=_number("tolerance"), default=1e-2)
    sliding_tolerance: float | None = eqx.field(
        static=True, default=None, converter=_optional_number("sliding_tolerance")
    )
    state_bound: float = eqx.field(static=True, converter=_number("state_bound"), default=1e8)
    requirement_start: float | None = eqx.field(
        static=True, default=None, converter=_optional_number("requirement_start")
    )
    chattering_start: float | None = eqx.field(
        static=True, default=None, converter=_optional_number("chattering_start")
    )

    def __check_init__(self):
        step_count(self.t0, self.t1, self.dt)
        check_instance("solver", self.solver, diffrax.AbstractSolver, hint="e.g. diffrax.Euler()")
        check_positive("tolerance", self.tolerance)
        if self.sliding_tolerance is not None:
            check_positive("sliding_tolerance", self.sliding_tolerance)
        check_positive("state_bound", self.state_bound)
        if self.requirement_start is not None:
            if not math.isfinite(self.requirement_start):
                raise ValueError(
                    f"requirement_start = {self.requirement_start!r} is not allowed: it must "
                    "be finite"
                )

    @property
    def num_steps(self) -> int:
        """``N = (t1 - t0) / dt``."""
        return step_count(self.t0, self.t1, self.dt)

    def rollout_options(self) -> dict[str, Any]:
        """The keyword arguments of `ClosedLoop.rollout` (and `integrate`) they stand for."""
        return {
            "t0": self.t0,
            "t1": self.t1,
            "dt": self.dt,
            "solver": self.solver,
            "tolerance": self.tolerance,
            "sliding_tolerance": self.sliding_tolerance,
            "state_bound": self.state_bound,
            "requirement_start": self.requirement_start,
            "chattering_start": self.chattering_start,
        }

    def describe(self) -> dict[str, Any]:
        """The options as JSON data (the solver by its class name), for a run's record."""
        described = {**self.rollout_options(), "solver": type(self.solver).__name__}
        if self.chattering_start is None:  # (recorded only when set: older records compare)
            del described["chattering_start"]
        return described
