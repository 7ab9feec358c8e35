"""Shared fixtures. Nothing here changes global state (no env, logger or option changes).

fem_morph is imported before anything imports dolfinx, as a user's script would: then VTK's
OpenGL library is loaded first and plotting renders in-process (~0.3 s a PNG) instead of in a
fresh subprocess (~3 s); test_io_plotting tests the subprocess path explicitly.
"""
import sys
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


ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def fem_morph_cli(capfd, monkeypatch):
    """``fem-morph ARGV`` run in this process, ``fem_morph.cli.main(argv)``, as the tests' CLI
    subprocesses were: from the checkout's root (or ``cwd``), FEM_MORPH_STOP_AFTER empty (or
    ``env``'s values), stdout and stderr captured at file descriptors 1 and 2 (a C library's
    output too). Returns a ``subprocess.CompletedProcess`` (returncode, stdout, stderr); a
    command-line error's ``SystemExit`` is its status, as a process's would be. Saves a fresh
    Python's import of dolfinx per call (≈ 1.7 s); the tests of the process itself (entry
    point, exit status of the process, signals, mpirun) use real subprocesses. During the call
    a WARNING that reaches the root logger is printed on stderr, as Python's last-resort
    handler does in a fresh process (pytest's own handlers would swallow it); the root logger's
    filters (``cli.main`` adds one) and the environment are restored after each call."""
    import logging
    import subprocess

    from fem_morph import cli

    root = logging.getLogger()

    def call(argv, cwd=ROOT, env=None):
        argv = [str(a) for a in argv]
        filters = list(root.filters)
        capfd.readouterr()
        last_resort = logging.StreamHandler(sys.stderr)
        last_resort.setLevel(logging.WARNING)
        root.addHandler(last_resort)
        with monkeypatch.context() as m:
            m.chdir(cwd)
            for k, v in dict({"FEM_MORPH_STOP_AFTER": ""}, **(env or {})).items():
                m.setenv(k, v)
            try:
                status = cli.main(argv)
            except SystemExit as e:  # argparse: --help, --version, a command-line error
                status = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            finally:
                root.removeHandler(last_resort)
                root.filters[:] = filters
                sys.stdout.flush()
                sys.stderr.flush()
        out, err = capfd.readouterr()
        return subprocess.CompletedProcess(["fem-morph"] + argv, status, out, err)

    return call


@pytest.fixture
def cg_steps(monkeypatch):
    """A counter of the Newton steps solved by CG on an earlier factorisation
    (``minimise.newton._pcg`` calls that converged): ``cg_steps["n"]``, reset by the test at
    will."""
    from fem_morph.minimise import newton

    pcg, used = newton._pcg, {"n": 0}

    def count(*a, **k):
        ok, its = pcg(*a, **k)
        used["n"] += bool(ok)
        return ok, its
    monkeypatch.setattr(newton, "_pcg", count)
    return used
