r"""Curved → curved (Sec 5.2): a sheet made as a surface of revolution z_i(ρ_i), in geodesic
polar coordinates (:mod:`.geodesic`), designed to become z_f at uniform λ = Λ.

(★) (see :mod:`.common`) holds with ρ_i(r) in place of r (eq. inverse design curved to curved
rev); for the paraboloid z_i = a_i ρ_i²/2 → z_f = a_f ρ²/2 it integrates in closed form
(eq. paraboloid_director_ctoc, :func:`paraboloid_to_paraboloid_director`). A director on any
initial surface is :func:`.design.design_director` with ``initial_z_prime``; the λ(r, τ) that
tracks a family from the curved sheet is the Problem II ODE of :mod:`.lambda_ode` with
``initial_z_prime`` (eq. DE curved to curved rev), whose λ ≡ 1 solves the initial member.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from .design import RevolutionDirector, _director_params, _parab_dq, _parab_q
from .geodesic import paraboloid_geodesic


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
