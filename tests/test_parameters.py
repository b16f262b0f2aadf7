"""Parameters are declared on the modules (`parameter`, `ParameterInfo`), not in name tables.

The built-in controllers declare exactly what the tables of earlier versions listed (written
out literally below), and a controller written here, outside the package, is read, set,
reparametrised and tuned through the same functions without any table to edit.
"""

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import Array, ArrayLike

import ptsmc_jax as pj
from ptsmc_jax import resolve_lower_bounds
from ptsmc_jax._core import check_nonnegative, check_positive, real_array
from ptsmc_jax._loop import (
    controller_name,
    parameter_constraint,
    resolve_parameters,
    to_constrained,
    to_unconstrained,
)

RATES = ("lambda1", "lambda2", "lambda3", "lambda4")

# What the name tables (CONTROLLER_PARAMETERS, ADAPTATION_PARAMETERS, DEFAULT_TUNED_PARAMETERS,
# PARAMETER_CONSTRAINTS, SWITCHING_GAINS, PREDEFINED_PARAMETERS, COUPLED_PARAMETERS) said.
EXPECTED = {
    "ptntsmc": dict(
        names=("T1", "T2", "eta1", "eta2", "alpha", "beta", "K", "h", *RATES),
        # The tables listed K first; the declarations list the defaults in the order of the
        # names (the same set, the same tuning: only the order of the entries of u differs).
        default=("eta1", "eta2", "K", *RATES),
        unit=("eta1", "eta2"),
        above_one=(),
        fixed=("T1", "T2"),
        switching_gain="K",
    ),
    "fixed_time": dict(
        names=("xi1", "xi2", "z1", "z2", "xi3", "xi4", "v1", "v2", "D2", "h", *RATES),
        default=("xi1", "xi2", "xi3", "xi4", "D2", *RATES),
        unit=("z1", "v1"),
        above_one=("z2", "v2"),
        fixed=(),
        switching_gain="D2",
    ),
    "linear": dict(
        names=("slope", "rate", "K", *RATES),
        default=("slope", "rate", "K", *RATES),
        unit=(),
        above_one=(),
        fixed=(),
        switching_gain="K",
    ),
    "finite_time": dict(
        names=("beta", "p", "q", "rate", "K", *RATES),
        default=("beta", "rate", "K", *RATES),
        unit=(),
        above_one=(),
        fixed=("p", "q"),
        switching_gain="K",
    ),
}

PREDEFINED = "T1 and T2 are the predefined times the user chooses (the bound T1 + T2 of (24))"
COUPLED = (
    "p and q of the terminal SMC must keep 1 < p/q < 2 together, which tuning each by its own "
    "reparametrisation cannot guarantee; keep them fixed (set them with with_parameters or "
    "--params)"
)


def test_paper_example_lists_its_parameters_as_before():
    assert pj.parameter_names(pj.paper_example()) == (
        "T1",
        "T2",
        "eta1",
        "eta2",
        "alpha",
        "beta",
        "K",
        "h",
        "lambda1",
        "lambda2",
        "lambda3",
        "lambda4",
    )


@pytest.mark.parametrize("name", list(EXPECTED))
def test_built_in_controllers_declare_what_the_tables_listed(name):
    expected = EXPECTED[name]
    system = pj.paper_example(name)
    assert controller_name(system) == name
    assert pj.parameter_names(system) == expected["names"]
    assert resolve_parameters(system, None) == expected["default"]
    assert pj.switching_gain_name(system) == expected["switching_gain"]
    declared = pj.declared_parameters(system)
    for parameter, declaration in declared.items():
        constraint = parameter_constraint(system, parameter)
        if parameter in expected["unit"]:
            assert constraint is pj.UNIT_INTERVAL, parameter
        elif parameter in expected["above_one"]:
            assert constraint is pj.ABOVE_ONE, parameter
        else:
            assert constraint is pj.POSITIVE, parameter
        assert (declaration.info.fixed is not None) == (parameter in expected["fixed"])
    # Without the ENN, no rates.
    without = pj.paper_example(name, "exact")
    assert pj.parameter_names(without) == tuple(n for n in expected["names"] if n not in RATES)


def test_declarations_name_the_leaves_they_are():
    declared = pj.declared_parameters(pj.paper_example())
    assert declared["T1"].path == "controller.surface.T1"
    assert declared["K"].path == "controller.reaching_law.K"
    assert declared["h"].path == "controller.saturation_bound"
    assert declared["lambda3"].path == "adaptation.rates['centres']"
    system = pj.paper_example()
    assert declared["lambda3"].accessor(system) is system.adaptation.rates["centres"]
    # The reaching law's alpha, beta are not parameters: alpha, beta are the surface's.
    assert declared["alpha"].path == "controller.surface.alpha"
    # The linear surface has no singular term to saturate, so no h.
    assert "h" not in pj.parameter_names(pj.paper_example("linear"))


def test_fixed_parameters_are_refused_with_their_reason():
    pt, ft = pj.paper_example("ptntsmc"), pj.paper_example("finite_time")
    with pytest.raises(ValueError) as error:
        resolve_parameters(pt, ("K", "T2", "T1"))
    assert str(error.value) == f"parameter(s) ['T1', 'T2'] cannot be tuned: {PREDEFINED}"
    for names, shown in ((("p",), "['p']"), (("K", "q"), "['q']"), (("q", "p"), "['p', 'q']")):
        with pytest.raises(ValueError) as error:
            resolve_parameters(ft, names)
        assert str(error.value) == f"parameter(s) {shown} cannot be tuned: {COUPLED}"
    with pytest.raises(ValueError, match=r"unknown parameter name\(s\) \['kappa'\] .*tunable: "):
        resolve_parameters(ft, ("kappa",))
    # ... and can still be set.
    assert float(pj.get_parameters(pj.with_parameters(ft, {"p": 5.5}))["p"]) == 5.5
    with pytest.raises(ValueError, match=r"p/q = 2\.333+\d* is not allowed"):
        pj.with_parameters(ft, {"p": 7.0})  # checked by the controller's __check_init__


class _GainSurface(pj.AbstractSurface):
    """``s = e' + gain e``, declaring its gain under the public name ``K``."""

    gain: Array = pj.parameter(converter=real_array("gain"), default=2.0, name="K")

    def __call__(self, e, edot):
        return jnp.asarray(edot) + self.gain * e

    def rate_terms(self, e, edot, h):
        edot = jnp.asarray(edot)
        return pj.SurfaceRate(singular=jnp.zeros_like(edot), regular=self.gain * edot)


def test_a_name_declared_twice_is_refused_with_both_paths():
    controller = pj.SlidingModeController(
        surface=_GainSurface(), reaching_law=pj.ConstantRateReachingLaw()
    )
    system = eqx.tree_at(lambda s: s.controller, pj.paper_example(), controller)
    pattern = (
        r"parameter name 'K' is declared twice, by controller\.surface\.gain and by "
        r"controller\.reaching_law\.K"
    )
    with pytest.raises(ValueError, match=pattern):
        pj.parameter_names(system)


def test_a_parameter_is_an_array_leaf():
    with pytest.raises(ValueError, match="static = True is not allowed"):
        pj.parameter(static=True)
    with pytest.raises(TypeError, match="constraint"):
        pj.parameter(constraint="positive")


# ------------------------------------------------------------ a controller written by a user


class PDSwitching(pj.AbstractController):
    """``s = e' + c e``, ``u = (xd'' - fhat - kp e - kd e' - k sign(s)) / g``.

    With ``e'' = (f - fhat) + psi - kp e - kd e' - k sign(s)``: a PD loop whose switching
    term ``k sign(s)`` rejects what is left of ``f - fhat + psi`` once ``k`` exceeds it.
    """

    kp: Array = pj.parameter(converter=real_array("kp"), default=25.0)
    kd: Array = pj.parameter(converter=real_array("kd"), default=10.0)
    c: Array = pj.parameter(converter=real_array("c"), default=5.0, tuned_by_default=False)
    k: Array = pj.parameter(converter=real_array("k"), default=30.0, switching_gain=True)
    switching: pj.AbstractSwitching = eqx.field(default_factory=pj.HardSign)

    def __check_init__(self):
        check_positive("kp", self.kp)
        check_positive("kd", self.kd)
        check_positive("c", self.c)
        check_nonnegative("k", self.k)

    @property
    def reaching_law(self) -> pj.AbstractReachingLaw:
        # AbstractController asks for a reaching law (its switching function and gain give
        # hidden_chattering_rate); k sign(s) is the constant-rate law with rate 0. (pyright
        # takes the AbstractVar for an __init__ argument all the same: "Argument missing".)
        return pj.ConstantRateReachingLaw(rate=0.0, K=self.k, switching=self.switching)

    def __call__(
        self,
        e: ArrayLike,
        edot: ArrayLike,
        reference_acceleration: ArrayLike,
        fhat: ArrayLike,
        input_gain: ArrayLike,
    ) -> pj.ControlOutput:
        e, edot = jnp.asarray(e), jnp.asarray(edot)
        s = edot + self.c * e
        acceleration = (
            jnp.asarray(reference_acceleration)
            - jnp.asarray(fhat)
            - self.kp * e
            - self.kd * edot
            - self.k * self.switching(s)
        )
        return pj.ControlOutput(control=acceleration / jnp.asarray(input_gain), sliding=s)


def _user_loop() -> pj.ClosedLoop:
    """The closed loop of `paper_example`, with `PDSwitching` as its controller."""
    plant = pj.SingleJointArm(friction=pj.StribeckFriction())
    return pj.ClosedLoop(
        plant=plant,
        controller=PDSwitching(),  # pyright: ignore[reportCallIssue] (see PDSwitching)
        approximator=pj.EmotionalNN.grid((-1.5, -3.0), (1.5, 3.0), 5),
        adaptation=pj.enn_adaptation(),
        reference=pj.SinusoidalReference(),
    )


@pytest.fixture(scope="module")
def user_loop() -> pj.ClosedLoop:
    return _user_loop()


def test_a_user_controller_has_named_parameters(user_loop):
    system = user_loop
    assert pj.parameter_names(system) == ("kp", "kd", "c", "k", *RATES)
    assert controller_name(system) == "PDSwitching"
    assert pj.switching_gain_name(system) == "k"
    assert resolve_parameters(system, None) == ("kp", "kd", "k", *RATES)
    ell = float(system.plant.disturbance_bound())
    assert resolve_lower_bounds(system, ("kp", "k"), None) == {"k": ell}
    assert {n: float(v) for n, v in pj.get_parameters(system).items()} == {
        "kp": 25.0,
        "kd": 10.0,
        "c": 5.0,
        "k": 30.0,
        "lambda1": 5000.0,
        "lambda2": 5000.0,
        "lambda3": 0.1,
        "lambda4": 0.1,
    }
    tuned = pj.with_parameters(system, {"kp": 40.0, "c": 2.0, "lambda2": 10.0})
    assert isinstance(tuned.controller, PDSwitching)
    assert float(tuned.controller.kp) == 40.0 and float(tuned.controller.c) == 2.0
    assert float(tuned.adaptation.rates["orbitofrontal_weights"]) == 10.0
    assert tuned.controller.kp.dtype == system.controller.kp.dtype
    # Its own __check_init__ checks the values; names it does not declare are refused.
    with pytest.raises(ValueError, match=r"^kp = -1\.0 is not allowed: kp must lie in \(0, inf\)"):
        pj.with_parameters(system, {"kp": -1.0})
    with pytest.raises(ValueError, match=r"^kd = 'x' is not allowed: kd must be a real"):
        pj.with_parameters(system, {"kd": "x"})  # pyright: ignore[reportArgumentType]
    with pytest.raises(ValueError, match=r"^lambda1 = -2\.0 is not allowed: lambda1 must lie in"):
        pj.with_parameters(system, {"lambda1": -2.0})
    with pytest.raises(ValueError, match=r"unknown parameter name\(s\) \['K'\] for controller "):
        pj.with_parameters(system, {"K": 1.0})


def test_a_user_controller_round_trips_through_its_constraints(user_loop):
    system = user_loop
    names = resolve_parameters(system, None)
    bounds = resolve_lower_bounds(system, names, None)
    values = {n: float(v) for n, v in pj.get_parameters(system).items()}
    u = to_unconstrained(system, names, values, bounds)
    assert u.shape == (len(names),)
    back = to_constrained(system, names, u, bounds)
    for name in names:
        assert float(back[name]) == pytest.approx(values[name], rel=1e-12), name
    # Any u gives valid gains (k above the disturbance bound), and the controller accepts them.
    for extreme in (-1e3, 1e3):
        gains = to_constrained(system, names, jnp.full((len(names),), extreme), bounds)
        assert all(float(v) > 0 for v in gains.values())
        assert float(gains["k"]) > bounds["k"]
        pj.with_parameters(system, {n: float(v) for n, v in gains.items()})

    # Inside jit the system's structure is static, its leaves and u traced.
    @eqx.filter_jit
    def control(system, u):
        tuned = pj.with_parameters(system, to_constrained(system, names, u, bounds))
        return tuned.controller(0.1, -0.2, 0.0, 1.0, 2.0).control

    expected = user_loop.controller(0.1, -0.2, 0.0, 1.0, 2.0).control
    assert float(control(system, u)) == pytest.approx(float(expected), rel=1e-12)


def test_a_user_controller_meets_what_abstract_controller_asks(user_loop):
    controller = user_loop.controller
    controller.check_scalar_gains()
    batch = eqx.tree_at(lambda c: c.kp, controller, jnp.array([1.0, 2.0]))
    with pytest.raises(ValueError, match=r"controller gain kp = \[1\. 2\.\] of shape \(2,\)"):
        batch.check_scalar_gains()
    assert float(controller.hidden_chattering_rate(0.1, 2.0, 1e-3)) == 0.0  # the hard sign
    smooth = pj.smooth_surrogate(user_loop, 0.05).controller
    assert isinstance(smooth, PDSwitching) and isinstance(smooth.switching, pj.SmoothSign)
    rate = smooth.hidden_chattering_rate(jnp.asarray(0.001), jnp.asarray(2.0), 1e-3)
    flips = smooth.switching.hard_flip_fraction(jnp.asarray(0.001))
    assert float(rate) == pytest.approx(float(2 * 30.0 * flips / (2.0 * 1e-3)), rel=1e-12)
    response = pj.simulate(user_loop, pj.PAPER_INITIAL_STATE, t1=0.05, dt=1e-3)
    assert np.all(np.isfinite(np.asarray(response.inputs)))


def test_tune_tunes_a_user_controller(user_loop):
    config = pj.TuneConfig(
        steps=3,
        batch_size=2,
        heldout_size=2,
        t1=0.05,
        dt=1e-3,
        evaluation_t1=0.05,
        evaluation_dt=1e-3,
    )
    result = pj.tune(user_loop, config=config)
    before = pj.get_parameters(user_loop)
    assert tuple(result.parameters) == ("kp", "kd", "k", *RATES)
    assert isinstance(result.system.controller, PDSwitching)
    changed = [n for n, v in result.parameters.items() if float(v) != float(before[n])]
    assert changed, result.parameters
    assert all(float(v) > 0 and math.isfinite(float(v)) for v in result.parameters.values())
    bound = float(user_loop.plant.disturbance_bound())
    assert result.stats["lower_bounds"] == {"k": bound}
    assert np.all(result.history["k"] > bound)
    assert float(result.system.controller.c) == 5.0  # not tuned by default
    assert np.all(np.isfinite(result.history["loss"]))
    assert result.history["loss"][-1] < result.history["loss"][0]


def test_declarations_read_only_the_structure():
    # A jitted function of a system with traced leaves finds the same declarations.
    system = pj.paper_example("fixed_time")
    names = resolve_parameters(system, None)

    @eqx.filter_jit
    def first(system, u):
        return to_constrained(system, names, u)["xi1"]

    u = to_unconstrained(system, names, pj.get_parameters(system))
    assert float(first(system, u)) == pytest.approx(4.0, rel=1e-12)
