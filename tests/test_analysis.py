"""Tests of fem_morph.analysis: fits and distances on exact surfaces (rigidly moved), Gauss
curvature by angle deficit on a mapped mesh. Exact data, so tolerances are round-off/
discretisation bounds stated per test. < 15 s."""
import math

import numpy as np
import pytest
from mpi4py import MPI
from scipy.spatial.transform import Rotation

from fem_morph import analysis, meshing, shell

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


# ----------------------------------------------------------------------------- invariance
# Exact shapes, each fitted as sampled and after a shuffle of the nodes, a tilt and a
# translation, and a 1e-9 shift. On exact data the fits are zero-residual least-squares
# problems solved with analytic Jacobians, so they converge to round-off: the measured errors
# are 1e-13–1e-15; the tolerances below (1e-10 on angles in rad and on lengths relative to the
# shape's size) leave three orders of margin for the conditioning of the normal equations and
# are 10⁷ below the 0.4° (7e-3 rad) start artefact of the earlier fit.
TOL = 1e-10


def _variants(P, seed=0):
    """(name, points, rotation, translation, permutation) of one shape."""
    rng = np.random.default_rng(seed)
    n = len(P)
    R = Rotation.random(random_state=seed + 7).as_matrix()
    t = np.array([3.1, -7.4, 12.0])
    perm = rng.permutation(n)
    eye, zero, ident = np.eye(3), np.zeros(3), np.arange(n)
    return [("as sampled", P, eye, zero, ident),
            ("shuffled", P[perm], eye, zero, perm),
            ("reversed, shifted 1e-9", P[::-1] + 1e-9, eye, np.full(3, 1e-9), ident[::-1]),
            ("shuffled, tilted, moved", P[perm] @ R.T + t, R, t, perm)]


def _polar_disk(n_rings=24, n_theta=72, r_max=1.0, centre=True):
    """Rings of nodes r = r_max k/n_rings (k ≥ 1), rotated half a step every other ring, and
    (``centre``) one node at r = 0 exactly."""
    pts = [np.zeros((1, 2))] if centre else []
    for k in range(1, n_rings + 1):
        th = 2 * np.pi * (np.arange(n_theta) + 0.5 * (k % 2)) / n_theta
        pts.append(r_max * k / n_rings * np.column_stack([np.cos(th), np.sin(th)]))
    return np.vstack(pts)


def _exact_cone(beta, blunt=0.0, tip_offset=0.0):
    """Nodes on the cone of semi-angle β about +z with apex at the origin, slant length ≤ 1.
    ``blunt`` > 0: the nodes at slant length < blunt are on the spherical cap tangent to the
    cone there (a rounded tip, as a sheet of finite thickness has); ``tip_offset``: the shape
    translated so that the tip node (the apex, or the cap's pole) sits at (off, −off, off)."""
    X = _polar_disk()
    L, th = np.hypot(*X.T), np.arctan2(X[:, 1], X[:, 0])
    rho, z = L * math.sin(beta), L * math.cos(beta)
    if blunt > 0:
        Rb, zc = blunt * math.tan(beta), blunt / math.cos(beta)
        cap = L < blunt
        phi = L[cap] / blunt * (math.pi / 2 - beta)
        rho[cap], z[cap] = Rb * np.sin(phi), zc - Rb * np.cos(phi)
    P = np.column_stack([rho * np.cos(th), rho * np.sin(th), z])
    shift = P[0].copy()  # node 0 is the tip
    P -= shift
    P[0] = tip_offset * np.array([1.0, -1.0, 1.0])  # set, not added: P[0] + 1e-18 = P[0]
    return P, -shift  # points, exact apex


@pytest.mark.parametrize("beta_deg", [15.0, 30.0, math.degrees(math.asin(LAM ** 1.5)), 75.0])
@pytest.mark.parametrize("blunt", [0.0, 0.1])
def test_cone_fit_is_exact_and_invariant(beta_deg, blunt):
    # the tip node sits at ~1e-18 (as the pinned centre node of an activated sheet does); with
    # a rounded tip it is not the apex, and a fit started at that node must still move its apex
    beta = math.radians(beta_deg)
    P, apex = _exact_cone(beta, blunt=blunt, tip_offset=1e-18)
    betas = []
    for name, Q, R, t, _ in _variants(P):
        f = analysis.cone_fit(Q, comm=MPI.COMM_SELF)
        assert abs(f.params["beta"] - beta) < TOL, (name, math.degrees(f.params["beta"]))
        assert np.linalg.norm(f.params["apex"] - (R @ apex + t)) < TOL, name
        assert np.linalg.norm(f.params["axis"] - R[:, 2]) < TOL, name  # into the cone
        assert f.rms < TOL
        betas.append(f.params["beta"])
    assert np.ptp(betas) < 1e-12  # node order and rigid motions: the same fit to round-off


def test_cone_fit_with_the_apex_node_and_no_tip_exclusion():
    # exclude_tip = 0 keeps the apex node, where |v_⊥| is not differentiable
    beta = math.radians(40.0)
    P, apex = _exact_cone(beta)
    for name, Q, R, t, _ in _variants(P):
        f = analysis.cone_fit(Q, comm=MPI.COMM_SELF, exclude_tip=0.0)
        assert f.n_used == len(P)
        assert abs(f.params["beta"] - beta) < TOL, name
        assert np.linalg.norm(f.params["apex"] - (R @ apex + t)) < TOL, name


def test_cone_fit_on_a_partial_cone():
    # a 120° sector of slant lengths 0.4–1 (apex off the sheet, axis not a principal axis)
    beta = math.radians(35.0)
    X = _polar_disk()
    L, th = np.hypot(*X.T), np.arctan2(X[:, 1], X[:, 0])
    keep = (L > 0.4) & (np.abs(th) < np.pi / 3)
    L, th = L[keep], th[keep]
    P = np.column_stack([L * math.sin(beta) * np.cos(th), L * math.sin(beta) * np.sin(th),
                         L * math.cos(beta)])
    for name, Q, _R, t, _ in _variants(P):
        f = analysis.cone_fit(Q, comm=MPI.COMM_SELF, exclude_tip=0.0)
        assert abs(f.params["beta"] - beta) < TOL, (name, math.degrees(f.params["beta"]))
        assert np.linalg.norm(f.params["apex"] - t) < TOL, name


@pytest.mark.parametrize("radius", [0.5, 2.0, 30.0])
@pytest.mark.parametrize("cap_deg", [20.0, 60.0, 150.0])
def test_sphere_fit_on_caps_is_exact_and_invariant(radius, cap_deg):
    # a cap of polar angle ≤ cap_deg with a node at the pole; R = 30 with 20° is a shallow
    # cap (sagitta/width 0.09) where radius and centre are least well determined
    X = _polar_disk(r_max=math.radians(cap_deg))
    phi, th = np.hypot(*X.T), np.arctan2(X[:, 1], X[:, 0])
    centre = np.array([0.2, -0.1, 0.4])
    P = centre + radius * np.column_stack([np.sin(phi) * np.cos(th), np.sin(phi) * np.sin(th),
                                           np.cos(phi)])
    radii = []
    for name, Q, R, t, _ in _variants(P):
        f = analysis.sphere_fit(Q, comm=MPI.COMM_SELF)
        assert abs(f.params["radius"] / radius - 1) < TOL, (name, f.params["radius"])
        assert np.linalg.norm(f.params["center"] - (R @ centre + t)) < TOL * radius, name
        radii.append(f.params["radius"])
    assert np.ptp(radii) < 1e-12 * radius


def _exact_paraboloid(a, r_in=0.0, offset=(0.0, 0.0)):
    X = _polar_disk(centre=r_in == 0.0)
    X = X[np.hypot(*X.T) >= r_in] + np.asarray(offset)
    return np.column_stack([X, a * (X**2).sum(1) / 2])


@pytest.mark.parametrize("a", [0.3, 1.0, 4.0])
@pytest.mark.parametrize("patch", ["disk", "annulus", "off-centre"])
def test_paraboloid_fit_is_exact_and_invariant(a, patch):
    # disk: a node at the apex; annulus 0.5–1: no node near the apex; off-centre: the disk
    # moved by (0.6, 0.3), so the axis is not a principal axis of the points
    P = _exact_paraboloid(a, r_in=0.5 if patch == "annulus" else 0.0,
                          offset=(0.6, 0.3) if patch == "off-centre" else (0.0, 0.0))
    values = []
    for name, Q, R, t, _ in _variants(P):
        f = analysis.paraboloid_fit(Q, comm=MPI.COMM_SELF)
        assert abs(f.params["a"] / a - 1) < TOL, (name, f.params["a"])
        assert abs(f.params["focal_length"] * 2 * a - 1) < TOL, name
        assert np.linalg.norm(f.params["apex"] - t) < TOL, name
        assert np.linalg.norm(f.params["axis"] - R[:, 2]) < TOL, name  # to the concave side
        assert f.rms < TOL
        values.append(f.params["a"])
    assert np.ptp(values) < 1e-12 * a


@pytest.mark.parametrize("k", [2, 3, 5])
def test_rim_modes_of_an_exact_wave_are_invariant(k):
    # z = ε r^k cos(k θ + 0.3) on polar rings: the rim ring (r = 1) has height ε cos(kθ + 0.3),
    # so mode k has amplitude ε exactly (the mean over equispaced angles is exact for
    # trigonometric polynomials of degree < 72) and the others vanish
    eps = 0.05
    X = _polar_disk()
    r, th = np.hypot(*X.T), np.arctan2(X[:, 1], X[:, 0])
    P = np.column_stack([X, eps * r**k * np.cos(k * th + 0.3)])
    out = []
    for name, Q, _R, _t, perm in _variants(P):
        m = analysis.rim_modes(Q, X[perm], 1.0, comm=MPI.COMM_SELF, band=0.01)
        amp = np.array(m["mode_amplitudes"])
        assert abs(amp[k] - eps) < TOL, (name, amp[k])
        assert np.delete(amp, k).max() < TOL, name
        assert m["lobes"] == k and m["rim_sign_changes"] == 2 * k, name
        assert abs(m["rim_height_range"] - eps * np.ptp(np.cos(k * th[r > 0.99] + 0.3))) < TOL
        out.append(amp)
    assert np.ptp(out, axis=0).max() < 1e-12


def test_fits_on_a_tilted_cone_with_a_tip_node_at_the_origin():
    # the activated sheet's case: the rounded tip's node pinned at ~0, the cone's axis not a
    # coordinate axis; the fit must not stay at that node
    beta = math.radians(51.6)
    P, apex = _exact_cone(beta, blunt=0.1)
    R = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    P = P @ R.T
    apex = R @ apex - P[0]
    P -= P[0]
    P[0] = 1e-18
    f = analysis.cone_fit(P, comm=MPI.COMM_SELF)
    assert abs(f.params["beta"] - beta) < TOL, math.degrees(f.params["beta"])
    assert np.linalg.norm(f.params["apex"] - apex) < TOL


def test_fits_of_a_perturbed_shape_do_not_depend_on_order_or_motion():
    # a cone with a rounded tip and a smooth ripple of 1 % (not an exact cone, as an activated
    # sheet is not): the least-squares optimum is unique, so every variant must find the same
    # one. Agreement to 1e-9 (rad / relative): the solver stops at relative steps of 1e-15, and
    # the residual's round-off (1e-16 of the size) moves a non-zero-residual optimum by
    # ~1e-12; the start artefact of the earlier fit was 1e-2.
    beta = math.radians(51.6)
    P, _ = _exact_cone(beta, blunt=0.1, tip_offset=1e-18)
    th = np.arctan2(P[:, 1], P[:, 0])
    P = P + 0.01 * np.linalg.norm(P, axis=1)[:, None] * np.column_stack(
        [np.cos(3 * th), np.sin(2 * th), np.cos(5 * th)])
    fits = {name: (analysis.cone_fit(Q, comm=MPI.COMM_SELF), R, t)
            for name, Q, R, t, _ in _variants(P)}
    b = [f.params["beta"] for f, _, _ in fits.values()]
    assert np.ptp(b) < 1e-9, b
    assert abs(b[0] - beta) < math.radians(1.0)  # the ripple moves the fit, but not far
    f0 = fits["as sampled"][0]
    for name, (f, R, t) in fits.items():
        assert np.linalg.norm(f.params["apex"] - (R @ f0.params["apex"] + t)) < 1e-9, name
        assert f.n_used == f0.n_used, name
    # the paraboloid and sphere fits of the same points
    for fit, key in ((analysis.paraboloid_fit, "a"), (analysis.sphere_fit, "radius")):
        v = [fit(Q, comm=MPI.COMM_SELF).params[key] for _, Q, _, _, _ in _variants(P)]
        assert np.ptp(v) < 1e-9 * abs(v[0]), (key, v)


def test_design_checks_measure_the_prediction_and_warn_off_it():
    # exact surfaces moved rigidly: each check recovers its design to fit round-off (1e-9,
    # as the fits above); a design 10 % off its shape is warned of (SHAPE_TOL 5 %)
    X = _disk_points()
    cone = analysis.design_checks(_move(_cone(X)), X, "azimuthal", lam=LAM, nu=NU,
                                  comm=MPI.COMM_SELF)
    assert abs(cone["cone_angle_deg"] - cone["cone_angle_theory_deg"]) < 1e-7
    assert "warnings" not in cone
    off = analysis.design_checks(_move(_cone(X, lam=0.7)), X, "azimuthal", lam=LAM, nu=NU,
                                 comm=MPI.COMM_SELF)
    assert "semi-angle" in off["warnings"][0]
    th, s = np.arctan2(X[:, 1], X[:, 0]), 0.5 * np.hypot(*X.T)   # geodesic radius on R = 2
    sphere = np.column_stack([2 * np.sin(s / 2) * np.cos(th), 2 * np.sin(s / 2) * np.sin(th),
                              2 * (1 - np.cos(s / 2))])
    for R, warned in ((2.0, False), (2.2, True)):
        out = analysis.design_checks(_move(sphere), X, "sphere_smooth", design_params={"R": R},
                                     comm=MPI.COMM_SELF)
        assert abs(out["sphere_fit"]["radius"] - 2.0) < 1e-9
        assert ("warnings" in out) is warned
    para = np.column_stack([X, 0.4 * (X**2).sum(1)])
    out = analysis.design_checks(_move(para), X, "paraboloid", design_params={"a": 0.8},
                                 comm=MPI.COMM_SELF)
    assert abs(out["paraboloid_fit"]["relative_error"]) < 1e-9
    with pytest.raises(ValueError, match="no shape check"):
        analysis.design_checks(para, X, "saddle", comm=MPI.COMM_SELF)
