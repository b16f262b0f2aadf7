"""Monte-Carlo sweeps: many scenarios of one closed loop, bounded memory, resumable.

A sweep is a client of the one executor (`ptsmc_jax._execute.execute`): its per-scenario
evaluation is ``jax.vmap`` of exactly the rollout `simulate` runs (`integrate` over the
`ClosedLoop`'s ``vector_field`` and ``observe`` with ``save_every=None``), on the system with
that scenario's leaves set (`ptsmc_jax._scenarios._scenario`), so memory per scenario does not
grow with the horizon and every metric is accumulated online. The executor computes the scenarios in
chunks of one size on all devices (or pinned CPU worker processes), writes each finished chunk
atomically to ``DIR/chunks/`` and, on a restart with the same folder and configuration, reuses
the chunks it finds, so the results equal an uninterrupted run's (docs/sweeps.md).
"""

import dataclasses
import json
import math
import platform
import time
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._core._validation import (
    check_float_dtype,
    check_instance,
    check_integer,
    warn_if_implicit_float32,
)
from .._execute import (
    AbstractEvaluation,
    AbstractProgress,
    ChunkStore,
    Devices,
    Workers,
    as_progress,
    atomic_write,
    execute,
    fingerprint,
    make_backend,
    to_json,
    write_arrays,
    write_json,
)
from .._loop._closed_loop import ClosedLoop
from .._loop._describe import describe_system, predefined_bound
from .._loop._integrate import RolloutResult
from .._loop._options import RolloutOptions
from .._scenarios._samplers import AbstractSampler, BoxSampler
from .._scenarios._scenario import (
    SINGLE_JOINT_STATE,
    Scenario,
    ScenarioSampler,
    apply_scenario,
    as_scenario_sampler,
    initial_columns,
    leaves_as_run,
    seed_paths,
    set_leaves,
    with_nominal_model,
)

#: The columns of ``results.csv`` of a sweep that varies no leaf, in order (docs/sweeps.md
#: describes each); a sweep that varies leaves adds one column per varied name after
#: ``edot0`` (`csv_columns`).
CSV_COLUMNS: tuple[str, ...] = (
    "x1_0",
    "x2_0",
    "e0",
    "edot0",
    "settling_time",
    "reaching_time",
    "ise",
    "peak_u",
    "chattering",
    "chattering_sliding",
    "diverged",
)
_METRICS = (
    "settling_time",
    "reaching_time",
    "ise",
    "peak_u",
    "chattering",
    "chattering_sliding",
    "divergence_time",
)
_FORMAT_VERSION = 2


def csv_columns(
    varied: Sequence[str] = (),
    seeded: bool = False,
    state_names: Sequence[str] = SINGLE_JOINT_STATE,
) -> tuple[str, ...]:
    """The columns of ``results.csv``: the initial state and error (`initial_columns` of the
    plant's ``state_names``: ``x1_0, x2_0, e0, edot0`` for the single joint), one per varied
    leaf (headed by its name), ``scenario_seed`` if the system has seeded noise, the
    metrics."""
    states, errors = initial_columns(state_names)
    seed = ("scenario_seed",) if seeded else ()
    return (*states, *errors, *varied, *seed, *CSV_COLUMNS[4:])


def _result_names() -> dict[int, str]:
    return {int(item._value): name for name, item in RolloutResult._name_to_item.items()}


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """What `sweep` returns: per-scenario initial conditions, varied leaves, metrics and
    result codes.

    Arrays have one entry per scenario, in index order. ``initial_states`` holds
    ``(x1(0), x2(0))``, ``initial_errors`` ``(e(0), e'(0))`` (6); ``parameters`` maps each
    varied leaf's name to its values; ``scenario_seed`` is each scenario's own seed where the
    system has seeded noise (`None` otherwise). ``settling_time`` and ``reaching_time`` are
    those of the Theory page (located within the step, ``inf`` if not settled within the horizon);
    ``ise`` is the integral of ``e^2``, ``peak_u`` is ``max |u|``, ``chattering`` the total
    variation of ``u``, ``chattering_sliding`` that of the sliding phase alone (from
    ``T1 + T2`` for a predefined-time controller, else from the requirement's start; NaN in a
    result saved before it existed). A diverged scenario has settling and reaching times
    ``inf`` and ``ise``, ``peak_u``, ``chattering``, ``chattering_sliding`` NaN (its
    ``divergence_time`` says when). ``result``
    holds `RolloutResult` codes (``result_names`` maps them to names, ``diverged`` is
    ``result != successful``). ``meta`` is the content of meta.json.
    """

    initial_states: np.ndarray
    initial_errors: np.ndarray
    settling_time: np.ndarray
    reaching_time: np.ndarray
    ise: np.ndarray
    peak_u: np.ndarray
    chattering: np.ndarray
    divergence_time: np.ndarray
    result: np.ndarray
    meta: dict[str, Any]
    parameters: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    scenario_seed: np.ndarray | None = None
    state_names: tuple[str, ...] = SINGLE_JOINT_STATE
    chattering_sliding: np.ndarray | None = None

    def __post_init__(self):
        if self.chattering_sliding is None:  # (a result from before the column: unknown)
            unknown = np.full(np.shape(self.chattering), np.nan)
            object.__setattr__(self, "chattering_sliding", unknown)

    @property
    def diverged(self) -> np.ndarray:
        """``True`` where the rollout diverged (state non-finite, out of bounds, solver error)."""
        return self.result != int(RolloutResult.successful._value)

    @property
    def initial_error_norm(self) -> np.ndarray:
        """``|(e(0), e'(0))|``, the size of the initial tracking error."""
        if self.initial_errors.shape[1] == 2:
            return np.hypot(self.initial_errors[:, 0], self.initial_errors[:, 1])
        return np.linalg.norm(self.initial_errors, axis=1)

    @property
    def predefined_bound(self) -> float | None:
        """``T1 + T2`` of a PT-NTSMC (the bound of (24)); ``None`` for other controllers."""
        return self.meta.get("predefined_bound")

    @property
    def result_names(self) -> np.ndarray:
        """The `RolloutResult` name of each state (``"successful"``, ``"nonfinite"``, ...)."""
        names = _result_names()
        return np.array([names[int(code)] for code in self.result])

    def columns(self) -> dict[str, np.ndarray]:
        """The columns of ``results.csv`` (`csv_columns`) as a dict of arrays."""
        seeded = {} if self.scenario_seed is None else {"scenario_seed": self.scenario_seed}
        states, errors = initial_columns(self.state_names)
        return {
            **{name: self.initial_states[:, i] for i, name in enumerate(states)},
            **{name: self.initial_errors[:, i] for i, name in enumerate(errors)},
            **self.parameters,
            **seeded,
            "settling_time": self.settling_time,
            "reaching_time": self.reaching_time,
            "ise": self.ise,
            "peak_u": self.peak_u,
            "chattering": self.chattering,
            "chattering_sliding": np.asarray(self.chattering_sliding, dtype=float),
            "diverged": self.diverged,
        }

    def __len__(self) -> int:
        return int(self.result.shape[0])


# --------------------------------------------------------------------------- the batched rollout


class SweepEvaluation(AbstractEvaluation):
    """The metrics of one chunk of scenarios: for each, the system with the scenario's leaves
    set (and its own seed combined into every ``seed`` leaf), rolled out from its initial
    state as `simulate` would with ``save_every=None``.

    Two steps per iteration of the time loop (``unroll=2`` of `integrate`): the same states
    and event times, and XLA:CPU updates the ENN's centres and widths in place instead of
    copying them every step (docs/sweeps.md). Initial points in error coordinates become
    plant states with the scenario's own reference at ``t0``: ``x = xd(t0) + e``.
    """

    system: ClosedLoop
    options: RolloutOptions = eqx.field(static=True)
    coordinates: str = eqx.field(static=True)
    seeded: bool = eqx.field(static=True)

    def __call__(self, shared, batch) -> dict[str, Array]:
        """``batch = {"points", "parameters", "seeds"}`` of one chunk."""
        options = self.options

        def one(points, parameters, seed):
            scenario = Scenario(points, parameters, seed, self.coordinates)
            system, x0 = apply_scenario(self.system, scenario, seeded=self.seeded, t0=options.t0)
            offset = system.reference_state(options.t0, points.dtype)
            rollout = system.rollout(x0, **options.rollout_options(), save_every=None, unroll=2)
            metrics = rollout.metrics
            return {
                "settling_time": metrics.settling_time,
                "reaching_time": metrics.reaching_time,
                "ise": metrics.ise,
                "peak_u": metrics.peak_control,
                "chattering": metrics.chattering,
                "chattering_sliding": metrics.chattering_sliding,
                "divergence_time": metrics.divergence_time,
                "robustness": metrics.robustness,
                "result": rollout.result._value.astype(jnp.int8),
                "initial_states": x0,
                "initial_errors": x0 - offset,
            }

        return jax.vmap(one)(batch["points"], batch["parameters"], batch["seeds"])


def _cast(tree, dtype):
    def cast(leaf):
        if eqx.is_array(leaf) and jnp.issubdtype(leaf.dtype, jnp.floating):
            return leaf.astype(dtype)
        return leaf

    return jax.tree.map(cast, tree)


# ------------------------------------------------------------------------- files and resumption


def _versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for package in ("ptsmc_jax", "jax", "jaxlib", "equinox", "diffrax", "numpy"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    return versions


# ------------------------------------------------------------------------------------ the sweep


def sweep(
    system: ClosedLoop,
    sampler: AbstractSampler | ScenarioSampler | None = None,
    *,
    n: int,
    seed: int = 0,
    options: RolloutOptions | None = None,
    dtype: Any = None,
    chunk_size: int = 4096,
    out: str | Path | None = None,
    devices: Sequence[Any] | Devices | None = None,
    progress: bool | AbstractProgress = True,
    config: Mapping[str, Any] | None = None,
    workers: int | Workers | None = None,
) -> SweepResult:
    """Simulate ``system`` over ``n`` scenarios and return their metrics.

    Args:
        system: the closed loop (true plant, controller and its model, approximator,
            disturbance, actuator, sampling).
        sampler: what varies per scenario: an initial-state sampler (`BoxSampler` of plant
            states by default; `LogRadiusSampler`, `GridSampler`, `FixedState`) or a
            `ScenarioSampler`, the product of one with a `ParameterSampler` of named leaves
            (``plant.mass``, ``disturbance.amplitude``, ...). Scenarios are fixed by ``seed``
            and their index alone. Varying a leaf of ``plant`` varies the true plant only: the
            controller's model stays nominal (`ptsmc_jax._scenarios._scenario.with_nominal_model`).
        n: the number of scenarios.
        seed: the seed of the sampler (and of each scenario's own noise seed).
        options: the horizon, step, solver, bands and divergence bound of every rollout
            (`RolloutOptions`; default ``RolloutOptions()``): each scenario is rolled out
            exactly as ``simulate(..., save_every=None, throw=False)`` would with them.
        dtype: the float dtype of the rollout (default: JAX's default float; ``float32``
            casts the system's gains and the states).
        chunk_size: scenarios computed at once per device (worker): memory is bounded for any
            ``n`` and the results do not depend on the device count.
        out: a folder; each finished chunk is written atomically to ``out/chunks/`` and, at
            the end, ``results.csv``, ``results.npz`` and ``meta.json``. A sweep restarted
            with the same ``out`` and configuration continues from the chunks it finds (a
            different configuration raises ``ValueError`` naming what differs).
        devices: the devices to spread chunks over (default: all devices of all processes),
            or a `Devices` backend.
        progress: ``True`` for a tqdm bar, ``False`` for none, or an `AbstractProgress`
            (e.g. `CallbackProgress`).
        config: extra JSON-able data recorded in meta.json (e.g. the command line).
        workers: compute the chunks in that many worker processes pinned to one CPU each (or
            in the processes of a `Workers` backend) instead of on ``devices``: the same
            results bit for bit, faster on a CPU (docs/sweeps.md, "Several CPUs"). Not with
            several JAX processes.

    Returns:
        A `SweepResult`: per scenario its initial state and error, varied leaves, metrics
        and result code.

    Raises:
        ValueError: for bad input, naming the argument.
    """
    wall_start = time.perf_counter()
    check_instance("system", system, ClosedLoop)
    warn_if_implicit_float32()
    check_float_dtype("system", system)
    sampler = BoxSampler() if sampler is None else sampler
    check_instance(
        "sampler",
        sampler,
        (AbstractSampler, ScenarioSampler),
        hint="e.g. BoxSampler(), LogRadiusSampler(), ScenarioSampler(...)",
    )
    scenarios = as_scenario_sampler(sampler)
    scenarios.check_size(n)
    scenarios.check_system(system)
    n = int(n)
    check_integer("chunk_size", chunk_size, lower=1)
    chunk_size = min(int(chunk_size), n)
    check_integer("seed", seed, lower=0)
    options = RolloutOptions() if options is None else options
    check_instance("options", options, RolloutOptions, hint="e.g. RolloutOptions(dt=1e-3)")
    if options.chattering_start is None and options.requirement_start is None:
        # The sliding phase of a predefined-time controller begins at its bound T1 + T2.
        bound = system.controller.predefined_bound
        if bound is not None:
            options = dataclasses.replace(options, chattering_start=bound)
    num_steps = options.num_steps
    system.check_rollout(options.dt)
    try:
        dtype = jnp.dtype(jnp.result_type(float) if dtype is None else dtype)
    except TypeError:
        raise ValueError(
            f"dtype = {dtype!r} is not allowed: use a floating dtype (float32 or float64)"
        ) from None
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(f"dtype = {dtype} is not allowed: use a floating dtype")
    if dtype.itemsize > jnp.dtype(jnp.result_type(float)).itemsize:
        raise ValueError(
            f"dtype = {dtype} needs 64-bit JAX: set jax.config.update('jax_enable_x64', True)"
        )
    if workers is not None and devices is not None:
        raise ValueError("devices and workers are not allowed together: give one of them")
    backend = make_backend(devices, workers)
    reporter = as_progress(progress)
    if any(name == "plant" or name.startswith("plant.") for name in scenarios.names):
        system = with_nominal_model(system)
    # A range LOW = HIGH pins its leaf: set once here, not per scenario, so that pinning a leaf
    # to its nominal value gives the nominal program and its results bit for bit.
    ranges = () if scenarios.parameters is None else scenarios.parameters.ranges
    pinned = {r.name: float(r.low) for r in ranges if float(r.low) == float(r.high)}
    system = set_leaves(system, pinned)
    seeded = bool(seed_paths(system))

    initial = scenarios.initial.describe()
    run_config = {
        "n": n,
        "seed": int(seed),
        "sampler": initial,
        "varied": None if scenarios.parameters is None else scenarios.parameters.describe(),
        "t0": options.t0,
        "t1": options.t1,
        "dt": options.dt,
        "num_steps": num_steps,
        "solver": type(options.solver).__name__,
        "tolerance": options.tolerance,
        "sliding_tolerance": options.sliding_tolerance,
        "state_bound": options.state_bound,
        "dtype": dtype.name,
        "chunk_size": chunk_size,
        "system": describe_system(system),
    }
    if options.requirement_start is not None:  # (recorded only when set: older runs resume)
        run_config["requirement_start"] = options.requirement_start
    is_writer = jax.process_index() == 0
    store = None
    if out is not None:
        store = ChunkStore(
            out,
            record="sweep.json",
            config=run_config,
            fingerprint=fingerprint(run_config, system),
            is_writer=is_writer,
            progress=reporter,
        )
    names = scenarios.names

    def items(start: int, stop: int):
        drawn = scenarios.sample(int(seed), np.arange(start, stop), n)
        leaves = leaves_as_run(drawn.leaves, options.dt)
        drawn = Scenario(drawn.initial_state, leaves, drawn.seed, drawn.coordinates)
        if not np.all(np.isfinite(drawn.initial_state)):
            raise ValueError(
                f"the {scenarios.initial.name()} sampler gave non-finite initial states for "
                f"scenarios {start}:{stop}"
            )
        batch = {
            "points": drawn.initial_state.astype(dtype),
            "parameters": {
                name: drawn.leaves[name].astype(dtype) for name in names if name not in pinned
            },
            "seeds": drawn.seed,
        }
        record = {f"parameter:{name}": drawn.leaves[name] for name in names}
        if seeded:
            record["scenario_seed"] = drawn.seed
        return batch, record

    evaluation = SweepEvaluation(
        system=_cast(system, dtype),
        options=options,
        coordinates=scenarios.initial.coordinates,
        seeded=seeded,
    )
    with backend:
        execution = execute(
            evaluation,
            items,
            count=n,
            chunk_size=chunk_size,
            backend=backend,
            store=store,
            progress=reporter,
            description="sweep",
        )
    gathered = execution.arrays
    result_names = _result_names()
    codes, counts = np.unique(gathered["result"], return_counts=True)
    computed = execution.computed_items
    meta = {
        "format_version": _FORMAT_VERSION,
        "config": to_json(run_config) | {"extra": to_json(dict(config or {}))},
        "fingerprint": None if store is None else store.fingerprint,
        "seed": int(seed),
        "n": n,
        "predefined_bound": predefined_bound(system),
        "varied": list(names),
        "state_names": list(system.state_names),
        "csv_columns": list(csv_columns(names, seeded, system.state_names)),
        "result_counts": {result_names[int(c)]: int(k) for c, k in zip(codes, counts, strict=True)},
        "diverged": int(np.sum(gathered["result"] != int(RolloutResult.successful._value))),
        "versions": _versions(),
        **backend.describe(),
        "resumed_chunks": execution.resumed_chunks,
        "computed_states": computed,
        "compile_time_s": execution.compile_time,
        "run_time_s": execution.run_time,
        "state_steps_per_s": computed * num_steps / execution.run_time if computed else None,
        "wall_time_s": time.perf_counter() - wall_start,
    }
    diverged = gathered["result"] != int(RolloutResult.successful._value)
    # One convention for a diverged scenario: not settled (inf) and no integral (NaN).
    nan_if_diverged = lambda values: np.where(diverged, np.nan, values)
    result = SweepResult(
        initial_states=gathered["initial_states"].astype(np.float64),
        initial_errors=gathered["initial_errors"].astype(np.float64),
        settling_time=gathered["settling_time"],
        reaching_time=gathered["reaching_time"],
        ise=nan_if_diverged(gathered["ise"]),
        peak_u=nan_if_diverged(gathered["peak_u"]),
        chattering=nan_if_diverged(gathered["chattering"]),
        chattering_sliding=nan_if_diverged(gathered["chattering_sliding"]),
        divergence_time=gathered["divergence_time"],
        result=gathered["result"],
        meta=meta,
        parameters={name: gathered[f"parameter:{name}"] for name in names},
        scenario_seed=gathered["scenario_seed"] if seeded else None,
        state_names=tuple(system.state_names),
    )
    if out is not None and is_writer:
        save_sweep(out, result)
    return result


# ------------------------------------------------------------------------------ saving, loading


def _shortest(value: float) -> str:
    """A float in its shortest round-trip form (``0.134``, ``inf``, ``nan``)."""
    return repr(float(value)) if math.isfinite(value) else str(float(value))


def save_sweep(out: str | Path, result: SweepResult) -> None:
    """Write ``results.csv`` (`csv_columns`), ``results.npz`` and ``meta.json`` to ``out``.

    The CSV holds floats in their shortest round-trip form (exact), ``inf`` for not settled,
    ``nan`` for the integrals of a diverged scenario, and ``diverged`` as 0/1;
    ``results.npz`` adds the `RolloutResult` code and the divergence time of every scenario.
    """
    out = Path(out)
    columns = result.columns()
    names = list(columns)
    table = np.column_stack([np.asarray(columns[name], dtype=np.float64) for name in names])
    integer = {"diverged", "scenario_seed"}
    formats = [(lambda v: str(int(v))) if name in integer else _shortest for name in names]

    def write_csv(file):
        file.write((",".join(names) + "\n").encode())
        lines = []
        for row in table.tolist():
            lines.append(",".join(f(v) for f, v in zip(formats, row, strict=True)))
            if len(lines) == 4096:  # streamed in blocks: no copy of the whole text
                file.write(("\n".join(lines) + "\n").encode())
                lines = []
        if lines:
            file.write(("\n".join(lines) + "\n").encode())

    atomic_write(out / "results.csv", write_csv)
    arrays = {
        "initial_states": result.initial_states,
        "initial_errors": result.initial_errors,
        **{name: getattr(result, name) for name in _METRICS},
        "result": result.result,
        **{f"parameter:{name}": values for name, values in result.parameters.items()},
    }
    if result.scenario_seed is not None:
        arrays["scenario_seed"] = result.scenario_seed
    write_arrays(out / "results.npz", arrays)
    write_json(out / "meta.json", result.meta)


def load_sweep(out: str | Path) -> SweepResult:
    """Read a sweep written by `sweep` or `save_sweep` (results.npz if present, else the CSV)."""
    out = Path(out)
    try:
        meta = json.loads((out / "meta.json").read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"{str(out / 'meta.json')!r} cannot be read: {error}") from None
    varied = list(meta.get("varied", []))
    state_names = tuple(meta.get("state_names", SINGLE_JOINT_STATE))
    if (out / "results.npz").exists():
        with np.load(out / "results.npz") as data:
            arrays = {name: data[name] for name in data.files}
        parameters = {name: arrays.pop(f"parameter:{name}") for name in varied}
        return SweepResult(**arrays, meta=meta, parameters=parameters, state_names=state_names)
    column = read_csv(out / "results.csv")
    diverged = column["diverged"].astype(bool)
    seeds = column.get("scenario_seed")
    states, errors = initial_columns(state_names)
    return SweepResult(
        initial_states=np.stack([column[name] for name in states], axis=-1),
        initial_errors=np.stack([column[name] for name in errors], axis=-1),
        settling_time=column["settling_time"],
        reaching_time=column["reaching_time"],
        ise=column["ise"],
        peak_u=column["peak_u"],
        chattering=column["chattering"],
        chattering_sliding=column.get("chattering_sliding"),
        divergence_time=np.full(diverged.shape, np.nan),
        # The CSV keeps only the flag: a diverged state is given the generic code.
        result=np.where(
            diverged,
            int(RolloutResult.nonfinite._value),
            int(RolloutResult.successful._value),
        ).astype(np.int8),
        meta=meta,
        parameters={name: column[name] for name in varied},
        scenario_seed=None if seeds is None else seeds.astype(np.int32),
        state_names=state_names,
    )


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a ``results.csv`` as a dict of arrays (``diverged`` as bool)."""
    path = Path(path)
    with path.open() as file:
        header = file.readline().strip().split(",")
    table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    columns = {name: table[:, i] for i, name in enumerate(header)}
    if "diverged" in columns:
        columns["diverged"] = columns["diverged"].astype(bool)
    return columns


def largest_settling_time_by_decade(
    result: SweepResult,
) -> list[dict[str, Any]]:
    """The largest settling time per decade of ``|(e(0), e'(0))|``, with counts.

    One row per decade ``[10^k, 10^(k+1))`` that holds states: ``decade`` (k), ``states``,
    ``diverged``, ``not_settled`` (settling time ``inf`` without divergence) and
    ``largest_settling_time`` among the settled states (``None`` if none settled).
    """
    norm = result.initial_error_norm
    decades = np.floor(np.log10(np.where(norm > 0, norm, np.nan)))
    rows = []
    for decade in np.unique(decades[np.isfinite(decades)]).astype(int):
        inside = decades == decade
        settled = inside & np.isfinite(result.settling_time)
        rows.append(
            {
                "decade": int(decade),
                "states": int(np.sum(inside)),
                "diverged": int(np.sum(inside & result.diverged)),
                "not_settled": int(
                    np.sum(inside & ~result.diverged & ~np.isfinite(result.settling_time))
                ),
                "largest_settling_time": (
                    float(np.max(result.settling_time[settled])) if np.any(settled) else None
                ),
            }
        )
    return rows
