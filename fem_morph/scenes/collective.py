"""Errors that end every MPI rank: whether the other ranks reached the same point (a
non-blocking barrier waited for a bounded time), and the end of a rank that failed alone.

A run's input, meshing and output steps raise their errors on every rank at once (rank 0
reads, meshes and writes; its error is broadcast). An error raised on some ranks only (inside
a solver, a rank-local write) would leave the others waiting in their next collective call:
the failing rank waits :data:`AGREE_TIMEOUT` seconds for the others in :func:`all_arrive`,
and if they do not come, says why on stderr and ends the job (``MPI_Abort`` with the exit
status: ``mpirun`` returns it)."""
from __future__ import annotations

import os
import sys
import time

AGREE_TIMEOUT = 10.0   # s: how long a failing rank waits for the others
SUCCESS_TIMEOUT = 60.0  # s: how long a finished rank waits for the others at the end


def _timeout(default):
    try:
        return float(os.environ.get("FEM_MORPH_AGREE_TIMEOUT", default))
    except ValueError:
        return default


_CHANNELS = {}


def channel(comm):
    """A duplicate of ``comm`` for the agreement only (collective on its first call for a
    communicator: call it where every rank is): its barrier cannot match a solver's own
    non-blocking collectives (dolfinx builds its graphs with MPI_Ibarrier)."""
    if comm.size == 1:
        return comm
    key = comm.py2f()
    if key not in _CHANNELS:
        _CHANNELS[key] = comm.Dup()
    return _CHANNELS[key]


def all_arrive(comm, timeout=None) -> bool:
    """Whether every rank of ``comm`` reaches this call within ``timeout`` seconds (a
    non-blocking barrier; True at once on one rank). A rank that returns False must not
    enter another collective call: the others are held elsewhere."""
    if comm.size == 1:
        return True
    timeout = _timeout(AGREE_TIMEOUT) if timeout is None else timeout
    req = channel(comm).Ibarrier()
    t0 = time.monotonic()
    while not req.Test():
        if time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.005)
    return True


def agree_status(comm, status: int, message: str | None) -> tuple:
    """(status, message) of the whole job once every rank arrived: the first failing rank's
    (in rank order), or (0, None)."""
    if comm.size == 1:
        return status, message
    for s, m in channel(comm).allgather((status, message)):
        if s:
            return s, m
    return 0, None


def end_alone(comm, status: int, message: str):
    """End the job from a rank whose error the others did not reach: one line on stderr,
    then ``MPI_Abort(status)`` (``mpirun`` kills every rank and exits with ``status``)."""
    print(f"fem-morph: error: {message} (rank {comm.rank} of {comm.size}; the other ranks did "
          "not reach this error and were ended)", file=sys.stderr, flush=True)
    comm.Abort(status)
