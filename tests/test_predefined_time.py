"""The predefined-time law of Lemma 1 (docs/theory.md) against its closed form.

``z' = -phi(z)`` reaches 0 at exactly ``t*(z0) = (2T/pi) arctan(sqrt(beta/alpha)
(z0^2/2)^(eta/2))``, for every ``z0``. This is the sharpest test of the toolkit: the
law, the rollout engine and its settling-time metric must reproduce it step for step.
"""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import scalar_observation, tree_allclose
from scipy.integrate import quad

import ptsmc_jax as pj

DT = 1e-4
# The settling band. It must be far below every |z0| (so the band's own arrival time
# t*(TOLERANCE), a few percent of T, is a small known correction), and far above the scale
# where a fixed step stops resolving the flow: near 0, phi(z) ~ c |z|^(1-eta) with
# c = k alpha (1/2)^(1-eta/2), the local time scale |z|/phi = |z|^eta / c falls below dt and
# the discrete flow chatters around 0 with amplitude about (dt c / 2)^(1/eta). See
# test_band_is_resolved for the numbers.
TOLERANCE = 1e-6
# |z0| from 1e-3 to 1e3, both signs.
Z0 = np.concatenate([np.logspace(-3, 3, 7), -np.logspace(-3, 3, 7)])
# (T, eta, alpha, beta): the paper's eta = 0.2 with alpha = beta, and two sets with
# alpha != beta, where the print's slip in (7) would matter. (eta = 0.5 with alpha = 2 puts
# the chattering scale at 5e-7, too close to TOLERANCE for the test to mean anything.)
PARAMETER_SETS = [(1.0, 0.2, 1.0, 1.0), (0.5, 0.3, 2.0, 0.5), (2.0, 0.6, 0.3, 3.0)]
HORIZON = max(T for T, *_ in PARAMETER_SETS)


def _phi_numpy(z, T, eta, alpha, beta):
    """Lemma 1's law transcribed from docs/theory.md, independently of the package."""
    k = np.pi / (eta * T * np.sqrt(alpha * beta))
    magnitude = alpha * 0.5 ** (1 - eta / 2) * np.abs(z) ** (1 - eta) + beta * 0.5 ** (
        1 + eta / 2
    ) * np.abs(z) ** (1 + eta)
    return k * magnitude * np.sign(z)


def _settling_times(solver):
    """One compiled call: measured settling times, results and the states at ``HORIZON``
    for every z0 and parameter set."""

    def one(z0, T, eta, alpha, beta):
        law = dict(T=T, eta=eta, alpha=alpha, beta=beta)
        rollout = pj.integrate(
            lambda t, z, args: -pj.predefined_time_law(z, **law),
            lambda t, z: scalar_observation(z),
            z0,
            t0=0.0,
            t1=HORIZON,
            dt=DT,
            solver=solver,
            tolerance=TOLERANCE,
            save_every=None,
        )
        return rollout.metrics.settling_time, rollout.result, rollout.final_state

    over_z0 = jax.vmap(one, in_axes=(0, None, None, None, None))
    over_sets = jax.vmap(over_z0, in_axes=(None, 0, 0, 0, 0))
    parameters = jnp.asarray(PARAMETER_SETS).T
    return jax.jit(over_sets)(jnp.asarray(Z0), *parameters)


def _closed_form(z0, T, eta, alpha, beta):
    # The rollout's settling time is when |z| enters the band TOLERANCE, not when z reaches 0:
    # the flow from z0 passes |z| = TOLERANCE at t*(z0) - t*(TOLERANCE) (the flow is
    # autonomous, so the remaining time from the band to 0 is t*(TOLERANCE)).
    law = dict(T=T, eta=eta, alpha=alpha, beta=beta)
    return pj.predefined_time_settling_time(z0, **law) - pj.predefined_time_settling_time(
        TOLERANCE, **law
    )


@pytest.fixture(scope="module")
def heun_settling_times():
    return _settling_times(diffrax.Heun())


def test_band_is_resolved(heun_settling_times):
    # The premises of the settling-time tests, checked on the package's law and rollout:
    # near 0 the law is c |z|^(1-eta) (the scale of the TOLERANCE comment), the flow is
    # resolved at the band (local time scale |z|^eta / c above a few steps), and after
    # settling the discrete flow stays far inside the band (where it chatters around 0).
    _, result, final = heun_settling_times
    assert bool(jnp.all(result == pj.RolloutResult.successful))
    assert TOLERANCE <= 1e-3 * np.min(np.abs(Z0))
    for i, (T, eta, alpha, beta) in enumerate(PARAMETER_SETS):
        c = np.pi / (eta * T * np.sqrt(alpha * beta)) * alpha * 0.5 ** (1 - eta / 2)
        z = 1e-30
        law = float(pj.predefined_time_law(z, T=T, eta=eta, alpha=alpha, beta=beta))
        assert law / z ** (1 - eta) == pytest.approx(c, rel=1e-12)
        assert TOLERANCE**eta / c > 4 * DT, PARAMETER_SETS[i]
        assert float(jnp.max(jnp.abs(final[i]))) < TOLERANCE / 40, PARAMETER_SETS[i]


def test_rollout_settles_at_closed_form_time_within_two_steps(heun_settling_times):
    # Heun (second order). The default Euler is first order and lags behind by a known,
    # step-independent number of steps: see the next test.
    measured, result, _ = heun_settling_times
    assert bool(jnp.all(result == pj.RolloutResult.successful))
    for i, (T, eta, alpha, beta) in enumerate(PARAMETER_SETS):
        expected = _closed_form(jnp.asarray(Z0), T, eta, alpha, beta)
        error_in_steps = np.asarray((measured[i] - expected) / DT)
        assert np.all(np.abs(error_in_steps) <= 2.0), (PARAMETER_SETS[i], error_in_steps)
        assert np.all(np.asarray(measured[i]) < T)


def test_euler_settles_early_by_its_first_order_error():
    # Found while writing the test above: explicit Euler settles early by 2 to 10 steps for
    # |z0| = 1e-3 .. 1e3, whatever dt. Euler's local error on z' = -phi(z) is
    # -(dt^2/2) phi phi'; divided by the speed phi this is a time lead of (dt^2/2) phi'(z)
    # per step, which sums to (dt/2) int phi'(z(t)) dt = (dt/2) int phi'(z)/phi(z) dz
    # = (dt/2) ln(phi(z0)/phi(TOLERANCE)): a lead of (1/2) ln(phi(z0)/phi(tol)) steps,
    # independent of dt. It is the expected first-order error, not a defect; the two-step
    # test therefore uses Heun, and this test pins the Euler lead to its prediction.
    T, eta, alpha, beta = PARAMETER_SETS[0]
    measured, result, _ = _settling_times(diffrax.Euler())
    assert bool(jnp.all(result == pj.RolloutResult.successful))
    measured = np.asarray(measured[0])
    lead_in_steps = 0.5 * np.log(
        _phi_numpy(np.abs(Z0), T, eta, alpha, beta) / _phi_numpy(TOLERANCE, T, eta, alpha, beta)
    )
    predicted = np.asarray(_closed_form(jnp.asarray(Z0), T, eta, alpha, beta)) - lead_in_steps * DT
    assert np.all(lead_in_steps > 2.0)  # Euler would fail the two-step test for every z0
    assert np.all(np.abs(measured - predicted) <= 2.0 * DT), (measured - predicted) / DT


@pytest.mark.parametrize("T, eta, alpha, beta", PARAMETER_SETS)
def test_law_matches_spec_formula(T, eta, alpha, beta):
    z = np.concatenate([-np.logspace(-8, 4, 25), [0.0], np.logspace(-8, 4, 25)])
    law = pj.predefined_time_law(jnp.asarray(z), T=T, eta=eta, alpha=alpha, beta=beta)
    assert tree_allclose(law, jnp.asarray(_phi_numpy(z, T, eta, alpha, beta)), rtol=1e-12, atol=0)


@pytest.mark.parametrize("T, eta, alpha, beta", PARAMETER_SETS)
def test_closed_form_matches_quadrature(T, eta, alpha, beta):
    # t*(z0) = int_0^|z0| dz / phi(z): an independent check of the arctan formula.
    for z0 in (1e-3, 0.3, 7.0, 500.0):
        integral, _ = quad(
            lambda z: 1.0 / _phi_numpy(z, T, eta, alpha, beta), 0.0, z0, epsabs=0, epsrel=1e-12
        )
        for signed in (z0, -z0):
            closed = pj.predefined_time_settling_time(signed, T=T, eta=eta, alpha=alpha, beta=beta)
            assert float(closed) == pytest.approx(integral, rel=1e-9)


@pytest.mark.parametrize("T, eta, alpha, beta", PARAMETER_SETS)
def test_closed_form_below_and_approaching_T(T, eta, alpha, beta):
    law = dict(T=T, eta=eta, alpha=alpha, beta=beta)
    z0 = jnp.logspace(-6, 6, 49)
    times = pj.predefined_time_settling_time(z0, **law)
    assert bool(jnp.all(times < T))
    assert bool(jnp.all(jnp.diff(times) > 0))  # increasing in |z0|
    assert tree_allclose(pj.predefined_time_settling_time(-z0, **law), times, rtol=0, atol=0)
    # The least upper bound is T: with x = sqrt(beta/alpha) (z0^2/2)^(eta/2), T - t* is
    # (2T/pi)(pi/2 - arctan x) ~ 2T/(pi x), which vanishes as z0 grows.
    for z0_huge in (1e20, 1e60):
        x = np.sqrt(beta / alpha) * (z0_huge**2 / 2) ** (eta / 2)
        deficit = T - float(pj.predefined_time_settling_time(z0_huge, **law))
        assert 0 <= deficit <= 2 * T / (np.pi * x) * (1 + 1e-6) + 1e-15 * T
    assert float(pj.predefined_time_settling_time(1e60, **law)) > T * (1 - 1e-6)
    assert float(pj.predefined_time_settling_time(0.0, **law)) == 0.0


def test_law_broadcasts_over_parameters():
    z = jnp.linspace(-2.0, 2.0, 5)
    T = jnp.array([[0.5], [1.0], [2.0]])
    out = pj.predefined_time_law(z, T=T, eta=0.3, alpha=1.5, beta=0.5)
    assert out.shape == (3, 5)
    for i in range(3):
        single = pj.predefined_time_law(z, T=float(T[i, 0]), eta=0.3, alpha=1.5, beta=0.5)
        assert tree_allclose(out[i], single, rtol=1e-15, atol=0)
    times = pj.predefined_time_settling_time(z, T=T, eta=0.3, alpha=1.5, beta=0.5)
    assert times.shape == (3, 5)
    for i in range(3):
        # t* = (2T/pi) arctan(sqrt(beta/alpha) (z^2/2)^(eta/2)), row by row in NumPy.
        T_i, z_np = float(T[i, 0]), np.asarray(z)
        expected = 2 * T_i / np.pi * np.arctan(np.sqrt(0.5 / 1.5) * (z_np**2 / 2) ** 0.15)
        assert tree_allclose(times[i], jnp.asarray(expected), rtol=1e-14, atol=0)


def _settling_time_by_logs(z0: float, T: float, eta: float, alpha: float, beta: float) -> float:
    """``t*(z0)`` in Python floats through logs: ``(z0^2/2)^(eta/2) = exp(eta log|z0| -
    (eta/2) log 2)``, so no power of ``z0`` is ever formed (exact for any finite ``z0 != 0``)."""
    w0 = math.exp(eta * math.log(abs(z0)) - eta / 2 * math.log(2.0))
    return 2 * T / math.pi * math.atan(math.sqrt(beta / alpha) * w0)


Z0_BY_DTYPE = {
    # float64: z0^2 underflows below 1e-154 (t* was 0; it is about 3e-33 s at 1e-160).
    np.float64: [1e-300, 1e-200, 1e-160, 1e-100, 1.0, 1e10, 1e50, 1e100, 1e300],
    # float32: z0^2 underflows below 1e-19 and overflows above 1e19 (t* was exactly T).
    np.float32: [1e-37, 1e-30, 1e-20, 1e-10, 1.0, 1e10, 1e20, 1e30],
}


@pytest.mark.parametrize(
    "dtype, float32_parameters", [(np.float64, False), (np.float32, False), (np.float32, True)]
)
def test_closed_form_has_no_underflow_or_overflow(dtype, float32_parameters):
    T, eta, alpha, beta = 0.5, 0.2, 1.0, 1.0
    rtol = 1e-13 if dtype is np.float64 else 5e-6
    law: dict = dict(T=T, eta=eta, alpha=alpha, beta=beta)
    if float32_parameters:
        law = {key: np.asarray(value, dtype=np.float32) for key, value in law.items()}
    z0 = np.asarray(Z0_BY_DTYPE[dtype], dtype=dtype)
    times = pj.predefined_time_settling_time(z0, **law)
    assert times.dtype == dtype
    measured = np.asarray(times, dtype=float)
    expected = np.array([_settling_time_by_logs(float(z), T, eta, alpha, beta) for z in z0])
    assert np.all(measured > 0)
    assert np.all(measured <= T)
    np.testing.assert_allclose(measured, expected, rtol=rtol, atol=0)
    np.testing.assert_array_equal(pj.predefined_time_settling_time(-z0, **law), times)
    # Near T what matters is the deficit T - t* ~ 2T/(pi x): where it spans 100 ulps of T it
    # must be resolved (not rounded to 0, which the overflow of z0^2 gave).
    resolved = T - expected > 100 * np.finfo(dtype).eps * T
    assert np.sum(resolved & (z0 >= 1e10)) >= 2
    np.testing.assert_allclose(
        T - measured[resolved],
        T - expected[resolved],
        rtol=1e-3 if dtype is np.float32 else 1e-12,
        atol=4 * float(np.finfo(dtype).eps) * T,
    )
    if dtype is np.float32:
        at_1e20 = pj.predefined_time_settling_time(np.float32(1e20), **law)
        assert float(at_1e20) < T
        assert T - float(at_1e20) == pytest.approx(
            T - _settling_time_by_logs(1e20, T, eta, alpha, beta), rel=0.02
        )


def test_closed_form_at_the_print_values_is_tiny_not_zero():
    # At |z0| = 1e-160, T = 0.5, eta = 0.2: t* = (2T/pi) 2^(-0.1) 1e-32 = 2.97e-33 s.
    time = float(pj.predefined_time_settling_time(1e-160, T=0.5, eta=0.2, alpha=1.0, beta=1.0))
    assert time == pytest.approx(1 / math.pi * 2**-0.1 * 1e-32, rel=1e-12, abs=0)
