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
    path = plotting.shape_png(tmp_path / "tent.png", P, C, title="tent")
    if path is not None:
        assert path.exists() and path.stat().st_size > 1000
    path = plotting.shape_png(tmp_path / "flat.png", P[:, :2], C, np.arange(8.0), view="xy")
    if path is not None:
        assert path.exists()
