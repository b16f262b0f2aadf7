"""Robust gain design: tuning over scenarios, CVaR, adversarial rounds, gradient-free tuners.

Short horizons (0.3 s at dt = 1e-3, 4 states) as in test_tune.py; each run below is shared by
the tests that read it, so each compiled program is built once per module.
"""

import dataclasses
import json
import math

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SHORT_TUNE_CONFIG

import ptsmc_jax as pj
from ptsmc_jax import cli, cvar_weights, get_parameters, resolve_lower_bounds, risk_value
from ptsmc_jax._execute import CallbackProgress, read_arrays
from ptsmc_jax._loop import resolve_parameters, to_unconstrained
from ptsmc_jax._search import FINITE_WORST
from ptsmc_jax._workflows import (
    combine_state_gradients,
    parse_risk,
    read_history,
    sample_initial_states,
    sample_scenarios,
    save_tuning,
    tuning_scenario_sampler,
)

CONFIG = dataclasses.replace(SHORT_TUNE_CONFIG, steps=6, heldout_size=8)
#: Mass and length of the true arm within +-30 % (the controller's model stays nominal).
SCENARIOS = pj.ParameterSampler(
    (pj.ParameterRange("plant.mass", 0.7, 1.3), pj.ParameterRange("plant.length", 0.7, 1.3))
)
ELL = float(pj.paper_example("ptntsmc").plant.disturbance_bound())


@pytest.fixture(scope="module")
def scenario_run() -> pj.TuneResult:
    return pj.tune("ptntsmc", config=CONFIG, scenarios=SCENARIOS)


@pytest.fixture(scope="module")
def gradient_free_runs(tmp_path_factory) -> dict[str, tuple[pj.TuneResult, object]]:
    """CMA-ES and Nelder-Mead with a wide sigma (steps that would leave any box), saved."""
    runs = {}
    for method in ("cmaes", "nelder-mead"):
        config = CONFIG.from_dict(
            CONFIG.to_dict() | {"method": method, "steps": 3, "population_size": 4, "sigma": 4.0}
        )
        out = tmp_path_factory.mktemp(method)
        result = pj.tune("ptntsmc", config=config, resume=out)
        save_tuning(out, result)
        runs[method] = (result, out)
    return runs


# ------------------------------------------------------------------------------------ risk


def test_cvar_of_a_known_batch_equals_its_definition():
    losses = np.arange(1.0, 11.0)  # 1 .. 10
    # the worst 25 % of 10 is 2.5 losses: 10 and 9 in full, half of 8
    assert risk_value(losses, 0.25) == pytest.approx((10 + 9 + 0.5 * 8) / 2.5, rel=1e-15)
    assert risk_value(losses, 1.0) == pytest.approx(5.5, rel=1e-15)
    assert risk_value(losses, 0.1) == pytest.approx(10.0, rel=1e-15)
    shuffled = np.random.default_rng(0).permutation(losses)
    weights = np.asarray(cvar_weights(jnp.asarray(shuffled), 0.25))
    assert weights.sum() == pytest.approx(1.0, rel=1e-15)
    np.testing.assert_allclose(weights[shuffled == 10], 0.4)
    np.testing.assert_allclose(weights[shuffled == 8], 0.2)
    assert np.all(weights[shuffled < 8] == 0)
    assert math.isnan(risk_value(np.asarray([1.0, np.nan]), 0.5))


def test_cvar_gradient_is_the_weighted_sum_of_the_worst_gradients():
    values = jnp.asarray([1.0, 4.0, 2.0, 3.0])
    gradients = jnp.asarray([[1.0, 0.0], [0.0, 1.0], [2.0, 2.0], [3.0, -1.0]])
    value, gradient, dropped = combine_state_gradients(values, gradients, None, 0.5)
    assert float(value) == pytest.approx(3.5)  # the mean of 4 and 3
    np.testing.assert_allclose(np.asarray(gradient), [1.5, 0.0])
    assert int(dropped) == 0
    mean, mean_gradient, _ = combine_state_gradients(values, gradients, None, 1.0)
    assert float(mean) == pytest.approx(2.5)
    np.testing.assert_allclose(np.asarray(mean_gradient), [1.5, 0.5])


@pytest.mark.parametrize("risk", ["cvar:0", "cvar:1.5", "cvar:-0.1", "cvar:x", "var:0.1", "max"])
def test_bad_risk_is_refused_by_name(risk):
    with pytest.raises(ValueError, match="risk"):
        parse_risk(risk)
    with pytest.raises(ValueError, match="risk"):
        pj.TuneConfig(risk=risk)


# ---------------------------------------------------------------------------- scenarios


def test_scenario_tuning_lowers_the_heldout_scenario_loss(scenario_run):
    result = scenario_run
    assert result.stats["scenarios"]["parameters"]["ranges"].keys() == {
        "plant.mass",
        "plant.length",
    }
    assert result.stats["training_scenarios"] == CONFIG.batch_size
    assert result.heldout_loss_after < result.heldout_loss_before
    assert result.evaluation["after"]["loss"] < result.evaluation["before"]["loss"]
    # the tuned system keeps the nominal model: the scenarios varied the true plant only
    assert result.system.model is not None
    nominal = pj.paper_example().plant
    assert isinstance(result.system.model, pj.SingleJointArm)
    assert isinstance(nominal, pj.SingleJointArm)
    assert float(result.system.model.mass) == float(nominal.mass)


def test_heldout_scenarios_are_not_the_training_ones():
    system = pj.paper_example()
    sampler = tuning_scenario_sampler(SCENARIOS, CONFIG)
    assert sampler is not None
    train, heldout = sample_scenarios(sampler, CONFIG, system)
    assert train["initial_states"].shape == (CONFIG.batch_size, 2)
    assert heldout["initial_states"].shape == (CONFIG.heldout_size, 2)
    masses = set(train["parameters"]["plant.mass"]) & set(heldout["parameters"]["plant.mass"])
    assert not masses
    lower, upper = CONFIG.initial_box
    assert np.all(train["initial_states"] >= lower) and np.all(train["initial_states"] <= upper)


def test_evaluate_gains_of_scenarios_equals_each_scenario_alone():
    system = pj.with_nominal_model(pj.paper_example())
    states = np.asarray([[0.3, -0.2], [-0.5, 0.1]])
    assert isinstance(system.plant, pj.SingleJointArm)
    masses = np.asarray([0.8, 1.2]) * float(system.plant.mass)
    batch = pj.evaluate_gains(
        system,
        states,
        parameters={"plant.mass": masses},
        options=pj.RolloutOptions(t1=0.3, dt=1e-3),
    )
    for i in range(2):
        alone = pj.set_leaves(system, {"plant.mass": masses[i]})
        single = pj.evaluate_gains(
            alone, states[i : i + 1], options=pj.RolloutOptions(t1=0.3, dt=1e-3)
        )
        np.testing.assert_allclose(float(batch.loss[i]), float(single.loss[0]), rtol=1e-12)


# -------------------------------------------------------------------------- adversarial


def test_an_adversarial_round_adds_the_found_scenarios_to_the_batch(tmp_path):
    config = CONFIG.from_dict(
        CONFIG.to_dict()
        | {
            "steps": 2,
            "adversarial": {"every": 1, "budget": 8, "batch_size": 4, "method": "random", "add": 2},
        }
    )
    result = pj.tune("ptntsmc", config=config, scenarios=SCENARIOS, resume=tmp_path)
    rounds = result.stats["adversarial_rounds"]
    assert [entry["step"] for entry in rounds] == [0, 1]
    assert result.stats["training_scenarios"] == CONFIG.batch_size + 2 * 2
    # each round's found scenarios are stored with the batch of its step (the run replays them)
    saved = [read_arrays(tmp_path / "chunks" / f"chunk_{k:05d}.npz") for k in range(2)]
    added = sum(len(arrays["adversary_states"]) for arrays in saved)
    assert added == 4
    for entry, arrays in zip(rounds, saved, strict=True):
        states = arrays["adversary_states"]
        names = [str(name) for name in arrays["adversary_names"]]
        assert names == ["plant.mass", "plant.length"]
        for j, scenario in enumerate(entry["scenarios"]):
            np.testing.assert_allclose(states[j], [scenario["x1_0"], scenario["x2_0"]])
            for i, name in enumerate(names):
                assert arrays[f"adversary_parameter_{i}"][j] == pytest.approx(scenario[name])
    # the first search ran against the initial gains: its worst is what the batch gained
    assert rounds[0]["objective"] == "settling_time"


def test_adversarial_needs_the_gradient_method():
    with pytest.raises(ValueError, match="adversarial"):
        pj.TuneConfig(method="cmaes", adversarial={"every": 2})  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match="adversarial add"):
        pj.AdversarialConfig(add=0)


# ---------------------------------------------------------------------- gradient-free


def _key_paths(tree, prefix="") -> set[str]:
    if isinstance(tree, dict):
        paths = set()
        for key, value in tree.items():
            paths |= _key_paths(value, f"{prefix}{key}.")
        return paths
    return {prefix}


def test_gradient_free_methods_write_the_report_fields_of_gradient_tuning(
    gradient_free_runs, tmp_path
):
    reference = pj.tune("ptntsmc", config=CONFIG.from_dict(CONFIG.to_dict() | {"steps": 1}))
    save_tuning(tmp_path, reference)
    fields = _key_paths(json.loads((tmp_path / "report.json").read_text()))
    columns = set(read_history(tmp_path / "history.csv"))
    # the stats hold per-step lists whose length differs; compare the names only
    for method, (result, out) in gradient_free_runs.items():
        report = json.loads((out / "report.json").read_text())
        assert _key_paths(report) == fields, method
        assert set(read_history(out / "history.csv")) == columns, method
        assert report["stats"]["method"] == method
        assert report["discontinuous"]["heldout_loss_after"] == result.evaluation["after"]["loss"]


def test_gradient_free_tuners_record_the_best_loss_so_far(gradient_free_runs):
    for method, (result, out) in gradient_free_runs.items():
        losses = result.history["loss"]
        assert np.all(np.diff(losses) <= 0), method  # the best so far never rises
        assert result.stats["batch_evaluations"] > 0, method
        # Independently of that bookkeeping: the running minimum of the raw batch losses the
        # run stored, every evaluation in order (a diverged one, NaN, counts as the worst
        # finite loss), ends at the reported best, and each row is one of its values ...
        chunks = sorted((out / "chunks").glob("chunk_*.npz"))
        raw = np.concatenate([read_arrays(path)["value"] for path in chunks])
        assert raw.size == result.stats["batch_evaluations"], method
        running = np.minimum.accumulate(np.where(np.isfinite(raw), raw, FINITE_WORST))
        assert losses[-1] == running[-1], method
        assert np.all(np.isin(losses, running)), method
        if method == "cmaes":  # a row per generation: the best up to its last candidate
            size = result.config.population_size
            np.testing.assert_array_equal(losses[:-1], running[size - 1 :: size], err_msg=method)
        # ... and the best gains recorded with each row give that row's loss again (the mean
        # J_b of the discontinuous loop over the training states).
        train, _ = sample_initial_states(result.config)
        for row, loss in enumerate(losses):
            gains = {name: float(result.history[name][row]) for name in result.parameters}
            system = pj.with_parameters(pj.paper_example("ptntsmc"), gains)
            config = result.config
            options = pj.RolloutOptions(t1=config.t1, dt=config.dt, tolerance=config.loss.tolerance)
            again = pj.evaluate_gains(system, train, options=options, loss=config.loss)
            assert float(np.mean(again.loss)) == pytest.approx(loss, rel=1e-9), (method, row)


def test_constraints_hold_for_every_method(gradient_free_runs, scenario_run):
    results = {"gradient": scenario_run} | {m: r for m, (r, _) in gradient_free_runs.items()}
    for method, result in results.items():
        history = result.history
        assert np.all((history["eta1"] > 0) & (history["eta1"] < 1)), method
        assert np.all((history["eta2"] > 0) & (history["eta2"] < 1)), method
        assert np.all(history["K"] > ELL), method
        for rate in ("lambda1", "lambda2", "lambda3", "lambda4"):
            assert np.all(history[rate] > 0), (method, rate)
        for name, value in result.parameters.items():
            assert math.isfinite(value), (method, name)


def test_a_resumed_gradient_free_run_replays_its_evaluations(gradient_free_runs):
    for method, (result, out) in gradient_free_runs.items():
        notes: list[str] = []
        progress = CallbackProgress(lambda done, total: None, on_note=notes.append)
        again = pj.tune("ptntsmc", config=result.config, resume=out, progress=progress)
        assert again.parameters == result.parameters, method
        np.testing.assert_array_equal(again.history["loss"], result.history["loss"])
        # every evaluation came from the store, none was computed again
        if method == "cmaes":  # the driver replays stored generations (run_search)
            reused = f"resuming: {result.config.steps} batches reused"
        else:  # scipy asks again, and each evaluation is answered from the store
            reused = f"resuming: {result.stats['batch_evaluations']} evaluations reused"
        assert any(reused in note for note in notes), notes


class _Interrupt(Exception):
    pass


def test_tune_takes_any_search_method_by_name_or_as_an_object(gradient_free_runs, tmp_path):
    result, _ = gradient_free_runs["cmaes"]
    cmaes = pj.CMAES(population_size=4, sigma=4.0, unit_cube=False)  # its mean: u0
    again = pj.tune("ptntsmc", config=result.config, method=cmaes)
    assert again.parameters == result.parameters
    np.testing.assert_array_equal(again.history["loss"], result.history["loss"])
    # A unit-cube method searches the box u0 +- sigma, and resumes by replay like the others.
    box = CONFIG.from_dict(CONFIG.to_dict() | {"steps": 2, "population_size": 4, "sigma": 0.5})

    def stop_after_one(step, loss, parameters):
        raise _Interrupt

    with pytest.raises(_Interrupt):
        pj.tune("ptntsmc", config=box, method="sobol", resume=tmp_path, callback=stop_after_one)
    resumed = pj.tune("ptntsmc", config=box, method="sobol", resume=tmp_path)
    fresh = pj.tune("ptntsmc", config=box, method="sobol")
    assert resumed.stats["method"] == "sobol" and resumed.stats["resumed_from_step"] == 1
    assert resumed.parameters == fresh.parameters
    np.testing.assert_array_equal(resumed.history["loss"], fresh.history["loss"])
    assert fresh.stats["batch_evaluations"] == 8
    system = pj.paper_example("ptntsmc")
    names = resolve_parameters(system, None)
    bounds = resolve_lower_bounds(system, names, None)
    u0 = np.asarray(to_unconstrained(system, names, get_parameters(system), bounds))
    u = np.asarray(to_unconstrained(system, names, fresh.parameters, bounds))
    assert np.all(np.abs(u - u0) <= 0.5 + 1e-6)


# ---------------------------------------------------------------------------- the CLI


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--risk", "cvar:0"], "risk"),
        (["--risk", "cvar:2"], "risk"),
        (["--method", "simplex"], "--method"),
        (["--vary", "plant.mass=2:1"], "plant.mass"),
        (["--vary", "plant.mass=1:"], "plant.mass"),
        (["--adversarial-budget", "8"], "--adversarial"),
        (["--adversarial", "--adversarial-objective", "speed"], "objective"),
        (["--adversarial", "--method", "cmaes"], "adversarial"),
    ],
)
def test_bad_tuning_input_exits_2_naming_it(flags, named, tmp_path, capsys):
    try:
        code = cli.main(["tune", *flags, "--steps", "1", "--out", str(tmp_path)])
    except SystemExit as exit:  # argparse refuses a choice itself, with code 2
        code = exit.code
    assert code == 2
    assert named in capsys.readouterr().err
