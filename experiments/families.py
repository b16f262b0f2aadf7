"""The field's predefined-time laws compared: settling time by decade, and a fair tuning.

The experiment of docs/families.md. Two parts:

1. **Settling time against |e(0)|.** For every law of ``laws`` (the same law in the surface (7)
   and in the reaching law (25), each with predefined time 0.5 s, so the bound is 1 s) and for
   the prescribed-time controller, the ideal loop (exact model, no friction, ``K = 0``: the
   switching term is not needed without a disturbance and its chattering would hide the small
   errors) is started from ``e(0) = r``, ``e'(0) = 0`` for ``r`` over ``decades``, and the
   time at which ``|e|`` enters the band ``band`` is measured. Beside it: each law's closed
   form ``T1(r)`` of the surface phase (the reaching phase adds at most ``T2``).
2. **A fair comparison.** On the paper's arm with friction and the ENN (no actuator limit),
   every law's shape parameters and ``K`` are tuned by `ptsmc_jax.tune` with the same
   `TuneConfig` (method, budget, loss weights, training states of the seed) and the same
   *budgets* of the loss (`TuningLoss.peak_control_budget`, ``.chattering_budget``): the
   default arctan law's (the paper's gains) largest per-state peak ``|u|`` and chattering over
   the training states of every seed, on the tuning horizon (``budgets.json``), so every law
   is tuned to at most the paper law's effort. The budgets reached are checked on the tuner's
   training and held-out states, as the loss measures them. Then, on the same held-out states
   for every law and seed: the settling-time distribution, the chattering and peak ``|u|``
   reached, a sinusoidal disturbance sweep beyond the margin ``K - ell`` of (39)-(40), and the
   worst-case robustness ``rho`` (`ptsmc_jax.worst_case`) over the ENN's box. Repeated for
   every seed of ``seeds``; docs/families.md ranks two laws only where their order holds in
   every seed.

It writes ``results/families/decades.json``, ``budgets.json`` and ``<law>/seed<k>.json`` (one
per finished run: an interrupted experiment continues where it stopped; the configuration is
saved beside them as ``config.json`` and a run made with another configuration is refused),
then ``docs/figures/families_decades.png``, ``docs/figures/families_comparison.png`` and
``docs/figures/families.json`` (the configuration and every number of the page).

Usage: ``python experiments/families.py [--report]`` (about 7 minutes on two shared cores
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

# The tuner's own draw of a seed's training and held-out states (the budgets' states).
from ptsmc_jax._workflows._tune_batches import sample_initial_states  # noqa: E402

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
    # No shared actuator limit: the tuner enforces the budgets (TuningLoss.peak_control_budget,
    # .chattering_budget), each the default arctan law's largest per-state value over the
    # training states of every seed (budgets.json), times budget_scale.
    actuator_limit: float | None = None
    budget_scale: float = 1.0
    budget_weight: float = 1e3
    tune_method: str = "cmaes"
    # 24 generations of 8 on 16 training states: the budgets bind per training state, and
    # in a first run with 8 states and 12 generations a tuned law exceeded the peak budget by
    # up to 24 % on held-out states of the same box (docs/families.md).
    tune_steps: int = 24
    population_size: int = 8
    batch_size: int = 16
    heldout_size: int = 16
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
    if config.actuator_limit is None:
        return system
    return eqx.tree_at(lambda loop: loop.actuator, system, pt.Actuator(limit=config.actuator_limit))


def _tune_config(name: str, seed: int, config: FamiliesConfig, loss: pt.TuningLoss):
    return pt.TuneConfig(
        parameters=(*TUNED[name], "K"),
        method=config.tune_method,
        steps=config.tune_steps,
        population_size=config.population_size,
        batch_size=config.batch_size,
        heldout_size=config.heldout_size,
        seed=seed,
        t1=config.t1,
        dt=config.dt,
        evaluation_t1=config.t1,  # the tuner's own held-out check: the budgets' horizon
        evaluation_dt=config.dt,
        loss=loss,
    )


def _per_state_budget_terms(
    system: pt.ClosedLoop, states: Any, config: FamiliesConfig, loss: pt.TuningLoss
) -> dict[str, list[float]]:
    """Per state: the peak ``|u|`` and the chattering ``C`` (+ ``H``, zero for this
    discontinuous loop) that the budgets cap, on the tuning horizon, as the loss measures them."""
    measuring = dataclasses.replace(loss, peak_control_budget=loss.peak_control_budget or 1.0)
    evaluation = pt.evaluate_gains(
        system,
        states,
        options=pt.RolloutOptions(t1=config.t1, dt=config.dt, tolerance=loss.tolerance),
        loss=measuring,
    )
    terms = evaluation.terms
    assert terms.peak_control is not None
    chattering = np.asarray(terms.chattering) + np.asarray(terms.hidden_chattering)
    return {
        "peak_control": np.asarray(terms.peak_control, dtype=float).tolist(),
        "chattering": chattering.astype(float).tolist(),
        "diverged": np.asarray(evaluation.diverged).tolist(),
    }


def budgets(config: FamiliesConfig) -> dict[str, Any]:
    """The budgets: the default arctan law's (the paper's gains) largest per-state peak
    ``|u|`` and chattering over the training states of every seed, times ``budget_scale``."""
    system = _paper_loop(_law_controller("arctan", config), config)
    loss = pt.TuningLoss()
    per_seed = {}
    for seed in config.seeds:
        train, _ = sample_initial_states(_tune_config("arctan", seed, config, loss))
        per_seed[str(seed)] = _per_state_budget_terms(system, train, config, loss)
    peak = max(max(v["peak_control"]) for v in per_seed.values())
    chattering = max(max(v["chattering"]) for v in per_seed.values())
    return {
        "peak_control_budget": config.budget_scale * peak,
        "chattering_budget": config.budget_scale * chattering,
        "arctan_default": per_seed,
    }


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


def compare_one(
    name: str, seed: int, config: FamiliesConfig, budget: dict[str, Any]
) -> dict[str, Any]:
    start = time.perf_counter()
    system = _paper_loop(_law_controller(name, config), config)
    loss = pt.TuningLoss(
        peak_control_budget=budget["peak_control_budget"],
        chattering_budget=budget["chattering_budget"],
        budget_weight=config.budget_weight,
    )
    tune_config = _tune_config(name, seed, config, loss)
    tuned = pt.tune(system, config=tune_config)
    train, heldout = sample_initial_states(tune_config)
    count = config.evaluation_states
    evaluation_states = pt.BoxSampler().sample(config.evaluation_seed, np.arange(count), count)
    achieved = {
        label: {
            when: _per_state_budget_terms(candidate, states, config, loss)
            for when, candidate in (("before", system), ("after", tuned.system))
        }
        for label, states in (
            ("train", train),
            ("heldout", heldout),
            ("evaluation", evaluation_states),
        )
    }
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
        "budget_terms": achieved,
        "tune_heldout": tuned.evaluation,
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


def _figure_comparison(
    runs: dict[str, list[dict[str, Any]]],
    config: FamiliesConfig,
    budget: dict[str, Any],
    path: Path,
):
    figure, axes = plt.subplots(1, 4, figsize=(16, 4))
    names = list(runs)
    for i, name in enumerate(names):
        for run in runs[name]:
            b = _budget_summary(run)
            for label, marker in (("train", "o"), ("heldout", "s")):
                peak = b[label]["after"]["peak_control_max"] / budget["peak_control_budget"]
                chat = b[label]["after"]["chattering_max"] / budget["chattering_budget"]
                axes[3].plot(i - 0.12, peak, marker, color="C0", alpha=0.6, ms=4)
                axes[3].plot(i + 0.12, chat, marker, color="C1", alpha=0.6, ms=4)
    axes[3].plot([], [], "o", color="C0", label="peak |u| (o train, s held-out)")
    axes[3].plot([], [], "o", color="C1", label="chattering (o train, s held-out)")
    axes[3].axhline(1.0, color="k", lw=1)
    axes[3].set_xticks(range(len(names)), names, rotation=30)
    axes[3].set_ylabel("largest per-state value / budget (per seed)")
    axes[3].legend(fontsize=7, loc="lower left")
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


def _budget_summary(run: dict[str, Any]) -> dict[str, Any]:
    """Per set of states (the seed's training and held-out states of the tuner, the 48
    evaluation states) and before/after tuning: the largest peak ``|u|``, the largest and the
    mean chattering (tuning horizon), as the budgets measure them."""
    return {
        label: {
            when: {
                "peak_control_max": float(max(terms["peak_control"])),
                "chattering_max": float(max(terms["chattering"])),
                "chattering_mean": float(np.mean(terms["chattering"])),
            }
            for when, terms in by_when.items()
        }
        for label, by_when in run["budget_terms"].items()
    }


#: The criteria ranked, each a key of a run (smaller is better) and its description.
CRITERIA: dict[str, tuple[Any, str]] = {
    "settling_time_median": (
        lambda run, config: run["evaluation"]["settling_time_median"] or math.inf,
        "median settling time, held-out states",
    ),
    "settling_time_max": (
        lambda run, config: run["evaluation"]["settling_time_max"],
        "largest settling time, held-out states",
    ),
    "chattering_mean": (
        lambda run, config: run["evaluation"]["chattering_mean"],
        "mean chattering over 2 s, held-out states",
    ),
    "disturbance_within_bound": (
        lambda run, config: (
            -float(
                np.mean(
                    [
                        run["disturbance"][str(a)]["within_bound_fraction"]
                        for a in config.disturbance_amplitudes
                    ]
                )
            )
        ),
        "fraction within the bound, mean over the sine amplitudes (larger is better)",
    ),
    "worst_case_rho": (
        lambda run, config: -run["worst_case"]["rho"],
        "worst-case rho over the ENN box (larger is better)",
    ),
}


def _rankings(runs: dict[str, list[dict[str, Any]]], config: FamiliesConfig) -> dict[str, Any]:
    """Per criterion: the laws ordered from best to worst in each seed, the ranks, and every
    pair of laws whose order is the same (strictly) in every seed: a ranking is reported only
    where it holds across seeds."""
    out: dict[str, Any] = {}
    names = list(runs)
    for criterion, (key, description) in CRITERIA.items():
        values_by_seed = [
            {name: float(key(runs[name][index], config)) for name in names}
            for index in range(len(config.seeds))
        ]
        orders = [sorted(names, key=lambda name: values[name]) for values in values_by_seed]
        ranks = {name: [order.index(name) + 1 for order in orders] for name in names}
        holds = [
            [a, b]
            for a in names
            for b in names
            if a != b and all(values[a] < values[b] for values in values_by_seed)
        ]
        best = [name for name in names if all(a == name or [name, a] in holds for a in names)]
        worst = [name for name in names if all(a == name or [a, name] in holds for a in names)]
        out[criterion] = {
            "description": description,
            "orders": orders,
            "ranks": ranks,
            "values": values_by_seed,
            "same_order_every_seed": all(order == orders[0] for order in orders),
            "pairs_holding_every_seed": holds,
            "best_every_seed": best,
            "worst_every_seed": worst,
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
    budget = summary.get("budget")
    if runs and budget is not None:
        peak_budget, chattering_budget = budget["peak_control_budget"], budget["chattering_budget"]
        lines += [
            f"**Budgets**: peak $|u| \\le {peak_budget:.4g}$ and chattering $\\le"
            f" {chattering_budget:.4g}$ per trajectory (horizon {config.t1:g} s), the default"
            " arctan law's largest values over the training states of every seed. Achieved,"
            " per law and seed, on the tuner's training and held-out states (the largest"
            " per-state value; ✓: within the budget, to 0.1 %), and the mean chattering on the"
            f" held-out states (default arctan: {budget['arctan_default_heldout_mean']:.4g}):",
            "",
            "| law | seed | peak \\|u\\| train | peak \\|u\\| held-out | chattering train |"
            " chattering held-out | mean chattering held-out | peak \\|u\\| on the"
            f" {config.evaluation_states} evaluation states (wider box; default arctan"
            f" {budget['arctan_default_evaluation_peak']:.4g}) |",
            "|---|---|---|---|---|---|---|---|",
        ]

        def cell(value: float, limit: float) -> str:
            return f"{value:.4g} {'✓' if value <= limit * 1.001 else '✗'}"

        for name, entries in runs.items():
            for e in entries:
                b = e["budget"]
                lines.append(
                    f"| {name} | {e['seed']} | "
                    f"{cell(b['train']['after']['peak_control_max'], peak_budget)} | "
                    f"{cell(b['heldout']['after']['peak_control_max'], peak_budget)} | "
                    f"{cell(b['train']['after']['chattering_max'], chattering_budget)} | "
                    f"{cell(b['heldout']['after']['chattering_max'], chattering_budget)} | "
                    f"{b['heldout']['after']['chattering_mean']:.4g} | "
                    f"{b['evaluation']['after']['peak_control_max']:.4g} |"
                )
        lines.append("")
        amplitudes = config.disturbance_amplitudes[-2:]
        lines += [
            f"**Fair comparison** (mean ± standard deviation over the {len(config.seeds)} seeds;"
            f" {config.evaluation_states} held-out states, the same for every law and seed;"
            f" horizon {config.evaluation_t1:g} s):",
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
        rankings = summary["rankings"]
        seeds = ", ".join(str(seed) for seed in config.seeds)
        lines += [
            "",
            f"**Ranks** (1 = best) of each law in seeds {seeds}, per criterion; **bold**: the"
            " same rank in every seed:",
            "",
            "| law | " + " | ".join(f"`{c}`" for c in rankings) + " |",
            "|---|" + "---|" * len(rankings),
        ]
        for name in runs:
            cells = []
            for ranking in rankings.values():
                ranks = ranking["ranks"][name]
                text = ", ".join(str(r) for r in ranks)
                cells.append(f"**{text}**" if len(set(ranks)) == 1 else text)
            lines.append(f"| {name} | {' | '.join(cells)} |")
        lines += ["", "**What holds in every seed** (A < B: A better than B in every seed):", ""]
        for criterion, ranking in rankings.items():
            pairs = ranking["pairs_holding_every_seed"]
            text = f"- `{criterion}` ({ranking['description']}): "
            if ranking["same_order_every_seed"]:
                text += "the whole order holds: " + " < ".join(ranking["orders"][0])
            elif pairs:
                text += "; ".join(f"{a} < {b}" for a, b in pairs) + "; no other pair"
            else:
                text += "no pair of laws keeps its order"
            if ranking["best_every_seed"]:
                text += f"; best in every seed: {', '.join(ranking['best_every_seed'])}"
            if ranking["worst_every_seed"]:
                text += f"; worst in every seed: {', '.join(ranking['worst_every_seed'])}"
            lines.append(text + ".")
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
    budgets_path = out / "budgets.json"
    if not budgets_path.exists() and not args.report:
        budgets_path.write_text(json.dumps(budgets(config), indent=1))
    budget = json.loads(budgets_path.read_text()) if budgets_path.exists() else None
    runs: dict[str, list[dict[str, Any]]] = {}
    for name in config.laws:
        for seed in config.seeds:
            path = out / name / f"seed{seed}.json"
            if not path.exists() and not args.report:
                assert budget is not None
                path.parent.mkdir(parents=True, exist_ok=True)
                entry = compare_one(name, seed, config, budget)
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
    if budget is not None:
        summary["budget"] = {
            "peak_control_budget": budget["peak_control_budget"],
            "chattering_budget": budget["chattering_budget"],
        }
    if complete and budget is not None:
        arctan = complete.get("arctan", [])
        summary["budget"]["arctan_default_heldout_mean"] = (
            float(
                np.mean(
                    [_budget_summary(r)["heldout"]["before"]["chattering_mean"] for r in arctan]
                )
            )
            if arctan
            else math.nan
        )
        summary["budget"]["arctan_default_evaluation_peak"] = max(
            (_budget_summary(r)["evaluation"]["before"]["peak_control_max"] for r in arctan),
            default=math.nan,
        )
        assert budget is not None
        _figure_comparison(complete, config, budget, figures / "families_comparison.png")
        summary["rankings"] = _rankings(complete, config)
        summary["runs"] = {
            name: [
                {key: run[key] for key in ("seed", "parameters", "worst_case", "wall_s")}
                | {
                    "budget": _budget_summary(run),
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
