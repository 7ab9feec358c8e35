r"""Problem I: the director α(r) that makes a sheet a target surface of revolution z(ρ) at
uniform λ = Λ (Sec 4; eqs. surface of rev solution, paraboloid director 1).

At λ = Λ, ā_θθ = ρ_i² [Λ^-2ν − (Λ^-2ν − Λ²) sin²α], and (★) (see :mod:`.common`) is an ODE
for ā_θθ alone, d ā_θθ/dr = 2 ρ_i Λ^(1−ν) / W(√ā_θθ), from ā_θθ(0) = 0; sin²α follows. The
director exists while sin²α stays in [0, 1]: r_max is where it leaves (α = π/2 for Λ < 1,
α = 0 for Λ > 1). For the paraboloid z = a ρ²/2 from the flat sheet (1 + a² ā_θθ)^{3/2} =
1 + 3/2 Λ^(1−ν) a² r² in closed form (eq. paraboloid director 1, :func:`paraboloid_director`)
and r_max solves a quadratic (:func:`paraboloid_r_max`); any other z(ρ), on the flat sheet or
on a curved initial surface (eq. inverse design curved to curved rev), is integrated
(:func:`design_director`). :class:`RevolutionDirector` carries sin²α and d sin²α/dr (finite at
r_max, where α' is not); any object with ``.alpha(r)`` and ``.r_max`` is accepted too.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from .. import directors
from .common import OutOfDomainError, RevolutionError, _check_Lambda, _check_nu
from .geodesic import GeodesicPolar, flat_coordinates, geodesic_polar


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
