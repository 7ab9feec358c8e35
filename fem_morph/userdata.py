"""A user's own data: surface meshes (STL, OBJ, gmsh .msh, VTK .vtu/.vtp) and fields (CSV, NPY), checked on load.

STL, OBJ, VTU and VTP are read by VTK (``pyvista.read``), .msh by gmsh's own API. Readers
return plain numpy arrays (points (n, 3), triangles (m, 3)); :func:`check_surface`
refuses what the solvers cannot use, with the file and the first offending item named:

- degenerate triangles (area < 1e-12 · mean edge², or a repeated vertex);
- non-manifold edges (an edge in more than two triangles);
- inconsistent orientation (an interior edge must be used once in each direction by its two
  triangles; the same direction twice means a neighbour is flipped).

:func:`mesh_from_arrays` builds the distributed dolfinx mesh (2D cells in 3D) from data on rank
0 with ``dolfinx.mesh.create_mesh``; :func:`mesh_from_file` reads, checks and distributes a file (``targets.from_file``
makes it a target).

Fields: a per-cell column (CSV, one value a line, or a 1D .npy) in the file's triangle order,
or a point-sampled field with columns x, y, value (CSV with a header, or an (n, 3) .npy), e.g.
a ``lambda_grid.csv`` written by a previous run (NaN rows are dropped).
"""
from __future__ import annotations

import logging
import re
import warnings
from pathlib import Path

import dolfinx
import gmsh
import numpy as np
from mpi4py import MPI
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from . import compat, meshing
from .errors import InputError


class UserDataError(InputError):
    """A user file that cannot be read or used (format, bad triangles, bad values)."""


MESH_FORMATS = (".msh", ".stl", ".obj", ".vtu", ".vtp")
FIELD_FORMATS = (".csv", ".npy")


# ----------------------------------------------------------------------------- readers
class _VtkMessages:
    """The error messages VTK's readers send (pyvista routes them to ``logging``) while the
    block runs, collected instead of printed."""

    def __enter__(self):
        self.messages = []
        self._warn = warnings.catch_warnings()
        self._warn.__enter__()
        warnings.simplefilter("ignore")
        collected = self.messages

        class _Keep(logging.Handler):
            def emit(self, record):
                collected.append(record.getMessage())

        self._handler = _Keep(level=logging.WARNING)
        self._root = logging.getLogger()
        self._saved = self._root.handlers[:]
        self._root.handlers = [self._handler]
        return self

    def __exit__(self, *exc):
        self._root.handlers = self._saved
        self._warn.__exit__(*exc)
        return False

    def first(self):
        """The first message that says what went wrong (not VTK's request dump)."""
        for m in self.messages:
            m = m.strip().splitlines()[0] if m.strip() else ""
            if m and not m.startswith("Algorithm "):
                return m
        return ""


def _read_vtk_data(path):
    """pyvista.read → (dataset, the first VTK error message or "")."""
    import pyvista as pv  # (here: optional for the numerics)

    with _VtkMessages() as msg:
        try:
            data = pv.read(str(path))
        except Exception as e:  # pyvista refuses the file outright
            return None, str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return data, msg.first()


def _triangles(data, path, fan=False):
    """(points (n, 3), triangles (m, 3)) of a pyvista dataset: every cell must be a triangle
    (VTK type 5), the first other cell is named; with ``fan`` polygons are fanned into
    triangles first (``PolyData.triangulate``) and lines / vertices are ignored."""
    import pyvista as pv  # (here: optional for the numerics)

    if fan and isinstance(data, pv.PolyData) and data.n_cells:
        data = data.triangulate()
    grid = data.cast_to_unstructured_grid() if not isinstance(data, pv.UnstructuredGrid) else data
    types = np.asarray(grid.celltypes)
    if fan:
        keep = types == 5
        if not np.all(keep) and np.any(keep):
            grid = grid.extract_cells(np.flatnonzero(keep))
            types = np.asarray(grid.celltypes)
    bad = np.flatnonzero(types != 5)
    if len(bad):
        i = int(bad[0])
        c = grid.GetCell(i)
        raise UserDataError(f"{path}: cell {i} is a {c.GetClassName()} (VTK type "
                            f"{c.GetCellType()}); only triangles (type 5) are accepted")
    P = np.asarray(grid.points, float)
    if P.ndim == 2 and P.shape[1] == 2:
        P = np.column_stack([P, np.zeros(len(P))])
    T = np.asarray(grid.cells, np.int64).reshape(-1, 4)[:, 1:]
    return P, T


def read_stl(path):
    """ASCII or binary STL → (points, triangles), through VTK's STL reader (pyvista.read),
    which merges coincident vertices."""
    path = Path(path)
    ascii_facets = _stl_count(path)
    data, err = _read_vtk_data(path)
    if data is None or data.n_cells == 0:
        head = path.read_bytes()[:4096].decode("ascii", errors="replace")
        if head.lstrip().lower().startswith("solid"):
            n_vert = sum(1 for ln in path.read_text(errors="replace").splitlines()
                         if ln.split()[:1] and ln.split()[0].lower() == "vertex")
            if n_vert % 3 or n_vert == 0:
                raise UserDataError(f"{path}: {n_vert} vertices is not a whole number of "
                                    "triangles (3 vertex lines per facet)")
        raise UserDataError(f"{path}: not an STL file VTK can read"
                            f"{' (' + err + ')' if err else ''}")
    if ascii_facets is not None and data.n_cells != ascii_facets:
        raise UserDataError(f"{path}: {ascii_facets} facets in the file, but {data.n_cells} "
                            "triangles could be read (a facet without its three vertex lines?)")
    return _triangles(data, path)


def _stl_count(path):
    """Check an STL file's size against what it says it holds: a binary STL (80-byte header,
    uint32 triangle count, 50 bytes per triangle) must be exactly 84 + 50 n bytes. Returns the
    number of ``facet`` lines of an ASCII STL (None for a binary one)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(4096)
    n = int.from_bytes(head[80:84], "little") if len(head) >= 84 else None
    if n is not None and size == 84 + 50 * n:
        return None  # a binary STL of the size its header gives
    text = head.lstrip().lower()
    if text.startswith(b"solid") and b"\0" not in head:
        lines = path.read_text(errors="replace").splitlines()
        return sum(1 for ln in lines if ln.split()[:1] and ln.split()[0].lower() == "facet")
    if n is None:
        raise UserDataError(f"{path}: not an STL file ({size} bytes, not ASCII 'solid ...', "
                            "and too short for a binary STL's 84-byte header)")
    whole = (size - 84) // 50
    raise UserDataError(f"{path}: a binary STL whose header gives {n} triangles "
                        f"({84 + 50 * n} bytes) but the file has {size} bytes "
                        f"({'data for ' + str(whole) + ' triangles' if size >= 84 else ''}"
                        f"{', ' if size >= 84 and (size - 84) % 50 else ''}"
                        f"{str((size - 84) % 50) + ' bytes left over' if size >= 84 and (size - 84) % 50 else ''}"
                        "): truncated or not an STL file")


def read_obj(path):
    """Wavefront OBJ → (points, triangles), through VTK's OBJ reader (pyvista.read); polygons
    are fanned into triangles, lines and points ignored. A face index past the vertex list is
    named in the file's own 1-based numbering."""
    path = Path(path)
    data, err = _read_vtk_data(path)
    if data is None or data.n_points == 0 or data.n_cells == 0:
        line = re.search(r"\bL\.?\s*(\d+)", err or "")
        if line:
            k = int(line.group(1))
            lines = path.read_text(errors="replace").splitlines()
            text = lines[k - 1].strip() if 0 < k <= len(lines) else ""
            raise UserDataError(f"{path}:{k}: cannot read {text!r}")
        raise UserDataError(f"{path}: no vertices ('v') or no faces ('f') found"
                            f"{' (' + err + ')' if err else ''}")
    from vtk.util.numpy_support import vtk_to_numpy  # (here: optional for the numerics)

    idx = vtk_to_numpy(data.GetPolys().GetConnectivityArray()).astype(np.int64)
    if len(idx) == 0:
        raise UserDataError(f"{path}: no faces ('f') found")
    if idx.min() < 0 or idx.max() >= data.n_points:
        raise UserDataError(f"{path}: a face refers to vertex "
                            f"{int(idx.max()) + 1 if idx.max() >= data.n_points else int(idx.min()) + 1}"
                            f" but there are {data.n_points} vertices")
    P, T = _triangles(data, path, fan=True)
    return _merge_exact(P, T)


def _merge_exact(P, T):
    """Points with identical coordinates made one (VTK's OBJ reader gives a vertex used with
    several texture coordinates once per use), in the order of first use."""
    _, first, inv = np.unique(P, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return P[first[order]], rank[inv.ravel()][T]


def read_msh(path):
    """gmsh .msh → (points, triangles) of its triangle elements (gmsh Python API, rank 0)."""
    meshing._gmsh_init()
    gmsh.option.setNumber("General.Terminal", 0)
    try:
        gmsh.open(str(path))
        tags, coords, _ = gmsh.model.mesh.getNodes()
        _, elem_nodes = gmsh.model.mesh.getElementsByType(2)
    except Exception as e:
        raise UserDataError(f"could not read {path}: {e}") from None
    finally:
        try:
            gmsh.model.remove()
        except Exception:
            pass
    if len(elem_nodes) == 0:
        raise UserDataError(f"{path}: no triangles (gmsh element type 2) in the file")
    P = np.asarray(coords, float).reshape(-1, 3)
    lookup = np.full(int(np.max(tags)) + 1, -1, dtype=np.int64)
    lookup[np.asarray(tags, np.int64)] = np.arange(len(tags))
    T = lookup[np.asarray(elem_nodes, np.int64).reshape(-1, 3)]
    used = np.unique(T)
    remap = np.full(len(P), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return P[used], remap[T]


def read_vtk(path):
    """VTK XML unstructured grid (.vtu) or polydata (.vtp) → (points, triangles), through
    pyvista.read. Every cell must be a triangle (VTK type 5); the first other cell is named."""
    path = Path(path)
    data, err = _read_vtk_data(path)
    if data is None or data.n_points == 0 or data.n_cells == 0:
        raise UserDataError(f"{path}: no points or no cells (not a VTK XML "
                            f"{'UnstructuredGrid' if path.suffix.lower() == '.vtu' else 'PolyData'} file?"
                            f"{' ' + err if err else ''})")
    return _triangles(data, path)


def read_surface(path):
    """(points, triangles) from a .stl, .obj, .msh, .vtu or .vtp file, checked
    (:func:`check_surface`)."""
    path = Path(path)
    if not path.exists():
        raise UserDataError(f"mesh file not found: {path}")
    ext = path.suffix.lower()
    readers = {".stl": read_stl, ".obj": read_obj, ".msh": read_msh, ".vtu": read_vtk,
               ".vtp": read_vtk}
    if ext not in readers:
        raise UserDataError(f"unsupported mesh format '{ext}' ({path}); supported: "
                            f"{', '.join(MESH_FORMATS)}")
    P, T = readers[ext](path)
    check_surface(P, T, str(path))
    return P, T


# ----------------------------------------------------------------------------- checks
def check_surface(P, T, what="mesh", rel_tol=1e-12) -> dict:
    """Refuse degenerate triangles, non-manifold edges and inconsistent orientation; return
    counts (triangles, vertices, boundary edges)."""
    P, T = np.asarray(P, float), np.asarray(T, np.int64)
    if P.ndim != 2 or P.shape[1] != 3 or T.ndim != 2 or T.shape[1] != 3 or len(T) == 0:
        raise UserDataError(f"{what}: need points (n, 3) and triangles (m, 3); got {P.shape}, "
                            f"{T.shape}")
    if T.min() < 0 or T.max() >= len(P):
        raise UserDataError(f"{what}: a triangle refers to vertex {int(T.max())} but there are "
                            f"{len(P)} vertices")
    used = np.unique(T)
    nonfinite = used[~np.all(np.isfinite(P[used]), axis=1)]
    if len(nonfinite):
        i = int(nonfinite[0])
        raise UserDataError(f"{what}: {len(nonfinite)} vertices with non-finite coordinates "
                            f"(NaN or infinity), first vertex {i} at {P[i].tolist()}")
    rep = T[:, 0] == T[:, 1]
    rep |= (T[:, 1] == T[:, 2]) | (T[:, 0] == T[:, 2])
    e1, e2 = P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    L2 = np.concatenate([np.sum(e1**2, 1), np.sum(e2**2, 1), np.sum((e2 - e1) ** 2, 1)])
    bad = rep | ~(area > rel_tol * max(float(L2.mean()), 1e-300))
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise UserDataError(f"{what}: {int(bad.sum())} degenerate triangles (zero area or a "
                            f"repeated vertex), first triangle {i} with vertices "
                            f"{T[i].tolist()}, area {area[i]:.3g}")
    directed = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    und = np.sort(directed, axis=1)
    key, inv, count = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    if np.any(count > 2):
        k = int(np.flatnonzero(count > 2)[0])
        tris = np.flatnonzero(inv == k) % len(T)
        raise UserDataError(f"{what}: {int((count > 2).sum())} non-manifold edges (in more than "
                            f"two triangles), first edge {key[k].tolist()} shared by triangles "
                            f"{sorted(tris.tolist())}")
    forward = directed[:, 0] < directed[:, 1]
    n_fwd = np.bincount(inv, weights=forward, minlength=len(key))
    interior = count == 2
    clash = interior & (n_fwd != 1)
    if np.any(clash):
        k = int(np.flatnonzero(clash)[0])
        tris = np.flatnonzero(inv == k) % len(T)
        raise UserDataError(f"{what}: inconsistent orientation: {int(clash.sum())} interior edges "
                            "are used twice in the same direction (each must be used once in "
                            f"each direction), first edge {key[k].tolist()} in triangles "
                            f"{sorted(tris.tolist())}; flip those triangles' vertex order")
    n_comp, label = _components(T, len(P))
    if n_comp > 1:
        sizes = np.bincount(label[T[:, 0]], minlength=n_comp)
        raise UserDataError(f"{what}: {n_comp} separate pieces (connected components of "
                            f"{', '.join(str(int(k)) for k in sorted(sizes, reverse=True)[:5])}"
                            f"{', ...' if n_comp > 5 else ''} triangles); a sheet must be one "
                            "piece: remove the others or give them as separate files")
    return {"n_triangles": len(T), "n_vertices": len(P), "n_boundary_edges": int((count == 1).sum())}


def _components(T, n_points):
    """(number of connected components, label per point) of the triangles ``T`` (points
    joined by an edge; points in no triangle are not counted)."""
    e = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_points, n_points))
    _, label = connected_components(g, directed=False)
    used = np.unique(T)
    return len(np.unique(label[used])), label


# ----------------------------------------------------------------------------- meshes
def mesh_from_arrays(P, T, comm=MPI.COMM_WORLD):
    """A distributed dolfinx triangle mesh (gdim = P.shape[1]) from points and triangles given
    on rank 0 (other ranks' arguments are ignored). ``mesh.topology.original_cell_index`` maps
    local cells to rows of T."""
    gdim = comm.bcast(np.asarray(P).shape[1] if comm.rank == 0 else None, root=0)
    if comm.rank == 0:
        x, cells = np.asarray(P, float), np.asarray(T, np.int64)
    else:
        x, cells = np.zeros((0, gdim)), np.zeros((0, 3), np.int64)
    return dolfinx.mesh.create_mesh(comm, cells, x, compat.coordinate_element("triangle", gdim))


def mesh_from_file(path, comm=MPI.COMM_WORLD):
    """A user's surface mesh (.stl, .obj, .msh, .vtu, .vtp) read and checked on rank 0 (the
    error is raised on every rank), distributed and quality-checked: (mesh, info) with info =
    {file, n_file_triangles, boundary_loops}. ``targets.from_file`` wraps it as a target,
    whose sheet (:func:`meshing.as_sheet`) has every exterior facet tagged 1."""
    data, err = None, None
    if comm.rank == 0:
        try:
            data = read_surface(path)
        except UserDataError as e:
            err = str(e)
    err = comm.bcast(err, root=0)
    if err:
        raise UserDataError(err)
    P, T = data if comm.rank == 0 else (None, None)
    mesh = mesh_from_arrays(P, T, comm)
    meshing.check_mesh(mesh)
    n = comm.bcast(len(T) if comm.rank == 0 else None, root=0)
    n_loops = tag_boundary(mesh)
    return mesh, {"file": str(path), "n_file_triangles": n, "boundary_loops": n_loops}


def tag_boundary(mesh) -> int:
    """The boundary of a user's mesh: its exterior facets, the ones tagged 1 when the mesh is
    taken as a sheet (:func:`meshing.as_sheet`, as meshing tags an outer boundary), so that
    it can be pinned; returns the number of boundary loops (connected components of the
    boundary edges, counted by global node number). Collective."""
    tdim = mesh.topology.dim
    facets = meshing.exterior_facet_tags(mesh).indices
    mesh.topology.create_connectivity(tdim - 1, 0)
    n_own = mesh.topology.index_map(tdim - 1).size_local
    f2v = mesh.topology.connectivity(tdim - 1, 0)
    v2n = compat.vertex_to_node(mesh)
    gid = np.asarray(mesh.geometry.input_global_indices, np.int64)
    E = np.array([gid[v2n[f2v.links(f)]] for f in facets[facets < n_own]],
                 dtype=np.int64).reshape(-1, 2)
    parts = mesh.comm.gather(E, root=0)
    n_loops = None
    if mesh.comm.rank == 0:
        E = np.vstack(parts)
        if len(E):
            ids, inv = np.unique(E, return_inverse=True)
            inv = inv.reshape(-1, 2)
            g = coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])),
                           shape=(len(ids), len(ids)))
            n_loops = int(connected_components(g, directed=False)[0])
        else:
            n_loops = 0
    return mesh.comm.bcast(n_loops, root=0)


def read_outline(path) -> np.ndarray:
    """A closed flat outline: the vertices (x, y) of a polygon, one per row (CSV with an
    optional header, or an (n, 2) .npy); at least 3 finite, distinct vertices."""
    a = _read_array(path, "outline")
    if a.ndim != 2 or a.shape[1] != 2 or len(a) < 3:
        raise UserDataError(f"outline file {path}: give ≥ 3 rows of x, y (the polygon's "
                            f"vertices); got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise UserDataError(f"outline file {path}: non-finite vertex")
    if np.allclose(a[0], a[-1]):
        a = a[:-1]  # a closed list repeats its first vertex
    return a


# ----------------------------------------------------------------------------- fields
def _load_table(path, what):
    a = _read_array(path, what)
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if a.ndim not in (1, 2) or (a.ndim == 2 and a.shape[1] != 3) or a.size == 0:
        raise UserDataError(f"{what} file {path}: need one value per cell (one column) or "
                            f"columns x, y, value; got an array of shape {a.shape}")
    return a


def _read_array(path, what):
    """A numeric array from a CSV (comma-separated, optional header line, # comments) or .npy."""
    path = Path(path)
    if not path.exists():
        raise UserDataError(f"{what} file not found: {path}")
    ext = path.suffix.lower()
    if ext not in FIELD_FORMATS:
        raise UserDataError(f"unsupported {what} file format '{ext}' ({path}); supported: "
                            f"{', '.join(FIELD_FORMATS)}")
    try:
        if ext == ".npy":
            a = np.load(path, allow_pickle=False)
        else:
            a = np.genfromtxt(path, delimiter=",", comments="#", names=None,
                              skip_header=_header_lines(path))
    except Exception as e:
        raise UserDataError(f"could not read {what} file {path}: {e}") from None
    return np.asarray(a, float)


def _header_lines(path) -> int:
    with open(path) as f:
        first = f.readline()
    try:
        [float(v) for v in first.replace(",", " ").split()]
        return 0
    except ValueError:
        return 1


def load_cell_values(path, what, n_cells=None, positive=False) -> np.ndarray:
    """Per-cell values from a one-column CSV or a 1D .npy (length ``n_cells`` if given)."""
    a = _load_table(path, what)
    if a.ndim != 1:
        raise UserDataError(f"{what} file {path}: expected one value per cell (one column); got "
                            "columns x, y, value (use it as a sampled field instead)")
    _check_values(a, path, what, positive)
    if n_cells is not None and a.size != n_cells:
        raise UserDataError(f"{what} file {path} has {a.size} values; the mesh has {n_cells} "
                            "cells (one value per cell, in the mesh file's triangle order)")
    return a


def _check_values(v, path, what, positive):
    bad = ~np.isfinite(v)
    if np.any(bad):
        raise UserDataError(f"{what} file {path}: {int(bad.sum())} non-finite values, first at "
                            f"row {int(np.flatnonzero(bad)[0])}")
    if positive and np.any(v <= 0):
        i = int(np.flatnonzero(v <= 0)[0])
        raise UserDataError(f"{what} file {path}: λ must be > 0; got {v[i]:g} at row {i} "
                            f"({int((v <= 0).sum())} rows ≤ 0)")


def load_point_field(path, what, positive=False):
    """A sampled field (x, y, value) → a callable f(xy (n, 2)) → values: linear interpolation
    on the samples' Delaunay triangulation, nearest sample outside it. NaN rows are dropped."""
    a = _load_table(path, what)
    if a.ndim != 2:
        raise UserDataError(f"{what} file {path}: expected columns x, y, value; got one column "
                            "(a per-cell field: use it with a mesh-file target)")
    a = a[np.isfinite(a[:, 2])]
    if len(a) < 3:
        raise UserDataError(f"{what} file {path}: fewer than 3 finite samples")
    _check_values(a[:, :2].ravel(), path, f"{what} (x, y)", False)
    _check_values(a[:, 2], path, what, positive)
    lin = LinearNDInterpolator(a[:, :2], a[:, 2])
    near = NearestNDInterpolator(a[:, :2], a[:, 2])

    def f(xy):
        xy = np.asarray(xy, float)
        v = lin(xy)
        m = ~np.isfinite(v)
        if np.any(m):
            v[m] = near(xy[m])
        return v

    return f


# ----------------------------------------------------------------------------- sampling
def locate(triangles, points, k=16):
    """Index of the triangle (n, 3, 2) containing each point (m, 2), or −1: nearest centroids
    (cKDTree) tested by barycentric coordinates (edges count as inside)."""
    tri = np.asarray(triangles, float)
    pts = np.asarray(points, float)
    out = np.full(len(pts), -1, dtype=np.int64)
    if len(tri) == 0 or len(pts) == 0:
        return out
    cent = tri.mean(axis=1)
    reach = float(np.max(np.linalg.norm(tri - cent[:, None], axis=2)))
    tree = cKDTree(cent)
    todo = np.arange(len(pts))
    for kk in (min(k, len(tri)), min(8 * k, len(tri))):
        if len(todo) == 0:
            break
        d, idx = tree.query(pts[todo], k=kk)
        idx = idx.reshape(len(todo), -1)
        d = d.reshape(len(todo), -1)
        found = np.full(len(todo), -1, dtype=np.int64)
        for j in range(idx.shape[1]):
            cand = idx[:, j]
            T = tri[cand]
            v0, v1, v2 = T[:, 0], T[:, 1], T[:, 2]
            det = (v1[:, 0] - v0[:, 0]) * (v2[:, 1] - v0[:, 1]) - \
                (v2[:, 0] - v0[:, 0]) * (v1[:, 1] - v0[:, 1])
            p = pts[todo] - v0
            b1 = (p[:, 0] * (v2[:, 1] - v0[:, 1]) - p[:, 1] * (v2[:, 0] - v0[:, 0])) / det
            b2 = ((v1[:, 0] - v0[:, 0]) * p[:, 1] - (v1[:, 1] - v0[:, 1]) * p[:, 0]) / det
            eps = -1e-12
            inside = (b1 >= eps) & (b2 >= eps) & (1 - b1 - b2 >= eps) & (found < 0)
            found[inside] = cand[inside]
        out[todo] = found
        # points farther than any triangle's reach from the nearest centroid are outside
        todo = todo[(found < 0) & (d[:, 0] <= reach)]
    return out


def sample_grid(triangles, values, n=200, bbox=None):
    """λ on a regular grid over the flat triangles: (xs (nx,), ys (ny,), V (ny, nx)) with NaN
    outside the sheet; ``n`` points along the longer side of the bounding box."""
    tri = np.asarray(triangles, float)
    lo, hi = (tri.reshape(-1, 2).min(0), tri.reshape(-1, 2).max(0)) if bbox is None else bbox
    size = float(max(hi - lo))
    step = size / max(n - 1, 1)
    nx = int(round((hi[0] - lo[0]) / step)) + 1
    ny = int(round((hi[1] - lo[1]) / step)) + 1
    xs, ys = lo[0] + step * np.arange(nx), lo[1] + step * np.arange(ny)
    X, Y = np.meshgrid(xs, ys)
    idx = locate(tri, np.column_stack([X.ravel(), Y.ravel()]))
    V = np.where(idx >= 0, np.asarray(values, float)[np.maximum(idx, 0)], np.nan)
    return xs, ys, V.reshape(ny, nx)
