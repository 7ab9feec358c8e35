"""Tests of fem_morph.analysis: fits and distances on exact surfaces (rigidly moved), Gauss
curvature by angle deficit on a mapped mesh. Exact data, so tolerances are round-off/
discretisation bounds stated per test. < 15 s."""
import math

import numpy as np
import pytest
from mpi4py import MPI
from scipy.spatial.transform import Rotation

from fem_morph import analysis, directors, meshing, shell

LAM, NU = 0.85, 0.5


def _disk_points(n=3000, seed=1):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 2))
    return X[np.hypot(*X.T) < 1]


def _move(P, seed=3):
    R = Rotation.random(random_state=seed).as_matrix()
    return P @ R.T + np.array([0.3, -1.0, 2.0])


def _cone(X, lam=LAM, nu=NU):
    s = lam ** (1 + nu)
    r, th = np.hypot(*X.T), np.arctan2(X[:, 1], X[:, 0])
    L = lam ** (-nu) * r  # slant distance from the apex
    return np.column_stack([L * s * np.cos(th), L * s * np.sin(th), L * math.sqrt(1 - s * s)])


def test_cone_angle_of_an_exact_cone():
    # COMM_SELF: the points are the same on every rank (not a partition)
    P = _move(_cone(_disk_points()))
    beta = analysis.cone_angle(P, comm=MPI.COMM_SELF)
    # exact data: least squares (lm, xtol 1e-14) recovers β to round-off
    assert abs(beta - math.asin(LAM ** 1.5)) < 1e-9


def test_paraboloid_fit_recovers_a_and_focal_length():
    X = _disk_points()
    P = _move(np.column_stack([X, 0.7 * (X**2).sum(1) / 2]))
    f = analysis.paraboloid_fit(P, comm=MPI.COMM_SELF)
    assert abs(f.params["a"] - 0.7) < 1e-7
    assert abs(f.params["focal_length"] - 1 / 1.4) < 1e-6
    assert f.rms < 1e-8


def test_paraboloid_fit_is_worse_for_a_cone():
    # the tip test of Fig 4b relies on this: a cone is not a paraboloid
    X = _disk_points()
    f = analysis.paraboloid_fit(_move(_cone(X)), comm=MPI.COMM_SELF)
    assert f.rms > 1e-2


def test_sphere_fit_and_distance_to_sphere():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(2000, 3))
    P /= np.linalg.norm(P, axis=1)[:, None]
    P = 2.0 * P[P[:, 2] > 0.3] + np.array([1.0, 2.0, 3.0])
    f = analysis.sphere_fit(P, comm=MPI.COMM_SELF)
    assert abs(f.params["radius"] - 2.0) < 1e-10 and f.rms < 1e-10
    c = f.params["center"]
    d = analysis.distance_to_surface(P, lambda x: np.linalg.norm(x - c, axis=1) - 2.0,
                                     comm=MPI.COMM_SELF)
    assert d["max"] < 1e-10


def test_kabsch_distance_removes_rigid_motion_and_mirror():
    X = _disk_points(500)
    Q = _cone(X)
    P = _move(Q * np.array([1, 1, -1]))  # mirror image, rigidly moved
    d = analysis.distance(P, Q, comm=MPI.COMM_SELF, allow_reflection=True)
    assert d["max"] < 1e-12
    d_no = analysis.distance(P, Q, comm=MPI.COMM_SELF, allow_reflection=False)
    assert d_no["rms"] > 1e-2


@pytest.mark.mpi
def test_gauss_curvature_by_angle_deficit_on_a_sphere_cap():
    # a flat mesh mapped onto the unit sphere (inverse stereographic projection): K = 1 at
    # interior nodes. The angle-deficit estimate is O(h²) accurate on smooth meshes; at
    # h ≈ 0.07 the mean is within 2 % and (irregular gmsh meshes) single nodes within 25 %.
    mesh = meshing.disk(0.8, n_triangles=1200)
    sh = shell.Shell(mesh, 0.01)

    def stereo(xy):
        r2 = (xy**2).sum(1)
        return np.column_stack([2 * xy, 1 - r2]) / (1 + r2)[:, None]

    sh.set_positions(stereo)
    K, deficit, area = analysis.gauss_curvature(sh)
    Ki = K[np.isfinite(K)]
    comm = mesh.comm
    n = comm.allreduce(Ki.size, op=MPI.SUM)
    mean = comm.allreduce(float(Ki.sum()), op=MPI.SUM) / n
    worst = comm.allreduce(float(np.abs(Ki - 1).max(initial=0)), op=MPI.MAX)
    assert abs(mean - 1) < 0.02
    assert worst < 0.25
    # Gauss–Bonnet: the total deficit over interior nodes ≈ the cap's interior K area
    tot = comm.allreduce(float(np.nansum(deficit)), op=MPI.SUM)
    tot_area = comm.allreduce(float(area[np.isfinite(K)].sum()), op=MPI.SUM)
    assert abs(tot - tot_area) < 0.02 * tot_area


@pytest.mark.mpi
def test_fits_give_the_same_answer_on_a_partition():
    # each rank owns a slice of the points: the collective fit equals the serial one
    comm = MPI.COMM_WORLD
    P = _move(_cone(_disk_points()))
    mine = np.array_split(P, comm.size)[comm.rank]
    assert abs(analysis.cone_angle(mine, comm) - analysis.cone_angle(P, MPI.COMM_SELF)) < 1e-12
    d = analysis.distance(mine, mine + 1.0, comm)
    assert d["max"] < 1e-12
