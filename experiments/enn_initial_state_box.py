"""Over which box of initial states does the default ENN PT-NTSMC settle within T1 + T2?

Runs the paper's example (arm with friction, ENN, default gains) from a grid of initial plant
states in one vmapped, jit-compiled rollout, and writes

- ``docs/figures/enn_initial_state_box.png``: settling time of e over the grid;
- the table between the ``enn-box`` markers of ``docs/defaults.md``;
- ``results/enn_box/config.json`` and ``results/enn_box/settling_times.npz``.

Usage: ``python experiments/enn_initial_state_box.py [--n 31] [--t1 2.0]``
"""

import argparse
import dataclasses
import json
import re
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ptsmc_jax as pt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class BoxConfig:
    """The grid of initial plant states and the rollout options."""

    controller: str = "ptntsmc"
    approximator: str = "enn"
    x1_range: tuple[float, float] = (-2.5, 3.5)
    x2_range: tuple[float, float] = (-10.0, 10.0)
    n: int = 31
    t1: float = 2.0
    dt: float = 1e-4
    tolerance: float = 1e-2


def largest_square(ok: np.ndarray, centre: tuple[int, int]) -> int:
    """Half-width (in grid cells) of the largest square around ``centre`` where ``ok`` holds."""
    i, j = centre
    radius = 0
    while True:
        r = radius + 1
        lo_i, hi_i, lo_j, hi_j = i - r, i + r + 1, j - r, j + r + 1
        if lo_i < 0 or lo_j < 0 or hi_i > ok.shape[0] or hi_j > ok.shape[1]:
            return radius
        if not ok[lo_i:hi_i, lo_j:hi_j].all():
            return radius
        radius = r


def main() -> None:
    """Run the grid, write the figure, the table and the raw results."""
    assert __doc__ is not None
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=BoxConfig.n)
    parser.add_argument("--t1", type=float, default=BoxConfig.t1)
    args = parser.parse_args()
    config = BoxConfig(n=args.n, t1=args.t1)
    system = pt.paper_example(config.controller, config.approximator)
    x1 = np.linspace(*config.x1_range, config.n)
    x2 = np.linspace(*config.x2_range, config.n)
    grid = np.stack(np.meshgrid(x1, x2, indexing="ij"), axis=-1).reshape(-1, 2)

    @eqx.filter_jit
    def settle(states):
        run = lambda x0: (
            pt.simulate(
                system,
                x0,
                t1=config.t1,
                dt=config.dt,
                save_every=None,
                throw=False,
                tolerance=config.tolerance,
            ).metrics
        )
        return jax.vmap(run)(states)

    start = time.perf_counter()
    metrics = settle(jnp.asarray(grid))
    settling = np.asarray(metrics.settling_time).reshape(config.n, config.n)
    diverged = np.asarray(metrics.diverged).reshape(config.n, config.n)
    wall = time.perf_counter() - start
    bound = 1.0  # T1 + T2 of the defaults
    ok = (settling <= bound) & ~diverged
    # The paper's initial state, rounded to the grid.
    centre = (int(np.argmin(np.abs(x1 - np.pi / 6))), int(np.argmin(np.abs(x2 - 0.0))))
    radius = largest_square(ok, centre)
    box_x1 = (x1[centre[0] - radius], x1[centre[0] + radius])
    box_x2 = (x2[centre[1] - radius], x2[centre[1] + radius])

    out = ROOT / "results" / "enn_box"
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2))
    np.savez(out / "settling_times.npz", x1=x1, x2=x2, settling=settling, diverged=diverged)

    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, ax = plt.subplots(figsize=(6.4, 4.8), layout="constrained")
    shown = np.where(np.isfinite(settling), settling, np.nan)
    mesh = ax.pcolormesh(x1, x2, shown.T, shading="nearest", cmap="viridis", vmin=0)
    fig.colorbar(mesh, ax=ax, label="settling time of e [s]")
    if (~ok).any():
        bad = np.argwhere(~ok)
        ax.plot(x1[bad[:, 0]], x2[bad[:, 1]], "rx", ms=4, label="not settled within T1 + T2")
    ax.add_patch(
        Rectangle(
            (box_x1[0], box_x2[0]),
            box_x1[1] - box_x1[0],
            box_x2[1] - box_x2[0],
            fill=False,
            ec="w",
            lw=1.5,
        )
    )
    ax.plot([np.pi / 6], [0.0], "w*", ms=10, label="paper's x(0)")
    ax.set(
        xlabel="$x_1(0)$ [rad]",
        ylabel="$x_2(0)$ [rad/s]",
        title="ENN PT-NTSMC (defaults): settling time of e",
    )
    ax.legend(fontsize=8, loc="lower right")
    figure = ROOT / "docs" / "figures" / "enn_initial_state_box.png"
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=120)

    finite = settling[np.isfinite(settling)]
    table = "\n".join(
        [
            "| quantity | value |",
            "| --- | --- |",
            f"| grid | {config.n} x {config.n} states, x1(0) in [{x1[0]:g}, {x1[-1]:g}] rad, "
            f"x2(0) in [{x2[0]:g}, {x2[-1]:g}] rad/s |",
            f"| horizon, step | {config.t1:g} s, {config.dt:g} s (Euler), float64 |",
            f"| settled within T1 + T2 = {bound:g} s | {int(ok.sum())} of {ok.size} |",
            f"| diverged | {int(diverged.sum())} |",
            f"| largest settling time seen | {finite.max():.4f} s |" if finite.size else "",
            f"| largest box around x(0) = (pi/6, 0) where all settle | x1(0) in "
            f"[{box_x1[0]:.3g}, {box_x1[1]:.3g}] rad, x2(0) in [{box_x2[0]:.3g}, {box_x2[1]:.3g}] "
            "rad/s |",
            f"| wall time of the vmapped rollout (incl. compile) | {wall:.1f} s |",
        ]
    )
    command = f"python experiments/enn_initial_state_box.py --n {config.n} --t1 {config.t1:g}"
    block = f"<!-- enn-box:start -->\nProduced by `{command}`:\n\n{table}\n<!-- enn-box:end -->"
    doc = ROOT / "docs" / "defaults.md"
    text = doc.read_text() if doc.exists() else ""
    pattern = re.compile(r"<!-- enn-box:start -->.*?<!-- enn-box:end -->", re.S)
    text = pattern.sub(block, text) if pattern.search(text) else text + "\n" + block + "\n"
    doc.write_text(text)
    print(table)


if __name__ == "__main__":
    main()
