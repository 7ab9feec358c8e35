"""Pictures: pyvista off-screen renders of surfaces coloured by a cell field, matplotlib plots.

Everything is gathered to rank 0 and drawn there; other ranks return None. pyvista renders
headless through EGL (no X server needed).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from mpi4py import MPI

from . import compat

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def gather_triangles(mesh, positions=None, cell_values=None, comm=None):
    """Owned triangles as a soup on rank 0: (points (3n, 3), cell_values (n,)) or None.

    ``positions`` (n_local_nodes_incl_ghosts, 2 or 3) replaces the mesh geometry (e.g. a
    deformed shape given per geometry node); default: the mesh's own coordinates.
    """
    comm = comm or mesh.comm
    nodes = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
    x = mesh.geometry.x if positions is None else np.asarray(positions, float)
    if x.shape[1] == 2:
        x = np.hstack([x, np.zeros((len(x), 1))])
    tri = x[nodes].reshape(-1, 3)
    vals = None if cell_values is None else np.asarray(cell_values, float).ravel()
    parts = comm.gather((tri, vals), root=0)
    if comm.rank != 0:
        return None
    pts = np.vstack([p[0] for p in parts])
    v = None if cell_values is None else np.concatenate([p[1] for p in parts])
    return pts, v


def surface_png(path, mesh, cell_values=None, positions=None, title: str = "",
                scalar_name: str = "", cmap: str = "viridis", clim=None, view: str = "iso",
                window=(900, 700), show_edges: bool = False, comm=None):
    """Render the (possibly deformed) surface coloured by a per-cell field to a PNG."""
    g = gather_triangles(mesh, positions, cell_values, comm)
    if g is None:
        return None
    return soup_png(path, g[0], g[1], title, scalar_name, cmap, clim, view, window, show_edges)


def soup_png(path, points, values=None, title="", scalar_name="", cmap="viridis", clim=None,
             view="iso", window=(900, 700), show_edges=False):
    """Render a triangle soup (3n points) coloured by n cell values to a PNG."""
    import fem_morph

    args = dict(title=title, scalar_name=scalar_name, cmap=cmap, clim=clim, view=view,
                window=window, show_edges=show_edges)
    if not fem_morph.VTK_LOADED_FIRST:
        return _render_in_subprocess(path, points, values, args)
    return _render(path, points, values, **args)


def _render_in_subprocess(path, points, values, args):
    import json
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        data = Path(d) / "soup.npz"
        np.savez(data, points=points, values=np.array([]) if values is None else values)
        code = ("import json, sys, numpy as np; from fem_morph.plotting import _render; "
                "z = np.load(sys.argv[1]); v = z['values']; "
                "_render(sys.argv[2], z['points'], v if v.size else None, **json.loads(sys.argv[3]))")
        subprocess.run([sys.executable, "-c", code, str(data), str(path), json.dumps(args)],
                       check=True)
    return Path(path)


def _render(path, points, values=None, title="", scalar_name="", cmap="viridis", clim=None,
            view="iso", window=(900, 700), show_edges=False):
    import pyvista as pv

    pv.OFF_SCREEN = True
    n = len(points) // 3
    faces = np.hstack([np.full((n, 1), 3), np.arange(3 * n).reshape(n, 3)]).ravel()
    poly = pv.PolyData(points, faces)
    plotter = pv.Plotter(off_screen=True, window_size=list(window))
    plotter.set_background("white")
    kw = {}
    if values is not None:
        poly.cell_data[scalar_name or "value"] = values
        kw = dict(scalars=scalar_name or "value", cmap=cmap, clim=clim,
                  scalar_bar_args={"title": scalar_name or "value", "color": "black"})
    else:
        kw = dict(color="#d9b44a")
    plotter.add_mesh(poly, show_edges=show_edges, smooth_shading=False, **kw)
    if title:
        plotter.add_text(title, font_size=12, color="black")
    if view == "xy":
        plotter.view_xy()
    elif view == "xz":
        plotter.view_xz()
    else:
        plotter.view_isometric()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    plotter.screenshot(str(path))
    plotter.close()
    return path


def line_plot(path, curves, xlabel="", ylabel="", title="", logx=False, logy=False,
              markers=False):
    """``curves``: list of (x, y, label). Written by rank 0 only."""
    if MPI.COMM_WORLD.rank != 0:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for x, y, label in curves:
        ax.plot(x, y, "o-" if markers else "-", label=label, ms=4)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    if any(c[2] for c in curves):
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
