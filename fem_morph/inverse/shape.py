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

import numpy as np
from mpi4py import MPI
from scipy.sparse import csr_matrix

from .. import analysis, compat, meshing, minimise, shell
from ..errors import InputError
from ..metric import abar as nematic_abar
from .common import InverseResult
from .flat import FlatSheet, flat_sheet
from .lam import solve as solve_lam

LEVERS = ("bbar", "lam")
SOLVED_RMS = 2e-3  # solved: the activation from flat within 0.2 % of the target's size (RMS)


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
def second_form_on(mesh, target_of: Callable, thickness: float = 0.01) -> np.ndarray:
    """b_ij = n·φ,ᵢⱼ per owned cell (n, 2, 2) of the flat ``mesh`` for the map φ = ``target_of``
    at its nodes: the Koiter energy's own patch operators (:meth:`shell.Shell.cell_second_form`),
    so that b̄ := this makes the discrete bending energy of φ zero. Collective."""
    sh = shell.Shell(mesh, thickness, programmed_curvature=True)
    sh.set_positions(target_of)
    B = sh.cell_second_form()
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
                bbar: bool = True) -> FlatSheet:
    """The flat sheet of a design (``result``: a :class:`ShapeResult` or an
    :class:`inverse.InverseResult`): :func:`inverse.flat_sheet` and, with ``bbar``, b̄ = the
    target's second fundamental form on it (:func:`second_form_on`). ``director``: the
    design's (default: the ShapeResult's). Collective."""
    inv = result.inverse if isinstance(result, ShapeResult) else result
    if director is None and isinstance(result, ShapeResult) and result.sheet is not None:
        director = result.sheet.director
    fs = flat_sheet(target, inv, director)
    B = second_form_on(fs.mesh, fs.target_of, thickness) if bbar else None
    return dataclasses.replace(fs, bbar=B)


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


def check_sheet(sheet: FlatSheet, nu: float, thickness: float, **activate_kw) -> tuple:
    """Activate ``sheet`` from flat (the default :func:`shell.activate` path) and measure it:
    (activation, :func:`target_distance`, stable). ``stable``: no negative eigenvalue of the
    shell's Hessian at the state reached (:func:`minimise.negative_curvature`)."""
    act = sheet.activate(nu, thickness, **activate_kw)
    comm = sheet.mesh.comm
    dist = target_distance(act.positions, act.reference, sheet.target_of, comm)
    stable = bool(minimise.negative_curvature(act.shell.problem) == 0)
    act.shell.problem.release()
    return act, dist, stable


# ----------------------------------------------------------------------------- the design
def solve_shape(target, director, nu: float, thickness: float, lever: str = "bbar",
                Gamma: float = 0.005, pin=None, start=None, *, check: bool = True,
                inverse_kw: dict | None = None, activate_kw: dict | None = None) -> ShapeResult:
    """A pattern whose activation from flat is ``target`` (docs/shape.md).

    ``lever="bbar"``: ā from the λ-inverse (:func:`inverse.solve` with ``Gamma``, ``pin``;
    ``start``: its start kind, or an :class:`inverse.InverseResult` of this target to take as
    the metric design), b̄ = the target's second fundamental form pulled back to the flat sheet
    by the Koiter patch operator (:func:`second_form_on`). ``lever="lam"`` (λ alone, the
    simulated equilibrium as close as possible to the target) is not available.

    ``check`` (default): activate the design from flat at ``thickness`` by the default path
    (``activate_kw`` go to :func:`shell.activate`) and measure the distance to the target and
    to its mirror image (:func:`target_distance`) and the stability of the state reached.
    ``solved`` needs that check: the λ-inverse solved, the activation converged, RMS ≤
    SOLVED_RMS × size, the target's branch (not its mirror image), stable. Collective."""
    if lever not in LEVERS:
        raise ShapeInputError(f"lever must be one of {LEVERS}; got {lever!r}")
    if lever == "lam":
        raise NotImplementedError(
            "lever='lam' (λ chosen so that the simulated equilibrium is the target: the bilevel "
            "problem with an adjoint gradient) is not implemented; use lever='bbar' (a "
            "programmed curvature b̄ with the λ-inverse's metric)")
    if isinstance(thickness, bool) or not isinstance(thickness, (int, float, np.floating)) \
            or not math.isfinite(thickness) or thickness <= 0:
        raise ShapeInputError(f"thickness must be a finite number > 0; got {thickness!r}")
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
    B = second_form_on(fs.mesh, fs.target_of, thickness)
    sheet = dataclasses.replace(fs, bbar=B)
    t_bbar = time.process_time() - t1
    stats = dict(inv.stats)
    stats.update(cpu_inverse_s=t_inv, cpu_bbar_s=t_bbar,
                 bbar_max=comm.allreduce(float(np.abs(B).max(initial=0.0)), op=MPI.MAX))
    out = ShapeResult(bool(inv.converged), False, inv.reason, inv.lam_cells,
                      _to_target_cells(target, fs.mesh, B), inv.flat_centroids, stats,
                      sheet=sheet, inverse=inv, flat_positions=inv.flat_positions)
    if not check:
        out.reason = f"λ-inverse: {inv.reason}; not checked by activation (check=False)"
        return out
    t2 = time.process_time()
    act, dist, stable = check_sheet(sheet, nu, thickness, **(activate_kw or {}))
    stats["cpu_activation_s"] = time.process_time() - t2
    out.activation, out.distance, out.stable = act, dist, stable
    why = []
    if not inv.solved:
        why.append(f"the λ-inverse did not solve the metric ({inv.reason})")
    if not act.converged:
        why.append(f"the activation from flat did not converge ({act.reason})")
    if dist["branch"] == "mirror":
        why.append(f"the activation reached the mirror image (RMS {dist['mirror_rms_rel']:.2e} "
                   f"of the size from it, {dist['rms_rel']:.2e} from the target)")
    if not dist["rms_rel"] <= SOLVED_RMS:
        why.append(f"the activation from flat is {dist['rms_rel']:.2e} of the size (RMS) from "
                   f"the target (> {SOLVED_RMS:g})")
    if not stable:
        why.append("the state reached is not a minimum (negative Hessian eigenvalues)")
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
    prob._assemble_parts()
    indptr, indices, vals = prob.As.getValuesCSR()
    H = csr_matrix((vals, indices, indptr), shape=prob.As.getSize()).toarray()[np.ix_(free, free)]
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
