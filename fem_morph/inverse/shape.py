r"""Shape design: a pattern whose activation from flat *is* the target, not the target's bend
relaxation (docs/shape.md).

The λ-inverse (:func:`inverse.solve`, paper Sec 6) programs the target's metric, ā ≈ a_T. The
activated sheet then takes the bend-minimising shape of ā, which is the target only where the
target's bending force has no component along its infinitesimal isometries (its flex modes):
the stretching force does no work along them whatever ā is. A programmed curvature b̄ removes
the obstruction (``lever="bbar"``): with

    ā = the λ-inverse's metric (≈ a_T),   b̄ = b_T = the target's second fundamental form
    pulled back to the flat sheet by the Koiter energy's own patch operator,

the discrete bending energy at the target is zero (its floor), so the target is an equilibrium
up to the stretching residual of ā − a_T, and the sheet dialled from flat lands on it.

    res = inverse.solve_shape(target, directors.azimuthal(), 0.5, 0.01)
    sheet = inverse.flat_sheet(target, res)                  # what shell.activate needs
    act = shell.activate(sheet.mesh, sheet.director, 0.5, sheet.lam, 0.01, bbar=sheet.bbar)

b̄ is a tensor in the flat sheet's coordinates u (the flat positions of the λ-inverse), the
coordinates in which the patch scheme differentiates: for the P1 map φ: u ↦ target position,
b_ij = n·∂²φ/∂uᵢ∂uⱼ at each flat centroid, n = φ,₁ × φ,₂/|·| (:mod:`fem_morph.shell.koiter`).
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import dolfinx
import numpy as np
import ufl
from dolfinx.fem.petsc import assemble_matrix, assemble_vector, create_matrix
from mpi4py import MPI
from petsc4py import PETSc
from scipy.sparse import csr_matrix

from .. import analysis, compat, meshing, minimise, shell
from ..errors import InputError
from ..metric import abar as nematic_abar, abar_components_dlog_lam
from ..shell.energy import cell_psi
from ..shell.koiter import NQ
from .common import InverseResult
from .flat import FlatSheet, flat_sheet
from .lam import solve as solve_lam

LEVERS = ("bbar", "lam")
SOLVED_RMS = 2e-3  # solved: the activation from flat within 0.2 % of the target's size (RMS)
REFINE_ITERATIONS = 20  # Gauss–Newton steps of the equilibrium's distance in s = log λ (at most)
REFINE_STALL = 0.02     # ... ended when two accepted steps in a row cut the distance by < 2 %
REFINE_MIN_STEPS = 6    # ... but not before this step (the damping μ starts large)
REFINE_STEP = 0.05      # largest change of s = log λ in one cell per step
REFINE_CG = 30          # CGLS iterations per step (each one forward and one adjoint solve)
REFINE_CG_TOL = 1e-3    # ... or fewer, once the normal residual fell to this fraction
REFINE_GOAL = 0.5 * SOLVED_RMS  # with b̄: refined until the followed equilibrium is within this
#                                 fraction of the size (RMS), half the solved criterion


AT_TARGET_NEWTON = minimise.MinimiseOptions(gtol=1e-10, rtol=1e-8)  # Newton from the target


class ShapeInputError(InputError):
    """Bad input to the shape design (an unknown lever, a thickness ≤ 0, ...)."""


@dataclass
class ShapeResult:
    """A shape design (:func:`solve_shape`). Like :class:`inverse.InverseResult`:
    ``converged`` (the λ-inverse reached a minimum), ``solved`` (the activation from flat
    reaches the target: RMS ≤ SOLVED_RMS × size, closer to it than to its mirror image, a stable
    state), ``reason``, ``lam_cells``, ``bbar_cells`` ((n, 2, 2) per owned cell of the target
    mesh, None for λ alone), ``flat_centroids``, ``flat_positions``, ``stats``; and
    ``distance`` (the activation
    from flat against the target and its mirror image, :func:`target_distance`), ``stable``
    (the Hessian of the shell at the state reached has no negative eigenvalue), ``sheet`` (the
    :class:`FlatSheet`), ``inverse`` (the λ-inverse's result), ``activation``."""

    converged: bool
    solved: bool
    reason: str
    lam_cells: np.ndarray
    bbar_cells: np.ndarray | None
    flat_centroids: np.ndarray
    stats: dict = field(default_factory=dict)
    distance: dict = field(default_factory=dict)
    stable: bool | None = None
    sheet: FlatSheet | None = None
    inverse: object = None
    activation: object = None
    lever: str = "bbar"
    flat_positions: np.ndarray | None = None  # u at every geometry node of the target mesh

    def summary(self) -> dict:
        return {"converged": self.converged, "solved": self.solved, "reason": self.reason,
                "lever": self.lever, "stable": self.stable, "distance": self.distance,
                "stats": self.stats}


# ----------------------------------------------------------------------------- b̄ of a target
def second_form_on(mesh, target_of: Callable, thickness: float = 0.01,
                   sh: shell.Shell | None = None) -> np.ndarray:
    """b_ij = n·φ,ᵢⱼ per owned cell (n, 2, 2) of the flat ``mesh`` for the map φ = ``target_of``
    at its nodes: the Koiter energy's own patch operators (:meth:`shell.Shell.cell_second_form`),
    so that b̄ := this makes the discrete bending energy of φ zero. ``sh``: a Koiter
    :class:`shell.Shell` of ``mesh`` to evaluate it on (its positions are set to φ), instead
    of building one. Collective."""
    own = sh is None
    if own:
        sh = shell.Shell(mesh, thickness, programmed_curvature=True)
    sh.set_positions(target_of)
    B = sh.cell_second_form()
    if own:
        sh.problem.release()
    return B


def _to_target_cells(target, sheet_mesh, values) -> np.ndarray:
    """Per-cell ``values`` of the flat sheet's owned cells → the target's owned cells (the
    flat sheet's cell k is the target cell of original index k, :func:`inverse.flat_sheet`)."""
    comm = sheet_mesh.comm
    oc = np.asarray(sheet_mesh.topology.original_cell_index[: compat.owned_cells(sheet_mesh)],
                    np.int64)
    idx = np.concatenate(comm.allgather(oc))
    V = np.concatenate(comm.allgather(np.asarray(values)))
    full = np.empty((int(idx.max()) + 1,) + V.shape[1:])
    full[idx] = V
    mesh = target.mesh
    ot = np.asarray(mesh.topology.original_cell_index[: compat.owned_cells(mesh)], np.int64)
    return full[ot]


def shape_sheet(target, result, director=None, thickness: float = 0.01,
                bbar: bool | None = None) -> FlatSheet:
    """The flat sheet of a design (``result``: a :class:`ShapeResult` or an
    :class:`inverse.InverseResult`): :func:`inverse.flat_sheet` (λ the result's, refined for
    a refined ShapeResult) and b̄: with ``bbar`` True the target's second fundamental form on
    it (:func:`second_form_on`; a ShapeResult's own b̄ when it has one), False none, None
    (default) the design's own (a ShapeResult's b̄ or none; for an InverseResult, True).
    ``director``: the design's (default: the ShapeResult's). Collective."""
    if director is None and isinstance(result, ShapeResult) and result.sheet is not None:
        director = result.sheet.director
    fs = flat_sheet(target, result, director)  # a ShapeResult's own λ (refined) and b̄
    own = isinstance(result, ShapeResult)
    if bbar is None:
        bbar = result.bbar_cells is not None if own else True
    if not bbar:
        return dataclasses.replace(fs, bbar=None)
    if own and fs.bbar is not None:
        return fs
    return dataclasses.replace(fs, bbar=second_form_on(fs.mesh, fs.target_of, thickness))


def design_abar(sheet: FlatSheet, nu: float) -> np.ndarray:
    """ā per owned cell of the sheet's mesh, as :func:`shell.activate` sets it at λ = lam
    (the nematic metric with ψ at the flat centroids, eq. nematic metric)."""
    cent = meshing.cell_vertices(sheet.mesh).mean(axis=1)
    psi = (np.asarray(sheet.director.cell_values, float)
           if getattr(sheet.director, "cell_values", None) is not None
           else sheet.director.psi(cent))
    return nematic_abar(psi, np.asarray(sheet.lam, float), nu)


# ----------------------------------------------------------------------------- checks
def mirror(P) -> np.ndarray:
    """The mirror image (x, y, −z) of positions P (n, 3)."""
    return np.asarray(P, float) * np.array([1.0, 1.0, -1.0])


def target_distance(positions, reference, target_of: Callable, comm=MPI.COMM_WORLD) -> dict:
    """Node distance of a shape (``positions`` (n_owned, 3) at the flat nodes ``reference``)
    to the target and to its mirror image, each after a rigid alignment by rotation and
    translation only: ``rms``, ``max`` (absolute), ``rms_rel``, ``max_rel`` (relative to the
    target's size, its largest coordinate extent), ``mirror_rms``/``mirror_rms_rel``, and
    ``branch`` ("target" or "mirror": the closer; "either" when they differ by < 1 % of the
    closer, an achiral target)."""
    T = np.asarray(target_of(np.asarray(reference, float)), float)
    d = analysis.distance(positions, T, comm, allow_reflection=False)
    dm = analysis.distance(positions, mirror(T), comm, allow_reflection=False)
    Tall = np.vstack(comm.allgather(T))
    size = float(np.ptp(Tall, axis=0).max())
    if abs(d["rms"] - dm["rms"]) < 0.01 * min(d["rms"], dm["rms"]):
        branch = "either"
    else:
        branch = "target" if d["rms"] < dm["rms"] else "mirror"
    return {"rms": d["rms"], "max": d["max"], "size": size, "rms_rel": d["rms"] / size,
            "max_rel": d["max"] / size, "mirror_rms": dm["rms"], "mirror_max": dm["max"],
            "mirror_rms_rel": dm["rms"] / size, "branch": branch}


def state_is_stable(act) -> bool:
    """Whether the state ``act`` (an :class:`shell.ActivationResult`, its Shell in that state)
    reached is a minimum: no negative eigenvalue of the shell's Hessian there. The count of
    :func:`shell.activate`'s saddle check (``act.negative_curvature``: the inertia of its last
    Newton factorisation when that shows a minimum, else :func:`minimise.negative_curvature`,
    one LDLᵀ with the saddle shift) when it ran on this state; otherwise (no check, a path
    that did not converge) :func:`minimise.negative_curvature` here. Collective."""
    n_neg = getattr(act, "negative_curvature", None)
    if n_neg is None:
        n_neg = minimise.negative_curvature(act.shell.problem)
    return bool(n_neg == 0)


def check_sheet(sheet: FlatSheet, nu: float, thickness: float, **activate_kw) -> tuple:
    """Activate ``sheet`` from flat (the default :func:`shell.activate` path; ``activate_kw``
    go there, e.g. ``shell=`` a built Shell of the sheet's mesh) and measure it:
    (activation, :func:`target_distance`, stable). ``stable``: no negative eigenvalue of the
    shell's Hessian at the state reached (:func:`state_is_stable`: the activation's own saddle
    check, no factorisation more)."""
    act = sheet.activate(nu, thickness, **activate_kw)
    comm = sheet.mesh.comm
    dist = target_distance(act.positions, act.reference, sheet.target_of, comm)
    stable = state_is_stable(act)
    act.shell.problem.release(keep_factor=bool(activate_kw.get("keep_factor")))
    return act, dist, stable


# ----------------------------------------------------------------------------- λ refined
class EquilibriumSensitivity:
    """The sensitivity of a shell's equilibrium y(s) to s = log λ per cell (Koiter, with or
    without b̄), for the bilevel design: g(y, s) = ∂Π/∂y = 0 gives

        J = dy/ds = −H⁻¹ ∂g/∂s,   Jᵀw = −(∂g/∂s)ᵀ H⁻¹ w,

    H the Hessian at y (factorised once per design step, :meth:`factorise`). ∂g/∂s enters
    through ā only (eq. nematic metric, ψ fixed): ∂ā/∂s = 2λ² n⊗n − 2ν λ^(−2ν) n⊥⊗n⊥, and
    ∂g/∂s is the exact UFL derivative of the shell's own two forms (the stretch form in φ, the
    bending form in the patch field q = Q φ, :mod:`shell.koiter`). s and ā are constant on each
    cell, so ∂g/∂s is one column per cell: the stretch part a sparse matrix S (φ dofs × cells,
    the form's derivative against a DG0 trial function), the bending part one 15-vector per
    cell B_q (the bending form's q-gradient differentiated along ∂ā/∂s; q is DG0, so the
    vector assembled with δs = 1 holds every cell's column apart), mapped by Q_fᵀ. Both are
    made with the Hessian (:meth:`factorise`), so each product is one solve with H and no
    assembly: J δs = −H⁻¹(S δs + Q_fᵀ(B_q δs)), Jᵀw = −(Sᵀz + Σ_j (Q z)_j B_q,j), H z = w.
    Pinned dofs carry no sensitivity (rows and columns of H fixed). Collective."""

    def __init__(self, sh: shell.Shell, psi, nu: float):
        if sh.bending != "koiter":
            raise ShapeInputError("the λ refinement needs the Koiter shell (bending='koiter')")
        self.sh, self.psi, self.nu = sh, np.asarray(psi, float), float(nu)
        pt = sh.patches
        self.z, self.qz, self.dabar, self._S_form, self._Bq_form = _sensitivity_forms(sh)
        prob = sh.problem
        self._rhs = prob.A.createVecRight()
        self._x = self._rhs.duplicate()
        self._F = self._rhs.duplicate()
        self._bq = pt.q.vector.duplicate()
        self._S = create_matrix(self._S_form)
        self._ds = self._S.createVecRight()
        self._Sz = self._ds.duplicate()
        n_own = self._rhs.getLocalSize()
        self._pinned = pt.bc_local[pt.bc_local < n_own]
        self._Bq = None
        self.n_solves = 0

    def set_lam(self, s) -> None:
        """ā := the nematic metric at λ = exp(s) per owned cell."""
        self.sh.set_abar(nematic_abar(self.psi, np.exp(s), self.nu))
        self._dA = self.dabar_ds(s)

    def dabar_ds(self, s) -> np.ndarray:
        """∂(ā₁₁, ā₁₂, ā₂₂)/∂s per owned cell (n, 3) (:func:`metric.abar_components_dlog_lam`)."""
        return np.stack(abar_components_dlog_lam(self.psi, np.exp(np.asarray(s, float)),
                                                 self.nu), axis=1)

    def factorise(self) -> int:
        """LDLᵀ of the Hessian at the current state, and ∂g/∂s there (S, B_q); returns the
        factor's negative pivots."""
        prob, sh = self.sh.problem, self.sh
        prob.hessian(prob.A)
        for k, f in enumerate(self.dabar):
            f.x.array[sh._dg0] = self._dA[:, k]
            f.x.scatter_forward()
        self._S.zeroEntries()
        assemble_matrix(self._S, self._S_form)
        self._S.assemble()
        with self._bq.localForm() as loc:
            loc.set(0.0)
        assemble_vector(self._bq, self._Bq_form)
        self._bq.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self._Bq = self._bq.getArray(readonly=True).reshape(-1, NQ)[sh._dg0].copy()
        return prob.factorise()

    def _solve(self, arr) -> np.ndarray:
        self._rhs.getArray()[:] = arr
        self._rhs.getArray()[self._pinned] = 0.0
        if not self.sh.problem.solve_factorised(self._rhs, self._x):
            raise minimise.MinimiseError("the sensitivity solve with the shell's Hessian failed")
        self.n_solves += 1
        return self._x.getArray().copy()

    def _factorised(self) -> None:
        if self._Bq is None:
            raise ShapeInputError("EquilibriumSensitivity: factorise() before the products "
                                  "(forward, adjoint)")

    def forward(self, ds) -> np.ndarray:
        """J δs = dy/ds · δs, (n_owned, 3)."""
        self._factorised()
        sh, ds = self.sh, np.asarray(ds, float)
        self._ds.getArray()[sh._dg0] = ds
        F = self._F
        self._S.mult(self._ds, F)
        bq = self._bq.getArray()
        bq[:] = 0.0
        bq.reshape(-1, NQ)[sh._dg0] = self._Bq * ds[:, None]
        sh.patches.add_transpose(self._bq, F)
        return -self._solve(F.getArray()).reshape(-1, 3)

    def adjoint(self, w) -> np.ndarray:
        """Jᵀ w per owned cell, for w (n_owned, 3)."""
        self._factorised()
        sh = self.sh
        self.z.vector.array[:] = self._solve(np.asarray(w, float).ravel())
        self.z.x.scatter_forward()
        sh.patches.apply(self.z, self.qz)  # Q z = Q_f z: z vanishes on the pinned dofs
        self._S.multTranspose(self.z.vector, self._Sz)
        G = self._Sz.getArray(readonly=True)[sh._dg0] \
            + np.einsum("cj,cj->c", self.qz.x.array.reshape(-1, NQ)[sh._dg0], self._Bq)
        return -G

    def release(self) -> None:
        for obj in (self._rhs, self._x, self._F, self._bq, self._S, self._ds, self._Sz):
            obj.destroy()


class _RigidFree:
    """J with the rigid motions of y projected out of its range, P J (P the ℓ²-orthogonal
    projector onto the complement of the six infinitesimal rigid motions of the nodes at y).
    The distance D is measured after the rigid alignment, which to first order sees no rigid
    motion of y (at the Kabsch optimum r ⟂ them), so the Gauss–Newton model of D is
    ‖r + P J δs‖², not ‖r + J δs‖²: J δs carries the rigid motion the pins impose, which the
    aligned distance does not see, and whose cancellation would cost the unprojected model
    steps. Products: P J δs and Jᵀ P w. Collective."""

    def __init__(self, J: EquilibriumSensitivity, y, dot):
        self.J, self.sh, self.dot = J, J.sh, dot
        n = J.sh.n_nodes_global
        c = J.sh.comm.allreduce(np.asarray(y, float).sum(axis=0), op=MPI.SUM) / n
        d = np.asarray(y, float) - c
        modes = [np.broadcast_to(e, d.shape).copy() for e in np.eye(3)] + \
            [np.cross(e, d) for e in np.eye(3)]
        basis = []
        for m in modes:  # Gram–Schmidt, twice for round-off
            for _ in range(2):
                for b in basis:
                    m = m - dot(m, b) * b
            basis.append(m / math.sqrt(dot(m, m)))
        self.basis = basis

    def project(self, v) -> np.ndarray:
        v = np.asarray(v, float).reshape(-1, 3).copy()
        for b in self.basis:
            v -= self.dot(v, b) * b
        return v

    def forward(self, ds) -> np.ndarray:
        return self.project(self.J.forward(ds))

    def adjoint(self, w) -> np.ndarray:
        return self.J.adjoint(self.project(w))


def _sensitivity_forms(sh: shell.Shell) -> tuple:
    """The compiled forms of :class:`EquilibriumSensitivity` on ``sh`` (with their fields z,
    q_z = Q z and δā = ∂ā/∂s): S, the stretch form's φ-gradient differentiated along δā u
    (u the DG0 trial function: one column per cell), and B_q, the bending form's q-gradient
    differentiated along δā."""
    pt = sh.patches
    u = ufl.TrialFunction(sh.Q)
    z = dolfinx.fem.Function(sh.V)
    qz = dolfinx.fem.Function(pt.Vq)
    dabar = [dolfinx.fem.Function(sh.Q) for _ in range(3)]
    g_s = ufl.derivative(sh.stretch_form, sh.w, ufl.TestFunction(sh.V))
    g_b = ufl.derivative(sh.bend_form, pt.q, ufl.TestFunction(pt.Vq))
    S = compat.form(sum(ufl.derivative(g_s, a, d * u) for a, d in zip(sh.abar_fn, dabar)))
    Bq = compat.form(sum(ufl.derivative(g_b, a, d) for a, d in zip(sh.abar_fn, dabar)))
    return z, qz, dabar, S, Bq


def _cgls(J: EquilibriumSensitivity, r, damp: float, iterations: int, dot,
          tol=REFINE_CG_TOL) -> tuple:
    """min ‖J x + r‖² + damp ‖x‖² by CGLS (one forward and one adjoint product per iteration);
    stops when the normal residual ‖Jᵀ(Jx + r) + damp x‖ fell to ``tol`` of its start (‖Jᵀr‖;
    a number) or after ``iterations``. Returns (x, iterations, the normal residual's fall,
    ‖Jᵀr‖)."""
    x = np.zeros(J.sh.n_cells)
    r = np.asarray(r, float)
    res = -r
    sv = J.adjoint(res)
    p = sv.copy()
    gam = g0 = dot(sv, sv)
    if g0 == 0:
        return x, 0, 0.0, 0.0
    it, gnew = 0, g0
    while it < iterations:
        it += 1
        q = J.forward(p)
        alpha = gam / (dot(q, q) + damp * dot(p, p))
        x += alpha * p
        res -= alpha * q
        sv = J.adjoint(res) - damp * x
        gnew = dot(sv, sv)
        if gnew < tol * tol * g0:
            break
        p = sv + (gnew / gam) * p
        gam = gnew
    return x, it, math.sqrt(gnew / g0), math.sqrt(g0)


def refine_lam(act, sheet: FlatSheet, nu: float, s0, max_it: int = REFINE_ITERATIONS,
               options: minimise.MinimiseOptions | None = None,
               predict: bool = True, goal: float = 0.0) -> dict:
    """The bilevel design on ``act``'s shell (an activation of ``sheet`` from flat, its Shell in
    the state reached): s = log λ per cell minimising the distance of the *simulated*
    equilibrium to the target,

        D(s) = ½ Σ_nodes |y(s) − (R φ_T + c)|² / N,   g(y(s), s) = 0,

    R, c the rigid alignment (rotation, translation) of the target onto y. Gauss–Newton with
    Levenberg–Marquardt damping μ: each step solves (JᵀPJ + μ I) δs = −JᵀP r by CGLS with the
    sensitivity J = dy/ds of :class:`EquilibriumSensitivity` (the Hessian at y factorised once,
    then two solves per CGLS iteration) and P the projector off the rigid motions of y
    (:class:`_RigidFree`: the aligned distance does not see them, the pins' frame does), limits
    max|δs| to REFINE_STEP, re-solves the
    equilibrium by Newton on the same Shell (its direct solver's analysis kept) started at the
    Gauss–Newton prediction y + J δs (the tangent of the branch the sheet is on; from y itself
    if Newton fails from there or lands farther from y + J δs than J δs; ``predict=False``:
    from y), and accepts the step if D fell
    (μ × 0.3), else restores the state (μ × 10). Stops after ``max_it`` steps, when two
    accepted steps in a row cut D by less than REFINE_STALL (from step REFINE_MIN_STEPS on),
    or as soon as the equilibrium is within ``goal`` of the target (√(2D) ≤ goal, absolute;
    a start already within it takes no step); a step whose re-solve does not converge, raises
    D or lands on a state with negative Hessian eigenvalues is rejected. A start state that is
    not an equilibrium of its own λ (Newton from it does not converge) is refined no further (the
    first history entry says why). Returns ``s``, ``rms`` (√(2D), absolute, the last accepted),
    ``history`` (one dict per step). Collective."""
    sh = act.shell
    comm = sh.comm
    opt = options or minimise.MinimiseOptions(gtol=1e-10, rtol=1e-8)
    psi = cell_psi(sheet.director, sh)
    J = EquilibriumSensitivity(sh, psi, nu)
    T = np.asarray(sheet.target_of(sh.X[: sh.n_nodes]), float)
    n = sh.n_nodes_global

    def dot(a, b):
        return comm.allreduce(float(np.dot(np.ravel(a), np.ravel(b))), op=MPI.SUM)

    def residual():
        y = sh.positions()
        R, c = analysis.kabsch(T, y, comm)
        r = y - (T @ R.T + c)
        return r, 0.5 * dot(r, r) / n

    s = np.asarray(s0, float).copy()
    J.set_lam(s)
    first = minimise.minimise(sh.problem, opt)   # the state of act at its own λ: ≈ 0 steps
    r, D = residual()
    hist = [{"step": 0, "rms": math.sqrt(2 * D), "newton": first.iterations,
             "accepted": first.converged}]
    mu, small = None, 0
    within = first.converged and math.sqrt(2 * D) <= goal  # within the goal already: no step
    if within:
        hist[0]["goal"] = True

    try:
        neg = J.factorise() if first.converged and not within else -1
        if not first.converged:  # not an equilibrium of its own λ: no branch to follow
            hist[0]["reason"] = f"the start state does not re-converge: {first.reason}"
        elif neg > 0:
            hist[0]["negative_pivots"] = neg
        for k in range(1, (0 if within else max_it) + 1):
            if neg:  # not a minimum (or no equilibrium): no sensitivity to follow
                break
            Jp = _RigidFree(J, sh.positions(), dot)  # the model of the aligned distance
            if mu is None:  # the first damping: 1 % of the mean normal-equation scale
                g = Jp.adjoint(r)
                mu = 1e-2 * math.sqrt(dot(g, g) / sh.n_cells_global) / REFINE_STEP
            x, its, cg_res, g_norm = _cgls(Jp, r, mu, REFINE_CG, dot, REFINE_CG_TOL)
            big = comm.allreduce(float(np.abs(x).max(initial=0.0)), op=MPI.MAX)
            if big > REFINE_STEP:
                x *= REFINE_STEP / big
            dy = J.forward(x) if predict else None  # the prediction in the pins' frame: J δs
            state = sh.problem.state_vector()
            J.set_lam(s + x)
            if predict:
                y_pred = sh.positions() + dy  # y + J δs, the equilibrium's linear prediction
                predicted = state.copy()
                predicted.getArray()[:] += dy.ravel()
                sh.problem.set_state(predicted)
                predicted.destroy()
            res = minimise.minimise(sh.problem, opt)
            newton, restarted = res.iterations, False
            # Newton from the prediction must correct it, not leave it: a state farther from
            # y + Jδs than Jδs itself is another equilibrium than the branch's continuation
            left = predict and res.converged and \
                dot(sh.positions() - y_pred, sh.positions() - y_pred) > dot(dy, dy)
            if predict and (left or not res.converged):  # Newton from y instead
                sh.problem.set_state(state)
                res = minimise.minimise(sh.problem, opt)
                newton, restarted = newton + res.iterations, True
            r2, D2 = residual()
            neg2 = J.factorise() if res.converged else -1
            ok = res.converged and D2 < D and neg2 == 0
            hist.append({"step": k, "rms": math.sqrt(2 * D2), "cg": its, "cg_res": cg_res,
                         "grad": g_norm, "mu": mu,
                         "max_ds": min(big, REFINE_STEP), "newton": newton,
                         "newton_from_state": restarted, "negative_pivots": neg2,
                         "accepted": bool(ok)})
            if ok:
                small = small + 1 if D2 > (1 - REFINE_STALL) * D else 0
                s, r, D = s + x, r2, D2
                mu *= 0.3
                if math.sqrt(2 * D) <= goal:
                    hist[-1]["goal"] = True
                    break
                if small >= 2 and k >= REFINE_MIN_STEPS:
                    break
            else:  # back to the last accepted state (a converged minimum of its λ)
                sh.problem.set_state(state)
                J.set_lam(s)
                back = minimise.minimise(sh.problem, opt)
                hist[-1]["newton_restore"] = back.iterations
                neg = J.factorise()
                mu *= 10.0
            state.destroy()
    finally:
        J.release()
    return {"s": s, "rms": math.sqrt(2 * D), "history": hist, "solves": J.n_solves}


# ----------------------------------------------------------------------------- the design
def _equilibrium_at_target(sheet: FlatSheet, nu: float, thickness: float,
                           sh: shell.Shell, options: minimise.MinimiseOptions | None = None):
    """The design's equilibrium next to the target: the Shell ``sh`` of the sheet at the whole
    design (ā of its λ, eq. nematic metric; its b̄) and thickness, Newton started at the target
    itself (no path from flat; ``options`` default AT_TARGET_NEWTON: max_it 100, gtol 1e-10,
    rtol 1e-8, a factorisation every step, as the activation's last Newton solve). With
    b̄ = b_T the target is an equilibrium up to the stretching residual of ā − a_T; Newton from
    it need not reach the state the path from flat reaches (measured, docs/shape.md §4a: the
    same state at 18k cells, a neighbouring one at 600). Returns an
    :class:`shell.ActivationResult` (t_reached 1, no path steps). Collective."""
    t0 = time.perf_counter()
    sh.set_thickness(thickness)
    sh.set_abar(nematic_abar(cell_psi(sheet.director, sh), np.asarray(sheet.lam, float), nu))
    if sheet.bbar is not None:
        sh.set_bbar(sheet.bbar)
    sh.set_positions(sheet.target_of)
    r = minimise.minimise(sh.problem, options or AT_TARGET_NEWTON)
    es, eb = sh.energies()
    out = shell.ActivationResult(bool(r.converged), f"Newton from the target: {r.reason}",
                                 sh.positions(), sh.X[: sh.n_nodes].copy(), 1.0, [], 0,
                                 r.iterations, time.perf_counter() - t0, es + eb, es, eb, [], sh)
    out.design = (sheet.director, nu)
    return out


def _refine_from(act, sheet: FlatSheet, nu: float, refine: int, lever: str, goal: float,
                 stats: dict) -> dict:
    """:func:`refine_lam` from the state of ``act`` (its CPU s added to ``stats``). The
    re-solves start at the Gauss–Newton prediction with b̄; with λ alone at the state
    (measured, docs/shape.md §4a: with the prediction the 600-cell τ = 0.75 λ-alone design,
    activated from flat, landed on a neighbouring state 10.5 % of the size from the target, not
    closer than the unrefined design)."""
    t0 = time.process_time()
    ref = refine_lam(act, sheet, nu, np.log(np.asarray(sheet.lam, float)), refine,
                     predict=lever == "bbar", goal=goal)
    stats["cpu_refine_s"] = stats.get("cpu_refine_s", 0.0) + time.process_time() - t0
    return ref


def _usable_start(ref: dict) -> bool:
    """Whether the refinement's start was an equilibrium without a negative direction."""
    h0 = ref["history"][0]
    return bool(h0["accepted"]) and not h0.get("negative_pivots")


def _shape_misses(dist: dict, stable: bool) -> list[str]:
    """Why an activation does not reach the target, the shape criterion of ``solved`` (beside
    the λ-inverse's and the activation's convergence): on the mirror image, farther than
    SOLVED_RMS of the size, not a stable state. Empty when it reaches the target."""
    why = []
    if dist["branch"] == "mirror":
        why.append(f"the activation reached the mirror image (RMS {dist['mirror_rms_rel']:.2e} "
                   f"of the size from it, {dist['rms_rel']:.2e} from the target)")
    if not dist["rms_rel"] <= SOLVED_RMS:
        why.append(f"the activation from flat is {dist['rms_rel']:.2e} of the size (RMS) from "
                   f"the target (> {SOLVED_RMS:g})")
    if not stable:
        why.append("the state reached is not a minimum (negative Hessian eigenvalues)")
    return why


def solve_shape(target, director, nu: float, thickness: float, lever: str = "bbar",
                Gamma: float = 0.005, pin=None, start=None, *, check: bool = True,
                refine: int | None = None, refine_goal: float | None = None,
                inverse_kw: dict | None = None, activate_kw: dict | None = None) -> ShapeResult:
    """A pattern whose activation from flat is ``target`` (docs/shape.md).

    The metric design first: ā from the λ-inverse (:func:`inverse.solve` with ``Gamma``,
    ``pin``; ``start``: its start kind, or an :class:`inverse.InverseResult` of this target to
    take as the metric design) on the flat sheet u it finds. Then the lever:

    - ``"bbar"``: b̄ = the target's second fundamental form pulled back to the flat sheet by the
      Koiter patch operator (:func:`second_form_on`): the target's bending energy is at its
      floor, zero, and b̄ selects the target's side.
    - ``"lam"``: λ alone (b̄ = 0). The activation from flat starts bowed to the target's side
      (the sign of the target's area-weighted mean curvature, a start the user gives the sheet);
      with b̄ = 0 a shape and its mirror image have the same energy.

    ``refine`` (default REFINE_ITERATIONS; 0: none): with either lever, λ (per cell, on the
    same flat sheet) is then refined so that the *simulated* equilibrium is as close as possible
    to the target (:func:`refine_lam`, Gauss–Newton on the distance, the adjoint of the shell's
    Hessian). It starts, with b̄, at the design's equilibrium next to the target (Newton from
    the target itself, :func:`_equilibrium_at_target`; at 18k cells the state the path from
    flat reaches, in fewer steps, at 600 cells a neighbouring one: docs/shape.md §4a), and from
    the activation from flat when that Newton
    does not converge or ends off a minimum, and always with λ alone (b̄ = 0: the branch is the
    one the sheet takes from flat). The refined design is activated from flat. Started at the
    target it is kept when it reaches the target from flat (SOLVED_RMS, the target's branch, a
    stable state); otherwise the unrefined design is activated from flat too and the closer of
    the two kept. Started from flat it is kept if it lands closer than the unrefined design.
    ``stats["refine"]`` says what happened (``start``, ``kept``, the steps; ``unrefined``: the
    unrefined design's activation from flat, None where it was not needed).
    ``refine_goal`` (RMS relative to the target's size): the refinement ends once the
    equilibrium it follows is that close (a design already that close is not refined); default
    REFINE_GOAL (half of SOLVED_RMS) with b̄, whose activation from flat returns to the state
    followed, and 0 (until it stalls) with λ alone, whose activation from flat lands on a
    neighbouring state (docs/shape.md §4a).

    ``check`` (default): activate the design from flat at ``thickness`` by the default path
    (``activate_kw`` go to :func:`shell.activate`) and measure the distance to the target and
    to its mirror image (:func:`target_distance`) and the stability of the state reached; the
    refinement needs it (``check=False`` refines nothing). ``solved`` needs that check: the
    λ-inverse solved, the activation converged, RMS ≤ SOLVED_RMS × size, the target's branch
    (not its mirror image), stable. Collective."""
    if lever not in LEVERS:
        raise ShapeInputError(f"lever must be one of {LEVERS}; got {lever!r}")
    if isinstance(thickness, bool) or not isinstance(thickness, (int, float, np.floating)) \
            or not math.isfinite(thickness) or thickness <= 0:
        raise ShapeInputError(f"thickness must be a finite number > 0; got {thickness!r}")
    refine = REFINE_ITERATIONS if refine is None else refine
    if isinstance(refine, bool) or not isinstance(refine, (int, np.integer)) or refine < 0:
        raise ShapeInputError(f"refine must be a whole number ≥ 0 of Gauss–Newton steps; got "
                              f"{refine!r}")
    if refine_goal is None:
        refine_goal = REFINE_GOAL if lever == "bbar" else 0.0
    if isinstance(refine_goal, bool) or not isinstance(refine_goal, (int, float, np.floating)) \
            or not math.isfinite(refine_goal) or refine_goal < 0:
        raise ShapeInputError(f"refine_goal must be a finite number ≥ 0 (RMS relative to the "
                              f"target's size); got {refine_goal!r}")
    comm = target.mesh.comm
    t0 = time.process_time()
    if isinstance(start, InverseResult):
        inv = start
        t_inv = 0.0
    else:
        kw = dict(inverse_kw or {})
        if start is not None:
            kw["start"] = start
        inv = solve_lam(target, director, nu, Gamma, pin, **kw)
        t_inv = time.process_time() - t0
    t1 = time.process_time()
    fs = flat_sheet(target, inv, director)
    akw = dict(activate_kw or {})
    # one Shell of the flat sheet for the b̄ pull-back, the activation from flat, the
    # refinement and the refined design's activation (forms compiled once); not when the
    # activation's model is set by keywords (the Shell is then activate's own)
    sh = None
    if not {"options", "bending", "stretch", "shell"} & akw.keys():
        sh = shell.Shell(fs.mesh, thickness, programmed_curvature=lever == "bbar")
        akw["shell"] = sh
    B_T = second_form_on(fs.mesh, fs.target_of, thickness, sh=sh)
    sheet = dataclasses.replace(fs, bbar=B_T if lever == "bbar" else None)
    t_bbar = time.process_time() - t1
    stats = dict(inv.stats)
    stats.update(cpu_inverse_s=t_inv, cpu_bbar_s=t_bbar,
                 bbar_max=comm.allreduce(float(np.abs(B_T).max(initial=0.0)), op=MPI.MAX))
    if lever == "lam":  # the start bowed to the target's side (b̄ = 0 has no side of its own)
        h = comm.allreduce(float(np.sum(B_T[:, 0, 0] + B_T[:, 1, 1])), op=MPI.SUM)
        side = -1.0 if h < 0 else 1.0
        akw["perturbation"] = side * akw.get("perturbation", 0.01)
        stats["start_side"] = side
    out = ShapeResult(bool(inv.converged), False, inv.reason, inv.lam_cells,
                      _to_target_cells(target, fs.mesh, B_T) if lever == "bbar" else None,
                      inv.flat_centroids, stats, sheet=sheet, inverse=inv,
                      flat_positions=inv.flat_positions, lever=lever)
    if not check:
        out.reason = f"λ-inverse: {inv.reason}; not checked by activation (check=False)"
        return out
    refining = bool(refine)
    ref = None
    begin = None  # the refinement's start: the design's equilibrium next to the target (b̄)
    if refining and lever == "bbar" and sh is not None:
        t2 = time.process_time()
        newton = {f.name for f in dataclasses.fields(minimise.MinimiseOptions)} - {"dt"}
        begin = _equilibrium_at_target(sheet, nu, thickness, sh, AT_TARGET_NEWTON.but(
            **{k: v for k, v in akw.items() if k in newton}))  # the activation's Newton keys
        start_dist = target_distance(begin.positions, begin.reference, sheet.target_of, comm)
        stats["cpu_start_s"] = time.process_time() - t2
        if begin.converged:
            ref = _refine_from(begin, sheet, nu, refine, lever, refine_goal * start_dist["size"],
                               stats)
        if ref is None or not _usable_start(ref):  # no minimum there: start from flat
            ref, begin = None, None
    act = dist = stable = None
    if begin is None:  # the unrefined design activated from flat (and the refinement's start)
        t2 = time.process_time()
        act, dist, stable = check_sheet(sheet, nu, thickness, keep_factor=refining, **akw)
        stats["cpu_activation_s"] = time.process_time() - t2
        start_dist = dist
        if refining and act.converged:
            unrefined_state = act.shell.problem.state_vector()
            ref = _refine_from(act, sheet, nu, refine, lever, refine_goal * dist["size"], stats)
        elif refining:
            act.shell.problem.release()
    if ref is not None:
        lam_ref = np.exp(ref["s"])
        accepted = sum(h["accepted"] for h in ref["history"][1:])
        t4 = time.process_time()
        refined = dataclasses.replace(sheet, lam=lam_ref)
        if accepted:
            act2, dist2, stable2 = check_sheet(refined, nu, thickness, **akw)
        else:  # λ unchanged: the unrefined design is the result, not activated again
            act2, dist2, stable2 = None, dist, stable
        stats["cpu_refined_activation_s"] = time.process_time() - t4
        if begin is None:  # started from flat: kept if closer than the unrefined design
            keep = act2 is not None and act2.converged and dist2["rms"] < dist["rms"]
        else:
            # started at the target: the refined design is kept when it reaches the target
            # from flat; otherwise the unrefined design is activated from flat too (on a Shell
            # of its own when act2 holds the one Shell) and the closer of the two is kept
            begin.shell = None  # the one Shell is act2's, or goes on to that activation
            keep = act2 is not None and act2.converged and not _shape_misses(dist2, stable2)
            if not keep:
                t2 = time.process_time()
                act, dist, stable = check_sheet(
                    sheet, nu, thickness, **({**akw, "shell": None} if act2 is not None else akw))
                stats["cpu_activation_s"] = time.process_time() - t2
                keep = act2 is not None and act2.converged and dist2["rms"] < dist["rms"]
        stats["refine"] = {"kept": bool(keep), "steps": len(ref["history"]) - 1,
                           "accepted": accepted, "goal": refine_goal,
                           "start": "target" if begin is not None else "flat",
                           "rms_rel_start": start_dist["rms_rel"],
                           "history": ref["history"],
                           "solves": ref["solves"], "rms_equilibrium": ref["rms"],
                           "rms_rel_unrefined": dist["rms_rel"] if dist else None,
                           "unrefined": dict(dist) if dist else None,
                           "stable_unrefined": stable,
                           "rms_rel_refined": dist2["rms_rel"] if dist2 else None,
                           "max_dlog_lam": comm.allreduce(float(np.abs(
                               ref["s"] - np.log(sheet.lam)).max(initial=0.0)), op=MPI.MAX)}
        if keep:  # the result's activation keeps its Shell (to write fields on it)
            if act is not None:
                if act.shell is not act2.shell:
                    act.close()
                act.shell = None
            sheet, act, dist, stable = refined, act2, dist2, stable2
            out.sheet = sheet
            out.lam_cells = _to_target_cells(target, sheet.mesh, lam_ref)
        elif act2 is None:  # nothing to undo but the factor kept for the refinement
            act.shell.problem.release()
        elif begin is not None:  # the unrefined design's activation has a Shell of its own
            act2.close()
        else:
            if act2.shell is act.shell:  # one Shell: back to the unrefined design's state
                act2.shell = None
                act.shell.problem.set_state(unrefined_state)
                act.shell.set_abar(nematic_abar(cell_psi(sheet.director, act.shell),
                                                np.asarray(sheet.lam, float), nu))
            act2.close()
        if begin is None:
            unrefined_state.destroy()
    out.activation, out.distance, out.stable = act, dist, stable
    why = []
    if not inv.solved:
        why.append(f"the λ-inverse did not solve the metric ({inv.reason})")
    if not act.converged:
        why.append(f"the activation from flat did not converge ({act.reason})")
    why += _shape_misses(dist, stable)
    out.solved = not why
    out.reason = ("the activation from flat reaches the target: RMS "
                  f"{dist['rms_rel']:.2e}, max {dist['max_rel']:.2e} of the size, "
                  f"{dist['branch']} branch, stable" if not why else "; ".join(why))
    return out


# ----------------------------------------------------------------------------- mechanics
def flex_analysis(sheet: FlatSheet, nu: float, thickness: float, rel_tol: float = 1e-12) -> dict:
    """The obstruction of a metric-only design, on the discrete model (serial, dense; for
    analysis at a few thousand cells). At the target (the sheet's flat mesh mapped onto it):

    - flex modes: the null space of the stretching Hessian at ā = a_T (the target's own
      discrete metric; there H_s = Lᵀ C L with L the linearised metric, so its null space is
      the target's infinitesimal isometries), rigid modes excluded by the shell's six pins;
      eigenvalues below ``rel_tol`` × the largest;
    - with the design's ā and b̄ = 0: the stretching gradient g_s and bending gradient g_b;
      their components along the flex modes (‖Pg‖) against their norms;
    - with ā = a_T and b̄ = b_T: the whole gradient ‖g‖ (zero: the target has zero energy).

    Returns a dict of these numbers (``n_flex``, ``n_boundary_nodes``, the eigenvalue gap, the
    norms)."""
    comm = sheet.mesh.comm
    if comm.size != 1:
        raise ShapeInputError("flex_analysis is serial (a dense eigen-decomposition)")
    sh = shell.Shell(sheet.mesh, thickness, programmed_curvature=True)
    sh.set_positions(sheet.target_of)
    aT = sh.cell_metric()
    bT = sh.cell_second_form()
    prob = sh.problem
    pinned = np.unique(prob.patches.bc_local)
    free = np.setdiff1d(np.arange(3 * len(sh.X)), pinned)[: 3 * sh.n_nodes]

    def grads():
        g = prob.A.createVecRight()
        prob.gradient(g)
        gs = prob.A.createVecRight()
        minimise.EnergyProblem.gradient(prob, gs)  # the cell (stretch) form alone
        return g.getArray().copy(), gs.getArray().copy()

    # the stretching Hessian at ā = a_T (stress-free)
    sh.set_abar(aT)
    sh.set_bbar(np.zeros_like(bT))
    M = prob.cell_form_hessian()
    indptr, indices, vals = M.getValuesCSR()
    H = csr_matrix((vals, indices, indptr), shape=M.getSize()).toarray()[np.ix_(free, free)]
    M.destroy()
    w, V = np.linalg.eigh(0.5 * (H + H.T))
    lam_max = float(w[-1])
    null = w < rel_tol * lam_max
    n_flex = int(null.sum())
    Vf = V[:, null]
    gap = (float(w[n_flex - 1] / lam_max) if n_flex else 0.0, float(w[n_flex] / lam_max))

    def proj(g):
        gf = g[free]
        return float(np.linalg.norm(Vf.T @ gf)), float(np.linalg.norm(gf))

    # the metric design at the target: ā = the design's, b̄ = 0
    sh.set_abar(design_abar(sheet, nu))
    g, gs = grads()
    gb = g - gs
    pb, nb = proj(gb)
    ps, ns = proj(gs)
    # ā = a_T and b̄ = b_T: the target is a state of zero energy
    g_metric_design = float(np.linalg.norm(g[free]))
    sh.set_abar(aT)
    sh.set_bbar(bT)
    g0, _ = grads()
    es, eb = sh.energies()
    loops = meshing.boundary_loops(sheet.mesh)
    n_b = int(sum(len(lp) for lp in loops))
    return {"n_cells": sh.n_cells_global, "n_nodes": sh.n_nodes_global, "n_boundary_nodes": n_b,
            "n_flex": n_flex, "eig_gap": gap, "bend_grad_flex": pb, "bend_grad": nb,
            "bend_flex_fraction": pb / nb if nb else math.nan, "stretch_grad_flex": ps,
            "stretch_grad": ns, "grad_metric_design": g_metric_design,
            "grad_at_aT_bT": float(np.linalg.norm(g0[free])), "energy_at_aT_bT": es + eb}
