"""The metrics of the Theory page (online and from signals) and divergence flags."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import scalar_observation, tree_allclose, tree_isfinite

import ptsmc_jax as pj

METRIC_NAMES = (
    "settling_time",
    "reaching_time",
    "ise",
    "iae",
    "itae",
    "control_effort",
    "chattering",
    "peak_control",
    "chattering_sliding",
)


def test_metrics_from_saved_signals_equal_online_metrics():
    system = pj.paper_example("ptntsmc", "enn")
    response = pj.simulate(
        system, pj.PAPER_INITIAL_STATE, t1=0.5, dt=1e-4, save_every=1, chattering_start=0.25
    )
    offline = pj.metrics_from_signals(
        response.time,
        response.tracking_error,
        response.sliding_variable,
        response.inputs,
        tolerance=1e-2,
        chattering_start=0.25,
    )
    online = response.metrics
    # The response carries every signal, and the ENN's weights over time (figures 5 and 6).
    assert isinstance(system.approximator, pj.EmotionalNN)
    assert isinstance(response.approximator, pj.EmotionalNN)
    nodes = system.approximator.amygdala_weights.shape[0]
    assert response.time.shape == (5001,)
    assert response.states.shape == (5001, 2)
    assert response.inputs.shape == response.sliding_variable.shape == (5001,)
    assert response.approximator.amygdala_weights.shape == (5001, nodes)
    assert response.approximator.orbitofrontal_weights.shape == (5001, nodes)
    assert float(response.time[-1]) == pytest.approx(0.5, abs=1e-15)
    for name in METRIC_NAMES:
        offline_value, online_value = getattr(offline, name), getattr(online, name)
        assert tree_allclose(offline_value, online_value, rtol=1e-12, atol=0), name
    assert np.isfinite(float(online.settling_time)) and float(online.settling_time) < 0.5
    # Independent of the fold: the trapezoidal ISE and the peak from the saved samples.
    e = np.asarray(response.tracking_error)
    assert float(online.ise) == pytest.approx(np.trapezoid(e**2, dx=1e-4), rel=1e-10)
    assert float(online.peak_control) == pytest.approx(np.max(np.abs(response.inputs)), rel=0)
    # Both against every metric computed in plain NumPy from the saved samples (the fold is
    # shared, so comparing the two alone would not see a bug in it).
    expected = _numpy_metrics(
        np.asarray(response.time),
        e,
        np.asarray(response.sliding_variable),
        np.asarray(response.inputs),
        tolerance=1e-2,
        chattering_start=0.25,
    )
    assert 0 < expected["chattering_sliding"] < expected["chattering"]
    assert 0 < expected["settling_time"] < 0.5 and 0 < expected["reaching_time"] < 0.5
    assert expected["chattering"] > 0
    for metrics in (online, offline):
        for name in ("settling_time", "reaching_time"):  # located crossings: to rounding
            assert float(getattr(metrics, name)) == pytest.approx(expected[name], abs=1e-12), name
        sums = ("ise", "iae", "itae", "control_effort", "chattering", "chattering_sliding")
        for name in sums:  # sums of up to 5001 terms
            assert float(getattr(metrics, name)) == pytest.approx(expected[name], rel=1e-10), name
        assert float(metrics.peak_control) == expected["peak_control"]


def _numpy_metrics(
    time, e, s, u, *, tolerance: float, chattering_start: float = -np.inf
) -> dict[str, float]:
    """The metrics of `pj.Metrics`' definitions (docs: Theory, the metrics), from the samples
    alone: a settling (reaching) time is where the straight line from the last sample with
    ``|e| > tolerance`` (``|s|``) to the next sample crosses the band, ``t0`` if there is none
    and ``inf`` if it is the last; the integrals are the trapezoidal rule on the samples;
    chattering is the total variation of ``u`` (``chattering_sliding``: of the jumps from
    samples at or after ``chattering_start``); the peak is ``max |u|``."""

    def settling(signal) -> float:
        outside = np.flatnonzero(np.abs(signal) > tolerance)
        if outside.size == 0:
            return float(time[0])
        last = int(outside[-1])
        if last == time.size - 1:
            return np.inf
        before, after = signal[last], signal[last + 1]
        # The line before + (after - before) x meets sign(before) * tolerance at x = theta.
        theta = (before - np.sign(before) * tolerance) / (before - after)
        return float(time[last] + theta * (time[last + 1] - time[last]))

    dt = float(time[1] - time[0])
    jumps = np.abs(np.diff(u))
    return {
        "chattering_sliding": float(np.sum(jumps[time[:-1] >= chattering_start - 0.5 * dt])),
        "settling_time": settling(e),
        "reaching_time": settling(s),
        "ise": float(np.trapezoid(e**2, dx=dt)),
        "iae": float(np.trapezoid(np.abs(e), dx=dt)),
        "itae": float(np.trapezoid(time * np.abs(e), dx=dt)),
        "control_effort": float(np.trapezoid(u**2, dx=dt)),
        "chattering": float(np.sum(np.abs(np.diff(u)))),
        "peak_control": float(np.max(np.abs(u))),
    }


def test_metrics_of_known_signals():
    # e = exp(-t), u = sin(t) on [0, 2 pi], s = exp(-2t):
    #   settling of e in band eps: t = ln(1/eps); reaching of s: ln(1/eps)/2
    #   ISE = (1 - exp(-4 pi))/2, IAE = 1 - exp(-2 pi), ITAE = 1 - (1 + 2 pi) exp(-2 pi)
    #   effort = int sin^2 = pi, chattering = total variation of sin = 4, peak = 1.
    n = 62832
    dt = 2 * np.pi / n
    time = np.arange(n + 1) * dt
    tolerance = 1e-2
    metrics = pj.metrics_from_signals(
        time, np.exp(-time), np.exp(-2 * time), np.sin(time), tolerance=tolerance
    )
    two_pi = 2 * np.pi
    settling = np.log(1 / tolerance)
    # The chord of a convex decay crosses the band after the curve, by O(dt^2) (1e-9 here).
    assert settling <= float(metrics.settling_time) <= settling + 1e-8
    assert settling / 2 <= float(metrics.reaching_time) <= settling / 2 + 1e-8
    # Trapezoidal rule: error ~ dt^2/12 * (f'(b) - f'(a)), about 1e-9 here.
    assert float(metrics.ise) == pytest.approx((1 - np.exp(-2 * two_pi)) / 2, abs=1e-8)
    assert float(metrics.iae) == pytest.approx(1 - np.exp(-two_pi), abs=1e-8)
    assert float(metrics.itae) == pytest.approx(1 - (1 + two_pi) * np.exp(-two_pi), abs=1e-8)
    assert float(metrics.control_effort) == pytest.approx(np.pi, abs=1e-8)
    assert float(metrics.chattering) == pytest.approx(4.0, abs=1e-8)
    assert float(metrics.peak_control) == pytest.approx(1.0, abs=1e-9)
    assert not bool(metrics.diverged)


def test_settling_time_edge_cases():
    time = np.linspace(0.0, 1.0, 1001)
    inside = pj.metrics_from_signals(time, np.full_like(time, 1e-3), time * 0, time * 0)
    assert float(inside.settling_time) == 0.0  # never leaves the band: t0
    outside = pj.metrics_from_signals(time, np.ones_like(time), time * 0, time * 0)
    assert float(outside.settling_time) == np.inf  # still outside at the end
    # Leaves the band again after entering it: the last exit counts.
    e = np.where((time < 0.2) | ((time > 0.6) & (time < 0.7)), 1.0, 0.0)
    late = pj.metrics_from_signals(time, e, time * 0, time * 0)
    assert float(late.settling_time) == pytest.approx(0.7, abs=1.5e-3)


def _unstable_loop(K):
    # x2' = 40 x1 + 40 x2 + u: unstable open loop; zero approximator, so the only thing
    # holding it is a switching gain K far too small for the drift.
    plant = pj.FunctionPlant(
        drift_fn=lambda x: 40.0 * x[0] + 40.0 * x[1],
        gain_fn=lambda x: jnp.ones_like(x[0]),
        disturbance_fn=lambda t, x: jnp.zeros_like(x[0]),
    )
    return pj.ClosedLoop(
        plant=plant,
        controller=pj.linear_smc(slope=1.0, rate=0.0, K=K),
        approximator=pj.ZeroApproximator(),
        adaptation=pj.GradientAdaptation(rates={}),
        reference=pj.ConstantReference(0.0),
    )


@pytest.fixture(scope="module")
def diverging_rollouts():
    system = _unstable_loop(K=1e-3)
    x0s = jnp.array([[1.0, 0.0], [0.0, 0.0], [-0.5, 0.2]])
    run = lambda x0: pj.simulate(system, x0, t1=1.0, dt=1e-3, state_bound=1e6, throw=False)
    return system, x0s, jax.jit(jax.vmap(run))(x0s)


def test_divergence_is_flagged_per_trajectory(diverging_rollouts):
    _, _, responses = diverging_rollouts
    diverged = np.asarray(responses.metrics.diverged)
    # x0 = 0 stays at the equilibrium (u = -K sign(0) = 0); the others blow up.
    assert diverged.tolist() == [True, False, True]
    assert np.asarray(responses.successful).tolist() == [False, True, False]
    exceeded = np.asarray(responses.result == pj.RolloutResult.state_bound_exceeded)
    assert exceeded.tolist() == [True, False, True]
    divergence_time = np.asarray(responses.metrics.divergence_time)
    assert np.all(np.isfinite(divergence_time[[0, 2]])) and np.all(divergence_time[[0, 2]] < 1.0)
    assert divergence_time[1] == np.inf
    # A diverged trajectory has not settled, whatever its error did before it diverged.
    settling = np.asarray(responses.metrics.settling_time)
    assert np.all(np.isinf(settling[[0, 2]])) and np.isfinite(settling[1])
    assert np.all(np.isinf(np.asarray(responses.metrics.reaching_time)[[0, 2]]))
    # Nothing non-finite leaks out: the states are frozen at the last good value.
    assert tree_isfinite(responses.states)
    for name in ("ise", "iae", "itae", "control_effort", "chattering", "peak_control"):
        assert tree_isfinite(getattr(responses.metrics, name)), name
    assert float(jnp.max(jnp.abs(responses.states))) <= 1e6


def test_divergence_raises_with_throw(diverging_rollouts):
    system, x0s, _ = diverging_rollouts
    with pytest.raises(eqx.EquinoxRuntimeError, match="exceeded state_bound"):
        pj.simulate(system, x0s[0], t1=1.0, dt=1e-3, state_bound=1e6, throw=True)


def test_nonfinite_state_is_flagged():
    # z' = z^3 with z0 = 10 and dt = 0.01 overflows to inf within a few Euler steps; with
    # state_bound near the float64 maximum the non-finite check is what catches it.
    rollout = jax.jit(
        lambda z0: pj.integrate(
            lambda t, z, args: z**3,
            lambda t, z: scalar_observation(z),
            z0,
            t0=0.0,
            t1=1.0,
            dt=0.01,
            state_bound=1e300,
        )
    )(jnp.asarray(10.0))
    assert bool(rollout.result == pj.RolloutResult.nonfinite)
    assert bool(rollout.metrics.diverged)
    assert np.isfinite(float(rollout.metrics.divergence_time))
    assert tree_isfinite(rollout.ys)
    assert tree_isfinite(rollout.final_state)


@pytest.mark.parametrize(
    "time, kwargs, pattern",
    [
        (np.zeros(1), {}, r"time has shape \(1,\); expected a 1-D array of at least 2"),
        (np.array([0.0, 0.1, 0.3]), {}, r"time is not allowed: it must be uniformly spaced"),
        (np.array([0.2, 0.1, 0.0]), {}, r"time is not allowed: .*increasing"),
        (np.array([0.0, np.nan]), {}, r"time = .*nan.* must be finite"),
        (np.linspace(0, 1, 5), dict(tolerance=-1.0), r"tolerance = -1\.0 is not allowed"),
        (np.linspace(0, 1, 5), dict(sliding_tolerance=0.0), r"sliding_tolerance = 0\.0"),
    ],
)
def test_metrics_from_signals_rejects_bad_samples(time, kwargs, pattern):
    signal = np.zeros_like(time)
    with pytest.raises(ValueError, match=pattern):
        pj.metrics_from_signals(time, signal, signal, signal, **kwargs)


def test_metrics_from_signals_rejects_signals_of_another_length():
    with pytest.raises(ValueError, match=r"control has shape \(2,\); expected the shape of time"):
        pj.metrics_from_signals(np.linspace(0, 1, 5), np.zeros(5), np.zeros(5), np.zeros(2))


def test_saturation_refuses_a_negative_bound():
    with pytest.raises(ValueError, match=r"h = -1\.0 is not allowed"):
        pj.saturation(2.0, -1.0)


def test_metrics_from_signals_treats_a_non_finite_sample_as_divergence():
    """Signals of a run that diverged (NaN or inf from some sample on) are reported as a
    divergence at that sample, as a rollout reports it: the sums stop before it, equal to
    those of the finite samples alone, and the signal has not settled. It used to return
    ``diverged = False`` and a finite settling time."""
    time = np.linspace(0.0, 1.0, 5)
    finite = np.array([1.0, 0.5, 0.0, 0.0, 0.0])
    reference = pj.metrics_from_signals(time, finite, time * 0, time * 0)
    # |e| leaves the band 1e-2 on the line from 0.5 at t = 0.25 to 0 at t = 0.5: at 0.495.
    assert not bool(reference.diverged)
    assert float(reference.settling_time) == pytest.approx(0.495, abs=1e-15)
    for bad in (np.nan, np.inf):
        for which in range(3):
            signals = [finite.copy(), np.zeros(5), np.zeros(5)]
            signals[which][4] = bad
            metrics = pj.metrics_from_signals(time, *signals)
            assert bool(metrics.diverged) and float(metrics.divergence_time) == 1.0
            assert float(metrics.settling_time) == np.inf
            assert float(metrics.ise) == pytest.approx(float(reference.ise), rel=1e-12)
        signals = [np.array([1.0, bad, bad, bad, bad]), np.zeros(5), np.zeros(5)]
        metrics = pj.metrics_from_signals(time, *signals)
        assert float(metrics.divergence_time) == 0.25 and float(metrics.settling_time) == np.inf
        assert np.isfinite(float(metrics.ise)) and np.isfinite(float(metrics.itae))


def test_unrolled_time_loop_gives_the_same_rollout():
    """``unroll=2`` (what `sweep` runs) changes how XLA schedules the loop, not the numbers:
    states and event times bit for bit, the summed metrics to rounding; ``unroll`` must be a
    positive integer."""
    system = pj.paper_example("ptntsmc", "enn")
    x0s = jnp.asarray(np.random.default_rng(0).uniform(-1.0, 1.0, (16, 2)))
    options = dict(t0=0.0, t1=0.05, dt=1e-3, save_every=None)

    def run(unroll):
        return jax.jit(jax.vmap(lambda x0: system.rollout(x0, **options, unroll=unroll)))(x0s)

    one, two = run(1), run(2)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), one.ys, two.ys))
    for name in ("settling_time", "reaching_time", "peak_control", "divergence_time"):
        np.testing.assert_array_equal(getattr(one.metrics, name), getattr(two.metrics, name))
    for name in ("ise", "iae", "itae", "control_effort", "chattering"):
        np.testing.assert_allclose(
            getattr(one.metrics, name), getattr(two.metrics, name), rtol=1e-14
        )
    with pytest.raises(ValueError, match=r"unroll = 0 is not allowed: unroll must be >= 1"):
        system.rollout(x0s[0], **options, unroll=0)
