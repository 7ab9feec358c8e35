"""Shape analysis of activated sheets: rigid alignment, distances, fits, Gauss curvature.

Every function takes the points owned by this rank, (n_owned, 3), and is collective: sums
are allreduced (alignment, distances) or the points are allgathered (nonlinear fits), so each
rank gets the same answer as a serial run. Fits:

- cone: apex p, unit axis e, semi-angle β minimising Σ (|v_⊥| cos β − (v·e) sin β)², v = x − p
  (the signed distance to the cone, exact for points near it); points within ``exclude_tip`` ×
  (largest distance to the apex) of the apex are left out (a physical cone of thickness t has
  a rounded tip of size ~ t);
- paraboloid: apex p, axis e, curvature a minimising Σ ((v·e) − a |v_⊥|²/2)² (vertical gap);
  focal length 1/(2a);
- sphere: algebraic fit |x|² = 2c·x + k (linear), refined by Σ (|x − c| − R)².

Every fit centres the points on their centroid and scales them to unit RMS size, starts from
moments or a linear (algebraic) fit rather than from a node, and refines with
Levenberg–Marquardt on analytic Jacobians (no finite-difference steps, which are relative to
each parameter and vanish for a parameter at ~0, e.g. a start at a node pinned at 1e-18). The
cone and paraboloid fits start once from each of the three principal axes and keep the lowest
sum of squares. So a fit does not depend on the order of the nodes, on rigid motions of the
shape, or on how it is partitioned over ranks (to round-off).

Initial axes come from the principal axes of the point cloud: a surface of revolution has two
equal second moments about its axis, so the axis is the principal direction whose eigenvalue
is most distinct from the other two; the other two are tried as well.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import dolfinx
import numpy as np
from mpi4py import MPI
from petsc4py import PETSc
from scipy.optimize import least_squares

from . import compat
from .revolution import cone_angle as cone_angle_theory


def _all(P, comm):
    P = np.asarray(P, float).reshape(-1, 3)
    parts = comm.allgather(P)
    return np.vstack(parts) if parts else P


# ----------------------------------------------------------------------------- alignment
def kabsch(P, Q, comm=MPI.COMM_WORLD, weights=None):
    """Rotation R and translation c minimising Σ |R p + c − q|² over corresponding points
    (owned rows of P and Q on each rank, same nodes). Returns (R, c); R is proper (det +1)."""
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    if P.shape != Q.shape:
        raise ValueError(f"kabsch: P and Q must have the same shape; got {P.shape}, {Q.shape}")
    w = np.ones(len(P)) if weights is None else np.asarray(weights, float)
    W = comm.allreduce(w.sum(), op=MPI.SUM)
    cp = comm.allreduce((w[:, None] * P).sum(0), op=MPI.SUM) / W
    cq = comm.allreduce((w[:, None] * Q).sum(0), op=MPI.SUM) / W
    H = comm.allreduce(((P - cp) * w[:, None]).T @ (Q - cq), op=MPI.SUM)
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cq - R @ cp


def align(P, Q, comm=MPI.COMM_WORLD, allow_reflection=False):
    """P rigidly moved onto Q (Kabsch). With ``allow_reflection`` the mirror image P·diag(1,1,−1)
    is tried too (activation picks one of two mirror shapes) and the closer one kept."""
    R, c = kabsch(P, Q, comm)
    best = np.asarray(P, float) @ R.T + c
    if allow_reflection:
        Pm = np.asarray(P, float) * np.array([1.0, 1.0, -1.0])
        R2, c2 = kabsch(Pm, Q, comm)
        alt = Pm @ R2.T + c2
        if _ms(alt - Q, comm) < _ms(best - Q, comm):
            best = alt
    return best


def _ms(D, comm):
    n = comm.allreduce(len(D), op=MPI.SUM)
    return comm.allreduce(float(np.sum(D**2)), op=MPI.SUM) / max(n, 1)


def distance(P, Q, comm=MPI.COMM_WORLD, aligned=False, allow_reflection=True) -> dict:
    """RMS and max distance between two surfaces on the same nodes (after rigid alignment
    unless ``aligned``)."""
    P2 = np.asarray(P, float) if aligned else align(P, Q, comm, allow_reflection)
    d = np.linalg.norm(P2 - np.asarray(Q, float), axis=1)
    return {"rms": math.sqrt(_ms(d[:, None], comm)),
            "max": comm.allreduce(float(d.max(initial=0.0)), op=MPI.MAX)}


def distance_to_surface(P, signed_distance, comm=MPI.COMM_WORLD) -> dict:
    """RMS and max of |signed_distance(P)| for points already placed (e.g. by a fit)."""
    d = np.abs(np.asarray(signed_distance(np.asarray(P, float)), float))
    return {"rms": math.sqrt(_ms(d[:, None], comm)),
            "max": comm.allreduce(float(d.max(initial=0.0)), op=MPI.MAX)}


def principal_axes(P, comm=MPI.COMM_WORLD):
    """(centroid, eigenvalues, eigenvectors as columns) of the second moments of the points."""
    n = comm.allreduce(len(P), op=MPI.SUM)
    c = comm.allreduce(np.asarray(P, float).sum(0), op=MPI.SUM) / n
    M = comm.allreduce((P - c).T @ (P - c), op=MPI.SUM) / n
    ev, V = np.linalg.eigh(M)
    return c, ev, V


def _symmetry_axis(P, comm):
    c, ev, V = principal_axes(P, comm)
    gaps = [abs(ev[i] - ev[j]) + abs(ev[i] - ev[k]) - abs(ev[j] - ev[k])
            for i, j, k in ((0, 1, 2), (1, 0, 2), (2, 0, 1))]
    return c, V[:, int(np.argmax(gaps))]


def axis_frame(P, axis=None, apex=None, comm=MPI.COMM_WORLD):
    """P in a frame with ``axis`` (default: the symmetry axis) along +z, ``apex`` (default:
    the point nearest the axis) at the origin, the bulk of the surface at z ≥ 0."""
    P = np.asarray(P, float)
    c, e = _symmetry_axis(P, comm) if axis is None else (None, np.asarray(axis, float))
    e = e / np.linalg.norm(e)
    if apex is None:
        Pall = _all(P, comm)
        cc = Pall.mean(0)
        v = Pall - cc
        perp = np.linalg.norm(v - np.outer(v @ e, e), axis=1)
        apex = Pall[int(np.argmin(perp))]
    u = np.cross(e, [1.0, 0, 0] if abs(e[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    R = np.vstack([u, np.cross(e, u), e])
    Q = (P - apex) @ R.T
    mean_z = comm.allreduce(float(Q[:, 2].sum()), op=MPI.SUM)
    if mean_z < 0:
        Q = Q * np.array([1.0, -1.0, -1.0])
    return Q


# ----------------------------------------------------------------------------- fits
@dataclass
class Fit:
    kind: str
    params: dict
    rms: float  # RMS residual (distance) of the points used
    max: float
    n_used: int

    def summary(self):
        return {"kind": self.kind, **{k: (v.tolist() if isinstance(v, np.ndarray) else v)
                                      for k, v in self.params.items()},
                "rms": self.rms, "max": self.max, "n_used": self.n_used}


def _normalised(P, what):
    """(Y, c, L): the points centred on their centroid c and divided by their RMS distance L
    from it, so that every fit works on O(1) coordinates wherever and however large the shape."""
    P = np.asarray(P, float).reshape(-1, 3)
    if len(P) == 0 or not np.all(np.isfinite(P)):
        raise ValueError(f"{what}: need finite points; got {len(P)} points"
                         + ("" if len(P) == 0 else " with non-finite coordinates"))
    c = P.mean(0)
    L = math.sqrt(float(np.mean(np.sum((P - c) ** 2, 1))))
    if not L > 0:
        raise ValueError(f"{what}: the points all coincide")
    return (P - c) / L, c, L


def _tangent_basis(e):
    u = np.cross(e, [1.0, 0, 0] if abs(e[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    return u, np.cross(e, u)


def _candidate_axes(Y):
    """The three principal axes of the (centred) points, the most distinct eigenvalue first
    (a surface of revolution has two equal second moments about its axis)."""
    ev, V = np.linalg.eigh(Y.T @ Y / len(Y))
    gaps = [abs(ev[i] - ev[j]) + abs(ev[i] - ev[k]) - abs(ev[j] - ev[k])
            for i, j, k in ((0, 1, 2), (1, 0, 2), (2, 0, 1))]
    return [V[:, i] for i in np.argsort(gaps, kind="stable")[::-1]]


_SCREEN_NFEV = 60  # evaluations per start when comparing starts (a good start needs < 15)


def _solve(res, jac, x0, max_nfev=2000):
    """Levenberg–Marquardt (MINPACK lmder) with the analytic Jacobian ``jac`` and column
    scaling by the Jacobian, so no finite-difference step depends on a parameter's size."""
    return least_squares(res, x0, jac=jac, method="lm", x_scale="jac", xtol=1e-15,
                         ftol=1e-15, gtol=1e-15, max_nfev=max_nfev).x


def _axis_param(e0):
    """(axis, u, w): axis(α, β) = (e, N) with e = n/N, n = e0 + α u + β w, N = |n|, (u, w) ⊥ e0.
    For a gradient g ⊥ e with respect to e, the derivatives in α and β are g·u/N and g·w/N."""
    u, w = _tangent_basis(e0)

    def axis(a, b):
        n = e0 + a * u + b * w
        N = float(np.linalg.norm(n))
        return n / N, N
    return axis, u, w


def _axial_parts(Y, x, axis):
    """For parameters x = (apex, axis coordinates α, β of :func:`_axis_param`): the axis e and
    the norm N of its unnormalised n, and for each point v = y − apex its axial coordinate
    s = v·e and its part q = v − s e across the axis."""
    e, N = axis(x[3], x[4])
    v = Y - x[:3]
    s = v @ e
    return e, N, s, v - np.outer(s, e)


def _cone_lsq(Y, p0, e0, beta0, max_nfev=2000):
    """Least-squares cone through the points Y from the start (apex p0, axis e0, angle β0):
    residual |v_⊥| cos β − (v·e) sin β, v = y − p; returns (apex, axis, β)."""
    axis, u, w = _axis_param(e0)

    def parts(x):
        e, N, s, q = _axial_parts(Y, x, axis)
        return e, N, s, q, np.linalg.norm(q, axis=1)

    def res(x):
        _, _, s, _, rho = parts(x)
        return rho * math.cos(x[5]) - s * math.sin(x[5])

    def jac(x):
        e, N, s, q, rho = parts(x)
        cb, sb = math.cos(x[5]), math.sin(x[5])
        qh = np.divide(q, rho[:, None], out=np.zeros_like(q), where=rho[:, None] > 0)
        J = np.empty((len(Y), 6))
        J[:, :3] = -cb * qh + sb * e                      # ∂r/∂p
        g = -cb * s[:, None] * qh - sb * q                # (I − e eᵀ) ∂r/∂e
        J[:, 3], J[:, 4] = g @ u / N, g @ w / N
        J[:, 5] = -rho * sb - s * cb
        return J

    x = _solve(res, jac, np.r_[p0, 0.0, 0.0, beta0], max_nfev)
    e, _ = axis(x[3], x[4])
    beta = float(x[5]) % math.pi  # β + π: the same cone (residual sign flipped)
    if beta > math.pi / 2:        # π − β about −e: the same cone
        beta, e = math.pi - beta, -e
    return x[:3].copy(), e, beta


def _cone_residual(Y, p, e, beta):
    v = Y - p
    s = v @ e
    return np.linalg.norm(v - np.outer(s, e), axis=1) * math.cos(beta) - s * math.sin(beta)


def _cone_starts(Y):
    """Deterministic starts from the moments: for each principal axis e (through the
    centroid), the line |v_⊥| = α (v·e) + γ fitted by linear least squares gives the opening
    direction (sign of α), the semi-angle atan |α| and the apex at v·e = −γ/α."""
    starts = []
    for e in _candidate_axes(Y):
        s = Y @ e
        rho = np.linalg.norm(Y - np.outer(s, e), axis=1)
        A = np.column_stack([s, np.ones_like(s)])
        (al, ga), *_ = np.linalg.lstsq(A, rho, rcond=None)
        if al < 0:
            e, al = -e, -al
        if al < 1e-8:  # a cylinder about this axis: no apex to start from
            continue
        starts.append((-(ga / al) * e, e, math.atan(al)))
    return starts


def cone_fit(P, comm=MPI.COMM_WORLD, exclude_tip: float = 0.15, exclude_rim: float = 0.0) -> Fit:
    """Fit a cone (apex, axis, semi-angle β) to the points; see the module docstring.

    The points are centred and scaled to unit RMS size; each principal axis gives a start
    (:func:`_cone_starts`), every start is fitted to all points with the analytic Jacobian (at
    most 60 evaluations each) and the one with the lowest sum of squares is converged; then the tip (``exclude_tip`` × the largest distance to
    the apex) and rim (``exclude_rim``) are left out and the fit repeated until the set of
    points used no longer changes. The result does not depend on node order, position or
    orientation (to round-off). ``axis`` points from the apex into the cone."""
    P = _all(P, comm)
    Y, c, L = _normalised(P, "cone_fit")
    best = None
    for p0, e0, b0 in _cone_starts(Y):
        p, e, b = _cone_lsq(Y, p0, e0, b0, _SCREEN_NFEV)
        cost = float(np.sum(_cone_residual(Y, p, e, b) ** 2))
        if best is None or cost < best[0]:
            best = (cost, p, e, b)
    if best is None:
        raise ValueError("cone_fit: the points lie on a cylinder or a line; no cone to fit")
    p, e, b = _cone_lsq(Y, *best[1:])  # the best start, converged
    sel = np.ones(len(Y), bool)
    for _ in range(20):
        d = np.linalg.norm(Y - p, axis=1)
        dmax = d.max()
        new = (d >= exclude_tip * dmax) & (d <= (1 - exclude_rim) * dmax)
        if np.array_equal(new, sel):
            break
        if new.sum() < 6:
            raise ValueError(f"cone_fit: only {int(new.sum())} points outside the tip/rim bands")
        sel = new
        p, e, b = _cone_lsq(Y[sel], p, e, b)
    r = L * _cone_residual(Y[sel], p, e, b)
    return Fit("cone", {"apex": c + L * p, "axis": e, "beta": b},
               float(np.sqrt(np.mean(r**2))), float(np.abs(r).max()), int(sel.sum()))


def cone_angle(positions, comm=MPI.COMM_WORLD, exclude_tip: float = 0.15) -> float:
    """Fitted semi-angle β (radians) of a cone through the points (tip region excluded)."""
    return cone_fit(positions, comm, exclude_tip).params["beta"]


def _paraboloid_lsq(Y, p0, e0, a0, max_nfev=2000):
    """Least-squares paraboloid (apex p, axis e, curvature a) from a start: residual
    (v·e) − a |v_⊥|²/2, v = y − p."""
    axis, u, w = _axis_param(e0)

    def parts(x):
        e, N, s, q = _axial_parts(Y, x, axis)
        return e, N, s, q, np.sum(q * q, 1)

    def res(x):
        _, _, s, _, r2 = parts(x)
        return s - 0.5 * x[5] * r2

    def jac(x):
        e, N, s, q, r2 = parts(x)
        J = np.empty((len(Y), 6))
        J[:, :3] = -e + x[5] * q                           # ∂r/∂p
        g = (1 + x[5] * s)[:, None] * q                    # (I − e eᵀ) ∂r/∂e
        J[:, 3], J[:, 4] = g @ u / N, g @ w / N
        J[:, 5] = -0.5 * r2
        return J

    x = _solve(res, jac, np.r_[p0, 0.0, 0.0, a0], max_nfev)
    e, _ = axis(x[3], x[4])
    return x[:3].copy(), e, float(x[5]), res(x)


def _paraboloid_starts(Y):
    """For each principal axis e, the algebraic fit z = c0 + c1 x + c2 y + c3 (x² + y²) in a
    frame with z along e (linear least squares) gives the apex and a = 2 c3."""
    starts = []
    for e in _candidate_axes(Y):
        u, w = _tangent_basis(e)
        x1, x2, z = Y @ u, Y @ w, Y @ e
        A = np.column_stack([np.ones_like(z), x1, x2, x1**2 + x2**2])
        c0, c1, c2, c3 = np.linalg.lstsq(A, z, rcond=None)[0]
        if abs(c3) < 1e-8:  # a plane: apex anywhere, start at the centroid
            starts.append((c0 * e, e, 0.0))
            continue
        x0, y0 = -c1 / (2 * c3), -c2 / (2 * c3)
        starts.append((x0 * u + y0 * w + (c0 - c3 * (x0**2 + y0**2)) * e, e, 2 * c3))
    return starts


def paraboloid_fit(P, comm=MPI.COMM_WORLD) -> Fit:
    """Fit z = a ρ²/2 in a free frame (apex, axis): curvature a, focal length 1/(2a).

    Residual: the gap along the axis, (x − apex)·e − a |(x − apex)_⊥|²/2. Points centred and
    scaled to unit RMS size; each principal axis gives an algebraic start
    (:func:`_paraboloid_starts`), each is refined with the analytic Jacobian (at most 60
    evaluations) and the one with the lowest sum of squares is converged, so the fit does not depend on node order, position or orientation.
    ``axis`` points to the concave side (a > 0)."""
    P = _all(P, comm)
    Y, c, L = _normalised(P, "paraboloid_fit")
    best = None
    for p0, e0, a0 in _paraboloid_starts(Y):
        p, e, a, r = _paraboloid_lsq(Y, p0, e0, a0, _SCREEN_NFEV)
        cost = float(np.sum(r**2))
        if best is None or cost < best[0]:
            best = (cost, p, e, a)
    p, e, a, r = _paraboloid_lsq(Y, *best[1:])  # the best start, converged
    if a < 0:  # the same paraboloid about −e
        a, e = -a, -e
    a, r = a / L, L * r
    return Fit("paraboloid", {"apex": c + L * p, "axis": e, "a": a,
                              "focal_length": 1 / (2 * a) if a else math.inf},
               float(np.sqrt(np.mean(r**2))), float(np.abs(r).max()), len(P))


def sphere_fit(P, comm=MPI.COMM_WORLD) -> Fit:
    """Fit a sphere (centre, radius R) to the points: minimises Σ (|x − c| − R)².

    Points centred and scaled to unit RMS size; the algebraic fit |y|² = 2 c·y + k (linear,
    unique) is the start, refined by Levenberg–Marquardt with the analytic Jacobian; so the fit
    does not depend on node order, position or orientation."""
    P = _all(P, comm)
    Y, c, L = _normalised(P, "sphere_fit")
    A = np.column_stack([2 * Y, np.ones(len(Y))])
    sol = np.linalg.lstsq(A, np.sum(Y**2, 1), rcond=None)[0]
    c0 = sol[:3]
    R0 = math.sqrt(max(sol[3] + c0 @ c0, 1e-300))

    def res(x):
        return np.linalg.norm(Y - x[:3], axis=1) - x[3]

    def jac(x):
        v = Y - x[:3]
        d = np.linalg.norm(v, axis=1)
        J = np.empty((len(Y), 4))
        J[:, :3] = -np.divide(v, d[:, None], out=np.zeros_like(v), where=d[:, None] > 0)
        J[:, 3] = -1.0
        return J

    x = _solve(res, jac, np.r_[c0, R0])
    r = L * res(x)
    return Fit("sphere", {"center": c + L * x[:3], "radius": float(L * abs(x[3]))},
               float(np.sqrt(np.mean(r**2))), float(np.abs(r).max()), len(P))


def rim_modes(P, reference, radius, comm=MPI.COMM_WORLD, band: float = 0.02,
              k_max: int = 8) -> dict:
    """The rim height of a disk sheet in Fourier modes (Fig 2c). P is put in its principal-axes
    frame (best-fit plane z = 0); the nodes with flat radius > radius (1 − band) form the rim;
    their height h(θ), mean removed, has amplitudes 2 |mean(h e^(ikθ))|, k = 0..k_max. Returns
    ``height`` (the shape's z range), ``rim_height_range``, ``mode_amplitudes``, ``lobes`` (the
    dominant k ≥ 2: a saddle is 2) and ``rim_sign_changes`` (2 × lobes for a clean wave)."""
    P, X = _all(P, comm), np.vstack(comm.allgather(np.asarray(reference, float)))
    c, _, V = principal_axes(P, MPI.COMM_SELF)
    Q = (P - c) @ V[:, ::-1]
    rim = np.hypot(X[:, 0], X[:, 1]) > radius * (1 - band)
    th, z = np.arctan2(X[rim, 1], X[rim, 0]), Q[rim, 2]
    order = np.lexsort((z, th))  # by angle, ties by height: independent of node order
    th, h = th[order], z[order] - z.mean()
    amp = np.array([2 * np.hypot(np.mean(h * np.cos(k * th)), np.mean(h * np.sin(k * th)))
                    for k in range(k_max + 1)])
    return {"height": float(np.ptp(Q[:, 2])), "rim_height_range": float(np.ptp(h)),
            "mode_amplitudes": amp.tolist(), "lobes": int(np.argmax(amp[2:]) + 2),
            "rim_sign_changes": int(np.count_nonzero(np.sign(h) != np.sign(np.roll(h, 1))))}


# ----------------------------------------------------------------------------- curvature
def gauss_curvature(shell, positions=None):
    """Gauss curvature per owned node by angle deficit: K = (2π − Σ angles)/(Σ areas/3);
    NaN at boundary nodes (there the deficit is geodesic curvature, not K).

    ``shell``: a :class:`fem_morph.shell.Shell` (or an ActivationResult's ``.shell``);
    ``positions``: (n_owned, 3) positions (default: the shell's current state).
    Returns (K (n_owned,), angle_deficit (n_owned,), area (n_owned,)).
    """
    sh = getattr(shell, "shell", None) or shell
    if positions is None:
        X = sh.positions(ghosts=True)
    else:
        f = dolfinx.fem.Function(sh.V)
        f.x.array[: 3 * sh.n_nodes] = np.asarray(positions, float).ravel()
        f.x.scatter_forward()
        X = f.x.array.reshape(-1, 3)
    cells = sh.cell_dofs[: sh.n_cells]
    Pc = X[cells]
    ang = np.zeros((len(cells), 3))
    for k in range(3):
        a, b, c = Pc[:, k], Pc[:, (k + 1) % 3], Pc[:, (k + 2) % 3]
        u, v = b - a, c - a
        ang[:, k] = np.arctan2(np.linalg.norm(np.cross(u, v), axis=1), np.sum(u * v, 1))
    area = 0.5 * np.linalg.norm(np.cross(Pc[:, 1] - Pc[:, 0], Pc[:, 2] - Pc[:, 0]), axis=1)
    V1 = compat.function_space(sh.mesh, "CG", 1)
    # P1 scalar dofs coincide with the block dofs of the vector space on the same mesh
    out = []
    for vals in (ang, np.repeat(area[:, None] / 3, 3, axis=1)):
        f = dolfinx.fem.Function(V1)
        f.x.array[:] = 0.0
        np.add.at(f.x.array, cells.ravel(), vals.ravel())
        f.vector.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        f.vector.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        out.append(f.x.array[: sh.n_nodes].copy())
    tdim = sh.mesh.topology.dim
    sh.mesh.topology.create_connectivity(tdim - 1, tdim)
    bfacets = dolfinx.mesh.exterior_facet_indices(sh.mesh.topology)
    bdofs = dolfinx.fem.locate_dofs_topological(V1, tdim - 1, bfacets)
    deficit = 2 * np.pi - out[0]
    K = deficit / out[1]
    bd = bdofs[bdofs < sh.n_nodes]
    K[bd] = np.nan
    deficit[bd] = np.nan
    return K, deficit, out[1]


#: deviations of a shape check beyond which :func:`design_checks` warns: the cone at 2k–70k cells,
#: t ≤ 0.01, is 0.02–0.07° off; sphere and paraboloid fits ≤ 3.5 % at ≥ 700 cells
#: (docs/shell.md, docs/curvature.md)
SHAPE_TOL = {"cone_deg": 2.0, "relative": 0.05}

#: the designs :func:`design_checks` knows, and what it measures on each
DESIGN_CHECKS = {"azimuthal": "cone semi-angle against arcsin λ^(1+ν) (uniform λ)",
                 "sphere_defect": "sphere radius against the design's R (tip left out)",
                 "sphere_smooth": "sphere radius against the design's R",
                 "paraboloid": "paraboloid curvature a against the design's a",
                 "hyperbolic": "the rim's Fourier modes (no prediction: reported)"}


def design_checks(positions, reference, design: str | None, *, lam: float | None = None,
                  nu: float | None = None, design_params: dict | None = None,
                  target_positions=None, tol: dict | None = None,
                  comm=MPI.COMM_WORLD) -> dict:
    """What a design predicts, measured on an activated shape (owned rows ``positions``, their
    flat ``reference``; collective): the distance to ``target_positions(reference)`` if given,
    and by ``design`` (:data:`DESIGN_CHECKS`): the cone angle of the azimuthal disk at uniform
    ``lam`` against arcsin λ^(1+ν), the fitted sphere radius, the paraboloid's a, or the rim
    modes. A fit that fails on a shape far from the prediction is reported as
    ``shape_check_error``, not raised; deviations beyond ``tol`` (:data:`SHAPE_TOL`) are listed
    in ``warnings``."""
    tol = SHAPE_TOL if tol is None else tol
    params = design_params or {}
    out = {}
    if target_positions is not None:
        Q = target_positions(reference)
        out["distance_to_target"] = distance(positions, Q, comm)
        P = np.vstack(comm.allgather(np.asarray(Q)))
        out["distance_to_target"]["target_size"] = float(np.ptp(P, axis=0).max())
    if design is not None and design not in DESIGN_CHECKS:
        raise ValueError(f"no shape check for design '{design}'; known: {', '.join(DESIGN_CHECKS)}")
    r = np.hypot(reference[:, 0], reference[:, 1])
    r_disk = comm.allreduce(float(r.max(initial=0.0)), op=MPI.MAX)
    try:
        if design == "azimuthal":
            out["cone_angle_deg"] = math.degrees(cone_angle(positions, comm))
            out["cone_angle_theory_deg"] = math.degrees(float(cone_angle_theory(float(lam), nu)))
        elif design in ("sphere_defect", "sphere_smooth"):
            # the defect design's tip (a spindle's apex off λ = Λ) is left out of the fit
            keep = r > 0.3 * r_disk if design == "sphere_defect" else np.ones(len(r), bool)
            fit = sphere_fit(positions[keep], comm)
            R = params.get("R", 1.0)
            out["sphere_fit"] = {"radius": fit.params["radius"], "rms": fit.rms,
                                 "design_radius": R, "relative_error": fit.params["radius"] / R - 1}
        elif design == "paraboloid":
            fit = paraboloid_fit(positions, comm)
            a = params.get("a", 1.0)
            out["paraboloid_fit"] = {"a": fit.params["a"], "rms": fit.rms, "design_a": a,
                                     "relative_error": fit.params["a"] / a - 1}
        elif design == "hyperbolic":
            out["rim_modes"] = rim_modes(positions, reference, r_disk, comm)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as e:
        out["shape_check_error"] = f"{type(e).__name__}: {e}"
    warn = []
    if "shape_check_error" in out:
        warn.append(f"the shape check failed ({out['shape_check_error']})")
    if "cone_angle_deg" in out and \
            abs(out["cone_angle_deg"] - out["cone_angle_theory_deg"]) > tol["cone_deg"]:
        warn.append(f"the cone's semi-angle {out['cone_angle_deg']:.2f}° is "
                    f"{out['cone_angle_deg'] - out['cone_angle_theory_deg']:+.2f}° off "
                    f"arcsin Λ^(1+ν) = {out['cone_angle_theory_deg']:.2f}°")
    for key, q, what in (("sphere_fit", "radius", "sphere radius"),
                         ("paraboloid_fit", "a", "paraboloid's a")):
        if key in out and abs(out[key]["relative_error"]) > tol["relative"]:
            warn.append(f"the fitted {what} {out[key][q]:.4f} is "
                        f"{100 * out[key]['relative_error']:+.1f} % off the design")
    if warn:
        out["warnings"] = [w + ": another branch (a metastable shape) or an under-resolved "
                           "mesh; refine, or change the start (perturbation, seed)" for w in warn]
    return out


def stretch_energy_fraction(result) -> float:
    """E_stretch / (E_stretch + E_bend) of an ActivationResult (how far from isometric)."""
    tot = result.stretch_energy + result.bend_energy
    return result.stretch_energy / tot if tot > 0 else 0.0
