"""Bad input raises a ValueError that names the parameter, its value and the allowed range;
named parameters round-trip through params.json."""

import json
import math
import os
import re
import subprocess
import sys
import textwrap
import warnings
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ptsmc_jax as pj
from ptsmc_jax import (
    get_parameters,
    load_parameters,
    parameter_names,
    save_parameters,
    with_parameters,
)
from ptsmc_jax._core import warn_if_implicit_float32
from ptsmc_jax._physics import switching_exponent
from ptsmc_jax._reproduce import ReproduceConfig
from ptsmc_jax._scenarios import make_sampler

LAW = dict(T=1.0, eta=0.2, alpha=1.0, beta=1.0)


def _message(name, value, interval=None) -> str:
    """The pattern ``name = value is not allowed: name must lie in interval``."""
    pattern = rf"{re.escape(name)} = {re.escape(repr(value))} is not allowed"
    if interval is not None:
        pattern += rf".*{re.escape(interval)}"
    return pattern


@pytest.mark.parametrize(
    "build, name, value, interval",
    [
        (lambda: pj.ptntsmc(eta1=1.5), "eta1", 1.5, "(0, 1)"),
        (lambda: pj.ptntsmc(eta1=0.0), "eta1", 0.0, "(0, 1)"),
        (lambda: pj.ptntsmc(eta2=1.0), "eta2", 1.0, "(0, 1)"),
        (lambda: pj.ptntsmc(eta2=-0.2), "eta2", -0.2, "(0, 1)"),
        (lambda: pj.ptntsmc(T1=0.0), "T1", 0.0, "(0, inf)"),
        (lambda: pj.ptntsmc(T2=-1.0), "T2", -1.0, "(0, inf)"),
        (lambda: pj.ptntsmc(alpha=0.0), "alpha", 0.0, "(0, inf)"),
        (lambda: pj.ptntsmc(beta=-2.0), "beta", -2.0, "(0, inf)"),
        (lambda: pj.ptntsmc(h=0.0), "h", 0.0, "(0, inf)"),
        (lambda: pj.ptntsmc(h=-5.0), "h", -5.0, "(0, inf)"),
        (lambda: pj.ptntsmc(K=-1.0), "K", -1.0, "[0, inf)"),
        (lambda: pj.fixed_time_smc(D2=-1.0), "D2", -1.0, "[0, inf)"),
        (lambda: pj.linear_smc(K=-0.5), "K", -0.5, "[0, inf)"),
        (lambda: pj.PredefinedTimeSurface(eta1=2.0), "eta1", 2.0, "(0, 1)"),
        (lambda: pj.PredefinedTimeReachingLaw(T2=0.0), "T2", 0.0, "(0, inf)"),
        (lambda: pj.predefined_time_law(0.3, **(LAW | {"eta": 1.0})), "eta", 1.0, "(0, 1)"),
        (lambda: pj.predefined_time_law(0.3, **(LAW | {"eta": 0.0})), "eta", 0.0, "(0, 1)"),
        (lambda: pj.predefined_time_law(0.3, **(LAW | {"T": 0.0})), "T", 0.0, "(0, inf)"),
        (lambda: pj.predefined_time_law(0.3, **(LAW | {"alpha": -1.0})), "alpha", -1.0, None),
        (lambda: pj.predefined_time_law(0.3, **(LAW | {"beta": 0.0})), "beta", 0.0, None),
        (
            lambda: pj.predefined_time_settling_time(1.0, **(LAW | {"T": -1.0})),
            "T",
            -1.0,
            "(0, inf)",
        ),
        (lambda: pj.SmoothSign(epsilon=0.0), "epsilon", 0.0, "(0, inf)"),
        (lambda: pj.EmotionalNN.grid((-1, -1), (1, 1), 3, width=0.0), "width", 0.0, None),
        (lambda: pj.EmotionalNN.grid((-1, -1), (1, 1), 3, width=-1.0), "width", -1.0, None),
        (lambda: pj.RBFNetwork.grid((-1, -1), (1, 1), 3, width=0.0), "width", 0.0, None),
    ],
)
def test_bad_gain_raises_naming_parameter(build, name, value, interval):
    with pytest.raises(ValueError, match=_message(name, value, interval)):
        build()


def test_rbf_widths_array_with_a_zero():
    widths = jnp.array([1.0, 0.0, 0.5])
    with pytest.raises(ValueError, match=r"widths = .* is not allowed: widths must lie in \(0"):
        pj.EmotionalNN(
            amygdala_weights=jnp.zeros(3),
            orbitofrontal_weights=jnp.zeros(3),
            centres=jnp.zeros((3, 2)),
            widths=widths,
        )
    with pytest.raises(ValueError, match=r"widths = .* is not allowed"):
        pj.RBFNetwork(weights=jnp.zeros(3), centres=jnp.zeros((3, 2)), widths=-widths)


@pytest.fixture(scope="module")
def system():
    return pj.paper_example("ptntsmc", "exact", friction=False)


@pytest.mark.parametrize(
    "options, pattern",
    [
        (dict(dt=0.0), r"dt = 0\.0 is not allowed"),
        (dict(dt=-1e-3), r"dt = -0\.001 is not allowed"),
        (dict(t1=0.0), r"t1 = 0\.0 is not allowed: t1 must be greater than t0"),
        (dict(t0=1.0, t1=0.5), r"t1 = 0\.5 is not allowed: t1 must be greater than t0 = 1\.0"),
        (dict(t1=1.0, dt=0.3), r"dt = 0\.3 is not allowed: .*must be a positive integer"),
        (dict(t1=0.1, dt=0.03), r"dt = 0\.03 is not allowed"),
        (dict(t1=0.1, dt=1e-3, tolerance=0.0), r"tolerance = 0\.0 is not allowed"),
        (dict(t1=0.1, dt=1e-3, state_bound=-1.0), r"state_bound = -1\.0 is not allowed"),
        (dict(t1=0.1, dt=1e-3, save_every=3), r"save_every = 3 is not allowed"),
        # 2.5 does not divide into whole saves: it would end the rollout early.
        (dict(t1=0.1, dt=1e-3, save_every=2.5), r"save_every = 2\.5 .*must be an integer"),
    ],
)
def test_bad_rollout_options_raise(system, options, pattern):
    with pytest.raises(ValueError, match=pattern):
        pj.simulate(system, pj.PAPER_INITIAL_STATE, **options)


@pytest.mark.parametrize(
    "x0, pattern",
    [
        ((0.1, 0.2, 0.3), r"x0 has shape \(3,\); expected shape \(2,\)"),
        (0.5, r"x0 has shape \(\); expected shape \(2,\)"),
        (np.zeros((2, 1)), r"x0 has shape \(2, 1\); expected shape \(2,\)"),
        ((np.nan, 0.0), r"x0 = .*nan.* is not allowed: x0 must be finite"),
        ((0.0, np.inf), r"x0 = .*inf.* is not allowed: x0 must be finite"),
        ("ab", r"x0 = 'ab' is not allowed: x0 must be real numbers of shape \(2,\)"),
        (("a", "b"), r"x0 = \('a', 'b'\) is not allowed: x0 must be real numbers"),
        (None, r"x0 = None is not allowed: x0 must be real numbers"),
        ((1j, 0.0), r"x0 = \(1j, 0\.0\) is not allowed: x0 must be real numbers"),
        ((True, False), r"x0 = \(True, False\) is not allowed: x0 must be real numbers"),
        ([0.1, [0.2]], r"x0 = \[0\.1, \[0\.2\]\] is not allowed: x0 must be real numbers"),
    ],
)
def test_bad_initial_state_raises(system, x0, pattern):
    with pytest.raises(ValueError, match=pattern):
        pj.simulate(system, x0, t1=0.1, dt=1e-3)


def _never_observed(t, z):
    raise AssertionError("integrate must reject the step before it observes anything")


def test_integrate_rejects_bad_step():
    field = lambda t, z, args: -z
    with pytest.raises(ValueError, match=r"dt = 0\.0 is not allowed"):
        pj.integrate(field, _never_observed, jnp.array(1.0), t0=0.0, t1=1.0, dt=0.0)
    with pytest.raises(ValueError, match=r"t1 = 1\.0 is not allowed"):
        pj.integrate(field, _never_observed, jnp.array(1.0), t0=1.0, t1=1.0, dt=0.1)


def test_parameters_round_trip(tmp_path):
    system = pj.paper_example("ptntsmc", "enn")
    tuned = with_parameters(system, {"K": 12.5, "eta1": 0.35, "lambda1": 42.0})
    path = tmp_path / "params.json"
    save_parameters(path, tuned, note="round trip")
    content = json.loads(path.read_text())
    assert content["controller"] == "ptntsmc" and content["note"] == "round trip"
    controller, parameters = load_parameters(path)
    assert controller == "ptntsmc"
    assert set(parameters) == set(parameter_names(system))
    assert parameters["K"] == 12.5 and parameters["eta1"] == 0.35
    assert parameters["lambda1"] == 42.0
    restored = with_parameters(system, parameters)
    assert {name: float(value) for name, value in get_parameters(restored).items()} == parameters
    # The values land on the leaves the controller uses.
    restored_controller = restored.controller
    assert isinstance(restored_controller, pj.SlidingModeController)
    assert isinstance(restored_controller.reaching_law, pj.PredefinedTimeReachingLaw)
    assert isinstance(restored_controller.surface, pj.PredefinedTimeSurface)
    assert float(restored_controller.reaching_law.K) == 12.5
    assert float(restored_controller.surface.eta1) == 0.35
    assert float(restored.adaptation.rates["amygdala_weights"]) == 42.0
    # A flat {name: value} mapping is accepted too.
    flat = tmp_path / "flat.json"
    flat.write_text(json.dumps({"K": 3.0}))
    assert load_parameters(flat) == (None, {"K": 3.0})


def test_with_parameters_rejects_bad_values_and_names(tmp_path):
    system = pj.paper_example("ptntsmc", "enn")
    with pytest.raises(ValueError, match=_message("eta1", 1.5, "(0, 1)")):
        with_parameters(system, {"eta1": 1.5})
    with pytest.raises(ValueError, match=_message("K", -3.0)):
        with_parameters(system, {"K": -3.0})
    with pytest.raises(ValueError, match=r"unknown parameter name\(s\) \['gain'\]"):
        with_parameters(system, {"gain": 1.0})
    with pytest.raises(ValueError, match=r"unknown parameter name\(s\) \['D2'\]"):
        with_parameters(system, {"D2": 1.0})  # a fixed-time gain on the PT-NTSMC
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(ValueError, match=r"broken\.json"):
        load_parameters(broken)
    (tmp_path / "strings.json").write_text(json.dumps({"K": 30.0, "eta1": "large"}))
    with pytest.raises(ValueError, match=r"eta1 = 'large' is not allowed: .*names to numbers"):
        load_parameters(tmp_path / "strings.json")
    (tmp_path / "number.json").write_text(json.dumps({"controller": 42, "parameters": {}}))
    with pytest.raises(ValueError, match="controller = 42 is not allowed"):
        load_parameters(tmp_path / "number.json")
    (tmp_path / "bare.json").write_text(json.dumps({"controller": "ptntsmc", "K": 30.0}))
    with pytest.raises(ValueError, match='names a controller but has no "parameters"'):
        load_parameters(tmp_path / "bare.json")


def _untyped(value) -> Any:
    """``value`` as ``Any``: a wrong type passed on purpose, past the type checker."""
    return value


def _loop(**parts) -> pj.ClosedLoop:
    """A closed loop of the paper's arm and PT-NTSMC with no adaptation, ``parts`` replaced."""
    defaults: dict[str, Any] = dict(
        plant=pj.SingleJointArm(),
        controller=pj.ptntsmc(),
        approximator=pj.ZeroApproximator(),
        adaptation=pj.GradientAdaptation(rates={}),
    )
    return pj.ClosedLoop(**(defaults | parts))


def _zero_plant(bound) -> pj.FunctionPlant:
    return pj.FunctionPlant(
        drift_fn=lambda x: 0.0 * x[0],
        gain_fn=lambda x: 1.0 + 0.0 * x[0],
        disturbance_fn=lambda t, x: 0.0 * x[0],
        bound=bound,
    )


@pytest.mark.parametrize(
    "build, name, value, allowed",
    [
        (lambda: pj.SingleJointArm(damping=np.nan), "damping", np.nan, "[0, inf)"),
        (lambda: pj.SingleJointArm(damping=np.inf), "damping", np.inf, "[0, inf)"),
        (lambda: pj.SingleJointArm(damping=-2.0), "damping", -2.0, "[0, inf)"),
        (lambda: _zero_plant(-1.0), "bound", -1.0, "[0, inf)"),
        (lambda: _zero_plant(np.nan), "bound", np.nan, "[0, inf)"),
        (lambda: _zero_plant(np.inf), "bound", np.inf, "[0, inf)"),
        (lambda: pj.SinusoidalReference(amplitude=np.nan), "amplitude", np.nan, "finite"),
        (lambda: pj.SinusoidalReference(frequency=np.inf), "frequency", np.inf, "finite"),
        (lambda: pj.SinusoidalReference(phase=np.nan), "phase", np.nan, "finite"),
        (lambda: pj.SinusoidalReference(offset=-np.inf), "offset", -np.inf, "finite"),
        (lambda: pj.ConstantReference(value=np.nan), "value", np.nan, "finite"),
        (
            lambda: pj.EmotionalNN.grid((-1, -3), (1, 3), 3, initial_weight=np.nan),
            "initial_weight",
            np.nan,
            "finite",
        ),
        (
            lambda: pj.EmotionalNN.grid((-1, -3), (1, 3), 3, initial_weight=np.inf),
            "initial_weight",
            np.inf,
            "finite",
        ),
        (lambda: pj.EmotionalNN.grid((-1, -3), (1, 3), 0), "nodes_per_dim", 0, ">= 1"),
        (
            lambda: pj.EmotionalNN.grid((-1, -3), (1, 3), _untyped(2.5)),
            "nodes_per_dim",
            2.5,
            "integer",
        ),
        (
            lambda: pj.EmotionalNN.grid((-1, -3), (1, 3), _untyped("5")),
            "nodes_per_dim",
            "5",
            "integer",
        ),
        (
            lambda: pj.RBFNetwork.grid((-1, -3), (1, 3), _untyped(True)),
            "nodes_per_dim",
            True,
            "integer",
        ),
    ],
)
def test_bad_plant_reference_and_network_values_raise(build, name, value, allowed):
    with pytest.raises(ValueError, match=_message(name, value, allowed)):
        build()


@pytest.mark.parametrize(
    "build, name, shown",
    [
        (lambda: pj.EmotionalNN.grid((-1, -3), (np.inf, 3), 3), "upper", "inf"),
        (lambda: pj.EmotionalNN.grid((np.nan, -3), (1, 3), 3), "lower", "nan"),
        (lambda: pj.RBFNetwork.grid((-1, -np.inf), (1, 3), 3), "lower", "-inf"),
    ],
)
def test_grid_rejects_non_finite_box(build, name, shown):
    # Named as the user passed them, not as the width they would have produced.
    pattern = rf"{name} = \[.*{re.escape(shown)}.*\] is not allowed: {name} must be finite"
    with pytest.raises(ValueError, match=pattern):
        build()


@pytest.mark.parametrize(
    "build, name, value, allowed",
    [
        (lambda: pj.ptntsmc(switching=_untyped("tanh")), "switching", "tanh", "AbstractSwitching"),
        (
            lambda: pj.fixed_time_smc(switching=_untyped("tanh")),
            "switching",
            "tanh",
            "AbstractSwitching",
        ),
        (
            lambda: pj.linear_smc(switching=_untyped("sign")),
            "switching",
            "sign",
            "AbstractSwitching",
        ),
        (
            lambda: pj.finite_time_smc(switching=_untyped(1.0)),
            "switching",
            1.0,
            "AbstractSwitching",
        ),
        (
            lambda: pj.ConstantRateReachingLaw(switching=_untyped("tanh")),
            "switching",
            "tanh",
            "AbstractSwitching",
        ),
        (
            lambda: pj.SlidingModeController(
                surface=_untyped("x"), reaching_law=pj.ConstantRateReachingLaw()
            ),
            "surface",
            "x",
            "AbstractSurface",
        ),
        (
            lambda: pj.SlidingModeController(
                surface=pj.LinearSurface(), reaching_law=_untyped("r")
            ),
            "reaching_law",
            "r",
            "AbstractReachingLaw",
        ),
        (
            lambda: pj.TerminalSlidingModeController(reaching_law=_untyped("r")),
            "reaching_law",
            "r",
            "AbstractReachingLaw",
        ),
        (lambda: pj.ExactModel(_untyped("x")), "plant", "x", "AbstractPlant"),
        (lambda: _loop(plant=_untyped("arm")), "plant", "arm", "AbstractPlant"),
        (
            lambda: _loop(controller=_untyped("ptntsmc")),
            "controller",
            "ptntsmc",
            "AbstractController",
        ),
        (lambda: _loop(approximator=_untyped(None)), "approximator", None, "AbstractApproximator"),
        (lambda: _loop(adaptation=_untyped({})), "adaptation", {}, "GradientAdaptation"),
        (lambda: _loop(reference=_untyped(0.0)), "reference", 0.0, "AbstractReference"),
        (
            lambda: pj.simulate(_untyped("ptntsmc"), pj.PAPER_INITIAL_STATE),
            "system",
            "ptntsmc",
            "ClosedLoop",
        ),
        (lambda: pj.MLPApproximator.create(key=_untyped(None)), "key", None, "Array"),
        # (None used to pass and fail in the rollout: 'NoneType' object is not callable)
        (lambda: pj.SingleJointArm(friction=_untyped(None)), "friction", None, "AbstractFriction"),
        (
            lambda: pj.SingleJointArm(friction=_untyped(pj.StribeckFriction)),
            "friction",
            pj.StribeckFriction,
            "AbstractFriction",
        ),
    ],
)
def test_controller_parts_of_the_wrong_type_raise(build, name, value, allowed):
    pattern = rf"{_message(name, value)}: {name} must be an instance of {allowed}.*"
    with pytest.raises(TypeError, match=rf"{pattern}, not {type(value).__name__}$"):
        build()


def test_simulate_rejects_a_solver_that_is_not_a_diffrax_solver(system):
    pattern = r"solver = 'euler' is not allowed: solver must be an instance of AbstractSolver.*str"
    with pytest.raises(TypeError, match=pattern):
        pj.simulate(system, pj.PAPER_INITIAL_STATE, t1=0.01, dt=1e-3, solver=_untyped("euler"))


@pytest.mark.parametrize(
    "options, name, value",
    [
        (dict(dt="1e-3"), "dt", "1e-3"),
        (dict(t1="0.01"), "t1", "0.01"),
        (dict(t0=None), "t0", None),
        (dict(t1=True), "t1", True),
    ],
)
def test_simulate_rejects_non_real_times(system, options, name, value):
    options = dict(t1=0.01, dt=1e-3) | options
    with pytest.raises(ValueError, match=_message(name, value, "must be a real number")):
        pj.simulate(system, pj.PAPER_INITIAL_STATE, **options)


@pytest.mark.parametrize("options, name", [(dict(t1=np.inf), "t1"), (dict(t0=np.nan), "t0")])
def test_simulate_rejects_non_finite_times(system, options, name):
    options = dict(t1=0.01, dt=1e-3) | options
    with pytest.raises(ValueError, match=rf"{name} = (nan|inf) is not allowed: .*finite"):
        pj.simulate(system, pj.PAPER_INITIAL_STATE, **options)


def test_sweep_rejects_a_sampler_name_and_a_bad_dtype(system):
    with pytest.raises(TypeError, match=r"sampler = 'box' .*instance of AbstractSampler"):
        pj.sweep(system, _untyped("box"), n=4)
    with pytest.raises(ValueError, match=r"dtype = 'foo' is not allowed"):
        pj.sweep(system, n=4, dtype="foo", options=pj.RolloutOptions(t1=0.01, dt=1e-3))
    cases: list[tuple[dict[str, Any], str]] = [
        (dict(n=0), r"n = 0 is not allowed: n must be >= 1"),
        (dict(n=4, chunk_size=2.5), r"chunk_size = 2\.5 .*must be an integer"),
        (dict(n=4, seed=-1), r"seed = -1 is not allowed: seed must be >= 0"),
    ]
    for options, pattern in cases:
        with pytest.raises(ValueError, match=pattern):
            pj.sweep(system, options=pj.RolloutOptions(t1=0.01, dt=1e-3), **options)


def test_reproduce_refuses_a_horizon_its_figures_cannot_sample(tmp_path, capsys):
    from ptsmc_jax import cli

    out = tmp_path / "paper"
    assert cli.main(["reproduce", "--t1", "0.0015", "--out", str(out)]) == 2
    error = capsys.readouterr().err
    assert "t1 = 0.0015 with dt = 0.0001 is not allowed: it gives 15 steps" in error
    assert not out.exists()  # refused before anything is written


def test_array_valued_gains_are_refused_by_a_rollout_and_vmapped_as_a_batch(system):
    """A controller with array-valued gains is a batch: a single rollout refuses it with the
    gain named (eagerly in `simulate`, at trace time in any rollout), and vmapping the rollout
    over the batch runs each member, equal to its own single rollout."""
    batch = eqx.tree_at(lambda s: s.controller, system, pj.ptntsmc(T1=jnp.array([0.5, 0.6])))
    options: dict[str, Any] = dict(t1=0.02, dt=1e-3, save_every=None)
    pattern = r"controller gain surface\.T1 = \[0\.5 0\.6\] of shape \(2,\) is not allowed: "
    with pytest.raises(ValueError, match=pattern + "a rollout needs scalar gains"):
        pj.simulate(batch, pj.PAPER_INITIAL_STATE, **options)
    rollout = eqx.filter_jit(
        lambda s: s.rollout(jnp.asarray(pj.PAPER_INITIAL_STATE), t0=0.0, **options)
    )
    with pytest.raises(ValueError, match=r"controller gain surface\.T1 of shape \(2,\) is not"):
        rollout(batch)  # under jit the gain is a tracer: its shape is named
    axes = jax.tree.map(lambda _: None, batch)
    axes = eqx.tree_at(lambda s: s.controller.surface.T1, axes, 0, is_leaf=lambda x: x is None)
    run = lambda s: pj.simulate(s, pj.PAPER_INITIAL_STATE, **options).states[-1]
    batched = eqx.filter_vmap(run, in_axes=(axes,))(batch)
    for i, T1 in enumerate((0.5, 0.6)):
        single = eqx.tree_at(lambda s: s.controller, system, pj.ptntsmc(T1=T1))
        np.testing.assert_allclose(batched[i], run(single), rtol=1e-12)
    assert not np.allclose(batched[0], batched[1])


@pytest.mark.parametrize(
    "build, name, value",
    [
        (lambda: pj.ptntsmc(K=_untyped("a")), "K", "a"),
        (lambda: pj.ptntsmc(K=_untyped("30")), "K", "30"),
        (lambda: pj.ptntsmc(K=_untyped(None)), "K", None),
        (lambda: pj.ptntsmc(eta1=_untyped(True)), "eta1", True),
        (lambda: pj.ptntsmc(h=_untyped("x")), "h", "x"),
        (lambda: pj.fixed_time_smc(D2=_untyped(1j)), "D2", 1j),
        (lambda: pj.SingleJointArm(mass=_untyped("a")), "mass", "a"),
        (lambda: pj.SinusoidalReference(frequency=_untyped("a")), "frequency", "a"),
        (lambda: pj.SmoothSign(epsilon=_untyped("a")), "epsilon", "a"),
        (lambda: with_parameters(pj.paper_example(), {"K": _untyped("a")}), "K", "a"),
    ],
)
def test_a_gain_that_is_not_a_real_number_is_named(build, name, value):
    """The field converter of every gain names it: a string, bool, None or complex number
    used to fail inside jnp.asarray with no name (or, for a bool, pass as 0/1)."""
    with pytest.raises(ValueError, match=rf"^{_message(name, value)}: {name} must be a real"):
        build()


@pytest.mark.parametrize(
    "build, name, value",
    [
        (lambda: pj.paper_example(friction=_untyped("no")), "friction", "no"),
        (lambda: ReproduceConfig(friction=_untyped(0)), "friction", 0),
        (lambda: pj.StribeckFriction(printed=_untyped("yes")), "printed", "yes"),
        (lambda: pj.enn_adaptation(printed_ofc_sign=_untyped(1)), "printed_ofc_sign", 1),
    ],
)
def test_a_flag_that_is_not_a_bool_is_refused(build, name, value):
    """``paper_example(friction='no')`` used to build the loop with friction (a non-empty
    string is true)."""
    with pytest.raises(ValueError, match=rf"^{_message(name, value)}: {name} must be True or"):
        build()


@pytest.mark.parametrize(
    "approximator, pattern",
    [
        (
            lambda: pj.EmotionalNN.grid((-1, -1, -1), (1, 1, 1), 2),
            r"delta has shape \(2,\), but the centres have shape \(8, 3\)",
        ),
        (
            lambda: pj.RBFNetwork.grid((-1,), (1,), 3),
            r"delta has shape \(2,\), but the centres have shape \(3, 1\)",
        ),
        (
            lambda: pj.MLPApproximator.create(in_size=3, key=jax.random.key(0)),
            r"MLPApproximator does not accept the network input delta of shape \(2,\)",
        ),
    ],
)
def test_an_approximator_of_another_input_size_is_refused(approximator, pattern):
    """A 3-D grid used to run, reading delta[2] as delta[1] (JAX clamps the index), and a 1-D
    grid ignored x2: both silently wrong."""
    with pytest.raises(ValueError, match=pattern):
        _loop(approximator=approximator(), adaptation=pj.GradientAdaptation(rates={}))
    with pytest.raises(ValueError, match=r"delta has shape \(3,\), but the centres have"):
        pj.gaussian_basis(jnp.zeros(3), jnp.zeros((3, 2)), jnp.ones(3))


def test_an_approximator_that_does_not_return_a_scalar_is_refused():
    class Vector(pj.AbstractApproximator):
        def __call__(self, delta):
            return delta

    with pytest.raises(ValueError, match=r"Vector returns fhat of shape \(2,\); it must"):
        _loop(approximator=Vector())


@pytest.mark.parametrize(
    "build, name, value, allowed",
    [
        (lambda: pj.MLPApproximator.create(width=0, key=jax.random.key(0)), "width", 0, ">= 1"),
        (lambda: pj.MLPApproximator.create(in_size=0, key=jax.random.key(0)), "in_size", 0, ">= 1"),
        (lambda: pj.MLPApproximator.create(depth=-1, key=jax.random.key(0)), "depth", -1, ">= 0"),
    ],
)
def test_bad_network_sizes_raise(build, name, value, allowed):
    with pytest.raises(ValueError, match=_message(name, value, allowed)):
        build()


def test_a_function_plant_needs_callables():
    with pytest.raises(TypeError, match=r"drift_fn = 3 is not allowed: drift_fn must be callable"):
        pj.FunctionPlant(
            drift_fn=_untyped(3), gain_fn=lambda x: 1.0, disturbance_fn=lambda t, x: 0.0
        )


SHORT: dict[str, Any] = dict(
    n=2, chunk_size=2, options=pj.RolloutOptions(t1=0.02, dt=1e-3), progress=False
)


# Found by an API audit (session 5): sweep devices, samplers, TuneConfig/tune, the parameter
# table, exponents of the power functions, the predefined-time functions.

# ------------------------------------------------------------------------------ devices


@pytest.mark.parametrize(
    ("devices", "error", "message"),
    [
        ([], ValueError, r"devices = \[\] is not allowed: devices must hold at least one"),
        (["cpu"], TypeError, r"devices\[0\] = 'cpu' is not allowed: .*instance of Device"),
        ("cpu", TypeError, r"devices = 'cpu' is not allowed: .*list or tuple"),
        (3, TypeError, r"devices = 3 is not allowed"),
    ],
)
def test_sweep_refuses_bad_devices(system, devices, error, message):
    with pytest.raises(error, match=message):
        pj.sweep(system, devices=devices, **SHORT)


def test_sweep_refuses_a_single_device_not_in_a_list(system):
    with pytest.raises(TypeError, match=r"devices = .* is not allowed"):
        pj.sweep(system, devices=jax.devices()[0], **SHORT)


def test_sweep_refuses_a_device_given_twice(system):
    # (it used to give the second chunk's metrics to both chunks)
    device = jax.devices()[0]
    with pytest.raises(ValueError, match="devices must be distinct"):
        pj.sweep(
            system,
            devices=[device, device],
            n=4,
            chunk_size=2,
            options=pj.RolloutOptions(t1=0.02, dt=1e-3),
            progress=False,
        )


def test_sweep_accepts_a_device_list_and_a_tuple(system):
    listed = pj.sweep(system, devices=jax.devices()[:1], **SHORT)
    tupled = pj.sweep(system, devices=tuple(jax.devices()[:1]), **SHORT)
    default = pj.sweep(system, **SHORT)
    np.testing.assert_array_equal(listed.ise, default.ise)
    np.testing.assert_array_equal(tupled.ise, default.ise)


# ------------------------------------------------------------------------------ samplers

SAMPLERS = [pj.BoxSampler(), pj.LogRadiusSampler(), pj.GridSampler()]


@pytest.mark.parametrize("sampler", SAMPLERS, ids=lambda s: s.name())
@pytest.mark.parametrize(
    ("seed", "indices", "n", "message"),
    [
        (0, [4, 7], 4, r"indices = \[4\. 7\.\] is not allowed: indices must lie in \[0, 4\)"),
        (0, [-1], 4, r"indices = \[-1\.\] is not allowed: indices must lie in \[0, 4\)"),
        (0, [0, 1], -4, r"n = -4 is not allowed: n must be >= 1"),
        (0, [0, 1], 0, r"n = 0 is not allowed: n must be >= 1"),
        (0, [0, 1], 4.0, r"n = 4.0 is not allowed: n must be an integer"),
        (-1, [0, 1], 4, r"seed = -1 is not allowed: seed must be >= 0"),
        ("a", [0, 1], 4, r"seed = 'a' is not allowed: seed must be an integer"),
        (1.5, [0, 1], 4, r"seed = 1.5 is not allowed: seed must be an integer"),
        (0, [0.0, 1.0], 4, r"indices = \[0.0, 1.0\] is not allowed: .*array of integers"),
        (0, [[0, 1]], 4, r"indices = \[\[0, 1\]\] is not allowed: indices must be a one-dim"),
        (0, 2, 4, r"indices = 2 is not allowed: indices must be a one-dimensional"),
        (0, "ab", 4, r"indices = 'ab' is not allowed"),
    ],
)
def test_sample_checks_its_arguments(sampler, seed, indices, n, message):
    with pytest.raises(ValueError, match=message):
        sampler.sample(seed, indices, n)


@pytest.mark.parametrize("sampler", SAMPLERS, ids=lambda s: s.name())
def test_sample_accepts_what_sweep_passes(sampler):
    points = sampler.sample(3, np.arange(2, 4), 4)
    assert points.shape == (2, 2) and np.all(np.isfinite(points))
    np.testing.assert_array_equal(points, sampler.sample(np.int64(3), [2, 3], np.int64(4)))
    np.testing.assert_array_equal(points, sampler.sample(3, np.arange(4), 4)[2:])
    assert sampler.sample(0, np.arange(0), 4).shape == (0, 2)


def test_grid_sample_stays_in_the_box():
    grid = pj.GridSampler(x1_range=(0.0, 1.0), x2_range=(0.0, 2.0))
    with pytest.raises(ValueError, match=r"indices = \[4\. 7\.\] is not allowed"):
        grid.sample(0, _untyped([4, 7]), 4)
    with pytest.raises(ValueError, match="perfect square"):
        grid.sample(0, _untyped([0]), 5)


@pytest.mark.parametrize("cls", [pj.BoxSampler, pj.GridSampler])
@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("ab", r"x1_range = 'ab' is not allowed"),
        (3.0, r"x1_range = 3.0 is not allowed"),
        (("a", 1.0), r"x1_range\[0\] = 'a' is not allowed: x1_range\[0\] must be a real number"),
        ((0.0, None), r"x1_range\[1\] = None is not allowed"),
        ((0.0, math.inf), r"x1_range = \(0.0, inf\) is not allowed"),
        ((1.0, 0.0), r"x1_range = \(1.0, 0.0\) is not allowed: it needs A < B"),
    ],
)
def test_box_and_grid_ranges_name_the_parameter(cls, value, message):
    with pytest.raises(ValueError, match=message):
        cls(x1_range=value)


def test_make_sampler_names_the_parameter():
    with pytest.raises(ValueError, match=r"x2_range = 'ab' is not allowed"):
        make_sampler("box", x2_range="ab")  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match=r"radius_min = 'a' is not allowed"):
        make_sampler("log-radius", radius_min="a")  # pyright: ignore[reportArgumentType]
    assert make_sampler("grid", x1_range=(0, 1)) == pj.GridSampler(x1_range=(0.0, 1.0))


def test_log_radius_messages_use_the_python_names():
    with pytest.raises(ValueError, match="radius_min must be smaller than radius_max"):
        pj.LogRadiusSampler(radius_min=1.0, radius_max=1.0)
    with pytest.raises(ValueError, match=r"radius_min = -1.0 is not allowed: radius_min must"):
        pj.LogRadiusSampler(radius_min=-1.0)
    with pytest.raises(ValueError, match=r"radius_max = 'a' is not allowed: radius_max must"):
        pj.LogRadiusSampler(radius_max="a")  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match=r"radius_min = \[0.001, 0.01\] is not allowed"):
        pj.LogRadiusSampler(radius_min=[1e-3, 1e-2])  # pyright: ignore[reportArgumentType]


# ---------------------------------------------------------------------------------- tune


@pytest.mark.parametrize(
    ("bounds", "message"),
    [
        ({"K": -1.0}, r"lower bound of K = -1.0 is not allowed: .* must lie in \[0, inf\)"),
        ({"K": float("nan")}, r"lower bound of K = nan is not allowed"),
        ({"K": math.inf}, r"lower bound of K = inf is not allowed"),
        ({"K": "a"}, r"lower bound of K = 'a' is not allowed"),
    ],
)
def test_tune_config_checks_lower_bounds(bounds, message):
    with pytest.raises(ValueError, match=message):
        pj.TuneConfig(lower_bounds=bounds)


def test_only_positive_gains_take_a_lower_bound():
    # Which gains take one is the system's declaration (ParameterInfo.constraint): the
    # configuration alone cannot tell, so resolve_lower_bounds (called by tune) refuses it.
    with pytest.raises(ValueError, match=r"lower bound for 'eta1' is not allowed: eta1 lies in"):
        pj.resolve_lower_bounds(pj.paper_example(), ("eta1",), {"eta1": 0.1})


def test_tune_config_keeps_valid_lower_bounds():
    assert pj.TuneConfig(lower_bounds={"K": 22}).lower_bounds == {"K": 22.0}
    assert pj.TuneConfig(lower_bounds={"K": 0}).lower_bounds == {"K": 0.0}
    assert pj.TuneConfig(lower_bounds={}).lower_bounds == {}


TINY = pj.TuneConfig(steps=0, batch_size=1, heldout_size=1, t1=0.01, dt=1e-3)


@pytest.mark.parametrize(
    ("keyword", "value", "message"),
    [
        ("callback", 3, r"callback = 3 is not allowed: callback must be callable"),
        ("epsilon_schedule", 0.05, r"epsilon_schedule = 0.05 is not allowed: .* callable"),
        ("optimizer", "adam", r"optimizer = 'adam' is not allowed: .*GradientTransformation"),
        ("optimizer", 3, r"optimizer = 3 is not allowed"),
    ],
)
def test_tune_checks_its_functions_up_front(monkeypatch, keyword, value, message):
    # Refused before any rollout: paper_example is never built (where `tune` looks it up).
    monkeypatch.setattr(sys.modules[pj.tune.__module__], "paper_example", None)
    with pytest.raises(TypeError, match=message):
        pj.tune("ptntsmc", config=TINY, **{keyword: value})


# ------------------------------------------------------------------------ parameter table


@pytest.mark.parametrize(
    "call",
    [
        lambda: pj.with_parameters("x", {"K": 1.0}),  # pyright: ignore[reportArgumentType]
        lambda: pj.get_parameters(3),  # pyright: ignore[reportArgumentType]
        lambda: pj.switching_gain_name(3),  # pyright: ignore[reportArgumentType]
        lambda: pj.parameter_names(None),  # pyright: ignore[reportArgumentType]
    ],
)
def test_params_functions_check_the_system(call):
    with pytest.raises(TypeError, match=r"system = .* is not allowed: system must be an instance"):
        call()


def test_with_parameters_checks_the_mapping(system):
    with pytest.raises(TypeError, match=r"parameters = 3 is not allowed: .*Mapping"):
        pj.with_parameters(system, 3)  # pyright: ignore[reportArgumentType]
    assert pj.with_parameters(system, {}) is system
    assert float(pj.get_parameters(pj.with_parameters(system, {"K": 40.0}))["K"]) == 40.0


# --------------------------------------------------------------------------------- powers


def test_power_exponents_are_checked():
    with pytest.raises(ValueError, match=r"p = -1.0 is not allowed: p must lie in \(0, inf\)"):
        pj.signed_power(2.0, -1.0)
    with pytest.raises(ValueError, match=r"p = 0.0 is not allowed"):
        pj.signed_power(2.0, 0.0)
    with pytest.raises(ValueError, match=r"p = -1.0 is not allowed: p must lie in \[0, inf\)"):
        pj.saturated_singular_product(1.0, 1.0, 0.5, -1.0, 10.0)
    with pytest.raises(ValueError, match=r"p = 'a' is not allowed"):
        pj.signed_power(2.0, "a")  # pyright: ignore[reportArgumentType]
    # valid exponents: unchanged, and p = 0 is allowed where the docstring says p >= 0
    assert float(pj.signed_power(-4.0, 0.5)) == -2.0
    assert float(pj.saturated_singular_product(1.0, 1.0, 0.5, 0.0, 10.0)) == 1.0
    assert pj.signed_power(jnp.zeros((0,)), jnp.zeros((0,))).shape == (0,)


def test_traced_exponents_pass_through():
    value = jax.jit(pj.signed_power)(2.0, -1.0)  # a traced p is not checked
    assert float(value) == 0.5
    grad = jax.grad(lambda p: pj.signed_power(2.0, p))(0.5)
    assert math.isfinite(float(grad))


def test_fixed_time_controller_evaluates_eagerly_outside_the_unit_ball():
    # Its exponents switch to exactly 1 outside the unit ball (they used to round to
    # 1 - 1.1e-16 for some z), and |e|^(l2 - 1) is then 1 without a zero power.
    for z in np.linspace(1.01, 2.5, 150):
        exponent = switching_exponent(jnp.asarray([0.5, 1.0, 2.0]), z)
        assert exponent.tolist() == [z, (z + 1) / 2, 1.0]
    with pytest.raises(ValueError, match=r"p = 0.0 is not allowed: p must lie in \(0, inf\)"):
        pj.abs_power(2.0, 0.0)
    surface = pj.FixedTimeSurface()
    rate = surface.rate_terms(jnp.asarray(2.0), jnp.asarray(1.0), jnp.asarray(10.0))
    assert math.isfinite(float(rate.regular)) and math.isfinite(float(rate.singular))
    assert math.isfinite(float(surface(jnp.asarray(-3.0), jnp.asarray(1.0))))


# ----------------------------------------------------------------------- predefined time


@pytest.mark.parametrize(
    ("keywords", "message"),
    [
        (dict(T=0.0), r"T = 0.0 is not allowed: T must lie in \(0, inf\)"),
        (dict(beta=-1.0), r"beta = -1.0 is not allowed"),
        (dict(eta=1.0), r"eta = 1.0 is not allowed: eta must lie in \(0, 1\)"),
        (dict(alpha="a"), r"alpha = 'a' is not allowed"),
    ],
)
def test_predefined_time_gain_checks_like_its_siblings(keywords, message):
    arguments = dict(T=1.0, eta=0.5, alpha=1.0, beta=1.0) | keywords
    with pytest.raises(ValueError, match=message):
        pj.predefined_time_gain(**arguments)
    with pytest.raises(ValueError, match=message):
        pj.predefined_time_law(0.3, **arguments)


def test_predefined_time_gain_valid_and_traced():
    gain = pj.predefined_time_gain(T=1.0, eta=0.5, alpha=1.0, beta=1.0)
    assert float(gain) == math.pi / 0.5
    traced = jax.jit(lambda T: pj.predefined_time_gain(T=T, eta=0.5, alpha=1.0, beta=1.0))
    assert float(traced(2.0)) == math.pi


def test_predefined_time_settling_time_names_z0():
    law = dict(T=1.0, eta=0.5, alpha=1.0, beta=1.0)
    with pytest.raises(ValueError, match=r"z0 = 'a' is not allowed: z0 must be a real number"):
        pj.predefined_time_settling_time("a", **law)  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match=r"z0 = None is not allowed"):
        pj.predefined_time_settling_time(None, **law)  # pyright: ignore[reportArgumentType]
    assert float(pj.predefined_time_settling_time(math.inf, **law)) == 1.0
    z0 = np.array([0.0, 0.1, 10.0])
    np.testing.assert_array_equal(
        pj.predefined_time_settling_time(z0, **law),
        jax.jit(lambda z: pj.predefined_time_settling_time(z, **law))(z0),
    )


def _run_without_x64(code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh Python with JAX's default ``jax_enable_x64 = False`` (this test
    process has it on: conftest, and the setting is process-global)."""
    environment = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=environment | {"JAX_PLATFORMS": "cpu"},
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.slow  # a fresh Python process
def test_implicit_float32_warns_once_naming_jax_enable_x64():
    completed = _run_without_x64(
        """
        import warnings
        import ptsmc_jax as pj
        system = pj.paper_example("linear", "none")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for _ in range(2):
                pj.simulate(system, pj.PAPER_INITIAL_STATE, t1=0.002, dt=1e-3)
        found = [w for w in caught if "jax_enable_x64" in str(w.message)]
        assert len(found) == 1, [str(w.message) for w in caught]
        (warning,) = found
        assert warning.category is UserWarning
        assert warning.filename == "<string>", warning.filename  # the caller's line
        print(warning.message)
        """
    )
    assert completed.returncode == 0, completed.stderr
    message = completed.stdout
    assert message.startswith("jax_enable_x64 is off, so ptsmc_jax computes in float32")
    assert 'jax.config.update("jax_enable_x64", True)' in message
    assert "before building any module" in message


def test_no_float32_warning_with_x64():
    assert jax.config.read("jax_enable_x64")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_if_implicit_float32()


@pytest.mark.slow  # a fresh Python process each
@pytest.mark.parametrize(
    "build_with, run_with, stale, default",
    [(False, True, "float32", "float64"), (True, False, "float64", "float32")],
)
def test_modules_built_before_x64_changed_are_refused(build_with, run_with, stale, default):
    completed = _run_without_x64(
        f"""
        import warnings
        import jax
        import ptsmc_jax as pj
        warnings.simplefilter("ignore")
        jax.config.update("jax_enable_x64", {build_with})
        system = pj.paper_example("ptntsmc")
        jax.config.update("jax_enable_x64", {run_with})
        try:
            pj.simulate(system, pj.PAPER_INITIAL_STATE, t1=0.002, dt=1e-3)
        except ValueError as error:
            print(error)
        jax.config.update("jax_enable_x64", {run_with})
        rebuilt = pj.paper_example("ptntsmc")  # built after the change: runs
        response = pj.simulate(rebuilt, pj.PAPER_INITIAL_STATE, t1=0.002, dt=1e-3)
        assert response.states.dtype == "{default}"
        """
    )
    assert completed.returncode == 0, completed.stderr
    message = completed.stdout.strip()
    assert message.startswith("system holds "), message
    assert f"{stale} array(s) while the default float is {default}" in message
    assert "its modules were built before jax_enable_x64 changed" in message
    assert "Rebuild them" in message
