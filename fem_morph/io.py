"""Output that survives interruption: XDMF for ParaView, JSON summaries written atomically."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import dolfinx
import numpy as np
from mpi4py import MPI

from . import compat
from .userdata import mesh_from_arrays


def gather_rows(comm, a):
    """The rows of every rank's ``a`` stacked on rank 0 in rank order (None on the others)."""
    parts = comm.gather(np.asarray(a), root=0)
    return np.concatenate(parts) if comm.rank == 0 else None


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` via a temporary file and rename: never a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def write_json(path, data, comm=MPI.COMM_WORLD) -> Path | None:
    """Atomically write ``data`` as JSON from rank 0 (numpy values converted, NaN → null)."""
    if comm.rank == 0:
        return atomic_write_text(path, json.dumps(_jsonable(data), indent=2, sort_keys=True) + "\n")
    return None


def cell_function(mesh, values, name: str):
    """A DG0 function on ``mesh`` holding one value per owned cell (ghosts updated)."""
    V = compat.function_space(mesh, "DG", 0)
    f = dolfinx.fem.Function(V, name=name)
    n = compat.owned_cells(mesh)
    values = np.asarray(values, dtype=float).ravel()
    if values.size != n:
        raise ValueError(f"cell field '{name}' has {values.size} values for {n} owned cells")
    # DG0 dof i of an owned cell: the dofmap of DG0 is one dof per cell
    dofs = compat.cell_dofs(V)[:n, 0]
    f.x.array[dofs] = values
    f.x.scatter_forward()
    return f


def write_xdmf(path, mesh, cell_fields: dict | None = None, functions=(), comm=None) -> Path:
    """Mesh (at its current geometry) and cell fields (name → per-owned-cell values) to XDMF."""
    path = Path(path)
    comm = comm or mesh.comm
    if comm.rank == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    with dolfinx.io.XDMFFile(comm, str(path), "w") as xdmf:
        xdmf.write_mesh(mesh)
        for name, vals in (cell_fields or {}).items():
            xdmf.write_function(cell_function(mesh, vals, name))
        for f in functions:
            xdmf.write_function(f)
    return path


def write_surface_xdmf(path, points, triangles, cell_fields: dict | None = None,
                       point_fields: dict | None = None) -> Path:
    """A triangle surface in 3D to XDMF, its ``points`` (n, 3) as the mesh geometry (ParaView
    shows the shape as it is, no Warp By Vector), with cell fields (name → one value per row
    of ``triangles``) and point fields (name → (n,) or (n, k) per point). Called on one rank
    with the whole surface (the mesh is made on COMM_SELF)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    P, T = np.asarray(points, float), np.asarray(triangles, np.int64)
    mesh = mesh_from_arrays(P, T, MPI.COMM_SELF)
    cell_row = np.asarray(mesh.topology.original_cell_index, np.int64)
    node_row = np.asarray(mesh.geometry.input_global_indices, np.int64)
    with dolfinx.io.XDMFFile(MPI.COMM_SELF, str(path), "w") as xdmf:
        xdmf.write_mesh(mesh)
        for name, vals in (cell_fields or {}).items():
            xdmf.write_function(cell_function(mesh, np.asarray(vals, float)[cell_row], name))
        for name, vals in (point_fields or {}).items():
            vals = np.asarray(vals, float)
            k = 1 if vals.ndim == 1 else vals.shape[1]
            V = compat.function_space(mesh, "Lagrange", 1, dim=None if k == 1 else k)
            f = dolfinx.fem.Function(V, name=name)
            # P1 dof ↔ geometry node through the cells (the same local vertex order)
            dofs = compat.cell_dofs(V)
            nodes = compat.cell_geometry_nodes(mesh)
            row_of_dof = np.empty(len(f.x.array) // k, np.int64)
            row_of_dof[dofs.ravel()] = node_row[nodes.ravel()]
            f.x.array[:] = vals.reshape(len(P), k)[row_of_dof].ravel()
            xdmf.write_function(f)
    return path
