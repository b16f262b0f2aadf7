"""The search family against references nobody here wrote: `NelderMead` in ask/tell form
proposes exactly the points of ``scipy.optimize.minimize(method="Nelder-Mead")``."""

import numpy as np
import pytest
from scipy.optimize import minimize

import ptsmc_jax as pj
from ptsmc_jax._search import run_search


def _bumpy(x: np.ndarray) -> float:
    # a kink and a plateau make every move of the simplex happen (shrinks included)
    quadratic = np.sum((x - 0.3) ** 2 * np.arange(1, x.size + 1))
    return float(quadratic + np.sin(5 * x[0]) + (0.0 if x[1] < 0.9 else 0.7))


@pytest.mark.parametrize(
    ("u0", "sigma", "iterations"),
    [((0.1, 2.0, -1.0), 0.5, 40), (tuple(np.linspace(-1, 1, 7)), 4.0, 200), ((0.0, 0.0), 0.5, 3)],
)
def test_nelder_mead_proposes_scipys_points(u0, sigma, iterations):
    u0 = np.asarray(u0)
    theirs, their_steps = [], []

    def objective(u):
        theirs.append(np.array(u))
        return _bumpy(np.asarray(u))

    simplex = np.vstack([u0, u0 + sigma * np.eye(u0.size)])
    options = {"maxiter": iterations, "xatol": 1e-12, "fatol": 1e-14, "initial_simplex": simplex}
    minimize(
        objective,
        u0,
        method="Nelder-Mead",
        callback=lambda intermediate_result: their_steps.append(len(theirs)),
        options=options,
    )
    ours, our_steps = [], []
    method = pj.NelderMead(iterations=iterations, sigma=sigma, initial=u0)

    def evaluate(candidates, with_gradient):
        ours.append(candidates[0].copy())
        value = _bumpy(candidates[0])
        return {"badness": np.array([-value]), "value": np.array([value])}

    def on_batch(generation, candidates, outputs, state):
        if method.step_finished(state):
            our_steps.append(len(ours))

    solution = run_search(method, evaluate, dims=u0.size, budget=None, on_batch=on_batch)
    np.testing.assert_array_equal(np.asarray(ours), np.asarray(theirs))
    assert our_steps == their_steps  # one tuning history row per scipy iteration
    assert solution.result == "terminated"
    assert solution.value == min(_bumpy(point) for point in theirs)


class _Clock:
    """A stand-in for ``time`` in the search loop: a batch takes ``per_batch`` seconds."""

    def __init__(self, per_batch: float):
        self.now, self.per_batch = 0.0, per_batch

    def perf_counter(self) -> float:
        return self.now


def _timed_evaluate(clock: _Clock, stages: list[str], fail_at: int | None = None):
    def evaluate(candidates, with_gradient):
        if fail_at is not None and len(stages) == fail_at:
            raise KeyboardInterrupt
        stages.append("gradient" if with_gradient else "values")
        clock.now += clock.per_batch
        value = np.sum((candidates - 0.3) ** 2, axis=1)
        outputs = {"badness": value, "value": value}
        return outputs | ({"gradient": 2 * (candidates - 0.3)} if with_gradient else {})

    return evaluate


def _stage_run(monkeypatch, method, per_batch, *, store=None, fail_at=None):
    """Run ``method`` on a clock where every batch takes ``per_batch`` s; the stage of every
    batch told and the candidates."""
    from ptsmc_jax._search import _iterate

    clock, evaluated, stages = _Clock(per_batch), [], []
    monkeypatch.setattr(_iterate, "time", clock)
    solution = run_search(
        method,
        _timed_evaluate(clock, evaluated, fail_at),
        dims=2,
        budget=100_000,
        time_limit=10.0,
        store=store,
        on_batch=lambda generation, candidates, outputs, state: stages.append(state.stage),
    )
    return stages, solution


def test_hybrid_splits_its_stages_by_the_time_limit(monkeypatch):
    pytest.importorskip("evosax")
    timed = pj.Hybrid(budget=100_000, batch_size=4, time_limit=10.0)
    stages, solution = _stage_run(monkeypatch, timed, 1.0)
    # asked at t = 0..4 s: screening (half the time); 5..7 s: CMA-ES (0.3); 8..10 s: gradient
    assert stages == ["screen"] * 5 + ["cmaes"] * 3 + ["gradient"] * 3
    assert solution.result == "time_limit"
    # without a time limit of its own, the shares are shares of the budget only
    stages, _ = _stage_run(monkeypatch, pj.Hybrid(budget=100_000, batch_size=4), 1.0)
    assert stages == ["screen"] * 11


def test_a_timed_hybrid_resumes_to_the_stages_it_ran(monkeypatch, tmp_path):
    pytest.importorskip("evosax")
    from ptsmc_jax._execute import ChunkStore

    method = pj.Hybrid(budget=100_000, batch_size=4, time_limit=10.0)
    _, reference = _stage_run(monkeypatch, method, 1.0)

    def store():
        return ChunkStore(tmp_path, record="search.json", config={}, fingerprint="f")

    with pytest.raises(KeyboardInterrupt):
        _stage_run(monkeypatch, method, 1.0, store=store(), fail_at=7)
    # resumed on a clock that does not move during the replay: the stored times decide the
    # stages of the 7 stored batches (5 screened, 2 of CMA-ES), and the clock goes on from 7 s
    stages, resumed = _stage_run(monkeypatch, method, 1.0, store=store())
    assert stages == ["screen"] * 5 + ["cmaes"] * 3 + ["gradient"] * 3
    assert resumed.stats["resumed_batches"] == 7
    np.testing.assert_array_equal(resumed.candidates, reference.candidates)
