"""The speed-against-error benchmark's measuring helpers: the reference shape evaluated at
other flat points (exact for a linear map, inside and outside the reference polygon), the node
distance after alignment (zero for a rigid motion and a reflection of the same shape, the
displacement for a shifted one), GNU time's CPU record, and MorphoShell's point read from a
run's files (written here in MorphoShell's layout from the 2 948-triangle fixture)."""
import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
spec = importlib.util.spec_from_file_location("bench_speed_error",
                                              ROOT / "benchmarks" / "bench_speed_error.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def disk_mesh(n_rings):
    """A flat disk mesh of radius 1: a centre node and rings of 6k nodes, triangulated."""
    import matplotlib.tri as mtri
    pts = [(0.0, 0.0)]
    for k in range(1, n_rings + 1):
        r = k / n_rings
        th = np.linspace(0, 2 * math.pi, 6 * k, endpoint=False) + 0.1 * k
        pts += list(zip(r * np.cos(th), r * np.sin(th)))
    X = np.array(pts)
    return X, mtri.Triangulation(X[:, 0], X[:, 1]).triangles


def linear_map(xy):
    A = np.array([[1.0, 0.3], [-0.2, 0.9], [0.5, 0.7]])
    return xy @ A.T + np.array([0.1, -0.4, 2.0])


def test_a_linear_map_is_evaluated_exactly_inside_and_outside():
    X, tri = disk_mesh(6)
    ref = (X, linear_map(X), tri)
    rng = np.random.default_rng(1)
    r, th = np.sqrt(rng.random(200)) * 0.95, rng.random(200) * 2 * math.pi
    xy = np.column_stack([r * np.cos(th), r * np.sin(th)])
    # points on the unit circle between the polygon's vertices lie outside it (sagitta up to
    # 1 − cos(π/36) ≈ 4e-3): taken by the linear extension of the nearest triangle
    th2 = np.linspace(0, 2 * math.pi, 50, endpoint=False) + 0.013
    rim = np.column_stack([np.cos(th2), np.sin(th2)])
    for q in (xy, rim):
        assert np.abs(bench.evaluate_shape(ref, q) - linear_map(q)).max() < 1e-12


def test_a_p1_map_is_interpolated_not_taken_at_the_nearest_node():
    X, tri = disk_mesh(4)
    P = np.column_stack([X, X[:, 0] ** 2])       # z = x², P1-interpolated on the mesh
    A, B, C = X[tri[0]]
    mid = ((A + B) / 2)[None]                     # an edge midpoint: the mean of two nodes
    z = bench.evaluate_shape((X, P, tri), mid)[0, 2]
    assert z == pytest.approx((A[0] ** 2 + B[0] ** 2) / 2, abs=1e-14)


def test_distance_is_zero_for_a_rigid_motion_or_reflection_and_the_shift_otherwise():
    X, tri = disk_mesh(5)
    P = np.column_stack([X, 0.3 * np.hypot(X[:, 0], X[:, 1])])   # a cone
    ref = (X, P, tri)
    th = 0.4
    R = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0],
                  [0, 0, 1]])
    moved = P @ R.T + np.array([1.0, 2.0, 3.0])
    assert bench.shape_distance(ref, X, moved)["rms"] < 1e-12
    mirrored = P * np.array([1, 1, -1])                           # the cone pointing down
    assert bench.shape_distance(ref, X, mirrored)["rms"] < 1e-12
    bumped = P.copy()
    bumped[0, 2] += 0.05            # one node of N moved by 0.05 along z: rms ≤ 0.05/sqrt(N)
    d = bench.shape_distance(ref, X, bumped)
    assert 0 < d["rms"] <= 0.05 / math.sqrt(len(X)) + 1e-12 and d["max"] > 0.03


GNU_TIME = """Command terminated by signal 15
\tCommand being timed: "morphoshell.exe settings.txt input.vtk"
\tUser time (seconds): 523.65
\tSystem time (seconds): 1.76
\tPercent of CPU this job got: 52%
\tElapsed (wall clock) time (h:mm:ss or m:ss): 1:16:38.67
"""


def test_gnu_time(tmp_path):
    (tmp_path / "time_v.txt").write_text(GNU_TIME)
    cpu, wall = bench.gnu_time(tmp_path / "time_v.txt")
    assert cpu == pytest.approx(525.41, abs=1e-12)
    assert wall == pytest.approx(3600 + 16 * 60 + 38.67, abs=1e-9)
    (tmp_path / "bad.txt").write_text("User time 3\n")
    with pytest.raises(ValueError, match="GNU time"):
        bench.gnu_time(tmp_path / "bad.txt")


def test_morphoshell_point_is_read_from_its_run(tmp_path):
    import test_morphoshell as tm
    D = tm.DATA
    d = tmp_path / "case"
    (d / "output_using_settings.txt").mkdir(parents=True)
    tm.write_input(d / "input.vtk", D["points"], D["triangles"], D["abar"],
                   float(D["t_morphoshell"]))
    tm.write_output(d / "output_using_settings.txt" / "stepcount_2_output.vtk",
                    D["points"] @ np.eye(2, 3), D["triangles"], 0.5, 2)
    tm.write_output(d / "output_using_settings.txt" / "stepcount_638378_output.vtk",
                    D["positions"], D["triangles"], 1.0, 638378)
    (d / "time_v.txt").write_text(GNU_TIME)
    log = d / "output_using_settings.txt" / "log.txt"
    log.write_text("Reached dial_factor = 1.00000000e+00, now waiting for equilibrium.\n")
    with pytest.raises(ValueError, match="no equilibrium"):      # still waiting: refused
        bench.run_morphoshell(d, MPI.COMM_SELF)
    log.write_text(log.read_text() + "Equilibrium reached. Writing VTK output at 23/12/26 "
                   "14:31, stepcount = 638378, simulation time = 1.9e+03, dial_factor = 1\n")
    row, (X, P) = bench.run_morphoshell(d, MPI.COMM_SELF)
    assert row["n_cells"] == len(D["triangles"]) and row["iterations"] == 638378
    assert row["cpu_s"] == pytest.approx(525.41, abs=1e-12)
    assert np.array_equal(P, D["positions"]) and np.array_equal(X, D["points"])
    # the fixture's equilibrium: 51.5975° (tests/test_morphoshell.py), exact 51.5970°
    assert abs(row["beta_deg"] - 51.5975) < 5e-4
    (d / "output_using_settings.txt" / "stepcount_638378_output.vtk").unlink()
    with pytest.raises(ValueError, match="dial factor 0.5, step 2"):
        bench.run_morphoshell(d, MPI.COMM_SELF)
