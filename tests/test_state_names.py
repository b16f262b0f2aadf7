"""The layers above the physics name the state from the plant (`AbstractPlant.state_names`):
samplers, search spaces, scenarios, result columns, tuning's box and the command line. A plant
that names its state otherwise goes through every workflow with its own names, and the single
joint's spellings give the single joint's results bit for bit."""

from typing import Any

import jax
import numpy as np
import pytest

import ptsmc_jax as pj
from ptsmc_jax._scenarios import initial_columns
from ptsmc_jax.cli import main as cli_main

jax.config.update("jax_enable_x64", True)

OPTIONS = pj.RolloutOptions(t1=0.2, dt=1e-3)
RANGES = {"q": (-1.0, 1.0), "dq": (-2.0, 2.0)}


class RenamedArm(pj.SingleJointArm):
    """The paper's arm with its state named ``(q, dq)``."""

    @property
    def state_names(self) -> tuple[str, ...]:
        return ("q", "dq")


@pytest.fixture(scope="module")
def renamed():
    system = pj.paper_example("ptntsmc", "exact")
    arm = system.plant
    assert isinstance(arm, pj.SingleJointArm)
    plant = RenamedArm(mass=arm.mass, length=arm.length, damping=arm.damping, friction=arm.friction)
    return pj.ClosedLoop(plant, system.controller, pj.ExactModel(plant), system.adaptation)


def test_samplers_draw_any_number_of_named_components():
    box = pj.BoxSampler(ranges={"a": (0.0, 1.0), "b": (-1.0, 0.0), "c": (5.0, 6.0)})
    points = box.sample(0, np.arange(64), 64)
    assert points.shape == (64, 3)
    for j, (_, (low, high)) in enumerate(box.ranges):
        assert np.all((points[:, j] >= low) & (points[:, j] < high))
    grid = pj.GridSampler(ranges={"a": (0.0, 1.0), "b": (0.0, 2.0), "c": (0.0, 3.0)})
    cube = grid.sample(0, np.arange(27), 27)
    # every combination of the three axes once, the first component slowest
    assert len({tuple(row) for row in cube.tolist()}) == 27
    np.testing.assert_array_equal(cube[:9, 0], 0.0)
    np.testing.assert_array_equal(cube[:3, 2], [0.0, 1.5, 3.0])
    with pytest.raises(ValueError, match=r"perfect power m\^3"):
        grid.check_size(10)


def test_the_single_joint_spellings_are_the_named_ranges():
    named = pj.BoxSampler(ranges={"x1": (-2.0, 2.0), "x2": (-3.0, 3.0)})
    spelled = pj.BoxSampler(x1_range=(-2.0, 2.0))
    assert named == spelled and named.x2_range == (-3.0, 3.0)
    np.testing.assert_array_equal(
        named.sample(3, np.arange(10), 10), spelled.sample(3, np.arange(10), 10)
    )
    assert named.describe() == {
        "sampler": "box",
        "coordinates": "state",
        "x1_range": (-2.0, 2.0),
        "x2_range": (-3.0, 3.0),
    }
    with pytest.raises(ValueError, match="not allowed together"):
        pj.BoxSampler(x1_range=(0.0, 1.0), ranges={"x1": (0.0, 1.0), "x2": (0.0, 1.0)})


def test_columns_and_records_follow_the_names():
    assert initial_columns(("x1", "x2")) == (("x1_0", "x2_0"), ("e0", "edot0"))
    assert initial_columns(("q", "dq")) == (("q_0", "dq_0"), ("e_q_0", "e_dq_0"))
    record = pj.scenario_record(("q", "dq"), np.array([0.5, -1.0]), {"plant.mass": 1.5})
    assert record == {"q_0": 0.5, "dq_0": -1.0, "plant.mass": 1.5}
    x0, leaves = pj.scenario_from_record(record, ("q", "dq"))
    np.testing.assert_array_equal(x0, [0.5, -1.0])
    assert leaves == {"plant.mass": 1.5}
    with pytest.raises(ValueError, match="has no x1_0, x2_0"):
        pj.scenario_from_record(record, ("x1", "x2"))


def test_apply_scenario_turns_an_error_into_the_state(renamed):
    error = np.array([0.3, -0.2])
    scenario = pj.Scenario(jax.numpy.asarray(error), {"plant.mass": 2.0}, 0, "error")
    system, x0 = pj.apply_scenario(renamed, scenario, seeded=False)
    reference = renamed.reference(0.0)
    np.testing.assert_array_equal(x0, error + np.array([reference.position, reference.velocity]))
    assert float(system.plant.mass) == 2.0


def test_a_sampler_of_other_components_is_refused_naming_both(renamed):
    with pytest.raises(ValueError, match=r"draws the components \('x1', 'x2'\).*\('q', 'dq'\)"):
        pj.sweep(renamed, pj.BoxSampler(), n=4, options=OPTIONS, progress=False)
    with pytest.raises(ValueError, match="has 2 components"):
        pj.sweep(renamed, pj.FixedState((0.1, 0.2, 0.3)), n=4, options=OPTIONS, progress=False)


def test_sweep_and_worst_case_use_the_plants_names(renamed):
    single = pj.paper_example("ptntsmc", "exact")
    box = pj.BoxSampler(ranges=RANGES)
    result = pj.sweep(renamed, box, n=8, options=OPTIONS, progress=False)
    assert list(result.columns())[:4] == ["q_0", "dq_0", "e_q_0", "e_dq_0"]
    assert result.meta["state_names"] == ["q", "dq"]
    # the same arm under the single joint's names gives the same rows
    same = pj.sweep(
        single,
        pj.BoxSampler(x1_range=RANGES["q"], x2_range=RANGES["dq"]),
        n=8,
        options=OPTIONS,
        progress=False,
    )
    np.testing.assert_array_equal(result.settling_time, same.settling_time)
    np.testing.assert_array_equal(result.initial_states, same.initial_states)
    found = pj.worst_case(
        renamed,
        pj.ScenarioSampler(box),
        objective="settling_time",
        method="random",
        budget=8,
        batch_size=8,
        options=OPTIONS,
    )
    assert set(found.scenario) == {"q_0", "dq_0"}
    x0, _ = pj.scenario_from_record(found.scenario, renamed.state_names)
    replayed = pj.simulate(renamed, x0, t1=OPTIONS.t1, dt=OPTIONS.dt, save_every=None)
    # The located settling time is arithmetic on the samples: a few ulp apart under vmap.
    assert float(replayed.metrics.settling_time) == pytest.approx(found.value, rel=1e-14)


def test_x0_range_is_the_single_joint_box(tmp_path, capsys):
    common = ["sweep", "--approximator", "exact", "--n", "8", "--t1", "0.1", "--no-figures"]
    assert cli_main([*common, "--x1-range", "-1", "1", "--out", str(tmp_path / "a")]) == 0
    assert cli_main([*common, "--x0-range", "x1=-1:1", "--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "a" / "results.csv").read_text() == (
        tmp_path / "b" / "results.csv"
    ).read_text()
    capsys.readouterr()
    assert cli_main([*common, "--x0-range", "q=-1:1", "--out", str(tmp_path / "c")]) == 2
    assert "--x0-range q is not allowed: the plant's state components are x1, x2" in (
        capsys.readouterr().err
    )


def test_sweep_takes_the_exported_backends(renamed):
    box = pj.BoxSampler(ranges=RANGES)
    default = pj.sweep(renamed, box, n=4, options=OPTIONS, progress=False)
    given = pj.sweep(
        renamed, box, n=4, options=OPTIONS, progress=False, devices=pj.Devices(jax.devices()[:1])
    )
    np.testing.assert_array_equal(given.settling_time, default.settling_time)
    assert given.meta["device_count"] == 1


def test_worst_case_takes_the_exported_backends(renamed):
    box = pj.ScenarioSampler(pj.BoxSampler(ranges=RANGES))
    search: dict[str, Any] = dict(
        objective="settling_time", method="random", budget=8, batch_size=8
    )
    found = pj.worst_case(
        renamed, box, options=OPTIONS, devices=pj.Devices(jax.devices()[:1]), **search
    )
    assert found.value == pj.worst_case(renamed, box, options=OPTIONS, **search).value
