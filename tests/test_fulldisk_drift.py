"""Full-disk paraboloid (no hole) with the paraboloid director: what the FE λ near the defect
converges to (benchmarks/bench_fulldisk_paraboloid.py has the full study).

Measured there: under refinement the FE λ near the defect moves away from the regular ODE
solution λ₁ (λ(0) = 1), while it moves towards λ_Γ, the axisymmetric minimiser of the same
Γ-regularised energy (``inverse.axisym``). λ_Γ is not λ₁: the tie-breaker pulls λ towards 1,
and the ODE solutions above λ₁ leave λ = 1 towards the defect (centre exponent p < 0), so λ_Γ is
unbounded at the defect. Holding the pole, quadrature degree 2/4/6 and a node at the defect or
not change the binned FE λ by < 3e-3 (benchmark); Γ sets the distance to λ₁ (≈ Γ^0.45 at
ν = ½). The bare solves start on the defect; the default solve finds lower, off-centre minima.
"""
import math

import numpy as np
import pytest
from mpi4py import MPI

from fem_morph import inverse, revolution, targets
from fem_morph.inverse import axisym

COMM = MPI.COMM_WORLD
LAMBDA, GAMMA = 0.8, 5e-3
pytestmark = [pytest.mark.skipif(COMM.size > 1, reason="serial reference and gathered profiles"),
              pytest.mark.slow]


def _cap(design, nu, frac=0.6):
    """The target cap whose flat image stays at ``frac`` of the director's r_max (the rule of
    benchmarks/bench_inverse_minima.py)."""
    r = design.r_max
    abar_tt = ((1.5 * LAMBDA ** (1 - nu) * r**2 + 1) ** (2 / 3) - 1)
    return frac * math.sqrt(abar_tt)


def _design(nu):
    d = revolution.paraboloid_director(LAMBDA, nu, 1.0)
    return d, _cap(d, nu)


def _fe_errors(N, nu, ref_of_r, **kw):
    """Bare FE solve (one start, no sequencing) of the full disk; |λ − ref| per cell (mean over
    r > 0.1 r_cap) and of bin averages over 0.1 ≤ r/r_cap < 0.3 (max of two bins), r the
    cell's flat radius about the defect; and the pole's flat offset."""
    design, rho_cap = _design(nu)
    target = targets.paraboloid(1.0, rho_cap, n_triangles=N)
    res = inverse.solve(target, design.director(), nu, Gamma=GAMMA, starts=1, coarse=None,
                        max_it=400, **kw)
    assert res.converged, res.reason
    c, lam = res.flat_centroids, res.lam_cells
    r = np.hypot(c[:, 0], c[:, 1])
    U = res.flat_positions
    r_cap = np.hypot(U[:, 0], U[:, 1]).max()
    ref = ref_of_r(r)
    mean = np.abs(lam - ref)[r > 0.1 * r_cap].mean()
    bins = [abs(lam[k].mean() - ref[k].mean()) for k in
            (((r >= a * r_cap) & (r < (a + 0.1) * r_cap)) for a in (0.1, 0.2))]
    pole = U[np.argmin(np.hypot(target.X[:, 0], target.X[:, 1]))]
    return float(mean), float(max(bins)), float(np.hypot(*pole))


def test_axisymmetric_minimiser_is_not_the_regular_solution():
    """λ_Γ (ν = ½, Γ = 5e-3) is mesh-independent (150 vs 300 graded cells: ≤ 4e-4 measured at
    0.06 ≤ r ≤ 0.8; tolerance 2e-3), lies 0.11 above λ₁ at r = 0.06 (asserted > 0.08) and
    grows towards the defect (1.108, 1.248, 1.570 at r = 0.06, 1e-2, 1e-3); the gap to λ₁ at
    r = 0.5 shrinks with Γ (0.0315 at 5e-3, 0.0054 at 1e-4: asserted < 1/4)."""
    nu = 0.5
    design, rho_cap = _design(nu)
    m = axisym.minimiser(design, lambda p: p, nu, GAMMA, rho_cap, n=300)
    coarse = axisym.minimiser(design, lambda p: p, nu, GAMMA, rho_cap, n=150)
    small = axisym.minimiser(design, lambda p: p, nu, 1e-4, rho_cap, n=300)
    assert m.converged and coarse.converged and small.converged
    r = np.array([0.06, 0.145, 0.3, 0.5, 0.8])
    assert np.max(np.abs(m.lam_at(r) - coarse.lam_at(r))) < 2e-3
    lam1 = revolution.solve_lambda(design, lambda p: p, nu, 0.0, 1.0, r)
    assert m.lam_at(0.06) - lam1[0] > 0.08
    assert m.lam_at(1e-3) > m.lam_at(1e-2) > m.lam_at(0.06) > 1.05
    gap, gap_small = m.lam_at(0.5) - lam1[3], small.lam_at(0.5) - lam1[3]
    assert 0 < gap_small < gap / 4, (gap, gap_small)


def test_fulldisk_lambda_converges_to_the_axisymmetric_minimiser():
    """ν = 0, Γ = 5e-3, 2k → 4.5k cells (the sheet stays on the defect: pole offset 0.025,
    0.016 measured; asserted < 0.05). Against λ_Γ the error falls (per-cell mean 0.0163 →
    0.0121, centre bins 0.0338 → 0.0249 measured); against λ₁ it grows (0.0334 → 0.0378): the
    drift is the FE approaching its own continuum limit, which is not λ₁. Asserted: both λ_Γ
    errors fall, and at 4.5k the λ_Γ error is below half the λ₁ error (0.32 measured)."""
    nu = 0.0
    design, rho_cap = _design(nu)
    ref = axisym.minimiser(design, lambda p: p, nu, GAMMA, rho_cap, n=300)
    assert ref.converged, ref.reason
    lam1 = lambda r: revolution.solve_lambda(design, lambda p: p, nu, 0.0, 1.0,  # noqa: E731
                                             np.clip(r, 1e-9, None))
    m1, b1, off1 = _fe_errors(2000, nu, ref.lam_at)
    m2, b2, off2 = _fe_errors(4500, nu, ref.lam_at)
    assert max(off1, off2) < 0.05, (off1, off2)
    assert m2 < m1 and b2 < b1, ((m1, b1), (m2, b2))
    l2, _, _ = _fe_errors(4500, nu, lam1)
    assert m2 < 0.5 * l2, (m2, l2)


def test_design_member_with_tie_breaker_at_Lambda_does_not_drift():
    """The design member (a = 1 with the director designed for a = 1) has the exact solution
    λ ≡ Λ. With W_r centred at λ_rest = Λ it is the unique zero of Π ≥ 0, and the centre value Λ
    attracts towards the defect (p > 0), so the FE λ must approach Λ under refinement: the
    error near the centre must not grow from 2k to 4.5k cells. Measured with the change
    (ν = 0): per-cell mean |λ − Λ| 0.052 → 0.030, centre bins 0.072 → 0.041; asserted: both
    fall, the mean by at least 20 %."""
    nu = 0.0
    m1, b1, _ = _fe_errors(2000, nu, lambda r: np.full_like(r, LAMBDA), lam_rest=LAMBDA)
    m2, b2, _ = _fe_errors(4500, nu, lambda r: np.full_like(r, LAMBDA), lam_rest=LAMBDA)
    assert b2 <= b1 and m2 < 0.8 * m1, ((m1, b1), (m2, b2))
