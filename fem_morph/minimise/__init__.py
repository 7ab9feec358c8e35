"""One energy-minimisation layer for every solver in fem-morph: an :class:`EnergyProblem`
(Π, its gradient and Hessian compiled once, one direct LDLᵀ solver; :mod:`.problem`),
:func:`minimise` by Newton methods, TAO or damped dynamics (:mod:`.newton`, :mod:`.dynamics`),
:func:`solve_quadratic`, the one exact step of a quadratic energy (:mod:`.quadratic`),
saddle checks and escapes (:mod:`.saddle`), and :func:`follow_path`, the continuation driver
shared by the forward activation and by families of inverse problems (:mod:`.paths`)."""
from .condensation import Condensation, CondensationError
from .dynamics import damped_dynamics, lumped_mass
from .newton import KRYLOV_ABOVE, krylov_defaults, linear_options, minimise
from .paths import PathResult, PathStep, follow_path
from .problem import (
    LDLT_ABOVE,
    METHODS,
    EnergyProblem,
    MinimiseError,
    MinimiseOptions,
    MinimiseOptionsError,
    MinimiseResult,
    releasing,
)
from .quadratic import QuadraticEnergy, solve_quadratic
from .saddle import escape_saddle, negative_curvature, negative_direction, newton_inertia

__all__ = [
    "EnergyProblem", "MinimiseOptions", "MinimiseResult", "MinimiseError",
    "MinimiseOptionsError", "METHODS", "LDLT_ABOVE", "KRYLOV_ABOVE", "krylov_defaults",
    "linear_options", "minimise", "releasing", "damped_dynamics", "lumped_mass",
    "follow_path", "PathStep", "PathResult", "negative_curvature", "negative_direction",
    "escape_saddle", "newton_inertia", "QuadraticEnergy", "solve_quadratic", "Condensation", "CondensationError",
]
