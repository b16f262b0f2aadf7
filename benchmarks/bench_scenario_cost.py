"""What varying leaves of the true loop costs: a sweep and a tuning step, nominal against
scenarios that vary the plant (``plant.mass``, ``plant.length``, both) or the controller
(``controller.reaching_law.K``), PT-NTSMC with the ENN, float64.

Every case is compiled first; then the cases are timed in interleaved rounds in this one
process (the best of ``--rounds``), so that load from other processes hits every case alike,
and each is printed as a ratio to the nominal run:

* ``sweep``: ``pt.sweep`` of ``--n`` states from the box x1 in [-1, 1], x2 in [-2, 2] over
  ``[0, --t1]`` at ``--dt`` (the robustness page's step);
* ``tune step``: ``pt.tune`` with the default gradient method, a batch of ``--batch`` states
  over 0.3 s at dt = 1e-4: the time of 6 steps minus that of 1, over 5 (one step's gradient,
  optimiser update and bookkeeping).

Varying ``plant.*`` sets the controller's model to the nominal plant first, so those runs also
carry the model's leaves; a varied leaf is a per-scenario array instead of a constant of the
program.

Run from the repository root: ``python benchmarks/bench_scenario_cost.py`` (about 6 minutes on
two cores).
"""

import argparse
import json
import os
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--n", type=int, default=512, help="sweep states (512)")
    parser.add_argument("--t1", type=float, default=1.0, help="sweep horizon (1 s)")
    parser.add_argument("--dt", type=float, default=2.5e-4, help="sweep step (2.5e-4)")
    parser.add_argument("--batch", type=int, default=16, help="tuning batch (16)")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (3)")
    parser.add_argument("--json", default=None, help="also write the numbers here")
    args = parser.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)
    import ptsmc_jax as pt

    system = pt.paper_example("ptntsmc", "enn")
    box = pt.BoxSampler(x1_range=(-1.0, 1.0), x2_range=(-2.0, 2.0))
    mass = pt.ParameterRange("plant.mass", 0.75, 3.0)
    length = pt.ParameterRange("plant.length", 0.15, 0.6)
    gain = pt.ParameterRange("controller.reaching_law.K", 25.0, 35.0)
    varied = {"nominal": None, "plant.mass": (mass,), "plant.length": (length,)}
    varied |= {"plant.mass and plant.length": (mass, length), "controller K": (gain,)}
    options = pt.RolloutOptions(t1=args.t1, dt=args.dt)

    def sweep(ranges) -> float:
        sampler = box if ranges is None else pt.ScenarioSampler(box, pt.ParameterSampler(ranges))
        tick = time.perf_counter()
        pt.sweep(system, sampler, n=args.n, options=options, progress=False)
        return time.perf_counter() - tick

    def tune(ranges, steps: int) -> float:
        config = pt.TuneConfig(
            steps=steps,
            batch_size=args.batch,
            heldout_size=2,
            t1=0.3,
            dt=1e-4,
            evaluation_t1=0.1,
            evaluation_dt=1e-3,
        )
        scenarios = None if ranges is None else pt.ParameterSampler(ranges)
        tick = time.perf_counter()
        pt.tune(system, config=config, scenarios=scenarios)
        return time.perf_counter() - tick

    print(
        f"# PT-NTSMC + ENN; sweep {args.n} states x {args.t1:g} s at dt = {args.dt:g}; tuning "
        f"batch {args.batch} x 0.3 s at dt = 1e-4; best of {args.rounds} interleaved rounds; "
        f"load average {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    for ranges in varied.values():  # compile every case first
        sweep(ranges)
        tune(ranges, 1)
    times: dict[str, dict[str, list[float]]] = {k: {"sweep": [], "step": []} for k in varied}
    for _ in range(args.rounds):
        for name, ranges in varied.items():
            times[name]["sweep"].append(sweep(ranges))
            one, six = tune(ranges, 1), tune(ranges, 6)
            times[name]["step"].append((six - one) / 5)
    best = {k: {m: min(v) for m, v in d.items()} for k, d in times.items()}
    nominal = best["nominal"]
    print(f"{'varied':<28} {'sweep s':>8} {'ratio':>6} {'tune step s':>11} {'ratio':>6}")
    for name, row in best.items():
        print(
            f"{name:<28} {row['sweep']:>8.3f} {row['sweep'] / nominal['sweep']:>6.2f} "
            f"{row['step']:>11.3f} {row['step'] / nominal['step']:>6.2f}"
        )
    print(f"# load average {os.getloadavg()[0]:.1f} at the end")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"arguments": vars(args), "best": best, "times": times}, handle, indent=1)


if __name__ == "__main__":
    main()
