"""Closed forms of the axisymmetric theory, used as test oracles: the cone of an azimuthal disk
at uniform λ (Sec 2; Modes et al.), the pinned-cone λ(r) (the general solution of the Problem II
ODE with α = π/2) and the conformal factors of the isotropic (ν = −1) disk."""
from __future__ import annotations

import math

import numpy as np

from ..metric import check_lam
from .common import RevolutionError, _check_nu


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
