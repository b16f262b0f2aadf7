"""What `tune` does, as data: the loss (`TuningLoss`), the run (`TuneConfig`) and its
adversarial rounds (`AdversarialConfig`), saved into report.json."""

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, ArrayLike

from .._core._names import TUNE_METHODS as _TUNE_METHODS
from .._core._validation import (
    check_integer,
    check_interval,
    check_nonnegative,
    check_positive,
    check_real,
)
from .._loop._integrate import step_count
from .._loop._options import RolloutOptions
from .._scenarios._samplers import BoxSampler
from .._scenarios._scenario import SINGLE_JOINT_STATE
from .._search import METHODS
from ._risk import parse_risk
from ._worst_case import OBJECTIVES


class LossTerms(NamedTuple):
    """The per-trajectory terms of the tuning loss (docs/tuning.md).

    ``hidden_chattering`` is the chattering the hard ``sign(s)`` would add where the loop's
    switching function is smooth (`AbstractController.hidden_chattering_rate`): zero for the
    discontinuous loop, the surrogate's estimate of what it does not show otherwise.
    """

    itae: Array
    effort: Array
    chattering: Array
    late_settling: Array
    hidden_chattering: Array
    peak_control: Array | None = None


def budget_penalty(value: ArrayLike, budget: float) -> Array:
    """The penalty of a budget ``value <= budget``: ``max(value / budget - 1, 0)^2``, zero
    inside the budget, continuously differentiable, and growing with the relative excess."""
    excess = jnp.asarray(value) / budget - 1.0
    return jnp.square(jnp.maximum(excess, 0.0))


@dataclasses.dataclass(frozen=True)
class TuningLoss:
    """The tuning loss: a batch mean over initial states ``x0_b`` of

        J_b = w_itae ITAE_b + w_effort E_b + w_chattering (C_b + H_b) + w_settling P_b

    with ``ITAE = int t |e| dt``, ``E = int u^2 dt``, ``C = sum_k |u_k - u_(k-1)|`` (the
    metrics of the Theory page), ``H = int 2 k q(s) / (|g| dt) dt`` the chattering the hard
    ``sign(s)`` would add where the switching function is smooth (zero for the discontinuous
    loop; ``k`` the switching gain, ``q`` `AbstractSwitching.hard_flip_fraction`;
    ``hidden_chattering = False`` leaves it out) and the smooth late-settling penalty

        P = (1/tol) int_{t > target_time} tau softplus((|e| - tol) / tau) dt,  tau = tol/sharpness

    which is about the time ``|e|`` spends outside the band ``tol`` after ``target_time``,
    weighted by how far outside (zero once ``e`` settles before ``target_time``). The
    settling time itself is piecewise constant in the gains, so it has no useful gradient;
    ``P`` does. Defaults: weights that make each term count at the paper's gains (measured in
    docs/tuning.md); ``target_time = 0.2`` s, the settling the paper reports for PT-NTSMC.

    Budgets are constraints, not weights: ``peak_control_budget`` caps each trajectory's
    ``max_k |u_k|`` and ``chattering_budget`` its chattering ``C_b (+ H_b)``, the same
    quantity the ``chattering`` weight multiplies; each adds
    ``budget_weight * max(value / budget - 1, 0)^2`` (`budget_penalty`) to ``J_b``, zero
    inside the budget. ``None`` (the default): no budget, and the loss, its rollout and its
    record (`TuneConfig.to_dict`) are those of a loss without these fields.
    """

    itae: float = 1.0
    effort: float = 1e-5
    chattering: float = 1e-7
    settling: float = 0.1
    target_time: float = 0.2
    tolerance: float = 1e-2
    sharpness: float = 10.0
    hidden_chattering: bool = True
    peak_control_budget: float | None = None
    chattering_budget: float | None = None
    budget_weight: float = 1e3

    def __post_init__(self):
        for name in ("itae", "effort", "chattering", "settling", "target_time"):
            check_real(name, getattr(self, name))
            check_nonnegative(name, getattr(self, name))
        for name in ("tolerance", "sharpness"):
            check_real(name, getattr(self, name))
        if not isinstance(self.hidden_chattering, bool):
            raise ValueError(
                f"hidden_chattering = {self.hidden_chattering!r} is not allowed: it must be "
                "true or false"
            )
        check_positive("tolerance", self.tolerance)
        check_positive("sharpness", self.sharpness)
        for name in ("peak_control_budget", "chattering_budget"):
            if getattr(self, name) is not None:
                check_real(name, getattr(self, name))
                check_positive(name, getattr(self, name))
        check_real("budget_weight", self.budget_weight)
        check_positive("budget_weight", self.budget_weight)

    def to_dict(self) -> dict[str, Any]:
        """The loss as JSON-friendly data: the budget fields only where they differ from
        their defaults (so a loss without budgets records what it always did)."""
        data = dataclasses.asdict(self)
        for name in _BUDGET_FIELDS:
            if data[name] == _BUDGET_DEFAULTS[name]:
                del data[name]
        return data

    def late_settling_rate(self, t: ArrayLike, e: ArrayLike) -> Array:
        """The integrand of ``P`` at time ``t`` for the tracking error ``e``."""
        tau = self.tolerance / self.sharpness
        excess = jnp.abs(jnp.asarray(e)) - self.tolerance
        rate = tau * jax.nn.softplus(excess / tau) / self.tolerance
        return jnp.where(jnp.asarray(t) > self.target_time, rate, jnp.zeros_like(rate))

    def combine(self, terms: LossTerms) -> Array:
        """``J_b`` from the per-trajectory terms."""
        chattering = terms.chattering
        if self.hidden_chattering:
            chattering = chattering + terms.hidden_chattering
        loss = (
            self.itae * terms.itae
            + self.effort * terms.effort
            + self.chattering * chattering
            + self.settling * terms.late_settling
        )
        if not self.has_budgets:  # the default: the arithmetic of a loss without budgets
            return loss
        return loss + self.budget_weight * self.budget_penalties(terms)

    def budget_penalties(self, terms: LossTerms) -> Array:
        """The sum of the budgets' `budget_penalty` terms (without ``budget_weight``)."""
        chattering = terms.chattering
        if self.hidden_chattering:
            chattering = chattering + terms.hidden_chattering
        penalty = jnp.zeros_like(chattering)
        if self.peak_control_budget is not None:
            if terms.peak_control is None:
                raise ValueError(
                    "peak_control_budget needs the terms' peak_control: roll the loss out with "
                    "this TuningLoss (evaluate_gains, tune), which records it"
                )
            penalty = penalty + budget_penalty(terms.peak_control, self.peak_control_budget)
        if self.chattering_budget is not None:
            penalty = penalty + budget_penalty(chattering, self.chattering_budget)
        return penalty

    @property
    def has_budgets(self) -> bool:
        """Whether a budget is set (``peak_control_budget`` or ``chattering_budget``)."""
        return self.peak_control_budget is not None or self.chattering_budget is not None


#: The budget fields of `TuningLoss` and their defaults (left out of its record when unset).
_BUDGET_FIELDS = ("peak_control_budget", "chattering_budget", "budget_weight")
_BUDGET_DEFAULTS = {
    f.name: f.default for f in dataclasses.fields(TuningLoss) if f.name in _BUDGET_FIELDS
}


def check_box_size(name: str, corner: Sequence[float], state_names: Sequence[str]) -> None:
    """Raise unless a box corner has one value per component of the plant's state."""
    if len(corner) != len(state_names):
        raise ValueError(
            f"{name} has {len(corner)} values per corner, but the plant's state "
            f"{tuple(state_names)} has {len(state_names)} components"
        )


OPTIMIZERS: dict[str, Callable[[float], optax.GradientTransformation]] = {
    "adam": optax.adam,
    "sgd": optax.sgd,
    "rmsprop": optax.rmsprop,
    "adabelief": optax.adabelief,
}
GRADIENTS = ("reverse", "forward")
#: The box of initial plant states ``(x1, x2)`` sampled by default: ``[-1, 1] x [-1, 1]``,
#: inside the box the default ENN covers (`ENN_BOX`) and around the reference's range.
DEFAULT_BOX = ((-1.0, -1.0), (1.0, 1.0))


#: The tuners of `TuneConfig.method`: gradient descent through the smooth surrogate, and two
#: gradient-free searches on the discontinuous loop (evosax's CMA-ES, scipy's Nelder-Mead).
TUNE_METHODS = _TUNE_METHODS


@dataclasses.dataclass(frozen=True)
class AdversarialConfig:
    """Adversarial tuning (`TuneConfig.adversarial`): before gradient step ``0``, ``every``,
    ``2 every``, ... a worst-case search (`worst_case`, ``method`` with ``budget`` rollouts of
    the discontinuous loop, ``batch_size`` candidates per batch, maximising ``objective``)
    over the scenario space of the run looks for the scenarios that break the current gains,
    and the ``add`` worst distinct ones found are added to the training batch for the rest of
    the run. Search ``k`` has seed ``TuneConfig.seed + k``; its horizon and step are the
    evaluation's (``evaluation_t1``, ``evaluation_dt``), its band the loss's ``tolerance``.
    """

    every: int = 10
    method: str = "cmaes"
    budget: int = 128
    batch_size: int = 16
    add: int = 2
    objective: str = "settling_time"

    def __post_init__(self):
        check_integer("adversarial every", self.every, lower=1)
        check_integer("adversarial budget", self.budget, lower=1)
        check_integer("adversarial batch_size", self.batch_size, lower=1)
        check_integer("adversarial add", self.add, lower=1)
        if self.method not in METHODS:
            raise ValueError(
                f"adversarial method = {self.method!r} is not allowed: use one of "
                f"{', '.join(METHODS)}"
            )
        if self.objective not in OBJECTIVES:
            raise ValueError(
                f"adversarial objective = {self.objective!r} is not allowed: use one of "
                f"{', '.join(OBJECTIVES)}"
            )
        if self.add > 6:
            raise ValueError(
                f"adversarial add = {self.add!r} is not allowed: a search reports at most 6 "
                "distinct worst scenarios"
            )


#: The fields of `TuneConfig` that hold one real number.
_REAL_FIELDS = (
    "t1",
    "dt",
    "learning_rate",
    "epsilon_start",
    "epsilon_end",
    "anneal_fraction",
    "friction_smoothing",
    "evaluation_t1",
    "evaluation_dt",
)


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything `tune` does, as data (saved into report.json).

    Tuning: ``steps`` optimiser steps of ``optimizer`` (an optax alias by name) with
    ``learning_rate`` on a training batch of ``batch_size`` initial states; ``heldout_size``
    further states are drawn from an independent key and never enter a gradient. States are
    uniform in ``initial_box = ((x1_lo, x2_lo), (x1_hi, x2_hi))``, from ``seed``. Each step
    rolls the smooth surrogate out over ``[0, t1]`` with step ``dt``; ``epsilon`` of
    ``tanh(s / epsilon)`` decays geometrically from ``epsilon_start`` to ``epsilon_end`` over
    the first ``anneal_fraction`` of the steps and stays there (the rest of the budget then
    minimises one fixed objective, the one ``*_loss_*`` of the result report).
    ``gradient``: ``"reverse"`` (two-level checkpointed reverse mode, block length
    ``checkpoint_every`` or about ``sqrt(t1/dt)``) or ``"forward"`` (one jvp per parameter).
    A training state whose gradient norm exceeds ``spike_factor`` times the batch median is
    left out of that step's gradient (``None``: never; history column ``dropped``); a step
    with a non-finite loss (a diverged rollout) is skipped.
    ``chunk_size``: the training gradient is computed ``chunk_size`` states at a time, one
    compiled program per chunk shape (``None``: the whole batch at once, or an equal share
    per worker of `tune`). XLA vectorises a batch by its shape, so the last bits of a state's
    result depend on the chunk it is computed in; fixing ``chunk_size`` makes a run give the
    same result for any number of workers.
    ``lower_bounds``: gains kept above a bound by their reparametrisation
    (`resolve_lower_bounds`; default: the switching gain above the plant's disturbance
    bound, ``{}``: none).
    Evaluation: the true discontinuous loop over ``[0, evaluation_t1]`` with
    ``evaluation_dt``, on the held-out states, before and after.
    ``risk``: the batch loss minimised, ``"mean"`` or ``"cvar:ALPHA"``, the mean of the worst
    ``ALPHA`` fraction of the batch (`cvar_weights`; ``ALPHA`` in ``(0, 1]``).
    ``method``: ``"gradient"`` (the above), ``"cmaes"`` (``steps`` generations of
    ``population_size``, initial width ``sigma`` in the unconstrained parameters) or
    ``"nelder-mead"`` (at most ``steps`` iterations from the simplex ``u0``,
    ``u0 + sigma e_i``), both on the discontinuous loop (`tune`).
    ``adversarial``: an `AdversarialConfig` (gradient method only), or ``None``.
    """

    parameters: tuple[str, ...] | None = None
    lower_bounds: Mapping[str, float] | None = None
    steps: int = 100
    batch_size: int = 8
    heldout_size: int = 32
    seed: int = 0
    initial_box: tuple[tuple[float, float], tuple[float, float]] = DEFAULT_BOX
    t1: float = 1.0
    dt: float = 1e-4
    optimizer: str = "adam"
    learning_rate: float = 0.05
    epsilon_start: float = 0.1
    epsilon_end: float = 0.03
    anneal_fraction: float = 0.5
    friction_smoothing: float = 2.5e-3
    gradient: str = "reverse"
    spike_factor: float | None = 100.0
    checkpoint_every: int | None = None
    chunk_size: int | None = None
    evaluation_t1: float = 2.0
    evaluation_dt: float = 1e-4
    loss: TuningLoss = dataclasses.field(default_factory=TuningLoss)
    risk: str = "mean"
    method: str = "gradient"
    population_size: int = 16
    sigma: float = 0.5
    adversarial: "AdversarialConfig | None" = None

    def __post_init__(self):
        check_integer("steps", self.steps, lower=0)
        check_integer("batch_size", self.batch_size, lower=1)
        check_integer("heldout_size", self.heldout_size, lower=1)
        check_integer("seed", self.seed, lower=0)
        for name in _REAL_FIELDS:
            check_real(name, getattr(self, name))
        if self.spike_factor is not None:
            check_real("spike_factor", self.spike_factor)
        if self.parameters is not None:
            if isinstance(self.parameters, str) or not all(
                isinstance(name, str) for name in self.parameters
            ):
                raise ValueError(
                    f"parameters = {self.parameters!r} is not allowed: it must be a list of "
                    'parameter names, e.g. ["K", "eta1"]'
                )
            object.__setattr__(self, "parameters", tuple(self.parameters))
        if self.lower_bounds is not None:
            if not isinstance(self.lower_bounds, Mapping):
                raise ValueError(
                    f"lower_bounds = {self.lower_bounds!r} is not allowed: it must map "
                    "parameter names to numbers"
                )
            bounds = {}
            for name, bound in self.lower_bounds.items():
                # finite and >= 0; resolve_lower_bounds checks the gain takes a lower bound
                check_real(f"lower bound of {name}", bound)
                check_nonnegative(f"lower bound of {name}", bound)
                bounds[str(name)] = float(bound)
            object.__setattr__(self, "lower_bounds", bounds)
        box_error = ValueError(
            f"initial_box = {self.initial_box!r} is not allowed: it must be "
            "((x1_lo, x2_lo, ...), (x1_hi, x2_hi, ...)), one finite lo < hi per state component"
        )
        try:
            lower, upper = (np.asarray(corner, float) for corner in self.initial_box)
        except (TypeError, ValueError):
            raise box_error from None
        if (
            lower.ndim != 1
            or lower.shape != upper.shape
            or lower.size < 1
            or not np.all(np.isfinite(lower) & np.isfinite(upper) & (lower < upper))
        ):
            raise box_error
        object.__setattr__(
            self, "initial_box", (tuple(map(float, lower)), tuple(map(float, upper)))
        )
        steps = step_count(0.0, self.t1, self.dt)
        evaluation = ("t0", "evaluation_t1", "evaluation_dt")
        step_count(0.0, self.evaluation_t1, self.evaluation_dt, names=evaluation)
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(
                f"optimizer = {self.optimizer!r} is not allowed: use one of {sorted(OPTIMIZERS)}"
            )
        check_positive("learning_rate", self.learning_rate)
        if self.spike_factor is not None:
            check_interval("spike_factor", self.spike_factor, lower=1.0, lower_open=False)
        check_positive("epsilon_start", self.epsilon_start)
        check_interval(
            "epsilon_end", self.epsilon_end, lower=0.0, upper=self.epsilon_start, upper_open=False
        )
        check_interval(
            "anneal_fraction", self.anneal_fraction, lower=0.0, upper=1.0, upper_open=False
        )
        check_positive("friction_smoothing", self.friction_smoothing)
        if self.gradient not in GRADIENTS:
            raise ValueError(f"gradient = {self.gradient!r} is not allowed: use one of {GRADIENTS}")
        if self.checkpoint_every is not None:
            check_integer("checkpoint_every", self.checkpoint_every, lower=1)
            if steps % self.checkpoint_every:
                raise ValueError(
                    f"checkpoint_every = {self.checkpoint_every!r} is not allowed: it must "
                    f"divide the number of steps {steps}"
                )
        if self.chunk_size is not None:
            check_integer("chunk_size", self.chunk_size, lower=1)
            if self.chunk_size > self.batch_size:
                raise ValueError(
                    f"chunk_size = {self.chunk_size!r} is not allowed: it must be at most the "
                    f"batch size, batch_size = {self.batch_size}"
                )
        if isinstance(self.loss, Mapping):
            object.__setattr__(self, "loss", TuningLoss(**self.loss))
        if not isinstance(self.loss, TuningLoss):
            raise ValueError(
                f"loss = {self.loss!r} is not allowed: it must be a TuningLoss or a mapping of "
                "its fields"
            )
        parse_risk(self.risk)
        if self.method not in TUNE_METHODS:
            raise ValueError(
                f"method = {self.method!r} is not allowed: use one of {', '.join(TUNE_METHODS)}"
            )
        check_integer("population_size", self.population_size, lower=2)
        check_real("sigma", self.sigma)
        check_positive("sigma", self.sigma)
        if isinstance(self.adversarial, Mapping):
            object.__setattr__(self, "adversarial", AdversarialConfig(**self.adversarial))
        if self.adversarial is not None:
            if not isinstance(self.adversarial, AdversarialConfig):
                raise ValueError(
                    f"adversarial = {self.adversarial!r} is not allowed: it must be an "
                    "AdversarialConfig, a mapping of its fields, or None"
                )
            if self.method != "gradient":
                raise ValueError(
                    f"adversarial tuning is not allowed with method = {self.method!r}: it "
                    "alternates gradient steps with worst-case searches (method='gradient')"
                )

    def training_options(self) -> RolloutOptions:
        """The rollout of every training step: ``[0, t1]`` with step ``dt``, the loss's band."""
        return RolloutOptions(t1=self.t1, dt=self.dt, tolerance=self.loss.tolerance)

    def evaluation_options(self) -> RolloutOptions:
        """The rollout of the evaluations before and after tuning (and of the adversary's
        search): ``[0, evaluation_t1]`` with step ``evaluation_dt``, the loss's band."""
        return RolloutOptions(
            t1=self.evaluation_t1, dt=self.evaluation_dt, tolerance=self.loss.tolerance
        )

    def to_dict(self) -> dict[str, Any]:
        """The configuration as JSON-friendly data (`from_dict` inverts it)."""
        data = dataclasses.asdict(self)
        data["loss"] = self.loss.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TuneConfig":
        """Rebuild a configuration from `to_dict` output; unknown keys raise ``ValueError``."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - fields)
        if unknown:
            raise ValueError(f"unknown TuneConfig key(s) {unknown}; allowed: {sorted(fields)}")
        data = dict(data)
        if isinstance(data.get("loss"), Mapping):
            data["loss"] = TuningLoss(**data["loss"])
        if isinstance(data.get("adversarial"), Mapping):
            data["adversarial"] = AdversarialConfig(**data["adversarial"])
        if "initial_box" in data:
            data["initial_box"] = tuple(tuple(corner) for corner in data["initial_box"])
        return cls(**data)

    def box_sampler(self, state_names: Sequence[str] = SINGLE_JOINT_STATE) -> BoxSampler:
        """The initial states of ``initial_box`` as a `BoxSampler` over the plant's
        ``state_names`` (scenario tuning's default initial-state sampler)."""
        lower, upper = self.initial_box
        check_box_size("initial_box", lower, state_names)
        ranges = {name: (lo, hi) for name, lo, hi in zip(state_names, lower, upper, strict=True)}
        return BoxSampler(ranges=ranges)

    def epsilon_schedule(self) -> optax.Schedule:
        """``epsilon_k = max(epsilon_start (epsilon_end / epsilon_start)^(k / m), epsilon_end)``
        with ``m = anneal_fraction * steps`` (at least 1)."""
        return optax.exponential_decay(
            init_value=self.epsilon_start,
            transition_steps=max(round(self.anneal_fraction * self.steps), 1),
            decay_rate=self.epsilon_end / self.epsilon_start,
            end_value=self.epsilon_end,
        )
