"""Does the settling time depend on the initial error? Four controllers over six decades.

The headline experiment of docs/sweeps.md. For each controller (PT-NTSMC (24), fixed-time SMC
(50)-(51), non-singular terminal SMC, linear SMC) it runs `ptsmc_jax.sweep` on the paper's
arm with friction, from initial tracking errors ``(e(0), e'(0))`` whose size is log-uniform
over ``[radius_min, radius_max)`` (`LogRadiusSampler`), and writes

- ``docs/figures/settling_sweep.png``: settling time of e against ``|(e(0), e'(0))|`` for the
  four controllers, the bound ``T1 + T2`` and the sliding-phase closed form of
  the predefined-time law (Theory page) over twelve decades;
- ``docs/figures/settling_sweep.json``: this configuration, the per-decade table and each
  sweep's meta summary;
- the table between the ``settling-table`` markers of ``docs/sweeps.md``;
- ``results/settling_sweep/<hash>/``: the configuration as ``config.json`` and, per
  controller, the sweep's results.csv, meta.json and chunks (re-running the script with the
  same configuration resumes from them).

The approximator is the exact model (``fhat = f``) by default, so the comparison is between
the controllers' designs, not between how fast an ENN learns the arm; ``--approximator enn``
runs the paper's ENN instead.

``--tuned`` reruns the sweep for PT-NTSMC and the fixed-time SMC with the gains that
``experiments/tune_gains.py`` tuned for both with the same budget
(``docs/figures/tuned_<controller>_params.json``; the controller gains, since the ENN rates
have no role with the exact model) and writes ``settling_sweep_tuned.png``/``.json`` and the
table between the ``settling-table-tuned`` markers instead.

Usage: ``python experiments/settling_sweep.py [--n 3000] [--t1 30] [--approximator exact]
[--tuned]``
"""

import argparse
import dataclasses
import hashlib
import json
import math
import re
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

import ptsmc_jax as pt  # noqa: E402
from ptsmc_jax.plotting import (  # noqa: E402
    settling_time_plot,
    sliding_phase_settling_plot,
)

ROOT = Path(__file__).resolve().parents[1]
LABELS = {
    "ptntsmc": "PT-NTSMC (24)",
    "fixed_time": "fixed-time SMC (51)",
    "finite_time": "NTSMC, finite time",
    "linear": "linear SMC",
}
COLOURS = {"ptntsmc": "C0", "fixed_time": "C1", "finite_time": "C2", "linear": "C3"}


@dataclasses.dataclass(frozen=True)
class SettlingSweepConfig:
    """Everything the experiment runs; saved into ``docs/figures/settling_sweep.json``."""

    controllers: tuple[str, ...] = ("ptntsmc", "fixed_time", "finite_time", "linear")
    approximator: str = "exact"
    friction: bool = True
    n: int = 3000
    seed: int = 0
    radius_min: float = 1e-2
    radius_max: float = 1e4
    t1: float = 30.0
    dt: float = 1e-3
    tolerance: float = 1e-2
    sliding_tolerance: float = 0.1
    chunk_size: int = 1000
    closed_form_range: tuple[float, float] = (1e-6, 1e6)
    #: (controller, params.json relative to the repository) pairs: gains that replace the
    #: defaults (names the controller does not have, e.g. ENN rates with the exact model, are
    #: ignored).
    params: tuple[tuple[str, str], ...] = ()
    figure: str = "docs/figures/settling_sweep.png"
    summary: str = "docs/figures/settling_sweep.json"
    results: str = "results/settling_sweep"
    docs_page: str = "docs/sweeps.md"
    table_marker: str = "settling-table"


#: What ``--tuned`` changes in the configuration.
TUNED = {
    "controllers": ("ptntsmc", "fixed_time"),
    "params": tuple(
        (name, f"docs/figures/tuned_{name}_params.json") for name in ("ptntsmc", "fixed_time")
    ),
    "figure": "docs/figures/settling_sweep_tuned.png",
    "summary": "docs/figures/settling_sweep_tuned.json",
    "table_marker": "settling-table-tuned",
}


def build_system(config: SettlingSweepConfig, name: str) -> pt.ClosedLoop:
    """The closed loop of controller ``name``, with the gains of ``config.params`` if any."""
    system = pt.paper_example(name, config.approximator, friction=config.friction)
    files = dict(config.params)
    if name in files:
        controller, values = pt.load_parameters(ROOT / files[name])
        if controller not in (None, name):
            raise ValueError(f"{files[name]} holds gains of {controller!r}, not of {name!r}")
        names = pt.parameter_names(system)
        system = pt.with_parameters(system, {k: v for k, v in values.items() if k in names})
    return system


def results_folder(config: SettlingSweepConfig) -> Path:
    """``results/settling_sweep/<hash of the configuration>``: one folder per configuration.

    The hash covers the gains in ``config.params`` files too, not only their paths, so gains
    tuned anew get a folder of their own (the old one held a sweep of other gains, which
    `sweep` refuses to continue)."""
    key = dataclasses.asdict(config)
    if config.params:
        key["param_values"] = {
            name: pt.load_parameters(ROOT / path)[1] for name, path in config.params
        }
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode())
    return ROOT / config.results / digest.hexdigest()[:12]


def run(config: SettlingSweepConfig) -> dict[str, pt.SweepResult]:
    """One sweep per controller, each resumable from ``results_folder(config)/<controller>``."""
    results = {}
    folder = results_folder(config)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")
    for name in config.controllers:
        system = build_system(config, name)
        start = time.perf_counter()
        results[name] = pt.sweep(
            system,
            pt.LogRadiusSampler(radius_min=config.radius_min, radius_max=config.radius_max),
            n=config.n,
            seed=config.seed,
            options=pt.RolloutOptions(
                t1=config.t1,
                dt=config.dt,
                tolerance=config.tolerance,
                sliding_tolerance=config.sliding_tolerance,
            ),
            chunk_size=config.chunk_size,
            out=folder / name,
            config={"experiment": "settling_sweep", **dataclasses.asdict(config)},
        )
        print(f"{name:>11}: {time.perf_counter() - start:6.1f} s")
    return results


def table_rows(results: dict[str, pt.SweepResult]) -> list[dict]:
    """Largest settling time per controller per decade of ``|(e(0), e'(0))|``."""
    by_controller = {name: pt.largest_settling_time_by_decade(r) for name, r in results.items()}
    decades = sorted({row["decade"] for rows in by_controller.values() for row in rows})
    table = []
    for decade in decades:
        entry: dict = {"decade": decade}
        for name, rows in by_controller.items():
            row = next((r for r in rows if r["decade"] == decade), None)
            entry[name] = row
        table.append(entry)
    return table


def _cell(row: dict | None, horizon: float) -> str:
    if row is None:
        return "–"
    text = "–" if row["largest_settling_time"] is None else f"{row['largest_settling_time']:.3f}"
    notes = []
    if row["not_settled"]:
        notes.append(f"{row['not_settled']} > {horizon:g} s")
    if row["diverged"]:
        notes.append(f"{row['diverged']} diverged")
    return text + (f" ({', '.join(notes)})" if notes else "")


def markdown_table(table: list[dict], config: SettlingSweepConfig) -> str:
    """The per-decade table as Markdown (what goes between the docs markers)."""
    names = list(config.controllers)
    header = "| \\|(e(0), e'(0))\\| | states | " + " | ".join(LABELS[n] for n in names) + " |"
    lines = [header, "|" + "---|" * (len(names) + 2)]
    for entry in table:
        decade = entry["decade"]
        states = max(entry[n]["states"] for n in names if entry[n] is not None)
        cells = " | ".join(_cell(entry[n], config.t1) for n in names)
        lines.append(f"| [1e{decade}, 1e{decade + 1}) | {states} | {cells} |")
    return "\n".join(lines)


def figure(results: dict[str, pt.SweepResult], config: SettlingSweepConfig) -> None:
    """The headline figure: four controllers, the bound and the closed form."""
    first = next(iter(results.values()))
    ax = None
    for name, result in results.items():
        handle = settling_time_plot(
            result,
            ax=ax,
            label=LABELS[name],
            bound=False,
            color=COLOURS[name],
            s=4,
        )
        ax = handle.axes
        assert isinstance(ax, Axes)
    assert ax is not None
    low, high = config.closed_form_range
    initial_error = np.logspace(math.log10(low), math.log10(high), 400)
    controller = build_system(config, "ptntsmc").controller
    assert isinstance(controller, pt.SlidingModeController)
    surface = controller.surface
    assert isinstance(surface, pt.PredefinedTimeSurface)
    sliding_phase_settling_plot(
        initial_error,
        T=float(surface.T1),
        eta=float(surface.eta1),
        alpha=float(surface.alpha),
        beta=float(surface.beta),
        ax=ax,
        label="closed form on s = 0: $t^*(|e(0)|)$ (Lemma 1)",
    )
    # The sweeps measure entry into the band |e| < tolerance, which on s = 0 takes
    # t*(e0) - t*(tolerance): the curve the PT-NTSMC's largest errors approach.
    outside = initial_error[initial_error > config.tolerance]
    law = {name: float(getattr(surface, name)) for name in ("alpha", "beta")}
    law |= {"T": float(surface.T1), "eta": float(surface.eta1)}
    band_entry = np.asarray(pt.predefined_time_settling_time(outside, **law)) - float(
        pt.predefined_time_settling_time(config.tolerance, **law)
    )
    ax.plot(
        outside, band_entry, color="0.4", lw=1, label=f"on s = 0, into |e| < {config.tolerance:g}"
    )
    bound = results["ptntsmc"].predefined_bound if "ptntsmc" in results else None
    if bound is not None:
        ax.axhline(bound, color="k", ls="--", lw=1, label=f"$T_1 + T_2$ = {bound:g} s")
        ax.axhline(float(surface.T1), color="k", ls=":", lw=1, label="$T_1$")
    ax.set_xlim(low, high)
    ax.set_ylim(1e-3, 2 * config.t1)
    ax.set_xlabel("$|(e(0), \\dot e(0))|$ (closed form: $|e(0)|$)")
    ax.set_title(
        f"settling time of e (|e| < {config.tolerance:g}), arm with friction, "
        f"{config.approximator} model, N = {len(first)} per controller",
        fontsize="small",
    )
    ax.legend(loc="upper left", fontsize="x-small", markerscale=3)
    path = ROOT / config.figure
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = ax.figure
    assert isinstance(fig, Figure)
    fig.set_size_inches(7.5, 4.8)
    fig.savefig(path, dpi=150)


def write_docs(markdown: str, config: SettlingSweepConfig) -> None:
    """Replace the table between the ``settling-table`` markers of the docs page."""
    page = ROOT / config.docs_page
    if not page.exists():
        print(f"{page} does not exist; table not written there")
        return
    text = page.read_text()
    marker = re.escape(config.table_marker)
    pattern = re.compile(rf"(<!-- {marker}:start -->\n).*?(<!-- {marker}:end -->)", re.S)
    if not pattern.search(text):
        print(f"no {config.table_marker} markers in {page}; table not written there")
        return
    page.write_text(pattern.sub(lambda m: m.group(1) + markdown + "\n" + m.group(2), text))


def main() -> None:
    """Parse the options, run the sweeps, write the figure, the JSON and the docs table."""
    defaults = SettlingSweepConfig()
    assert __doc__ is not None
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=defaults.n)
    parser.add_argument("--t1", type=float, default=defaults.t1)
    parser.add_argument("--approximator", default=defaults.approximator)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument(
        "--tuned", action="store_true", help="PT-NTSMC and fixed-time SMC with the tuned gains"
    )
    args = parser.parse_args()
    config = dataclasses.replace(
        defaults, n=args.n, t1=args.t1, approximator=args.approximator, seed=args.seed
    )
    if args.tuned:
        config = dataclasses.replace(config, **TUNED)
    start = time.perf_counter()
    results = run(config)
    table = table_rows(results)
    markdown = markdown_table(table, config)
    figure(results, config)
    write_docs(markdown, config)
    summary = {
        "config": dataclasses.asdict(config),
        "table": table,
        "sweeps": {
            name: {
                key: result.meta[key]
                for key in ("predefined_bound", "diverged", "wall_time_s", "state_steps_per_s")
            }
            for name, result in results.items()
        },
        "wall_time_s": time.perf_counter() - start,
    }
    (ROOT / config.summary).write_text(json.dumps(summary, indent=2) + "\n")
    print(markdown)
    print(f"wrote {config.figure}, {config.summary} in {summary['wall_time_s']:.0f} s")


if __name__ == "__main__":
    main()
