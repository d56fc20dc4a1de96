"""pmbc.tuning -- CasADi optimisers that pick g, r_c and alpha (imports model only)."""

from .compare import DesignRow, compare_designs
from .cotune import CotuneResult, CotuneSpec
from .pareto import ParetoFront, ParetoPoint, pareto_front
from .optimise import OptimaSpread, SolverStats, StartOutcome, TuningError, TuningResult, tune, tune_robust
from .shaping import ShapingError, ShapingResult, ShapingSpec, ShapingVerification, design_shaping, verify_shaping
from .scenarios import DEFAULT_BOX, ScenarioBox, ScenarioSet, scenario_box
from .spec import OBJECTIVES, TuningSpec
from .verify import ConstraintCheck, Verification

__all__ = [
    "TuningSpec", "OBJECTIVES",
    "tune", "tune_robust", "TuningResult", "TuningError", "SolverStats", "StartOutcome", "OptimaSpread",
    "ConstraintCheck", "Verification",
    "ScenarioBox", "ScenarioSet", "scenario_box", "DEFAULT_BOX",
    "compare_designs", "DesignRow",
    "ShapingSpec", "ShapingResult", "ShapingError", "ShapingVerification", "design_shaping", "verify_shaping",
    "CotuneSpec", "CotuneResult", "pareto_front", "ParetoFront", "ParetoPoint",
]
