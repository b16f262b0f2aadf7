"""The implicit discretisation of the reaching laws, the exact map of Lemma 1, located
settling times and anti-windup (docs: Numerics)."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import scalar_observation
from scipy.integrate import solve_ivp

import ptsmc_jax as pj

LAWS = {
    "predefined_time": pj.PredefinedTimeReachingLaw(),
    "fixed_time": pj.FixedTimeReachingLaw(),
    "constant_rate": pj.ConstantRateReachingLaw(),
}
MAGNITUDES = np.concatenate([-np.logspace(-12, 4, 33), [0.0], np.logspace(-12, 4, 33)])


@pytest.mark.parametrize("name", LAWS)
@pytest.mark.parametrize("step", [1e-6, 1e-4, 1e-3, 1e-2])
def test_implicit_term_solves_the_backward_euler_step(name, step):
    """``s_next = s - h r_h(s)`` satisfies ``s_next = s - h (c(s_next) + k Sgn(s_next))``
    with the set-valued sign: 0 inside the layer ``|s| <= h k``, the sign of ``s`` outside."""
    law = LAWS[name]
    s = jnp.asarray(MAGNITUDES)
    term = pj.implicit_reaching_term(law, s, step)
    s_next = np.asarray(s - step * term)
    gain = float(law.switching_gain)
    inside = np.abs(MAGNITUDES) <= step * gain
    # Inside: s_next = 0 (to the rounding of s - h (s/h)) and the term is s/h, within [-k, k].
    assert np.all(np.abs(s_next[inside]) <= 4e-16 * np.abs(MAGNITUDES[inside]))
    assert np.all(np.abs(np.asarray(term)[inside]) <= gain)
    outside = ~inside
    assert np.all(np.sign(s_next[outside]) == np.sign(MAGNITUDES[outside]))
    implied = np.asarray(law.continuous(jnp.asarray(s_next))) + gain * np.sign(s_next)
    residual = s_next - (MAGNITUDES - step * implied)
    assert np.all(np.abs(residual[outside]) <= 4e-15 * np.maximum(np.abs(MAGNITUDES[outside]), 1))


def test_implicit_switching_alone_is_a_projection():
    """With ``c = 0`` the term is ``K sat(s / (h K))``: the projection of (the shared
    derivation) onto ``[-hK, hK]``."""
    law = pj.ConstantRateReachingLaw(rate=0.0, K=30.0)
    step = 1e-3
    s = jnp.linspace(-0.1, 0.1, 201)
    term = pj.implicit_reaching_term(law, s, step)
    expected = 30.0 * jnp.clip(s / (step * 30.0), -1.0, 1.0)
    assert np.allclose(np.asarray(term), np.asarray(expected), rtol=1e-14, atol=1e-12)


def test_implicit_linear_law_has_the_closed_form_root():
    """``c(s) = k s``: ``s_next = sign(s)(|s| - hK) / (1 + h k)`` outside the layer."""
    law = pj.ConstantRateReachingLaw(rate=10.0, K=30.0)
    step, s = 1e-2, jnp.asarray([-2.0, -0.5, 0.5, 2.0])
    s_next = s - step * pj.implicit_reaching_term(law, s, step)
    expected = jnp.sign(s) * (jnp.abs(s) - step * 30.0) / (1 + step * 10.0)
    assert np.allclose(np.asarray(s_next), np.asarray(expected), rtol=1e-14, atol=0)


def test_implicit_term_tends_to_the_explicit_law():
    law = pj.PredefinedTimeReachingLaw()
    s = jnp.asarray([-1.5, -0.2, 0.3, 2.0])
    coarse = pj.implicit_reaching_term(law, s, 1e-4)
    fine = pj.implicit_reaching_term(law, s, 1e-8)
    exact = law(s)
    assert float(jnp.max(jnp.abs(fine - exact))) < 1e-3 * float(jnp.max(jnp.abs(coarse - exact)))


@pytest.mark.parametrize("name", ["predefined_time", "fixed_time"])
def test_implicit_term_gradients_match_finite_differences(name):
    """The implicit-function-theorem derivative, in every gain and in ``s`` and ``h``,
    forward and reverse mode, against central differences."""
    law = LAWS[name]
    params, static = eqx.partition(law, eqx.is_inexact_array)

    def term(params, s, step):
        return pj.implicit_reaching_term(eqx.combine(params, static), s, step)

    for s in (0.8, -2.5):  # outside the layer: the root is active
        s, step = jnp.asarray(s), jnp.asarray(1e-2)
        gradients = jax.grad(term, argnums=(0, 1, 2))(params, s, step)
        leaves, tree = jax.tree.flatten(params)
        for index, leaf in enumerate(leaves):
            delta = 1e-6 * max(1.0, abs(float(leaf)))
            shifted = [
                jax.tree.unflatten(
                    tree, [v + sign * delta if i == index else v for i, v in enumerate(leaves)]
                )
                for sign in (1, -1)
            ]
            numeric = (term(shifted[0], s, step) - term(shifted[1], s, step)) / (2 * delta)
            analytic = jax.tree.leaves(gradients[0])[index]
            assert float(analytic) == pytest.approx(float(numeric), rel=1e-6, abs=1e-7)
        for argnum, value in ((1, s), (2, step)):
            delta = 1e-7
            args = [params, s, step]
            up, down = list(args), list(args)
            up[argnum], down[argnum] = value + delta, value - delta
            numeric = (term(*up) - term(*down)) / (2 * delta)
            assert float(gradients[argnum]) == pytest.approx(float(numeric), rel=1e-5)
        _, forward = jax.jvp(lambda s_, h=step: term(params, s_, h), (s,), (jnp.ones_like(s),))
        assert float(forward) == pytest.approx(float(gradients[1]), rel=1e-12)


def test_implicit_term_vmaps_over_gains_and_states():
    batched = jax.vmap(
        lambda K, s: pj.implicit_reaching_term(pj.PredefinedTimeReachingLaw(K=K), s, 1e-3)
    )(jnp.asarray([10.0, 30.0]), jnp.asarray([0.5, -0.5]))
    one = [
        pj.implicit_reaching_term(pj.PredefinedTimeReachingLaw(K=K), s, 1e-3)
        for K, s in ((10.0, 0.5), (30.0, -0.5))
    ]
    assert np.allclose(np.asarray(batched), np.asarray(one), rtol=1e-15, atol=0)


def test_reaching_law_is_continuous_part_plus_switching():
    s = jnp.linspace(-3.0, 3.0, 61)
    for law in LAWS.values():
        combined = law.continuous(s) + law.switching_gain * law.switching(s)
        assert np.array_equal(np.asarray(law(s)), np.asarray(combined))
        # odd and nondecreasing: what the root needs
        assert np.array_equal(np.asarray(law.continuous(-s)), -np.asarray(law.continuous(s)))
        assert np.all(np.diff(np.asarray(law.continuous(s), dtype=float)) >= 0)


def test_exact_map_of_lemma_1_follows_the_ode_at_every_sample():
    """Iterating `predefined_time_flow` reproduces an independent integration (scipy,
    tolerance 1e-12) at every sample, and is exactly 0 from the closed-form time on."""
    T, eta, alpha, beta = 0.5, 0.2, 1.0, 2.0
    law = dict(T=T, eta=eta, alpha=alpha, beta=beta)
    z0, step = 2.0, 1e-2
    settle = float(pj.predefined_time_settling_time(z0, **law))
    samples = int(np.ceil(settle / step)) + 5
    z, trajectory = jnp.asarray(z0), [z0]
    for _ in range(samples):
        z = pj.predefined_time_flow(z, step, **law)
        trajectory = [*trajectory, float(z)]
    times = step * np.arange(samples + 1)
    before = times < settle - 2 * step  # scipy's stiff tail near 0 aside
    solution = solve_ivp(
        lambda t, y: -np.asarray(pj.predefined_time_law(jnp.asarray(y), **law)),
        (0.0, float(times[before][-1])),
        [z0],
        t_eval=times[before],
        rtol=1e-12,
        atol=1e-14,
        method="DOP853",
    )
    assert np.allclose(np.asarray(trajectory)[before], solution.y[0], rtol=1e-8, atol=1e-12)
    # The direct map over k steps equals k compositions (the angle falls linearly).
    direct = pj.predefined_time_flow(jnp.asarray(z0), jnp.asarray(times), **law)
    assert np.allclose(np.asarray(direct), np.asarray(trajectory), rtol=1e-12, atol=1e-15)
    # The reaching law's own discretisation is the same map.
    own = pj.PredefinedTimeReachingLaw(T2=T, eta2=eta, alpha=alpha, beta=beta)
    flowed = own.flow(jnp.asarray(z0), jnp.asarray(times))
    assert np.array_equal(np.asarray(flowed), np.asarray(direct))
    after = times >= settle
    assert np.all(np.asarray(trajectory)[after] == 0.0)
    assert np.all(np.asarray(trajectory)[~after] != 0.0)


def _old_exit_time(time, signal, band):
    """The definition before the times were located: the sample after the last outside."""
    outside = np.flatnonzero(np.abs(signal) > band)
    if outside.size == 0:
        return float(time[0])
    last = int(outside[-1])
    return np.inf if last == time.size - 1 else float(time[last + 1])


@pytest.mark.parametrize("controller", ["ptntsmc", "fixed_time"])
def test_located_times_lie_in_the_step_they_were_rounded_to(controller):
    system = pj.paper_example(controller, "exact")
    dt = 1e-3
    # s chatters in a layer of width about dt K = 0.03 under explicit Euler: a band of 0.1.
    bands = {"settling_time": 1e-2, "reaching_time": 1e-1}
    response = pj.simulate(
        system, pj.PAPER_INITIAL_STATE, t1=1.0, dt=dt, sliding_tolerance=bands["reaching_time"]
    )
    time = np.asarray(response.time)
    for name, signal in (
        ("settling_time", response.tracking_error),
        ("reaching_time", response.sliding_variable),
    ):
        old = _old_exit_time(time, np.asarray(signal), bands[name])
        new = float(getattr(response.metrics, name))
        assert np.isfinite(old) and old - dt < new <= old, name
        assert new != old  # located, not rounded


def test_located_settling_of_the_pure_law_converges_to_the_closed_form():
    """``e' = -phi(e)`` by Euler: the located time of ``|e| = band`` converges at first order
    (the Euler error), against the closed form ``t*(z0) - t*(band)``."""
    law = dict(T=0.5, eta=0.2, alpha=1.0, beta=1.0)
    z0, band = 1.0, 1e-2
    exact = float(
        pj.predefined_time_settling_time(z0, **law) - pj.predefined_time_settling_time(band, **law)
    )

    def settling(dt):
        rollout = pj.integrate(
            lambda t, z, args: -pj.predefined_time_law(z, **law),
            lambda t, z: scalar_observation(z),
            jnp.asarray(z0),
            t0=0.0,
            t1=1.0,
            dt=dt,
            save_every=None,
            tolerance=band,
            sliding_tolerance=band,
        )
        return float(rollout.metrics.reaching_time)

    errors = np.abs([settling(dt) - exact for dt in (1e-3, 1e-4)])
    assert errors[1] < 0.2 * errors[0]  # first order: a tenth (the step no longer dominates)
    assert errors[1] < 3e-4


def test_located_settling_of_the_exact_map_agrees_with_the_closed_form():
    """On the samples of the exact map, where the only error left is the chord between two
    exact samples, the located time is within O(dt^2) of the closed form; the old definition
    (the next sample) was off by up to a step."""
    law = dict(T=0.5, eta=0.2, alpha=1.0, beta=1.0)
    z0, band = 1.0, 1e-2
    exact = float(
        pj.predefined_time_settling_time(z0, **law) - pj.predefined_time_settling_time(band, **law)
    )
    errors = []
    for dt in (1e-3, 1e-4):
        time = dt * np.arange(round(1 / dt) + 1)
        z = np.asarray(pj.predefined_time_flow(jnp.asarray(z0), jnp.asarray(time), **law))
        zero = np.zeros_like(time)
        located = float(pj.metrics_from_signals(time, z, z, zero, tolerance=band).settling_time)
        errors.append(abs(located - exact))
        assert abs(_old_exit_time(time, z, band) - exact) > 10 * errors[-1]
    assert errors[0] < 1e-5 and errors[1] < 0.02 * errors[0]  # second order


@pytest.fixture(scope="module")
def exact_loops():
    """The paper's loop with the exact model at dt = 1e-3, with the arm's Stribeck friction
    (unknown to the controller) and without it, explicit and implicit."""
    system = pj.paper_example("ptntsmc", "exact")
    frictionless = dataclasses.replace(
        system, plant=dataclasses.replace(system.plant, friction=pj.NoFriction())
    )
    out = {}
    for name, loop in (("friction", system), ("frictionless", frictionless)):
        for discretisation in ("explicit", "implicit"):
            out[name, discretisation] = pj.simulate(
                loop,
                pj.PAPER_INITIAL_STATE,
                t1=2.0,
                dt=1e-3,
                save_every=None,
                chattering_start=1.0,
                discretisation=discretisation,
            ).metrics
    return out


def test_implicit_removes_the_numerical_chattering(exact_loops):
    explicit, implicit = (
        exact_loops["frictionless", "explicit"],
        exact_loops["frictionless", "implicit"],
    )
    assert float(implicit.chattering_sliding) * 100 <= float(explicit.chattering_sliding)
    assert abs(float(implicit.settling_time) - float(explicit.settling_time)) < 2e-3
    # The friction's jumps at the velocity reversal are the plant's, not the integrator's:
    # the implicit term does not remove those (docs: Numerics), the explicit chattering it does.
    explicit, implicit = exact_loops["friction", "explicit"], exact_loops["friction", "implicit"]
    assert float(implicit.chattering_sliding) * 20 <= float(explicit.chattering_sliding)
    assert float(implicit.chattering_sliding) * 100 > float(explicit.chattering_sliding)


def test_explicit_is_the_default_and_implicit_is_checked():
    system = pj.paper_example("ptntsmc", "exact")
    assert system.discretisation == "explicit"
    with pytest.raises(ValueError, match="discretisation"):
        dataclasses.replace(system, discretisation="backward")
    with pytest.raises(ValueError, match="anti_windup"):
        dataclasses.replace(system, anti_windup="clamp")


def test_anti_windup_freezes_the_adaptation_while_saturated():
    """At a 20 N m limit the ENN's estimate winds up while u sits at the limit; frozen
    while saturated it stays within the range the unsaturated loop needs."""
    system = dataclasses.replace(pj.paper_example("ptntsmc", "enn"), actuator=pj.Actuator(20.0))

    def run(loop):
        return pj.simulate(loop, pj.PAPER_INITIAL_STATE, t1=1.0, dt=1e-3, save_every=1)

    wound = run(system)
    frozen = run(dataclasses.replace(system, anti_windup="freeze"))
    assert float(jnp.max(jnp.abs(frozen.estimate))) * 5 < float(jnp.max(jnp.abs(wound.estimate)))
    assert np.isfinite(float(frozen.metrics.settling_time))
    # While the commanded input is saturated the network's weights do not move.
    saturated = np.abs(np.asarray(frozen.inputs)) >= 20.0
    network = frozen.approximator
    assert isinstance(network, pj.EmotionalNN)
    weights = np.asarray(network.orbitofrontal_weights)
    moved = np.any(weights[1:] != weights[:-1], axis=1)
    assert saturated[:-1].any() and not np.any(moved & saturated[:-1])


def test_gradient_through_an_implicit_rollout_matches_finite_differences():
    """d ISE / d(K, T2) of the implicit closed loop (reverse mode through the scan and the
    roots) against central differences."""
    system = dataclasses.replace(pj.paper_example("ptntsmc", "exact"), discretisation="implicit")
    x0 = jnp.asarray(pj.PAPER_INITIAL_STATE)

    def ise(K, T2):
        loop = eqx.tree_at(
            lambda loop: (loop.controller.reaching_law.K, loop.controller.reaching_law.T2),
            system,
            (K, T2),
        )
        return loop.rollout(x0, t0=0.0, t1=0.3, dt=1e-3, save_every=None).metrics.ise

    K, T2 = jnp.asarray(30.0), jnp.asarray(0.5)
    gradient = jax.jit(jax.grad(ise, argnums=(0, 1)))(K, T2)
    value = jax.jit(ise)
    delta = 1e-5
    numeric = (
        (value(K + delta, T2) - value(K - delta, T2)) / (2 * delta),
        (value(K, T2 + delta) - value(K, T2 - delta)) / (2 * delta),
    )
    assert float(gradient[1]) != 0.0
    for analytic, difference in zip(gradient, numeric, strict=True):
        assert float(analytic) == pytest.approx(float(difference), rel=1e-6)


@pytest.mark.parametrize("controller", ["finite_time", "linear", "prescribed_time"])
def test_implicit_removes_the_chattering_of_the_other_controllers(controller):
    """The terminal SMC (its step mu h), the linear SMC and the prescribed-time SMC (its
    reaching law implicit, its time-varying gain explicit), on the arm without friction."""
    loop = pj.paper_example(controller, "exact", friction=False)
    metrics = {
        discretisation: pj.simulate(
            loop,
            pj.PAPER_INITIAL_STATE,
            t1=2.0,
            dt=1e-3,
            save_every=None,
            chattering_start=1.5,
            discretisation=discretisation,
        ).metrics
        for discretisation in ("explicit", "implicit")
    }
    explicit, implicit = metrics["explicit"], metrics["implicit"]
    assert np.isfinite(float(implicit.settling_time))
    assert float(implicit.chattering_sliding) * 100 <= float(explicit.chattering_sliding)
