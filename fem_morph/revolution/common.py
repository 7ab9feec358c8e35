r"""Notation, the matching condition (★) shared by Problems I and II, errors and input checks.

Paper Secs 4–5 (eqs. polarMetric, rho_varphi, surface of rev solution, inverse design curved to
curved rev).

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
"""
from __future__ import annotations

from ..errors import InputError
from ..metric import MetricInputError, check_lam, check_nu


class RevolutionError(InputError):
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
