r"""Forward activation: a discrete Kirchhoff shell that dials λ from 1 to its target.

Two bending models (``Shell(bending=...)``, module default BENDING):

``"koiter"``  Koiter's shell, consistent on any triangulation:

    Π/(μ t) = ∫ {½ W_K(a, ā) + (t²/12) [tr(κ)² + tr(κ²)]} √det ā dA,   κ = ā⁻¹ b,

    W_K = ½ [tr(ε)² + tr(ε²)],  ε = ā⁻¹a − I   (``stretch="koiter"``, the default with it),

    i.e. the standard (t/8) Q(ā⁻¹(a − ā)) + (t³/24) Q(ā⁻¹ b) of the incompressible sheet
    (Y = 3μ, ν = ½, Q(M) = 2μ[tr(M)² + tr(M²)]) per unit area of ā; ``stretch="neohookean"``
    puts W (below) in place of W_K. b_ij = n·φ,ᵢⱼ per triangle from the quadratic fitted to
    the triangle's vertices and its neighbours' opposite vertices (least squares over up to 9
    nearby nodes at the free edge): :mod:`patch_bending`.

``"hinge"``  the earlier normal-jump energy, described next (kept for comparison).

A flat sheet (the reference mesh, gdim 2, coordinates x = (x, y)) is mapped to 3D by the
positions φ(x) ∈ P1³ (one 3-vector per mesh node; the unknown). Its actual metric is
a = ∇φᵀ∇φ (2x2, constant per triangle), its unit normal n = φ,x × φ,y / |φ,x × φ,y| (constant
per triangle). The energy, per unit flat area and in units of μ t (μ the shear modulus, t the
thickness), is

    Π/(μ t) = ∫ ½ W(a, ā) dA  +  c_b t² Σ_interior edges e ∫_e |n⁺ − n⁻|² / d_e ds,

    W(a, ā) = tr(ā⁻¹ a) + det ā / det a − 3                       (metric.W_membrane)

with ā = ā(ψ, λ, ν) per cell (eq. nematic metric) and b̄ = 0. The first term is exactly the
incompressible neo-Hookean sheet, (μt/2) W per unit area. The second is the hinge ("normal
jump") bending energy of a P1 surface: the angle θ_e ≈ |n⁺ − n⁻| between the two triangles of
an edge is the curvature across the edge times the distance d_e = 2(A⁺ + A⁻)/(3|e|) between
the two centroids (measured normal to the edge), so |[n]|²/d_e · |e| ≈ κ_⊥² · (2 × the area of
the edge's centroid diamond). For near-equilateral meshes the three edge directions average
κ_⊥² to ¾ (κ₁² + κ₂² + ⅔ κ₁κ₂) per unit area, i.e. Koiter's form with an effective bending
Poisson ratio 1/3. We choose c_b = 2/9 so that this equals (t³/6)(κ₁² + κ₂² + ⅔κ₁κ₂) μ: the
incompressible Koiter bending energy (μt³/12)(tr κ² + (tr κ)²) = (μt³/6)(κ₁² + κ₂² + κ₁κ₂) with
its Poisson ratio ½ replaced by ⅓. Bend/stretch is ∝ t², as in a physical plate. Lengths and
areas in the bending term are measured in the programmed metric ā (``bend_lengths=
"programmed"``, the default): with flat lengths the bending stiffness would be anisotropic by
(λ/λ^(−ν))² wherever ā is, and select a non-spherical isometry of a spherical design
(docs/curvature.md). MorphoShell's stretch is 4× the standard Koiter form, so its t matches
t/2 here (see DESIGN.md).

Every integrand is piecewise constant for P1 positions, so quadrature degree 0 is exact; it
is set explicitly on every form (UFL would otherwise estimate degree ~80).

Rigid motions are removed by six Dirichlet pins at three nodes near the sheet's centre (A fully
fixed; B, a node ~2h along +x from A: its y and z; C, ~2h along +y: its z). Any configuration is
congruent to one satisfying these pins, so they do not change the equilibrium shape; they fix
where it sits (the plane of A, B, C stays horizontal). Use :func:`analysis.axis_frame` to
orient a surface of revolution for plotting.

Activation path: t ∈ [0, 1], λ(t) = 1 + t (λ_target − 1) per cell (or a user path λ(t), e.g.
λ(r, τ) of revolution.py), followed by :func:`minimise.follow_path` (warm starts, adaptive
steps, cut back on failure, last good state kept). The flat state is a saddle for every
curved target; the start is the flat sheet plus a small smooth out-of-plane perturbation fixed
by ``seed`` (a function of the flat position, so the same on any number of MPI ranks).
By default :func:`activate` follows the path on a coarse mesh and solves once on each finer
level (mesh sequencing), follows it at t ≥ 0.01 and thins afterwards (thickness path), and
checks that the final state is a minimum, not a saddle (docs/shell.md).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from numbers import Real
from typing import Callable

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import compat, directors, meshing
from .metric import W_membrane, abar, check_lam, check_nu
from .minimise import (EnergyProblem, MinimiseOptions, follow_path, minimise,
                       negative_curvature)
from .patch_bending import (PatchBending, PatchEnergyProblem, koiter_bending_density,
                            koiter_stretch_density)

C_BEND = 2.0 / 9.0  # c_b: hinge-bending constant matching Koiter's (1 − ν_b) part (see above)
BENDINGS = ("koiter", "hinge")
STRETCHES = ("koiter", "neohookean")
BENDING = "hinge"  # the default bending model of Shell / activate / relax (docs/shell.md)
QUAD_DEGREE = 0  # exact for P1 positions (all integrands piecewise constant)


class ShellInputError(ValueError):
    """Bad input to the forward shell (t ≤ 0, a λ field of the wrong size or ≤ 0, ...)."""


# ----------------------------------------------------------------------------- results
@dataclass
class ActivationResult:
    """Result of :func:`activate` or :func:`relax`.

    ``positions``: (n_owned, 3) positions of the nodes owned by this rank, ``reference`` their
    flat (x, y); ``t_reached`` the path parameter of the last good state (1 = target);
    ``states``: [(t, positions (n_owned, 3))] if kept (t = 0 is the perturbed start);
    ``steps``: one dict per accepted step; energies in units of μ (Π itself, not Π/(μt)).
    """

    converged: bool
    reason: str
    positions: np.ndarray
    reference: np.ndarray
    t_reached: float
    steps: list
    n_failed: int
    iterations: int
    time: float
    energy: float
    stretch_energy: float
    bend_energy: float
    states: list = field(default_factory=list)
    shell: "Shell" = None
    branches: dict = field(default_factory=dict)  # activate(branches=2): the two paths' Π

    @property
    def stretch_fraction(self) -> float:
        tot = self.stretch_energy + self.bend_energy
        return self.stretch_energy / tot if tot > 0 else 0.0

    def summary(self) -> dict:
        return {"converged": self.converged, "reason": self.reason, "t_reached": self.t_reached,
                "n_steps": len(self.steps), "n_failed": self.n_failed,
                "iterations": self.iterations, "time_s": self.time, "energy": self.energy,
                "stretch_energy": self.stretch_energy, "bend_energy": self.bend_energy,
                "n_nodes": None if self.shell is None else self.shell.n_nodes_global,
                "n_cells": None if self.shell is None else self.shell.n_cells_global,
                **({"branches": self.branches} if self.branches else {})}


# ----------------------------------------------------------------------------- the shell
def _check_thickness(t) -> float:
    if isinstance(t, bool) or not isinstance(t, (Real, np.floating)) or not math.isfinite(t) \
            or t <= 0:
        raise ShellInputError(f"thickness t must be a finite number > 0; got {t!r}")
    return float(t)


class Shell:
    """The discrete shell on one flat mesh: unknown φ ∈ P1³, per-cell ā, thickness Constant;
    energy, gradient and Hessian compiled once (:class:`minimise.EnergyProblem`)."""

    def __init__(self, flat_mesh, thickness: float, quadrature_degree: int = QUAD_DEGREE,
                 pin_distance: float | None = None, bend_lengths: str = "programmed",
                 bending: str | None = None, stretch: str | None = None):
        if flat_mesh.geometry.dim != 2 or flat_mesh.topology.dim != 2:
            raise ShellInputError("the flat mesh must be 2D triangles with gdim 2 (got gdim "
                                  f"{flat_mesh.geometry.dim}); build it with meshing.disk(...)")
        if bend_lengths not in ("programmed", "flat"):
            raise ShellInputError(f"bend_lengths must be 'programmed' or 'flat'; got "
                                  f"{bend_lengths!r}")
        bending = BENDING if bending is None else bending
        if bending not in BENDINGS:
            raise ShellInputError(f"bending must be one of {BENDINGS}; got {bending!r}")
        self.bending = bending
        stretch = ("koiter" if bending == "koiter" else "neohookean") if stretch is None \
            else stretch
        if stretch not in STRETCHES:
            raise ShellInputError(f"stretch must be one of {STRETCHES}; got {stretch!r}")
        if bending == "hinge" and stretch != "neohookean":
            raise ShellInputError("bending='hinge' goes with stretch='neohookean' only")
        self.stretch = stretch
        self.bend_lengths = bend_lengths
        self.mesh = flat_mesh
        self.comm = flat_mesh.comm
        t0 = time.perf_counter()
        self.V = compat.function_space(flat_mesh, "CG", 1, dim=3)
        self.w = dolfinx.fem.Function(self.V, name="phi")
        self.Q = compat.function_space(flat_mesh, "DG", 0)
        self.abar_fn = [dolfinx.fem.Function(self.Q, name=n) for n in ("abar11", "abar12",
                                                                        "abar22")]
        self.t = dolfinx.fem.Constant(flat_mesh, PETSc.ScalarType(_check_thickness(thickness)))
        self.n_cells = compat.owned_cells(flat_mesh)
        self.n_cells_global = self.comm.allreduce(self.n_cells, op=MPI.SUM)
        imap = self.V.dofmap.index_map
        self.n_nodes = imap.size_local
        self.n_nodes_global = imap.size_global
        self.X = self.V.tabulate_dof_coordinates()[:, :2].copy()  # flat (x, y), incl. ghosts
        self.cell_dofs = self.V.dofmap.list.array.reshape(-1, 3)  # node (block) dofs per cell
        self._dg0 = self.Q.dofmap.list.array.reshape(-1)[: self.n_cells]
        P = self.X[self.cell_dofs[: self.n_cells]]
        self.centroids = P.mean(axis=1)
        self._E1, self._E2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
        self._flat_area2 = np.abs(self._E1[:, 0] * self._E2[:, 1] - self._E1[:, 1] * self._E2[:, 0])
        # geometry node -> dof (for plotting with the mesh's own node numbering)
        geo = compat.cell_geometry_nodes(flat_mesh)
        self.node_to_dof = np.empty(flat_mesh.geometry.x.shape[0], dtype=np.int64)
        self.node_to_dof[geo.ravel()] = self.cell_dofs.ravel()
        self.min_angle_deg = meshing.quality(flat_mesh)["min_angle_deg"]
        self.set_abar(np.broadcast_to(np.eye(2), (self.n_cells, 2, 2)))
        self.set_positions(None)
        self._pins = self._make_pins(pin_distance)
        bcs = [b for b, _, _ in self._pins]
        if bending == "koiter":
            self._build_koiter_forms(quadrature_degree)
            self.problem = PatchEnergyProblem(self.stretch_form, self.bend_form, self.w,
                                              self.patches, bcs=bcs, admissible=self.admissible)
        else:
            self._build_forms(quadrature_degree)
            self.problem = EnergyProblem(self.energy_form, self.w, bcs=bcs,
                                         admissible=self.admissible)
        self.setup_time = time.perf_counter() - t0

    # -- forms -----------------------------------------------------------------------
    def _build_forms(self, q):
        w = self.w
        F = ufl.grad(w)  # 3x2: columns φ,x and φ,y
        a = F.T * F  # actual metric (eq. metric_of_general_target)
        a11, a12, a22 = self.abar_fn
        abar_ = ufl.as_matrix([[a11, a12], [a12, a22]])
        g1 = ufl.as_vector([F[i, 0] for i in range(3)])
        g2 = ufl.as_vector([F[i, 1] for i in range(3)])
        N = ufl.cross(g1, g2)
        n = N / ufl.sqrt(ufl.dot(N, N))
        jump = n("+") - n("-")
        A, e = ufl.CellVolume(self.mesh), ufl.FacetArea(self.mesh)
        md = {"quadrature_degree": q}
        dx, dS = ufl.dx(metadata=md), ufl.dS(metadata=md)
        self.stretch_form = 0.5 * W_membrane(a, abar_) * dx  # ½ W (eq. neohookean_membrane)
        if self.bend_lengths == "flat":
            d_e = 2.0 * (A("+") + A("-")) / (3.0 * e)  # centroid distance across e (flat)
            self.bend_form = C_BEND * self.t**2 * ufl.dot(jump, jump) / d_e * dS
        else:
            # the edge length and the centroid distance measured in the programmed metric:
            # |e|_ā = |e| √(τ·ā τ) (τ the flat unit tangent, ā averaged over the two cells),
            # areas A √det ā. Flat lengths would make the bending stiffness anisotropic
            # wherever ā is (by (λ/λ^(−ν))² between n and n⊥) and select another isometry.
            nF = ufl.FacetNormal(self.mesh)("+")
            tau = ufl.as_vector([-nF[1], nF[0]])
            ab = 0.5 * (abar_("+") + abar_("-"))
            e_ratio = ufl.sqrt(ufl.dot(tau, ab * tau))  # |e|_ā / |e|
            Aa = A("+") * ufl.sqrt(ufl.det(abar_("+"))) + A("-") * ufl.sqrt(ufl.det(abar_("-")))
            d_abar = 2.0 * Aa / (3.0 * e * e_ratio)
            self.bend_form = C_BEND * self.t**2 * ufl.dot(jump, jump) * e_ratio / d_abar * dS
        self.energy_form = self.stretch_form + self.bend_form
        self._Es = compat.form(self.stretch_form)
        self._Eb = compat.form(self.bend_form)

    def _build_koiter_forms(self, q):
        """Koiter's shell (bending="koiter"), per unit area of ā (dA_ā = √det ā dA):

            Π/(μt) = ∫ {½ W(a, ā) + (t²/12) [tr(κ)² + tr(κ²)]} √det ā dA,  κ = ā⁻¹ b,

        b from the quadratic patch of each triangle (:mod:`patch_bending`)."""
        F = ufl.grad(self.w)
        a = F.T * F
        a11, a12, a22 = self.abar_fn
        abar_ = ufl.as_matrix([[a11, a12], [a12, a22]])
        area = ufl.sqrt(ufl.det(abar_))
        dx = ufl.dx(metadata={"quadrature_degree": q})
        bc_dofs = np.unique(np.concatenate([np.asarray(d, np.int64).reshape(-1)
                                            for _, _, (d, _) in self._pins] or [[]]))
        self.patches = PatchBending(self.mesh, self.V, bc_dofs.astype(np.int64))
        b, _ = self.patches.second_form()
        if self.stretch == "koiter":
            self.stretch_form = 0.5 * koiter_stretch_density(a, abar_) * area * dx
        else:
            self.stretch_form = 0.5 * W_membrane(a, abar_) * area * dx
        self.bend_form = self.t**2 / 12.0 * koiter_bending_density(b, abar_) * area * dx
        self.energy_form = None  # two forms (of φ and of the patch field), see PatchEnergyProblem
        self._Es = compat.form(self.stretch_form)
        self._Eb = compat.form(self.bend_form)

    def _make_pins(self, pin_distance):
        """Six pins at nodes A (x, y, z), B (y, z), C (z) near the sheet's centre."""
        own = self.X[: self.n_nodes]
        c = self.comm.allreduce(own.sum(axis=0), op=MPI.SUM) / self.n_nodes_global
        if pin_distance is None:
            h = getattr(self.mesh, "h", None)
            if h is None:
                h = math.sqrt(2 * self.comm.allreduce(self._flat_area2.sum() / 2, op=MPI.SUM)
                              / self.n_cells_global)
            pin_distance = 2.0 * h

        def nearest(p):
            d = np.hypot(own[:, 0] - p[0], own[:, 1] - p[1]) if len(own) else np.array([np.inf])
            i = int(np.argmin(d))
            # ties broken by the coordinates, not the rank: the same node on any partition
            best = (round(float(d[i]), 12), tuple(own[i]) if len(own) else (np.inf, np.inf))
            return min(self.comm.allgather(best))[1]

        A = nearest(c)
        B = nearest((A[0] + pin_distance, A[1]))
        C = nearest((A[0], A[1] + pin_distance))
        if len({A, B, C}) < 3:
            raise ShellInputError("could not find three distinct pin nodes near the centre; "
                                  "the mesh is too coarse")
        pins = []
        for P, comps in ((A, (0, 1, 2)), (B, (1, 2)), (C, (2,))):
            verts = dolfinx.mesh.locate_entities(
                self.mesh, 0, lambda x, P=P: np.isclose(x[0], P[0], rtol=0, atol=1e-12)
                & np.isclose(x[1], P[1], rtol=0, atol=1e-12))
            for i in comps:
                dofs = dolfinx.fem.locate_dofs_topological(self.V.sub(i), 0, verts)
                val = dolfinx.fem.Constant(self.mesh, PETSc.ScalarType(0.0))
                pins.append((dolfinx.fem.dirichletbc(val, dofs, self.V.sub(i)), val, (dofs, i)))
        self.pin_nodes = (A, B, C)
        self._refresh_pins()
        return pins

    def _refresh_pins(self):
        """Pin values := the current positions of the pinned dofs (call after changing w)."""
        for bc, val, (dofs, i) in getattr(self, "_pins", []):
            arr = self.w.x.array
            loc = arr[dofs] if len(dofs) else np.array([])
            v = self.comm.allgather(float(loc[0]) if len(loc) else None)
            val.value = next(x for x in v if x is not None)

    # -- state -----------------------------------------------------------------------
    def set_abar(self, A) -> None:
        """ā per owned cell, (n_cells, 2, 2) symmetric positive definite."""
        A = np.asarray(A, float)
        for f, (i, j) in zip(self.abar_fn, ((0, 0), (0, 1), (1, 1))):
            f.x.array[self._dg0] = A[:, i, j]
            f.x.scatter_forward()

    def set_positions(self, positions=None, perturbation: float = 0.0, seed: int = 0) -> None:
        """φ := ``positions``: None (flat), a callable R(xy (n, 2)) → (n, 3), or an array
        (n_owned, 3) in this rank's node order; plus a smooth out-of-plane perturbation of size
        ``perturbation`` (see :func:`perturbation_field`)."""
        X = self.X
        if positions is None:
            P = np.column_stack([X, np.zeros(len(X))])
        elif callable(positions):
            P = np.asarray(positions(X.copy()), float)
            if P.shape != (len(X), 3):
                raise ShellInputError(f"a start map must return (n, 3) positions; got {P.shape}")
        else:
            Pown = np.asarray(positions, float)
            if Pown.shape != (self.n_nodes, 3):
                raise ShellInputError(f"start positions must be (n_owned, 3) = ({self.n_nodes}, 3)"
                                      f" on rank {self.comm.rank}; got {Pown.shape}")
            P = np.zeros((len(X), 3))
            P[: self.n_nodes] = Pown
        if perturbation:
            P = P.copy()
            P[:, 2] += perturbation_field(X, perturbation, seed, self._size())
        if not np.all(np.isfinite(P)):
            raise ShellInputError("start positions contain non-finite values")
        self.w.x.array[:] = P.ravel()
        self.w.x.scatter_forward()
        self._refresh_pins()

    def _size(self) -> float:
        """Largest distance of a node from the origin (partition-independent)."""
        own = self.X[: self.n_nodes]
        r = float(np.hypot(own[:, 0], own[:, 1]).max(initial=0.0))
        return self.comm.allreduce(r, op=MPI.MAX)

    def positions(self, ghosts: bool = False) -> np.ndarray:
        """Node positions (n_owned, 3) (or with ghosts, in dof order)."""
        P = self.w.x.array.reshape(-1, 3)
        return P.copy() if ghosts else P[: self.n_nodes].copy()

    def geometry_positions(self) -> np.ndarray:
        """Positions per geometry node of the mesh (for plotting.surface_png)."""
        return self.w.x.array.reshape(-1, 3)[self.node_to_dof]

    def cell_vertices(self) -> np.ndarray:
        """Flat vertices (n_cells, 3, 2) of the owned cells."""
        return self.X[self.cell_dofs[: self.n_cells]].copy()

    def cell_metric(self) -> np.ndarray:
        """Actual metric a = ∇φᵀ∇φ per owned cell (n_cells, 2, 2), from the P1 positions."""
        P = self.w.x.array.reshape(-1, 3)[self.cell_dofs[: self.n_cells]]
        e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
        E = np.stack([self._E1, self._E2], axis=2)  # (n, 2, 2): columns flat edges
        Finv = np.linalg.inv(E)
        G = np.stack([e1, e2], axis=2) @ Finv  # (n, 3, 2) = ∇φ
        return np.swapaxes(G, 1, 2) @ G

    def cell_stretch(self) -> np.ndarray:
        """W(a, ā) per owned cell (eq. W_s for the forward shell)."""
        A = np.stack([np.stack([f.x.array[self._dg0] for f in self.abar_fn[:2]], -1),
                      np.stack([self.abar_fn[1].x.array[self._dg0],
                                self.abar_fn[2].x.array[self._dg0]], -1)], -2)
        return W_membrane(self.cell_metric(), A)

    def admissible(self, w) -> str | None:
        """None, or a message when a triangle is degenerate (det a ≤ 0 relative to flat)."""
        P = w.x.array.reshape(-1, 3)[self.cell_dofs[: self.n_cells]]
        cr = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
        ratio = np.linalg.norm(cr, axis=1) / self._flat_area2
        bad = int(np.count_nonzero(~(ratio > 1e-8)))
        bad = self.comm.allreduce(bad, op=MPI.SUM)
        return None if bad == 0 else f"{bad} degenerate triangles (det a ≤ 0)"

    def energies(self) -> tuple[float, float]:
        """(stretch, bend) energies in units of μ (Π, not Π/(μt))."""
        t = float(self.t.value)
        if self.bending == "koiter":
            self.patches.update(self.w)
        es = self.comm.allreduce(dolfinx.fem.assemble_scalar(self._Es), op=MPI.SUM)
        eb = self.comm.allreduce(dolfinx.fem.assemble_scalar(self._Eb), op=MPI.SUM)
        return t * es, t * eb

    def set_thickness(self, t) -> None:
        self.t.value = _check_thickness(t)


def perturbation_field(X, amplitude, seed=0, size=1.0):
    """z = A [ρ² + Σ_m c_m ρ^m cos(mθ + φ_m)], ρ = r/size, m = 1..4, c_m ∈ [−½, ½], φ_m from
    ``np.random.default_rng(seed)``: smooth, reproducible, partition-independent. The ρ² bowl
    selects one of the two mirror images; the other modes break the remaining symmetries."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(-0.5, 0.5, 4)
    ph = rng.uniform(0, 2 * np.pi, 4)
    size = size or 1.0
    x, y = X[:, 0] / size, X[:, 1] / size
    rho, th = np.hypot(x, y), np.arctan2(y, x)
    z = rho**2 + sum(c[m - 1] * rho**m * np.cos(m * th + ph[m - 1]) for m in range(1, 5))
    return amplitude * size * z


# ----------------------------------------------------------------------------- inputs
def _on_every_rank(fn, comm):
    """``fn()``, with an input error raised on any rank raised on every rank as a
    ShellInputError (a rank-local raise would leave the others waiting in a collective)."""
    out, err = None, None
    try:
        out = fn()
    except (ValueError, ArithmeticError) as e:  # MetricInputError, DirectorDomainError, ...
        err = str(e)
    errs = [e for e in comm.allgather(err) if e]
    if errs:
        raise ShellInputError(errs[0])
    return out


def _lam_cells(lam, xy, comm, what="λ"):
    """λ per owned cell from a number, a per-cell array, or a callable λ(xy) of centroids."""
    n_cells = len(xy)

    def values():
        arr = np.asarray(lam(xy.copy()) if callable(lam) else lam, float)
        if arr.ndim == 0:
            arr = np.full(n_cells, float(arr))
        elif arr.shape != (n_cells,):
            raise ShellInputError(f"{what} field has {arr.size} values on rank {comm.rank}; it "
                                  f"must have one per owned cell ({n_cells})")
        check_lam(arr, what)
        return arr

    return _on_every_rank(values, comm)


def _psi_cells(director, shell):
    if getattr(director, "cell_values", None) is not None:
        v = np.asarray(director.cell_values, float)
        if v.shape != (shell.n_cells,):
            raise ShellInputError(f"per-cell director has {v.size} values; need {shell.n_cells}")
        return v
    return _on_every_rank(lambda: director.psi(shell.centroids), shell.comm)


AUTO_LEVELS_ABOVE = 4000  # coarse="auto": mesh sequencing for sheets with more cells than this
AUTO_COARSEST = 600  # ... starting from a path on about this many triangles
# ... or this many with bending="koiter": on a 2.4k-cell cone (Λ = 0.85, t = 0.01) the path on
# 632 cells led Newton on 2.4k to a state 40 % higher in Π than the whole path's (39 fine
# iterations); from 1 245 cells it reached the whole path's state in 7 iterations
AUTO_COARSEST_KOITER = 1200
AUTO_RATIO = 6.0  # ... refining by at most this factor in cell count per level
COARSE_DT, COARSE_DT_MAX = 0.1, 0.25  # path steps on the coarsest level (first, largest)


def auto_levels(n_cells: int, coarsest: int = AUTO_COARSEST) -> list[int]:
    """Triangle counts of the coarse levels that ``coarse="auto"`` runs before a mesh of
    ``n_cells`` cells: none up to AUTO_LEVELS_ABOVE cells, else a geometric sequence from
    AUTO_COARSEST with ratio ≤ AUTO_RATIO (18k → [600, 3286]; 70k → [600, 2930, 14309])."""
    if n_cells <= AUTO_LEVELS_ABOVE:
        return []
    k = math.ceil(math.log(n_cells / coarsest) / math.log(AUTO_RATIO))
    return [int(round(coarsest * (n_cells / coarsest) ** (i / k))) for i in range(k)]


def _level_meshes(flat_mesh, coarse, n_cells, coarsest: int = AUTO_COARSEST) -> list:
    """The coarse meshes of a ``coarse=`` argument, coarsest first. Triangle counts mesh the
    sheet's domain again: its ``meshing.Domain`` if it came from fem_morph.meshing, else its
    outline (:func:`meshing.outline`; one boundary loop needed)."""
    auto = isinstance(coarse, str)
    if auto:
        if coarse != "auto":
            raise ShellInputError(f"coarse must be None, 'auto', a triangle count, a mesh or a "
                                  f"list of them; got {coarse!r}")
        levels = auto_levels(n_cells, coarsest)
    else:
        levels = list(coarse) if isinstance(coarse, (list, tuple)) else [coarse]
    dom = getattr(flat_mesh, "domain", None)
    out = []
    for c in levels:
        if hasattr(c, "topology"):
            out.append(c)
            continue
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 50:
            raise ShellInputError(f"a coarse level must be a mesh or a triangle count ≥ 50; "
                                  f"got {c!r}")
        if dom is None:
            area = flat_mesh.comm.allreduce(float(np.sum(_cell_areas(flat_mesh))), op=MPI.SUM)
            try:
                d = meshing.outline(flat_mesh, 1.3 * meshing.h_for_count(area, int(c)))
            except meshing.MeshQualityError as e:
                if auto:
                    return []
                raise ShellInputError(f"coarse={c}: cannot remesh this sheet ({e}); pass "
                                      "coarse meshes instead") from e
            out.append(meshing.mesh_domain(d, n_triangles=int(c), comm=flat_mesh.comm))
            continue
        embed = [(0.0, 0.0)] if isinstance(dom, meshing.Disk) else []
        out.append(meshing.mesh_domain(dom, n_triangles=int(c), embed=embed,
                                       comm=flat_mesh.comm))
    return out


def _cell_areas(mesh) -> np.ndarray:
    P = meshing.cell_vertices(mesh)
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def sample_cells(values, centroids, xy, comm) -> np.ndarray:
    """Per-cell ``values`` of a mesh (owned cells with ``centroids``) at the points ``xy``:
    the value of the cell with the nearest centroid (cells gathered on every rank). Moves a
    per-cell λ or ψ to a coarse mesh of the same sheet."""
    from scipy.spatial import cKDTree

    C = np.vstack(comm.allgather(np.asarray(centroids, float)))
    V = np.concatenate(comm.allgather(np.asarray(values, float)))
    return V[cKDTree(C).query(np.asarray(xy, float))[1]]


def prolong(source, xy, comm=None, smooth: bool = True, positions=None) -> np.ndarray:
    """Positions of a (coarse) sheet at flat points ``xy`` (n, 2), the same on any number of
    ranks (the coarse cells are gathered on every rank). ``source``: a :class:`Shell` (its
    current state) or an :class:`ActivationResult`; ``positions`` (n_owned, 3) replaces the
    source's own (e.g. a kept state).

    ``smooth``: the C¹ Clough–Tocher interpolant of the three coordinates over the coarse
    nodes, so that a fine mesh does not inherit the coarse hinge angles concentrated on its
    own, shorter edges (the linear interpolant's hinge energy is ≈ h_coarse/h_fine too big:
    at 2k → 18k triangles it starts the fine Newton at 2.5× the final energy, the smooth one
    at 1.3×). Points outside the coarse triangles (curved boundaries) or in a Delaunay
    triangle that is not a coarse cell (across a hole) take the piecewise-linear value of the
    nearest coarse cell, extrapolated; ``smooth=False`` uses that everywhere."""
    from scipy.interpolate import CloughTocher2DInterpolator
    from scipy.spatial import Delaunay, cKDTree

    sh = source if isinstance(source, Shell) else source.shell
    if positions is None:
        positions = source.positions() if isinstance(source, Shell) else source.positions
    comm = comm or sh.comm
    xy = np.asarray(xy, float)
    X = np.vstack(comm.allgather(sh.X[: sh.n_nodes]))
    P = np.vstack(comm.allgather(np.asarray(positions, float)))
    TX = np.vstack(comm.allgather(sh.cell_vertices()))
    o = np.lexsort((X[:, 1], X[:, 0]))  # a partition-independent order of nodes and cells
    X, P = X[o], P[o]
    c = TX.mean(axis=1)
    TX = TX[np.lexsort((c[:, 1], c[:, 0]))]
    ids = cKDTree(X).query(TX.reshape(-1, 2))[1].reshape(-1, 3)  # cell -> global node row
    out = np.full((len(xy), 3), np.nan)
    if smooth:
        tri = Delaunay(X)
        n = len(X)

        def key(cells):
            cells = np.sort(cells, axis=1).astype(np.int64)
            return (cells[:, 0] * n + cells[:, 1]) * n + cells[:, 2]

        own_cell = np.isin(key(tri.simplices), key(ids))
        simplex = tri.find_simplex(xy)
        ok = simplex >= 0
        ok[ok] = own_cell[simplex[ok]]
        if np.any(ok):
            out[ok] = CloughTocher2DInterpolator(tri, P)(xy[ok])
    rest = ~np.all(np.isfinite(out), axis=1)
    if np.any(rest):
        out[rest] = meshing.linear_on_cells(TX, P[ids], xy[rest])
    return out


def path_from(shape, mesh, lam, lam_start) -> dict:
    """:func:`activate` options that start from a curved ``shape`` (a Shell or a result, at
    the flat points of ``mesh``) and dial λ per cell from ``lam_start`` (the λ that made it, a
    number) to ``lam`` (per owned cell of ``mesh``): λ(s) = λ_start + s (λ − λ_start). The
    spatiotemporal protocol of Fig 7 (the one sample, activated at τ = 0, driven to member τ).
    λ is sampled by nearest cell, so the path also serves the coarse levels of mesh
    sequencing."""
    comm = mesh.comm
    C = meshing.cell_vertices(mesh).mean(axis=1)
    lam = np.asarray(lam, float)

    def lam_of(xy):
        return sample_cells(lam, C, xy, comm)

    return dict(start=lambda xy: prolong(shape, xy, comm), perturbation=0.0,
                lam_path=lambda t, xy: lam_start + t * (lam_of(xy) - lam_start))


# ----------------------------------------------------------------------------- activation
POOR_ANGLE_DEG = 10.0  # activate() warns (in the reason) on flat meshes with smaller angles
SADDLE_TRIES = 2  # path restarts (new perturbation) when an activation ends at a saddle


BRANCH_START = 0.03   # branches=2: the second path is followed at this thickness, then thinned
BRANCH_MARGIN = 0.01  # ... and its state kept only if its Π is lower by more than this fraction


def activate(flat_mesh, director, nu, lam, thickness, *, check_minimum: bool = True,
             branches="auto", **kw) -> ActivationResult:
    """Activate the flat sheet ``flat_mesh`` with director ``director`` (ψ per cell from its
    centroid), Poisson ratio ``nu`` and activation ``lam`` (a number, one value per owned
    cell, or a callable λ(xy) of cell centroids (n, 2)), thickness ``thickness``, dialling λ
    from 1 to ``lam``; the options are those of :func:`activate_path`.

    ``flat_mesh`` may also be a user's flat mesh as arrays ``(points, triangles)`` (points
    (n, 2), or (n, 3) with z = 0; triangles (m, 3), 0-based; the same on every rank): ``lam`` and a
    per-cell director (``directors.from_cells``) are then one value per *triangle* in that
    order, and the result also has ``input_positions`` (n, 3), the positions in the order of
    ``points`` (on every rank).

    ``check_minimum`` (default): the final state's Hessian must have no negative eigenvalue
    (:func:`minimise.negative_curvature`, one LDLᵀ factorisation). Newton stops on a small
    gradient, so it can stop at a saddle — measured: a 600-cell azimuthal disk started with a
    perturbation of 1e-9 stays on the flat saddle (121 negative directions) and "converges".
    Then the path is run again from flat with a perturbation of at least 0.01 and a new seed,
    up to SADDLE_TRIES times; a state that is still a saddle is marked not converged.

    ``branches``: the path from flat can end on a metastable branch, a true minimum that the
    saddle check cannot see — measured: oval cones 7° off with Π 14–23 % above the circular
    cone (830-cell disk, Λ = 0.7, 0.8), a trough 10–24 % above the bent channel (Fig 7 from
    flat). With 2, a second path is followed at t = BRANCH_START = 0.03 and thinned to
    ``thickness`` (only for a flat start, the default thickness path and t < 0.03); its state
    replaces the first when it is a minimum whose Π is lower by more than BRANCH_MARGIN = 1 %
    (mirror images, equal in Π, never swap). The thicker path finds the circular cones, but
    alone it would lose other shapes (the Fig 7 pill stays flat at 0.03), hence both; it costs
    about one more activation. ``"auto"`` (default): 2 when the path runs on ``flat_mesh``
    itself (no mesh sequencing: up to AUTO_LEVELS_ABOVE cells, or ``coarse=None``), 1 when it
    runs on a coarse level, whose short steps found the circular cone where the direct path
    did not (18k cells, Λ = 0.7: 0.25° off either way; the second path cost 4× the first), and
    1 when states are kept (the path at the thickness asked for is then the result; the second
    path's states would be at t = 0.03). ``1``: one path. The result's ``branches`` says what
    was compared.
    """
    if branches not in (1, 2, "auto"):
        raise ShellInputError(f"branches must be 1, 2 or 'auto'; got {branches!r}")
    arrays = isinstance(flat_mesh, (tuple, list))
    if arrays:
        flat_mesh, director, lam, user_points = _mesh_of_arrays(flat_mesh, director, lam)
    t_clock = time.perf_counter()
    res = activate_path(flat_mesh, director, nu, lam, thickness, **kw)
    if check_minimum and res.converged:
        res = _leave_saddle(res, flat_mesh, director, nu, lam, thickness, kw)
    if branches == "auto":  # (levels: mesh sequencing ran; kept states: the path is the result)
        branches = 1 if getattr(res, "levels", None) or kw.get("keep_states") else 2
    if branches > 1 and res.converged and kw.get("start") is None and \
            kw.get("thickness_path", "auto") == "auto" and thickness < BRANCH_START:
        res = _lower_branch(res, flat_mesh, director, nu, lam, thickness, kw, t_clock)
    if res.shell is not None and res.shell.min_angle_deg < POOR_ANGLE_DEG:
        res.reason += (f"; warning: the flat mesh has angles down to "
                       f"{res.shell.min_angle_deg:.1f}° (< {POOR_ANGLE_DEG:g}°)" + (
                           ", where the hinge bending is inaccurate (docs/hard-cases.md)"
                           if res.shell.bending == "hinge" else ""))
    if arrays:
        res.input_positions = _in_input_order(res, user_points)
    return res


def _mesh_of_arrays(arrays, director, lam):
    """(points (n, 2) or (n, 3) with z = 0, triangles (m, 3)) → a distributed flat mesh, with a
    per-triangle λ (m,) or per-triangle director (``directors.from_cells`` of m values) moved
    to the mesh's owned cells (``original_cell_index``)."""
    from . import userdata

    if len(arrays) != 2:
        raise ShellInputError("a flat sheet given as arrays must be (points, triangles)")
    P, T = (np.asarray(a) for a in arrays)
    if P.ndim != 2 or P.shape[1] not in (2, 3) or T.ndim != 2 or T.shape[1] != 3 \
            or not np.issubdtype(T.dtype, np.integer):
        raise ShellInputError(f"points must be (n, 2) or (n, 3) and triangles (m, 3) integers; "
                              f"got {P.shape} and {T.shape} {T.dtype}")
    if P.shape[1] == 3:
        if np.any(np.abs(P[:, 2]) > 1e-12 * max(1.0, float(np.abs(P).max()))):
            raise ShellInputError("the flat sheet's points must have z = 0")
        P = P[:, :2]
    if T.size and (T.min() < 0 or T.max() >= len(P)):
        raise ShellInputError("triangles refer to points that do not exist")
    P = np.asarray(P, float)
    mesh = userdata.mesh_from_arrays(P, T)
    n_own = compat.owned_cells(mesh)
    oci = np.asarray(mesh.topology.original_cell_index, np.int64)[:n_own]
    if not callable(lam) and np.ndim(lam) == 1:
        lam = np.asarray(lam, float)
        if lam.shape != (len(T),):
            raise ShellInputError(f"λ has {lam.size} values; give one per triangle ({len(T)})")
        lam = lam[oci]
    cv = getattr(director, "cell_values", None)
    if cv is not None:
        cv = np.asarray(cv, float)
        if cv.shape != (len(T),):
            raise ShellInputError(f"the director has {cv.size} cell values; give one per "
                                  f"triangle ({len(T)})")
        director = directors.from_cells(cv[oci])
    return mesh, director, lam, P


def _in_input_order(res, points) -> np.ndarray:
    """The result's positions (n_points, 3) in the order of the input points, on every rank."""
    from scipy.spatial import cKDTree

    comm = res.shell.comm
    X = np.vstack(comm.allgather(res.reference))
    Y = np.vstack(comm.allgather(res.positions))
    return Y[cKDTree(X).query(points)[1]]


def _lower_branch(res, flat_mesh, director, nu, lam, thickness, kw, t_clock):
    """The second path of ``branches=2`` (see :func:`activate`): followed at BRANCH_START and
    thinned, on the same Shell; the lower-energy minimum of the two is returned."""
    sh = res.shell
    first = sh.problem.state_vector()  # (a copy)
    abar_first = [f.x.array.copy() for f in sh.abar_fn]  # (a failed path leaves ā at its t)
    kw2 = dict(kw, thickness_path=auto_thickness_path(thickness, start=BRANCH_START), shell=sh)
    alt = activate_path(flat_mesh, director, nu, lam, thickness, **kw2)
    lower = alt.converged and alt.energy < (1 - BRANCH_MARGIN) * res.energy
    if lower and negative_curvature(sh.problem) > 0:
        lower = False  # a lower saddle is not a better answer
    info = {"first": {"path_thickness": auto_thickness_path(thickness)[0], "energy": res.energy},
            "second": {"path_thickness": BRANCH_START, "energy": alt.energy,
                       "converged": alt.converged}, "kept": "second" if lower else "first"}
    its = res.iterations + alt.iterations
    if lower:
        alt.reason += (f"; of two paths (at t = {info['first']['path_thickness']:g} and "
                       f"{BRANCH_START:g}, thinned), this one's Π = {alt.energy:.6g} is "
                       f"{100 * (1 - alt.energy / res.energy):.1f} % below the other's "
                       f"({res.energy:.6g}): kept")
        out = alt
    else:
        sh.problem.set_state(first)
        for f, a in zip(sh.abar_fn, abar_first):
            f.x.array[:] = a
        sh.set_thickness(thickness)
        out = res
    out.iterations = its
    out.branches = info
    out.time = time.perf_counter() - t_clock
    return out


def _leave_saddle(res, flat_mesh, director, nu, lam, thickness, kw) -> ActivationResult:
    """``res`` if its final Hessian has no negative eigenvalue; else the path rerun from flat
    with new perturbations (see :func:`activate`)."""
    n_neg = negative_curvature(res.shell.problem)
    found, tries = n_neg, 0
    while n_neg > 0 and tries < SADDLE_TRIES:
        tries += 1
        p = kw.get("perturbation", 0.01)
        kw2 = dict(kw, perturbation=math.copysign(max(abs(p), 0.01), p or 1.0),
                   seed=kw.get("seed", 0) + 1000 * tries, shell=res.shell)
        iterations = res.iterations
        res = activate_path(flat_mesh, director, nu, lam, thickness, **kw2)
        res.iterations += iterations
        if not res.converged:
            break
        n_neg = negative_curvature(res.shell.problem)
    res.negative_curvature = n_neg
    where = "the start shape" if kw.get("start") is not None else "flat"
    if tries and res.converged:
        if n_neg == 0:
            res.reason += (f"; the first path ended at a saddle ({found} negative directions): "
                           f"restarted from {where} with a new perturbation ({tries}×)")
        else:
            res.converged = False
            res.reason = (f"ended at a saddle point ({n_neg} directions of negative curvature) "
                          f"after {tries} restarts from {where} with new perturbations")
    return res


def activate_path(flat_mesh, director, nu, lam, thickness, *, lam_path: Callable = None,
             start=None, perturbation: float = 0.01, seed: int = 0, keep_states: bool = False,
             dt: float = 0.25, dt_min: float = 1e-3, dt_max: float = 0.5, t_values=None,
             method: str = "auto", max_it: int = 100, gtol: float = 1e-10, rtol: float = 1e-8,
             easy_iterations: int = 8, predictor: bool = True, coarse="auto",
             thickness_path="auto", shell: Shell | None = None,
             on_step: Callable = None, bending: str | None = None,
             stretch: str | None = None) -> ActivationResult:
    """:func:`activate` without the final saddle check: the λ path itself.

    ``thickness`` is a length in units of the mesh. Options: ``lam_path(t, xy)`` → λ at path parameter t ∈ [0, 1] at the centroids xy, instead
    of the linear 1 + t(λ − 1) (``lam`` is then only checked); ``start`` a start shape (callable
    R(xy) → (n, 3) or an (n_owned, 3) array) instead of flat; ``perturbation``/``seed`` the
    symmetry-breaking z perturbation added to the start (0 to disable); ``keep_states``
    keeps every accepted state; ``dt``/``dt_min``/``dt_max`` the adaptive step in t,
    ``t_values`` a fixed list of t instead; ``predictor`` extrapolates the last two accepted
    states to the next t (secant predictor); ``method`` is passed to
    :func:`minimise.minimise`; ``shell`` reuses a built :class:`Shell` (same mesh; forms not
    recompiled).

    ``thickness_path``: thicknesses to pass through, thickest first, ending at ``thickness``:
    the λ path is followed at the first, then the state is relaxed at each thinner one (a
    fresh path on a thin sheet can end on a rougher branch: at t = 0.003 and 0.001 the cone of
    a 1.2k-cell disk fits a cone 2.9–3.6× worse (RMS) than the state continued in t from 0.01,
    docs/hard-cases.md).
    ``"auto"`` (default): :func:`auto_thickness_path` (from THIN_START = 0.01 down by ≤ 3× per
    step when t < 0.01); ``None``: the whole path at ``thickness``. Kept states are those of
    the λ path (at the first thickness).

    ``coarse`` (mesh sequencing): the path is followed on a coarse mesh of the same domain,
    and each finer level, up to ``flat_mesh``, starts Newton at the target from the smooth
    interpolant of the level below (:func:`prolong`). ``None``: the whole path on
    ``flat_mesh``. A triangle count, a coarse mesh, or a list of them (coarsest first): these
    levels. ``"auto"`` (default): :func:`auto_levels` (none up to AUTO_LEVELS_ABOVE cells;
    18k cells → [600, 3286]) — but none when states are kept (kept states are equilibria of
    ``flat_mesh`` itself) or when ``start`` is an array. Per-cell λ and ψ are moved to the
    coarse levels by :func:`sample_cells`; a sheet not made by fem_morph.meshing is remeshed
    from its outline. With explicit levels, kept states are the coarse path's, interpolated
    onto ``flat_mesh``. A level that does not converge falls back to the whole
    path on ``flat_mesh`` (the result's reason says so).

    Returns an :class:`ActivationResult`; a path that cannot be continued returns
    converged=False with the last good state.
    """
    t_start_clock = time.perf_counter()
    nu = check_nu(nu)
    thickness = _check_thickness(thickness)
    ts = _thickness_list(thickness_path, thickness)
    if len(ts) > 1:
        res = activate_path(flat_mesh, director, nu, lam, ts[0], lam_path=lam_path, start=start,
                       perturbation=perturbation, seed=seed, keep_states=keep_states, dt=dt,
                       dt_min=dt_min, dt_max=dt_max, t_values=t_values, method=method,
                       max_it=max_it, gtol=gtol, rtol=rtol, easy_iterations=easy_iterations,
                       predictor=predictor, coarse=coarse, thickness_path=None, shell=shell,
                       on_step=on_step, bending=bending, stretch=stretch)
        return _thin_down(res, ts, MinimiseOptions(method=method, max_it=max_it, gtol=gtol,
                                                   rtol=rtol), t_start_clock)
    if start is None and not perturbation:
        # exactly flat: ∂Π/∂z = 0 and ∂²Π/∂z∂(x, y) = 0 there, so Newton never leaves the
        # plane and would report the flat saddle as converged
        raise ShellInputError("perturbation = 0 with a flat start: the sheet cannot leave the "
                              "plane (the flat state is a saddle that Newton would report as "
                              "converged); give perturbation ≠ 0 or a start shape")
    sh = shell if shell is not None else Shell(flat_mesh, thickness, bending=bending,
                                               stretch=stretch)
    sh.set_thickness(thickness)
    psi = _psi_cells(director, sh)
    lam_target = _lam_cells(lam, sh.centroids, sh.comm)
    if lam_path is not None:
        for tt in (0.0, 1.0):
            _lam_cells(lambda xy, tt=tt: lam_path(tt, xy), sh.centroids, sh.comm,
                       f"λ(t = {tt:g})")

    def lam_at(t):
        if lam_path is None:
            return 1.0 + t * (lam_target - 1.0)
        return _lam_cells(lambda xy: lam_path(t, xy), sh.centroids, sh.comm,
                          f"λ(t = {t:.4g})")

    opt = MinimiseOptions(method=method, max_it=max_it, gtol=gtol, rtol=rtol)
    path_kw = dict(lam_path=lam_path, perturbation=perturbation, seed=seed, dt=dt,
                   dt_min=dt_min, dt_max=dt_max, t_values=t_values, method=method,
                   max_it=max_it, gtol=gtol, rtol=rtol, easy_iterations=easy_iterations,
                   predictor=predictor)
    one_mesh = start is not None and not callable(start)
    fallback = ""
    if coarse is not None:
        if isinstance(coarse, str) and coarse == "auto":
            levels = [] if (keep_states or one_mesh) else \
                _level_meshes(flat_mesh, coarse, sh.n_cells_global,
                              AUTO_COARSEST_KOITER if sh.bending == "koiter" else AUTO_COARSEST)
        elif one_mesh:
            raise ShellInputError("coarse=... needs the start shape as a callable R(xy), not "
                                  "an array: an array of positions belongs to one mesh")
        else:
            levels = _level_meshes(flat_mesh, coarse, sh.n_cells_global)
        if levels:
            out = _activate_levels(levels, sh, director, nu, lam, thickness, start, lam_at,
                                   opt, keep_states, on_step, path_kw, t_start_clock)
            if out.converged:
                return out
            fallback = f"mesh sequencing failed ({out.reason}); whole path on the fine mesh: "

    def set_abar_at(t):
        sh.set_abar(abar(psi, lam_at(t), nu))

    set_abar_at(0.0)
    sh.set_positions(start, perturbation, seed)
    res = _run_path(sh, set_abar_at, keep_states, t_start_clock, dict(
        dt=dt, dt_min=dt_min, dt_max=dt_max, t_values=t_values, easy_iterations=easy_iterations,
        on_step=on_step), opt, predictor)
    res.reason = fallback + res.reason
    return res


THIN_START = 0.01  # thickness_path="auto": sheets thinner than this follow the λ path here
THIN_RATIO = 3.0  # ... and are thinned by at most this factor per step


def auto_thickness_path(t: float, start: float = THIN_START) -> list[float]:
    """[t] for t ≥ ``start``, else start, ..., t in geometric steps of ≤ THIN_RATIO
    (0.001 → [0.01, 0.00464, 0.00215, 0.001]).

    Where to start is a choice of branch, not only of robustness. A thicker start can select
    a lower-energy branch: an 830-cell azimuthal disk at Λ = 0.7 (ν = ½) followed at t = 0.01
    ends on a state with Π 14 % above the one it reaches followed at 0.03 and thinned (both
    cones within 0.2° of the exact angle). It can also lose the buckled state
    altogether: the 4 × 2 pill of Fig 7 followed at 0.03 stays flat, a saddle Newton converges
    to (docs/hard-cases.md). Hence the default 0.01, and ``start`` for the cases that need it."""
    start = _check_thickness(start)
    if t >= start:
        return [t]
    k = math.ceil(math.log(start / t) / math.log(THIN_RATIO) - 1e-12)
    return [start * (t / start) ** (i / k) for i in range(k)] + [t]


def _thickness_list(path, t) -> list[float]:
    if path is None:
        return [t]
    if isinstance(path, str):
        if path != "auto":
            raise ShellInputError(f"thickness_path must be None, 'auto' or a list of "
                                  f"thicknesses; got {path!r}")
        return auto_thickness_path(t)
    ts = [_check_thickness(x) for x in path]
    if not ts or abs(ts[-1] - t) > 1e-15 * t:
        ts.append(t)
    if any(b >= a for a, b in zip(ts, ts[1:])):
        raise ShellInputError(f"thickness_path must decrease to the thickness {t:g}; got {ts}")
    return ts


def _thin_down(res: ActivationResult, ts, opt, t_clock) -> ActivationResult:
    """Relax a converged activation at each thinner thickness of ``ts`` in turn (warm
    starts); a failure keeps the last good state and says at which thickness."""
    if not res.converged:
        res.reason = f"at thickness {ts[0]:g} (before thinning to {ts[-1]:g}): {res.reason}"
        return res
    sh = res.shell
    for tk in ts[1:]:
        good = sh.problem.state_vector()
        sh.set_thickness(tk)
        m = minimise(sh.problem, opt)
        res.iterations += m.iterations
        res.steps.append({"t": 1.0, "thickness": tk, "iterations": m.iterations,
                          "method": m.method, "time_s": m.time, "energy": m.energy})
        if not m.converged:
            sh.problem.set_state(good)
            res.converged = False
            res.reason = (f"thinning {ts[0]:g} → {ts[-1]:g}: the relaxation at t = {tk:g} did "
                          f"not converge ({m.reason}); last good state (t = {ts[ts.index(tk) - 1]:g}) "
                          "kept")
            break
    else:
        res.reason += f"; then thinned {' → '.join(f'{x:g}' for x in ts)}"
    res.positions = sh.positions()
    es, eb = sh.energies()
    res.energy, res.stretch_energy, res.bend_energy = es + eb, es, eb
    res.time = time.perf_counter() - t_clock
    return res


def _activate_levels(levels, sh, director, nu, lam, thickness, start, lam_at, opt,
                     keep_states, on_step, path_kw, t_clock) -> ActivationResult:
    """Mesh sequencing (see :func:`activate`): the path on levels[0], then one Newton solve at
    the target on each finer level and on ``sh``, each from the smooth interpolant below."""
    lam_fine = lam_at(1.0) if path_kw["lam_path"] is None else None

    def on_level(m):
        """(director, λ) for the level mesh m: per-cell data sampled from the fine cells."""
        cent = meshing.cell_vertices(m).mean(axis=1)
        d = director
        if getattr(director, "cell_values", None) is not None:
            d = directors.from_cells(sample_cells(_psi_cells(director, sh), sh.centroids, cent,
                                                  sh.comm))
        lm = lam
        if path_kw["lam_path"] is not None:
            lm = _lam_cells(lambda xy: path_kw["lam_path"](1.0, xy), cent, sh.comm)
            #   (only checked: the path gives λ)
        elif np.ndim(lam) != 0 and not callable(lam):
            lm = sample_cells(lam_fine, sh.centroids, cent, sh.comm)
        return d, lm

    d0, lam0 = on_level(levels[0])
    # the branch is chosen on the coarse path, and steps there are cheap: take them short
    # (a 600-cell azimuthal disk with λ = 0.85 + 0.05 r² reaches a 2.3× higher-energy state,
    # β = 62.8° instead of 56.1°, with dt = 0.25 from flat; dt = 0.1 finds the lower one)
    coarse_kw = dict(path_kw, dt=min(path_kw["dt"], COARSE_DT),
                     dt_max=min(path_kw["dt_max"], COARSE_DT_MAX))
    cres = activate_path(levels[0], d0, nu, lam0, thickness, start=start, coarse=None,
                         keep_states=keep_states, on_step=on_step, bending=sh.bending,
                         stretch=sh.stretch, **coarse_kw)
    info = [{"n_cells": cres.shell.n_cells_global, "path": True, "iterations": cres.iterations,
             "time_s": cres.time, "converged": cres.converged}]
    steps = [dict(st, level=cres.shell.n_cells_global) for st in cres.steps]
    prev, n_failed, its = cres, cres.n_failed, cres.iterations
    if not cres.converged:
        prev = None
    for m in levels[1:] + [None]:
        if prev is None:
            break
        t0 = time.perf_counter()
        s = sh if m is None else Shell(m, thickness, bending=sh.bending, stretch=sh.stretch)
        dm, lm = (director, lam) if m is None else on_level(m)
        lam1 = lam_at(1.0) if m is None else (
            _lam_cells(lambda xy: path_kw["lam_path"](1.0, xy), s.centroids, s.comm)
            if path_kw["lam_path"] is not None else _lam_cells(lm, s.centroids, s.comm))
        s.set_abar(abar(_psi_cells(dm, s), lam1, nu))
        s.set_positions(lambda xy, prev=prev: prolong(prev, xy, s.comm))  # prev: a Shell
        r = minimise(s.problem, opt)
        its += r.iterations
        es, eb = s.energies()
        steps.append({"t": 1.0, "iterations": r.iterations, "method": r.method,
                      "time_s": r.time, "energy": r.energy, "level": s.n_cells_global})
        info.append({"n_cells": s.n_cells_global, "path": False, "iterations": r.iterations,
                     "time_s": time.perf_counter() - t0, "converged": r.converged})
        if on_step is not None:
            on_step(1.0, r)
        if not r.converged:
            n_failed += 1
            prev = None
            failed = f"Newton on the {s.n_cells_global}-cell level: {r.reason}"
            break
        prev = s
    if prev is None:
        reason = failed if cres.converged else f"coarse path: {cres.reason}"
        return ActivationResult(False, reason, sh.positions(), sh.X[: sh.n_nodes].copy(), 0.0,
                                steps, n_failed, its, time.perf_counter() - t_clock, math.nan,
                                math.nan, math.nan, shell=sh)
    states = []
    if keep_states:
        states = [(t, prolong(cres, sh.X[: sh.n_nodes], sh.comm, positions=P))
                  for t, P in cres.states]
    out = ActivationResult(
        True, "reached the end of the path (mesh sequencing: path on "
        f"{info[0]['n_cells']} cells, Newton on " + ", ".join(str(d["n_cells"]) for d in info[1:])
        + " cells)", sh.positions(), sh.X[: sh.n_nodes].copy(), 1.0, steps, n_failed, its,
        time.perf_counter() - t_clock, es + eb, es, eb, states, sh)
    out.levels = info
    return out


def _run_path(sh, set_param, keep_states, t0, path_kw, opt, predictor=False) -> ActivationResult:
    states = [(0.0, sh.positions())] if keep_states else []
    inner = path_kw.pop("on_step", None)
    hist = []  # the last two accepted (t, local state) for the secant predictor

    def on_step(t, res):
        hist.append((t, sh.w.x.array.copy()))
        del hist[:-2]
        if keep_states:
            states.append((t, sh.positions()))
        if inner is not None:
            inner(t, res)

    def set_and_predict(t):
        set_param(t)
        if predictor and len(hist) == 2 and t > hist[-1][0] + 1e-14:
            (ta, wa), (tb, wb) = hist
            sh.w.x.array[:] = wb + (t - tb) / (tb - ta) * (wb - wa)

    path = follow_path(sh.problem, set_and_predict, t_end=1.0, options=opt, on_step=on_step,
                       **path_kw)
    es, eb = sh.energies()
    steps = [{"t": s.t, "iterations": s.result.iterations, "method": s.result.method,
              "time_s": s.result.time, "energy": s.result.energy} for s in path.steps]
    return ActivationResult(path.converged, path.reason, sh.positions(), sh.X[: sh.n_nodes].copy(),
                            path.t_reached, steps, path.n_failed, path.iterations,
                            time.perf_counter() - t0, es + eb, es, eb, states, sh)


def relax(flat_mesh, target, thickness, *, method: str = "auto", max_it: int = 50,
          gtol: float = 1e-9, rtol: float = 1e-9, thickness_path=None,
          shell: Shell | None = None, bending: str | None = None,
          stretch: str | None = None) -> ActivationResult:
    """Bend relaxation of a target surface (Figs 6–7, row 2): program the target's own metric
    (ā := the metric of the P1 target, per cell) and relax from the target to the nearest
    bend-minimising isometry.

    ``target``: a map R(xy (n, 2)) → (n, 3) of the flat mesh's nodes, an (n_owned, 3) array of
    node positions, or an :class:`ActivationResult` on the same mesh. ``thickness_path``: an
    optional increasing list of thicknesses ending at ``thickness`` to relax through (stiffer
    first), else one minimisation.
    """
    t_clock = time.perf_counter()
    thickness = _check_thickness(thickness)
    sh = shell if shell is not None else Shell(flat_mesh, thickness, bending=bending,
                                               stretch=stretch)
    if isinstance(target, ActivationResult):
        target = target.positions
    sh.set_positions(target)
    A = sh.cell_metric()
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] ** 2
    nbad = sh.comm.allreduce(int(np.count_nonzero(~(det > 1e-14))), op=MPI.SUM)
    if nbad:
        raise ShellInputError(f"target has {nbad} degenerate triangles (det a ≤ 0); a target "
                              "must be an immersion of the flat mesh")
    sh.set_abar(A)
    ts = list(thickness_path) if thickness_path is not None else [thickness]
    if abs(ts[-1] - thickness) > 1e-15:
        ts.append(thickness)
    for t in ts:
        _check_thickness(t)

    opt = MinimiseOptions(method=method, max_it=max_it, gtol=gtol, rtol=rtol)
    tvals = np.linspace(0, 1, len(ts) + 1)[1:]

    def set_param(s):
        i = int(np.argmin(np.abs(tvals - s)))
        sh.set_thickness(ts[i] if s > 0 else ts[0])

    return _run_path(sh, set_param, False, t_clock, dict(t_values=list(tvals)), opt)


@dataclass
class DesignCheck:
    """A design checked by simulation (Figs 6–7, rows 2 and 3): ``relaxed`` the bend relaxation
    of the target on the sheet, ``activated`` the activation of the sheet's λ, ``distance``
    their RMS/max node distance after rigid alignment, ``relax_to_target`` the relaxation's
    distance to the target itself, ``size`` the relaxed shape's largest extent (for relative
    figures)."""

    relaxed: ActivationResult
    activated: ActivationResult
    distance: dict
    relax_to_target: dict
    size: float

    @property
    def converged(self) -> bool:
        return bool(self.relaxed.converged and self.activated.converged)

    def summary(self) -> dict:
        """Both solves and the distances, absolute and relative to ``size``."""
        return {"converged": self.converged, "relax": self.relaxed.summary(),
                "activate": self.activated.summary(), "size": self.size,
                "rms_activation_to_relaxation": self.distance["rms"] / self.size,
                "max_activation_to_relaxation": self.distance["max"] / self.size,
                "rms_relaxation_to_target": self.relax_to_target["rms"] / self.size,
                "distance": self.distance, "relax_to_target": self.relax_to_target}


def check_design(sheet, nu, thickness, *, allow_reflection: bool = False,
                 relax_kw: dict | None = None, **activate_kw) -> DesignCheck:
    """Simulate a design: relax the target on ``sheet`` (an :class:`inverse.FlatSheet`) and
    activate the sheet's λ pattern (``activate_kw`` go to :func:`activate`, e.g. a
    ``perturbation`` sign that biases the bending direction, or a ``start`` and ``lam_path``),
    then compare the two after rigid alignment (a reflection allowed only with
    ``allow_reflection``: a twister and its mirror image are different shapes). Collective."""
    from . import analysis

    comm = sheet.mesh.comm
    relaxed = relax(sheet.mesh, sheet.target_of, thickness, **(relax_kw or {}))
    activated = activate(sheet.mesh, sheet.director, nu, sheet.lam, thickness, **activate_kw)
    d = analysis.distance(activated.positions, relaxed.positions, comm,
                          allow_reflection=allow_reflection)
    to_target = analysis.distance(relaxed.positions, sheet.target_of(relaxed.reference), comm,
                                  allow_reflection=False)
    size = float(np.ptp(np.vstack(comm.allgather(relaxed.positions)), axis=0).max())
    return DesignCheck(relaxed, activated, d, to_target, size)


def stretch_energy_fraction(result: ActivationResult) -> float:
    """E_stretch / (E_stretch + E_bend) of a result: small when the state is near-isometric."""
    return result.stretch_fraction
