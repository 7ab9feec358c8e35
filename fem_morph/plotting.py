"""Pictures: pyvista off-screen renders of surfaces coloured by a cell field, matplotlib plots.

Everything is gathered to rank 0 and drawn there; other ranks return None. pyvista renders
headless through EGL (no X server needed).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI

import fem_morph

from . import compat

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

ROBUST = (1.0, 99.0)  # percentiles of the colour range: a few tip cells do not set it


def robust_limits(values, percentiles=ROBUST):
    """Colour limits from the ``percentiles`` of the finite values, and how many values fall
    below / above them: (lo, hi, n_below, n_above). Falls back to min–max when the
    percentiles coincide (a nearly constant field)."""
    v = np.asarray(values, float).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    lo, hi = (float(q) for q in np.percentile(v, percentiles))
    if not hi > lo:
        lo, hi = float(v.min()), float(v.max())
    return lo, hi, int(np.sum(v < lo)), int(np.sum(v > hi))


def _ordinal(q) -> str:
    q = f"{q:g}"
    last = {"1": "st", "2": "nd", "3": "rd"}.get(q[-1], "th") if not q.endswith(("11", "12", "13")) \
        and q.isdigit() else "th"
    return q + last


def clip_note(lim, percentiles=ROBUST, what="cells", marks="marked blue / red") -> str:
    """One line saying how the colour range was chosen and how many values it clips."""
    lo, hi, n_lo, n_hi = lim
    return (f"colours: {_ordinal(percentiles[0])}-{_ordinal(percentiles[1])} percentile "
            f"[{lo:.4g}, {hi:.4g}]; {n_lo} {what} below, {n_hi} above ({marks})")


def figure_title(scene: str, what: str, member: str = "", params: dict | None = None) -> str:
    """A figure's title: the scene (and the family member), what is shown, the key
    parameters (name = value, in the order given), one line each."""
    head = scene + (f"  [{member}]" if member else "")
    lines = [head, what]
    if params:
        lines.append(", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
                               for k, v in params.items()))
    return "\n".join(l for l in lines if l)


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
                window=(900, 700), show_edges: bool = False, comm=None, robust=ROBUST):
    """Render the (possibly deformed) surface coloured by a per-cell field to a PNG; the
    colour range is the ``robust`` percentiles of the values unless ``clim`` is given (see
    :func:`soup_png`)."""
    g = gather_triangles(mesh, positions, cell_values, comm)
    if g is None:
        return None
    return soup_png(path, g[0], g[1], title, scalar_name, cmap, clim, view, window, show_edges,
                    robust)


def soup_png(path, points, values=None, title="", scalar_name="", cmap="viridis", clim=None,
             view="iso", window=(900, 700), show_edges=False, robust=ROBUST):
    """Render a triangle soup (3n points) coloured by n cell values to a PNG. Without
    ``clim`` the colours span the ``robust`` percentiles (None: min–max); the cells outside
    are drawn blue (below) and red (above) and counted in a last title line."""
    if values is not None and clim is None and robust is not None:
        lim = robust_limits(values, robust)
        if lim is not None:
            clim = lim[:2]
            title = (title + "\n" if title else "") + clip_note(lim, robust)
    args = dict(title=title, scalar_name=scalar_name, cmap=cmap,
                clim=None if clim is None else [float(c) for c in clim], view=view,
                window=window, show_edges=show_edges)
    if not fem_morph.VTK_LOADED_FIRST:
        return _render_in_subprocess(path, points, values, args)
    return _render(path, points, values, **args)


def _render_in_subprocess(path, points, values, args):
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
    import pyvista as pv  # (here: optional for the numerics)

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
                  scalar_bar_args={"title": scalar_name or "value", "color": "black",
                                   "vertical": True, "position_x": 0.84, "position_y": 0.12,
                                   "height": 0.6, "width": 0.06, "title_font_size": 14,
                                   "label_font_size": 12, "fmt": "%.3g"})
        if clim is not None:
            kw.update(above_color="red", below_color="blue")
    else:
        kw = dict(color="#d9b44a")
    plotter.add_mesh(poly, show_edges=show_edges, smooth_shading=False, **kw)
    if title:
        plotter.add_text(title, font_size=10, color="black", position="upper_left")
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


def shape_png(path, positions, cells, cell_values=None, **kw):
    """Render a surface given by node positions (n, 3) and triangles (m, 3) into them — a run
    folder's ``positions.npz`` (``positions[k]``, ``cells``) — coloured by a per-triangle
    field (default: the height z of each triangle's centroid). Keywords as :func:`soup_png`.
    Rank 0 draws; other ranks return None."""
    if MPI.COMM_WORLD.rank != 0:
        return None
    P = np.asarray(positions, float)
    if P.shape[1] == 2:
        P = np.hstack([P, np.zeros((len(P), 1))])
    C = np.asarray(cells, dtype=np.int64)
    if cell_values is None:
        cell_values = P[C][:, :, 2].mean(axis=1)
        kw.setdefault("scalar_name", "height z [length]")
    return soup_png(path, P[C].reshape(-1, 3), np.asarray(cell_values, float), **kw)


INVERSE_PNGS = ("target.png", "lambda_flat.png", "ws_flat.png")  # (+ ws_flat_1pt, psi_flat)


@dataclass(frozen=True)
class Picture:
    """One picture of a per-cell field, as :func:`surface_png` draws it: the file ``name``, the
    ``values`` per owned cell, the node ``positions`` they are drawn on (None: the mesh's own),
    the title's ``what``, the colour bar's ``scalar_name``, ``view``, ``cmap`` and ``clim``
    (None: the robust percentiles of ``values``)."""

    name: str
    values: np.ndarray
    positions: np.ndarray | None
    what: str
    scalar_name: str
    view: str = "iso"
    cmap: str = "viridis"
    clim: tuple | None = None


def inverse_pictures(result, mesh, prefix: str = "", lam_clim=None,
                     ws_clim=None) -> list[Picture]:
    """What :func:`inverse_pngs` draws, field by field: the target surface coloured by its
    height (``target.png``), λ on the flat sheet (``lambda_flat.png``), log10 W_s on the flat
    sheet (``ws_flat.png``) and, for a result that has them, log10 W_s with ψ at the centroid
    (``ws_flat_1pt.png``, undefined cells drawn as W_s = 1) and the director angle ψ in degrees
    (``psi_flat.png``, a cyclic map over (−90°, 90°]: ψ and ψ + 180° are one director)."""
    nodes = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
    z = mesh.geometry.x[nodes][:, :, 2].mean(axis=1)
    flat = np.column_stack([result.flat_positions, np.zeros(len(result.flat_positions))])
    pics = [
        Picture(prefix + INVERSE_PNGS[0], z, None, "target surface", "height z [length]"),
        Picture(prefix + INVERSE_PNGS[1], np.asarray(result.lam_cells, float), flat,
                "lambda(x, y) on the flat sheet", "stretch lambda [-]", "xy", clim=lam_clim),
        Picture(prefix + INVERSE_PNGS[2], np.log10(np.maximum(result.ws_cells, 1e-12)), flat,
                "stretch energy density W_s on the flat sheet", "log10 W_s [-]", "xy", "magma",
                ws_clim)]
    ws_1pt = getattr(result, "ws_cells_1pt", None)
    if ws_1pt is not None:
        pics.append(Picture(prefix + "ws_flat_1pt.png",
                            np.log10(np.maximum(np.nan_to_num(ws_1pt, nan=1.0), 1e-12)), flat,
                            "W_s with psi at the centroid (the paper's rule)",
                            "log10 W_s, 1 point [-]", "xy", "magma", ws_clim))
    psi = getattr(result, "psi_cells", None)
    if psi is not None:
        pics.append(Picture(prefix + "psi_flat.png", np.degrees(psi), flat,
                            "director angle psi on the flat sheet", "psi [degrees] (mod 180)",
                            "xy", "twilight", (-90.0, 90.0)))  # cyclic: no clipping
    return pics


def inverse_pngs(result, folder, mesh, title=None, prefix: str = "", lam_clim=None,
                 ws_clim=None) -> list[str]:
    """An inverse result's standard pictures (:func:`inverse_pictures`) in ``folder``, each
    name preceded by ``prefix``.

    ``result``: an :class:`inverse.InverseResult` or :class:`inverse.DirectorResult`
    (``lam_cells``, ``ws_cells``, ``flat_positions``, optional ``psi_cells``,
    ``ws_cells_1pt``); ``mesh``: the target mesh the result was solved on (``target.mesh``);
    ``title(what)`` makes each figure's title from what it shows (default: ``what``, e.g.
    :func:`figure_title` with the scene's parameters); ``lam_clim``, ``ws_clim`` (log10) fix
    colour ranges shared across a family (default: the robust percentiles). Collective (every
    rank calls it); returns the names written."""
    title = title or (lambda what: what)
    folder = Path(folder)
    pics = inverse_pictures(result, mesh, prefix, lam_clim, ws_clim)
    for p in pics:
        surface_png(folder / p.name, mesh, p.values, positions=p.positions, title=title(p.what),
                    scalar_name=p.scalar_name, view=p.view, cmap=p.cmap, clim=p.clim)
    return [p.name for p in pics]


def line_plot(path, curves, xlabel="", ylabel="", title="", logx=False, logy=False,
              markers=False):
    """``curves``: list of (x, y, label). Written by rank 0 only."""
    if MPI.COMM_WORLD.rank != 0:
        return None
    import matplotlib  # (here: optional for the numerics)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (here: optional for the numerics)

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
    return _save(fig, path)


def distance_to_target_png(path, triangles, target, shapes, title=""):
    """The target beside shapes of the same nodes, each coloured by its node distance to the
    target relative to the target's size, on its own colour scale: ``triangles`` (m, 3) into
    the nodes, ``target`` (n, 3), ``shapes`` {panel title: positions (n, 3), already aligned
    onto the target}. Three-dimensional matplotlib panels; rank 0 writes, returns the path."""
    if MPI.COMM_WORLD.rank != 0:
        return None
    import matplotlib  # (here: optional for the numerics)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (here: optional for the numerics)
    from matplotlib.tri import Triangulation  # (here: optional for the numerics)

    T = np.asarray(target, float)
    tri = np.asarray(triangles, dtype=np.int64)
    size = float(np.ptp(T, axis=0).max())
    panels = [("target", T, None)] + [(k, np.asarray(P, float), None) for k, P in shapes.items()]
    fig = plt.figure(figsize=(5 * len(panels), 5.2))
    for i, (name, P, _) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        dist = np.linalg.norm(P - T, axis=1) / size
        surf = ax.plot_trisurf(Triangulation(P[:, 0], P[:, 1], tri), P[:, 2], cmap="viridis",
                               linewidth=0, antialiased=False, vmin=0,
                               vmax=max(float(dist.max()), 1e-300))
        surf.set_array(dist[tri].mean(axis=1))
        if i:
            fig.colorbar(surf, ax=ax, shrink=0.5, label="distance to the target / size")
            name = f"{name}\nRMS {np.sqrt(np.mean(dist ** 2)):.2e} of the size"
        ax.set_title(name, fontsize=10)
        ax.set_box_aspect(np.ptp(T, axis=0))
        ax.set_axis_off()
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def grid_png(path, xs, ys, V, title="", label="", cmap="viridis", robust=ROBUST):
    """A field sampled on a regular grid (V (ny, nx), NaN off the sheet) as a raster PNG with
    a colour bar named ``label``; colours span the ``robust`` percentiles (None: min–max),
    the clipped values shown by the colour bar's arrows and counted in the title. Rank 0."""
    import matplotlib  # (here: optional for the numerics)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (here: optional for the numerics)

    V = np.asarray(V, float)
    lim = robust_limits(V, robust) if robust is not None else None
    vmin, vmax, extend = None, None, "neither"
    if lim is not None:
        vmin, vmax = lim[:2]
        extend = {(False, False): "neither", (True, False): "min", (False, True): "max",
                  (True, True): "both"}[(lim[2] > 0, lim[3] > 0)]
        title = (title + "\n" if title else "") + clip_note(lim, robust, "points", "arrows")
    fig, ax = plt.subplots(figsize=(6.2, 5.6))
    step = xs[1] - xs[0] if len(xs) > 1 else 1.0
    cm = matplotlib.colormaps[cmap].copy()
    cm.set_over("red")
    cm.set_under("blue")
    im = ax.imshow(np.ma.masked_invalid(V), origin="lower", cmap=cm, vmin=vmin, vmax=vmax,
                   extent=(xs[0] - step / 2, xs[-1] + step / 2, ys[0] - step / 2,
                           ys[-1] + step / 2))
    fig.colorbar(im, ax=ax, label=label, extend=extend)
    ax.set(xlabel="x", ylabel="y")
    ax.set_title(title, fontsize=8.5)
    return _save(fig, path)


def _save(fig, path) -> Path:
    """Lay out, write (creating the folder) and close a matplotlib figure."""
    import matplotlib.pyplot as plt  # (here: optional for the numerics)

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
