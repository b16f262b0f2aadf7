"""The worst-case search: known answers, the surrogate's gradient, reproducibility, resume,
the robustness against RTAMT, and the command line (small: budgets <= 192, t1 <= 1.2 s)."""

import json
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ptsmc_jax as pj
from ptsmc_jax._execute import ChunkStore
from ptsmc_jax._search import run_search
from ptsmc_jax._workflows import SurrogateEvaluation
from ptsmc_jax.cli import main as cli_main

LAW = dict(T=0.5, eta=0.2, alpha=1.0, beta=1.0)
BAND, DT = 1e-2, 1e-3
# Explicit Euler on the stiff law from z0 = 50 is first order: its settling time is 3.7e-3 s
# short of the closed form at dt = 1e-3 and 3.3e-4 s at 1e-4 (measured), so about 3.5 steps.
LAW_DT = 1e-4


# ------------------------------------------------------------------------------ known answers


@jax.jit
def _law_settling_times(z0):
    def one(z):
        def observe(t, y):
            zero = jnp.zeros_like(y)
            return pj.Observation(zero, y, zero, y, zero, zero)

        rollout = pj.integrate(
            lambda t, y, args: -pj.predefined_time_law(y, **LAW),
            observe,
            z,
            t0=0.0,
            t1=0.6,
            dt=LAW_DT,
            save_every=None,
            tolerance=BAND,
        )
        return rollout.metrics.settling_time

    return jax.vmap(one)(z0)


def test_pure_law_worst_settling_time_is_the_end_of_the_interval():
    """z' = -phi(z) over z0 in [0.1, 50]: the worst settling time is at z0 = 50 and equals the
    closed form t*(50) - t*(band) (to one step of the metric)."""
    low, high = 0.1, 50.0

    def evaluate(candidates, with_gradient):
        z0 = low + (high - low) * candidates[:, 0]
        times = np.asarray(_law_settling_times(jnp.asarray(z0)))
        return {"badness": times, "value": times}

    run = run_search(pj.CMAES(population_size=8, sigma=0.3), evaluate, dims=1, budget=160)
    worst = int(np.argmax(run.badness))
    assert run.candidates[worst, 0] > 0.98  # the end of the interval
    closed = lambda z: float(pj.predefined_time_settling_time(z, **LAW))
    found = low + (high - low) * run.candidates[worst, 0]
    expected = closed(found) - closed(BAND)
    assert abs(run.values[worst] - expected) <= 5 * LAW_DT
    assert abs(expected - (closed(high) - closed(BAND))) < 1e-3
    assert run.values[worst] < LAW["T"]  # and below the predefined time, whatever z0
    assert run.evaluations == 160 and run.history["evaluations"][-1] == 160


@pytest.fixture(scope="module")
def linear():
    return pj.paper_example("linear", "exact", friction=False)


def test_linear_smc_worst_is_at_the_largest_radius(linear):
    """The linear SMC settles later the further it starts: over a box of initial errors the
    search's worst settling time is as bad as an exhaustive grid's, on the box's boundary."""
    box = pj.BoxSampler(x1_range=(-2.0, 2.0), x2_range=(-2.0, 2.0))
    kwargs: dict[str, Any] = dict(
        options=pj.RolloutOptions(t1=1.2, dt=DT), objective="settling_time", batch_size=16
    )
    # 128 evaluations (8 generations): with settling times located within the step the
    # objective is no longer a staircase, and 96 stopped 2.8 ms short of the corner.
    found = pj.worst_case(linear, box, method="cmaes", budget=128, **kwargs)
    grid = pj.sweep(
        linear,
        pj.GridSampler(x1_range=(-2.0, 2.0), x2_range=(-2.0, 2.0)),
        n=121,
        options=pj.RolloutOptions(t1=1.2, dt=DT),
        progress=False,
    )
    assert np.all(np.isfinite(grid.settling_time))
    assert found.value >= np.max(grid.settling_time) - 2 * DT
    corner = max(abs(found.scenario["x1_0"]), abs(found.scenario["x2_0"]))
    assert corner > 1.9
    assert not found.diverged


def test_a_box_with_a_diverging_state_is_found_to_diverge():
    exact = pj.paper_example("ptntsmc", "exact")
    box = pj.BoxSampler(x1_range=(-1e3, 1e3), x2_range=(-1e3, 1e3))
    found = pj.worst_case(
        exact,
        box,
        method="random",
        budget=16,
        batch_size=16,
        options=pj.RolloutOptions(t1=1.5, dt=0.05),
    )
    assert found.diverged and found.falsified is True
    assert found.value == -np.inf  # the robustness of a diverged trajectory


# ------------------------------------------------------------------------ surrogate, seeds


def test_surrogate_gradient_matches_finite_differences():
    exact = pj.paper_example("ptntsmc", "exact")
    space = pj.ScenarioSampler(
        pj.BoxSampler(x1_range=(-1.0, 1.0), x2_range=(-1.0, 1.0)),
        pj.ParameterSampler((pj.ParameterRange("plant.mass", 1.0, 2.0),)),
    )
    options = pj.RolloutOptions(0.0, 0.3, DT, pj_euler(), BAND, None, 1e8, 0.1)
    surrogate = SurrogateEvaluation.of(
        pj.smooth_surrogate(pj.with_nominal_model(exact), 0.05),
        pj.SearchSpace.from_sampler(space),
        options,
        temperature=1e-2,
    )
    u = jnp.array([0.3, 0.6, 0.4])
    gradient = np.asarray(jax.grad(surrogate.badness)(u))
    step = 1e-5
    for i in range(3):
        shift = jnp.zeros(3).at[i].set(step)
        central = (surrogate.badness(u + shift) - surrogate.badness(u - shift)) / (2 * step)
        np.testing.assert_allclose(gradient[i], float(central), rtol=1e-4, atol=1e-8)
    assert np.all(np.isfinite(gradient)) and np.any(np.abs(gradient) > 1e-6)


def pj_euler():
    import diffrax

    return diffrax.Euler()


@pytest.fixture(scope="module")
def enn():
    return pj.paper_example("ptntsmc", "enn")


SPACE = pj.ScenarioSampler(
    pj.BoxSampler(x1_range=(-3.0, 3.0), x2_range=(-6.0, 6.0)),
    pj.ParameterSampler((pj.ParameterRange("plant.mass", 1.05, 1.95),)),
)
SEARCH: dict[str, Any] = dict(
    budget=48, batch_size=16, options=pj.RolloutOptions(t1=1.2, dt=DT), seed=3
)


@pytest.fixture(scope="module")
def hybrid(enn, tmp_path_factory):
    out = tmp_path_factory.mktemp("hybrid")
    return out, pj.worst_case(enn, SPACE, method="hybrid", out=out, **SEARCH)


def test_same_seed_same_search_and_files(enn, hybrid):
    out, first = hybrid
    again = pj.worst_case(enn, SPACE, method="hybrid", **SEARCH)
    np.testing.assert_array_equal(first.candidates, again.candidates)
    np.testing.assert_array_equal(first.values, again.values)
    assert first.scenario == again.scenario and first.value == again.value
    report = json.loads((out / "worst.json").read_text())
    for key in ("objective", "value", "scenario", "method", "budget", "evaluations", "next_worst"):
        assert key in report, key
    assert set(report["scenario"]) == {"x1_0", "x2_0", "plant.mass"}
    assert report["evaluations"] <= SEARCH["budget"]
    history = (out / "history.csv").read_text().splitlines()
    assert history[0] == "evaluations,wall_time_s,best_value" and len(history) > 2
    # the reported value is the discontinuous loop's, at the reported scenario
    x0, scenario = pj.scenario_from_record(report["scenario"], enn.state_names)
    loop = pj.set_leaves(pj.with_nominal_model(enn), scenario)
    response = pj.simulate(loop, x0, t1=SEARCH["options"].t1, dt=DT, save_every=1, throw=False)
    metrics = pj.metrics_from_signals(
        response.time,
        response.tracking_error,
        response.sliding_variable,
        response.inputs,
        tolerance=BAND,
        requirement_start=1.0,
    )
    np.testing.assert_allclose(float(metrics.robustness), report["value"], rtol=0, atol=1e-12)


def test_interrupted_search_resumes_to_the_same_result(enn, hybrid, tmp_path, monkeypatch):
    _, reference = hybrid
    real_save = ChunkStore.save
    saved: list[int] = []

    def save_then_crash(store, index, start, stop, arrays):
        if len(saved) == 2:
            raise KeyboardInterrupt
        real_save(store, index, start, stop, arrays)
        saved.append(index)

    with monkeypatch.context() as patch:
        patch.setattr(ChunkStore, "save", save_then_crash)
        with pytest.raises(KeyboardInterrupt):
            pj.worst_case(enn, SPACE, method="hybrid", out=tmp_path, **SEARCH)
    resumed = pj.worst_case(enn, SPACE, method="hybrid", out=tmp_path, **SEARCH)
    assert resumed.meta["resumed_batches"] == 2
    np.testing.assert_array_equal(resumed.candidates, reference.candidates)
    np.testing.assert_array_equal(resumed.values, reference.values)
    other: dict[str, Any] = {**SEARCH, "seed": 4}
    with pytest.raises(ValueError, match="different configuration"):
        pj.worst_case(enn, SPACE, method="hybrid", out=tmp_path, **other)


@pytest.mark.parametrize(
    "method", ["nelder-mead", "descent", pj.NelderMead(unit_cube=True, sigma=0.1)], ids=str
)
def test_every_method_of_the_family_searches_and_resumes(enn, method, tmp_path, monkeypatch):
    # One point per batch: a simplex (its moves projected onto the cube) or a descent of the
    # negated badness (the surrogate's gradient, two rollouts per point).
    search: dict[str, Any] = {**SEARCH, "budget": 12}
    reference = pj.worst_case(enn, SPACE, method=method, **search)
    assert reference.evaluations == 12
    assert np.all((reference.candidates >= 0) & (reference.candidates <= 1))
    assert reference.value == np.min(reference.values)  # robustness is minimised
    assert len(np.unique(reference.candidates, axis=0)) > 1  # it moves
    real_save, saved = ChunkStore.save, []

    def save_then_crash(store, index, start, stop, arrays):
        if len(saved) == 2:
            raise KeyboardInterrupt
        real_save(store, index, start, stop, arrays)
        saved.append(index)

    with monkeypatch.context() as patch:
        patch.setattr(ChunkStore, "save", save_then_crash)
        with pytest.raises(KeyboardInterrupt):
            pj.worst_case(enn, SPACE, method=method, out=tmp_path, **search)
    resumed = pj.worst_case(enn, SPACE, method=method, out=tmp_path, **search)
    assert resumed.meta["resumed_batches"] == 2
    np.testing.assert_array_equal(resumed.candidates, reference.candidates)
    np.testing.assert_array_equal(resumed.values, reference.values)


# ------------------------------------------------------------------------ robustness, RTAMT


def test_online_robustness_equals_rtamt_on_saved_trajectories(enn):
    import rtamt  # in the dev extra: the README's test command installs it

    start, horizon = 0.5, 0.8
    for x0 in ((0.5, 0.0), (1.5, -2.0), (-1.0, 3.0)):
        response = pj.simulate(enn, x0, t1=horizon, dt=DT, throw=False)
        e = np.asarray(response.tracking_error)
        online = pj.metrics_from_signals(
            response.time,
            e,
            response.sliding_variable,
            response.inputs,
            tolerance=BAND,
            requirement_start=start,
        ).robustness
        spec = rtamt.StlDiscreteTimeSpecification()
        spec.declare_var("e", "float")
        spec.declare_var("out", "float")
        spec.set_sampling_period(1, "ms", 0.1)
        spec.spec = f"out = always[{int(start * 1000)}ms:{int(horizon * 1000)}ms](abs(e) < {BAND})"
        spec.parse()
        robustness = spec.evaluate({"time": list(range(len(e))), "e": e.tolist()})
        np.testing.assert_allclose(float(online), robustness[0][1], rtol=0, atol=1e-15)
        # and the rollout's own online fold gives the same number
        rollout = enn.rollout(
            jnp.asarray(x0),
            t0=0.0,
            t1=horizon,
            dt=DT,
            save_every=None,
            tolerance=BAND,
            requirement_start=start,
        )
        np.testing.assert_allclose(float(rollout.metrics.robustness), float(online), atol=1e-15)


# ------------------------------------------------------------------------------ command line


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--x1-range", "1", "-1"], "the box is empty"),
        (["--budget", "0"], "--budget 0 is not allowed"),
        (["--objective", "speed"], "--objective 'speed' is not allowed"),
        (["--method", "annealing"], "--method 'annealing' is not allowed"),
        (["--vary", "plant.mass=2:1"], "LOW must not exceed HIGH"),
    ],
)
def test_cli_bad_input_exits_2(argv, message, tmp_path, capsys):
    base = ["worst-case", "--approximator", "exact", "--t1", "0.05", "--no-progress"]
    code = cli_main([*base, *argv, "--out", str(tmp_path / "out"), "--no-figures"])
    assert code == 2
    assert message in capsys.readouterr().err


def test_cli_search_and_replay(tmp_path, capsys):
    out = tmp_path / "search"
    argv = ["worst-case", "--approximator", "exact", "--t1", "1.1", "--budget", "32"]
    argv += ["--batch", "16", "--method", "random,cmaes", "--vary", "plant.mass=1:2"]
    argv += ["--no-progress", "--out", str(out)]
    assert cli_main(argv) == 0
    report = json.loads((out / "worst.json").read_text())
    assert set(report["methods"]) == {"random", "cmaes"}
    assert (out / "convergence.png").exists() and (out / "worst_trajectory.png").exists()
    capsys.readouterr()
    replay = tmp_path / "replay"
    assert cli_main(["reproduce", "--scenario", str(out / "worst.json"), "--out", str(replay)]) == 0
    replayed = json.loads((replay / "replay.json").read_text())
    assert replayed["scenario"] == report["scenario"]
    assert (replay / "worst_trajectory.png").exists()
