"""plotting.inverse_pngs (an inverse result's standard pictures) and plotting.shape_png (a
surface from node positions and triangles, as in a run folder's positions.npz)."""
from types import SimpleNamespace

import numpy as np
import pytest

from fem_morph import compat, meshing, plotting


@pytest.fixture(scope="module")
def disk_mesh():
    return meshing.disk(1.0, n_triangles=200)


def _result(mesh, **extra):
    n = compat.owned_cells(mesh)
    x = mesh.geometry.x
    return SimpleNamespace(lam_cells=np.linspace(0.8, 1.0, n), ws_cells=np.logspace(-6, -1, n),
                           flat_positions=0.9 * x[:, :2], **extra)


def _written(folder, names):
    for n in names:
        p = folder / n
        assert p.exists() and p.stat().st_size > 1000, n


def test_inverse_pngs_writes_the_standard_pictures(disk_mesh, tmp_path):
    names = plotting.inverse_pngs(_result(disk_mesh), tmp_path, disk_mesh,
                                  title=lambda what: f"disk: {what}")
    if disk_mesh.comm.rank == 0:
        assert names == ["target.png", "lambda_flat.png", "ws_flat.png"]
        _written(tmp_path, names)


def test_inverse_pngs_director_and_one_point_pictures_with_a_prefix(disk_mesh, tmp_path):
    n = compat.owned_cells(disk_mesh)
    res = _result(disk_mesh, psi_cells=np.linspace(-1.5, 1.5, n),
                  ws_cells_1pt=np.logspace(-5, -2, n))
    names = plotting.inverse_pngs(res, tmp_path, disk_mesh, prefix="m_", lam_clim=(0.8, 1.0))
    assert names == ["m_target.png", "m_lambda_flat.png", "m_ws_flat.png", "m_ws_flat_1pt.png",
                     "m_psi_flat.png"]
    if disk_mesh.comm.rank == 0:
        _written(tmp_path, names)


def test_shape_png_from_positions_and_cells(tmp_path):
    th = np.linspace(0, 2 * np.pi, 9)[:-1]
    P = np.vstack([[0, 0, 1], np.column_stack([np.cos(th), np.sin(th), np.zeros(8)])])
    C = np.array([[0, 1 + k, 1 + (k + 1) % 8] for k in range(8)])
    from mpi4py import MPI

    path = plotting.shape_png(tmp_path / "tent.png", P, C, title="tent")
    path2 = plotting.shape_png(tmp_path / "flat.png", P[:, :2], C, np.arange(8.0), view="xy")
    if MPI.COMM_WORLD.rank != 0:        # rank 0 draws, the others return None
        assert path is None and path2 is None
        return
    assert path.exists() and path.stat().st_size > 1000
    assert path2.exists() and path2.stat().st_size > 1000


def test_inverse_pictures_draw_each_field_where_it_belongs(disk_mesh):
    """Each standard picture draws its own field: λ on lambda_flat, log10 W_s on ws_flat, the
    target's height on target, ψ in degrees on psi_flat, each on the flat positions (the
    target's own geometry for target.png). The fields of the fixture are distinct ramps, so a
    picture drawn with another field, or on the wrong positions, fails exactly here."""
    n = compat.owned_cells(disk_mesh)
    res = _result(disk_mesh, psi_cells=np.linspace(-1.5, 1.5, n),
                  ws_cells_1pt=np.logspace(-5, -2, n))
    pics = {p.name: p for p in plotting.inverse_pictures(res, disk_mesh, lam_clim=(0.8, 1.0))}
    assert list(pics) == ["target.png", "lambda_flat.png", "ws_flat.png", "ws_flat_1pt.png",
                          "psi_flat.png"]
    nodes = compat.cell_geometry_nodes(disk_mesh)[:n]
    np.testing.assert_array_equal(pics["target.png"].values,
                                  disk_mesh.geometry.x[nodes][:, :, 2].mean(axis=1))
    assert pics["target.png"].positions is None
    np.testing.assert_array_equal(pics["lambda_flat.png"].values, res.lam_cells)
    assert pics["lambda_flat.png"].clim == (0.8, 1.0)
    np.testing.assert_allclose(pics["ws_flat.png"].values, np.log10(res.ws_cells), rtol=1e-14)
    np.testing.assert_allclose(pics["ws_flat_1pt.png"].values, np.log10(res.ws_cells_1pt),
                               rtol=1e-14)
    np.testing.assert_allclose(pics["psi_flat.png"].values, np.degrees(res.psi_cells))
    for name in ("lambda_flat.png", "ws_flat.png", "ws_flat_1pt.png", "psi_flat.png"):
        np.testing.assert_array_equal(pics[name].positions[:, :2], res.flat_positions)
        assert pics[name].view == "xy"


def test_a_png_shows_the_field_not_a_blank_sheet(disk_mesh, tmp_path):
    """The PNG itself: lambda_flat.png is not blank (a colour-mapped ramp over the disk covers
    well over 5 % of the window with non-background pixels and uses many colours), and the λ
    ramp's two ends, drawn with a fixed colour range, appear as viridis' end colours on the
    sheet (the colour bar, right of 0.84 of the width, is cut off: it shows them always)."""
    import matplotlib
    from matplotlib.image import imread

    plotting.inverse_pngs(_result(disk_mesh), tmp_path, disk_mesh, lam_clim=(0.8, 1.0))
    if disk_mesh.comm.rank != 0:
        return
    img = imread(tmp_path / "lambda_flat.png")[:, :, :3]
    img = img[:, : int(0.8 * img.shape[1])]
    drawn = np.any(np.abs(img - 1.0) > 0.02, axis=-1)       # not the white background
    assert drawn.mean() > 0.05, drawn.mean()
    colours = np.unique((img[drawn] * 255).round().astype(int), axis=0)
    assert len(colours) > 50, len(colours)
    cmap = matplotlib.colormaps["viridis"]
    # lighting scales a cell's colour, so compare directions in RGB (blue, "below", is 0.8
    # from viridis' dark end in these units, yellow-green 0.3 from its yellow end)
    lit = img[drawn][np.linalg.norm(img[drawn], axis=-1) > 0.1]   # not the black title text
    rgb = lit / np.linalg.norm(lit, axis=-1, keepdims=True)
    for end in (0.0, 1.0):                                   # λ = 0.8 and λ = 1.0
        want = np.array(cmap(end)[:3])
        want /= np.linalg.norm(want)
        assert np.min(np.linalg.norm(rgb - want, axis=-1)) < 0.05, end
