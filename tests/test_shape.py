"""Programmed curvature b̄ in the forward shell (κ = ā⁻¹(b − b̄)) and the shape design built on
it (inverse.solve_shape), against exact solutions.

A flat rectangle with ā = I and b̄ = κ e₁⊗e₁ has a state of zero energy: the cylinder of radius
1/κ with its axis along e₂, on the side of the normal n = φ,ₓ × φ,ᵧ/|·| when κ > 0 (b = n·φ,ᵢⱼ)."""
import math
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI
from scipy.optimize import least_squares

from fem_morph import directors, meshing, shell
from fem_morph.shell import morphoshell

KAPPA = 0.5  # a 2 × 1 rectangle rolled about e₂ through 1 rad


def cylinder_fit(P, kappa):
    """Least-squares cylinder (axis point c, unit axis e, radius R) of the points P (n, 3)."""
    def res(p):
        th, ph, R = p[0], p[1], p[5]
        e = np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)])
        d = P - p[2:5]
        return np.linalg.norm(d - np.outer(d @ e, e), axis=1) - R

    c = P.mean(axis=0)
    fits = [least_squares(res, [math.pi / 2, ph, c[0], c[1], c[2] + s / abs(kappa),
                                1 / abs(kappa)], xtol=1e-14, ftol=1e-14, gtol=1e-14)
            for ph in (0.0, math.pi / 2) for s in (1, -1)]
    f = min(fits, key=lambda f: f.cost)
    th, ph = f.x[0], f.x[1]
    e = np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)])
    return f.x[2:5], e, abs(f.x[5]), float(np.sqrt(np.mean(f.fun ** 2)))


def roll(n_triangles, kappa, comm=MPI.COMM_WORLD, form="rows", **kw):
    sheet = meshing.rectangle(2.0, 1.0, n_triangles=n_triangles, comm=comm)
    n = meshing.cell_vertices(sheet.mesh).shape[0]
    B = np.zeros((n, 3))
    B[:, 0] = kappa
    if form == "matrix":
        B = np.zeros((n, 2, 2))
        B[:, 0, 0] = kappa
    res = shell.activate(sheet, directors.uniform(0.0), 0.5, 1.0, 0.01, bbar=B, **kw)
    assert res.converged, res.reason
    return res


def cell_normals(res):
    """Unit normal φ,ₓ × φ,ᵧ/|·| per owned cell (P1, oriented by the flat cell) and centroid."""
    sh = res.shell
    P = sh.w.x.array.reshape(-1, 3)[sh.cell_dofs[: sh.n_cells]]
    X = sh.cell_vertices()
    flat = np.sign((X[:, 1, 0] - X[:, 0, 0]) * (X[:, 2, 1] - X[:, 0, 1])
                   - (X[:, 1, 1] - X[:, 0, 1]) * (X[:, 2, 0] - X[:, 0, 0]))
    n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]) * flat[:, None]
    return n / np.linalg.norm(n, axis=1)[:, None], P.mean(axis=1)


def test_flat_sheet_with_bbar_rolls_into_the_cylinder_of_radius_one_over_kappa():
    """Measured |Rκ − 1|: 4.6e-5 at 1 090 cells, 7.2e-6 at 4 052 (order ≈ 2.8 in h, the P1
    chords and the O(h²) patch curvature), the fitted-cylinder RMS 5e-6 and 1.2e-6, Π 6e-6 and
    2e-7 of the flat sheet's. Bounds: 1e-4 at ~1k cells (2× the measured error; a first-order
    scheme would be at ~h ≈ 0.06) and a drop ≥ 3× from ~1k to ~4k cells (h halves: second order
    gives 4×, first 2×)."""
    errs = []
    for n in (1000, 4000):
        res = roll(n, KAPPA)
        P = np.vstack(MPI.COMM_WORLD.allgather(res.positions))
        _, e, R, rms = cylinder_fit(P, KAPPA)
        errs.append(abs(R * KAPPA - 1))
        assert rms < 1e-5 / KAPPA
        flat_energy = 0.01 ** 3 / 6 * KAPPA ** 2 * 2.0  # μ t³/6 (κ² ...) A of the flat sheet
        assert res.energy < 1e-4 * flat_energy
        assert res.stretch_energy < 1e-4 * flat_energy
    assert errs[0] < 1e-4, errs
    assert errs[1] < errs[0] / 3, errs


@pytest.mark.parametrize("kappa", [KAPPA, -KAPPA])
@pytest.mark.parametrize("perturbation", [0.01, -0.01])
def test_the_sign_of_bbar_selects_the_side_of_the_axis(kappa, perturbation):
    """b = n·φ,ᵢⱼ > 0 bends towards n: the axis lies on the side of the normal for κ > 0, on
    the other for κ < 0, in every cell, also from a start bent against b̄ (perturbation < 0:
    the bowl turned against b̄'s side)."""
    res = roll(1000, kappa, perturbation=perturbation)
    P = np.vstack(MPI.COMM_WORLD.allgather(res.positions))
    c, e, R, _ = cylinder_fit(P, kappa)
    assert abs(R * abs(kappa) - 1) < 1e-4
    n, x = cell_normals(res)
    d = c - x
    side = np.sum((d - np.outer(d @ e, e)) * n, axis=1) / R  # +1: the axis along +n
    assert np.all(np.sign(kappa) * side > 0.99)


def test_bbar_rows_and_matrices_are_the_same_input():
    a, b = roll(600, KAPPA, form="rows"), roll(600, KAPPA, form="matrix")
    assert np.allclose(a.positions, b.positions, rtol=0, atol=1e-12)


def test_zero_bbar_leaves_the_energy_unchanged():
    """A Shell with programmed curvature and b̄ = 0 has the energies of the Shell without it,
    at a curved state (to round-off)."""
    sheet = meshing.disk(1.0, n_triangles=400)
    shapes = []
    for pc in (False, True):
        sh = shell.Shell(sheet, 0.01, programmed_curvature=pc)
        sh.set_positions(lambda X: np.column_stack([X, 0.3 * X[:, 0] ** 2 + 0.1 * X[:, 1]
                                                    * X[:, 0]]))
        shapes.append(sh.energies())
    assert shapes[0][1] > 0
    assert np.allclose(shapes[0], shapes[1], rtol=1e-13, atol=0)


def test_bbar_equal_to_b_has_zero_bending_energy():
    """With b̄ := the patch b of a curved state (Shell.cell_second_form), the bending energy
    there is zero (the same operator on both sides)."""
    sheet = meshing.disk(1.0, n_triangles=400)
    sh = shell.Shell(sheet, 0.01, programmed_curvature=True)
    sh.set_positions(lambda X: np.column_stack([X, 0.3 * X[:, 0] ** 2 + 0.2 * X[:, 1] ** 3]))
    e0 = sh.energies()[1]
    sh.set_bbar(sh.cell_second_form())
    assert e0 > 0 and sh.energies()[1] < 1e-28


def test_bad_bbar_is_refused_with_a_clear_error():
    sheet = meshing.rectangle(2.0, 1.0, n_triangles=300)
    n = meshing.cell_vertices(sheet.mesh).shape[0]
    args = (sheet, directors.uniform(0.0), 0.5, 1.0, 0.01)
    with pytest.raises(shell.ShellInputError, match=r"shape \(cells, 3\)"):
        shell.activate(*args, bbar=np.zeros((n + 1, 3)))
    with pytest.raises(shell.ShellInputError, match="non-finite"):
        shell.activate(*args, bbar=np.full((n, 3), np.nan))
    B = np.zeros((n, 2, 2))
    B[:, 0, 1] = 0.1
    with pytest.raises(shell.ShellInputError, match="symmetric"):
        shell.activate(*args, bbar=B)
    with pytest.raises(shell.ShellInputError, match="bending='koiter'"):
        shell.activate(*args, bbar=np.zeros((n, 3)), bending="hinge")
    with pytest.raises(shell.ShellInputError, match="no programmed curvature"):
        shell.activate(*args, bbar=np.zeros((n, 3)), shell=shell.Shell(sheet, 0.01))


def write_case(path, points, triangles, abar_rows, bbar_rows, t):
    """A MorphoShell input file (its layout: CELL_DATA abar_info bbar_info ref_thicknesses
    ref_shear_moduli tri_tags, POINT_DATA constraint_indicators node_tags)."""
    from test_morphoshell import _polydata

    M, N = len(triangles), len(points)
    lines = _polydata(np.column_stack([points, np.zeros(N)]), triangles)
    lines += [f"CELL_DATA {M}", "FIELD tri_quantities 5", f"abar_info 3 {M} double"]
    lines += [" ".join(f"{v:.17e}" for v in r) for r in abar_rows]
    lines += [f"bbar_info 3 {M} double"] + [" ".join(f"{v:.17e}" for v in r) for r in bbar_rows]
    lines += [f"ref_thicknesses 1 {M} double"] + [f"{t:.17e}"] * M
    lines += [f"ref_shear_moduli 1 {M} double"] + ["1"] * M + [f"tri_tags 1 {M} int"] + ["0"] * M
    lines += [f"POINT_DATA {N}", "FIELD node_quantities 2", f"constraint_indicators 1 {N} int"]
    lines += ["0"] * N + [f"node_tags 1 {N} int"] + ["0"] * N
    path.write_text("\n".join(lines) + "\n")


def test_morphoshell_input_with_bbar_is_activated_with_it(tmp_path):
    """read_input reads bbar_info in MorphoShell's sign (b = −n·φ,ᵢⱼ): bbar_info = +κ e₁⊗e₁ is
    fem-morph's b̄ = −κ e₁⊗e₁, the cylinder of radius 1/κ with its axis against the normal."""
    from fem_morph import compat

    sheet = meshing.rectangle(2.0, 1.0, n_triangles=600, comm=MPI.COMM_SELF)
    X = sheet.mesh.geometry.x[:, :2]
    T = compat.cell_geometry_nodes(sheet.mesh)
    M = len(T)
    write_case(tmp_path / "input.vtk", X, T, np.tile([1.0, 0.0, 1.0], (M, 1)),
               np.tile([KAPPA, 0.0, 0.0], (M, 1)), 0.02)
    case = morphoshell.read_input(tmp_path / "input.vtk")
    assert np.allclose(case.bbar[:, 0, 0], -KAPPA) and np.allclose(case.bbar[:, 1], 0)
    res = case.activate(0.5)
    assert res.converged, res.reason
    c, e, R, _ = cylinder_fit(res.input_positions, KAPPA)
    assert abs(R * KAPPA - 1) < 2e-4
    n, x = cell_normals(res)
    d = c - x
    assert np.all(np.sum((d - np.outer(d @ e, e)) * n, axis=1) < 0)


@pytest.mark.mpi
def test_cylinder_on_two_ranks_has_the_serial_radius():
    """The b̄ term on owned cells: the same mesh distributed on COMM_WORLD and on COMM_SELF
    rolls into cylinders whose radii agree to 1e-8 (Newton stops at a gradient of 1e-10; the
    radius itself is 4.6e-5 from 1/κ on this mesh)."""
    radii = {}
    for name, c in (("world", MPI.COMM_WORLD), ("self", MPI.COMM_SELF)):
        res = roll(1000, KAPPA, comm=c)
        P = np.vstack(c.allgather(res.positions))
        radii[name] = cylinder_fit(P, KAPPA)[2]
    assert abs(radii["world"] - radii["self"]) < 1e-8 * radii["self"], radii
    assert abs(radii["world"] * KAPPA - 1) < 1e-4


# ----------------------------------------------------------------------------- shape design
@pytest.fixture(scope="module")
def twister_design():
    """The τ = 0.75 three-lobe twister's λ-inverse design on a 600-cell target (serial)."""
    from fem_morph import inverse, targets

    tg = targets.twister(0.75, n_triangles=600, comm=MPI.COMM_SELF)
    inv = inverse.solve(tg, directors.azimuthal(), 0.5, 0.005)
    assert inv.converged, inv.reason
    return tg, inv


@pytest.fixture(scope="module")
def bbar_design(twister_design):
    """inverse.solve_shape of that design with b̄ (lever="bbar", λ refined: the defaults)."""
    from fem_morph import inverse

    tg, inv = twister_design
    return inverse.solve_shape(tg, directors.azimuthal(), 0.5, 0.01, start=inv)


def test_flex_modes_and_the_bending_force_along_them(twister_design):
    """At the target: the stretching Hessian at ā = a_T has N_b − 3 null directions besides
    the pinned rigid motions (3N unknowns, E = 3N − 3 − N_b edge lengths of a disk-like
    triangulation fix the metric, 6 rigid); the stretching force of any ā does no work along
    them (Lᵀσ against a null vector of L: round-off); the bending force of b̄ = 0 does; with
    ā = a_T and b̄ = b_T the whole gradient is zero (round-off against the metric design's)."""
    from fem_morph import inverse

    tg, inv = twister_design
    sheet = inverse.shape_sheet(tg, inv, directors.azimuthal(), 0.01)
    fa = inverse.flex_analysis(sheet, 0.5, 0.01)
    assert fa["n_flex"] == fa["n_boundary_nodes"] - 3, fa
    assert fa["eig_gap"][1] > 1e4 * max(fa["eig_gap"][0], 1e-300) or fa["eig_gap"][0] == 0
    assert fa["stretch_grad_flex"] < 1e-9 * fa["stretch_grad"]
    assert fa["bend_grad_flex"] > 0.05 * fa["bend_grad"]  # measured 0.26 at 3k cells
    assert fa["grad_at_aT_bT"] < 1e-9 * fa["grad_metric_design"]


def test_shape_design_levers_and_input():
    from fem_morph import inverse, targets

    tg = targets.twister(0.75, n_triangles=200, comm=MPI.COMM_SELF)
    with pytest.raises(inverse.ShapeInputError, match="refine"):
        inverse.solve_shape(tg, directors.azimuthal(), 0.5, 0.01, refine=-1)
    with pytest.raises(inverse.ShapeInputError, match="lever"):
        inverse.solve_shape(tg, directors.azimuthal(), 0.5, 0.01, lever="x")
    with pytest.raises(inverse.ShapeInputError, match="thickness"):
        inverse.solve_shape(tg, directors.azimuthal(), 0.5, -1.0)


@pytest.mark.slow
def test_bbar_design_reaches_the_target_branch_closer_than_the_metric_design(twister_design,
                                                                             bbar_design):
    """The τ = 0.75 twister (600 cells, t = 0.01) activated from flat by the default path: the
    b̄ design lands on the target's side, the metric-only design (the same path) on its mirror
    image's; b̄ in the target's cell order is the sheet's b̄ (same flat centroids)."""
    from fem_morph import inverse

    tg, inv = twister_design
    res = bbar_design
    assert res.activation.converged and res.stable
    assert res.distance["branch"] == "target", res.distance
    metric = inverse.shape_sheet(tg, inv, directors.azimuthal(), bbar=False)
    _, dm, _ = inverse.check_sheet(metric, 0.5, 0.01)
    assert res.distance["rms"] < min(dm["rms"], dm["mirror_rms"]), (res.distance, dm)
    from scipy.spatial import cKDTree

    cent = meshing.cell_vertices(res.sheet.mesh).mean(axis=1)
    k = cKDTree(cent).query(res.flat_centroids)[1]
    assert np.allclose(res.bbar_cells, res.sheet.bbar[k], rtol=0, atol=1e-12)
    # inverse.flat_sheet of the design carries its b̄ to the flat sheet's cells, by centroid
    fs = inverse.flat_sheet(tg, res)
    c_fs = meshing.cell_vertices(fs.mesh).mean(axis=1)
    j = cKDTree(cent).query(c_fs)[1]
    assert fs.bbar is not None and np.allclose(fs.bbar, res.sheet.bbar[j], rtol=0, atol=1e-12)
    assert inverse.flat_sheet(tg, inv).bbar is None            # a metric design has no b̄


def test_equilibrium_sensitivity_is_the_derivative_of_the_equilibrium(twister_design):
    """J = dy/ds (s = log λ per cell) of the b̄ = 0 equilibrium of the τ = 0.75 design
    (600 cells, t = 0.01), against central differences of re-solved equilibria, and Jᵀ
    against J (⟨Jδs, w⟩ = ⟨δs, Jᵀw⟩: H symmetric, both products from the same forms).
    Difference step ε = 1e-4 in s: truncation O(ε²) ≈ 1e-8 and the Newton tolerance (gtol
    1e-10) / ε ≈ 1e-6, both far below the 1e-3 bound (measured 4e-6 for the gradient of the
    distance at 600 cells); the transpose identity is round-off (bound 1e-10)."""
    from fem_morph import inverse, minimise

    tg, inv = twister_design
    sheet = inverse.shape_sheet(tg, inv, directors.azimuthal(), bbar=False)
    sh = shell.Shell(sheet.mesh, 0.01, programmed_curvature=True)
    sh.set_positions(sheet.target_of)
    psi = shell.energy.cell_psi(sheet.director, sh)
    J = inverse.EquilibriumSensitivity(sh, psi, 0.5)
    s0 = np.log(np.asarray(sheet.lam, float))
    opt = minimise.MinimiseOptions(gtol=1e-10, rtol=1e-12)

    def y_at(s):
        J.set_lam(s)
        r = minimise.minimise(sh.problem, opt)
        assert r.converged, r.reason
        return sh.positions()

    y0 = y_at(s0)
    with pytest.raises(inverse.ShapeInputError, match="factorise"):   # no Hessian yet
        J.forward(np.zeros(len(s0)))
    assert J.factorise() == 0
    rng = np.random.default_rng(3)
    ds = rng.standard_normal(len(s0))
    w = rng.standard_normal(y0.shape)
    Jds = J.forward(ds)
    assert abs(np.sum(Jds * w) - ds @ J.adjoint(w)) < 1e-10 * np.linalg.norm(Jds) \
        * np.linalg.norm(w)
    eps = 1e-4
    fd = (y_at(s0 + eps * ds) - y_at(s0 - eps * ds)) / (2 * eps)
    y_at(s0)
    assert np.linalg.norm(fd - Jds) < 1e-3 * np.linalg.norm(Jds), \
        np.linalg.norm(fd - Jds) / np.linalg.norm(Jds)
    J.release()


def test_sensitivity_columns_are_the_assembled_derivative(twister_design):
    """The products' per-cell columns (S, the stretch part as a matrix against a DG0 trial
    function; B_q, the bending part's 15-vectors from one vector assembled with δs = 1) against
    the derivatives assembled afresh for each direction: ∂g/∂ā·δā as vectors of φ and q (q
    mapped by Q_fᵀ) for J δs, and ∂(g·z)/∂ā_k against a DG0 test function for Jᵀw. Guards the
    argument that ā and q are cell-local (a B_q read from a space whose test functions spread
    over several cells would mix columns). The state is the target with b̄ = ½ b_T: off
    equilibrium and κ = ā⁻¹(b − b̄) ≠ 0, so every term of both forms is present (at b̄ = b_T
    the bending form's gradient and its ā-derivative vanish with κ). Round-off: the same sums
    in another order, bound 1e-10 relative (measured 3.4e-13 for J δs, 1.2e-14 for Jᵀw)."""
    import dolfinx
    import ufl
    from dolfinx.fem.petsc import assemble_vector
    from petsc4py import PETSc

    from fem_morph import compat, inverse

    tg, inv = twister_design
    sheet = inverse.shape_sheet(tg, inv, directors.azimuthal())
    sh = shell.Shell(sheet.mesh, 0.01, programmed_curvature=True)
    sh.set_bbar(0.5 * np.asarray(sheet.bbar))
    sh.set_positions(sheet.target_of)
    psi = shell.energy.cell_psi(sheet.director, sh)
    J = inverse.EquilibriumSensitivity(sh, psi, 0.5)
    s = np.log(np.asarray(sheet.lam, float))
    J.set_lam(s)
    J.factorise()
    # the bending part is there to check: measured ‖B_q‖ = 1.7e-5 ‖S‖ (its t²/12 scale), and
    # a wrong B_q moves the products by ≈ that, far above the 1e-10 bound below
    assert np.linalg.norm(J._Bq) > 1e-7 * J._S.norm()
    rng = np.random.default_rng(7)
    ds = rng.standard_normal(len(s))
    w = rng.standard_normal((sh.n_nodes, 3))
    dA = J.dabar_ds(s)
    pt = sh.patches
    fields = [dolfinx.fem.Function(sh.Q) for _ in range(3)]
    g_s = ufl.derivative(sh.stretch_form, sh.w, ufl.TestFunction(sh.V))
    g_b = ufl.derivative(sh.bend_form, pt.q, ufl.TestFunction(pt.Vq))
    for k, f in enumerate(fields):
        f.x.array[sh._dg0] = dA[:, k] * ds
    pt.update(sh.w)
    F = assemble_vector(compat.form(sum(ufl.derivative(g_s, a, f)
                                        for a, f in zip(sh.abar_fn, fields))))
    bq = assemble_vector(compat.form(sum(ufl.derivative(g_b, a, f)
                                         for a, f in zip(sh.abar_fn, fields))))
    pt.add_transpose(bq, F)
    direct = -J._solve(F.getArray()).reshape(-1, 3)
    fwd = J.forward(ds)
    assert np.linalg.norm(fwd - direct) < 1e-10 * np.linalg.norm(direct)
    z = dolfinx.fem.Function(sh.V)
    qz = dolfinx.fem.Function(pt.Vq)
    z.vector.array[:] = J._solve(w.ravel())
    z.x.scatter_forward()
    pt.apply(z, qz)
    gz = ufl.derivative(sh.stretch_form, sh.w, z) + ufl.derivative(sh.bend_form, pt.q, qz)
    G = np.zeros(sh.n_cells)
    for k, a in enumerate(sh.abar_fn):
        vec = assemble_vector(compat.form(ufl.derivative(gz, a, ufl.TestFunction(sh.Q))))
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        G += vec.getArray()[sh._dg0] * dA[:, k]
    adj = J.adjoint(w)
    assert np.linalg.norm(adj + G) < 1e-10 * np.linalg.norm(G)
    J.release()


@pytest.mark.parametrize("nu", [0.5, 0.0, -0.5, -1.0])
def test_abar_derivative_in_log_lam_is_the_difference_of_abar(nu):
    """metric.abar_components_dlog_lam against central differences of abar_components in
    s = log λ (ψ fixed): step ε = 1e-5, truncation O(ε²) ≈ 1e-10 and round-off 1e-16/ε ≈
    1e-11 relative, so the bound 1e-8 is far above both and far below an error of the formula
    (a wrong factor or sign is O(1)); and the sensitivity's per-cell ∂ā/∂s is that function."""
    from fem_morph import metric
    from fem_morph.inverse.shape import EquilibriumSensitivity

    rng = np.random.default_rng(7)
    psi = rng.uniform(-math.pi, math.pi, 50)
    s = rng.uniform(-0.7, 0.7, 50)
    eps = 1e-5
    d = np.stack(metric.abar_components_dlog_lam(psi, np.exp(s), nu), -1)
    fd = (np.stack(metric.abar_components(psi, np.exp(s + eps), nu), -1)
          - np.stack(metric.abar_components(psi, np.exp(s - eps), nu), -1)) / (2 * eps)
    assert np.abs(d - fd).max() < 1e-8 * np.abs(fd).max(), np.abs(d - fd).max()
    J = EquilibriumSensitivity.__new__(EquilibriumSensitivity)
    J.psi, J.nu = psi, nu
    assert np.array_equal(J.dabar_ds(s), d)


def test_check_sheet_reports_a_saddle_as_unstable(twister_design):
    """check_sheet's ``stable`` is the Hessian inertia at the state reached: the τ = 0.75
    design (600 cells) activated from flat by the default path reads the activation's own
    saddle check and agrees with a fresh LDLᵀ inertia (minimise.negative_curvature). A
    600-cell azimuthal disk (λ = 0.85) started with a 1e-9 perturbation and no saddle check
    stays on the flat saddle (measured: 142 negative directions, |z| ≤ 5e-10) and is reported
    unstable."""
    from fem_morph import inverse, minimise

    tg, inv = twister_design
    sheet = inverse.shape_sheet(tg, inv, directors.azimuthal(), 0.01)
    act, _, stable = inverse.check_sheet(sheet, 0.5, 0.01)
    assert act.converged and act.negative_curvature == 0
    assert stable == (minimise.negative_curvature(act.shell.problem) == 0) is True
    act.close()
    disk = meshing.disk(1.0, n_triangles=600, comm=MPI.COMM_SELF)
    n = meshing.cell_vertices(disk.mesh).shape[0]
    fs = inverse.FlatSheet(disk.mesh, np.full(n, 0.85), directors.azimuthal(),
                           lambda X: np.column_stack([X, np.zeros(len(X))]))
    flat, _, stable = inverse.check_sheet(fs, 0.5, 0.01, perturbation=1e-9,
                                          check_minimum=False, branches=1)
    assert flat.converged and flat.negative_curvature is None  # (no saddle check ran)
    assert np.abs(flat.positions[:, 2]).max() < 1e-6  # still flat
    assert minimise.negative_curvature(flat.shell.problem) > 0 and stable is False
    flat.close()


def test_refinement_refuses_a_start_that_is_not_an_equilibrium(twister_design):
    """refine_lam follows the branch of the state it is given, so that state must be an
    equilibrium of its own λ: the τ = 0.75 design's activation (600 cells), moved off its
    equilibrium (z + 1e-3 sin(3x)) and re-solved with one Newton step allowed, is refined no
    further: one history entry, not accepted, with the reason, λ as given, no solve."""
    from fem_morph import inverse, minimise

    tg, inv = twister_design
    sheet = inverse.shape_sheet(tg, inv, directors.azimuthal(), 0.01)
    act, _, _ = inverse.check_sheet(sheet, 0.5, 0.01)
    sh = act.shell
    P = sh.positions()
    P[:, 2] += 1e-3 * np.sin(3 * P[:, 0])
    sh.set_positions(P)
    s0 = np.log(np.asarray(sheet.lam, float))
    ref = inverse.refine_lam(act, sheet, 0.5, s0, 3,
                             options=minimise.MinimiseOptions(max_it=1, gtol=1e-10, rtol=1e-8))
    h = ref["history"]
    assert len(h) == 1 and not h[0]["accepted"] and "does not re-converge" in h[0]["reason"], h
    assert np.array_equal(ref["s"], s0) and ref["solves"] == 0
    act.close()


def test_the_refinement_ends_at_its_goal(twister_design):
    """refine_lam(goal=g) stops at the first accepted step whose equilibrium is within g of the
    target (RMS, absolute), and a start already within g takes no step. The τ = 0.75 b̄ design
    (600 cells, t = 0.01), activated from flat: its equilibrium starts 2.2 % of the size from the
    target and reaches 0.36 % at the refinement's fourth step (measured); with g = 0.5 % of the
    size every accepted step before the last is above g, the last within it, and the same
    refinement without a goal, from the same state, goes on past it; with g = 100 % of the size
    it takes no step (λ as given, no solve). Fails if the goal is ignored or tested before the
    step is accepted."""
    from fem_morph import inverse

    tg, inv = twister_design
    sheet = inverse.shape_sheet(tg, inv, directors.azimuthal(), 0.01)
    assert sheet.bbar is not None
    act, dist, _ = inverse.check_sheet(sheet, 0.5, 0.01)
    s0 = np.log(np.asarray(sheet.lam, float))
    state = act.shell.problem.state_vector()
    g = 5e-3 * dist["size"]
    ref = inverse.refine_lam(act, sheet, 0.5, s0, 20, goal=g)
    acc = [h for h in ref["history"][1:] if h["accepted"]]
    assert acc and acc[-1].get("goal") and acc[-1]["rms"] <= g, ref["history"]
    assert all(h["rms"] > g for h in acc[:-1]), ref["history"]
    assert ref["rms"] == acc[-1]["rms"] and not np.array_equal(ref["s"], s0)
    steps = len(ref["history"])
    act.shell.problem.set_state(state)  # the unrefined equilibrium again (refine_lam sets λ)
    full = inverse.refine_lam(act, sheet, 0.5, s0, steps + 1)
    assert len(full["history"]) > steps, (full["history"], ref["history"])
    act.shell.problem.set_state(state)
    none = inverse.refine_lam(act, sheet, 0.5, s0, 20, goal=dist["size"])
    assert len(none["history"]) == 1 and none["history"][0].get("goal"), none["history"]
    assert np.array_equal(none["s"], s0) and none["solves"] == 0
    state.destroy()
    act.close()


def test_the_refinement_does_not_see_where_the_sheet_is_pinned(twister_design):
    """The distance is measured after a rigid alignment, so the Gauss–Newton model must not see
    the rigid placement of the state (the pins fix it): the sensitivity with the rigid motions
    projected out of its range (``_RigidFree``, what refine_lam uses) is the same for the
    τ = 0.75 b̄ design's equilibrium next to the target (600 cells) and for that state turned
    by 0.3 rad about (1, 2, 3) and moved — P J δs turned with it, Jᵀ P w of the turned w equal —
    to 1e-6 relative (measured 2e-11 and 4e-11: the gradient left at the two states),
    while the bare J δs differs by more than 1 % (measured 10 %: the rigid motion each
    placement's pins impose). Both states are polished by exact Newton steps to |g| ≤ 1e-11
    first: Newton from the target stops where Π no longer resolves its decrease, which on this
    soft state has left |g| between 3e-11 and 1e-8 depending on the round-off of its ~50 steps,
    and the invariance holds at an equilibrium, to the gradient left there."""
    from scipy.spatial.transform import Rotation

    from fem_morph import inverse, minimise, shell
    from fem_morph.inverse import shape
    from fem_morph.shell.energy import cell_psi

    tg, inv = twister_design
    sheet = inverse.shape_sheet(tg, inv, directors.azimuthal(), 0.01)
    sh = shell.Shell(sheet.mesh, 0.01, programmed_curvature=True)
    begin = shape._equilibrium_at_target(sheet, 0.5, 0.01, sh)
    assert begin.converged, begin.reason

    def polish():  # exact Newton steps, no line search: |g| falls quadratically near a minimum
        pr = sh.problem
        x, g, d = pr.state_vector(), pr.b.duplicate(), pr.b.duplicate()
        for _ in range(4):
            pr.gradient(g)
            if g.norm() <= 1e-11:
                break
            pr.hessian(pr.A)
            assert pr.factorise(pr.A) == 0 and pr.solve_factorised(g, d)
            x.axpy(-1.0, d)
            pr.set_state(x)
        pr.gradient(g)
        assert g.norm() <= 1e-11, g.norm()
        for v in (x, g, d):
            v.destroy()

    polish()
    y0 = sh.positions()
    s0 = np.log(np.asarray(sheet.lam, float))
    R = Rotation.from_rotvec(0.3 * np.array([1.0, 2.0, 3.0]) / math.sqrt(14)).as_matrix()
    rng = np.random.default_rng(0)
    ds, w = rng.standard_normal(sh.n_cells), rng.standard_normal(y0.shape)
    out = []
    for turned in (False, True):
        if turned:
            sh.set_positions(y0 @ R.T + np.array([0.3, -0.2, 0.5]))
            assert minimise.minimise(sh.problem, shape.AT_TARGET_NEWTON).converged
            polish()
        J = shape.EquilibriumSensitivity(sh, cell_psi(sheet.director, sh), 0.5)
        J.set_lam(s0)
        J.factorise()
        Jp = shape._RigidFree(J, sh.positions(), lambda a, b: float(np.dot(np.ravel(a),
                                                                           np.ravel(b))))
        out.append((Jp.forward(ds), J.forward(ds), Jp.adjoint(w @ R.T if turned else w)))
        J.release()
    (v1, raw1, a1), (v2, raw2, a2) = out
    rel = lambda a, b: np.linalg.norm(a - b) / np.linalg.norm(b)  # noqa: E731
    assert rel(v2, v1 @ R.T) < 1e-6 and rel(a2, a1) < 1e-6, (rel(v2, v1 @ R.T), rel(a2, a1))
    assert rel(raw2, raw1 @ R.T) > 1e-2
    begin.close()


def test_bbar_refinement_starts_at_the_target_and_is_judged_from_flat(twister_design,
                                                                     bbar_design):
    """With b̄ the refinement starts at the design's equilibrium next to the target (Newton from
    the target), and what is reported is still the refined design activated from flat: the
    result's sheet, activated from flat again, lands at the reported distance (to 1e-6: the
    same path, the same Newton tolerances), within SOLVED_RMS. The 600-cell τ = 0.75 design:
    its equilibrium next to the target is 1.99 % of the size from it, its activation from flat
    2.20 % (measured: two states; the refinement from the first lands from flat at 0.099 %)."""
    from fem_morph import inverse

    tg, inv = twister_design
    ref = bbar_design.stats["refine"]
    assert ref["start"] == "target" and ref["kept"] and ref["unrefined"] is None, ref
    assert bbar_design.distance["rms_rel"] == ref["rms_rel_refined"] < inverse.SOLVED_RMS
    fs = inverse.shape_sheet(tg, bbar_design)
    _, d, stable = inverse.check_sheet(fs, 0.5, 0.01)
    assert stable and d["rms_rel"] == pytest.approx(bbar_design.distance["rms_rel"], rel=1e-6)
    assert ref["rms_rel_refined"] < ref["rms_rel_start"] / 5, ref


def test_bbar_refinement_falls_back_to_flat_and_to_the_unrefined_design(twister_design,
                                                                        monkeypatch):
    """The two fall-backs of the refinement's start at the target: (a) Newton from the target
    does not converge (one step allowed) → the unrefined design is activated from flat and the
    refinement starts there (``start`` "flat", its distance the unrefined one); (b) the refined
    design activated from flat misses the goal (SOLVED_RMS made 1e-9 here) → the unrefined
    design is activated from flat on a Shell of its own and the closer of the two is kept,
    each result's activation still holding a usable Shell."""
    from fem_morph import inverse, minimise
    from fem_morph.inverse import shape

    tg, inv = twister_design
    monkeypatch.setattr(shape, "AT_TARGET_NEWTON", minimise.MinimiseOptions(max_it=1))
    a = inverse.solve_shape(tg, directors.azimuthal(), 0.5, 0.01, start=inv, refine=2)
    ra = a.stats["refine"]
    assert ra["start"] == "flat" and ra["rms_rel_start"] == ra["rms_rel_unrefined"], ra
    assert ra["unrefined"] is not None and a.activation.converged
    monkeypatch.undo()
    monkeypatch.setattr(shape, "SOLVED_RMS", 1e-9)
    b = inverse.solve_shape(tg, directors.azimuthal(), 0.5, 0.01, start=inv, refine=2)
    rb = b.stats["refine"]
    assert rb["start"] == "target" and rb["unrefined"] is not None, rb
    assert rb["kept"] == (rb["rms_rel_refined"] < rb["rms_rel_unrefined"]), rb
    assert b.distance["rms_rel"] == min(rb["rms_rel_refined"], rb["rms_rel_unrefined"])
    P = b.activation.shell.positions()  # the kept activation's Shell is alive and in its state
    assert np.allclose(P, b.activation.positions)
    assert not b.solved
    a.activation.close()
    b.activation.close()


@pytest.mark.slow
def test_refined_lam_brings_the_activation_from_flat_to_the_target(twister_design,
                                                                   bbar_design):
    """The τ = 0.75 twister (600 cells, t = 0.01), activated from flat by the default path. λ
    alone (lever="lam"): the bilevel refinement brings the equilibrium it follows at least 5×
    closer to the target than the unrefined activation (measured 0.345 % against 4.70 % of the
    size, 14×), and the refined design, activated from flat, is kept only because it lands
    closer (measured 0.412 %: from flat the sheet lands on a neighbouring state, not the one
    followed — docs/shape.md §4a; with earlier codes at 2.86 % and 0.59 %: the path from flat
    is this sensitive here), on the target's side (the start bowed to it), a stable state.
    With b̄ (lever="bbar"): within SOLVED_RMS (0.2 %) of the target (measured 1.99 % at the
    refinement's start next to the target → 0.099 % from flat)."""
    from fem_morph import inverse

    tg, inv = twister_design
    lam = inverse.solve_shape(tg, directors.azimuthal(), 0.5, 0.01, lever="lam", start=inv)
    ref = lam.stats["refine"]
    assert ref["kept"] and lam.bbar_cells is None
    assert lam.distance["rms_rel"] == ref["rms_rel_refined"] < ref["rms_rel_unrefined"]
    assert ref["rms_equilibrium"] / lam.distance["size"] < ref["rms_rel_unrefined"] / 5, ref
    assert lam.distance["branch"] == "target" and lam.stable
    # the refined λ is what flat_sheet hands to the forward solve: the same distance again
    fs = inverse.shape_sheet(tg, lam)
    assert fs.bbar is None
    _, d, _ = inverse.check_sheet(fs, 0.5, 0.01, perturbation=0.01 * lam.stats["start_side"])
    assert abs(d["rms_rel"] - lam.distance["rms_rel"]) < 1e-6 * lam.distance["rms_rel"], d
    bb = bbar_design
    assert bb.stats["refine"]["kept"] and bb.distance["branch"] == "target" and bb.stable
    assert bb.distance["rms_rel"] < inverse.SOLVED_RMS, bb.distance


@pytest.mark.slow
def test_spherical_cap_with_abar_and_bbar_lands_on_morphoshells_equilibrium(tmp_path):
    """ā = λ²I, λ = 1.25/(1 + r²/4) (ν = −1) and b̄ = ā/1.25 of the sphere of radius 1.25
    (MorphoShell's sign: bbar_info = +ā/1.25, b = −n·φ,ᵢⱼ there) on MorphoShell's own 2 948-cell
    disk; tests/data/morphoshell_sphere_bbar_h0.05.npz holds MorphoShell's equilibrium (t = 0.01
    in its convention, damping 1/1, force/speed ratios 1e-6/1e-5). Measured: node RMS 2.14e-4 R
    after rigid alignment (no reflection; 0.297 with b̄'s sign not converted: the mirror
    image), fitted radii 1.25448 here, 1.25451 there. Bound 3e-4 R (1.4× the measured; the cone
    parity of the same codes on this mesh is 1.2e-4)."""
    data = np.load(Path(__file__).parent / "data" / "morphoshell_sphere_bbar_h0.05.npz")
    write_case(tmp_path / "input.vtk", data["points"], data["triangles"], data["abar"],
               data["bbar_info"], float(data["t_morphoshell"]))
    case = morphoshell.read_input(tmp_path / "input.vtk")
    res = case.activate(-1.0)
    assert res.converged, res.reason
    out = morphoshell.MorphoShellOutput(data["positions"], data["triangles"])
    d = morphoshell.compare(res.input_positions, out)
    assert d["rms"] < 3e-4, d


@pytest.mark.mpi
@pytest.mark.slow
def test_shape_design_on_two_ranks_is_the_serial_one():
    """The b̄ design of the τ = 0.75 twister (600 cells) on COMM_WORLD and COMM_SELF: the same
    design (the λ-inverse's energy to 1e-8 relative, its λ range and the largest |b̄| to 1e-6:
    the Newton tolerances), and each activation from flat converged, stable, on the target's
    side. The distances are not compared: the activation from flat of these designs has
    several nearby equilibria and round-off picks one (measured on the 800-cell τ = 0.75
    unrefined design: 1.06 % and 1.14 % of the size, swapping between 1 and 2 ranks with the
    path tolerance; the refined 600-cell design 1.32e-3 serial, 1.09e-3 and 1.24e-3 in two
    2-rank runs, once 6.7e-3) — docs/shape.md §4a."""
    from fem_morph import inverse, targets

    out = {}
    for name, c in (("world", MPI.COMM_WORLD), ("self", MPI.COMM_SELF)):
        tg = targets.twister(0.75, n_triangles=600, comm=c)
        r = inverse.solve_shape(tg, directors.azimuthal(), 0.5, 0.01)
        assert r.activation.converged and r.stable and r.distance["branch"] == "target"
        st = r.inverse.stats
        out[name] = (r.inverse.energy, st["lam_min"], st["lam_max"], r.stats["bbar_max"])
    # Π to 1e-8, λ and b̄ (through the flat positions) to 1e-6, the λ-inverse's per-cell
    # agreement (measured: Π 1e-15, λ range 6e-8, |b̄| max 1.2e-10)
    for a, b, tol in zip(out["world"], out["self"], (1e-8, 1e-6, 1e-6, 1e-6)):
        assert math.isclose(a, b, rel_tol=tol), out


@pytest.mark.slow
def test_six_lobe_bbar_design_lands_on_the_target_by_the_default_path():
    """The six-lobe twister of Fig S2 (τ = 1, 6k cells, t = 0.01, Γ = 0.005), b̄ with λ refined,
    activated from flat by the default path must land on the target, as the whole path does.
    The default's mesh sequencing (the λ path on a 1 024-cell coarse level, Newton on the 6 071
    cells) ends there at a saddle with the shell's pins 0.33 apart (10 negative directions; with
    0.15–0.3, and 2h, it reaches the target itself), and the whole path then decides
    (docs/shell.md "Where the sheet is pinned"; leaving that saddle reached a minimum 0.56 % of
    the size from the target).
    The design is a fixture (tests/data/six_lobe_bbar_design.npz: the flat sheet's nodes P and
    triangles T, the target's positions Yg at the nodes, λ and b̄ per cell), made by
    ``inverse.solve_shape(targets.twister(1.0, n_triangles=6000, lobes=6),
    directors.azimuthal(), 0.5, 0.01, lever="bbar")`` (docs/shape.md §8); the design itself is
    benchmarked there (bench_shape_six). Measured: 0.0444 % of the size (RMS), the whole path's
    state (node RMS 1.7e-10). With λ and b̄ sampled at the nearest coarse centroid instead of
    restricted by means, the Newton on 6 071 cells does not converge from the coarse state in
    its 100 steps on this design and the whole path runs instead (measured; the levels are then
    empty), and on the design made with samples the default path landed on a neighbouring
    stable state 1.10 % away. Bound: SOLVED_RMS (0.2 %), the design's goal."""
    from scipy.spatial import cKDTree

    from fem_morph import analysis, compat, inverse, userdata

    z = np.load(Path(__file__).parent / "data" / "six_lobe_bbar_design.npz")
    comm = MPI.COMM_WORLD
    mesh = userdata.mesh_from_arrays(z["P"], z["T"], comm)
    cells = np.asarray(mesh.topology.original_cell_index[: compat.owned_cells(mesh)])
    act = shell.activate(mesh, directors.azimuthal(), 0.5, z["lam"][cells], 0.01,
                         bbar=z["bbar"][cells])
    assert act.converged, act.reason
    target = z["Yg"][cKDTree(z["P"]).query(np.asarray(act.reference)[:, :2])[1]]
    d = analysis.distance(act.positions, target, comm, allow_reflection=False)
    size = float(np.ptp(z["Yg"], axis=0).max())
    assert d["rms"] / size < inverse.SOLVED_RMS, d["rms"] / size
    assert act.negative_curvature == 0
