"""Nelder-Mead in ask/tell form: scipy's ``minimize(method="Nelder-Mead")`` step for step.

The simplex moves of scipy 1.17's ``_minimize_neldermead`` (non-adaptive coefficients
``rho = 1, chi = 2, psi = 0.5, sigma = 0.5``, the same expressions in the same order, the
same sorts), so a tuning run gives the numbers scipy gave, bit for bit (tested against scipy
itself), while the one search loop drives it: every evaluation is a batch of one, stored, and
replayed on resume.
"""

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from .._core._validation import check_positive
from ._iterate import AbstractSearch, finite_badness

_RHO, _CHI, _PSI, _SIGMA = 1, 2, 0.5, 0.5


class NelderMeadState(NamedTuple):
    sim: np.ndarray  # (n + 1, n) vertices, best first once sorted
    fsim: np.ndarray  # their losses
    phase: str  # what the pending point is: init, reflect, expand, contract, inside, shrink
    index: int  # the vertex evaluated in the init and shrink phases
    pending: np.ndarray  # the point to evaluate next
    xbar: np.ndarray  # centroid of the best n vertices
    xr: np.ndarray  # the reflected point and its loss
    fxr: float
    iterations: int  # scipy's count (1 after the initial simplex)
    finished_step: bool  # the last tell ended an iteration
    done: bool


@dataclasses.dataclass
class NelderMead(AbstractSearch):
    """Nelder-Mead minimising the negated badness from the simplex ``initial``,
    ``initial + sigma e_i`` (default ``initial``: the unit cube's centre), for at most
    ``iterations`` of scipy's iterations (``None``: until the budget is spent or the simplex
    has converged to ``xatol``, ``fatol``). ``unit_cube=True`` projects every point onto
    ``[0, 1]^d`` as scipy does with bounds ``(0, 1)`` (the worst-case search).
    """

    iterations: int | None = None
    sigma: float = 0.25
    initial: Any = None
    xatol: float = 1e-12
    fatol: float = 1e-14
    unit_cube: bool = False
    name: str = "nelder-mead"

    def __post_init__(self):
        check_positive("sigma", self.sigma)

    def _clip(self, point: np.ndarray) -> np.ndarray:
        return np.clip(point, 0.0, 1.0) if self.unit_cube else point

    def init(self, seed: int, dims: int) -> NelderMeadState:
        """The initial simplex, its first vertex pending."""
        u0 = np.full(dims, 0.5) if self.initial is None else self.initial
        u0 = np.asarray(u0, dtype=np.float64)
        simplex = np.vstack([u0, u0 + float(self.sigma) * np.eye(u0.size)])
        sim = np.asarray(np.atleast_2d(simplex).copy(), dtype=np.float64)
        if self.unit_cube:
            sim = np.clip(np.where(sim > 1.0, 2.0 - sim, sim), 0.0, 1.0)
        fsim = np.full((dims + 1,), np.inf, dtype=float)
        empty = np.zeros(dims)
        return NelderMeadState(sim, fsim, "init", 0, sim[0], empty, empty, np.inf, 0, False, False)

    def ask(self, state: NelderMeadState, generation: int):
        """The pending point, as a batch of one."""
        return np.copy(state.pending)[None, :], state

    def tell(self, state: NelderMeadState, generation, candidates, badness, gradients):
        """One evaluation: the next move of the simplex."""
        value = float(-finite_badness(badness)[0])
        sim, fsim = state.sim.copy(), state.fsim.copy()
        state = state._replace(finished_step=False)
        if state.phase == "init":
            fsim[state.index] = value
            if state.index + 1 < len(fsim):
                index = state.index + 1
                return state._replace(sim=sim, fsim=fsim, index=index, pending=sim[index])
            ind = np.argsort(fsim)
            sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
            ind = np.argsort(fsim)
            fsim, sim = np.take(fsim, ind, 0), np.take(sim, ind, 0)
            return self._iterate(state._replace(iterations=1), sim, fsim)
        if state.phase == "shrink":
            fsim[state.index] = value
            return self._shrink(state, sim, fsim, state.index + 1)
        xbar = state.xbar
        if state.phase == "reflect":
            fxr = value
            if fxr < fsim[0]:
                xe = self._clip((1 + _RHO * _CHI) * xbar - _RHO * _CHI * sim[-1])
                return state._replace(sim=sim, fsim=fsim, phase="expand", pending=xe, fxr=fxr)
            if fxr < fsim[-2]:
                sim[-1], fsim[-1] = state.xr, fxr
                return self._end_iteration(state, sim, fsim)
            if fxr < fsim[-1]:
                xc = self._clip((1 + _PSI * _RHO) * xbar - _PSI * _RHO * sim[-1])
                return state._replace(sim=sim, fsim=fsim, phase="contract", pending=xc, fxr=fxr)
            xcc = self._clip((1 - _PSI) * xbar + _PSI * sim[-1])
            return state._replace(sim=sim, fsim=fsim, phase="inside", pending=xcc, fxr=fxr)
        if state.phase == "expand":
            if value < state.fxr:
                sim[-1], fsim[-1] = state.pending, value
            else:
                sim[-1], fsim[-1] = state.xr, state.fxr
            return self._end_iteration(state, sim, fsim)
        if state.phase == "contract":
            if value <= state.fxr:
                sim[-1], fsim[-1] = state.pending, value
                return self._end_iteration(state, sim, fsim)
            return self._shrink(state, sim, fsim, 1)
        # inside contraction
        if value < fsim[-1]:
            sim[-1], fsim[-1] = state.pending, value
            return self._end_iteration(state, sim, fsim)
        return self._shrink(state, sim, fsim, 1)

    def _shrink(self, state: NelderMeadState, sim, fsim, j: int) -> NelderMeadState:
        if j >= len(fsim):
            return self._end_iteration(state, sim, fsim)
        sim[j] = self._clip(sim[0] + _SIGMA * (sim[j] - sim[0]))
        return state._replace(sim=sim, fsim=fsim, phase="shrink", index=j, pending=sim[j])

    def _end_iteration(self, state: NelderMeadState, sim, fsim) -> NelderMeadState:
        ind = np.argsort(fsim)
        sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
        state = state._replace(iterations=state.iterations + 1, finished_step=True)
        return self._iterate(state, sim, fsim)

    def _iterate(self, state: NelderMeadState, sim, fsim) -> NelderMeadState:
        """Start the next iteration with its reflection, or finish."""
        maxiter = np.inf if self.iterations is None else self.iterations
        converged = (
            np.max(np.ravel(np.abs(sim[1:] - sim[0]))) <= self.xatol
            and np.max(np.abs(fsim[0] - fsim[1:])) <= self.fatol
        )
        if not state.iterations < maxiter or converged:
            return state._replace(sim=sim, fsim=fsim, done=True)
        n = sim.shape[1]
        xbar = np.add.reduce(sim[:-1], 0) / n
        xr = self._clip((1 + _RHO) * xbar - _RHO * sim[-1])
        return state._replace(sim=sim, fsim=fsim, phase="reflect", pending=xr, xbar=xbar, xr=xr)

    def terminate(self, state: NelderMeadState) -> bool:
        """After ``iterations`` iterations, or once the simplex has converged."""
        return state.done

    def step_finished(self, state: NelderMeadState) -> bool:
        """Whether the last evaluation ended an iteration."""
        return state.finished_step
