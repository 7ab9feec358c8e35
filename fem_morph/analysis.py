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

Initial axes come from the principal axes of the point cloud: a surface of revolution has two
equal second moments about its axis, so the axis is the principal direction whose eigenvalue
is most distinct from the other two.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI
from scipy.optimize import least_squares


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


def _unit(th, ph):
    return np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])


def _angles(e):
    e = e / np.linalg.norm(e)
    return math.acos(np.clip(e[2], -1, 1)), math.atan2(e[1], e[0])


def _frame_start(P, comm):
    """Initial axis (pointing into the surface's bulk) and apex (the point nearest the axis)."""
    c, e = _symmetry_axis(P, comm)
    v = P - c
    perp = np.linalg.norm(v - np.outer(v @ e, e), axis=1)
    apex = P[int(np.argmin(perp))]
    if np.mean((P - apex) @ e) < 0:
        e = -e
    return apex, e


def cone_fit(P, comm=MPI.COMM_WORLD, exclude_tip: float = 0.15, exclude_rim: float = 0.0) -> Fit:
    """Fit a cone (apex, axis, semi-angle β) to the points; see the module docstring."""
    P = _all(P, comm)
    apex, e = _frame_start(P, comm=MPI.COMM_SELF)
    v = P - apex
    along = v @ e
    perp = np.linalg.norm(v - np.outer(along, e), axis=1)
    beta0 = math.atan2(np.median(perp), max(np.median(along), 1e-12))

    def res(x, Pts):
        p, ee, b = x[:3], _unit(x[3], x[4]), x[5]
        vv = Pts - p
        al = vv @ ee
        pe = np.linalg.norm(vv - np.outer(al, ee), axis=1)
        return pe * math.cos(b) - al * math.sin(b)

    x0 = np.r_[apex, _angles(e), beta0]
    sel = np.ones(len(P), bool)
    for _ in range(3):
        x = least_squares(res, x0, args=(P[sel],), method="lm", xtol=1e-14, ftol=1e-14).x
        d = np.linalg.norm(P - x[:3], axis=1)
        dmax = d.max()
        new = (d >= exclude_tip * dmax) & (d <= (1 - exclude_rim) * dmax)
        if np.array_equal(new, sel):
            break
        sel, x0 = new, x
    r = res(x, P[sel])
    beta = float(x[5]) % math.pi
    if beta > math.pi / 2:  # the same cone with the axis reversed
        beta = math.pi - beta
    return Fit("cone", {"apex": x[:3], "axis": _unit(x[3], x[4]), "beta": beta},
               float(np.sqrt(np.mean(r**2))), float(np.abs(r).max()), int(sel.sum()))


def cone_angle(positions, comm=MPI.COMM_WORLD, exclude_tip: float = 0.15) -> float:
    """Fitted semi-angle β (radians) of a cone through the points (tip region excluded)."""
    return cone_fit(positions, comm, exclude_tip).params["beta"]


def paraboloid_fit(P, comm=MPI.COMM_WORLD) -> Fit:
    """Fit z = a ρ²/2 in a free frame (apex, axis): curvature a, focal length 1/(2a)."""
    P = _all(P, comm)
    apex, e = _frame_start(P, comm=MPI.COMM_SELF)
    v = P - apex
    al = v @ e
    pe2 = np.sum(v**2, 1) - al**2
    a0 = 2 * np.sum(al * pe2) / max(np.sum(pe2**2), 1e-300)

    def res(x):
        ee = _unit(x[3], x[4])
        vv = P - x[:3]
        a_ = vv @ ee
        p2 = np.sum(vv**2, 1) - a_**2
        return a_ - 0.5 * x[5] * p2

    x = least_squares(res, np.r_[apex, _angles(e), a0], method="lm", xtol=1e-14,
                      ftol=1e-14).x
    r = res(x)
    a = float(x[5])
    return Fit("paraboloid", {"apex": x[:3], "axis": _unit(x[3], x[4]), "a": abs(a),
                              "focal_length": 1 / (2 * abs(a)) if a else math.inf},
               float(np.sqrt(np.mean(r**2))), float(np.abs(r).max()), len(P))


def sphere_fit(P, comm=MPI.COMM_WORLD) -> Fit:
    """Fit a sphere (centre, radius R) to the points."""
    P = _all(P, comm)
    A = np.column_stack([2 * P, np.ones(len(P))])
    sol = np.linalg.lstsq(A, np.sum(P**2, 1), rcond=None)[0]
    c0 = sol[:3]
    R0 = math.sqrt(max(sol[3] + c0 @ c0, 1e-300))

    def res(x):
        return np.linalg.norm(P - x[:3], axis=1) - x[3]

    x = least_squares(res, np.r_[c0, R0], method="lm", xtol=1e-14, ftol=1e-14).x
    r = res(x)
    return Fit("sphere", {"center": x[:3], "radius": float(abs(x[3]))},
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
    th = np.arctan2(X[rim, 1], X[rim, 0])
    order = np.argsort(th)
    th, h = th[order], Q[rim, 2][order] - Q[rim, 2].mean()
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
    import dolfinx
    from petsc4py import PETSc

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
    V1 = dolfinx.fem.FunctionSpace(sh.mesh, ("CG", 1))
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


def stretch_energy_fraction(result) -> float:
    """E_stretch / (E_stretch + E_bend) of an ActivationResult (how far from isometric)."""
    tot = result.stretch_energy + result.bend_energy
    return result.stretch_energy / tot if tot > 0 else 0.0
