"""Director inverse (fixed λ, unknown director) against axisymmetric theory, and its refusals of
bad input."""
import math

import numpy as np
import pytest
from mpi4py import MPI

from fem_morph import inverse, meshing, revolution, targets

LAMBDA, NU = 0.85, 0.5
COMM = MPI.COMM_WORLD


def _wrap(d):
    """An angle difference of line fields (mod π) into (−π/2, π/2]."""
    return np.angle(np.exp(2j * np.asarray(d))) / 2


def _alpha_cells(res):
    """α = ψ − θ (mod π) per owned cell, θ the polar angle of the flat centroid, and r."""
    c = res.flat_centroids
    return _wrap(res.psi_cells - np.arctan2(c[:, 1], c[:, 0])), np.hypot(c[:, 0], c[:, 1])


def _all(a):
    return np.concatenate(COMM.allgather(np.asarray(a)))


def test_cone_director_is_azimuthal():
    """The cone of semi-angle β = arcsin Λ^(1+ν) is what the azimuthal director makes at λ = Λ;
    among the constant-α spirals (sin β = [Λ^(−2ν) − (Λ^(−2ν) − Λ²) sin²α] / Λ^(1−ν)) only
    α = π/2 reaches this β, so the director inverse at λ = Λ must return n = e_θ. Started away
    from it: u = the projection on the cone's base plane, ψ rotated by 0.3 rad off the
    principal directions of that flattening.

    Tolerance: β is the extreme of sin β(α), so a uniform twist δα of the director changes the
    cone only at O(δα²) and W_s at O(δα⁴): an O(ε) discretisation error of the energy leaves an
    O(ε^(1/3)) error in ψ (measured mean |α − π/2| over r > 0.3: 0.038 rad at 1.5k cells, 0.019
    at 6k from the principal start). The bounds are twice the 1.5k figures."""
    target = targets.cone(LAMBDA, NU, n_triangles=1500, embed_center=False)
    prob = inverse.DirectorProblem(target, LAMBDA, NU)
    flat = inverse.plane_projection(target.mesh)
    prob.reset(flat_xy=flat)
    prob.reset(flat_xy=flat, psi=prob.principal_director() + 0.3)
    res = prob.solve()
    assert res.converged and res.solved, res.reason
    alpha, r = _alpha_cells(res)
    err = _all(np.abs(_wrap(alpha - math.pi / 2))[r > 0.3])
    assert err.mean() < 0.08, err.mean()
    assert np.percentile(err, 90) < 0.15, np.percentile(err, 90)
    assert res.stats["q_norm_min"] > 0.5  # DG0 q: no cell is a zero of q


def _paraboloid_annulus(n_triangles):
    """z = ρ²/2 (a = 1) out to the image ρ_cap of the flat radius r_cap = r_max/2 of the
    paraboloid director at Λ = 0.8, with a hole of 0.2 ρ_cap at the axis; (design, r_cap)."""
    Lam, a = 0.8, 1.0
    design = revolution.paraboloid_director(Lam, NU, a)
    r_cap = 0.5 * design.r_max
    # ā_θθ = ρ² on the target: ρ(r) = r √q(r), q of eq. paraboloid director 1
    rho_cap = r_cap * math.sqrt(revolution._parab_q(r_cap, Lam ** (1 - NU), 0.0, a))
    target = targets.paraboloid(a, rho_cap, n_triangles=n_triangles, hole=0.2 * rho_cap)
    return target, design, r_cap


def test_paraboloid_director_recovers_alpha_of_r():
    """At λ ≡ Λ the paraboloid director α(r) of eq. paraboloid director 1 (:mod:`fem_morph.revolution`) makes
    the flat disk r ≤ r_cap the paraboloid out to ρ_cap. Unpinned, the director inverse has other
    exact solutions (measured: a lens-shaped sheet with a defect-free director, W_s < 1e-2
    everywhere), and on an annulus the axisymmetric solutions form a one-parameter family
    (r² = r_in² + 2 ∫ρ ds / Λ^(1−ν)); pinning the outer boundary onto the circle r_cap selects
    the closed form. The recovered α(r) (either branch ±α: the mirror design) must match it.

    Tolerances: the error is the regulariser's bias, O(Γ), plus mesh error (measured mean |Δα|:
    0.066 rad at Γ = 5e-3, 0.020 at Γ = 5e-4 with 1.5k cells, 0.018 at 6k cells); the bound is
    twice the Γ = 5e-4 figure, and the error must fall with Γ."""
    target, design, r_cap = _paraboloid_annulus(1500)
    errs = {}
    for Gamma in (5e-3, 5e-4):
        res = inverse.solve_director(target, design.Lambda, NU, Gamma=Gamma,
                                     pin=meshing.Disk(r_cap))
        assert res.converged and res.solved, res.reason
        alpha, r = _alpha_cells(res)
        exact = design.alpha(np.minimum(r, design.r_max))
        e = [_all(np.abs(_wrap(alpha - s * exact))) for s in (1, -1)]
        errs[Gamma] = min(e, key=np.mean)
    assert errs[5e-4].mean() < 0.04, errs[5e-4].mean()
    assert np.percentile(errs[5e-4], 90) < 0.09, np.percentile(errs[5e-4], 90)
    assert errs[5e-3].mean() > errs[5e-4].mean()


def test_impossible_cone_is_not_solved():
    """At λ = 0.95 the constant-α spirals make cones with sin β ∈ [0.95^1.5, 0.95^−1.5] =
    [0.93, 1.08]; the target cone has sin β = 0.85^1.5 = 0.78, out of reach: the minimum must
    not be reported solved (measured: no cell with W_s < 1e-2)."""
    target = targets.cone(LAMBDA, NU, n_triangles=600, embed_center=False)
    res = inverse.solve_director(target, 0.95, NU)
    assert not res.solved
    assert "not solved" in res.reason


def test_lambda_as_number_array_or_function_agree():
    """λ given as a number, as one value per owned cell, or as a function of the target position
    is the same fixed λ: the three solves must agree to round-off."""
    target = targets.cone(LAMBDA, NU, n_triangles=400, embed_center=False)
    n = target.mesh.topology.index_map(2).size_local
    psis = []
    for lam in (LAMBDA, np.full(n, LAMBDA), lambda Y: np.full(len(Y), LAMBDA)):
        res = inverse.solve_director(target, lam, NU)
        assert res.converged, res.reason
        assert np.allclose(res.lam_cells, LAMBDA)
        psis.append(np.cos(2 * res.psi_cells))
    assert np.allclose(psis[0], psis[1], atol=1e-10) and np.allclose(psis[0], psis[2], atol=1e-10)


@pytest.mark.parametrize("kw, match", [
    (dict(nu=0.6), "ν must lie in"),
    (dict(nu=-1.0), "isotropic"),
    (dict(nu=float("nan")), "finite"),
    (dict(lam=0.0), "λ must be finite and > 0"),
    (dict(lam=-0.5), "λ must be finite and > 0"),
    (dict(lam=1.0), "λ = 1 in"),
    (dict(lam=np.ones(3)), "value per owned cell"),
    (dict(lam=lambda Y: np.ones(2) * 0.8), "one value per point"),
    (dict(Gamma=-1.0), "Γ"),
])
def test_bad_input_is_refused(kw, match):
    target = targets.cone(LAMBDA, NU, n_triangles=200, embed_center=False)
    args = dict(lam=LAMBDA, nu=NU)
    args.update(kw)
    with pytest.raises(inverse.InverseInputError, match=match):
        inverse.solve_director(target, **args)


@pytest.mark.mpi
def test_parallel_equals_serial():
    """The same gmsh mesh solved on COMM_WORLD and on COMM_SELF: the same energy and the same
    multiset of cos 2ψ (partitioning only reorders cells), relative 1e-8 — measured 3e-15 at
    2 ranks, Newton run to round-off (gtol 1e-12)."""
    out = {}
    for name, comm in (("world", COMM), ("self", MPI.COMM_SELF)):
        t = targets.cone(LAMBDA, NU, n_triangles=1000, embed_center=False, comm=comm)
        r = inverse.solve_director(t, LAMBDA, NU, gtol=1e-12)
        assert r.converged, r.reason
        out[name] = (r.energy, np.sort(np.concatenate(comm.allgather(np.cos(2 * r.psi_cells)))),
                     r.solved)
    assert out["world"][0] == pytest.approx(out["self"][0], rel=1e-8)
    assert np.allclose(out["world"][1], out["self"][1], atol=1e-8)
    assert out["world"][2] == out["self"][2]


def test_mesh_sequencing_reaches_the_same_director():
    """A 4.5k-cell target is solved by mesh sequencing (600 cells, then this mesh); it must
    record its levels and recover α(r) as the direct solve does (measured mean |Δα| over all
    cells 0.0243 rad both ways on 4.6k cells, 0.98 s against 3.48 s; bound as in the 1.5k
    test)."""
    target, design, r_cap = _paraboloid_annulus(4500)
    res = inverse.solve_director(target, design.Lambda, NU, pin=meshing.Disk(r_cap))
    assert res.converged and res.solved, res.reason
    assert [d["n_cells"] for d in res.stats["levels"]][0] < 1000
    alpha, r = _alpha_cells(res)
    exact = design.alpha(np.minimum(r, design.r_max))
    err = min((_all(np.abs(_wrap(alpha - s * exact))) for s in (1, -1)), key=np.mean)
    assert err.mean() < 0.04, err.mean()


def test_cone_points_find_the_apex():
    """The chord mesh of a cone carries its apex's angle defect 2π(1 − sin β) (Gauss–Bonnet;
    the cone is flat elsewhere) at the vertices around the apex: their sum must be the closed
    form (measured 2.3e-4 off on 3k cells: the chords of a developable surface are not exactly
    developable, O(h²)), and the one cone point found lies within a mean edge of the apex. A
    smooth surface (the paraboloid annulus) has none."""
    from fem_morph.inverse import director
    t = targets.cone(LAMBDA, NU, n_triangles=3000, embed_center=False)
    _, K = director.vertex_angle_defects(t.mesh)
    total = COMM.allreduce(float(K.sum()))
    assert total == pytest.approx(2 * math.pi * (1 - LAMBDA ** (1 + NU)), abs=1e-3)
    pts = director.cone_points(t.mesh)
    assert pts.shape == (1, 3)
    assert np.linalg.norm(pts[0]) < director.mean_edge(t.mesh)
    target, _, _ = _paraboloid_annulus(1500)
    assert director.cone_points(target.mesh).shape == (0, 3)


def _misses(target, ws, point):
    """The cells with W_s ≥ 1e-3 (all ranks): (how many, the largest distance of their target
    centroid from ``point`` in mean edge lengths; 0 without misses)."""
    from fem_morph import compat
    from fem_morph.inverse import director
    mesh = target.mesh
    n = compat.owned_cells(mesh)
    Y = mesh.geometry.x[compat.cell_geometry_nodes(mesh)[:n]].mean(axis=1)
    d = _all(np.linalg.norm(Y - point, axis=1)[np.asarray(ws) >= 1e-3])
    return len(d), float(d.max(initial=0.0)) / director.mean_edge(mesh)


def test_cone_exact_director_misses_only_at_the_tip():
    """The exact director sampled on the mesh (u = X, ψ = θ + π/2) is no discrete solution at
    the cone's apex only: W_s ≥ 1e-3 in cells within 4 mean edge lengths of the cone point, and
    their number does not fall with refinement — the cone is scale-free about its apex, so the
    cells within k edge lengths of it carry the same discrete geometry at every h (measured: 66
    cells within 3.99 edges on 3k cells, 56 within 4.00 on 12k, 63 within 4.00 on 48k). Its own
    fraction is thus ≈ 1 − 60/N, below the 99 % at 3k (97.84 %): there the criterion is reached
    only by relaxing the tip (the next test). Bounds: 4.5 edges (half an edge above the
    measured reach); 40–90 cells at both sizes (the measured 56–66 ± a third: a count that
    scaled with N would be 4× apart)."""
    counts = []
    for n in (3000, 12000):
        t = targets.cone(LAMBDA, NU, n_triangles=n, embed_center=False)
        prob = inverse.DirectorProblem(t, LAMBDA, NU)
        assert prob.defects.shape == (1, 3)
        prob.reset(flat_xy=t.X, psi=lambda c: np.arctan2(c[:, 1], c[:, 0]) + math.pi / 2)
        ws = prob._ws_cells()
        count, reach = _misses(t, ws, prob.defects[0])
        assert reach < 4.5, (n, reach)
        assert 40 <= count <= 90, (n, count)
        counts.append((count, COMM.allreduce(len(ws))))
    assert 1 - counts[0][0] / counts[0][1] < 0.99, counts


def test_cone_tip_cells_reach_ws_below_1e_3():
    """At the cone's apex the exact director (e_θ about a +1 defect) sampled on the mesh is no
    solution of the discrete problem: u = X with ψ = θ + π/2 leaves W_s ≥ 1e-3 in 2.2 % of the
    3k cells, all within four edge lengths of the apex (the test above), and with Γ = 5e-4 everywhere
    the regulariser holds ψ there (W_s < 1e-3 in 97.58 % of the cells; 98.10 % at Γ = 5e-5,
    99.67 % at Γ = 5e-6, docs/director.md). Γ weighted by ``DEFECT_WEIGHT`` within
    ``defect_radius`` of the cone point found lets the tip cells relax: W_s < 1e-3 in ≥ 99 % of
    the cells (the criterion; measured 99.64 %), the cells still missing it at the tip
    (measured 11 cells, within 1.9 mean edge lengths of the cone point; bound 3 edges).

    ψ away from the apex (flat r > 0.3; at 3k the weighted disk, radius ≈ 0.47, reaches it): mean
    |Δψ| against e_θ must stay below 1.5° — measured 1.34° weighted, 1.72° with Γ unweighted,
    so the bound fails if the weighting costs accuracy beyond today's (the quartic soft mode
    sets this error, see the 1.5k test; 0.57° on 12k cells)."""
    target = targets.cone(LAMBDA, NU, n_triangles=3000, embed_center=False)
    res = inverse.solve_director(target, LAMBDA, NU)
    assert res.converged and res.solved, res.reason
    assert res.stats["frac_ws_lt_1e-3"] >= 0.99, res.stats["frac_ws_lt_1e-3"]
    pts = np.asarray(res.stats["defects"])
    assert pts.shape == (1, 3)
    count, reach = _misses(target, res.ws_cells, pts[0])
    assert reach < 3.0, (count, reach)
    alpha, r = _alpha_cells(res)
    err = _all(np.abs(_wrap(alpha - math.pi / 2))[r > 0.3])
    assert np.degrees(err.mean()) < 1.5, np.degrees(err.mean())


def test_cone_graded_towards_its_tip_meets_both_criteria_at_3k():
    """On the uniform 3k cone ψ misses 1° (mean |Δψ| over flat r > 0.3: 1.34°, 1.16° over r >
    0.5, the previous test) though the weighted disk ends at r ≈ 0.47: that error is set by the
    resolution at the tip, not in the bulk (docs/director.md, the grading table). The same
    cone meshed finer towards its apex, ``meshing.Grading(0.6, 0.5)`` (edge 0.6 h at the apex
    growing to h at flat radius 0.5, ≈ 3k cells), with the default solve must reach both:
    W_s < 1e-3 in ≥ 99 % of the cells (measured 99.14 %: a finer tip leaves more of its cells
    above 1e-3, 26 against 11) and mean |Δψ| over flat r > 0.3 below 1° (measured 0.82°; the
    99th percentile 3.68°). Both are the goal's own bounds; neither holds on the uniform mesh
    (ψ) nor on the steeper grading 0.33 : 0.8 (98.79 %)."""
    target = targets.cone(LAMBDA, NU, n_triangles=3000, embed_center=False,
                          grading=meshing.Grading(0.6, 0.5))
    res = inverse.solve_director(target, LAMBDA, NU)
    assert res.converged and res.solved, res.reason
    assert res.stats["frac_ws_lt_1e-3"] >= 0.99, res.stats["frac_ws_lt_1e-3"]
    alpha, r = _alpha_cells(res)
    err = _all(np.abs(_wrap(alpha - math.pi / 2))[r > 0.3])
    assert np.degrees(err.mean()) < 1.0, np.degrees(err.mean())


@pytest.mark.slow
def test_twister_centre_with_the_defect_weight():
    """The twister's centre is a cone point too (its map is a cone at R → 0). λ taken from the
    λ-inverse with the azimuthal director (so e_θ is the design) and held fixed, the director
    inverse with Γ weighted at the centre must do at least as well as with Γ unweighted on the
    same problem: τ = ½ (measured W_s < 1e-3 in 98.56 % of 3k cells against 97.05 %, both
    solved), and τ = 1 (W_s < 1e-2 in 99.64 % of the cells; 98.53 % unweighted, not solved).
    Whether the τ = 1 solve at the full defect weight converges by itself or through the
    continuation in the weight depends on round-off in the factorisations (measured: with one
    fill-reducing ordering it needed the continuation, with another not; solved with both):
    the continuation itself is tested below."""
    from fem_morph import directors
    for tau in (0.5, 1.0):
        t = targets.twister(tau, LAMBDA, NU, n_triangles=3000)
        lam = inverse.solve(t, directors.azimuthal(), NU, 0.005).lam_cells
        plain = inverse.solve_director(t, lam, NU, defects=None)
        res = inverse.solve_director(t, lam, NU)
        assert plain.converged and res.converged, (plain.reason, res.reason)
        assert res.solved, res.reason
        for key in ("frac_ws_lt_1e-3", "frac_ws_lt_1e-2"):
            assert res.stats[key] >= plain.stats[key], (key, res.stats[key], plain.stats[key])


def test_a_failed_solve_at_the_defect_weight_is_continued_in_the_weight(monkeypatch):
    """When the minimisation at the full defect weight does not converge, the solve starts
    again from the same state with the weights DEFECT_CONTINUATION and then DEFECT_WEIGHT, each
    from the previous minimum, and says so. The first minimisation is made to fail here (its
    result marked not converged); the continuation must end converged at DEFECT_WEIGHT, at the
    energy of the direct solve (one minimum on this cone: relative 1e-8, both to gtol) and
    with the weights' record in the statistics."""
    from fem_morph.inverse import director as dmod
    target = targets.cone(LAMBDA, NU, n_triangles=800)
    direct = inverse.solve_director(target, LAMBDA, NU)
    assert direct.converged and "continuation" not in direct.reason, direct.reason
    original, calls = dmod.DirectorProblem._minimise, []

    def first_fails(self, opt):
        r = original(self, opt)
        calls.append(r.converged)
        if len(calls) == 1:
            r.converged, r.reason = False, "made to fail"
        return r
    monkeypatch.setattr(dmod.DirectorProblem, "_minimise", first_fails)
    res = inverse.solve_director(target, LAMBDA, NU)
    assert len(calls) == 2 + len(dmod.DEFECT_CONTINUATION), calls
    assert res.converged and "continuation in the defect weight" in res.reason, res.reason
    assert [d["weight"] for d in res.stats["defect_weights"]] == \
        [dmod.DEFECT_WEIGHT, *dmod.DEFECT_CONTINUATION, dmod.DEFECT_WEIGHT]
    assert res.energy == pytest.approx(direct.energy, rel=1e-8)
