"""The single-joint arm (47)-(49) and the plant interface (5).

The open-loop arm integrated by the toolkit's `integrate` is compared with scipy's
``solve_ivp`` (an integrator nobody here wrote).
"""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tree_allclose
from scipy.integrate import solve_ivp

import ptsmc_jax as pj

T_END = 2.0
X0 = np.array([0.5, -1.0])
# u(t) = a + b sin(w t): (a, b, w). The sinusoid drives x2 through 0 several times, where the
# smooth Stribeck friction changes by 2/I over |x2| ~ smoothing (the stiffest part).
INPUTS = {"constant": (3.0, 0.0, 0.0), "sinusoidal": (0.0, 4.0, 5.0)}


def _input(t, a, b, w):
    return a + b * jnp.sin(w * t)


def _arm_numpy(t, x, u, friction):
    """(47)-(49) in numpy, (48) with its sign outside the exponential (docs/departures.md),
    and the smooth friction variant."""
    m, length, d, g0 = 1.5, 0.3, 2.0, 10.0
    inertia = m * length**2 / 3
    if isinstance(friction, pj.NoFriction):
        torque = 0.0
    else:
        v, smoothing = x[1], float(friction.smoothing)
        smooth_sign = np.tanh(v / smoothing)
        sigma = 1 / (1 + np.exp(-(abs(v) - 0.025) / smoothing))
        coulomb = 0.6 * np.exp(-3.5 * abs(v)) * smooth_sign
        torque = sigma * coulomb + (1 - sigma) * 1.0 * smooth_sign
    acceleration = (-(d * x[1] + m * g0 * length * np.cos(x[0])) + u - torque) / inertia
    return np.array([x[1], acceleration])


def _observe(t, x):
    zero = jnp.zeros_like(x[0])
    return pj.Observation(
        reference=zero,
        tracking_error=x[0],
        error_rate=x[1],
        sliding=zero,
        control=zero,
        estimate=zero,
    )


@pytest.fixture(scope="module", params=["none", "smooth_stribeck"])
def arm_and_final_states(request):
    """One compiled rollout per friction model, vmapped over the two inputs."""
    friction = {"none": pj.NoFriction(), "smooth_stribeck": pj.SmoothStribeckFriction()}
    arm = pj.SingleJointArm(friction=friction[request.param])

    def final_state(input_args):
        rollout = pj.integrate(
            lambda t, x, args: arm.vector_field(t, x, _input(t, *args)),
            _observe,
            jnp.asarray(X0),
            t0=0.0,
            t1=T_END,
            # Tsit5 with dt = 1e-4: the friction's slope near x2 = 0 is about
            # (2/I)/smoothing ~ 1.8e4 per second, so dt must stay well below 1e-4 * 2.
            dt=1e-4,
            solver=diffrax.Tsit5(),
            args=input_args,
            save_every=None,
        )
        return rollout.final_state, rollout.result

    args = jnp.asarray(list(INPUTS.values()))
    return arm, jax.jit(jax.vmap(final_state))(args)


def test_open_loop_arm_agrees_with_solve_ivp(arm_and_final_states):
    arm, (final_states, results) = arm_and_final_states
    assert bool(jnp.all(results == pj.RolloutResult.successful))
    for i, (a, b, w) in enumerate(INPUTS.values()):

        def rhs(t, x, a=a, b=b, w=w):
            return _arm_numpy(t, x, a + b * np.sin(w * t), arm.friction)

        reference = solve_ivp(rhs, (0.0, T_END), X0, method="DOP853", rtol=1e-10, atol=1e-12)
        assert reference.success
        # Tsit5 at dt = 1e-4 is accurate to ~1e-13 here; solve_ivp's own error at rtol 1e-10
        # dominates, hence 1e-8.
        assert tree_allclose(final_states[i], reference.y[:, -1], rtol=0, atol=1e-8), (
            final_states[i] - reference.y[:, -1]
        )


def test_arm_pieces_have_the_paper_values():
    arm = pj.SingleJointArm()
    inertia = 1.5 * 0.3**2 / 3
    assert float(arm.inertia) == pytest.approx(inertia, rel=1e-15)
    x = jnp.array([0.4, -0.7])
    # f = -(d x2 + m g0 l cos x1)/I, g = 1/I (47).
    expected_drift = -(2.0 * -0.7 + 1.5 * 10.0 * 0.3 * np.cos(0.4)) / inertia
    assert float(arm.drift(x)) == pytest.approx(expected_drift, rel=1e-14)
    assert float(arm.input_gain(x)) == pytest.approx(1 / inertia, rel=1e-15)
    assert float(arm.disturbance_bound()) == pytest.approx(1 / inertia, rel=1e-15)  # 22.2
    u = 1.3
    dx = arm.vector_field(0.0, x, u)
    psi = -float(pj.StribeckFriction()(-0.7)) / inertia
    assert tree_allclose(
        dx, jnp.array([-0.7, expected_drift + u / inertia + psi]), rtol=1e-14, atol=0
    )


def test_stribeck_friction_values():
    friction = pj.StribeckFriction()
    velocity = jnp.array([-1.0, -0.1, -0.01, 0.0, 0.01, 0.1, 1.0])
    # |x2| >= De = 0.025: Fc = 0.6 exp(-3.5|x2|) sign(x2); below: Fs = 1.0 sign(x2) (48)-(49).
    expected = np.where(
        np.abs(velocity) >= 0.025,
        0.6 * np.exp(-3.5 * np.abs(velocity)) * np.sign(velocity),
        np.sign(velocity),
    )
    assert tree_allclose(friction(velocity), expected, rtol=1e-14, atol=0)
    assert float(jnp.max(jnp.abs(friction(jnp.linspace(-50, 50, 1001))))) <= 1.0
    # The print's Fc = 0.6 exp(-3.5 |x2| sign(x2)), with no outer sign(x2), grows without bound
    # for x2 < 0 and is positive on both sides: +0.6 e^3.5 = +19.87 at x2 = -1.
    printed = pj.StribeckFriction(printed=True)
    assert float(printed(-1.0)) == pytest.approx(0.6 * math.exp(3.5), rel=1e-14)
    assert float(printed(-1.0)) == pytest.approx(19.8692, abs=1e-4)
    assert float(printed(1.0)) == pytest.approx(0.6 * math.exp(-3.5), rel=1e-14)
    # The static branch |x2| < De = 0.025 is (49) unchanged: Fs_bar sign(x2).
    assert tree_allclose(
        printed(jnp.array([-0.01, 0.0, 0.01])), jnp.array([-1.0, 0.0, 1.0]), rtol=0, atol=0
    )
    assert float(printed.bound()) == np.inf


def test_smooth_friction_tends_to_stribeck():
    velocity = jnp.array([-1.0, -0.1, -0.01, 0.01, 0.1, 1.0])
    smooth = pj.SmoothStribeckFriction(smoothing=1e-5)
    assert tree_allclose(smooth(velocity), pj.StribeckFriction()(velocity), rtol=1e-6, atol=0)
    assert tree_allclose(pj.NoFriction()(velocity), jnp.zeros(6), rtol=0, atol=0)


def test_function_plant_vector_field():
    plant = pj.FunctionPlant(
        drift_fn=lambda x: -(x[0] ** 3),
        gain_fn=lambda x: 2.0 + jnp.cos(x[0]),
        disturbance_fn=lambda t, x: 0.1 * jnp.sin(t),
        bound=0.1,
    )
    x = jnp.array([0.5, 2.0])
    dx = plant.vector_field(1.0, x, 3.0)
    expected = jnp.array([2.0, -0.125 + (2.0 + np.cos(0.5)) * 3.0 + 0.1 * np.sin(1.0)])
    assert tree_allclose(dx, expected, rtol=1e-14, atol=0)
    assert float(plant.disturbance_bound()) == 0.1


def test_sinusoidal_reference_derivatives():
    reference = pj.SinusoidalReference()
    t = jnp.linspace(0.0, 6.0, 13)
    sample = jax.vmap(reference)(t)
    position = lambda t: reference(t).position
    velocity = jax.vmap(jax.grad(position))(t)
    acceleration = jax.vmap(jax.grad(jax.grad(position)))(t)
    assert tree_allclose(sample.position, jnp.sin(jnp.pi * t / 3), rtol=0, atol=1e-15)
    assert tree_allclose(sample.velocity, velocity, rtol=1e-13, atol=1e-15)
    assert tree_allclose(sample.acceleration, acceleration, rtol=1e-13, atol=1e-15)
