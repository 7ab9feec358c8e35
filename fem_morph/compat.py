"""Every dolfinx-version-dependent detail in one place (the project targets dolfinx 0.5.2).

A later Debian brings a later dolfinx; the shims for it belong here, not scattered.
"""
from __future__ import annotations

import logging

import dolfinx
import dolfinx.fem.petsc  # noqa: F401  (explicit submodule import needed on 0.5.2)
import numpy as np
from dolfinx.io import gmshio  # noqa: F401  (explicit import on 0.5.2)

DOLFINX_VERSION = tuple(int(p) for p in dolfinx.__version__.split(".")[:2])

# Importing dolfinx sets the root logger to INFO on 0.5.2; set it back.
logging.getLogger().setLevel(logging.WARNING)


class _CompilerChatter(logging.Filter):
    """Drop the INFO lines setuptools logs to the root logger while cffi compiles JIT code
    (setuptools resets the root level to INFO each time, so a level alone does not hold)."""

    def filter(self, record):
        return record.levelno >= logging.WARNING or not any(
            k in record.pathname for k in ("distutils", "setuptools"))


logging.getLogger().addFilter(_CompilerChatter())

# JIT options: forms are compiled once per problem (cached on disk by ffcx/cffi).
JIT_OPTIONS = {"cffi_extra_compile_args": ["-O2"], "cffi_libraries": ["m"]}


def form(expr, **kwargs):
    """dolfinx.fem.form with the project's JIT options (and the compiler's INFO chatter off)."""
    # setuptools (which cffi calls to compile) sets the root logger to INFO while it runs, so
    # the handlers, not just the logger, are held at WARNING for the duration
    root = logging.getLogger()
    level, handlers = root.level, [(h, h.level) for h in root.handlers]
    root.setLevel(logging.WARNING)
    for h, _ in handlers:
        h.setLevel(max(h.level, logging.WARNING))
    try:
        return dolfinx.fem.form(expr, jit_params=JIT_OPTIONS, **kwargs)
    finally:
        root.setLevel(max(level, logging.WARNING))
        for h, lv in handlers:
            h.setLevel(lv)


def function_space(mesh, family: str, degree: int, dim: int | None = None):
    """Scalar (dim None) or vector Lagrange/DG space on ``mesh``."""
    if dim is None:
        return dolfinx.fem.FunctionSpace(mesh, (family, degree))
    return dolfinx.fem.VectorFunctionSpace(mesh, (family, degree), dim=dim)


def element(family: str, cell, degree: int, dim: int | None = None):
    """A UFL finite element: scalar (dim None) or vector of ``dim`` components."""
    import ufl

    if dim is None:
        return ufl.FiniteElement(family, cell, degree)
    return ufl.VectorElement(family, cell, degree, dim=dim)


def mixed_space(mesh, elements):
    """The function space of the mixed element of ``elements`` (see :func:`element`)."""
    import ufl

    return dolfinx.fem.FunctionSpace(mesh, ufl.MixedElement(list(elements)))


def coordinate_element(cell_name: str, gdim: int):
    """The P1 coordinate element (a ufl.Mesh) of straight ``cell_name`` cells in ``gdim``."""
    import ufl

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
    import numpy as np

    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim, 0)
    c2v = mesh.topology.connectivity(tdim, 0).array.reshape(-1, 3)
    geom = cell_geometry_nodes(mesh)
    n_vert = mesh.topology.index_map(0).size_local + mesh.topology.index_map(0).num_ghosts
    out = np.full(n_vert, -1, dtype=np.int64)
    out[c2v.ravel()] = geom.ravel()
    return out
