"""Scenes: one declarative case in a TOML file, built with only what it needs, run to one folder.

A scene names a target (an analytic family with parameters, or a user's surface mesh), a
director (named, with parameters, or per-cell / sampled data from a file), the material (ν, Λ,
Γ), the flat domain and mesh size, what to solve, the solver options and the outputs::

    name = "cone"
    solve = ["inverse", "activate"]      # or "revolution", "inverse", "activate", "relax"
    [material]
    nu = 0.5
    Lambda = 0.85
    [target]
    kind = "cone"                        # cone | twister | paraboloid | sphere_cap | file
    [director]
    name = "azimuthal"
    [domain]
    n_triangles = 2000
    [output]
    lambda_grid = 200

:func:`load` validates a file into a :class:`Scene` (an unknown key, a wrong type, a missing
file or an unknown name is a :class:`SceneError` naming it and listing what is allowed);
:func:`run` executes it and writes ``summary.json``, XDMF, PNGs, ``lambda_grid.csv``/``.png``
and (forward runs) ``positions.npz`` into one folder. Families (``[family] values = [...]``)
write each finished member atomically under ``members/<parameter>=<value>/``; a rerun skips
finished members. See ``docs/scenes.md`` for every key.

Building only what is needed: the target mesh only for "inverse" (and its chain), the pin
penalty only with ``[inverse] pin = true``, the shell only for "activate"/"relax", no
finite-element objects at all for "revolution"; ``summary.json`` lists what was built.

The package's modules: :mod:`.schema` (the sections, validation, reading a scene),
:mod:`.build` (what a scene builds), :mod:`.store` (manifests, fingerprints, member folders,
atomic runs), :mod:`.report` (verdicts, tables, ``show``, ``check``), :mod:`.chains`
(:func:`run`, the inverse and revolution chains), :mod:`.forward` (activation, relaxation, the
design check, their outputs); they share the names each defines without a leading underscore
(the package's internal interface). ``__all__`` below is the public API; the bundled scenes
are the TOML files of ``bundled/`` (:func:`bundled`, :func:`find`).
"""
from .build import Progress, build_director, build_target, versions, write_lambda_grid
from .chains import RunContext, run
from .report import chain_description, check_inputs, describe, inverse_solved, show
from .schema import (
                     ACTIVATE_LAMS,
                     DESIGN_DIRECTORS,
                     DOMAIN_SHAPES,
                     FORWARD_FAMILY,
                     POSITIONS_FORMATS,
                     RENAMED_KEYS,
                     REV_DIRECTORS,
                     REV_PROTOCOLS,
                     SHAPE_LEVERS,
                     SOLVE_CHAINS,
                     STOP_ENV,
                     TARGET_KINDS,
                     ActivateSpec,
                     DirectorSpec,
                     DomainSpec,
                     FamilySpec,
                     InverseSpec,
                     Material,
                     OutputSpec,
                     RelaxSpec,
                     RevolutionSpec,
                     Scene,
                     SceneError,
                     SolveFailed,
                     StopRequested,
                     TargetSpec,
                     bundled,
                     find,
                     from_dict,
                     load,
                     parse_override,
)
from .store import (
                     MANIFEST,
                     RunConflict,
                     differences,
                     fingerprint,
                     finished,
                     member_fingerprint,
                     resolved,
)

__all__ = [
    "ACTIVATE_LAMS", "ActivateSpec", "DESIGN_DIRECTORS", "DOMAIN_SHAPES", "DirectorSpec",
    "DomainSpec", "FORWARD_FAMILY", "FamilySpec", "InverseSpec", "MANIFEST", "Material",
    "OutputSpec", "POSITIONS_FORMATS", "Progress", "RENAMED_KEYS", "REV_DIRECTORS", "REV_PROTOCOLS", "RelaxSpec",
    "RevolutionSpec", "RunConflict", "RunContext", "SHAPE_LEVERS", "SOLVE_CHAINS", "STOP_ENV", "Scene",
    "SceneError", "SolveFailed", "StopRequested", "TARGET_KINDS", "TargetSpec", "build_director",
    "build_target", "bundled", "chain_description", "check_inputs", "describe", "differences",
    "find", "fingerprint", "finished", "from_dict", "inverse_solved", "load",
    "member_fingerprint", "parse_override", "resolved", "run", "show", "versions",
    "write_lambda_grid",
]
