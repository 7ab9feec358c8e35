"""Tests of fem_morph.io (XDMF with cell fields, atomic JSON) and fem_morph.plotting (headless
pyvista PNGs, matplotlib line plots)."""
import json
import math
import struct
import xml.etree.ElementTree as ET

import dolfinx
import dolfinx.io
import numpy as np
import pytest

import fem_morph
from fem_morph import compat, io, meshing, plotting

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path):
    """(width, height) from the PNG's IHDR chunk, read here byte by byte."""
    head = open(path, "rb").read(24)
    assert head[:8] == PNG_SIGNATURE and head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


@pytest.fixture(scope="module")
def disk_mesh():
    return meshing.disk(1.0, n_triangles=200).mesh


# ----------------------------------------------------------------------------- XDMF


@pytest.mark.mpi
def test_write_xdmf_has_named_cell_fields_and_reads_back(disk_mesh, out_dir):
    mesh = disk_mesh
    comm = mesh.comm
    n = compat.owned_cells(mesh)
    mid = dolfinx.mesh.compute_midpoints(mesh, 2, np.arange(n, dtype=np.int32))
    lam = 1 + 0.1 * mid[:, 0]  # smooth in x so a reader can check the values
    Ws = mid[:, 1] ** 2
    path = io.write_xdmf(out_dir / "sub" / "shape.xdmf", mesh, {"lam": lam, "W_s": Ws})
    comm.barrier()
    assert path.exists() and path.with_suffix(".h5").stat().st_size > 0
    root = ET.parse(path).getroot()
    attrs = {a.get("Name"): a for a in root.iter("Attribute")}
    assert {"lam", "W_s"} <= set(attrs)
    assert all(a.get("Center") == "Cell" for a in attrs.values())
    with dolfinx.io.XDMFFile(comm, str(path), "r") as f:
        back = f.read_mesh(name="mesh")
    assert back.topology.index_map(2).size_global == mesh.topology.index_map(2).size_global
    # one value per global cell, stored in the .h5 next to the .xdmf
    n_glob = mesh.topology.index_map(2).size_global
    for name in ("lam", "W_s"):
        item = attrs[name].find("DataItem")
        assert int(item.get("Dimensions").split()[0]) == n_glob
        assert item.text.strip().startswith(path.with_suffix(".h5").name + ":")


def test_cell_function_refuses_wrong_length(disk_mesh):
    with pytest.raises(ValueError, match="cell field 'lam' has 3 values"):
        io.cell_function(disk_mesh, [1.0, 2.0, 3.0], "lam")


# ----------------------------------------------------------------------------- JSON


def test_write_json_atomic_valid_nan_null(out_dir):
    path = out_dir / "res" / "summary.json"
    data = {"energy": np.float64(1.5), "n": np.int64(3), "bad": float("nan"),
            "inf": np.inf, "arr": np.array([1.0, np.nan, 2.0]), "path": out_dir,
            "nested": {"t": (0.1, np.float32(0.25))}, 7: "int key"}
    io.write_json(path, data)
    assert sorted(p.name for p in path.parent.iterdir()) == ["summary.json"]  # no temp files
    back = json.loads(path.read_text())  # strict JSON: no NaN/Infinity tokens
    assert "NaN" not in path.read_text() and "Infinity" not in path.read_text()
    assert back == {"energy": 1.5, "n": 3, "bad": None, "inf": None, "arr": [1.0, None, 2.0],
                    "path": str(out_dir), "nested": {"t": [0.1, 0.25]}, "7": "int key"}


def test_write_json_numpy_bool(out_dir):
    path = out_dir / "b.json"
    io.write_json(path, {"converged": np.bool_(True), "mask": np.array([True, False])})
    assert json.loads(path.read_text()) == {"converged": True, "mask": [True, False]}


def test_write_json_failure_keeps_old_file_and_leaves_no_temp(out_dir):
    path = out_dir / "keep.json"
    io.write_json(path, {"a": 1})
    with pytest.raises(TypeError):
        io.write_json(path, {"a": object()})  # not serialisable: fails before any write
    assert json.loads(path.read_text()) == {"a": 1}
    assert [p.name for p in out_dir.iterdir()] == ["keep.json"]


def test_atomic_write_text_replaces(out_dir):
    p = io.atomic_write_text(out_dir / "x" / "y.txt", "one")
    io.atomic_write_text(p, "two")
    assert p.read_text() == "two" and len(list(p.parent.iterdir())) == 1


# ----------------------------------------------------------------------------- PNG


def test_surface_png_headless_size_and_content(disk_mesh, out_dir, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)  # headless: must not need an X server
    mesh = disk_mesh
    n = compat.owned_cells(mesh)
    mid = dolfinx.mesh.compute_midpoints(mesh, 2, np.arange(n, dtype=np.int32))
    x = mesh.geometry.x
    lifted = x.copy()
    lifted[:, 2] = 0.5 * (x[:, 0] ** 2 + x[:, 1] ** 2)  # a paraboloid cap
    path = plotting.surface_png(out_dir / "cap.png", mesh, cell_values=mid[:, 0],
                                positions=lifted, title="cap", scalar_name="x", window=(320, 240))
    assert path.stat().st_size > 1000
    assert png_size(path) == (320, 240)
    import matplotlib.image as mpimg

    img = mpimg.imread(path)[..., :3]
    non_white = np.any(img < 0.95, axis=-1)
    assert 0.05 < non_white.mean() < 0.95  # a drawn surface on a white background
    # coloured by the field: many distinct colours (a colormap), not one flat shade
    colours = np.unique((img[non_white] * 255).astype(np.uint8), axis=0)
    assert len(colours) > 50


def test_surface_png_plain_colour_and_views(disk_mesh, out_dir):
    for view in ("xy", "xz"):
        path = plotting.surface_png(out_dir / f"plain_{view}.png", disk_mesh, view=view,
                                    window=(200, 160), show_edges=True)
        assert png_size(path) == (200, 160)


def test_surface_png_in_a_subprocess_when_dolfinx_came_first(disk_mesh, out_dir, monkeypatch):
    """The fallback used when dolfinx was imported before VTK (plotting.soup_png)."""
    monkeypatch.setattr(fem_morph, "VTK_LOADED_FIRST", False)
    path = plotting.surface_png(out_dir / "sub.png", disk_mesh, cell_values=np.arange(
        compat.owned_cells(disk_mesh), dtype=float), window=(240, 200))
    assert png_size(path) == (240, 200) and path.stat().st_size > 1000


def test_line_plot_writes_png(out_dir):
    x = np.linspace(0.1, 10, 50)
    path = plotting.line_plot(out_dir / "plots" / "lines.png",
                              [(x, x**2, "x²"), (x, np.sqrt(x), "√x")], xlabel="x", ylabel="y",
                              title="test", logx=True, logy=True, markers=True)
    w, h = png_size(path)
    assert w > 300 and h > 200 and path.stat().st_size > 5000
    assert math.isclose(w / h, 6 / 4.2, rel_tol=0.02)  # the figure's aspect ratio


def test_robust_colour_limits_and_titles():
    rng = np.random.default_rng(0)
    v = np.concatenate([rng.uniform(0.8, 1.0, 995), [50.0] * 5])  # five tip cells
    lo, hi, n_lo, n_hi = plotting.robust_limits(v)
    # the 99th percentile of 1000 values sits among the 995 in range: the outliers do not
    # stretch the range (min-max would end at 50)
    assert 0.8 <= lo < 0.81 and 0.98 < hi <= 1.0
    assert n_hi == 10 and n_lo == 10  # 1 % of 1000 on each side (ties at the cut excluded)
    assert plotting.robust_limits(np.full(4, 2.0))[:2] == (2.0, 2.0)  # constant: min-max
    note = plotting.clip_note((lo, hi, n_lo, n_hi))
    assert note.startswith("colours: 1st-99th percentile") and "10 cells below, 10 above" in note
    t = plotting.figure_title("twister_family", "lambda(x, y)", "tau=0.5",
                              {"Lambda": 0.85, "nu": 0.5, "cells": 300})
    assert t.splitlines() == ["twister_family  [tau=0.5]", "lambda(x, y)",
                              "Lambda = 0.85, nu = 0.5, cells = 300"]


def test_surface_png_marks_clipped_cells_red(disk_mesh, out_dir):
    """A few cells far above the rest are drawn in the 'above' colour (pure red, which no
    cell of the viridis range has), and the rest of the sheet spans the colour map."""
    import matplotlib.image as mpimg

    n = compat.owned_cells(disk_mesh)
    mid = dolfinx.mesh.compute_midpoints(disk_mesh, 2, np.arange(n, dtype=np.int32))
    r = np.hypot(mid[:, 0], mid[:, 1])
    vals = 1 + 0.1 * mid[:, 0] + np.where(r < 0.15, 100.0, 0.0)  # a spike at the centre
    path = plotting.surface_png(out_dir / "spike.png", disk_mesh, vals, view="xy",
                                scalar_name="value [-]", window=(400, 320))
    if disk_mesh.comm.rank != 0:
        return
    img = mpimg.imread(path)[..., :3]
    red = (img[..., 0] > 0.9) & (img[..., 1] < 0.1) & (img[..., 2] < 0.1)
    assert red.sum() > 20, red.sum()
    # the sheet away from the spike is coloured, not all one dark shade of the low end
    non_white = np.any(img < 0.95, axis=-1)
    assert len(np.unique((img[non_white & ~red] * 255).astype(np.uint8), axis=0)) > 50


def test_grid_png_writes_with_clipped_ends(out_dir):
    xs = np.linspace(-1, 1, 30)
    X, Y = np.meshgrid(xs, xs)
    V = np.where(np.hypot(X, Y) < 1, 0.85 + 0.01 * X, np.nan)
    V[15, 15] = 5.0
    path = plotting.grid_png(out_dir / "grid.png", xs, xs, V, "g", "stretch λ [–]")
    assert path.stat().st_size > 5000
