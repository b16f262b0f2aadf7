"""Gradient tuning against CMA-ES and Nelder-Mead: the loss reached against wall time.

The three tuners of ``ptsmc_jax.tune`` (``TuneConfig.method``) run one after the other in one
process on the same controller, parameters, constraints, training batch and loss; each step's
wall time is taken by the tuning callback, which also stops the run when its time is up.
Afterwards (untimed) every recorded iterate is evaluated on the same footing: the
*discontinuous* loop's batch loss on the training states (what CMA-ES and Nelder-Mead
minimise; the gradient method minimises its smooth surrogate), and the final gains on the
held-out states. It prints, per method, the loss reached by each
of several wall times and the time each method needs to reach the gradient method's final
loss, and writes the figure ``docs/figures/tune_methods_<controller>.png`` and
``docs/figures/tune_methods_<controller>.json``.

Usage: ``python benchmarks/bench_tune_methods.py [--controller fixed_time] [--seconds 60]``.
Each method gets ``--seconds`` of wall time, its compilation included (the first step's
time, reported too); the runs stop from the callback, so every method has the same time. The
default takes about five minutes; run it pinned to one CPU (``taskset -c 0``) for equal
resources whatever else the machine does.
"""

import argparse
import dataclasses
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import ptsmc_jax as pt  # noqa: E402
from ptsmc_jax._execute import write_json  # noqa: E402
from ptsmc_jax._workflows._tune_batches import sample_initial_states  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("gradient", "cmaes", "nelder-mead")


class TimeUp(Exception):
    """Raised by the tuning callback once a method's wall time is spent."""


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--controller", default="ptntsmc", choices=("ptntsmc", "fixed_time"))
    parser.add_argument("--seconds", type=float, default=60.0, help="tuning time per method")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--heldout", type=int, default=32)
    parser.add_argument("--population", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    args = parser.parse_args()

    base = pt.TuneConfig(
        batch_size=args.batch,
        heldout_size=args.heldout,
        seed=args.seed,
        population_size=args.population,
    )
    system = pt.paper_example(args.controller)
    train, heldout = sample_initial_states(base)
    runs = {}
    for method in METHODS:
        # Each method runs for --seconds of wall time, compilation included (its first step):
        # the callback clocks every step and stops the run when the time is up.
        config = dataclasses.replace(base, method=method, steps=10**6)
        stamps: list[float] = []
        iterates: list[dict[str, float]] = []
        start = time.perf_counter()

        def clock(step, loss, parameters, stamps=stamps, iterates=iterates, start=start):
            stamps.append(time.perf_counter() - start)
            iterates.append(dict(parameters))
            if stamps[-1] > args.seconds:
                raise TimeUp

        try:
            pt.tune(system, config=config, callback=clock)
        except TimeUp:
            pass
        runs[method] = {"times": np.asarray(stamps), "iterates": iterates}
        print(f"{method}: {len(stamps)} steps in {stamps[-1]:.1f} s", flush=True)

    # Untimed: the discontinuous loss of every recorded iterate on the training states (what
    # CMA-ES and Nelder-Mead minimise; the gradient minimises the surrogate's), and of the
    # last one on the held-out states.
    def loss_of(values: dict[str, float], states) -> float:
        evaluation = pt.evaluate_gains(
            pt.with_parameters(system, values),
            states,
            options=pt.RolloutOptions(t1=base.t1, dt=base.dt),
            loss=base.loss,
        )
        return float(np.mean(np.asarray(evaluation.loss)))

    initial = {name: float(v) for name, v in pt.get_parameters(system).items()}
    rows = {}
    for method, run in runs.items():
        losses = [loss_of(values, train) for values in run["iterates"]]
        final = run["iterates"][-1]
        rows[method] = {
            "steps": len(run["times"]),
            "first_step_s": float(run["times"][0]),
            "times_s": run["times"].tolist(),
            "train_loss": losses,
            "heldout_loss_before": loss_of(initial, heldout),
            "heldout_loss_after": loss_of(final, heldout),
            "parameters": final,
        }

    target = rows["gradient"]["train_loss"][-1]
    print(f"\n{args.controller}: discontinuous training loss against wall time (first step incl.)")
    checkpoints = [args.seconds * f for f in (0.25, 0.5, 1.0)]
    header = "method        " + "".join(f"  t<={t:5.0f}s" for t in checkpoints)
    print(header + "   time to gradient's final   held-out before -> after")
    for method, row in rows.items():
        elapsed, curve = np.asarray(row["times_s"]), np.asarray(row["train_loss"])
        best = np.minimum.accumulate(curve)
        reached = [
            best[elapsed <= t].min() if np.any(elapsed <= t) else np.nan for t in checkpoints
        ]
        hit = elapsed[best <= target]
        when = f"{hit[0]:8.1f} s" if hit.size else "   never"
        cells = "".join(f"  {value:10.5g}" for value in reached)
        row["time_to_gradient_final_s"] = float(hit[0]) if hit.size else None
        held = f"{row['heldout_loss_before']:.5g} -> {row['heldout_loss_after']:.5g}"
        print(f"{method:12s}{cells}   {when}                {held}")
    ratio = {
        method: (rows["gradient"]["time_to_gradient_final_s"] or np.nan)
        / (row["time_to_gradient_final_s"] or np.inf)
        for method, row in rows.items()
    }
    print("speed to the gradient's final loss, relative to gradient:", ratio)

    out = Path(args.out)
    figure, axis = plt.subplots(figsize=(6.4, 4.0))
    for method, row in rows.items():
        best = np.minimum.accumulate(np.asarray(row["train_loss"]))
        axis.step(row["times_s"], best, where="post", label=method)
    axis.set_xlabel("wall time [s] (compilation included in the first step)")
    axis.set_ylabel("training loss, discontinuous loop (best so far)")
    axis.set_yscale("log")
    axis.set_title(f"{args.controller}: {args.batch} states, same loss and parameters")
    axis.legend()
    figure.tight_layout()
    figure.savefig(out / f"tune_methods_{args.controller}.png", dpi=130)
    plt.close(figure)
    write_json(
        out / f"tune_methods_{args.controller}.json",
        {
            "command": f"python benchmarks/bench_tune_methods.py --controller {args.controller} "
            f"--seconds {args.seconds:g}",
            "config": base.to_dict(),
            "methods": rows,
            "ratio_time_to_gradient_final": ratio,
        },
    )
    print(f"written: {out}/tune_methods_{args.controller}.png and .json")


if __name__ == "__main__":
    main()
