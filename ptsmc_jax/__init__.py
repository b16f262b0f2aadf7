"""ptsmc_jax: predefined-time sliding mode control in JAX.

The public names below are imported on first use (PEP 562 ``__getattr__``), so that importing
the package, and with it the ``ptsmc`` command line's ``--help``, does not start JAX. The one
list of names is the ``TYPE_CHECKING`` block: type checkers and the docs read it as ordinary
imports, and `__getattr__` reads the module each name comes from out of it.
"""

import ast
import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ._execute import (
        AbstractProgress as AbstractProgress,
        CallbackProgress as CallbackProgress,
        Devices as Devices,
        NoProgress as NoProgress,
        TextProgress as TextProgress,
        Workers as Workers,
        enable_compilation_cache as enable_compilation_cache,
    )
    from ._loop._closed_loop import (
        ClosedLoop as ClosedLoop,
        ClosedLoopState as ClosedLoopState,
        Held as Held,
        Observation as Observation,
    )
    from ._loop._describe import predefined_bound as predefined_bound
    from ._loop._integrate import (
        Metrics as Metrics,
        Rollout as Rollout,
        RolloutResult as RolloutResult,
        integrate as integrate,
    )
    from ._loop._metrics import metrics_from_signals as metrics_from_signals
    from ._loop._options import RolloutOptions as RolloutOptions
    from ._loop._paper import (
        PAPER_INITIAL_STATE as PAPER_INITIAL_STATE,
        paper_example as paper_example,
    )
    from ._loop._params import (
        declared_parameters as declared_parameters,
        get_parameters as get_parameters,
        load_parameters as load_parameters,
        parameter_names as parameter_names,
        resolve_lower_bounds as resolve_lower_bounds,
        save_parameters as save_parameters,
        switching_gain_name as switching_gain_name,
        with_parameters as with_parameters,
    )
    from ._loop._simulate import Response as Response, simulate as simulate
    from ._loop._smoothing import smooth_surrogate as smooth_surrogate
    from ._physics._adaptation import (
        GradientAdaptation as GradientAdaptation,
        enn_adaptation as enn_adaptation,
        mlp_adaptation as mlp_adaptation,
        rbf_adaptation as rbf_adaptation,
    )
    from ._physics._approximator import (
        AbstractApproximator as AbstractApproximator,
        EmotionalNN as EmotionalNN,
        ExactModel as ExactModel,
        MLPApproximator as MLPApproximator,
        RBFNetwork as RBFNetwork,
        ZeroApproximator as ZeroApproximator,
        gaussian_basis as gaussian_basis,
    )
    from ._physics._constraints import (
        ABOVE_ONE as ABOVE_ONE,
        POSITIVE as POSITIVE,
        UNIT_INTERVAL as UNIT_INTERVAL,
        Constraint as Constraint,
        ParameterInfo as ParameterInfo,
        above as above,
        parameter as parameter,
    )
    from ._physics._controller import (
        AbstractController as AbstractController,
        ControlOutput as ControlOutput,
        PrescribedTimeController as PrescribedTimeController,
        SlidingModeController as SlidingModeController,
        TerminalSlidingModeController as TerminalSlidingModeController,
        finite_time_smc as finite_time_smc,
        fixed_time_smc as fixed_time_smc,
        linear_smc as linear_smc,
        prescribed_gain as prescribed_gain,
        prescribed_time_smc as prescribed_time_smc,
        ptntsmc as ptntsmc,
    )
    from ._physics._disturbance import (
        AbstractDisturbance as AbstractDisturbance,
        BandLimitedNoise as BandLimitedNoise,
        DisturbanceSum as DisturbanceSum,
        NoDisturbance as NoDisturbance,
        RandomPiecewiseConstant as RandomPiecewiseConstant,
        SinusoidalDisturbance as SinusoidalDisturbance,
        StepDisturbance as StepDisturbance,
        parse_disturbance as parse_disturbance,
    )
    from ._physics._friction import (
        AbstractFriction as AbstractFriction,
        NoFriction as NoFriction,
        SmoothStribeckFriction as SmoothStribeckFriction,
        StribeckFriction as StribeckFriction,
    )
    from ._physics._functions import (
        AbstractSwitching as AbstractSwitching,
        HardSign as HardSign,
        SmoothSign as SmoothSign,
        abs_power as abs_power,
        saturated_singular_product as saturated_singular_product,
        saturation as saturation,
        signed_power as signed_power,
    )
    from ._physics._implementation import Actuator as Actuator, SampledData as SampledData
    from ._physics._implicit import implicit_reaching_term as implicit_reaching_term
    from ._physics._laws import (
        AbstractPredefinedTimeLaw as AbstractPredefinedTimeLaw,
        AldanaLopezLaw as AldanaLopezLaw,
        ArctanLaw as ArctanLaw,
        ExponentialLaw as ExponentialLaw,
        FixedTimeLaw as FixedTimeLaw,
        GammaLaw as GammaLaw,
        LawSlope as LawSlope,
        RationalLaw as RationalLaw,
    )
    from ._physics._manipulator import (
        AbstractManipulator as AbstractManipulator,
        LumpedTwoLinkArm as LumpedTwoLinkArm,
        ManipulatorPlant as ManipulatorPlant,
        TwoLinkArm as TwoLinkArm,
    )
    from ._physics._plant import (
        AbstractPlant as AbstractPlant,
        FunctionPlant as FunctionPlant,
        SingleJointArm as SingleJointArm,
    )
    from ._physics._predefined_time import (
        predefined_time_flow as predefined_time_flow,
        predefined_time_gain as predefined_time_gain,
        predefined_time_law as predefined_time_law,
        predefined_time_law_slope as predefined_time_law_slope,
        predefined_time_settling_time as predefined_time_settling_time,
    )
    from ._physics._reaching import (
        AbstractReachingLaw as AbstractReachingLaw,
        ConstantRateReachingLaw as ConstantRateReachingLaw,
        FixedTimeReachingLaw as FixedTimeReachingLaw,
        LawReachingLaw as LawReachingLaw,
        PredefinedTimeReachingLaw as PredefinedTimeReachingLaw,
    )
    from ._physics._reference import (
        AbstractReference as AbstractReference,
        ConstantReference as ConstantReference,
        ReferenceSample as ReferenceSample,
        SinusoidalReference as SinusoidalReference,
    )
    from ._physics._surface import (
        AbstractSurface as AbstractSurface,
        FixedTimeSurface as FixedTimeSurface,
        LawSurface as LawSurface,
        LinearSurface as LinearSurface,
        PredefinedTimeSurface as PredefinedTimeSurface,
        SurfaceRate as SurfaceRate,
    )
    from ._scenarios._samplers import (
        AbstractSampler as AbstractSampler,
        BoxSampler as BoxSampler,
        FixedState as FixedState,
        GridSampler as GridSampler,
        LogRadiusSampler as LogRadiusSampler,
    )
    from ._scenarios._scenario import (
        ParameterRange as ParameterRange,
        ParameterSampler as ParameterSampler,
        Scenario as Scenario,
        ScenarioSampler as ScenarioSampler,
        apply_scenario as apply_scenario,
        leaf_paths as leaf_paths,
        parse_range as parse_range,
        scenario_from_record as scenario_from_record,
        scenario_record as scenario_record,
        set_leaves as set_leaves,
        with_nominal_model as with_nominal_model,
    )
    from ._search._cmaes import CMAES as CMAES
    from ._search._descent import Descent as Descent
    from ._search._gradient_ascent import GradientAscent as GradientAscent
    from ._search._hybrid import Hybrid as Hybrid
    from ._search._iterate import AbstractSearch as AbstractSearch
    from ._search._nelder_mead import NelderMead as NelderMead
    from ._search._random import RandomSearch as RandomSearch
    from ._workflows._risk import cvar_weights as cvar_weights, risk_value as risk_value
    from ._workflows._sweep import (
        SweepResult as SweepResult,
        largest_settling_time_by_decade as largest_settling_time_by_decade,
        load_sweep as load_sweep,
        sweep as sweep,
    )
    from ._workflows._tune import tune as tune
    from ._workflows._tune_config import (
        AdversarialConfig as AdversarialConfig,
        LossTerms as LossTerms,
        TuneConfig as TuneConfig,
        TuningLoss as TuningLoss,
    )
    from ._workflows._tune_result import TuneResult as TuneResult
    from ._workflows._tuning_loss import (
        TrajectoryEvaluation as TrajectoryEvaluation,
        evaluate_gains as evaluate_gains,
    )
    from ._workflows._worst_case import (
        SearchSpace as SearchSpace,
        WorstCaseResult as WorstCaseResult,
        worst_case as worst_case,
    )

__version__ = "0.1.0"


def _exports() -> dict[str, str]:
    """Public name -> private module, from this file's ``TYPE_CHECKING`` imports."""
    tree = ast.parse(Path(__file__).read_text())
    names: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
            for alias in node.names:
                names[alias.asname or alias.name] = node.module
    return names


_EXPORTS = _exports()
__all__ = sorted(_EXPORTS)  # pyright: ignore[reportUnsupportedDunderAll]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'ptsmc_jax' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later look-ups do not come back here
    return value


def __dir__() -> list[str]:
    return sorted({*_EXPORTS, "__version__"})
