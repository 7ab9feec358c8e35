"""Write the example user meshes of this folder from fem-morph's own analytic targets.

- ``cone.stl``: the cone an azimuthal LCE disk makes at Λ = 0.85, ν = ½ (targets.cone),
  about 300 triangles, binary STL (written by VTK through pyvista);
- ``cap.msh``: a spherical cap of radius 1 and arc radius 0.8 (targets.sphere_cap), about
  300 triangles, gmsh MSH 4.1 (written by gmsh).

    .venv/bin/python meshes/examples/make_examples.py
"""
from pathlib import Path

import numpy as np
from mpi4py import MPI

HERE = Path(__file__).resolve().parent


def surface(target):
    from fem_morph import compat

    return np.asarray(target.mesh.geometry.x, float), \
        np.asarray(compat.cell_geometry_nodes(target.mesh), np.int64)


def write_stl(path, P, T):
    import pyvista as pv

    pv.PolyData(P, np.column_stack([np.full(len(T), 3), T]).ravel()).save(str(path))


def write_msh(path, P, T):
    import gmsh

    from fem_morph import meshing

    meshing._gmsh_init()
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add("cap")
    s = gmsh.model.addDiscreteEntity(2)
    gmsh.model.mesh.addNodes(2, s, np.arange(1, len(P) + 1), P.ravel())
    gmsh.model.mesh.addElementsByType(s, 2, np.arange(1, len(T) + 1), (T + 1).ravel())
    gmsh.model.addPhysicalGroup(2, [s], 1)
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    gmsh.write(str(path))
    gmsh.model.remove()


def main():
    from fem_morph import targets

    comm = MPI.COMM_SELF
    write_stl(HERE / "cone.stl", *surface(targets.cone(0.85, 0.5, n_triangles=300, comm=comm)))
    write_msh(HERE / "cap.msh", *surface(targets.sphere_cap(1.0, 0.8, n_triangles=300,
                                                            comm=comm)))


if __name__ == "__main__":
    main()
