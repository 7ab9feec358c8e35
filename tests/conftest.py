"""Shared fixtures. Nothing here changes global state (no env, logger or option changes).

fem_morph is imported before anything imports dolfinx, as a user's script would: then VTK's
OpenGL library is loaded first and plotting renders in-process (~0.3 s a PNG) instead of in a
fresh subprocess (~3 s); test_io_plotting tests the subprocess path explicitly.
"""
from pathlib import Path

import pytest
from mpi4py import MPI

import fem_morph  # noqa: F401  (first: see above)


@pytest.fixture
def comm():
    return MPI.COMM_WORLD


@pytest.fixture
def out_dir(tmp_path):
    """A fresh output folder, the same path on every MPI rank (rank 0's tmp_path): collective
    writers (XDMF, rank-0 JSON/PNG) need one folder that all ranks agree on."""
    return Path(MPI.COMM_WORLD.bcast(str(tmp_path), root=0))


def cone_on_world_and_self(n_triangles, thickness, **kw):
    """The azimuthal LCE disk (Λ = 0.85, ν = ½) activated on the same gmsh mesh distributed on
    COMM_WORLD and on COMM_SELF: {"world" | "self": (energy, cone angle, result)}, each run
    asserted converged. The MPI tests compare the two."""
    from fem_morph import analysis, directors, meshing, shell

    out = {}
    for name, c in (("world", MPI.COMM_WORLD), ("self", MPI.COMM_SELF)):
        mesh = meshing.disk(1.0, n_triangles=n_triangles, comm=c)
        r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, thickness, **kw)
        assert r.converged, r.reason
        out[name] = (r.energy, analysis.cone_angle(r.positions, c), r)
    return out
