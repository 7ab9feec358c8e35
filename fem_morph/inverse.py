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
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from . import compat, meshing, metric, targets
from .directors import Director
from .errors import InputError
from .io import cell_function, gather_rows
from .minimise import (
    EnergyProblem,
    MinimiseOptions,
    escape_saddle,
    follow_path,
    minimise,
    negative_curvature,
)


class InverseInputError(InputError):
    """Bad input to the inverse solver (Γ < 0, non-finite ν, a pin the mesh cannot reach...)."""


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
        positions ``u``; k a Constant (the stiffness). Refuses a target without the tags."""
        if not self.stiffness > 0:
            raise InverseInputError(f"pin stiffness must be > 0; got {self.stiffness}")
        ft = getattr(mesh, "facet_tags", None)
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


OPPOSITE_STEP = 0.05     # solve(starts="auto"): also λ₀ = 1 ± this, on the other side of 1
GAMMA_STEPS = (100.0, 10.0)  # ... a start through Γ-continuation 100Γ → 10Γ → Γ
SHIFT = 0.2              # ... and starts with the sheet shifted by SHIFT × its size
SADDLE_TRIES = 2         # perturbed restarts when a minimisation ends at a saddle
AGREE = 1e-6             # the multistart stops after two starts whose energies agree to this
SPREAD_WARN = 5e-3       # the reason warns when the starts' minima differ by more than this


def _spread(energies) -> float:
    """Relative gap between the highest and the lowest of the finite ``energies``."""
    e = [v for v in energies if math.isfinite(v)]
    return (max(e) - min(e)) / abs(min(e)) if len(e) > 1 and min(e) != 0 else 0.0


def _spread_warning(spread: float) -> str:
    """The reason's warning when a multistart's minima differ by more than SPREAD_WARN."""
    if spread <= SPREAD_WARN:
        return ""
    return (f"; the starts reached minima up to {100 * spread:.2g} % apart in energy: the "
            "lowest is kept, a lower one may exist")


def _same_minimum(a, b) -> bool:
    """Two converged minimisations that ended at the same energy (to ``AGREE``, relative)."""
    return (a.converged and b.converged and math.isfinite(a.energy)
            and abs(a.energy - b.energy) <= AGREE * max(abs(a.energy), abs(b.energy)))
LAM_BOUND_PENALTY = 1e4  # lam_bounds: stiffness of the exterior penalty of the first stage
SEQUENCE_ABOVE = 4000    # solve(coarse="auto") sequences targets with more cells than this
COARSE_CELLS = 600       # cells of the coarsest level
LEVEL_FACTOR = 6         # cell-count ratio between levels


def sequence_levels(n_cells: int, coarse: int = COARSE_CELLS,
                    factor: int = LEVEL_FACTOR) -> list:
    """Cell counts of the coarse levels below a mesh of ``n_cells``: ``coarse``, ×``factor``,
    … while a further level would leave less than 1.5× to the fine mesh."""
    levels = [coarse]
    while levels[-1] * factor * 1.5 < n_cells:
        levels.append(levels[-1] * factor)
    return levels


def _better(a, b) -> bool:
    """Is minimisation result ``a`` a better minimum than ``b`` (converged first, then lower)?"""
    if a.converged != b.converged:
        return a.converged
    return math.isfinite(a.energy) and (not math.isfinite(b.energy) or a.energy < b.energy)


def _zero_mode_pins(director: Director, nu: float, pin: Pin | None) -> tuple:
    """Rigid motions of u that leave Π invariant: those of the director (for ν = −1, ā = λ² I
    ignores the director, so all of them), restricted to those that map the pin curve onto
    itself."""
    modes = {"tx", "ty", "rot"} if nu == -1 else set(director.zero_modes)
    if pin is not None:
        modes &= set(getattr(pin.curve, "symmetries", ()))
    return tuple(sorted(modes))


class InverseProblem:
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
        dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": quadrature_degree})
        self.Ws_expr = metric.W_s(C, psi, lam, nu)
        energy = (self.Ws_expr + metric.W_r(lam / self.lam_rest, self.Gamma)) * dx
        self._energy_free, self._s, self.k_bounds = energy, s, None
        if self.lam_bounds is not None:
            # lam_bounds: an exterior penalty k (s − log hi)₊² + k (log lo − s)₊² first (see solve)
            energy = energy + self._bound_penalty(self.lam_bounds, dx)
        self.k_pin = None
        pin_energy = None
        if pin is not None:
            self.k_pin, pin_energy = pin.penalty(mesh, u)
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
        self.problem = EnergyProblem(energy, self.w, bcs=self.bcs, admissible=self._admissible)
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
                                                          admissible=self._admissible)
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
        geom = compat.cell_geometry_nodes(mesh)
        ux = compat.cell_dofs(W.sub(0).sub(0))
        uy = compat.cell_dofs(W.sub(0).sub(1))
        self._cell_ux, self._cell_uy = ux[:n_own], uy[:n_own]
        self._all_s = compat.cell_dofs(W.sub(1))[:, 0]
        self._cell_s = self._all_s[:n_own]
        n_nodes = mesh.geometry.x.shape[0]
        self._node_ux = np.full(n_nodes, -1, dtype=np.int64)
        self._node_uy = np.full(n_nodes, -1, dtype=np.int64)
        self._node_ux[geom.ravel()] = ux.ravel()
        self._node_uy[geom.ravel()] = uy.ravel()

    def node_positions(self) -> np.ndarray:
        a = self.w.x.array
        return np.column_stack([a[self._node_ux], a[self._node_uy]])

    def _flat_triangles(self):
        a = self.w.x.array
        return np.stack([a[self._cell_ux], a[self._cell_uy]], axis=-1)  # (n, 3, 2)

    @staticmethod
    def _signed_areas(P):
        e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
        return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])

    def reset(self, flat_xy=None, lam=1.0) -> None:
        """Initial state: u = reference X of the target (or ``flat_xy`` per geometry node, or a
        projection on the best-fit plane for a user mesh), λ = ``lam``."""
        X = flat_xy if flat_xy is not None else self.target.X
        if X is None:
            X = _plane_projection(self.mesh)
        X = np.asarray(X, float)
        a = self.w.x.array
        a[self._node_ux] = X[:, 0]
        a[self._node_uy] = X[:, 1]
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
            i = int(np.argmin(score)) if len(score) else -1
            best = (float(score[i]) if i >= 0 else math.inf, comm.rank)
            _, owner = comm.allreduce(best, op=MPI.MIN)
            P = mesh.geometry.x[i].copy() if comm.rank == owner else None
            return comm.bcast(P, root=owner)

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

    def _starts(self, starts) -> list:
        """The extra starts of a multistart, as (name, λ₀ or None, shift (2,) or None, Γ
        schedule): every start begins at the given flat state, λ₀ uniform (None: the given
        λ), u shifted rigidly, and is minimised at each Γ of the schedule, the last being
        the problem's Γ."""
        if starts in (1, None, False):
            return []
        G = float(self.Gamma.value)
        if starts != "auto":
            return [(f"λ₀={float(v):.4g}", float(v), None, ()) for v in starts]
        lam_a = self.area_matched_lambda()
        out = [(f"λ₀={lam_a:.4g} (area-matched)", lam_a, None, ())]
        if abs(lam_a - 1) > 1e-3:
            lam_o = 1 + math.copysign(OPPOSITE_STEP, 1 - lam_a)
            out.append((f"λ₀={lam_o:g}", lam_o, None, ()))
        if G > 0:
            out.append(("Γ-continuation", None, None, tuple(f * G for f in GAMMA_STEPS)))
        modes = set(_zero_mode_pins(self.director, self.nu, self.pin))
        if not {"tx", "ty"} & modes and self.pin is None:
            d = SHIFT * self._flat_size()
            shifts = [(d, 0.0)] if "rot" in modes else [(d, 0.0), (0.0, d)]
            out += [(f"shift ({sx:.3g}, {sy:.3g})", lam_a, np.array([sx, sy]), ())
                    for sx, sy in shifts]
        return out

    def _minimise(self, options, **kw):
        """One minimisation from the current state that ends at a minimum, not a saddle.

        Newton stops on a small gradient, so it can stop at a saddle — measured on the
        800-cell cone Λ = 0.85, ν = −½, Γ = 5e-3 from λ = 1: "converged" with one Hessian
        eigenvalue −4.9e-4. A converged state is therefore checked for negative curvature
        (:func:`minimise.negative_curvature`, one LDLᵀ factorisation); a saddle is left along
        its direction of negative curvature (:func:`minimise.escape_saddle`) and minimised
        again, up to ``SADDLE_TRIES`` times; a state still at a saddle is reported not
        converged."""
        r = minimise(self.problem, options, **kw)
        if not r.converged:
            return r
        n_neg = negative_curvature(self.problem)
        tries = 0
        while n_neg > 0 and tries < SADDLE_TRIES:
            tries += 1
            if not escape_saddle(self.problem):
                break
            self._refresh_bcs()
            r2 = minimise(self.problem, options, **kw)
            r2.iterations += r.iterations
            r = r2
            if not r.converged:
                break
            n_neg = negative_curvature(self.problem)
        if r.converged and n_neg > 0:
            r.converged = False
            r.reason = (f"{r.reason}, but at a saddle ({n_neg} negative Hessian directions) "
                        f"after {tries} attempt(s) to leave it")
        elif tries:
            r.reason = f"{r.reason} (left {tries} saddle(s) along negative curvature)"
        return r

    def _flat_size(self) -> float:
        """√(area / π) of the current flat state: the radius of a disk of its area."""
        A = self.mesh.comm.allreduce(
            float(np.abs(self._signed_areas(self._flat_triangles()[: compat.owned_cells(
                self.mesh)])).sum()))
        return math.sqrt(A / math.pi)

    def _begin(self, x0, lam0, shift, gammas, options, **kw):
        """Put the problem at a start of :meth:`_starts` from state ``x0`` and run its Γ
        schedule (the problem's Γ restored after). Returns the iterations spent, or None if
        the start is not admissible."""
        self._apply_start(x0, lam0, shift)
        if not math.isfinite(self.problem.energy()):
            return None
        its, G = 0, float(self.Gamma.value)
        for g in gammas:
            self.Gamma.value = g
            its += minimise(self.problem, options, **kw).iterations
        self.Gamma.value = G
        return its

    def _apply_start(self, x0, lam0, shift) -> None:
        self.problem.set_state(x0)
        a = self.w.x.array
        if lam0 is not None:
            a[self._all_s] = math.log(lam0)
        if shift is not None:
            a[self._node_ux] += shift[0]
            a[self._node_uy] += shift[1]
        self.w.x.scatter_forward()
        self._refresh_bcs()

    def _refresh_bcs(self) -> None:
        """The rigid-mode pins hold the current state's values (a new start, a shift)."""
        for g, dofs in self._bc_values:
            g.x.array[dofs[1]] = self.w.x.array[dofs[0]]

    def solve(self, options: MinimiseOptions | None = None, starts="auto", coarse="auto",
              **kw) -> InverseResult:
        """Minimise Π and judge the minimum (:meth:`judge`).

        ``coarse``: mesh sequencing. ``"auto"`` (default): an analytic target (one with a
        reference domain and map, :func:`targets.at_resolution`) of more than
        ``SEQUENCE_ABOVE`` cells, solved from the default start (:meth:`reset` without
        arguments), is first solved on coarser meshes of the same target
        (:func:`sequence_levels`: ``COARSE_CELLS``, then ×``LEVEL_FACTOR``), each level started
        from the previous one's u and λ, the finest from the last coarse level; the
        multistart (``starts``) runs on the coarsest level only. A list of cell counts gives
        the levels; ``None`` solves on this mesh only. If the fine Newton does not converge
        from the transferred start, the direct solve is run and the reason says so.
        ``stats["levels"]`` records every level (cells, iterations, energy, time).

        With ``lam_bounds`` (see :func:`solve`): :meth:`_solve_bounded`."""
        if self.lam_bounds is not None:
            return self._solve_bounded(options, starts, coarse, **kw)
        levels = self._levels(coarse)
        if levels:
            return self._solve_sequenced(levels, options, starts, **kw)
        return self._solve_here(options, starts, **kw)

    def _solve_bounded(self, options, starts, coarse, **kw) -> InverseResult:
        """Minimise Π on lo ≤ λ ≤ hi (``lam_bounds``) in two stages. (1) The solve of
        :meth:`solve` (multistart; mesh sequencing, whose coarse levels are unbounded) on Π plus
        the exterior penalty k (s − log hi)₊² + k (log lo − s)₊² (k = ``LAM_BOUND_PENALTY``;
        s = log λ): the robust unconstrained Newton with its saddle check, λ within about
        (force on s)/2k of the bounds. (2) From that state with s
        projected onto [log lo, log hi], TAO's bound-constrained Newton (bnls) on the exact
        bounds (the penalty vanishes inside them). TAO alone from the flat start fails on the
        twister (its first line search meets folded triangles). A stage that does not converge,
        or a final λ outside the bounds beyond round-off, is reported not converged."""
        t0 = time.perf_counter()
        levels = self._levels(coarse)
        first = (self._solve_sequenced(levels, options, starts, **kw) if levels
                 else self._solve_here(options, starts, **kw))
        stage1 = first.reason.split("; not solved:")[0]  # the verdict is made again below
        out = self._on_bounds(first.converged, stage1, first.iterations, options, **kw)
        out.minimiser = {"penalised": first.minimiser, **out.minimiser}
        out.stats["starts"] = first.stats.get("starts")
        if "levels" in first.stats:
            out.stats["levels"] = first.stats["levels"]
        out.time = time.perf_counter() - t0
        return self.judge(out)

    def _on_bounds(self, ok: bool, reason: str, iterations: int, options, **kw) -> InverseResult:
        """Stage (2) of :meth:`_solve_bounded` from the current state (the minimum of the
        penalised Π; ``ok``: whether it was reached): s projected onto [log lo, log hi], then
        TAO bnls on the exact bounds. The result (not yet judged) records
        ``stats["lam_bounds"]``, ``stats["frac_at_bounds"]`` (cells within 1e-9, relative, of a
        bound) and ``minimiser["bounded"]``; a λ outside the bounds beyond round-off makes it
        not converged."""
        lo, hi = self.lam_bounds
        opt = options or MinimiseOptions()
        lo_hi = []
        for k, b in enumerate(self.lam_bounds):
            f = dolfinx.fem.Function(self.W)
            f.x.array[:] = PETSc.NINFINITY if k == 0 else PETSc.INFINITY
            if b is not None:
                f.x.array[self._all_s] = math.log(b)
            lo_hi.append(f)
        a = self.w.x.array
        a[self._all_s] = np.clip(a[self._all_s], lo_hi[0].x.array[self._all_s],
                                 lo_hi[1].x.array[self._all_s])
        self.w.x.scatter_forward()
        self._refresh_bcs()
        polish = minimise(self.problem, MinimiseOptions(**{
            **opt.__dict__, **kw, "method": "tao", "lower": lo_hi[0], "upper": lo_hi[1]}))
        out = self.result(ok and polish.converged,
                          f"{reason}; on the exact bounds (TAO bnls): {polish.reason}",
                          iterations + polish.iterations, polish.energy)
        out.minimiser = {"bounded": polish.summary()}
        out.stats["lam_bounds"] = self.lam_bounds
        at = np.zeros(len(out.lam_cells), bool)
        if lo is not None:
            at |= out.lam_cells <= lo * (1 + 1e-9)
        if hi is not None:
            at |= out.lam_cells >= hi * (1 - 1e-9)
        out.stats["frac_at_bounds"] = self.mesh.comm.allreduce(int(at.sum())) / max(
            out.stats["n_cells"], 1)
        if ((lo is not None and out.stats["lam_min"] < lo * (1 - 1e-9))
                or (hi is not None and out.stats["lam_max"] > hi * (1 + 1e-9))):
            out.converged = False
            out.reason += (f"; λ outside the bounds: [{out.stats['lam_min']:.6g}, "
                           f"{out.stats['lam_max']:.6g}] ⊄ {self.lam_bounds}")
        return out

    def _levels(self, coarse) -> list:
        if coarse is None or coarse is False:
            return []
        t = self.target
        if t.R is None or t.reference is None or self.director.cell_values is not None:
            if coarse == "auto":
                return []
            raise InverseInputError("mesh sequencing needs an analytic target (a reference "
                                    "domain and map) and an analytic director")
        n = self.mesh.comm.allreduce(compat.owned_cells(self.mesh))
        if coarse == "auto":
            return sequence_levels(n) if (self._fresh and n > SEQUENCE_ABOVE) else []
        levels = [int(c) for c in coarse]
        if any(c < 10 or c >= n for c in levels) or levels != sorted(levels):
            raise InverseInputError(f"coarse levels must increase and lie in [10, {n}) cells; "
                                    f"got {levels}")
        return levels

    def _solve_sequenced(self, levels, options, starts, **kw) -> InverseResult:
        """Each start of the multistart followed through every level to this mesh, the
        lowest fine minimum kept: the coarse energies do not rank the fine minima (measured on
        the 18k cone Λ = 0.85, ν = −½, Γ = 1e-4: the coarse minimum lowest by 16 % refines to
        the fine minimum highest by 19 %). The starts after the area-matched one run only when
        the first two disagree on this mesh (``AGREE``)."""
        t0 = time.perf_counter()
        probs = [self._level(n) for n in levels]
        first = probs[0]
        specs = [("given", None, None, ())] + first._starts(starts)
        x0 = first.problem.state_vector()
        runs, best, best_x = [], None, None
        for k, (name, lam0, shift, gammas) in enumerate(specs):
            if (k == 2 and starts == "auto" and len(runs) == 2
                    and _same_minimum(runs[0]["fine"], runs[1]["fine"])):
                break  # the given and the area-matched start agree on the fine mesh
            its = first._begin(x0, lam0, shift, gammas, options, **kw)
            if its is None:
                continue
            info, note = [], ""
            for i, p in enumerate(probs):
                if i:
                    p.start_from(probs[i - 1].transfer_state())
                r = p._minimise(options, **kw)
                info.append({"n_cells": p.mesh.comm.allreduce(compat.owned_cells(p.mesh)),
                             "iterations": r.iterations + (its if i == 0 else 0),
                             "energy": r.energy, "converged": r.converged})
                if not r.converged:
                    note = f"level of {info[-1]['n_cells']} cells: {r.reason}"
                    break
            if note:
                runs.append({"start": name, "levels": info, "fine": None, "note": note})
                continue
            self.start_from(probs[-1].transfer_state())
            fine = self._minimise(options, **kw)
            runs.append({"start": name, "levels": info, "fine": fine})
            if best is None or _better(fine, best["fine"]):
                best = runs[-1]
                if best_x is not None:
                    best_x.destroy()
                best_x = self.problem.state_vector()
        x0.destroy()
        done = [r for r in runs if r["fine"] is not None]
        if best is None or not best["fine"].converged:
            why = "; ".join(r.get("note") or r["fine"].reason for r in runs) or "no start"
            self.reset()
            out = self._solve_here(options, starts, **kw)
            out.reason = f"{out.reason} (direct solve: mesh sequencing failed: {why})"
            out.stats["levels"] = [d for r in runs for d in r["levels"]]
            out.time = time.perf_counter() - t0
            return out
        self.problem.set_state(best_x)
        self._refresh_bcs()
        best_x.destroy()
        res = best["fine"]
        out = self.result(res.converged, res.reason, res.iterations, res.energy)
        out.minimiser = res.summary()
        out.stats["levels"] = best["levels"]
        out.stats["starts"] = [{"start": r["start"], "converged": r["fine"] is not None
                                and r["fine"].converged,
                                "energy": r["fine"].energy if r["fine"] else math.nan,
                                "coarse_energy": r["levels"][0]["energy"],
                                "iterations": sum(d["iterations"] for d in r["levels"])
                                + (r["fine"].iterations if r["fine"] else 0)} for r in runs]
        out.stats["start_spread"] = _spread(
            [r["fine"].energy for r in done if r["fine"].converged])
        out.iterations = sum(s["iterations"] for s in out.stats["starts"])
        out.reason = (f"{out.reason} (mesh sequencing "
                      f"{' → '.join(str(d['n_cells']) for d in best['levels'])} → "
                      f"{out.stats['n_cells']} cells; lowest of {len(runs)} starts: "
                      f"{best['start']}){_spread_warning(out.stats['start_spread'])}")
        out.time = time.perf_counter() - t0
        self._fresh = False
        return self.judge(out)

    def _level(self, n: int) -> InverseProblem:
        """The problem on the ``n``-cell mesh of this target, built (meshed, forms compiled)
        once and kept; later calls move it to the target's current map and parameters."""
        prob = self._levels_cache.get(n)
        if prob is None:
            prob = self._levels_cache[n] = InverseProblem(
                targets.at_resolution(self.target, n), self.director, self.nu,
                float(self.Gamma.value), self.pin, self.quadrature_degree, self.criteria,
                float(self.lam_rest.value))
        else:
            if prob.target.R is not self.target.R:
                targets.remap(prob.target, self.target.R)
            prob.Gamma.value = self.Gamma.value
            prob.lam_rest.value = self.lam_rest.value
        prob.reset()
        return prob

    def transfer_state(self) -> tuple:
        """The current state on every rank as arrays of the reference domain: (TX (m, 3, 2)
        reference X of the owned cells' vertices, TU (m, 3, 2) u there, S (m, 3, 1) log λ per
        cell), for :meth:`start_from` of another mesh of the same target. Collective."""
        n = compat.owned_cells(self.mesh)
        geom = compat.cell_geometry_nodes(self.mesh)[:n]
        comm = self.mesh.comm
        TX = np.vstack(comm.allgather(self.target.X[geom]))
        TU = np.vstack(comm.allgather(self.node_positions()[geom]))
        S = np.concatenate(comm.allgather(self.w.x.array[self._cell_s]))
        return TX, TU, np.repeat(S[:, None, None], 3, axis=1)

    def start_from(self, state) -> None:
        """Start from another mesh's state (:meth:`transfer_state`): u linear on its cells at
        this mesh's reference nodes, λ of the cell holding each centroid."""
        TX, TU, S = state
        X = self.target.X
        u = meshing.linear_on_cells(TX, TU, X)
        C = X[compat.cell_geometry_nodes(self.mesh)].mean(axis=1)
        s = meshing.linear_on_cells(TX, S, C)[:, 0]
        self.reset(flat_xy=u, lam=np.exp(s))

    def _solve_here(self, options: MinimiseOptions | None = None, starts="auto",
                    **kw) -> InverseResult:
        """Minimise Π from the current state (see :meth:`reset`) and judge the minimum.

        Problem III is not convex: at λ = 1 the programmed metric ā = I does not see the
        director, and the flat sheet's offset from a defect is a soft mode with several local
        minima. ``starts="auto"`` therefore also solves from the same flat start with uniform
        λ₀ = the area-matched λ (:meth:`area_matched_lambda`), λ₀ = 1 ± ``OPPOSITE_STEP`` (the
        degeneracy of λ = 1 broken the other way), through a Γ-continuation (``GAMMA_STEPS``
        × Γ, then Γ) and, where translations are not rigid modes and nothing is pinned, with
        the sheet shifted by ``SHIFT`` × its size off the director's features; it keeps the
        lowest admissible converged minimum. The starts after the area-matched one run only
        when it and the given start end at different energies (``AGREE``): a landscape where
        they agree has, in every case measured, one minimum. ``stats["starts"]`` lists every
        start's energy, ``stats["start_spread"]`` is the relative gap between the lowest and
        highest converged minimum, and the reason warns when it exceeds ``SPREAD_WARN``
        (docs/inverse.md, "Minima"). ``starts=1``: the current state only; a list: these
        uniform λ₀ as extra starts."""
        t0 = time.perf_counter()
        extra = self._starts(starts)
        x0 = self.problem.state_vector() if extra else None
        res = self._minimise(options, **kw)
        runs = [("given", res)]
        best_x = self.problem.state_vector() if extra else None
        for k, (name, lam0, shift, gammas) in enumerate(extra):
            if (k == 1 and starts == "auto" and len(runs) == 2
                    and _same_minimum(runs[0][1], runs[1][1])):
                break  # the given and the area-matched start agree: a benign landscape
            its = self._begin(x0, lam0, shift, gammas, options, **kw)
            if its is None:
                continue  # a shift that leaves the director's domain
            r = self._minimise(options, **kw)
            r.iterations += its
            runs.append((name, r))
            if _better(r, res):
                best_x.destroy()
                res, best_x = r, self.problem.state_vector()
        if extra:
            self.problem.set_state(best_x)
            self._refresh_bcs()
            x0.destroy()
            best_x.destroy()
        out = self.result(res.converged, res.reason, res.iterations, res.energy)
        out.minimiser = res.summary()
        if extra:
            out.iterations = sum(r.iterations for _, r in runs)
            out.stats["starts"] = [{"start": n, "energy": r.energy, "converged": r.converged,
                                    "iterations": r.iterations} for n, r in runs]
            out.stats["start_spread"] = _spread([r.energy for _, r in runs if r.converged])
            best = [n for n, r in runs if r is res][0]
            out.reason = (f"{out.reason} (lowest of {len(runs)} starts: {best})"
                          f"{_spread_warning(out.stats['start_spread'])}")
        out.time = time.perf_counter() - t0
        self._fresh = False
        return self.judge(out)

    def judge(self, out: InverseResult) -> InverseResult:
        """What a converged minimisation does not guarantee, checked on the current state and
        written into ``out``: the flat sheet admissible (no folded triangle, the director
        defined) and a pinned boundary on its curve (else ``converged=False``); W_s below
        ``criteria.ws_tol`` in ``criteria.min_fraction`` of the cells (else the minimum is not a
        solution). ``out.solved`` is True only when it converged and every criterion holds;
        ``out.reason`` names each criterion that fails."""
        crit = self.criteria
        msg = self._admissible(self.w)
        if msg is not None:
            out.converged, out.reason = False, f"{out.reason}; final state not admissible: {msg}"
        n = out.stats["n_cells"]
        frac = self.mesh.comm.allreduce(int(np.sum(out.ws_cells < crit.ws_tol))) / max(n, 1)
        out.stats["frac_ws_lt_tol"] = frac
        out.stats["solved_criteria"] = {"ws_tol": crit.ws_tol, "min_fraction": crit.min_fraction}
        failed = []
        if frac < crit.min_fraction:
            # a stationary point with W_s ≫ 0 in many cells does not solve the inverse problem
            # (paper Sec 7.2: pinned ν > 0, incompatible targets)
            failed.append(f"not solved: W_s < {crit.ws_tol:g} in only {100 * frac:.2f} % of "
                          f"cells (needs {100 * crit.min_fraction:g} %)")
        if self.pin is not None:
            tol = self.pin_tolerance()
            out.stats["pin_tolerance"] = tol
            if out.stats["pin_distance_max"] > tol:
                out.converged = False
                failed.append(f"the boundary did not reach the pin curve: max distance "
                              f"{out.stats['pin_distance_max']:.3g} > tol {tol:.3g}")
        if failed:
            out.reason = "; ".join([out.reason, *failed])
        out.solved = bool(out.converged and not failed)
        return out

    def solve_family(self, set_member, taus, tau_start: float = 0.0, dt: float = 0.25,
                     options: MinimiseOptions | None = None, on_member=None,
                     lam_bounds: tuple | None = None) -> list:
        """Solve a family of targets by continuation: ``set_member(τ)`` moves the target (e.g.
        ``targets.remap``); starting from the solved member at ``tau_start`` (solved here
        first), each requested τ is reached from the previous one in adaptive steps with
        warm starts (``minimise.follow_path``). Members are visited outward from
        ``tau_start`` on each side. Returns one InverseResult per requested τ, in the order
        given. A member whose path fails is returned with converged=False and the reason.

        ``lam_bounds``: (lo, hi), every member solved with λ in that range (:func:`solve`):
        the start member by :meth:`_solve_bounded`, the others by :meth:`continue_to` with the
        same bounds. ``None``: the problem's own ``lam_bounds``."""
        with self._lam_bounds_as(lam_bounds):
            return self._solve_family(set_member, taus, tau_start, dt, options, on_member)

    def _solve_family(self, set_member, taus, tau_start, dt, options, on_member) -> list:
        results = {}
        set_member(tau_start)
        self.reset()
        base = self.solve(options)
        start_state = self.problem.state_vector()
        results_start = base
        if on_member is not None and tau_start in taus:
            on_member(tau_start, base)
        for side in (+1, -1):
            self.problem.set_state(start_state)
            set_member(tau_start)
            t_prev = tau_start
            alive = True
            for tau in sorted((t for t in taus if side * (t - tau_start) > 0),
                              key=lambda t: abs(t - tau_start)):
                if not alive:
                    results[tau] = None
                    continue
                res = results[tau] = self.continue_to(set_member, tau, t_prev, dt, options)
                if on_member is not None:
                    on_member(tau, res)
                alive, t_prev = res.minimiser["path_converged"], tau
        if tau_start in taus:
            results[tau_start] = results_start
        out = []
        for tau in taus:
            r = results.get(tau)
            if r is None:
                r = InverseResult(False, f"not reached: an earlier member on the path to τ = {tau}"
                                  " failed", 0, math.nan, 0.0, np.zeros(0), np.zeros(0),
                                  np.zeros((0, 2)), np.zeros((0, 2)))
            out.append(r)
        return out

    def continue_to(self, set_member, tau: float, tau_from: float, dt: float = 0.25,
                    options: MinimiseOptions | None = None,
                    lam_bounds: tuple | None = None) -> InverseResult:
        """From the current state, the solved member ``tau_from``, follow the family to member
        ``tau`` (``set_member(τ)`` moves the target) in adaptive steps with warm starts
        (``minimise.follow_path``); the end state is checked for negative curvature (see
        :meth:`_minimise`) and judged. ``minimiser`` records the path (``path_steps``,
        ``failed_steps``, ``taus``, ``path_converged``).

        ``lam_bounds``: (lo, hi), λ held in that range (:func:`solve`): the path on Π plus the
        exterior penalty of the bounds, then the end state on the exact bounds (TAO bnls,
        :meth:`_on_bounds`). ``None``: the problem's own ``lam_bounds`` (an unbounded problem
        follows the path on Π alone)."""
        with self._lam_bounds_as(lam_bounds):
            return self._continue_to(set_member, tau, tau_from, dt, options)

    def _continue_to(self, set_member, tau, tau_from, dt, options) -> InverseResult:
        t0 = time.perf_counter()
        path = follow_path(self.problem, set_member, t_end=tau, t_start=tau_from, dt=dt,
                           dt_max=dt, options=options)
        ok = bool(path.converged and path.steps and path.steps[-1].result.converged)
        reason, its = path.reason, path.iterations
        if ok:
            end = self._minimise(options)
            ok, its = end.converged, its + end.iterations
            if "saddle" in end.reason:
                reason = f"{reason}; {end.reason}"
        if getattr(self, "lam_bounds", None) is None:
            res = self.result(ok, reason, its, self.problem.energy())
        else:
            res = self._on_bounds(ok, reason, its, options)
        res.time = time.perf_counter() - t0
        res.minimiser = {**res.minimiser, "path_steps": len(path.steps),
                         "failed_steps": path.n_failed, "taus": [st.t for st in path.steps],
                         "path_converged": path.converged}
        return self.judge(res)

    def cell_values(self):
        """(λ per owned cell, cell-average W_s per owned cell)."""
        lam = np.exp(self.w.x.array[self._cell_s])
        b = dolfinx.fem.petsc.assemble_vector(self._ws_form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        a = dolfinx.fem.petsc.assemble_vector(self._area_form)
        a.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        n = compat.owned_cells(self.mesh)
        qdofs = compat.cell_dofs(self._Q)[:n, 0]
        bs, av = b.getArray(), a.getArray()
        ws = bs[qdofs] / av[qdofs]
        b.destroy()
        a.destroy()
        return lam, ws

    def _pinned_facet_nodes(self):
        ft = self.mesh.facet_tags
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
          lam_rest: float = 1.0, lam_bounds: tuple | None = None, **kw) -> InverseResult:
    """Solve Problem III for one target (see module docstring). ``pin``: a meshing.Domain (pin
    the outer boundary onto its curve) or a :class:`Pin`; ``criteria``: when the minimum counts
    as solved (:class:`SolvedCriteria`); ``lam_rest``: the λ the tie-breaker W_r pulls towards
    (default 1, the paper's); ``lam_bounds``: (lo, hi), the range of λ the material reaches
    (None for an open side; :meth:`InverseProblem.solve`). Keyword arguments go to the
    minimiser (e.g. ``method="tao"``)."""
    if isinstance(pin, meshing.Domain):
        pin = Pin(pin)
    prob = InverseProblem(target, director, nu, Gamma, pin, quadrature_degree, criteria,
                          lam_rest, lam_bounds)
    return prob.solve(options, **kw)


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

    from . import directors as _directors
    from . import userdata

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
