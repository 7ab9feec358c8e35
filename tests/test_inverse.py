"""λ-inverse solver (Problem III) against exact solutions, and its refusals of bad input."""
import math

import numpy as np
import pytest
from mpi4py import MPI

from fem_morph import directors, inverse, meshing, metric, revolution, targets

LAMBDA, NU = 0.85, 0.5
COMM = MPI.COMM_WORLD


def _global(values, op=MPI.SUM):
    return COMM.allreduce(values, op=op)


def _mean_abs_err_outside(res, value, r_min):
    c = res.flat_centroids
    keep = np.hypot(c[:, 0], c[:, 1]) > r_min
    err = np.abs(res.lam_cells[keep] - value)
    return _global(float(err.sum())) / _global(int(keep.sum()))


@pytest.fixture(scope="module")
def twister_self():
    """The twister τ = 1 (Λ = 0.85, ν = ½, 4.5k cells, no centre node) on COMM_SELF and its
    default λ-inverse (Γ = 5e-3): (target, result), solved once for the two tests that need
    exactly this solve (mesh sequencing and the any-rank-count comparison)."""
    t = targets.twister(1.0, 0.85, 0.5, n_triangles=4500, embed_center=False,
                        comm=MPI.COMM_SELF)
    return t, inverse.solve(t, directors.azimuthal(), 0.5, Gamma=5e-3)


@pytest.fixture(scope="module")
def cone_problem():
    target = targets.cone(LAMBDA, NU, n_triangles=3000, embed_center=False)
    return inverse.InverseProblem(target, directors.azimuthal(), NU, Gamma=0.005)


def test_cone_lambda_recovers_Lambda_and_error_shrinks_with_Gamma(cone_problem):
    """The cone was built from the unit disk at λ = Λ, so (u = X, λ = Λ) has W_s = 0 up to
    discretisation; W_r pulls λ towards 1 by O(Γ). Away from the tip (r > 0.3) the mean error
    must fall as Γ falls, and be below 0.008 at Γ = 5e-3 (paper's Γ): measured 0.0165, 0.0037,
    0.0028 at Γ = 0.05, 5e-3, 5e-4 (the last near the mesh's floor), so the bound is ~2× the
    measured value and below what a Γ left at 0.05 gives."""
    errors = []
    for Gamma in (0.05, 0.005, 0.0005):
        cone_problem.reset()
        cone_problem.set_Gamma(Gamma)
        res = cone_problem.solve()
        assert res.converged, res.reason
        errors.append(_mean_abs_err_outside(res, LAMBDA, 0.3))
    assert errors[0] > errors[1] > errors[2], errors
    assert errors[1] < 0.008, errors
    # W_s is the mismatch of the metric: nearly every cell must be nearly isometric
    assert res.stats["frac_ws_lt_1e-2"] > 0.999


@pytest.mark.mpi
def test_parallel_cone_equals_serial(monkeypatch):
    """The same gmsh mesh solved on COMM_WORLD and on COMM_SELF must give the same energy and
    the same multiset of λ values (partitioning only reorders cells): relative 1e-8, far above
    round-off differences of a converged Newton solve. The partitioned Newton path itself
    (the serial twin off, as for a mesh of SERIAL_LEVELS_BELOW cells or more)."""
    monkeypatch.setattr(inverse.InverseProblem, "_serial_twin", lambda self: None)
    # Solve to gtol = 1e-12 (the decrement test stops at round-off): the soft modes make λ
    # sensitive to the stopping point, and 1e-9 left differences ~1e-7 between the two runs.
    t_world = targets.cone(LAMBDA, NU, n_triangles=1500, embed_center=False)
    r_world = inverse.solve(t_world, directors.azimuthal(), NU, Gamma=0.005, gtol=1e-12)
    t_self = targets.cone(LAMBDA, NU, n_triangles=1500, embed_center=False, comm=MPI.COMM_SELF)
    r_self = inverse.InverseProblem(t_self, directors.azimuthal(), NU, 0.005).solve(gtol=1e-12)
    assert r_world.converged and r_self.converged
    assert r_world.energy == pytest.approx(r_self.energy, rel=1e-8)
    lam_world = np.sort(np.concatenate(COMM.allgather(r_world.lam_cells)))
    assert lam_world.size == r_self.lam_cells.size
    assert np.allclose(lam_world, np.sort(r_self.lam_cells), rtol=1e-7, atol=1e-9)


def test_pinned_cone_recovers_its_disk():
    """Pinning the boundary of the cone's flattening to the unit circle: the exact solution
    (u = X, λ = Λ) satisfies the pin, so the boundary must end on the circle (penalty leaves a
    distance ~ force / k, tolerance 1e-3) and λ ≈ Λ away from the tip."""
    target = targets.cone(LAMBDA, NU, n_triangles=2000, embed_center=False)
    res = inverse.solve(target, directors.azimuthal(), NU, Gamma=0.0005,
                        pin=meshing.Disk(1.0))
    assert res.converged, res.reason
    assert res.stats["pin_distance_max"] < 1e-3
    assert _mean_abs_err_outside(res, LAMBDA, 0.3) < 0.01


def _paraboloid_target(Lambda, nu, a, frac, n):
    design = revolution.paraboloid_director(Lambda, nu, a)
    r = design.r_max
    abar_tt = (((1.5 * a**2) * Lambda ** (1 - nu) * r**2 + 1) ** (2 / 3) - 1) / a**2
    rho_cap = frac * math.sqrt(abar_tt)  # stay well inside the director's disk r ≤ r_max
    return design, rho_cap


def _fe_lambda_vs_ode(tau, n_triangles, Lam=0.8, Gamma=0.005):
    """Solve the inverse problem on an annular patch of z = τρ²/2 with the paraboloid
    director, then integrate the λ(r, τ) ODE of fem_morph.revolution from the FE λ at one radius and
    return the max difference over interior radii (binned cell averages of the FE λ)."""
    design, rho_cap = _paraboloid_target(Lam, NU, 1.0, 0.6, None)
    target = targets.paraboloid(tau, rho_cap, n_triangles=n_triangles, hole=0.15)
    res = inverse.solve(target, design.director(), NU, Gamma=Gamma)
    assert res.converged, res.reason
    c = np.concatenate(COMM.allgather(res.flat_centroids))
    lam = np.concatenate(COMM.allgather(res.lam_cells))
    r = np.hypot(c[:, 0], c[:, 1])
    lo, hi = np.quantile(r, 0.2), np.quantile(r, 0.8)   # stay away from both free boundaries
    edges = np.linspace(lo, hi, 9)
    mid = 0.5 * (edges[1:] + edges[:-1])
    fe = np.array([lam[(r >= a) & (r < b)].mean() for a, b in zip(edges[:-1], edges[1:])])
    ode = revolution.solve_lambda(design, lambda rho: tau * rho, NU, mid[0], fe[0], mid)
    return float(np.max(np.abs(fe - ode))), res


@pytest.mark.parametrize("tau", [1.0, 0.5])
def test_paraboloid_family_member_solves_the_lambda_ode(tau):
    """The FE λ of an axisymmetric target must be axisymmetric and solve the λ(r, τ) ODE
    (Problem II) through its own value at one radius; the difference is discretisation error
    (P1/DG0, binned averages) and must fall under refinement. τ = 1 is the design member
    (λ ≡ Λ is one of its solutions), τ = 0.5 a member reached only by patterned λ. An annular
    patch avoids the spiral twist at the defect that no mesh resolves (targets docstring)."""
    coarse, _ = _fe_lambda_vs_ode(tau, 1200)
    fine, res = _fe_lambda_vs_ode(tau, 4800)
    assert fine < coarse, (coarse, fine)
    assert fine < 0.01, fine
    assert res.stats["frac_ws_lt_1e-2"] > 0.99


def test_isotropic_sphere_cap_is_conformal():
    """ν = −1 on a unit-sphere cap: λ(r) must be the conformal factor 2c/(1 + c² r²) of a
    (scaled) stereographic flattening. Fit c by least squares; the fit residual measures the
    discretisation (P1/DG0 on 2.5k cells: a few 1e-3)."""
    target = targets.sphere_cap(1.0, 1.0, n_triangles=2500)
    res = inverse.solve(target, directors.uniform(0.0), -1.0, Gamma=1e-4)
    assert res.converged, res.reason
    c = res.flat_centroids
    r = np.hypot(c[:, 0], c[:, 1])
    lam = res.lam_cells
    r_all = np.concatenate(COMM.allgather(r))
    lam_all = np.concatenate(COMM.allgather(lam))
    cs = np.linspace(0.3, 3, 2701)
    resid = [np.sqrt(np.mean((lam_all - 2 * k / (1 + k**2 * r_all**2)) ** 2)) for k in cs]
    best = int(np.argmin(resid))
    assert 0 < best < len(cs) - 1, "fitted c at the edge of the search range"
    assert resid[best] < 5e-3, resid[best]
    # and it is far from a uniform λ (which would be wrong): residual of the best constant
    assert np.std(lam_all) > 10 * resid[best]


# ------------------------------------------------------------------ bad input
def test_bad_Gamma_and_nu_are_refused(cone_problem):
    target = cone_problem.target
    with pytest.raises(metric.MetricInputError, match="Gamma"):
        inverse.solve(target, directors.azimuthal(), NU, Gamma=-1.0)
    with pytest.raises(metric.MetricInputError, match="finite"):
        inverse.solve(target, directors.azimuthal(), float("nan"))


def test_unknown_options_are_refused_by_name_before_anything_is_built():
    """The keywords of the public entry points are validated first: nothing is read of the
    target (None here) when one is unknown; the minimiser's own options are routed to it."""
    with pytest.raises(inverse.InverseInputError, match="'startz'"):
        inverse.solve(None, directors.azimuthal(), NU, startz="reference")
    with pytest.raises(inverse.InverseInputError, match="'step'"):
        inverse.solve_director(None, 0.85, NU, step=0.1, coarse=None)
    with pytest.raises(inverse.InverseInputError, match="'starts'"):
        inverse.solve_director(None, 0.85, NU, starts=1)
    with pytest.raises(inverse.InverseInputError, match="unknown start 'flat'"):
        inverse.solve(None, directors.azimuthal(), NU, start="flat")
    opt = inverse.InverseOptions.of(None, starts=1, gtol=1e-7, method="tao")
    assert opt.starts == 1 and opt.minimise.gtol == 1e-7 and opt.minimise.method == "tao"
    assert inverse.InverseOptions.of(opt.minimise).minimise is opt.minimise


def test_degenerate_target_triangles_are_refused():
    def squash(X):  # collapse the half-plane x > 0 onto the y axis: zero-area triangles there
        return np.column_stack([np.minimum(X[:, 0], 0.0), X[:, 1], 0 * X[:, 0]])

    with pytest.raises(meshing.MeshQualityError, match="degenerate"):
        targets.from_map(meshing.Disk(1.0), squash, n_triangles=500)


def test_director_undefined_where_sheet_goes_is_not_converged():
    """A paraboloid cap larger than the paraboloid director's disk r ≤ r_max: the flat sheet
    must go beyond r_max, where that director is undefined; the result must say so."""
    design, rho_cap = _paraboloid_target(0.8, NU, 1.0, 1.4, None)
    target = targets.paraboloid(1.0, rho_cap, n_triangles=800)
    res = inverse.solve(target, design.director(), NU, Gamma=0.005, max_it=30)
    assert not res.converged
    assert "undefined" in res.reason


def test_unreachable_pin_curve_is_not_converged():
    """A pin circle of radius 3 for a sheet whose flattening has radius ~1 and a pull towards
    λ = 1: the penalty cannot bring the boundary there, and the result must say so."""
    target = targets.cone(LAMBDA, NU, n_triangles=800, embed_center=False)
    res = inverse.solve(target, directors.azimuthal(), NU, Gamma=0.005,
                        pin=inverse.Pin(meshing.Disk(3.0), stiffness=10.0))
    assert not res.converged
    assert "pin curve" in res.reason


# ------------------------------------------------------------------ verdict, minima, sequencing
def test_solved_is_separate_from_converged(cone_problem):
    """A converged minimiser whose W_s misses the criteria is not `solved`, and the reason
    names the criterion. With W_s < 1e-12 demanded in every cell the Γ-regularised cone
    (W_s ~ Γ² near the tip) cannot pass; with the default criteria it does (W_s < 1e-2 in
    > 99.9 % of cells, measured)."""
    cone_problem.reset()
    cone_problem.set_Gamma(0.005)
    ok = cone_problem.solve()
    assert ok.converged and ok.solved, ok.reason
    strict = inverse.InverseProblem(cone_problem.target, directors.azimuthal(), NU, 0.005,
                                    criteria=inverse.SolvedCriteria(ws_tol=1e-12,
                                                                    min_fraction=1.0))
    res = strict.solve()
    assert res.converged and not res.solved
    assert "not solved: W_s < 1e-12" in res.reason, res.reason
    assert res.summary()["solved"] is False
    with pytest.raises(inverse.InverseInputError, match="min_fraction"):
        inverse.SolvedCriteria(min_fraction=1.5)


def test_multistart_keeps_the_lowest_minimum():
    """Cone Λ = 0.85, ν = −½, Γ = 5e-3 at 800 cells has several true minima (no negative
    Hessian eigenvalue at any): from λ = 1 alone Newton ends at Π = 4.51e-4, from λ₀ = 0.8 at
    5.20e-4, through the Γ-continuation start at 4.31e-4 (measured). The default solve must
    return the lowest of its starts, record them, lie > 1 % below the single λ = 1 start, and
    warn in the reason that the starts disagree."""
    t = targets.cone(0.85, -0.5, n_triangles=800, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), -0.5, Gamma=5e-3)
    single = prob.solve(starts=1, max_it=300)
    prob.reset()
    multi = prob.solve(max_it=300)
    energies = [s["energy"] for s in multi.stats["starts"]]
    assert len(energies) >= 3 and multi.energy == pytest.approx(min(energies), rel=1e-12)
    assert multi.stats["starts"][0]["energy"] == pytest.approx(single.energy, rel=1e-10)
    assert multi.energy < 0.99 * single.energy, (multi.energy, single.energy)
    assert multi.stats["start_spread"] > 0.01
    assert "a lower one may exist" in multi.reason


def test_the_reason_warns_whenever_the_starts_reached_different_minima():
    # the serial and 2-rank twister at 288k cells kept minima 9e-5 apart without a word: any
    # spread beyond "the same minimum" (AGREE) must be said, and none below it
    from fem_morph.inverse.strategy import AGREE, _spread, _spread_warning

    assert _spread([1.0, 1.0 + 0.5 * AGREE]) < AGREE and _spread_warning(0.5 * AGREE) == ""
    w = _spread_warning(_spread([0.0141414, 0.0141402]))
    assert "different minima" in w and "a lower one may exist" in w and "0.0085 %" in w


@pytest.mark.slow
def test_mesh_sequencing_reaches_the_direct_minimum_and_the_twister_fast(twister_self):
    """Above SEQUENCE_ABOVE cells an analytic target is solved coarse to fine. On the cone
    (Λ = 0.85, ν = ½: one minimum, every start reaches it) the sequenced energy must equal the
    direct one to 1e-9 (Newton to gtol 1e-9 on both). The twister τ = 1 from the flat start:
    directly 282–319 Newton iterations at 4.5k cells; sequenced, the kept start's fine level
    43–67 (measured with two factor orderings, whose round-off moves the counts: the 67 left a
    saddle on the fine level), so it must need under a quarter of the direct solve's. The two
    land on neighbouring minima (measured 0.03–0.27 % apart): the sequenced energy must be
    within 0.5 % of the direct one (the goal of bench_inverse_minima)."""
    cone = targets.cone(0.85, 0.5, n_triangles=4500, embed_center=False)
    seq = inverse.solve(cone, directors.azimuthal(), 0.5, Gamma=0.005)
    direct = inverse.solve(cone, directors.azimuthal(), 0.5, Gamma=0.005, coarse=None,
                           starts=1)
    assert "mesh sequencing" in seq.reason and len(seq.stats["levels"]) >= 1
    assert seq.solved and direct.solved
    assert seq.energy == pytest.approx(direct.energy, rel=1e-9)
    tw, fast = twister_self  # (this test runs serially: COMM_SELF is COMM_WORLD's size)
    assert fast.converged and "mesh sequencing" in fast.reason, fast.reason
    fine_its = fast.minimiser["iterations"]
    slow = inverse.solve(tw, directors.azimuthal(), 0.5, Gamma=0.005, coarse=None, starts=1,
                         max_it=400)
    assert slow.converged and slow.iterations > 150, slow.iterations
    assert fine_its < slow.iterations / 4, (fine_its, slow.iterations)
    assert fast.energy <= slow.energy * (1 + 5e-3), (fast.energy, slow.energy)
    with pytest.raises(inverse.InverseInputError, match="coarse levels"):
        inverse.solve(cone, directors.azimuthal(), 0.5, coarse=[5000])


def test_one_point_ws_is_the_paper_rule():
    """ws_cells_1pt evaluates W_s with ψ at each flat centroid (the paper's rule), computed
    in numpy from the flat and target vertices: an independent code path from the UFL
    integral. For a uniform director ψ is the same at every point, so the two rules must agree
    to round-off (1e-10); for the azimuthal director ψ varies inside a cell, so they differ,
    most where the cells are near the defect."""
    t = targets.paraboloid(1.0, 1.0, n_triangles=600)
    res = inverse.solve(t, directors.uniform(0.3), 0.5, Gamma=0.005)
    assert np.allclose(res.ws_cells_1pt, res.ws_cells, rtol=1e-8, atol=1e-10)
    assert res.stats["one_point"]["frac_ws_lt_1e-2"] == res.stats["frac_ws_lt_1e-2"]
    cone = targets.cone(0.7, 0.5, n_triangles=600, embed_center=False)
    r2 = inverse.solve(cone, directors.azimuthal(), 0.5, Gamma=0.005)
    d = np.abs(r2.ws_cells_1pt - r2.ws_cells)
    rr = np.hypot(*r2.flat_centroids.T)
    assert d.max() > 1e-6
    assert d[rr < 0.2].mean() > d[rr > 0.6].mean()
    # The rule itself, recomputed here from the solution's flat and target vertices with the
    # neo-Hookean form W(M) = tr M + 1/det M − 3, M = B R_ψᵀ C R_ψ B (eq. neohookean_membrane),
    # ψ at each flat centroid: equal to round-off (1e-9 relative; the entries are O(1)). Guards
    # against ψ taken at a vertex or at the target centroid (those differ by up to 1e-1 near the
    # defect of the azimuthal director, where d above is largest).
    geom = cone.mesh.geometry.dofmap.array.reshape(-1, 3)[: len(r2.lam_cells)]
    P = r2.flat_positions[geom]                                   # (n, 3, 2) flat vertices
    Y = cone.mesh.geometry.x[geom]                                # (n, 3, 3) target vertices
    E = np.stack([Y[:, 1] - Y[:, 0], Y[:, 2] - Y[:, 0]], axis=-1)
    Du = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], axis=-1)
    C = Du @ np.linalg.inv(np.swapaxes(E, 1, 2) @ E) @ np.swapaxes(Du, 1, 2)
    c = P.mean(axis=1)
    psi = np.arctan2(c[:, 1], c[:, 0]) + np.pi / 2                # azimuthal: ψ = θ + π/2
    R = np.stack([np.stack([np.cos(psi), -np.sin(psi)], -1),
                  np.stack([np.sin(psi), np.cos(psi)], -1)], -2)
    B = np.zeros((len(psi), 2, 2))
    B[:, 0, 0], B[:, 1, 1] = r2.lam_cells, r2.lam_cells ** -0.5   # ν = ½
    M = B @ np.swapaxes(R, 1, 2) @ C @ R @ B
    W = np.trace(M, axis1=1, axis2=2) + 1 / np.linalg.det(M) - 3
    assert np.allclose(r2.ws_cells_1pt, W, rtol=1e-9, atol=1e-12), np.abs(r2.ws_cells_1pt - W).max()


def test_a_saddle_is_not_reported_as_a_minimum():
    """Cone Λ = 0.85, ν = −½, Γ = 5e-3 at 800 cells from λ = 1: Newton alone stops on a small
    gradient at a saddle (one negative Hessian eigenvalue, −4.9e-4 measured). The solver must
    detect it, leave it along the negative curvature and end at a minimum of lower energy
    (the LDLᵀ inertia then has no negative pivot)."""
    from fem_morph.minimise import minimise, negative_curvature
    t = targets.cone(0.85, -0.5, n_triangles=800, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), -0.5, Gamma=5e-3)
    bare = minimise(prob.problem, max_it=300)
    assert bare.converged and negative_curvature(prob.problem) > 0
    prob.reset()
    res = prob.solve(starts=1, coarse=None, max_it=300)
    assert res.converged and "saddle" in res.reason, res.reason
    assert negative_curvature(prob.problem) == 0
    assert res.energy < bare.energy * (1 - 1e-3), (res.energy, bare.energy)


@pytest.mark.mpi
def test_parallel_sequenced_solve_equals_serial(monkeypatch):
    """The default solve with mesh sequencing, the multistart and the saddle checks (the
    cone Λ = 0.85, ν = ½ at 4.5k cells: one minimum, every start reaches it) must give the
    same answer on COMM_WORLD as on COMM_SELF: energy to 1e-8 relative (Newton to gtol 1e-9;
    partitioning only reorders the sums) and the same λ values to 1e-6 (the twister:
    test_the_same_minimum_on_any_rank_count). The fine mesh partitioned (the serial twin off,
    as for a fine mesh of SERIAL_LEVELS_BELOW cells or more), the coarse level solved alone."""
    monkeypatch.setattr(inverse.InverseProblem, "_serial_twin", lambda self: None)
    t_world = targets.cone(0.85, 0.5, n_triangles=4500, embed_center=False)
    r_world = inverse.solve(t_world, directors.azimuthal(), 0.5, Gamma=0.005)
    t_self = targets.cone(0.85, 0.5, n_triangles=4500, embed_center=False,
                          comm=MPI.COMM_SELF)
    r_self = inverse.solve(t_self, directors.azimuthal(), 0.5, Gamma=0.005)
    assert r_world.solved and r_self.solved
    assert "mesh sequencing" in r_world.reason
    assert r_world.energy == pytest.approx(r_self.energy, rel=1e-8)
    lam_world = np.sort(np.concatenate(COMM.allgather(r_world.lam_cells)))
    assert np.allclose(lam_world, np.sort(r_self.lam_cells), rtol=1e-6, atol=1e-8)


def test_sequencing_levels_are_built_once_and_follow_the_target():
    """The coarse levels of mesh sequencing are meshed and compiled once per problem: a second
    default solve reuses them and gives the same answer to 1e-10; after a change of Γ the
    levels solve at the new Γ (the same energy as a fresh problem at that Γ, 1e-8: Newton to
    gtol 1e-9 from the same starts)."""
    cone = targets.cone(0.85, 0.5, n_triangles=4500, embed_center=False)
    prob = inverse.InverseProblem(cone, directors.azimuthal(), 0.5, Gamma=0.005)
    first = prob.solve()
    level = prob._levels_cache[inverse.COARSE_CELLS]
    prob.reset()
    again = prob.solve()
    assert prob._levels_cache[inverse.COARSE_CELLS] is level
    assert again.energy == pytest.approx(first.energy, rel=1e-10)
    prob.reset()
    prob.set_Gamma(0.001)
    moved = prob.solve()
    fresh = inverse.solve(cone, directors.azimuthal(), 0.5, Gamma=0.001)
    assert moved.energy == pytest.approx(fresh.energy, rel=1e-8)
    assert moved.energy < first.energy


def test_a_start_that_fails_on_a_coarse_level_does_not_stop_the_multistart():
    """The full-disk paraboloid (ν = ½, Λ = 0.8, the ρ = 0.847 cap of z = ρ²/2, 1.5k cells,
    sequenced from 600): the area-matched start λ₀ = 1.35 fails on the coarse level (its flat
    sheet grows past the director's disk). The multistart must record that start as failed
    and go on to the others, keeping the lowest converged minimum."""
    design = revolution.paraboloid_director(0.8, 0.5, 1.0)
    target = targets.paraboloid(1.0, 0.8470320087856881, n_triangles=1500)
    res = inverse.InverseProblem(target, design.director(), 0.5, Gamma=5e-3).solve(coarse=[600])
    starts = res.stats["starts"]
    failed = [s for s in starts if not s["converged"]]
    assert res.converged, res.reason
    assert failed and failed[0]["start"].endswith("(area-matched)"), starts
    best = min(s["energy"] for s in starts if s["converged"])
    assert res.energy == pytest.approx(best, rel=1e-12)


def test_an_unreached_pin_alone_makes_a_minimum_unsolved():
    """The pin criterion of the verdict on its own: the cone (exact at λ = Λ, u = X) pinned to
    the circle scaled by 1.2 with a stiffness too weak to pull it there (k = 1e-3) keeps its own
    size. W_s is small in the same fraction of cells as when pinned to its own circle
    (measured 99.06 % both; the criterion asks 95 % here so that only the pin can fail), but
    its boundary ends 0.21 from the curve (tolerance max(1e-3, h_b²) ≈ 0.012): not converged,
    not solved. Pinned stiffly to its own circle it is solved."""
    t = targets.cone(0.85, 0.5, n_triangles=600, embed_center=False)
    crit = inverse.SolvedCriteria(ws_tol=1e-2, min_fraction=0.95)
    weak = inverse.solve(t, directors.azimuthal(), 0.5, Gamma=0.005, criteria=crit,
                         pin=inverse.Pin(meshing.Disk(1.0), stiffness=1e-3, scale=1.2))
    own = inverse.solve(t, directors.azimuthal(), 0.5, Gamma=0.005, criteria=crit,
                        pin=inverse.Pin(meshing.Disk(1.0), stiffness=1e4))
    assert own.converged and own.solved, own.reason
    assert weak.stats["frac_ws_lt_tol"] >= 0.95 and own.stats["frac_ws_lt_tol"] >= 0.95
    assert weak.stats["pin_distance_max"] > 10 * weak.stats["pin_tolerance"], weak.stats
    assert not weak.converged and not weak.solved, weak.reason


def test_a_start_that_reaches_an_earlier_coarse_minimum_joins_it():
    """Cone Λ = 0.8, ν = 0.3, Γ = 5e-3 at 4.5k cells, sequenced from 600: the given (λ = 1) and
    the area-matched start reach the same coarse minimum (energies equal to 1e-12, measured),
    so the area-matched start joins the given one there instead of being followed to the fine
    mesh. That is only right if following it would have given the same fine minimum: solved
    alone from the area-matched start through the same levels, it must end at the kept energy
    (1e-8 relative: Newton to gtol 1e-9 from starts equal to round-off)."""
    t = targets.cone(0.8, 0.3, n_triangles=4500, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), 0.3, Gamma=5e-3)
    res = prob.solve()
    starts = res.stats["starts"]
    assert res.solved, res.reason
    assert [s["start"] for s in starts][0] == "given" and len(starts) == 2, starts
    assert starts[1].get("joined") == "given" and starts[1]["joined_at"] < 1000, starts
    assert "joined given" in res.reason and "lowest of 2 converged starts" in res.reason
    lam_a = float(starts[1]["start"].split("=")[1].split()[0])
    opt = inverse.InverseOptions()
    first = prob._level(inverse.COARSE_CELLS)        # the same coarse mesh, reset
    x0 = first.problem.state_vector()
    its = first._begin(x0, lam_a, None, (), opt)      # the area-matched start ...
    info, note = prob._follow_levels([first], opt, its)   # ... followed, joining nothing
    x0.destroy()
    assert not note and "joined" not in info[-1]
    prob.start_from(first.transfer_state())
    own = prob._minimise(opt)
    assert own.converged
    assert own.energy == pytest.approx(res.energy, rel=1e-8), (own.energy, res.energy)


def test_failed_starts_are_reported_and_not_compared():
    """A start that fails is listed as failed with why, left out of the count and of the
    spread, and named in the reason; the kept minimum is the lowest converged one."""
    design = revolution.paraboloid_director(0.8, 0.5, 1.0)
    target = targets.paraboloid(1.0, 0.8470320087856881, n_triangles=1500)
    res = inverse.InverseProblem(target, design.director(), 0.5, Gamma=5e-3).solve(coarse=[600])
    starts = res.stats["starts"]
    failed = [s for s in starts if not s["converged"]]
    ok = [s for s in starts if s["converged"]]
    assert failed and all(s.get("failed") for s in failed), starts
    assert f"lowest of {len(ok)} converged starts" in res.reason, res.reason
    assert "failed, not compared: " + failed[0]["start"] in res.reason, res.reason
    e = [s["energy"] for s in ok]
    assert res.stats["start_spread"] == pytest.approx((max(e) - min(e)) / min(e), abs=1e-15)


def test_the_saddle_check_reads_newtons_inertia_only_when_it_proves_a_minimum():
    """The saddle of the 800-cell cone Λ = 0.85, ν = −½, Γ = 5e-3 (one negative Hessian
    direction): Newton started next to it and run to gtol 1e-14 returns to it, its last step
    factorising the unshifted Hessian at the final state (Newton decrement at round-off) —
    that factorisation has the negative pivot. The solve must not take it for a minimum: it
    leaves the saddle and ends where the separate LDLᵀ inertia finds no negative direction.
    At a minimum reached the same way the Newton factorisation answers the check."""
    from fem_morph.minimise import minimise, negative_curvature
    t = targets.cone(0.85, -0.5, n_triangles=800, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), -0.5, Gamma=5e-3)
    bare = minimise(prob.problem, max_it=300)
    assert bare.converged and negative_curvature(prob.problem) == 1
    tight = inverse.InverseOptions().but(gtol=1e-14, rtol=0.0, max_it=50)

    def near_saddle():
        prob.problem.set_state(saddle)
        a = prob.w.x.array
        a[prob._all_s] += 1e-4 * np.sin(np.arange(len(prob._all_s)))
        prob.w.x.scatter_forward()

    saddle = prob.problem.state_vector()
    near_saddle()
    r = minimise(prob.problem, tight.minimise.but(method="lm"))
    assert r.converged and r.inertia == 1 and r.inertia_step == 0.0, (r.inertia, r.reason)
    near_saddle()
    res = prob._minimise(tight)
    assert res.converged and "saddle" in res.reason, res.reason
    assert negative_curvature(prob.problem) == 0
    assert res.energy < bare.energy * (1 - 1e-3)
    reads = prob._inertia_reads
    prob._minimise(tight)   # from that minimum: Newton's own factorisation proves it
    assert prob._inertia_reads == reads + 1
    saddle.destroy()


@pytest.mark.parametrize("coarse", [None, [300]])
def test_a_start_that_repeats_an_earlier_one_is_not_tried(coarse):
    """A planar target (the unit disk tilted out of its plane: an isometry of the reference
    disk) has area-matched λ₀ = 1 to round-off, so that start is the given one (u = X, λ = 1):
    the same computation, which can reach no other minimum. It is listed as not tried, joined
    to the given start at its start (0 iterations), and the solve is the one in which it ran:
    the same kept energy and the same count of starts run (it fails with the start tried)."""
    c, s_ = math.cos(0.4), math.sin(0.4)

    def tilt(P):
        return np.column_stack([P[:, 0], c * P[:, 1], s_ * P[:, 1]])

    t = targets.from_map(meshing.Disk(1.0), tilt, 1200)
    prob = inverse.InverseProblem(t, directors.uniform(0.3), 0.5, Gamma=5e-3)
    assert prob.area_matched_lambda() == pytest.approx(1.0, rel=1e-12)
    res = prob.solve(coarse=coarse)
    starts = res.stats["starts"]
    assert starts[1]["start"].endswith("(area-matched)"), starts
    assert starts[1].get("not_tried") and starts[1]["iterations"] == 0, starts
    assert starts[1]["joined"] == "given" and starts[1]["energy"] == starts[0]["energy"]
    assert len(starts) == 2, starts        # the given and its repeat agree: the multistart ends
    prob.reset()
    alone = prob.solve(starts=1, coarse=coarse)
    assert res.energy == pytest.approx(alone.energy, rel=1e-12)
    assert res.iterations == alone.iterations


def test_a_saddle_reached_after_a_move_is_still_a_saddle():
    """The read of Newton's last factorisation accepts any move of a converged Newton run (the
    forward shell's rule), so the guarantee rests on that factorisation seeing the negative
    direction. The saddle of the 800-cell cone Λ = 0.85, ν = −½, Γ = 5e-3: Newton started next
    to it with the default tolerances stops on the gradient norm after moving (the move > 0,
    unlike the decrement stop), its last unshifted factorisation having the negative pivot; the
    solve must leave the saddle and end where the separate inertia has no negative direction.
    Where the read has nothing to say — no converged Newton run since the state was set, or a
    record of another energy (a stale 0) — the separate check runs and finds the saddle."""
    from fem_morph.minimise import minimise, negative_curvature
    t = targets.cone(0.85, -0.5, n_triangles=800, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), -0.5, Gamma=5e-3)
    bare = minimise(prob.problem, max_it=300)
    assert bare.converged and negative_curvature(prob.problem) == 1
    saddle = prob.problem.state_vector()
    opt = inverse.InverseOptions()

    def near_saddle():
        prob.problem.set_state(saddle)
        a = prob.w.x.array
        a[prob._all_s] += 1e-4 * np.sin(np.arange(len(prob._all_s)))
        prob.w.x.scatter_forward()

    near_saddle()
    r = minimise(prob.problem, opt.minimise.but(method="lm"))
    assert r.converged and r.inertia == 1 and r.inertia_step > 0, (r.inertia, r.inertia_step)
    assert r.energy == pytest.approx(bare.energy, rel=1e-8)   # back at the saddle
    near_saddle()
    res = prob._minimise(opt)
    assert res.converged and "saddle" in res.reason, res.reason
    assert negative_curvature(prob.problem) == 0
    assert res.energy < bare.energy * (1 - 1e-3)
    # no Newton record for the state: the separate check runs, and sees the saddle
    prob.problem.set_state(saddle)
    prob.problem.newton_inertia = None
    checks = prob._inertia_checks
    assert prob._inertia(bare) == 1 and prob._inertia_checks == checks + 1
    # a record of another energy claiming a minimum is not believed
    prob.problem.newton_inertia = (0, res.energy, 0.0)
    assert prob._inertia(bare) == 1 and prob._inertia_checks == checks + 2
    saddle.destroy()


def test_reading_newtons_inertia_leaves_the_answer_unchanged(monkeypatch):
    """The ν = −1 sphere cap (2k cells, Γ = 5e-3 and 1e-4, the conformal start): Newton stops
    on the gradient norm after a move (measured 1e-5 and 1e-7 at 18k), so the saddle check is
    read from its last factorisation, not factorised; with every check factorised
    (``INERTIA_STEP = -1``) the solve is the same computation otherwise: Π and λ equal
    bit for bit (the check does not move the state)."""
    from fem_morph.inverse import strategy
    t = targets.sphere_cap(1.0, 1.0, n_triangles=2000)
    for G in (5e-3, 1e-4):
        out = {}
        for step in (math.inf, -1.0):
            monkeypatch.setattr(strategy, "INERTIA_STEP", step)
            p = inverse.InverseProblem(t, directors.uniform(0.0), -1.0, Gamma=G)
            r = p.solve()
            assert r.converged and r.stats["start"] == "conformal", r.reason
            out[step] = (r, p._inertia_reads, p._inertia_checks)
        (a, reads, checks), (b, reads_b, checks_b) = out[math.inf], out[-1.0]
        assert (reads, checks) == (1, 0) and (reads_b, checks_b) == (0, 1)
        assert a.minimiser["inertia_step"] > 0     # stopped on the gradient after a move
        assert a.energy == b.energy and a.iterations == b.iterations
        assert np.array_equal(a.lam_cells, b.lam_cells)


PILL = meshing.Pill(4.0, 2.0)  # Fig 7's domain


@pytest.fixture(scope="module")
def channel_family():
    """Fig 7's family of bent channels (ψ = π cos(6x)/4 on the 4 × 2 pill, Λ = 0.7, ν = −½):
    the τ = 0 channel activated at t = 0.01 on 2 000 cells by every rank alone (the same
    targets on any rank count), as a :class:`targets.BentChannel`; built once, for the tests
    that need it."""
    from fem_morph import shell
    mesh = meshing.mesh_domain(PILL, 2000, comm=MPI.COMM_SELF)
    ch = shell.activate(mesh, directors.cosine(np.pi / 4, 6.0), -0.5, 0.7, 0.01)
    assert ch.converged, ch.reason
    return targets.BentChannel(ch, MPI.COMM_SELF, c=1.5)


@pytest.mark.mpi
@pytest.mark.parametrize("case", ["twister", "twister with centre node", "cone nu=0.3",
                                  "channel tau=-1"])
def test_the_same_minimum_on_any_rank_count(case, request):
    """The default solve (mesh sequencing from 600 cells, multistart, saddle checks) on
    COMM_WORLD and on COMM_SELF: the twister τ = 1 (Λ = 0.85, ν = ½) without and with a node
    at the centre, the cone Λ = 0.8, ν = 0.3 and Fig 7's channel member τ = −1 (ν = −½, pinned
    to the pill) at 4.5k cells. Every start takes the same
    Newton iterations (every rank solves the serial twin: the serial run's paths) and ends at
    the same energy (relative 1e-8), the same start is kept, and the kept minimum has the same
    λ per cell (relative 1e-6, matched by the target cell's centroid: the partition renumbers
    cells). Before the coarse levels were solved by every rank alone the twister's partitioned
    coarse Newton paths amplified round-off onto minima 0.2 % apart; before the fine mesh was
    (its serial twin), a start of the twister with a centre node (the given one, or the
    shifted one, from run to run) ended up to 0.15 % apart and every 2-rank run took other
    iteration counts than the serial one.
    The tolerances: the partitioned mesh only polishes the serial state (Newton from a
    converged state), so the two differ by round-off amplified by the conditioning, far below
    both; any two distinct minima measured differ by more than 1e-5."""
    from scipy.spatial import cKDTree
    if case == "twister with centre node" and COMM.size == 1:
        pytest.skip("compares a partitioned solve with a serial one (mpirun -n 2)")
    d, pin = directors.azimuthal(), None
    if case.startswith("twister"):
        embed = case == "twister with centre node"
        make = lambda comm: targets.twister(1.0, 0.85, 0.5, n_triangles=4500,  # noqa: E731
                                            embed_center=embed, comm=comm)
        nu = 0.5
    elif case.startswith("channel"):
        bent = request.getfixturevalue("channel_family").map(-1.0)
        make = lambda comm: targets.from_map(PILL, bent, n_triangles=4500,  # noqa: E731
                                             name="channel", comm=comm)
        nu, d, pin = -0.5, directors.cosine(np.pi / 4, 6.0), inverse.Pin(PILL)
    else:
        make = lambda comm: targets.cone(0.8, 0.3, n_triangles=4500,  # noqa: E731
                                         embed_center=False, comm=comm)
        nu = 0.3
    out = {}
    for name, comm in (("world", COMM), ("self", MPI.COMM_SELF)):
        if case == "twister" and name == "self":  # the same solve as make(COMM_SELF)'s
            t, r = request.getfixturevalue("twister_self")
        else:
            t = make(comm)
            r = inverse.solve(t, d, nu, Gamma=5e-3, pin=pin)
        assert r.converged, r.reason
        n = len(r.lam_cells)
        geom = t.mesh.geometry.dofmap.array.reshape(-1, 3)[:n]
        cent = t.mesh.geometry.x[geom].mean(axis=1)
        if name == "world":
            cent = np.vstack(COMM.allgather(cent))
            lam = np.concatenate(COMM.allgather(r.lam_cells))
        else:
            lam = r.lam_cells
        starts = [(d["start"], d["energy"], (d["converged"], d["iterations"]))
                  for d in r.stats["starts"]]
        kept = r.reason.split("converged starts: ")[1].split(" ")[0].rstrip(";)")
        out[name] = (r.energy, cent, lam, starts, kept)
        if name == "world" and COMM.size > 1:
            assert "serial_twin" in r.stats and "solved by every rank alone" in r.reason
    (e_w, c_w, l_w, s_w, k_w), (e_s, c_s, l_s, s_s, k_s) = out["world"], out["self"]
    assert k_w == k_s and [s[::2] for s in s_w] == [s[::2] for s in s_s], (s_w, s_s)
    for (name, a, _), (_, b, _) in zip(s_w, s_s):
        assert a == pytest.approx(b, rel=1e-8, nan_ok=True), (name, a, b)
    assert e_w == pytest.approx(e_s, rel=1e-8)
    dist, idx = cKDTree(c_s).query(c_w)
    assert len(l_w) == len(l_s) and dist.max() < 1e-12
    assert np.allclose(l_w, l_s[idx], rtol=1e-6, atol=0.0), np.abs(l_w / l_s[idx] - 1).max()


@pytest.mark.mpi
def test_the_serial_twin_is_the_serial_mesh():
    """The serial twin's target (targets.serial_copy: the mesh rank 0 distributed, gathered
    from the partition) is the mesh that gmsh makes of the same domain, edge length and grading
    on one rank, bit for bit: node coordinates, reference X, cells, boundary tags (an inner
    boundary, tag 2, too), graded or not, on any rank count. Its maps carry X and the cells
    exactly (InverseProblem._twin_matches); one node moved by one ulp, or the cells permuted,
    is refused, so the partitioned solve runs instead of a solve on another mesh."""
    makes = [lambda g: targets.twister(1.0, 0.85, 0.5, n_triangles=600, grading=g),
             lambda g: targets.paraboloid(1.0, 1.0, n_triangles=600, hole=0.3, grading=g)]
    for make in makes:
        for grading in (None, meshing.Grading(0.6, 0.5)):
            t = make(grading)
            copy, nodes, cells = targets.serial_copy(t)
            again = targets.from_map(t.reference, t.R, h=t.sheet.h, embed=t.embed,
                                     comm=MPI.COMM_SELF, grading=t.sheet.grading)
            for a, b in ((copy.mesh.geometry.x, again.mesh.geometry.x), (copy.X, again.X),
                         (copy.mesh.geometry.dofmap.array, again.mesh.geometry.dofmap.array),
                         (copy.sheet.facet_tags.indices, again.sheet.facet_tags.indices),
                         (copy.sheet.facet_tags.values, again.sheet.facet_tags.values)):
                assert np.array_equal(a, b), (t.reference, grading)
            assert (copy.sheet.h, copy.sheet.grading, copy.embed) == (t.sheet.h, grading, t.embed)
            assert set(np.unique(copy.sheet.facet_tags.values)) == (
                {1, 2} if isinstance(t.reference, meshing.Annulus) else {1})
            assert np.array_equal(copy.X[nodes], t.X)
    prob = inverse.InverseProblem(t, directors.azimuthal(), 0.5, Gamma=5e-3)
    twin = inverse.InverseProblem(again, directors.azimuthal(), 0.5, Gamma=5e-3)
    assert prob._twin_matches(twin, nodes, cells)
    assert not prob._twin_matches(twin, nodes, np.roll(cells, 1))
    k = len(again.X) // 2
    again.X[k, 0] = np.nextafter(again.X[k, 0], np.inf)
    assert not prob._twin_matches(twin, nodes, cells)


def test_a_start_joins_only_an_earlier_minimum_of_equal_energy():
    """Joining is decided on energies equal to AGREE (relative): a level minimum 1e-3 above
    an earlier start's is another minimum and is followed on; one within 1e-7 of it joins."""
    t = targets.cone(0.85, 0.5, n_triangles=600, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), 0.5, Gamma=5e-3)
    opt = inverse.InverseOptions()
    info, _ = prob._follow_levels([prob], opt)
    E = info[0]["energy"]
    for factor, joins in ((1 + 1e-3, False), (1 - 1e-3, False), (1 + 1e-7, True)):
        seen = [{"start": "given", "fine": object(),
                 "levels": [{"converged": True, "energy": E * factor}]}]
        prob.reset()
        info, note = prob._follow_levels([prob], opt, seen=seen)
        assert not note and ("joined" in info[-1]) == joins, (factor, info)
