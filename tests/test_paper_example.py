"""The paper's closed loop (section IV): settling within the predefined bound T1 + T2 = 1."""

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import tree_allclose

import ptsmc_jax as pj

PREDEFINED_BOUND = 0.5 + 0.5  # T1 + T2 of the default PT-NTSMC
# tolerance 1e-3: tighter than the default band 1e-2, still above the chattering of e around
# 0 on the sliding surface.
# Band 1e-2 for s: on the surface, s chatters by about K dt = 3e-3 (Euler, K = 30).
OPTIONS: dict[str, Any] = dict(
    t1=1.5, dt=1e-4, tolerance=1e-3, sliding_tolerance=1e-2, throw=False, save_every=None
)


@pytest.fixture(scope="module")
def model_based_box():
    """The model-based (fhat = f), disturbance-free loop from 11 x 11 = 121 initial states."""
    system = pj.paper_example("ptntsmc", "exact", friction=False)
    x1, x2 = np.meshgrid(np.linspace(-2.0, 2.0, 11), np.linspace(-4.0, 4.0, 11), indexing="ij")
    x0s = jnp.asarray(np.stack([x1.ravel(), x2.ravel()], axis=-1))
    return system, x0s, jax.jit(jax.vmap(functools.partial(pj.simulate, system, **OPTIONS)))(x0s)


def test_model_based_loop_settles_within_predefined_bound(model_based_box):
    # The bound of (24): with fhat = f and psi = 0, s' = -phi(s; T2) - K sign(s), so s reaches 0
    # before T2 and then e before T1: e settles before T1 + T2 from every initial state.
    system, x0s, responses = model_based_box
    assert bool(jnp.all(responses.successful))
    settling = np.asarray(responses.metrics.settling_time)
    reaching = np.asarray(responses.metrics.reaching_time)
    assert np.all(np.isfinite(settling)) and np.all(np.isfinite(reaching))
    assert np.all(settling <= PREDEFINED_BOUND), x0s[np.argmax(settling)]
    # In order: s reaches its band no later than z' = -phi(z; T2) would from s(0) (the
    # extra -K sign(s) only speeds it up; closed form of Lemma 1), so before T2; then e
    # enters its band within T1 (two steps for the metric's sampling).
    surface, law = system.controller.surface, system.controller.reaching_law
    reference = system.reference(0.0)
    s0 = surface(x0s[:, 0] - reference.position, x0s[:, 1] - reference.velocity)
    bound = pj.predefined_time_settling_time(
        s0, T=law.T2, eta=law.eta2, alpha=law.alpha, beta=law.beta
    )
    dt = OPTIONS["dt"]
    assert np.all(reaching <= np.asarray(bound) + dt), x0s[np.argmax(reaching - bound)]
    assert np.all(reaching < float(law.T2))
    assert np.all(settling - reaching <= float(surface.T1) + 2 * dt)
    # And e stays settled: at t = 1.5 it is far inside the band.
    assert float(jnp.max(jnp.abs(responses.tracking_error[:, -1]))) < 1e-5


@pytest.fixture(scope="module")
def paper_defaults():
    responses = {}
    for name in ("ptntsmc", "fixed_time"):
        system = pj.paper_example(name, "enn")
        responses[name] = pj.simulate(
            system, pj.PAPER_INITIAL_STATE, t1=2.0, dt=1e-4, save_every=None
        )
    return responses


def test_paper_example_ptntsmc_settles_within_bound_and_first(paper_defaults):
    # The paper reports e settled at about 0.2 s (PT-NTSMC) against about 0.42 s (fixed time).
    ptntsmc, fixed_time = paper_defaults["ptntsmc"], paper_defaults["fixed_time"]
    assert bool(ptntsmc.successful) and bool(fixed_time.successful)
    settling = float(ptntsmc.metrics.settling_time)
    assert settling <= PREDEFINED_BOUND
    assert settling < float(fixed_time.metrics.settling_time)


def test_vmapped_rollouts_equal_single_rollouts(model_based_box):
    # Not bitwise: the batched and the single rollout are compiled separately and XLA may
    # reassociate sums; on the sliding surface sign(s) at |s| of a few ulps then flips at some
    # steps, which moves the chattering sum by ~1e-8 relative. Metrics of different x0
    # differ by orders of magnitude more, so rtol 1e-6 still catches any mix-up of the batch.
    system, x0s, responses = model_based_box
    for i in (0, 60, 120):
        single = pj.simulate(system, x0s[i], **OPTIONS)
        batched = jax.tree.map(lambda leaf, i=i: leaf[i], responses.metrics)
        assert tree_allclose(batched, single.metrics, rtol=1e-6, atol=0)
        assert tree_allclose(responses.states[i], single.states, rtol=1e-9, atol=1e-12)
