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
