"""The integrator against the controller: explicit and implicit reaching laws, located
settling times, windup under saturation.

The experiment of docs/numerics.md. On the paper's loop (the arm with its friction, the
reference and initial state of the paper), for PT-NTSMC (24) and the fixed-time SMC (50)-(51),
each with the exact model and with the ENN, and for each step ``dt`` of ``steps``:

1. ``steps``: one `ptsmc_jax.simulate` per (controller, model, discretisation, dt): the
   located settling time, the residual ``max |e|`` over the last ``residual_window`` seconds
   (on samples every millisecond, or every step where the step is coarser), the sliding
   chattering ``chattering_sliding`` (total variation of u from ``T1 + T2``), and, for the
   exact model, the largest difference of ``e`` from a ``reference_dt`` run at the
   comparison instants (every ``compare_every`` seconds); log-log slopes fitted per series;
2. ``mismatch``: the model-mismatch map of docs/robustness.md (experiments/robustness.py,
   part 1) at ``mismatch_dt`` with the implicit law, against the page's explicit map at its
   ``2.5e-4``, both run here, same cells and wall times;
   ``speed``: the same sweeps again for their compile and run times apart;
3. ``sampling``: the sampled-data part of docs/robustness.md (part 4) with the implicit law,
   whose step is then the sample period;
4. ``windup``: the ENN at an actuator limit of ``windup_limit`` N m, without and with
   ``anti_windup = "freeze"``: the estimate's range and the settling time.

It writes ``OUT/numerics/*.png``, ``OUT/numerics.json`` (this configuration and every number)
and the page ``docs/numerics.md``. Finished parts are kept in ``OUT/numerics.json`` as they
finish; a rerun with the same configuration reuses them (``--fresh`` recomputes).

Usage: ``python experiments/numerics.py [--out docs/figures] [--docs docs/numerics.md]
[--parts steps,frictionless,windup,mismatch,speed,sampling] [--fresh]``. Sized to about 15
minutes on two shared CPU cores.
"""

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import ptsmc_jax as pt  # noqa: E402
from ptsmc_jax._execute import to_json, write_json  # noqa: E402 (the one JSON encoder)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
import robustness  # noqa: E402 (parts 2 and 3 rerun its parts 1 and 4)

LABELS = robustness.LABELS
APPROXIMATOR_LABELS = robustness.APPROXIMATOR_LABELS
DISCRETISATIONS = ("explicit", "implicit")
STYLES = {"explicit": {"ls": "--", "marker": "o"}, "implicit": {"ls": "-", "marker": "s"}}
COLOURS = {"ptntsmc": "C0", "fixed_time": "C1"}


@dataclasses.dataclass(frozen=True)
class NumericsConfig:
    """Everything the experiment runs; saved into ``OUT/numerics.json``."""

    controllers: tuple[str, ...] = ("ptntsmc", "fixed_time")
    approximators: tuple[str, ...] = ("exact", "enn")
    #: Integration steps of part 1 (each divides ``compare_every`` and 1 ms or is a multiple).
    steps: tuple[float, ...] = (1e-5, 5e-5, 1e-4, 5e-4, 1e-3, 5e-3, 1e-2)
    reference_dt: float = 1e-6
    reference_discretisation: str = "implicit"
    t1: float = 2.0
    tolerance: float = 1e-2
    residual_window: float = 0.5
    #: Where chattering_sliding starts: T1 + T2 of the PT-NTSMC, for both controllers.
    chattering_start: float = 1.0
    compare_every: float = 1e-2
    x0: tuple[float, float] = pt.PAPER_INITIAL_STATE
    frictionless_steps: tuple[float, ...] = (1e-4, 1e-3, 1e-2)
    #: The step of the implicit mismatch map (the page's explicit map runs at 2.5e-4).
    mismatch_dt: float = 1e-3
    windup_limit: float = 20.0
    windup_dt: float = 1e-4
    windup_t1: float = 3.0
    windup_states: tuple[tuple[float, float], ...] = (
        pt.PAPER_INITIAL_STATE,
        (1.5, 3.0),
        (-1.5, -3.0),
    )
    figures: str = "docs/figures"
    docs_page: str = "docs/numerics.md"


def fit_slope(x: np.ndarray, y: np.ndarray) -> dict[str, Any] | None:
    """Least-squares slope of log y against log x over the finite positive points (>= 3)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    use = np.isfinite(y) & (y > 0)
    if use.sum() < 3:
        return None
    lx, ly = np.log(x[use]), np.log(y[use])
    slope, intercept = np.polyfit(lx, ly, 1)
    residual = ly - (slope * lx + intercept)
    total = float(np.sum((ly - ly.mean()) ** 2))
    r2 = 1.0 - float(np.sum(residual**2)) / total if total > 0 else 1.0
    return {"slope": float(slope), "r2": r2, "points": int(use.sum())}


def one_run(config: NumericsConfig, controller: str, approximator: str, disc: str, dt: float):
    """One simulate: the metrics, the residual, e at the comparison instants, wall time."""
    system = pt.paper_example(controller, approximator)
    spacing = max(dt, 1e-3)
    save_every = max(1, round(spacing / dt))
    start = time.perf_counter()
    response = pt.simulate(
        system,
        config.x0,
        t1=config.t1,
        dt=dt,
        save_every=save_every,
        tolerance=config.tolerance,
        chattering_start=config.chattering_start,
        discretisation=disc,
        throw=False,
    )
    response.metrics.settling_time.block_until_ready()
    elapsed = time.perf_counter() - start
    times = np.asarray(response.time)
    e = np.asarray(response.tracking_error)
    tail = times >= config.t1 - config.residual_window - 1e-12
    ratio = config.compare_every / spacing
    pick = np.arange(0, times.size, max(1, round(ratio)))
    metrics = response.metrics
    return {
        "dt": dt,
        "successful": bool(response.successful),
        "settling_time": float(metrics.settling_time),
        "reaching_time": float(metrics.reaching_time),
        "chattering": float(metrics.chattering),
        "chattering_sliding": float(metrics.chattering_sliding),
        "residual": float(np.max(np.abs(e[tail]))) if np.all(np.isfinite(e)) else math.nan,
        "compare_times": times[pick],
        "compare_error": e[pick],
        "wall_time_s": elapsed,
    }


def run_steps(config: NumericsConfig, done: dict[str, Any], save) -> dict[str, Any]:
    """Part 1, each finished run saved at once (``done`` holds those of an earlier run)."""
    runs = done.setdefault("runs", {})
    references = done.setdefault("references", {})
    for controller in config.controllers:
        name = f"{controller}"
        if name not in references:
            print(f"  reference {controller} at dt = {config.reference_dt:g}", flush=True)
            references[name] = one_run(
                config, controller, "exact", config.reference_discretisation, config.reference_dt
            )
            save()
        for approximator in config.approximators:
            for disc in DISCRETISATIONS:
                for dt in config.steps:
                    run_key = f"{controller}/{approximator}/{disc}/{dt:g}"
                    if run_key in runs:
                        continue
                    runs[run_key] = one_run(config, controller, approximator, disc, dt)
                    print(f"  {run_key}: {runs[run_key]['wall_time_s']:.1f} s", flush=True)
                    save()
    done["series"] = series(config, runs, references)
    return done


def located_to_grid(value: float, dt: float) -> float:
    """The settling time as it was before it was located: the end of its step."""
    return math.ceil(value / dt - 1e-9) * dt if math.isfinite(value) else value


def series(config: NumericsConfig, runs: dict, references: dict) -> dict[str, Any]:
    """Per (controller, model, discretisation): the columns over dt and fitted slopes."""
    out: dict[str, Any] = {}
    steps = np.asarray(config.steps)
    for controller in config.controllers:
        reference = references[controller]
        for approximator in config.approximators:
            for disc in DISCRETISATIONS:
                rows = [runs[f"{controller}/{approximator}/{disc}/{dt:g}"] for dt in config.steps]
                column = lambda name, rows=rows: np.array([row[name] for row in rows], float)
                entry: dict[str, Any] = {
                    name: column(name)
                    for name in ("settling_time", "residual", "chattering_sliding", "wall_time_s")
                }
                entry["successful"] = [row["successful"] for row in rows]
                entry["quantised_settling_time"] = np.array(
                    [located_to_grid(row["settling_time"], row["dt"]) for row in rows]
                )
                if approximator == "exact":
                    errors = []
                    for row in rows:
                        ref_t = np.asarray(reference["compare_times"])
                        ref_e = np.asarray(reference["compare_error"])
                        t, e = np.asarray(row["compare_times"]), np.asarray(row["compare_error"])
                        n = min(t.size, ref_t.size)
                        assert np.allclose(t[:n], ref_t[:n], atol=1e-9), "comparison grids differ"
                        errors.append(float(np.max(np.abs(e[:n] - ref_e[:n]))))
                    entry["error"] = np.array(errors)
                    entry["settling_error"] = np.abs(
                        entry["settling_time"] - reference["settling_time"]
                    )
                    entry["quantised_settling_error"] = np.abs(
                        entry["quantised_settling_time"] - reference["settling_time"]
                    )
                # Slopes over the runs that settled (a diverged run has no order to fit).
                settled = np.isfinite(entry["settling_time"])
                entry["slopes"] = {
                    name: fit_slope(steps[settled], np.asarray(entry[name])[settled])
                    for name in (
                        "residual",
                        "chattering_sliding",
                        "error",
                        "settling_error",
                        "quantised_settling_error",
                    )
                    if name in entry
                }
                out[f"{controller}/{approximator}/{disc}"] = entry
    return out


def run_frictionless(config: NumericsConfig) -> dict[str, Any]:
    """The exact model on the arm without its friction: what is left of the chattering when
    no discontinuity is unknown to the controller."""
    out: dict[str, Any] = {}
    for controller in config.controllers:
        system = pt.paper_example(controller, "exact")
        arm = dataclasses.replace(system.plant, friction=pt.NoFriction())
        loop = dataclasses.replace(system, plant=arm)
        for disc in DISCRETISATIONS:
            for dt in config.frictionless_steps:
                response = pt.simulate(
                    loop,
                    config.x0,
                    t1=config.t1,
                    dt=dt,
                    save_every=None,
                    tolerance=config.tolerance,
                    chattering_start=config.chattering_start,
                    discretisation=disc,
                )
                out[f"{controller}/{disc}/{dt:g}"] = {
                    "settling_time": float(response.metrics.settling_time),
                    "chattering_sliding": float(response.metrics.chattering_sliding),
                }
    return out


def run_mismatch(config: NumericsConfig) -> dict[str, Any]:
    """Part 2: the robustness page's mismatch map, explicit at its step and implicit here."""
    base = robustness.RobustnessConfig(controllers=config.controllers)
    bound = robustness.predefined_bound()
    out: dict[str, Any] = {}
    for name, robustness_config in (
        ("explicit", base),
        (
            "implicit",
            dataclasses.replace(
                base, dt=config.mismatch_dt, coarse_dt=config.mismatch_dt, discretisation="implicit"
            ),
        ),
    ):
        print(f"  mismatch map, {name} at dt = {robustness_config.dt:g}", flush=True)
        data = robustness.run_mismatch(robustness_config, bound)
        out[name] = {
            "dt": robustness_config.dt,
            "pairs": {
                pair: {
                    "held": [
                        [not robustness.lost(c, bound) for c in row] for row in entry["cells"]
                    ],
                    "worst": [[c["worst"] for c in row] for row in entry["cells"]],
                    "wall_time_s": entry["wall_time_s"],
                }
                for pair, entry in data["pairs"].items()
            },
            "data": data,
        }
    comparison = {}
    for pair in out["explicit"]["pairs"]:
        a = np.asarray(out["explicit"]["pairs"][pair]["held"])
        b = np.asarray(out["implicit"]["pairs"][pair]["held"])
        comparison[pair] = {
            "held_explicit": int(a.sum()),
            "held_implicit": int(b.sum()),
            "same_cells": int((a == b).sum()),
            "cells": int(a.size),
            "only_explicit": int((a & ~b).sum()),
            "only_implicit": int((~a & b).sum()),
            "wall_time_explicit_s": out["explicit"]["pairs"][pair]["wall_time_s"],
            "wall_time_implicit_s": out["implicit"]["pairs"][pair]["wall_time_s"],
        }
    out["comparison"] = comparison
    return out


def run_speed(config: NumericsConfig) -> dict[str, Any]:
    """The mismatch map's sweeps again, for their compile and run times apart (the sweep's
    own ``meta``): what the coarser implicit step saves once compiled."""
    nominal = pt.paper_example("ptntsmc", "exact").plant
    assert isinstance(nominal, pt.SingleJointArm)
    m0, l0 = float(nominal.mass), float(nominal.length)
    out: dict[str, Any] = {}
    base = robustness.RobustnessConfig(controllers=config.controllers)
    for disc, dt in (("explicit", base.dt), ("implicit", config.mismatch_dt)):
        robustness_config = dataclasses.replace(base, dt=dt, discretisation=disc)
        factor, points, repeats = base.mismatch_factor, base.mismatch_points, base.mismatch_states
        ranges = (
            pt.ParameterRange("plant.mass", m0 / factor, m0 * factor, log=True),
            pt.ParameterRange("plant.length", l0 / factor, l0 * factor, log=True),
        )
        sampler = pt.ScenarioSampler(
            robustness.box_sampler(robustness_config),
            pt.ParameterSampler(ranges, design="grid", points=points, repeats=repeats),
        )
        for pair in robustness.pairs(robustness_config):
            result = robustness.run_sweep(
                robustness_config,
                pt.paper_example(*pair),
                sampler,
                repeats * points**2,
                t1=base.t1,
                dt=dt,
            )
            out[f"{disc}/{pair[0]}/{pair[1]}"] = {
                "dt": dt,
                "compile_time_s": result.meta.get("compile_time_s"),
                "run_time_s": result.meta.get("run_time_s"),
            }
            print(f"  speed {disc} {pair}: {out[f'{disc}/{pair[0]}/{pair[1]}']}", flush=True)
    return out


def run_sampling(config: NumericsConfig) -> dict[str, Any]:
    """Part 3: the sampled-data part of the robustness page with the implicit law."""
    robustness_config = robustness.RobustnessConfig(
        controllers=config.controllers, discretisation="implicit"
    )
    bound = robustness.predefined_bound()
    data = robustness.run_sampling(robustness_config, bound)
    path = ROOT / config.figures / "numerics" / "sampling.png"
    robustness.sampling_figure(robustness_config, data, bound, path)
    return data


def run_windup(config: NumericsConfig) -> dict[str, Any]:
    """Part 4: the ENN at an actuator limit without and with the frozen adaptive law."""
    out: dict[str, Any] = {}
    for controller in config.controllers:
        base = dataclasses.replace(
            pt.paper_example(controller, "enn"), actuator=pt.Actuator(config.windup_limit)
        )
        for anti_windup in ("none", "freeze"):
            rows = []
            for x0 in config.windup_states:
                response = pt.simulate(
                    dataclasses.replace(base, anti_windup=anti_windup),
                    x0,
                    t1=config.windup_t1,
                    dt=config.windup_dt,
                    save_every=10,
                    throw=False,
                )
                # The same state with x1 one ulp larger: how far rounding is amplified.
                nudged = (float(np.nextafter(x0[0], np.inf)), x0[1])
                perturbed = pt.simulate(
                    dataclasses.replace(base, anti_windup=anti_windup),
                    nudged,
                    t1=config.windup_t1,
                    dt=config.windup_dt,
                    save_every=None,
                    throw=False,
                )
                estimate = np.asarray(response.estimate)
                inputs = np.asarray(response.inputs)
                rows.append(
                    {
                        "x0": list(x0),
                        "successful": bool(response.successful),
                        "settling_time": float(response.metrics.settling_time),
                        "settling_time_one_ulp_away": float(perturbed.metrics.settling_time),
                        "estimate_min": float(np.min(estimate)),
                        "estimate_max": float(np.max(estimate)),
                        "saturated_fraction": float(
                            np.mean(np.abs(inputs) >= config.windup_limit * (1 - 1e-12))
                        ),
                    }
                )
            out[f"{controller}/{anti_windup}"] = rows
    return out


# ----------------------------------------------------------------------------------- figures


def steps_figure(config: NumericsConfig, data: dict[str, Any], path: Path) -> None:
    """Four panels against dt: sliding chattering, residual, error against the reference
    (exact model) and settling time."""
    steps = np.asarray(config.steps)
    fig, grid = plt.subplots(2, 2, figsize=(11.5, 8.0), layout="constrained")
    panels = [
        ("chattering_sliding", "total variation of u from T1 + T2 (N m)", True),
        ("residual", f"max |e| over the last {config.residual_window:g} s (rad)", True),
        ("error", f"max |e - e_ref| (dt_ref = {config.reference_dt:g} s), exact model", True),
        ("settling_time", "located settling time (s)", False),
    ]
    for ax, (name, ylabel, log) in zip(np.ravel(grid), panels, strict=True):
        for (controller_approx_disc), entry in data["series"].items():
            controller, approximator, disc = controller_approx_disc.split("/")
            if name not in entry:
                continue
            values = np.asarray(entry[name], dtype=float)
            ax.plot(
                steps,
                values,
                color=COLOURS[controller],
                alpha=1.0 if approximator == "exact" else 0.55,
                lw=1.2,
                ms=4,
                label=f"{LABELS[controller]}, {APPROXIMATOR_LABELS[approximator]}, {disc}",
                **STYLES[disc],
            )
        ax.set_xscale("log")
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("dt (s)")
        ax.set_ylabel(ylabel, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    np.ravel(grid)[0].legend(fontsize=7, ncol=1)
    fig.suptitle("Paper's loop, x(0) = (pi/6, 0): explicit (dashed) and implicit (solid)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def settling_figure(config: NumericsConfig, data: dict[str, Any], path: Path) -> None:
    """The located-settling convergence figure: |T_s(dt) - T_s(ref)| located and quantised."""
    steps = np.asarray(config.steps)
    fig, ax = plt.subplots(figsize=(7.0, 4.8), layout="constrained")
    for controller in config.controllers:
        for disc in DISCRETISATIONS:
            entry = data["series"][f"{controller}/exact/{disc}"]
            style: dict[str, Any] = dict(color=COLOURS[controller], ms=4, **STYLES[disc])
            ax.plot(
                steps,
                entry["settling_error"],
                label=f"{LABELS[controller]}, {disc}, located",
                **style,
            )
            ax.plot(
                steps,
                entry["quantised_settling_error"],
                color=COLOURS[controller],
                ls=":",
                marker="x" if disc == "explicit" else "+",
                ms=5,
                alpha=0.6,
                label=f"{LABELS[controller]}, {disc}, end of step (before)",
            )
    ax.plot(steps, steps, color="k", lw=0.8, label="one step")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("dt (s)")
    ax.set_ylabel(f"|settling time - reference at dt = {config.reference_dt:g} s| (s)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -------------------------------------------------------------------------------- main


def _decode(value: Any) -> Any:
    """JSON as written by ``write_json`` back to numbers (its non-finite floats are strings)."""
    if isinstance(value, dict):
        return {k: _decode(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v) for v in value]
    if isinstance(value, str) and value in ("inf", "-inf", "nan", "Infinity", "-Infinity", "NaN"):
        return float(value.replace("Infinity", "inf").replace("NaN", "nan"))
    return value


def load_done(path: Path, config: NumericsConfig, fresh: bool) -> dict[str, Any]:
    """The finished parts of an earlier run whose configuration agrees on every field it
    recorded (a field added since takes its default)."""
    if fresh or not path.exists():
        return {}
    stored = json.loads(path.read_text())
    current = json.loads(json.dumps(to_json(dataclasses.asdict(config))))
    previous = stored.get("config", {})
    if any(current.get(name) != value for name, value in previous.items()):
        print(f"{path}: another configuration; starting afresh", flush=True)
        return {}
    return _decode(stored.get("results", {}))


def main() -> None:
    assert __doc__ is not None
    defaults = NumericsConfig()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=defaults.figures)
    parser.add_argument("--docs", default=defaults.docs_page)
    parser.add_argument("--parts", default="steps,frictionless,windup,mismatch,speed,sampling")
    parser.add_argument("--fresh", action="store_true", help="ignore finished parts")
    parser.add_argument("--redo", default="", help="parts to recompute, comma-separated")
    args = parser.parse_args()
    config = dataclasses.replace(defaults, figures=args.out, docs_page=args.docs)
    figures = ROOT / config.figures
    (figures / "numerics").mkdir(parents=True, exist_ok=True)
    path = figures / "numerics.json"
    results = load_done(path, config, args.fresh)
    timings = results.setdefault("timings_s", {})

    def save() -> None:
        write_json(
            path,
            {"config": to_json(dataclasses.asdict(config)), "results": to_json(results)},
        )

    for part in args.parts.split(","):
        if part == "steps" and "series" in results.get("steps", {}):
            del results["steps"]["series"]  # recomputed from the runs
        if part in args.redo.split(","):
            results.pop(part, None)
        if part in results and part != "steps":
            print(f"{part}: done earlier, kept", flush=True)
            continue
        print(f"{part}:", flush=True)
        start = time.perf_counter()
        if part == "steps":
            results["steps"] = run_steps(config, results.setdefault("steps", {}), save)
        elif part == "frictionless":
            results["frictionless"] = run_frictionless(config)
        elif part == "mismatch":
            results["mismatch"] = run_mismatch(config)
        elif part == "speed":
            results["speed"] = run_speed(config)
        elif part == "sampling":
            results["sampling"] = run_sampling(config)
        elif part == "windup":
            results["windup"] = run_windup(config)
        else:
            raise SystemExit(f"unknown part {part!r}")
        timings[part] = timings.get(part, 0.0) + time.perf_counter() - start
        save()
    results = _decode(json.loads(path.read_text())["results"])
    if "steps" in results:
        steps_figure(config, results["steps"], figures / "numerics" / "steps.png")
        settling_figure(config, results["steps"], figures / "numerics" / "settling.png")
    if "mismatch" in results:
        implicit = dataclasses.replace(
            robustness.RobustnessConfig(controllers=config.controllers),
            dt=config.mismatch_dt,
            coarse_dt=config.mismatch_dt,
            discretisation="implicit",
        )
        robustness.mismatch_figure(
            implicit,
            results["mismatch"]["implicit"]["data"],
            robustness.predefined_bound(),
            figures / "numerics" / "mismatch.png",
        )
    print(f"wrote {path}", flush=True)


if __name__ == "__main__":
    main()
