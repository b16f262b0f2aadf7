"""Elementary nonlinearities and the control law at the singular points e = 0 and s = 0.

The saturation of (10) (docs: Theory): ``|e|^(-eta)`` at ``e = 0`` must give neither inf nor
NaN, in values or in gradients, and ``d/d eta |e|^(1-eta)`` must stay finite at ``e = 0``.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tree_allclose, tree_isfinite

import ptsmc_jax as pj
from ptsmc_jax._core import CONTROLLERS
from ptsmc_jax._loop import default_controller

LAW = dict(T=0.5, alpha=1.0, beta=1.0)


def test_powers_at_zero_finite_in_value_and_gradient():
    p = jnp.array([0.2, 0.8, 1.0, 1.2])
    for function in (pj.abs_power, pj.signed_power):
        batched = jax.jit(jax.vmap(jax.value_and_grad(function, argnums=(0, 1)), (None, 0)))
        value, grads = batched(0.0, p)
        assert tree_allclose(value, jnp.zeros_like(p), rtol=0, atol=0)
        assert tree_isfinite(grads)


def test_powers_and_gradients_away_from_zero():
    # Analytic: d/dz sign(z)|z|^p = p |z|^(p-1), d/dp sign(z)|z|^p = sign(z)|z|^p log|z|.
    z, p = np.meshgrid([-2.5, -1e-3, 1e-3, 0.7, 3.0], [0.2, 0.8, 1.4])
    z, p = z.ravel(), p.ravel()
    batched = jax.jit(jax.vmap(jax.value_and_grad(pj.signed_power, argnums=(0, 1))))
    value, (dz, dp) = batched(jnp.asarray(z), jnp.asarray(p))
    assert tree_allclose(value, np.sign(z) * np.abs(z) ** p, rtol=1e-14, atol=0)
    assert tree_allclose(dz, p * np.abs(z) ** (p - 1), rtol=1e-12, atol=0)
    assert tree_allclose(dp, np.sign(z) * np.abs(z) ** p * np.log(np.abs(z)), rtol=1e-12, atol=0)
    assert tree_allclose(pj.abs_power(jnp.asarray(z), p), np.abs(z) ** p, rtol=1e-14, atol=0)


def test_predefined_time_law_at_zero_finite_in_z_and_eta():
    def at_zero(eta):
        law = lambda z, eta: pj.predefined_time_law(z, eta=eta, **LAW)
        slope = lambda eta: pj.predefined_time_law_slope(0.0, eta=eta, **LAW)
        return (
            law(0.0, eta),
            jax.grad(law, argnums=(0, 1))(0.0, eta),
            slope(eta),
            jax.jacfwd(slope)(eta),
        )

    value, grads, slope, slope_in_eta = jax.jit(jax.vmap(at_zero))(jnp.array([0.05, 0.2, 0.9]))
    assert tree_allclose(value, jnp.zeros(3), rtol=0, atol=0)
    assert tree_isfinite((grads, slope, slope_in_eta))


def test_saturated_singular_product():
    # sat_h(c rate |z|^(-p)) on a grid that includes z = 0, rate = 0, p = 0 and magnitudes
    # at the edge of float64 (1e-300), in one compiled call.
    c, h = 1.7, 5.0
    grid = np.meshgrid([0.0, 1e-300, 1e-30, 0.4, -2.0], [-3.0, 0.0, 1e-300, 2.0], [0.0, 0.2, 0.4])
    z, rate, p = (axis.ravel() for axis in grid)
    function = lambda z, rate, p: pj.saturated_singular_product(c, rate, z, p, h)
    batched = jax.jit(jax.vmap(jax.value_and_grad(function, argnums=(0, 1, 2))))
    value, grads = batched(jnp.asarray(z), jnp.asarray(rate), jnp.asarray(p))
    assert tree_isfinite(value)
    assert tree_isfinite(grads)
    # Reference in extended arithmetic: |z|^(-p) is +inf at z = 0 for p > 0 and 1 for p = 0.
    with np.errstate(divide="ignore", invalid="ignore"):
        z_to_minus_p = np.where(p == 0, 1.0, np.abs(z) ** -p)
        raw = np.where(rate == 0, 0.0, c * rate * z_to_minus_p)
    assert tree_allclose(value, np.clip(raw, -h, h), rtol=1e-13, atol=0)


def test_saturation_is_symmetric():
    x = jnp.array([-7.0, -5.0, -1.0, 0.0, 2.0, 5.0, 9.0])
    assert tree_allclose(
        pj.saturation(x, 5.0), jnp.array([-5.0, -5.0, -1.0, 0.0, 2.0, 5.0, 5.0]), rtol=0, atol=0
    )


def test_smooth_sign_finite_gradient_at_zero():
    switching = pj.SmoothSign(epsilon=0.1)
    assert float(switching(0.0)) == 0.0
    assert float(jax.grad(switching)(0.0)) == pytest.approx(10.0, rel=1e-14)
    assert float(pj.HardSign()(0.0)) == 0.0


# Points where the control law is singular: e = 0 with s = 0 (e' = 0), e = 0 with e' != 0
# (the singular term |e|^(-eta) e' saturates), e' at the smallest normal scale, and a tiny
# e with e' = 0 (the unsaturated branch, where |e|^(-eta-1) overflows).
SINGULAR_POINTS = [(0.0, 0.0), (0.0, 1.0), (0.0, -1.0), (0.0, 1e-300), (1e-300, 0.0)]


def _control(controller, e, edot):
    # xd'' and fhat as on the paper's reference and arm, g = 1/I.
    return controller(e, edot, -0.3, -95.0, 1 / 0.045).control


@pytest.mark.parametrize("name", CONTROLLERS)
def test_control_finite_at_singular_points(name):
    controller = default_controller(name)
    e, edot = (jnp.asarray(axis) for axis in zip(*SINGULAR_POINTS, strict=True))

    def value_and_gradients(controller, e, edot):
        value = _control(controller, e, edot)
        errors = jax.grad(_control, argnums=(1, 2))(controller, e, edot)
        gains = eqx.filter_grad(_control)(controller, e, edot)
        return value, errors, gains

    batched = eqx.filter_jit(eqx.filter_vmap(value_and_gradients, in_axes=(None, 0, 0)))
    value, errors, gains = batched(controller, e, edot)
    assert tree_isfinite(value)
    assert tree_isfinite(errors)
    assert tree_isfinite(gains)
    # (e, e') = (0, 0) is on s = 0 for every surface.
    assert float(controller(0.0, 0.0, -0.3, -95.0, 1 / 0.045).sliding) == 0.0


def test_ptntsmc_gradients_in_eta_finite_at_singular_points():
    # jax.grad with respect to every gain, eta1 and eta2 by name.
    def control(gains, e, edot):
        controller = pj.ptntsmc(**gains)
        return _control(controller, e, edot)

    gains = dict(T1=0.5, T2=0.5, eta1=0.2, eta2=0.2, alpha=1.0, beta=1.0, K=30.0, h=50.0)
    gains = {name: jnp.asarray(value) for name, value in gains.items()}
    e, edot = (jnp.asarray(axis) for axis in zip(*SINGULAR_POINTS, (0.3, 0.5), strict=True))
    derivative = jax.jit(jax.vmap(jax.grad(control), in_axes=(None, 0, 0)))(gains, e, edot)
    assert tree_isfinite(derivative), derivative
    # Away from the singular set the gradients in eta1 and eta2 are nonzero: both connected.
    assert float(derivative["eta1"][-1]) != 0.0
    assert float(derivative["eta2"][-1]) != 0.0


def test_ptntsmc_gives_the_reaching_law_when_model_is_exact():
    # (24): with fhat = f, e'' = x2' - xd'' = -sat(singular) - regular - phi(s) - K sign(s),
    # so s' = e'' + singular + regular = -phi(s; T2) - K sign(s) when nothing saturates.
    controller = pj.ptntsmc()
    arm = pj.SingleJointArm(friction=pj.NoFriction())
    reference = pj.SinusoidalReference()
    x, t = jnp.array([0.9, 0.2]), 0.4
    r = reference(t)
    e, edot = x[0] - r.position, x[1] - r.velocity
    u, s = controller(e, edot, r.acceleration, arm.drift(x), arm.input_gain(x))
    eddot = arm.vector_field(t, x, u)[1] - r.acceleration
    sdot = jax.jvp(controller.surface, (e, edot), (edot, eddot))[1]
    expected = -pj.predefined_time_law(s, T=0.5, eta=0.2, alpha=1.0, beta=1.0) - 30.0 * jnp.sign(s)
    assert float(sdot) == pytest.approx(float(expected), rel=1e-12)
