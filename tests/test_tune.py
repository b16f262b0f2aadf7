"""Gain tuning: gradient against finite differences, constraints, held-out loss, params.json.

One short tuning run (horizon 0.3 s, dt = 1e-3, 4 states) is shared by the module; the other
tests reuse its compiled loss and gradient (same shapes and static configuration).
"""

import dataclasses
import json
import os
import subprocess
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from helpers import SHORT_TUNE_CONFIG

import ptsmc_jax as pj
from ptsmc_jax import cli, get_parameters, load_parameters, resolve_lower_bounds, with_parameters
from ptsmc_jax._loop import resolve_parameters, to_constrained, to_unconstrained
from ptsmc_jax._workflows import (
    TuningRolloutSpec,
    checkpoint_block,
    read_history,
    sample_initial_states,
    save_tuning,
    tuning_loss_and_gradient,
    tuning_loss_value,
)

CONFIG = SHORT_TUNE_CONFIG


@pytest.fixture(scope="module")
def result() -> pj.TuneResult:
    return pj.tune("ptntsmc", config=CONFIG)


def _spec(system, gradient: str) -> TuningRolloutSpec:
    names = resolve_parameters(system, None)
    steps = round(CONFIG.t1 / CONFIG.dt)
    block = checkpoint_block(steps)
    bounds = tuple(resolve_lower_bounds(system, names, None).items())
    return TuningRolloutSpec(
        names, CONFIG.t1, CONFIG.dt, CONFIG.loss, gradient, block, 100.0, lower_bounds=bounds
    )


def test_gradient_matches_central_finite_differences(result):
    del result  # compiles the reverse-mode gradient and the loss for these shapes
    assert jax.config.read("jax_enable_x64")
    system = pj.paper_example("ptntsmc")
    spec = _spec(system, "reverse")
    assert dict(spec.lower_bounds).keys() == {"K"}  # the bounded reparametrisation is checked too
    values = {k: float(v) for k, v in get_parameters(system).items()}
    u0 = to_unconstrained(system, spec.names, values, dict(spec.lower_bounds))
    states, _ = sample_initial_states(CONFIG)
    epsilon, smoothing = jnp.asarray(0.1), jnp.asarray(0.025)
    _, reverse, dropped = tuning_loss_and_gradient(u0, epsilon, smoothing, system, states, spec)
    _, forward, _ = tuning_loss_and_gradient(
        u0, epsilon, smoothing, system, states, spec._replace(gradient="forward")
    )
    assert int(dropped) == 0
    h = 1e-6  # the loss has kinks (saturation (10)) on the 1e-4 scale; see docs/tuning.md
    basis = np.eye(len(spec.names))
    central = np.array(
        [
            (
                float(tuning_loss_value(u0 + h * e, epsilon, smoothing, system, states, spec))
                - float(tuning_loss_value(u0 - h * e, epsilon, smoothing, system, states, spec))
            )
            / (2 * h)
            for e in basis
        ]
    )
    assert np.all(np.abs(central) > 0)
    for gradient in (reverse, forward):
        error = np.linalg.norm(np.asarray(gradient) - central) / np.linalg.norm(central)
        assert error < 1e-4, (np.asarray(gradient), central)
    np.testing.assert_allclose(np.asarray(reverse), np.asarray(forward), rtol=1e-9, atol=0)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_constraints_hold_after_any_number_of_steps(dtype):
    names = ("K", "eta1", "eta2", "alpha", "lambda1", "lambda4")
    bounds = {"K": 22.5}
    allowed = {"eta1": (0.0, 1.0), "eta2": (0.0, 1.0), "K": (22.5, np.inf)}
    system = pj.paper_example("ptntsmc")

    def check(u):
        for name, value in to_constrained(system, names, u, bounds).items():
            lower, upper = allowed.get(name, (0.0, np.inf))
            assert np.isfinite(value) and lower < value < upper, (name, value)
        # The constructors accept them: the same checks `with_parameters` runs.
        values = {k: float(v) for k, v in to_constrained(system, names, u, bounds).items()}
        with_parameters(system, values)

    for extreme in (-1e30, -1e3, -40.0, 40.0, 1e3, 1e30):
        check(jnp.full((len(names),), extreme, dtype))
    # An optimiser that pushes every parameter to a boundary for many steps with a huge rate.
    optimizer = optax.sgd(1e3)
    u = jnp.zeros((len(names),), dtype)
    state = optimizer.init(u)
    push = jnp.asarray([1.0, 1.0, -1.0, -1.0, 1.0, -1.0], dtype)
    for _ in range(200):
        updates, state = optimizer.update(push, state, u)
        u = optax.apply_updates(u, updates)
    check(u)


def test_tuning_keeps_constraints_and_records_history(result):
    assert result.stats["skipped_steps"] == 0
    assert len(result.history["step"]) == CONFIG.steps + 1
    for name, values in result.history.items():
        assert np.all(np.isfinite(values)), name
    assert np.all((result.history["eta1"] > 0) & (result.history["eta1"] < 1))
    # K stays above the arm's disturbance bound (Assumption 1), the default lower bound.
    bound = float(pj.paper_example().plant.disturbance_bound())
    assert result.stats["lower_bounds"] == {"K": bound}
    assert np.all(result.history["K"] > bound)
    assert result.system.controller.surface.T1 == 0.5  # predefined, never tuned


def test_short_tuning_run_lowers_heldout_loss(result):
    assert result.train_loss_after < result.train_loss_before
    assert result.heldout_loss_after < result.heldout_loss_before
    # The discontinuous evaluation runs on the held-out states and reports every metric.
    for label in ("before", "after"):
        summary = result.evaluation[label]
        assert summary["states"] == CONFIG.heldout_size and summary["diverged"] == 0
        for key in ("settling_time_mean", "itae", "control_effort", "chattering"):
            assert np.isfinite(summary[key])
        # The hard law's chattering is in its control; only the surrogate estimates a hidden one.
        assert summary["hidden_chattering"] == 0
        assert result.surrogate_evaluation[label]["hidden_chattering"] > 0


def test_params_json_round_trips_into_simulate(result, tmp_path):
    paths = save_tuning(tmp_path, result)
    controller, values = load_parameters(paths["params"])
    assert controller == "ptntsmc"
    loaded = with_parameters(pj.paper_example(controller), values)
    for name, value in result.parameters.items():
        assert float(get_parameters(loaded)[name]) == value
    options: dict[str, Any] = dict(t1=0.2, dt=1e-3, save_every=None)
    expected = pj.simulate(result.system, pj.PAPER_INITIAL_STATE, **options).metrics
    actual = pj.simulate(loaded, pj.PAPER_INITIAL_STATE, **options).metrics
    assert float(actual.itae) == float(expected.itae)
    history = read_history(paths["history"])
    assert set(history) >= {"step", "loss", "gradient_norm", *result.parameters}
    np.testing.assert_allclose(history["loss"], result.history["loss"], rtol=1e-12)
    report = json.loads(paths["report"].read_text())
    for key in ("train_loss_before", "train_loss_after", "heldout_loss_before"):
        assert report[key] == getattr(result, key)
    assert report["discontinuous"]["after"]["states"] == CONFIG.heldout_size


def test_cli_tune_writes_outputs(result, tmp_path):
    del result  # the CLI run below reuses the module's compiled functions
    config = tmp_path / "config.json"
    config.write_text(json.dumps(CONFIG.to_dict()))
    out = tmp_path / "out"
    code = cli.main(
        [
            "tune",
            "--controller",
            "ptntsmc",
            "--config",
            str(config),
            "--steps",
            "1",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    for name in ("params.json", "history.csv", "report.json", "loss_curve.png"):
        assert (out / name).is_file(), name
    report = json.loads((out / "report.json").read_text())
    assert report["config"]["steps"] == 1


def test_bad_input_raises_clear_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="steps"):
        pj.TuneConfig(steps=-1)
    with pytest.raises(ValueError, match="unknown parameter name"):
        pj.tune("ptntsmc", config=pj.TuneConfig(parameters=("K", "kappa")))
    with pytest.raises(ValueError, match="predefined"):
        pj.tune("ptntsmc", config=pj.TuneConfig(parameters=("T1",)))
    with pytest.raises(ValueError, match="cannot be tuned"):
        pj.tune(with_parameters(pj.paper_example(), {"K": 0.0}), config=CONFIG)
    with pytest.raises(ValueError, match="eta1"):
        with_parameters(pj.paper_example(), {"eta1": 1.5})
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"controller": "ptntsmc", "parameters": {"eta1": 1.5}}))
    out = str(tmp_path / "out")
    assert cli.main(["tune", "--params", str(bad), "--out", out]) == 2
    assert "eta1" in capsys.readouterr().err
    assert cli.main(["tune", "--parameters", "K,kappa", "--out", out]) == 2
    assert "kappa" in capsys.readouterr().err
    assert cli.main(["tune", "--loss", "itae=1,speed=2", "--out", out]) == 2
    assert "speed" in capsys.readouterr().err
    assert cli.main(["tune", "--loss", "hidden_chattering=maybe", "--out", out]) == 2
    assert "hidden_chattering" in capsys.readouterr().err
    if hasattr(os, "sched_getaffinity"):
        too_many = str(len(os.sched_getaffinity(0)) + 1)
        assert cli.main(["tune", "--cpus", too_many, "--out", out]) == 2
        assert "--cpus" in capsys.readouterr().err
    assert cli.main(["tune", "--lower-bounds", "K=abc", "--out", out]) == 2
    assert "K" in capsys.readouterr().err
    assert cli.main(["tune", "--lower-bounds", "eta1=0.1", "--out", out]) == 2
    assert "eta1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["tune", "--steps", "-3", "--out", out])
    assert exit_info.value.code == 2
    assert "--steps" in capsys.readouterr().err


@pytest.mark.parametrize(
    "fields, pattern",
    [
        # Quoted numbers from a JSON --config are refused, not kept as strings.
        (dict(learning_rate="0.05"), r"learning_rate = '0\.05' .*must be a real number"),
        (dict(steps="1"), r"steps = '1' .*must be an integer"),
        (dict(checkpoint_every=2.5), r"checkpoint_every = 2\.5 .*must be an integer"),
        (dict(t1=float("inf")), r"t1 = inf .*must be finite"),
        # The evaluation horizon is named as such, not as t1/dt.
        (dict(evaluation_dt=3e-4), r"evaluation_dt = 0\.0003 .*\(evaluation_t1 - t0\)"),
        (dict(evaluation_t1=-1.0), r"evaluation_t1 = -1\.0 .*greater than t0"),
        (dict(parameters="eta1"), r"parameters = 'eta1' .*list of parameter names"),
        (
            dict(initial_box=5),
            r"initial_box = 5 .*\(\(x1_lo, x2_lo, \.\.\.\), \(x1_hi, x2_hi, \.\.\.\)\)",
        ),
        (dict(chunk_size=100), r"chunk_size = 100 .*at most the batch size, batch_size = 8"),
        (dict(loss=5), r"loss = 5 .*TuningLoss"),
    ],
)
def test_bad_configuration_names_the_field(fields, pattern):
    with pytest.raises(ValueError, match=pattern):
        pj.TuneConfig(**fields)


def test_terminal_smc_tunes_its_gains_but_never_p_and_q_alone():
    system = pj.paper_example("finite_time")
    rates = ("lambda1", "lambda2", "lambda3", "lambda4")
    assert resolve_parameters(system, None) == ("beta", "rate", "K", *rates)
    for names in (("p",), ("K", "q")):
        with pytest.raises(ValueError, match=r"cannot be tuned: p and q .*1 < p/q < 2"):
            resolve_parameters(system, names)


def test_bad_initial_gains_and_arguments_say_how_to_proceed():
    # (A start below a lower bound: test_lower_bounds_default_to_the_disturbance_bound...)
    # A rate frozen at 0 cannot be tuned; the message says to leave it out.
    with pytest.raises(ValueError, match=r"lambda3 = 0\.0 .*leave it out of the tuned"):
        pj.tune(with_parameters(pj.paper_example(), {"lambda3": 0.0}), config=CONFIG)
    with pytest.raises(ValueError, match=r"itae = None .*must be a real number"):
        pj.TuningLoss(itae=None)  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match=r"steps = '2' .*must be an integer"):
        pj.tune("ptntsmc", config={"steps": "2"})  # pyright: ignore[reportArgumentType]
    with pytest.raises(TypeError, match=r"config = 3 .*must be an instance of TuneConfig"):
        pj.tune("ptntsmc", config=3)  # pyright: ignore[reportArgumentType]


def test_smooth_surrogate_replaces_only_the_discontinuities():
    system = pj.paper_example("fixed_time")
    surrogate = pj.smooth_surrogate(system, 0.02, 0.01)
    assert isinstance(surrogate.controller.reaching_law.switching, pj.SmoothSign)
    assert isinstance(surrogate.plant, pj.SingleJointArm)
    assert isinstance(surrogate.plant.friction, pj.SmoothStribeckFriction)
    assert float(surrogate.plant.friction.smoothing) == 0.01
    assert get_parameters(surrogate).keys() == get_parameters(system).keys()
    for name, value in get_parameters(system).items():
        assert float(get_parameters(surrogate)[name]) == float(value)


def test_checkpoint_block_is_the_divisor_nearest_the_square_root():
    assert checkpoint_block(10_000) == 100
    # sqrt(20000) = 141.42: the divisors 125 and 160 are 16.42 and 18.58 away.
    assert checkpoint_block(20_000) == 125
    assert checkpoint_block(7) == 1
    # sqrt(300) = 17.32: 15 is 2.32 away, 20 is 2.68 away.
    assert checkpoint_block(300) == 15
    # sqrt(6) = 2.449 is as far from 2 as from 3: the smaller divisor wins.
    assert checkpoint_block(6) == 2


def test_lower_bounds_default_to_the_disturbance_bound_and_are_checked():
    pt, ft = pj.paper_example("ptntsmc"), pj.paper_example("fixed_time")
    ell = float(pt.plant.disturbance_bound())
    assert ell == pytest.approx(1 / (1.5 * 0.3**2 / 3))  # max(Fc, Fs) / I = 1 / I
    assert resolve_lower_bounds(pt, ("K", "eta1"), None) == {"K": ell}
    assert resolve_lower_bounds(ft, ("D2", "xi1"), None) == {"D2": ell}
    assert resolve_lower_bounds(pt, ("eta1",), None) == {}  # K not tuned
    assert resolve_lower_bounds(pj.paper_example(friction=False), ("K",), None) == {}
    assert resolve_lower_bounds(pt, ("K",), {}) == {}
    with pytest.raises(ValueError, match="'lambda1', which is not tuned"):
        resolve_lower_bounds(pt, ("K",), {"lambda1": 1.0})
    with pytest.raises(ValueError, match="lower bound for 'eta1' is not allowed"):
        resolve_lower_bounds(pt, ("eta1",), {"eta1": 0.1})
    with pytest.raises(ValueError, match="lower bound of K"):
        resolve_lower_bounds(pt, ("K",), {"K": -1.0})
    with pytest.raises(ValueError, match="lower_bounds"):
        pj.TuneConfig(lower_bounds=[("K", 1.0)])  # pyright: ignore[reportArgumentType]
    # A start below the bound cannot be tuned: the message names the gain, the bound and
    # how to tune without it.
    weak = with_parameters(pt, {"K": 20.0})
    pattern = r"K = 20\.0 .*below its lower bound 22\.2222.*--lower-bounds none"
    with pytest.raises(ValueError, match=pattern):
        pj.tune(weak, config=CONFIG)
    # ... unless the bound is lowered or removed.
    u = to_unconstrained(pt, ("K",), {"K": 20.0}, {"K": 10.0})
    assert float(to_constrained(pt, ("K",), u, {"K": 10.0})["K"]) == pytest.approx(20.0)


@pytest.mark.parametrize("ratio", [0.0, 0.3, 0.55, 0.8])
def test_hard_flip_fraction_matches_discrete_sliding(ratio):
    # Explicit Euler of s' = d - K sign(s): the fraction of steps on which sign(s) flips,
    # against the surrogate's 1 - |tanh(s*/epsilon)| at its rest point K tanh(s*/eps) = d.
    K, dt, epsilon, steps = 30.0, 1e-4, 0.03, 20_000
    d = ratio * K
    s, signs = 0.01, []
    for _ in range(steps):
        signs.append(np.sign(s))
        s += dt * (d - K * np.sign(s))
    tail = np.asarray(signs[steps // 2 :])
    flips = np.mean(tail[1:] != tail[:-1])
    rest = epsilon * np.arctanh(ratio)
    predicted = float(pj.SmoothSign(epsilon).hard_flip_fraction(rest))
    assert predicted == pytest.approx(1 - ratio, abs=1e-12)
    assert flips == pytest.approx(predicted, abs=2e-3)
    assert float(pj.HardSign().hard_flip_fraction(rest)) == 0.0


def test_hidden_chattering_is_what_a_flip_of_the_switching_term_costs():
    # 2 k q(s) / (|g| dt): k = K of (25) or D2 of (51), a flip moves u by 2k/|g|.
    for name, gain in (("ptntsmc", "K"), ("fixed_time", "D2"), ("finite_time", "K")):
        system = pj.smooth_surrogate(pj.paper_example(name), 0.05)
        k = float(get_parameters(system)[gain])
        g, dt = 22.2, 1e-4
        rate = system.controller.hidden_chattering_rate(0.0, -g, dt)
        assert float(rate) == pytest.approx(2 * k / (g * dt))
        hard = pj.paper_example(name).controller.hidden_chattering_rate(0.0, g, dt)
        assert float(hard) == 0.0
    loss = pj.TuningLoss()
    terms = pj.LossTerms(*(jnp.asarray(v) for v in (0.0, 0.0, 1.0, 0.0, 2.0)))
    assert float(loss.combine(terms)) == pytest.approx(3 * loss.chattering)
    off = pj.TuningLoss(hidden_chattering=False)
    assert float(off.combine(terms)) == pytest.approx(loss.chattering)


class _Interrupt(Exception):
    pass


def test_interrupted_tuning_resumes_to_the_uninterrupted_result(result, tmp_path):
    def stop_after_two_steps(step, loss, parameters):
        if step == 1:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        pj.tune("ptntsmc", config=CONFIG, callback=stop_after_two_steps, resume=tmp_path)
    resumed = pj.tune("ptntsmc", config=CONFIG, resume=tmp_path)
    assert resumed.stats["resumed_from_step"] == 2
    assert result.stats["resumed_from_step"] is None
    assert resumed.parameters == result.parameters
    for key, values in result.history.items():
        np.testing.assert_array_equal(resumed.history[key], values, err_msg=key)
    assert resumed.heldout_loss_after == result.heldout_loss_after
    assert resumed.evaluation == result.evaluation
    # Another configuration in the same folder is refused, naming the file.
    other = dataclasses.replace(CONFIG, learning_rate=0.01)
    with pytest.raises(ValueError, match=r"different configuration \(config\.\w+ differ"):
        pj.tune("ptntsmc", config=other, resume=tmp_path)


def test_the_gradient_tuner_is_a_descent_of_the_search_family(result):
    # method="gradient" is `Descent` with the configured optax optimiser: the object gives
    # the named method's numbers bit for bit.
    descent = pj.Descent(steps=CONFIG.steps, optimizer=optax.adam(CONFIG.learning_rate))
    again = pj.tune("ptntsmc", config=CONFIG, method=descent)
    assert again.stats["method"] == "descent" and result.stats["method"] == "gradient"
    assert again.parameters == result.parameters
    for key, values in result.history.items():
        np.testing.assert_array_equal(again.history[key], values, err_msg=key)
    with pytest.raises(ValueError, match="method = 'simplex' is not allowed"):
        pj.tune("ptntsmc", config=CONFIG, method="simplex")


@pytest.mark.slow  # a fresh Python process
@pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity"), reason="--cpus uses os.sched_setaffinity (Linux)"
)
def test_cpus_restricts_the_process_affinity():
    code = (
        "import os; from ptsmc_jax._cli import restrict_cpus; restrict_cpus(1); "
        "print(len(os.sched_getaffinity(0)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"


@pytest.mark.slow  # worker processes
@pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity"), reason="workers pin CPUs with os.sched_setaffinity"
)
def test_workers_give_the_result_of_one_process(tmp_path, capsys):
    # For a fixed chunk size each state's result depends on that state and its chunk's shape
    # alone, so worker processes give the in-process result bit for bit.
    config = dataclasses.replace(CONFIG, chunk_size=2, steps=2)
    here = pj.tune("ptntsmc", config=config)
    workers = min(2, len(os.sched_getaffinity(0)))
    there = pj.tune("ptntsmc", config=config, workers=workers)
    assert here.stats["workers"] is None and there.stats["workers"] == workers
    assert there.parameters == here.parameters
    for key, values in here.history.items():
        np.testing.assert_array_equal(there.history[key], values, err_msg=key)
    assert there.train_loss_after == here.train_loss_after
    assert there.heldout_loss_after == here.heldout_loss_after
    for bad in (0, 5, 1.5):
        with pytest.raises(ValueError, match="chunk_size"):
            dataclasses.replace(CONFIG, chunk_size=bad)
    too_many = str(len(os.sched_getaffinity(0)) + 1)
    assert cli.main(["tune", "--workers", too_many, "--out", str(tmp_path)]) == 2
    assert "workers" in capsys.readouterr().err
