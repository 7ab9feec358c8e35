"""Every dolfinx-version-dependent detail in one place (the project targets dolfinx 0.5.2).

A later Debian brings a later dolfinx; the shims for it belong here, not scattered.
"""
from __future__ import annotations

import logging

import dolfinx
import dolfinx.fem.petsc  # noqa: F401  (explicit submodule import needed on 0.5.2)
import numpy as np
import ufl
from dolfinx import cpp as _cpp
from dolfinx.io import gmshio  # (explicit import on 0.5.2)
from dolfinx.mesh import create_mesh, meshtags_from_entities

# (major, minor) of the dolfinx in use: mesh_from_gmsh reads gmshio's internals on 0.5 only
DOLFINX_VERSION = tuple(int(p) for p in dolfinx.__version__.split(".")[:2])


class _CompilerChatter(logging.Filter):
    """Drop the INFO lines setuptools logs to the root logger while cffi compiles JIT code
    (setuptools resets the root level to INFO each time, so a level alone does not hold)."""

    def filter(self, record):
        return record.levelno >= logging.WARNING or not any(
            k in record.pathname for k in ("distutils", "setuptools"))


# JIT options: forms are compiled once per problem (cached on disk by ffcx/cffi).
JIT_OPTIONS = {"cffi_extra_compile_args": ["-O2"], "cffi_libraries": ["m"]}


def _quiet_jit(make):
    """make() with the compiler's INFO chatter off."""
    # setuptools (which cffi calls to compile) sets the root logger to INFO while it runs, so
    # the handlers, not just the logger, are held at WARNING and the chatter filtered for the
    # duration; the root logger is left as it was found
    root = logging.getLogger()
    level, handlers = root.level, [(h, h.level) for h in root.handlers]
    chatter = _CompilerChatter()
    root.setLevel(max(level, logging.WARNING))
    root.addFilter(chatter)
    for h, _ in handlers:
        h.setLevel(max(h.level, logging.WARNING))
    try:
        return make()
    finally:
        root.removeFilter(chatter)
        root.setLevel(level)
        for h, lv in handlers:
            h.setLevel(lv)


def form(expr, **kwargs):
    """dolfinx.fem.form with the project's JIT options (and the compiler's INFO chatter off)."""
    return _quiet_jit(lambda: dolfinx.fem.form(expr, jit_params=JIT_OPTIONS, **kwargs))


def expression(expr, points):
    """dolfinx.fem.Expression of the UFL ``expr`` at the reference ``points`` (k, tdim), with
    the project's JIT options; ``.eval(cells, values)`` gives (cells, k × value size)."""
    pts = np.asarray(points, float)
    return _quiet_jit(lambda: dolfinx.fem.Expression(expr, pts, jit_params=dict(JIT_OPTIONS)))


def function_space(mesh, family: str, degree: int, dim: int | None = None):
    """Scalar (dim None) or vector Lagrange/DG space on ``mesh``."""
    if dim is None:
        return dolfinx.fem.FunctionSpace(mesh, (family, degree))
    return dolfinx.fem.VectorFunctionSpace(mesh, (family, degree), dim=dim)


def element(family: str, cell, degree: int, dim: int | None = None):
    """A UFL finite element: scalar (dim None) or vector of ``dim`` components."""
    if dim is None:
        return ufl.FiniteElement(family, cell, degree)
    return ufl.VectorElement(family, cell, degree, dim=dim)


def mixed_space(mesh, elements):
    """The function space of the mixed element of ``elements`` (see :func:`element`)."""
    return dolfinx.fem.FunctionSpace(mesh, ufl.MixedElement(list(elements)))


def coordinate_element(cell_name: str, gdim: int):
    """The P1 coordinate element (a ufl.Mesh) of straight ``cell_name`` cells in ``gdim``."""
    cell = ufl.Cell(cell_name, geometric_dimension=gdim)
    return ufl.Mesh(ufl.VectorElement("Lagrange", cell, 1, dim=gdim))


def cell_dofs(V):
    """The dofs (block dofs for a blocked space) of every local cell, (n_cells, per cell)."""
    d = V.dofmap
    return d.list.array.reshape(len(d.list), -1)


def node_dofs(V) -> np.ndarray:
    """The dof of a P1 scalar (sub)space ``V`` at each local geometry node (-1 where none)."""
    mesh = V.mesh
    idx = np.full(mesh.geometry.x.shape[0], -1, dtype=np.int64)
    idx[cell_geometry_nodes(mesh).ravel()] = cell_dofs(V).ravel()
    return idx


def create_vtk_mesh(V_or_mesh):
    return dolfinx.plot.create_vtk_mesh(V_or_mesh)


def owned_cells(mesh) -> int:
    tdim = mesh.topology.dim
    return mesh.topology.index_map(tdim).size_local


def cell_geometry_nodes(mesh):
    """Geometry node indices (n_cells_local_incl_ghosts, 3) of P1 triangles."""
    return mesh.geometry.dofmap.array.reshape(-1, 3)


def vertex_to_node(mesh):
    """Geometry node index of every local vertex (P1 geometry: same local order per cell)."""
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim, 0)
    c2v = mesh.topology.connectivity(tdim, 0).array.reshape(-1, 3)
    geom = cell_geometry_nodes(mesh)
    n_vert = mesh.topology.index_map(0).size_local + mesh.topology.index_map(0).num_ghosts
    out = np.full(n_vert, -1, dtype=np.int64)
    out[c2v.ravel()] = geom.ravel()
    return out


def mesh_from_gmsh(model, comm, gdim: int):
    """The triangle mesh of rank 0's gmsh ``model`` (``gmsh.model``) as a dolfinx mesh on
    ``comm``, with its facet tags; the gmsh model is removed. What ``gmshio.model_to_mesh``
    does, less two costs that grow with the mesh: rank 0 drops the gmsh model once its nodes and
    triangles are read, before the distribution (not after it), and no cell tags are built (one
    physical surface: they would all be 1; at 288k triangles they took 4.5 s of the 12 s of the
    distribution)."""
    if DOLFINX_VERSION != (0, 5):  # another dolfinx: its own reader (gmshio's internals differ)
        mesh, _, facet_tags = gmshio.model_to_mesh(model, comm, 0, gdim=gdim)
        if comm.rank == 0:
            model.remove()
        return mesh, facet_tags
    extract_geometry = gmshio.extract_geometry
    extract_topology = gmshio.extract_topology_and_markers
    tri, line = 2, 1  # gmsh element types: 3-node triangle, 2-node line
    if comm.rank == 0:
        x = extract_geometry(model)
        topologies = extract_topology(model)
        model.remove()
        cells = np.asarray(topologies[tri]["topology"], np.int64)
        facets = np.asarray(topologies[line]["topology"], np.int64)
        facet_values = np.asarray(topologies[line]["cell_data"], np.int32)
        del topologies
    else:
        cells, x = np.empty((0, 3), np.int64), np.empty((0, 3))
        facets, facet_values = np.empty((0, 2), np.int64), np.empty((0,), np.int32)
    return mesh_from_gmsh_arrays(comm, cells, x, gdim, facets, facet_values)


def mesh_from_gmsh_arrays(comm, cells, x, gdim: int, facets, facet_values):
    """The triangle mesh of the nodes ``x`` (n, ≥ gdim) and ``cells`` (m, 3, node indices in
    gmsh's order) given by the ranks of ``comm`` (rank 0 alone, as :func:`mesh_from_gmsh`
    gives them) as a dolfinx mesh, with the MeshTags of the boundary ``facets`` (k, 2, node
    indices) valued ``facet_values``. Collective."""
    cell_perm_array, ufl_mesh = gmshio.cell_perm_array, gmshio.ufl_mesh
    tri = 2  # gmsh element type: 3-node triangle
    domain = ufl_mesh(tri, gdim)
    cell_type = _cpp.mesh.to_type(str(domain.ufl_cell()))
    mesh = create_mesh(comm, np.asarray(cells, np.int64)[:, cell_perm_array(cell_type, 3)],
                       np.asarray(x, float)[:, :gdim], domain)
    tdim = mesh.topology.dim
    facet_type = _cpp.mesh.cell_entity_type(cell_type, tdim - 1, 0)
    entities, values = _cpp.io.distribute_entity_data(
        mesh._mesh, tdim - 1, np.asarray(facets, np.int64)[:, cell_perm_array(facet_type, 2)],
        np.asarray(facet_values, np.int32))
    mesh.topology.create_connectivity(tdim - 1, tdim)
    facet_tags = meshtags_from_entities(mesh, tdim - 1, _cpp.graph.AdjacencyList_int32(entities),
                                        values.astype(np.int32))
    facet_tags.name = "Facet tags"
    return mesh, facet_tags


def input_arrays(mesh, facet_tags, x=None) -> dict:
    """The arrays ``mesh`` was made from (:func:`mesh_from_gmsh_arrays`), gathered from its
    partition onto every rank, in their input order (rank 0's, before the distribution):
    ``cells`` (m, 3, input node indices), ``x`` (one row per input node: the rows ``x`` given
    per local geometry node, default the mesh's coordinates), ``facets`` (k, 2, input node
    indices, each sorted, rows sorted) with their ``facet_values`` from ``facet_tags``; and the
    input index of each local geometry node (``node_index``) and of each local cell, ghosts
    included (``cell_index``). Collective."""
    comm, tdim = mesh.comm, mesh.topology.dim
    x = mesh.geometry.x if x is None else np.asarray(x)
    node_index = np.asarray(mesh.geometry.input_global_indices, np.int64)
    n_own = owned_cells(mesh)
    cell_index = np.asarray(mesh.topology.original_cell_index, np.int64)
    mesh.topology.create_connectivity(tdim - 1, 0)
    f2v = mesh.topology.connectivity(tdim - 1, 0)
    v2n = vertex_to_node(mesh)
    fv = np.array([f2v.links(f) for f in facet_tags.indices], np.int64).reshape(-1, 2)
    parts = comm.allgather((node_index, x, cell_index[:n_own],
                            node_index[cell_geometry_nodes(mesh)[:n_own]],
                            np.sort(node_index[v2n[fv]], axis=1), facet_tags.values))
    n_nodes = 1 + max(int(p[0].max(initial=-1)) for p in parts)
    n_cells = 1 + max(int(p[2].max(initial=-1)) for p in parts)
    X = np.zeros((n_nodes, x.shape[1]), x.dtype)
    cells = np.zeros((n_cells, 3), np.int64)
    for nodes, xp, cidx, cnodes, _, _ in parts:
        X[nodes] = xp
        cells[cidx] = cnodes
    facets, first = np.unique(np.vstack([p[4] for p in parts]), axis=0, return_index=True)
    facet_values = np.concatenate([p[5] for p in parts])[first]
    return {"cells": cells, "x": X, "facets": facets, "facet_values": facet_values,
            "node_index": node_index, "cell_index": cell_index}
