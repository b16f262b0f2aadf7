"""Where does the predefined bound T1 + T2 stop holding? Four departures from the ideal loop.

The experiment of docs/robustness.md. For PT-NTSMC (24) and the fixed-time SMC (50)-(51), each
with the exact model (``fhat = f`` of the *nominal* arm) and with the paper's ENN, it runs
`ptsmc_jax.sweep` on the arm with its friction (48)-(49) under four departures from the
conditions of the guarantee (docs/theory.md, "Scenarios"):

1. ``mismatch``: the true arm's mass and length on a log grid from x0.5 to x2 of the model's
   (the controller's model stays nominal), a few initial states from the default box per cell;
2. ``disturbance``: a sinusoidal acceleration disturbance on top of the friction, its
   amplitude on a log range from far inside to far outside the margin ``K - ell`` of
   (39)-(40);
3. ``actuator``: a saturation ``|u| <= u_max`` for a few limits and none, with initial errors
   ``|(e(0), e'(0))|`` log-uniform over four decades (`LogRadiusSampler`);
4. ``sampling``: sampled-data control with a zero-order hold, the sample period on a log grid
   of multiples of the integration step; the sweep's settling time and chattering (total
   variation of ``u``) and, from `ptsmc_jax.simulate` of a few states, the residual ``max |e|``
   over the end of the horizon.

It writes

- ``OUT/robustness/{mismatch,disturbance,actuator,sampling}.png``, one figure per part;
- ``OUT/robustness.json``: this configuration, every per-scenario number the figures and the
  page are made of, and the headline numbers;
- the docs page ``docs/robustness.md`` (every number in it filled in from the results).

A state counts as settled when the sweep's settling time (the first step after the last one
with ``|e| > tolerance``) leaves at least ``confirm`` seconds of the horizon in which ``|e|``
stayed inside the band: a settling time closer to the horizon means the error was still
leaving the band shortly before the end (a periodic disturbance does that), not that it
settled. The bound is *lost* for a group of states when its worst settling time exceeds
``T1 + T2`` of the PT-NTSMC, or when a state did not settle or diverged; the fixed-time SMC
has no predefined bound and is compared with the same line.

Usage: ``python experiments/robustness.py [--out docs/figures] [--docs docs/robustness.md]
[--quick] [--workers 2]``. ``--quick`` runs tiny sizes (a smoke run; give it its own
``--out`` and ``--docs``). Sized to finish within about ten minutes on two shared CPU cores.
"""

import argparse
import dataclasses
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

import ptsmc_jax as pt  # noqa: E402
from ptsmc_jax._execute import to_json, write_json  # noqa: E402 (the one JSON encoder)

ROOT = Path(__file__).resolve().parents[1]
LABELS = {"ptntsmc": "PT-NTSMC (24)", "fixed_time": "fixed-time SMC (51)"}
APPROXIMATOR_LABELS = {"exact": "exact model", "enn": "ENN"}
GAIN_NAMES = {"ptntsmc": "K", "fixed_time": "D2"}
COLOURS = {
    ("ptntsmc", "exact"): "C0",
    ("ptntsmc", "enn"): "C9",
    ("fixed_time", "exact"): "C1",
    ("fixed_time", "enn"): "C3",
}
MARKERS = {"exact": "o", "enn": "s"}
NOT_SETTLED_COLOUR = "0.82"
OVER_COLOUR = "#f4a582"
DIVERGED_COLOUR = "0.15"


@dataclasses.dataclass(frozen=True)
class RobustnessConfig:
    """Everything the experiment runs; saved into ``OUT/robustness.json``."""

    controllers: tuple[str, ...] = ("ptntsmc", "fixed_time")
    approximators: tuple[str, ...] = ("exact", "enn")
    seed: int = 0
    #: Integration step and horizon of parts 1-3. 2.5e-4 rather than the sweeps' usual 1e-3:
    #: a light, short arm has an input gain g up to 8 times the model's, and explicit Euler at
    #: 1e-3 then chatters without bound where a finer step settles (checked at 5e-4, 2.5e-4
    #: and 1e-4 on the lightest, shortest cell).
    dt: float = 2.5e-4
    #: The usual step of the sweeps, rerun on the lightest, shortest cell to show why not.
    coarse_dt: float = 1e-3
    t1: float = 3.0
    tolerance: float = 1e-2
    #: Seconds of the horizon a settled state must spend inside the band at the end.
    confirm: float = 0.5
    #: The default box of initial plant states (the ENN's box, `BoxSampler()`).
    box: tuple[tuple[float, float], tuple[float, float]] = ((-1.5, 1.5), (-3.0, 3.0))
    # 1. model mismatch: mass and length of the true arm over [1/factor, factor] x nominal.
    mismatch_factor: float = 2.0
    mismatch_points: int = 7
    mismatch_states: int = 8
    # 2. sinusoidal disturbance on top of the friction.
    disturbance_frequency: float = 2.0
    amplitude_range: tuple[float, float] = (0.1, 1000.0)
    amplitude_points: int = 25
    amplitude_states: int = 8
    # 3. actuator limit: a log grid of limits (doubling from 5 N m) and none.
    limit_range: tuple[float, float] = (5.0, 160.0)
    limit_points: int = 6
    radius_range: tuple[float, float] = (1e-2, 1e2)
    radius_states: int = 128
    # 4. sampled-data control.
    sampling_dt: float = 1e-4
    sampling_t1: float = 2.0
    period_range: tuple[float, float] = (1e-4, 1e-2)
    period_points: int = 7
    period_states: int = 8
    #: A log-log slope against Ts is quoted only if its fit has at least this R^2.
    slope_r2: float = 0.95
    #: Window at the end of the horizon over which the residual max |e| is taken.
    residual_window: float = 0.5
    #: Initial plant states of the `simulate` runs (the paper's, and one more from the box).
    residual_states: tuple[tuple[float, float], ...] = (pt.PAPER_INITIAL_STATE, (1.0, -2.0))
    #: Worker processes for sweeps of at least ``workers_min_states`` scenarios (None: one
    #: process). On two shared cores, workers cost more (a JAX runtime and a compilation
    #: each) than they gain below about a thousand scenarios.
    workers: int | None = 2
    workers_min_states: int = 2000
    figures: str = "docs/figures"
    docs_page: str = "docs/robustness.md"
    #: The reaching law on the time grid (`ClosedLoop.discretisation`); experiments/numerics.py
    #: reruns parts 1 and 4 with "implicit".
    discretisation: str = "explicit"


#: What ``--quick`` changes: tiny sizes for a smoke run (the numbers mean nothing).
QUICK: dict[str, Any] = {
    "dt": 5e-4,
    "t1": 1.5,
    "mismatch_points": 3,
    "mismatch_states": 2,
    "amplitude_points": 5,
    "amplitude_states": 2,
    "limit_range": (5.0, 20.0),
    "limit_points": 2,
    "radius_states": 8,
    "sampling_dt": 1e-3,
    "sampling_t1": 1.5,
    "period_range": (1e-3, 1e-2),
    "period_points": 3,
    "period_states": 2,
    "residual_states": (pt.PAPER_INITIAL_STATE,),
}

Pair = tuple[str, str]


# ------------------------------------------------------------------------------ helpers


def pairs(config: RobustnessConfig) -> list[Pair]:
    """Every (controller, approximator) of the configuration, controllers slowest."""
    return [(c, a) for c in config.controllers for a in config.approximators]


def label(pair: Pair) -> str:
    """``PT-NTSMC (24), exact model``."""
    return f"{LABELS[pair[0]]}, {APPROXIMATOR_LABELS[pair[1]]}"


def key(pair: Pair) -> str:
    """The JSON key of a pair, ``ptntsmc/exact``."""
    return "/".join(pair)


def predefined_bound() -> float:
    """``T1 + T2`` of the default PT-NTSMC (`ptsmc_jax.predefined_bound`): the line every
    controller is compared with."""
    bound = pt.predefined_bound(pt.paper_example("ptntsmc", "exact"))
    assert bound is not None
    return bound


def switching_gain(system: pt.ClosedLoop) -> float:
    """``K`` of (25) or ``D2`` of (51)."""
    return float(system.controller.reaching_law.switching_gain)


def confirmed(result: pt.SweepResult, t1: float, confirm: float) -> np.ndarray:
    """The settling time where the state settled with ``confirm`` s to spare, else ``inf``."""
    times = np.asarray(result.settling_time, dtype=float)
    ok = np.isfinite(times) & (times <= t1 - confirm + 1e-12) & ~result.diverged
    return np.where(ok, times, np.inf)


def worst(times: np.ndarray, diverged: np.ndarray) -> dict[str, Any]:
    """The worst settling time of a group of states and how many did not settle/diverged."""
    return {
        "worst": float(np.max(times)),
        "states": len(times),
        "not_settled": int(np.sum(~np.isfinite(times) & ~diverged)),
        "diverged": int(np.sum(diverged)),
    }


def lost(cell: dict[str, Any], bound: float) -> bool:
    """Whether a group's worst settling time exceeds the bound (or a state did not settle)."""
    return not cell["worst"] <= bound


def status(cell: dict[str, Any], bound: float) -> str:
    """``diverged``, ``not settled``, ``over`` (settled above the bound) or ``held``."""
    if cell["diverged"]:
        return "diverged"
    if cell["not_settled"]:
        return "not settled"
    return "over" if cell["worst"] > bound else "held"


def seconds(value: float | None) -> str:
    """``0.236 s``, or ``not settled`` for ``inf``/``None``."""
    if value is None or not math.isfinite(value):
        return "not settled"
    return f"{value:.3g} s"


def number(value: float | None, digits: int = 3) -> str:
    """A number to ``digits`` significant digits (``–`` for None)."""
    if value is None:
        return "–"
    if not math.isfinite(value):
        return "∞"
    return f"{value:.{digits}g}"


def run_sweep(
    config: RobustnessConfig,
    system: pt.ClosedLoop,
    sampler: pt.ScenarioSampler,
    n: int,
    *,
    t1: float,
    dt: float,
) -> pt.SweepResult:
    """`pt.sweep` with the configuration's band, seed and worker choice."""
    use_workers = config.workers is not None and n >= config.workers_min_states
    workers = config.workers if use_workers else None
    chunk = math.ceil(n / workers) if workers else n
    if config.discretisation != system.discretisation:
        system = dataclasses.replace(system, discretisation=config.discretisation)
    return pt.sweep(
        system,
        sampler,
        n=n,
        seed=config.seed,
        options=pt.RolloutOptions(t1=t1, dt=dt, tolerance=config.tolerance),
        chunk_size=chunk,
        progress=False,
        workers=workers,
    )


def box_sampler(config: RobustnessConfig) -> pt.BoxSampler:
    """The initial plant states of parts 1, 2 and 4."""
    return pt.BoxSampler(x1_range=config.box[0], x2_range=config.box[1])


def grid_values(result: pt.SweepResult, name: str, repeats: int) -> np.ndarray:
    """The value of a varied leaf per grid cell (each repeated ``repeats`` times in a row)."""
    values = result.parameters[name].reshape(-1, repeats)
    assert np.all(values == values[:, :1]), f"{name} is not constant within a cell"
    return values[:, 0]


def timed(label: str, function: Callable[[], Any]) -> tuple[Any, float]:
    """Run ``function``, print and return its wall time."""
    start = time.perf_counter()
    value = function()
    elapsed = time.perf_counter() - start
    print(f"  {label}: {elapsed:.1f} s", flush=True)
    return value, elapsed


# ----------------------------------------------------------------------- 1. model mismatch


def run_mismatch(config: RobustnessConfig, bound: float) -> dict[str, Any]:
    """Worst settling time per (mass, length) cell of the true arm, per pair."""
    nominal = pt.paper_example("ptntsmc", "exact").plant
    assert isinstance(nominal, pt.SingleJointArm)
    m0, l0 = float(nominal.mass), float(nominal.length)
    f, points, repeats = config.mismatch_factor, config.mismatch_points, config.mismatch_states
    if points % 2 != 1:
        raise ValueError("mismatch_points must be odd, so that the nominal arm is a grid cell")
    ranges = (
        pt.ParameterRange("plant.mass", m0 / f, m0 * f, log=True),
        pt.ParameterRange("plant.length", l0 / f, l0 * f, log=True),
    )
    sampler = pt.ScenarioSampler(
        box_sampler(config),
        pt.ParameterSampler(ranges, design="grid", points=points, repeats=repeats),
    )
    n = repeats * points**2
    out: dict[str, Any] = {"nominal": {"mass": m0, "length": l0}, "pairs": {}}
    for pair in pairs(config):
        system = pt.paper_example(*pair)
        result, elapsed = timed(
            f"mismatch {key(pair)} ({n} scenarios)",
            lambda system=system: run_sweep(config, system, sampler, n, t1=config.t1, dt=config.dt),
        )
        if pair[0] == "ptntsmc":
            assert result.predefined_bound is not None
            assert math.isclose(result.predefined_bound, bound)
        times = confirmed(result, config.t1, config.confirm)
        mass = grid_values(result, "plant.mass", repeats).reshape(points, points)
        length = grid_values(result, "plant.length", repeats).reshape(points, points)
        cells = [
            worst(
                times[i * repeats : (i + 1) * repeats],
                result.diverged[i * repeats : (i + 1) * repeats],
            )
            for i in range(points**2)
        ]
        out["pairs"][key(pair)] = {
            "masses": mass[:, 0],
            "lengths": length[0, :],
            "cells": [cells[i * points : (i + 1) * points] for i in range(points)],
            "settling_time": times,
            "raw_settling_time": result.settling_time,
            "diverged": result.diverged,
            "summary": mismatch_summary(mass[:, 0], length[0, :], cells, m0, l0, bound),
            "step_check": step_check(config, system, result, times, m0 / f, l0 / f),
            "wall_time_s": elapsed,
        }
    return out


def step_check(
    config: RobustnessConfig,
    system: pt.ClosedLoop,
    result: pt.SweepResult,
    times: np.ndarray,
    mass: float,
    length: float,
) -> dict[str, Any] | None:
    """The lightest, shortest cell (the first of the grid: the same initial states) again at
    ``coarse_dt``: its worst settling time and median chattering at both steps."""
    if math.isclose(config.coarse_dt, config.dt):
        return None
    repeats = config.mismatch_states
    sampler = pt.ScenarioSampler(
        box_sampler(config),
        pt.ParameterSampler(
            (
                pt.ParameterRange("plant.mass", mass, mass),
                pt.ParameterRange("plant.length", length, length),
            ),
            design="grid",
            points=1,
            repeats=repeats,
        ),
    )
    coarse, _ = timed(
        f"  the same cell at dt = {config.coarse_dt:g}",
        lambda: run_sweep(config, system, sampler, repeats, t1=config.t1, dt=config.coarse_dt),
    )
    assert np.allclose(coarse.initial_states, result.initial_states[:repeats])
    rows = slice(0, repeats)

    def median(values: np.ndarray) -> float | None:
        return float(np.nanmedian(values)) if np.isfinite(values).any() else None

    return {
        "mass": mass,
        "length": length,
        "input_gain_ratio": float(config.mismatch_factor**3),
        "dt": config.dt,
        "cell": worst(times[rows], result.diverged[rows]),
        "chattering_median": median(result.chattering[rows]),
        "coarse_dt": config.coarse_dt,
        "coarse_cell": worst(
            confirmed(coarse, config.t1, config.confirm), np.asarray(coarse.diverged)
        ),
        "coarse_chattering_median": median(coarse.chattering),
    }


def mismatch_summary(
    masses: np.ndarray,
    lengths: np.ndarray,
    cells: list[dict[str, Any]],
    m0: float,
    l0: float,
    bound: float,
) -> dict[str, Any]:
    """Where the bound is first lost: along each axis through the nominal cell (lighter and
    heavier, shorter and longer) and over the whole grid (the smallest mismatch factor)."""
    points = len(masses)
    c = points // 2
    assert math.isclose(masses[c], m0) and math.isclose(lengths[c], l0)
    grid = [cells[i * points : (i + 1) * points] for i in range(points)]

    def first(indices, cell_of) -> int | None:
        for i in indices:
            if lost(cell_of(i), bound):
                return i
        return None

    axes = {}
    for name, values, nominal, cell_of in (
        ("mass", masses, m0, lambda i: grid[i][c]),
        ("length", lengths, l0, lambda j: grid[c][j]),
    ):
        for side, indices in (("below", range(c - 1, -1, -1)), ("above", range(c + 1, points))):
            index = first(indices, cell_of)
            axes[f"{name}_{side}"] = (
                None
                if index is None
                else {
                    "value": float(values[index]),
                    "ratio": float(values[index] / nominal),
                    "status": status(cell_of(index), bound),
                    "worst": cell_of(index)["worst"],
                }
            )
    held = [[not lost(grid[i][j], bound) for j in range(points)] for i in range(points)]
    lost_cells = [
        (
            max(abs(math.log(masses[i] / m0)), abs(math.log(lengths[j] / l0))),
            float(masses[i] / m0),
            float(lengths[j] / l0),
        )
        for i in range(points)
        for j in range(points)
        if not held[i][j]
    ]
    nearest = None
    if lost_cells:
        distance = min(d for d, _, _ in lost_cells)
        nearest = {
            "factor": math.exp(distance),
            "cells": [
                {"mass_ratio": rm, "length_ratio": rl}
                for d, rm, rl in lost_cells
                if math.isclose(d, distance, rel_tol=1e-9, abs_tol=1e-12)
            ],
        }
    products = np.array(
        [[masses[i] * lengths[j] / (m0 * l0) for j in range(points)] for i in range(points)]
    )
    held_ = np.array(held)
    product = None
    if held_.any():
        low, high = float(products[held_].min()), float(products[held_].max())
        inside = (products >= low * (1 - 1e-9)) & (products <= high * (1 + 1e-9))
        product = {
            "held_low": low,
            "held_high": high,
            "cells_inside": int(inside.sum()),
            "held_inside": int((inside & held_).sum()),
        }
    return {
        "held_cells": int(sum(map(sum, held))),
        "cells": points**2,
        "nominal": grid[c][c],
        "axes": axes,
        "nearest_lost": nearest,
        "product": product,
    }


def mismatch_figure(config: RobustnessConfig, data: dict[str, Any], bound: float, path: Path):
    """2 x 2 heat maps (controller x approximator) of the worst settling time per cell."""
    m0, l0 = data["nominal"]["mass"], data["nominal"]["length"]
    rows, cols = len(config.controllers), len(config.approximators)
    fig, axes = plt.subplots(
        rows, cols, figsize=(5.2 * cols, 4.6 * rows), layout="constrained", squeeze=False
    )
    norm = Normalize(0.0, bound)
    cmap = plt.get_cmap("viridis").with_extremes(over=OVER_COLOUR)
    mesh = None
    for r, controller in enumerate(config.controllers):
        for c, approximator in enumerate(config.approximators):
            ax: Axes = axes[r][c]
            entry = data["pairs"][key((controller, approximator))]
            masses, lengths = np.asarray(entry["masses"]), np.asarray(entry["lengths"])
            x_edges = _log_edges(masses)
            y_edges = _log_edges(lengths)
            grid = entry["cells"]
            values = np.array([[cell["worst"] for cell in row] for row in grid])  # [mass, length]
            shown = np.ma.masked_invalid(values.T)
            mesh = ax.pcolormesh(x_edges, y_edges, shown, cmap=cmap, norm=norm)
            for i, mass in enumerate(masses):
                for j, length in enumerate(lengths):
                    cell = grid[i][j]
                    kind = status(cell, bound)
                    box = (
                        x_edges[i],
                        y_edges[j],
                        x_edges[i + 1] - x_edges[i],
                        y_edges[j + 1] - y_edges[j],
                    )
                    if kind in ("not settled", "diverged"):
                        colour = NOT_SETTLED_COLOUR if kind == "not settled" else DIVERGED_COLOUR
                        ax.add_patch(Rectangle(box[:2], box[2], box[3], color=colour, lw=0))
                        text = "n.s." if kind == "not settled" else "div."
                        ax.text(
                            mass,
                            length,
                            text,
                            ha="center",
                            va="center",
                            fontsize=7,
                            color="k" if kind == "not settled" else "w",
                        )
                        continue
                    if kind == "over":
                        ax.add_patch(
                            Rectangle(
                                box[:2],
                                box[2],
                                box[3],
                                fill=False,
                                hatch="///",
                                edgecolor="r",
                                lw=1.2,
                            )
                        )
                    colour = "w" if cell["worst"] < 0.55 * bound else "k"
                    ax.text(
                        mass,
                        length,
                        f"{cell['worst']:.2f}",
                        ha="center",
                        va="center",
                        fontsize=7,
                        color=colour,
                    )
            c0 = len(masses) // 2
            ax.add_patch(
                Rectangle(
                    (x_edges[c0], y_edges[c0]),
                    x_edges[c0 + 1] - x_edges[c0],
                    y_edges[c0 + 1] - y_edges[c0],
                    fill=False,
                    edgecolor="w",
                    lw=2.0,
                    ls="--",
                )
            )
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlim(x_edges[0], x_edges[-1])
            ax.set_ylim(y_edges[0], y_edges[-1])
            ax.set_xticks(masses, [f"{m:.3g}\n×{m / m0:.2g}" for m in masses], fontsize=7)
            ax.set_yticks(lengths, [f"{v:.3g} (×{v / l0:.2g})" for v in lengths], fontsize=7)
            ax.minorticks_off()
            ax.set_xlabel("true mass m (kg), and its ratio to the model's")
            ax.set_ylabel("true length l (m)")
            summary = entry["summary"]
            ax.set_title(
                f"{label((controller, approximator))}: N = {config.mismatch_states} per cell\n"
                f"bound T1 + T2 = {bound:g} s held in {summary['held_cells']}/{summary['cells']} "
                "cells",
                fontsize=9,
            )
    assert mesh is not None
    fig.colorbar(
        mesh,
        ax=axes,
        shrink=0.6,
        extend="max",
        label=f"worst settling time of the cell (s); above {bound:g} s: hatched",
    )
    handles = [
        Patch(
            facecolor=OVER_COLOUR,
            edgecolor="r",
            hatch="///",
            label=f"worst > $T_1 + T_2$ = {bound:g} s",
        ),
        Patch(
            color=NOT_SETTLED_COLOUR,
            label=f"a state not settled ({config.confirm:g} s in band by {config.t1:g} s)",
        ),
        Patch(color=DIVERGED_COLOUR, label="a state diverged"),
        Patch(facecolor="none", edgecolor="0.3", ls="--", label="nominal arm (the model)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=4, fontsize=8)
    fig.suptitle(
        f"Model mismatch: worst settling time of |e| < {config.tolerance:g} over "
        f"N = {config.mismatch_states} initial states per cell (box "
        f"{list(config.box[0])} x {list(config.box[1])}),\n{config.mismatch_points}x"
        f"{config.mismatch_points} cells; controller's model m0 = {m0:g} kg, l0 = {l0:g} m",
        fontsize=10,
    )
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _log_edges(centres: np.ndarray) -> np.ndarray:
    """Cell edges of a log-spaced grid: geometric midpoints, extended by half a step."""
    logs = np.log(centres)
    if len(logs) == 1:
        return np.exp(np.array([logs[0] - 0.5, logs[0] + 0.5]))
    mids = (logs[1:] + logs[:-1]) / 2
    return np.exp(np.concatenate([[2 * logs[0] - mids[0]], mids, [2 * logs[-1] - mids[-1]]]))


# --------------------------------------------------------------------------- 2. disturbance


def run_disturbance(config: RobustnessConfig, bound: float) -> dict[str, Any]:
    """Worst settling time per sinusoid amplitude, per pair."""
    low, high = config.amplitude_range
    points, repeats = config.amplitude_points, config.amplitude_states
    sampler = pt.ScenarioSampler(
        box_sampler(config),
        pt.ParameterSampler(
            (pt.ParameterRange("disturbance.amplitude", low, high, log=True),),
            design="grid",
            points=points,
            repeats=repeats,
        ),
    )
    n = points * repeats
    out: dict[str, Any] = {"frequency": config.disturbance_frequency, "pairs": {}}
    for pair in pairs(config):
        system = pt.paper_example(*pair)
        system = eqx.tree_at(
            lambda loop: loop.disturbance,
            system,
            pt.SinusoidalDisturbance(amplitude=low, frequency=config.disturbance_frequency),
        )
        result, elapsed = timed(
            f"disturbance {key(pair)} ({n} scenarios)",
            lambda system=system: run_sweep(config, system, sampler, n, t1=config.t1, dt=config.dt),
        )
        times = confirmed(result, config.t1, config.confirm)
        amplitudes = grid_values(result, "disturbance.amplitude", repeats)
        cells = [
            worst(
                times[i * repeats : (i + 1) * repeats],
                result.diverged[i * repeats : (i + 1) * repeats],
            )
            for i in range(points)
        ]
        gain = switching_gain(system)
        ell = float(system.plant.disturbance_bound())
        first = next((i for i, cell in enumerate(cells) if lost(cell, bound)), None)
        out["pairs"][key(pair)] = {
            "amplitudes": amplitudes,
            "cells": cells,
            "settling_time": times,
            "raw_settling_time": result.settling_time,
            "diverged": result.diverged,
            "switching_gain": gain,
            "friction_bound": ell,
            "margin": gain - ell,
            "first_lost": None
            if first is None
            else {
                "amplitude": float(amplitudes[first]),
                "over_margin": float(amplitudes[first] / (gain - ell)),
                "status": status(cells[first], bound),
                "worst": cells[first]["worst"],
                "last_held_before": float(amplitudes[first - 1]) if first > 0 else None,
                "held_again_above": [
                    float(a)
                    for a, cell in zip(amplitudes[first:], cells[first:], strict=True)
                    if not lost(cell, bound)
                ],
            },
            "wall_time_s": elapsed,
        }
    return out


def not_settled_ticks(ax: Axes, top: float, ceiling: float) -> None:
    """y ticks up to ``top`` and one at ``ceiling`` labelled as the row of unsettled states."""
    ticks = [t for t in ax.get_yticks() if -1e-9 <= t <= top + 1e-9]
    ax.set_yticks([*ticks, ceiling], [*(f"{t:g}" for t in ticks), "n.s./div."])


def disturbance_figure(config: RobustnessConfig, data: dict[str, Any], bound: float, path: Path):
    """Worst settling time against the amplitude, one panel per controller."""
    cols = len(config.controllers)
    fig, axes = plt.subplots(
        1, cols, figsize=(6.0 * cols, 4.4), layout="constrained", squeeze=False
    )
    top = config.t1 - config.confirm
    ceiling = top * 1.12
    for c, controller in enumerate(config.controllers):
        ax: Axes = axes[0][c]
        margins = set()
        for k, approximator in enumerate(config.approximators):
            pair = (controller, approximator)
            entry = data["pairs"][key(pair)]
            amplitudes = np.asarray(entry["amplitudes"])
            values = np.array([cell["worst"] for cell in entry["cells"]])
            finite = np.isfinite(values)
            colour = COLOURS[pair]
            ax.plot(
                amplitudes,
                np.where(finite, values, np.nan),
                color=colour,
                marker=MARKERS[approximator],
                ms=4,
                label=APPROXIMATOR_LABELS[approximator],
            )
            ax.scatter(
                amplitudes[~finite],
                np.full((~finite).sum(), ceiling + 0.04 * top * k),
                color=colour,
                marker="x",
                s=30,
                zorder=3,
            )
            margins.add((round(entry["margin"], 12), round(entry["friction_bound"], 12)))
        for margin, ell in sorted(margins):
            gain = GAIN_NAMES[controller]
            ax.axvline(
                margin,
                color="k",
                ls=":",
                lw=1.2,
                label=f"margin {gain} − ℓ = {margin:.3g} rad/s² (ℓ = {ell:.3g}, friction)",
            )
        ax.axhline(
            bound,
            color="k",
            ls="--",
            lw=1,
            label=f"$T_1 + T_2$ = {bound:g} s"
            + ("" if controller == "ptntsmc" else " (PT-NTSMC's; none of its own)"),
        )
        ax.axhline(
            top,
            color="0.6",
            lw=0.8,
            label=f"latest settling confirmed ({config.confirm:g} s in band by {config.t1:g} s)",
        )
        ax.set_xscale("log")
        ax.set_ylim(0, ceiling + 0.04 * top * len(config.approximators) + 0.02 * top)
        not_settled_ticks(ax, top, ceiling)
        ax.set_xlabel(f"amplitude of the {config.disturbance_frequency:g} Hz sinusoid (rad/s²)")
        ax.set_ylabel("worst settling time (s)")
        ax.set_title(
            f"{LABELS[controller]}: N = {config.amplitude_states} box states per amplitude, "
            f"|e| < {config.tolerance:g}",
            fontsize=9,
        )
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="center left")
    fig.suptitle(
        "Sinusoidal disturbance on top of the friction: where (39)-(40) stop guaranteeing, and "
        "where the bound is lost",
        fontsize=10,
    )
    fig.savefig(path, dpi=130)
    plt.close(fig)


# ----------------------------------------------------------------------------- 3. actuator


def run_actuator(config: RobustnessConfig, bound: float) -> dict[str, Any]:
    """Settling time against |e(0)| per actuator limit (and none), per pair."""
    low, high = config.limit_range
    points, repeats = config.limit_points, config.radius_states
    radii = pt.LogRadiusSampler(
        radius_min=config.radius_range[0], radius_max=config.radius_range[1]
    )
    limited = pt.ScenarioSampler(
        radii,
        pt.ParameterSampler(
            (pt.ParameterRange("actuator.limit", low, high, log=True),),
            design="grid",
            points=points,
            repeats=repeats,
        ),
    )
    out: dict[str, Any] = {"pairs": {}, "reference_torque": reference_torque()}
    for pair in pairs(config):
        base = pt.paper_example(*pair)
        saturated = eqx.tree_at(lambda loop: loop.actuator, base, pt.Actuator(limit=low))
        n = points * repeats
        result, elapsed = timed(
            f"actuator {key(pair)} ({n} scenarios)",
            lambda system=saturated, n=n: run_sweep(
                config, system, limited, n, t1=config.t1, dt=config.dt
            ),
        )
        free, elapsed_free = timed(
            f"actuator {key(pair)} none ({repeats} scenarios)",
            lambda system=base: run_sweep(
                config, system, pt.ScenarioSampler(radii), repeats, t1=config.t1, dt=config.dt
            ),
        )
        limits = grid_values(result, "actuator.limit", repeats)
        groups = []
        for i, limit in enumerate([*limits.tolist(), math.inf]):
            source, rows = (
                (result, slice(i * repeats, (i + 1) * repeats))
                if math.isfinite(limit)
                else (free, slice(None))
            )
            times = confirmed(source, config.t1, config.confirm)[rows]
            norms = source.initial_error_norm[rows]
            diverged = source.diverged[rows]
            groups.append(
                {
                    "limit": limit,
                    "initial_error_norm": norms,
                    "settling_time": times,
                    "raw_settling_time": source.settling_time[rows],
                    "peak_u": source.peak_u[rows],
                    "diverged": diverged,
                    **actuator_summary(norms, times, bound, config.radius_range),
                }
            )
        out["pairs"][key(pair)] = {"groups": groups, "wall_time_s": elapsed + elapsed_free}
    return out


def reference_torque(period: float = 6.0, samples: int = 6001) -> float:
    """``max |u|`` that the nominal arm needs to follow the reference exactly, friction
    included: ``u = (xd'' - f(xd, xd') - psi) / g`` over one period of ``xd = sin(pi t / 3)``."""
    system = pt.paper_example("ptntsmc", "exact")
    plant = system.plant
    times = np.linspace(0.0, period, samples)
    torques = []
    for t in times:
        reference = system.reference(t)
        x = jax.numpy.stack([reference.position, reference.velocity])
        rate = reference.acceleration - plant.drift(x) - plant.disturbance(t, x)
        torques.append(float(rate / plant.input_gain(x)))
    return float(np.max(np.abs(torques)))


def actuator_summary(
    norms: np.ndarray, times: np.ndarray, bound: float, radius_range: tuple[float, float]
) -> dict[str, Any]:
    """The smallest |e(0)| at which the bound is lost, and the largest held below it."""
    failing = ~(times <= bound)
    if not failing.any():
        return {"first_lost": None, "held_up_to": float(norms.max()), "lost_states": 0}
    first = float(norms[failing].min())
    below = norms[~failing & (norms < first)]
    return {
        "first_lost": first,
        "held_up_to": float(below.max()) if below.size else None,
        "lost_states": int(failing.sum()),
    }


def actuator_figure(config: RobustnessConfig, data: dict[str, Any], bound: float, path: Path):
    """Settling time against |e(0)| per u_max, one panel per pair: each state faint, and the
    worst settling time of the states up to each |e(0)| as a line."""
    rows, cols = len(config.controllers), len(config.approximators)
    fig, axes = plt.subplots(
        rows, cols, figsize=(7.2 * cols, 4.0 * rows), layout="constrained", squeeze=False
    )
    top = config.t1 - config.confirm
    ceiling = top * 1.1
    first_groups = data["pairs"][key(pairs(config)[0])]["groups"]
    finite_limits = [g["limit"] for g in first_groups if math.isfinite(g["limit"])]
    cmap = plt.get_cmap("plasma")
    colours: dict[float, Any] = {
        limit: cmap(0.85 * i / max(1, len(finite_limits) - 1))
        for i, limit in enumerate(finite_limits)
    }
    colours[math.inf] = "k"
    for r, controller in enumerate(config.controllers):
        for c, approximator in enumerate(config.approximators):
            ax: Axes = axes[r][c]
            for group in data["pairs"][key((controller, approximator))]["groups"]:
                limit = group["limit"]
                norms = np.asarray(group["initial_error_norm"])
                times = np.asarray(group["settling_time"])
                order = np.argsort(norms)
                norms, times = norms[order], times[order]
                shown = np.where(np.isfinite(times), times, ceiling)
                colour = colours[limit]
                name = "none" if not math.isfinite(limit) else f"{limit:.3g} N m"
                held = group["first_lost"]
                note = "never (held)" if held is None else f"{held:.2g}"
                ax.plot(norms, shown, ".", color=colour, ms=3, alpha=0.5)
                ax.step(
                    norms,
                    np.maximum.accumulate(shown),
                    where="post",
                    color=colour,
                    lw=1.6,
                    label=f"{name}: {note}",
                )
            ax.axhline(bound, color="k", ls="--", lw=1)
            ax.axhline(top, color="0.6", lw=0.8)
            ax.set_xscale("log")
            ax.set_ylim(0, ceiling * 1.04)
            not_settled_ticks(ax, top, ceiling)
            ax.set_xlim(config.radius_range)
            ax.set_xlabel("initial error $|(e(0), \\dot e(0))|$  (rad, rad/s)")
            ax.set_ylabel("settling time (s)")
            ax.set_title(
                f"{label((controller, approximator))}: N = {config.radius_states} per $u_{{max}}$",
                fontsize=9,
            )
            ax.grid(alpha=0.3, which="both")
            ax.legend(
                fontsize=7,
                loc="upper left",
                bbox_to_anchor=(1.01, 1.0),
                title="$u_{max}$: bound lost from |e(0)| =",
                title_fontsize=7,
            )
    fig.suptitle(
        f"Actuator saturation |u| ≤ $u_{{max}}$: settling time of |e| < {config.tolerance:g}; "
        "dots: states, lines: worst of the states up to each |e(0)|\n"
        f"dashed: $T_1 + T_2$ = {bound:g} s (PT-NTSMC's; the fixed-time SMC has none); "
        f"n.s./div.: not settled with {config.confirm:g} s in band by {config.t1:g} s, or "
        "diverged",
        fontsize=10,
    )
    fig.savefig(path, dpi=130)
    plt.close(fig)


# ----------------------------------------------------------------------------- 4. sampling


def effective_period(period: np.ndarray, dt: float) -> np.ndarray:
    """The sample period the loop runs (`SampledData.hold_steps`: the nearest multiple)."""
    return np.maximum(1.0, np.round(np.asarray(period) / dt)) * dt


def run_sampling(config: RobustnessConfig, bound: float) -> dict[str, Any]:
    """Settling time, chattering and residual error against the sample period, per pair."""
    low, high = config.period_range
    points, repeats = config.period_points, config.period_states
    dt, t1 = config.sampling_dt, config.sampling_t1
    sampler = pt.ScenarioSampler(
        box_sampler(config),
        pt.ParameterSampler(
            (pt.ParameterRange("sampling.period", low, high, log=True),),
            design="grid",
            points=points,
            repeats=repeats,
        ),
    )
    n = points * repeats
    out: dict[str, Any] = {"pairs": {}}
    for pair in pairs(config):
        base = pt.paper_example(*pair)
        system = eqx.tree_at(
            lambda loop: loop.sampling, base, pt.SampledData(period=dt), is_leaf=lambda x: x is None
        )
        result, elapsed = timed(
            f"sampling {key(pair)} ({n} scenarios)",
            lambda system=system: run_sweep(config, system, sampler, n, t1=t1, dt=dt),
        )
        times = confirmed(result, t1, config.confirm)
        requested = grid_values(result, "sampling.period", repeats)
        periods = effective_period(requested, dt)
        cells = []
        for i in range(points):
            rows = slice(i * repeats, (i + 1) * repeats)
            chattering = result.chattering[rows]
            cells.append(
                {
                    **worst(times[rows], result.diverged[rows]),
                    "chattering_median": float(np.nanmedian(chattering))
                    if np.isfinite(chattering).any()
                    else None,
                    "chattering_max": float(np.nanmax(chattering))
                    if np.isfinite(chattering).any()
                    else None,
                }
            )
        residual, elapsed_simulate = timed(
            f"sampling {key(pair)} simulate ({len(periods)} x {len(config.residual_states)})",
            lambda system=system, periods=periods: residuals(config, system, periods),
        )
        out["pairs"][key(pair)] = {
            "slopes": growth_slopes(periods, cells, residual, bound),
            "requested_periods": requested,
            "periods": periods,
            "cells": cells,
            "settling_time": times,
            "raw_settling_time": result.settling_time,
            "chattering": result.chattering,
            "diverged": result.diverged,
            "residual": residual,
            "first_lost": next(
                (
                    {"period": float(p), "status": status(cell, bound), "worst": cell["worst"]}
                    for p, cell in zip(periods, cells, strict=True)
                    if lost(cell, bound)
                ),
                None,
            ),
            "wall_time_s": elapsed + elapsed_simulate,
        }
    return out


def growth_slopes(
    periods: np.ndarray, cells: list[dict[str, Any]], residual: dict, bound: float
) -> dict[str, Any] | None:
    """Log-log slopes of the residual max |e| and of the median chattering against Ts, over
    the periods where the bound holds (None with fewer than three)."""
    errors = np.asarray(residual["max_abs_error_worst"], dtype=float)
    chattering = np.array(
        [np.nan if c["chattering_median"] is None else c["chattering_median"] for c in cells]
    )
    use = np.array([not lost(c, bound) for c in cells]) & np.isfinite(errors)
    use &= np.isfinite(chattering) & (errors > 0)
    if use.sum() < 3:
        return None
    x = np.log(periods[use])

    def fit(values: np.ndarray) -> dict[str, float]:
        y = np.log(values[use])
        slope, intercept = np.polyfit(x, y, 1)
        residual_ = y - (slope * x + intercept)
        r2 = 1.0 - float(np.sum(residual_**2)) / float(np.sum((y - y.mean()) ** 2))
        return {"slope": float(slope), "r2": r2}

    return {"periods": int(use.sum()), "residual": fit(errors), "chattering": fit(chattering)}


def residuals(config: RobustnessConfig, system: pt.ClosedLoop, periods: np.ndarray) -> dict:
    """From `simulate` of ``config.residual_states``: max |e| and the total variation of u per
    second over the last ``residual_window`` seconds, per period (max and mean over states)."""
    dt, t1, window = config.sampling_dt, config.sampling_t1, config.residual_window
    max_error, variation = [], []
    for period in periods:
        loop = eqx.tree_at(lambda loop: loop.sampling, system, pt.SampledData(period=float(period)))
        errors, rates = [], []
        for x0 in config.residual_states:
            response = pt.simulate(
                loop,
                x0,
                t1=t1,
                dt=dt,
                save_every=1,
                throw=False,
                discretisation=config.discretisation,
            )
            time_ = np.asarray(response.time)
            tail = time_ >= t1 - window - 1e-12
            e = np.asarray(response.tracking_error)[tail]
            u = np.asarray(response.inputs)[tail]
            ok = bool(response.successful) and np.all(np.isfinite(e))
            errors.append(float(np.max(np.abs(e))) if ok else math.nan)
            rates.append(float(np.sum(np.abs(np.diff(u)))) / window if ok else math.nan)
        max_error.append(errors)
        variation.append(rates)
    errors_ = np.asarray(max_error)
    rates_ = np.asarray(variation)
    return {
        "states": [list(x) for x in config.residual_states],
        "max_abs_error": errors_,
        "control_variation_per_s": rates_,
        "max_abs_error_worst": np.max(errors_, axis=1),
        "control_variation_per_s_mean": np.mean(rates_, axis=1),
    }


def sampling_figure(config: RobustnessConfig, data: dict[str, Any], bound: float, path: Path):
    """Four panels against Ts: worst settling time, residual max |e|, chattering over the
    horizon (sweep) and over the last window (simulate)."""
    fig, grid = plt.subplots(2, 2, figsize=(11.5, 8.0), layout="constrained")
    axes = [grid[0][0], grid[0][1], grid[1][0], grid[1][1]]
    top = config.sampling_t1 - config.confirm
    ceiling = top * 1.1
    for k, pair in enumerate(pairs(config)):
        entry = data["pairs"][key(pair)]
        periods = np.asarray(entry["periods"])
        colour, marker = COLOURS[pair], MARKERS[pair[1]]
        style = {"color": colour, "marker": marker, "ms": 4, "label": label(pair)}
        values = np.array([cell["worst"] for cell in entry["cells"]])
        finite = np.isfinite(values)
        axes[0].plot(periods, np.where(finite, values, np.nan), **style)
        axes[0].scatter(
            periods[~finite],
            np.full((~finite).sum(), ceiling + 0.03 * top * k),
            color=colour,
            marker="x",
            s=30,
            zorder=3,
        )
        residual = entry["residual"]
        axes[1].plot(periods, np.asarray(residual["max_abs_error_worst"], dtype=float), **style)
        chattering = np.array(
            [
                np.nan if cell["chattering_median"] is None else cell["chattering_median"]
                for cell in entry["cells"]
            ]
        )
        axes[2].plot(periods, chattering, **style)
        rate = np.asarray(residual["control_variation_per_s_mean"], dtype=float)
        axes[3].plot(periods, rate, **style)
    axes[0].axhline(bound, color="k", ls="--", lw=1, label=f"$T_1 + T_2$ = {bound:g} s")
    axes[0].axhline(top, color="0.6", lw=0.8)
    axes[0].set_ylim(0, ceiling + 0.03 * top * len(pairs(config)) + 0.02 * top)
    not_settled_ticks(axes[0], top, ceiling)
    axes[0].set_ylabel("worst settling time (s)")
    axes[0].set_title(
        f"settling of |e| < {config.tolerance:g}, N = {config.period_states} box states per "
        "$T_s$ (n.s./div.: not settled or diverged)",
        fontsize=9,
    )
    axes[1].axhline(
        config.tolerance, color="k", ls="--", lw=1, label=f"band {config.tolerance:g} rad"
    )
    axes[1].set_yscale("log")
    axes[1].set_ylabel(f"max |e| over the last {config.residual_window:g} s (rad)")
    axes[1].set_title(
        f"residual error: worst of {len(config.residual_states)} simulated states", fontsize=9
    )
    axes[2].set_yscale("log")
    axes[2].set_ylabel("total variation of u over the horizon (N m)")
    axes[2].set_title(
        f"chattering: median of N = {config.period_states} box states (sweep)", fontsize=9
    )
    axes[3].set_yscale("log")
    axes[3].set_ylabel(
        f"total variation of u per second, last {config.residual_window:g} s (N m/s)"
    )
    axes[3].set_title(
        f"chattering after settling: mean of {len(config.residual_states)} simulated states",
        fontsize=9,
    )
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlabel("sample period $T_s$ (s)")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7, loc="center left")
    axes[1].legend(fontsize=7, loc="upper left")
    fig.suptitle(
        f"Sampled-data control, zero-order hold: integration step dt = {config.sampling_dt:g} s, "
        f"horizon {config.sampling_t1:g} s, $T_s$ a multiple of dt",
        fontsize=10,
    )
    fig.savefig(path, dpi=130)
    plt.close(fig)


# ------------------------------------------------------------------------------- the page


def mismatch_text(config: RobustnessConfig, data: dict[str, Any], bound: float) -> list[str]:
    """The paragraph and table of figure 1."""
    m0, l0 = data["nominal"]["mass"], data["nominal"]["length"]
    f = config.mismatch_factor
    parts = []
    for pair in pairs(config):
        s = data["pairs"][key(pair)]["summary"]
        near = s["nearest_lost"]
        if near is None:
            where = "keeps the bound in every cell"
        else:
            cells = "; ".join(
                f"m ×{c['mass_ratio']:.3g} with l ×{c['length_ratio']:.3g}" for c in near["cells"]
            )
            where = (
                f"keeps it in {s['held_cells']}/{s['cells']} cells and first loses it at a "
                f"mismatch of ×{near['factor']:.3g} ({cells})"
            )
        parts.append(f"{label(pair)} {where}")
    lines = [
        "![Worst settling time per cell of true mass and length](" + "{figures}/mismatch.png)",
        "",
        f"Each cell is the worst settling time of {config.mismatch_states} initial states from "
        f"the default box, on the true arm with mass and length from ×{1 / f:g} to ×{f:g} of "
        f"the model's (m0 = {m0:g} kg, l0 = {l0:g} m, the dashed cell; "
        f"{config.mismatch_points}×{config.mismatch_points} cells on log axes) while the "
        f"controller keeps the nominal model; hatched cells settled above T1 + T2 = {bound:g} s, "
        f"grey ones did not settle, black ones diverged. " + "; ".join(parts) + ".",
        "",
        "First loss along the axes through the nominal arm (the other parameter nominal); "
        "“held” means the bound holds up to the end of the range:",
        "",
        "| controller, model | nominal arm | lighter | heavier | shorter | longer |",
        "|---|---|---|---|---|---|",
    ]
    for pair in pairs(config):
        s = data["pairs"][key(pair)]["summary"]
        axes = s["axes"]

        def cell(entry, unit):
            if entry is None:
                return "held"
            return f"{entry['value']:.3g} {unit} (×{entry['ratio']:.3g}): {seconds(entry['worst'])}"

        lines.append(
            f"| {label(pair)} | {seconds(s['nominal']['worst'])} "
            f"| {cell(axes['mass_below'], 'kg')} | {cell(axes['mass_above'], 'kg')} "
            f"| {cell(axes['length_below'], 'm')} | {cell(axes['length_above'], 'm')} |"
        )
    products = []
    for pair in pairs(config):
        product = data["pairs"][key(pair)]["summary"]["product"]
        if pair[1] != "exact" or product is None:
            continue
        products.append(
            f"for {label(pair)} they all have m·l between ×{product['held_low']:.3g} and "
            f"×{product['held_high']:.3g} of m0·l0, and {product['held_inside']} of the "
            f"{product['cells_inside']} cells in that range keep it"
        )
    if products:
        lines += [
            "",
            "With the exact model the cells that keep the bound lie along a diagonal: "
            + "; ".join(products)
            + ". The exact model is that of the nominal arm: the law cancels f_nom and divides "
            "by g_nom, so with I = m l²/3 of the true arm the "
            "[lumped disturbance](theory.md#the-lumped-disturbance) is, besides the friction, "
            "f − (g/g_nom) f_nom = g0 cos(x1) (m0 l0 − m l)/I plus (g/g_nom − 1) times the rest "
            "of the law (ẍd minus the surface's rate terms and the reaching law); the damping "
            "cancels and the gravity part vanishes on m l = m0 l0, the diagonal of the map. The "
            "ENN adapts f̂ online to the true arm, lumped term included.",
        ]
    checks = {key(p): data["pairs"][key(p)]["step_check"] for p in pairs(config)}
    first = next((c for c in checks.values() if c is not None), None)
    if first is None:
        return lines

    def outcome(cell: dict[str, Any], chattering: float | None) -> str:
        kind = status(cell, bound)
        text = seconds(cell["worst"]) if kind in ("held", "over") else kind
        return f"{text} (median chattering {number(chattering)} N m)"

    lines += [
        "",
        f"Why dt = {first['dt']:g} s: the lightest, shortest cell (m = {first['mass']:.3g} kg, "
        f"l = {first['length']:.3g} m) has an input gain g = 1/I "
        f"{first['input_gain_ratio']:g} times the model's, and explicit Euler at the sweeps' "
        f"usual {first['coarse_dt']:g} s cannot follow a loop that much faster. The same "
        f"{config.mismatch_states} states, worst settling time at both steps:",
        "",
        f"| controller, model | dt = {first['dt']:g} s | dt = {first['coarse_dt']:g} s |",
        "|---|---|---|",
    ]
    for pair in pairs(config):
        check = checks[key(pair)]
        if check is None:
            continue
        lines.append(
            f"| {label(pair)} | {outcome(check['cell'], check['chattering_median'])} "
            f"| {outcome(check['coarse_cell'], check['coarse_chattering_median'])} |"
        )
    return lines


def disturbance_text(config: RobustnessConfig, data: dict[str, Any], bound: float) -> list[str]:
    """The paragraph and table of figure 2."""
    low, high = config.amplitude_range
    any_entry = next(iter(data["pairs"].values()))
    parts = []
    for pair in pairs(config):
        entry = data["pairs"][key(pair)]
        first = entry["first_lost"]
        if first is None:
            parts.append(f"{label(pair)} keeps it up to {high:g} rad/s²")
        else:
            parts.append(
                f"{label(pair)} first loses it at {first['amplitude']:.3g} rad/s² "
                f"({first['over_margin']:.3g}× the margin)"
            )
    lines = [
        "![Worst settling time against the disturbance amplitude](" + "{figures}/disturbance.png)",
        "",
        f"A {config.disturbance_frequency:g} Hz sinusoid is added to the arm's acceleration on "
        f"top of the friction, its amplitude on {config.amplitude_points} log-spaced values from "
        f"{low:g} to {high:g} rad/s², and each point is the worst settling time of "
        f"{config.amplitude_states} initial states from the box; the dotted line is the margin "
        f"{GAIN_NAMES['ptntsmc']} − ℓ = {any_entry['switching_gain']:g} − "
        f"{any_entry['friction_bound']:.3g} = {any_entry['margin']:.3g} rad/s² left by the "
        "friction's bound, beyond which "
        "[(39)-(40)](theory.md#with-approximation-error-and-disturbance) no longer guarantee "
        f"the reaching phase, and the dashed one T1 + T2 = {bound:g} s. "
        + "; ".join(parts)
        + ": the condition of (39)-(40) is sufficient, not necessary.",
        "",
        "| controller, model | margin (rad/s²) | last amplitude held (rad/s²) "
        "| first amplitude lost (rad/s²) | × margin | worst there | held again above |",
        "|---|---|---|---|---|---|---|",
    ]
    for pair in pairs(config):
        entry = data["pairs"][key(pair)]
        first = entry["first_lost"]
        if first is None:
            lines.append(f"| {label(pair)} | {entry['margin']:.3g} | {high:g} | – | – | – | – |")
            continue
        again = ", ".join(f"{a:.3g}" for a in first["held_again_above"]) or "none"
        lines.append(
            f"| {label(pair)} | {entry['margin']:.3g} | {number(first['last_held_before'])} "
            f"| {first['amplitude']:.3g} | {first['over_margin']:.3g} "
            f"| {seconds(first['worst'])} | {again} |"
        )
    return lines


def actuator_text(config: RobustnessConfig, data: dict[str, Any], bound: float) -> list[str]:
    """The paragraph and table of figure 3."""
    low, high = config.radius_range
    groups0 = data["pairs"][key(pairs(config)[0])]["groups"]
    limits = [g["limit"] for g in groups0]
    names = ["none" if not math.isfinite(v) else f"{v:.3g}" for v in limits]
    parts = []
    for pair in pairs(config):
        values = []
        for group in data["pairs"][key(pair)]["groups"]:
            if group["first_lost"] is None:
                values.append(f"every state ({group['held_up_to']:.3g})")
            elif group["held_up_to"] is None:
                values.append("–")
            else:
                values.append(f"{group['held_up_to']:.3g}")
        parts.append(f"{label(pair)}: {', '.join(values)}")
    torque = data["reference_torque"]
    finite = [v for v in limits if math.isfinite(v)]
    below = [f"{v:g}" for v in finite if v < torque]
    reference = (
        f". u_max = {', '.join(below)} N m is below the {torque:.3g} N m that following the "
        "reference alone takes, friction included"
        if below
        else ""
    )
    lines = [
        "![Settling time against the initial error per actuator limit]("
        + "{figures}/actuator.png)",
        "",
        f"Each point is one of {config.radius_states} initial tracking errors per limit, "
        f"|(e(0), e'(0))| log-uniform over [{low:g}, {high:g}) with uniform direction, under "
        f"|u| ≤ u_max for u_max = {', '.join(names[:-1])} N m and none; with a saturated input "
        "the reaching phase is bounded by what u_max can accelerate, so no controller settles "
        "from arbitrarily large errors in fixed time. The largest |e(0)| up to which every "
        f"state keeps the bound, for u_max = {', '.join(names)} (–: lost from the smallest "
        "error drawn): " + "; ".join(parts) + reference + ".",
        "",
        "Per u_max (N m): the largest |e(0)| up to which every state kept the bound, and in "
        "brackets the smallest |e(0)| at which it was lost:",
        "",
        "| controller, model | " + " | ".join(f"u_max = {n}" for n in names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for pair in pairs(config):
        cells = []
        for group in data["pairs"][key(pair)]["groups"]:
            if group["first_lost"] is None:
                cells.append(f"all, up to {group['held_up_to']:.3g}")
            else:
                held = group["held_up_to"]
                cells.append(
                    f"none (lost at {group['first_lost']:.3g}, the smallest drawn)"
                    if held is None
                    else f"{held:.3g} (lost at {group['first_lost']:.3g})"
                )
        lines.append(f"| {label(pair)} | " + " | ".join(cells) + " |")
    return lines


def sampling_text(config: RobustnessConfig, data: dict[str, Any], bound: float) -> list[str]:
    """The paragraph and table of figure 4."""
    entry0 = data["pairs"][key(pairs(config)[0])]
    periods = np.asarray(entry0["periods"])
    parts = []
    for pair in pairs(config):
        entry = data["pairs"][key(pair)]
        cells, residual = entry["cells"], entry["residual"]["max_abs_error_worst"]
        first = entry["first_lost"]
        held = (
            f"keeps the bound at every Ts (worst {seconds(max(c['worst'] for c in cells))})"
            if first is None
            else f"loses it from Ts = {first['period']:g} s ({first['status']})"
        )
        slopes = entry["slopes"]
        fits = []
        if slopes is not None:
            for name in ("residual", "chattering"):
                if slopes[name]["r2"] >= config.slope_r2:
                    fits.append(f"{name} ∝ Ts^{slopes[name]['slope']:.2f}")
        growth = (
            f" (over the {slopes['periods']} Ts where the bound holds, {', '.join(fits)})"
            if slopes is not None and fits
            else ""
        )
        parts.append(
            f"{label(pair)} {held}, its residual max |e| goes from {number(residual[0])} to "
            f"{number(residual[-1])} rad and its chattering from "
            f"{number(cells[0]['chattering_median'])} to {number(cells[-1]['chattering_median'])} "
            f"N m{growth}"
        )
    lines = [
        "![Settling time, residual error and chattering against the sample period]("
        + "{figures}/sampling.png)",
        "",
        f"The controller runs every Ts = {', '.join(f'{p:g}' for p in periods)} s (the nearest "
        f"multiples of the integration step dt = {config.sampling_dt:g} s to "
        f"{config.period_points} log-spaced values) and holds its input in between; the panels "
        f"show the worst settling time of {config.period_states} box states, the largest |e| "
        f"over the last {config.residual_window:g} s of {config.sampling_t1:g} s simulated from "
        f"{len(config.residual_states)} states (the paper's x(0) first), the total "
        "variation of u over the horizon (the sweep's chattering, median over the states) and "
        "that of the simulated states' last "
        f"{config.residual_window:g} s per second. From Ts = {periods[0]:g} to {periods[-1]:g} s, "
        + "; ".join(parts)
        + ".",
        "",
        "Each cell: worst settling time / residual max \\|e\\| (rad) / chattering (N m).",
        "",
        "| Ts (s) | " + " | ".join(label(p) for p in pairs(config)) + " |",
        "|---|" + "---|" * len(pairs(config)),
    ]
    for i, period in enumerate(periods):
        cells = []
        for pair in pairs(config):
            entry = data["pairs"][key(pair)]
            cell = entry["cells"][i]
            residual = entry["residual"]["max_abs_error_worst"][i]
            kind = status(cell, bound)
            settling = seconds(cell["worst"]) if kind in ("held", "over") else kind
            cells.append(f"{settling} / {number(residual)} / {number(cell['chattering_median'])}")
        lines.append(f"| {period:g} | " + " | ".join(cells) + " |")
    return lines


def write_page(
    config: RobustnessConfig,
    results: dict[str, Any],
    bound: float,
    page: Path,
    figures: Path,
    wall_time: float,
    cpu_time: float,
    quick: bool,
) -> None:
    """The docs page, every number filled in from ``results``."""
    relative = Path(os.path.relpath(figures / "robustness", page.parent)).as_posix()
    json_path = Path(os.path.relpath(figures / "robustness.json", ROOT)).as_posix()
    sections = [
        ("mismatch", "Model mismatch", mismatch_text),
        ("disturbance", "A disturbance beyond the margin", disturbance_text),
        ("actuator", "Actuator saturation", actuator_text),
        ("sampling", "Sampled-data control", sampling_text),
    ]
    lines = [
        "# Robustness",
        "",
        "<!-- Written by experiments/robustness.py: edit the script, not this page. -->",
        "",
        "Where does the predefined bound T1 + T2 of [(24)](theory.md#the-predefined-bound) stop "
        "holding? It is proved for the ideal loop: an exact model, a disturbance within the "
        "margin of (39)-(40), an unbounded input applied continuously. Each section below "
        "departs from one of these on the paper's arm with its friction, for PT-NTSMC (24) "
        "and the fixed-time SMC (50)-(51), each with the exact model (`fhat = f` of the "
        "*nominal* arm) and with the paper's ENN. A varied plant parameter changes the true "
        "arm only; the controller's model stays nominal "
        "([Theory: scenarios](theory.md#scenarios)), "
        "so a mismatch acts as the [lumped disturbance](theory.md#the-lumped-disturbance). The "
        "fixed-time SMC has no predefined bound of its own: it is compared with the same "
        f"T1 + T2 = {bound:g} s line.",
        "",
        f"Produced by `python experiments/robustness.py` ({wall_time / 60:.1f} minutes of wall "
        f"time, {cpu_time / 60:.1f} of CPU time, on two shared CPU cores; configuration "
        f"`RobustnessConfig`, saved with every number of the figures in `{json_path}`). "
        f"Settling time: of the band |e| < {config.tolerance:g} rad, "
        f"explicit Euler at dt = {config.dt:g} s over {config.t1:g} s (sections 1-3) and at "
        f"dt = {config.sampling_dt:g} s over {config.sampling_t1:g} s (section 4); a state "
        f"counts as settled only if |e| stays in the band for at least the last "
        f"{config.confirm:g} s of the horizon (a settling time closer to the end means e was "
        "still leaving the band, as a periodic disturbance makes it). A group of states loses "
        "the bound when its worst settling time exceeds T1 + T2 or one of them did not settle "
        "or diverged. Initial plant states of sections 1, 2 and 4: uniform in the box "
        f"x1 × x2 = {list(config.box[0])} × {list(config.box[1])} (the ENN's box), seed "
        f"{config.seed}."
        + (
            ""
            if math.isclose(config.dt, config.coarse_dt)
            else f" The step of sections 1-3 is dt = {config.dt:g} s rather than the sweeps' "
            f"usual {config.coarse_dt:g} s, for the reason measured at the end of section 1."
        ),
    ]
    if quick:
        lines += [
            "",
            "!!! warning",
            "    A `--quick` smoke run: tiny sizes, the numbers mean nothing.",
        ]
    for index, (name, title, text) in enumerate(sections, start=1):
        body = text(config, results[name], bound)
        lines += ["", f"## {index}. {title}", ""]
        lines += [line.replace("{figures}", relative) for line in body]
    page.parent.mkdir(parents=True, exist_ok=True)
    page.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------- main


def main() -> None:
    """Parse the options, run the four parts, write the figures, the JSON and the page."""
    assert __doc__ is not None
    defaults = RobustnessConfig()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=defaults.figures, help="folder of figures and JSON")
    parser.add_argument("--docs", default=defaults.docs_page, help="the docs page to write")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke run")
    parser.add_argument(
        "--workers", type=int, default=defaults.workers, help="worker processes for big sweeps"
    )
    args = parser.parse_args()
    config = dataclasses.replace(
        defaults, figures=args.out, docs_page=args.docs, workers=args.workers or None
    )
    if args.quick:
        config = dataclasses.replace(config, **QUICK)
    start, cpu_start = time.perf_counter(), time.process_time()
    figures = ROOT / config.figures
    (figures / "robustness").mkdir(parents=True, exist_ok=True)
    bound = predefined_bound()
    results: dict[str, Any] = {}
    timings: dict[str, float] = {}
    for name, run, draw in (
        ("mismatch", run_mismatch, mismatch_figure),
        ("disturbance", run_disturbance, disturbance_figure),
        ("actuator", run_actuator, actuator_figure),
        ("sampling", run_sampling, sampling_figure),
    ):
        print(f"{name}:", flush=True)
        part_start = time.perf_counter()
        results[name] = run(config, bound)
        draw(config, results[name], bound, figures / "robustness" / f"{name}.png")
        timings[name] = time.perf_counter() - part_start
    wall_time = time.perf_counter() - start
    cpu_time = time.process_time() - cpu_start
    write_page(
        config, results, bound, ROOT / config.docs_page, figures, wall_time, cpu_time, args.quick
    )
    summary = {
        "config": to_json(dataclasses.asdict(config)),
        "quick": args.quick,
        "predefined_bound": bound,
        "conventions": {
            "settling_time": (
                f'seconds; "inf" where not settled: the sweep\'s settling time was inf or left '
                f"less than confirm = {config.confirm:g} s of the horizon in the band"
            ),
            "raw_settling_time": "the sweep's own settling time",
            "cells": "worst settling time of a group of states, with not_settled/diverged counts",
        },
        "results": to_json(results),
        "timings_s": timings,
        "wall_time_s": time.perf_counter() - start,
        "cpu_time_s": cpu_time,
    }
    write_json(figures / "robustness.json", summary)
    print(f"wrote {config.docs_page} and {figures / 'robustness'} in {wall_time:.0f} s")


if __name__ == "__main__":
    main()
