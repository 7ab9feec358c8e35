"""Shared fixtures. Nothing here changes global state (no env, logger or option changes).

fem_morph is imported before anything imports dolfinx, as a user's script would: then VTK's
OpenGL library is loaded first and plotting renders in-process (~0.3 s a PNG) instead of in a
fresh subprocess (~3 s); test_io_plotting tests the subprocess path explicitly.
"""
from pathlib import Path

import fem_morph  # noqa: F401  (first: see above)

import pytest
from mpi4py import MPI


@pytest.fixture
def comm():
    return MPI.COMM_WORLD


@pytest.fixture
def out_dir(tmp_path):
    """A fresh output folder, the same path on every MPI rank (rank 0's tmp_path): collective
    writers (XDMF, rank-0 JSON/PNG) need one folder that all ranks agree on."""
    return Path(MPI.COMM_WORLD.bcast(str(tmp_path), root=0))
