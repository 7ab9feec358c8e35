"""The director inverse problem: fixed λ, unknown director (paper Sec 8, "n-inverse problem").

Given a target surface (a triangle mesh in 3D), a fixed activation λ (a number, one value per
owned cell, or a function of the target position) and ν, find flat positions u = (x, y) ∈ CG1
and a director field on the target mesh minimising

    Π = ∫_T ( W_s(∇u ∇uᵀ, ā(Q, λ, ν)) + κ (|q|² − 1)² ) dA + (Γ/4) Σ_F |q⁺ − q⁻|² |F|/d_F
        [ + pin penalty ]

with W_s the stretch density of eq. W_s and ā the programmed metric of eq. nematic metric.
The director is the nematic double angle q ∈ DG0 (two components per cell), Q = q/|q| =
(cos 2ψ, sin 2ψ): ψ and ψ + π are the same director and the same q, so the unknowns never see
the π jump of a line field. In terms of Q,

    ā = ½(λ² + λ^(−2ν)) I + ½(λ² − λ^(−2ν)) [[Q₁, Q₂], [Q₂, −Q₁]],

identical to λ² n⊗n + λ^(−2ν) n⊥⊗n⊥ for n = (cos ψ, sin ψ). W_s sees only Q, so |q| is fixed by
the penalty κ(|q|² − 1)² alone (κ = ``KAPPA``). The facet sum is the discrete Dirichlet energy
∫|∇q|² of a piecewise-constant field (d_F the distance of the centroids of the two cells of
facet F); for |q| = 1 the regulariser is Γ|∇ψ|², the director's counterpart of the λ-inverse's
tie-breaker W_r; near a defect of the director (a cone point of the target) Γ is weighted
down (:class:`DirectorProblem`, ``defects``). ψ is the angle of n to the x axis of the flat
plane (the plane of u), one value per target cell (the material). Other representations of the director are available and
compared in docs/director.md (:class:`DirectorProblem`).

The rigid motions of the flat plane are zero modes: translations of u, and a rotation of u by φ
together with ψ → ψ + φ; they are removed as in the λ-inverse (fixing the fewest dofs of u).
Minimisation, saddle checks, mesh sequencing and the verdict ``solved``
(:class:`inverse.SolvedCriteria`) are the strategy's shared with the λ-inverse
(:class:`.strategy.InverseStrategy`); admissible means no folded flat triangle.

The start: u = the target's reference coordinates (or the best-fit plane projection), and, by
default, the director read off that flattening: at a solution C = ∇u∇uᵀ = ā⁻¹ (W_s = 0 iff
M = I, eq. bulky_inverse_condition), so n is the eigenvector of C whose eigenvalue is λ⁻² — the
larger one when λ < 1 (λ² < λ^(−2ν) for ν > −1), the smaller one when λ > 1.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat, directors, meshing, metric, targets
from ..directors import Director
from ..io import cell_function
from ..minimise import EnergyProblem, MinimiseOptions, releasing
from .common import InverseInputError, InverseOptions, Pin, SolvedCriteria, ws_statistics
from .strategy import InverseStrategy

KAPPA = 1.0          # stiffness of the magnitude penalty κ(|q|² − 1)²
Q_FLOOR = 1e-24      # |q|² + Q_FLOOR under the square root of Q = q/|q| (a zero of q is finite)
CONE_DEFICIT = 0.05  # |angle defect| (rad) of a target vertex that marks a cone point
DEFECT_CELLS = 10.0  # default radius of a defect's neighbourhood, in mean edge lengths
DEFECT_WEIGHT = 1e-3  # the weight of Γ within that neighbourhood
DEFECT_CONTINUATION = (1e-1, 1e-2)  # weights tried first when a solve at DEFECT_WEIGHT fails


def mean_edge(mesh) -> float:
    """The edge length of equilateral triangles of the mesh's mean cell area."""
    n = compat.owned_cells(mesh)
    Y = mesh.geometry.x[compat.cell_geometry_nodes(mesh)[:n]]
    area = 0.5 * np.linalg.norm(np.cross(Y[:, 1] - Y[:, 0], Y[:, 2] - Y[:, 0]), axis=1)
    A, N = mesh.comm.allreduce(float(area.sum())), mesh.comm.allreduce(n)
    return math.sqrt(4 * A / (math.sqrt(3) * max(N, 1)))


def vertex_angle_defects(mesh):
    """The angle defect 2π − Σ (angles of the cells at the vertex) of every owned interior
    vertex of a triangle mesh in 3D (the discrete Gaussian curvature ∫K dA of the vertex's
    star): (positions (m, 3), defects (m,)). Collective."""
    V = compat.function_space(mesh, "CG", 1)
    n = compat.owned_cells(mesh)
    Y = mesh.geometry.x[compat.cell_geometry_nodes(mesh)[:n]]
    dofs = compat.cell_dofs(V)[:n]
    acc, flag = dolfinx.fem.Function(V), dolfinx.fem.Function(V)
    vals = np.zeros(len(acc.x.array))
    for k in range(3):
        a, b = Y[:, (k + 1) % 3] - Y[:, k], Y[:, (k + 2) % 3] - Y[:, k]
        np.add.at(vals, dofs[:, k], np.arctan2(np.linalg.norm(np.cross(a, b), axis=1),
                                               np.einsum("ij,ij->i", a, b)))
    acc.x.array[:] = vals
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    verts = dolfinx.mesh.compute_incident_entities(mesh, facets, tdim - 1, 0)
    flag.x.array[dolfinx.fem.locate_dofs_topological(V, 0, verts)] = 1.0
    for f in (acc, flag):
        f.vector.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    m = V.dofmap.index_map.size_local
    interior = flag.x.array[:m] == 0
    X = V.tabulate_dof_coordinates()[:m]
    return X[interior], 2 * math.pi - acc.x.array[:m][interior]


def cone_points(mesh, deficit: float = CONE_DEFICIT, merge: float | None = None) -> np.ndarray:
    """The target's cone points, where its Gaussian curvature is concentrated and the director
    must have a defect (the apex of a cone: angle defect 2π(1 − sin β)): the interior vertices
    whose |angle defect| exceeds ``deficit`` rad (:func:`vertex_angle_defects`; a smooth
    surface's is ∫K dA over a vertex's star, O(h²)), grouped when within ``merge`` (default 3
    mean edge lengths) of the group's largest, each group replaced by its defect-weighted
    centroid. (k, 3) on every rank, the same order on any rank count. Collective."""
    X, K = vertex_angle_defects(mesh)
    keep = np.abs(K) > deficit
    comm = mesh.comm
    X = np.concatenate(comm.allgather(X[keep])).reshape(-1, 3)
    K = np.concatenate(comm.allgather(K[keep]))
    merge = 3 * mean_edge(mesh) if merge is None else merge
    order = np.lexsort((X[:, 2], X[:, 1], X[:, 0], -np.abs(K)))
    seeds, groups = [], []
    for i in order:
        for s, g in zip(seeds, groups):
            if np.linalg.norm(X[i] - X[s]) < merge:
                g.append(i)
                break
        else:
            seeds.append(i)
            groups.append([i])
    return np.array([np.average(X[g], axis=0, weights=np.abs(K[g])) for g in groups]).reshape(
        -1, 3)


def abar_from_Q(Q1, Q2, lam, nu):
    """(ā₁₁, ā₁₂, ā₂₂) from the double angle Q = (cos 2ψ, sin 2ψ) (eq. nematic metric);
    numpy arrays or UFL expressions. Equal to :func:`metric.abar_components` at ψ."""
    l_par, l_perp = lam**2, lam ** (-2 * nu)
    s, d = 0.5 * (l_par + l_perp), 0.5 * (l_par - l_perp)
    return s + d * Q1, d * Q2, s - d * Q1


def W_s_Q(C, Q1, Q2, lam, nu):
    """W_s = tr(C ā) + (J λ^(1−ν))⁻² − 3 (eq. W_s) with ā from the double angle Q."""
    a11, a12, a22 = abar_from_Q(Q1, Q2, lam, nu)
    c11, c12, c22 = metric._entry(C, 0, 0), metric._entry(C, 0, 1), metric._entry(C, 1, 1)
    detC = c11 * c22 - c12 * metric._entry(C, 1, 0)
    return c11 * a11 + 2 * c12 * a12 + c22 * a22 + 1 / (detC * lam ** (2 * (1 - nu))) - 3


@dataclass
class DirectorResult:
    """``converged``: the minimiser reached an admissible stationary point that is not a saddle
    (and the pin, if any); ``solved``: that minimum solves the inverse problem by
    :class:`inverse.SolvedCriteria` (``reason`` names the criterion that fails). ``psi_cells``:
    the director angle ψ ∈ (−π/2, π/2] to the flat x axis per owned cell (from the cell mean of
    q); ``lam_cells`` the fixed λ; the other fields as in :class:`inverse.InverseResult`."""

    converged: bool
    reason: str
    iterations: int
    energy: float
    time: float
    psi_cells: np.ndarray
    lam_cells: np.ndarray
    ws_cells: np.ndarray
    flat_centroids: np.ndarray
    flat_positions: np.ndarray
    q_norm_cells: np.ndarray          # |q| of the cell mean of q (≈ 1 away from defects)
    stats: dict = field(default_factory=dict)
    minimiser: dict = field(default_factory=dict)
    solved: bool = False

    def director(self) -> Director:
        """ψ per owned cell as a :class:`directors.Director` (for :func:`inverse.flat_sheet`)."""
        return directors.from_cells(self.psi_cells)

    def summary(self) -> dict:
        return {"converged": self.converged, "solved": self.solved, "reason": self.reason,
                "iterations": self.iterations, "energy": self.energy, "time_s": self.time,
                "stats": self.stats, "minimiser": self.minimiser}


def _check_nu(nu) -> float:
    try:
        nu = metric.check_nu(nu)
    except metric.MetricInputError as e:
        raise InverseInputError(str(e)) from None
    if not -1 < nu <= 0.5:
        raise InverseInputError(
            f"ν must lie in (−1, ½] for the director inverse; got ν = {nu:g}" +
            (" (ν = −1 is isotropic: ā = λ² I does not depend on the director)" if nu == -1
             else ""))
    return nu


def _cell_lambda(target: targets.Target, lam) -> np.ndarray:
    """λ per owned cell from a number, an array of one value per owned cell, or a callable of
    the target positions (m, 3) -> (m,) (evaluated at the cell centroids)."""
    mesh = target.mesh
    n = compat.owned_cells(mesh)
    if callable(lam):
        Y = mesh.geometry.x[compat.cell_geometry_nodes(mesh)[:n]].mean(axis=1)
        lam = np.asarray(lam(Y), float)
        if lam.shape != (n,):
            raise InverseInputError(f"λ(position) must return one value per point, shape ({n},);"
                                    f" got {lam.shape}")
    arr = np.asarray(lam, float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InverseInputError(f"λ must be a number, a function of the target position or one "
                                f"value per owned cell ({n}); got shape {arr.shape}")
    try:
        metric.check_lam(arr, "λ")
    except metric.MetricInputError as e:
        raise InverseInputError(str(e)) from None
    n_one = mesh.comm.allreduce(int(np.sum(np.abs(np.log(arr)) < 1e-9)))
    if n_one:
        raise InverseInputError(
            f"λ = 1 in {n_one} cells: there ā = I whatever the director, which is then "
            "undetermined; the director inverse needs λ ≠ 1 in every cell")
    return arr


REPRESENTATIONS = ("vector", "angle", "vector-CG1")


def _options(options, keywords: dict) -> InverseOptions:
    """The options of a director solve (:meth:`InverseOptions.of`), refusing the λ-inverse's
    ``start`` and ``starts``: the director's start is :meth:`DirectorProblem.reset`'s and it has
    no multistart."""
    refused = sorted({"start", "starts"} & set(keywords))
    if refused:
        raise InverseInputError(f"the director inverse has no option {refused[0]!r} (its "
                                "start is DirectorProblem.reset's; it has no multistart)")
    return InverseOptions.of(options, **keywords)


class DirectorProblem(InverseStrategy):
    """Forms of the director inverse on one target mesh, compiled once (see module docstring).
    A sibling of the λ-inverse (:class:`.lam.InverseProblem`) under :class:`InverseStrategy`,
    whose rigid-mode removal, saddle-checked minimisation (``_minimise``), mesh sequencing and
    verdict (``judge``) it uses.

    ``representation`` of the director (docs/director.md compares them by measurement):
    ``"vector"`` (default) q ∈ DG0² free, Q = q/|q| in ā, |q| held by κ(|q|² − 1)², and the
    regulariser (Γ/4) Σ_F |q⁺ − q⁻|² |F|/d_F, the discrete Dirichlet energy ∫ |∇q|² of a
    piecewise-constant field (d_F the distance of the centroids of the two cells of facet F);
    ``"angle"``: ψ ∈ DG0, Q = (cos 2ψ, sin 2ψ), a unit double angle by construction with one
    unknown per cell, and the same facet term of Q, 2(1 − cos 2(ψ⁺ − ψ⁻)) per facet, which is
    π-periodic in each ψ; ``"vector-CG1"``: q ∈ CG1², Q = q/|q|, the penalty, and
    (Γ/4)|∇q|² dA.

    ``defects``: where the director has a defect, as points on the target: ``"auto"``
    (default) the target's cone points (:func:`cone_points`), None none, or an (k, 3) array.
    Within ``defect_radius`` (default ``DEFECT_CELLS`` mean edge lengths) of a defect, cells
    weigh Γ by ``DEFECT_WEIGHT`` (a facet by the mean of its two cells'): there the exact
    director sampled on the mesh is no discrete solution and the full Γ holds ψ away from the
    one that is (docs/director.md, "The director at a defect"). A solve that fails at that
    weight is started again and continued in the weight (``DEFECT_CONTINUATION``, then
    ``DEFECT_WEIGHT``, each from the previous minimum; ``stats["defect_weights"]``); with a
    defect, ``coarse="auto"`` solves directly. The defects are found on the target as built;
    :meth:`refresh_defects` after moving it."""

    def __init__(self, target: targets.Target, lam, nu: float, Gamma: float = 5e-4,
                 pin: Pin | None = None, quadrature_degree: int = 2,
                 criteria: SolvedCriteria | None = None, kappa: float = KAPPA,
                 representation: str = "vector", defects="auto", defect_radius=None):
        nu = _check_nu(nu)
        if representation not in REPRESENTATIONS:
            raise InverseInputError(f"the director representation must be one of "
                                    f"{REPRESENTATIONS}; got {representation!r}")
        self.representation = rep = representation
        try:
            Gamma = metric.check_gamma(Gamma)
        except metric.MetricInputError as e:
            raise InverseInputError(str(e)) from None
        if not (math.isfinite(kappa) and kappa > 0):
            raise InverseInputError(f"κ (kappa) must be finite and > 0; got {kappa}")
        super().__init__(target, nu, Gamma, pin, quadrature_degree, criteria)
        mesh = self.mesh
        self.director = None           # the director is an unknown here
        self.lam_values = _cell_lambda(target, lam)
        self._lam_input = lam          # for the coarse levels of mesh sequencing
        self._kappa_value = kappa
        cell = mesh.ufl_cell()
        director_element = {
            "angle": compat.element("DG", cell, 0),
            "vector": compat.element("DG", cell, 0, dim=2),
            "vector-CG1": compat.element("CG", cell, 1, dim=2)}[rep]
        W = compat.mixed_space(mesh, [compat.element("CG", cell, 1, dim=2), director_element])
        self.W = W
        self.w = dolfinx.fem.Function(W, name="u_director")
        self.kappa = dolfinx.fem.Constant(mesh, PETSc.ScalarType(kappa))
        self.lam_fn = cell_function(mesh, self.lam_values, "lambda")
        self._defects_input, self._defect_radius_input = defects, defect_radius
        self.defects, self.defect_radius = self._find_defects(defects, defect_radius)
        self.weight_fn = cell_function(mesh, self._regulariser_weight(), "Gamma_weight")
        u, d = ufl.split(self.w)
        grad_u = ufl.grad(u)                       # 2x3 tangential gradient on the target
        C = grad_u * grad_u.T                      # = F G⁻¹ Fᵀ
        if rep == "angle":
            Q = ufl.as_vector([ufl.cos(2 * d), ufl.sin(2 * d)])
            penalty = 0
        else:
            qq = ufl.dot(d, d)
            Q = d / ufl.sqrt(qq + Q_FLOOR)
            penalty = self.kappa * (qq - 1) ** 2
        # a DG0 director: C, λ and Q are constant on a cell, so is the integrand, and one
        # point integrates it exactly
        dx = ufl.dx(domain=mesh, metadata={
            "quadrature_degree": quadrature_degree if rep == "vector-CG1" else 0})
        self.Ws_expr = W_s_Q(C, Q[0], Q[1], self.lam_fn, nu)
        energy = (self.Ws_expr + penalty) * dx
        if rep == "vector-CG1":
            energy += (0.25 * self.Gamma * self.weight_fn
                       * ufl.inner(ufl.grad(d), ufl.grad(d)) * dx)
        else:
            # Σ_F |[[Q]]|² |F| / d_F, d_F = 2(|K⁺| + |K⁻|)/(3|F|) the distance of the centroids
            # of the two cells of facet F (exact for a pair of equal triangles): the discrete
            # Dirichlet energy ∫ |∇Q|² of a piecewise-constant field
            vol, fa = ufl.CellVolume(mesh), ufl.FacetArea(mesh)
            d_F = 2 * (vol("+") + vol("-")) / (3 * fa)
            jump = (Q if rep == "angle" else d)("+") - (Q if rep == "angle" else d)("-")
            dS = ufl.dS(domain=mesh, metadata={"quadrature_degree": 0})
            w_F = 0.5 * (self.weight_fn("+") + self.weight_fn("-"))
            energy += 0.25 * self.Gamma * w_F * ufl.dot(jump, jump) / d_F * dS
        if pin is not None:
            self.k_pin, pin_energy = pin.penalty(target.sheet, u)
            energy += pin_energy
        self._dx = dx
        self._cell_d = self._node_q = None  # dofs of the director (_setup_indices)
        self._setup_indices()
        self.reset()
        modes = {"tx", "ty", "rot"}
        if pin is not None:
            modes &= set(getattr(pin.curve, "symmetries", ()))
        self.bcs = self._rigid_bcs(tuple(sorted(modes)))
        self.problem = EnergyProblem(energy, self.w, bcs=self.bcs, admissible=self._admissible)
        if rep != "vector-CG1":
            self._compact_hessian()
        self._cell_forms(self.Ws_expr, dx)

    def _find_defects(self, defects, radius):
        """(defect points (k, 3) on the target, the radius ℓ of their neighbourhood) from the
        constructor's ``defects`` (``"auto"``: :func:`cone_points`; None or empty: none; else
        points) and ``defect_radius`` (None: ``DEFECT_CELLS`` × the mean edge length)."""
        if isinstance(defects, str):
            if defects != "auto":
                raise InverseInputError(f"defects must be 'auto', None or target points; "
                                        f"got {defects!r}")
            pts = cone_points(self.mesh)
        elif defects is None:
            pts = np.zeros((0, 3))
        else:
            pts = np.asarray(defects, float).reshape(-1, 3) if np.size(defects) else \
                np.zeros((0, 3))
            if not np.all(np.isfinite(pts)):
                raise InverseInputError("the defect points must be finite")
        if radius is None:
            radius = DEFECT_CELLS * mean_edge(self.mesh)
        elif not (math.isfinite(radius) and radius > 0):
            raise InverseInputError(f"defect_radius must be finite and > 0; got {radius}")
        return pts, float(radius)

    def _regulariser_weight(self) -> np.ndarray:
        """The weight of Γ per owned cell: ``DEFECT_WEIGHT`` within ``defect_radius`` of a
        defect (distance of the target centroid), 1 elsewhere."""
        mesh = self.mesh
        n = compat.owned_cells(mesh)
        if len(self.defects) == 0:
            return np.ones(n)
        Y = mesh.geometry.x[compat.cell_geometry_nodes(mesh)[:n]].mean(axis=1)
        d = np.min(np.linalg.norm(Y[:, None, :] - self.defects[None], axis=2), axis=1)
        return np.where(d < self.defect_radius, DEFECT_WEIGHT, 1.0)

    def refresh_defects(self) -> None:
        """Find the defects and set Γ's weight again from the target's current geometry (after
        the target was moved, e.g. by ``targets.remap``); the forms are not recompiled."""
        self.defects, self.defect_radius = self._find_defects(self._defects_input,
                                                              self._defect_radius_input)
        self._set_weight(DEFECT_WEIGHT)

    def _set_weight(self, inside: float) -> None:
        """The weight of Γ within the defects' neighbourhood set to ``inside`` (1 outside)."""
        n = compat.owned_cells(self.mesh)
        w = self._regulariser_weight()
        self.weight_fn.x.array[compat.cell_dofs(self.weight_fn.function_space)[:n, 0]] = \
            np.where(w < 1, inside, 1.0)
        self.weight_fn.x.scatter_forward()

    def _compact_hessian(self) -> None:
        """Replace the Hessian matrix by one holding only its structural nonzeros. The facet
        term couples the director of neighbouring cells only, but an interior-facet integral
        over the mixed space reserves every (u, director) pair of both cells; the entries it
        never fills are dropped (measured on 6k cells: 3.3× the nonzeros of the λ-inverse
        before, see docs/director.md). The pattern is read off a Hessian assembled at the start
        state with the director rotated by a different angle in every cell, where no entry
        that can be nonzero vanishes; insertions outside it are allowed (never expected) and
        exact zeros are not stored."""
        a = self.w.x.array
        saved = a.copy()
        cells = self._cell_d
        rng = np.random.default_rng(0)
        for col in range(cells.shape[1]):
            a[cells[:, col]] += rng.uniform(0.1, 0.5, size=cells.shape[0]) * (
                1.0 if self.representation == "angle" else 0.3)
        self.w.x.scatter_forward()
        A = self.problem.A
        self.problem.hessian(A)
        self.w.x.array[:] = saved
        self.w.x.scatter_forward()
        ai, aj, av = A.getValuesCSR()
        r0, r1 = A.getOwnershipRange()
        rows = np.repeat(np.arange(r1 - r0), np.diff(ai))
        keep = (av != 0) | (aj == rows + r0)
        counts = np.bincount(rows[keep], minlength=r1 - r0)
        bi = np.concatenate([[0], np.cumsum(counts)]).astype(PETSc.IntType)
        bj = aj[keep].astype(PETSc.IntType)
        B = PETSc.Mat().createAIJ(A.getSizes(), csr=(bi, bj), comm=A.getComm())
        B.setLGMap(*A.getLGMap())
        B.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        B.setOption(PETSc.Mat.Option.IGNORE_ZERO_ENTRIES, True)
        B.zeroEntries()
        A.destroy()
        self.problem.A = B

    # -- dof bookkeeping ---------------------------------------------------------------------
    def _setup_indices(self):
        mesh, W = self.mesh, self.W
        n_own = compat.owned_cells(mesh)
        geom = compat.cell_geometry_nodes(mesh)
        n_nodes = mesh.geometry.x.shape[0]
        cells, nodes = [], []
        for c in (0, 1):
            d = compat.cell_dofs(W.sub(0).sub(c))
            node = np.full(n_nodes, -1, dtype=np.int64)
            node[geom.ravel()] = d.ravel()
            cells.append(d[:n_own])
            nodes.append(node)
        self._cell_ux, self._cell_uy = cells
        self._node_ux, self._node_uy = nodes
        rep = self.representation
        if rep == "angle":
            self._cell_d = compat.cell_dofs(W.sub(1))[:n_own]
        elif rep == "vector":
            self._cell_d = np.column_stack(
                [compat.cell_dofs(W.sub(1).sub(c))[:n_own, 0] for c in (0, 1)])
        else:
            qd = [compat.cell_dofs(W.sub(1).sub(c)) for c in (0, 1)]
            self._cell_d = np.hstack([qd[0][:n_own], qd[1][:n_own]])
            self._node_q = [np.full(n_nodes, -1, np.int64) for _ in (0, 1)]
            for c in (0, 1):
                self._node_q[c][geom.ravel()] = qd[c].ravel()

    def _cell_q(self):
        """The double angle per owned cell, (n, 2): Q (angle), q (vector), the cell mean of q
        (vector-CG1)."""
        a = self.w.x.array
        if self.representation == "angle":
            p = a[self._cell_d[:, 0]]
            return np.column_stack([np.cos(2 * p), np.sin(2 * p)])
        if self.representation == "vector":
            return a[self._cell_d]
        return np.column_stack([a[self._cell_d[:, :3]].mean(axis=1),
                                a[self._cell_d[:, 3:]].mean(axis=1)])

    def principal_director(self) -> np.ndarray:
        """ψ per owned cell read off the current flat state: the eigenvector of C whose
        eigenvalue is λ⁻² at a solution (the larger one for λ < 1, else the smaller)."""
        _, vecs = np.linalg.eigh(self._cell_C())
        n = np.where((self.lam_values < 1)[:, None], vecs[:, :, 1], vecs[:, :, 0])
        return np.arctan2(n[:, 1], n[:, 0])

    def reset(self, flat_xy=None, psi=None) -> None:
        """Initial state: u = reference X of the target (or ``flat_xy`` per geometry node, or the
        best-fit plane projection for a user mesh); the director ``psi``: None (read off that
        flattening, :meth:`principal_director`), a number, one value per owned cell, or a
        callable of flat positions (m, 2) -> ψ (evaluated at the flat cell centroids)."""
        self._set_flat(flat_xy)
        self.w.x.scatter_forward()
        self._orient()
        n = compat.owned_cells(self.mesh)
        if psi is None:
            p = self.principal_director()
        elif callable(psi):
            p = np.asarray(psi(self._flat_triangles().mean(axis=1)), float).ravel()
            if p.shape != (n,):
                raise InverseInputError("psi(xy) must return one angle per point")
        else:
            p = np.asarray(psi, float)
            p = np.full(n, float(p)) if p.ndim == 0 else p
            if p.shape != (n,):
                raise InverseInputError(f"psi must be a number, a callable or one value per "
                                        f"owned cell ({n}); got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise InverseInputError("the initial director is not finite")
        self._set_director(p)
        self.w.x.scatter_forward()
        self._refresh_bcs()
        self._fresh = flat_xy is None and psi is None

    def _set_director(self, psi_cells) -> None:
        """The director from ψ per owned cell: ψ (angle), (cos 2ψ, sin 2ψ) (vector), or at the
        nodes the area-weighted mean of the adjacent cells' (cos 2ψ, sin 2ψ), normalised
        (vector-CG1)."""
        a = self.w.x.array
        rep = self.representation
        if rep == "angle":
            a[self._cell_d[:, 0]] = psi_cells
            return
        if rep == "vector":
            a[self._cell_d[:, 0]], a[self._cell_d[:, 1]] = np.cos(2 * psi_cells), np.sin(
                2 * psi_cells)
            return
        n = compat.owned_cells(self.mesh)
        areas = np.abs(self._signed_areas(self._flat_triangles()))[:n]
        V = compat.function_space(self.mesh, "CG", 1, dim=2)
        acc = dolfinx.fem.Function(V)
        dofs = compat.cell_dofs(V)[:n]
        w = areas[:, None] * np.column_stack([np.cos(2 * psi_cells), np.sin(2 * psi_cells)])
        vals = np.zeros((len(acc.x.array) // 2, 2))
        for k in range(3):
            np.add.at(vals, dofs[:, k], w)
        acc.x.array[:] = vals.ravel()
        acc.vector.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        acc.vector.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        v = acc.x.array.reshape(-1, 2)
        nrm = np.linalg.norm(v, axis=1)
        v = np.where(nrm[:, None] > 1e-300, v / np.maximum(nrm, 1e-300)[:, None], [1.0, 0.0])
        geom = compat.cell_geometry_nodes(self.mesh)
        node_v = np.full(self.mesh.geometry.x.shape[0], -1, np.int64)
        node_v[geom.ravel()] = compat.cell_dofs(V).ravel()
        a[self._node_q[0]] = v[node_v, 0]
        a[self._node_q[1]] = v[node_v, 1]

    def _admissible(self, w):
        return self._folded()

    # -- solve -------------------------------------------------------------------------------
    def set_lam(self, lam) -> None:
        """A new fixed λ (as in the constructor); the forms are not recompiled."""
        self.lam_values = _cell_lambda(self.target, lam)
        self._lam_input = lam
        n = compat.owned_cells(self.mesh)
        self.lam_fn.x.array[self._Q_dofs(n)] = self.lam_values
        self.lam_fn.x.scatter_forward()

    def _Q_dofs(self, n):
        return compat.cell_dofs(self.lam_fn.function_space)[:n, 0]

    def solve(self, options: InverseOptions | MinimiseOptions | None = None,
              **keywords) -> DirectorResult:
        """Minimise Π from the current state (:meth:`reset`) with the strategy's
        saddle-checked minimisation and judge the minimum (:meth:`judge`). ``options``: an
        :class:`InverseOptions` (its ``coarse`` and ``minimise`` are read) or a
        :class:`MinimiseOptions`; ``keywords``: ``coarse`` or fields of the minimiser's options
        (an unknown name, or the λ-inverse's ``start``/``starts``, is refused, named).

        ``coarse``: mesh sequencing as in the λ-inverse (:meth:`inverse.InverseProblem.solve`):
        ``"auto"`` (default) solves an analytic target of more than
        ``inverse.SEQUENCE_ABOVE`` cells, from the default start and with λ a number or a
        function of position, first on coarser meshes of the same target
        (:func:`inverse.sequence_levels`), each level started from the previous one (u linear
        on its cells, q of the cell holding each centroid); a list of cell counts gives the
        levels; ``None`` solves on this mesh only. If a level does not converge, the direct
        solve is run and the reason says so. ``stats["levels"]`` records every level."""
        opt = _options(options, keywords)
        t0 = time.perf_counter()
        levels, note, info = self._levels(opt.coarse), "", []
        if levels:
            probs = [self._level(n) for n in levels]
            info, note = self._follow_levels(probs, opt)
            if note:
                self.reset()
            else:
                self.start_from(probs[-1].transfer_state())
        start = self.w.x.array.copy()
        with releasing(self.problem):
            r = self._minimise(opt)
            stages = []
            if not r.converged and len(self.defects):
                # continuation in the weight, each stage from the previous minimum
                stages.append((DEFECT_WEIGHT, r.iterations, r.reason))
                self.w.x.array[:] = start
                self.w.x.scatter_forward()
                for w0 in DEFECT_CONTINUATION + (DEFECT_WEIGHT,):
                    self._set_weight(w0)
                    r = self._minimise(opt)
                    stages.append((w0, r.iterations, r.reason))
                    if not r.converged:
                        break
                self._set_weight(DEFECT_WEIGHT)
        out = self.result(r.converged, r.reason, sum(st[1] for st in stages) if stages
                          else r.iterations, r.energy)
        out.minimiser = r.summary()
        if stages:
            out.stats["defect_weights"] = [{"weight": w0, "iterations": it, "reason": why}
                                           for w0, it, why in stages]
            out.reason = (f"{out.reason} (continuation in the defect weight "
                          f"{' → '.join(f'{w0:g}' for w0, _, _ in stages[1:])} after "
                          f"{stages[0][2]})")
        if levels:
            out.stats["levels"] = info
            out.iterations += sum(d["iterations"] for d in info)
            out.reason = (f"{out.reason} (direct solve: mesh sequencing failed: {note})" if note
                          else f"{out.reason} (mesh sequencing "
                          f"{' → '.join(str(d['n_cells']) for d in info)} → "
                          f"{out.stats['n_cells']} cells)")
        self._fresh = False
        out.time = time.perf_counter() - t0
        return self.judge(out)

    def _levels(self, coarse) -> list:
        """The strategy's levels, but none by default (``"auto"``) when the target has a defect
        (:attr:`defects`): the coarse level's tip region is a poor start for the fine one
        (measured on the 12k cone: 99 Newton steps over three levels against 15 solved
        directly, both W_s < 1e-3 in 99.85 % of the cells; docs/director.md)."""
        if coarse == "auto" and len(self.defects):
            return []
        return super()._levels(coarse)

    def _not_sequenceable(self) -> str:
        t = self.target
        if not (t.R is not None and t.reference is not None
                and (callable(self._lam_input) or np.ndim(self._lam_input) == 0)):
            return ("an analytic target (a reference domain and map) and λ a number or a "
                    "function of position")
        return ""

    def _level(self, n: int) -> DirectorProblem:
        """The problem on the ``n``-cell mesh of this target, built once and kept; later calls
        move it to the target's current map and parameters."""
        prob = self._levels_cache.get(n)
        if prob is None:
            prob = self._levels_cache[n] = DirectorProblem(
                targets.at_resolution(self.target, n), self._lam_input, self.nu,
                float(self.Gamma.value), self.pin, self.quadrature_degree, self.criteria,
                self._kappa_value, self.representation, self._defects_input,
                self._defect_radius_input)
        else:
            if prob.target.R is not self.target.R:
                targets.remap(prob.target, self.target.R)
                prob.refresh_defects()
            prob.Gamma.value = self.Gamma.value
            prob.set_lam(self._lam_input)
        prob.reset()
        return prob

    def _cell_state(self) -> np.ndarray:
        """The double angle per owned cell, (n, 2) (:meth:`_cell_q`)."""
        return self._cell_q()

    def start_from(self, state) -> None:
        """Start from another mesh's state (:meth:`transfer_state`): u linear on its cells at
        this mesh's reference nodes, the director of the cell holding each centroid."""
        TX, TU, S = state
        X = self.target.X
        u = meshing.linear_on_cells(TX, TU, X)
        n = compat.owned_cells(self.mesh)
        C = X[compat.cell_geometry_nodes(self.mesh)[:n]].mean(axis=1)
        q = meshing.linear_on_cells(TX, S, C)
        self.reset(flat_xy=u, psi=0.5 * np.arctan2(q[:, 1], q[:, 0]))

    def cell_values(self):
        """(λ per owned cell, cell-average W_s per owned cell)."""
        return self.lam_values.copy(), self._ws_cells()

    def result(self, converged, reason, iterations, energy) -> DirectorResult:
        lam, ws = self.cell_values()
        P = self._flat_triangles()
        n = compat.owned_cells(self.mesh)
        qc = self._cell_q()
        psi = 0.5 * np.arctan2(qc[:, 1], qc[:, 0])
        comm = self.mesh.comm
        stats = ws_statistics(ws, lam, comm)
        qn = np.linalg.norm(qc, axis=1)
        stats["q_norm_min"] = comm.allreduce(float(qn.min(initial=np.inf)), op=MPI.MIN)
        stats["pin_distance_max"] = self.pin_distance()
        stats["defects"] = self.defects.tolist()
        stats["defect_radius"] = self.defect_radius
        return DirectorResult(converged, reason, iterations, energy, 0.0, psi, lam, ws,
                              P[:n].mean(axis=1), self.node_positions(), qn, stats, {})


def solve_director(target: targets.Target, lam, nu: float, Gamma: float = 5e-4,
                   pin: Pin | meshing.Domain | None = None,
                   options: InverseOptions | MinimiseOptions | None = None,
                   quadrature_degree: int = 2, criteria: SolvedCriteria | None = None,
                   psi0=None, flat_xy=None, defects="auto", defect_radius=None,
                   **keywords) -> DirectorResult:
    """Solve the director inverse (paper Sec 8) for one target (see module docstring): λ fixed,
    the flat positions and the director unknown. ``lam``: the fixed λ (a number, one value per
    owned cell, or a callable of target positions (m, 3)); ``pin``: a meshing.Domain or
    :class:`inverse.Pin`; ``psi0``/``flat_xy``: the start (:meth:`DirectorProblem.reset`);
    ``defects``/``defect_radius``: the regulariser's weight (:class:`DirectorProblem`);
    ``options`` and ``keywords``: as :meth:`DirectorProblem.solve` (``coarse``, the
    minimiser's options; an unknown name is refused, named, before anything is built)."""
    _options(options, keywords)  # a bad option is refused before the forms are built
    if isinstance(pin, meshing.Domain):
        pin = Pin(pin)
    prob = DirectorProblem(target, lam, nu, Gamma, pin, quadrature_degree, criteria,
                           defects=defects, defect_radius=defect_radius)
    if psi0 is not None or flat_xy is not None:
        prob.reset(flat_xy=flat_xy, psi=psi0)
    return prob.solve(options, **keywords)
