"""Tests of fem_morph.revolution (paper Secs 4–5): director design, the λ(r, τ) ODE, protocols,
profile reconstruction, closed forms and error reporting. Pure numpy/scipy; < 30 s in total."""
import math

import numpy as np
import pytest
import ufl

from fem_morph import revolution as rv

LAM, NU, A = 0.8, 0.5, 1.0  # the paper's Fig 4 parameters Λ, ν, a
EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def parab():
    return rv.paraboloid_director(LAM, NU, A)


def printed_sin2(r, L=LAM, nu=NU, a=A):
    """eq. paraboloid director 1 exactly as printed."""
    return 1 / (1 - L ** (2 * (1 + nu))) * (
        1 - L ** (2 * nu) / (a**2 * r**2) * ((1 + 1.5 * L ** (1 - nu) * a**2 * r**2) ** (2 / 3) - 1))


def printed_sin2_ctoc(rho, L, nu, a_i, a_f):
    """eq. paraboloid_director_ctoc exactly as printed."""
    num = -(L ** (1 - nu) * (a_f / a_i) ** 2 * ((1 + a_i**2 * rho**2) ** 1.5 - 1) + 1) ** (2 / 3) \
        + 1 + L ** (-2 * nu) * a_f**2 * rho**2
    return num / ((L ** (-2 * nu) - L**2) * a_f**2 * rho**2)


# ---------------------------------------------------------------- Problem I


def test_paraboloid_closed_form_equals_printed_formula(parab):
    r = np.linspace(0.1, parab.r_max, 40)
    # printed form loses ~|log10(a r)|*2 digits to cancellation at small r; from r = 0.1 on its
    # round-off is < 1e-13, so 1e-12 checks the algebra of the cancellation-free rewrite
    assert np.max(np.abs(parab.sin2(r) - printed_sin2(r))) <= 1e-12


def test_paraboloid_closed_form_equals_integrated_problem_I(parab):
    num = rv.design_director(lambda p: A * np.asarray(p), LAM, NU, r_end=3.0)
    r = np.linspace(0, parab.r_max, 60)
    err = np.max(np.abs(num.sin2(r) - parab.sin2(r)))
    # ā_θθ integrated with rtol 1e-13; sin²α = (Λ^-2ν − ā_θθ/r²)/(Λ^-2ν − Λ²) magnifies that by
    # ≈ 2-3, so 1e-11 is ~30x the integration error and far below any modelling error
    assert err <= 1e-11, err
    # event location on the same ODE: limited by the event root-finder (~1e-12 relative)
    assert abs(num.r_max - parab.r_max) <= 1e-9


def test_r_max_is_the_papers_1_76(parab):
    # the paper prints r_max ≈ 1.76 (3 digits): 5e-3 is its rounding
    assert abs(parab.r_max - 1.76) < 5e-3
    # closed form (quadratic root) against root-finding on the printed formula: brentq xtol 1e-15
    from scipy.optimize import brentq
    r_root = brentq(lambda r: printed_sin2(r) - 1, 1.0, 3.0, xtol=1e-15, rtol=1e-15)
    # printed formula's round-off near r_max is ~1e-15 in sin²α, slope d sin²α/dr ~ 0.6:
    assert abs(r_root - parab.r_max) <= 1e-13
    assert abs(parab.sin2(parab.r_max) - 1) <= 10 * EPS  # α = π/2 at r_max, to round-off


def test_dsin2_analytic_matches_finite_difference(parab):
    r, h = np.array([0.05, 0.4, 1.0, 1.7]), 1e-5
    fd = (parab.sin2(r + h) - parab.sin2(r - h)) / (2 * h)
    # central difference: truncation h² |s2'''| ~ 1e-10, round-off eps/h ~ 2e-11
    assert np.max(np.abs(fd - parab.dsin2(r))) <= 1e-9


def test_ctoc_director_closed_form_vs_printed_and_integrated():
    d = rv.paraboloid_to_paraboloid_director(LAM, NU, 0.5, 1.0)
    rho = np.linspace(0.2, d.params["rho_i_max"], 30)
    r = d.initial.r_of_rho(rho)
    # the printed formula's cancellation at ρ ≥ 0.2 costs < 1e-13; 1e-12 checks the algebra
    assert np.max(np.abs(d.sin2(r) - printed_sin2_ctoc(rho, LAM, NU, 0.5, 1.0))) <= 1e-12
    num = rv.design_director(lambda p: 1.0 * np.asarray(p), LAM, NU,
                             initial_z_prime=lambda p: 0.5 * np.asarray(p), r_end=8.0)
    rr = np.linspace(0, d.r_max, 40)
    # two ODEs (geodesic ρ_i(r) at rtol 1e-13 and ā_θθ at 1e-13), magnified by ~3 in sin²α
    assert np.max(np.abs(num.sin2(rr) - d.sin2(rr))) <= 1e-10
    assert abs(num.r_max - d.r_max) <= 1e-8  # event location, ~1e-12 relative of 5.56


def test_ctoc_r_max_infinite_or_decreasing_with_milder_Lambda():
    # ā_θθ/ρ_i² → Λ^(2(1−ν)/3) (a_i/a_f)^(2/3) > Λ² when a_i/a_f > Λ^(2+ν): α never reaches π/2
    assert rv.paraboloid_to_paraboloid_director(0.7, NU, 0.5, 1.0).r_max == math.inf
    rm = [rv.paraboloid_to_paraboloid_director(L, NU, 0.5, 1.0).r_max for L in (0.8, 0.85, 0.9)]
    assert all(math.isfinite(x) for x in rm) and rm[0] > rm[1] > rm[2]  # Fig 5a's trend
    d = rv.paraboloid_to_paraboloid_director(0.85, NU, 0.5, 1.0)
    assert abs(d.sin2(d.r_max) - 1) <= 1e-12  # brentq on sin²α − 1 with xtol 1e-15


def test_director_has_a_ufl_form(parab):
    D = parab.director()
    x = ufl.SpatialCoordinate(ufl.triangle)
    e = D.psi_ufl(x)
    assert isinstance(e, ufl.core.expr.Expr)
    p = (0.3, -1.1)
    want = math.atan2(p[1], p[0]) + float(parab.alpha(math.hypot(*p)))
    assert abs(e(p) - want) <= 1e-14  # same formula in both libraries: round-off only
    assert abs(D.psi(np.array([p]))[0] - want) <= 1e-14


# ---------------------------------------------------------------- Problem II: exact members


def test_regular_centre_values_are_1_and_Lambda(parab):
    roots = rv.regular_centre_values(parab, rv.paraboloid_family(0.5), NU)
    vals = sorted(q["lam0"] for q in roots)
    assert np.allclose(vals, [LAM, 1.0], rtol=0, atol=1e-14)  # roots of a quadratic: round-off
    by = {round(q["lam0"], 6): q for q in roots}
    L = LAM ** (1 + NU)
    assert by[1.0]["unique"] and abs(by[1.0]["p"] - (1 + NU) * (1 - L) / (NU * L - 1)) < 1e-12
    assert not by[LAM]["unique"] and abs(by[LAM]["p"] - (1 + NU) * (L - 1) / (NU - L)) < 1e-12


def test_lambda_one_solves_the_flat_member(parab):
    r = np.linspace(0, parab.r_max, 200)
    lam = rv.solve_lambda(parab, rv.paraboloid_family(0.0), NU, 0, 1.0, r)
    assert np.max(np.abs(lam - 1)) <= 1e-8  # the brief's bound (measured: round-off)
    lam = rv.solve_lambda(parab, rv.paraboloid_family(0.0), NU, 0.05, 1.0, r[r >= 0.05])
    assert np.max(np.abs(lam - 1)) <= 1e-8


def test_lambda_Lambda_solves_the_design_member(parab):
    r = np.linspace(0, parab.r_max, 200)
    lam = rv.solve_lambda(parab, rv.paraboloid_family(A), NU, parab.r_max / 4, LAM, r)
    assert np.max(np.abs(lam - LAM)) <= 1e-8  # the brief's bound (measured ~2e-12)
    other = rv.paraboloid_director(0.6, 0.0, 2.0)  # another Λ, ν, a: Λ ≡ λ for τ = a
    r2 = np.linspace(0.01, other.r_max, 50)
    lam = rv.solve_lambda(other, rv.paraboloid_family(2.0), 0.0, 0.01, 0.6, r2)
    assert np.max(np.abs(lam - 0.6)) <= 1e-8


def test_printed_ode_has_a_factor_2_typo(parab):
    """λ ≡ 1 must solve the flat member: our RHS vanishes, the printed one does not."""
    r = np.array([0.3, 1.0, 1.5])
    s2, ds2 = parab.sin2(r), parab.dsin2(r)
    c2, lam, mu = 1 - s2, 1.0, 1.0
    W = 1.0  # flat member
    printed = lam / (r * (NU * c2 - mu**2 * s2)) * (-mu / W + r * (mu**2 - 1) * 0.5 * ds2
                                                     + 2 * (mu**2 * s2 + c2))
    sysm = rv._make_system(parab, rv.paraboloid_family(0.0), NU, None, None)
    ours = np.array([sysm.rhs(x, [1.0])[0] for x in r])
    assert np.max(np.abs(ours)) <= 1e-15  # exact zero up to round-off
    assert np.min(np.abs(printed)) > 0.1  # O(1): the printed equation cannot be right


def test_ctoc_exact_members():
    d = rv.paraboloid_to_paraboloid_director(LAM, NU, 0.5, 1.0)
    zi = lambda p: 0.5 * np.asarray(p)  # noqa: E731
    r = np.linspace(0.01, d.r_max, 80)
    lam = rv.solve_lambda(d, rv.paraboloid_family(0.5), NU, 0.01, 1.0, r, initial_z_prime=zi)
    assert np.max(np.abs(lam - 1)) <= 1e-8  # the initial member: no activation
    lam = rv.solve_lambda(d, rv.paraboloid_family(1.0), NU, 0.01, LAM, r, initial_z_prime=zi)
    assert np.max(np.abs(lam - LAM)) <= 1e-8  # the design member: uniform Λ


# ---------------------------------------------------------------- rebuilt surfaces


PROTOCOLS = ["centre", "anchor", "piecewise", "annulus0.01", "annulus0.05", "annulus0.1"]


def _protocol(name, d):
    if name == "centre":
        return rv.centre_protocol(1.0)
    if name == "anchor":
        return rv.anchor_protocol(d.r_max / 4, LAM)
    if name == "piecewise":
        return rv.piecewise_protocol(d.r_max / 4, LAM, 0.55)
    return rv.annulus_protocol(float(name[7:]), LAM)


@pytest.mark.parametrize("name", PROTOCOLS)
def test_every_member_rebuilds_onto_its_paraboloid(parab, name):
    prot = _protocol(name, parab)
    worst = 0.0
    for tau in (0.0, 0.35, 0.7, 1.0):
        ra, la = prot(tau)
        r = np.linspace(ra if name.startswith("annulus") else 0.0, parab.r_max, 120)
        sol = rv.lambda_solution(parab, rv.paraboloid_family(tau), NU, ra, la, r)
        assert sol.ok, sol.breakdown
        P = rv.rebuild_profile(parab, sol.lam_at, r, NU, dlam=sol.dlam_at)
        dist = P.distance_to(lambda p: 0.5 * tau * p**2)
        # 1e-8 (the brief). A flat member rebuilt from a non-uniform λ (anchor protocol, τ = 0)
        # has z' = √(round-off) ~ 1e-8: its floor is √eps · r_max ≈ 2.6e-8, used for τ = 0 only
        tol = 1e-8 if tau > 0 else math.sqrt(EPS) * parab.r_max
        assert dist <= tol, (tau, dist)
        worst = max(worst, dist if tau > 0 else 0)
    assert worst <= 1e-8


def test_rebuild_with_finite_difference_slope_is_independent_of_the_ode(parab):
    """λ' from 4th-order differences of the dense solution, not from the ODE right-hand side."""
    r = np.linspace(0, parab.r_max, 200)
    for tau in (0.3, 0.8):
        sol = rv.lambda_solution(parab, rv.paraboloid_family(tau), NU, 0, 1.0, r)
        P = rv.rebuild_profile(parab, sol.lam_at, r, NU)  # dlam=None: finite differences
        # FD error h⁴ λ⁽⁵⁾ + eps/h ≈ 1e-12, the dense output's ~1e-11: measured ≤ 6e-11
        assert P.distance_to(lambda p: 0.5 * tau * p**2) <= 1e-8


def test_ctoc_and_azimuthal_members_rebuild_onto_paraboloids():
    d = rv.paraboloid_to_paraboloid_director(0.85, NU, 0.5, 1.0)
    az = rv.azimuthal_director(d.r_max, initial=d.initial)
    zi = lambda p: 0.5 * np.asarray(p)  # noqa: E731
    eps = 0.01
    r = np.linspace(eps, d.r_max, 80)
    prot = rv.annulus_protocol(eps, 0.85, 0.5, 1.0)
    for tau in (0.7, 0.9):
        for dd in (d, az):
            ra, la = prot(tau)
            sol = rv.lambda_solution(dd, rv.paraboloid_family(tau), NU, ra, la, r,
                                     initial_z_prime=zi)
            assert sol.ok
            P = rv.rebuild_profile(dd, sol.lam_at, r, NU, dlam=sol.dlam_at)
            assert P.distance_to(lambda p: 0.5 * tau * p**2) <= 1e-8  # the brief's bound


def test_pulled_back_target_metric_equals_abar(parab):
    r = np.linspace(0.05, parab.r_max, 9)
    sol = rv.lambda_solution(parab, rv.paraboloid_family(0.6), NU, 0, 1.0,
                             np.linspace(0, parab.r_max, 50))
    a, ab = rv.pullback_target_metric(parab, sol.lam_at, sol.dlam_at, r,
                                      rv.paraboloid_family(0.6), NU)
    # entries are O(1)·r²: relative round-off of a dozen operations
    assert np.max(np.abs(a - ab) / (1 + np.abs(ab))) <= 50 * EPS
    # Problem I itself (λ = Λ, the design member)
    a, ab = rv.pullback_target_metric(parab, LAM, 0.0, r, rv.paraboloid_family(A), NU)
    assert np.max(np.abs(a - ab) / (1 + np.abs(ab))) <= 50 * EPS
    # curved → curved, geodesic polar coordinates: ā with ρ_i in place of r
    d = rv.paraboloid_to_paraboloid_director(LAM, NU, 0.5, 1.0)
    rr = np.linspace(0.1, d.r_max, 7)
    a, ab = rv.pullback_target_metric(d, LAM, 0.0, rr, rv.paraboloid_family(1.0), NU)
    assert np.max(np.abs(a - ab) / (1 + np.abs(ab))) <= 50 * EPS


# ---------------------------------------------------------------- closed forms


def test_cone_angle_and_pinned_cone():
    beta = rv.cone_angle(0.8, NU)
    assert abs(math.sin(beta) - 0.8**1.5) <= EPS
    az = rv.azimuthal_director()
    cone = lambda p: 0 * np.asarray(p) + 1 / math.tan(beta)  # noqa: E731  z' = cot β
    r = np.linspace(0.2, 2.0, 30)
    c = 0.05
    lam = rv.solve_lambda(az, cone, NU, 0.5, float(rv.pinned_cone_lambda(0.5, beta, c, NU)), r)
    # ODE at rtol 1e-11 over a factor 10 in r: 1e-9 leaves ~100x margin
    assert np.max(np.abs(lam - rv.pinned_cone_lambda(r, beta, c, NU))) <= 1e-9
    # c = 0 through the regular centre value λ(0) = sin β^(1/(1+ν)) = 0.8: uniform
    lam = rv.solve_lambda(az, cone, NU, 0, 0.8, np.linspace(0, 2, 20))
    assert np.max(np.abs(lam - 0.8)) <= 1e-12
    # the rebuilt surface is the cone: ρ/ℓ = sin β, defect 2π(1 − sin β)
    P = rv.rebuild_profile(az, 0.8, np.linspace(0, 1, 11), NU)
    ell = np.hypot(P.rho, P.z)
    k_defect = 2 * math.pi * (1 - P.rho[-1] / ell[-1])
    assert abs(k_defect - rv.cone_defect_curvature(beta)) <= 1e-12


def test_isotropic_sphere_and_hyperbolic_conformal_factors():
    az = rv.azimuthal_director()
    sphere = lambda p: np.asarray(p) / np.sqrt(1 - np.asarray(p) ** 2)  # noqa: E731
    r = np.linspace(0, 0.8, 30)
    lam = rv.solve_lambda(az, sphere, -1.0, 0, 2.0, r)  # ν = −1: any λ(0) is regular
    assert np.max(np.abs(lam - rv.conformal_factor_sphere(r))) <= 1e-9  # rtol 1e-11 ODE
    # hyperbolic disk: Gauss curvature −Δ ln λ / λ² = K by central differences, h = 1e-3:
    # truncation h² (ln λ)'''' / 12 ≲ 3e-6 relative for r ≤ 1 (it grows towards the rim 2/√|K|)
    K, h = -2.0, 1e-3
    rr = np.array([0.3, 0.8, 1.0])
    f = lambda x: np.log(rv.conformal_factor_hyperbolic(x, K))  # noqa: E731
    lap = (f(rr + h) - 2 * f(rr) + f(rr - h)) / h**2 + (f(rr + h) - f(rr - h)) / (2 * h * rr)
    assert np.max(np.abs(-lap / rv.conformal_factor_hyperbolic(rr, K) ** 2 / K - 1)) <= 1e-5


# ---------------------------------------------------------------- bad input


def test_bad_Lambda_and_nu_are_clear_errors():
    for bad in (-0.2, 0.0):
        with pytest.raises(rv.RevolutionError, match=r"Λ \(Lambda\) must be finite and > 0"):
            rv.paraboloid_director(bad, NU, A)
    with pytest.raises(rv.RevolutionError, match="Λ = 1 means no activation"):
        rv.paraboloid_director(1.0, NU, A)
    with pytest.raises(rv.RevolutionError, match="ν must be > −1"):
        rv.paraboloid_director(LAM, -1.0, A)
    with pytest.raises(rv.RevolutionError, match=r"λ\^\(1\+ν\) must be ≤ 1"):
        rv.cone_angle(1.2, NU)


def test_radius_beyond_r_max_is_a_clear_error(parab):
    with pytest.raises(rv.OutOfDomainError, match=r"r_max = 1\.76465.*r = 2"):
        parab.alpha(np.array([1.0, 2.0]))
    with pytest.raises(rv.OutOfDomainError, match="r_max"):
        rv.solve_lambda(parab, rv.paraboloid_family(0.5), NU, 0, 1.0, np.linspace(0, 2, 5))


def test_unreachable_member_reports_the_radius(parab):
    r = np.linspace(0, parab.r_max, 50)
    with pytest.raises(rv.LambdaBreakdown, match=r"singular denominator .* at r = 0\.2") as e:
        rv.solve_lambda(parab, rv.paraboloid_family(3.0), NU, 0, 1.0, r)
    assert e.value.kind == "singular denominator" and 0.2 < e.value.radius < 0.22
    sol = rv.lambda_solution(parab, rv.paraboloid_family(3.0), NU, 0, 1.0, r)
    assert not sol.ok and np.all(np.isnan(sol.lam[r > sol.breakdown.radius]))
    assert np.all(np.isfinite(sol.lam[r < sol.breakdown.radius]))
    # a target the sheet leaves: the unit sphere past its equator
    sphere = lambda p: np.asarray(p) / np.sqrt(1 - np.asarray(p) ** 2)  # noqa: E731
    with pytest.raises(rv.LambdaBreakdown, match="leaves the domain of the target profile near"):
        with np.errstate(invalid="ignore"):
            rv.solve_lambda(rv.azimuthal_director(), sphere, NU, 0, 1.0, np.linspace(0, 3, 20))


def test_non_regular_centre_anchor_is_an_error(parab):
    r = np.linspace(0, parab.r_max, 20)
    fam = rv.paraboloid_family(0.5)
    with pytest.raises(rv.NonRegularCentreError,
                       match=r"λ\(0\) = 1\.2 is not a regular centre value.*0\.8.*1 \(p = -0\.66"):
        rv.solve_lambda(parab, fam, NU, 0, 1.2, r)
    with pytest.raises(rv.NonRegularCentreError, match="does not pick out a unique solution"):
        rv.solve_lambda(parab, fam, NU, 0, LAM, r)
    cone = lambda p: 0 * np.asarray(p) + 1.0  # noqa: E731  tip at the axis, no real root
    with pytest.raises(rv.NonRegularCentreError, match="cannot be reached without a tip"):
        rv.solve_lambda(parab, cone, NU, 0, 1.0, r)


def test_generic_director_object_is_accepted():
    class Azimuthal:  # only .alpha and .r_max: d sin²α/dr by finite differences
        r_max = 3.0

        def alpha(self, r):
            return math.pi / 2 + 0 * np.asarray(r, float)

    r = np.linspace(0.2, 2.0, 20)
    beta = rv.cone_angle(0.8, NU)
    cone = lambda p: 0 * np.asarray(p) + 1 / math.tan(beta)  # noqa: E731
    lam = rv.solve_lambda(Azimuthal(), cone, NU, 0.5, 0.9, r)
    c = 0.9**1.5 * 0.5**1.5 - math.sin(beta) * 0.5**1.5
    assert np.max(np.abs(lam - rv.pinned_cone_lambda(r, beta, c, NU))) <= 1e-9


def test_lambda_path_at_intermediate_tau_rebuilds_that_member(parab):
    """The activation path λ(|xy|, τ(t)) of :func:`lambda_path` at t = 0.35 and 0.7 (τ = t for
    τ_end = 1, anchor protocol) encodes the paraboloid z_τ = τρ²/2 of that τ: the profile rebuilt
    from the path's λ along a ray off the x axis lies on it. Measured 3.4e-5 and 1.8e-5 (the path
    interpolates λ linearly between 400 radii; 2.7× less per halving of the spacing), bound 1e-4;
    the neighbouring members τ ± 0.05 are 0.07 away, and a uniform dial λ = 1 + t(Λ − 1), which
    ends on the same τ = 1 member, is far from every intermediate paraboloid."""
    r = np.linspace(0, parab.r_max, 400)
    path = rv.lambda_path(parab, NU, rv.anchor_protocol(parab.r_max / 4, LAM), r, tau_end=1.0)
    th = 0.7
    rr = np.linspace(0, parab.r_max, 300)

    def on_ray(t):
        return lambda x: path(t, np.column_stack([np.ravel(x) * np.cos(th),
                                                  np.ravel(x) * np.sin(th)])).reshape(np.shape(x))

    for t in (0.35, 0.7):
        P = rv.rebuild_profile(parab, on_ray(t), rr, NU)
        assert P.distance_to(lambda p, t=t: 0.5 * t * p**2) <= 1e-4, t
        for other in (t - 0.05, t + 0.05):
            assert P.distance_to(lambda p, s=other: 0.5 * s * p**2) > 1e-2, (t, other)
    # τ = 1 is the design member: λ ≡ Λ (the uniform dial's end as well)
    np.testing.assert_allclose(path(1.0, np.column_stack([rr, 0 * rr])), LAM, atol=1e-8)
