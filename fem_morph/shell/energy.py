r"""Forward activation: a discrete Kirchhoff shell that dials λ from 1 to its target.

Two bending models (``Shell(bending=...)``, module default BENDING):

``"koiter"``  Koiter's shell, consistent on any triangulation:

    Π/(μ t) = ∫ {½ W_K(a, ā) + (t²/12) [tr(κ)² + tr(κ²)]} √det ā dA,   κ = ā⁻¹ (b − b̄),

    W_K = ½ [tr(ε)² + tr(ε²)],  ε = ā⁻¹a − I   (``stretch="koiter"``, the default with it),

    i.e. the standard (t/8) Q(ā⁻¹(a − ā)) + (t³/24) Q(ā⁻¹ b) of the incompressible sheet
    (Y = 3μ, ν = ½, Q(M) = 2μ[tr(M)² + tr(M²)]) per unit area of ā; ``stretch="neohookean"``
    puts W (below) in place of W_K. b_ij = n·φ,ᵢⱼ per triangle from the quadratic fitted to
    the triangle's vertices and its neighbours' opposite vertices (least squares over up to 9
    nearby nodes at the free edge): :mod:`.koiter`.
    b̄ = 0, or a programmed curvature per cell in flat coordinates (``programmed_curvature``,
    ``activate(..., bbar=B)``; docs/shape.md).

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
t/2 here (docs/shell.md).

Every integrand is piecewise constant for P1 positions, so quadrature degree 0 is exact; it
is set explicitly on every form (UFL would otherwise estimate degree ~80).

Rigid motions are removed by six Dirichlet pins at three nodes (A, the node nearest the sheet's
centroid, fully fixed; B, a node a distance d along +x from A: its y and z; C, d along +y: its
z). Any configuration is congruent to one satisfying these pins, so they do not change the
equilibrium shape; they fix where it sits (the plane of A, B, C stays horizontal). They do set
the Hessian's softest direction: a rotation about A held only at B and C costs the strain of
moving one node by d·θ, so with pins a few h apart (the former d = 2h) its stiffness falls like
h² while the stretch its linearisation makes (∝ θ⁴) does not, and Newton walks the rotation's
curved valley in many short steps on fine meshes. d = PIN_SPAN × √(area/π), the same physical
points on every level of mesh sequencing (docs/shell.md "Where the sheet is pinned"). Use :func:`analysis.axis_frame` to
orient a surface of revolution for plotting.

The activation strategy — the λ path, thickness path, mesh sequencing, branches, saddle
restarts — is :mod:`.activation`'s (``shell.activate``), which builds on this module; moving
fields between meshes is :mod:`transfer`'s. Options are frozen dataclasses composed with
:class:`minimise.MinimiseOptions` (:class:`RelaxOptions` here), keywords taken at the public
entry points only (:func:`options_of`).
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from numbers import Real

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat, meshing
from ..errors import InputError
from ..metric import W_membrane, check_lam
from ..minimise import EnergyProblem, MinimiseError, MinimiseOptions, follow_path
from ..transfer import NodalShape
from .koiter import (
    PATCH_FOLD,
    PatchBending,
    PatchEnergyProblem,
    koiter_bending_density,
    koiter_stretch_density,
)

C_BEND = 2.0 / 9.0  # c_b: hinge-bending constant matching Koiter's (1 − ν_b) part (see above)
BENDINGS = ("koiter", "hinge")
STRETCHES = ("koiter", "neohookean")
BENDING = "koiter"  # the default bending model of Shell / activate / relax (docs/shell.md)
QUAD_DEGREE = 0  # exact for P1 positions (all integrands piecewise constant)
# the pins B and C sit PIN_SPAN × √(area/π) from A (at least 2h; docs/shell.md "Where the sheet
# is pinned": at 18k cells the cone's finest level took 10 Newton steps with pins 2h apart, 6 with
# 0.1–0.6 of the radius)
PIN_SPAN = 0.2


class ShellInputError(InputError):
    """Bad input to the forward shell (t ≤ 0, a λ field of the wrong size or ≤ 0, ...)."""


# ----------------------------------------------------------------------------- results
@dataclass
class ActivationResult:
    """Result of :func:`activate` or :func:`relax`.

    ``positions``: (n_owned, 3) positions of the nodes owned by this rank, ``reference`` their
    flat (x, y); ``t_reached`` the path parameter of the last good state (1 = target);
    ``states``: [(t, positions (n_owned, 3))] if kept (t = 0 is the perturbed start);
    ``steps``: one dict per accepted step; energies in units of μ (Π itself, not Π/(μt));
    ``cell_vertices`` the flat vertices (n_cells, 3, 2) of the owned cells, ``n_nodes`` and
    ``n_cells`` the global counts (taken from ``shell`` when not given).

    ``shell``: the :class:`Shell` the result was computed on, in its final state (to write
    fields on its mesh, continue on it, or reuse its compiled forms), released
    (:meth:`Shell.release`) but holding its matrices and vectors. :meth:`close` (or ``with``
    the result) drops it; the data fields stay.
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
    shell: Shell = None
    branches: dict = field(default_factory=dict)  # activate(branches=2): the two paths' Π
    levels: list = field(default_factory=list)    # mesh sequencing: one dict per level
    fallback: str = ""                            # why the whole path ran after sequencing
    negative_curvature: int | None = None         # the saddle check's count, if it ran
    design: tuple | None = None                   # activate: (director, nu) of the sheet
    keep_factor: bool = False                     # activate(keep_factor=True): factor kept
    input_positions: np.ndarray | None = None     # array input: positions in input order
    cell_vertices: np.ndarray | None = None
    n_nodes: int | None = None
    n_cells: int | None = None

    def __post_init__(self):
        if self.shell is not None:
            if self.cell_vertices is None:
                self.cell_vertices = self.shell.cell_vertices()
            if self.n_nodes is None:
                self.n_nodes = self.shell.n_nodes_global
            if self.n_cells is None:
                self.n_cells = self.shell.n_cells_global

    def nodal_shape(self, positions=None):
        """The shape as arrays (:class:`transfer.NodalShape`; ``positions`` replaces the
        result's own, e.g. a kept state)."""
        if self.cell_vertices is None:
            raise ShellInputError("the result has no cells (made without a shell)")
        P = self.positions if positions is None else positions
        return NodalShape(self.reference.copy(), np.asarray(P, float), self.cell_vertices.copy())

    def close(self) -> None:
        """Drop the result's :class:`Shell` after releasing it (:meth:`Shell.release`): its
        PETSc matrices and vectors are freed with it (petsc4py's collective clean-up runs on
        the next release or minimisation on the same communicator). ``shell`` is None after;
        the data fields stay. Collective."""
        if self.shell is not None:
            sh, self.shell = self.shell, None
            sh.release()

    def __enter__(self) -> ActivationResult:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def resolve(self, lam=None, thickness=None, bbar=None,
                options: MinimiseOptions | None = None, predict: bool = True):
        """Re-solve the activated state in place after a change of the design: ``lam`` (a
        number, one value per owned cell or a callable λ(xy), as in :func:`activate`),
        ``thickness``, ``bbar`` (Koiter with programmed curvature: per owned cell or
        callable, the dial at its end, b̄(1)); Newton (``options``, default the activation's
        max_it 100, gtol 1e-10, rtol 1e-8) from the current state on the same mesh, so a
        small change converges in a few steps on the same branch. The Shell's direct solver
        is reused: with ``activate(..., keep_factor=True)`` the symbolic analysis of the
        activation's last factorisation serves every re-solve, otherwise the first re-solve
        analyses again and the later ones reuse it. ``predict`` (default): where the Shell
        still holds a factorisation (``keep_factor=True``, or a re-solve before), Newton starts
        from the Euler step of the equilibrium along the change, w − H⁻¹[g(w; new) −
        g(w; old)] with that factor (:func:`predict_step`: one solve, no factorisation; H the
        Hessian of the last factorisation, at or next to w), kept when it lowers the energy.
        The result's positions, energies and ``iterations`` (of this re-solve) are updated;
        returns the :class:`minimise.MinimiseResult`. Collective."""
        from ..metric import abar  # (metric ← shell would be circular at import)
        from ..minimise import minimise
        sh = self.shell
        if sh is None:
            raise ShellInputError("the result has no Shell (closed): nothing to re-solve")
        # the change, validated before anything is set or allocated
        new_abar = new_bbar = new_t = None
        if lam is not None:
            if self.design is None:
                raise ShellInputError("this result has no design (director, ν) to change λ "
                                      "of; give a result of shell.activate")
            director, nu = self.design
            new_abar = abar(cell_psi(director, sh), cell_lambda(lam, sh.centroids, sh.comm), nu)
        if bbar is not None:
            if sh.bbar_fn is None:
                raise ShellInputError("this result's Shell has no programmed curvature to "
                                      "change; activate with bbar= to re-solve with a new one")
            new_bbar = cell_bbar(bbar, sh.centroids, sh.comm)
        if thickness is not None:
            new_t = check_thickness(thickness)
        opt = options or MinimiseOptions(gtol=1e-10, rtol=1e-8)
        g0 = None
        if predict and any(v is not None for v in (lam, thickness, bbar)) \
                and sh.problem.has_factor():
            g0 = sh.problem.b.duplicate()
            sh.problem.gradient(g0)  # under the design before the change
        if new_abar is not None:
            sh.set_abar(new_abar)
        if new_bbar is not None:
            sh.set_bbar(new_bbar)
        if new_t is not None:
            sh.set_thickness(new_t)
        t0 = time.perf_counter()
        predicted = False
        if g0 is not None:
            try:
                predicted = predict_step(sh.problem, g0)
            finally:
                g0.destroy()
        r = minimise(sh.problem, opt)
        self.positions = sh.positions()
        es, eb = sh.energies()
        self.stretch_energy, self.bend_energy, self.energy = es, eb, es + eb
        self.converged, self.iterations = r.converged, r.iterations
        self.time = time.perf_counter() - t0
        self.reason = f"re-solved{' from the predicted state' if predicted else ''}: {r.reason}"
        return r

    @property
    def stretch_fraction(self) -> float:
        tot = self.stretch_energy + self.bend_energy
        return self.stretch_energy / tot if tot > 0 else 0.0

    def summary(self) -> dict:
        return {"converged": self.converged, "reason": self.reason, "t_reached": self.t_reached,
                "n_steps": len(self.steps), "n_failed": self.n_failed,
                "iterations": self.iterations, "time_s": self.time, "energy": self.energy,
                "stretch_energy": self.stretch_energy, "bend_energy": self.bend_energy,
                "n_nodes": self.n_nodes, "n_cells": self.n_cells,
                **({"branches": self.branches} if self.branches else {})}


# ----------------------------------------------------------------------------- the shell
def check_thickness(t) -> float:
    if isinstance(t, bool) or not isinstance(t, (Real, np.floating)) or not math.isfinite(t) \
            or t <= 0:
        raise ShellInputError(f"thickness t must be a finite number > 0; got {t!r}")
    return float(t)


class Shell:
    """The discrete shell on one flat mesh: unknown φ ∈ P1³, per-cell ā, thickness Constant;
    energy, gradient and Hessian compiled once (:class:`minimise.EnergyProblem`).

    ``flat_mesh``: a :class:`meshing.Sheet` or a bare dolfinx mesh (:func:`meshing.as_sheet`);
    ``self.sheet`` is that sheet, ``self.mesh`` its dolfinx mesh. ``pin_distance`` (None): d =
    PIN_SPAN × √(area/π), at least twice the sheet's h (for a sheet of unknown h, √(2 × the mean
    cell area)); where a pin's point A + (d, 0) or A + (0, d) is not on the sheet (no node within
    max(d/4, h) of it) d is halved, down to 2h.
    ``programmed_curvature``: the Koiter bending measures κ = ā⁻¹(b − b̄) with b̄ per cell
    (:meth:`set_bbar`, zero until set; docs/shape.md); without it the forms have no b̄ at all.
    ``out_of_core``: the Newton steps' LDLᵀ factors are kept in files, not in memory
    (:class:`minimise.EnergyProblem`)."""

    def __init__(self, flat_mesh, thickness: float, quadrature_degree: int = QUAD_DEGREE,
                 pin_distance: float | None = None, bend_lengths: str = "programmed",
                 bending: str | None = None, stretch: str | None = None,
                 programmed_curvature: bool = False, out_of_core: bool = False):
        self.sheet = meshing.as_sheet(flat_mesh)
        flat_mesh = self.sheet.mesh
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
        if programmed_curvature and bending != "koiter":
            raise ShellInputError("a programmed curvature b̄ needs bending='koiter' (the hinge "
                                  "model's normal jumps have no second fundamental form to "
                                  "compare with b̄)")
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
        self.t = dolfinx.fem.Constant(flat_mesh, PETSc.ScalarType(check_thickness(thickness)))
        self.bbar_fn = [dolfinx.fem.Function(self.Q, name=n) for n in ("bbar11", "bbar12",
                                                                        "bbar22")] \
            if programmed_curvature else None
        self.n_cells = compat.owned_cells(flat_mesh)
        self.n_cells_global = self.comm.allreduce(self.n_cells, op=MPI.SUM)
        imap = self.V.dofmap.index_map
        self.n_nodes = imap.size_local
        self.n_nodes_global = imap.size_global
        self.X = self.V.tabulate_dof_coordinates()[:, :2].copy()  # flat (x, y), incl. ghosts
        self.cell_dofs = compat.cell_dofs(self.V)  # node (block) dofs per cell
        self._dg0 = compat.cell_dofs(self.Q)[: self.n_cells, 0]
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
        self._refresh_pins()
        bcs = [b for b, _, _ in self._pins]
        if bending == "koiter":
            self._build_koiter_forms(quadrature_degree)
            self.problem = PatchEnergyProblem(self.stretch_form, self.bend_form, self.w,
                                              self.patches, bcs=bcs, admissible=self.admissible,
                                              on_state=self._refresh_pins,
                                              out_of_core=out_of_core)
        else:
            self._build_forms(quadrature_degree)
            self.problem = EnergyProblem(self.energy_form, self.w, bcs=bcs,
                                         admissible=self.admissible,
                                         on_state=self._refresh_pins, out_of_core=out_of_core)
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

            Π/(μt) = ∫ {½ W(a, ā) + (t²/12) [tr(κ)² + tr(κ²)]} √det ā dA,  κ = ā⁻¹ (b − b̄),

        b from the quadratic patch of each triangle (:mod:`.koiter`), in the flat
        coordinates (x, y) like ā; b̄ = 0 unless ``programmed_curvature``."""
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
        if self.bbar_fn is not None:
            c11, c12, c22 = self.bbar_fn
            b = b - ufl.as_matrix([[c11, c12], [c12, c22]])
        if self.stretch == "koiter":
            self.stretch_form = 0.5 * koiter_stretch_density(a, abar_) * area * dx
        else:
            self.stretch_form = 0.5 * W_membrane(a, abar_) * area * dx
        self.bend_form = self.t**2 / 12.0 * koiter_bending_density(b, abar_) * area * dx
        self.energy_form = None  # two forms (of φ and of the patch field), see PatchEnergyProblem
        self._Es = compat.form(self.stretch_form)
        self._Eb = compat.form(self.bend_form)

    def _make_pins(self, pin_distance):
        """Six pins at nodes A (x, y, z) nearest the centroid, B (y, z) and C (z) a distance d
        from A along +x and +y (see ``pin_distance`` in the class docstring)."""
        own = self.X[: self.n_nodes]
        c = self.comm.allreduce(own.sum(axis=0), op=MPI.SUM) / self.n_nodes_global

        def nearest(p):
            d = np.hypot(own[:, 0] - p[0], own[:, 1] - p[1]) if len(own) else np.array([np.inf])
            i = int(np.argmin(d))
            # ties broken by the coordinates, not the rank: the same node on any partition
            best = (round(float(d[i]), 12), tuple(own[i]) if len(own) else (np.inf, np.inf))
            return min(self.comm.allgather(best))[1]

        A = nearest(c)
        if pin_distance is None:
            area = self.comm.allreduce(self._flat_area2.sum() / 2, op=MPI.SUM)
            h = self.sheet.h
            if h is None:
                h = math.sqrt(2 * area / self.n_cells_global)
            d = max(PIN_SPAN * math.sqrt(area / math.pi), 2.0 * h)
            while True:
                B = nearest((A[0] + d, A[1]))
                C = nearest((A[0], A[1] + d))
                off = max(math.hypot(B[0] - A[0] - d, B[1] - A[1]),
                          math.hypot(C[0] - A[0], C[1] - A[1] - d))
                if off <= max(d / 4, h) or d <= 2.0 * h:
                    break
                d = max(d / 2, 2.0 * h)
        else:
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
        return pins

    def _refresh_pins(self):
        """Pin values := the current positions of the pinned dofs: after every change of w
        from outside a Newton step (:meth:`set_positions`, and the problem's ``set_state``
        through its ``on_state``). The pins only remove rigid motions; with values of another
        state (e.g. a state restored after a second path on this Shell) the gradient and the
        Newton step would pull the pinned nodes to that state's places, so that an equilibrium
        set back on the Shell would no longer be one."""
        for _bc, val, (dofs, _i) in getattr(self, "_pins", []):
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

    def set_bbar(self, B) -> None:
        """b̄ per owned cell, (n_cells, 2, 2) symmetric, in flat coordinates (a Shell built with
        ``programmed_curvature``; :func:`cell_bbar` checks a user's input)."""
        if self.bbar_fn is None:
            raise ShellInputError("this Shell has no programmed curvature; build it with "
                                  "Shell(..., programmed_curvature=True)")
        B = np.asarray(B, float)
        for f, (i, j) in zip(self.bbar_fn, ((0, 0), (0, 1), (1, 1))):
            f.x.array[self._dg0] = B[:, i, j]
            f.x.scatter_forward()

    def cell_second_form(self) -> np.ndarray:
        """b_ij = n·φ,ᵢⱼ per owned cell (n_cells, 2, 2) of the current positions, from the
        patch operators the Koiter energy uses (flat coordinates)."""
        if self.bending != "koiter":
            raise ShellInputError("the second fundamental form per cell is the Koiter model's")
        self.patches.update(self.w)
        q = self.patches.q.x.array.reshape(-1, 15)[self._dg0]
        g1, g2, h11, h12, h22 = (q[:, 3 * j: 3 * j + 3] for j in range(5))
        n = np.cross(g1, g2)
        n /= np.linalg.norm(n, axis=1)[:, None]
        b11, b12, b22 = (np.sum(n * h, axis=1) for h in (h11, h12, h22))
        return np.stack([np.stack([b11, b12], -1), np.stack([b12, b22], -1)], -2)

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

    def nodal_shape(self, positions=None):
        """The current shape (or ``positions``, (n_owned, 3)) as arrays of the owned nodes and
        cells (:class:`transfer.NodalShape`)."""
        P = self.positions() if positions is None else np.asarray(positions, float)
        return NodalShape(self.X[: self.n_nodes].copy(), P, self.cell_vertices())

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
        """None, or a message when a triangle is degenerate (det a ≤ 0 relative to flat) or,
        with Koiter bending, a patch is folded (its fitted tangents span less than
        koiter.PATCH_FOLD of the triangle's area element √det a, where the patch normal and
        with it the bending energy are ill-defined: docs/shell.md "Folded patches")."""
        P = w.x.array.reshape(-1, 3)[self.cell_dofs[: self.n_cells]]
        cr = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
        ratio = np.linalg.norm(cr, axis=1) / self._flat_area2  # √det a
        bad = np.array([np.count_nonzero(~(ratio > 1e-8)), 0])
        if self.bending == "koiter":
            bad[1] = np.count_nonzero(~(self.patches.tangent_area(w) > PATCH_FOLD * ratio))
        bad = self.comm.allreduce(bad, op=MPI.SUM)
        if bad[0]:
            return f"{bad[0]} degenerate triangles (det a ≤ 0)"
        return None if bad[1] == 0 else f"{bad[1]} folded patches (bending normal ill-defined)"

    def energies(self) -> tuple[float, float]:
        """(stretch, bend) energies in units of μ (Π, not Π/(μt))."""
        t = float(self.t.value)
        if self.bending == "koiter":
            self.patches.update(self.w)
        es = self.comm.allreduce(dolfinx.fem.assemble_scalar(self._Es), op=MPI.SUM)
        eb = self.comm.allreduce(dolfinx.fem.assemble_scalar(self._Eb), op=MPI.SUM)
        return t * es, t * eb

    def set_thickness(self, t) -> None:
        self.t.value = check_thickness(t)

    def release(self) -> None:
        """Free the solver state kept between solves: the direct solver's factor (reused along
        a path; the next solve makes it again) and the condensed matrices, then the PETSc
        objects petsc4py parked (:meth:`minimise.EnergyProblem.release`). The forward shell
        frees PETSc objects here only. Collective."""
        self.problem.release()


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


def cell_lambda(lam, xy, comm, what="λ"):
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


BBAR_SYM_RTOL = 1e-12  # a (cells, 2, 2) b̄ must be symmetric to this relative accuracy


def cell_bbar(bbar, xy, comm) -> np.ndarray:
    """b̄ per owned cell (n, 2, 2) from an array (n, 3) of rows (xx, xy, yy) as MorphoShell's
    ``bbar_info``, an array (n, 2, 2) (symmetric), or a callable b̄(xy) of centroids returning
    either; checked on every rank (shape, finite values, symmetry)."""
    n_cells = len(xy)

    def values():
        B = np.asarray(bbar(xy.copy()) if callable(bbar) else bbar, float)
        if B.shape == (n_cells, 3):
            B = np.stack([B[:, :2], B[:, 1:]], axis=1)  # rows (xx, xy), (xy, yy)
        elif B.shape == (n_cells, 2, 2):
            asym = np.abs(B[:, 0, 1] - B[:, 1, 0])
            scale = np.maximum(np.abs(B).reshape(n_cells, 4).max(axis=1, initial=0.0), 1e-300)
            bad = np.flatnonzero(asym > BBAR_SYM_RTOL * scale)
            if len(bad):
                raise ShellInputError(f"b̄ must be symmetric; cell {bad[0]} has b̄_xy = "
                                      f"{B[bad[0], 0, 1]:.6g}, b̄_yx = {B[bad[0], 1, 0]:.6g}")
        else:
            raise ShellInputError(f"b̄ must have shape (cells, 3) as (xx, xy, yy) or (cells, 2, "
                                  f"2), one per owned cell ({n_cells} on rank {comm.rank}); got "
                                  f"{B.shape}")
        if not np.all(np.isfinite(B)):
            raise ShellInputError("b̄ contains non-finite values")
        return B

    return _on_every_rank(values, comm)


def cell_psi(director, shell):
    if getattr(director, "cell_values", None) is not None:
        v = np.asarray(director.cell_values, float)
        if v.shape != (shell.n_cells,):
            raise ShellInputError(f"per-cell director has {v.size} values; need {shell.n_cells}")
        return v
    return _on_every_rank(lambda: director.psi(shell.centroids), shell.comm)


def tangent_predict(problem, set_param: Callable, t: float) -> bool:
    """The Euler predictor of a path step: from an equilibrium w at the parameter set now
    (g(w) = 0), w + Δt dw/dt with dw/dt = −H⁻¹ ∂g/∂t, i.e. w − H⁻¹ [g(w; t) − g(w; t_now)]
    with H the Hessian at w (one factorisation); the parameter is left at t. Kept only when H
    has no negative pivot and the predicted state is admissible with a finite energy lower
    than w's at t (:func:`predict_step`); else the state stays w and False is returned."""
    g0 = problem.b.duplicate()
    try:
        problem.gradient(g0)
        problem.hessian(problem.A)
        try:
            n_neg = problem.factorise(problem.A)
        except MinimiseError:
            n_neg = None
        set_param(t)
        return n_neg == 0 and predict_step(problem, g0)
    finally:
        g0.destroy()


def predict_step(problem, g0: PETSc.Vec) -> bool:
    """The state w − H⁻¹ [g(w) − g0] from the current state w, ``g0`` its gradient under the
    parameters before a change (the problem's energy now has the changed parameters), H⁻¹ by the
    factorisation the problem holds (:meth:`minimise.EnergyProblem.solve_factorised`): the
    Euler step of the equilibrium along the change, first-order exact in it when w was an
    equilibrium and H its Hessian. Kept only when admissible with a finite energy lower than
    w's; else the state stays w and False is returned. Collective."""
    x = problem.state_vector()
    g1, d = problem.b.duplicate(), problem.b.duplicate()
    try:
        problem.gradient(g1)
        g1.axpy(-1.0, g0)
        if not problem.solve_factorised(g1, d):
            return False
        e0 = problem.energy()
        d.aypx(-1.0, x)  # d := x − d, the predicted state
        problem.set_state(d)
        e1 = problem.energy()
        if math.isfinite(e1) and e1 < e0:
            return True
        problem.set_state(x)
        return False
    finally:
        for v in (x, g1, d):
            v.destroy()


def run_path(sh: Shell, set_param: Callable, keep_states: bool, t0: float, path_kw: dict,
             opt: MinimiseOptions, predictor: bool = False,
             inner_opt: MinimiseOptions | None = None,
             settle: Callable | None = None) -> ActivationResult:
    """Follow ``set_param(t)``, t: 0 → 1, on ``sh`` (:func:`minimise.follow_path` with the step
    control ``path_kw``; ``predictor``: "tangent" (or True) the Euler tangent of the last
    accepted state (:func:`tangent_predict`), "secant" the secant of the last two, False none,
    starts each step; ``inner_opt``: the Newton options of the steps before t = 1; ``settle``:
    :func:`minimise.follow_path`'s, run on each converged step before it is accepted; a step it
    moves off a saddle starts the predictor anew, with the tangent), the clock started at
    ``t0``; every accepted state kept if ``keep_states``."""
    states = [(0.0, sh.positions())] if keep_states else []
    inner = path_kw.pop("on_step", None)
    hist = []  # the last two accepted (t, local state) for the secant predictor
    settled = [False]  # the step's state was moved by ``settle`` (off a saddle)

    def settle_step(t, res):
        out = settle(t, res)
        settled[0] = out is not res and out.converged  # (a failed step moves nothing kept)
        return out

    def on_step(t, res):
        if settled[0]:  # no secant across the jump off a saddle: the tangent starts anew
            hist.clear()
            settled[0] = False
        hist.append((t, sh.w.x.array.copy()))
        del hist[:-2]
        if keep_states:
            states.append((t, sh.positions()))
        if inner is not None:
            inner(t, res)

    kind = "auto" if predictor is True else predictor

    def set_and_predict(t):
        tangent = kind == "tangent" or (kind == "auto" and len(hist) == 1)
        if tangent and hist and t > hist[-1][0] + 1e-14:
            set_param(hist[-1][0])
            if tangent_predict(sh.problem, set_param, t):
                return
        set_param(t)
        if kind in ("secant", "auto") and len(hist) == 2 and t > hist[-1][0] + 1e-14:
            (ta, wa), (tb, wb) = hist
            sh.w.x.array[:] = wb + (t - tb) / (tb - ta) * (wb - wa)

    path = follow_path(sh.problem, set_and_predict, t_end=1.0, options=opt, on_step=on_step,
                       inner_options=inner_opt, settle=settle and settle_step, **path_kw)
    es, eb = sh.energies()
    steps = [{"t": s.t, "iterations": s.result.iterations, "method": s.result.method,
              "time_s": s.result.time, "energy": s.result.energy,
              "linear_solver": s.result.linear_solver,
              "linear_iterations": s.result.linear_iterations} for s in path.steps]
    return ActivationResult(path.converged, path.reason, sh.positions(), sh.X[: sh.n_nodes].copy(),
                            path.t_reached, steps, path.n_failed, path.iterations,
                            time.perf_counter() - t0, es + eb, es, eb, states, sh)


# ----------------------------------------------------------------------------- options
def options_of(cls, options, kw: dict):
    """``options`` (an instance of the frozen options dataclass ``cls``, or its defaults) with
    the keywords ``kw`` of a public entry point applied: a field of ``cls``, or a field of its
    Newton options ``cls.minimise`` (:class:`minimise.MinimiseOptions`: ``method``, ``max_it``,
    ``gtol``, ...). An unknown key is an error naming it and the known ones. ``dt`` is the
    damped-dynamics time step alone: give it inside ``minimise=MinimiseOptions(...)``; the
    step of a path in t is ``step``/``step_min``/``step_max``."""
    if options is not None and not isinstance(options, cls):
        raise ShellInputError(f"options must be a {cls.__name__}; got {type(options).__name__}")
    opt = options if options is not None else cls()
    own = {f.name for f in dataclasses.fields(cls)}
    newton = {f.name for f in dataclasses.fields(MinimiseOptions)} - {"dt"}
    renamed = {"dt": "step", "dt_min": "step_min", "dt_max": "step_max"}
    bad = sorted(set(kw) - own - newton)
    if bad:
        hints = [f"{k} (the path step is {renamed[k]!r}; the damped-dynamics dt goes in "
                 "minimise=MinimiseOptions(dt=...))" for k in bad if k in renamed]
        raise ShellInputError(f"unknown {cls.__name__} option(s) {bad}"
                              + (f": {'; '.join(hints)}" if hints else "")
                              + f"; known: {sorted(own)} and the Newton options "
                                f"{sorted(newton)}")
    mine = {k: v for k, v in kw.items() if k in own}
    sub = {k: v for k, v in kw.items() if k not in own}
    if sub:
        mine["minimise"] = mine.get("minimise", opt.minimise).but(**sub)
    return dataclasses.replace(opt, **mine)


@dataclass(frozen=True)
class RelaxOptions:
    """How :func:`relax` relaxes a target (defaults in brackets): ``thickness_path``
    thicknesses to relax through in turn (stiffer first), ending at the thickness, else one
    minimisation [None]; the model ``bending`` and ``stretch`` [BENDING and its
    stretch]; ``minimise`` the Newton solves [method "auto", max_it 200, gtol 1e-9, rtol
    1e-9, the rest MinimiseOptions' defaults]: a relaxation can move far from the target (the
    six-lobe twister of Fig S2 at 700 cells takes 84 iterations with Koiter bending)."""

    thickness_path: list | None = None
    bending: str | None = None
    stretch: str | None = None
    minimise: MinimiseOptions = field(
        default_factory=lambda: MinimiseOptions(max_it=200, gtol=1e-9, rtol=1e-9))

    def __post_init__(self):
        if not isinstance(self.minimise, MinimiseOptions):
            raise ShellInputError(f"minimise must be a MinimiseOptions; got "
                                  f"{type(self.minimise).__name__}")


def relax(flat_mesh, target, thickness, options: RelaxOptions | None = None, *,
          shell: Shell | None = None, **kw) -> ActivationResult:
    """Bend relaxation of a target surface (Figs 6–7, row 2): program the target's own metric
    (ā := the metric of the P1 target, per cell) and relax from the target to the nearest
    bend-minimising isometry. ``flat_mesh``: a :class:`meshing.Sheet` or a dolfinx mesh.

    ``target``: a map R(xy (n, 2)) → (n, 3) of the flat mesh's nodes, an (n_owned, 3) array of
    node positions, or an :class:`ActivationResult` on the same mesh. ``options``
    (:class:`RelaxOptions`), and any of its fields or of its Newton options as keywords
    (``relax(..., max_it=300, thickness_path=[0.03])``), say how; ``shell`` reuses a built
    :class:`Shell` of ``flat_mesh``.
    """
    opt = options_of(RelaxOptions, options, kw)
    t_clock = time.perf_counter()
    thickness = check_thickness(thickness)
    sh = shell if shell is not None else Shell(flat_mesh, thickness, bending=opt.bending,
                                               stretch=opt.stretch)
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
    ts = list(opt.thickness_path) if opt.thickness_path is not None else [thickness]
    if abs(ts[-1] - thickness) > 1e-15:
        ts.append(thickness)
    for t in ts:
        check_thickness(t)

    tvals = np.linspace(0, 1, len(ts) + 1)[1:]

    def set_param(s):
        i = int(np.argmin(np.abs(tvals - s)))
        sh.set_thickness(ts[i] if s > 0 else ts[0])

    res = run_path(sh, set_param, False, t_clock, dict(t_values=list(tvals)), opt.minimise)
    sh.release()  # the factor is reused along the path, not kept after it
    return res

