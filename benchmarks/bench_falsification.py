"""Falsification of the predefined-time requirement: ptsmc_jax's ``worst_case`` against psy-taliro.

The same closed loop (``ptsmc_jax.paper_example(--controller, --approximator)``, fixed-step
Euler, float64), the same search space (the box of initial plant states ``--x1`` x ``--x2``)
and the same requirement, "from ``T1 + T2`` on, ``|e|`` stays below the band", written for
RTAMT as

    always[T1+T2, H] (abs(e) < band)

whose robustness is ``rho = min over t in [T1 + T2, H] of (band - |e(t)|)`` (negative:
falsified), searched for its minimum by:

* psy-taliro (``staliro.staliro``) with ``UniformRandom`` and with ``DualAnnealing``: its model
  is a ``staliro.model`` function that runs the toolkit's compiled single-trajectory rollout
  ``ptsmc_jax.simulate`` (``save_every=1``) and returns the trace of ``e``; its specification is
  psy-taliro's RTAMT one, ``staliro.specifications.rtamt.parse_dense`` (the discrete-time one
  rounds the sampling period to 0.01 s and fails at ``dt = 1e-3``). One evaluation at a time,
  in this process (psy-taliro's default);
* ``ptsmc_jax.worst_case`` with ``random``, ``sobol``, ``cmaes``, ``gradient`` and ``hybrid``
  (its stages split by the time limit): each batch of ``--batch-size`` candidates is one
  vmapped compiled rollout, rho computed online.

Every method gets the same wall-time budget, ``--seconds``: psy-taliro's model stops the run
(an exception out of ``staliro.staliro``) at the first evaluation after it, ``worst_case`` stops
at the first batch after it (``time_limit``). Everything is compiled before the clocks start
(one ``simulate`` call for psy-taliro; one short ``worst_case`` call per method for the
toolkit); the ``compile s`` column says what that cost, once per process. With
``--cache DIR`` both sides compile through JAX's persistent compilation cache in ``DIR``
(`ptsmc_jax.enable_compilation_cache`): run the command twice with the same folder, the first
time empty (``cache cold``), for the compile cost a fresh process pays with a cold and with a
warm cache.

The table: rollouts and rollouts per second (a gradient step counts two per candidate, as
``worst_case`` counts them), the best robustness reached, the time to it, and for every method
the time to reach psy-taliro's final best (the lower of its two optimizers: the target) and
psy-taliro's time to it divided by that (``speed-up``; ``cold``: both with their compile time
added), and whether the method ends at least as low. ``rtamt`` re-evaluates each method's best
scenario with psy-taliro's model and specification (RTAMT on the trace of ``simulate``), and
``rtamt <=`` says whether that value is at or below the target. Where ``|e|`` only chatters
inside the band (PT-NTSMC, the default), rho is set by the chattering and moves by about
``1e-4`` with rounding-level changes (a batched rollout against ``simulate``, or the initial
state moved by ``1e-12``), so the two columns can differ there; a real falsification (the
fixed-time controller) agrees to rounding.

Run from the repository root: ``python benchmarks/bench_falsification.py`` (about 6 minutes on
two cores; ``--controller fixed_time`` for a controller that the default box falsifies).
Needs ``pip install psy-taliro rtamt`` (and evosax for ``cmaes``/``hybrid``).
"""

import argparse
import json
import math
import os
import platform
import shlex
import sys
import time
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

TOOLKIT_METHODS = ("random", "sobol", "cmaes", "gradient", "hybrid")
TALIRO_METHODS = ("UniformRandom", "DualAnnealing")


class _TimeUp(Exception):
    """Raised by the psy-taliro model once the wall-time budget is spent."""


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "not installed"


# ------------------------------------------------------------------------------ psy-taliro


class TaliroProblem:
    """psy-taliro's side: the model (``pt.simulate`` on one initial state, the trace of ``e``)
    and the RTAMT specification, with every evaluation's time and cost recorded."""

    def __init__(self, system, args, requirement_start: float):
        import jax.numpy as jnp
        import staliro
        from staliro.specifications import rtamt

        import ptsmc_jax as pt

        self.args = args
        self.formula = (
            f"always[{requirement_start:.12g},{args.t1:.12g}] (abs(e) < {args.band:.12g})"
        )
        # psy-taliro's static inputs: one per state component, in the plant's order
        names = system.state_names
        self.options_box = dict(zip(names, (tuple(args.x1), tuple(args.x2)), strict=True))
        self.spec = rtamt.parse_dense(self.formula, {"e": 0})
        self.records: list[tuple[float, float, float, float]] = []  # (t, rho, x1_0, x2_0)
        self.start = time.perf_counter()
        self.deadline = math.inf
        self._last_x0 = (math.nan, math.nan)

        def run(x0) -> Any:
            response = pt.simulate(
                system,
                jnp.asarray(x0, dtype=float),
                t1=args.t1,
                dt=args.dt,
                tolerance=args.band,
                save_every=1,
                throw=False,
            )
            e = np.asarray(response.tracking_error, dtype=np.float64)
            # a diverged rollout (never here with the default box) is a very bad trace
            e = np.where(np.isfinite(e), e, 1e8)
            return staliro.Trace(
                times=np.asarray(response.time).tolist(), states=e[:, None].tolist()
            )

        self.trace_of = run
        # the toolkit's record of a scenario, as worst.json holds it (x1_0, x2_0)
        self.scenario_record = lambda x0: pt.scenario_record(system.state_names, x0, {})
        self.state_of = lambda record: pt.scenario_from_record(record, system.state_names)[0]

        @staliro.model
        def model(inputs: staliro.Inputs) -> Any:
            if time.perf_counter() - self.start > self.deadline:
                raise _TimeUp
            x0 = tuple(float(inputs.static[name]) for name in names)
            self._last_x0 = x0
            return run(x0)

        problem = self

        class Recorded(staliro.Specification):
            """psy-taliro's RTAMT specification; records the time and cost of every trace."""

            def evaluate(self, trace, /):
                result = problem.spec.evaluate(trace)
                elapsed = time.perf_counter() - problem.start
                problem.records.append((elapsed, float(result.value), *problem._last_x0))
                return result

        self.model = model
        self.recorded = Recorded()

    def robustness(self, x0: Sequence[float]) -> float:
        """psy-taliro's specification on the model's trace from ``x0``, outside any search."""
        return float(self.spec.evaluate(self.trace_of(tuple(float(v) for v in x0))).value)

    def search(self, name: str, seconds: float, iterations: int, seed: int) -> dict[str, Any]:
        """One psy-taliro run of ``name`` for ``seconds`` of wall time."""
        import staliro
        from staliro.optimizers import DualAnnealing, UniformRandom

        optimizer: Any = UniformRandom() if name == "UniformRandom" else DualAnnealing()
        options = staliro.TestOptions(
            runs=1, iterations=iterations, seed=seed, static_inputs=self.options_box
        )
        self.records = []
        self.deadline = seconds
        self.start = time.perf_counter()
        try:
            staliro.staliro(self.model, self.recorded, optimizer, options)
            stopped = "iterations"
        except _TimeUp:
            stopped = "time"
        wall = time.perf_counter() - self.start
        self.deadline = math.inf
        records = np.asarray(self.records, dtype=np.float64).reshape(-1, 4)
        best = np.minimum.accumulate(records[:, 1])
        i = int(np.argmin(records[:, 1]))
        return {
            "method": f"psy-taliro {name}",
            "kind": "psy-taliro",
            "rollouts": len(records),
            "wall_s": wall,
            "stopped_by": stopped,
            "best": float(best[-1]),
            "scenario": self.scenario_record(records[i, 2:4]),
            "history": {"wall_time_s": records[:, 0].tolist(), "best_value": best.tolist()},
        }


# ------------------------------------------------------------------------------- the toolkit


def toolkit_search(system, space, args, method: str, seconds: float | None, budget: int, start):
    """One ``worst_case`` run of ``method`` for ``seconds`` of wall time (or ``budget``)."""
    import ptsmc_jax as pt

    result = pt.worst_case(
        system,
        space,
        objective="robustness",
        method=method,
        budget=budget,
        seed=args.seed,
        batch_size=args.batch_size,
        options=pt.RolloutOptions(
            t1=args.t1, dt=args.dt, tolerance=args.band, requirement_start=start
        ),
        time_limit=seconds,
    )
    history = result.history
    return {
        "method": f"ptsmc_jax {method}",
        "kind": "ptsmc_jax",
        "rollouts": int(result.evaluations),
        "wall_s": float(result.meta["wall_time_s"]),
        "stopped_by": "budget" if result.evaluations >= budget else "time",
        "best": float(result.value),
        "scenario": {k: float(v) for k, v in result.scenario.items()},
        "history": {
            "wall_time_s": np.asarray(history["wall_time_s"], dtype=float).tolist(),
            "best_value": np.asarray(history["best_value"], dtype=float).tolist(),
            "evaluations": np.asarray(history["evaluations"], dtype=int).tolist(),
        },
    }


def _time_to(row: dict[str, Any], target: float) -> float:
    """The first time the row's best was at or below ``target`` (``inf`` if never)."""
    times = np.asarray(row["history"]["wall_time_s"], dtype=float)
    best = np.asarray(row["history"]["best_value"], dtype=float)
    hit = np.nonzero(best <= target)[0]
    return float(times[hit[0]]) if hit.size else math.inf


def _clean(value: Any) -> Any:
    """JSON-able: non-finite floats as strings (``"inf"``), tuples as lists."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, float | np.floating) and not math.isfinite(value):
        return str(float(value))
    if isinstance(value, np.generic):
        return value.item()
    return value


def _fmt(value: float, spec: str) -> str:
    return "-" if not math.isfinite(value) else format(value, spec)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument(
        "--controller", default="ptntsmc", choices=("ptntsmc", "fixed_time"), help="(ptntsmc)"
    )
    parser.add_argument(
        "--approximator", default="enn", choices=("enn", "rbf", "exact", "none"), help="(enn)"
    )
    parser.add_argument("--x1", type=float, nargs=2, default=(-10.0, 10.0), help="(-10 10)")
    parser.add_argument("--x2", type=float, nargs=2, default=(-30.0, 30.0), help="(-30 30)")
    parser.add_argument("--t1", type=float, default=2.0, help="the horizon H in s (2)")
    parser.add_argument("--dt", type=float, default=1e-3, help="the fixed step (1e-3)")
    parser.add_argument("--band", type=float, default=1e-2, help="the band of |e| (1e-2)")
    parser.add_argument(
        "--requirement-start",
        type=float,
        default=None,
        help="where the window starts (default T1 + T2 of paper_example('ptntsmc'), for "
        "either controller)",
    )
    parser.add_argument("--seconds", type=float, default=40.0, help="per method (40)")
    parser.add_argument("--batch-size", type=int, default=64, help="worst_case batches (64)")
    parser.add_argument("--seed", type=int, default=0, help="(0; psy-taliro gets seed + 1)")
    parser.add_argument(
        "--methods",
        default=",".join((*TALIRO_METHODS, *TOOLKIT_METHODS)),
        help="comma-separated subset of " + ", ".join((*TALIRO_METHODS, *TOOLKIT_METHODS)),
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    parser.add_argument(
        "--cache",
        type=Path,
        default=None,
        metavar="DIR",
        help="compile through the persistent compilation cache in DIR (default: none)",
    )
    args = parser.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = set(methods) - {*TALIRO_METHODS, *TOOLKIT_METHODS}
    if unknown or not methods:
        parser.error(f"--methods: unknown {sorted(unknown)}")
    if not any(m in TALIRO_METHODS for m in methods):
        parser.error("--methods needs at least one psy-taliro optimizer (the target)")
    if not (args.seconds > 0 and args.batch_size >= 2 and args.seed >= 0):
        parser.error("--seconds > 0, --batch-size >= 2 and --seed >= 0 are needed")
    executable = os.path.relpath(sys.executable)
    command = shlex.join(["python" if executable.startswith("..") else executable, *sys.argv])

    import jax

    jax.config.update("jax_enable_x64", True)
    import ptsmc_jax as pt

    cache = "off"
    if args.cache is not None:
        cache = "warm" if args.cache.is_dir() and any(args.cache.iterdir()) else "cold"
        pt.enable_compilation_cache(args.cache)

    wall_start = time.perf_counter()
    system = pt.paper_example(args.controller, args.approximator)
    start = args.requirement_start
    if start is None:
        start = pt.predefined_bound(pt.paper_example("ptntsmc", args.approximator))
    assert start is not None
    space = pt.ScenarioSampler(pt.BoxSampler(x1_range=tuple(args.x1), x2_range=tuple(args.x2)))
    load = os.getloadavg()
    versions = {p: _version(p) for p in ("psy-taliro", "rtamt", "jax", "evosax", "numpy", "scipy")}
    header = (
        f"# {args.controller} + {args.approximator}, x1_0 in [{args.x1[0]:g}, {args.x1[1]:g}], "
        f"x2_0 in [{args.x2[0]:g}, {args.x2[1]:g}], H = {args.t1:g} s, dt = {args.dt:g}, "
        f"band {args.band:g}, window from {start:g} s; {args.seconds:g} s per method; "
        f"{len(os.sched_getaffinity(0))} of {os.cpu_count()} CPUs, load average {load[0]:.1f}; "
        + ", ".join(f"{p} {v}" for p, v in versions.items())
        + f", python {platform.python_version()}; compilation cache {cache}"
    )
    print(f"$ {command}\n{header}", flush=True)

    # ---- compile everything first (the clocks below start warm); the cost, once per process
    compile_s: dict[str, float] = {}
    taliro = TaliroProblem(system, args, start)
    print(f"# RTAMT: {taliro.formula}", flush=True)
    tick = time.perf_counter()
    taliro.robustness((args.x1[0], args.x2[0]))
    compile_s["psy-taliro"] = time.perf_counter() - tick
    tick = time.perf_counter()
    for k in range(3):
        taliro.robustness((args.x1[0] + k, args.x2[0]))
    per_eval = (time.perf_counter() - tick) / 3
    iterations = int(max(200, 4 * args.seconds / per_eval))  # never the limit: time is
    first_call: dict[str, float] = {}
    # batches of the first calls: three CMA-ES generations (its jitted ask and tell), two
    # gradient steps; hybrid's 8 batches reach its CMA-ES and gradient stages
    warm_budget = {"random": 1, "sobol": 1, "cmaes": 3, "gradient": 2, "hybrid": 8}
    for method in TOOLKIT_METHODS:
        if method != "random" and method not in methods:
            continue  # random's first call is the rollout's compile, which all of them share
        tick = time.perf_counter()
        toolkit_search(
            system, space, args, method, None, warm_budget[method] * args.batch_size, start
        )
        first_call[method] = time.perf_counter() - tick
    # a method's compile: the rollout's (random's first call) and what it adds
    for method in first_call:
        extra = first_call[method] if method != "random" else 0.0
        compile_s[method] = first_call["random"] + extra
    print(
        "# compile (first calls, s): "
        + ", ".join(f"{k} {v:.1f}" for k, v in compile_s.items())
        + f"; psy-taliro {per_eval * 1e3:.0f} ms per evaluation",
        flush=True,
    )

    rows: list[dict[str, Any]] = []
    for name in TALIRO_METHODS:
        if name in methods:
            row = taliro.search(name, args.seconds, iterations, args.seed + 1)
            row["compile_s"] = compile_s["psy-taliro"]
            rows.append(row)
            print(
                f"# {row['method']}: {row['rollouts']} rollouts, best {row['best']:.6g}", flush=True
            )
    for method in TOOLKIT_METHODS:
        if method not in methods:
            continue
        # no budget: time is the limit, and hybrid splits its stages by it
        row = toolkit_search(system, space, args, method, args.seconds, 10**9, start)
        row["compile_s"] = compile_s[method]
        rows.append(row)
        print(f"# {row['method']}: {row['rollouts']} rollouts, best {row['best']:.6g}", flush=True)

    # ---- the target: psy-taliro's final best, and its time to it
    taliro_rows = [r for r in rows if r["kind"] == "psy-taliro"]
    target = min(r["best"] for r in taliro_rows)
    taliro_time = min(_time_to(r, target) for r in taliro_rows)
    for row in rows:
        row["rtamt"] = taliro.robustness(tuple(taliro.state_of(row["scenario"])))
        row["time_to_own_best_s"] = _time_to(row, row["best"])
        row["time_to_target_s"] = _time_to(row, target)
        t = row["time_to_target_s"]
        cold = t + row["compile_s"]
        row["speed_up"] = math.nan if math.isinf(t) else taliro_time / t if t > 0 else math.inf
        row["speed_up_cold"] = (
            math.nan if math.isinf(t) else (taliro_time + compile_s["psy-taliro"]) / cold
        )
        row["at_least_as_low"] = bool(row["best"] <= target)
        row["rtamt_at_least_as_low"] = bool(row["rtamt"] <= target)
        row["rollouts_per_s"] = row["rollouts"] / row["wall_s"]

    print(
        f"\ntarget: psy-taliro's final best rho = {target:.6g}, reached after "
        f"{taliro_time:.2f} s; speed-up = {taliro_time:.2f} s / time to target"
    )
    columns = (
        f"{'method':<26} {'rollouts':>8} {'per s':>7} {'best rho':>11} {'rtamt':>11} "
        f"{'t best s':>8} {'t target s':>10} {'speed-up':>8} {'cold':>6} "
        f"{'compile s':>9} {'<= target':>9} {'rtamt <=':>8}"
    )
    print(columns)
    print("-" * len(columns))
    for row in rows:
        print(
            f"{row['method']:<26} {row['rollouts']:>8d} {row['rollouts_per_s']:>7.1f} "
            f"{row['best']:>11.6f} {row['rtamt']:>11.6f} {row['time_to_own_best_s']:>8.2f} "
            f"{_fmt(row['time_to_target_s'], '.2f'):>10} {_fmt(row['speed_up'], '.1f'):>8} "
            f"{_fmt(row['speed_up_cold'], '.1f'):>6} {row['compile_s']:>9.1f} "
            f"{'yes' if row['at_least_as_low'] else 'no':>9} "
            f"{'yes' if row['rtamt_at_least_as_low'] else 'no':>8}"
        )
    gap = max(abs(row["rtamt"] - row["best"]) for row in rows)
    print(f"largest |rtamt - best rho| over the rows: {gap:.1e}")
    total = time.perf_counter() - wall_start
    print(f"total wall time {total:.0f} s, load average {os.getloadavg()[0]:.1f} at the end")

    if args.json is not None:
        report = {
            "command": command,
            "header": header,
            "formula": taliro.formula,
            "requirement_start": start,
            "arguments": vars(args) | {"json": str(args.json), "cache": str(args.cache)},
            "compilation_cache": cache,
            "versions": versions,
            "cpus": len(os.sched_getaffinity(0)),
            "load_average": [load[0], os.getloadavg()[0]],
            "compile_s": compile_s,
            "psy_taliro_ms_per_evaluation": per_eval * 1e3,
            "target": target,
            "psy_taliro_time_to_target_s": taliro_time,
            "rows": rows,
            "total_wall_s": total,
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_clean(report), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
