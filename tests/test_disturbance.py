"""External disturbances psi(t, x) of (5): values against their closed forms, the bounds of
Assumption 1 (kept and nearly attained), seeding, jit/vmap/grad, and the --disturbance parser."""

import json
import math
import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptsmc_jax import (
    AbstractDisturbance,
    BandLimitedNoise,
    DisturbanceSum,
    NoDisturbance,
    RandomPiecewiseConstant,
    SinusoidalDisturbance,
    StepDisturbance,
    parse_disturbance,
)
from ptsmc_jax._physics import DISTURBANCES, describe_disturbance

X = jnp.array([0.3, -1.2])  # the family depends on t only; any state will do
TIMES = jnp.linspace(0.0, 10.0, 20001)


@eqx.filter_jit
def _values(d: AbstractDisturbance, times: jax.Array = TIMES) -> jax.Array:
    """psi on a time sample, one scalar call per time (the documented contract); compiled
    once per class and sample shape, to keep the tests fast."""
    return jax.vmap(lambda t: d(t, X))(times)


def _signal(d: AbstractDisturbance, times=TIMES) -> np.ndarray:
    """`_values` as a NumPy array."""
    return np.asarray(_values(d, times))


def _examples() -> list[AbstractDisturbance]:
    return [
        NoDisturbance(),
        SinusoidalDisturbance(amplitude=2.0, frequency=1.3, phase=0.4),
        StepDisturbance(amplitude=-3.0, start=2.0, duration=1.5),
        RandomPiecewiseConstant(amplitude=5.0, hold=0.01, seed=3),
        BandLimitedNoise(amplitude=4.0, cutoff=8.0, seed=1, components=16),
        SinusoidalDisturbance(amplitude=1.5, frequency=0.7) + StepDisturbance(amplitude=0.5),
    ]


# --- bounds (Assumption 1) ----------------------------------------------------------------


@pytest.mark.parametrize(
    "disturbance, fraction",
    [
        (SinusoidalDisturbance(amplitude=2.0, frequency=1.3, phase=0.4), 0.999),
        (StepDisturbance(amplitude=-3.0, start=2.0, duration=1.5), 1.0),
        (StepDisturbance(amplitude=2.5, start=9.0), 1.0),
        (RandomPiecewiseConstant(amplitude=5.0, hold=0.01, seed=3), 0.99),
        (RandomPiecewiseConstant(amplitude=1.0, hold=0.5, seed=11), 0.6),
        (BandLimitedNoise(amplitude=4.0, cutoff=8.0, seed=1, components=4), 0.9),
        (BandLimitedNoise(amplitude=1.0, cutoff=10.0, seed=0), 0.6),
        (
            SinusoidalDisturbance(amplitude=1.5, frequency=2.0)
            + StepDisturbance(amplitude=0.5, start=1.0),
            0.999,
        ),
    ],
)
def test_within_bound_and_attains_it(disturbance, fraction):
    psi = _signal(disturbance)
    bound = float(disturbance.bound())
    assert bound > 0
    assert np.max(np.abs(psi)) <= bound * (1 + 1e-12)
    assert np.max(np.abs(psi)) >= fraction * bound


@pytest.mark.parametrize("seed", range(5))
def test_band_limited_noise_attains_a_fair_share_of_its_bound_for_every_seed(seed):
    # 16 sinusoids with random phases rarely line up: the peak over 10 s is about half the
    # bound (0.50 to 0.70 for these seeds), never a vanishing fraction of it.
    d = BandLimitedNoise(amplitude=2.0, seed=seed)
    peak = np.max(np.abs(_signal(d)))
    assert 0.4 * 2.0 < peak <= 2.0 * (1 + 1e-12)


def test_no_disturbance_is_zero():
    d = NoDisturbance()
    assert np.all(_signal(d) == 0.0)
    assert float(d.bound()) == 0.0


def test_bounds_are_the_amplitudes():
    assert float(SinusoidalDisturbance(amplitude=2.5).bound()) == 2.5
    assert float(StepDisturbance(amplitude=-1.5).bound()) == 1.5
    assert float(RandomPiecewiseConstant(amplitude=0.7).bound()) == 0.7
    assert float(BandLimitedNoise(amplitude=3.0).bound()) == 3.0


# --- closed forms ----------------------------------------------------------------------------


def test_sine_values():
    d = SinusoidalDisturbance(amplitude=2.0, frequency=1.3, phase=0.4)
    t = np.asarray(TIMES)
    np.testing.assert_allclose(_signal(d), 2.0 * np.sin(2 * np.pi * 1.3 * t + 0.4), atol=1e-13)


def test_step_and_pulse_values():
    pulse = StepDisturbance(amplitude=-3.0, start=2.0, duration=1.5)
    times = jnp.array([0.0, 1.999, 2.0, 3.0, 3.499, 3.5, 9.0])
    np.testing.assert_array_equal(_signal(pulse, times), [0, 0, -3, -3, -3, 0, 0])
    step = StepDisturbance(amplitude=2.0, start=1.0)  # duration inf
    times = jnp.array([0.0, 0.999, 1.0, 1e6])
    np.testing.assert_array_equal(_signal(step, times), [0, 0, 2, 2])


def test_random_piecewise_constant_values():
    d = RandomPiecewiseConstant(amplitude=5.0, hold=0.25, seed=7)
    key = jax.random.key(7)
    for k in range(6):
        u = float(jax.random.uniform(jax.random.fold_in(key, k), ()))
        expected = 5.0 * (2 * u - 1)
        # the whole interval [k hold, (k + 1) hold) holds that value
        times = jnp.array([0.25 * k, 0.25 * k + 0.1, 0.25 * k + 0.249])
        np.testing.assert_allclose(_signal(d, times), expected, rtol=1e-15)
    levels = np.asarray(d.level(jnp.arange(6)))
    assert len(set(levels.tolist())) == 6  # a new value on each interval


def test_band_limited_noise_is_its_sum_of_sinusoids():
    d = BandLimitedNoise(amplitude=4.0, cutoff=8.0, seed=1, components=5)
    a, f, phi = (np.asarray(v) for v in d.sinusoids())
    assert a.shape == f.shape == phi.shape == (5,)
    assert np.all(a > 0)
    np.testing.assert_allclose(a.sum(), 4.0, rtol=1e-14)
    assert np.all((f > 0) & (f <= 8.0))
    assert np.all((phi >= 0) & (phi < 2 * np.pi))
    t = np.asarray(TIMES)[:, None]
    expected = np.sum(a * np.sin(2 * np.pi * f * t + phi), axis=-1)
    np.testing.assert_allclose(_signal(d), expected, atol=1e-12)


def test_band_limited_noise_spectrum_is_below_cutoff():
    cutoff, rate, n = 5.0, 200.0, 8000  # 40 s at 200 Hz: 0.025 Hz bins
    d = BandLimitedNoise(amplitude=1.0, cutoff=cutoff, seed=2)
    assert np.all(np.asarray(d.sinusoids()[1]) <= cutoff)
    times = jnp.arange(n, dtype=float) / rate
    psi = _signal(d, times)
    # A Blackman-Harris window keeps the leakage of the off-bin lines below ~1e-5 of the peak
    # beyond its main lobe (4 bins = 0.1 Hz); moving even the weakest of the 16 lines
    # (a_i = 0.0023 here) to 6 Hz puts 2e-2 of the peak there.
    k = np.arange(n) / (n - 1)
    window = (
        0.35875
        - 0.48829 * np.cos(2 * np.pi * k)
        + 0.14128 * np.cos(4 * np.pi * k)
        - 0.01168 * np.cos(6 * np.pi * k)
    )
    spectrum = np.abs(np.fft.rfft(psi * window))
    frequencies = np.fft.rfftfreq(n, 1 / rate)
    peak = spectrum.max()
    assert frequencies[np.argmax(spectrum)] <= cutoff
    assert spectrum[frequencies > cutoff + 0.5].max() < 1e-4 * peak


def test_band_limited_noise_frequencies_fill_the_band():
    f = np.asarray(BandLimitedNoise(cutoff=10.0, seed=4, components=512).sinusoids()[1])
    assert np.all((f > 0) & (f <= 10.0))
    # uniform in (0, 10]: each 2 Hz band gets about 102 of the 512
    counts, _ = np.histogram(f, bins=5, range=(0.0, 10.0))
    assert np.all(counts > 60)


def test_output_dtype_follows_the_state():
    x32 = X.astype(jnp.float32)
    for d in _examples():
        assert d(0.37, x32).dtype == jnp.float32
        assert d(0.37, X).dtype == jnp.float64
        assert d(0.37, X).shape == ()


def test_array_of_times_equals_scalar_calls():
    for d in _examples():
        times = TIMES[:997]
        # equal to rounding: the compiled per-time calls may fuse the arithmetic differently
        np.testing.assert_allclose(np.asarray(d(times, X)), _signal(d, times), atol=1e-13)


# --- seeds --------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [RandomPiecewiseConstant, BandLimitedNoise])
def test_same_seed_same_signal_other_seed_other_signal(cls):
    first, again, other = cls(seed=12), cls(seed=12), cls(seed=13)
    np.testing.assert_array_equal(_signal(first), _signal(again))
    assert np.max(np.abs(_signal(first) - _signal(other))) > 0.1


def test_vmap_over_seeds_equals_per_seed_calls():
    seeds = jnp.arange(4)
    for cls in (RandomPiecewiseConstant, BandLimitedNoise):
        # the seed is traced inside vmap: the converter lets an integer tracer through
        batched = jax.vmap(lambda s, cls=cls: _values(cls(seed=s)))(seeds)
        for i in range(4):
            np.testing.assert_allclose(batched[i], _signal(cls(seed=i)), rtol=0, atol=1e-13)
        assert np.max(np.abs(batched[0] - batched[1])) > 0.1


def test_vmap_over_every_leaf_equals_per_scenario_calls():
    scenarios = [
        (
            lambda a, b, s: RandomPiecewiseConstant(amplitude=a, hold=b, seed=s),
            ([1.0, 2.0, 3.0], [0.01, 0.1, 0.5], [0, 1, 2]),
        ),
        (
            lambda a, b, s: BandLimitedNoise(amplitude=a, cutoff=b, seed=s, components=3),
            ([1.0, 2.0, 3.0], [1.0, 5.0, 20.0], [4, 5, 6]),
        ),
        (
            lambda a, b, s: SinusoidalDisturbance(
                amplitude=a, frequency=b, phase=0.1 * jnp.asarray(s).astype(float)
            ),
            ([1.0, 2.0, 3.0], [0.5, 1.0, 2.0], [0, 1, 2]),
        ),
        (
            lambda a, b, s: StepDisturbance(
                amplitude=-a, start=b, duration=1.0 + jnp.asarray(s).astype(float)
            ),
            ([1.0, 2.0, 3.0], [0.5, 1.0, 2.0], [0, 1, 2]),
        ),
    ]
    times = TIMES[::20]
    for build, (a, b, s) in scenarios:
        batch = build(jnp.array(a), jnp.array(b), jnp.array(s))
        values = jax.vmap(lambda d, times=times: _values(d, times))(batch)
        bounds = jax.vmap(lambda d: d.bound())(batch)
        for i in range(3):
            single = build(a[i], b[i], s[i])
            np.testing.assert_allclose(values[i], _signal(single, times), rtol=0, atol=1e-14)
            assert float(bounds[i]) == float(single.bound())


def test_seed_is_an_int32_leaf():
    d = RandomPiecewiseConstant(seed=np.int64(9))
    assert d.seed.dtype == jnp.int32 and d.seed.shape == ()
    assert BandLimitedNoise(seed=jnp.array([1, 2])).seed.dtype == jnp.int32


# --- jit and grad -------------------------------------------------------------------------


def test_jit_equals_eager():
    for d in _examples():
        compiled = jax.jit(lambda d, t: d(t, X))
        filtered = eqx.filter_jit(lambda d, t: d(t, X))
        t = 2.3
        # (XLA may fuse the sum of sinusoids differently: equal to rounding)
        eager = pytest.approx(float(d(t, X)), rel=1e-12, abs=1e-13)
        assert float(compiled(d, t)) == eager
        assert float(filtered(d, t)) == eager
        assert float(compiled(d, 9.99)) == pytest.approx(float(d(9.99, X)), abs=1e-13)


def test_grad_of_sine_with_respect_to_amplitude_is_the_sine():
    def psi(amplitude, t):
        return SinusoidalDisturbance(amplitude=amplitude, frequency=1.3, phase=0.4)(t, X)

    for t in (0.0, 0.1, 0.77, 5.0):
        grad = jax.grad(psi)(2.0, t)
        assert float(grad) == pytest.approx(math.sin(2 * math.pi * 1.3 * t + 0.4), abs=1e-14)


def test_grad_with_respect_to_the_module_leaves():
    t = 0.77
    sine = SinusoidalDisturbance(amplitude=2.0, frequency=1.3, phase=0.4)
    grads = jax.grad(lambda d: d(t, X))(sine)
    angle = 2 * math.pi * 1.3 * t + 0.4
    assert float(grads.amplitude) == pytest.approx(math.sin(angle), abs=1e-14)
    assert float(grads.frequency) == pytest.approx(2.0 * math.cos(angle) * 2 * math.pi * t)
    assert float(grads.phase) == pytest.approx(2.0 * math.cos(angle))
    # the seeded ones carry an int leaf: filter_grad differentiates the float leaves only
    staircase = RandomPiecewiseConstant(amplitude=5.0, hold=0.25, seed=7)
    grads = eqx.filter_grad(lambda d: d(t, X))(staircase)
    assert float(grads.amplitude) == pytest.approx(float(staircase.level(3)), abs=1e-15)
    noise = BandLimitedNoise(amplitude=4.0, seed=1)
    grads = eqx.filter_grad(lambda d: d(t, X))(noise)
    assert float(grads.amplitude) == pytest.approx(float(noise(t, X)) / 4.0, rel=1e-12)


# --- sums ---------------------------------------------------------------------------------


def test_sum_adds_values_and_bounds():
    a = SinusoidalDisturbance(amplitude=2.0, frequency=1.3)
    b = StepDisturbance(amplitude=-0.5, start=1.0)
    c = RandomPiecewiseConstant(amplitude=0.25, seed=2)
    total = a + b + c
    assert isinstance(total, DisturbanceSum)
    assert total.terms == (a, b, c)  # flattened, in order
    np.testing.assert_allclose(
        _signal(total), _signal(a) + _signal(b) + _signal(c), rtol=0, atol=1e-14
    )
    assert float(total.bound()) == 2.75
    nested = (a + b) + (c + NoDisturbance())
    assert len(nested.terms) == 4


def test_sum_checks_its_terms():
    with pytest.raises(ValueError, match=r"terms = \(\) is not allowed"):
        DisturbanceSum(())
    with pytest.raises(TypeError, match=r"terms\[1\] = 3.0 is not allowed"):
        DisturbanceSum((NoDisturbance(), 3.0))  # pyright: ignore[reportArgumentType]
    with pytest.raises(TypeError):
        _ = SinusoidalDisturbance() + 1.0


# --- bad constructor values ---------------------------------------------------------------


def _refused(name, value, allowed=""):
    return rf"{re.escape(name)} = {re.escape(repr(value))} is not allowed: .*{re.escape(allowed)}"


@pytest.mark.parametrize(
    "build, pattern",
    [
        (lambda: SinusoidalDisturbance(amplitude=-1.0), _refused("amplitude", -1.0, "[0, inf)")),
        (lambda: SinusoidalDisturbance(frequency=-2.0), _refused("frequency", -2.0, "[0, inf)")),
        (lambda: SinusoidalDisturbance(phase=math.nan), _refused("phase", math.nan)),
        (lambda: SinusoidalDisturbance(amplitude="big"), _refused("amplitude", "big")),
        (lambda: StepDisturbance(duration=0.0), _refused("duration", 0.0, "(0, inf]")),
        (lambda: StepDisturbance(duration=-1.0), _refused("duration", -1.0, "(0, inf]")),
        (lambda: StepDisturbance(start=math.inf), _refused("start", math.inf)),
        (lambda: StepDisturbance(amplitude=math.nan), _refused("amplitude", math.nan)),
        (lambda: RandomPiecewiseConstant(hold=0.0), _refused("hold", 0.0, "(0, inf)")),
        (lambda: RandomPiecewiseConstant(hold=-0.1), _refused("hold", -0.1, "(0, inf)")),
        (lambda: RandomPiecewiseConstant(amplitude=-1.0), _refused("amplitude", -1.0)),
        (lambda: RandomPiecewiseConstant(seed=1.5), _refused("seed", 1.5, "seed must be an")),
        (lambda: RandomPiecewiseConstant(seed=2.0), _refused("seed", 2.0)),
        (lambda: RandomPiecewiseConstant(seed=True), _refused("seed", True)),
        (lambda: RandomPiecewiseConstant(seed="3"), _refused("seed", "3")),
        (lambda: RandomPiecewiseConstant(seed=-1), _refused("seed", -1)),
        (lambda: RandomPiecewiseConstant(seed=2**31), _refused("seed", 2**31)),
        (lambda: BandLimitedNoise(cutoff=0.0), _refused("cutoff", 0.0, "(0, inf)")),
        (lambda: BandLimitedNoise(cutoff=-5.0), _refused("cutoff", -5.0, "(0, inf)")),
        (lambda: BandLimitedNoise(components=0), _refused("components", 0, "components must")),
        (lambda: BandLimitedNoise(components=2.5), _refused("components", 2.5)),  # pyright: ignore[reportArgumentType]
        (lambda: BandLimitedNoise(components=True), _refused("components", True)),
        (lambda: BandLimitedNoise(seed=1.5), _refused("seed", 1.5)),
    ],
)
def test_bad_constructor_values_are_refused_by_name(build, pattern):
    with pytest.raises(ValueError, match=pattern):
        build()


def test_float_seed_refused_inside_vmap():
    with pytest.raises(ValueError, match=r"seed = .* is not allowed"):
        jax.vmap(lambda s: RandomPiecewiseConstant(seed=s)(0.0, X))(jnp.array([1.0, 2.0]))


# --- the --disturbance parser -------------------------------------------------------------


def _same(a, b) -> bool:
    return type(a) is type(b) and bool(eqx.tree_equal(a, b))


def test_disturbances_registry():
    assert DISTURBANCES == {
        "sine": SinusoidalDisturbance,
        "step": StepDisturbance,
        "random": RandomPiecewiseConstant,
        "noise": BandLimitedNoise,
    }


@pytest.mark.parametrize(
    "spec, friction, expected",
    [
        ("friction", True, NoDisturbance()),
        ("none", False, NoDisturbance()),
        (
            "friction+sine:amplitude=10,frequency=2",
            True,
            SinusoidalDisturbance(amplitude=10, frequency=2),
        ),
        (
            "sine:amplitude=3+step:amplitude=-1,start=0.5",
            False,
            DisturbanceSum(
                (SinusoidalDisturbance(amplitude=3), StepDisturbance(amplitude=-1, start=0.5))
            ),
        ),
        ("sine", False, SinusoidalDisturbance()),
        (
            " random : amplitude = 2 , seed = 5 , hold=0.05 + friction ",
            True,
            RandomPiecewiseConstant(amplitude=2.0, hold=0.05, seed=5),
        ),
        (
            "noise:amplitude=1e+1,cutoff=2.5E+0,components=3,seed=8",
            False,
            BandLimitedNoise(amplitude=10.0, cutoff=2.5, seed=8, components=3),
        ),
        ("step:amplitude=+4,duration=inf", False, StepDisturbance(amplitude=4.0)),
        (
            "sine:phase=-1.5+sine:frequency=3",
            False,
            DisturbanceSum(
                (SinusoidalDisturbance(phase=-1.5), SinusoidalDisturbance(frequency=3.0))
            ),
        ),
    ],
)
def test_parse_disturbance(spec, friction, expected):
    got_friction, got = parse_disturbance(spec)
    assert got_friction is friction
    assert _same(got, expected), got


def test_parsed_static_field_is_an_int():
    _, noise = parse_disturbance("noise:components=3")
    assert isinstance(noise, BandLimitedNoise)
    assert type(noise.components) is int and noise.components == 3


@pytest.mark.parametrize(
    "spec, pattern",
    [
        ("sin", r"term 'sin' is not allowed.*\['friction', 'noise', 'none', 'random', 'sine',"),
        ("friction+wind:amplitude=1", r"term 'wind' is not allowed.*use one of"),
        (
            "sine:amp=3",
            r"amp is not a parameter of term 'sine': its parameters are "
            r"\['amplitude', 'frequency', 'phase'\]",
        ),
        ("random:components=3", r"components is not a parameter of term 'random'.*'seed'\]"),
        ("sine:amplitude=abc", r"amplitude = 'abc' is not allowed.*amplitude must be a number"),
        ("step:start=1s", r"start = '1s' is not allowed.*start must be a number"),
        ("none+sine", r"'none' cannot be combined"),
        ("friction+none", r"'none' cannot be combined"),
        ("", r"empty term"),
        ("sine++step", r"empty term"),
        ("+sine", r"empty term"),
        ("sine+", r"empty term"),
        ("sine:amplitude=1,amplitude=2", r"amplitude is given twice in term"),
        ("sine:amplitude", r"amplitude is not allowed without a value.*amplitude=VALUE"),
        ("sine:amplitude=", r"amplitude is not allowed without a value"),
        ("sine:", r"':' must be followed by key=value"),
        ("sine:amplitude=1,", r"empty parameter"),
        (":amplitude=1", r"has no name"),
        ("friction:amplitude=1", r"friction takes no parameters"),
        ("none:seed=1", r"none takes no parameters"),
        ("friction+friction", r"'friction' is given twice"),
        ("sine:amplitude=-1", _refused("amplitude", -1.0, "amplitude must lie in [0, inf)")),
        ("random:seed=1.5", _refused("seed", 1.5, "seed must be an integer")),
        ("random:hold=0", _refused("hold", 0.0, "hold must lie in (0, inf)")),
        ("noise:cutoff=-1", _refused("cutoff", -1.0)),
        ("noise:components=0", _refused("components", 0, "components must be >= 1")),
        ("noise:components=2.5", _refused("components", 2.5, "components must be an integer")),
        ("step:duration=0", _refused("duration", 0.0, "duration must lie in (0, inf]")),
        ("sine:phase=nan", _refused("phase", math.nan, "phase must be finite")),
    ],
)
def test_parse_disturbance_errors(spec, pattern):
    with pytest.raises(ValueError, match=pattern):
        parse_disturbance(spec)


def test_parse_error_from_a_class_names_the_term():
    with pytest.raises(ValueError, match=r"^term 'random:seed=1.5': seed = 1.5 is not allowed"):
        parse_disturbance("friction+random:seed=1.5")


def test_parse_disturbance_refuses_a_non_string():
    with pytest.raises(ValueError, match=r"spec = 3 is not allowed: spec must be a string"):
        parse_disturbance(3)  # pyright: ignore[reportArgumentType]


# --- description and printing ---------------------------------------------------------------


def test_describe_disturbance():
    _, d = parse_disturbance("sine:amplitude=3+random:seed=4,hold=0.5+noise:components=3")
    description = describe_disturbance(d)
    assert json.loads(json.dumps(description)) == description
    assert description == {
        "class": "DisturbanceSum",
        "terms": [
            {
                "class": "SinusoidalDisturbance",
                "amplitude": 3.0,
                "frequency": 1.0,
                "phase": 0.0,
                "bound": 3.0,
            },
            {
                "class": "RandomPiecewiseConstant",
                "amplitude": 1.0,
                "hold": 0.5,
                "seed": 4,
                "bound": 1.0,
            },
            {
                "class": "BandLimitedNoise",
                "amplitude": 1.0,
                "cutoff": 10.0,
                "seed": 0,
                "components": 3,
                "bound": 1.0,
            },
        ],
        "bound": 5.0,
    }
    assert describe_disturbance(StepDisturbance())["duration"] == math.inf
    with pytest.raises(TypeError, match="disturbance = 'sine' is not allowed"):
        describe_disturbance("sine")  # pyright: ignore[reportArgumentType]


def test_print_shows_the_leaves():
    text = str(SinusoidalDisturbance() + RandomPiecewiseConstant())
    assert "DisturbanceSum(" in text
    assert "SinusoidalDisturbance(amplitude=f64[], frequency=f64[], phase=f64[])" in text
    assert "RandomPiecewiseConstant(amplitude=f64[], hold=f64[], seed=i32[])" in text
