"""Scenarios: varied leaves of the true loop, disturbances, actuator limits, sampled-data
control, and the executor's store under them (small: N <= 24, t1 <= 0.2 s, dt = 1e-3)."""

import dataclasses
import json
import math
import os
import stat
from typing import Any, cast

import equinox as eqx
import numpy as np
import pytest

import ptsmc_jax as pj
from ptsmc_jax import leaf_paths, set_leaves
from ptsmc_jax._execute import CallbackProgress, ChunkStore, decode_float, to_json
from ptsmc_jax._scenarios import check_leaf_name
from ptsmc_jax.cli import main as cli_main

T1, DT, N, SEED, CHUNK = 0.2, 1e-3, 12, 3, 5
BOX = pj.BoxSampler(x1_range=(-0.5, 0.5), x2_range=(-0.5, 0.5))
MASS = pj.ParameterRange("plant.mass", 1.0, 2.5)
STATIC = pj.ParameterRange("plant.friction.static", 0.0, 2.0)


def _sweep(system, sampler, **kwargs):
    options: dict[str, Any] = dict(
        n=N, seed=SEED, options=pj.RolloutOptions(t1=T1, dt=DT), chunk_size=CHUNK, progress=False
    )
    return pj.sweep(system, sampler, **(options | kwargs))


def _set(system, field: str, value):
    return eqx.tree_at(
        lambda loop: getattr(loop, field), system, value, is_leaf=lambda x: x is None
    )


@pytest.fixture(scope="module")
def system():
    return pj.paper_example("ptntsmc", "exact")


@pytest.fixture(scope="module")
def varied_sampler():
    return pj.ScenarioSampler(BOX, pj.ParameterSampler((MASS, STATIC)))


@pytest.fixture(scope="module")
def varied(system, varied_sampler, tmp_path_factory):
    out = tmp_path_factory.mktemp("varied")
    return out, _sweep(system, varied_sampler, out=out)


def _columns_equal(a, b, names=("settling_time", "reaching_time", "ise", "peak_u", "chattering")):
    for name in (*names, "initial_states", "result", "divergence_time"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# ---------------------------------------------------------------------------- leaves and paths


def test_leaf_paths_name_what_print_shows(system):
    paths = leaf_paths(system)
    for name in ("plant.mass", "plant.friction.coulomb", "reference.amplitude", "actuator.limit"):
        assert name in paths and name.split(".")[-1] in repr(system)
    assert "controller.reaching_law.K" in paths
    summed = _set(system, "disturbance", pj.SinusoidalDisturbance() + pj.StepDisturbance())
    assert check_leaf_name(summed, "disturbance.terms.1.amplitude") == (
        "disturbance.terms[1].amplitude"
    )
    changed = set_leaves(summed, {"disturbance.terms[1].amplitude": 4.0, "plant.mass": 2.0})
    assert float(changed.disturbance.terms[1].amplitude) == 4.0
    assert float(changed.plant.mass) == 2.0 and float(summed.plant.mass) == 1.5


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("plant.nope", r"no leaf of that name; did you mean"),
        ("plant", r"is a module, not a leaf"),
        ("approximator_input", r"static field"),
        ("plant.friction.printed", r"static field"),
        ("plant..mass", r"dotted path"),
    ],
)
def test_bad_leaf_names_are_refused_by_name(system, name, message):
    with pytest.raises(ValueError, match=message):
        check_leaf_name(system, name)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("plant.mass=2:1", r"LOW must not exceed HIGH"),
        ("plant.mass=-1:2:log", r"log range needs 0 < LOW"),
        ("plant.mass=a:b", r"must be numbers"),
        ("plant.mass", r"NAME=LOW:HIGH"),
        ("plant.mass=1:2:3", r"NAME=LOW:HIGH"),
    ],
)
def test_bad_ranges_are_refused(text, message):
    with pytest.raises(ValueError, match=message):
        pj.parse_range(text)


def test_parse_range_forms():
    assert pj.parse_range("plant.mass=1:2") == pj.ParameterRange("plant.mass", 1.0, 2.0)
    assert pj.parse_range("plant.mass=1:2:log").log
    assert pj.parse_range("plant.mass=1.5") == pj.ParameterRange("plant.mass", 1.5, 1.5)


# ----------------------------------------------------------------------------------- designs


@pytest.mark.parametrize("design", ["random", "sobol", "lhs"])
def test_parameter_designs_stay_in_range_and_do_not_depend_on_chunking(design):
    ranges = (pj.ParameterRange("a", 1.0, 2.0), pj.ParameterRange("b", 1e-2, 1e2, log=True))
    sampler = pj.ParameterSampler(ranges, design=design)
    n = 64
    whole = sampler.sample(5, np.arange(n), n)
    pieces = [sampler.sample(5, np.arange(i, min(i + 9, n)), n) for i in range(0, n, 9)]
    for name in ("a", "b"):
        np.testing.assert_array_equal(whole[name], np.concatenate([p[name] for p in pieces]))
    assert np.all((whole["a"] >= 1.0) & (whole["a"] <= 2.0))
    assert np.all((whole["b"] >= 1e-2) & (whole["b"] <= 1e2))
    # log-uniform: about half of the points lie below the geometric mean 1
    assert 0.3 < np.mean(whole["b"] < 1.0) < 0.7
    assert not np.array_equal(whole["a"], sampler.sample(6, np.arange(n), n)["a"])
    if design == "lhs":  # one point in each of the n strata of every axis
        strata = np.floor((whole["a"] - 1.0) * n).astype(int)
        assert sorted(strata.tolist()) == list(range(n))


def test_grid_design_orders_cells_and_repeats():
    ranges = (pj.ParameterRange("a", 0.0, 1.0), pj.ParameterRange("b", 1.0, 100.0, log=True))
    sampler = pj.ParameterSampler(ranges, design="grid", points=3, repeats=2)
    values = sampler.sample(0, np.arange(18), 18)
    np.testing.assert_allclose(values["a"][::2], np.repeat([0.0, 0.5, 1.0], 3))
    np.testing.assert_allclose(values["b"][::2], np.tile([1.0, 10.0, 100.0], 3))
    np.testing.assert_array_equal(values["a"][::2], values["a"][1::2])
    with pytest.raises(ValueError, match="N must be 18"):
        sampler.check_size(16)


def test_parameter_streams_are_independent_of_the_initial_states():
    scenarios = pj.ScenarioSampler(BOX, pj.ParameterSampler((MASS,)))
    drawn = scenarios.sample(0, np.arange(200), 200)
    np.testing.assert_array_equal(drawn.initial_state, BOX.sample(0, np.arange(200), 200))
    u = (drawn.leaves["plant.mass"] - 1.0) / 1.5
    assert abs(np.corrcoef(u, (drawn.initial_state[:, 0] + 0.5))[0, 1]) < 0.2


# ------------------------------------------------------------------------------------ sweeps


def test_pinned_leaf_equals_the_nominal_sweep_bit_for_bit(system):
    nominal = _sweep(system, BOX)
    pinned = pj.ScenarioSampler(
        BOX, pj.ParameterSampler((pj.ParameterRange("plant.mass", 1.5, 1.5),))
    )
    swept = _sweep(system, pinned)
    _columns_equal(nominal, swept)
    assert np.all(swept.parameters["plant.mass"] == 1.5)


def test_each_varied_row_equals_simulate_with_its_leaves_set(system, varied):
    _, result = varied
    nominal_model = pj.with_nominal_model(system)
    for i in range(0, N, 3):
        values = {name: result.parameters[name][i] for name in result.parameters}
        scenario = set_leaves(nominal_model, values)
        # the controller's model stays nominal while the true plant changes
        assert float(scenario.nominal_plant.mass) == 1.5
        assert float(scenario.plant.mass) == values["plant.mass"]
        response = pj.simulate(
            scenario, result.initial_states[i], t1=T1, dt=DT, save_every=None, throw=False
        )
        # The located times are arithmetic on the samples: a few ulp apart under vmap.
        for name in ("settling_time", "reaching_time"):
            column, single = getattr(result, name)[i], float(getattr(response.metrics, name))
            assert np.isfinite(column) == np.isfinite(single), name
            np.testing.assert_allclose(column, single, rtol=1e-14, err_msg=name)
        np.testing.assert_allclose(result.ise[i], float(response.metrics.ise), rtol=1e-10)
    masses = result.parameters["plant.mass"]
    assert np.all((masses >= 1.0) & (masses <= 2.5)) and np.ptp(masses) > 0.5


def test_varied_results_file_has_one_column_per_name(varied):
    out, result = varied
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert header[:6] == ["x1_0", "x2_0", "e0", "edot0", "plant.mass", "plant.friction.static"]
    meta = json.loads((out / "meta.json").read_text())
    assert meta["varied"] == ["plant.mass", "plant.friction.static"]
    assert meta["config"]["varied"]["ranges"]["plant.mass"] == {
        "low": 1.0,
        "high": 2.5,
        "scale": "linear",
    }
    loaded = pj.load_sweep(out)
    np.testing.assert_array_equal(loaded.parameters["plant.mass"], result.parameters["plant.mass"])
    # shortest round-trip floats, and files readable by others (0644 under the usual umask)
    row = (out / "results.csv").read_text().splitlines()[1].split(",")
    assert all(float(repr(float(v))) == float(v) and repr(float(v)) == v for v in row[:4])
    mask = os.umask(0)
    os.umask(mask)
    for name in ("results.csv", "meta.json", "sweep.json", "results.npz"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o666 & ~mask, name


def test_varied_sweep_resumes_to_the_uninterrupted_result(
    system, varied_sampler, varied, tmp_path, monkeypatch
):
    _, reference = varied
    real_save = ChunkStore.save
    saved: list[int] = []

    def save_then_crash(store, index, start, stop, arrays):
        if saved:
            raise KeyboardInterrupt
        real_save(store, index, start, stop, arrays)
        saved.append(index)

    with monkeypatch.context() as patch:
        patch.setattr(ChunkStore, "save", save_then_crash)
        with pytest.raises(KeyboardInterrupt):
            _sweep(system, varied_sampler, out=tmp_path)
    notes: list[str] = []
    progress = CallbackProgress(lambda done, total: None, on_note=notes.append)
    resumed = _sweep(system, varied_sampler, out=tmp_path, progress=progress)
    assert resumed.meta["resumed_chunks"] == 1
    assert any("1 of 3 chunks" in note for note in notes)
    _columns_equal(resumed, reference)
    np.testing.assert_array_equal(
        resumed.parameters["plant.mass"], reference.parameters["plant.mass"]
    )

    # a truncated chunk file is recomputed, and the note names the file it replaced
    damaged = tmp_path / "chunks" / "chunk_00001.npz"
    damaged.write_bytes(damaged.read_bytes()[:100])
    notes.clear()
    again = _sweep(system, varied_sampler, out=tmp_path, progress=progress)
    assert any("chunk_00001.npz" in note and "recomputing" in note for note in notes)
    assert again.meta["resumed_chunks"] == 2
    _columns_equal(again, reference)

    # another range in the same folder is refused, naming what differs
    other = pj.ScenarioSampler(
        BOX, pj.ParameterSampler((MASS, pj.ParameterRange("plant.friction.static", 0, 3)))
    )
    with pytest.raises(ValueError, match=r"different configuration \(varied\.ranges"):
        _sweep(system, other, out=tmp_path)


# ------------------------------------------------------------------- implementation effects


def test_zero_order_hold_at_dt_equals_the_continuous_loop_bit_for_bit():
    enn = pj.paper_example("ptntsmc", "enn")
    held = _set(enn, "sampling", pj.SampledData(period=DT, noise=0.0))
    continuous = pj.simulate(enn, pj.PAPER_INITIAL_STATE, t1=T1, dt=DT)
    sampled = pj.simulate(held, pj.PAPER_INITIAL_STATE, t1=T1, dt=DT)
    for name in ("states", "inputs", "sliding_variable", "estimate"):
        np.testing.assert_array_equal(
            getattr(sampled, name), getattr(continuous, name), err_msg=name
        )
    weights = [cast(Any, r.approximator).orbitofrontal_weights for r in (sampled, continuous)]
    np.testing.assert_array_equal(*weights)


def test_sampled_data_holds_the_input_for_each_period(system):
    held = _set(system, "sampling", pj.SampledData(period=5 * DT))
    response = pj.simulate(held, pj.PAPER_INITIAL_STATE, t1=T1, dt=DT)
    inputs = np.asarray(response.inputs)[:-1].reshape(-1, 5)
    assert np.all(inputs == inputs[:, :1])  # constant within each sample period
    assert np.any(np.diff(inputs[:, 0]) != 0)
    with pytest.raises(ValueError, match=r"sample period = 0.0015 .* multiple of the integration"):
        pj.simulate(
            _set(system, "sampling", pj.SampledData(period=1.5e-3)), (0.5, 0.0), t1=T1, dt=DT
        )


def test_a_varied_sample_period_is_recorded_as_it_ran(system):
    # periods drawn between 1.2 and 4.6 steps run as whole numbers of steps (1 to 5)
    held = _set(system, "sampling", pj.SampledData(period=DT))
    period = pj.ParameterRange("sampling.period", 1.2 * DT, 4.6 * DT)
    result = _sweep(held, pj.ScenarioSampler(BOX, pj.ParameterSampler((period,))))
    recorded = result.parameters["sampling.period"]
    steps = recorded / DT
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-9)
    assert len(set(np.round(steps))) >= 3  # the draws cover several periods
    for i in range(0, N, 4):  # the recorded period, set by hand, is the rollout that ran
        scenario = set_leaves(held, {"sampling.period": recorded[i]})
        response = pj.simulate(
            scenario, result.initial_states[i], t1=T1, dt=DT, save_every=None, throw=False
        )
        # (batched and single rollouts agree to rounding, as for the other leaves; the located
        # settling time is arithmetic on the samples, a few ulp apart under vmap)
        np.testing.assert_allclose(
            result.settling_time[i], float(response.metrics.settling_time), rtol=1e-14
        )
        np.testing.assert_allclose(result.ise[i], float(response.metrics.ise), rtol=1e-10)
        np.testing.assert_allclose(
            result.chattering[i], float(response.metrics.chattering), rtol=1e-10
        )


def test_actuator_saturates_and_rate_limits(system):
    limited = _set(system, "actuator", pj.Actuator(limit=5.0))
    response = pj.simulate(limited, (1.0, 0.0), t1=T1, dt=DT)
    assert float(np.max(np.abs(response.inputs))) == 5.0
    rate = _set(
        _set(system, "sampling", pj.SampledData(period=DT)),
        "actuator",
        pj.Actuator(rate_limit=200.0),
    )
    steps = np.diff(np.asarray(pj.simulate(rate, (1.0, 0.0), t1=T1, dt=DT).inputs))
    assert np.max(np.abs(steps)) <= 200.0 * DT * (1 + 1e-12)
    assert np.max(np.abs(steps)) > 0.9 * 200.0 * DT  # the limit is active
    unsampled = _set(system, "actuator", pj.Actuator(rate_limit=200.0))
    with pytest.raises(ValueError, match="rate_limit is not allowed without sampling"):
        pj.simulate(unsampled, (1.0, 0.0), t1=T1, dt=DT)
    with pytest.raises(ValueError, match="rate_limit is not allowed without sampling"):
        dataclasses.replace(system, actuator=pj.Actuator(rate_limit=200.0))
    for bad in (dict(limit=0.0), dict(limit=-1.0), dict(rate_limit=0.0)):
        with pytest.raises(ValueError, match=r"must be > 0"):
            pj.Actuator(**bad)


def test_measurement_noise_is_seeded_per_scenario(system):
    noisy = _set(system, "sampling", pj.SampledData(period=DT, noise=1e-3, seed=0))
    sampler = pj.ScenarioSampler(pj.FixedState((0.5, 0.0)), None)
    first = _sweep(noisy, sampler, n=4, chunk_size=4)
    second = _sweep(noisy, sampler, n=4, chunk_size=4)
    np.testing.assert_array_equal(first.chattering, second.chattering)
    assert first.scenario_seed is not None and len(set(first.scenario_seed.tolist())) == 4
    # the same initial state, four noise realisations: four different input histories
    assert len(set(first.chattering.tolist())) == 4
    quiet = _sweep(
        _set(noisy, "sampling", pj.SampledData(period=DT, noise=0.0)), sampler, n=4, chunk_size=4
    )
    assert len(set(quiet.chattering.tolist())) == 1


def test_external_disturbance_enters_the_acceleration(system):
    sine = pj.SinusoidalDisturbance(amplitude=7.0, frequency=2.0, phase=0.3)
    disturbed = _set(system, "disturbance", sine)
    state = disturbed.initial_state(np.array([0.2, 0.1]))
    t = 0.1
    derivative, _ = disturbed.evaluate(t, state)
    plain, _ = system.evaluate(t, state)
    expected = 7.0 * math.sin(2 * math.pi * 2.0 * t + 0.3)
    np.testing.assert_allclose(float(derivative.plant[1] - plain.plant[1]), expected, rtol=1e-12)
    assert float(derivative.plant[0]) == float(plain.plant[0])


# ------------------------------------------------------------------------ encoder, progress


def test_one_encoder_writes_non_finite_floats_as_strings():
    data = to_json({"a": math.inf, "b": [np.float64(-math.inf), np.nan], "c": np.arange(2)})
    assert data == {"a": "inf", "b": ["-inf", "nan"], "c": [0, 1]}
    assert decode_float("inf") == math.inf and decode_float(0.5) == 0.5
    json.dumps(data, allow_nan=False)


# ------------------------------------------------------------------------------ command line


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--vary", "plant.nope=1:2"], "plant.nope"),
        (["--vary", "plant.mass=2:1"], "LOW must not exceed HIGH"),
        (["--vary", "plant.mass=-1:2"], "mass must lie in"),
        (["--vary", "plant.mass=-1:2:log"], "log range"),
        (["--vary", "approximator_input=0:1"], "static field"),
        (["--sample-period", "0.0015"], "--sample-period 0.0015 is not allowed"),
        (["--actuator-limit", "0"], "--actuator-limit 0.0 is not allowed"),
        (["--disturbance", "wind"], "term 'wind' is not allowed"),
        (["--disturbance", "sine:amp=3"], "amp is not a parameter of term 'sine'"),
        (["--x0", "1,2,3"], "--x0"),
        (["--x0", "0,0", "--sampler", "grid"], "--x0 fixes the initial state"),
        (["--design", "sobol"], "needs at least one --vary"),
    ],
)
def test_cli_bad_scenario_input_exits_2(argv, message, tmp_path, capsys):
    base = ["sweep", "--n", "4", "--t1", "0.01", "--approximator", "exact", "--no-progress"]
    code = cli_main([*base, *argv, "--out", str(tmp_path / "out"), "--no-figures"])
    assert code == 2
    assert message in capsys.readouterr().err


def test_cli_pure_parameter_sweep(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["sweep", "--n", "4", "--t1", "0.05", "--approximator", "exact", "--no-progress"]
    argv += [
        "--x0",
        "0.5,0",
        "--vary",
        "plant.mass=1:2",
        "--disturbance",
        "friction+sine:amplitude=3",
    ]
    argv += ["--actuator-limit", "50", "--out", str(out), "--no-figures"]
    assert cli_main(argv) == 0
    columns = np.genfromtxt(out / "results.csv", delimiter=",", names=True)
    np.testing.assert_array_equal(columns["x1_0"], 0.5)
    assert np.all(np.isfinite(columns["plantmass"]))
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["system"]["disturbance_class"] == "SinusoidalDisturbance"
    assert meta["config"]["system"]["actuator_limit"] == 50.0
