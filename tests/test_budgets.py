"""The tuning loss's budgets (`TuningLoss.peak_control_budget`, `.chattering_budget`): a
constraint that costs nothing inside and grows outside, and a default loss that is the loss
it always was."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ptsmc_jax as pj
from ptsmc_jax._workflows._tune_config import budget_penalty

STATES = np.array([[0.5, -0.3], [-1.0, 0.8], [0.1, 0.0]])
OPTIONS = pj.RolloutOptions(t1=0.3, dt=1e-3, tolerance=1e-2)
# TuningLoss() per state on the ENN loop (discontinuous, then its smooth surrogate), computed
# in float64 with main at d603c3b, before the budgets existed.
BEFORE_BUDGETS = [
    ["0x1.4bc5078f020d0p-10", "0x1.f3b28330f4e18p-9", "0x1.6c1c4910b6bc3p-12"],
    ["0x1.4be38d2949142p-10", "0x1.f339e995468ffp-9", "0x1.662ba85b58873p-12"],
]


def _loops():
    system = pj.paper_example("ptntsmc", "enn")
    return system, pj.smooth_surrogate(system, 0.05, 2.5e-3)


def test_the_penalty_is_zero_inside_the_budget_and_grows_outside():
    values = jnp.asarray([0.0, 50.0, 99.999, 100.0, 100.5, 110.0, 200.0])
    penalty = np.asarray(budget_penalty(values, 100.0))
    assert np.all(penalty[:4] == 0.0)
    assert np.all(penalty[4:] > 0.0)
    assert np.all(np.diff(penalty[3:]) > 0.0)  # more excess, more penalty
    np.testing.assert_allclose(penalty[-1], 1.0)  # (200/100 - 1)^2
    gradient = np.asarray(jax.vmap(jax.grad(lambda v: budget_penalty(v, 100.0)))(values))
    assert np.all(gradient[:4] == 0.0)  # no pull inside, continuous at the budget
    assert np.all(gradient[4:] > 0.0)  # outside, descent lowers the value


def test_a_default_loss_is_the_loss_before_budgets_bit_for_bit():
    for system, stored in zip(_loops(), BEFORE_BUDGETS, strict=True):
        evaluation = pj.evaluate_gains(system, STATES, options=OPTIONS, loss=pj.TuningLoss())
        assert [float(v).hex() for v in np.asarray(evaluation.loss)] == stored
        assert evaluation.terms.peak_control is None
        assert "peak_control_max" not in evaluation.summary()


def test_a_default_loss_records_no_budget_fields():
    record = pj.TuneConfig().to_dict()["loss"]
    assert set(record) == {
        "itae", "effort", "chattering", "settling", "target_time", "tolerance", "sharpness",
        "hidden_chattering",
    }  # fmt: skip
    budgeted = pj.TuneConfig(loss=pj.TuningLoss(chattering_budget=3000.0))
    assert budgeted.to_dict()["loss"]["chattering_budget"] == 3000.0
    assert "peak_control_budget" not in budgeted.to_dict()["loss"]
    assert pj.TuneConfig.from_dict(budgeted.to_dict()) == budgeted


def test_budgets_cost_nothing_inside_and_the_excess_outside():
    system, _ = _loops()
    plain = pj.evaluate_gains(system, STATES, options=OPTIONS, loss=pj.TuningLoss())
    measuring = pj.TuningLoss(peak_control_budget=1e9, chattering_budget=1e9)
    wide = pj.evaluate_gains(system, STATES, options=OPTIONS, loss=measuring)
    np.testing.assert_array_equal(np.asarray(wide.loss), np.asarray(plain.loss))
    peak = np.asarray(wide.terms.peak_control)
    chattering = np.asarray(wide.terms.chattering)
    # the peak term is the metrics' max |u| of the same rollout
    for x0, value in zip(STATES, peak, strict=True):
        response = pj.simulate(
            system, jnp.asarray(x0), t1=OPTIONS.t1, dt=OPTIONS.dt, save_every=None,
            tolerance=OPTIONS.tolerance,
        )  # fmt: skip
        assert float(response.metrics.peak_control) == pytest.approx(value, rel=1e-12)
    # budgets at half the values: each state pays weight * (2 - 1)^2 per budget
    tight = dataclasses.replace(
        measuring, peak_control_budget=float(np.min(peak)) / 2, chattering_budget=1e9
    )
    excess = pj.evaluate_gains(system, STATES, options=OPTIONS, loss=tight)
    expected = tight.budget_weight * (peak / tight.peak_control_budget - 1.0) ** 2
    np.testing.assert_allclose(
        np.asarray(excess.loss) - np.asarray(plain.loss), expected, rtol=1e-9
    )
    tight = dataclasses.replace(measuring, peak_control_budget=1e9, chattering_budget=1.0)
    excess = pj.evaluate_gains(system, STATES, options=OPTIONS, loss=tight)
    expected = tight.budget_weight * (chattering - 1.0) ** 2
    np.testing.assert_allclose(
        np.asarray(excess.loss) - np.asarray(plain.loss), expected, rtol=1e-9
    )


def test_the_budget_pulls_a_gain_down_where_it_is_exceeded():
    # K multiplies the chattering of sign(s): with a chattering budget below the loop's, the
    # penalised loss rises with K on the smooth surrogate.
    _, surrogate = _loops()
    loss = pj.TuningLoss(chattering_budget=1.0, budget_weight=1e3)
    states = jnp.asarray(STATES)

    def total(k, loss):
        system = pj.with_parameters(surrogate, {"K": k})
        return jnp.mean(pj.evaluate_gains(system, states, options=OPTIONS, loss=loss).loss)

    k = float(pj.get_parameters(surrogate)["K"])
    assert total(k * 1.1, loss) > total(k, loss) > total(k * 0.9, loss)


@pytest.mark.parametrize(
    "field, value", [("peak_control_budget", 0.0), ("chattering_budget", -1.0),
                     ("budget_weight", 0.0), ("peak_control_budget", float("nan"))],
)  # fmt: skip
def test_bad_budgets_raise_naming_them(field, value):
    with pytest.raises(ValueError, match=field):
        pj.TuningLoss(**{field: value})


def test_a_peak_budget_needs_the_peak_term():
    terms = pj.LossTerms(*(jnp.zeros(()) for _ in range(5)))
    with pytest.raises(ValueError, match="peak_control"):
        pj.TuningLoss(peak_control_budget=1.0).combine(terms)


def test_the_command_line_takes_the_budgets_as_loss_fields():
    from ptsmc_jax._cli._tune import parse_loss

    values = parse_loss("peak_control_budget=60,chattering_budget=4700,budget_weight=100")
    assert values == {
        "peak_control_budget": 60.0,
        "chattering_budget": 4700.0,
        "budget_weight": 100.0,
    }
    assert pj.TuneConfig.from_dict({"loss": values}).loss == pj.TuningLoss(
        peak_control_budget=60.0, chattering_budget=4700.0, budget_weight=100.0
    )
