"""Shared fixtures. Nothing here changes global state (no env, logger or option changes)."""
from pathlib import Path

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
