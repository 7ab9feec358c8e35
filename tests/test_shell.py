"""Tests of fem_morph.shell (forward activation). Coarse meshes (≤ ~2.5k triangles); the
benchmark (benchmarks/bench_shell.py) has the heavy runs. Every tolerance below is a measured
discretisation error (noted) with a margin, so each test fails when the physics is wrong:
e.g. a wrong ā exponent changes the cone angle by degrees, a missing bending term lets the
tip crumple, a broken path driver fails the failure test."""
import dataclasses
import gc
import math
import weakref

import numpy as np
import pytest
from conftest import cone_on_world_and_self
from mpi4py import MPI

from fem_morph import analysis, directors, meshing, revolution as rv, shell, transfer
from fem_morph.errors import InputError
from fem_morph.minimise import MinimiseOptions, MinimiseOptionsError, minimise
from fem_morph.shell import energy
from fem_morph.shell.energy import options_of

T = 0.01  # thickness for the tests (disk radius 1)


def _cone_error(n, lam, nu, t, bending=None):
    mesh = meshing.disk(1.0, n_triangles=n)
    r = shell.activate(mesh, directors.azimuthal(), nu, lam, t, bending=bending)
    assert r.converged, r.reason
    return abs(analysis.cone_angle(r.positions, mesh.comm) - float(rv.cone_angle(lam, nu))), r


@pytest.mark.slow
@pytest.mark.parametrize("lam,nu", [(0.85, 0.5), (0.7, 0.0)])
def test_cone_angle_converges_with_h_and_t(lam, nu):
    # the hinge model, whose mesh error dominates at these sizes (the Koiter model's is below
    # its finite-thickness offset already at 600 cells: tests/test_shell_koiter.py)
    e_coarse, _ = _cone_error(600, lam, nu, T, bending="hinge")
    e_fine, r = _cone_error(2400, lam, nu, T, bending="hinge")
    # thinner sheet on the same branch: continue in t from the converged state. (A fresh
    # activation at t/2 can pick another of the near-degenerate tip minima — seen once with
    # OpenBLAS's rounding: 3.7° off with the tip popped — which says nothing about t.)
    sh = r.shell
    sh.set_thickness(T / 2)
    thin = minimise(sh.problem, method="auto", max_it=60)
    assert thin.converged, thin.reason
    e_thin = abs(analysis.cone_angle(sh.positions(), sh.comm) - float(rv.cone_angle(lam, nu)))
    # measured (0.85, 0.5): ≈ 0.5°, 0.37°, 0.3°; (0.7, 0): similar. Tolerance 0.8° on the
    # finest: a wrong exponent in ā (λ^ν instead of λ^-ν) moves β by > 5°
    assert math.degrees(e_fine) < 0.8
    assert e_fine < e_coarse  # error shrinks with h ...
    assert e_thin < e_fine  # ... and with t
    assert r.stretch_energy > 0 and r.bend_energy > 0


@pytest.mark.mpi
def test_cone_mpi_matches_serial():
    # Under mpirun -n 2: the 2-rank activation (mesh sequencing, 5k cells: path on 600, Newton
    # on 1.7k and 5k) and a serial one of the same mesh on COMM_SELF, in the same run, reach
    # the same state. Measured: energies equal to 2e-14 relative, β to 1e-11°; tolerances 1e-9
    # and 1e-3° leave room for the LU's round-off on other machines (another local minimum of
    # the tip differs by > 0.1° and 1e-3 in energy).
    out = cone_on_world_and_self(5000, T, bending="hinge")
    for _, _, res in out.values():
        assert len(res.levels) == 3, res.levels
    (e_w, b_w, r), (e_s, b_s, _) = out["world"], out["self"]
    assert abs(e_w - e_s) < 1e-9 * e_s, (e_w, e_s)
    assert abs(math.degrees(b_w - b_s)) < 1e-3, (math.degrees(b_w), math.degrees(b_s))
    assert math.degrees(abs(b_w - float(rv.cone_angle(0.85, 0.5)))) < 0.8
    n = MPI.COMM_WORLD.allreduce(len(r.positions), op=MPI.SUM)
    assert n == r.shell.n_nodes_global


@pytest.mark.slow
def test_mesh_sequencing_reaches_the_state_of_the_whole_path():
    """coarse=[1200] (path on 1.2k cells, Newton on 2.4k from the smooth interpolant) against
    the whole path on 2.4k cells: the same minimum (measured: energies equal to 1e-15
    relative; tolerance 1e-9 relative and 1e-3°, far below the gap to the nearest other tip
    state: from a 600-cell path Newton lands 40 % higher in Π), with far fewer iterations on
    the fine mesh (measured 7 vs 165: the test asks for fewer than a third)."""
    mesh = meshing.disk(1.0, n_triangles=2400)
    whole = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, coarse=None)
    seq = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T,
                         coarse=[shell.AUTO_COARSEST_KOITER])
    assert whole.converged and seq.converged, (whole.reason, seq.reason)
    assert "mesh sequencing" in seq.reason and whole.levels == []
    assert abs(seq.energy - whole.energy) < 1e-9 * whole.energy, (seq.energy, whole.energy)
    b_w, b_s = (analysis.cone_angle(r.positions, mesh.comm) for r in (whole, seq))
    assert abs(math.degrees(b_w - b_s)) < 1e-3
    assert seq.levels[-1]["iterations"] * 3 < whole.iterations, (seq.levels, whole.iterations)


def test_prolong_reproduces_a_smooth_surface():
    """The smooth interpolant of a coarse shape is O(h³) on a smooth surface and beats the
    linear one (the point of using it); nodes outside the coarse polygon are extrapolated
    from the nearest cell, not NaN."""
    coarse = meshing.disk(1.0, n_triangles=600)
    sh = shell.Shell(coarse, T)
    f = lambda xy: np.column_stack([xy, 0.5 * np.sin(2 * xy[:, 0]) * np.cos(xy[:, 1])])
    sh.set_positions(f)
    fine = meshing.disk(1.0, n_triangles=5000)
    xy = fine.geometry.x[:, :2]
    ct, lin = transfer.prolong(sh, xy, sh.comm), transfer.prolong(sh, xy, sh.comm, smooth=False)
    assert np.all(np.isfinite(ct))
    e_ct, e_lin = (np.abs(p - f(xy)).max() for p in (ct, lin))
    # measured max errors: 1.2e-3 (smooth) vs 3.7e-3 (linear) at h ≈ 0.11
    assert e_ct < 0.5 * e_lin, (e_ct, e_lin)
    assert e_lin < 0.02


def test_auto_levels():
    assert shell.auto_levels(3000) == []
    lv = shell.auto_levels(18000)
    assert lv[0] == shell.AUTO_COARSEST and len(lv) == 2
    ratios = np.diff(np.log(lv + [18000]))
    assert np.all(ratios <= math.log(shell.AUTO_RATIO) + 1e-12)
    mesh = meshing.disk(1.0, n_triangles=300)
    n = mesh.topology.index_map(0).size_local
    with pytest.raises(shell.ShellInputError, match="array of positions belongs to one mesh"):
        shell.activate(mesh, directors.azimuthal(), 0.5, 0.9, T, coarse=[100],
                       start=np.zeros((n, 3)))
    with pytest.raises(shell.ShellInputError, match="triangle count"):
        shell.activate(mesh, directors.azimuthal(), 0.5, 0.9, T, coarse=[10])


def test_average_cells_restricts_a_pattern_to_a_coarser_mesh():
    """transfer.average_cells, the restriction of per-cell λ and b̄ to mesh sequencing's coarse
    levels: a constant stays exactly constant, no mean is larger in size than the largest fine
    value, the fine area is shared out once (the coarse means weighted by the fine cells'
    areas give Σ A v to round-off), and cell-to-cell noise is averaged down where a
    nearest-centroid sample keeps it: i.i.d. noise over ≈ 6 fine cells per coarse cell keeps
    ≈ 1/6 of its variance (measured 0.18–0.22 for three seeds, 2 449 → 431 cells; bound 0.4),
    a sample all of it (1.00–1.07; bound 0.6)."""
    fine = meshing.disk(1.0, n_triangles=2400)
    coarse = meshing.disk(1.0, n_triangles=400)
    comm = fine.comm
    C = meshing.cell_vertices(fine).mean(axis=1)
    A = np.abs(meshing.signed_areas(meshing.cell_vertices(fine)))
    xy = meshing.cell_vertices(coarse).mean(axis=1)
    n_c = comm.allreduce(len(xy))
    const = transfer.average_cells(np.full((len(C), 2, 2), 0.7), C, A, xy, comm)
    assert const.shape == (len(xy), 2, 2) and np.allclose(const, 0.7, rtol=0, atol=1e-15)
    rng = np.random.default_rng(3 + comm.rank)
    noise = rng.standard_normal(len(C))
    avg = transfer.average_cells(noise, C, A, xy, comm)
    smp = transfer.sample_cells(noise, C, xy, comm)
    assert (comm.allreduce(float(np.abs(avg).max()), op=MPI.MAX)
            <= comm.allreduce(float(np.abs(noise).max()), op=MPI.MAX))
    var = lambda v, n: comm.allreduce(float(np.sum(v**2))) / n
    n_f = comm.allreduce(len(C))
    assert var(avg, n_c) < 0.4 * var(noise, n_f), (var(avg, n_c), var(noise, n_f))
    assert var(smp, n_c) > 0.6 * var(noise, n_f)
    # the area shared out once: weights of the coarse cells = fine area nearest to them
    from scipy.spatial import cKDTree
    XY = np.vstack(comm.allgather(xy))
    near = cKDTree(XY).query(np.vstack(comm.allgather(C)))[1]
    W = np.bincount(near, np.concatenate(comm.allgather(A)), minlength=len(XY))
    total = float(np.sum(W * np.concatenate(comm.allgather(avg))))
    exact = comm.allreduce(float(np.sum(A * noise)))
    assert abs(total - exact) < 1e-12 * comm.allreduce(float(np.sum(A * np.abs(noise))))


def test_sequencing_with_per_cell_data_on_a_mesh_without_a_domain():
    """A sheet given as bare arrays (no meshing.Domain: coarse levels are meshed from its
    outline), ψ and λ as per-cell data (sampled onto the coarse level): the azimuthal disk
    with λ = 0.85 + 0.05 r² reaches the same state as with ψ and λ as functions on the
    fem_morph disk (measured: energies equal to 4e-13 relative; tolerance 1e-9, while another
    tip state or an unconverged Newton differs by > 1e-3)."""
    from fem_morph import userdata

    ref = meshing.disk(1.0, n_triangles=2400)
    P = np.vstack(MPI.COMM_WORLD.allgather(meshing.cell_vertices(ref).reshape(-1, 2)))
    pts, T_ = np.unique(np.round(P, 12), axis=0, return_inverse=True)
    bare = userdata.mesh_from_arrays(pts, T_.reshape(-1, 3))
    assert meshing.as_sheet(bare).domain is None
    lam_fn = lambda xy: 0.85 + 0.05 * (xy**2).sum(1)
    a = shell.activate(ref, directors.azimuthal(), 0.5, lam_fn, T, coarse=[1200])
    cent = meshing.cell_vertices(bare).mean(axis=1)
    b = shell.activate(bare, directors.from_cells(directors.azimuthal().psi(cent)), 0.5,
                       lam_fn(cent), T, coarse=[1200])
    assert a.converged and b.converged, (a.reason, b.reason)
    assert "mesh sequencing" in b.reason, b.reason
    assert abs(a.energy - b.energy) < 1e-9 * a.energy, (a.energy, b.energy)


def test_sequencing_with_per_cell_lambda_and_a_path():
    """λ given per cell *and* a λ path (as Fig 7's spatiotemporal activation passes them): the
    coarse levels take λ from the path (this used to crash: no per-cell λ to sample). The
    path 1 + t(λ − 1), written out, must reach the state of the default path (measured:
    energies equal to 2e-15 relative; tolerance 1e-9, another state differs by > 1e-3)."""
    mesh = meshing.disk(1.0, n_triangles=2400)
    cent = meshing.cell_vertices(mesh).mean(axis=1)
    lam_fn = lambda xy: 0.85 + 0.05 * (xy**2).sum(1)
    a = shell.activate(mesh, directors.azimuthal(), 0.5, lam_fn(cent), T, coarse=[600])
    b = shell.activate(mesh, directors.azimuthal(), 0.5, lam_fn(cent), T, coarse=[600],
                       lam_path=lambda t, xy: 1 + t * (lam_fn(xy) - 1))
    assert a.converged and b.converged, (a.reason, b.reason)
    assert "mesh sequencing" in b.reason, b.reason
    assert abs(a.energy - b.energy) < 1e-9 * a.energy, (a.energy, b.energy)


def _sphere_error(n):
    mesh = meshing.disk(1.0, n_triangles=n)
    r = shell.activate(mesh, directors.uniform(0.0), -1.0,
                       lambda xy: 2 / (1 + (xy**2).sum(1)), T)
    assert r.converged, r.reason
    f = analysis.sphere_fit(r.positions, mesh.comm)
    c = f.params["center"]
    d = analysis.distance_to_surface(r.positions, lambda x: np.linalg.norm(x - c, axis=1) - 1,
                                     mesh.comm)
    return d["rms"], f.params["radius"]


@pytest.mark.slow
def test_isotropic_sphere_cap_radius_one():
    """ν = −1, λ = 2/(1 + r²): the stereographic metric of the unit sphere, so the unit disk
    must become a unit hemisphere. Measured (t = 0.01): RMS distance to the unit sphere about
    the fitted centre 0.0123 / 0.0062 / 0.0034 at 700 / 1500 / 3000 triangles (∝ h²), fitted
    radius 1.010 / 1.005 / 1.003. Tolerances: the error must fall by ≥ 30 % from 700 to 1500
    triangles (h² predicts 53 %) and be < 0.01 there; radius within 1 %."""
    rms_coarse, _ = _sphere_error(700)
    rms_fine, radius = _sphere_error(1500)
    assert rms_fine < 0.7 * rms_coarse, (rms_coarse, rms_fine)
    assert rms_fine < 0.01, rms_fine
    assert abs(radius - 1) < 0.01, radius


@pytest.fixture(scope="module")
def parab():
    return rv.paraboloid_director(0.8, 0.5, 1.0)


@pytest.mark.slow
def test_paraboloid_director_uniform_lambda_tip_then_paraboloid(parab):
    mesh = meshing.disk(parab.r_max * (1 - 1e-9), n_triangles=2000)
    r = shell.activate(mesh, parab.director(), 0.5, 0.8, T, t_values=[0.5, 1.0],
                       keep_states=True)
    assert r.converged, r.reason
    fits = {t: analysis.paraboloid_fit(p, mesh.comm) for t, p in r.states[1:]}
    final, mid = fits[1.0], fits[0.5]
    # design member: a = 1 (measured ≈ 0.99), RMS gap small (measured ≈ 3e-3)
    assert abs(final.params["a"] - 1) < 0.05, final.summary()
    assert final.rms < 1e-2
    # uniform λ = 0.9: a sharp tip, the best parabola fits visibly worse (measured ≈ 5x)
    assert mid.rms > 2.5 * final.rms, (mid.rms, final.rms)


def _lam_tau(director, tau, Lambda=0.8, nu=0.5):
    """λ(r, τ) of the anchor protocol λ(r_max/4, τ) = (1 − τ)(Λ + 1)/2 + τΛ (Fig 4c centre)."""
    ra, la = rv.anchor_protocol(director.r_max / 4, Lambda)(tau)
    r = np.linspace(0, director.r_max, 400)
    lam = rv.solve_lambda(director, rv.paraboloid_family(tau), nu, ra, la, r)
    return lambda xy: np.interp(np.hypot(xy[:, 0], xy[:, 1]), r, lam)


@pytest.mark.slow
def test_patterned_lambda_tracks_paraboloids(parab):
    mesh = meshing.disk(parab.r_max * (1 - 1e-9), n_triangles=2000)
    for tau in (0.5, 1.0):
        r = shell.activate(mesh, parab.director(), 0.5, _lam_tau(parab, tau), T)
        assert r.converged, r.reason
        f = analysis.paraboloid_fit(r.positions, mesh.comm)
        # measured ≈ 1 % off τ; 5 % tolerance (uniform λ at the same τ is off by far more)
        assert abs(f.params["a"] - tau) < 0.05 * tau, (tau, f.summary())


def test_bend_relaxation_of_a_cone_leaves_it_nearly_unchanged():
    lam, nu = 0.85, 0.5
    s = lam ** (1 + nu)

    def cone(xy):
        rr, th = np.hypot(xy[:, 0], xy[:, 1]), np.arctan2(xy[:, 1], xy[:, 0])
        L = lam ** (-nu) * rr
        return np.column_stack([L * s * np.cos(th), L * s * np.sin(th), L * math.sqrt(1 - s * s)])

    mesh = meshing.disk(1.0, n_triangles=1500)
    r = shell.relax(mesh, cone, T)
    assert r.converged, r.reason
    target = cone(r.reference)
    d = analysis.distance(r.positions, target, mesh.comm)
    # the tip rounds over a few cells; measured RMS ≈ 1e-3 of the size-1 sheet
    assert d["rms"] < 5e-3, d
    assert abs(analysis.cone_angle(r.positions, mesh.comm) - math.asin(s)) < math.radians(0.5)


# ----------------------------------------------------------------------------- bad input
@pytest.fixture(scope="module")
def small_mesh():
    return meshing.disk(1.0, n_triangles=300)


@pytest.mark.parametrize("t", [0.0, -0.01, math.nan, math.inf])
def test_bad_thickness(small_mesh, t):
    with pytest.raises(shell.ShellInputError, match="thickness"):
        shell.activate(small_mesh, directors.azimuthal(), 0.5, 0.9, t)


def test_bad_lambda_field(small_mesh):
    n = small_mesh.topology.index_map(2).size_local
    with pytest.raises(shell.ShellInputError, match="one per owned cell"):
        shell.activate(small_mesh, directors.azimuthal(), 0.5, np.full(n + 1, 0.9), T)
    bad = np.full(n, 0.9)
    bad[:3] = -0.2
    with pytest.raises(shell.ShellInputError, match="> 0"):
        shell.activate(small_mesh, directors.azimuthal(), 0.5, bad, T)


@pytest.mark.slow
def test_thin_sheet_follows_the_path_thick_then_thins():
    """t = 0.002: by default the λ path runs at t = 0.01 and the state is then relaxed at
    0.0045 and 0.002 (thickness_path="auto"). Measured on 1.2k cells: β error 0.06° (the
    thinned state is a saddle with one negative direction, left along it); the λ path
    followed at t = 0.002 itself ends 0.12° off with 2 % more energy (with the hinge model
    0.39°, and 6° on a crumpled branch before the saddle check: docs/hard-cases.md). The 0.3°
    tolerance (5× the measured error) catches the hinge model and a crumpled branch."""
    mesh = meshing.disk(1.0, n_triangles=1200)
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, 0.002)
    assert r.converged, r.reason
    assert [s["thickness"] for s in r.steps if "thickness" in s] == pytest.approx(
        [0.01 * 0.2**0.5, 0.002])
    err = abs(analysis.cone_angle(r.positions, mesh.comm) - float(rv.cone_angle(0.85, 0.5)))
    assert math.degrees(err) < 0.3, math.degrees(err)
    with pytest.raises(shell.ShellInputError, match="decrease"):
        shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, 0.002,
                       thickness_path=[0.001, 0.01])


@pytest.mark.slow
@pytest.mark.parametrize("Lambda", [0.8, 0.7])
def test_strong_cone_from_a_thicker_path_is_circular(Lambda):
    """An azimuthal disk (830 cells) at Λ = 0.8 or 0.7, ν = ½, t = 0.01. With the hinge model
    and long path steps (first 0.25, at most 0.5) the λ path followed at t = 0.01 itself
    (``branches=1``) ends on a metastable state, a true minimum that the saddle check cannot
    see: measured Π 22.7 % / 14.1 % above the state followed at t = 0.03 and thinned
    (``auto_thickness_path(0.01, start=0.03)``), both circular cones (0.15° / 0.10° and 0.15° /
    0.19° below arcsin Λ^(3/2); they differ at the tip). With the default short steps (first
    0.05, at most 0.25) the path at t = 0.01 reaches the thinned path's state (Π equal to 2e-14
    at both Λ). With the Koiter model the default follows both paths and keeps the lower:
    measured, at Λ = 0.8 the first path already reaches it (the two equal to 4e-16), at 0.7
    the second is 1.8 % lower (0.044° and 0.033° off). Tolerances: 0.4° on the hinge's angles,
    0.15° on the default's; the long-step energy gap asserted > 10 % so that the test sees the
    metastable state; the short-step state equal to the thinned one to 1e-9 (Newton's
    tolerance, far below the 14–23 % gap); the kept state the lower of the two."""
    mesh = meshing.disk(1.0, n_triangles=800, embed_center=True)
    beta = float(rv.cone_angle(Lambda, 0.5))
    assert shell.auto_thickness_path(0.01, start=0.03) == pytest.approx([0.03, 0.01])

    def err(r):
        return math.degrees(abs(analysis.cone_angle(r.positions, mesh.comm) - beta))

    args = (mesh, directors.azimuthal(), 0.5, Lambda, 0.01)
    long = shell.activate(*args, branches=1, bending="hinge", step=0.25, step_max=0.5)
    one = shell.activate(*args, branches=1, bending="hinge")
    thick = shell.activate(*args, bending="hinge",
                           thickness_path=shell.auto_thickness_path(0.01, start=0.03))
    assert long.converged and one.converged and thick.converged, \
        (long.reason, one.reason, thick.reason)
    assert long.energy > 1.1 * thick.energy, (long.energy, thick.energy)
    assert one.energy == pytest.approx(thick.energy, rel=1e-9), (one.energy, thick.energy)
    assert err(long) < 0.4 and err(thick) < 0.4, (err(long), err(thick))
    # the default (Koiter; branches="auto" → 2 on a direct path) follows both, keeps the lower
    d = shell.activate(*args)
    assert d.converged, d.reason
    first, second = d.branches["first"]["energy"], d.branches["second"]["energy"]
    assert d.energy <= min(first, second) * (1 + 1e-12), (d.energy, d.branches)
    if d.branches["kept"] == "second":
        assert first > (1 + shell.BRANCH_MARGIN) * d.energy, d.branches
    assert err(d) < 0.15, err(d)
    with pytest.raises(shell.ShellInputError, match="branches must be 1, 2 or 'auto'"):
        shell.activate(mesh, directors.azimuthal(), 0.5, Lambda, 0.01, branches=3)
    s_r = Lambda ** -0.5  # radial stretch: the exact cone has slant length s_r r

    def cone(xy):
        rr, th = s_r * np.hypot(xy[:, 0], xy[:, 1]), np.arctan2(xy[:, 1], xy[:, 0])
        return np.column_stack([rr * math.sin(beta) * np.cos(th),
                                rr * math.sin(beta) * np.sin(th), -rr * math.cos(beta)])

    exact = shell.activate_path(mesh, directors.azimuthal(), 0.5, Lambda, 0.01, start=cone,
                                t_values=[1.0], perturbation=0.0, coarse=None,
                                thickness_path=None)
    # the kept state is no higher than the one Newton reaches from the exact cone (measured
    # with Koiter: 1.8 % below it at Λ = 0.7, equal to 1e-15 at 0.8; 1 % allowed above)
    assert exact.converged and d.energy < 1.01 * exact.energy, (d.energy, exact.energy)


def test_a_saddle_is_not_reported_as_a_minimum():
    """A 600-cell azimuthal disk started with a perturbation of 1e-9: the λ path stays on
    the flat saddle (measured: 121 negative Hessian eigenvalues, height 7e-4) and Newton
    reports convergence. activate() must find that out (inertia of the final Hessian) and
    restart: measured, the restarted path reaches the cone (β error 0.59°, as from the
    default start). The test asks for no negative direction and β within 1°."""
    from fem_morph.minimise import negative_curvature

    mesh = meshing.disk(1.0, n_triangles=600)
    raw = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, perturbation=1e-9,
                         check_minimum=False)
    assert raw.converged and negative_curvature(raw.shell.problem) > 0
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, perturbation=1e-9)
    assert r.converged and r.negative_curvature == 0, r.reason
    assert "saddle" in r.reason
    err = abs(analysis.cone_angle(r.positions, mesh.comm) - float(rv.cone_angle(0.85, 0.5)))
    assert math.degrees(err) < 0.3, math.degrees(err)


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="moves the nodes of one patch (serial)")
def test_a_folded_patch_is_inadmissible():
    """The Koiter patch normal n = φ,ₓ × φ,ᵧ/|·| (the fitted tangents at the centroid) is
    ill-defined where the tangents are parallel, and the bending energy jumps with any small
    motion there: Newton on an 18k twister design stopped at such a cell (|φ,ₓ × φ,ᵧ| 4e-8 of
    √det a, the energy 30 % higher 1e-8 away; docs/shell.md "Folded patches"). Here the three
    outer nodes of one interior patch of a flat disk are moved in the plane so that the fitted
    φ,ᵧ vanishes (the fit is linear in the positions: the least-norm move) while every
    triangle keeps a positive area: the state is refused (Π = +∞) with the reason; half the
    move leaves that patch's tangent area at ½ of √det a (above PATCH_FOLD, though the large
    move folds neighbouring patches), and a smooth strongly curved state (the disk wrapped on
    a sphere of radius 0.8, tangent areas ≥ 0.98 of √det a) is admissible."""
    from fem_morph.shell import koiter

    sh = shell.Shell(meshing.disk(1.0, n_triangles=300), T)
    pb = sh.patches
    exact = np.flatnonzero(pb.kind == 0)
    c = exact[np.argmin(np.linalg.norm(sh.centroids[exact], axis=1))]
    nodes = pb.local_nodes[c]
    outer = [k for k, nd in enumerate(nodes) if nd >= 0 and nd not in set(sh.cell_dofs[c])]
    a = pb.ops[c, 1, outer]  # ∂(φ,ᵧ)_y / ∂y of the outer nodes
    flat = np.column_stack([sh.X, np.zeros(len(sh.X))])
    area = {}
    for share in (0.5, 1.0):
        P = flat.copy()
        P[nodes[outer], 1] -= share * a / (a @ a)
        sh.w.x.array[:] = P.reshape(-1)
        tri = P[sh.cell_dofs[: sh.n_cells]]
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        sqrt_det_a = np.linalg.norm(np.cross(e1, e2), axis=1) / sh._flat_area2
        assert sqrt_det_a.min() > 1e-2                  # no triangle degenerates
        area[share] = pb.tangent_area(sh.w)[c] / sqrt_det_a[c]
    assert area[0.5] == pytest.approx(0.5, rel=1e-9) and area[0.5] > koiter.PATCH_FOLD
    assert area[1.0] < 1e-12
    assert "folded patches" in sh.admissible(sh.w)
    assert sh.problem.energy() == math.inf
    R = 0.8  # the disk of radius 1 on a sphere: polar angle r/R up to 72°
    r, th = np.hypot(*sh.X.T), np.arctan2(sh.X[:, 1], sh.X[:, 0])
    sh.w.x.array[:] = np.column_stack([R * np.sin(r / R) * np.cos(th), R * np.sin(r / R)
                                       * np.sin(th), R * (1 - np.cos(r / R))]).reshape(-1)
    assert sh.admissible(sh.w) is None and math.isfinite(sh.problem.energy())


def _height(P):
    """The z extent of the owned positions P of all ranks (a rank may own none)."""
    z = P[:, 2] if len(P) else np.array([np.nan])
    return (MPI.COMM_WORLD.allreduce(float(np.nanmax(z)), op=MPI.MAX)
            - MPI.COMM_WORLD.allreduce(float(np.nanmin(z)), op=MPI.MIN))


def test_every_kept_state_of_a_path_is_a_minimum():
    """Fig 2a's log-spiral disk (α₀ = 49.77°, R = 1.0574, ν = ½; 400 cells, t = 0.05, the scene
    test's size) dialled λ 1 → 0.8 with the states kept: flat at both ends, and in between its
    flat state is a saddle (one negative direction at λ = 0.9, 0.95: measured) that a path of
    short steps (0.05) stays on, heights 0.0105–0.0108 at every kept t. Each kept state must be
    a minimum: set back on a Shell at its λ(t) = 1 + t (0.8 − 1), the Hessian has no negative
    direction, and the middle of the path is a cone (measured 0.15–0.21 high; the ideal cone at
    λ = 0.9 is 0.172, the flat saddle 0.011: the bound 0.08 lies between)."""
    from fem_morph.metric import abar
    from fem_morph.minimise import negative_curvature
    from fem_morph.shell.energy import cell_psi

    sheet = meshing.disk(1.057371263440564, n_triangles=400, embed_center=True)
    spiral = directors.log_spiral(alpha0=0.8686890872869892)
    r = shell.activate(sheet, spiral, 0.5, 0.8, 0.05, keep_states=True)
    assert r.converged and "saddles" not in r.reason, r.reason
    sh = shell.Shell(sheet, 0.05)
    psi = cell_psi(spiral, sh)
    heights = {}
    for t, P in r.states:
        sh.set_abar(abar(psi, np.full(sh.n_cells, 1.0 + t * (0.8 - 1.0)), 0.5))
        sh.set_positions(P)
        assert negative_curvature(sh.problem) == 0, t
        heights[t] = _height(P)
    middle = [h for t, h in heights.items() if 0.3 <= t <= 0.7]
    assert middle and min(middle) > 0.08, heights


def test_shell_reads_its_sheet_and_a_bare_mesh_as_one():
    # a Sheet and its bare mesh (h unknown) pin the same nodes: B and C sit PIN_SPAN × √(area/π)
    # from A along +x and +y (the nearest nodes, within one h of those points), on any mesh fine
    # enough that this exceeds 2h; a coarse mesh falls back to pins 2h apart
    sheet = meshing.disk(1.0, n_triangles=3000)
    a = shell.Shell(sheet, T)
    assert a.sheet is sheet and a.mesh is sheet.mesh
    b = shell.Shell(sheet.mesh, T)
    assert b.sheet.mesh is sheet.mesh and b.sheet.h is None and b.sheet.domain is None
    assert a.pin_nodes == b.pin_nodes
    A, B, C = (np.array(p) for p in a.pin_nodes)
    d = energy.PIN_SPAN  # the unit disk: √(area/π) = 1 to the polygon's area, 1e-3
    assert np.linalg.norm(B - A - [d, 0]) <= sheet.h and np.linalg.norm(C - A - [0, d]) <= sheet.h
    assert np.linalg.norm(A) <= sheet.h  # A: the node nearest the centroid
    V = a.cell_vertices()  # d as the rule computes it: the polygon's area, not π
    e1, e2 = V[:, 1] - V[:, 0], V[:, 2] - V[:, 0]
    area = MPI.COMM_WORLD.allreduce(float(np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())
                                    / 2, op=MPI.SUM)
    assert shell.Shell(sheet.mesh, T, pin_distance=d * math.sqrt(area / math.pi)).pin_nodes \
        == a.pin_nodes
    coarse = meshing.disk(1.0, n_triangles=300)
    assert 2 * coarse.h > d  # so the coarse sheet keeps pins 2h apart
    assert shell.Shell(coarse, T).pin_nodes == \
        shell.Shell(coarse.mesh, T, pin_distance=2 * coarse.h).pin_nodes


def test_pins_off_the_sheet_come_closer():
    # a 4 × 0.1 strip (h = 0.01): A + (0, d) for d = PIN_SPAN √(area/π) = 0.0714 lies 0.021 off
    # the sheet, more than max(d/4, h) = 0.018, so d is halved once (0.0357 > 2h): B and C sit
    # within one h of A + (d/2, 0) and A + (0, d/2)
    strip = meshing.rectangle(4.0, 0.1, h=0.01)
    A, B, C = (np.array(p) for p in shell.Shell(strip, T).pin_nodes)
    d = energy.PIN_SPAN * math.sqrt(0.4 / math.pi) / 2
    assert np.linalg.norm(B - A - [d, 0]) <= strip.h and np.linalg.norm(C - A - [0, d]) <= strip.h


def test_poor_flat_mesh_is_flagged():
    # interior nodes moved at random (seed fixed) until angles below 10° appear: the result
    # says so (on such a mesh the 1.2k-cell cone came out 6° off with one path; bench row s15)
    sheet = meshing.disk(1.0, n_triangles=400)
    X = sheet.geometry.x
    r = np.hypot(X[:, 0], X[:, 1])
    inner = (r < 0.98) & (r > 1e-9)
    X[inner, :2] += np.random.default_rng(1).uniform(-0.36, 0.36, (int(inner.sum()), 2)) * sheet.h
    q = meshing.quality(sheet)
    assert q["min_angle_deg"] < 10 and q["min_area"] > 0, q
    res = shell.activate(sheet, directors.azimuthal(), 0.5, 0.9, T)
    assert "warning" in res.reason and "angles down to" in res.reason, res.reason


def test_flat_start_without_perturbation_is_refused(small_mesh):
    # from exactly flat Newton cannot leave the plane: the flat saddle would be "converged"
    with pytest.raises(shell.ShellInputError, match="cannot leave the plane"):
        shell.activate(small_mesh, directors.azimuthal(), 0.5, 0.9, T, perturbation=0)


def test_failed_path_keeps_last_good_state(small_mesh):
    # one Newton iteration allowed per step and a large step_min: the path must stop early,
    # say so, and keep a finite last good state (here the start)
    r = shell.activate(small_mesh, directors.azimuthal(), 0.5, 0.6, T, max_it=1, step_min=0.2,
                       method="lm")
    assert not r.converged
    assert "last good state" in r.reason
    assert r.t_reached < 1
    assert np.all(np.isfinite(r.positions))


def test_options_hold_the_newton_options_and_keywords_are_checked(small_mesh):
    """ActivationOptions and RelaxOptions hold the MinimiseOptions of their Newton solves (not
    copies of its fields); a keyword of either is taken at the entry point, anything else is
    an error naming it, and `dt` (the damped-dynamics time step) points to the path `step`."""
    a, r = shell.ActivationOptions(), shell.RelaxOptions()
    assert isinstance(a.minimise, MinimiseOptions) and isinstance(r.minimise, MinimiseOptions)
    assert (a.minimise.max_it, a.minimise.gtol, a.minimise.rtol) == (100, 1e-10, 1e-8)
    assert (r.minimise.max_it, r.minimise.gtol, r.minimise.rtol) == (200, 1e-9, 1e-9)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.step = 0.1
    o = options_of(shell.ActivationOptions, a, dict(max_it=7, step=0.1))
    assert (o.minimise.max_it, o.minimise.gtol, o.step) == (7, 1e-10, 0.1)
    assert (a.minimise.max_it, a.step) == (100, shell.activation.PATH_STEP)  # defaults untouched
    args = (small_mesh, directors.azimuthal(), 0.5, 0.9, T)
    with pytest.raises(shell.ShellInputError, match="'stepp'"):
        shell.activate(*args, stepp=0.1)
    with pytest.raises(shell.ShellInputError, match="the path step is 'step'"):
        shell.activate(*args, dt=0.1)
    with pytest.raises(shell.ShellInputError, match="'max_itt'"):
        shell.relax(small_mesh, lambda xy: np.column_stack([xy, 0 * xy[:, 0]]), T, max_itt=3)
    with pytest.raises(MinimiseOptionsError, match="max_it"):
        shell.activate(*args, max_it=0)


def test_closed_result_keeps_its_data_and_frees_its_shell(small_mesh):
    """close() (or `with`) drops the result's Shell, so nothing holds its PETSc objects any
    more; positions, summary and nodal shape stay as they were."""
    r = shell.activate(small_mesh, directors.azimuthal(), 0.5, 0.9, T, branches=1)
    assert r.converged, r.reason
    shape, summary, P = r.nodal_shape(), r.summary(), r.positions.copy()
    assert summary["n_cells"] == r.shell.n_cells_global
    alive = weakref.ref(r.shell)
    with r:
        pass
    gc.collect()
    assert r.shell is None and alive() is None
    assert r.summary() == summary
    np.testing.assert_array_equal(r.positions, P)
    again = r.nodal_shape()
    np.testing.assert_array_equal(again.cell_vertices, shape.cell_vertices)
    np.testing.assert_array_equal(again.X, shape.X)


@pytest.mark.mpi
def test_an_error_on_one_rank_is_raised_on_every_rank():
    """A director undefined, or a λ path failing, only at the rim x > 0.95 (cells that one
    rank of a partition may hold alone): every rank raises ShellInputError naming it, instead
    of one rank raising while the others wait in a collective (a deadlock under mpirun)."""
    mesh = meshing.disk(1.0, n_triangles=600)
    d = directors.Director("half", lambda x, y, lib: 0 * x, lambda x, y: x > 0.95,
                           "for x ≤ 0.95")
    with pytest.raises(shell.ShellInputError, match="x ≤ 0.95"):
        shell.activate(mesh, d, 0.5, 0.9, T)

    def path(t, xy):
        if np.any(xy[:, 0] > 0.95):
            raise ValueError("λ path undefined beyond x = 0.95")
        return np.full(len(xy), 1 + t * (0.9 - 1))

    with pytest.raises(shell.ShellInputError, match="beyond x = 0.95"):
        shell.activate(mesh, directors.azimuthal(), 0.5, 0.9, T, lam_path=path)



def test_a_sequenced_activation_ending_at_a_saddle_runs_the_whole_path(monkeypatch):
    """When the fine Newton of mesh sequencing ends at a saddle, the whole path on the fine
    mesh decides (the six-lobe b̄ design of docs/shell.md "Where the sheet is pinned" left such
    a saddle for a minimum 5 % higher in Π, 0.56 % of the size from its target; the whole path
    lands on it). Made to happen here: the first inertia read reports one negative direction
    (the sequenced result's), later reads are the real ones. The 4.5k cone (levels 1245 + 4571)
    must then come from the whole path: no levels, the reason saying why, the cone's angle."""
    from fem_morph.shell import activation

    mesh = meshing.disk(1.0, n_triangles=4500)
    real_inertia, real_curvature = activation.newton_inertia, activation.negative_curvature
    reads = []

    def inertia(problem):  # the first read is the sequenced result's: made a saddle
        reads.append(problem)
        return 1 if len(reads) == 1 else real_inertia(problem)

    monkeypatch.setattr(activation, "newton_inertia", inertia)
    monkeypatch.setattr(activation, "negative_curvature",
                        lambda problem: 1 if len(reads) == 1 else real_curvature(problem))
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T)
    assert r.converged and r.levels == [], r.reason
    assert r.reason.startswith("the sequenced activation ended at a saddle (1 negative "
                               "directions); whole path on the fine mesh"), r.reason
    assert r.negative_curvature == 0
    # the thickness offset at t = 0.01 is +0.03° (docs/shell.md); 0.3° bounds it on 4.5k cells
    err = abs(analysis.cone_angle(r.positions, mesh.comm) - float(rv.cone_angle(0.85, 0.5)))
    assert math.degrees(err) < 0.3, math.degrees(err)


def test_a_failed_whole_path_after_a_sequenced_saddle_leaves_the_sequenced_state(monkeypatch):
    """When the whole path that follows a sequenced saddle does not converge, the sequenced
    state is the one handed on (to be left along its negative direction, else restarted), not
    the failed path's last state. Made to happen on the 4.5k cone: the first inertia read and
    the first saddle check report one negative direction, and the whole path on the fine mesh
    is given one Newton step per t (it fails). The state the escape starts from must be the
    sequenced cone of a plain run (same path, same code: equal up to round-off, 1e-10), and
    the result converges and says what happened."""
    from fem_morph.shell import activation

    mesh = meshing.disk(1.0, n_triangles=4500)
    ref = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, check_minimum=False,
                         branches=1)
    assert ref.converged and ref.levels, ref.reason
    calls = {}

    def once(real):  # the first call reports a saddle, the others are real
        def read(problem):
            calls[real] = calls.get(real, 0) + 1
            return 1 if calls[real] == 1 else real(problem)
        return read

    monkeypatch.setattr(activation, "newton_inertia", once(activation.newton_inertia))
    monkeypatch.setattr(activation, "negative_curvature", once(activation.negative_curvature))
    real_path, real_escape, real_snapshot = (activation.activate_path, activation._escape,
                                             activation._snapshot)
    armed = []  # the sequenced state was just saved: the next whole path is the one to fail

    def snapshot(sh):
        armed.append(True)
        return real_snapshot(sh)

    def path(*case, **kw):
        opt = case[5]
        if armed and opt.coarse is None:  # the whole path on the fine mesh: made to fail
            armed.clear()
            opt = opt.but(minimise=opt.minimise.but(max_it=1), step_min=0.02)
        return real_path(*case[:5], opt, **kw)

    left = []

    def escape(res, opt, n_neg):
        left.append(res.positions.copy())
        return real_escape(res, opt, n_neg)

    monkeypatch.setattr(activation, "_snapshot", snapshot)
    monkeypatch.setattr(activation, "activate_path", path)
    monkeypatch.setattr(activation, "_escape", escape)
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, branches=1)
    assert "the whole path on the fine mesh did not converge" in r.reason, r.reason
    assert left and np.allclose(left[0], ref.positions, rtol=0, atol=1e-10)
    assert r.converged, r.reason
    assert r.time >= ref.time * 0.5  # the sequenced run is counted in the time


def test_a_step_ending_at_a_saddle_it_cannot_leave_is_retried_shorter(monkeypatch):
    """With kept states, a step whose state is a saddle that its escapes do not leave fails,
    and the path retries it with half the step, SADDLE_REJECTS times in the path; later ones
    are kept and named in the reason. Made to happen by declaring every state a saddle with one
    negative direction that no escape leaves: the first accepted step is then the first step
    halved SADDLE_REJECTS times, and every accepted step is named."""
    from fem_morph.shell import activation

    monkeypatch.setattr(activation, "newton_inertia", lambda problem: 1)
    monkeypatch.setattr(activation, "negative_curvature", lambda problem: 1)
    monkeypatch.setattr(activation, "_descend", lambda problem, options, n_neg=None: (n_neg, []))
    mesh = meshing.disk(1.0, n_triangles=300)
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, 0.05, keep_states=True,
                       check_minimum=False, branches=1)
    assert r.converged, r.reason
    first = activation.PATH_STEP / 2 ** activation.SADDLE_REJECTS
    assert r.steps[0]["t"] == pytest.approx(first, rel=1e-12), r.steps[0]
    named = r.reason.split("kept states at saddles (t, negative directions): ")[1]
    assert named.count(", 1)") == len(r.steps), (named, len(r.steps))


def test_a_kept_last_state_left_at_the_end_is_the_minimum_reached(monkeypatch):
    """With kept states, a path whose last state is a saddle that the per-step check did not
    leave is left at the end (activate's saddle check); the last kept state is then the
    minimum reached, not the saddle. Made to happen by turning the per-step check off on Fig
    2a's spiral disk dialled to λ = 0.9 (400 cells, t = 0.05): its path of short steps stays
    on the flat saddle (heights 0.0105–0.0108 measured; one negative direction at λ = 0.9),
    left at t = 1 for a cone (the ideal cone at λ = 0.9 is 0.172 high; 0.08 lies between)."""
    from fem_morph.shell import activation

    def no_settle(problem, options, saddles):
        return lambda t, res: res

    sheet = meshing.disk(1.057371263440564, n_triangles=400, embed_center=True)
    spiral = directors.log_spiral(alpha0=0.8686890872869892)
    monkeypatch.setattr(activation, "_settle_at_minima", no_settle)
    r = shell.activate(sheet, spiral, 0.5, 0.9, 0.05, keep_states=True)
    assert r.converged and "left along its direction of negative curvature" in r.reason, r.reason
    assert _height(r.states[-2][1]) < 0.02  # the path stayed on the flat saddle
    assert np.array_equal(r.states[-1][1], r.positions) and _height(r.positions) > 0.08
    assert "the last kept state is the minimum its saddle was left for" in r.reason


def test_newton_inertia_agrees_with_the_saddle_check():
    """The inertia of the last unshifted Newton factorisation (minimise.newton_inertia), which
    lets activate() skip the saddle check's factorisation at a minimum, against the check
    itself (minimise.negative_curvature) on the same states: the flat saddle (a 600-cell disk
    started with a perturbation of 1e-9, measured 121 negative directions) must not read 0,
    the cone must read 0 as the check does, and a changed parameter must void it (None)."""
    from fem_morph.minimise import negative_curvature, newton_inertia

    mesh = meshing.disk(1.0, n_triangles=600)
    raw = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, perturbation=1e-9,
                         check_minimum=False, branches=1)
    known = newton_inertia(raw.shell.problem)
    assert known is None or known > 0
    assert negative_curvature(raw.shell.problem) > 0
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, check_minimum=False,
                       branches=1)
    assert r.converged
    assert newton_inertia(r.shell.problem) == 0 == negative_curvature(r.shell.problem)
    r.shell.set_thickness(1.1 * T)
    assert newton_inertia(r.shell.problem) is None


def _lam_patch(xy, f=1.0):
    """λ = 0.85 lowered by f % in the cells within 0.3 of (0.5, 0): the re-solves' change."""
    return np.where(np.hypot(xy[:, 0] - 0.5, xy[:, 1]) < 0.3, 0.85 * (1 - 0.01 * f), 0.85)


def test_resolve_returns_to_the_state_when_the_change_is_undone():
    """ActivationResult.resolve: λ lowered by 1 % in a patch of cells, then restored, must
    come back to the activated state (same minimum: node RMS ≤ 1e-8 of the radius 1, Newton
    tolerance gtol 1e-10 on a soft landscape), the changed state differing from it (the
    change is seen); the same for a 1 % change of the thickness, with and without the kept
    factor."""
    mesh = meshing.disk(1.0, n_triangles=800)
    for keep in (True, False):
        r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, branches=1,
                           keep_factor=keep)
        P0, E0 = r.positions.copy(), r.energy

        def rms(P):
            return float(np.sqrt(np.mean(np.sum((P - P0) ** 2, axis=1))))

        for change, undo in (({"lam": _lam_patch}, {"lam": 0.85}),
                             ({"thickness": 1.01 * T}, {"thickness": T})):
            m = r.resolve(**change)
            assert m.converged and r.converged, m.reason
            assert rms(r.positions) > 1e-5 and r.energy != E0
            m = r.resolve(**undo)
            assert m.converged, m.reason
            assert rms(r.positions) < 1e-8, rms(r.positions)
            assert abs(r.energy - E0) < 1e-9 * E0
        r.close()
        with pytest.raises(shell.ShellInputError):
            r.resolve(thickness=T)


def test_resolve_refuses_a_bad_change_before_it_changes_anything():
    """A re-solve whose change is invalid (here a valid λ patch with a thickness ≤ 0, or with
    a b̄ for a Shell without programmed curvature) raises before any part of it is set: the
    Shell keeps its design, so a re-solve without a change then stays at the activated state
    (node RMS ≤ 1e-12: no step taken) and Π is unchanged."""
    mesh = meshing.disk(1.0, n_triangles=800)
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, branches=1, keep_factor=True)
    P0, E0 = r.positions.copy(), r.energy
    with pytest.raises(shell.ShellInputError, match="thickness"):
        r.resolve(lam=lambda xy: np.full(len(xy), 0.8), thickness=-T)
    with pytest.raises(shell.ShellInputError, match="programmed curvature"):
        r.resolve(lam=lambda xy: np.full(len(xy), 0.8), bbar=np.zeros((len(r.shell.centroids), 3)))
    with pytest.raises(InputError):
        r.resolve(lam=-1.0)
    m = r.resolve(thickness=T)
    assert m.converged, m.reason
    assert float(np.sqrt(np.mean(np.sum((r.positions - P0) ** 2, axis=1)))) < 1e-12
    assert abs(r.energy - E0) <= 1e-12 * E0
    r.close()


def test_resolve_from_the_predicted_state_reaches_the_same_state():
    """ActivationResult.resolve with the kept factor starts Newton from the Euler predictor
    (energy.predict_step) and ends at the state Newton reaches from the activated state
    without it (node RMS ≤ 1e-8 of the radius: both stop at gtol 1e-10 on the same minimum),
    in no more steps, for a 1 % change of λ in a patch and of the thickness; without a held
    factorisation (the activation's freed) the first re-solve has no predictor."""
    mesh = meshing.disk(1.0, n_triangles=800)
    for change in ({"lam": _lam_patch}, {"thickness": 1.01 * T}):
        got = {}
        for predict in (False, True):
            r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, branches=1,
                               keep_factor=True)
            assert r.shell.problem.has_factor()
            m = r.resolve(predict=predict, **change)
            assert m.converged, m.reason
            assert ("from the predicted state" in r.reason) == predict, r.reason
            got[predict] = (m.iterations, r.positions.copy())
            r.close()
        rms = float(np.sqrt(np.mean(np.sum((got[True][1] - got[False][1]) ** 2, axis=1))))
        assert rms < 1e-8, (change, rms)
        assert got[True][0] <= got[False][0], (change, got[True][0], got[False][0])
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, branches=1)
    assert not r.shell.problem.has_factor()  # freed at the end of activate
    r.resolve(thickness=1.01 * T)
    assert "from the predicted state" not in r.reason
    r.close()


def test_the_resolve_predictor_is_second_order_in_the_change():
    """energy.predict_step from the activated 800-cell cone with the activation's own factor
    (the Hessian of its last factorisation, at or next to the state): the Euler step
    w − H⁻¹[g(w; new) − g(w; old)] is first-order exact in the change, so its distance to the
    converged state falls like the change squared (×4 for half of it; measured 3.99 for the
    thickness, 3.8 for λ) where the unpredicted state's falls like the change (×2); the bounds
    3 and 1.5 leave room for the next order's share. A sign error or a wrong gradient
    difference would leave the error first order (or be refused by the energy test)."""
    from fem_morph import metric
    from fem_morph.shell.energy import cell_lambda, cell_psi, predict_step

    mesh = meshing.disk(1.0, n_triangles=800)

    def rms(a, b):
        return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))

    for what in ("thickness", "lam"):
        err = {}
        for f in (1.0, 0.5):
            r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, branches=1,
                               keep_factor=True)
            sh, pr = r.shell, r.shell.problem
            P0 = sh.positions().copy()
            g0 = pr.b.duplicate()
            pr.gradient(g0)
            if what == "thickness":
                sh.set_thickness((1 + 0.01 * f) * T)
            else:
                lam = cell_lambda(lambda xy, f=f: _lam_patch(xy, f), sh.centroids, sh.comm)
                sh.set_abar(metric.abar(cell_psi(directors.azimuthal(), sh), lam, 0.5))
            assert predict_step(pr, g0)
            g0.destroy()
            P1 = sh.positions().copy()
            assert minimise(pr, MinimiseOptions(gtol=1e-13, rtol=1e-13)).converged
            err[f] = (rms(P0, sh.positions()), rms(P1, sh.positions()))
            r.close()
        old, pred = err[1.0][0] / err[0.5][0], err[1.0][1] / err[0.5][1]
        assert old > 1.5 and pred > 3.0, (what, old, pred)
        assert err[1.0][1] < 0.2 * err[1.0][0], (what, err)


def test_tangent_predictor_is_second_order_in_the_step():
    """energy.tangent_predict from the converged 600-cell cone at λ = 0.85: the Euler tangent
    w − H⁻¹[g(w; λ₁) − g(w; λ₀)] is first-order exact in Δλ, so its distance to the converged
    state at λ₁ falls like Δλ² (×4 for half the step) where the old state's falls like Δλ
    (×2); bounds 3 and 1.5 leave room for the next order's share at these steps."""
    from fem_morph import metric
    from fem_morph.shell.energy import tangent_predict

    mesh = meshing.disk(1.0, n_triangles=600)
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, coarse=None, branches=1,
                       check_minimum=False)
    assert r.converged
    sh, pr = r.shell, r.shell.problem
    psi = directors.azimuthal().psi(sh.centroids)
    x0 = sh.w.x.array.copy()
    opt = MinimiseOptions(gtol=1e-12, rtol=1e-12)

    def set_lam(lam):
        sh.set_abar(metric.abar(psi, lam, 0.5))

    errs = []
    for dlam in (0.02, 0.01):
        sh.w.x.array[:] = x0
        set_lam(0.85)
        assert tangent_predict(pr, set_lam, 0.85 - dlam)
        pred = sh.w.x.array.copy()
        assert minimise(pr, opt).converged
        sol = sh.w.x.array.copy()
        errs.append((np.linalg.norm(pred - sol), np.linalg.norm(x0 - sol)))
    (p1, z1), (p2, z2) = errs
    assert p1 < 0.2 * z1 and p2 < 0.2 * z2
    assert p1 / p2 > 3.0 and 1.5 < z1 / z2 < 2.5


def _activated_cone(n, **kw):
    mesh = meshing.disk(1.0, n_triangles=n)
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, branches=1, **kw)
    assert r.converged, r.reason
    return r


def test_a_state_set_back_on_its_shell_is_its_equilibrium_again():
    """The rigid-mode pins follow a state set on the Shell's problem (``set_state``): a
    converged activation's state, set back after the Shell held another one (a rigidly moved
    copy, then the flat start of a new path, each of which moves the pins' values), is the
    same equilibrium again: Newton stops at once (≤ 1 step) on the same Π (1e-12 relative,
    round-off) and nodes (1e-10 of the radius 1). With the pins left at the other state's
    values the gradient pulls the pinned nodes there and Newton finds no descent step
    (measured on an 18k-cell twister design restored after a second path on its Shell)."""
    r = _activated_cone(600)
    sh, pr = r.shell, r.shell.problem
    x, P0, E0 = pr.state_vector(), sh.positions(), pr.energy()
    c, s_ = math.cos(0.5), math.sin(0.5)
    R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]) @ \
        np.array([[1.0, 0.0, 0.0], [0.0, c, -s_], [0.0, s_, c]])
    for other in (P0 @ R.T + [0.3, -0.2, 0.1], None):
        sh.set_positions(other)
        pr.set_state(x)
        m = minimise(pr, MinimiseOptions(gtol=1e-10, rtol=1e-8))
        assert m.converged and m.iterations <= 1, (m.reason, m.iterations)
        assert abs(pr.energy() - E0) <= 1e-12 * E0
        assert np.abs(sh.positions() - P0).max() < 1e-10
    x.destroy()
    r.close()


def test_cg_on_an_earlier_ldlt_solves_the_newton_system():
    """minimise's CG preconditioned by the LDLᵀ of an earlier Hessian (``reuse``): H₀ the
    Hessian of the activated 600-cell cone, factorised; H₁ the Hessian of the same state at
    thickness 1.05 t (the bending block 10 % stiffer), not factorised; g the gradient there.
    CG on H₀'s factor must solve H₁ d = g: its residual, recomputed here with H₁, within the
    asked 1e-11 ‖g‖ (measured 5e-13 after 7 iterations), and d equal to the solve by H₁'s own
    LDLᵀ to 1e-9 relative (measured 2.3e-12; the bound leaves the residual's 1e-11 times a
    condition number of 100); with one CG iteration allowed it must report failure (H₀ ≠ H₁:
    the preconditioned start and one step do not solve it)."""
    from fem_morph.minimise import newton

    r = _activated_cone(600, keep_factor=True)
    p = r.shell.problem
    p.hessian(p.A)
    assert p.factorise(p.A) == 0                      # H₀, the preconditioner
    r.shell.set_thickness(1.05 * T)
    g, d, d_direct, res = (p.b.duplicate() for _ in range(4))
    p.gradient(g)
    assert g.norm() > 0
    p.hessian(p.A)                                    # H₁ in the matrix, H₀ in the factor
    one, cg = newton.factor_cg(p, 1e-11, 1), newton.factor_cg(p, 1e-11, 200)
    ok1, its1 = newton._pcg(p, one, p.A, g, d)
    assert not ok1 and its1 == 1, (ok1, its1)
    ok, its = newton._pcg(p, cg, p.A, g, d)
    assert ok and its > 1, its
    one.destroy()
    cg.destroy()
    p.A.mult(d, res)
    res.axpy(-1.0, g)
    assert res.norm() <= 1e-11 * g.norm(), res.norm() / g.norm()
    assert p.factorise(p.A) == 0                      # H₁'s own factorisation
    assert p.solve_factorised(g, d_direct)
    d.axpy(-1.0, d_direct)
    assert d.norm() <= 1e-9 * d_direct.norm(), d.norm() / d_direct.norm()
    r.close()


def test_reused_factorisations_reach_the_exact_newton_shape_and_stay_honest(monkeypatch):
    """The 4.5k-cell cone sequenced (path on 1245 cells, Newton on 4571) with the default
    Newton solves from a given state (``reuse``: CG on an earlier LDLᵀ) against exact Newton
    (``reuse=0``, a factorisation per step): the same shape (node RMS ≤ 1e-6 of the radius;
    both stop at ‖g‖ ≤ 1e-8 of the level's first gradient, measured 7.8e-11) and energy
    (1e-12 relative, measured 2e-15), CG used on the fine level, fewer factorisations there,
    and the saddle check honest: a re-solve (thickness +2 %) that ends more than one step
    after its last factorisation (measured: 3 steps, the last two by CG) has no Newton inertia
    (None), so a check factorises; exact Newton leaves its last factor's inertia, 0."""
    from fem_morph.minimise import newton, newton_inertia, problem as mproblem

    calls = {"cg": 0, "fact": 0}
    pcg, fact = newton._pcg, mproblem.EnergyProblem.factorise

    def count_pcg(*a, **k):
        ok, its = pcg(*a, **k)
        calls["cg"] += bool(ok)
        return ok, its

    def count_fact(self, A=None):
        calls["fact"] += self.A.getSize()[0] > 4000
        return fact(self, A)
    monkeypatch.setattr(newton, "_pcg", count_pcg)
    monkeypatch.setattr(mproblem.EnergyProblem, "factorise", count_fact)
    mesh = meshing.disk(1.0, n_triangles=4500)
    out = {}
    for name, mo in (("reuse", None), ("exact", MinimiseOptions(gtol=1e-10, rtol=1e-8))):
        calls.update(cg=0, fact=0)
        kw = {} if mo is None else {"minimise": mo}
        r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T, keep_factor=True, **kw)
        assert r.converged and len(r.levels) == 2, (r.reason, r.levels)
        assert r.negative_curvature == 0
        out[name] = (r, dict(calls))
    (rr, cr), (re, ce) = out["reuse"], out["exact"]
    assert cr["cg"] > 0 and ce["cg"] == 0, (cr, ce)
    assert cr["fact"] < ce["fact"], (cr, ce)
    rms = float(np.sqrt(np.mean(np.sum((rr.positions - re.positions) ** 2, axis=1))))
    assert rms <= 1e-6, rms
    assert abs(rr.energy - re.energy) <= 1e-12 * re.energy, (rr.energy, re.energy)
    # the inertia rule: a re-solve that ends more than one step after its factorisation
    # leaves no Newton inertia; exact Newton leaves the inertia of its last step's factor
    # (dtol 0: the gradient tests stop it, so it may end on CG steps; a stop on the Newton
    # decrement is taken only after a fresh factorisation)
    for r, reuse in ((rr, 15), (re, 0)):
        r.shell.set_thickness(1.02 * T)
        m = minimise(r.shell.problem, MinimiseOptions(gtol=1e-10, rtol=1e-8, reuse=reuse,
                                                      dtol=0.0))
        assert m.converged
        known = newton_inertia(r.shell.problem)
        if reuse:
            assert m.factor_age > 1, m.factor_age
        if m.factor_age > 1:
            assert known is None and m.inertia is None
        else:
            assert known == 0
        r.close()


@pytest.mark.mpi
def test_reused_factorisations_under_mpi_match_serial(cg_steps):
    """Under mpirun -n 2: the Koiter cone on 4.5k cells (path on 1245, Newton on 4571 with CG
    on an earlier LDLᵀ, ``reuse``) on 2 ranks and on COMM_SELF reach the same state: energies
    equal to 1e-9 relative and β to 1e-3° (the tolerances of the hinge test above; both solves
    stop at ‖g‖ ≤ 1e-8 of the level's first gradient), CG used on both."""
    out = {}
    for name, c in (("world", MPI.COMM_WORLD), ("self", MPI.COMM_SELF)):
        cg_steps["n"] = 0
        mesh = meshing.disk(1.0, n_triangles=4500, comm=c)
        r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, T)
        assert r.converged and len(r.levels) == 2, (r.reason, r.levels)
        assert r.negative_curvature == 0
        out[name] = (r.energy, analysis.cone_angle(r.positions, c), cg_steps["n"])
        r.close()
    (e_w, b_w, n_w), (e_s, b_s, n_s) = out["world"], out["self"]
    assert n_w > 0 and n_s > 0, (n_w, n_s)
    assert abs(e_w - e_s) < 1e-9 * e_s, (e_w, e_s)
    assert abs(math.degrees(b_w - b_s)) < 1e-3, (math.degrees(b_w), math.degrees(b_s))


def test_out_of_core_factors_go_to_files_and_change_nothing(tmp_path, monkeypatch):
    """``out_of_core=True`` (MUMPS ICNTL(22) = 1): the LDLᵀ factors of the Newton steps are
    written to files in MUMPS_OOC_TMPDIR, and the activation is the in-core one — the same
    factorisation, so the same Newton steps (measured on this 1.5k-cell cone: energies equal to
    1.4e-16 relative, nodes to 2e-16; tolerances 1e-12 and 1e-10 leave room for the order of
    the out-of-core solve's sums). Fails if the option does not reach the factorisation (no
    file) or changes the factor."""
    monkeypatch.setenv("MUMPS_OOC_TMPDIR", str(tmp_path))
    mesh = meshing.disk(1.0, n_triangles=1500, comm=MPI.COMM_SELF)
    a = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, 0.02, branches=1)
    assert not any(tmp_path.iterdir())
    b = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, 0.02, branches=1,
                       out_of_core=True, keep_factor=True)
    assert a.converged and b.converged, (a.reason, b.reason)
    files = list(tmp_path.iterdir())
    assert files and sum(f.stat().st_size for f in files) > 0   # the kept factor, on disk
    assert b.iterations == a.iterations
    assert abs(a.energy - b.energy) <= 1e-12 * a.energy
    assert np.abs(np.asarray(a.positions) - np.asarray(b.positions)).max() < 1e-10
