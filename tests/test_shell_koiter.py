"""Koiter bending of the forward shell (bending="koiter", fem_morph/shell/koiter.py): the
energy of exact isometric bendings against the continuum value on meshes that are irregular
and anisotropic in ā, thickness scaling, exact derivatives, a small activation. Meshes of
≤ 1.5k triangles."""
import math

import numpy as np
import pytest
from conftest import cone_on_world_and_self
from mpi4py import MPI
from petsc4py import PETSc

from fem_morph import analysis, directors, meshing, metric, revolution as rv, shell
from fem_morph.minimise import EnergyProblem, minimise
from fem_morph.shell.koiter import patch_operators


def _aniso_mesh(n=1200):
    # triangles stretched 3:1 along y in the flat plane (a disk meshed in the metric diag(9, 1))
    return meshing.disk_in_metric(1.0, 9.0, 1.0, n_triangles=n)


def test_patch_operators_exact_for_quadratics():
    rng = np.random.default_rng(0)
    mesh = meshing.disk(1.0, n_triangles=300)
    cells = meshing.cell_vertices(mesh)
    X = mesh.geometry.x[:, :2]
    tri = np.array([[int(np.argmin(np.sum((X - p) ** 2, axis=1))) for p in c] for c in cells])
    nodes, ops, kind = patch_operators(X, tri)
    assert np.any(kind == 1) and np.any(kind == 0)  # free-edge patches are least squares
    c = rng.standard_normal(6)

    def f(x):
        return c[0] + c[1] * x[..., 0] + c[2] * x[..., 1] + 0.5 * c[3] * x[..., 0] ** 2 \
            + c[4] * x[..., 0] * x[..., 1] + 0.5 * c[5] * x[..., 1] ** 2

    vals = np.where(nodes >= 0, f(X[np.maximum(nodes, 0)]), 0.0)
    d = np.einsum("mjk,mk->mj", ops, vals)
    cen = X[tri].mean(axis=1)
    assert np.allclose(d[:, 0], c[1] + c[3] * cen[:, 0] + c[4] * cen[:, 1], atol=1e-9)
    assert np.allclose(d[:, 1], c[2] + c[4] * cen[:, 0] + c[5] * cen[:, 1], atol=1e-9)
    assert np.allclose(d[:, 2:], c[3:], atol=1e-8)  # second derivatives: exact on every patch


def test_a_least_squares_patch_on_a_conic_takes_other_nodes():
    """A least-squares patch whose nearest nodes lie on a conic has no unique quadratic fit (the
    scaled Vandermonde matrix is singular: here 1 − ξ² − η² = 0 on the unit circle), so its
    fitted tangents are round-off and the patch can fold; measured on a design's flat sheet
    (18k cells, one patch of 313 at condition number 5.6e3, where its activation stalled). The
    patch must swap added nodes for further ones until the condition number is below
    LS_COND_MAX, keep the triangle's own and opposite vertices, and then be exact for
    quadratics."""
    from fem_morph.shell import koiter
    a = np.linspace(0.0, 2 * np.pi, 10, endpoint=False)
    on = np.column_stack([np.cos(a), np.sin(a)])               # 10 nodes on the unit circle
    off = np.array([[1.6, 0.3], [-0.2, 1.7], [-1.5, -0.9]])   # further nodes, off it
    X = np.vstack([on, off])
    base, rest = [0, 1, 2, 3], list(range(4, 13))             # triangle + one opposite vertex
    cen = X[:3].mean(axis=0)
    h = 1.0
    nearest = base + rest[: koiter.K_MAX - len(base)]         # all nine on the circle
    assert koiter._cond(X, cen, h, nearest) > 1e12
    sel = koiter._conditioned(X, cen, h, base, rest)
    assert sel[:4] == base and len(sel) == koiter.K_MAX == len(set(sel))
    assert koiter._cond(X, cen, h, sel) < koiter.LS_COND_MAX
    ops = np.linalg.pinv(koiter._vandermonde((X[sel] - cen) / h))
    c = np.array([0.3, -1.1, 0.7, 2.0, -0.5, 1.3])           # a quadratic, about the centroid
    assert np.allclose(ops @ (koiter._vandermonde((X[sel] - cen) / h) @ c), c, atol=1e-10)


@pytest.mark.parametrize("lam", [1.0, 0.8])
def test_cylinder_bending_energy_matches_koiter(lam):
    # the cylinder of radius R over ā = diag(λ², λ^-1) (director along x), an exact isometry:
    # κ = ā⁻¹b = diag(1/R, 0), so E_b = (μt³/12)(tr κ² + (tr κ)²) A_ā = (μt³/6) A_ā / R².
    # Measured on the 3:1-anisotropic mesh: 0.998 (the chord error of the P1 interpolant);
    # the hinge model is off by its mesh-dependent averaging (1.18 / 1.14 for λ = 1 / 0.8).
    mesh = _aniso_mesh()
    t, R, nu = 0.01, 0.7, 0.5
    out = {}
    for bending in ("koiter", "hinge"):
        sh = shell.Shell(mesh, t, bending=bending)
        sh.set_abar(metric.abar(np.zeros(sh.n_cells), lam, nu))

        def cyl(xy):
            u, v = lam * xy[:, 0], lam ** (-nu) * xy[:, 1]
            return np.column_stack([R * np.sin(u / R), v, R * (1 - np.cos(u / R))])

        sh.set_positions(cyl)
        es, eb = sh.energies()
        area = math.pi * lam * lam ** (-nu)
        out[bending] = eb / (t**3 / 6 * area / R**2)
        assert es < 1e-2 * eb  # an isometry: stretch only from the P1 chords (measured 2e-3)
    assert abs(out["koiter"] - 1) < 0.01, out
    assert abs(out["hinge"] - 1) > 2 * abs(out["koiter"] - 1), out


def test_sphere_bending_energy_and_thickness_scaling():
    # isotropic ā = λ² I, λ = 2/(1 + r²): the unit disk is the unit hemisphere (inverse
    # stereographic projection), κ = I, tr κ² + (tr κ)² = 6, A_ā = 2π:
    # E_b = (μt³/12)·6·2π = π μ t³. Stretch ∝ t and bend ∝ t³ at a fixed shape.
    mesh = _aniso_mesh()
    sh = shell.Shell(mesh, 0.01, bending="koiter")
    lam = 2 / (1 + np.sum(sh.centroids**2, axis=1))
    sh.set_abar(metric.abar(np.zeros(sh.n_cells), lam, -1.0))

    def sphere(xy):
        r2 = np.sum(xy**2, axis=1)[:, None]
        return np.column_stack([2 * xy / (1 + r2), (1 - r2) / (1 + r2)])

    sh.set_positions(sphere)
    es, eb = sh.energies()
    assert abs(eb / (math.pi * 0.01**3) - 1) < 0.02, eb / (math.pi * 0.01**3)  # measured 1.011
    sh.set_thickness(0.02)
    es2, eb2 = sh.energies()
    assert es2 / es == pytest.approx(2.0, rel=1e-12)
    assert eb2 / eb == pytest.approx(8.0, rel=1e-12)


def test_koiter_gradient_and_hessian_are_exact():
    mesh = meshing.disk(1.0, n_triangles=300)
    sh = shell.Shell(mesh, 0.05, bending="koiter")
    sh.set_abar(metric.abar(directors.azimuthal().psi(sh.centroids), 0.85, 0.5))
    sh.set_positions(None, 0.2)
    rng = np.random.default_rng(1)
    sh.w.x.array[:] += 0.01 * rng.standard_normal(sh.w.x.array.size)
    sh._refresh_pins()
    pr = sh.problem
    pr.hessian(pr.A)
    Hd = pr.A.convert("dense", PETSc.Mat())  # (a dense copy: without out= convert is in place)
    H = Hd.getDenseArray().copy()
    Hd.destroy()
    g = pr.b.duplicate()
    pr.gradient(g)
    g0 = g.getArray().copy()
    x0 = sh.w.x.array.copy()
    bc = pr.patches.bc_local
    assert np.all(g0[bc] == 0) and np.all(H[bc, bc] == 1)
    free = np.setdiff1d(np.arange(len(x0)), bc)
    eps = 1e-6
    for i in rng.choice(free, 3, replace=False):
        res = []
        for s in (1, -1):
            sh.w.x.array[:] = x0
            sh.w.x.array[i] += s * eps
            e = pr.energy()
            pr.gradient(g)
            res.append((e, g.getArray().copy()))
        assert (res[0][0] - res[1][0]) / (2 * eps) == pytest.approx(g0[i], rel=1e-6, abs=1e-9)
        col = (res[0][1] - res[1][1]) / (2 * eps)
        assert np.abs(col - H[:, i])[free].max() < 1e-6 * np.abs(H[:, i]).max()
    sh.w.x.array[:] = x0
    # the cell (stretch) form's Hessian alone, as a matrix of its own: central differences of
    # the cell form's gradient (the base class's), same bound; the bending part is what H adds
    Hc = pr.cell_form_hessian()
    Hs = Hc.convert("dense").getDenseArray().copy()  # (Hc made dense in place)
    Hc.destroy()
    assert np.abs(H - Hs)[np.ix_(free, free)].max() > 1e-3 * np.abs(H).max()
    for i in rng.choice(free, 3, replace=False):
        gs = []
        for s in (1, -1):
            sh.w.x.array[:] = x0
            sh.w.x.array[i] += s * eps
            EnergyProblem.gradient(pr, g)
            gs.append(g.getArray().copy())
        col = (gs[0] - gs[1]) / (2 * eps)
        assert np.abs(col - Hs[:, i])[free].max() < 1e-6 * np.abs(Hs[:, i]).max()
    sh.w.x.array[:] = x0
    # H is assembled into the problem's own matrix (its pattern holds the patch couplings)
    with pytest.raises(ValueError, match="its own matrix"):
        pr.hessian(pr.A.duplicate())


def test_koiter_hessian_equals_the_dense_chain_rule():
    # every entry of H (the C kernel's contraction, pinned dofs and unused patch slots masked)
    # against H_cell + Q_fᵀ H_q Q_f formed densely here from the patch operators and the cell
    # blocks of H_q: the same sums in another order, so round-off apart (bound 1e-12 of max |H|)
    mesh = meshing.disk(1.0, n_triangles=300)
    sh = shell.Shell(mesh, 0.05, bending="koiter")
    sh.set_abar(metric.abar(directors.azimuthal().psi(sh.centroids), 0.85, 0.5))
    sh.set_positions(None, 0.2)
    sh.w.x.array[:] += 0.01 * np.random.default_rng(2).standard_normal(sh.w.x.array.size)
    sh._refresh_pins()
    pr, pt = sh.problem, sh.problem.patches
    pr.hessian(pr.A)
    Hd = pr.A.convert("dense", PETSc.Mat())  # (a dense copy, freed once read)
    H = Hd.getDenseArray().copy()
    Hd.destroy()
    Hc = pr.cell_form_hessian()
    expected = Hc.convert("dense").getDenseArray().copy()
    Hc.destroy()
    pt.update(sh.w)
    n_cells, n_dof = len(pt.ops), H.shape[0]
    hq = np.empty((n_cells, 225))
    pr._Hq_expr.eval(np.arange(n_cells, dtype=np.int32), hq)
    Q = np.zeros((15 * n_cells, n_dof))  # q[c, 3j + i] = Σ_k ops[c, j, k] φ[node k, i]
    for c in range(n_cells):
        for slot, node in enumerate(pt.local_nodes[c]):
            if node >= 0:
                for j in range(5):
                    for i in range(3):
                        Q[15 * c + 3 * j + i, 3 * node + i] += pt.ops[c, j, slot]
    Q[:, ~pt.free] = 0.0  # Q_f: pinned dofs left out
    Hq = np.zeros((15 * n_cells, 15 * n_cells))
    for c in range(n_cells):
        Hq[15 * c:15 * c + 15, 15 * c:15 * c + 15] = pt.cell_area[c] * hq[c].reshape(15, 15)
    expected += Q.T @ Hq @ Q
    assert np.any(pt.local_nodes < 0) and not pt.free.all()  # both masks are exercised
    assert np.abs(H - expected).max() <= 1e-12 * np.abs(H).max()


def _factorised_cone_problem(mesh):
    """The Koiter Shell's problem on ``mesh`` (t = 0.05, the cone's ā, a bowl start), its
    Hessian assembled and factorised once."""
    sh = shell.Shell(mesh, 0.05, bending="koiter")
    sh.set_abar(metric.abar(directors.azimuthal().psi(sh.centroids), 0.85, 0.5))
    sh.set_positions(None, 0.2)
    pr = sh.problem
    pr.hessian(pr.A)
    pr.factorise()
    return pr


def test_the_shell_factor_has_the_controls_it_is_given():
    # the Shell's LDLᵀ factor is analysed with its mumps_controls: the base problem's (the
    # ordering MUMPS_ORDERING, ICNTL(13) = 1) and no 3 × 3 block compression (ICNTL(15) = 0,
    # where PETSc would set −3 from the block size, and fills more with it, docs/shell.md)
    from fem_morph.minimise.problem import MUMPS_ORDERING
    pr = _factorised_cone_problem(meshing.disk(1.0, n_triangles=300))
    F = pr.direct_ksp().getPC().getFactorMatrix()
    assert F.getMumpsIcntl(7) == MUMPS_ORDERING == F.getMumpsInfog(7)
    assert F.getMumpsIcntl(13) == 1
    assert F.getMumpsIcntl(15) == 0


def test_a_shell_leaves_no_entry_in_the_options_database():
    # the Shell's factor gets its MUMPS controls (ICNTL(15) = 0 among them: no 3 × 3 block
    # compression) through entries of the PETSc options database, which the analysis reads; the
    # entries are then deleted. PETSc holds at most 512 entries: with one left behind per Shell,
    # the 517th Shell of a process failed to factorise (measured: PETSc error 55, "Number of
    # options 512"). Fails if one is left.
    before = len(PETSc.Options().getAll())
    mesh = meshing.disk(1.0, n_triangles=60)
    for _ in range(3):
        pr = _factorised_cone_problem(mesh)
        assert pr.direct_ksp().getPC().getFactorMatrix().getMumpsIcntl(15) == 0  # it was read
        pr.factorise()  # a later factorisation of the same analysis needs no entry
        pr.release()
    assert len(PETSc.Options().getAll()) == before


def test_koiter_cone_small():
    # 1.2k-cell azimuthal disk, Λ = 0.85, ν = ½, t = 0.01: measured 0.07° from arcsin Λ^(3/2)
    # (the hinge model: 0.4°); the rim flares outward from the bulk cone, as in Koiter's model
    mesh = meshing.disk(1.0, n_triangles=1200)
    r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, 0.01, bending="koiter")
    assert r.converged, r.reason
    beta = analysis.cone_angle(r.positions, mesh.comm)
    assert abs(math.degrees(beta - float(rv.cone_angle(0.85, 0.5)))) < 0.25
    assert r.shell.bending == "koiter" and r.bend_energy > 0


@pytest.mark.slow
@pytest.mark.parametrize("lam,nu", [(0.85, 0.5), (0.7, 0.0)])
def test_koiter_cone_error_is_the_thickness_offset(lam, nu):
    # at t = 0.01 the Koiter model's cone error is the finite-thickness offset (measured
    # (0.85, ½): −0.029° at 600 cells, +0.032° at 2.4k, +0.039° at 4.9k, +0.038° at 18k),
    # and it shrinks when the same state is thinned to t/2 on the same branch
    mesh = meshing.disk(1.0, n_triangles=2400)
    r = shell.activate(mesh, directors.azimuthal(), nu, lam, 0.01, bending="koiter")
    assert r.converged, r.reason
    exact = float(rv.cone_angle(lam, nu))
    e = abs(analysis.cone_angle(r.positions, mesh.comm) - exact)
    r.shell.set_thickness(0.005)
    thin = minimise(r.shell.problem, method="auto", max_it=60)
    assert thin.converged, thin.reason
    e_thin = abs(analysis.cone_angle(r.shell.positions(), mesh.comm) - exact)
    assert math.degrees(e) < 0.15  # the hinge model: 0.37° here
    assert e_thin < e


def test_bending_option_checked():
    mesh = meshing.disk(1.0, n_triangles=200)
    with pytest.raises(shell.ShellInputError):
        shell.Shell(mesh, 0.01, bending="plate")
    with pytest.raises(shell.ShellInputError):
        shell.Shell(mesh, 0.01, bending="hinge", stretch="koiter")


def test_activate_takes_a_flat_mesh_as_arrays():
    # a user's flat mesh as (points, triangles), triangles shuffled, λ per triangle in that
    # order: the same state as the activation of the same mesh built by fem_morph (energies
    # equal to round-off; another tip state differs by > 1e-3), positions back in input order
    ref = meshing.disk(1.0, n_triangles=500, comm=MPI.COMM_SELF)
    P = meshing.cell_vertices(ref).reshape(-1, 2)
    pts, T = np.unique(np.round(P, 12), axis=0, return_inverse=True)
    T = T.reshape(-1, 3)
    order = np.random.default_rng(3).permutation(len(T))
    T = T[order]
    lam_fn = lambda xy: 0.85 + 0.05 * (xy**2).sum(1)
    cent = pts[T].mean(axis=1)
    a = shell.activate(ref, directors.azimuthal(), 0.5, lam_fn, 0.01, branches=1)
    b = shell.activate((pts, T), directors.from_cells(directors.azimuthal().psi(cent)), 0.5,
                       lam_fn(cent), 0.01, branches=1)
    assert a.converged and b.converged, (a.reason, b.reason)
    # measured 1.1e-12 relative (round-off of another node order); 1e-9
    assert abs(a.energy - b.energy) < 1e-9 * a.energy, (a.energy, b.energy)
    assert b.input_positions.shape == (len(pts), 3)
    from scipy.spatial import cKDTree

    pa = a.positions[cKDTree(a.reference).query(pts)[1]]  # a's nodes in input order
    d = analysis.distance(b.input_positions, pa, MPI.COMM_SELF)
    assert d["rms"] < 1e-6, d
    with pytest.raises(shell.ShellInputError):
        shell.activate((pts, T), directors.azimuthal(), 0.5, np.ones(3), 0.01)


@pytest.mark.mpi
def test_koiter_mpi_matches_serial():
    # under mpirun -n 2 the patches cross the partition (Q is a parallel matrix, the Hessian a
    # PtAP): the 2-rank activation and a serial one on COMM_SELF reach the same state
    # (measured: energies equal to 4e-16 relative, β to 2e-9°); so does a warm re-solve from
    # the predicted state (ActivationResult.resolve with the kept factor: the predictor's
    # solve and energy test are collective), the same Newton steps on both
    out = cone_on_world_and_self(800, 0.01, bending="koiter", branches=1, keep_factor=True)
    assert abs(out["world"][0] - out["self"][0]) < 1e-8 * out["self"][0]
    assert abs(math.degrees(out["world"][1] - out["self"][1])) < 1e-4
    steps = {}
    for name in ("world", "self"):
        r = out[name][2]
        m = r.resolve(thickness=0.0101)
        assert m.converged and "from the predicted state" in r.reason, r.reason
        steps[name] = (m.iterations, r.energy)
        r.close()
    assert steps["world"][0] == steps["self"][0], steps
    assert abs(steps["world"][1] - steps["self"][1]) < 1e-8 * steps["self"][1], steps


def _hessian_action_errors(r, epsilons, seed=3):
    """‖H v − (g(φ + εv) − g(φ − εv))/2ε‖ / ‖H v‖ over the free dofs at the result's state, v
    a random direction (zero on the pinned dofs), for each ε; collective."""
    pr = r.shell.problem
    comm = pr.comm
    x0 = pr.state_vector()
    pr.set_state(x0)
    pr.hessian(pr.A)
    n = x0.getLocalSize()
    bc = pr.patches.bc_local
    free = np.ones(n)
    free[bc[bc < n]] = 0.0
    v = x0.duplicate()
    v.setArray(np.random.default_rng(seed + comm.rank).standard_normal(n) * free)
    Hv, gp, gm, xt = (x0.duplicate() for _ in range(4))
    pr.A.mult(v, Hv)
    hv = Hv.getArray() * free
    norm_hv = math.sqrt(comm.allreduce(float(hv @ hv), op=MPI.SUM))
    out = []
    for eps in epsilons:
        for s, g in ((1.0, gp), (-1.0, gm)):
            x0.copy(xt)
            xt.axpy(s * eps, v)
            pr.set_state(xt)
            pr.gradient(g)
        e = hv - (gp.getArray() - gm.getArray()) * free / (2 * eps)
        out.append(math.sqrt(comm.allreduce(float(e @ e), op=MPI.SUM)) / norm_hv)
    pr.set_state(x0)
    return out


def _check_second_order(errors):
    # central differences of an exact gradient differ from the exact Hessian's action by
    # O(ε²) (measured on this cone: 1.3e-3, 1.3e-5, 1.3e-7 for ε = 1e-3, 1e-4, 1e-5 serial,
    # 1.1e-3, 1.1e-5, 1.1e-7 on 2 ranks: ×100 per decade): a Hessian that drops or
    # mis-scales any term (a frozen normal, a frozen patch field, the ā⁻¹ contraction) leaves
    # an error floor that does not fall with ε — H_q scaled by 0.999 gives 1.3e-3, 2.2e-5,
    # 1.3e-5. Each decade must gain ≥ 50× (the round-off of the differences stays far below
    # at these ε)
    assert all(e1 < e0 / 50 for e0, e1 in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-5, errors


def test_koiter_hessian_action_at_an_activated_state():
    # the Newton layer's Hessian (stretch + patch bending, H = H_cell + Q_fᵀ H_q Q_f) against
    # central differences of the gradient at an activated cone, a random direction
    r = shell.activate(meshing.disk(1.0, n_triangles=500, comm=MPI.COMM_SELF),
                       directors.azimuthal(), 0.5, 0.85, 0.02, branches=1)
    assert r.converged, r.reason
    _check_second_order(_hessian_action_errors(r, (1e-3, 1e-4, 1e-5)))


@pytest.mark.mpi
def test_koiter_hessian_action_at_an_activated_state_mpi():
    # the same check under MPI: H_q assembled as a PETSc matrix and contracted by PtAP with
    # the parallel Q_f, patches crossing the partition
    r = shell.activate(meshing.disk(1.0, n_triangles=500, comm=MPI.COMM_WORLD),
                       directors.azimuthal(), 0.5, 0.85, 0.02, branches=1)
    assert r.converged, r.reason
    _check_second_order(_hessian_action_errors(r, (1e-3, 1e-4, 1e-5)))
