"""projector: λ rasterised as the projector sees it (orthographic, nearest surface, NaN off the
sheet), on plain arrays and on activation results."""
import math

import numpy as np
import pytest
from mpi4py import MPI

from fem_morph import projector as pj


def grid_square(m, jitter=0.0, seed=0):
    """The unit square [0, 1]² as 2 m² triangles at z = 0: (points (N, 3), triangles (M, 3)).
    Interior nodes moved by up to ``jitter`` cells (so that no pixel centre lies on an edge)."""
    xs = np.linspace(0.0, 1.0, m + 1)
    X, Y = np.meshgrid(xs, xs)
    P = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    if jitter:
        inner = (P[:, 0] > 0) & (P[:, 0] < 1) & (P[:, 1] > 0) & (P[:, 1] < 1)
        d = np.random.default_rng(seed).uniform(-jitter, jitter, (int(inner.sum()), 2)) / m
        P[inner, :2] += d
    T = []
    for i in range(m):
        for j in range(m):
            a, b, c, d = i * (m + 1) + j, i * (m + 1) + j + 1, (i + 1) * (m + 1) + j, \
                (i + 1) * (m + 1) + j + 1
            T += [[a, b, d], [a, d, c]]  # lower-right, upper-left of the cell (diagonal a–d)
    return P, np.array(T)


def centroid_x(P, T):
    return P[T].mean(axis=1)[:, 0]


# ----------------------------------------------------------------------------- conventions
def test_image_basis_is_right_handed_and_named_axes():
    for ax, (u, v) in {"z": ("x", "y"), "-z": ("x", "-y"), "x": ("y", "z"),
                       "y": ("x", "-z")}.items():
        B = pj.image_basis(ax)
        assert np.allclose(B[0], pj.axis_vector(u)) and np.allclose(B[1], pj.axis_vector(v)), ax
    for a in ("z", "-x", (1.0, 2.0, -0.5), [0.0, 0.0, -3.0]):
        B = pj.image_basis(a)
        assert np.allclose(B @ B.T, np.eye(3)) and np.allclose(np.cross(B[0], B[1]), B[2])
    assert np.allclose(pj.axis_vector([0, 0, -3.0]), [0, 0, -1])


# ----------------------------------------------------------------------------- (a) flat square
def test_flat_square_seen_along_z_is_the_per_cell_lambda_at_pixel_centres():
    """λ = centroid x per cell of a 10 × 10 grid, 40 × 40 pixels over [−¼, 1¼]²: every pixel
    centre in the square shows the λ of the cell that holds it, NaN outside. The centres are
    at −0.23125 + 0.0375 j, never on the square's sides or the grid lines x, y = k/10, but on
    the diagonals x − y = 0.3 k (j − i = 8k): there both triangles hold the centre, and the
    pixel may take either's λ. Those centres are compared with the set of the two values;
    all others must be exactly equal."""
    m, n = 10, 40
    P, T = grid_square(m)
    lam = centroid_x(P, T)
    E = (-0.25, 1.25, -0.25, 1.25)
    F, E_out = pj.rasterise(T, P, lam, n, "z", extent=E)
    assert F.shape == (1, n, n) and np.allclose(E_out, E)
    us, vs = pj.pixel_centres(E, n)
    U, V = np.meshgrid(us, vs)  # U[i, j] = u_j, V[i, j] = v_i
    inside = (U > 0) & (U < 1) & (V > 0) & (V < 1)
    assert np.all(np.isnan(F[0][~inside])) and np.all(np.isfinite(F[0][inside]))
    j, i = np.floor(U * m).astype(int), np.floor(V * m).astype(int)
    fx, fy = U * m - j, V * m - i
    lower = fx > fy  # the triangle (a, b, d) of the cell, else (a, d, c)
    jc, ic = np.clip(j, 0, m - 1), np.clip(i, 0, m - 1)
    cell = 2 * (ic * m + jc)
    expect = lam[np.where(lower, cell, cell + 1)]
    on_diag = np.abs(fx - fy) < 1e-9
    ok = inside & ~on_diag
    assert ok.sum() > 0.8 * inside.sum()
    np.testing.assert_array_equal(F[0][ok], expect[ok])
    d = inside & on_diag
    assert d.sum() > 0  # the reasoning above is exercised
    two = np.stack([lam[cell], lam[cell + 1]])
    assert np.all(np.any(F[0][d] == two[:, d], axis=0))
    # and λ = x up to a cell: the frame is the x-ramp, not a transposed or flipped one
    assert np.max(np.abs(F[0][inside] - U[inside])) < 1.0 / m


def test_default_extent_is_one_bounding_square_for_all_states():
    P, T = grid_square(4)
    Q = P * [2.0, 1.0, 1.0] + [1.0, 0.0, 0.0]
    F, E = pj.rasterise(T, [P, Q], 1.0, 20)
    side = 3.0 * (1 + pj.EXTENT_MARGIN)  # both states' (x, y) box: [0, 3] × [0, 1]
    assert np.allclose(E, [1.5 - side / 2, 1.5 + side / 2, 0.5 - side / 2, 0.5 + side / 2])
    assert np.isfinite(F[1]).sum() > 1.8 * np.isfinite(F[0]).sum()  # twice the footprint


# ----------------------------------------------------------------------------- (b) occlusion
def test_occlusion_nearer_sheet_wins_and_the_other_side_shows_the_other():
    """A = [0, 1]² at z = 0 (λ = 0.7), B = [0.5, 1.5] × [0, 1] at z = 0.2 (λ = 1.3). From +z
    the overlap shows B; from −z it shows A (and the image is (x, −y)); the order of the
    triangles does not matter."""
    PA, TA = grid_square(6, jitter=0.2, seed=1)
    PB, TB = grid_square(5, jitter=0.2, seed=2)
    PB = PB + [0.5, 0.0, 0.2]
    P = np.vstack([PA, PB])
    T = np.vstack([TA, TB + len(PA)])
    lam = np.r_[np.full(len(TA), 0.7), np.full(len(TB), 1.3)]
    n, E = 60, (-0.25, 1.75, -0.5, 1.5)
    us, vs = pj.pixel_centres(E, n)
    U, V = np.meshgrid(us, vs)
    in_y = (V > 0) & (V < 1)
    for order in (slice(None), slice(None, None, -1)):
        up, _ = pj.rasterise(T[order], P, lam[order], n, "z", extent=E)
        up = up[0]
        assert np.all(up[in_y & (U > 0.5) & (U < 1.5)] == 1.3)
        assert np.all(up[in_y & (U > 0) & (U < 0.5)] == 0.7)
        assert np.all(np.isnan(up[~in_y | (U < 0) | (U > 1.5)]))
    # from below: image (x, −y), so v = −y ∈ (−1, 0): shift the extent
    E2 = (E[0], E[1], -1.5, 0.5)
    us, vs = pj.pixel_centres(E2, n)
    U, V = np.meshgrid(us, vs)
    in_y = (V > -1) & (V < 0)
    down = pj.rasterise(T, P, lam, n, "-z", extent=E2)[0][0]
    assert np.all(down[in_y & (U > 0) & (U < 1)] == 0.7)
    assert np.all(down[in_y & (U > 1) & (U < 1.5)] == 1.3)


def test_depth_is_per_pixel_not_per_triangle():
    """Two single-quad sheets crossing on the line x = 0.5: z = 0 (λ = 1) and
    z = 0.5 (x − 0.5) (λ = 2). From +z, B for x > 0.5 and A for x < 0.5; from −z the reverse
    (a per-triangle depth would give one sheet everywhere)."""
    q = np.array([[0, 1, 2], [0, 2, 3]])
    A = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    B = A.copy()
    B[:, 2] = 0.5 * (B[:, 0] - 0.5)
    P, T = np.vstack([A, B]), np.vstack([q, q + 4])
    lam = np.array([1.0, 1.0, 2.0, 2.0])
    E, n = (0.0, 1.0, 0.0, 1.0), 20
    us, _ = pj.pixel_centres(E, n)
    up = pj.rasterise(T, P, lam, n, "z", extent=E)[0][0]
    assert np.all(up[:, us > 0.5] == 2.0) and np.all(up[:, us < 0.5] == 1.0)
    down = pj.rasterise(T, P, lam, n, "-z", extent=(0.0, 1.0, -1.0, 0.0))[0][0]
    assert np.all(down[:, us > 0.5] == 1.0) and np.all(down[:, us < 0.5] == 2.0)


# ----------------------------------------------------------------------------- (c) rigid motions
def _curved_sheet():
    P, T = grid_square(12, jitter=0.25, seed=3)
    P = P - [0.5, 0.5, 0.0]
    P[:, 2] = 0.3 * np.cos(math.pi * P[:, 0]) * np.cos(2 * P[:, 1])
    lam = 0.6 + 0.5 * P[T].mean(axis=1)[:, 0] ** 2 + 0.3 * P[T].mean(axis=1)[:, 1]
    return P, T, lam


def test_rotated_and_translated_sheet_gives_the_rotated_raster():
    """The sheet turned by 90° about z and moved by whole pixels: the frame (over the moved
    extent) is the first one turned by 90° (row 0 at v_min: F1[i, j] = F0[n − 1 − j, i],
    np.rot90(F0, −1)) — the pattern turns with the material."""
    P, T, lam = _curved_sheet()
    n, h = 48, 0.7
    E0 = np.array([-h, h, -h, h])
    F0 = pj.rasterise(T, P, lam, n, "z", extent=E0)[0][0]
    step = 2 * h / n
    c = np.array([7 * step, -3 * step, 0.4])
    Q = np.column_stack([-P[:, 1], P[:, 0], P[:, 2]]) + c
    F1 = pj.rasterise(T, Q, lam, n, "z", extent=E0 + [c[0], c[0], c[1], c[1]])[0][0]
    assert np.isfinite(F0).sum() > 0.3 * n * n
    np.testing.assert_array_equal(F1, np.rot90(F0, -1))
    assert not np.array_equal(F1, F0)


def test_tilted_sheet_seen_by_a_projector_moved_with_it_gives_the_same_raster():
    """A rotation R about the lab x axis by 37° and a translation c, with the axis turned to
    R e_z: the image basis is (e_x, R e_y) = R (e_x, e_y), so the frame over the extent moved
    by (c·û, c·v̂) is the same frame; seen along z instead it is not."""
    P, T, lam = _curved_sheet()
    n, h = 40, 0.9
    E0 = np.array([-h, h, -h, h])
    F0 = pj.rasterise(T, P, lam, n, "z", extent=E0)[0][0]
    a = math.radians(37.0)
    R = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    c = np.array([0.3, -1.2, 2.5])
    Q = P @ R.T + c
    axis = R @ [0.0, 0.0, 1.0]
    B = pj.image_basis(axis)
    assert np.allclose(B, R.T)  # rows R e_x, R e_y, R e_z
    cu, cv = B[0] @ c, B[1] @ c
    F1 = pj.rasterise(T, Q, lam, n, axis, extent=E0 + [cu, cu, cv, cv])[0][0]
    same = (np.isnan(F0) & np.isnan(F1)) | (F0 == F1)
    # round-off in the moved coordinates may flip a pixel whose centre is within ~1e-15 of
    # an edge; the jittered mesh has none (measured: all equal)
    assert same.mean() == 1.0, np.argwhere(~same)
    Fz = pj.rasterise(T, Q, lam, n, "z", extent=E0 + [cu, cu, cv, cv])[0][0]
    assert np.isfinite(Fz).sum() < 0.9 * np.isfinite(F1).sum()  # foreshortened by cos 37°


# ----------------------------------------------------------------------------- bad input
def test_degenerate_inputs_get_clear_errors():
    P, T = grid_square(2)
    for n, msg in ((1, "≥ 2"), (0, "≥ 2"), (2.5, "integer"), (True, "integer")):
        with pytest.raises(pj.ProjectorInputError, match=msg):
            pj.rasterise(T, P, 1.0, n)
    with pytest.raises(pj.ProjectorInputError, match="zero vector"):
        pj.rasterise(T, P, 1.0, 10, axis=(0, 0, 0))
    with pytest.raises(pj.ProjectorInputError, match="axis"):
        pj.rasterise(T, P, 1.0, 10, axis="w")
    with pytest.raises(pj.ProjectorInputError, match="no states"):
        pj.rasterise(T, [], 1.0, 10)
    with pytest.raises(pj.ProjectorInputError, match="state 1 has no positions"):
        pj.rasterise(T, [P, None], 1.0, 10)
    with pytest.raises(pj.ProjectorInputError, match="no positions"):
        pj.rasterise(T, None, 1.0, 10)
    Q = P.copy()
    Q[3, 2] = np.nan
    with pytest.raises(pj.ProjectorInputError, match=r"state\(s\) \[1\] are not finite"):
        pj.rasterise(T, [P, Q], 1.0, 10)
    with pytest.raises(pj.ProjectorInputError, match="extent"):
        pj.rasterise(T, P, 1.0, 10, extent=(0, 0, 0, 1))
    with pytest.raises(pj.ProjectorInputError, match="node indices must lie"):
        pj.rasterise(T + 100, P, 1.0, 10)
    with pytest.raises(pj.ProjectorInputError, match="one value per cell"):
        pj.rasterise(T, P, np.ones(len(T) + 1), 10)
    with pytest.raises(pj.ProjectorInputError, match="non-finite"):
        pj.rasterise(T, P, np.full(len(T), np.nan), 10)
    with pytest.raises(pj.ProjectorInputError, match="single point"):
        pj.rasterise(T, np.zeros_like(P), 1.0, 10)
    # seen edge-on, a flat sheet has no footprint: all NaN, not an error
    F, _ = pj.rasterise(T, P, 1.0, 10, axis="x", extent=(-1, 1, -1, 1))
    assert np.all(np.isnan(F))


# ----------------------------------------------------------------------------- (d) a real path
LAM = 0.85  # the azimuthal cone, λ = 0.85 + 0.05 r² per cell (ν = ½, t = 0.01)


def lam_field(xy):
    return LAM + 0.05 * (xy[:, 0] ** 2 + xy[:, 1] ** 2)


def activate_disk(comm, n_triangles=600):
    from fem_morph import directors, meshing, shell

    mesh = meshing.disk(1.0, n_triangles=n_triangles, comm=comm)
    res = shell.activate_path(mesh, directors.azimuthal(), 0.5, lam_field, 0.01,
                              keep_states=True)
    assert res.converged, res.reason
    return res


def _dist_to_polygon(pts, poly):
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    s = np.clip(np.einsum("pek,ek->pe", pts[:, None] - a, ab) / np.einsum("ek,ek->e", ab, ab),
                0, 1)
    d = pts[:, None] - (a + s[..., None] * ab)
    return np.sqrt((d ** 2).sum(-1)).min(axis=1)


def test_activation_path_frames_follow_the_deforming_sheet(out_dir):
    """A 600-cell azimuthal disk activated with its states kept: the footprint shrinks along
    the path (the cone rises), no pixel inside the projected rim is NaN, every pixel shows a
    λ of that state, and at a fine raster the pixel under each cell's deformed centroid shows
    that cell's λ(t) (Eulerian: the flat centroid would miss by the ~15 % contraction)."""
    res = activate_disk(MPI.COMM_SELF)
    lam_of_t = pj.path_lambda(res, lam_field)
    n = 48
    out = pj.frames_from_result(res, lam_of_t, n)
    F, E, t = out["frames"], out["extent"], out["t"]
    assert F.shape == (len(res.states), n, n) and len(t) >= 3 and t[0] == 0 and t[-1] == 1
    area = np.isfinite(F).sum(axis=(1, 2))
    assert np.all(np.diff(area) < 0), area  # measured 1600 → ~920 at 48 px
    px = (E[1] - E[0]) / n
    assert abs(area[0] * px ** 2 - math.pi) < 0.06 * math.pi
    sh = res.shell
    X, Xc = sh.X[: sh.n_nodes], sh.centroids
    rim = np.flatnonzero(np.hypot(X[:, 0], X[:, 1]) > 1 - 1e-9)
    rim = rim[np.argsort(np.arctan2(X[rim, 1], X[rim, 0]))]
    us, vs = pj.pixel_centres(E, n)
    U, V = np.meshgrid(us, vs)
    C = np.column_stack([U.ravel(), V.ravel()])
    from matplotlib.path import Path as MPath

    for k, (tk, Pk) in enumerate(res.states):
        poly = Pk[rim, :2]
        deep = MPath(poly).contains_points(C) & (_dist_to_polygon(C, poly) > 0.75 * px)
        assert np.all(np.isfinite(F[k].ravel()[deep])), k
        vals = np.unique(F[k][np.isfinite(F[k])])
        assert np.all(np.isin(vals, lam_of_t(tk))), k
    # fine raster of the last state: λ under each deformed centroid
    n_f = 400
    fine = pj.frames_from_result(res, lam_of_t, n_f)
    Ff, Ef = fine["frames"][-1], fine["extent"]
    P1 = res.states[-1][1]
    tri = P1[sh.cell_dofs[: sh.n_cells]][:, :, :2]
    cen = tri.mean(axis=1)
    e = np.roll(tri, -1, axis=1) - tri
    area2 = np.abs(e[:, 0, 0] * e[:, 1, 1] - e[:, 0, 1] * e[:, 1, 0])
    inradius = area2 / np.sqrt((e ** 2).sum(-1)).sum(-1)
    pxf = (Ef[1] - Ef[0]) / n_f
    good = inradius > 1.5 * pxf  # the pixel centre nearest the centroid is in the cell
    j = np.floor((cen[:, 0] - Ef[0]) / pxf).astype(int)
    i = np.floor((cen[:, 1] - Ef[2]) / pxf).astype(int)
    lam1 = lam_of_t(1.0)
    assert good.mean() > 0.9
    np.testing.assert_array_equal(Ff[i[good], j[good]], lam1[good])
    # the same cells looked up at their flat centroids mostly miss
    jf = np.floor((Xc[:, 0] - Ef[0]) / pxf).astype(int)
    if_ = np.floor((Xc[:, 1] - Ef[2]) / pxf).astype(int)
    ok = (jf >= 0) & (jf < n_f) & (if_ >= 0) & (if_ < n_f)
    assert np.mean(Ff[if_[ok], jf[ok]] == lam1[ok]) < 0.5
    # the files
    info = pj.write_frames(out_dir, res, lam_of_t, n)
    assert info["n_frames"] == len(res.states) and info["n"] == n
    with np.load(out_dir / pj.NPZ) as z:
        assert set(z.files) == {"frames", "extent", "t", "axis", "basis"}
        np.testing.assert_array_equal(z["frames"], F)
        np.testing.assert_array_equal(z["extent"], E)
        np.testing.assert_array_equal(z["t"], t)
        np.testing.assert_array_equal(z["axis"], [0, 0, 1])
    pngs = [f for f in info["files"] if f.startswith(pj.FRAME_DIR + "/")]
    assert len(pngs) == len(res.states)
    from PIL import Image

    im = Image.open(out_dir / pngs[0])
    assert im.size == (n, n)
    assert (out_dir / pj.GIF).exists() and (out_dir / pj.PREVIEW).exists()
    # a non-callable λ is the final λ of the default path 1 + t (λ − 1)
    again = pj.frames_from_result(res, lam_field(sh.centroids), n)
    np.testing.assert_array_equal(again["frames"], F)


def test_result_errors():
    from fem_morph.shell import ActivationResult

    r = ActivationResult(True, "", np.zeros((3, 3)), np.zeros((3, 2)), 1.0, [], 0, 0, 0.0,
                         0.0, 0.0, 0.0)
    with pytest.raises(pj.ProjectorInputError, match="no shell"):
        pj.frames_from_result(r, 1.0, 10)


# ----------------------------------------------------------------------------- (e) MPI
@pytest.mark.mpi
def test_frames_on_two_ranks_equal_serial_frames(out_dir):
    """Under mpirun -n 2: the same disk activated on COMM_WORLD and on COMM_SELF; the frames
    gathered from the ranks equal the serial frames (cells sorted by flat centroid, so ties
    resolve alike); bad input raises on every rank. Measured: the two paths' states agree to
    6e-8 in position and λ to 1e-16, and no pixel differs by more than 1e-16. A pixel centre
    closer than that to a cell edge could take the neighbour's λ (a chance of order 1e-5 per
    pixel at 48 px), so up to 3 of the ~6300 sheet pixels may differ; a wrong gather differs
    in hundreds."""
    world = MPI.COMM_WORLD
    res_w = activate_disk(world)
    res_s = activate_disk(MPI.COMM_SELF)
    f_w = pj.frames_from_result(res_w, pj.path_lambda(res_w, lam_field), 48)
    f_s = pj.frames_from_result(res_s, pj.path_lambda(res_s, lam_field), 48)
    assert (f_w is None) == (world.rank != 0)
    if world.rank == 0:
        np.testing.assert_array_equal(f_w["t"], f_s["t"])
        np.testing.assert_allclose(f_w["extent"], f_s["extent"], rtol=0, atol=1e-9)
        Fw, Fs = f_w["frames"], f_s["frames"]
        assert Fw.shape == Fs.shape
        same = (np.isnan(Fw) & np.isnan(Fs)) | (np.abs(Fw - Fs) < 1e-12)
        assert np.isfinite(Fs).sum() > 5000
        assert (~same).sum() <= 3, int((~same).sum())
    info = pj.write_frames(out_dir, res_w, pj.path_lambda(res_w, lam_field), 32)
    assert info == world.bcast(info, root=0) and info["n_frames"] == len(res_w.states)
    if world.rank == 0:
        assert (out_dir / pj.NPZ).exists()
    with pytest.raises(pj.ProjectorInputError, match="≥ 2"):
        pj.write_frames(out_dir, res_w, 1.0, 1)
    bad = pj.path_lambda(res_w, lam_field)
    with pytest.raises(pj.ProjectorInputError, match="one value per owned cell"):
        pj.frames_from_result(res_w, (lambda t: bad(t)[:-1]) if world.rank == world.size - 1 else bad, 16)
