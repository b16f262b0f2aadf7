"""The field's predefined-time laws compared: settling time by decade, and a fair tuning.

The experiment of docs/families.md. Two parts:

1. **Settling time against |e(0)|.** For every law of ``laws`` (the same law in the surface (7)
   and in the reaching law (25), each with predefined time 0.5 s, so the bound is 1 s) and for
   the prescribed-time controller, the ideal loop (exact model, no friction, ``K = 0``: the
   switching term is not needed without a disturbance and its chattering would hide the small
   errors) is started from ``e(0) = r``, ``e'(0) = 0`` for ``r`` over ``decades``, and the
   time at which ``|e|`` enters the band ``band`` is measured. Beside it: each law's closed
   form ``T1(r)`` of the surface phase (the reaching phase adds at most ``T2``).
2. **A fair comparison.** On the paper's arm with friction and the ENN, every law's shape
   parameters and ``K`` are tuned by `ptsmc_jax.tune` with the same `TuneConfig` (method,
   budget, loss weights, training states of the seed) and the same actuator limit
   ``actuator_limit`` (so that every law has the same peak ``|u|``, and the same chattering
   weight in the loss); then, on the same held-out states for every law and seed: the
   settling-time distribution, the chattering and peak ``|u|`` reached, a sinusoidal
   disturbance sweep beyond the margin ``K - ell`` of (39)-(40), and the worst-case
   robustness ``rho`` (`ptsmc_jax.worst_case`) over the ENN's box. Repeated for every seed of
   ``seeds``; docs/families.md ranks the laws only where the ranking holds for every seed.

It writes ``results/families/decades.json`` and ``results/families/<law>/seed<k>.json`` (one
per finished run: an interrupted experiment continues where it stopped; the configuration is
saved beside them as ``config.json`` and a run made with another configuration is refused),
then ``docs/figures/families_decades.png``, ``docs/figures/families_comparison.png`` and
``docs/figures/families.json`` (the configuration and every number of the page).

Usage: ``python experiments/families.py [--report]`` (about 15 minutes on two shared cores
with the sizes below; ``--report`` only redraws from the stored results).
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

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402
import numpy as np  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import ptsmc_jax as pt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SOLVERS = {"heun": diffrax.Heun(), "euler": diffrax.Euler()}
LAW_CLASSES = {
    "arctan": pt.ArctanLaw,
    "exponential": pt.ExponentialLaw,
    "rational": pt.RationalLaw,
    "gamma": pt.GammaLaw,
    "aldana_lopez": pt.AldanaLopezLaw,
}
# The shape parameters tuned per law (with K): what each law declares tuned by default.
TUNED = {
    "arctan": ("eta1", "eta2"),
    "exponential": ("q1", "q2"),
    "rational": ("q1", "q2"),
    "gamma": ("q1", "q2"),
    "aldana_lopez": ("alpha1", "beta1", "alpha2", "beta2"),
}


@dataclasses.dataclass(frozen=True)
class FamiliesConfig:
    """Everything the experiment depends on (saved as config.json beside the results)."""

    laws: tuple[str, ...] = tuple(LAW_CLASSES)
    predefined_time: float = 0.5
    # Part 1.
    decades: tuple[float, float, int] = (-6.0, 6.0, 13)
    band: float = 1e-7
    # Heun: with explicit Euler at this step the Gamma law's loop stalls above the band (the
    # singular slope |e|^(-aq) makes Euler's error in s larger than the law's pull near 0).
    decades_solver: str = "heun"
    decades_dt: float = 2e-5
    decades_t1: float = 1.2
    prescribed_holds: tuple[float, ...] = (0.05, 0.01, 0.002, 0.0005)
    prescribed_dt: float = 1e-4
    prescribed_noise: float = 1e-4
    # Part 2.
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    actuator_limit: float = 100.0
    tune_method: str = "cmaes"
    tune_steps: int = 12
    population_size: int = 8
    batch_size: int = 8
    heldout_size: int = 8
    t1: float = 1.0
    dt: float = 5e-4
    evaluation_t1: float = 2.0
    evaluation_states: int = 48
    evaluation_seed: int = 1000
    tolerance: float = 1e-2
    # A 2 Hz sine added to the acceleration, as on the Robustness page; the margin K - ell is
    # about 8 rad/s^2 at the default K = 30.
    disturbance_amplitudes: tuple[float, ...] = (0.0, 20.0, 40.0, 80.0, 160.0)
    disturbance_frequency: float = 2.0
    worst_case_budget: int = 48
    worst_case_batch: int = 8
    out: str = "results/families"


def _law(name: str, predefined_time: float) -> pt.AbstractPredefinedTimeLaw:
    return LAW_CLASSES[name](predefined_time=predefined_time)


def _with_controller(system: pt.ClosedLoop, controller: Any) -> pt.ClosedLoop:
    return eqx.tree_at(lambda loop: loop.controller, system, controller)


def _law_controller(name: str, config: FamiliesConfig, **options: Any) -> Any:
    """PT-NTSMC with the law ``name`` in the surface and the reaching law (arctan: the
    paper's own classes, bit for bit the default)."""
    if name == "arctan":
        T = config.predefined_time
        return pt.ptntsmc(T1=T, T2=T, **options)
    law = _law(name, config.predefined_time)
    return pt.ptntsmc(surface_law=law, reaching_law=law, **options)


# --- part 1 --------------------------------------------------------------------------------


def settling_by_decade(config: FamiliesConfig) -> dict[str, Any]:
    low, high, count = config.decades
    radii = np.logspace(low, high, int(count))
    base = pt.paper_example("ptntsmc", "exact", friction=False)
    x2 = float(base.reference(0.0).velocity)  # e'(0) = 0
    x0s = jnp.stack([jnp.asarray(radii), jnp.full(len(radii), x2)], axis=1)
    results: dict[str, Any] = {"radii": radii.tolist(), "laws": {}}
    controllers = {name: _law_controller(name, config, K=0.0) for name in config.laws}
    controllers["prescribed_time"] = pt.prescribed_time_smc(
        T1=config.predefined_time, T2=config.predefined_time, K=0.0
    )
    for name, controller in controllers.items():
        system = _with_controller(base, controller)

        def one(x0, system=system):
            response = pt.simulate(
                system,
                x0,
                t1=config.decades_t1,
                dt=config.decades_dt,
                solver=SOLVERS[config.decades_solver],
                save_every=None,
                tolerance=config.band,
                throw=False,
            )
            return (
                response.metrics.settling_time,
                response.successful,
                response.metrics.peak_control,
            )

        start = time.perf_counter()
        settling, successful, peak_u = jax.jit(jax.vmap(one))(x0s)
        entry: dict[str, Any] = {
            "measured": [
                float(t) if ok and math.isfinite(float(t)) else None
                for t, ok in zip(np.asarray(settling), np.asarray(successful), strict=True)
            ],
            "diverged": [not bool(ok) for ok in np.asarray(successful)],
            "peak_u": [
                float(u) if ok else None
                for u, ok in zip(np.asarray(peak_u), np.asarray(successful), strict=True)
            ],
            "bound": controller.predefined_bound,
            "wall_s": time.perf_counter() - start,
        }
        if name in LAW_CLASSES:
            law = _law(name, config.predefined_time)
            entry["closed_form_surface"] = np.asarray(
                law.settling_time(jnp.asarray(radii))
            ).tolist()
        results["laws"][name] = entry
        print(f"decades {name}: {entry['wall_s']:.1f} s", flush=True)
    results["prescribed_hold"] = prescribed_input_near_the_time(config)
    return results


def prescribed_input_near_the_time(config: FamiliesConfig) -> list[dict[str, Any]]:
    """The prescribed-time controller on the arm with friction (exact model, ``K = 30``)
    from ``e(0) = 1``, its measurements sampled every step with noise of standard deviation
    ``prescribed_noise``, for each gain freeze ``hold``: the peak ``|u|`` before
    ``T - 2 hold`` and after it (the gain multiplies the noise) and the settling time."""
    base = pt.paper_example("ptntsmc", "exact")
    x0 = jnp.asarray([1.0, float(base.reference(0.0).velocity)])
    T = 2 * config.predefined_time
    sampling = pt.SampledData(period=config.prescribed_dt, noise=config.prescribed_noise, seed=0)
    entries = []
    for hold in config.prescribed_holds:
        controller = pt.prescribed_time_smc(
            T1=config.predefined_time, T2=config.predefined_time, hold=hold
        )
        system = eqx.tree_at(
            lambda loop: (loop.controller, loop.sampling),
            base,
            (controller, sampling),
            is_leaf=lambda node: node is None,
        )
        response = pt.simulate(
            system,
            x0,
            t1=config.decades_t1,
            dt=config.prescribed_dt,
            save_every=1,
            tolerance=1e-3,
            throw=False,
        )
        time_axis = np.asarray(response.time)
        control = np.abs(np.asarray(response.inputs))
        early = time_axis < T - 2 * hold
        entries.append(
            {
                "hold": hold,
                "max_gain": 3.0 / hold,
                "peak_u_early": float(np.max(control[early])),
                "peak_u_near_T": float(np.max(control[~early])),
                "settling_time": float(response.metrics.settling_time),
            }
        )
    return entries


# --- part 2 --------------------------------------------------------------------------------


def _paper_loop(controller: Any, config: FamiliesConfig) -> pt.ClosedLoop:
    system = _with_controller(pt.paper_example("ptntsmc", "enn"), controller)
    return eqx.tree_at(lambda loop: loop.actuator, system, pt.Actuator(limit=config.actuator_limit))


def _metrics(result: pt.SweepResult, bound: float) -> dict[str, Any]:
    settling = np.asarray(result.settling_time, dtype=float)
    finite = settling[np.isfinite(settling)]
    return {
        "settling_time": [float(t) if math.isfinite(t) else None for t in settling],
        "settled_fraction": float(np.mean(np.isfinite(settling))),
        "within_bound_fraction": float(np.mean(settling <= bound)),
        "settling_time_median": float(np.median(finite)) if finite.size else None,
        "settling_time_max": float(np.max(settling)) if settling.size else None,
        "chattering_mean": float(np.nanmean(result.chattering)),
        "peak_u_max": float(np.nanmax(result.peak_u)),
        "diverged": int(np.sum(result.diverged)),
    }


def compare_one(name: str, seed: int, config: FamiliesConfig) -> dict[str, Any]:
    start = time.perf_counter()
    system = _paper_loop(_law_controller(name, config), config)
    tune_config = pt.TuneConfig(
        parameters=(*TUNED[name], "K"),
        method=config.tune_method,
        steps=config.tune_steps,
        population_size=config.population_size,
        batch_size=config.batch_size,
        heldout_size=config.heldout_size,
        seed=seed,
        t1=config.t1,
        dt=config.dt,
        evaluation_t1=config.evaluation_t1,
        evaluation_dt=config.dt,
    )
    tuned = pt.tune(system, config=tune_config)
    options = pt.RolloutOptions(t1=config.evaluation_t1, dt=config.dt, tolerance=config.tolerance)
    bound = tuned.system.controller.predefined_bound
    assert bound is not None  # every law gives the PT-NTSMC a predefined bound
    evaluation = pt.sweep(
        tuned.system,
        pt.BoxSampler(),
        n=config.evaluation_states,
        seed=config.evaluation_seed,
        options=options,
        progress=False,
    )
    entry: dict[str, Any] = {
        "law": name,
        "seed": seed,
        "parameters": tuned.parameters,
        "initial_parameters": tuned.initial_parameters,
        "evaluation": _metrics(evaluation, bound),
        "disturbance": {},
    }
    for amplitude in config.disturbance_amplitudes:
        disturbed = eqx.tree_at(
            lambda loop: loop.disturbance,
            tuned.system,
            pt.SinusoidalDisturbance(amplitude=amplitude, frequency=config.disturbance_frequency),
        )
        result = pt.sweep(
            disturbed,
            pt.BoxSampler(),
            n=config.evaluation_states,
            seed=config.evaluation_seed,
            options=options,
            progress=False,
        )
        entry["disturbance"][str(amplitude)] = _metrics(result, bound)
    worst = pt.worst_case(
        tuned.system,
        pt.ScenarioSampler(pt.BoxSampler(ranges=_enn_box())),
        objective="robustness",
        method="cmaes",
        budget=config.worst_case_budget,
        batch_size=config.worst_case_batch,
        seed=seed,
        options=options,
    )
    entry["worst_case"] = {
        "rho": worst.value,
        "scenario": worst.scenario,
        "falsified": worst.falsified,
    }
    entry["wall_s"] = time.perf_counter() - start
    return entry


def _enn_box() -> dict[str, tuple[float, float]]:
    """The box of network inputs the default ENN's centres cover (docs/defaults.md)."""
    return {"x1": (-1.5, 1.5), "x2": (-3.0, 3.0)}


# --- report --------------------------------------------------------------------------------


def _figure_decades(decades: dict[str, Any], path: Path) -> None:
    radii = np.asarray(decades["radii"])
    figure, ax = plt.subplots(figsize=(7.5, 4.5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for index, (colour, (name, entry)) in enumerate(
        zip(colours, decades["laws"].items(), strict=False)
    ):
        measured = np.array([np.nan if t is None else t for t in entry["measured"]])
        ax.semilogx(radii, measured, "o-", color=colour, label=f"{name} (closed loop)")
        if "closed_form_surface" in entry:
            ax.semilogx(radii, entry["closed_form_surface"], ":", color=colour, lw=1)
        diverged = np.asarray(entry["diverged"])
        if diverged.any():
            height = 1.06 + 0.025 * index  # one row of crosses per law
            ax.semilogx(radii[diverged], np.full(diverged.sum(), height), "x", color=colour)
    ax.axhline(1.0, color="k", ls="--", lw=1, label="bound $T_1 + T_2$ (prescribed time)")
    ax.axhline(0.5, color="grey", ls=":", lw=1, label="$T_1$: closed forms (dotted)")
    ax.set_xlabel("$|e(0)|$")
    ax.set_ylabel("settling time [s]")
    ax.set_ylim(0, 1.22)
    ax.set_title("ideal loop (exact model, no friction, K = 0), Heun; x: diverged")
    ax.legend(fontsize=7, loc="upper left")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def _figure_comparison(runs: dict[str, list[dict[str, Any]]], config: FamiliesConfig, path: Path):
    figure, axes = plt.subplots(1, 3, figsize=(12, 4))
    names = list(runs)
    settling = [
        [t for run in runs[name] for t in run["evaluation"]["settling_time"] if t is not None]
        for name in names
    ]
    axes[0].boxplot(settling, tick_labels=names)
    axes[0].set_ylabel("settling time [s], held-out states, all seeds")
    axes[0].tick_params(axis="x", rotation=30)
    for name in names:
        fractions = [
            np.mean([run["disturbance"][str(a)]["within_bound_fraction"] for run in runs[name]])
            for a in config.disturbance_amplitudes
        ]
        axes[1].plot(config.disturbance_amplitudes, fractions, "o-", label=name)
    axes[1].set_xlabel("sine disturbance amplitude [rad/s$^2$]")
    axes[1].set_ylabel("fraction settled within $T_1 + T_2$")
    axes[1].legend(fontsize=7)
    for i, name in enumerate(names):
        rho = [run["worst_case"]["rho"] for run in runs[name]]
        axes[2].plot(np.full(len(rho), i), rho, "o", alpha=0.7)
    axes[2].set_xticks(range(len(names)), names, rotation=30)
    axes[2].axhline(0.0, color="k", lw=1)
    axes[2].set_ylabel(r"worst-case $\rho$ over the ENN box (per seed)")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def _rankings(runs: dict[str, list[dict[str, Any]]], config: FamiliesConfig) -> dict[str, Any]:
    """Per criterion and seed, the laws ordered from best to worst, and which laws are best
    (or tied best) in every seed: a ranking is reported only where it holds across seeds."""
    criteria = {
        "settling_time_median": lambda run: run["evaluation"]["settling_time_median"] or math.inf,
        "chattering_mean": lambda run: run["evaluation"]["chattering_mean"],
        "disturbance_within_bound": lambda run: (
            -float(
                np.mean(
                    [
                        run["disturbance"][str(a)]["within_bound_fraction"]
                        for a in config.disturbance_amplitudes
                    ]
                )
            )
        ),
        "worst_case_rho": lambda run: -run["worst_case"]["rho"],
    }
    out: dict[str, Any] = {}
    for criterion, key in criteria.items():
        orders, best_sets, values_by_seed = [], [], []
        for seed_index in range(len(config.seeds)):
            values = {name: float(key(runs[name][seed_index])) for name in runs}
            ordered = sorted(values, key=lambda name: values[name])
            orders.append(ordered)
            best = min(values.values())
            best_sets.append({name for name, value in values.items() if value == best})
            values_by_seed.append(values)
        always_best = set.intersection(*best_sets) if best_sets else set()
        out[criterion] = {
            "orders": orders,
            "values": values_by_seed,
            "same_order_every_seed": all(order == orders[0] for order in orders),
            "best_or_tied_every_seed": sorted(always_best),
            "worst_every_seed": sorted(
                {o[-1] for o in orders} if len({o[-1] for o in orders}) == 1 else set()
            ),
        }
    return out


def _mean_sd(values: list[float]) -> str:
    array = np.asarray([v for v in values if v is not None], dtype=float)
    if array.size == 0:
        return "n/a"
    return f"{np.mean(array):.4g} ± {np.std(array):.2g}"


def _markdown(summary: dict[str, Any], config: FamiliesConfig) -> str:
    """The measured tables of docs/families.md."""
    lines = []
    decades = summary.get("decades")
    if decades is not None:
        radii = decades["radii"]
        shown = [i for i, r in enumerate(radii) if round(math.log10(r)) % 2 == 0]
        header = " | ".join(f"{radii[i]:.0e}" for i in shown)
        lines += [
            "**Settling time [s] against |e(0)|** (ideal loop; `—`: diverged, the law's value or"
            " the explicit step overflowing):",
            "",
            f"| law | {header} |",
            "|---|" + "---|" * len(shown),
        ]
        for name, entry in decades["laws"].items():
            cells = [
                "—" if entry["measured"][i] is None else f"{entry['measured'][i]:.3f}"
                for i in shown
            ]
            lines.append(f"| {name} | {' | '.join(cells)} |")
        lines.append("")
        holds = decades.get("prescribed_hold", [])
        if holds:
            lines += [
                "**Prescribed-time control with friction and measurement noise** (exact model,"
                f" K = 30, e(0) = 1, noise {config.prescribed_noise:g} on the sampled state):"
                " the input as the gain grows, for each freeze:",
                "",
                "| hold [s] | largest gain c1/hold | peak \\|u\\| before T − 2 hold | peak \\|u\\|"
                " after | settling time [s] (band 1e-3) |",
                "|---|---|---|---|---|",
            ]
            for h in holds:
                lines.append(
                    f"| {h['hold']:g} | {h['max_gain']:.0f} | {h['peak_u_early']:.4g} | "
                    f"{h['peak_u_near_T']:.4g} | {h['settling_time']:.4f} |"
                )
            lines.append("")
    runs = summary.get("runs")
    if runs:
        amplitudes = config.disturbance_amplitudes[-2:]
        lines += [
            f"**Fair comparison** (mean ± standard deviation over the {len(config.seeds)} seeds;"
            f" {config.evaluation_states} held-out states, the same for every law and seed):",
            "",
            r"| law | median settling [s] | max settling [s] | chattering | peak \|u\| | "
            + " | ".join(f"within bound at {a:g} rad/s²" for a in amplitudes)
            + " | worst-case ρ |",
            "|---|---|---|---|---|" + "---|" * len(amplitudes) + "---|",
        ]
        for name, entries in runs.items():
            cells = [
                _mean_sd([e["evaluation"]["settling_time_median"] for e in entries]),
                _mean_sd([e["evaluation"]["settling_time_max"] for e in entries]),
                _mean_sd([e["evaluation"]["chattering_mean"] for e in entries]),
                _mean_sd([e["evaluation"]["peak_u_max"] for e in entries]),
                *[
                    _mean_sd([e["disturbance"][str(a)]["within_bound_fraction"] for e in entries])
                    for a in amplitudes
                ],
                _mean_sd([e["worst_case"]["rho"] for e in entries]),
            ]
            lines.append(f"| {name} | {' | '.join(cells)} |")
        lines += ["", "**Rankings that hold in every seed:**", ""]
        for criterion, ranking in summary["rankings"].items():
            best = ", ".join(ranking["best_or_tied_every_seed"]) or "none"
            order = " < ".join(ranking["orders"][0]) if ranking["same_order_every_seed"] else None
            text = f"- `{criterion}`: best (or tied best) in every seed: {best}"
            text += f"; the whole order holds: {order}" if order else "; no full order holds"
            worst = ", ".join(ranking["worst_every_seed"])
            text += f"; worst in every seed: {worst}." if worst else "."
            lines.append(text)
    return "\n".join(lines) + "\n"


def _write_docs(text: str) -> None:
    page = ROOT / "docs" / "families.md"
    marker = "<!-- families-results -->"
    content = page.read_text()
    start = content.index(marker)
    end = content.find(marker, start + len(marker))
    tail = content[end + len(marker) :] if end != -1 else "\n"
    page.write_text(content[:start] + marker + "\n" + text + marker + tail)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--report", action="store_true", help="only redraw from stored results")
    args = parser.parse_args(argv)
    config = FamiliesConfig()
    out = ROOT / config.out
    out.mkdir(parents=True, exist_ok=True)
    stored = out / "config.json"
    if stored.exists() and json.loads(stored.read_text()) != json.loads(
        json.dumps(dataclasses.asdict(config))
    ):
        print(f"{stored} holds another configuration: move {out} away first", file=sys.stderr)
        return 2
    stored.write_text(json.dumps(dataclasses.asdict(config), indent=2))
    decades_path = out / "decades.json"
    if not decades_path.exists() and not args.report:
        decades_path.write_text(json.dumps(settling_by_decade(config), indent=1))
    runs: dict[str, list[dict[str, Any]]] = {}
    for name in config.laws:
        for seed in config.seeds:
            path = out / name / f"seed{seed}.json"
            if not path.exists() and not args.report:
                path.parent.mkdir(parents=True, exist_ok=True)
                entry = compare_one(name, seed, config)
                path.write_text(json.dumps(entry, indent=1))
                print(f"{name} seed {seed}: {entry['wall_s']:.1f} s", flush=True)
            if path.exists():
                runs.setdefault(name, []).append(json.loads(path.read_text()))
    figures = ROOT / "docs" / "figures"
    decades = json.loads(decades_path.read_text()) if decades_path.exists() else None
    if decades is not None:
        _figure_decades(decades, figures / "families_decades.png")
    complete = {name: r for name, r in runs.items() if len(r) == len(config.seeds)}
    summary: dict[str, Any] = {"config": dataclasses.asdict(config), "decades": decades}
    if complete:
        _figure_comparison(complete, config, figures / "families_comparison.png")
        summary["rankings"] = _rankings(complete, config)
        summary["runs"] = {
            name: [
                {key: run[key] for key in ("seed", "parameters", "worst_case", "wall_s")}
                | {
                    "evaluation": {
                        k: v for k, v in run["evaluation"].items() if k != "settling_time"
                    },
                    "disturbance": {
                        a: {k: v for k, v in m.items() if k != "settling_time"}
                        for a, m in run["disturbance"].items()
                    },
                }
                for run in r
            ]
            for name, r in complete.items()
        }
    (figures / "families.json").write_text(json.dumps(summary, indent=1))
    _write_docs(_markdown(summary, config))
    print(f"written {figures / 'families.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
