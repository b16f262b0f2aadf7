"""Search methods (``init / ask / tell / terminate``), one file each, and their one loop."""

from ._cmaes import CMAES as CMAES
from ._descent import Descent as Descent
from ._gradient_ascent import GradientAscent as GradientAscent
from ._hybrid import Hybrid as Hybrid
from ._iterate import (
    FINITE_WORST as FINITE_WORST,
    RESULTS as RESULTS,
    AbstractSearch as AbstractSearch,
    SearchRun as SearchRun,
    Solution as Solution,
    finite_badness as finite_badness,
    run_search as run_search,
    stored_batches as stored_batches,
)
from ._methods import METHODS as METHODS, make_method as make_method
from ._nelder_mead import NelderMead as NelderMead
from ._random import RandomSearch as RandomSearch, unit_points as unit_points
