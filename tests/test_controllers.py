"""Every controller: jit, vmap over initial states, and a finite gradient of a rollout loss.

After diffrax's one-test-over-every-solver pattern: the test is parametrised over the
controller names ``CONTROLLERS`` (``ptsmc_jax._core``) so a new controller is covered when it
is registered.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tree_isfinite

import ptsmc_jax as pj
from ptsmc_jax._core import CONTROLLERS

T1, DT = 0.5, 1e-3
INITIAL_STATES = jnp.array([[0.5, 0.0], [-0.3, 1.0], [1.0, -2.0], [0.0, 0.0]])
# The gain of the switching term K sign(s) (D2 in the fixed-time baseline (51)).
SWITCHING_GAIN = {"fixed_time": "D2"}


def _switching_gain(name: str) -> str:
    return SWITCHING_GAIN.get(name, "K")


def _batched_loss(system, gain):
    """ISE summed over INITIAL_STATES, as a function of the switching gain."""

    def loss(value, x0s):
        tuned = pj.with_parameters(system, {gain: value})
        simulate = lambda x0: pj.simulate(tuned, x0, t1=T1, dt=DT, throw=False, save_every=None)
        responses = jax.vmap(simulate)(x0s)
        return jnp.sum(responses.metrics.ise), responses

    return loss


@pytest.fixture(scope="module", params=CONTROLLERS)
def controller_rollout(request):
    """One compiled value-and-gradient rollout per controller (the model-based loop with the
    paper's friction, so the disturbance path is exercised), evaluated at the default gain."""
    name = request.param
    system = pj.paper_example(name, "exact")
    gain = _switching_gain(name)
    value = pj.get_parameters(system)[gain]
    loss = _batched_loss(system, gain)
    (total, responses), gradient = jax.jit(jax.value_and_grad(loss, has_aux=True))(
        value, INITIAL_STATES
    )
    return name, gain, total, responses, gradient


def test_jit_vmap_grad_over_every_controller(controller_rollout):
    name, gain, total, responses, gradient = controller_rollout
    batch = INITIAL_STATES.shape[0]
    assert gain in pj.parameter_names(pj.paper_example(name, "exact"))
    assert responses.metrics.ise.shape == (batch,)
    assert responses.states.shape == (batch, 1, 2)
    assert bool(jnp.all(responses.successful)), responses.result
    assert tree_isfinite(responses.metrics.ise)
    assert np.isfinite(float(total)) and float(total) > 0
    assert gradient.shape == ()
    assert np.isfinite(float(gradient))
    # Nonzero: the switching gain is connected to the loss through the rollout.
    assert float(gradient) != 0.0


def test_gradient_matches_finite_differences():
    # With a smooth sign and the smooth friction the rollout is a smooth function of K, and
    # reverse-mode through the fixed-step scan must agree with central differences.
    # Not over every controller: the linear SMC agrees as well (measured, 1e-8 relative), but
    # in the fixed-time baseline the Euler map of e' = -xi1 |e|^0.6 sign(e) has slope
    # 1 - 0.6 dt xi1 |e|^(-0.4) < -1 once |e| < ~1e-7, so on the sliding surface e wanders
    # chaotically at that scale and the pathwise tangent grows ~1.4x per step: autodiff is
    # finite at t1 = 0.5 but unrelated to the finite difference (the finite-time SMC, with
    # |e'|^(1/3) in its equivalent control, behaves alike). A property of the discretised
    # loop, not of the differentiation.
    system = pj.paper_example("ptntsmc", "exact")
    system = eqx.tree_at(
        lambda s: (s.plant.friction, s.controller.reaching_law.switching),
        system,
        (pj.SmoothStribeckFriction(), pj.SmoothSign(epsilon=0.05)),
    )
    loss = jax.jit(lambda k, x0s: _batched_loss(system, "K")(k, x0s)[0])
    k, step = 30.0, 1e-3
    gradient = float(jax.jit(jax.grad(loss))(k, INITIAL_STATES))
    central = (float(loss(k + step, INITIAL_STATES)) - float(loss(k - step, INITIAL_STATES))) / (
        2 * step
    )
    assert gradient == pytest.approx(central, rel=1e-5)
    assert gradient != 0.0


def test_enn_loop_gradient_finite():
    # The paper's adaptive loop: the gradient flows through the ENN's adaptive laws, which are
    # themselves gradients of fhat (reverse over reverse), to K and to the rate lambda1.
    system = pj.paper_example("ptntsmc", "enn")

    def loss(gains, x0s):
        tuned = pj.with_parameters(system, gains)
        simulate = lambda x0: pj.simulate(tuned, x0, t1=T1, dt=DT, throw=False, save_every=None)
        return jnp.sum(jax.vmap(simulate)(x0s).metrics.ise)

    gains = {"K": jnp.asarray(30.0), "lambda1": jnp.asarray(5000.0)}
    gradient = jax.jit(jax.grad(loss))(gains, INITIAL_STATES[:2])
    assert tree_isfinite(gradient)
    assert float(gradient["K"]) != 0.0 and float(gradient["lambda1"]) != 0.0
