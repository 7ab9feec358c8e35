"""The activation strategy of the forward shell: how a flat sheet is brought to its activated
state — the λ path from flat (or from a start shape), the thickness path, mesh sequencing, the
choice between two branches, and restarts from saddles — configured by one
:class:`ActivationOptions`.

The energy and its minimisation on one mesh are :mod:`.energy`'s (:class:`Shell`); fields
move between meshes through :mod:`transfer`. ``shell.activate``, ``shell.activate_path`` and
``shell.check_design`` are these functions.

Activation path: t ∈ [0, 1], λ(t) = 1 + t (λ_target − 1) per cell (or a user path λ(t), e.g.
λ(r, τ) of :mod:`revolution`), followed by :func:`minimise.follow_path` (warm starts, adaptive
steps, cut back on failure, last good state kept). The flat state is a saddle for every
curved target; the start is the flat sheet plus a small smooth out-of-plane perturbation fixed
by ``seed`` (a function of the flat position, so the same on any number of MPI ranks).
By default :func:`activate` follows the path on a coarse mesh and solves once on each finer
level (mesh sequencing), follows it at t ≥ 0.01 and thins afterwards (thickness path), and
checks that the final state is a minimum, not a saddle (docs/shell.md).
"""
from __future__ import annotations

import dataclasses
import functools
import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from .. import analysis, compat, directors, meshing, userdata
from ..metric import abar, check_nu
from ..minimise import MinimiseOptions, escape_saddle, minimise, negative_curvature, newton_inertia
from ..transfer import average_cells, prolong, sample_cells
from .energy import (
    ActivationResult,
    RelaxOptions,
    Shell,
    ShellInputError,
    cell_bbar,
    cell_lambda,
    cell_psi,
    check_thickness,
    options_of,
    relax,
    run_path,
)

# the Newton solves from a given state (finer levels, escapes, thinning): a step solves
# H d = −g by CG preconditioned with the LDLᵀ of an earlier Hessian of the solve, to REUSE_RTOL
# of ‖g‖ in ≤ REUSE_CG iterations, else (or after a slow CG or a cut step) factorises afresh.
# Measured on the 18k and 72k cones (docs/shell.md "Reusing factorisations"): a CG iteration
# costs 1/12–1/15 of a factorisation at every level size; with 1e-2 the levels take the same
# Newton steps as with exact ones (0.1 took up to 4 more), the finest 3–4 factorisations (one
# the saddle check) instead of 8–10, with 2–10 CG iterations a step
REUSE_CG, REUSE_RTOL = 15, 1e-2
# the path from flat: first step in t, largest step (the step grows by 1.5× after easy steps).
# The first step leaves the flat saddle and the path picks the branch: with 0.25 / 0.5 the
# 3 054-cell τ = 0.75 twister b̄ design's first step failed (100 Newton steps, then TAO) and the
# activation took 31 CPU s, with 0.05 / 0.25 12–13 s to the same state; on 600–2 400-cell cones
# and caps and the 3k twister designs the same or a lower minimum (Λ = 0.7, ν = 0: Π 8.7 %
# lower at 2 400 cells), in the same or up to 11× less time (docs/shell.md "The path's first
# step"). On the coarsest level of mesh sequencing 0.05 (was 0.1) found the lower of two
# states of the ν = 0, Λ = 0.7 cone
PATH_STEP, PATH_STEP_MAX = 0.05, 0.25


@dataclass(frozen=True)
class ActivationOptions:
    """How :func:`activate` reaches the activated state (defaults in brackets).

    The λ path: ``lam_path(t, xy)`` → λ at path parameter t ∈ [0, 1] at the centroids xy,
    instead of the linear 1 + t(λ − 1) (``lam`` is then only checked) [None]; ``start`` a
    start shape (callable R(xy) → (n, 3) or an (n_owned, 3) array) instead of flat [None];
    ``perturbation``/``seed`` the symmetry-breaking z perturbation added to the start (0 to
    disable) [0.01, 0]; ``keep_states`` keeps every accepted state, each checked to be a minimum (a
    saddle with at most SADDLE_ESCAPE_MAX negative directions left as at the path's end; one
    that stays is named in the reason) [False];
    ``step``/``step_min``/``step_max`` the adaptive step in t [PATH_STEP = 0.05, 1e-3,
    PATH_STEP_MAX = 0.25]: the path from flat starts short (it picks the branch, and its first
    step leaves the flat saddle), ``t_values`` a fixed list of t instead; ``easy_iterations``
    a step that converged in fewer Newton iterations grows the step by 1.5× [8]; ``predictor`` starts each step from a prediction: True
    the Euler tangent of the first accepted state for the second step (−H⁻¹ ∂g/∂t, one
    factorisation: :func:`shell.energy.tangent_predict`), then the secant of the last two
    accepted states; "tangent" or "secant" one of them throughout; False none [True];
    ``path_rtol``: the Newton solves of the steps before t = 1 and, with mesh sequencing, of
    the levels below the mesh asked for (the coarse path's t = 1 included) stop once the
    gradient norm is this fraction of the solve's first (those states only start the next
    step or level; t = 1 on the mesh asked for is solved to ``minimise``'s tolerances; None,
    or ``keep_states``: every step to those) [1e-4];
    ``on_step(t, result)`` is called after every accepted step.

    ``minimise``: the Newton solves of every step (:class:`minimise.MinimiseOptions`)
    [method "auto", max_it 100, gtol 1e-10, rtol 1e-8, ``reuse`` REUSE_CG and ``reuse_rtol``
    REUSE_RTOL, the rest MinimiseOptions' defaults]. ``reuse`` (CG preconditioned by an
    earlier LDLᵀ, :class:`minimise.MinimiseOptions`) serves the Newton solves from a given
    state (the finer levels of mesh sequencing, saddle escapes, thinning); the path's steps
    always factorise every Hessian (``reuse=0``: the path picks the branch).

    The model: ``bending`` ("koiter" or "hinge") and ``stretch`` [shell.BENDING and its
    stretch]; ``bbar`` a programmed curvature b̄ (Koiter only): per owned cell (cells, 3) as
    (xx, xy, yy) or (cells, 2, 2), in flat coordinates, or a callable b̄(xy) of centroids;
    dialled with λ, b̄(t) = t b̄ at path parameter t (MorphoShell's linear dial) [None: b̄ = 0,
    the forms without it]; with b̄ the perturbation's bowl is turned to b̄'s side (a positive
    ``perturbation`` bends the start the way b̄'s mean curvature does, a negative one against).

    The strategy: ``thickness_path`` ["auto": :func:`auto_thickness_path`], ``coarse``
    ["auto": :func:`auto_levels`], ``check_minimum`` [True], ``recheck_minimum`` factorise the
    final Hessian for that check even where the last Newton step's inertia already showed a
    minimum [False], ``branches`` ["auto"]; see :func:`activate_path` and :func:`activate`.
    ``keep_factor``: the result's Shell keeps its direct solver (the symbolic analysis of the
    last factorisation) for :meth:`ActivationResult.resolve` [False: freed]. ``out_of_core``:
    the Shells made here keep their LDLᵀ factors in files, not in memory (MUMPS out-of-core,
    :class:`minimise.EnergyProblem`; for meshes whose factor does not fit) [False].
    """

    lam_path: Callable | None = None
    start: object = None
    perturbation: float = 0.01
    seed: int = 0
    keep_states: bool = False
    step: float = PATH_STEP
    step_min: float = 1e-3
    step_max: float = PATH_STEP_MAX
    t_values: list | None = None
    easy_iterations: int = 8
    predictor: object = True
    path_rtol: float | None = 1e-4
    on_step: Callable | None = None
    minimise: MinimiseOptions = field(
        default_factory=lambda: MinimiseOptions(gtol=1e-10, rtol=1e-8, reuse=REUSE_CG,
                                                reuse_rtol=REUSE_RTOL))
    bending: str | None = None
    stretch: str | None = None
    bbar: object = None
    thickness_path: object = "auto"
    coarse: object = "auto"
    check_minimum: bool = True
    recheck_minimum: bool = False
    branches: object = "auto"
    keep_factor: bool = False
    out_of_core: bool = False

    def __post_init__(self):
        if self.branches not in (1, 2, "auto"):
            raise ShellInputError(f"branches must be 1, 2 or 'auto'; got {self.branches!r}")
        if not isinstance(self.minimise, MinimiseOptions):
            raise ShellInputError(f"minimise must be a MinimiseOptions; got "
                                  f"{type(self.minimise).__name__}")

    def path_steps(self) -> dict:
        """The step control of :func:`minimise.follow_path`."""
        return dict(step=self.step, step_min=self.step_min, step_max=self.step_max,
                    t_values=self.t_values, easy_iterations=self.easy_iterations,
                    on_step=self.on_step)

    def but(self, **changes) -> ActivationOptions:
        """A copy with ``changes``."""
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------- mesh levels
AUTO_LEVELS_ABOVE = 4000  # coarse="auto": mesh sequencing for sheets with more cells than this
AUTO_COARSEST = 600  # ... starting from a path on about this many triangles
# ... or this many with bending="koiter": on a 2.4k-cell cone (Λ = 0.85, t = 0.01) the path on
# 632 cells led Newton on 2.4k to a state 40 % higher in Π than the whole path's (39 fine
# iterations); from 1 245 cells it reached the whole path's state in 7 iterations
AUTO_COARSEST_KOITER = 1200
AUTO_RATIO = 6.0  # ... refining by at most this factor in cell count per level


def auto_levels(n_cells: int, coarsest: int = AUTO_COARSEST) -> list[int]:
    """Triangle counts of the coarse levels that ``coarse="auto"`` runs before a mesh of
    ``n_cells`` cells: none up to AUTO_LEVELS_ABOVE cells, else a geometric sequence from
    AUTO_COARSEST with ratio ≤ AUTO_RATIO (18k → [600, 3286]; 70k → [600, 2930, 14309])."""
    if n_cells <= AUTO_LEVELS_ABOVE:
        return []
    k = math.ceil(math.log(n_cells / coarsest) / math.log(AUTO_RATIO))
    return [int(round(coarsest * (n_cells / coarsest) ** (i / k))) for i in range(k)]


def _level_meshes(flat_mesh, coarse, n_cells, coarsest: int = AUTO_COARSEST) -> list:
    """The coarse sheets of a ``coarse=`` argument, coarsest first. Triangle counts mesh the
    sheet's domain again: its ``meshing.Domain`` if it has one (a sheet made by
    fem_morph.meshing), else its outline (:func:`meshing.outline`; one boundary loop
    needed)."""
    auto = isinstance(coarse, str)
    if auto:
        if coarse != "auto":
            raise ShellInputError(f"coarse must be None, 'auto', a triangle count, a mesh or a "
                                  f"list of them; got {coarse!r}")
        levels = auto_levels(n_cells, coarsest)
    else:
        levels = list(coarse) if isinstance(coarse, (list, tuple)) else [coarse]
    sheet = meshing.as_sheet(flat_mesh)
    dom = sheet.domain
    out = []
    for c in levels:
        if isinstance(c, meshing.Sheet) or hasattr(c, "topology"):
            out.append(meshing.as_sheet(c))
            continue
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 50:
            raise ShellInputError(f"a coarse level must be a mesh or a triangle count ≥ 50; "
                                  f"got {c!r}")
        if dom is None:
            area = sheet.comm.allreduce(float(np.sum(_cell_areas(sheet))), op=MPI.SUM)
            try:
                d = meshing.outline(sheet, 1.3 * meshing.h_for_count(area, int(c)))
            except meshing.MeshQualityError as e:
                if auto:
                    return []
                raise ShellInputError(f"coarse={c}: cannot remesh this sheet ({e}); pass "
                                      "coarse meshes instead") from e
            out.append(meshing.mesh_domain(d, n_triangles=int(c), comm=sheet.comm))
            continue
        embed = [(0.0, 0.0)] if isinstance(dom, meshing.Disk) else []
        out.append(meshing.mesh_domain(dom, n_triangles=int(c), embed=embed,
                                       comm=sheet.comm))
    return out


def _cell_areas(mesh) -> np.ndarray:
    return np.abs(meshing.signed_areas(meshing.cell_vertices(mesh)[:, :, :2]))


# ----------------------------------------------------------------------------- activation
POOR_ANGLE_DEG = 10.0  # activate() warns (in the reason) on flat meshes with smaller angles
SADDLE_ESCAPES = 3  # an activation that ends at a saddle leaves it along a negative direction
# ... when the saddle has at most this many negative directions; more mean the path never left
# the flat state, and the path is rerun from flat instead (measured: saddles the path nearly
# passed had 1–2; the 600-cell disk's flat saddle, perturbation 1e-9, has 142, and leaving it
# along one of them at t = 1 reached a stable state 51.6° off the cone, Π 3.1× the cone's)
SADDLE_ESCAPE_MAX = 10
SADDLE_TRIES = 2  # ... then path restarts (new perturbation)
# A path that keeps its states retries a step whose saddle it cannot leave with half the step,
# at most this many times (then keeps the saddle and names it). Measured on Fig 2c's hyperbolic
# disk (ν = −1, 728 cells, step 0.1): its step to t = 0.05 can end at a saddle with one
# negative direction whose escape does not converge in 150 Newton steps, and no step from it
# converges down to step_min; from flat again, the step to t = 0.0125 reaches a minimum.
SADDLE_REJECTS = 3


BRANCH_START = 0.03   # branches=2: the second path is followed at this thickness, then thinned
BRANCH_MARGIN = 0.01  # ... and its state kept only if its Π is lower by more than this fraction


def _releasing(f):
    """``f`` returning an ActivationResult whose shell is released (:meth:`Shell.release`: its
    factor is reused within one activation, not kept with the result)."""
    @functools.wraps(f)
    def wrapped(*args, **kw):
        res = f(*args, **kw)
        if res.shell is not None and not res.keep_factor:
            res.shell.release()
        return res

    return wrapped


@_releasing
def activate(flat_mesh, director, nu, lam, thickness, options: ActivationOptions | None = None,
             *, shell: Shell | None = None, **kw) -> ActivationResult:
    """Activate the flat sheet ``flat_mesh`` with director ``director`` (ψ per cell from its
    centroid), Poisson ratio ``nu`` and activation ``lam`` (a number, one value per owned
    cell, or a callable λ(xy) of cell centroids (n, 2)), thickness ``thickness``, dialling λ
    from 1 to ``lam``. ``options`` (:class:`ActivationOptions`), and any of its fields or of its
    Newton options as keywords (``activate(..., keep_states=True, max_it=60)``, validated by
    :func:`options_of`), say how; ``shell`` reuses a built
    :class:`shell.Shell` of ``flat_mesh`` (forms not recompiled).

    ``flat_mesh``: a :class:`meshing.Sheet` (e.g. ``meshing.disk(...)``) or a bare dolfinx
    mesh (:func:`meshing.as_sheet`). It may also be a user's flat mesh as arrays ``(points, triangles)`` (points
    (n, 2), or (n, 3) with z = 0; triangles (m, 3), 0-based; the same on every rank): ``lam`` and a
    per-cell director (``directors.from_cells``) are then one value per *triangle* in that
    order, and the result also has ``input_positions`` (n, 3), the positions in the order of
    ``points`` (on every rank).

    ``check_minimum`` (default): the final state's Hessian must have no negative eigenvalue
    (:func:`minimise.negative_curvature`, one LDLᵀ factorisation). Newton stops on a small
    gradient, so it can stop at a saddle — measured: a 600-cell azimuthal disk started with a
    perturbation of 1e-9 stays on the flat saddle (121 negative directions) and "converges".
    A saddle reached by mesh sequencing's fine Newton is not left: the whole path on the fine
    mesh runs instead, as for a level that fails (measured: leaving such a saddle of a six-lobe
    b̄ design reached a minimum 5 % higher in Π than the whole path's, 0.56 % of the size from
    its target; docs/shell.md "Where the sheet is pinned"), and its end is checked as follows
    (when that path does not converge, the sequenced state is the one checked).
    Then, if the saddle has at most SADDLE_ESCAPE_MAX negative directions, the state leaves
    it along its direction of negative curvature and is minimised again
    (:func:`minimise.escape_saddle`, up to SADDLE_ESCAPES times); if that fails, or the saddle
    has more (the path never left the flat state), the path is run again from flat with a
    perturbation of at least 0.01 and a new seed, up to SADDLE_TRIES times; a state that is
    still a saddle is marked not converged.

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
    did not (18k cells, Λ = 0.7: 0.25° off either way; the second path cost 4× the first), 1
    when sequencing was tried and the whole path ran after it (the result's ``fallback``
    says why; measured: on the 18k cone Λ = 0.6, ν = ½ the second path's Π was 53 % above
    the first's, at the cost of a third path on the fine mesh), and
    1 when states are kept (the path at the thickness asked for is then the result; the second
    path's states would be at t = 0.03). ``1``: one path. The result's ``branches`` says what
    was compared.
    """
    opt = options_of(ActivationOptions, options, kw)
    arrays = isinstance(flat_mesh, (tuple, list))
    if arrays:
        n_tri = len(np.asarray(flat_mesh[1])) if len(flat_mesh) == 2 else 0
        flat_mesh, director, lam, user_points, oci = _mesh_of_arrays(flat_mesh, director, lam)
        if opt.bbar is not None and not callable(opt.bbar):  # per triangle → per owned cell
            B = np.asarray(opt.bbar, float)
            if B.ndim not in (2, 3) or len(B) != n_tri:
                raise ShellInputError(f"b̄ has shape {B.shape}; give one (xx, xy, yy) row or "
                                      f"2x2 matrix per triangle ({n_tri})")
            opt = opt.but(bbar=B[oci])
    flat_mesh = meshing.as_sheet(flat_mesh)
    t_clock = time.perf_counter()
    case = (flat_mesh, director, nu, lam, thickness)
    res = activate_path(*case, opt, shell=shell)
    if opt.check_minimum and res.converged:
        res = _leave_saddle(res, case, opt)
    branches = opt.branches
    if branches == "auto":  # (mesh sequencing ran, or failed; kept states: the path is the result)
        branches = 1 if res.levels or res.fallback or opt.keep_states else 2
    if branches > 1 and res.converged and opt.start is None and \
            opt.thickness_path == "auto" and thickness < BRANCH_START:
        res = _lower_branch(res, case, opt, t_clock)
    if res.shell is not None and res.shell.min_angle_deg < POOR_ANGLE_DEG:
        res.reason += (f"; warning: the flat mesh has angles down to "
                       f"{res.shell.min_angle_deg:.1f}° (< {POOR_ANGLE_DEG:g}°)" + (
                           ", where the hinge bending is inaccurate (docs/hard-cases.md)"
                           if res.shell.bending == "hinge" else ""))
    if arrays:
        res.input_positions = _in_input_order(res, user_points)
    res.design = (director, nu)
    res.keep_factor = opt.keep_factor
    return res


def _mesh_of_arrays(arrays, director, lam):
    """(points (n, 2) or (n, 3) with z = 0, triangles (m, 3)) → a distributed flat mesh, with a
    per-triangle λ (m,) or per-triangle director (``directors.from_cells`` of m values) moved
    to the mesh's owned cells (``original_cell_index``, returned last)."""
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
    return mesh, director, lam, P, oci


def _in_input_order(res, points) -> np.ndarray:
    """The result's positions (n_points, 3) in the order of the input points, on every rank."""
    comm = res.shell.comm
    X = np.vstack(comm.allgather(res.reference))
    Y = np.vstack(comm.allgather(res.positions))
    return Y[cKDTree(X).query(points)[1]]


def _lower_branch(res, case, opt, t_clock):
    """The second path of ``branches=2`` (see :func:`activate`): followed at BRANCH_START and
    thinned, on the same Shell; the lower-energy minimum of the two is returned."""
    sh = res.shell
    back_to_first = _snapshot(sh)
    thickness = case[4]
    alt = activate_path(*case, opt.but(thickness_path=auto_thickness_path(
        thickness, start=BRANCH_START)), shell=sh)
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
        alt.negative_curvature = 0  # its saddle check, just above
        out = alt
    else:
        back_to_first(thickness)
        out = res
    out.iterations = its
    out.branches = info
    out.time = time.perf_counter() - t_clock
    return out


def _snapshot(sh: Shell) -> Callable:
    """A function ``restore(thickness)`` that sets ``sh`` back to its state now: the positions,
    ā and b̄ per cell (a path that fails leaves them at the t it reached) and the thickness."""
    state = sh.problem.state_vector()  # (a copy)
    fields = [(f, f.x.array.copy()) for f in sh.abar_fn + (sh.bbar_fn or [])]

    def restore(thickness):
        sh.problem.set_state(state)
        for f, a in fields:
            f.x.array[:] = a
        sh.set_thickness(thickness)
    return restore


def _descend(problem, options: MinimiseOptions, n_neg: int | None = None) -> tuple[int, list]:
    """Leave the saddle the state of ``problem`` sits at (``n_neg`` negative directions, counted
    here when None) along its direction of negative curvature and minimise again
    (:func:`minimise.escape_saddle`), up to SADDLE_ESCAPES times: (negative directions left,
    the minimisations made). When some are left the state is set back to the saddle's."""
    n_neg = negative_curvature(problem) if n_neg is None else n_neg
    runs = []
    saddle = problem.state_vector()
    while n_neg > 0 and len(runs) < SADDLE_ESCAPES:
        if not escape_saddle(problem):
            break
        runs.append(minimise(problem, options))
        if not runs[-1].converged:
            break
        n_neg = negative_curvature(problem)
    if n_neg > 0:
        problem.set_state(saddle)
    saddle.destroy()
    return n_neg, runs


def _escape(res, opt, n_neg: int) -> tuple[int, int]:
    """Leave the saddle ``res`` ends at, ``n_neg`` negative directions (:func:`_descend`):
    (negative directions left, escapes made). ``res`` is updated to the state reached (the
    saddle's if none); a kept state that is the saddle (the path's last, when no thinning
    followed it) is replaced by that state."""
    sh = res.shell
    saddle = res.positions
    n_neg, runs = _descend(sh.problem, opt.minimise, n_neg)
    for k, m in enumerate(runs, 1):
        res.iterations += m.iterations
        res.steps.append({"t": res.t_reached, "iterations": m.iterations, "method": m.method,
                          "time_s": m.time, "energy": m.energy, "escape": k})
    if n_neg == 0 and runs:
        res.positions = sh.positions()
        es, eb = sh.energies()
        res.energy, res.stretch_energy, res.bend_energy = es + eb, es, eb
        if res.states and sh.comm.allreduce(bool(np.array_equal(res.states[-1][1], saddle)),
                                            op=MPI.LAND):
            res.states[-1] = (res.states[-1][0], res.positions.copy())
            res.reason += "; the last kept state is the minimum its saddle was left for"
    return n_neg, len(runs)


def _settle_at_minima(problem, options: MinimiseOptions, saddles: list) -> Callable:
    """The ``settle`` of a path that keeps its states (:func:`minimise.follow_path`): a step
    whose state is a saddle (the inertia of its last Newton factorisation, else
    :func:`minimise.negative_curvature`) with at most SADDLE_ESCAPE_MAX negative directions
    leaves it (:func:`_descend`), so that each kept state is a minimum. A step whose saddle is
    not left fails (the path retries it with half the step from the state before), up to
    SADDLE_REJECTS times in the path; after those it is kept, and ``saddles`` collects
    (t, negative directions) of the steps that stay at a saddle."""
    rejected = [0]

    def settle(t, res):
        if newton_inertia(problem) == 0:
            return res
        n_neg = negative_curvature(problem)
        runs = []
        if 0 < n_neg <= SADDLE_ESCAPE_MAX:
            n_neg, runs = _descend(problem, options, n_neg)
            if n_neg > 0 and rejected[0] < SADDLE_REJECTS:
                rejected[0] += 1
                return dataclasses.replace(
                    res, converged=False,
                    reason=f"a saddle ({n_neg} negative directions) its escapes did not leave")
        if n_neg > 0:
            saddles.append((t, n_neg))
        if not runs or n_neg > 0:
            return res
        last = runs[-1]
        return dataclasses.replace(last, iterations=res.iterations + sum(m.iterations for m in runs),
                                   time=res.time + sum(m.time for m in runs))
    return settle


def _leave_saddle(res, case, opt) -> ActivationResult:
    """``res`` if its final Hessian has no negative eigenvalue; else, when ``res`` came from
    mesh sequencing, the whole path on the fine mesh (then checked the same way); else the
    state reached by leaving the saddle along its direction of negative curvature
    (:func:`_escape`), or if that fails the path rerun from flat with new perturbations (see
    :func:`activate`)."""
    t_clock = time.perf_counter() - res.time
    # a minimum by the inertia of the last Newton factorisation needs no factorisation more
    # (saddle.newton_inertia; measured, docs/shell.md "Where the time and memory go")
    n_neg = 1 if opt.recheck_minimum else newton_inertia(res.shell.problem)
    if n_neg != 0:
        n_neg = negative_curvature(res.shell.problem)
    found, tries, escapes = n_neg, 0, 0
    sequenced = ""  # what became of a sequenced saddle, said before every later reason
    if n_neg > 0 and res.levels:
        # the sequenced start led the fine Newton to a saddle, not to a minimum continuing the
        # coarse state: the whole path on the fine mesh decides, as for a level that fails
        # (docs/shell.md "Where the sheet is pinned": leaving such saddles reached higher minima)
        back_to_sequenced = _snapshot(res.shell)
        whole = activate_path(*case, opt.but(coarse=None), shell=res.shell)
        whole.iterations += res.iterations
        if whole.converged:
            sequenced = (f"the sequenced activation ended at a saddle ({found} negative "
                         f"directions); whole path on the fine mesh: ")
            whole.reason = sequenced + whole.reason
            whole.fallback = "the sequenced activation ended at a saddle"
            res = whole
            n_neg = 1 if opt.recheck_minimum else newton_inertia(res.shell.problem)
            if n_neg != 0:
                n_neg = negative_curvature(res.shell.problem)
            found = n_neg
        else:  # the sequenced state is the one to leave
            back_to_sequenced(case[4])
            res.iterations = whole.iterations
            sequenced = (f"the sequenced activation ended at a saddle ({found} negative "
                         f"directions) and the whole path on the fine mesh did not converge "
                         f"({whole.reason}); the sequenced state: ")
            res.reason = sequenced + res.reason
    if 0 < n_neg <= SADDLE_ESCAPE_MAX:
        n_neg, escapes = _escape(res, opt, n_neg)
    while n_neg > 0 and tries < SADDLE_TRIES:
        tries += 1
        p = opt.perturbation
        iterations = res.iterations
        res = activate_path(*case, opt.but(perturbation=math.copysign(max(abs(p), 0.01), p or 1.0),
                                           seed=opt.seed + 1000 * tries), shell=res.shell)
        res.iterations += iterations
        res.reason = sequenced + res.reason
        if not res.converged:
            break
        n_neg = negative_curvature(res.shell.problem)
    res.negative_curvature = n_neg
    res.time = time.perf_counter() - t_clock
    where = "the start shape" if opt.start is not None else "flat"
    if found and res.converged:
        if n_neg == 0 and not tries:
            res.reason += (f"; the path ended at a saddle ({found} negative directions), left "
                           f"along its direction of negative curvature ({escapes}×)")
        elif n_neg == 0:
            res.reason += (f"; the first path ended at a saddle ({found} negative directions): "
                           f"restarted from {where} with a new perturbation ({tries}×)")
        else:
            res.converged = False
            res.reason = (f"ended at a saddle point ({n_neg} directions of negative curvature) "
                          f"after {escapes} escapes along them and {tries} restarts from "
                          f"{where} with new perturbations")
    return res


@_releasing
def activate_path(flat_mesh, director, nu, lam, thickness,
                  options: ActivationOptions | None = None, *, shell: Shell | None = None,
                  **kw) -> ActivationResult:
    """:func:`activate` without the final saddle check: the λ path itself.

    ``flat_mesh``: a :class:`meshing.Sheet` or a bare dolfinx mesh, as for :func:`activate`.
    ``thickness`` is a length in units of the mesh; ``options`` and keywords as for
    :func:`activate` (``check_minimum`` and ``branches`` are :func:`activate`'s alone).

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
    ``flat_mesh`` itself) or when ``start`` is an array. Per-cell λ and b̄ are restricted to
    the coarse levels by area-weighted means (:func:`average_cells`), per-cell ψ sampled at the
    nearest centroid (:func:`sample_cells`); a sheet not made by fem_morph.meshing is remeshed
    from its outline. With explicit levels, kept states are the coarse path's, interpolated
    onto ``flat_mesh``. A level that does not converge falls back to the whole
    path on ``flat_mesh`` (the result's reason says so).

    Returns an :class:`ActivationResult`; a path that cannot be continued returns
    converged=False with the last good state.
    """
    t_start_clock = time.perf_counter()
    opt = options_of(ActivationOptions, options, kw)
    nu = check_nu(nu)
    thickness = check_thickness(thickness)
    flat_mesh = meshing.as_sheet(flat_mesh)
    ts = _thickness_list(opt.thickness_path, thickness)
    if len(ts) > 1:
        res = activate_path(flat_mesh, director, nu, lam, ts[0], opt.but(thickness_path=None),
                            shell=shell)
        return _thin_down(res, ts, opt.minimise, t_start_clock)
    start = opt.start
    if start is None and not opt.perturbation:
        # exactly flat: ∂Π/∂z = 0 and ∂²Π/∂z∂(x, y) = 0 there, so Newton never leaves the
        # plane and would report the flat saddle as converged
        raise ShellInputError("perturbation = 0 with a flat start: the sheet cannot leave the "
                              "plane (the flat state is a saddle that Newton would report as "
                              "converged); give perturbation ≠ 0 or a start shape")
    sh = shell if shell is not None else Shell(flat_mesh, thickness, bending=opt.bending,
                                               stretch=opt.stretch,
                                               programmed_curvature=opt.bbar is not None,
                                               out_of_core=opt.out_of_core)
    sh.set_thickness(thickness)
    psi = cell_psi(director, sh)
    lam_target = cell_lambda(lam, sh.centroids, sh.comm)
    bbar_target = _bbar_cells(opt.bbar, sh)
    lam_path = opt.lam_path
    if lam_path is not None:
        for tt in (0.0, 1.0):
            cell_lambda(lambda xy, tt=tt: lam_path(tt, xy), sh.centroids, sh.comm,
                       f"λ(t = {tt:g})")

    def lam_at(t):
        if lam_path is None:
            return 1.0 + t * (lam_target - 1.0)
        return cell_lambda(lambda xy: lam_path(t, xy), sh.centroids, sh.comm,
                          f"λ(t = {t:.4g})")

    one_mesh = start is not None and not callable(start)
    fallback = ""
    coarse = opt.coarse
    if coarse is not None:
        if isinstance(coarse, str) and coarse == "auto":
            levels = [] if (opt.keep_states or one_mesh) else \
                _level_meshes(flat_mesh, coarse, sh.n_cells_global,
                              AUTO_COARSEST_KOITER if sh.bending == "koiter" else AUTO_COARSEST)
        elif one_mesh:
            raise ShellInputError("coarse=... needs the start shape as a callable R(xy), not "
                                  "an array: an array of positions belongs to one mesh")
        else:
            levels = _level_meshes(flat_mesh, coarse, sh.n_cells_global)
        if levels:
            out = _activate_levels(levels, sh, (director, nu, lam, thickness), lam_at, opt,
                                   t_start_clock)
            if out.converged:
                out.keep_factor = opt.keep_factor
                return out
            fallback = f"mesh sequencing failed ({out.reason}); whole path on the fine mesh: "

    def set_abar_at(t):
        sh.set_abar(abar(psi, lam_at(t), nu))
        if bbar_target is not None:
            sh.set_bbar(t * bbar_target)  # b̄(t) = t b̄, dialled with λ

    set_abar_at(0.0)
    sh.set_positions(start, _bbar_side(bbar_target, sh) * opt.perturbation, opt.seed)
    # the path picks the branch: its Newton steps factorise every Hessian (reuse off)
    exact = opt.minimise.but(reuse=0)
    inner = None if opt.path_rtol is None or opt.keep_states else \
        exact.but(rtol=max(exact.rtol, opt.path_rtol))
    saddles = []  # kept states: each a minimum (a saddle left on the way), or named here
    settle = _settle_at_minima(sh.problem, exact, saddles) if opt.keep_states else None
    res = run_path(sh, set_abar_at, opt.keep_states, t_start_clock, opt.path_steps(),
                   exact, opt.predictor, inner, settle)
    res.reason = fallback + res.reason
    res.fallback = "mesh sequencing failed" if fallback else ""
    if saddles:
        res.reason += ("; kept states at saddles (t, negative directions): "
                       + ", ".join(f"({t:.4g}, {n})" for t, n in saddles))
    res.keep_factor = opt.keep_factor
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
    start = check_thickness(start)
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
    ts = [check_thickness(x) for x in path]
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


def _bbar_cells(bbar, sh) -> np.ndarray | None:
    """b̄ per owned cell of ``sh`` (:func:`shell.cell_bbar`), or None for none; a Shell with
    programmed curvature and no b̄ gets b̄ = 0."""
    if bbar is None:
        if sh.bbar_fn is not None:
            return np.zeros((sh.n_cells, 2, 2))
        return None
    if sh.bbar_fn is None:
        raise ShellInputError("bbar given, but the Shell passed has no programmed curvature "
                              "(Shell(..., programmed_curvature=True))")
    return cell_bbar(bbar, sh.centroids, sh.comm)


def _bbar_side(bbar, sh) -> float:
    """+1, or −1 when b̄'s area-weighted mean curvature Σ A tr b̄ is negative: with b̄ the
    start's perturbation bowl (curved towards +n) is turned to b̄'s side, so a positive
    ``perturbation`` starts along b̄ and a negative one against it."""
    if bbar is None:
        return 1.0
    h = sh.comm.allreduce(float(np.sum(sh._flat_area2 * (bbar[:, 0, 0] + bbar[:, 1, 1]))),
                          op=MPI.SUM)
    return -1.0 if h < 0 else 1.0


def _activate_levels(levels, sh, case, lam_at, opt, t_clock) -> ActivationResult:
    """Mesh sequencing (see :func:`activate`): the path on levels[0], then one Newton solve at
    the target on each finer level and on ``sh``, each from the smooth interpolant below."""
    director, nu, lam, thickness = case
    lam_path, newton = opt.lam_path, opt.minimise
    lam_fine = lam_at(1.0) if lam_path is None else None

    fine_areas = 0.5 * sh._flat_area2

    def restrict(values, cent):
        """Per-cell data of the fine cells on a level with centroids ``cent``: area-weighted
        means (:func:`transfer.average_cells`) on a coarser level, nearest centroid on a finer
        one (why means: docs/shell.md "Mesh sequencing")."""
        if sh.comm.allreduce(len(cent), op=MPI.SUM) < sh.n_cells_global:
            return average_cells(values, sh.centroids, fine_areas, cent, sh.comm)
        return sample_cells(values, sh.centroids, cent, sh.comm)

    def on_level(m):
        """(director, λ) for the level mesh m: ψ per cell sampled from the fine cells (an
        angle: not averaged), per-cell λ restricted (``restrict``)."""
        cent = meshing.cell_vertices(m).mean(axis=1)
        d = director
        if getattr(director, "cell_values", None) is not None:
            d = directors.from_cells(sample_cells(cell_psi(director, sh), sh.centroids, cent,
                                                  sh.comm))
        lm = lam
        if lam_path is not None:
            lm = cell_lambda(lambda xy: lam_path(1.0, xy), cent, sh.comm)
            #   (only checked: the path gives λ)
        elif np.ndim(lam) != 0 and not callable(lam):
            lm = restrict(lam_fine, cent)
        return d, lm

    bbar_fine = _bbar_cells(opt.bbar, sh)

    def bbar_on(m):
        """b̄ on the level mesh m: a callable evaluated there, per-cell data restricted
        (``restrict``: b̄ enters the bending energy quadratically, in b − b̄)."""
        if opt.bbar is None or callable(opt.bbar):
            return opt.bbar
        return restrict(bbar_fine, meshing.cell_vertices(m).mean(axis=1))

    # the levels below the mesh asked for only start the next level's Newton solve: solved to
    # path_rtol of their first gradient, like the path's steps before t = 1 (docs/shell.md)
    below = newton if opt.path_rtol is None else newton.but(rtol=max(newton.rtol,
                                                                     opt.path_rtol))
    d0, lam0 = on_level(levels[0])
    # the branch is chosen on the coarse path (its steps: ``opt``'s, short by default)
    coarse_opt = opt.but(coarse=None, bending=sh.bending, stretch=sh.stretch,
                         bbar=bbar_on(levels[0]), keep_factor=False, minimise=below)
    cres = activate_path(levels[0], d0, nu, lam0, thickness, coarse_opt)  # (factor freed)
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
        s = sh if m is None else Shell(m, thickness, bending=sh.bending, stretch=sh.stretch,
                                       programmed_curvature=bbar_fine is not None,
                                       out_of_core=sh.problem.out_of_core)
        dm, lm = (director, lam) if m is None else on_level(m)
        lam1 = lam_at(1.0) if m is None else (
            cell_lambda(lambda xy: lam_path(1.0, xy), s.centroids, s.comm)
            if lam_path is not None else cell_lambda(lm, s.centroids, s.comm))
        s.set_abar(abar(cell_psi(dm, s), lam1, nu))
        if bbar_fine is not None:
            s.set_bbar(bbar_fine if m is None else _bbar_cells(bbar_on(m), s))
        s.set_positions(lambda xy, prev=prev: prolong(prev, xy, s.comm))  # prev: a Shell
        prev = None  # the level below was read only by the interpolation: freed before the
        gc.collect()  # Newton solve (its Shell holds reference cycles)
        r = minimise(s.problem, newton if m is None else below)
        if s is not sh:
            s.release()  # an intermediate level: its factor is done with
        its += r.iterations
        es, eb = s.energies()
        steps.append({"t": 1.0, "iterations": r.iterations, "method": r.method,
                      "time_s": r.time, "energy": r.energy, "level": s.n_cells_global})
        info.append({"n_cells": s.n_cells_global, "path": False, "iterations": r.iterations,
                     "time_s": time.perf_counter() - t0, "converged": r.converged})
        if opt.on_step is not None:
            opt.on_step(1.0, r)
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
    if opt.keep_states:
        states = [(t, prolong(cres, sh.X[: sh.n_nodes], sh.comm, positions=P))
                  for t, P in cres.states]
    out = ActivationResult(
        True, "reached the end of the path (mesh sequencing: path on "
        f"{info[0]['n_cells']} cells, Newton on " + ", ".join(str(d["n_cells"]) for d in info[1:])
        + " cells)", sh.positions(), sh.X[: sh.n_nodes].copy(), 1.0, steps, n_failed, its,
        time.perf_counter() - t_clock, es + eb, es, eb, states, sh, levels=info)
    return out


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

    def close(self) -> None:
        """Close both results (:meth:`ActivationResult.close`). Collective."""
        self.relaxed.close()
        self.activated.close()

    def summary(self) -> dict:
        """Both solves and the distances, absolute and relative to ``size``."""
        return {"converged": self.converged, "relax": self.relaxed.summary(),
                "activate": self.activated.summary(), "size": self.size,
                "rms_activation_to_relaxation": self.distance["rms"] / self.size,
                "max_activation_to_relaxation": self.distance["max"] / self.size,
                "rms_relaxation_to_target": self.relax_to_target["rms"] / self.size,
                "distance": self.distance, "relax_to_target": self.relax_to_target}


def check_design(sheet, nu, thickness, options: ActivationOptions | None = None, *,
                 allow_reflection: bool = False, relax_options: RelaxOptions | None = None,
                 **activate_kw) -> DesignCheck:
    """Simulate a design: relax the target on ``sheet`` (an :class:`inverse.FlatSheet`,
    :class:`RelaxOptions` ``relax_options``) and activate the sheet's λ pattern (``options``
    and ``activate_kw`` as for :func:`activate`, e.g. a ``perturbation`` sign that biases the
    bending direction, or a ``start`` and ``lam_path``),
    then compare the two after rigid alignment (a reflection allowed only with
    ``allow_reflection``: a twister and its mirror image are different shapes). Collective."""
    comm = sheet.mesh.comm
    relaxed = relax(sheet.mesh, sheet.target_of, thickness, relax_options)
    activated = activate(sheet.mesh, sheet.director, nu, sheet.lam, thickness, options,
                         **activate_kw)
    d = analysis.distance(activated.positions, relaxed.positions, comm,
                          allow_reflection=allow_reflection)
    to_target = analysis.distance(relaxed.positions, sheet.target_of(relaxed.reference), comm,
                                  allow_reflection=False)
    size = float(np.ptp(np.vstack(comm.allgather(relaxed.positions)), axis=0).max())
    return DesignCheck(relaxed, activated, d, to_target, size)


