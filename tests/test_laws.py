"""The family of predefined-time laws (docs/families.md) against things nobody here wrote:
adaptive quadrature of ``1/Phi`` (scipy), rollouts of ``z' = -Phi(z)``, the peer scripts of
esjimenezro/predefined-time-stability (``peer_predefined_time.py``) and the Gamma-function
bound of Polyakov's fixed-time function.
"""

import itertools
import json
import math
import re

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import peer_predefined_time as peer
import pytest
from helpers import scalar_observation
from scipy.integrate import quad

import ptsmc_jax as pj
from ptsmc_jax import cli
from ptsmc_jax._core._names import LAW_NAMES
from ptsmc_jax._physics._laws import LAWS as LAWS_BY_NAME, parse_law

# Two parameter sets per law: the defaults and one away from them.
LAWS = [
    pj.ArctanLaw(predefined_time=1.0),
    pj.ArctanLaw(predefined_time=0.7, eta=0.35, alpha=2.0, beta=0.5),
    pj.ExponentialLaw(predefined_time=1.0),
    pj.ExponentialLaw(predefined_time=2.0, q=0.3),
    pj.RationalLaw(predefined_time=1.0),
    pj.RationalLaw(predefined_time=0.5, q=0.7, a=3.0),
    pj.GammaLaw(predefined_time=1.0),
    pj.GammaLaw(predefined_time=1.5, q=0.6, a=0.3),
    pj.AldanaLopezLaw(predefined_time=1.0),
    pj.AldanaLopezLaw(predefined_time=0.8, alpha=2.0, beta=0.5, p=0.4, q=1.8, k=1.2),
    pj.FixedTimeLaw(),
    pj.FixedTimeLaw(alpha=3.0, beta=0.2, p=0.3, q=2.5),
]
IDS = [f"{type(law).__name__}-{i % 2}" for i, law in enumerate(LAWS)]
# Twelve decades of |z0|.
Z0_DECADES = np.logspace(-6, 6, 13)


def _phi_numpy(law, r: float) -> float:
    """``Phi(r)`` transcribed from the formulas of docs/families.md in NumPy, independently
    of the package's code (and fast enough for scipy's scalar callbacks)."""
    v = {name: float(getattr(law, name)) for name in law.parameters()}
    if isinstance(law, pj.FixedTimeLaw):
        return v["alpha"] * r ** v["p"] + v["beta"] * r ** v["q"]
    Tc = v["predefined_time"]
    if isinstance(law, pj.ArctanLaw):
        eta, alpha, beta = v["eta"], v["alpha"], v["beta"]
        k = np.pi / (eta * Tc * np.sqrt(alpha * beta))
        return k * (
            alpha * 0.5 ** (1 - eta / 2) * r ** (1 - eta)
            + beta * 0.5 ** (1 + eta / 2) * r ** (1 + eta)
        )
    if isinstance(law, pj.ExponentialLaw):
        q = v["q"]
        return np.exp(r**q) * r ** (1 - q) / (q * Tc)
    if isinstance(law, pj.RationalLaw):
        q, a = v["q"], v["a"]
        return (r**q + a) ** 2 * r ** (1 - q) / (a * q * Tc)
    if isinstance(law, pj.GammaLaw):
        q, a = v["q"], v["a"]
        return math.gamma(a) * np.exp(r**q) * r ** (1 - a * q) / (q * Tc)
    alpha, beta, p, q, k = (v[name] for name in ("alpha", "beta", "p", "q", "k"))
    m_p, m_q = (1 - k * p) / (q - p), (k * q - 1) / (q - p)
    gamma = math.gamma(m_p) * math.gamma(m_q) / (alpha**k * math.gamma(k) * (q - p))
    gamma *= (alpha / beta) ** m_p
    return gamma / Tc * (alpha * r**p + beta * r**q) ** k


def _quadrature(law, z0: float) -> float:
    """``integral_0^z0 dr / Phi(r)``, one adaptive quadrature per decade (the integrand is
    ``r^(-(1-p))``-singular at 0, which QUADPACK's extrapolation handles)."""
    inverse = lambda r: 1.0 / _phi_numpy(law, r)
    edges = [0.0, *[10.0**k for k in range(-12, 7) if 10.0**k < z0], z0]
    with np.errstate(over="ignore"):  # exp(r^q) = inf far out: 1/Phi = 0 there, correctly
        return sum(
            quad(inverse, a, b, limit=200, epsabs=0.0, epsrel=1e-12)[0]
            for a, b in itertools.pairwise(edges)
        )


def test_the_numpy_transcription_is_the_law():
    r = np.logspace(-6, 1, 8)
    for law in LAWS:
        numpy = [_phi_numpy(law, float(x)) for x in r]
        np.testing.assert_allclose(np.asarray(law(jnp.asarray(r))), numpy, rtol=1e-12)


@pytest.mark.parametrize("law", LAWS, ids=IDS)
def test_settling_time_is_the_integral_of_one_over_phi_over_twelve_decades(law):
    closed = np.asarray(law.settling_time(jnp.asarray(Z0_DECADES)))
    numeric = np.array([_quadrature(law, float(z0)) for z0 in Z0_DECADES])
    np.testing.assert_allclose(closed, numeric, rtol=1e-9, atol=0)


@pytest.mark.parametrize("law", LAWS, ids=IDS)
def test_settling_time_is_below_and_tends_to_the_predefined_time(law):
    T = float(law.predefined_time)
    z0 = np.logspace(-300, 300, 61)
    times = np.asarray(law.settling_time(jnp.asarray(z0)))
    assert np.all(np.isfinite(times))
    assert np.all(times > 0)
    assert np.all(times <= T)
    assert np.all(np.diff(times) >= 0)
    # Strictly below Tc where the deficit is representable (up to |z0| = 1 for every law here).
    assert np.all(np.asarray(law.settling_time(jnp.asarray(Z0_DECADES[:7]))) < T)
    assert float(law.settling_time(1e300)) > T * (1 - 1e-6)
    assert float(law.settling_time(math.inf)) == pytest.approx(T, rel=1e-15)
    assert float(law.settling_time(0.0)) == 0.0
    np.testing.assert_array_equal(np.asarray(law.settling_time(jnp.asarray(-z0))), times)


@pytest.mark.parametrize("law", LAWS, ids=IDS)
def test_float32_settling_time_has_no_underflow_or_overflow(law):
    law32 = jax.tree.map(lambda leaf: leaf.astype(np.float32), law)
    z0 = np.array([1e-30, 1e-20, 1e-6, 1.0, 1e6, 1e20, 3e38], dtype=np.float32)
    times = law32.settling_time(jnp.asarray(z0))
    assert times.dtype == np.float32
    expected = np.asarray(law.settling_time(jnp.asarray(z0, dtype=np.float64)))
    assert np.all(np.asarray(times) > 0)
    np.testing.assert_allclose(np.asarray(times, dtype=float), expected, rtol=2e-5, atol=0)


def test_the_fixed_time_bound_is_pi_where_the_classical_one_is_4():
    law = pj.FixedTimeLaw(alpha=1.0, beta=1.0, p=0.5, q=1.5)
    assert float(law.predefined_time) == pytest.approx(math.pi, rel=1e-14)
    assert float(law.classical_bound) == 4.0
    assert float(law.classical_bound / law.predefined_time) == pytest.approx(4 / math.pi)
    # The least upper bound is attained in the limit (and the classical one never is).
    assert float(law.settling_time(1e200)) == pytest.approx(math.pi, rel=1e-12)


def test_aldana_lopez_with_k_1_and_unit_scale_is_polyakov():
    fixed = pj.FixedTimeLaw(alpha=2.0, beta=0.5, p=0.4, q=1.8)
    bound = float(fixed.predefined_time)
    scaled = pj.AldanaLopezLaw(predefined_time=bound, alpha=2.0, beta=0.5, p=0.4, q=1.8, k=1.0)
    z = jnp.asarray(np.logspace(-4, 4, 9))
    np.testing.assert_allclose(scaled(z), fixed(z), rtol=1e-13)
    np.testing.assert_allclose(scaled.settling_time(z), fixed.settling_time(z), rtol=1e-13)


PEER = [
    (pj.ExponentialLaw(predefined_time=1.3, q=0.3), lambda x: peer.predefined1(x, 0.3, 1.3)),
    # The peer's arctan is the normalisation alpha = 2^(-eta) beta of Lemma 1.
    (
        pj.ArctanLaw(predefined_time=1.3, eta=0.3, alpha=2.0**-0.3, beta=1.0),
        lambda x: peer.predefined2(x, 0.3, 1.3),
    ),
    (
        pj.RationalLaw(predefined_time=1.3, q=0.3, a=2.0),
        lambda x: peer.predefined3(x, 0.3, 2.0, 1.3),
    ),
    (pj.GammaLaw(predefined_time=1.3, q=0.3, a=0.7), lambda x: peer.predefined4(x, 0.3, 0.7, 1.3)),
    (
        pj.AldanaLopezLaw(predefined_time=1.0, alpha=1.0, beta=1.0, p=0.9, q=1.1, k=1.0),
        lambda x: -peer.predefined(x[None, :], 1.0, 1.0, 0.9, 1.1, 1.0)[0],
    ),
    (
        pj.AldanaLopezLaw(predefined_time=1.0, alpha=2.0, beta=0.5, p=0.4, q=1.8, k=1.2),
        lambda x: -peer.predefined(x[None, :], 2.0, 0.5, 0.4, 1.8, 1.2)[0],
    ),
]


@pytest.mark.parametrize("law, peer_field", PEER, ids=[type(law).__name__ for law, _ in PEER])
def test_law_values_equal_the_peer_scripts_to_rounding(law, peer_field):
    x = np.concatenate([-np.logspace(-6, 1.2, 30), np.logspace(-6, 1.2, 30)])
    np.testing.assert_allclose(np.asarray(law(jnp.asarray(x))), -peer_field(x), rtol=1e-12)


def _part(law, name, value, part, z):
    """One part of ``law`` at ``z`` as a function of its parameter ``name``."""
    law = eqx.tree_at(lambda module: getattr(module, name), law, jnp.asarray(value))
    if part == "value":
        return law(z)
    if part == "settling_time":
        return law.settling_time(z)
    return getattr(law.slope(z), part)


@pytest.mark.parametrize("law", LAWS, ids=IDS)
def test_value_slope_and_gradients_are_finite_at_zero(law):
    names = list(law.parameters())
    for z in (0.0, 1e-300):
        value = law(z)
        slope = law.slope(z)
        assert np.isfinite(float(value))
        assert all(np.isfinite(float(part)) for part in slope)
        assert np.isfinite(float(jax.grad(lambda z: law(z))(z)))
        for name in names:
            if name == "predefined_time" and isinstance(law, pj.FixedTimeLaw):
                continue
            value0 = getattr(law, name)
            parts = ["value", "regular", "singular_coefficient", "settling_time"]
            if name in ("p", "q", "k") and isinstance(law, pj.AldanaLopezLaw | pj.FixedTimeLaw):
                parts.remove("settling_time")  # JAX's betainc has no gradient in a and b
            for part in parts:
                gradient = jax.grad(
                    lambda v, name=name, part=part, z=z: _part(law, name, v, part, z)
                )
                assert np.isfinite(float(gradient(value0))), (name, part, z)


@pytest.mark.parametrize("law", LAWS, ids=IDS)
def test_slope_is_the_derivative_of_the_law(law):
    z = jnp.asarray(np.logspace(-4, 1, 11))
    slope = law.slope(z)
    split = slope.singular_coefficient * z ** (-slope.singular_exponent) + slope.regular
    derivative = jax.vmap(jax.grad(lambda z: law(z)))(z)
    np.testing.assert_allclose(split, derivative, rtol=1e-12)


@pytest.mark.parametrize(
    "build, name, value, allowed",
    [
        (lambda: pj.ExponentialLaw(q=1.0), "q", "1.0", r"\(0, 1\)"),
        (lambda: pj.ExponentialLaw(predefined_time=0.0), "predefined_time", "0.0", r"\(0, inf\)"),
        (lambda: pj.RationalLaw(a=-1.0), "a", "-1.0", r"\(0, inf\)"),
        (lambda: pj.RationalLaw(q=0.0), "q", "0.0", r"\(0, 1\)"),
        (lambda: pj.GammaLaw(a=1.5), "a", "1.5", r"\(0, 1\)"),
        (lambda: pj.ArctanLaw(eta=1.2), "eta", "1.2", r"\(0, 1\)"),
        (lambda: pj.AldanaLopezLaw(q=0.9), "k q", "0.9", r"\(1, inf\)"),
        (lambda: pj.AldanaLopezLaw(p=0.5, k=2.5), "k p", "1.25", r"\(0, 1\)"),
        (lambda: pj.FixedTimeLaw(p=1.0), "p", "1.0", r"\(0, 1\)"),
        (lambda: pj.FixedTimeLaw(q=1.0), "q", "1.0", r"\(1, inf\)"),
    ],
)
def test_bad_law_parameters_raise_naming_them(build, name, value, allowed):
    with pytest.raises(ValueError, match=rf"{name} = {value} is not allowed: .* {allowed}"):
        build()


# --- rollouts of the pure law -------------------------------------------------------------

DT = 1e-4
TOLERANCE = 1e-6
ROLLOUT_Z0 = np.concatenate([np.logspace(-3, 1, 5), -np.logspace(-3, 1, 5)])
# The defaults of each law (the first of each pair). Near 0, Phi ~ c |z|^(1-p), and a fixed
# step resolves the flow down to the band only if the local time scale |z|^p / c at the band
# is several steps; the second RationalLaw (c = 8.6, p = 0.7) has 7e-6 s there, below DT, and
# its discrete flow chatters around 0 with amplitude (DT c/2)^(1/p) = 1.5e-5, above the band.
ROLLOUT_LAWS = [law for law in LAWS[0:10:2]]


def _rollout_settling_times(dt: float):
    """Heun rollouts of ``z' = -Phi(z)`` from every ``z0`` with step ``dt``, one compiled call
    per law: the located settling times (`Metrics.settling_time`, within the step) and the
    result codes."""
    measured = []
    for law in ROLLOUT_LAWS:

        def one(z0, law=law):
            rollout = pj.integrate(
                lambda t, z, args: -law(z),
                lambda t, z: scalar_observation(z),
                z0,
                t0=0.0,
                t1=float(law.predefined_time) * 1.05,
                dt=dt,
                solver=diffrax.Heun(),
                tolerance=TOLERANCE,
                save_every=None,
            )
            return rollout.metrics.settling_time, rollout.result

        measured.append(jax.jit(jax.vmap(one))(jnp.asarray(ROLLOUT_Z0)))
    return measured


@pytest.fixture(scope="module")
def rollout_settling_times():
    return _rollout_settling_times(DT)


@pytest.fixture(scope="module")
def rollout_settling_times_half_step():
    return _rollout_settling_times(DT / 2)


def _arrival_errors(law, measured):
    # The rollout's settling time is when |z| enters the band TOLERANCE: T(z0) - T(TOLERANCE)
    # (the flow is autonomous).
    expected = law.settling_time(jnp.asarray(ROLLOUT_Z0)) - law.settling_time(TOLERANCE)
    return np.asarray(measured - expected)


def test_rollouts_settle_at_the_closed_form_time_within_a_tenth_of_a_step(
    rollout_settling_times,
):
    # The settling time is located within its step (on the step's linear interpolant), so
    # what is left is Heun's own error in the arrival time, second order: measured at most
    # 0.063 steps (Aldana-Lopez) at DT = 1e-4; without the location it was up to a step.
    for law, (measured, result) in zip(ROLLOUT_LAWS, rollout_settling_times, strict=True):
        assert bool(jnp.all(result == pj.RolloutResult.successful)), law
        error_in_steps = _arrival_errors(law, measured) / DT
        assert np.all(np.abs(error_in_steps) <= 0.1), (law, error_in_steps)
        assert np.all(np.asarray(measured) < float(law.predefined_time))


def test_the_located_arrival_time_converges_at_the_integrators_order(
    rollout_settling_times, rollout_settling_times_half_step
):
    # Heun is second order: halving the step divides the arrival-time error by about 4
    # (measured 3.85 to 4.65 over the laws); a first-order error (the band detected at a
    # sample, not located) would divide it by 2 at most.
    pairs = zip(ROLLOUT_LAWS, rollout_settling_times, rollout_settling_times_half_step, strict=True)
    for law, (coarse, _), (fine, result) in pairs:
        assert bool(jnp.all(result == pj.RolloutResult.successful)), law
        ratio = np.max(np.abs(_arrival_errors(law, coarse))) / np.max(
            np.abs(_arrival_errors(law, fine))
        )
        assert ratio >= 3.0, (law, ratio)


# --- in the controller ------------------------------------------------------------------


def test_an_arctan_law_in_the_controller_gives_the_paper_controller_bit_for_bit():
    paper = pj.ptntsmc()
    plugged = pj.ptntsmc(surface_law=pj.ArctanLaw(), reaching_law=pj.ArctanLaw())
    rng = np.random.default_rng(0)
    magnitude = lambda: rng.normal(size=2000) * 10.0 ** rng.uniform(-9, 2, 2000)
    e, edot, acceleration, fhat = (jnp.asarray(magnitude()) for _ in range(4))
    expected = paper(e, edot, acceleration, fhat, 22.2)
    got = plugged(e, edot, acceleration, fhat, 22.2)
    np.testing.assert_array_equal(got.control, expected.control)
    np.testing.assert_array_equal(got.sliding, expected.sliding)
    assert plugged.predefined_bound == paper.predefined_bound == 1.0
    law = paper.reaching_law
    np.testing.assert_array_equal(law(e), law.continuous(e) + law.switching_gain * jnp.sign(e))


def test_law_parameters_are_named_by_their_place_and_tunable(tmp_path):
    controller = pj.ptntsmc(
        surface_law=pj.ExponentialLaw(predefined_time=0.4, q=0.6),
        reaching_law=pj.RationalLaw(predefined_time=0.3),
    )
    system = eqx.tree_at(lambda s: s.controller, pj.paper_example("ptntsmc", "exact"), controller)
    declared = pj.declared_parameters(system)
    assert list(declared) == ["T1", "T2", "q1", "q2", "a2", "K", "h"]
    assert declared["q1"].path == "controller.surface.law.q"
    pj.save_parameters(tmp_path / "params.json", system)
    assert json.loads((tmp_path / "params.json").read_text())["controller"] == "ptntsmc"
    assert controller.predefined_bound == pytest.approx(0.7)
    tuned_by_default = [
        n for n, d in declared.items() if d.info.tuned_by_default and not d.info.fixed
    ]
    assert tuned_by_default == ["q1", "q2", "K"]
    assert "predefined times" in str(declared["T1"].info.fixed)
    tuned = pj.with_parameters(system, {"q1": 0.3, "a2": 2.0})
    assert float(pj.get_parameters(tuned)["q1"]) == 0.3
    assert float(pj.get_parameters(system)["q1"]) == 0.6  # (a copy: the original is unchanged)
    with pytest.raises(ValueError, match=r"q = 1.5 is not allowed: q must lie in \(0, 1\)"):
        pj.with_parameters(system, {"q1": 1.5})


def test_every_law_drives_the_exact_model_loop_within_its_bound():
    laws = [pj.ExponentialLaw(), pj.RationalLaw(), pj.GammaLaw(), pj.AldanaLopezLaw()]
    base = pj.paper_example("ptntsmc", "exact", friction=False)
    for law in laws:
        controller = pj.ptntsmc(surface_law=law, reaching_law=law)
        system = eqx.tree_at(lambda s: s.controller, base, controller)
        response = pj.simulate(system, (1.0, 0.0), t1=1.5, dt=1e-4, save_every=None, tolerance=1e-3)
        assert bool(response.successful), law
        bound = controller.predefined_bound
        assert bound is not None
        assert float(response.metrics.settling_time) < bound, law


def test_a_law_with_a_parameter_it_replaces_is_refused():
    with pytest.raises(ValueError, match=r"T1 = 0\.3 is not allowed with surface_law"):
        pj.ptntsmc(T1=0.3, surface_law=pj.ExponentialLaw())
    with pytest.raises(ValueError, match=r"eta2 = 0\.5 is not allowed with reaching_law"):
        pj.ptntsmc(eta2=0.5, reaching_law=pj.ExponentialLaw())
    with pytest.raises(TypeError, match="surface_law"):
        pj.ptntsmc(surface_law=0.5)  # pyright: ignore[reportArgumentType]


# --- the command line -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--surface-law", "expo"], r"--surface-law = 'expo' is not allowed: the law 'expo'"),
        (
            ["--reaching-law", "rational:b=2"],
            r"--reaching-law = 'rational:b=2' is not allowed: b is not a parameter",
        ),
        (
            ["--surface-law", "gamma:a=1.5"],
            r"--surface-law = 'gamma:a=1.5' is not allowed: a = 1.5 is not allowed",
        ),
        (["--surface-law", "gamma:a=x"], r"a = 'x' is not allowed .* must be a number"),
        (
            ["--controller", "linear", "--reaching-law", "arctan"],
            r"--reaching-law is not allowed with --controller linear",
        ),
    ],
)
def test_bad_law_options_are_a_message_naming_them(argv, message, tmp_path, capsys):
    assert cli.main(["sweep", "--n", "2", "--out", str(tmp_path / "out"), *argv]) == 2
    assert re.search(message, capsys.readouterr().err)


def test_the_command_line_offers_every_law():
    assert tuple(LAWS_BY_NAME) == LAW_NAMES
    assert isinstance(parse_law("aldana_lopez:k=1.2,q=1.8,p=0.4"), pj.AldanaLopezLaw)


# --- prescribed-time control ----------------------------------------------------------------


def test_the_prescribed_gain_gives_the_closed_form_until_it_is_frozen():
    T, c, hold, z0 = 1.0, 2.5, 0.05, 3.0
    gain, rate = pj.prescribed_gain(jnp.asarray([0.0, 0.5, 0.95, 0.99]), T, c, hold)
    np.testing.assert_allclose(gain, [2.5, 5.0, 50.0, 50.0], rtol=1e-12)
    np.testing.assert_allclose(rate, [2.5, 10.0, 0.0, 0.0], rtol=1e-12)
    # z' = -mu(t) z: z(t) = z0 (1 - t/T)^c up to the freeze, then exp(-(c/hold)(t - t_s)).
    rollout = pj.integrate(
        lambda t, z, args: -pj.prescribed_gain(t, T, c, hold)[0] * z,
        lambda t, z: scalar_observation(z),
        jnp.asarray(z0),
        t0=0.0,
        t1=1.0,
        dt=1e-4,
        solver=diffrax.Heun(),
        save_every=1,
    )
    time = np.asarray(rollout.ts)
    z = np.asarray(rollout.observations.tracking_error)
    before = time <= T - hold
    np.testing.assert_allclose(z[before], z0 * (1 - time[before] / T) ** c, rtol=1e-5)
    after = z0 * (hold / T) ** c * np.exp(-(c / hold) * (time[~before] - (T - hold)))
    np.testing.assert_allclose(z[~before], after, rtol=1e-3)


def test_prescribed_time_control_settles_before_t1_plus_t2_from_far_and_near():
    system = pj.paper_example("prescribed_time", "exact", friction=False)
    bound = system.controller.predefined_bound
    assert bound is not None
    assert bound == 1.0
    for x0 in [(1e-3, 0.0), (1.0, 0.0), (0.0, 5.0), (30.0, 0.0)]:
        response = pj.simulate(system, x0, t1=1.2, dt=1e-4, save_every=None, tolerance=1e-4)
        assert bool(response.successful), x0
        assert float(response.metrics.settling_time) < bound, x0
        if x0[0] == 30.0:  # far out, |e| enters the band 1e-4 only near the prescribed time
            assert float(response.metrics.settling_time) > 0.9
