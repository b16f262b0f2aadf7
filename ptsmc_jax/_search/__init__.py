"""Search methods (``init / ask / tell``) and the one search loop."""

from ._methods import (
    CMAES as CMAES,
    FINITE_WORST as FINITE_WORST,
    METHODS as METHODS,
    AbstractSearch as AbstractSearch,
    GradientAscent as GradientAscent,
    Hybrid as Hybrid,
    RandomSearch as RandomSearch,
    SearchRun as SearchRun,
    make_method as make_method,
    run_search as run_search,
    unit_points as unit_points,
)
