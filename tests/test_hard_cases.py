"""Hard cases of the λ-inverse solver that must be handled (the full study is
benchmarks/bench_hard_cases.py, table in docs/hard-cases.md). Small meshes (~800–1200
triangles); each tolerance is set from the measured value and from what a wrong answer would
give, both quoted in the test."""
import math

import numpy as np
import pytest

from fem_morph import cases as hc, directors, inverse, meshing, metric, revolution, targets

LAMBDA = 0.85


def _mean_abs_err(res, Lambda, r_min=0.3):
    r = np.hypot(*res.flat_centroids.T)
    return float(np.abs(res.lam_cells[r > r_min] - Lambda).mean())


# ---------------------------------------------------------------- (a) pinned, ν > 0 vs ν < 0
@pytest.mark.slow
def test_pinned_positive_nu_reveals_no_solution_through_ws():
    """Paraboloid cap, uniform director, ν = +1/2: free, W_s < 1e-3 in 100 % of cells
    (measured); pinned to the unit circle (hyperbolic case, paper Sec 7.2: no solution) the
    minimiser cannot make W_s small: measured W_s < 1e-2 in 1 % of cells and not converged.
    The result must never read as a solution: either not converged, or W_s < 1e-2 in < 50 %."""
    free = inverse.solve(targets.paraboloid(1.0, 1.0, n_triangles=800), directors.uniform(0.0),
                         0.5, Gamma=0.005, max_it=100)
    assert free.converged and free.stats["frac_ws_lt_1e-3"] > 0.99
    assert free.solved, free.reason
    pinned = inverse.solve(targets.paraboloid(1.0, 1.0, n_triangles=800),
                           directors.uniform(0.0), 0.5, Gamma=0.005, max_it=100,
                           pin=meshing.Disk(1.0))
    assert pinned.stats["frac_ws_lt_1e-2"] < 0.5, pinned.stats
    assert not (pinned.converged and pinned.stats["frac_ws_lt_1e-3"] > 0.9)
    assert not pinned.solved and "not solved: W_s < 0.01" in pinned.reason, pinned.reason


# ---------------------------------------------------------------- (b) pinned cone, defect
def test_pinned_cone_negative_nu_follows_closed_form():
    """Cone Λ = 0.85, ν = −1/2 pinned to r = 0.9 (natural radius 1): λ^(1+ν) = sin β + c/r^(1+ν)
    with c = Λ^(1+ν)(1 − r_p^(1+ν)) = 0.0473. Measured at 1245 cells: mean |λ/λ_cf − 1| over
    r > 0.3 = 0.013, least-squares c = 0.0473, W_s < 1e-3 in 97.8 %, λ_max 1.47 at the tip.
    Tolerance 0.03 on the mean: the unpinned answer λ = Λ is 0.12 away, so ignoring the pin
    fails; c within 15 %; λ_max > 1.3 (the divergence, cut off by h and Γ: λ = Λ everywhere
    would give 0.85)."""
    nu, r_p = -0.5, 0.9
    beta = targets.cone_semi_angle(LAMBDA, nu)
    t = targets.cone(LAMBDA, nu, n_triangles=1200, embed_center=False)
    res = inverse.solve(t, directors.azimuthal(), nu, Gamma=0.005, max_it=200,
                        pin=meshing.Disk(r_p))
    assert res.converged, res.reason
    c = hc.cone_c_for_pin(LAMBDA, nu, r_p)
    assert c == pytest.approx(LAMBDA ** 0.5 * (1 - r_p ** 0.5))
    r = np.hypot(*res.flat_centroids.T)
    m = r > 0.3
    cf = revolution.pinned_cone_lambda(r[m], beta, c, nu)
    assert np.abs(res.lam_cells[m] / cf - 1).mean() < 0.03
    A = r[m] ** -(1 + nu)
    c_fit = A @ (res.lam_cells[m] ** (1 + nu) - math.sin(beta)) / (A @ A)
    assert c_fit == pytest.approx(c, rel=0.15)
    assert res.stats["frac_ws_lt_1e-3"] > 0.95
    assert res.stats["lam_max"] > 1.3


def test_pinned_cone_positive_nu_is_not_an_exact_solution():
    """The same pinned cone with ν = +1/2: the closed form exists, but the minimiser does not
    find it (measured W_s < 1e-2 in 0 % of cells, fitted c 0.072 vs 0.115). The W_s statistics
    must say so: W_s < 1e-2 in < 50 % of cells."""
    t = targets.cone(LAMBDA, 0.5, n_triangles=800, embed_center=False)
    res = inverse.solve(t, directors.azimuthal(), 0.5, Gamma=0.0005, max_it=100,
                        pin=meshing.Disk(0.9))
    assert res.stats["frac_ws_lt_1e-2"] < 0.5, res.stats
    assert not res.solved, res.reason


# ---------------------------------------------------------------- (c) two boundaries
def _annulus_cone(nu=-0.5, n=800):
    return targets.from_map(meshing.Annulus(0.3, 1.0), targets.twister_map(0.0, LAMBDA, nu), n)


def test_annulus_both_boundaries_incompatible_is_reported():
    """Truncated cone (0.3 ≤ R ≤ 1), ν = −1/2, outer pinned to its natural r = 1 (so c = 0) and
    inner to 0.25 instead of 0.3: no solution. Measured W_s < 1e-3 in 0 % and not converged.
    With compatible radii (0.3 and 1) and the pin tolerance set above the chord error
    (h²/(1.2), see docs/hard-cases.md), it converges with W_s < 1e-3 in 100 %."""
    h2 = meshing.h_for_count(meshing.Annulus(0.3, 1.0).area(), 800) ** 2
    ok = inverse.solve(_annulus_cone(), directors.azimuthal(), -0.5, Gamma=0.0005, max_it=100,
                       pin=inverse.Pin(hc.TwoCircles(0.3, 1.0), tags=(1, 2), tol=h2 / 1.2))
    assert ok.converged, ok.reason
    assert ok.stats["frac_ws_lt_1e-3"] > 0.99
    bad = inverse.solve(_annulus_cone(), directors.azimuthal(), -0.5, Gamma=0.0005, max_it=100,
                        pin=inverse.Pin(hc.TwoCircles(0.25, 1.0), tags=(1, 2), tol=h2 / 1.2))
    assert bad.stats["frac_ws_lt_1e-3"] < 0.5, bad.stats
    assert not (bad.converged and bad.stats["frac_ws_lt_1e-3"] > 0.9)


def test_pin_tolerance_allows_the_chord_error_of_a_small_circle():
    """The inner circle r = 0.25 of a solvable single-pin case ends ≈1.2e-3 from the curve
    whatever the stiffness (1e4 and 1e6 measured the same): the P1 chords' sagitta h²/(8r), not
    the penalty. Pin.tol alone (1e-3) used to call this a failure; the check now allows
    max(tol, h_b²). The distance must still be the chord error (> 1e-3, < h_b²), and the solve
    must be accepted because it is exact (W_s < 1e-3 in > 99 % of cells)."""
    res = inverse.solve(_annulus_cone(n=1200), directors.azimuthal(), -0.5, Gamma=0.0005,
                        max_it=100, pin=inverse.Pin(meshing.Disk(0.25), tags=(2,),
                                                    stiffness=1e6))
    assert res.stats["frac_ws_lt_1e-3"] > 0.99
    assert 1e-3 < res.stats["pin_distance_max"] <= res.stats["pin_tolerance"]
    assert res.converged, res.reason


# ---------------------------------------------------------------- (d) corners in the pin curve
def test_square_pin_with_smooth_distance_solves_own_square():
    """Square patch of the cone pinned to its own square: u = X, λ = Λ is exact. With the
    sqrt-regularised rectangle distance it converges (measured 9 it, W_s < 1e-3 in 99 %,
    mean |λ − Λ| 8e-4 at r > 0.3; tolerance 0.005, a tenth of the Γ bias seen at Λ far off)."""
    t = targets.from_map(meshing.Rectangle(1.6, 1.6), targets.twister_map(0.0, LAMBDA, -0.5),
                         800)
    res = inverse.solve(t, directors.azimuthal(), -0.5, Gamma=0.005, max_it=100,
                        pin=meshing.Rectangle(1.6, 1.6))
    assert res.converged, res.reason
    assert _mean_abs_err(res, LAMBDA) < 0.005


def test_square_pin_with_meshing_rectangle_solves_own_square():
    """meshing.Rectangle's UFL distance had sqrt(0) (NaN derivative) for nodes inside the
    square or on an edge; regularised now, the exact u = X, λ = Λ is found (measured mean
    |λ − Λ| 9.4e-4 at r > 0.3; bound 0.005 as above: a NaN derivative that stalls the pinned
    nodes leaves λ far from Λ)."""
    t = targets.from_map(meshing.Rectangle(1.6, 1.6), targets.twister_map(0.0, LAMBDA, -0.5),
                         800)
    res = inverse.solve(t, directors.azimuthal(), -0.5, Gamma=0.005, max_it=30,
                        pin=meshing.Rectangle(1.6, 1.6))
    assert res.converged, res.reason
    assert _mean_abs_err(res, LAMBDA) < 0.005


# ---------------------------------------------------------------- (e) extreme λ
def test_cone_beyond_its_validity_range_is_refused():
    """Λ = 1.8, ν = 1/2: Λ^(1+ν) = 2.4 ≥ 1, no cone; the user is told why before any solve."""
    with pytest.raises(metric.MetricInputError, match="makes no cone"):
        targets.cone(1.8, 0.5, n_triangles=200)


# ---------------------------------------------------------------- (f) poor mesh
def test_poor_mesh_still_solves():
    """Cone with interior reference nodes moved until the minimum angle is < 10° (measured
    6.9°, max aspect 5.2 at 1245 cells): converges, mean |λ − Λ| at r > 0.3 measured 0.0083
    (0.0083 on the unperturbed mesh); tolerance 0.02, below the 0.03 that Γ = 0.01 already
    produces."""
    t, q = hc.poor_mesh_cone(1200, 9.0, seed=1)
    assert q["min_angle_deg"] < 10
    res = inverse.solve(t, directors.azimuthal(), 0.5, Gamma=0.005, max_it=100)
    assert res.converged, res.reason
    assert _mean_abs_err(res, LAMBDA) < 0.02


# ---------------------------------------------------------------- (g) perturbed starts
def test_perturbed_start_converges_with_auto_and_folded_start_is_refused():
    """Smooth |δu|∞ = 0.05 and λ₀ ~ U[0.7, 1.3] per cell: "auto" converges to the same energy
    as from u = X (to 1.3e-4 relative at 800 cells, measured; TAO alone stops at iteration 1 with
    DIVERGED_LS_FAILURE). iid nodal noise of 0.05 > h/2 folds triangles and is refused."""
    t = targets.cone(LAMBDA, 0.5, n_triangles=800, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), 0.5, Gamma=0.005)
    ref = prob.solve(max_it=100)
    rng = np.random.default_rng(1)
    du = hc.smooth_field(t.X, 0.05, rng)
    lam0 = rng.uniform(0.7, 1.3, len(prob.W.sub(1).dofmap.list.array))
    prob.reset(flat_xy=t.X + du, lam=lam0)
    res = prob.solve(method="auto", max_it=100)
    assert res.converged, res.reason
    # not the same minimum to round-off: at 800 cells the perturbed start ends 1.3e-4 (relative)
    # *below* the u = X start (two nearby minima); 1e-3 still rejects a stalled solve (E ≥ 0.1)
    assert res.energy == pytest.approx(ref.energy, rel=1e-3)
    assert _mean_abs_err(res, LAMBDA) < 0.02
    with pytest.raises(inverse.InverseInputError, match="folds"):
        prob.reset(flat_xy=t.X + np.random.default_rng(0).uniform(-0.05, 0.05, t.X.shape))


# ---------------------------------------------------------------- (h) Γ
def test_large_gamma_shows_in_ws_statistics():
    """Γ = 0.1 biases λ so much that W_s < 1e-3 holds in ~1 % of cells (measured), against
    ~90 % at Γ = 1e-4: the statistics must reveal the bias (thresholds 0.2 and 0.8)."""
    t = targets.cone(LAMBDA, 0.5, n_triangles=1200, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), 0.5, Gamma=1e-4)
    small = prob.solve(max_it=100)
    prob.set_Gamma(0.1)
    prob.reset()
    big = prob.solve(max_it=100)
    assert small.converged and big.converged
    assert small.stats["frac_ws_lt_1e-3"] > 0.8
    assert big.stats["frac_ws_lt_1e-3"] < 0.2
