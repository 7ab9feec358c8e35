"""An inverse solution as a flat sheet to activate (:func:`flat_sheet`), and its λ pattern
carried onto another flat mesh (:func:`carry_pattern`)."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .. import compat, directors, meshing, shell, targets, transfer, userdata
from ..directors import Director
from ..io import gather_rows
from .common import InverseResult


@dataclass
class FlatSheet:
    """The flat sheet an inverse solution prescribes, ready for :func:`shell.activate`:
    ``mesh`` (gdim 2, the target's triangles at the flat positions u), ``lam`` (λ per owned
    cell of it), ``director`` (the director on it: the same analytic field, or per-cell data
    moved to its cells), ``target_of(xy)`` (the target position of flat points; exact at the
    nodes, which is where it is meant to be called), ``bbar`` (a programmed curvature b̄ per
    owned cell, (n, 2, 2) in the flat coordinates, for a shape design; None: b̄ = 0)."""

    mesh: object
    lam: np.ndarray
    director: Director
    target_of: Callable
    bbar: np.ndarray | None = None

    def activate(self, nu: float, thickness: float, **kw):
        """:func:`shell.activate` of this sheet from flat (with its b̄; keywords go there)."""
        return shell.activate(self.mesh, self.director, nu, self.lam, thickness,
                              bbar=self.bbar, **kw)


def flat_sheet(target: targets.Target, result: InverseResult, director: Director | None = None,
               comm=None) -> FlatSheet:
    """Build the :class:`FlatSheet` of ``result`` (an inverse solution on ``target``; a shape
    design's b̄ (``result.bbar_cells``, :func:`solve_shape`) comes along to the sheet's cells).
    Collective; the mesh is rebuilt on rank 0 from the gathered triangles and distributed."""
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
    bbar = getattr(result, "bbar_cells", None)
    B = gather(np.asarray(bbar, float).reshape(n_own, 4)) if bbar is not None else None
    per_cell = director is not None and getattr(director, "cell_values", None) is not None
    V = gather(director.cell_values) if per_cell else None
    P = Yg = T = lam_g = psi_g = bbar_g = None
    if comm.rank == 0:
        P = np.zeros((int(ids.max()) + 1, 2))
        P[ids] = U
        Yg = np.zeros((len(P), 3))
        Yg[ids] = Y
        order = np.argsort(O)  # cells in the target's input order
        T, lam_g = C[order], L[order]
        psi_g = V[order] if per_cell else None
        bbar_g = B[order].reshape(-1, 2, 2) if B is not None else None
    flat = userdata.mesh_from_arrays(P, T, comm)
    P, Yg, lam_g, psi_g, bbar_g = (comm.bcast(a, root=0) for a in (P, Yg, lam_g, psi_g, bbar_g))
    oc = np.asarray(flat.topology.original_cell_index[: compat.owned_cells(flat)])
    d = director
    if per_cell:
        d = directors.from_cells(psi_g[oc])
    tree = cKDTree(P)

    def target_of(xy):
        return Yg[tree.query(np.asarray(xy, float))[1]]

    return FlatSheet(flat, lam_g[oc], d, target_of, None if bbar_g is None else bbar_g[oc])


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
