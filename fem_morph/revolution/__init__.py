r"""Axisymmetric theory: director design (Problem I) and spatiotemporal λ(r, τ) (Problem II).

Paper Secs 4–5 (eqs. polarMetric, rho_varphi, surface of rev solution, paraboloid director 1,
DE flat to curved rev, inverse design curved to curved rev, paraboloid_director_ctoc,
DE curved to curved rev). Pure numpy/scipy; ``directors.py`` only for the UFL form of a
designed director. Every name below is imported from here (``from fem_morph import revolution
as rv; rv.paraboloid_director(...)``); the modules hold one topic each:

- :mod:`.common`: notation, the matching condition (★) both problems solve, errors, checks;
- :mod:`.closed_forms`: cones, pinned cones and conformal factors (test oracles);
- :mod:`.geodesic`: geodesic polar coordinates on an initial surface of revolution (Sec 5.2);
- :mod:`.design`: Problem I, α(r) at fixed λ = Λ (Sec 4): the paraboloid in closed form and
  its r_max, any z(ρ) by integrating (★), the azimuthal director;
- :mod:`.curved`: curved → curved, the paraboloid → paraboloid director (Sec 5.2);
- :mod:`.lambda_ode`: Problem II, the λ(r) ODE of one member, its regular centre values and
  breakdowns (Sec 5);
- :mod:`.tracking`: selection protocols, the family λ(r, τ) and the activation path
  (Fig 4c–d, Fig 5);
- :mod:`.profile`: the surface rebuilt from (α, λ) and the target metric pulled back.
"""
from __future__ import annotations

from .closed_forms import (
    cone_angle,
    cone_defect_curvature,
    conformal_factor_hyperbolic,
    conformal_factor_sphere,
    pinned_cone_lambda,
)
from .common import LambdaBreakdown, NonRegularCentreError, OutOfDomainError, RevolutionError
from .curved import paraboloid_to_paraboloid_director
from .design import (
    RevolutionDirector,
    _parab_q as _parab_q,
    azimuthal_director,
    design_director,
    paraboloid_director,
    paraboloid_r_max,
)
from .geodesic import GeodesicPolar, flat_coordinates, geodesic_polar, paraboloid_geodesic
from .lambda_ode import (
    ATOL,
    G_TOL,
    LAM_MAX,
    LAM_MIN,
    RTOL,
    Breakdown,
    LambdaSolution,
    _make_system as _make_system,
    lambda_solution,
    regular_centre_values,
    solve_lambda,
)
from .profile import Profile, pullback_target_metric, rebuild_profile
from .tracking import (
    FamilySolution,
    anchor_protocol,
    annulus_protocol,
    centre_protocol,
    lambda_path,
    paraboloid_family,
    piecewise_protocol,
    solve_family,
)

__all__ = [
    "ATOL", "G_TOL", "LAM_MAX", "LAM_MIN", "RTOL",
    "RevolutionError", "OutOfDomainError", "NonRegularCentreError", "LambdaBreakdown",
    "cone_angle", "cone_defect_curvature", "pinned_cone_lambda", "conformal_factor_hyperbolic",
    "conformal_factor_sphere",
    "GeodesicPolar", "flat_coordinates", "paraboloid_geodesic", "geodesic_polar",
    "RevolutionDirector", "paraboloid_r_max", "paraboloid_director", "design_director",
    "azimuthal_director", "paraboloid_to_paraboloid_director",
    "regular_centre_values", "Breakdown", "LambdaSolution", "lambda_solution", "solve_lambda",
    "centre_protocol", "anchor_protocol", "piecewise_protocol", "annulus_protocol",
    "paraboloid_family", "lambda_path", "FamilySolution", "solve_family",
    "Profile", "rebuild_profile", "pullback_target_metric",
]
