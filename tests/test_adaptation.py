"""The generic adaptive laws against the ENN's analytic forms (20)-(21), (34)-(37).

Derivation (by hand, independent of the code). With
``g_i = exp(-||delta - gamma_i||^2 / b_i^2)`` (12) and ``fhat = sum_i (V_i - W_i) g_i`` (15):

    dfhat/dV_i     =  g_i
    dfhat/dW_i     = -g_i
    dg_i/dgamma_i  =  g_i * 2 (delta - gamma_i) / b_i^2     (only gamma_i: (20) block-diagonal)
    dg_i/db_i      =  g_i * 2 ||delta - gamma_i||^2 / b_i^3  (21)

so "rate x gate(s) x dfhat/dtheta" gives

    V'       = lambda1 max(s, 0) g                                           (34)
    W'       = lambda2 s (-g) = -lambda2 g s   (the printed (35): +lambda2 g s)
    gamma'_i = lambda3 s (V_i - W_i) g_i 2 (delta - gamma_i) / b_i^2          (36)
    b'_i     = lambda4 s (V_i - W_i) g_i 2 ||delta - gamma_i||^2 / b_i^3      (37)
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import pytest
from helpers import tree_allclose

import ptsmc_jax as pj

NODES, INPUTS = 7, 2


def _random_enn(getkey) -> pj.EmotionalNN:
    return pj.EmotionalNN(
        amygdala_weights=jr.normal(getkey(), (NODES,)),
        orbitofrontal_weights=jr.normal(getkey(), (NODES,)),
        centres=jr.uniform(getkey(), (NODES, INPUTS), minval=-1.5, maxval=1.5),
        widths=jr.uniform(getkey(), (NODES,), minval=0.5, maxval=2.0),
    )


def _analytic(enn, delta, s, rates, printed_ofc_sign):
    lambda1, lambda2, lambda3, lambda4 = rates
    V, W = enn.amygdala_weights, enn.orbitofrontal_weights
    gamma, b = enn.centres, enn.widths
    difference = delta[None, :] - gamma
    squared = jnp.sum(difference**2, axis=1)
    g = jnp.exp(-squared / b**2)
    V_dot = lambda1 * g * jnp.maximum(s, 0.0)
    W_dot = (1.0 if printed_ofc_sign else -1.0) * lambda2 * g * s
    gamma_dot = lambda3 * s * ((V - W) * g)[:, None] * 2 * difference / b[:, None] ** 2
    b_dot = lambda4 * s * (V - W) * g * 2 * squared / b**3
    return V_dot, W_dot, gamma_dot, b_dot


@pytest.mark.parametrize("s", [0.83, -0.41, 0.0])
@pytest.mark.parametrize("printed_ofc_sign", [False, True])
def test_enn_laws_equal_analytic_forms(getkey, s, printed_ofc_sign):
    enn = _random_enn(getkey)
    delta = jr.normal(getkey(), (INPUTS,))
    rates = tuple(float(rate) for rate in jr.uniform(getkey(), (4,), minval=0.1, maxval=3.0))
    law = pj.enn_adaptation(
        lambda1=rates[0],
        lambda2=rates[1],
        lambda3=rates[2],
        lambda4=rates[3],
        printed_ofc_sign=printed_ofc_sign,
    )
    derivative = eqx.filter_jit(law)(enn, s, delta)
    computed = (
        derivative.amygdala_weights,
        derivative.orbitofrontal_weights,
        derivative.centres,
        derivative.widths,
    )
    expected = jax.jit(_analytic, static_argnums=(4,))(enn, delta, s, rates, printed_ofc_sign)
    assert tree_allclose(computed, expected, rtol=1e-12, atol=1e-15)
    assert derivative.centres.shape == (NODES, INPUTS)


def test_enn_output_is_v_minus_w_times_basis(getkey):
    enn = _random_enn(getkey)
    delta = jr.normal(getkey(), (INPUTS,))
    g = jnp.exp(-jnp.sum((delta - enn.centres) ** 2, axis=1) / enn.widths**2)
    assert tree_allclose(enn.hypothalamus(delta), g, rtol=1e-14, atol=0)
    expected = jnp.dot(enn.amygdala_weights - enn.orbitofrontal_weights, g)
    assert float(enn(delta)) == pytest.approx(float(expected), rel=1e-13)


def test_consistent_ofc_sign_cancels_the_lyapunov_cross_term(getkey):
    # The Lyapunov step (33)->(38): with f = (V* - W*)^T g + eps, s' contains
    # f - fhat = (V~ - W~)^T g + eps (V~ = V* - V, W~ = W* - W), and
    # L = s^2/2 + ... + W~^T W~ / (2 lambda2). The part of L' in W~ is
    #     s (-W~^T g) + W~^T W~' / lambda2 = -s W~^T g - W~^T W' / lambda2,
    # which the consistent law W' = -lambda2 g s cancels exactly; the printed (35),
    # W' = +lambda2 g s, doubles it instead: -2 s W~^T g.
    enn = _random_enn(getkey)
    delta = jr.normal(getkey(), (INPUTS,))
    g = enn.hypothalamus(delta)
    lambda2 = 5000.0
    for s in (0.5, -0.7):
        ideal = jr.normal(getkey(), enn.orbitofrontal_weights.shape)  # W*
        error = ideal - enn.orbitofrontal_weights  # W~
        cross = -s * jnp.dot(error, g)
        for printed in (False, True):
            law = pj.enn_adaptation(
                lambda1=0.0, lambda2=lambda2, lambda3=0.0, lambda4=0.0, printed_ofc_sign=printed
            )
            W_dot = law(enn, s, delta).orbitofrontal_weights
            term = cross - jnp.dot(error, W_dot) / lambda2
            if printed:
                assert float(term) == pytest.approx(2 * float(cross), rel=1e-12)
            else:
                assert abs(float(term)) <= 1e-12 * abs(float(cross))


@pytest.mark.parametrize("s", [1.3, -0.6])
def test_rbf_law(getkey, s):
    network = pj.RBFNetwork(
        weights=jr.normal(getkey(), (NODES,)),
        centres=jr.normal(getkey(), (NODES, INPUTS)),
        widths=jr.uniform(getkey(), (NODES,), minval=0.5, maxval=2.0),
    )
    delta = jr.normal(getkey(), (INPUTS,))
    derivative = pj.rbf_adaptation(rate=2.5)(network, s, delta)
    g = pj.gaussian_basis(delta, network.centres, network.widths)
    assert tree_allclose(derivative.weights, 2.5 * s * g, rtol=1e-13, atol=0)
    # Centres and widths have no rate: they are not adapted.
    assert tree_allclose(derivative.centres, jnp.zeros_like(network.centres), rtol=0, atol=0)
    assert tree_allclose(derivative.widths, jnp.zeros_like(network.widths), rtol=0, atol=0)


@pytest.mark.parametrize("name", ["lambda1", "lambda2", "lambda3", "lambda4"])
def test_enn_rates_are_checked_under_their_public_names(name):
    with pytest.raises(ValueError, match=rf"{name} = -1\.0 is not allowed"):
        pj.enn_adaptation(**{name: -1.0})  # pyright: ignore[reportArgumentType]


def test_adaptation_rejects_unknown_field_and_bad_gate():
    with pytest.raises(ValueError, match="gate of 'weights'"):
        pj.GradientAdaptation(rates={"weights": 1.0}, gates={"weights": "sideways"})
    with pytest.raises(ValueError, match="rate of 'weights'"):
        pj.GradientAdaptation(rates={"weights": -1.0})
    network = pj.RBFNetwork.grid((-1.0, -1.0), (1.0, 1.0), 3)
    with pytest.raises(ValueError, match="amygdala_weights"):
        pj.enn_adaptation().check_fields(network)
