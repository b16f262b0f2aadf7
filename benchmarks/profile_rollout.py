"""Where the ptsmc_jax rollout spends its time on CPU.

Five reports on the batched rollout of bench_rollout (``jax.vmap`` of `ptsmc_jax.integrate`
over ``paper_example("ptntsmc", "enn")``, called as ``ptsmc_jax.sweep`` calls it):

1. ``hlo``: the optimised HLO of the compiled rollout: the kernels (fusions, custom calls)
   run per step, and the transcendental operations with their shapes.
2. ``trace``: a ``jax.profiler`` trace of one run, summarised per kernel (median duration
   per step, so that preemption on a shared machine does not distort the shares).
3. ``monitor``: ``integrate``'s divergence check on the plant state (``monitor=
   system.monitored``, what ``sweep`` and ``simulate`` pass) against the check on every leaf
   (``monitor=None``), timed side by side.
4. ``unroll``: two steps per iteration of the time loop (``unroll=2`` of `integrate`, what
   ``sweep`` runs) against one, timed side by side.
5. ``solvers``: Euler, diffrax's ``Bosh3`` and the same tableau with its stages written out
   (`unrolled_erk`), timed side by side.

Run from the repository root, e.g. ``python benchmarks/profile_rollout.py --n 2048
--horizon 0.3``; ``XLA_FLAGS=--xla_cpu_experimental_ynn_fusion_type=`` switches XLA's YNNPACK
fusions off for a comparison.
"""

import argparse
import collections
import glob
import os
import re
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from closed_loop_common import initial_states
from closed_loop_toolkit import CompiledRollout, enable_x64, paper_system

TRANSCENDENTAL = ("exponential", "log", "power", "sine", "cosine", "tanh", "sqrt", "rsqrt")


# ----------------------------------------------------------------------------------- HLO


def _while_body(hlo: str) -> str:
    """The text of the largest ``while`` body computation (the time loop)."""
    bodies = re.findall(r"body=(%[\w.\-]+)", hlo)
    best = ""
    for name in set(bodies):
        match = re.search(
            rf"^{re.escape(name)} .*?\{{\n(.*?)^\}}", hlo, flags=re.MULTILINE | re.DOTALL
        )
        if match and len(match.group(1)) > len(best):
            best = match.group(1)
    return best


def hlo_report(hlo: str, unroll: int = 1) -> str:
    """Kernels per loop iteration (``unroll`` steps) and transcendental operations (with
    shapes) of the compiled rollout."""
    body = _while_body(hlo)
    kernels = re.findall(r"= [^=]*? fusion\(.*?kind=(\w+)", body)
    custom = re.findall(r'"kind":"(__\w+)"', body)
    copies = re.findall(r"= (\w+\[[\d,]*\])[^ ]* copy\(", body)
    lines = [
        f"kernels per iteration of {unroll} step(s) (fusions in the while body): {len(kernels)} "
        f"({dict(collections.Counter(kernels))}; library fusions "
        f"{dict(collections.Counter(custom))}); copies: {dict(collections.Counter(copies))}"
    ]
    ops = collections.Counter()
    for op in TRANSCENDENTAL:
        for shape in re.findall(rf"= (\w+\[[\d,]*\])[^ ]* {op}\(", hlo):
            ops[(op, shape)] += 1
    lines.append("transcendental ops in the whole module (op, shape: count):")
    lines += [f"  {op:12s} {shape:18s} {count}" for (op, shape), count in sorted(ops.items())]
    return "\n".join(lines)


# --------------------------------------------------------------------------------- trace


def trace_report(rollout: CompiledRollout, steps: int, unroll: int = 1, top: int = 25) -> str:
    """Per-kernel median time per step from a ``jax.profiler`` trace of one run (a kernel of
    the loop body runs once per iteration of ``unroll`` steps)."""
    import jax
    from jax._src.lib import _profile_data  # pyright: ignore[reportAttributeAccessIssue]

    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder):
            rollout()
        (path,) = glob.glob(os.path.join(folder, "**", "*.xplane.pb"), recursive=True)
        profile = _profile_data.ProfileData.from_file(path)
    durations = collections.defaultdict(list)
    for plane in profile.planes:
        for line in plane.lines:
            for event in line.events:
                name = event.name
                if name.startswith(("$", "end:", "Thunk", "Threadpool", "while", "Pjit")):
                    continue
                durations[name].append(event.duration_ns)
    per_step = {
        name: statistics.median(values) * len(values) / steps
        for name, values in durations.items()
        if len(values) >= steps // unroll
    }
    total = sum(per_step.values())
    lines = [f"kernel time per step (median-based): {total / 1e3:.1f} us, by kernel:"]
    for name, ns in sorted(per_step.items(), key=lambda item: -item[1])[:top]:
        lines.append(f"  {ns / 1e3:8.1f} us {100 * ns / total:5.1f}%  {name}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------ monitor


MONITORS = {
    "plant": "the divergence check on the plant state (system.monitored), as sweep runs it",
    "all": "the check on every leaf of the state (integrate's default, monitor=None)",
}


UNROLLS = {
    "2": "two steps per iteration of the time loop (integrate's unroll=2), as sweep runs it",
    "1": "one step per iteration (integrate's default)",
}


def _side_by_side(x0, t1, dt, repeats: int, variants: dict, label: str) -> str:
    """Rollouts compiled with each ``variants`` entry ``name: (CompiledRollout keywords,
    description)``, timed side by side in interleaved rounds (best of ``repeats``), with the
    time and the settling-time gap relative to the first."""
    steps = round(t1 / dt)
    compiled = {}
    for name, (keywords, _) in variants.items():
        rollout = CompiledRollout(paper_system(), x0, t1, dt, **keywords)
        compiled[name] = (rollout, rollout())
    best = dict.fromkeys(compiled, float("inf"))
    for _ in range(repeats):
        for name, (rollout, _) in compiled.items():
            start = time.perf_counter()
            rollout()
            best[name] = min(best[name], time.perf_counter() - start)
    first = next(iter(compiled))
    reference = compiled[first][1]
    lines = [f"{label:8s} M steps/s  time / {first:5s}  max |d settling|  description"]
    for name, (_, result) in compiled.items():
        speed = len(x0) * steps / best[name]
        gap = np.nanmax(np.abs(np.nan_to_num(result.settling_time - reference.settling_time)))
        lines.append(
            f"{name:8s} {speed / 1e6:9.3f} {best[name] / best[first]:13.2f} "
            f"{gap:16.1e}  {variants[name][1]}"
        )
    return "\n".join(lines)


def monitor_report(x0, t1, dt, repeats: int) -> str:
    """The rollout with ``integrate``'s divergence check on the plant state and on every leaf,
    side by side (`_side_by_side`)."""
    variants = {name: ({"monitor": name}, text) for name, text in MONITORS.items()}
    return _side_by_side(x0, t1, dt, repeats, variants, "monitor")


def unroll_report(x0, t1, dt, repeats: int) -> str:
    """The rollout with two steps per loop iteration (``sweep``'s) and one, side by side
    (`_side_by_side`)."""
    variants = {name: ({"unroll": int(name)}, text) for name, text in UNROLLS.items()}
    return _side_by_side(x0, t1, dt, repeats, variants, "unroll")


def unrolled_erk(solver):
    """A diffrax solver that takes the explicit Runge-Kutta ``solver``'s tableau and writes its
    stages out in Python (traced once each, no stage loop), dropping FSAL: the first stage at
    ``(t, y)`` is the same computation as `integrate`'s ``observe(t, y)``, which XLA merges
    (CSE). A candidate for integrate's explicit-RK fast path; local error estimates and dense
    output are not provided (integrate uses neither)."""
    from typing import ClassVar

    import diffrax
    import jax

    tableau = solver.tableau
    weights = np.asarray(tableau.b_sol)
    last_stage = int(np.flatnonzero(weights)[-1])

    class UnrolledERK(diffrax.AbstractSolver):
        term_structure: ClassVar = diffrax.AbstractTerm
        interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

        def order(self, terms):
            return solver.order(terms)

        def init(self, terms, t0, t1, y0, args):
            return None

        def func(self, terms, t0, y0, args):
            return terms.vf(t0, y0, args)

        def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
            h = t1 - t0

            def combine(coefficients, stages):
                used = [(a, k) for a, k in zip(coefficients, stages, strict=False) if a != 0]
                return jax.tree.map(
                    lambda y, *ks: y + h * sum(a * k for (a, _), k in zip(used, ks, strict=True)),
                    y0,
                    *[k for _, k in used],
                )

            stages = [terms.vf(t0, y0, args)]
            for i in range(last_stage):
                y_stage = combine(tableau.a_lower[i], stages)
                stages.append(terms.vf(t0 + tableau.c[i] * h, y_stage, args))
            y1 = combine(weights[: last_stage + 1], stages)
            return y1, None, {"y0": y0, "y1": y1}, None, diffrax.RESULTS.successful

    return UnrolledERK()


def solvers_report(x0, t1, dt, repeats: int) -> str:
    """Euler, diffrax's Bosh3 and Bosh3 with its stages unrolled, timed side by side."""
    import diffrax

    steps = round(t1 / dt)
    solvers = {
        "Euler": diffrax.Euler(),
        "Bosh3 (diffrax)": diffrax.Bosh3(),
        "Bosh3 unrolled": unrolled_erk(diffrax.Bosh3()),
    }
    compiled = {name: CompiledRollout(paper_system(), x0, t1, dt, s) for name, s in solvers.items()}
    results = {name: rollout() for name, rollout in compiled.items()}
    best = dict.fromkeys(compiled, float("inf"))
    for _ in range(repeats):
        for name, rollout in compiled.items():
            start = time.perf_counter()
            rollout()
            best[name] = min(best[name], time.perf_counter() - start)
    reference = results["Bosh3 (diffrax)"]
    lines = ["solver            M steps/s  time / Euler  max |d x(T)| vs diffrax Bosh3"]
    for name in compiled:
        gap = np.max(np.abs(results[name].final_state - reference.final_state))
        lines.append(
            f"{name:17s} {len(x0) * steps / best[name] / 1e6:9.3f} "
            f"{best[name] / best['Euler']:13.1f}  {gap:.1e}"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--n", type=int, default=2048)
    parser.add_argument("--horizon", type=float, default=0.5)
    parser.add_argument("--dt", type=float, default=1e-3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--float32", action="store_true", help="profile the float32 rollout")
    parser.add_argument(
        "--report",
        default="hlo,trace,monitor",
        help="comma-separated: hlo, trace, monitor, unroll, solvers",
    )
    parser.add_argument(
        "--solver", default="Euler", help="diffrax solver class for the hlo and trace (Euler)"
    )
    parser.add_argument("--dump-hlo", type=Path, default=None, help="write the HLO text here")
    parser.add_argument(
        "--monitor", default="plant", choices=tuple(MONITORS), help="for the hlo and trace"
    )
    parser.add_argument(
        "--unroll", type=int, default=2, help="integrate's unroll for the hlo and trace (2)"
    )
    args = parser.parse_args(argv)
    enable_x64(not args.float32)
    reports = set(args.report.split(","))
    steps = round(args.horizon / args.dt)
    x0 = initial_states(args.n)
    import diffrax

    solver = getattr(diffrax, args.solver)()
    rollout = CompiledRollout(
        paper_system(), x0, args.horizon, args.dt, solver, args.monitor, args.unroll
    )
    rollout()
    print(
        f"# {args.n} states x {steps} steps, {'float32' if args.float32 else 'float64'}, "
        f"monitor {args.monitor!r}, unroll {args.unroll}, solver {args.solver}, "
        f"load average {os.getloadavg()[0]:.1f}, "
        f"trace {rollout.trace_seconds:.1f} s, compile {rollout.compile_seconds:.1f} s, "
        f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}"
    )
    if args.dump_hlo is not None:
        args.dump_hlo.write_text(rollout.hlo_text())
    if "hlo" in reports:
        print(hlo_report(rollout.hlo_text(), args.unroll))
    if "trace" in reports:
        print(trace_report(rollout, steps, args.unroll))
    if "monitor" in reports:
        print(monitor_report(x0, args.horizon, args.dt, args.repeats))
    if "unroll" in reports:
        print(unroll_report(x0, args.horizon, args.dt, args.repeats))
    if "solvers" in reports:
        print(solvers_report(x0, args.horizon, args.dt, args.repeats))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
