r"""The surface of revolution rebuilt from any (α(r), λ(r)) and the target's metric pulled back
(eq. rho_varphi): ρ = √ā_θθ, varphi' = ā_rθ/ā_θθ, z' from the rest of ā_rr (see :mod:`.common`).

Varphi
------
varphi' = ā_rθ/ā_θθ ~ 1/r at the defect (when c s ≠ 0 there): material circles near the centre
rotate without bound, so varphi is fixed up to a constant by varphi(r_ref) = 0 at the last
radius, and is −∞ at r = 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..metric import abar_polar, pullback_metric
from .common import RevolutionError, _check_nu
from .design import _as_director
from .geodesic import geodesic_polar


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
