"""Conformal flattening of a target surface: the linear start of the λ-inverse problem.

For ν = −1 the programmed metric is ā = λ² I (eq. nematic metric with ν = −1), so Problem III
asks for flat coordinates u = (x, y) in which the target's metric is conformal,
g = λ² (dx² + dy²): a conformal flattening, with λ² its areal factor. Its least-squares form
(least-squares conformal maps, Lévy et al. 2002) is a quadratic energy of u on the target mesh,

    E_C(u) = ∫_T ( ½ |∇u|² − o det(∂u/∂ξ) / |J| ) dA = ∫_T ½ (σ₁ − σ₂)² dA  ≥ 0,

where ∇u is the 2×3 tangential gradient, σ₁ ≥ σ₂ its singular values, ∂u/∂ξ = ∇u J the gradient
in the reference cell, |J| = √det(JᵀJ) the cell's area factor, and o = ±1 the orientation the
flat triangles take relative to the cells' vertex order. E_C = 0 exactly when u is conformal and
orientation-preserving; it is invariant under rigid motions of the plane and scales as c² under
u → c u, so its minimiser is fixed up to a similarity by two held nodes (translation, rotation
and scale); the rest is one sparse symmetric positive definite solve (one exact Newton step on
the quadratic energy, :func:`fem_morph.minimise.solve_quadratic`).

From u, the λ per cell follows from areas: where W_s = 0, √det ā = λ^(1−ν) maps flat area onto
target area, so λ = (A_target / A_flat)^(1/(1−ν)) (for ν = −1 the conformal factor). A uniform
scale of the flat sheet leaves E_C's minimiser a minimiser and, for ν = −1, leaves W_s unchanged
(u → c u, λ → λ/c); :func:`scale_for_tie_breaker` picks the c that minimises the tie-breaker
∫ W_r(λ/λ_rest) dA (eq. regularization_energy_density) over it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat, meshing
from ..errors import InputError
from ..minimise import EnergyProblem, QuadraticEnergy, solve_quadratic


class ConformalInputError(InputError):
    """A surface or state the conformal flattening cannot handle (a mesh not in 3D, degenerate
    or folded triangles, a failed solve, ν ≥ 1 for λ from areas)."""


@dataclass
class ConformalFlattening:
    """u per local geometry node (``xy``, (n_nodes, 2)), E_C at the minimiser (``energy``,
    ≥ 0; 0 for an exactly conformal flattening), the two held nodes' 3D positions (``pins``),
    the wall time and the minimiser's summary."""
    xy: np.ndarray
    energy: float
    pins: np.ndarray
    time: float
    minimiser: dict


def flatten(mesh, start_xy, orientation: float = 1.0, host=None) -> ConformalFlattening:
    """The least-squares conformal flattening of the surface ``mesh`` (triangles in 3D).

    ``start_xy`` (n_nodes, 2): a flattening per local geometry node (e.g. the target's reference
    positions) that fixes the similarity: the two nodes farthest apart along its x axis keep
    their positions. ``orientation`` (±1): the sign of the flat triangles' areas relative to
    the cells' vertex order (the sign ``start_xy`` has). Collective; the same answer on any
    number of ranks (the held nodes are chosen by position).

    ``host``: solve in another problem's unknowns instead of a space of its own — a
    :class:`ConformalHost` (the λ-inverse's mixed (u, s) unknown and its condensed LDLᵀ
    solver, :meth:`.lam.InverseProblem.reset_conformal`). E_C(u) + ½ ∫ s² dA has the host
    Hessian's sparsity and a positive diagonal s-block, so its condensed matrix is the host's
    Schur complement S with other values: the factorisation reuses S's symbolic analysis, and
    the host's first Newton step reuses this one's. The flattening is the same (its u-block is
    E_C's Hessian; the s-block is decoupled); the host's state keeps its s."""
    t0 = time.perf_counter()
    if mesh.geometry.dim != 3 or mesh.topology.dim != 2:
        raise ConformalInputError("conformal flattening needs a triangle mesh in 3D")
    if orientation not in (1.0, -1.0, 1, -1):
        raise ConformalInputError(f"orientation must be +1 or -1; got {orientation!r}")
    comm = mesh.comm
    start_xy = np.asarray(start_xy, float)
    n_owned = mesh.geometry.index_map().size_local
    X3 = mesh.geometry.x
    xs = start_xy[:n_owned, 0]
    P0 = meshing.pick_node(comm, xs, X3)
    P1 = meshing.pick_node(comm, -xs, X3)
    if np.linalg.norm(P0 - P1) <= 0:
        raise ConformalInputError("the start flattening has no extent along x")

    o = dolfinx.fem.Constant(mesh, PETSc.ScalarType(float(orientation)))
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 0})  # P1 on affine cells: constant
    tol = 1e-10 * max(1.0, float(np.abs(X3).max(initial=1.0)))

    def at_held(x):
        return ((np.linalg.norm(x.T - P0, axis=1) < tol)
                | (np.linalg.norm(x.T - P1, axis=1) < tol))

    if host is None:
        V = compat.function_space(mesh, "CG", 1, dim=2)
        u = dolfinx.fem.Function(V, name="u_conformal")
        ux, uy = compat.node_dofs(V.sub(0)), compat.node_dofs(V.sub(1))
        a = u.x.array
        a[ux], a[uy] = start_xy[:, 0], start_xy[:, 1]
        u.x.scatter_forward()
        E = _energy(mesh, u, o, dx)
        held = dolfinx.fem.locate_dofs_geometrical(V, at_held)
        if comm.allreduce(int(np.sum(held < V.dofmap.index_map.size_local))) != 2:
            raise ConformalInputError("the two held nodes of the conformal flattening did not "
                                      "match two nodes of the mesh")
        g = dolfinx.fem.Function(V)
        g.x.array[:] = u.x.array
        problem = EnergyProblem(E, u, bcs=[dolfinx.fem.dirichletbc(g, held)])
        try:
            res = solve_quadratic(problem)
        finally:
            problem.release()
        xy = np.column_stack([u.x.array[ux], u.x.array[uy]])
    else:
        res, xy = host.solve(start_xy, o, dx, at_held)
    if not res.converged:
        raise ConformalInputError(f"the conformal flattening's linear solve failed: {res.reason}")
    cells = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
    n_fold = comm.allreduce(int(np.sum(orientation * meshing.signed_areas(xy[cells]) <= 0)))
    if n_fold:
        raise ConformalInputError(f"the conformal flattening folds {n_fold} triangles")
    pins = np.array([P0, P1])
    return ConformalFlattening(xy, float(res.energy), pins, time.perf_counter() - t0,
                               res.summary())


def _energy(mesh, u, o, dx):
    """E_C(u) = ∫ ½|∇u|² − o det(∇u J)/|J| dA (module docstring), a UFL form."""
    J = ufl.Jacobian(mesh)
    area_factor = ufl.sqrt(ufl.det(J.T * J))
    grad_u = ufl.grad(u)
    return (0.5 * ufl.inner(grad_u, grad_u) - o * ufl.det(grad_u * J) / area_factor) * dx


class ConformalHost:
    """Another problem's unknowns in which :func:`flatten` solves (see there): the mixed
    Function ``w`` with u its first (CG1, 2 components) and s its second (DG0) sub-function,
    u's dofs per geometry node (``node_ux``, ``node_uy``), and the host's
    :class:`EnergyProblem` ``problem`` on ``w`` that condenses s: its matrix ``A`` and its
    LDLᵀ solver are used (the factor is kept for the host's next factorisation). The host's
    state is left with u at the flattening and s changed: the host sets its state after."""

    def __init__(self, w, node_ux, node_uy, problem: EnergyProblem):
        self.w, self.node_ux, self.node_uy, self.problem = w, node_ux, node_uy, problem
        self._forms = None

    def solve(self, start_xy, o, dx, at_held):
        """(the minimisation's result, u per geometry node) of E_C with the held nodes."""
        w, problem = self.w, self.problem
        W = w.function_space
        mesh = W.mesh
        if self._forms is None:
            u, s = ufl.split(w)
            E_C = _energy(mesh, u, o, dx)
            R = ufl.derivative(E_C + 0.5 * s * s * dx, w, ufl.TestFunction(W))
            self._forms = (compat.form(E_C), compat.form(R),
                           compat.form(ufl.derivative(R, w, ufl.TrialFunction(W))), o)
        E_C, R, H, o_form = self._forms
        o_form.value = o.value
        a = w.x.array
        a[self.node_ux], a[self.node_uy] = start_xy[:, 0], start_xy[:, 1]
        w.x.scatter_forward()
        bcs, n_held = [], 0
        n_owned = W.dofmap.index_map.size_local * W.dofmap.index_map_bs
        for c in (0, 1):
            sub = W.sub(0).sub(c)
            Vc, _ = sub.collapse()
            dofs = dolfinx.fem.locate_dofs_geometrical((sub, Vc), at_held)
            n_held += mesh.comm.allreduce(int(np.sum(dofs[0] < n_owned)))
            g = dolfinx.fem.Function(Vc)
            g.x.array[dofs[1]] = a[dofs[0]]
            bcs.append(dolfinx.fem.dirichletbc(g, dofs, sub))
        if n_held != 4:
            raise ConformalInputError("the two held nodes of the conformal flattening did not "
                                      "match two nodes of the mesh")
        res = solve_quadratic(problem, energy=QuadraticEnergy(E_C, R, H, bcs))
        return res, np.column_stack([w.x.array[self.node_ux], w.x.array[self.node_uy]])


def area_lambda(mesh, xy, nu: float) -> np.ndarray:
    """λ per local cell from areas: λ = (A_target / A_flat)^(1/(1−ν)) (√det ā = λ^(1−ν),
    eq. nematic metric). ``xy``: flat positions per local geometry node."""
    if not nu < 1:
        raise ConformalInputError(f"λ from areas needs ν < 1 (λ^(1−ν) sets the area); got {nu}")
    cells = compat.cell_geometry_nodes(mesh)
    A_t = meshing.triangle_areas(mesh.geometry.x, cells)
    A_f = meshing.triangle_areas(xy, cells)
    if mesh.comm.allreduce(int(np.sum((A_f <= 0) | (A_t <= 0)))):
        raise ConformalInputError("degenerate triangles in the conformal flattening")
    return (A_t / A_f) ** (1.0 / (1.0 - nu))


def scale_for_tie_breaker(mesh, lam, nu: float, lam_rest: float = 1.0) -> float:
    """The uniform scale c of the flat sheet (u → c u, λ → λ c^(−2/(1−ν)), which keeps every
    cell's area identity) that minimises ∫_T W_r(λ/λ_rest, Γ) dA = Γ ∫ (r² + r⁻² − 2) dA,
    r = λ/λ_rest: with k = c^(−2/(1−ν)), k⁴ = ∫ r⁻² dA / ∫ r² dA. Collective (sums over owned
    cells); ``lam`` per local cell."""
    n_own = compat.owned_cells(mesh)
    cells = compat.cell_geometry_nodes(mesh)[:n_own]
    A_t = meshing.triangle_areas(mesh.geometry.x, cells)
    r = np.asarray(lam, float)[:n_own] / lam_rest
    s2 = mesh.comm.allreduce(float(np.sum(A_t * r**2)), op=MPI.SUM)
    sm2 = mesh.comm.allreduce(float(np.sum(A_t / r**2)), op=MPI.SUM)
    k = (sm2 / s2) ** 0.25
    return float(k ** (-(1.0 - nu) / 2.0))


def distortion(mesh, xy) -> np.ndarray:
    """σ₁/σ₂ − 1 per local cell of the piecewise-linear map from the surface ``mesh`` to the flat
    positions ``xy`` (per local geometry node): 0 where it is conformal. σ₁² ≥ σ₂² are the
    eigenvalues of G⁻¹ F, with G and F the Gram matrices of two edges of the surface triangle
    and of its flat image."""
    cells = compat.cell_geometry_nodes(mesh)
    P, Q = mesh.geometry.x[cells], np.asarray(xy, float)[cells]
    e = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], axis=1)
    f = np.stack([Q[:, 1] - Q[:, 0], Q[:, 2] - Q[:, 0]], axis=1)
    G = np.einsum("nik,njk->nij", e, e)
    F = np.einsum("nik,njk->nij", f, f)
    M = np.linalg.solve(G, F)
    tr = M[:, 0, 0] + M[:, 1, 1]
    det = np.linalg.det(M)
    disc = np.sqrt(np.maximum(tr**2 / 4 - det, 0.0))
    return np.sqrt((tr / 2 + disc) / (tr / 2 - disc)) - 1
