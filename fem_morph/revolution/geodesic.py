r"""Geodesic polar coordinates (r, θ) on an initial surface of revolution z_i(ρ_i) (Sec 5.2): r is
the geodesic radius from the axis, r(ρ_i) = ∫_0^ρ_i √(1 + z_i'²) dρ, and the initial metric is
dr² + ρ_i(r)² dθ² (the flat sheet: ρ_i = r). Closed form on a paraboloid, numerical on any
z_i(ρ) smooth at the axis."""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from .common import OutOfDomainError, RevolutionError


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
