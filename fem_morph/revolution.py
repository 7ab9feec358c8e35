r"""Axisymmetric theory: director design (Problem I) and spatiotemporal λ(r, τ) (Problem II).

Paper Secs 4–5 (eqs. polarMetric, rho_varphi, surface of rev solution, paraboloid director 1,
DE flat to curved rev, inverse design curved to curved rev, paraboloid_director_ctoc,
DE curved to curved rev). Pure numpy/scipy; ``directors.py`` only for the UFL form of a
designed director.

Notation
--------
(r, θ) polar coordinates on the flat sheet, or geodesic polar coordinates on an initial curved
surface of revolution z_i(ρ_i); then the initial metric is dr² + ρ_i(r)² dθ² (flat: ρ_i = r).
α(r) is the director's angle from e_r, s = sin α, c = cos α, μ = λ^(1+ν), and, in the
orthonormal frame (e_r, e_θ/ρ_i) (eq. polarMetric with r → ρ_i),

    ā_rr = λ² c² + λ^-2ν s²,  ā_rθ = −ρ_i (λ^-2ν − λ²) c s,  ā_θθ = ρ_i² Q,
    Q = λ² s² + λ^-2ν c²,     det ā = ρ_i² λ^(2(1−ν)).

Matching (eq. rho_varphi and the line below it)
-----------------------------------------------
A target surface of revolution z(ρ), reached by ρ = ρ(r), φ = θ + varphi(r), has the pulled-back
metric a_rr = (1 + z'²) ρ'² + ρ² varphi'², a_rθ = ρ² varphi', a_θθ = ρ². Setting a = ā:
ρ = √ā_θθ, varphi' = ā_rθ/ā_θθ and (1 + z'²) ρ'² = ā_rr − ā_rθ²/ā_θθ = det ā / ā_θθ, so with
W(ρ) = √(1 + z'(ρ)²) and ρ' = ā_θθ'/(2ρ):

    d ā_θθ/dr = 2 ρ_i λ^(1−ν) / W(√ā_θθ)                       (★)

(eq. surface of rev solution for ρ_i = r; eq. inverse design curved to curved rev). Problem I
solves (★) for α at fixed λ = Λ from ā_θθ(0) = 0; Problem II solves it for λ(r) at fixed α.

Problem II, derived here
------------------------
Write ā_θθ = ρ_i² Q(λ, α). Then (★) divided by 2ρ_i reads

    ρ_i' Q + (ρ_i/2) (Q_λ λ' + Q_α α') = λ^(1−ν)/W,
    Q_λ = 2(λ s² − ν λ^(-2ν-1) c²),  Q_α = 2 (λ² − λ^-2ν) s c.

Multiplying by λ^(2ν+1) and solving for λ':

    dλ/dr = λ [ −μ/W + ρ_i' (μ² s² + c²) + ρ_i (μ² − 1) c s α' ] / ( ρ_i (ν c² − μ² s²) ),

W evaluated at ρ = ρ_i √(λ² s² + λ^-2ν c²). For the flat sheet ρ_i = r, ρ_i' = 1. **Difference
from the printed equations** (DE flat to curved rev, DE curved to curved rev): they have
2(μ² s² + c²) and 2ρ_i'(μ² s² + c²); the factor 2 is a typo. With it, λ ≡ 1 would not solve the
flat member (bracket −1 + 2 = 1 ≠ 0) nor λ ≡ 1 the initial member of the curved case
(ρ_i' = 1/W_i); without it both hold exactly, and λ ≡ Λ solves the design member because (★)
at λ = Λ is Problem I. Everything else in the printed equations agrees. We use
c s α' = ½ d(s²)/dr, which stays finite at r_max where α' ~ (r_max − r)^(-1/2).

Regular centre values
---------------------
r = 0 is a regular singular point: r λ' = f(λ, r) with f(λ, 0) = λ F(λ, 0)/G(λ, 0),
F(λ, 0) = s0² μ² − μ/W0 + c0², G = ν c² − μ² s². A solution with a finite limit λ(0) = λ* needs
F(λ*, 0) = 0: μ* = 1 or μ* = cot² α0 for a target smooth at the axis (W0 = 1). For the
paraboloid director s0² = 1/(1 + Λ^(1+ν)), so cot² α0 = Λ^(1+ν): λ(0) ∈ {1, Λ} — exactly the
tip-free values (any other λ(0) gives a cone at the defect). Near λ*, λ − λ* ≈ C r^p + (series),
p = ∂f/∂λ = (1+ν) μ* (2 μ* s0² − 1/W0) / (ν c0² − μ*² s0²). p < 0: only C = 0 stays finite,
λ(0) = λ* picks out one solution (started from a series at r0 ≪ 1). p > 0: every C gives a
solution through λ*, so λ(0) does not select one: an error (anchor at r > 0 instead). For
Λ = 0.8, ν = 1/2: λ(0) = 1 has p = (1+ν)(1−L)/(νL−1) ≈ −0.665 (unique); λ(0) = Λ has
p = (1+ν)(L−1)/(ν−L) ≈ +1.98 (not unique), L = Λ^(1+ν). For ν = −1 (isotropic) F(·, 0) ≡ 0 when
W0 = 1: every λ(0) is regular and unique (conformal factors).

Breakdown
---------
:class:`LambdaSolution` flags, and :func:`solve_lambda` raises :class:`LambdaBreakdown` for,
a solution that blows up (λ > lam_max), collapses (λ < lam_min), reaches the singular
denominator ν c² − μ² s² = 0, leaves the target's domain, or stalls the integrator; the
message names the radius. Radii past the breakdown are NaN in a flagged solution.

Varphi
------
varphi' = ā_rθ/ā_θθ ~ 1/r at the defect (when c s ≠ 0 there): material circles near the centre
rotate without bound, so varphi is fixed up to a constant by varphi(r_ref) = 0 at the last
radius, and is −∞ at r = 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline
from scipy.optimize import brentq

from . import directors
from .metric import MetricInputError, abar_polar, check_lam, check_nu, pullback_metric

RTOL = 1e-11  # solve_ivp relative tolerance for every λ and ā_θθ integration
ATOL = 1e-13
LAM_MIN, LAM_MAX = 1e-6, 1e6  # "collapse" and "blow-up" thresholds for λ
G_TOL = 1e-7  # |ν c² − μ² s²| / (|ν| c² + μ² s²) below this: "singular denominator"


class RevolutionError(ValueError):
    """Bad input or an impossible request in the axisymmetric theory."""


class OutOfDomainError(RevolutionError):
    """A director was evaluated outside 0 ≤ r ≤ r_max."""


class NonRegularCentreError(RevolutionError):
    """λ(0) is not a regular centre value, or does not pick out a unique solution."""


class LambdaBreakdown(RevolutionError):
    """The λ(r) ODE solution blew up, collapsed, hit the singular denominator or stalled."""

    def __init__(self, message, kind=None, radius=None, lam=None):
        super().__init__(message)
        self.kind, self.radius, self.lam = kind, radius, lam


# ----------------------------------------------------------------------------------------------
# Closed forms (test oracles)
# ----------------------------------------------------------------------------------------------

def _check_Lambda(Lambda, what="Λ (Lambda)") -> float:
    try:
        L = float(check_lam(Lambda, what))
    except MetricInputError as e:
        raise RevolutionError(str(e)) from None
    return L


def _check_nu(nu) -> float:
    try:
        return check_nu(nu)
    except MetricInputError as e:
        raise RevolutionError(str(e)) from None


def cone_angle(lam, nu):
    """Semi-angle β = arcsin(λ^(1+ν)) of the cone an azimuthal (α = π/2) disk becomes at uniform
    λ (Sec 2; Modes et al.). Error when λ^(1+ν) > 1 (an anticone: no cone exists)."""
    nu = _check_nu(nu)
    lam = check_lam(lam)
    m = lam ** (1 + nu)
    if np.any(m > 1):
        raise RevolutionError(f"cone_angle: λ^(1+ν) must be ≤ 1 for a cone; got λ^(1+ν) = "
                              f"{np.max(m):.6g} (λ = {np.ravel(lam)[np.argmax(m)]:.6g}, ν = {nu:g})"
                              " — an azimuthal disk with λ^(1+ν) > 1 buckles into an anticone")
    return np.arcsin(m)


def cone_defect_curvature(beta):
    """Concentrated Gauss curvature 2π(1 − sin β) at the tip of a cone of semi-angle β."""
    return 2 * math.pi * (1 - np.sin(beta))


def pinned_cone_lambda(r, beta, c, nu):
    """λ(r) for an azimuthal director to give the cone of semi-angle β away from the tip:
    λ^(1+ν) = sin β + c / r^(1+ν) (the general solution of the Problem II ODE with α = π/2)."""
    nu = _check_nu(nu)
    m = np.sin(beta) + c / np.asarray(r, float) ** (1 + nu)
    return m ** (1 / (1 + nu))


def conformal_factor_hyperbolic(r, K):
    """λ = 4/(4 − |K| r²): isotropic (ν = −1) disk of constant curvature K < 0 (Poincaré)."""
    if not K < 0:
        raise RevolutionError(f"K must be < 0 for the hyperbolic disk; got {K!r}")
    r = np.asarray(r, float)
    if np.any(abs(K) * r**2 >= 4):
        raise RevolutionError(f"hyperbolic conformal factor defined for r < 2/√|K| = "
                              f"{2 / math.sqrt(abs(K)):.6g}; got r up to {r.max():.6g}")
    return 4 / (4 - abs(K) * r**2)


def conformal_factor_sphere(r):
    """λ = 2/(1 + r²): isotropic (ν = −1) disk that becomes the unit sphere (stereographic)."""
    return 2 / (1 + np.asarray(r, float) ** 2)


# ----------------------------------------------------------------------------------------------
# Geodesic polar coordinates on an initial surface of revolution
# ----------------------------------------------------------------------------------------------

@dataclass
class GeodesicPolar:
    """ρ_i(r) of the initial surface z_i(ρ_i), r its geodesic radius from the axis:
    r(ρ_i) = ∫_0^ρ_i √(1 + z_i'²) dρ (Sec 5.2). Flat: ρ_i = r."""

    name: str
    z_prime: Callable | None  # z_i'(ρ); None = flat
    rho: Callable  # ρ_i(r)
    drho: Callable  # ρ_i'(r) = 1/√(1 + z_i'(ρ_i)²)
    r_of_rho: Callable
    params: dict = field(default_factory=dict)

    def rho_over_r(self, r):
        r = np.asarray(r, float)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(r > 0, self.rho(r) / np.where(r > 0, r, 1.0), self.drho(0 * r))

    @property
    def flat(self):
        return self.z_prime is None


def flat_coordinates() -> GeodesicPolar:
    ident = lambda r: np.asarray(r, float)  # noqa: E731
    return GeodesicPolar("flat", None, ident, lambda r: np.ones_like(np.asarray(r, float)), ident)


def paraboloid_geodesic(a_i) -> GeodesicPolar:
    """Geodesic polar coordinates on z_i = a_i ρ²/2: r = ½[ρ √(1+a²ρ²) + asinh(aρ)/a]."""
    a = abs(float(a_i))
    if a == 0:
        g = flat_coordinates()
        g.params = {"a_i": 0.0}
        return g

    def r_of_rho(rho):
        rho = np.asarray(rho, float)
        return 0.5 * (rho * np.sqrt(1 + a**2 * rho**2) + np.arcsinh(a * rho) / a)

    memo = {}  # the λ integrator asks for ρ_i at one scalar r several times per step

    def rho(r):
        if np.ndim(r) == 0 and float(r) in memo:
            return memo[float(r)]
        x = _rho(np.asarray(r, float))
        if np.ndim(r) == 0:
            if len(memo) > 64:
                memo.clear()
            memo[float(r)] = x
        return x

    def _rho(r):
        x = np.minimum(r, np.sqrt(2 * r / a))  # below the root (r(ρ) ≥ ρ and ≥ aρ²/2)
        for _ in range(60):  # Newton on the convex increasing r(ρ)
            dx = (r_of_rho(x) - r) / np.sqrt(1 + a**2 * x**2)
            x = x - dx
            if np.all(np.abs(dx) <= 1e-15 * np.maximum(x, 1e-300)):
                break
        return x

    return GeodesicPolar(f"paraboloid a_i={a:g}", lambda p: a * np.asarray(p, float), rho,
                         lambda r: 1 / np.sqrt(1 + a**2 * rho(r) ** 2), r_of_rho, {"a_i": a})


def geodesic_polar(z_prime, r_end: float) -> GeodesicPolar:
    """Geodesic polar coordinates on any initial surface z_i(ρ) smooth at the axis (z_i'(0) = 0),
    by integrating dρ_i/dr = 1/√(1 + z_i'(ρ_i)²) to r_end."""
    zp0 = float(z_prime(np.float64(0.0)))
    if abs(zp0) > 1e-12:
        raise RevolutionError(f"initial surface must be smooth at the axis (z_i'(0) = 0); got "
                              f"z_i'(0) = {zp0:.6g}: geodesic polar coordinates need a smooth pole")
    sol = solve_ivp(lambda r, y: [1 / math.sqrt(1 + float(z_prime(y[0])) ** 2)], (0, r_end),
                    [0.0], method="DOP853", rtol=1e-13, atol=1e-15, dense_output=True)
    dense = sol.sol

    def rho(r):
        r = np.asarray(r, float)
        if np.any(r > r_end * (1 + 1e-12)):
            raise OutOfDomainError(f"geodesic radius {r.max():.6g} beyond the tabulated r_end = "
                                   f"{r_end:.6g}")
        return dense(r.ravel())[0].reshape(r.shape)

    def drho(r):
        return 1 / np.sqrt(1 + np.asarray(z_prime(rho(r)), float) ** 2)

    def r_of_rho(p):
        p = np.asarray(p, float)
        out = np.empty(p.shape)
        for i, pi in np.ndenumerate(p):
            out[i] = brentq(lambda t: float(rho(t)) - pi, 0, r_end, xtol=1e-15, rtol=1e-14)
        return out

    return GeodesicPolar("numeric", z_prime, rho, drho, r_of_rho, {"r_end": r_end})


# ----------------------------------------------------------------------------------------------
# Directors (Problem I)
# ----------------------------------------------------------------------------------------------

def _lib_min(a, b, lib):
    return np.minimum(a, b) if lib is np else lib.min_value(a, b)


def _lib_max(a, b, lib):
    return np.maximum(a, b) if lib is np else lib.max_value(a, b)


def _parab_q(rho, k, a_i, a_f, lib=np):
    """q = ā_θθ/ρ_i² at λ = Λ for paraboloid a_i → a_f (a_i = 0: flat sheet), k = Λ^(1−ν).

    From (★): (1 + a_f² ā_θθ)^{3/2} = X = 1 + k (a_f/a_i)² ((1 + a_i² ρ²)^{3/2} − 1), written without
    cancellation: X − 1 = k a_f² ρ² P(u), u = a_i² ρ², P = (3 + 3u + u²)/((1+u)^{3/2} + 1), and
    X^{2/3} − 1 = (X² − 1)/(X^{4/3} + X^{2/3} + 1), so q = k P H(X), H = (X + 1)/(X^{4/3}+X^{2/3}+1).
    """
    u = a_i**2 * rho**2
    P = (3 + 3 * u + u**2) / ((1 + u) ** 1.5 + 1)
    X = 1 + k * a_f**2 * rho**2 * P
    X13 = X ** (1.0 / 3.0)
    H = (X + 1) / (X13**4 + X13**2 + 1)
    return k * P * H


def _parab_dq(rho, k, a_i, a_f):
    """dq/dρ of :func:`_parab_q`, analytic (no cancellation at small ρ)."""
    u = a_i**2 * rho**2
    s15 = (1 + u) ** 1.5
    P = (3 + 3 * u + u**2) / (s15 + 1)
    dP = ((3 + 2 * u) * (s15 + 1) - 1.5 * (3 + 3 * u + u**2) * np.sqrt(1 + u)) / (s15 + 1) ** 2
    X = 1 + k * a_f**2 * rho**2 * P
    X13 = X ** (1.0 / 3.0)
    D = X13**4 + X13**2 + 1
    H = (X + 1) / D
    dH = (D - (X + 1) * (4.0 / 3.0 * X13 + 2.0 / 3.0 / X13)) / D**2
    return 2 * rho * k * (a_i**2 * dP * H + P * dH * k * a_f**2 * (P + u * dP))


@dataclass
class RevolutionDirector:
    """An axisymmetric director α(r) (angle from e_r) on the flat sheet or, with ``initial``, on
    an initial surface of revolution in geodesic polar coordinates. Built by the functions below.

    ``sin2(r)`` = sin²α and ``dsin2(r)`` = d sin²α/dr are the primary data (α' is infinite at an
    r_max where α = π/2, d sin²α/dr is not); ``alpha``, ``dalpha`` follow from them.
    """

    name: str
    r_max: float
    sin2_formula: Callable  # (r, lib) -> sin²α
    dsin2_formula: Callable  # r -> d sin²α / dr (numpy)
    initial: GeodesicPolar
    Lambda: float | None = None
    nu: float | None = None
    ufl_ok: bool = False  # sin2_formula works with lib = ufl
    params: dict = field(default_factory=dict)

    def _check(self, r) -> np.ndarray:
        r = np.asarray(r, float)
        bad = ~np.isfinite(r) | (r < 0) | (r > self.r_max * (1 + 1e-12))
        if np.any(bad):
            rb = r[bad]
            raise OutOfDomainError(
                f"director '{self.name}' is defined for 0 ≤ r ≤ r_max = {self.r_max:.10g}; got "
                f"{rb.size} radii outside, e.g. r = {rb.ravel()[0]:.10g}")
        return r

    def sin2(self, r):
        r = self._check(r)
        return np.clip(self.sin2_formula(r, np), 0.0, 1.0)

    def dsin2(self, r):
        return np.asarray(self.dsin2_formula(self._check(r)), float)

    def alpha(self, r):
        """α(r) in [0, π/2], radians from e_r (the other branch −α is the mirror design)."""
        return np.arcsin(np.sqrt(self.sin2(r)))

    def dalpha(self, r):
        """α'(r) = (d sin²α/dr)/sin 2α (infinite where α = π/2 with d sin²α/dr ≠ 0)."""
        a = self.alpha(r)
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.dsin2(r) / np.sin(2 * a)

    def director(self) -> directors.Director:
        """The director on the flat sheet as a :class:`directors.Director` with a UFL form."""
        if not self.initial.flat:
            raise RevolutionError(
                f"director '{self.name}' lives on a curved initial surface (geodesic polar "
                "coordinates); directors.Director describes flat sheets only")
        if self.ufl_ok:
            f = self.sin2_formula

            def alpha(r, lib):
                s2 = _lib_max(_lib_min(f(r, lib), 1.0, lib), 0.0, lib)
                # numpy 1.24 has no np.asin (only numpy ≥ 2 does): pick the name per library
                return (np.arcsin if lib is np else lib.asin)(lib.sqrt(s2))
        else:
            def alpha(r):
                return self.alpha(r)
        return directors.axisymmetric(alpha, self.r_max, self.name, dict(self.params))

    def summary(self) -> dict:
        return {"name": self.name, "r_max": self.r_max, "Lambda": self.Lambda, "nu": self.nu,
                "initial": self.initial.name, **self.params}


def _director_params(Lambda, nu):
    Lambda = _check_Lambda(Lambda)
    nu = _check_nu(nu)
    if Lambda == 1:
        raise RevolutionError("Λ = 1 means no activation: no director turns the sheet into a "
                              "curved surface; give Λ ≠ 1 (e.g. Λ = 0.8)")
    if nu <= -1:
        raise RevolutionError(f"ν must be > −1 for director design; got ν = {nu:g} (ν = −1 is "
                              "isotropic: ā does not depend on the director)")
    return Lambda, nu


def paraboloid_r_max(Lambda, nu, a) -> float:
    """r_max of eq. paraboloid director 1 in closed form: ā_θθ = m r² with m = Λ² (α = π/2,
    Λ < 1) or m = Λ^-2ν (α = 0, Λ > 1) gives (1 + 3/2 k u)² = (1 + m u)³, u = a² r², k = Λ^(1−ν):
    m³ u² + (3m² − 9/4 k²) u − 3(k − m) = 0, whose one positive root is u*; r_max = √u*/|a|."""
    Lambda, nu = _director_params(Lambda, nu)
    a = abs(float(a))
    if a == 0:
        return math.inf
    k = Lambda ** (1 - nu)
    m = Lambda**2 if Lambda < 1 else Lambda ** (-2 * nu)
    A2, B, C = m**3, 3 * m**2 - 2.25 * k**2, -3 * (k - m)
    disc = math.sqrt(B * B - 4 * A2 * C)
    u = (-B + disc) / (2 * A2) if B < 0 else -2 * C / (B + disc)
    return math.sqrt(u) / a


def paraboloid_director(Lambda, nu, a) -> RevolutionDirector:
    """Director α(r) making a flat disk the paraboloid z = a ρ²/2 at uniform λ = Λ
    (eq. paraboloid director 1), for 0 ≤ r ≤ r_max (α = π/2 at r_max if Λ < 1; α = 0 if Λ > 1).

    sin²α = (1 − Λ^{2ν} q)/(1 − Λ^{2(1+ν)}), q = ā_θθ/r² (see :func:`_parab_q`), identical to the
    printed form 1/(1 − Λ^{2(1+ν)}) [1 − Λ^{2ν}/(a²r²)((1 + 3/2 Λ^{1−ν} a² r²)^{2/3} − 1)].
    """
    Lambda, nu = _director_params(Lambda, nu)
    a = float(a)
    k, D = Lambda ** (1 - nu), 1 - Lambda ** (2 + 2 * nu)
    l2n = Lambda ** (2 * nu)

    def sin2(r, lib=np):
        return (1 - l2n * _parab_q(r, k, 0.0, a, lib)) / D

    def dsin2(r):
        return -l2n * _parab_dq(r, k, 0.0, a) / D

    return RevolutionDirector("paraboloid", paraboloid_r_max(Lambda, nu, a), sin2, dsin2,
                              flat_coordinates(), Lambda, nu, True,
                              {"Lambda": Lambda, "nu": nu, "a": a})


def _scan_r_max(sin2_of_rho, rho_scale) -> float:
    """First ρ where sin²α leaves [0, 1] (scan + brentq), or inf."""
    rho = np.geomspace(1e-6, 1e7, 3000) * rho_scale
    s2 = sin2_of_rho(rho)
    out = (s2 > 1) | (s2 < 0)
    if not np.any(out):
        return math.inf
    j = int(np.argmax(out))
    bound = 1.0 if s2[j] > 1 else 0.0
    lo = rho[j - 1] if j > 0 else 0.0
    return brentq(lambda p: float(sin2_of_rho(np.float64(p))) - bound, lo, rho[j],
                  xtol=1e-15, rtol=1e-15)


def paraboloid_to_paraboloid_director(Lambda, nu, a_i, a_f) -> RevolutionDirector:
    """Director on the initial paraboloid z_i = a_i ρ_i²/2 (r its geodesic radius) that becomes
    z_f = a_f ρ²/2 at uniform λ = Λ (eq. paraboloid_director_ctoc, re-derived: integrating (★)
    with ρ_i' = 1/√(1 + a_i² ρ_i²) gives (1 + a_f² ā_θθ)^{3/2} = 1 + Λ^{1−ν}(a_f/a_i)²((1 +
    a_i² ρ_i²)^{3/2} − 1), and sin²α = (Λ^-2ν − ā_θθ/ρ_i²)/(Λ^-2ν − Λ²); it agrees with the
    printed formula). ``r_max`` is ``math.inf`` when sin²α never reaches 1 (e.g. Λ = 0.7, ν = ½,
    0.5 → 1): for large ρ_i, ā_θθ/ρ_i² → Λ^{2(1−ν)/3}(a_i/a_f)^{2/3}."""
    Lambda, nu = _director_params(Lambda, nu)
    a_i, a_f = abs(float(a_i)), float(a_f)
    geo = paraboloid_geodesic(a_i)
    k, D = Lambda ** (1 - nu), 1 - Lambda ** (2 + 2 * nu)
    l2n = Lambda ** (2 * nu)

    def sin2_rho(p, lib=np):
        return (1 - l2n * _parab_q(p, k, a_i, a_f, lib)) / D

    def sin2(r, lib=np):
        return sin2_rho(geo.rho(r), lib)

    def dsin2(r):
        p = geo.rho(r)
        return -l2n * _parab_dq(p, k, a_i, a_f) / D * geo.drho(r)

    scale = 1 / max(abs(a_i), abs(a_f), 1e-300) if (a_i or a_f) else 1.0
    rho_max = _scan_r_max(sin2_rho, scale) if (a_i or a_f) else math.inf
    r_max = math.inf if math.isinf(rho_max) else float(geo.r_of_rho(rho_max))
    return RevolutionDirector("paraboloid_to_paraboloid", r_max, sin2, dsin2, geo, Lambda, nu,
                              geo.flat, {"Lambda": Lambda, "nu": nu, "a_i": a_i, "a_f": a_f,
                                         "rho_i_max": rho_max})


def design_director(z_prime, Lambda, nu, initial_z_prime=None, r_end=10.0,
                    name="designed") -> RevolutionDirector:
    """Problem I for any target z(ρ) by integrating (★) at λ = Λ from ā_θθ(0) = 0 (eq. surface of
    rev solution; on a curved initial surface eq. inverse design curved to curved rev) and
    inverting ā_θθ = ρ_i² [Λ^-2ν − (Λ^-2ν − Λ²) sin²α]. Stops at r_max where sin²α leaves [0, 1]
    (α = π/2 for Λ < 1) or at ``r_end`` (then ``r_max = r_end`` and ``params['r_max_found']`` is
    False: the director may extend further)."""
    Lambda, nu = _director_params(Lambda, nu)
    k, D = Lambda ** (1 - nu), Lambda ** (-2 * nu) - Lambda**2
    geo = flat_coordinates() if initial_z_prime is None else geodesic_polar(initial_z_prime, r_end)
    W0 = math.sqrt(1 + float(z_prime(np.float64(0.0))) ** 2)

    def rhs(r, y):
        rho_t = math.sqrt(max(y[0], 0.0))
        return [2 * float(geo.rho(r)) * k / math.sqrt(1 + float(z_prime(rho_t)) ** 2)]

    m = Lambda**2 if Lambda < 1 else Lambda ** (-2 * nu)

    def leave(r, y):  # sin²α reaches its bound (1 if Λ < 1, 0 if Λ > 1) where ā_θθ/ρ_i² = m
        ri = float(geo.rho(r))
        return y[0] / ri**2 - m if ri > 1e-6 * r_end else k / W0 - m
    leave.terminal = True
    sol = solve_ivp(rhs, (0, r_end), [0.0], method="DOP853", rtol=1e-13, atol=1e-15,
                    dense_output=True, events=leave)
    hit = sol.t_events[0].size > 0
    r_max = float(sol.t_events[0][0]) if hit else float(r_end)
    r_top = r_max
    dense = sol.sol

    def q_of(r):
        r = np.asarray(r, float)
        ri = np.asarray(geo.rho(r), float)
        with np.errstate(invalid="ignore", divide="ignore"):
            q = dense(r.ravel())[0].reshape(r.shape) / np.where(ri > 0, ri, 1) ** 2
        return np.where(ri > 0, q, k / W0)

    def sin2(r, lib=np):
        if np.any(np.asarray(r) > r_top * (1 + 1e-12)):
            raise OutOfDomainError(f"designed director tabulated to r = {r_top:.6g} only")
        return (Lambda ** (-2 * nu) - q_of(r)) / D

    def dsin2(r):  # dq/dr = (ā_θθ' − 2 ρ_i ρ_i' q)/ρ_i² with ā_θθ' from (★)
        r = np.asarray(r, float)
        ri, dri = np.asarray(geo.rho(r), float), np.asarray(geo.drho(r), float)
        q = q_of(r)
        W = np.sqrt(1 + np.asarray(z_prime(ri * np.sqrt(q)), float) ** 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            dq = 2 * (k / W - dri * q) / np.where(ri > 0, ri, 1)
        return np.where(ri > 0, -dq / D, 0.0)

    return RevolutionDirector(name, r_max, sin2, dsin2, geo, Lambda, nu, False,
                              {"Lambda": Lambda, "nu": nu, "r_end": r_end, "r_max_found": hit})


def azimuthal_director(r_max=math.inf, initial: GeodesicPolar | None = None) -> RevolutionDirector:
    """α = π/2 (n = e_θ), for the comparison of Fig 5b; defined to any r."""
    return RevolutionDirector("azimuthal", float(r_max), lambda r, lib=np: 1.0 + 0 * r,
                              lambda r: 0 * np.asarray(r, float),
                              initial or flat_coordinates(), None, None, True)


class _GenericDirector:
    """Adapter: any object with ``.alpha(r)`` and ``.r_max`` (``.dalpha(r)`` optional; without it
    d sin²α/dr is a central difference with step 1e-6 r_max, accuracy ~1e-10)."""

    def __init__(self, obj):
        self.obj, self.r_max = obj, float(getattr(obj, "r_max", math.inf))
        self.name = getattr(obj, "name", type(obj).__name__)
        self.initial = getattr(obj, "initial", None) or flat_coordinates()

    def sin2(self, r):
        return np.sin(np.asarray(self.obj.alpha(r), float)) ** 2

    def dsin2(self, r):
        r = np.asarray(r, float)
        if hasattr(self.obj, "dalpha"):
            return np.sin(2 * np.asarray(self.obj.alpha(r), float)) * self.obj.dalpha(r)
        h = 1e-6 * (min(self.r_max, 1.0))
        lo, hi = np.maximum(r - h, 0), np.minimum(r + h, self.r_max)
        return (self.sin2(hi) - self.sin2(lo)) / (hi - lo)

    def _check(self, r):
        r = np.asarray(r, float)
        if np.any((r < 0) | (r > self.r_max * (1 + 1e-12))):
            raise OutOfDomainError(f"director '{self.name}' defined for 0 ≤ r ≤ r_max = "
                                   f"{self.r_max:.10g}; got r up to {r.max():.10g}")
        return r


def _as_director(d):
    if isinstance(d, (RevolutionDirector, _GenericDirector)):
        return d
    if not hasattr(d, "alpha"):
        raise RevolutionError(f"director must have .alpha(r) and .r_max; got {type(d).__name__}")
    return _GenericDirector(d)


# ----------------------------------------------------------------------------------------------
# Problem II: the λ(r) ODE
# ----------------------------------------------------------------------------------------------

class _TargetUndefined(Exception):
    pass


@dataclass
class _System:
    """The λ ODE for one director, target, ν and initial surface."""

    d: object
    z_prime: Callable
    nu: float
    geo: GeodesicPolar

    def __post_init__(self):
        d = self.d
        if isinstance(d, RevolutionDirector):  # unchecked formulas: radii are checked up front
            self._s2 = lambda r: d.sin2_formula(r, np)
            self._ds2 = d.dsin2_formula
        else:
            self._s2, self._ds2 = d.sin2, d.dsin2
        self._flat = self.geo.flat

    def parts(self, lam, r, strict=True):
        """(λ F r/ρ_i, G, ...) so that r λ' = f = λ F (r/ρ_i) / G; valid at r = 0 (limits)."""
        nu = self.nu
        s2 = self._s2(r)
        c2 = 1 - s2
        ds2 = self._ds2(r)
        if self._flat:
            ri, dri, r_over_ri, zi2 = r, 1.0, 1.0, 0.0
        else:
            ri, dri = self.geo.rho(r), self.geo.drho(r)
            r_over_ri = 1 / self.geo.rho_over_r(r)
            zi2 = self.geo.z_prime(ri) ** 2
        mu = lam ** (1 + nu)
        rho = ri * np.sqrt(lam**2 * s2 + lam ** (-2 * nu) * c2)
        zp = self.z_prime(rho)
        if strict and not np.all(np.isfinite(zp) | ~np.isfinite(rho)):
            # (a NaN ρ comes from a trial stage with λ < 0: the step is rejected, not an error)
            raise _TargetUndefined(float(np.max(rho)))
        W, Wi = np.sqrt(1 + zp**2), np.sqrt(1 + zi2)
        # F = −μ/W + ρ_i'(μ² s² + c²) + ρ_i (μ² − 1) ½ ds²/dr, rearranged with ρ_i' = 1/W_i so
        # that λ ≡ 1 on the initial surface is exact and 1/W_i − 1/W has no cancellation:
        F = (mu - 1) * (dri * (s2 * (mu + 1) - 1) + ri * (mu + 1) * 0.5 * ds2) \
            + mu * (zp**2 - zi2) / (W * Wi * (W + Wi))
        G = nu * c2 - mu**2 * s2
        return lam * F * r_over_ri, G, nu, c2, mu, s2

    def f(self, lam, r):
        num, G, *_ = self.parts(lam, r)
        return num / G

    last_r: float = float("nan")

    def rhs(self, r, y):
        self.last_r = r
        lam = y[0]
        with np.errstate(invalid="ignore"):  # a trial stage may try λ < 0: NaN, step rejected
            num, G, *_ = self.parts(lam, r)
        return [num / (G * r)]

    def g_norm(self, lam, r):
        _, G, nu, c2, mu, s2 = self.parts(lam, r)
        return G / (abs(nu) * c2 + mu**2 * s2 + 1e-300)

    def dlam(self, lam, r):
        """λ'(r) from the ODE (at r = 0: the series slope)."""
        lam, r = np.asarray(lam, float), np.asarray(r, float)
        with np.errstate(invalid="ignore", divide="ignore"):
            num, G, *_ = self.parts(lam, np.where(r > 0, r, 1.0), strict=False)
        return np.where(r > 0, num / (G * np.where(r > 0, r, 1.0)), np.nan)


def regular_centre_values(director, z_prime, nu, initial_z_prime=None) -> list[dict]:
    """Values λ(0) at which the λ ODE has a solution with that finite limit, with the exponent p
    (λ − λ* ~ C r^p): ``unique`` when p < 0 (or the degenerate isotropic case ν = −1)."""
    sysm = _make_system(director, z_prime, nu, initial_z_prime, None)
    return _centre_roots(sysm)


def _centre_roots(sysm: _System) -> list[dict]:
    nu = sysm.nu
    s0 = float(sysm.d.sin2(np.float64(0.0)))
    c0 = 1 - s0
    W0 = math.sqrt(1 + float(sysm.z_prime(np.float64(0.0))) ** 2)
    if nu == -1:
        return [{"lam0": None, "p": 0.0, "unique": W0 == 1.0, "any": W0 == 1.0}]
    # F(μ, 0) = s0 μ² − μ/W0 + c0 = 0
    if s0 < 1e-14:
        mus = [W0 * c0]
    else:
        disc = 1 / W0**2 - 4 * s0 * c0
        if disc < -1e-14:
            return []
        disc = math.sqrt(max(disc, 0.0))
        mus = sorted({(1 / W0 + disc) / (2 * s0), (1 / W0 - disc) / (2 * s0)})
    out = []
    for mu in mus:
        if mu <= 0:
            continue
        G0 = nu * c0 - mu**2 * s0
        p = (1 + nu) * mu * (2 * mu * s0 - 1 / W0) / G0 if G0 != 0 else math.inf
        out.append({"lam0": mu ** (1 / (1 + nu)), "p": p, "unique": p < 0, "any": False})
    return out


def _make_system(director, z_prime, nu, initial_z_prime, r_top):
    nu = _check_nu(nu)
    d = _as_director(director)
    geo = d.initial
    if initial_z_prime is None:
        if not geo.flat:
            raise RevolutionError(f"director '{d.name}' is designed on a curved initial surface "
                                  f"({geo.name}); pass initial_z_prime")
    else:
        same = False
        if not geo.flat:
            p = np.linspace(0, 2, 9)
            same = np.allclose(np.asarray(initial_z_prime(p), float), geo.z_prime(p),
                               rtol=1e-13, atol=1e-14)
        if not same:
            if not geo.flat:
                raise RevolutionError(f"initial_z_prime differs from the initial surface the "
                                      f"director '{d.name}' was designed on ({geo.name})")
            if r_top is None:
                r_top = 10.0
            geo = geodesic_polar(initial_z_prime, r_top * 1.001)
            if isinstance(d, RevolutionDirector):
                raise RevolutionError(
                    f"director '{d.name}' is a flat-sheet director but initial_z_prime was given; "
                    "design it on the initial surface (paraboloid_to_paraboloid_director, "
                    "design_director(..., initial_z_prime=...))")
            d.initial = geo
    if not callable(z_prime):
        raise RevolutionError("z_prime must be a callable z'(ρ) of the target profile")
    return _System(d, z_prime, nu, geo)


@dataclass
class Breakdown:
    kind: str  # "blow-up", "collapse", "singular denominator", "target undefined", "stalled",
    #            "no limit at r = 0"
    radius: float
    lam: float
    message: str


@dataclass
class LambdaSolution:
    """λ(r) for one target member: ``lam`` at ``r`` (NaN past a breakdown), callables
    ``lam_at(r)`` / ``dlam_at(r)`` (dense output and the ODE slope) on the covered interval."""

    r: np.ndarray
    lam: np.ndarray
    r_anchor: float
    lam_anchor: float
    nu: float
    breakdown: Breakdown | None
    covered: tuple  # (r_lo, r_hi) where λ is known
    _segments: list = field(repr=False, default_factory=list)
    _system: object = field(repr=False, default=None)
    nfev: int = 0

    @property
    def ok(self) -> bool:
        return self.breakdown is None

    def lam_at(self, r):
        r = np.asarray(r, float)
        out = np.full(r.shape, np.nan)
        for lo, hi, fn in self._segments:
            m = (r >= lo) & (r <= hi)
            if np.any(m):
                out[m] = fn(r[m])
        return out

    def dlam_at(self, r):
        r = np.asarray(r, float)
        return self._system.dlam(self.lam_at(r), r)

    def summary(self) -> dict:
        return {"r_anchor": self.r_anchor, "lam_anchor": self.lam_anchor, "nu": self.nu,
                "ok": self.ok, "covered": list(self.covered),
                "lam_min": float(np.nanmin(self.lam)) if np.any(np.isfinite(self.lam)) else None,
                "lam_max": float(np.nanmax(self.lam)) if np.any(np.isfinite(self.lam)) else None,
                "breakdown": None if self.ok else {"kind": self.breakdown.kind,
                                                   "radius": self.breakdown.radius,
                                                   "message": self.breakdown.message},
                "nfev": self.nfev}


def _integrate(sysm: _System, r0, lam0, r1, origin=None):
    """Integrate from (r0, lam0) to r1 (either direction) with breakdown events.
    Returns (dense callable, r_reached, Breakdown | None, nfev)."""
    sigma = math.copysign(1.0, float(sysm.g_norm(lam0, r0)))

    def ev_collapse(r, y):
        return y[0] - LAM_MIN

    def ev_blow(r, y):
        return LAM_MAX - y[0]

    def ev_sing(r, y):
        return sigma * float(sysm.g_norm(y[0], r)) - G_TOL

    for e in (ev_collapse, ev_blow, ev_sing):
        e.terminal = True
    direction = "outward" if r1 > r0 else "inward"
    origin = origin or f"r = {r0:.6g} (λ = {lam0:.6g})"
    try:
        # first_step: scipy's initial-step guess is unbounded when λ' ≈ 0 (e.g. λ ≡ Λ)
        first = 1e-3 * min(abs(r1 - r0), r0 if r0 > 0 else abs(r1 - r0))
        kw = dict(method="DOP853", rtol=RTOL, atol=ATOL, events=(ev_collapse, ev_blow, ev_sing),
                  first_step=first)
        try:
            sol = solve_ivp(sysm.rhs, (r0, r1), [lam0], dense_output=True, **kw)
            dense = sol.sol
        except ValueError:  # scipy 1.10: a stalled run cannot build its dense output
            sol = solve_ivp(sysm.rhs, (r0, r1), [lam0], **kw)
            t, y = sol.t, sol.y[0]
            keep = np.concatenate([[True], np.diff(t) != 0])
            t, y = t[keep], y[keep]
            if t[0] > t[-1]:
                t, y = t[::-1], y[::-1]
            herm = CubicHermiteSpline(t, y, [sysm.rhs(ti, [yi])[0] for ti, yi in zip(t, y)]) \
                if t.size > 1 else (lambda x: y[0] + 0 * np.asarray(x))
            dense = lambda x: np.atleast_2d(herm(x))  # noqa: E731 (partial solution only)
    except _TargetUndefined as e:
        rb = sysm.last_r
        msg = (f"λ(r) integrated {direction} from {origin} leaves the domain "
               f"of the target profile near r = {rb:.6g} (z' undefined at ρ = {e.args[0]:.6g}), "
               f"before r = {r1:.6g}: the director cannot reach this member there")
        return None, r0, Breakdown("target undefined", rb, float("nan"), msg), 0
    r_end = float(sol.t[-1])
    brk = None
    names = ("collapse", "blow-up", "singular denominator")
    what = {"collapse": f"collapses (λ < {LAM_MIN:g})", "blow-up": f"blows up (λ > {LAM_MAX:g})",
            "singular denominator": "hits the singular denominator νc² − λ^(2(1+ν)) s² = 0"}
    for i, te in enumerate(sol.t_events):
        if te.size:
            lam_b = float(sol.y_events[i][0][0])
            rb = float(te[0])
            msg = (f"λ(r) integrated {direction} from {origin} "
                   f"{what[names[i]]} at r = {rb:.8g} (λ = {lam_b:.6g}), before r = {r1:.6g}: "
                   "the director cannot reach this member with this anchor")
            brk = Breakdown(names[i], rb, lam_b, msg)
            break
    if brk is None and sol.status != 0:
        lam_b = float(sol.y[0, -1])
        msg = (f"λ(r) integrated {direction} from {origin} stalls at "
               f"r = {r_end:.8g} (λ = {lam_b:.6g}): {sol.message}")
        brk = Breakdown("stalled", r_end, lam_b, msg)
    return (lambda x: dense(x)[0]), r_end, brk, sol.nfev


def lambda_solution(director, z_prime, nu, r_anchor, lam_anchor, r,
                    initial_z_prime=None, r0_series=1e-4) -> LambdaSolution:
    """Like :func:`solve_lambda`, but returns a :class:`LambdaSolution` flagged with any
    breakdown instead of raising (bad input still raises)."""
    r = np.asarray(r, float)
    if r.ndim != 1 or r.size == 0 or np.any(~np.isfinite(r)) or np.any(r < 0):
        raise RevolutionError("r must be a non-empty 1-d array of finite radii ≥ 0")
    lam_anchor = _check_Lambda(lam_anchor, "λ at the anchor (lam_anchor)")
    r_anchor = float(r_anchor)
    sysm = _make_system(director, z_prime, nu, initial_z_prime, max(r.max(), r_anchor))
    d = sysm.d
    d._check(np.append(r, r_anchor))
    segments, nfev, brk = [], 0, None
    lo_cov, hi_cov = r_anchor, r_anchor

    if r_anchor == 0:
        roots = _centre_roots(sysm)
        if sysm.nu == -1:
            if not roots[0]["any"]:
                raise NonRegularCentreError(
                    "ν = −1 and the target has a cone at the axis (z'(0) ≠ 0): no regular λ(0)")
            lam_star = lam_anchor
        else:
            match = [q for q in roots if abs(q["lam0"] - lam_anchor) <= 1e-8 * lam_anchor]
            vals = ", ".join(f"{q['lam0']:.10g} (p = {q['p']:.4g}, "
                             f"{'unique' if q['unique'] else 'not unique'})" for q in roots)
            if not match:
                raise NonRegularCentreError(
                    f"λ(0) = {lam_anchor:.10g} is not a regular centre value for director "
                    f"'{d.name}' and this target: the solution through it has no finite limit "
                    f"(a tip). Regular values: {vals or 'none (the target cannot be reached '}"
                    f"{'' if vals else 'without a tip)'}")
            q = match[0]
            if not q["unique"]:
                raise NonRegularCentreError(
                    f"λ(0) = {lam_anchor:.10g} is regular but does not pick out a unique "
                    f"solution: λ − λ(0) ~ C r^p with p = {q['p']:.4g} > 0, so every C gives one. "
                    f"Anchor at r > 0 instead (regular values: {vals})")
            lam_star = q["lam0"]
        # series start λ = λ* + λ1 r + λ2 r²  from r λ' = f(λ, r)
        scale = min(d.r_max, 1.0, max(r.max(), 1e-3))
        r0 = r0_series * scale
        h, kk = 1e-3 * scale, 1e-5 * lam_star
        f = sysm.f
        g0, g1, g2 = (float(f(lam_star, x)) for x in (0.0, h, 2 * h))
        fl = (float(f(lam_star + kk, 0.0)) - float(f(lam_star - kk, 0.0))) / (2 * kk)
        fll = (float(f(lam_star + kk, 0.0)) - 2 * g0 + float(f(lam_star - kk, 0.0))) / kk**2
        fr = (4 * (g1 - g0) - (g2 - g0)) / (2 * h)
        frr = ((g2 - g0) - 2 * (g1 - g0)) / h**2
        flr = ((float(f(lam_star + kk, h)) - float(f(lam_star - kk, h))) / (2 * kk) - fl) / h
        l1 = fr / (1 - fl)
        l2 = (0.5 * fll * l1**2 + flr * l1 + 0.5 * frr) / (2 - fl)
        series = lambda x: lam_star + l1 * x + l2 * x**2  # noqa: E731
        segments.append((0.0, r0, series))
        lo_cov, hi_cov = 0.0, r0
        if r.max() > r0:
            fn, r_end, brk, n = _integrate(
                sysm, r0, float(series(r0)), float(r.max()),
                f"the centre (λ(0) = {lam_star:.6g}, series to r = {r0:.3g})")
            nfev += n
            if fn is not None:
                segments.append((r0, r_end, fn))
                hi_cov = r_end
    else:
        if r.max() > r_anchor:
            fn, r_end, brk, n = _integrate(sysm, r_anchor, lam_anchor, float(r.max()))
            nfev += n
            if fn is not None:
                segments.append((r_anchor, r_end, fn))
                hi_cov = r_end
        if r.min() < r_anchor and brk is None:
            r_in = float(r.min()) if r.min() > 0 else 1e-9 * r_anchor
            fn, r_end, brk, n = _integrate(sysm, r_anchor, lam_anchor, r_in)
            nfev += n
            if fn is not None:
                segments.append((r_end, r_anchor, fn))
                lo_cov = r_end
            if brk is None and r.min() == 0:  # the limit λ(0): must be a regular centre value
                lam_in = float(fn(np.array([r_end]))[0])
                roots = _centre_roots(sysm)
                if sysm.nu == -1 and roots[0]["any"]:
                    near = [lam_in]
                else:
                    near = [q["lam0"] for q in roots
                            if abs(q["lam0"] - lam_in) <= 1e-6 * q["lam0"]]
                if near:
                    segments.append((0.0, 0.0, lambda x, v=near[0]: v + 0 * x))
                    lo_cov = 0.0
                else:
                    msg = (f"λ(r) integrated inward from r = {r_anchor:.6g} (λ = "
                           f"{lam_anchor:.6g}) has no regular limit at r = 0: λ = {lam_in:.6g} at"
                           f" r = {r_end:.3g}; regular values "
                           f"{[round(q['lam0'], 10) for q in roots]}")
                    brk = Breakdown("no limit at r = 0", 0.0, lam_in, msg)
    sol = LambdaSolution(r, np.full(r.shape, np.nan), r_anchor, lam_anchor, sysm.nu, brk,
                         (lo_cov, hi_cov), segments, sysm, nfev)
    sol.lam = sol.lam_at(r)
    return sol


def solve_lambda(director, z_prime, nu, r_anchor, lam_anchor, r, initial_z_prime=None):
    """λ(r) at the radii ``r`` that makes ``director`` take the target profile slope z'(ρ)
    (Problem II; the ODE derived in the module docstring), through λ(r_anchor) = lam_anchor,
    integrated inward and outward from the anchor.

    ``r_anchor = 0``: the regular solution through λ(0) = lam_anchor, which must be a regular
    centre value with p < 0 (see :func:`regular_centre_values`), else NonRegularCentreError.
    ``initial_z_prime``: the initial surface z_i'(ρ) for curved → curved (None: flat sheet).
    Raises :class:`LambdaBreakdown` (with ``.kind``, ``.radius``) when the solution blows up,
    collapses, reaches the singular denominator or leaves the target before covering ``r``;
    :func:`lambda_solution` returns the flagged partial solution instead."""
    sol = lambda_solution(director, z_prime, nu, r_anchor, lam_anchor, r, initial_z_prime)
    if not sol.ok:
        b = sol.breakdown
        raise LambdaBreakdown(b.message, b.kind, b.radius, b.lam)
    return sol.lam


# ----------------------------------------------------------------------------------------------
# Selection protocols (Fig 4c–d, Fig 5) and families
# ----------------------------------------------------------------------------------------------

def centre_protocol(lam0=1.0):
    """λ(0, τ) = lam0 (Fig 4c left)."""
    return lambda tau: (0.0, lam0)


def anchor_protocol(r_a, Lambda):
    """λ(r_a, τ) = (1 − τ)(Λ + 1)/2 + τΛ at an interior radius (Fig 4c centre, r_a = r_max/4)."""
    return lambda tau: (r_a, (1 - tau) * (Lambda + 1) / 2 + tau * Lambda)


def piecewise_protocol(r_a, Lambda, tau_switch=0.55):
    """Centre λ(0) = 1 for τ ≤ τ_switch, then the anchor protocol (Fig 4c right)."""
    c, a = centre_protocol(1.0), anchor_protocol(r_a, Lambda)
    return lambda tau: c(tau) if tau <= tau_switch else a(tau)


def annulus_protocol(eps, Lambda, tau0=0.0, tau1=1.0):
    """λ(ε, τ) interpolating linearly from 1 at τ0 to Λ at τ1 (Fig 4d: (1 − τ) + τΛ; Fig 5)."""
    return lambda tau: (eps, 1 + (Lambda - 1) * (tau - tau0) / (tau1 - tau0))


def paraboloid_family(tau):
    """z_τ'(ρ) = τ ρ of the paraboloid family z_τ = τ ρ²/2."""
    return lambda rho: tau * np.asarray(rho, float)


def lambda_path(director, nu, protocol, r, tau_end=1.0, tau_start=0.0,
                z_prime_of_tau=paraboloid_family, initial_z_prime=None):
    """The activation path λ(|xy|, τ(t)) of a patterned sheet, for ``shell.activate(...,
    lam_path=...)``: τ(t) = τ_start + t (τ_end − τ_start), the profile λ(r, τ) of Problem II
    through ``protocol(τ)`` = (r_anchor, λ_anchor), solved when first asked for on the radii
    ``r`` (cached) and interpolated linearly in r. The flat member of a flat sheet (τ = 0, no
    ``initial_z_prime``) is λ ≡ 1. A profile that breaks down raises :class:`LambdaBreakdown`
    (a path through it cannot be simulated)."""
    r = np.asarray(r, float)
    cache = {}

    def profile(tau):
        if tau not in cache:
            if tau == 0 and initial_z_prime is None:
                cache[tau] = np.ones_like(r)
            else:
                ra, la = protocol(tau)
                cache[tau] = solve_lambda(director, z_prime_of_tau(tau), nu, ra, la, r,
                                          initial_z_prime)
        return cache[tau]

    def lam_path(t, xy):
        tau = float(tau_start + t * (tau_end - tau_start))
        return np.interp(np.hypot(xy[:, 0], xy[:, 1]), r, profile(tau))

    return lam_path


@dataclass
class FamilySolution:
    taus: np.ndarray
    r: np.ndarray
    lam: np.ndarray  # (n_tau, n_r), NaN past a breakdown
    solutions: list

    @property
    def ok(self):
        return all(s.ok for s in self.solutions)

    def summary(self) -> dict:
        bad = [(float(t), s.breakdown.kind, s.breakdown.radius)
               for t, s in zip(self.taus, self.solutions) if not s.ok]
        return {"n_tau": len(self.taus), "n_r": len(self.r), "ok": self.ok, "breakdowns": bad,
                "lam_range": [float(np.nanmin(self.lam)), float(np.nanmax(self.lam))]}


def solve_family(director, z_prime_of_tau, taus, protocol, r, nu, initial_z_prime=None):
    """λ(r, τ) for each τ: target z_prime_of_tau(τ), anchor protocol(τ) = (r_anchor, λ_anchor).
    Breakdowns are flagged per member (see :class:`FamilySolution.summary`)."""
    taus = np.asarray(taus, float)
    sols = []
    for tau in taus:
        ra, la = protocol(float(tau))
        sols.append(lambda_solution(director, z_prime_of_tau(float(tau)), nu, ra, la, r,
                                    initial_z_prime))
    return FamilySolution(taus, np.asarray(r, float), np.array([s.lam for s in sols]), sols)


# ----------------------------------------------------------------------------------------------
# Profile reconstruction and the pulled-back metric
# ----------------------------------------------------------------------------------------------

@dataclass
class Profile:
    """The surface of revolution rebuilt from (α, λ): ρ(r), varphi(r) (varphi(r[-1]) = 0),
    z(r) (z(r[0]) = z_start) and the arclength rate; see :func:`rebuild_profile`."""

    r: np.ndarray
    rho: np.ndarray
    varphi: np.ndarray
    z: np.ndarray
    dz: np.ndarray  # dz/dr ≥ 0

    def distance_to(self, z_target) -> float:
        """max |(z(r) − z(r0)) − (z_T(ρ(r)) − z_T(ρ(r0)))|: vertical gap to the target profile
        (an upper bound on the distance), with the height offset fixed at the first radius."""
        zt = np.asarray(z_target(self.rho), float)
        return float(np.max(np.abs((self.z - self.z[0]) - (zt - zt[0]))))

    def summary(self) -> dict:
        return {"r": [float(self.r[0]), float(self.r[-1])], "rho_max": float(self.rho.max()),
                "z_range": [float(self.z.min()), float(self.z.max())]}


def _fd_derivative(fn, r, h, lo, hi):
    """4th-order finite-difference derivative of ``fn`` at ``r`` using only [lo, hi]: central
    5-point stencil inside, one-sided 5-point stencils within 2h of an end."""
    r = np.asarray(r, float)
    out = np.empty(r.shape)
    cen = (r - 2 * h >= lo) & (r + 2 * h <= hi)
    fwd = ~cen & (r - 2 * h < lo)
    bwd = ~cen & ~fwd
    if np.any(cen):
        x = r[cen]
        out[cen] = (fn(x - 2 * h) - 8 * fn(x - h) + 8 * fn(x + h) - fn(x + 2 * h)) / (12 * h)
    for m, sgn in ((fwd, 1.0), (bwd, -1.0)):
        if np.any(m):
            x, hh = r[m], sgn * h
            out[m] = (-25 * fn(x) + 48 * fn(x + hh) - 36 * fn(x + 2 * hh) + 16 * fn(x + 3 * hh)
                      - 3 * fn(x + 4 * hh)) / (12 * hh)
    return out


def _metric_and_rates(d, geo, lam, dlam, r, nu):
    """ā (orthonormal-frame scaled) and ρ, ρ', varphi', s' (= √(det ā/ā_θθ)) at r."""
    r = np.asarray(r, float)
    s2 = d.sin2(r)
    alpha = np.arcsin(np.sqrt(np.clip(s2, 0, 1)))
    ri, dri = geo.rho(r), geo.drho(r)
    L = lam(r) if callable(lam) else np.full(r.shape, float(lam))
    dL = dlam(r) if callable(dlam) else np.full(r.shape, float(dlam))
    arr, art, att = abar_polar(alpha, L, nu, ri)
    Q = L**2 * s2 + L ** (-2 * nu) * (1 - s2)
    dQ = (2 * L * s2 - 2 * nu * L ** (-2 * nu - 1) * (1 - s2)) * dL \
        + (L**2 - L ** (-2 * nu)) * d.dsin2(r)
    rho = ri * np.sqrt(Q)
    with np.errstate(divide="ignore", invalid="ignore"):
        drho = dri * np.sqrt(Q) + ri * dQ / (2 * np.sqrt(Q))
        dvarphi = art / att
    # dz² = ā_rr − ρ'² − ρ² varphi'² = det ā/ā_θθ − ρ'² = (s' − ρ')(s' + ρ'), s' = λ^(1−ν)/√Q,
    # s' − ρ' = [λ^(1−ν) − ρ_i' Q − ρ_i Q'/2]/√Q: the residual of (★) appears undivided
    ds = L ** (1 - nu) / np.sqrt(Q)
    dz2 = (L ** (1 - nu) - dri * Q - 0.5 * ri * dQ) / np.sqrt(Q) * (ds + drho)
    return (arr, art, att), rho, drho, dvarphi, alpha, L, dz2


def _director_and_geometry(director, initial_z_prime, r):
    """The director object and its initial surface: the director's own, or the geodesic polar
    coordinates of ``initial_z_prime`` (out to just past max r) for a flat-designed director."""
    d = _as_director(director)
    geo = d.initial
    if initial_z_prime is not None and geo.flat:
        geo = geodesic_polar(initial_z_prime, float(np.max(r)) * 1.001)
    return d, geo


def rebuild_profile(director, lam, r, nu, dlam=None, initial_z_prime=None, z_start=0.0,
                    nodes=12) -> Profile:
    """Rebuild the surface of revolution encoded by (α(r), λ(r)): ρ = √ā_θθ, varphi' =
    ā_rθ/ā_θθ, z(r) = ∫ √(ā_rr − ρ'² − ρ² varphi'²) dr (composite Gauss–Legendre with ``nodes``
    points between consecutive radii). ``lam``: a callable λ(r) or a number; ``dlam``: λ'(r)
    (callable or number; None = 4th-order finite differences of ``lam`` on [r[0], r[-1]],
    h = 1e-3).
    ``r`` sorted increasing; z(r[0]) = z_start."""
    nu = _check_nu(nu)
    d, geo = _director_and_geometry(director, initial_z_prime, r)
    r = np.asarray(r, float)
    if np.any(np.diff(r) <= 0):
        raise RevolutionError("rebuild_profile: r must be strictly increasing")
    d._check(r)
    if dlam is None:
        lo, hi = float(r[0]), float(r[-1])
        dlam = 0.0 if not callable(lam) else (lambda x: _fd_derivative(lam, x, 1e-3, lo, hi))
    xg, wg = np.polynomial.legendre.leggauss(nodes)
    a, b = r[:-1], r[1:]
    pts = (0.5 * (b - a)[:, None] * (xg[None, :] + 1) + a[:, None])
    _, rho_g, drho_g, dvp_g, _, _, dz2 = _metric_and_rates(d, geo, lam, dlam, pts, nu)
    dzg = np.sqrt(np.maximum(dz2, 0))
    z = z_start + np.concatenate([[0.0], np.cumsum(0.5 * (b - a) * (dzg @ wg))])
    vp = np.concatenate([[0.0], np.cumsum(0.5 * (b - a) * (dvp_g @ wg))])
    with np.errstate(invalid="ignore"):
        varphi = vp - vp[-1]
    if r[0] == 0:  # varphi' ~ 1/r at the defect when c s ≠ 0 there
        s0 = float(d.sin2(np.float64(0.0)))
        varphi[0] = -np.inf if s0 * (1 - s0) > 0 else varphi[0]
    _, rho_r, _, _, _, _, dz2_r = _metric_and_rates(d, geo, lam, dlam, r, nu)
    dz_r = np.sqrt(np.maximum(dz2_r, 0))
    return Profile(r, rho_r, varphi, z, dz_r)


def pullback_target_metric(director, lam, dlam, r, z_prime, nu, initial_z_prime=None,
                           theta=0.3):
    """The target's metric pulled back by the axisymmetric map ρ = √ā_θθ, φ = θ + varphi(r),
    R = (ρ cos φ, ρ sin φ, z_T(ρ)), computed as dRᵀ dR (metric.pullback_metric) in the
    (r, θ) coordinates at the radii ``r``; returns (a, ā) as (..., 2, 2) arrays with ā from
    metric.abar_polar (ρ_i in place of r on a curved initial surface)."""
    nu = _check_nu(nu)
    d, geo = _director_and_geometry(director, initial_z_prime, r)
    r = np.asarray(r, float)
    (arr, art, att), rho, drho, dvp, _, _, _ = _metric_and_rates(d, geo, lam, dlam, r, nu)
    phi = theta  # varphi(r) only shifts φ; any value gives the same metric
    zp = np.asarray(z_prime(rho), float)
    cphi, sphi = np.cos(phi), np.sin(phi)
    dR = np.zeros(r.shape + (3, 2))
    dR[..., 0, 0] = drho * cphi - rho * dvp * sphi
    dR[..., 1, 0] = drho * sphi + rho * dvp * cphi
    dR[..., 2, 0] = zp * drho
    dR[..., 0, 1] = -rho * sphi
    dR[..., 1, 1] = rho * cphi
    a = pullback_metric(dR)
    ab = np.stack([np.stack([arr, art], -1), np.stack([art, att], -1)], -2)
    return a, ab
