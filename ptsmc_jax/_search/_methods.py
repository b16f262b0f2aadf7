"""The search methods by name: what ``worst_case(method="...")`` and ``ptsmc worst-case
--method`` build (`tune` names its own, `ptsmc_jax._workflows._tune_methods`)."""

from .._core._names import SEARCH_METHODS
from ._cmaes import CMAES
from ._descent import Descent
from ._gradient_ascent import GradientAscent
from ._hybrid import Hybrid
from ._iterate import AbstractSearch
from ._nelder_mead import NelderMead
from ._random import RandomSearch

METHODS = SEARCH_METHODS


def make_method(
    name: str, *, budget: int, batch_size: int, time_limit: float | None = None
) -> AbstractSearch:
    """The method called ``name`` over the unit cube, with ``batch_size`` candidates per
    batch where a method has batches (Nelder-Mead and descent evaluate one point at a time
    and stop when the ``budget`` is spent). ``time_limit``: the search's, which splits
    `Hybrid`'s stages by wall time too (the others only stop at it)."""
    if name == "random":
        return RandomSearch(batch_size=batch_size)
    if name == "sobol":
        return RandomSearch(batch_size=batch_size, design="sobol")
    if name == "cmaes":
        return CMAES(population_size=max(2, batch_size))
    if name == "gradient":
        return GradientAscent(starts=batch_size)
    if name == "hybrid":
        return Hybrid(budget=budget, batch_size=max(2, batch_size), time_limit=time_limit)
    if name == "nelder-mead":
        return NelderMead(unit_cube=True)
    if name == "descent":
        return Descent(steps=max(budget // 2, 1), unit_cube=True)
    raise ValueError(f"method = {name!r} is not allowed: use one of {', '.join(METHODS)}")
