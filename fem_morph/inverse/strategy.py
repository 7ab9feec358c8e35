"""How an inverse problem is solved, for every inverse problem of fem-morph: the saddle check
after every minimisation, the multistart (the lowest minimum kept), mesh sequencing (coarse
levels built once and followed to the fine mesh), the verdict, and family members by
continuation. :class:`InverseStrategy` is the abstract base of the λ-inverse
(:class:`.lam.InverseProblem`) and of the director inverse (:class:`.director.DirectorProblem`):
it defines every attribute it reads and declares, as abstract methods, what each problem
supplies — its fields, its start, its admissibility and its result (docs/inverse.md).
"""
from __future__ import annotations

import abc
import contextlib
import math
import time

import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat, meshing, metric, targets
from ..minimise import (
    EnergyProblem,
    escape_saddle,
    follow_path,
    minimise,
    negative_curvature,
    newton_inertia,
    releasing,
)
from .common import (
    InverseInputError,
    InverseOptions,
    InverseResult,
    SolvedCriteria,
    plane_projection,
)

OPPOSITE_STEP = 0.05     # starts="auto": also λ₀ = 1 ± this, on the other side of 1
GAMMA_STEPS = (100.0, 10.0)  # ... a start through Γ-continuation 100Γ → 10Γ → Γ
SHIFT = 0.2              # ... and starts with the sheet shifted by SHIFT × its size
SADDLE_TRIES = 2         # perturbed restarts when a minimisation ends at a saddle
AGREE = 1e-6             # the multistart stops after two starts whose energies agree to this
SPREAD_WARN = AGREE      # the reason warns when the starts' minima differ by more than this:
                         # when they are not one minimum (AGREE), however close in energy
INERTIA_STEP = math.inf  # a saddle check reads the last Newton factorisation's inertia when the
                         # state moved by at most this (largest change of an unknown) since it:
                         # any move of a converged Newton run, the forward shell's rule
SEQUENCE_ABOVE = 4000    # coarse="auto" sequences targets with more cells than this
COARSE_CELLS = 600       # cells of the coarsest level
LEVEL_FACTOR = 6         # cell-count ratio between levels
SERIAL_LEVELS_BELOW = 25000  # coarse levels of fewer cells are solved by every rank alone
                             # (MPI.COMM_SELF): the same numbers, so the same decisions, on any
                             # rank count; so is a λ-inverse's fine mesh of fewer cells (its
                             # serial twin, lam.InverseProblem._serial_twin)


def _spread(energies) -> float:
    """Relative gap between the highest and the lowest of the finite ``energies``."""
    e = [v for v in energies if math.isfinite(v)]
    return (max(e) - min(e)) / abs(min(e)) if len(e) > 1 and min(e) != 0 else 0.0


def _spread_warning(spread: float) -> str:
    """The reason's warning when a multistart's minima differ by more than SPREAD_WARN."""
    if spread <= SPREAD_WARN:
        return ""
    return (f"; the starts reached different minima, up to {100 * spread:.2g} % apart in "
            "energy: the lowest is kept, a lower one may exist")


def _same_energy(a: float, b: float) -> bool:
    """Two finite energies equal to ``AGREE``, relative."""
    return (math.isfinite(a) and math.isfinite(b)
            and abs(a - b) <= AGREE * max(abs(a), abs(b)))


def _same_minimum(a, b) -> bool:
    """Two converged minimisations that ended at the same energy (to ``AGREE``, relative);
    False when either start did not reach the fine mesh (None)."""
    return (a is not None and b is not None and a.converged and b.converged
            and _same_energy(a.energy, b.energy))


def _agreed(runs) -> bool:
    """Whether the first two converged starts of a sequenced multistart (``runs``: records of
    :meth:`InverseStrategy._solve_sequenced`, failed ones skipped) reached the same fine
    minimum: a start that joined another on a coarse level agrees with it."""
    ok = [r for r in runs if r["fine"] is not None and r["fine"].converged]
    return len(ok) >= 2 and _same_minimum(ok[0]["fine"], ok[1]["fine"])


def _same_start(spec, earlier, lam_given) -> int | None:
    """The index in ``earlier`` of a start of the multistart that begins at the state ``spec``
    begins at, or None: starts are (name, λ₀ or None, shift or None, Γ schedule); λ₀ = None
    is the given λ, uniform ``lam_given`` (or None when not uniform). Such a start is the same
    computation as the earlier one and cannot reach another minimum: it is not tried."""
    def state(sp):
        _, lam0, shift, gammas = sp
        lam = lam_given if lam0 is None else lam0
        return (None if lam is None else float(lam), lam0 is None and lam is None,
                None if shift is None else tuple(float(v) for v in shift), tuple(gammas))

    a = state(spec)
    for j, other in enumerate(earlier):
        b = state(other)
        if (a[1:] == b[1:] and (a[0] == b[0] or (a[0] is not None and b[0] is not None
                                                and abs(a[0] - b[0]) <= 1e-12 * abs(b[0])))):
            return j
    return None


def _start_record(r, runs) -> dict:
    """One start of a sequenced multistart as ``stats["starts"]`` lists it."""
    fine = r["fine"]
    rec = {"start": r["start"], "converged": fine is not None and fine.converged,
           "energy": fine.energy if fine is not None else math.nan,
           "coarse_energy": r["levels"][0]["energy"] if r["levels"] else math.nan,
           "level_energies": [d["energy"] for d in r["levels"]],
           "iterations": sum(d["iterations"] for d in r["levels"])
           + (fine.iterations if fine is not None and "joined" not in r else 0)}
    if "joined" in r:
        rec["joined"] = runs[r["joined"]]["start"]
        rec["joined_at"] = r["levels"][-1]["n_cells"] if r["levels"] else 0
    if r.get("not_tried"):
        rec["not_tried"] = r["not_tried"]
    if r.get("note"):
        rec["failed"] = r["note"]
    return rec


def _starts_summary(runs, best) -> str:
    """The reason's account of a multistart: how many starts converged, which is kept, which
    joined another, which failed."""
    ok = [r for r in runs if r["fine"] is not None and r["fine"].converged]
    text = f"lowest of {len(ok)} converged starts: {best['start']}"
    joined = [f"{r['start']} joined {runs[r['joined']]['start']} at {r['levels'][-1]['n_cells']}"
              f" cells" for r in runs if "joined" in r and r["levels"]]
    joined += [f"{r['start']} not tried (the start of {runs[r['joined']]['start']})"
               for r in runs if "joined" in r and not r["levels"]]
    failed = [r["start"] for r in runs if r["fine"] is None or not r["fine"].converged]
    if joined:
        text += f"; {', '.join(joined)}"
    if failed:
        text += f"; failed, not compared: {', '.join(failed)}"
    return text


def sequence_levels(n_cells: int, coarse: int = COARSE_CELLS,
                    factor: int = LEVEL_FACTOR) -> list:
    """Cell counts of the coarse levels below a mesh of ``n_cells``: ``coarse``, ×``factor``,
    … while a further level would leave less than 1.5× to the fine mesh."""
    levels = [coarse]
    while levels[-1] * factor * 1.5 < n_cells:
        levels.append(levels[-1] * factor)
    return levels


def _better(a, b) -> bool:
    """Is minimisation result ``a`` a better minimum than ``b``: converged first, then lower
    by more than ``AGREE`` (relative). Minima equal to ``AGREE`` keep the earlier start, so the
    choice does not depend on round-off (the same on any rank count)."""
    if a.converged != b.converged:
        return a.converged
    if not math.isfinite(a.energy):
        return False
    return not math.isfinite(b.energy) or (a.energy < b.energy
                                           and not _same_energy(a.energy, b.energy))


class InverseStrategy(abc.ABC):
    """An inverse problem on one target mesh: flat positions u ∈ CG1 (the first field of the
    mixed unknown ``w``) and the problem's own fields, with forms compiled once and solved
    repeatedly (see the module docstring).

    A subclass calls ``__init__`` first, then builds its space ``W``, the Function ``w``, its
    dof indices (:meth:`_setup_indices`), the start (:meth:`reset`), the rigid-mode pins
    (:meth:`_rigid_bcs`), its :class:`EnergyProblem` ``problem`` and the cell averages of
    W_s (:meth:`_cell_forms`)."""

    def __init__(self, target: targets.Target, nu: float, Gamma: float, pin,
                 quadrature_degree: int, criteria: SolvedCriteria | None):
        mesh = target.mesh
        if mesh.geometry.dim != 3 or mesh.topology.dim != 2:
            raise InverseInputError("the target must be a triangle mesh in 3D (2D cells, gdim 3)")
        self.target, self.nu, self.pin, self.mesh = target, nu, pin, mesh
        self.criteria = criteria if criteria is not None else SolvedCriteria()
        self.quadrature_degree = quadrature_degree
        self.Gamma = dolfinx.fem.Constant(mesh, PETSc.ScalarType(Gamma))
        self.lam_bounds = None        # (lo, hi) of λ, where the problem has a λ unknown
        self.k_pin = None             # the pin's stiffness (a Constant) if pinned
        self.W = self.w = None        # the mixed space and its unknown (u first)
        self.problem: EnergyProblem | None = None
        self.bcs = []                 # the rigid-mode pins (_rigid_bcs) ...
        self._bc_values = []          # ... and the Functions holding their values
        self._levels_cache = {}       # coarse levels of mesh sequencing, by cell count
        # saddle checks answered by Newton's last factorisation / by a factorisation of their own
        self._inertia_reads = self._inertia_checks = 0
        self._orientation = 1.0       # the sign of the flat triangles' areas (reset)
        self._fresh = True            # the state is the default start (reset without arguments)
        self._origin = "reference"    # how the state was made: reference, given, conformal, solved
        self._verdict = True          # judge() writes its verdict (False: a serial twin's solve,
        #                               judged on the partitioned problem it is copied to)
        # dofs of u: per owned cell (n, 3) and per geometry node, set by _setup_indices
        self._cell_ux = self._cell_uy = self._node_ux = self._node_uy = None
        self._ws_form = self._area_form = self._Q = None   # cell averages of W_s (_cell_forms)

    # -- what each problem supplies ----------------------------------------------------------
    @abc.abstractmethod
    def _setup_indices(self) -> None:
        """Set the dof indices of u (``_cell_ux``, ``_cell_uy``, ``_node_ux``, ``_node_uy``)
        and of the problem's own fields."""

    @abc.abstractmethod
    def reset(self, flat_xy=None, **fields) -> None:
        """Put the problem at its default start, or at ``flat_xy`` and the given fields."""

    @abc.abstractmethod
    def _admissible(self, w) -> str | None:
        """None if the current state is admissible, else why not (collective)."""

    @abc.abstractmethod
    def cell_values(self) -> tuple:
        """(λ per owned cell, cell-average W_s per owned cell)."""

    @abc.abstractmethod
    def result(self, converged, reason, iterations, energy):
        """The result of the current state (not yet judged)."""

    @abc.abstractmethod
    def solve(self, options=None, **keywords):
        """Minimise Π and judge the minimum."""

    @abc.abstractmethod
    def _not_sequenceable(self) -> str:
        """"" when the problem can be meshed again at other resolutions, else what it lacks."""

    @abc.abstractmethod
    def _level(self, n: int) -> InverseStrategy:
        """The problem on the ``n``-cell mesh of this target, built once and kept."""

    @abc.abstractmethod
    def _cell_state(self) -> np.ndarray:
        """The problem's own fields per owned cell, (n, k), carried to another mesh by
        :meth:`transfer_state`."""

    @abc.abstractmethod
    def start_from(self, state) -> None:
        """Start from another mesh's state (:meth:`transfer_state`)."""

    # -- hooks with a default ----------------------------------------------------------------
    def _starts(self, starts) -> list:
        """The extra starts of a multistart (see :meth:`_begin`): none by default."""
        return []

    def _set_uniform_lam(self, lam0: float) -> None:
        """Set λ = ``lam0`` in every cell (a start of the multistart): a problem with a λ
        unknown overrides it."""
        raise InverseInputError("this problem has no λ unknown to start from")

    def _uniform_lam(self) -> float | None:
        """The λ of every cell when the current state's λ is uniform (equal to round-off,
        1e-12 relative, on every rank), else None; None for a problem without a λ unknown."""
        return None

    def _energy_problems(self) -> list:
        """Every EnergyProblem the problem made (their solvers freed at the end of a solve)."""
        return [self.problem]

    @contextlib.contextmanager
    def _lam_bounds_as(self, bounds):
        """Within the block, solve with λ in ``bounds``: a problem with a λ unknown overrides
        it; here only ``None`` (no bounds) is possible."""
        if bounds is not None:
            raise InverseInputError("λ bounds need a problem with a λ unknown")
        yield

    def _path_result(self, ok: bool, reason: str, iterations: int, opt: InverseOptions):
        """The result at the end of a family path (:meth:`continue_to`), not yet judged."""
        return self.result(ok, reason, iterations, self.problem.energy())

    # -- the flat state ----------------------------------------------------------------------
    def node_positions(self) -> np.ndarray:
        """u per local geometry node, (n_nodes, 2)."""
        a = self.w.x.array
        return np.column_stack([a[self._node_ux], a[self._node_uy]])

    def _flat_triangles(self):
        """u at the vertices of every local cell, (n, 3, 2)."""
        a = self.w.x.array
        return np.stack([a[self._cell_ux], a[self._cell_uy]], axis=-1)  # (n, 3, 2)

    _signed_areas = staticmethod(meshing.signed_areas)

    def _orient(self) -> None:
        """Take the orientation of the flat triangles from the current u (the sign most of
        their areas have, relative to the cells' vertex order); refuse a flattening with
        zero-area or folded triangles. Collective."""
        areas = self._signed_areas(self._flat_triangles())
        comm = self.mesh.comm
        if comm.allreduce(int(np.sum(np.abs(areas) < 1e-300))) > 0:
            raise InverseInputError("the initial flattening has zero-area triangles")
        n_pos = comm.allreduce(int(np.sum(areas > 0)))
        self._orientation = 1.0 if 2 * n_pos >= comm.allreduce(len(areas)) else -1.0
        n_bad = comm.allreduce(int(np.sum(np.sign(areas) != self._orientation)))
        if n_bad:
            raise InverseInputError(f"the initial flattening folds {n_bad} triangles; give a "
                                    "flattening without folds (flat_xy)")

    def _folded(self, P=None) -> str | None:
        """Why the flat state ``P`` (default the current one) is not admissible by its
        triangles — folded or degenerate ones, against :meth:`_orient` — or None. Collective."""
        areas = self._signed_areas(self._flat_triangles() if P is None else P)
        n_fold = self.mesh.comm.allreduce(int(np.sum(areas * self._orientation <= 0)))
        return f"{n_fold} flat triangles folded or degenerate" if n_fold else None

    def _cell_C(self, P=None) -> np.ndarray:
        """C = ∇u ∇uᵀ = Du G⁻¹ Duᵀ per owned cell, (n, 2, 2): on P1 u constant per cell
        (Du = [u₁−u₀, u₂−u₀], G = EᵀE with E the target edges); ``P``: the flat triangles
        (default the current ones)."""
        n = compat.owned_cells(self.mesh)
        geom = compat.cell_geometry_nodes(self.mesh)[:n]
        Y = self.mesh.geometry.x[geom]                       # (n, 3, 3) target vertices
        P = self._flat_triangles()[:n] if P is None else P[:n]
        E = np.stack([Y[:, 1] - Y[:, 0], Y[:, 2] - Y[:, 0]], axis=-1)    # (n, 3, 2)
        Du = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], axis=-1)   # (n, 2, 2)
        G = np.einsum("nki,nkj->nij", E, E)
        return Du @ np.linalg.inv(G) @ np.swapaxes(Du, 1, 2)

    def transfer_state(self) -> tuple:
        """The current state on every rank as arrays of the reference domain: (TX (m, 3, 2)
        reference X of the owned cells' vertices, TU (m, 3, 2) u there, S (m, 3, k) the
        problem's own fields per cell (:meth:`_cell_state`) at its vertices), for
        :meth:`start_from` of another mesh of the same target. Collective."""
        n = compat.owned_cells(self.mesh)
        geom = compat.cell_geometry_nodes(self.mesh)[:n]
        comm = self.mesh.comm
        TX = np.vstack(comm.allgather(self.target.X[geom]))
        TU = np.vstack(comm.allgather(self.node_positions()[geom]))
        S = np.vstack(comm.allgather(self._cell_state()))
        return TX, TU, np.repeat(S[:, None, :], 3, axis=1)

    def _set_flat(self, flat_xy=None) -> None:
        """u := ``flat_xy`` per geometry node, else the reference X of the target, else (a user
        mesh) its projection on the best-fit plane (ghosts not yet updated)."""
        X = flat_xy if flat_xy is not None else self.target.X
        if X is None:
            X = plane_projection(self.mesh)
        X = np.asarray(X, float)
        a = self.w.x.array
        a[self._node_ux] = X[:, 0]
        a[self._node_uy] = X[:, 1]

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

    def _refresh_bcs(self) -> None:
        """The rigid-mode pins hold the current state's values (a new start, a shift)."""
        for g, dofs in self._bc_values:
            g.x.array[dofs[1]] = self.w.x.array[dofs[0]]

    def set_Gamma(self, Gamma: float) -> None:
        self.Gamma.value = metric.check_gamma(Gamma)

    def _cell_forms(self, Ws_expr, dx) -> None:
        """The forms of the per-cell W_s averages ∫ W_s v / ∫ v, v ∈ DG0 (:meth:`_ws_cells`)."""
        Q = compat.function_space(self.mesh, "DG", 0)
        v = ufl.TestFunction(Q)
        self._ws_form = compat.form(Ws_expr * v * dx)
        self._area_form = compat.form(v * dx)
        self._Q = Q

    def _ws_cells(self) -> np.ndarray:
        """Cell-average W_s per owned cell (∫_cell W_s / area, the forms of :meth:`_cell_forms`)."""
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

    def _flat_size(self) -> float:
        """√(area / π) of the current flat state: the radius of a disk of its area."""
        A = self.mesh.comm.allreduce(
            float(np.abs(self._signed_areas(self._flat_triangles()[: compat.owned_cells(
                self.mesh)])).sum()))
        return math.sqrt(A / math.pi)

    def _minimise(self, opt: InverseOptions):
        """One minimisation from the current state that ends at a minimum, not a saddle.

        Newton stops on a small gradient, so it can stop at a saddle — measured on the
        800-cell cone Λ = 0.85, ν = −½, Γ = 5e-3 from λ = 1: "converged" with one Hessian
        eigenvalue −4.9e-4. A converged state is therefore checked for negative curvature
        (:func:`minimise.negative_curvature`, one LDLᵀ factorisation); a saddle is left along
        its direction of negative curvature (:func:`minimise.escape_saddle`) and minimised
        again, up to ``SADDLE_TRIES`` times; a state still at a saddle is reported not
        converged. The inertia is read from Newton's last factorisation instead
        (:meth:`_inertia`) when that one already proves the state a minimum."""
        r = minimise(self.problem, opt.minimise)
        if not r.converged:
            return r
        n_neg = self._inertia(r)
        tries = 0
        while n_neg > 0 and tries < SADDLE_TRIES:
            tries += 1
            if not escape_saddle(self.problem):
                break
            self._refresh_bcs()
            r2 = minimise(self.problem, opt.minimise)
            r2.iterations += r.iterations
            r = r2
            if not r.converged:
                break
            n_neg = self._inertia(r)
        if r.converged and n_neg > 0:
            r.converged = False
            r.reason = (f"{r.reason}, but at a saddle ({n_neg} negative Hessian directions) "
                        f"after {tries} attempt(s) to leave it")
        elif tries:
            r.reason = f"{r.reason} (left {tries} saddle(s) along negative curvature)"
        return r

    def _inertia(self, r) -> int:
        """Negative Hessian directions at the state a converged minimisation ``r`` left, by
        the forward shell's rule (:func:`minimise.newton_inertia`, docs/shell.md). Newton
        (``lm``) factorised the unshifted Hessian H(x₀) at its last step (``r.inertia``, MUMPS'
        negative pivots, H and its condensed form alike) and then stopped with its gradient
        below tolerance (or on the decrement, x = x₀). When that factorisation has no negative
        pivot it is the answer: x lies within one converged Newton step of x₀, and the
        eigenvalues of H(x) differ from those of H(x₀) by at most ‖H(x) − H(x₀)‖ =
        O(‖x − x₀‖) (measured against the lowest eigenvalue at the final state,
        docs/inverse.md). Otherwise — a negative pivot, a shifted last factorisation, another
        minimiser, a state or parameter changed since — the separate check runs
        (:func:`minimise.negative_curvature`, one factorisation at x, its shift discounting
        round-off on singular directions)."""
        if newton_inertia(self.problem, INERTIA_STEP) == 0:
            self._inertia_reads += 1
            return 0
        self._inertia_checks += 1
        return negative_curvature(self.problem)

    def _begin(self, x0, lam0, shift, gammas, opt: InverseOptions):
        """Put the problem at a start of :meth:`_starts` from state ``x0`` and run its Γ
        schedule (the problem's Γ restored after). Returns the iterations spent, or None if
        the start is not admissible."""
        self._apply_start(x0, lam0, shift)
        if not math.isfinite(self.problem.energy()):
            return None
        its, G = 0, float(self.Gamma.value)
        for g in gammas:
            self.Gamma.value = g
            its += minimise(self.problem, opt.minimise).iterations
        self.Gamma.value = G
        return its

    def _apply_start(self, x0, lam0, shift) -> None:
        """State ``x0``, then λ₀ uniform (None: as in ``x0``) and u shifted by ``shift``."""
        self.problem.set_state(x0)
        a = self.w.x.array
        if lam0 is not None:
            self._set_uniform_lam(lam0)
        if shift is not None:
            a[self._node_ux] += shift[0]
            a[self._node_uy] += shift[1]
        self.w.x.scatter_forward()
        self._refresh_bcs()

    def _solve_here(self, opt: InverseOptions) -> InverseResult:
        """Minimise Π from the current state (see :meth:`reset`) and judge the minimum.

        Problem III is not convex: at λ = 1 the programmed metric ā = I does not see the
        director, and the flat sheet's offset from a defect is a soft mode with several local
        minima. ``starts="auto"`` therefore also solves from the same flat start with uniform
        λ₀ = the area-matched λ (:meth:`area_matched_lambda`), λ₀ = 1 ± ``OPPOSITE_STEP`` (the
        degeneracy of λ = 1 broken the other way), through a Γ-continuation (``GAMMA_STEPS``
        × Γ, then Γ) and, where translations are not rigid modes and nothing is pinned, with
        the sheet shifted by ``SHIFT`` × its size off the director's features; it keeps the
        lowest admissible converged minimum. The starts after the area-matched one run only
        when the first two converged starts end at different energies (``AGREE``): a
        landscape where they agree has, in every case measured, one minimum. A start that
        fails (not admissible at its start, not converged) is listed as failed and neither
        counted nor compared; a later start replaces the kept one only when lower by more
        than ``AGREE``. ``stats["starts"]`` lists every
        start's energy, ``stats["start_spread"]`` is the relative gap between the lowest and
        highest converged minimum, and the reason warns when it exceeds ``SPREAD_WARN``
        (docs/inverse.md, "Minima"). ``starts=1``: the current state only; a list: these
        uniform λ₀ as extra starts (``opt.starts``; the extra starts are :meth:`_starts`')."""
        t0 = time.perf_counter()
        given, starts = self._origin, opt.starts
        extra = self._starts(starts)
        x0 = self.problem.state_vector() if extra else None
        lam_given = self._uniform_lam() if extra else None
        res = self._minimise(opt)
        runs = [("given", res)]
        specs = [("given", None, None, ())] + extra
        same_as = {}
        best_x = self.problem.state_vector() if extra else None
        for k, (name, lam0, shift, gammas) in enumerate(extra, start=1):
            ok = [r for _, r in runs if r is not None and r.converged]
            if starts == "auto" and len(ok) >= 2 and _same_minimum(ok[0], ok[1]):
                break  # the first two converged starts agree: a benign landscape
            same = _same_start(specs[k], specs[:k], lam_given)
            if same is not None:  # the same computation as an earlier start: its minimum
                same = same_as.get(same, same)
                same_as[k] = same
                runs.append((name, runs[same][1]))
                continue
            its = self._begin(x0, lam0, shift, gammas, opt)
            if its is None:
                runs.append((name, None))  # a start that leaves the director's domain
                continue
            r = self._minimise(opt)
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
        if given == "conformal":
            out.reason = f"{out.reason} (conformal start)"
        if extra:
            done = [(n, r) for n, r in runs if r is not None]
            out.iterations = sum(r.iterations for k, (_, r) in enumerate(runs)
                                 if r is not None and k not in same_as)
            out.stats["starts"] = [
                {"start": n, "energy": r.energy, "converged": r.converged,
                 "iterations": 0 if k in same_as else r.iterations,
                 **({} if r.converged else {"failed": r.reason}),
                 **({"joined": runs[same_as[k]][0], "joined_at": 0,
                     "not_tried": "the same start"} if k in same_as else {})}
                if r is not None else
                {"start": n, "energy": math.nan, "converged": False, "iterations": 0,
                 "failed": "not admissible at its start"} for k, (n, r) in enumerate(runs)]
            ok = [r for _, r in done if r.converged]
            out.stats["start_spread"] = _spread([r.energy for r in ok])
            best = [n for n, r in runs if r is res][0]
            failed = [n for n, r in runs if r is None or not r.converged]
            out.reason = (f"{out.reason} (lowest of {len(ok)} converged starts: {best}"
                          + (f"; failed, not compared: {', '.join(failed)}" if failed else "")
                          + f"){_spread_warning(out.stats['start_spread'])}")
        out.time = time.perf_counter() - t0
        self._fresh = False
        return self.judge(out)

    def _levels(self, coarse) -> list:
        if coarse is None or coarse is False:
            return []
        why = self._not_sequenceable()
        if why:
            if coarse == "auto":
                return []
            raise InverseInputError(f"mesh sequencing needs {why}")
        n = self.mesh.comm.allreduce(compat.owned_cells(self.mesh))
        if coarse == "auto":
            return sequence_levels(n) if (self._fresh and n > SEQUENCE_ABOVE) else []
        levels = [int(c) for c in coarse]
        if any(c < 10 or c >= n for c in levels) or levels != sorted(levels):
            raise InverseInputError(f"coarse levels must increase and lie in "
                                               f"[10, {n}) cells; got {levels}")
        return levels

    def _solve_sequenced(self, levels, opt: InverseOptions) -> InverseResult:
        """Each start of the multistart followed through every level to this mesh, the
        lowest fine minimum kept: the coarse energies do not rank the fine minima (measured on
        the 18k cone Λ = 0.85, ν = −½, Γ = 1e-4: the coarse minimum lowest by 16 % refines to
        the fine minimum highest by 19 %). Three rules keep it from paying for what cannot
        change the answer (docs/inverse.md, "Minima"):

        - a start that reaches, on some level, the minimum an earlier start reached there
          (:func:`_same_minimum`) follows it from there on: it *joins* that start, whose fine
          minimum it shares, and is not minimised further;
        - a start that fails (not admissible at its start, a level that does not converge) is
          reported failed and neither counted nor compared;
        - the starts after the first two converged ones run only when those two disagree on
          the fine mesh (``AGREE``): a landscape where two starts agree has, in every case
          measured, one minimum.

        A later start replaces the kept one only when lower by more than ``AGREE`` (relative),
        so that a choice between minima equal to round-off is made by the order of the starts,
        the same on any rank count."""
        t0 = time.perf_counter()
        starts = opt.starts
        probs = [self._level(n) for n in levels]
        first = probs[0]
        specs = [("given", None, None, ())] + first._starts(starts)
        x0 = first.problem.state_vector()
        lam_given = first._uniform_lam()
        runs, best, best_x = [], None, None
        for k, (name, lam0, shift, gammas) in enumerate(specs):
            if starts == "auto" and _agreed(runs):
                break  # the first two converged starts agree on the fine mesh
            same = _same_start(specs[k], specs[:k], lam_given)
            if same is not None:  # the same computation as an earlier start: its minimum
                host = runs[same]
                if "joined" in host:
                    same, host = host["joined"], runs[host["joined"]]
                runs.append({"start": name, "levels": [], "fine": host["fine"],
                             "joined": same, "not_tried": "the same start",
                             **({"note": host["note"]} if host.get("note") else {})})
                continue
            its = first._begin(x0, lam0, shift, gammas, opt)
            if its is None:
                runs.append({"start": name, "levels": [], "fine": None,
                             "note": "not admissible at its start"})
                continue
            info, note = self._follow_levels(probs, opt, its, seen=runs)
            if note:
                runs.append({"start": name, "levels": info, "fine": None, "note": note})
                continue
            joined = info[-1].get("joined")
            if joined is not None:
                host = runs[joined]
                runs.append({"start": name, "levels": info, "fine": host["fine"],
                             "joined": joined})
                continue
            self.start_from(probs[-1].transfer_state())
            fine = self._minimise(opt)
            self.problem.release()  # not alive beside the next start's coarse levels
            runs.append({"start": name, "levels": info, "fine": fine})
            if best is None or _better(fine, best["fine"]):
                best = runs[-1]
                if best_x is not None:
                    best_x.destroy()
                best_x = self.problem.state_vector()
        x0.destroy()
        ok = [r for r in runs if r["fine"] is not None and r["fine"].converged]
        if best is None or not best["fine"].converged:
            why = "; ".join(r.get("note") or r["fine"].reason for r in runs) or "no start"
            self.reset()
            out = self._solve_here(opt)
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
        out.stats["starts"] = [_start_record(r, runs) for r in runs]
        out.stats["start_spread"] = _spread([r["fine"].energy for r in ok])
        out.iterations = sum(s["iterations"] for s in out.stats["starts"])
        out.reason = (f"{out.reason} (mesh sequencing "
                      f"{' → '.join(str(d['n_cells']) for d in best['levels'])} → "
                      f"{out.stats['n_cells']} cells; {_starts_summary(runs, best)})"
                      f"{_spread_warning(out.stats['start_spread'])}")
        out.time = time.perf_counter() - t0
        self._fresh = False
        return self.judge(out)

    @staticmethod
    def _follow_levels(probs, opt: InverseOptions, first_its: int = 0, seen=None) -> tuple:
        """Minimise each coarse level of ``probs`` (coarsest first) from the one below (the
        first from its current state), with the saddle check, and free its factor. Returns
        (one record per level up to where it stopped, "" or why a level did not converge);
        ``first_its``: iterations already spent on the first level (its start). ``seen``: the
        runs of earlier starts (:meth:`_solve_sequenced`); when a level's minimum is one an
        earlier start reached on that level (:func:`_same_minimum`), the start stops there and
        its last record names that start's index (``"joined"``)."""
        info, note = [], ""
        for i, p in enumerate(probs):
            t0 = time.perf_counter()
            if i:
                p.start_from(probs[i - 1].transfer_state())
            r = p._minimise(opt)
            p.problem.release()  # a kept coarse level holds no factor
            info.append({"n_cells": p.mesh.comm.allreduce(compat.owned_cells(p.mesh)),
                         "iterations": r.iterations + (first_its if i == 0 else 0),
                         "energy": r.energy, "converged": r.converged,
                         "time": time.perf_counter() - t0})
            if not r.converged:
                note = f"level of {info[-1]['n_cells']} cells: {r.reason}"
                break
            for j, other in enumerate(seen or ()):
                lv = other["levels"]
                if (other["fine"] is not None and "joined" not in other and len(lv) > i
                        and lv[i]["converged"] and _same_energy(r.energy, lv[i]["energy"])):
                    info[-1]["joined"] = j
                    return info, note
        return info, note

    def judge(self, out: InverseResult) -> InverseResult:
        """What a converged minimisation does not guarantee, checked on the current state and
        written into ``out``: the flat sheet admissible (no folded triangle, the director
        defined) and a pinned boundary on its curve (else ``converged=False``); W_s below
        ``criteria.ws_tol`` in ``criteria.min_fraction`` of the cells (else the minimum is not a
        solution). ``out.solved`` is True only when it converged and every criterion holds;
        ``out.reason`` names each criterion that fails. A problem with ``_verdict`` False (the
        serial twin of a partitioned one, :meth:`.lam.InverseProblem._serial_twin`) returns
        ``out`` as it is: the verdict is made on the partitioned problem."""
        if not self._verdict:
            return out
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

    # -- families ----------------------------------------------------------------------------
    def solve_family(self, set_member, taus, tau_start: float = 0.0, step: float = 0.25,
                     options: InverseOptions | None = None, on_member=None,
                     lam_bounds: tuple | None = None) -> list:
        """Solve a family of targets by continuation: ``set_member(τ)`` moves the target (e.g.
        ``targets.remap``); starting from the solved member at ``tau_start`` (solved here
        first, by :meth:`solve` with ``options``), each requested τ is reached from the
        previous one in adaptive steps of at most ``step`` in τ with warm starts
        (``minimise.follow_path``). Members are visited outward from ``tau_start`` on each
        side. Returns one result per requested τ, in the order given. A member whose path fails
        is returned with converged=False and the reason. ``options``: an
        :class:`InverseOptions`, or a :class:`MinimiseOptions` for the minimiser alone.

        ``lam_bounds``: (lo, hi), every member solved with λ in that range (:func:`solve`):
        the start member by the bounded solve, the others by :meth:`continue_to` with the
        same bounds. ``None``: the problem's own ``lam_bounds``."""
        opt = InverseOptions.of(options)
        with self._lam_bounds_as(lam_bounds), releasing(*self._energy_problems()):
            return self._solve_family(set_member, taus, tau_start, step, opt, on_member)

    def _solve_family(self, set_member, taus, tau_start, step, opt, on_member) -> list:
        results = {}
        set_member(tau_start)
        self.reset()
        base = self.solve(opt)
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
                res = results[tau] = self.continue_to(set_member, tau, t_prev, step, opt)
                if on_member is not None:
                    on_member(tau, res)
                alive, t_prev = res.minimiser["path_converged"], tau
        if tau_start in taus:
            results[tau_start] = results_start
        out = []
        for tau in taus:
            r = results.get(tau)
            if r is None:
                r = InverseResult(False, f"not reached: an earlier member on the path to "
                                  f"τ = {tau} failed", 0, math.nan, 0.0, np.zeros(0),
                                  np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2)))
            out.append(r)
        return out

    def continue_to(self, set_member, tau: float, tau_from: float, step: float = 0.25,
                    options: InverseOptions | None = None,
                    lam_bounds: tuple | None = None):
        """From the current state, the solved member ``tau_from``, follow the family to member
        ``tau`` (``set_member(τ)`` moves the target) in adaptive steps of at most ``step`` in
        τ with warm starts (``minimise.follow_path``); the end state is checked for negative
        curvature (see :meth:`_minimise`) and judged. ``minimiser`` records the path
        (``path_steps``, ``failed_steps``, ``taus``, ``path_converged``). ``options``: an
        :class:`InverseOptions` (its ``minimise`` is read) or a :class:`MinimiseOptions`.

        ``lam_bounds``: (lo, hi), λ held in that range (:func:`solve`): the path on Π plus the
        exterior penalty of the bounds, then the end state on the exact bounds (TAO bnls).
        ``None``: the problem's own ``lam_bounds`` (an unbounded problem follows the path on
        Π alone)."""
        opt = InverseOptions.of(options)
        with self._lam_bounds_as(lam_bounds), releasing(*self._energy_problems()):
            return self._continue_to(set_member, tau, tau_from, step, opt)

    def _continue_to(self, set_member, tau, tau_from, step, opt: InverseOptions):
        t0 = time.perf_counter()
        path = follow_path(self.problem, set_member, t_end=tau, t_start=tau_from, step=step,
                           step_max=step, options=opt.minimise)
        ok = bool(path.converged and path.steps and path.steps[-1].result.converged)
        reason, its = path.reason, path.iterations
        if ok:
            end = self._minimise(opt)
            ok, its = end.converged, its + end.iterations
            if "saddle" in end.reason:
                reason = f"{reason}; {end.reason}"
        res = self._path_result(ok, reason, its, opt)
        res.time = time.perf_counter() - t0
        res.minimiser = {**res.minimiser, "path_steps": len(path.steps),
                         "failed_steps": path.n_failed, "taus": [st.t for st in path.steps],
                         "path_converged": path.converged}
        return self.judge(res)
