"""Moving fields between flat meshes of one sheet: per-cell data by nearest centroid (or
restricted to a coarser mesh by area-weighted means), node
positions by a C¹ interpolant, and the start of a path from a curved shape.

Everything works on arrays of the nodes and cells a rank owns and is collective: the source is
gathered on every rank in a partition-independent order, so a transfer gives the same values
on any number of MPI ranks. It serves mesh sequencing (a coarse path, then Newton on finer
levels), the spatiotemporal protocol of Fig 7 (one activated sample driven to each member's
pattern), and carrying an inverse solution's pattern onto another mesh.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CloughTocher2DInterpolator
from scipy.spatial import Delaunay, cKDTree

from . import meshing


@dataclass
class NodalShape:
    """A P1 shape of a flat sheet, this rank's part: flat coordinates ``X`` (n_owned, 2) of its
    owned nodes, their positions ``positions`` (n_owned, 3), and the flat vertices
    ``cell_vertices`` (n_owned_cells, 3, 2) of its owned triangles."""

    X: np.ndarray
    positions: np.ndarray
    cell_vertices: np.ndarray


def shape_on_mesh(mesh, R) -> NodalShape:
    """The shape R(X) → (n, 3) of the flat ``mesh``'s owned nodes (a dolfinx mesh or a
    :class:`meshing.Sheet`)."""
    n = mesh.geometry.index_map().size_local
    X = mesh.geometry.x[:n, :2].copy()
    return NodalShape(X, np.asarray(R(X.copy()), float), meshing.cell_vertices(mesh)[:, :, :2])


def as_shape(source, positions=None) -> NodalShape:
    """A :class:`NodalShape` of ``source``: itself, or anything with a ``nodal_shape(positions)``
    method (a :class:`shell.Shell` in its current state, an :class:`shell.ActivationResult`);
    ``positions`` (n_owned, 3) replaces the source's own (e.g. a kept state)."""
    if isinstance(source, NodalShape):
        return source if positions is None else NodalShape(source.X, np.asarray(positions, float),
                                                           source.cell_vertices)
    return source.nodal_shape(positions)


def sample_cells(values, centroids, xy, comm) -> np.ndarray:
    """Per-cell ``values`` of a mesh (owned cells with ``centroids``) at the points ``xy``: the
    value of the cell with the nearest centroid (cells gathered on every rank). Moves a per-cell
    λ or ψ to another mesh of the same sheet."""
    C = np.vstack(comm.allgather(np.asarray(centroids, float)))
    V = np.concatenate(comm.allgather(np.asarray(values, float)))
    return V[cKDTree(C).query(np.asarray(xy, float))[1]]


def average_cells(values, centroids, areas, xy, comm) -> np.ndarray:
    """Per-cell ``values`` (n, ...) of a fine mesh (owned cells with ``centroids`` and
    ``areas``) restricted to the cells of a coarser mesh of the same sheet (this rank's owned
    cells, centroids ``xy``): each fine cell belongs to the coarse cell with the nearest
    centroid, and a coarse cell takes the area-weighted mean of its fine cells (each fine cell
    counted in one mean, so Σ over coarse cells of their fine area times the mean is the fine
    Σ A v); a coarse cell with no fine cell of its own takes the nearest fine cell's value
    (:func:`sample_cells`). The restriction of a λ or b̄ pattern for mesh sequencing: for b̄,
    which enters the bending energy quadratically through b − b̄, the constant on a coarse
    cell closest to the fine pattern in that energy's (area-weighted) least squares is this
    mean; for λ it is the area-weighted mean, not a minimiser of W_s. Collective; the same
    on any number of ranks up to the round-off of the sums' order."""
    xy = np.asarray(xy, float)
    C = np.vstack(comm.allgather(np.asarray(centroids, float)))
    V = np.concatenate(comm.allgather(np.asarray(values, float)))
    A = np.concatenate(comm.allgather(np.asarray(areas, float)))
    counts = comm.allgather(len(xy))
    XY = np.vstack(comm.allgather(xy)) if sum(counts) else xy
    start = sum(counts[: comm.rank])
    own = np.arange(start, start + len(xy))
    if len(XY) == 0:
        return V[:0]
    near = cKDTree(XY).query(C)[1]
    flat = V.reshape(len(V), -1)
    weight = np.bincount(near, A, minlength=len(XY))[own]
    total = np.stack([np.bincount(near, A * flat[:, k], minlength=len(XY))[own]
                      for k in range(flat.shape[1])], -1)
    out = total / np.where(weight > 0, weight, 1.0)[:, None]
    empty = weight <= 0
    if empty.any():
        out[empty] = flat[cKDTree(C).query(xy[empty])[1]]
    return out.reshape((len(xy),) + V.shape[1:])


def prolong(source, xy, comm, smooth: bool = True, positions=None) -> np.ndarray:
    """Positions of a (coarse) shape at flat points ``xy`` (n, 2), the same on any number of
    ranks. ``source``: see :func:`as_shape`.

    ``smooth``: the C¹ Clough–Tocher interpolant of the three coordinates over the coarse
    nodes, so that a fine mesh does not inherit the coarse hinge angles concentrated on its
    own, shorter edges (with the linear interpolant the hinge energy is ≈ h_coarse/h_fine too
    big: at 2k → 18k triangles it starts the fine Newton at 2.5× the final energy, the smooth
    one at 1.3×). Points outside the coarse triangles (curved boundaries) or in a Delaunay
    triangle that is not a coarse cell (across a hole) take the piecewise-linear value of the
    nearest coarse cell, extrapolated; ``smooth=False`` uses that everywhere."""
    s = as_shape(source, positions)
    xy = np.asarray(xy, float)
    X = np.vstack(comm.allgather(np.asarray(s.X, float)))
    P = np.vstack(comm.allgather(np.asarray(s.positions, float)))
    TX = np.vstack(comm.allgather(np.asarray(s.cell_vertices, float)))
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
    """:func:`shell.activate` options that start from a curved ``shape`` (see
    :func:`as_shape`) at the flat points of ``mesh`` (a dolfinx mesh or a
    :class:`meshing.Sheet`) and dial λ per cell from ``lam_start``
    (the λ that made it, a number) to ``lam`` (per owned cell of ``mesh``):
    λ(s) = λ_start + s (λ − λ_start). The spatiotemporal protocol of Fig 7 (the one sample,
    activated at τ = 0, driven to member τ). λ is sampled by nearest cell, so the path also
    serves the coarse levels of mesh sequencing."""
    comm = mesh.comm
    C = meshing.cell_vertices(mesh).mean(axis=1)[:, :2]
    lam = np.asarray(lam, float)
    source = as_shape(shape)

    def lam_of(xy):
        return sample_cells(lam, C, xy, comm)

    return dict(start=lambda xy: prolong(source, xy, comm), perturbation=0.0,
                lam_path=lambda t, xy: lam_start + t * (lam_of(xy) - lam_start))

