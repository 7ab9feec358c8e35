"""The programmed metric ā and the metric-mismatch energies of the paper.

One formula, two back ends: every function here takes plain numpy arrays (vectorised over
leading axes, 2x2 matrices in the last two) *or* UFL expressions (2x2 UFL matrices), and
evaluates the same algebra with ``numpy`` or ``ufl`` math. Tests check that the two agree.

Notation (paper):
    ā = λ² n⊗n + λ^(-2ν) n⊥⊗n⊥ = R_ψ B² R_ψᵀ,  B = diag(λ, λ^-ν)     (eq. nematic metric)
    M = B R_ψᵀ F G⁻¹ Fᵀ R_ψ B                                        (eq. bulky_inverse_condition)
    W_s = tr(F G⁻¹ Fᵀ ā) + (J λ^(1-ν))⁻² − 3,  J² = det(F G⁻¹ Fᵀ)      (eq. W_s)
    W_r = Γ (λ² + λ⁻² − 2)                                            (eq. regularization_energy_density)

In the inverse problem ``C = F G⁻¹ Fᵀ`` is computed as ∇u ∇uᵀ with the tangential gradient of
the flat position u on the target surface (no parametrisation of the target is needed).
"""
from __future__ import annotations

import math
from numbers import Real

import numpy as np
import ufl

from .errors import InputError


class MetricInputError(InputError):
    """A physically meaningless input to the metric (λ ≤ 0, non-finite ν, ...)."""


def _is_ufl(x) -> bool:
    return isinstance(x, ufl.core.expr.Expr)


def _lib(*args):
    return ufl if any(_is_ufl(a) for a in args) else np


def _entry(A, i, j):
    """A[i, j] of a 2x2 matrix: the last two axes of a numpy array, or a UFL matrix."""
    return A[i, j] if _is_ufl(A) else np.asarray(A)[..., i, j]


def check_nu(nu) -> float:
    """ν must be a finite real number (ν = 1/2 LCE, 0 pneumatic, −1 isotropic gel)."""
    if isinstance(nu, bool) or not isinstance(nu, (Real, np.floating, np.integer)):
        raise MetricInputError(f"ν (nu) must be a real number; got {nu!r} of type "
                               f"{type(nu).__name__}")
    if not math.isfinite(float(nu)):
        raise MetricInputError(f"ν (nu) must be finite; got {nu!r}")
    return float(nu)


def check_lam(lam, what: str = "λ") -> np.ndarray:
    """λ must be finite and > 0 everywhere; the error says how many values fail and the worst."""
    arr = np.asarray(lam, dtype=float)
    bad = ~np.isfinite(arr) | (arr <= 0)
    if np.any(bad):
        n_bad = int(np.count_nonzero(bad))
        finite_bad = arr[bad][np.isfinite(arr[bad])]
        worst = f"; smallest {finite_bad.min():.6g}" if finite_bad.size else ""
        where = "" if arr.ndim == 0 else f" in {n_bad} of {arr.size} values"
        raise MetricInputError(f"{what} must be finite and > 0; got bad values{where}{worst}"
                               f" (e.g. {arr[bad].ravel()[0]!r})")
    return arr


def check_gamma(Gamma) -> float:
    if not isinstance(Gamma, (Real, np.floating)) or not math.isfinite(float(Gamma)) \
            or float(Gamma) < 0:
        raise MetricInputError(f"Γ (Gamma) must be a finite number ≥ 0; got {Gamma!r}")
    return float(Gamma)


def abar_components(psi, lam, nu):
    """(ā_11, ā_12, ā_22) in Cartesian flat coordinates (eq. nematic metric).

    n = (cos ψ, sin ψ): ā_11 = λ² c² + λ^-2ν s², ā_22 = λ² s² + λ^-2ν c², ā_12 = (λ² − λ^-2ν) c s.
    For ν = −1 (isotropic) ā = λ² I whatever ψ, and ψ is not evaluated.
    """
    lib = _lib(psi, lam)
    if isinstance(nu, Real) and nu == -1:
        if lib is ufl:
            return lam**2, 0, lam**2
        l2 = np.broadcast_to(np.asarray(lam, float) ** 2,
                             np.broadcast(np.asarray(psi), np.asarray(lam)).shape)
        return l2, np.zeros_like(l2), l2
    c, s = lib.cos(psi), lib.sin(psi)
    l_par, l_perp = lam**2, lam ** (-2 * nu)
    return (l_par * c**2 + l_perp * s**2, (l_par - l_perp) * c * s, l_par * s**2 + l_perp * c**2)


def abar_components_dlog_lam(psi, lam, nu):
    """∂(ā_11, ā_12, ā_22)/∂s at s = log λ, ψ fixed: the derivative of
    :func:`abar_components` (eq. nematic metric). With l∥ = λ², l⊥ = λ^-2ν,
    ∂l∥/∂s = 2λ² and ∂l⊥/∂s = −2ν λ^-2ν, so

        ∂ā_11/∂s = 2λ² c² − 2ν λ^-2ν s²,   ∂ā_22/∂s = 2λ² s² − 2ν λ^-2ν c²,
        ∂ā_12/∂s = (2λ² + 2ν λ^-2ν) c s;

    for ν = −1 (isotropic) 2λ² I whatever ψ, and ψ is not evaluated."""
    lib = _lib(psi, lam)
    if isinstance(nu, Real) and nu == -1:
        if lib is ufl:
            return 2 * lam**2, 0, 2 * lam**2
        l2 = np.broadcast_to(2 * np.asarray(lam, float) ** 2,
                             np.broadcast(np.asarray(psi), np.asarray(lam)).shape)
        return l2, np.zeros_like(l2), l2
    c, s = lib.cos(psi), lib.sin(psi)
    d_par, d_perp = 2 * lam**2, -2 * nu * lam ** (-2 * nu)
    return (d_par * c**2 + d_perp * s**2, (d_par - d_perp) * c * s,
            d_par * s**2 + d_perp * c**2)


def abar(psi, lam, nu):
    """ā = R_ψ diag(λ², λ^-2ν) R_ψᵀ as an (..., 2, 2) array or a 2x2 UFL matrix."""
    a11, a12, a22 = abar_components(psi, lam, nu)
    if _lib(psi, lam) is ufl:
        return ufl.as_matrix([[a11, a12], [a12, a22]])
    a11, a12, a22 = np.broadcast_arrays(a11, a12, a22)
    return np.stack([np.stack([a11, a12], -1), np.stack([a12, a22], -1)], -2)


def abar_polar(alpha, lam, nu, r):
    """(ā_rr, ā_rθ, ā_θθ) in plane polar coordinates, α the director's angle from e_r
    (eq. polarMetric)."""
    lib = _lib(alpha, lam, r)
    s2 = lib.sin(alpha) ** 2
    d = lam ** (-2 * nu) - lam**2
    return (lam**2 + d * s2, -0.5 * r * d * lib.sin(2 * alpha), r**2 * (lam ** (-2 * nu) - d * s2))


def rotation(psi):
    """R_ψ, anticlockwise rotation by ψ."""
    lib = _lib(psi)
    c, s = lib.cos(psi), lib.sin(psi)
    if lib is ufl:
        return ufl.as_matrix([[c, -s], [s, c]])
    c, s = np.broadcast_arrays(c, s)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def M_matrix(C, psi, lam, nu):
    """M = B R_ψᵀ C R_ψ B with C = F G⁻¹ Fᵀ (eq. bulky_inverse_condition); numpy only."""
    R = rotation(psi)
    lam = np.asarray(lam, float)
    B = np.zeros(np.broadcast(lam, np.asarray(psi)).shape + (2, 2))
    B[..., 0, 0], B[..., 1, 1] = lam, lam ** (-nu)
    Rt = np.swapaxes(R, -1, -2)
    return B @ Rt @ np.asarray(C) @ R @ B


def W_s(C, psi, lam, nu):
    """Inverse-problem stretch density W_s = tr(C ā) + (J λ^(1−ν))⁻² − 3, J² = det C (eq. W_s).

    ``C`` = F G⁻¹ Fᵀ (2x2, symmetric, positive definite). Equal to W(M) = tr M + 1/det M − 3 of
    the neo-Hookean membrane (eq. neohookean_membrane): ≥ 0, and 0 exactly when M = I.
    """
    a11, a12, a22 = abar_components(psi, lam, nu)
    c11, c12, c22 = _entry(C, 0, 0), _entry(C, 0, 1), _entry(C, 1, 1)
    detC = c11 * c22 - c12 * _entry(C, 1, 0)
    trace = c11 * a11 + 2 * c12 * a12 + c22 * a22
    return trace + 1 / (detC * lam ** (2 * (1 - nu))) - 3


def W_r(lam, Gamma):
    """Tie-breaking regularisation W_r = Γ (λ² + λ⁻² − 2) (eq. regularization_energy_density)."""
    return Gamma * (lam**2 + lam ** (-2) - 2)


def W_membrane(a, abar_):
    """Forward-shell stretch density tr(ā⁻¹ a) + det ā / det a − 3 of the actual metric ``a``
    against the programmed ``abar_``: the incompressible neo-Hookean membrane, up to its prefactor
    (see shell/energy.py). ≥ 0, and 0 exactly when a = ā."""
    b11, b12, b22 = _entry(abar_, 0, 0), _entry(abar_, 0, 1), _entry(abar_, 1, 1)
    a11, a12, a22 = _entry(a, 0, 0), _entry(a, 0, 1), _entry(a, 1, 1)
    det_b = b11 * b22 - b12 * b12
    det_a = a11 * a22 - a12 * a12
    # ā⁻¹ = adj(ā)/det ā, so tr(ā⁻¹ a) = (b22 a11 − 2 b12 a12 + b11 a22) / det ā
    return (b22 * a11 - 2 * b12 * a12 + b11 * a22) / det_b + det_b / det_a - 3


def pullback_metric(dR):
    """Metric a = dRᵀ dR of a map with tangent matrix dR (..., 3, 2) (eq. metric_of_general_target)."""
    dR = np.asarray(dR, float)
    return np.swapaxes(dR, -1, -2) @ dR
