"""The general λ-inverse problem (Problem III, paper Sec 6).

Given a target surface (a triangle mesh in 3D), a director ψ(x, y) on the flat plane and ν,
find flat positions u = (x, y) ∈ CG1 and λ ∈ DG0 on the target mesh minimising

    Π = ∫_T ( W_s(∇u ∇uᵀ, ψ(u), λ, ν) + W_r(λ/λ_rest, Γ) ) dA  [ + (k/2) ∮ dist(u, curve)² ds ]

(eqs. W_s and regularization_energy_density; the optional penalty pins the boundary onto a
prescribed curve, Sec 7.2). With the tangential gradient on the target, F G⁻¹ Fᵀ = ∇u ∇uᵀ, so
no parametrisation of the target is needed. The director is evaluated at the unknown flat
position u, as the paper requires.

Choices, each measured on this stack (see docs/inverse.md):
- λ = exp(s) with s ∈ DG0: λ stays positive by construction, and Newton converges in a few
  steps where Newton in λ wanders to λ < 0;
- rigid zero modes are removed by fixing the fewest dofs that kill exactly the rigid motions
  that leave both the director and the pin curve invariant (translations for a uniform
  director, rotation about the defect for an axisymmetric one, y-shifts for ψ = b cos(cx));
- the minimisation is the shared minimise layer (Newton with an energy line search, TAO bnls
  as fallback); a state with folded flat triangles, or a flat sheet that wanders where the
  director is undefined, is inadmissible (energy +∞), so the line search backs off.
"""
from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import compat, conformal, meshing, metric, targets
from .directors import Director
from .errors import InputError
from .inverse_solve import (  # the solve's constants and levels, read through inverse too
    AGREE as AGREE,
    COARSE_CELLS as COARSE_CELLS,
    GAMMA_STEPS as GAMMA_STEPS,
    LEVEL_FACTOR as LEVEL_FACTOR,
    OPPOSITE_STEP as OPPOSITE_STEP,
    SADDLE_TRIES as SADDLE_TRIES,
    SEQUENCE_ABOVE as SEQUENCE_ABOVE,
    SHIFT as SHIFT,
    SPREAD_WARN as SPREAD_WARN,
    START_KINDS as START_KINDS,
    SolveStrategy,
    sequence_levels as sequence_levels,
)
from .io import cell_function, gather_rows
from .minimise import (
    EnergyProblem,
    MinimiseOptions,
)


class InverseInputError(InputError):
    """Bad input to the inverse solver (Γ < 0, non-finite ν, a pin the mesh cannot reach...)."""


class ConformalStartError(InverseInputError, conformal.ConformalInputError):
    """A conformal start the inverse solver cannot use (:meth:`InverseProblem.reset_conformal`):
    caught as either an :class:`InverseInputError` or a :class:`conformal.ConformalInputError`."""


@dataclass
class Pin:
    """Pin the boundary facets tagged ``tags`` onto the outer curve of ``curve`` scaled by
    ``scale`` about the origin: the penalty (k/2) ∮ d_s(u)² ds with d_s(x) = s·d(x/s), d the
    curve's signed distance (exact for the scaled curve wherever d is exact).

    ``scale`` sets the size of the flat sheet against the target, and with it the level of λ:
    where W_s = 0 the programmed areal factor √det ā = λ^(1−ν) (eq. nematic metric) maps the
    flat sheet onto the target, ∫_flat λ^(1−ν) dA = A_target, so scaling the flat boundary by
    s scales the flat-area mean of λ^(1−ν) by 1/s². For ν < 1 a larger pinned sheet (s > 1)
    lowers λ — the remedy of Sec 8 for materials that only contract (λ ≤ 1) — and a smaller
    one (s < 1) raises it."""

    curve: meshing.Domain
    tags: tuple = (1,)
    stiffness: float = 1e4
    tol: float = 1e-3  # a solve whose boundary ends farther than this from the curve failed
    # The straight P1 boundary edges cannot lie on a curved pin curve: their nodes settle off
    # it by about the chord sagitta h²/(8R), whatever the stiffness (measured: 1.46e-3 on a
    # circle of radius 0.3 at h ≈ 0.078, the same for k = 1e4 … 1e6). The check therefore
    # allows max(tol, h_b²), h_b the longest pinned boundary edge (the sagitta bound for R ≥ 1/8).
    scale: float = 1.0

    def __post_init__(self):
        s = self.scale
        if (isinstance(s, bool) or not isinstance(s, (int, float, np.floating, np.integer))
                or not math.isfinite(float(s)) or float(s) <= 0):
            raise InverseInputError(f"pin scale must be a finite number > 0; got {s!r}")
        self.scale = float(s)

    def distance(self, xy) -> np.ndarray:
        """Signed distance (negative inside) of points (n, 2) to the scaled curve."""
        s = self.scale
        if s == 1.0:
            return self.curve.distance(xy)
        return s * self.curve.distance(np.asarray(xy, float) / s)

    def penalty(self, mesh, u):
        """(k, the penalty form (k/2) Σ_tags ∮ d_s(u)² ds) on the target ``mesh`` for the flat
        positions ``u``; k a Constant (the stiffness). ``mesh``: the target's
        :class:`meshing.Sheet` (``target.sheet``, its boundary tags), or a bare dolfinx mesh
        (:func:`meshing.as_sheet`: every exterior facet tagged 1). Refuses a sheet without
        the tags."""
        if not self.stiffness > 0:
            raise InverseInputError(f"pin stiffness must be > 0; got {self.stiffness}")
        sheet = meshing.as_sheet(mesh)
        mesh, ft = sheet.mesh, sheet.facet_tags
        if ft is None:
            raise InverseInputError("pinning needs boundary tags on the target mesh")
        n_tagged = mesh.comm.allreduce(int(np.isin(ft.values, self.tags).sum()))
        if n_tagged == 0:
            raise InverseInputError(f"no boundary facets tagged {self.tags} to pin")
        k = dolfinx.fem.Constant(mesh, PETSc.ScalarType(self.stiffness))
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=ft, metadata={"quadrature_degree": 2})
        d = self.distance_ufl(u)
        return k, sum(0.5 * k * d**2 * ds(t) for t in self.tags)

    def distance_ufl(self, u):
        """The same signed distance as a UFL expression of the flat position ``u``."""
        s = self.scale
        if s == 1.0:
            return self.curve.distance_ufl(u)
        return s * self.curve.distance_ufl(u / s)


@dataclass
class SolvedCriteria:
    """When an inverse minimum counts as a solution of Problem III: W_s < ``ws_tol`` in at least
    ``min_fraction`` of the cells (the paper's measure of an exact solution, Sec 6.3), and a
    pinned boundary within its tolerance (:class:`Pin`). The defaults separate the converged
    minima of the bundled targets (≥ 99.3 % of cells below 1e-2) from minima that solve nothing
    (docs/inverse.md, "verdict")."""

    ws_tol: float = 1e-2
    min_fraction: float = 0.99

    def __post_init__(self):
        if not (math.isfinite(self.ws_tol) and self.ws_tol > 0):
            raise InverseInputError(f"ws_tol must be > 0; got {self.ws_tol}")
        if not (0 < self.min_fraction <= 1):
            raise InverseInputError(f"min_fraction must be in (0, 1]; got {self.min_fraction}")


@dataclass
class InverseResult:
    """``converged``: the minimiser reached a stationary point (an admissible one, with the pin
    reached); ``solved``: that minimum is a solution of the inverse problem by
    :class:`SolvedCriteria` (``reason`` names the criterion that fails)."""

    converged: bool
    reason: str
    iterations: int
    energy: float
    time: float
    lam_cells: np.ndarray            # λ per owned cell
    ws_cells: np.ndarray             # cell-average W_s per owned cell
    flat_centroids: np.ndarray       # (n_owned_cells, 2)
    flat_positions: np.ndarray       # (n_local_geometry_nodes, 2): u at every geometry node
    stats: dict = field(default_factory=dict)
    minimiser: dict = field(default_factory=dict)
    problem: object = None           # the InverseProblem, for reuse / output
    solved: bool = False
    ws_cells_1pt: np.ndarray | None = None  # W_s with ψ at the flat centroid (the paper's rule)

    def summary(self) -> dict:
        return {"converged": self.converged, "solved": self.solved, "reason": self.reason,
                "iterations": self.iterations, "energy": self.energy, "time_s": self.time,
                "stats": self.stats, "minimiser": self.minimiser}


LAM_BOUND_PENALTY = 1e4  # lam_bounds: stiffness of the exterior penalty of the first stage
def _zero_mode_pins(director: Director, nu: float, pin: Pin | None) -> tuple:
    """Rigid motions of u that leave Π invariant: those of the director (for ν = −1, ā = λ² I
    ignores the director, so all of them), restricted to those that map the pin curve onto
    itself."""
    modes = {"tx", "ty", "rot"} if nu == -1 else set(director.zero_modes)
    if pin is not None:
        modes &= set(getattr(pin.curve, "symmetries", ()))
    return tuple(sorted(modes))


class InverseProblem(SolveStrategy):
    """Forms for one target mesh, compiled once; solve repeatedly (warm starts, new Γ, or new
    target positions on the same mesh for a family)."""

    def __init__(self, target: targets.Target, director: Director, nu: float, Gamma: float = 0.005,
                 pin: Pin | None = None, quadrature_degree: int = 2,
                 criteria: SolvedCriteria | None = None, lam_rest: float = 1.0,
                 lam_bounds: tuple | None = None):
        nu = metric.check_nu(nu)
        self.lam_bounds = _check_lam_bounds(lam_bounds)
        self.criteria = criteria if criteria is not None else SolvedCriteria()
        Gamma = metric.check_gamma(Gamma)
        lam_rest = float(metric.check_lam(lam_rest, "lam_rest"))
        mesh = target.mesh
        if mesh.geometry.dim != 3 or mesh.topology.dim != 2:
            raise InverseInputError("the target must be a triangle mesh in 3D (2D cells, gdim 3)")
        self.target, self.director, self.nu, self.pin = target, director, nu, pin
        self.mesh = mesh
        cell = mesh.ufl_cell()
        W = compat.mixed_space(mesh, [compat.element("CG", cell, 1, dim=2),
                                      compat.element("DG", cell, 0)])
        self.W = W
        self.w = dolfinx.fem.Function(W, name="u_s")
        self.Gamma = dolfinx.fem.Constant(mesh, PETSc.ScalarType(Gamma))
        # the λ the tie-breaker pulls towards (1: the paper's W_r). With a spiral defect inside a
        # full disk, W_r centred at 1 selects a minimiser singular at the defect (λ = 1 repels
        # towards the defect, docs/revolution.md); centred at a centre value that attracts
        # (Λ for the paraboloid director) it does not (benchmarks/bench_fulldisk_paraboloid.py)
        self.lam_rest = dolfinx.fem.Constant(mesh, PETSc.ScalarType(lam_rest))
        u, s = ufl.split(self.w)
        lam = ufl.exp(s)
        grad_u = ufl.grad(u)                       # 2x3 tangential gradient on the target
        C = grad_u * grad_u.T                      # = F G⁻¹ Fᵀ
        if director.cell_values is not None:
            self.psi_fn = cell_function(mesh, director.cell_values, "psi")
            psi = self.psi_fn
        else:
            psi = director.psi_ufl(u)
        # W_s and W_r are constant on a cell where ψ is (a cell-wise director, or ν = −1, where
        # ā = λ² I does not see ψ): one quadrature point is then exact
        cellwise = nu == -1 or director.cell_values is not None
        dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 0 if cellwise
                                           else quadrature_degree})
        self.Ws_expr = metric.W_s(C, psi, lam, nu)
        energy = (self.Ws_expr + metric.W_r(lam / self.lam_rest, self.Gamma)) * dx
        self._energy_free, self._s, self.k_bounds = energy, s, None
        if self.lam_bounds is not None:
            # lam_bounds: an exterior penalty k (s − log hi)₊² + k (log lo − s)₊² first (see solve)
            energy = energy + self._bound_penalty(self.lam_bounds, dx)
        self.k_pin = None
        pin_energy = None
        if pin is not None:
            self.k_pin, pin_energy = pin.penalty(target.sheet, u)
            energy += pin_energy
        self._pin_energy = pin_energy
        self._problems = {}  # EnergyProblems of Π with other λ bounds (_lam_bounds_as)
        self._dx = dx
        self.quadrature_degree = quadrature_degree
        self._levels_cache = {}  # coarse levels of mesh sequencing, by cell count (_level)
        self._bc_values = []
        self._setup_indices()
        self.reset()
        self.bcs = self._rigid_bcs(_zero_mode_pins(director, nu, pin))
        # s = log λ (DG0) enters Π cell by cell: its Hessian block is diagonal and the Newton
        # steps are solved on the positions alone (condensation)
        self.problem = EnergyProblem(energy, self.w, bcs=self.bcs, admissible=self._admissible,
                                     condense=self._all_s)
        # per-cell W_s averages: ∫ W_s v / ∫ v, v ∈ DG0
        Q = compat.function_space(mesh, "DG", 0)
        v = ufl.TestFunction(Q)
        self._ws_form = compat.form(self.Ws_expr * v * dx)
        self._area_form = compat.form(v * dx)
        self._one_form = compat.form(dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0)) * dx)
        self._Q = Q

    def _bound_penalty(self, bounds, dx):
        """The exterior penalty of ``bounds`` = (lo, hi) on s = log λ (stage 1 of
        :meth:`_solve_bounded`): k (s − log hi)₊² + k (log lo − s)₊², k = ``LAM_BOUND_PENALTY``."""
        if self.k_bounds is None:
            self.k_bounds = dolfinx.fem.Constant(self.mesh, PETSc.ScalarType(LAM_BOUND_PENALTY))
        lo, hi = bounds
        s, out = self._s, 0
        if hi is not None:
            out += self.k_bounds * ufl.max_value(s - math.log(hi), 0) ** 2 * dx
        if lo is not None:
            out += self.k_bounds * ufl.max_value(math.log(lo) - s, 0) ** 2 * dx
        return out

    @contextlib.contextmanager
    def _lam_bounds_as(self, bounds):
        """Within the block, solve with λ ∈ ``bounds`` (see :func:`solve`) instead of the
        problem's own ``lam_bounds``: Π with the exterior penalty of ``bounds`` (compiled once
        per bounds and kept). ``None`` keeps the problem as it is."""
        bounds = _check_lam_bounds(bounds)
        if bounds is None or bounds == getattr(self, "lam_bounds", None):
            yield
            return
        prob = self._problems.get(bounds)
        if prob is None:
            energy = self._energy_free + self._bound_penalty(bounds, self._dx)
            if self._pin_energy is not None:
                energy += self._pin_energy
            prob = self._problems[bounds] = EnergyProblem(energy, self.w, bcs=self.bcs,
                                                          admissible=self._admissible,
                                                          condense=self._all_s)
        saved = self.lam_bounds, self.problem
        self.lam_bounds, self.problem = bounds, prob
        try:
            yield
        finally:
            self.lam_bounds, self.problem = saved

    # -- dof bookkeeping ---------------------------------------------------------------------
    def _setup_indices(self):
        mesh, W = self.mesh, self.W
        n_own = compat.owned_cells(mesh)
        ux = compat.cell_dofs(W.sub(0).sub(0))
        uy = compat.cell_dofs(W.sub(0).sub(1))
        self._cell_ux, self._cell_uy = ux[:n_own], uy[:n_own]
        self._all_s = compat.cell_dofs(W.sub(1))[:, 0]
        self._cell_s = self._all_s[:n_own]
        self._node_ux = compat.node_dofs(W.sub(0).sub(0))
        self._node_uy = compat.node_dofs(W.sub(0).sub(1))

    def node_positions(self) -> np.ndarray:
        a = self.w.x.array
        return np.column_stack([a[self._node_ux], a[self._node_uy]])

    def _flat_triangles(self):
        a = self.w.x.array
        return np.stack([a[self._cell_ux], a[self._cell_uy]], axis=-1)  # (n, 3, 2)

    _signed_areas = staticmethod(meshing.signed_areas)

    def _set_flat(self, flat_xy=None) -> None:
        """u := ``flat_xy`` per geometry node, else the reference X of the target, else (a user
        mesh) its projection on the best-fit plane (ghosts not yet updated)."""
        X = flat_xy if flat_xy is not None else self.target.X
        if X is None:
            X = _plane_projection(self.mesh)
        X = np.asarray(X, float)
        a = self.w.x.array
        a[self._node_ux] = X[:, 0]
        a[self._node_uy] = X[:, 1]

    def reset(self, flat_xy=None, lam=1.0) -> None:
        """Initial state: u = reference X of the target (or ``flat_xy`` per geometry node, or a
        projection on the best-fit plane for a user mesh), λ = ``lam``."""
        self._set_flat(flat_xy)
        a = self.w.x.array
        lam_arr = metric.check_lam(lam, "initial λ")
        a[compat.cell_dofs(self.W.sub(1))[:, 0]] = np.log(lam_arr)
        self.w.x.scatter_forward()
        areas = self._signed_areas(self._flat_triangles())
        n_pos = self.mesh.comm.allreduce(int(np.sum(areas > 0)))
        n_all = self.mesh.comm.allreduce(len(areas))
        if self.mesh.comm.allreduce(int(np.sum(np.abs(areas) < 1e-300))) > 0:
            raise InverseInputError("the initial flattening has zero-area triangles")
        self._orientation = 1.0 if 2 * n_pos >= n_all else -1.0
        n_bad = self.mesh.comm.allreduce(int(np.sum(np.sign(areas) != self._orientation)))
        if n_bad:
            raise InverseInputError(f"the initial flattening folds {n_bad} triangles; give a "
                                    "flattening without folds (flat_xy)")
        self._refresh_bcs()
        self._fresh = flat_xy is None and np.isscalar(lam) and float(lam) == 1.0
        self._start = "reference" if self._fresh else "given"

    def _energy_problems(self) -> list:
        return [self.problem, *self._problems.values()]

    def _conformal_by_default(self) -> bool:
        return self.nu == -1 and self.pin is None

    def reset_conformal(self) -> conformal.ConformalFlattening:
        """Initial state: the least-squares conformal flattening of the target
        (:func:`conformal.flatten`, one sparse solve; the reference flattening fixes its
        similarity and orientation), λ per cell from areas, λ = (A_target/A_flat)^(1/(1−ν)),
        and the sheet scaled uniformly to minimise ∫ W_r (:func:`conformal.scale_for_tie_breaker`).
        For ν = −1 (ā = λ² I) W_s vanishes on every conformal flattening, a family (free
        boundary) from which W_r selects; Newton changes only that selection and the
        discretisation's distortion. For other ν a start like any other. Returns the
        flattening (its E_C, held nodes, time)."""
        if not self.nu < 1:
            raise ConformalStartError(f"a conformal start needs ν < 1 (λ from areas, "
                                      f"λ^(1−ν)); got {self.nu}")
        self.reset()
        try:
            cf = conformal.flatten(self.mesh, self.node_positions(), self._orientation)
            lam = conformal.area_lambda(self.mesh, cf.xy, self.nu)
        except conformal.ConformalInputError as e:
            raise ConformalStartError(str(e)) from e
        c = conformal.scale_for_tie_breaker(self.mesh, lam, self.nu, float(self.lam_rest.value))
        self.reset(flat_xy=c * cf.xy, lam=lam * c ** (-2.0 / (1.0 - self.nu)))
        self._start = "conformal"
        self.conformal = cf
        return cf

    def _rigid_bcs(self, modes):
        """Fix dofs that remove exactly the given rigid modes of u."""
        if not modes:
            return []
        mesh, comm = self.mesh, self.mesh.comm
        self._bc_values = []
        X = self.node_positions()
        n_owned_nodes = mesh.geometry.index_map().size_local
        Xo = X[:n_owned_nodes]
        bcs = []

        def pick(score):
            """Globally best node by score: its 3D position (same on all ranks)."""
            return meshing.pick_node(comm, score, mesh.geometry.x)

        def fix(component, P):
            sub = self.W.sub(0).sub(component)
            Vc, _ = sub.collapse()
            tol = 1e-10 * max(1.0, float(np.abs(mesh.geometry.x).max(initial=1.0)))
            dofs = dolfinx.fem.locate_dofs_geometrical(
                (sub, Vc), lambda x: np.linalg.norm(x.T - P, axis=1) < tol)
            if comm.allreduce(len(dofs[0])) == 0:
                raise InverseInputError("rigid-mode pin matched no node")
            g = dolfinx.fem.Function(Vc)
            g.x.array[dofs[1]] = self.w.x.array[dofs[0]]
            self._bc_values.append((g, dofs))
            bcs.append(dolfinx.fem.dirichletbc(g, dofs, sub))

        total = comm.allreduce(np.append(Xo.sum(axis=0), len(Xo)), op=MPI.SUM)
        centre = total[:2] / max(total[2], 1)
        if "tx" in modes or "ty" in modes:
            P = pick(np.linalg.norm(Xo - centre, axis=1))
            if "tx" in modes:
                fix(0, P)
            if "ty" in modes:
                fix(1, P)
        if "rot" in modes:
            # fixing y of one node far from the origin and near the x axis removes rotation
            r = np.hypot(Xo[:, 0], Xo[:, 1])
            rmax = comm.allreduce(float(r.max(initial=0.0)), op=MPI.MAX)
            score = np.abs(Xo[:, 1]) + np.where(Xo[:, 0] > 0.5 * rmax, 0.0, 1e6)
            fix(1, pick(score))
        return bcs

    def _admissible(self, w):
        P = self._flat_triangles()
        areas = self._signed_areas(P)
        n_fold = self.mesh.comm.allreduce(int(np.sum(areas * self._orientation <= 0)))
        if n_fold:
            return f"{n_fold} flat triangles folded or degenerate"
        if self.director.cell_values is None:
            c = P.mean(axis=1)
            n_out = self.mesh.comm.allreduce(
                int(np.sum(self.director.undefined(c[:, 0], c[:, 1]))))
            if n_out:
                return (f"the flat sheet reaches where director '{self.director.name}' is "
                        f"undefined ({self.director.domain}) in {n_out} cells")
        return None

    # -- solve -------------------------------------------------------------------------------
    def set_Gamma(self, Gamma: float) -> None:
        self.Gamma.value = metric.check_gamma(Gamma)

    def set_lam_rest(self, lam_rest: float) -> None:
        """The λ the tie-breaker W_r pulls towards (see ``__init__``)."""
        self.lam_rest.value = float(metric.check_lam(lam_rest, "lam_rest"))

    def area_matched_lambda(self) -> float:
        """The uniform λ whose programmed area matches the target's on the current flat state:
        √det ā = λ^(1−ν) (eq. nematic metric), so λ = (A_target / A_flat)^(1/(1−ν))."""
        comm = self.mesh.comm
        A_t = comm.allreduce(dolfinx.fem.assemble_scalar(self._one_form), op=MPI.SUM)
        A_f = comm.allreduce(float(np.abs(self._signed_areas(self._flat_triangles())).sum()))
        return float((A_t / A_f) ** (1.0 / (1.0 - self.nu)))

    def _ws_cells(self) -> np.ndarray:
        """Cell-average W_s per owned cell (∫_cell W_s / area, the forms of :meth:`__init__`)."""
        b = dolfinx.fem.petsc.assemble_vector(self._ws_form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        a = dolfinx.fem.petsc.assemble_vector(self._area_form)
        a.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        n = compat.owned_cells(self.mesh)
        qdofs = compat.cell_dofs(self._Q)[:n, 0]
        ws = b.getArray()[qdofs] / a.getArray()[qdofs]
        b.destroy()
        a.destroy()
        return ws

    def cell_values(self):
        """(λ per owned cell, cell-average W_s per owned cell)."""
        return np.exp(self.w.x.array[self._cell_s]), self._ws_cells()

    def _pinned_facet_nodes(self):
        ft = self.target.sheet.facet_tags
        facets = ft.indices[np.isin(ft.values, self.pin.tags)]
        self.mesh.topology.create_connectivity(1, 0)
        f2v = self.mesh.topology.connectivity(1, 0)
        v2n = compat.vertex_to_node(self.mesh)
        return np.array([v2n[f2v.links(f)] for f in facets]).reshape(-1, 2)

    def pin_distance(self) -> float:
        """Largest |distance| of a pinned boundary node to the pin curve, scaled by
        ``Pin.scale`` (0 if not pinned)."""
        if self.pin is None:
            return 0.0
        nodes = np.unique(self._pinned_facet_nodes())
        xy = self.node_positions()[nodes]
        d = np.abs(self.pin.distance(xy)) if len(xy) else np.zeros(0)
        return self.mesh.comm.allreduce(float(d.max(initial=0.0)), op=MPI.MAX)

    def pin_tolerance(self) -> float:
        """max(Pin.tol, h_b²), h_b the longest pinned boundary edge in the flat state (see Pin)."""
        edges = self._pinned_facet_nodes()
        xy = self.node_positions()
        h = np.linalg.norm(xy[edges[:, 0]] - xy[edges[:, 1]], axis=1) if len(edges) else [0.0]
        h_b = self.mesh.comm.allreduce(float(np.max(h)), op=MPI.MAX)
        return max(self.pin.tol, h_b**2)

    def ws_one_point(self) -> np.ndarray:
        """W_s per owned cell by the paper's one-point rule: ψ at the cell's flat centroid
        (``ws_cells`` integrates ψ(u) at the quadrature points). On P1 u, ∇u and so
        C = ∇u ∇uᵀ = Du G⁻¹ Duᵀ are constant per cell (Du = [u₁−u₀, u₂−u₀],
        G = EᵀE with E the target edges), so only ψ differs between the two rules."""
        n = compat.owned_cells(self.mesh)
        geom = compat.cell_geometry_nodes(self.mesh)[:n]
        Y = self.mesh.geometry.x[geom]                       # (n, 3, 3) target vertices
        P = self._flat_triangles()[:n]                       # (n, 3, 2) flat vertices
        E = np.stack([Y[:, 1] - Y[:, 0], Y[:, 2] - Y[:, 0]], axis=-1)    # (n, 3, 2)
        Du = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], axis=-1)   # (n, 2, 2)
        G = np.einsum("nki,nkj->nij", E, E)
        C = Du @ np.linalg.inv(G) @ np.swapaxes(Du, 1, 2)
        lam = np.exp(self.w.x.array[self._cell_s])
        if self.director.cell_values is not None:
            return metric.W_s(C, np.asarray(self.director.cell_values, float)[:n], lam,
                              self.nu)
        c = P.mean(axis=1)
        out = np.full(n, np.nan)   # NaN where the centroid lies outside the director's domain
        ok = ~self.director.undefined(c[:, 0], c[:, 1])
        out[ok] = metric.W_s(C[ok], self.director.psi(c[ok]), lam[ok], self.nu)
        return out

    def result(self, converged, reason, iterations, energy) -> InverseResult:
        lam, ws = self.cell_values()
        P = self._flat_triangles()
        stats = ws_statistics(ws, lam, self.mesh.comm)
        ws1 = self.ws_one_point()
        one = ws_statistics(ws1, lam, self.mesh.comm)
        stats["one_point"] = {k: one[k] for k in ("frac_ws_lt_1e-2", "frac_ws_lt_1e-3",
                                                  "ws_max", "ws_percentiles")}
        stats["pin_distance_max"] = self.pin_distance()
        return InverseResult(converged, reason, iterations, energy, 0.0, lam, ws,
                             P.mean(axis=1), self.node_positions(), stats, {}, self,
                             ws_cells_1pt=ws1)


def ws_statistics(ws, lam, comm=MPI.COMM_WORLD) -> dict:
    """Fractions of cells with W_s < 0.01 and < 0.001, max and percentiles of W_s, λ range."""
    n = comm.allreduce(len(ws))
    all_ws = comm.gather(np.asarray(ws), root=0)
    pct = None
    if comm.rank == 0:
        a = np.concatenate(all_ws)
        pct = {f"p{p}": float(np.percentile(a, p)) for p in (50, 90, 99, 99.9)}
    pct = comm.bcast(pct, root=0)
    return {
        "n_cells": n,
        "frac_ws_lt_1e-2": comm.allreduce(int(np.sum(ws < 1e-2))) / n,
        "frac_ws_lt_1e-3": comm.allreduce(int(np.sum(ws < 1e-3))) / n,
        "ws_max": comm.allreduce(float(np.max(ws, initial=0.0)), op=MPI.MAX),
        "ws_percentiles": pct,
        "lam_min": comm.allreduce(float(np.min(lam, initial=np.inf)), op=MPI.MIN),
        "lam_max": comm.allreduce(float(np.max(lam, initial=0.0)), op=MPI.MAX),
    }


def _plane_projection(mesh) -> np.ndarray:
    """Project the surface on its best-fit plane (PCA): an initial flattening for user meshes."""
    x = mesh.geometry.x
    n = mesh.geometry.index_map().size_local
    comm = mesh.comm
    s = np.array(comm.allreduce(np.append(x[:n].sum(0), n), op=MPI.SUM))
    c = s[:3] / s[3]
    cov = comm.allreduce((x[:n] - c).T @ (x[:n] - c), op=MPI.SUM)
    _, vecs = np.linalg.eigh(cov)
    e1, e2 = vecs[:, 2], vecs[:, 1]
    return np.column_stack([(x - c) @ e1, (x - c) @ e2])


def _check_lam_bounds(bounds):
    """``None`` or (lo, hi), each None (an open side) or a finite number > 0, lo < hi."""
    if bounds is None:
        return None
    if not isinstance(bounds, (tuple, list)) or len(bounds) != 2:
        raise InverseInputError(f"lam_bounds must be (lo, hi), None for an open side; got "
                                f"{bounds!r}")
    out = []
    for name, b in zip(("lower", "upper"), bounds):
        if b is not None:
            if isinstance(b, bool) or not isinstance(b, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(float(b)) or float(b) <= 0:
                raise InverseInputError(f"the {name} λ bound must be a finite number > 0 or "
                                        f"None; got {b!r}")
            b = float(b)
        out.append(b)
    if out[0] is not None and out[1] is not None and not out[0] < out[1]:
        raise InverseInputError(f"lam_bounds need lo < hi; got {tuple(out)}")
    return tuple(out)


def solve(target: targets.Target, director: Director, nu: float, Gamma: float = 0.005,
          pin: Pin | meshing.Domain | None = None, options: MinimiseOptions | None = None,
          quadrature_degree: int = 2, criteria: SolvedCriteria | None = None,
          lam_rest: float = 1.0, lam_bounds: tuple | None = None, start: str = "auto",
          **kw) -> InverseResult:
    """Solve Problem III for one target (see module docstring). ``pin``: a meshing.Domain (pin
    the outer boundary onto its curve) or a :class:`Pin`; ``criteria``: when the minimum counts
    as solved (:class:`SolvedCriteria`); ``lam_rest``: the λ the tie-breaker W_r pulls towards
    (default 1, the paper's); ``lam_bounds``: (lo, hi), the range of λ the material reaches
    (None for an open side; :meth:`InverseProblem.solve`); ``start``: "reference" (u = the
    target's reference flattening, λ = 1), "conformal" (:meth:`InverseProblem.reset_conformal`)
    or "auto" (conformal for ν = −1 without a pin, reference otherwise). Keyword arguments go
    to the minimiser (e.g. ``method="tao"``)."""
    if isinstance(pin, meshing.Domain):
        pin = Pin(pin)
    prob = InverseProblem(target, director, nu, Gamma, pin, quadrature_degree, criteria,
                          lam_rest, lam_bounds)
    return prob.solve(options, start=start, **kw)


def solve_director(target: targets.Target, lam, nu: float, Gamma: float = 5e-4,
                   pin: Pin | meshing.Domain | None = None, **kw):
    """The director inverse (paper Sec 8): λ fixed (a number, one value per owned cell, or a
    callable of target positions), the flat positions and the director unknown;
    :func:`fem_morph.director_inverse.solve` (keyword arguments go there)."""
    from . import director_inverse

    return director_inverse.solve(target, lam, nu, Gamma, pin, **kw)


# ----------------------------------------------------------------------------- the flat sheet
@dataclass
class FlatSheet:
    """The flat sheet an inverse solution prescribes, ready for :func:`shell.activate`:
    ``mesh`` (gdim 2, the target's triangles at the flat positions u), ``lam`` (λ per owned
    cell of it), ``director`` (the director on it: the same analytic field, or per-cell data
    moved to its cells), ``target_of(xy)`` (the target position of flat points; exact at the
    nodes, which is where it is meant to be called)."""

    mesh: object
    lam: np.ndarray
    director: Director
    target_of: Callable


def flat_sheet(target: targets.Target, result: InverseResult, director: Director | None = None,
               comm=None) -> FlatSheet:
    """Build the :class:`FlatSheet` of ``result`` (an inverse solution on ``target``).
    Collective; the mesh is rebuilt on rank 0 from the gathered triangles and distributed."""
    from scipy.spatial import cKDTree

    from . import directors as _directors, userdata

    mesh = target.mesh
    comm = comm or mesh.comm
    n_own = compat.owned_cells(mesh)
    gid = np.asarray(mesh.geometry.input_global_indices, np.int64)
    n_own_nodes = mesh.geometry.index_map().size_local

    def gather(a):
        return gather_rows(comm, a)

    ids = gather(gid[:n_own_nodes])
    U = gather(result.flat_positions[:n_own_nodes])
    Y = gather(mesh.geometry.x[:n_own_nodes])
    C = gather(gid[compat.cell_geometry_nodes(mesh)[:n_own]])
    O = gather(np.asarray(mesh.topology.original_cell_index[:n_own], np.int64))
    L = gather(result.lam_cells)
    per_cell = director is not None and getattr(director, "cell_values", None) is not None
    V = gather(director.cell_values) if per_cell else None
    P = Yg = T = lam_g = psi_g = None
    if comm.rank == 0:
        P = np.zeros((int(ids.max()) + 1, 2))
        P[ids] = U
        Yg = np.zeros((len(P), 3))
        Yg[ids] = Y
        order = np.argsort(O)  # cells in the target's input order
        T, lam_g = C[order], L[order]
        psi_g = V[order] if per_cell else None
    flat = userdata.mesh_from_arrays(P, T, comm)
    P, Yg, lam_g, psi_g = (comm.bcast(a, root=0) for a in (P, Yg, lam_g, psi_g))
    oc = np.asarray(flat.topology.original_cell_index[: compat.owned_cells(flat)])
    d = director
    if per_cell:
        d = _directors.from_cells(psi_g[oc])
    tree = cKDTree(P)

    def target_of(xy):
        return Yg[tree.query(np.asarray(xy, float))[1]]

    return FlatSheet(flat, lam_g[oc], d, target_of)


@dataclass
class CarriedPattern:
    """An inverse solution's pattern carried onto another flat mesh (:func:`carry_pattern`):
    ``lam`` per owned cell of it, ``target_of(xy)`` the target at its flat points (linear on
    the solution's flat sheet), ``coverage`` the fraction of the target's area whose flat
    cells have their centroid inside the new domain."""

    lam: np.ndarray
    target_of: Callable
    coverage: float


def carry_pattern(sheet: FlatSheet, mesh, domain: meshing.Domain) -> CarriedPattern:
    """Carry the λ pattern of a flat sheet (an inverse solution, :func:`flat_sheet`) onto the
    flat ``mesh`` of ``domain`` — e.g. the "cookie cutter" of Sec 7.1, the largest disk common
    to a family's flat domains, cut from each member's pattern. λ goes to the new cells by
    nearest centroid (:func:`transfer.sample_cells`), the target positions by linear interpolation on
    the sheet; the coverage counts the target area of the sheet's cells whose flat centroid
    lies in ``domain``. Uses only ``sheet`` (a family's target may have moved on). Collective."""
    from . import transfer

    comm = mesh.comm
    carrier = transfer.shape_on_mesh(sheet.mesh, sheet.target_of)  # the target on the sheet
    flat = carrier.cell_vertices
    P = sheet.target_of(flat.reshape(-1, 2)).reshape(-1, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    inside = domain.distance(flat.mean(axis=1)) <= 0
    coverage = comm.allreduce(float(area[inside].sum())) / comm.allreduce(float(area.sum()))
    lam = transfer.sample_cells(np.asarray(sheet.lam, float), flat.mean(axis=1),
                                meshing.cell_vertices(mesh).mean(axis=1)[:, :2], comm)

    def target_of(xy):
        return transfer.prolong(carrier, xy, comm, smooth=False)

    return CarriedPattern(lam, target_of, coverage)
