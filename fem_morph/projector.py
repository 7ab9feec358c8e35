"""λ as a projector sees it: the per-cell activation of each kept state, rasterised in the lab.

When λ is set by light, the projector lights points of the lab, not material points: as the
sheet deforms, the pattern has to follow the material. For each state of an activation path
this module renders the λ of the cells onto the projector's image plane: an orthographic
projection along a lab axis, each pixel taking the λ of the surface nearest the projector
(a z-buffer over the triangles), NaN where no sheet is under the pixel.

Conventions (docs/projector.md):

- ``axis`` a = the unit vector from the sheet *towards* the projector ('z' — the default —,
  '-z', 'x', '+y', ... or any non-zero 3-vector, normalised). The projector sits at +∞ a and
  looks along −a; a point p has depth p·a, and the visible surface at a pixel is the one of
  **largest** p·a. Flipping the sign of the axis shows the other side.
- image-plane coordinates (u, v) = (p·û, p·v̂) with (û, v̂, a) right-handed (û × v̂ = a),
  û the normalised part of the lab x axis normal to a (of the lab y axis when |a_x| > 0.9).
  So 'z' → (x, y), '-z' → (x, −y), 'x' → (y, z), 'y' → (x, −z): the image as the projector
  sees it, not mirrored.
- ``extent`` = (u_min, u_max, v_min, v_max): the image rectangle, one for all frames (the lab
  frame, so the frames can be played). Default: the bounding square of every state's
  projection, enlarged by EXTENT_MARGIN. Pixel (i, j) of an n × n frame has its centre at
  u = u_min + (j + ½)(u_max − u_min)/n, v = v_min + (i + ½)(v_max − v_min)/n: row 0 is at
  v_min (``imshow(frame, origin="lower", extent=extent)``).
- a pixel takes the λ of the triangle whose projected footprint holds its centre and whose
  depth (linear over the triangle) there is largest; NaN off the sheet. Triangles seen
  edge-on have no footprint.

The core, :func:`rasterise`, works on plain arrays. :func:`frames_from_result` gathers an
:class:`~fem_morph.shell.ActivationResult` (owned nodes per rank) to rank 0 and rasterises
there; :func:`write_frames` also writes ``projector.npz`` and PNG frames.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from . import shell as _shell
from .errors import InputError
from .io import gather_rows

EXTENT_MARGIN = 0.02  # the default extent: the bounding square enlarged by this fraction
INSIDE_TOL = 1e-10  # barycentric tolerance: a centre on a shared edge is in both triangles
CHUNK = 2_000_000  # candidate (triangle, pixel) pairs rasterised at once (memory bound)
NPZ = "projector.npz"
FRAME_DIR = "projector"
GIF = "projector.gif"
PREVIEW = "projector_frames.png"
GIF_MS = 150  # ms per GIF frame


class ProjectorInputError(InputError):
    """Bad input to the projector rasteriser (n < 2, a zero axis, missing or NaN positions...)."""


# ----------------------------------------------------------------------------- geometry
_NAMED = {"x": 0, "y": 1, "z": 2}


def axis_vector(axis) -> np.ndarray:
    """The unit axis a (towards the projector) of 'x', 'y', 'z' (optionally signed, '-z') or a
    3-vector."""
    if isinstance(axis, str):
        s = axis.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        s = s.lstrip("+-")
        if s not in _NAMED:
            raise ProjectorInputError(f"axis must be 'x', 'y', 'z' (optionally '+'/'-') or a "
                                      f"3-vector; got {axis!r}")
        a = np.zeros(3)
        a[_NAMED[s]] = sign
        return a
    try:
        a = np.asarray(axis, float).reshape(-1)
    except (TypeError, ValueError):
        raise ProjectorInputError(f"axis must be 'x', 'y', 'z' or a 3-vector; got "
                                  f"{axis!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ProjectorInputError(f"axis must be a finite 3-vector; got {axis!r}")
    norm = float(np.linalg.norm(a))
    if not norm > 1e-300:
        raise ProjectorInputError("axis is the zero vector: it gives no direction to project "
                                  "along")
    return a / norm


def image_basis(axis) -> np.ndarray:
    """(3, 3) rows û, v̂, a: the image-plane directions and the axis (û × v̂ = a)."""
    a = axis_vector(axis)
    e = np.array([1.0, 0.0, 0.0]) if abs(a[0]) <= 0.9 else np.array([0.0, 1.0, 0.0])
    u = e - (e @ a) * a
    u /= np.linalg.norm(u)
    return np.array([u, np.cross(a, u), a])


def project(points, axis="z"):
    """(uv (N, 2), depth (N,)) of lab points (N, 3): image-plane coordinates and p·a."""
    B = image_basis(axis)
    q = np.asarray(points, float) @ B.T
    return q[:, :2], q[:, 2]


def pixel_centres(extent, n):
    """(us (n,), vs (n,)): the pixel-centre coordinates of an n × n frame over ``extent``."""
    u0, u1, v0, v1 = _check_extent(extent)
    n = _check_n(n)
    k = np.arange(n) + 0.5
    return u0 + k * (u1 - u0) / n, v0 + k * (v1 - v0) / n


def auto_extent(positions, axis="z", margin=EXTENT_MARGIN, triangles=None) -> np.ndarray:
    """The common extent of states ``positions`` ((S, N, 3) or a list of (N, 3)): the
    bounding square of all their projections (of the nodes of ``triangles`` if given),
    centred, its side enlarged by ``margin``."""
    P = _check_positions(positions)
    if triangles is not None:
        P = P[:, np.unique(np.asarray(triangles).ravel())]
    uv, _ = project(P.reshape(-1, 3), axis)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    side = float((hi - lo).max())
    if not side > 0:
        raise ProjectorInputError("the sheet projects to a single point along this axis: no "
                                  "extent to rasterise; give extent=(u_min, u_max, v_min, "
                                  "v_max)")
    c, h = 0.5 * (lo + hi), 0.5 * side * (1.0 + margin)
    return np.array([c[0] - h, c[0] + h, c[1] - h, c[1] + h])


# ----------------------------------------------------------------------------- checks
def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise ProjectorInputError(f"n (pixels per side) must be an integer ≥ 2; got {n!r}")
    if n < 2:
        raise ProjectorInputError(f"n (pixels per side) must be ≥ 2; got {n}")
    return int(n)


def _check_extent(extent) -> np.ndarray:
    try:
        e = np.asarray(extent, float).reshape(-1)
    except (TypeError, ValueError):
        raise ProjectorInputError(f"extent must be (u_min, u_max, v_min, v_max); got "
                                  f"{extent!r}") from None
    if e.shape != (4,) or not np.all(np.isfinite(e)) or not (e[1] > e[0] and e[3] > e[2]):
        raise ProjectorInputError("extent must be 4 finite numbers (u_min, u_max, v_min, v_max) "
                                  f"with u_max > u_min and v_max > v_min; got {extent!r}")
    return e


def _check_positions(positions) -> np.ndarray:
    if positions is None:
        raise ProjectorInputError("no positions: give one (N, 3) array of node positions per "
                                  "state")
    if isinstance(positions, np.ndarray):
        P = np.asarray(positions, float)
        if P.ndim == 2:
            P = P[None]
    else:
        states = list(positions)
        for k, p in enumerate(states):
            if p is None:
                raise ProjectorInputError(f"state {k} has no positions")
        if not states:
            raise ProjectorInputError("no states: give at least one (N, 3) array of positions")
        shapes = {np.shape(p) for p in states}
        if len(shapes) > 1:
            raise ProjectorInputError(f"the states' positions differ in shape: {sorted(shapes)}")
        P = np.asarray(states, float)
    if P.ndim != 3 or P.shape[0] == 0 or P.shape[1] == 0 or P.shape[2] != 3:
        raise ProjectorInputError("positions must be (states, nodes, 3) with at least one state "
                                  f"and one node; got shape {P.shape}")
    bad = ~np.all(np.isfinite(P), axis=(1, 2))
    if np.any(bad):
        raise ProjectorInputError(f"positions of state(s) {np.flatnonzero(bad).tolist()} are "
                                  "not finite (NaN or inf)")
    return P


def _check_triangles(triangles, n_nodes) -> np.ndarray:
    T = np.asarray(triangles)
    if T.ndim != 2 or T.shape[1] != 3 or T.shape[0] == 0:
        raise ProjectorInputError(f"triangles must be (M ≥ 1, 3) node indices; got shape "
                                  f"{T.shape}")
    if not np.issubdtype(T.dtype, np.integer):
        raise ProjectorInputError(f"triangles must be integer node indices; got {T.dtype}")
    if T.min() < 0 or T.max() >= n_nodes:
        raise ProjectorInputError(f"triangle node indices must lie in [0, {n_nodes}); got "
                                  f"[{T.min()}, {T.max()}]")
    return T.astype(np.int64)


def _check_lam(lam, n_states, n_cells) -> np.ndarray:
    if lam is None:
        raise ProjectorInputError("no λ: give one value per cell (or one number) per state")
    if isinstance(lam, np.ndarray) and lam.ndim < 2 or np.isscalar(lam):
        L = [np.asarray(lam, float)]  # one number or one per-cell array for every state
    else:
        L = [np.asarray(x, float) for x in lam]
    if len(L) == 1 and n_states > 1:
        L = L * n_states
    if len(L) != n_states:
        raise ProjectorInputError(f"λ is given for {len(L)} states; the positions have "
                                  f"{n_states}")
    out = np.empty((n_states, n_cells))
    for k, x in enumerate(L):
        if x.ndim == 0:
            out[k] = float(x)
        elif x.shape == (n_cells,):
            out[k] = x
        else:
            raise ProjectorInputError(f"λ of state {k} has shape {x.shape}; it must be one value "
                                      f"per cell ({n_cells},) or a number")
    if not np.all(np.isfinite(out)):
        raise ProjectorInputError("λ has non-finite values (NaN marks pixels off the sheet)")
    return out


# ----------------------------------------------------------------------------- the core
def _zbuffer(uv, depth, T, values, n, extent):
    """One frame: (n, n) values of the nearest triangle at each pixel centre, NaN elsewhere."""
    u0, u1, v0, v1 = extent
    du, dv = (u1 - u0) / n, (v1 - v0) / n
    A = uv[T]  # (M, 3, 2)
    D = depth[T]
    x0, y0 = A[:, 0, 0], A[:, 0, 1]
    ex1, ey1 = A[:, 1, 0] - x0, A[:, 1, 1] - y0
    ex2, ey2 = A[:, 2, 0] - x0, A[:, 2, 1] - y0
    det = ex1 * ey2 - ex2 * ey1
    scale = np.maximum(np.abs(ex1) + np.abs(ey1), np.abs(ex2) + np.abs(ey2))
    # pixel-centre index ranges of each projected bounding box (centres on its edge included)
    lo, hi = A.min(axis=1), A.max(axis=1)
    j0 = np.maximum(np.ceil((lo[:, 0] - u0) / du - 0.5 - 1e-9), 0).astype(np.int64)
    j1 = np.minimum(np.floor((hi[:, 0] - u0) / du - 0.5 + 1e-9), n - 1).astype(np.int64)
    i0 = np.maximum(np.ceil((lo[:, 1] - v0) / dv - 0.5 - 1e-9), 0).astype(np.int64)
    i1 = np.minimum(np.floor((hi[:, 1] - v0) / dv - 0.5 + 1e-9), n - 1).astype(np.int64)
    cw, ch = j1 - j0 + 1, i1 - i0 + 1
    size = np.where((cw > 0) & (ch > 0) & (np.abs(det) > 1e-14 * scale ** 2), cw * ch, 0)
    zbuf = np.full(n * n, -np.inf)
    out = np.full(n * n, np.nan)
    ends = np.cumsum(size)
    t_all = np.flatnonzero(size)
    start = 0
    while start < len(t_all):
        # a chunk of triangles whose candidate pixels fit in CHUNK
        base = ends[t_all[start]] - size[t_all[start]]
        stop = int(np.searchsorted(ends[t_all], base + CHUNK, side="right"))
        stop = max(stop, start + 1)
        tt = t_all[start:stop]
        start = stop
        s = size[tt]
        tri = np.repeat(tt, s)
        k = np.arange(int(s.sum())) - np.repeat(np.cumsum(s) - s, s)
        w = cw[tri]
        j = j0[tri] + k % w
        i = i0[tri] + k // w
        px = u0 + (j + 0.5) * du - x0[tri]
        py = v0 + (i + 0.5) * dv - y0[tri]
        dd = det[tri]
        l1 = (ey2[tri] * px - ex2[tri] * py) / dd
        l2 = (ex1[tri] * py - ey1[tri] * px) / dd
        l0 = 1.0 - l1 - l2
        inside = (l0 >= -INSIDE_TOL) & (l1 >= -INSIDE_TOL) & (l2 >= -INSIDE_TOL)
        tri, i, j = tri[inside], i[inside], j[inside]
        l0, l1, l2 = l0[inside], l1[inside], l2[inside]
        z = l0 * D[tri, 0] + l1 * D[tri, 1] + l2 * D[tri, 2]
        pix = i * n + j
        order = np.lexsort((-z, pix))  # per pixel nearest first; ties: lower triangle index
        ps = pix[order]
        first = order[np.r_[True, ps[1:] != ps[:-1]]] if len(ps) else order
        p, zf = pix[first], z[first]
        better = zf > zbuf[p]  # strict: an earlier chunk keeps a tie
        zbuf[p[better]] = zf[better]
        out[p[better]] = values[tri[first][better]]
    return out.reshape(n, n)


def rasterise(triangles, positions, lam, n, axis="z", extent=None):
    """λ as the projector sees it, per state: ``(frames (S, n, n), extent (4,))``.

    ``triangles`` (M, 3) node indices; ``positions`` the deformed nodes per state, (S, N, 3)
    or a list of S (N, 3) arrays; ``lam`` per state one value per cell (M,) or a number, as an
    (S, M) array or a list (a single number or (M,) array serves every state); ``n`` pixels
    per side (≥ 2); ``axis`` towards the projector ('z', '-z', 'x', ... or a 3-vector);
    ``extent`` (u_min, u_max, v_min, v_max) in image-plane coordinates, default
    :func:`auto_extent` of all the states (one for all frames). Conventions: module docstring.
    frames[k, i, j] is λ at the pixel centre (u_j, v_i) (:func:`pixel_centres`) of the surface
    nearest the projector in state k, NaN where no triangle covers it.
    """
    n = _check_n(n)
    B = image_basis(axis)
    P = _check_positions(positions)
    T = _check_triangles(triangles, P.shape[1])
    L = _check_lam(lam, P.shape[0], T.shape[0])
    E = auto_extent(P, B[2], triangles=T) if extent is None else _check_extent(extent)
    frames = np.empty((P.shape[0], n, n))
    for k in range(P.shape[0]):
        q = P[k] @ B.T
        frames[k] = _zbuffer(q[:, :2], q[:, 2], T, L[k], n, E)
    return frames, E


# ----------------------------------------------------------------------------- results (MPI)
def path_lambda(result, lam=None, lam_path=None):
    """λ(t) per owned cell of ``result.shell`` along the path that made ``result``, as
    :func:`fem_morph.shell.activate_path` sets it: ``lam_path(t, xy)`` at the cell centroids
    if given (e.g. ``transfer.path_from(...)["lam_path"]``), else 1 + t (λ − 1) with ``lam`` the
    final λ (a number, one value per owned cell, or a callable λ(xy)). Collective: call the
    returned function on every rank."""
    sh = _result_shell(result)
    if lam_path is not None:
        def lam_at(t):
            return _shell.cell_lambda(lambda xy: lam_path(t, xy), sh.centroids, sh.comm,
                                     f"λ(t = {t:.4g})")
        return lam_at
    if lam is None:
        raise ProjectorInputError("path_lambda needs the final λ (lam=...) or lam_path(t, xy)")
    L = _shell.cell_lambda(lam, sh.centroids, sh.comm)
    return lambda t: 1.0 + t * (L - 1.0)


def _result_shell(result):
    sh = getattr(result, "shell", None)
    if sh is None:
        raise ProjectorInputError("the result carries no shell (result.shell is None): its "
                                  "nodes and cells are unknown")
    return sh


def _raise_on_every_rank(comm, err):
    errs = [e for e in comm.allgather(err) if e]
    if errs:
        raise ProjectorInputError(errs[0])


def gather_states(result, lam_of_t, comm=None):
    """The kept states of ``result`` on rank 0: ``{"triangles" (M, 3), "positions" (S, N, 3),
    "lam" (S, M), "t" (S,)}`` (None on the other ranks). Nodes are numbered globally and
    cells sorted by flat centroid (x, then y), so the arrays do not depend on the number of
    ranks. ``lam_of_t``: as in :func:`write_frames`. A result without kept states gives its
    final state (t_reached). Collective."""

    sh = _result_shell(result)
    comm = sh.comm if comm is None else comm
    states = list(result.states) if result.states else [(result.t_reached, result.positions)]
    lam_fn = lam_of_t if callable(lam_of_t) else path_lambda(result, lam=lam_of_t)
    err = None
    for k, (_, p) in enumerate(states):
        if p is None or np.shape(p) != (sh.n_nodes, 3):
            err = (f"state {k} has no positions of the {sh.n_nodes} owned nodes on rank "
                   f"{comm.rank} (got {None if p is None else np.shape(p)})")
            break
    _raise_on_every_rank(comm, err)
    lams, err = [], None
    for t, _ in states:
        x = np.asarray(lam_fn(t), float)  # (collective for path_lambda: every rank calls)
        if x.ndim == 0:
            x = np.full(sh.n_cells, float(x))
        if x.shape != (sh.n_cells,) and err is None:
            err = (f"λ(t = {t:.4g}) has shape {x.shape} on rank {comm.rank}; it must be one "
                   f"value per owned cell ({sh.n_cells},) or a number")
        lams.append(x)
    _raise_on_every_rank(comm, err)
    imap = sh.V.dofmap.index_map
    G = gather_rows(comm, imap.local_range[0] + np.arange(sh.n_nodes))
    C = gather_rows(comm, np.asarray(imap.local_to_global(
        sh.cell_dofs[: sh.n_cells].ravel())).reshape(-1, 3))
    X = gather_rows(comm, sh.centroids)
    Ps = [gather_rows(comm, np.asarray(p, float)) for _, p in states]
    Ls = [gather_rows(comm, x) for x in lams]
    if comm.rank != 0:
        return None
    order = np.lexsort((X[:, 1], X[:, 0]))
    N = int(G.max()) + 1
    P = np.full((len(states), N, 3), np.nan)
    for k, p in enumerate(Ps):
        P[k, G] = p
    return {"triangles": C[order].astype(np.int64), "positions": P,
            "lam": np.array([x[order] for x in Ls]), "t": np.array([t for t, _ in states],
                                                                   float)}


def frames_from_result(result, lam_of_t, n, axis="z", extent=None, comm=None):
    """The projector frames of the kept states of an activation result:
    ``{"frames" (S, n, n), "extent" (4,), "t" (S,), "axis" (3,)}`` on rank 0, None on the
    others (collective). ``lam_of_t`` as in :func:`write_frames`."""
    g = gather_states(result, lam_of_t, comm)
    err, out = None, None
    if g is not None:
        try:
            frames, E = rasterise(g["triangles"], g["positions"], g["lam"], n, axis, extent)
            out = {"frames": frames, "extent": E, "t": g["t"], "axis": axis_vector(axis)}
        except ProjectorInputError as e:
            err = str(e)
    comm = _result_shell(result).comm if comm is None else comm
    _raise_on_every_rank(comm, err)
    return out


# ----------------------------------------------------------------------------- files
def colour_limits(frames):
    """(lo, hi) of the finite values of all frames (one colour scale for the whole movie)."""
    v = np.asarray(frames, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 0.0, 1.0
    lo, hi = float(v.min()), float(v.max())
    if not hi > lo:
        d = max(abs(lo), 1.0) * 1e-3
        lo, hi = lo - d, hi + d
    return lo, hi


def frame_rgb(frame, lo, hi, cmap="viridis") -> np.ndarray:
    """(n, n, 3) uint8 image of one frame as it is projected: row 0 at the top is v_max (the
    frame flipped), λ coloured by ``cmap`` over [lo, hi], black off the sheet."""
    import matplotlib  # (here: optional for the numerics)

    F = np.flipud(np.asarray(frame, float))
    rgb = matplotlib.colormaps[cmap](np.clip((F - lo) / (hi - lo), 0.0, 1.0))[..., :3]
    rgb[~np.isfinite(F)] = 0.0
    return np.round(255 * rgb).astype(np.uint8)


def save_frames(folder, frames, extent, t, axis="z", png=True, gif=True, preview=True,
                cmap="viridis") -> list[str]:
    """Write ``projector.npz`` (frames, extent, t, axis, basis) into ``folder``, and, with
    ``png``, one n × n PNG per frame (``projector/frame_000.png``, ...: pixels as projected,
    λ coloured on one scale for all frames, black off the sheet; stored uncompressed, 3n²
    bytes and a header, so a player reads them without inflating), ``projector.gif`` (if
    ``gif`` and pillow is importable) and ``projector_frames.png`` (up to six frames with
    axes and a colour bar, if ``preview``). Not collective (call on one rank). Returns the
    file names written, relative to ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    frames = np.asarray(frames, float)
    B = image_basis(axis)
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".npz")
    os.close(fd)
    np.savez(tmp, frames=frames, extent=np.asarray(extent, float), t=np.asarray(t, float),
             axis=B[2], basis=B[:2])
    os.replace(tmp, folder / NPZ)
    names = [NPZ]
    if not png:
        return names
    lo, hi = colour_limits(frames)
    imgs = [frame_rgb(f, lo, hi, cmap) for f in frames]
    (folder / FRAME_DIR).mkdir(exist_ok=True)
    try:
        from PIL import Image  # (here: optional for the numerics)
    except ImportError:
        Image = None
    for k, im in enumerate(imgs):
        nm = f"{FRAME_DIR}/frame_{k:03d}.png"
        if Image is not None:
            Image.fromarray(im).save(folder / nm, compress_level=0)
        else:
            import matplotlib.pyplot as plt  # (here: optional for the numerics)

            plt.imsave(folder / nm, im)
        names.append(nm)
    if gif and Image is not None and len(imgs) > 0:
        pil = [Image.fromarray(im) for im in imgs]
        pil[0].save(folder / GIF, save_all=True, append_images=pil[1:], duration=GIF_MS,
                    loop=0)
        names.append(GIF)
    if preview:
        _preview(folder / PREVIEW, frames, extent, t, B, lo, hi, cmap)
        names.append(PREVIEW)
    return names


def _axis_name(vec) -> str:
    for k, nm in enumerate("xyz"):
        if abs(abs(vec[k]) - 1.0) < 1e-12:
            return ("−" if vec[k] < 0 else "") + nm
    return "(" + ", ".join(f"{c:.3g}" for c in vec) + ")"


def _preview(path, frames, extent, t, B, lo, hi, cmap):
    import matplotlib  # (here: optional for the numerics)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (here: optional for the numerics)

    S = len(frames)
    pick = np.unique(np.round(np.linspace(0, S - 1, min(S, 6))).astype(int))
    cols = min(len(pick), 3)
    rows = int(np.ceil(len(pick) / cols))
    fig, axs = plt.subplots(rows, cols, figsize=(3.6 * cols + 1.2, 3.3 * rows + 0.4),
                            squeeze=False, layout="constrained")
    cm = matplotlib.colormaps[cmap].copy()
    cm.set_bad("black")
    im = None
    for ax, k in zip(axs.ravel(), pick):
        im = ax.imshow(np.ma.masked_invalid(frames[k]), origin="lower", extent=tuple(extent),
                       cmap=cm, vmin=lo, vmax=hi, interpolation="nearest")
        ax.set_title(f"frame {k}, t = {t[k]:.3g}", fontsize=9)
        ax.set_xlabel(f"u = p·{_axis_name(B[0])}", fontsize=8)
        ax.set_ylabel(f"v = p·{_axis_name(B[1])}", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axs.ravel()[len(pick):]:
        ax.axis("off")
    fig.colorbar(im, ax=axs.ravel().tolist(), label="λ (black: no sheet)")
    fig.suptitle(f"λ as seen by a projector along +{_axis_name(B[2])} "
                 f"({frames.shape[1]}×{frames.shape[2]} px)".replace("+−", "−"), fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_frames(folder, result, lam_of_t, n, axis="z", extent=None, png=True, gif=True,
                 comm=None) -> dict:
    """Rasterise the kept states of an activation ``result`` as the projector sees them and
    write them into ``folder``; collective, rank 0 writes.

    ``result``: an :class:`~fem_morph.shell.ActivationResult` with its ``shell`` (from
    ``shell.activate(..., keep_states=True)`` or ``activate_path``; without kept states its
    final state makes the one frame). ``lam_of_t``: λ along the path that made it — a
    callable t → λ per owned cell of ``result.shell`` (or a number), e.g.
    :func:`path_lambda` ``(result, lam, lam_path)``; or, not callable, the final λ of the
    default path 1 + t (λ − 1) (a number or one value per owned cell). Called once per state,
    on every rank. ``n`` pixels per side (≥ 2), ``axis`` towards the projector (default 'z'),
    ``extent`` (u_min, u_max, v_min, v_max) or None for the bounding square of all states.

    Writes ``projector.npz`` (``frames`` (S, n, n) λ with NaN off the sheet, ``extent`` (4,),
    ``t`` (S,), ``axis`` (3,), ``basis`` (2, 3): û and v̂) and with ``png`` the frames as PNGs
    (``projector/frame_000.png``...), ``projector.gif`` and ``projector_frames.png`` (see
    :func:`save_frames`). Returns, on every rank, ``{"files": [names relative to folder],
    "n": n, "n_frames": S, "axis": [3], "extent": [4], "t": [S], "lam_range": [lo, hi],
    "time_s": rasterising time}``. Raises :class:`ProjectorInputError` (on every rank) on bad
    input.
    """
    sh = _result_shell(result)
    comm = sh.comm if comm is None else comm
    n = _check_n(n)
    axis_vector(axis)
    if extent is not None:
        _check_extent(extent)
    t0 = time.perf_counter()
    out = frames_from_result(result, lam_of_t, n, axis, extent, comm)
    info, err = None, None
    if comm.rank == 0:
        dt = time.perf_counter() - t0
        try:
            files = save_frames(folder, out["frames"], out["extent"], out["t"], axis, png=png,
                                gif=gif)
        except OSError as e:
            err = f"writing the projector frames into {folder}: {e}"
        else:
            info = {"files": files, "n": n, "n_frames": int(len(out["t"])),
                    "axis": out["axis"].tolist(), "extent": out["extent"].tolist(),
                    "t": out["t"].tolist(), "lam_range": list(colour_limits(out["frames"])),
                    "time_s": dt}
    _raise_on_every_rank(comm, err)
    return comm.bcast(info, root=0)
