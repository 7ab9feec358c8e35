"""The condensed Newton system (fem_morph.minimise.condensation): the λ-inverse's steps and inertia
solved on the positions alone must be the steps and inertia of the whole Hessian.

Checked against an independent solve of the whole system (MUMPS LU of H, its LDLᵀ inertia, and
numpy's dense eigenvalues), at states of the cone inverse with many negative Hessian directions
(the indefinite early Newton steps), and on a toy energy whose DG0 block is not positive
(condensation must then stand aside) or not diagonal (refused).
"""
import dolfinx
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fem_morph import compat, directors, inverse, targets
from fem_morph.minimise import CondensationError, EnergyProblem, minimise


def _full_ldlt(A):
    """An independent LDLᵀ of the whole of A (its own MUMPS instance): (negatives, KSP)."""
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType("cholesky")
    pc.setFactorSolverType("mumps")
    A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    ksp.setOperators(A)
    pc.setFactorSetUpSolverType()
    pc.getFactorMatrix().setMumpsIcntl(13, 1)
    ksp.setUp()
    return int(pc.getFactorMatrix().getMumpsInfog(12)), ksp


def _perturbed_cone(lam, seed=1):
    """The 800-cell cone inverse (ν = −½) at λ = ``lam`` with the flat positions moved by a
    smooth field of 2 % of the size (the same on any partition): an indefinite Hessian."""
    t = targets.cone(0.85, -0.5, n_triangles=800, embed_center=False)
    p = inverse.InverseProblem(t, directors.azimuthal(), -0.5, Gamma=5e-3)
    X = t.X
    k = seed
    dX = np.column_stack([np.sin(7 * X[:, 0] + 3 * k * X[:, 1]), np.cos(5 * X[:, 0] - 4 * X[:, 1])])
    p.reset(flat_xy=X + 0.02 * dX, lam=lam)
    return p


@pytest.mark.mpi
@pytest.mark.parametrize("lam", [1.0, 0.8])
def test_condensed_step_and_inertia_are_those_of_the_whole_hessian(lam):
    p = _perturbed_cone(lam)
    P = p.problem
    assert P.condensation is not None
    P.hessian(P.A)
    n_full, ksp = _full_ldlt(P.A)
    n_cond = P.factorise(P.A)
    assert P._direct_of == "condensed"
    assert n_full > 0                 # a state where the inertia matters
    assert n_cond == n_full
    g = P.b.duplicate()
    P.gradient(g)
    d_full, d_cond, r = g.duplicate(), g.duplicate(), g.duplicate()
    ksp.solve(g, d_full)
    assert P.solve_factorised(g, d_cond)
    # backward error: both are MUMPS solves (LDLᵀ of H, of S) of a system with condition
    # number ~1e6 here, so residuals of 1e-13 are expected; 1e-10 leaves room for the
    # condensation's three extra products
    P.A.mult(d_cond, r)
    r.axpy(-1.0, g)
    assert r.norm() <= 1e-10 * g.norm()
    # forward error ≤ cond × backward error (≈ 1e-8 measured): the same step
    assert (d_full - d_cond).norm() <= 1e-6 * d_full.norm()
    ksp.destroy()
    P.release()


def test_condensed_inertia_matches_the_dense_eigenvalues():
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("dense eigenvalues of the whole matrix: serial")
    p = _perturbed_cone(0.9, seed=3)
    P = p.problem
    P.hessian(P.A)
    H = P.A.convert("dense", PETSc.Mat()).getDenseArray().copy()
    n_dense = int(np.sum(np.linalg.eigvalsh(H) < 0))
    assert n_dense > 0
    assert P.factorise(P.A) == n_dense
    P.release()


def test_condensed_solve_reaches_the_minimum_of_the_uncondensed_one():
    # the same Newton run with the direct solve of the whole Hessian (no condensation, a
    # private LU) and with the condensed one: same minimum, same number of steps
    t = targets.cone(0.85, 0.5, n_triangles=800, embed_center=False)
    runs = []
    for condense in (False, True):
        p = inverse.InverseProblem(t, directors.azimuthal(), 0.5, Gamma=5e-3)
        if not condense:
            p.problem.condensation = None
        p.reset(lam=0.9)
        r = minimise(p.problem, method="lm")
        runs.append((r.energy, r.iterations, r.converged))
    (e0, i0, c0), (e1, i1, c1) = runs
    assert c0 and c1
    assert abs(e0 - e1) <= 1e-12 * abs(e0)   # steps agree to ~1e-8 (above); minima to round-off
    assert i0 == i1


def _toy(coefficient, condense_field=1):
    """Π(u, s) = ∫ ½|∇u|² + ½u² + ½ c s² + ¼ u s dx, u ∈ CG1, s ∈ DG0 on the unit square,
    c = ``coefficient`` (a callable of the cell midpoint x, per cell)."""
    mesh = dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    cell = mesh.ufl_cell()
    W = compat.mixed_space(mesh, [compat.element("CG", cell, 1), compat.element("DG", cell, 0)])
    w = dolfinx.fem.Function(W)
    Q = compat.function_space(mesh, "DG", 0)
    c = dolfinx.fem.Function(Q)
    c.interpolate(lambda x: coefficient(x))
    u, s = ufl.split(w)
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 2})
    E = (0.5 * ufl.inner(ufl.grad(u), ufl.grad(u)) + 0.5 * u**2 + 0.5 * c * s**2
         + 0.25 * u * s) * dx
    dofs = compat.cell_dofs(W.sub(condense_field))
    return EnergyProblem(E, w, condense=dofs.ravel())


def test_a_diagonal_block_that_is_not_positive_is_not_condensed():
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("dense eigenvalues of the whole matrix: serial")
    # c < 0 on the left half: D has negative entries, S would not carry H's inertia
    P = _toy(lambda x: np.where(x[0] < 0.5, -1.0, 1.0))
    P.hessian(P.A)
    H = P.A.convert("dense", PETSc.Mat()).getDenseArray().copy()
    n_dense = int(np.sum(np.linalg.eigvalsh(H) < 0))
    assert n_dense > 0
    assert P.factorise(P.A) == n_dense
    assert P._direct_of == "full"
    # positive everywhere: condensed, and the same count as the dense eigenvalues (0 here)
    P2 = _toy(lambda x: 1.0 + 0 * x[0])
    P2.hessian(P2.A)
    H2 = P2.A.convert("dense", PETSc.Mat()).getDenseArray().copy()
    assert P2.factorise(P2.A) == int(np.sum(np.linalg.eigvalsh(H2) < 0))
    assert P2._direct_of == "condensed"


def test_dofs_that_couple_to_each_other_are_refused():
    P = _toy(lambda x: 1.0 + 0 * x[0], condense_field=0)  # the CG1 field: not diagonal
    P.hessian(P.A)
    with pytest.raises(CondensationError, match="not diagonal"):
        P.factorise(P.A)


def test_a_failing_krylov_solve_falls_back_to_the_condensed_factorisation():
    # CG with one iteration cannot reach rtol 1e-12: after krylov_failures failed solves lm
    # factorises, and for the λ-inverse that is its own condensed LDLᵀ (no private LU of H)
    t = targets.cone(0.85, 0.5, n_triangles=800, embed_center=False)
    p = inverse.InverseProblem(t, directors.azimuthal(), 0.5, Gamma=5e-3)
    p.reset(lam=0.9)
    ref = minimise(p.problem, method="lm")
    p.problem.release()
    p.reset(lam=0.9)
    res = minimise(p.problem, method="lm",
                   petsc_options={"ksp_type": "cg", "pc_type": "jacobi", "ksp_max_it": 1,
                                  "ksp_rtol": 1e-12})
    assert res.converged and res.linear_fallbacks == 1, res.reason
    assert res.linear_solver == "cg+jacobi then direct"
    assert p.problem._direct_of == "condensed"
    assert abs(res.energy - ref.energy) <= 1e-12 * abs(ref.energy)
    p.problem.release()
