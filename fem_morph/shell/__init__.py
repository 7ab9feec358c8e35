"""The forward shell: a flat sheet with a programmed metric ā, activated to its 3D shape.

:mod:`.energy` the discrete shell on one mesh (:class:`Shell`: energy, pins, state) and the
bend relaxation :func:`relax`; :mod:`.koiter` Koiter's bending by quadratic patches (the
default); :mod:`.activation` the strategy that brings a flat sheet to its activated state
(:func:`activate`: λ path, thickness path, mesh sequencing, two branches, saddle escapes);
:mod:`.morphoshell` MorphoShell's input and output files. Imports run one way:
activation → energy → koiter.
"""
from . import morphoshell
from .activation import (
    AUTO_COARSEST,
    AUTO_COARSEST_KOITER,
    AUTO_LEVELS_ABOVE,
    AUTO_RATIO,
    BRANCH_MARGIN,
    BRANCH_START,
    POOR_ANGLE_DEG,
    SADDLE_ESCAPES,
    SADDLE_TRIES,
    THIN_RATIO,
    THIN_START,
    ActivationOptions,
    DesignCheck,
    activate,
    activate_path,
    auto_levels,
    auto_thickness_path,
    check_design,
)
from .energy import (
    BENDING,
    BENDINGS,
    STRETCHES,
    ActivationResult,
    RelaxOptions,
    Shell,
    ShellInputError,
    cell_lambda,
    perturbation_field,
    relax,
)

__all__ = [
    "AUTO_COARSEST", "AUTO_COARSEST_KOITER", "AUTO_LEVELS_ABOVE", "AUTO_RATIO", "BENDING",
    "BENDINGS", "BRANCH_MARGIN", "BRANCH_START", "POOR_ANGLE_DEG", "SADDLE_ESCAPES",
    "SADDLE_TRIES", "STRETCHES", "THIN_RATIO", "THIN_START", "ActivationOptions",
    "ActivationResult", "DesignCheck", "RelaxOptions", "Shell", "ShellInputError", "activate",
    "activate_path", "auto_levels", "auto_thickness_path", "cell_lambda", "check_design",
    "morphoshell", "perturbation_field", "relax",
]
