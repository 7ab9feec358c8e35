r"""Encoded Gauss curvature of the programmed metric ā, on the flat sheet (paper Sec 2).

ā = λ² n⊗n + λ^(-2ν) n⊥⊗n⊥ (eq. nematic metric) is a Riemannian metric on the flat domain; its
Gauss curvature K is the curvature every activated surface must carry where it is stretch-free.
Nothing here needs a simulation: K is computed from ā alone, in three independent ways.

1. Pointwise, any ā (:func:`metric_K`): the Brioschi formula for ā = E dx² + 2F dx dy + G dy²,

       K = (det M₁ − det M₂) / (EG − F²)²,
       M₁ = [[−E_yy/2 + F_xy − G_xx/2, E_x/2, F_x − E_y/2],
             [F_y − G_x/2,             E,     F        ],
             [G_y/2,                   F,     G        ]],
       M₂ = [[0, E_y/2, G_x/2], [E_y/2, E, F], [G_x/2, F, G]],

   with the derivatives of the numpy ā by 4th-order central differences on a 5x5 stencil of
   step h (truncation O(h⁴), round-off O(ε/h²); h = 2e-3 gives ~1e-9).

2. Closed forms, derived with Cartan's moving frame (derivation in docs/curvature.md).
   Uniform λ, any ψ (:func:`director_factor`, :func:`K_uniform`):

       K = (λ^(2ν) − λ^(-2)) Φ[ψ],   Φ = ¼ (∂x² − ∂y²) cos 2ψ + ½ ∂x∂y sin 2ψ,

   a λ-factor times a director factor (Aharoni et al. 2014, Mostajeran 2015; their factor
   (λ^(-2ν) − λ²) is ours with λ → 1/λ). ψ = ψ(x): Φ = ¼ (cos 2ψ)''. Isotropic ν = −1,
   ā = λ² I (:func:`K_conformal`): K = −Δ(ln λ)/λ². Both are checked against (1) in the tests.

3. Discrete, on a triangle mesh (:func:`mesh_K`): every edge gets its *programmed* length
   ℓ_e² = e·ā(m_e)·e (m_e the midpoint; or ā averaged over the edge's cells for per-cell data),
   every triangle the angles of the Euclidean triangle with those lengths (law of cosines), and
   every interior vertex v the angle deficit δ_v = 2π − Σ angles (Regge calculus), with
   K_v = δ_v / (A_v/3), A_v the programmed areas (Heron) of the triangles at v. δ_v is an
   integrated curvature: a sum of δ_v over a patch converges to ∫K dA (plus any concentrated
   curvature inside it) as h → 0; K_v itself is noisy on unstructured meshes (docs/curvature.md).

Concentrated curvature at a defect (:func:`loop_curvature`): Gauss–Bonnet on a small circle,
Ω = 2π − ∮ κ_g ds, κ_g from the Christoffel symbols of ā. For an axisymmetric director
ψ = θ + α(r) it tends to the closed form
(:func:`defect_curvature`) 2π(1 − Q₀/λ^(1−ν)), Q₀ = λ² sin²α₀ + λ^(-2ν) cos²α₀, α₀ = α(0⁺):
the defect is a cone apex of total angle 2π ā_θθ/(r √det ā); azimuthal (α₀ = π/2):
2π(1 − λ^(1+ν)) = 2π(1 − sin β), the cone of Sec 2.

Spherical designs (Fig 2b): :func:`sphere_defect_director` (Problem I for a sphere, a +1
defect) and :func:`sphere_smooth_director` (ψ = arcsin(x/x_max), smooth, varying along x only).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import compat, directors, plotting, revolution
from .errors import InputError
from .metric import abar, check_lam, check_nu


class CurvatureError(InputError):
    """Bad input to an encoded-curvature computation."""


# ----------------------------------------------------------------------------- pointwise
def brioschi(E, F, G, Ex, Ey, Fx, Fy, Gx, Gy, Eyy, Fxy, Gxx):
    """Gauss curvature of E dx² + 2F dx dy + G dy² from the metric and its derivatives
    (Brioschi's formula; any shapes that broadcast)."""
    a11 = -0.5 * Eyy + Fxy - 0.5 * Gxx
    a12, a13 = 0.5 * Ex, Fx - 0.5 * Ey
    a21, a31 = Fy - 0.5 * Gx, 0.5 * Gy
    det1 = (a11 * (E * G - F * F) - a12 * (a21 * G - F * a31) + a13 * (a21 * F - E * a31))
    b12, b13 = 0.5 * Ey, 0.5 * Gx
    det2 = -b12 * (b12 * G - F * b13) + b13 * (b12 * F - E * b13)
    return (det1 - det2) / (E * G - F * F) ** 2


_D1 = np.array([1.0, -8.0, 0.0, 8.0, -1.0]) / 12.0  # f' h, offsets −2..2, 4th order
_D2 = np.array([-1.0, 16.0, -30.0, 16.0, -1.0]) / 12.0  # f'' h², 4th order


def _stencil(f, xy, h):
    """f at xy + h(i, j), i, j = −2..2: array (5, 5, n, ...) (first index i along x)."""
    xy = np.atleast_2d(np.asarray(xy, float))
    off = np.arange(-2, 3) * h
    pts = xy[None, None] + np.stack(np.meshgrid(off, off, indexing="ij"), -1)[:, :, None]
    vals = np.asarray(f(pts.reshape(-1, 2)))
    return vals.reshape((5, 5, len(xy)) + vals.shape[1:])


def _derivatives(S, h):
    """(f, f_x, f_y, f_xx, f_xy, f_yy) from a (5, 5, ...) stencil."""
    c = S[2, 2]
    fx = np.tensordot(_D1, S[:, 2], 1) / h
    fy = np.tensordot(_D1, S[2, :], 1) / h
    fxx = np.tensordot(_D2, S[:, 2], 1) / h**2
    fyy = np.tensordot(_D2, S[2, :], 1) / h**2
    fxy = np.tensordot(_D1, np.tensordot(_D1, S, axes=([0], [1])), 1) / h**2
    return c, fx, fy, fxx, fxy, fyy


def metric_K(metric: Callable, xy, h: float = 2e-3) -> np.ndarray:
    """K of a metric field ``metric(xy) -> (n, 2, 2)`` at points ``xy`` (n, 2): Brioschi with
    4th-order central differences of step ``h`` (the metric must be smooth within 2h√2)."""
    if not h > 0:
        raise CurvatureError(f"finite-difference step h must be > 0; got {h!r}")
    S = _stencil(metric, xy, h)
    E, Ex, Ey, _, _, Eyy = _derivatives(S[..., 0, 0], h)
    F, Fx, Fy, _, Fxy, _ = _derivatives(S[..., 0, 1], h)
    G, Gx, Gy, Gxx, _, _ = _derivatives(S[..., 1, 1], h)
    return brioschi(E, F, G, Ex, Ey, Fx, Fy, Gx, Gy, Eyy, Fxy, Gxx)


def _lam_at(lam, xy, what="λ"):
    if callable(lam):
        return check_lam(np.asarray(lam(np.asarray(xy, float)), float), what)
    arr = np.asarray(lam, float)
    if arr.ndim != 0:
        raise CurvatureError("a pointwise λ must be a number or a callable λ(xy); per-cell "
                             f"values (here {arr.size}) only work with mesh_K(..., at='cells')")
    return check_lam(np.full(len(xy), float(arr)), what)


def encoded_metric(director, lam, nu) -> Callable:
    """ā(xy) (n, 2, 2) of a director with a formula, λ a number or a callable λ(xy)."""
    nu = check_nu(nu)

    def metric(xy):
        return abar(director.psi(xy), _lam_at(lam, xy), nu)
    return metric


def encoded_K(director, lam, nu, xy, h: float = 2e-3) -> np.ndarray:
    """Encoded Gauss curvature of ā(ψ, λ, ν) at points ``xy`` (n, 2), from the metric alone
    (:func:`metric_K`)."""
    return metric_K(encoded_metric(director, lam, nu), xy, h)


def lambda_factor(lam, nu):
    """λ^(2ν) − λ^(-2): the λ-dependence of K for uniform λ (0 at λ = 1 and for ν = −1)."""
    return lam ** (2 * nu) - lam ** (-2.0)


def director_factor(director, xy, h: float = 2e-3) -> np.ndarray:
    """Φ = ¼ (∂x² − ∂y²) cos 2ψ + ½ ∂x∂y sin 2ψ at ``xy`` (central differences of cos 2ψ and
    sin 2ψ, which are smooth across the 2π branch cut of ψ)."""
    S = _stencil(lambda p: np.stack([np.cos(2 * director.psi(p)), np.sin(2 * director.psi(p))],
                                    -1), xy, h)
    _, _, _, cxx, _, cyy = _derivatives(S[..., 0], h)
    _, _, _, _, sxy, _ = _derivatives(S[..., 1], h)
    return 0.25 * (cxx - cyy) + 0.5 * sxy


def K_uniform(director, lam: float, nu, xy, h: float = 2e-3) -> np.ndarray:
    """K = (λ^(2ν) − λ^(-2)) Φ[ψ] for uniform λ (closed form, docs/curvature.md)."""
    lam = float(check_lam(lam))
    return lambda_factor(lam, check_nu(nu)) * director_factor(director, xy, h)


def K_conformal(lam: Callable, xy, h: float = 2e-3) -> np.ndarray:
    """K = −Δ(ln λ)/λ² of the isotropic metric ā = λ² I (ν = −1), λ a callable λ(xy)."""
    S = _stencil(lambda p: np.log(_lam_at(lam, p)), xy, h)
    c, _, _, fxx, _, fyy = _derivatives(S, h)
    return -(fxx + fyy) * np.exp(-2 * c)


def defect_curvature(alpha0, lam, nu):
    """Concentrated curvature 2π(1 − Q₀/λ^(1−ν)) of a +1 defect ψ = θ + α(r) with α(0⁺) = α₀,
    Q₀ = λ² sin²α₀ + λ^(-2ν) cos²α₀, at uniform λ near the defect (derivation in the module
    docstring). Azimuthal α₀ = π/2: 2π(1 − λ^(1+ν))."""
    nu = check_nu(nu)
    lam = check_lam(lam)
    s2 = np.sin(alpha0) ** 2
    Q0 = lam**2 * s2 + lam ** (-2 * nu) * (1 - s2)
    return 2 * math.pi * (1 - Q0 / lam ** (1 - nu))


def _angles(l0, l1, l2):
    """Angles (opposite to edges l0, l1, l2) of Euclidean triangles with these side lengths."""
    def ang(a, b, c):  # angle opposite a
        return np.arccos(np.clip((b * b + c * c - a * a) / (2 * b * c), -1.0, 1.0))
    return ang(l0, l1, l2), ang(l1, l2, l0), ang(l2, l0, l1)


def _length(metric_vals, e):
    return np.sqrt(np.einsum("ni,nij,nj->n", e, metric_vals, e))


def loop_curvature(director, lam, nu, center=(0.0, 0.0), radius: float = 1e-4,
                   n: int = 256, h: float | None = None) -> float:
    """Concentrated curvature inside a small circle C (radius ε = ``radius`` about ``center``)
    by Gauss–Bonnet: Ω = 2π − ∮_C κ_g ds (− ∫ K dA over the disk, O(ε²), neglected).

    κ_g ds = √det ā (v¹A² − v²A¹)/|v|²_ā dt on γ(t) = c + ε(cos t, sin t), v = γ', A^k =
    γ''^k + Γ^k_ij v^i v^j, Christoffel symbols Γ from 4th-order differences of ā (step
    ``h``, default ε/20); the periodic trapezoid rule with ``n`` points is spectrally accurate.
    (A fan of thin programmed triangles at the defect is *not* a valid alternative: straight
    spokes through the singular point are not ā-geodesics unless the defect is untwisted.)
    """
    eps = float(radius)
    h = eps / 20 if h is None else float(h)
    metric = encoded_metric(director, lam, nu)
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    c = np.asarray(center, float)
    pts = c + eps * np.column_stack([np.cos(t), np.sin(t)])
    v = eps * np.column_stack([-np.sin(t), np.cos(t)])
    acc = -eps * np.column_stack([np.cos(t), np.sin(t)])
    g = metric(pts)
    dg = np.stack([sum(w * metric(pts + (k - 2) * h * np.eye(2)[i]) for k, w in enumerate(_D1)
                       if w) / h for i in range(2)], 1)  # dg[:, i, l, j] = ∂_i g_lj
    gi = np.linalg.inv(g)
    # Γ^k_ij = ½ g^kl (∂_i g_lj + ∂_j g_li − ∂_l g_ij)
    T = dg.transpose(0, 2, 1, 3) + dg.transpose(0, 2, 3, 1) - dg  # T[:, l, i, j]
    Gam = 0.5 * np.einsum("nkl,nlij->nkij", gi, T)
    A = acc + np.einsum("nkij,ni,nj->nk", Gam, v, v)
    det = np.linalg.det(g)
    speed2 = np.einsum("ni,nij,nj->n", v, g, v)
    kds = np.sqrt(det) * (v[:, 0] * A[:, 1] - v[:, 1] * A[:, 0]) / speed2
    return float(2 * math.pi - kds.sum() * (2 * math.pi / n))


# ----------------------------------------------------------------------------- on a mesh
@dataclass
class MeshCurvature:
    """Angle-deficit curvature of ā on a flat triangle mesh (:func:`mesh_K`).

    ``points`` (n_v, 2), ``cells`` (n_c, 3) (one global, deduplicated copy on every rank);
    ``deficit`` δ_v = 2π − Σ programmed angles (NaN on the boundary, where it is geodesic
    curvature); ``area`` A_v/3; ``K`` = δ_v/(A_v/3), NaN on the boundary and on
    ``defect_ring`` (the defect vertex and its 1-ring); ``defect_deficit`` the concentrated
    curvature (see :func:`mesh_K`); ``cell_K`` the mean of
    a cell's finite vertex K (for pictures); ``lengths`` per edge, ``edges`` (n_e, 2).
    """

    points: np.ndarray
    cells: np.ndarray
    edges: np.ndarray
    lengths: np.ndarray
    deficit: np.ndarray
    area: np.ndarray
    K: np.ndarray
    cell_K: np.ndarray
    boundary: np.ndarray
    defect_vertex: int | None = None
    defect_deficit: float = float("nan")
    defect_ring: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def interior(self, margin: float = 0.0, center=(0.0, 0.0), exclude_radius: float = 0.0):
        """Mask of vertices with a finite K, farther than ``margin`` from the boundary vertices
        and than ``exclude_radius`` from ``center``."""
        ok = np.isfinite(self.K)
        if margin > 0:
            d = cKDTree(self.points[self.boundary]).query(self.points)[0]
            ok &= d > margin
        if exclude_radius > 0:
            ok &= np.hypot(*(self.points - np.asarray(center)).T) > exclude_radius
        return ok

    def total(self, radius: float, center=(0.0, 0.0)) -> float:
        """Σ δ_v over interior vertices within ``radius`` of ``center`` (integrated curvature,
        the defect's included): → ∫K dA + concentrated curvature as h → 0."""
        near = np.hypot(*(self.points - np.asarray(center)).T) < radius
        return float(np.nansum(np.where(near & ~self.boundary, self.deficit, 0.0)))

    def smoothed(self, radius: float) -> np.ndarray:
        """Patch-averaged K per vertex: Σ δ_w / Σ A_w/3 over vertices w with a finite K within
        ``radius`` (a few h) of v: the vertex noise of K_v averages out (NaN where none)."""
        ok = np.isfinite(self.K)
        tree = cKDTree(self.points[ok])
        d_ok, a_ok = self.deficit[ok], self.area[ok]
        out = np.full(len(self.points), np.nan)
        for v, nb in enumerate(tree.query_ball_point(self.points, radius)):
            if nb:
                out[v] = d_ok[nb].sum() / a_ok[nb].sum()
        out[~ok] = np.nan
        return out

    def summary(self) -> dict:
        ok = np.isfinite(self.K)
        return {"n_vertices": len(self.points), "n_cells": len(self.cells),
                "K_mean": float(np.sum(self.deficit[ok]) / np.sum(self.area[ok])),
                "K_min": float(np.min(self.K[ok])), "K_max": float(np.max(self.K[ok])),
                "defect_deficit": self.defect_deficit, **self.info}


def mesh_arrays(mesh):
    """(points (n_v, 2), cells (n_c, 3), owned_cell_index (n_c,) or None) of a dolfinx mesh,
    gathered from all ranks with shared vertices merged (by coordinates), the same on every
    rank. ``owned_cell_index[k]`` is the rank-local index of cell k on this rank, or −1."""
    comm = mesh.comm
    nodes = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
    tri = mesh.geometry.x[nodes][:, :, :2]
    parts = comm.allgather(tri)
    P = np.concatenate(parts).reshape(-1, 2)
    key = np.round(P / max(np.abs(P).max(), 1e-300), 11)
    pts_u, inv = np.unique(key, axis=0, return_inverse=True)
    points = np.zeros((len(pts_u), 2))
    points[inv.ravel()] = P
    cells = inv.reshape(-1, 3)
    start = sum(len(p) for p in parts[: comm.rank])
    return points, cells, (start, start + len(tri))


def mesh_K(mesh_or_arrays, director, lam, nu, at: str = "midpoint",
           defect=None, defect_radius: float | None = None) -> MeshCurvature:
    """Angle-deficit Gauss curvature of ā(ψ, λ, ν) with programmed edge lengths (Regge).

    ``mesh_or_arrays``: a dolfinx mesh (gathered with :func:`mesh_arrays`) or (points, cells).
    ``at="midpoint"``: ℓ_e² = e·ā(m_e)·e with ψ from the director's formula and λ a number or a
    callable λ(xy). ``at="cells"``: ā per cell at its centroid (or from per-cell ψ, λ arrays:
    a ``directors.from_cells`` director, λ an array over the gathered cells), averaged over the
    (one or two) cells of each edge. ``defect``: a point (e.g. (0, 0)), a mesh vertex; its
    concentrated curvature ``defect_deficit`` = Σ δ over r < ``defect_radius`` (default ¼ of the
    distance to the boundary; keep it fixed as h → 0) minus the smooth part; K is NaN on its
    1-ring and contaminated by O((h/r)²) near it.
    """
    nu = check_nu(nu)
    if hasattr(mesh_or_arrays, "geometry"):
        points, cells, _ = mesh_arrays(mesh_or_arrays)
    else:
        points, cells = (np.asarray(a) for a in mesh_or_arrays)
        points = points[:, :2].astype(float)
    n_v = len(points)
    # edges: sorted vertex pairs; cell k has edge opposite vertex j: (j+1, j+2)
    local = np.stack([cells[:, [1, 2]], cells[:, [2, 0]], cells[:, [0, 1]]], 1)  # (n_c, 3, 2)
    flat = np.sort(local.reshape(-1, 2), axis=1)
    edges, e_of = np.unique(flat, axis=0, return_inverse=True)
    e_of = e_of.reshape(-1, 3)
    count = np.bincount(e_of.ravel(), minlength=len(edges))
    vec = points[edges[:, 1]] - points[edges[:, 0]]
    if at == "midpoint":
        A = abar(director.psi(0.5 * (points[edges[:, 0]] + points[edges[:, 1]])),
                 _lam_at(lam, 0.5 * (points[edges[:, 0]] + points[edges[:, 1]])), nu)
    elif at == "cells":
        cen = points[cells].mean(1)
        psi = (np.asarray(director.cell_values, float)
               if getattr(director, "cell_values", None) is not None else director.psi(cen))
        if psi.shape != (len(cells),):
            raise CurvatureError(f"per-cell ψ has {psi.size} values; the mesh has "
                                 f"{len(cells)} cells")
        lam_c = lam(cen) if callable(lam) else np.broadcast_to(np.asarray(lam, float),
                                                               (len(cells),))
        if np.shape(lam_c) != (len(cells),):
            raise CurvatureError(f"per-cell λ has {np.size(lam_c)} values; the mesh has "
                                 f"{len(cells)} cells (in mesh_arrays order)")
        Ac = abar(psi, check_lam(lam_c), nu)
        A = np.zeros((len(edges), 2, 2))
        np.add.at(A, e_of.ravel(), np.repeat(Ac, 3, axis=0))
        A /= count[:, None, None]
    else:
        raise CurvatureError(f"at must be 'midpoint' or 'cells'; got {at!r}")
    L = _length(A, vec)
    Lc = L[e_of]  # (n_c, 3): length of the edge opposite local vertex j
    a, b, c = Lc[:, 0], Lc[:, 1], Lc[:, 2]
    bad = (a >= b + c) | (b >= c + a) | (c >= a + b)
    if np.any(bad):
        raise CurvatureError(f"{np.count_nonzero(bad)} triangles violate the triangle "
                             "inequality in the programmed lengths (mesh too coarse for ā)")
    ang = np.stack(_angles(a, b, c), 1)
    s = 0.5 * (a + b + c)
    area_c = np.sqrt(s * (s - a) * (s - b) * (s - c))
    angle_sum = np.bincount(cells.ravel(), ang.ravel(), minlength=n_v)
    area_v = np.bincount(cells.ravel(), np.repeat(area_c / 3, 3), minlength=n_v)
    boundary = np.zeros(n_v, bool)
    boundary[edges[count == 1].ravel()] = True
    deficit = np.where(boundary, np.nan, 2 * math.pi - angle_sum)
    K = deficit / area_v
    dv, dd, ring = None, float("nan"), np.zeros(n_v, bool)
    if defect is not None:
        dist = np.hypot(*(points - np.asarray(defect, float)).T)
        dv = int(np.argmin(dist))
        if dist[dv] > 1e-9 * max(1.0, np.abs(points).max()):
            raise CurvatureError(f"no mesh vertex at the defect {tuple(defect)} (nearest "
                                 f"{dist[dv]:.3g} away); mesh with a node there")
        # The fan triangles at the defect have wrong angles (straight spokes through the
        # singular point), and so, decaying like (h/r)², have the triangles near it: the
        # near-defect errors are scale invariant (the same in every ring for any h). Each is
        # still a triangle, so Σ δ over a disk of *fixed* radius ρ is right up to the patch's
        # boundary angles (→ exact as h → 0): Ω = Σ_{r<ρ} δ − K̄ A(r<ρ), K̄ from ρ ≤ r < 1.5ρ.
        ring[np.unique(cells[np.any(cells == dv, axis=1)])] = True
        inner = ~boundary & np.isfinite(deficit)
        if defect_radius is None:
            defect_radius = 0.25 * dist[boundary].min()
        disk_ = inner & (dist < defect_radius)
        ann = inner & ~ring & (dist >= defect_radius) & (dist < 1.5 * defect_radius)
        if np.any(ring & boundary) or not np.any(ann):
            raise CurvatureError("the defect's disk touches the boundary or has no vertices "
                                 "around it; refine the mesh or give a smaller defect_radius")
        K_ann = deficit[ann].sum() / area_v[ann].sum()
        dd = float(deficit[disk_].sum() - K_ann * area_v[disk_].sum())
        K[ring] = np.nan
    Kc = K[cells]
    n_fin = np.isfinite(Kc).sum(1)
    cell_K = np.where(n_fin > 0, np.nansum(Kc, 1) / np.maximum(n_fin, 1), np.nan)
    h = float(np.mean(np.linalg.norm(vec, axis=1)))
    return MeshCurvature(points, cells, edges, L, deficit, area_v, K, cell_K, boundary, dv, dd,
                         ring, {"h_mean_edge": h, "at": at})


def heat_map_png(path, mesh, values, title="", scalar_name="K", clim=None, cmap="coolwarm"):
    """Per-cell values (in :func:`mesh_arrays` order, e.g. ``MeshCurvature.cell_K``) drawn on the
    flat domain (view "xy"). NaN cells (no finite vertex K) are drawn at the mean."""
    _, cells, (lo, hi) = mesh_arrays(mesh)
    v = np.asarray(values, float)[lo:hi]
    if np.isnan(v).any():
        v = np.where(np.isnan(v), np.nanmean(np.asarray(values, float)), v)
    return plotting.surface_png(path, mesh, v, title=title, scalar_name=scalar_name,
                                cmap=cmap, clim=clim, view="xy")


# ----------------------------------------------------------------------------- spheres
def sphere_z_prime(R: float) -> Callable:
    """z'(ρ) = ρ/√(R² − ρ²) of the cap z = R − √(R² − ρ²) of the sphere of radius R."""
    if not R > 0:
        raise CurvatureError(f"sphere radius R must be > 0; got {R!r}")

    def z_prime(rho):
        rho = np.asarray(rho, float)
        if np.any(rho >= R):
            return np.full_like(rho, np.nan)
        return rho / np.sqrt(R**2 - rho**2)
    return z_prime


def sphere_defect_director(R: float, Lambda: float, nu: float):
    """Fig 2b (left): the circularly symmetric +1 defect director α(r) that becomes a cap of the
    sphere of radius R at uniform λ = Λ (Problem I, ``revolution.design_director`` with the
    sphere's z(ρ)). Returns the RevolutionDirector (``.r_max``, ``.alpha``, ``.director()``)."""
    return revolution.design_director(sphere_z_prime(R), Lambda, nu, r_end=4.0 * R,
                                      name=f"sphere R={R:g}")


def sphere_smooth_x_max(R: float, Lambda: float, nu: float) -> float:
    """x_max = R √(Λ^(-2) − Λ^(2ν)) of :func:`sphere_smooth_director`."""
    nu = check_nu(nu)
    g = -lambda_factor(float(Lambda), nu)
    if not g > 0:
        raise CurvatureError(f"ψ(x) = arcsin(x/x_max) encodes K > 0 only when "
                             f"Λ^(-2) > Λ^(2ν); got Λ = {Lambda}, ν = {nu} (factor {-g:.4g})")
    return R * math.sqrt(g)


def sphere_smooth_director(R: float, Lambda: float, nu: float) -> directors.Director:
    """Fig 2b (right): a smooth director ψ = arcsin(x/x_max), x_max = R√(Λ^(-2) − Λ^(2ν)),
    encoding K = 1/R² at uniform λ = Λ (defined for |x| < x_max).

    Derivation: ψ = ψ(x) gives Φ = ¼ (cos 2ψ)'' and K = (Λ^(2ν) − Λ^(-2)) Φ; K = 1/R² const
    makes cos 2ψ quadratic, cos 2ψ = 1 − 2x²/x_max² with ψ(0) = 0 and ψ'(0) > 0 chosen, i.e.
    sin²ψ = x²/x_max². At any other uniform λ it encodes K(λ) = (λ^(2ν) − λ^(-2)) /
    (Λ^(2ν) − Λ^(-2)) / R²: spheres of radius R/√(that ratio) along the path.
    """
    x_max = sphere_smooth_x_max(R, Lambda, nu)

    def formula(x, y, lib):
        return (np.arcsin if lib is np else lib.asin)(x / x_max) + 0 * y

    def undefined(x, y):
        return np.abs(x) >= x_max

    return directors.Director("sphere_smooth", formula, undefined, f"for |x| < x_max = "
                              f"{x_max:.6g}", ("ty",), {"R": R, "Lambda": Lambda, "nu": nu,
                                                        "x_max": x_max})


def sphere_radius_along_path(lam, R: float, Lambda: float, nu: float):
    """Radius R(λ) = R √((Λ^(2ν) − Λ^(-2))/(λ^(2ν) − λ^(-2))) of the sphere with the K encoded
    at uniform λ by either spherical design (away from the defect); ∞ at λ = 1."""
    nu = check_nu(nu)
    lam = np.asarray(lam, float)
    with np.errstate(divide="ignore"):
        return R * np.sqrt(lambda_factor(float(Lambda), nu) / lambda_factor(lam, nu))


def tip_semi_angle(alpha0: float, lam, nu):
    """Semi-angle β_tip of the cone tangent at a +1 defect: sin β_tip = Q₀/λ^(1−ν) (the total
    angle/2π of :func:`defect_curvature`); π/2 (no tip) at λ = 1 and, for the sphere design,
    at λ = Λ. NaN where Q₀/λ^(1−ν) > 1 (an excess angle: no cone)."""
    nu = check_nu(nu)
    s = 1 - defect_curvature(alpha0, lam, nu) / (2 * math.pi)
    with np.errstate(invalid="ignore"):
        return np.where(s <= 1 + 1e-15, np.arcsin(np.minimum(s, 1.0)), np.nan)


__all__ = ["brioschi", "metric_K", "encoded_metric", "encoded_K", "lambda_factor",
           "director_factor", "K_uniform", "K_conformal", "defect_curvature", "loop_curvature",
           "MeshCurvature", "mesh_arrays", "mesh_K", "heat_map_png", "sphere_z_prime",
           "sphere_defect_director", "sphere_smooth_x_max", "sphere_smooth_director",
           "sphere_radius_along_path", "tip_semi_angle", "CurvatureError"]
