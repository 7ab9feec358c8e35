"""The inverse problems: the λ-inverse (Problem III, paper Sec 6; :mod:`.lam`), the director
inverse (Sec 8; :mod:`.director`), siblings under one solve strategy (:mod:`.strategy`), with
what they share (:mod:`.common`), the conformal start (:mod:`.conformal`), the axisymmetric
reference (:mod:`.axisym`), the flat sheet of a solution (:mod:`.flat`) and the shape design
whose activation from flat is the target (:mod:`.shape`, programmed curvature b̄)."""
from . import axisym, conformal
from .common import (
    START_KINDS,
    ConformalStartError,
    InverseInputError,
    InverseOptions,
    InverseResult,
    Pin,
    SolvedCriteria,
    plane_projection,
    ws_statistics,
)
from .director import REPRESENTATIONS, DirectorProblem, DirectorResult, solve_director
from .flat import CarriedPattern, FlatSheet, carry_pattern, flat_sheet
from .lam import LAM_BOUND_PENALTY, InverseProblem, solve
from .shape import (
    LEVERS,
    REFINE_GOAL,
    REFINE_ITERATIONS,
    SOLVED_RMS,
    EquilibriumSensitivity,
    ShapeInputError,
    ShapeResult,
    check_sheet,
    flex_analysis,
    refine_lam,
    second_form_on,
    shape_sheet,
    solve_shape,
    target_distance,
)
from .strategy import (
    AGREE,
    COARSE_CELLS,
    GAMMA_STEPS,
    INERTIA_STEP,
    LEVEL_FACTOR,
    OPPOSITE_STEP,
    SADDLE_TRIES,
    SEQUENCE_ABOVE,
    SERIAL_LEVELS_BELOW,
    SHIFT,
    SPREAD_WARN,
    InverseStrategy,
    sequence_levels,
)

__all__ = [
    "solve", "solve_director", "InverseProblem", "DirectorProblem", "InverseStrategy",
    "InverseOptions", "START_KINDS", "Pin", "SolvedCriteria",
    "InverseResult", "DirectorResult", "InverseInputError", "ConformalStartError",
    "ws_statistics", "plane_projection", "FlatSheet", "flat_sheet", "CarriedPattern",
    "carry_pattern", "REPRESENTATIONS", "LAM_BOUND_PENALTY", "AGREE", "COARSE_CELLS",
    "GAMMA_STEPS", "LEVEL_FACTOR", "OPPOSITE_STEP", "SADDLE_TRIES", "SEQUENCE_ABOVE", "SHIFT",
    "SERIAL_LEVELS_BELOW", "INERTIA_STEP",
    "SPREAD_WARN", "sequence_levels", "axisym", "conformal",
    "solve_shape", "ShapeResult", "ShapeInputError", "LEVERS", "SOLVED_RMS", "second_form_on",
    "shape_sheet", "check_sheet", "target_distance", "flex_analysis", "refine_lam",
    "EquilibriumSensitivity", "REFINE_GOAL", "REFINE_ITERATIONS",
]
