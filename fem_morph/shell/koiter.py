r"""Koiter bending of a P1 surface by per-triangle quadratic patches.

For every triangle T of the flat mesh a *patch* of K nodes is chosen: T's three vertices and
the vertex opposite each of its edges in the neighbouring triangle (6 nodes, interpolated
exactly), or, where that set is short (free edge) or ill-conditioned, T's vertices, the
opposite vertices it has, and the nearest further nodes of the triangles around T's vertices
(up to K_MAX = 9 nodes, fitted by least squares; where the nearest lie near a conic, which
leaves the fit ill-conditioned, further ones instead). The quadratic

    φ(x) ≈ c₀ + c₁ ξ + c₂ η + c₃ ξ²/2 + c₄ ξη + c₅ η²/2,   (ξ, η) = x − x_T (x_T the centroid),

fitted to the patch positions gives, as fixed linear combinations of the K node positions,
the tangents φ,ₓ, φ,ᵧ and the second derivatives φ,ᵢⱼ at the centroid (exact for any quadratic
φ, so b below is consistent on any triangulation). With n = φ,ₓ × φ,ᵧ / |·|,

    b_ij = n · φ,ᵢⱼ,      κ = ā⁻¹ (b − b̄)  (b̄ = 0 unless programmed: shell.Shell),

and the incompressible (ν = ½) Koiter bending energy per unit area of ā is

    (μ t³/12) [tr(κ)² + tr(κ²)]  = (μt³/6)(κ₁² + κ₂² + κ₁κ₂) for principal curvatures κᵢ.

The energy is a UFL form of a cell-wise (DG0) field q = (φ,ₓ, φ,ᵧ, φ,ₓₓ, φ,ₓᵧ, φ,ᵧᵧ) of 15
components per triangle, q = Q φ with Q the sparse matrix of the patch operators. So energy,
gradient and Hessian are exact derivatives from UFL: g_φ = Qᵀ g_q and H_φ = Qᵀ H_q Q, and
:class:`PatchEnergyProblem` hands them to the shared Newton layer (:mod:`minimise`) through the
three methods it calls (energy, gradient, hessian). Pinned dofs are left out of Q's columns
for the gradient and Hessian (Q_f), so the bending adds nothing to their rows.
"""
from __future__ import annotations

import math

import dolfinx
import numpy as np
import ufl
from dolfinx.fem.petsc import assemble_matrix, assemble_vector, create_matrix, create_vector
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat, jit
from ..minimise import EnergyProblem
from ..minimise.problem import assemble_hessian

K_EXACT = 6  # interior patch: 3 vertices + 3 opposite vertices, exact interpolation
K_MAX = 9  # boundary / ill-conditioned patch: least squares over up to this many nodes
COND_MAX = 1e3  # 6-node patches with a scaled Vandermonde condition number above this are refitted
# a least-squares patch whose nearest nodes leave a condition number above this takes other nodes
# (:func:`_conditioned`). Measured (docs/shell.md "Folded patches"): well-shaped patches 5–50
# (every disk mesh ≤ 14); a design's flat sheet with one at 5.6e3 folded it, one with 872 made
# a fine level fail its line search; with 300 that level converges on the same state, with 100
# the path took another one
LS_COND_MAX = 300.0
CHUNK = 2048  # cells per batch of the Hessian's H_q blocks (bounds their buffer)
TANGENTS = "patch"  # φ,ₓ, φ,ᵧ (hence n) from the P1 triangle itself; "patch": from the fit
# a patch is folded where its fitted tangents span less than this fraction of the triangle's own
# area element, |φ,ₓ × φ,ᵧ| < PATCH_FOLD √det a: n = φ,ₓ × φ,ᵧ/|·| turns with any small motion
# there and the bending energy jumps; such states are inadmissible (Shell.admissible). Measured
# (docs/shell.md "Folded patches"): activated cones and spheres 0.73–0.99 at their worst cell,
# line-search trials of a converging design activation down to 0.22 (0.25 refused one of them)
PATCH_FOLD = 0.1


def _vandermonde(xi):
    """Rows [1, ξ, η, ξ²/2, ξη, η²/2] at the points xi (..., k, 2): (..., k, 6)."""
    x, y = xi[..., 0], xi[..., 1]
    return np.stack([np.ones_like(x), x, y, 0.5 * x * x, x * y, 0.5 * y * y], axis=-1)


def _cond(X, cen, h, sel) -> float:
    """Condition number of the scaled Vandermonde matrix of the patch nodes ``sel``."""
    return float(np.linalg.cond(_vandermonde((X[sel] - cen) / h)))


def _conditioned(X, cen, h, base, rest) -> list:
    """A least-squares patch: ``base`` (the triangle's vertices and opposite vertices) and the
    nearest of ``rest`` up to K_MAX nodes; where those leave the fit ill-conditioned (the
    scaled Vandermonde's condition number at least LS_COND_MAX: the nodes near a conic, so that
    the fitted tangents and second derivatives are set by round-off, and the patch can fold),
    one added node at a time is swapped for a further one of ``rest`` while that lowers the
    condition number, until it is below LS_COND_MAX."""
    k = K_MAX - len(base)
    sel, spare = base + rest[:k], rest[k:]
    c = _cond(X, cen, h, sel)
    while c >= LS_COND_MAX and spare:
        best = None
        for i in range(len(base), len(sel)):
            for j, v in enumerate(spare):
                trial = sel[:i] + [v] + sel[i + 1:]
                ct = _cond(X, cen, h, trial)
                if ct < c and (best is None or ct < best[0]):
                    best = (ct, i, j)
        if best is None:
            break
        c, i, j = best
        sel[i], spare[j] = spare[j], sel[i]
    return sel


def patch_operators(X, cells, which=None):
    """Patches and their derivative operators for the triangles ``which`` (default all) of the
    flat mesh (X (N, 2) node coordinates, cells (M, 3) node ids, any numbering).

    Returns ``nodes`` (m, K_MAX) patch node ids (−1 for an unused slot) and ``ops`` (m, 5,
    K_MAX): rows ∂ₓ, ∂ᵧ, ∂ₓₓ, ∂ₓᵧ, ∂ᵧᵧ at the centroid, so that e.g. φ,ₓᵧ = Σ_k ops[:, 3, k]
    φ(nodes[:, k]); zero for unused slots. Also ``kind`` (m,): 0 exact 6-node patch,
    1 least-squares patch."""
    X = np.asarray(X, float)
    cells = np.asarray(cells, np.int64)
    M = len(cells)
    which = np.arange(M) if which is None else np.asarray(which, np.int64)
    # edge -> the (up to two) cells and their opposite vertices
    e = np.concatenate([cells[:, [1, 2]], cells[:, [2, 0]], cells[:, [0, 1]]])
    opp = np.concatenate([cells[:, 0], cells[:, 1], cells[:, 2]])
    e.sort(axis=1)
    key = e[:, 0] * (int(cells.max()) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    # partner of each half-edge (same key, other cell), −1 on the boundary
    partner = np.full(len(key), -1, np.int64)
    same = ks[1:] == ks[:-1]
    i0, i1 = order[:-1][same], order[1:][same]
    partner[i0], partner[i1] = i1, i0
    opposite = np.where(partner >= 0, opp[np.maximum(partner, 0)], -1).reshape(3, M).T  # (M, 3)
    # node -> cells (for the larger patches)
    node_cells = [[] for _ in range(int(cells.max()) + 1)]
    for c, tri in enumerate(cells):
        for v in tri:
            node_cells[v].append(c)

    m = len(which)
    nodes = np.full((m, K_MAX), -1, np.int64)
    ops = np.zeros((m, 5, K_MAX))
    kind = np.ones(m, np.int8)
    tri_all = cells[which]
    cen_all = X[tri_all].mean(axis=1)
    h_all = np.sqrt(np.mean(np.sum((X[tri_all] - cen_all[:, None]) ** 2, axis=2), axis=1))
    opp = opposite[which]
    # interior triangles, all at once: the 6-node patch, interpolated where well-conditioned
    full = np.flatnonzero(np.all(opp >= 0, axis=1))
    if len(full):
        base = np.concatenate([tri_all[full], opp[full]], axis=1)  # (f, 6)
        xi = (X[base] - cen_all[full, None]) / h_all[full, None, None]
        V = _vandermonde(xi)
        good = np.linalg.cond(V) < COND_MAX
        g = full[good]
        inv = np.linalg.inv(V[good])  # (g, 6, 6): coefficients c = inv φ (scaled)
        hh = h_all[g][:, None]
        scale = np.concatenate([1 / hh, 1 / hh, 1 / hh**2, 1 / hh**2, 1 / hh**2], axis=1)
        nodes[g, :K_EXACT] = base[good]
        ops[g, :, :K_EXACT] = inv[:, 1:, :] * scale[:, :, None]
        kind[g] = 0
    by_size = {}  # free edge / ill-conditioned: least squares, the patches chosen one by one
    for r in np.flatnonzero(kind):
        c = which[r]
        tri = cells[c]
        cen = cen_all[r]
        base = list(tri) + [int(o) for o in opposite[c] if o >= 0]
        ring = {int(v) for t in tri for cc in node_cells[t] for v in cells[cc]}
        ring |= {int(v) for t in ring for cc in node_cells[t] for v in cells[cc]}
        rest = sorted(ring - set(base), key=lambda v: float(np.sum((X[v] - cen) ** 2)))
        sel = _conditioned(X, cen, h_all[r], base, rest)
        nodes[r, :len(sel)] = sel
        by_size.setdefault(len(sel), []).append(r)
    for k, rows in by_size.items():  # ... and fitted at once per patch size k
        rows = np.asarray(rows)
        h = h_all[rows][:, None]
        xi = (X[nodes[rows, :k]] - cen_all[rows, None]) / h[:, :, None]
        V = _vandermonde(xi)  # (r, k, 6)
        scale = np.concatenate([1 / h, 1 / h, 1 / h**2, 1 / h**2, 1 / h**2], axis=1)
        ops[rows, :, :k] = np.linalg.pinv(V)[:, 1:, :] * scale[:, :, None]  # c = pinv φ
    if TANGENTS == "triangle":  # the P1 gradient: rows 1, 2 of [1 ξ η]⁻¹ on the vertices
        L = np.linalg.inv(np.concatenate([np.ones((m, 3, 1)), X[tri_all] - cen_all[:, None]],
                                         axis=2))
        ops[:, :2, :] = 0.0
        ops[:, :2, :3] = L[:, 1:]
    return nodes, ops, kind


NQ = 15  # per cell: φ,ₓ, φ,ᵧ, φ,ₓₓ, φ,ₓᵧ, φ,ᵧᵧ (3 components each)


class PatchBending:
    """The per-cell field q = (φ,ₓ, φ,ᵧ, φ,ₓₓ, φ,ₓᵧ, φ,ᵧᵧ) of the patch fits (DG0, 15
    components), q = Q φ with Q the patch operators, and b(q) in UFL.

    ``V``: the P1³ position space, ``bc_dofs``: local (unrolled) pinned dofs of V; Q_f is Q
    without the pinned columns (used for the gradient and Hessian). Q is never stored as a
    matrix: it is applied cell by cell from ``local_nodes`` (each cell's patch slots as indices
    of ``patch_nodes``, −1 unused) and ``ops`` by C kernels (:func:`_library`). Each
    rank fits the patches of its own triangles; a patch reaches two rings of nodes, beyond
    the partition's ghosts, so under MPI the positions of every node of the rank's patches
    (``patch_nodes``) are gathered by a scatter from the position vector, and Q_fᵀ g_q is
    added back by the reverse scatter. In serial the patch nodes are the local nodes."""

    def __init__(self, mesh, V, bc_dofs):
        comm = mesh.comm
        self.comm = comm
        n_cells = compat.owned_cells(mesh)
        imap = V.dofmap.index_map
        n_own = imap.size_local
        cell_dofs = compat.cell_dofs(V)
        X_loc = V.tabulate_dof_coordinates()[:, :2]
        g_all = imap.local_to_global(np.arange(n_own + imap.num_ghosts, dtype=np.int32))
        self.serial = comm.size == 1
        own_cells = g_all[cell_dofs[:n_cells]]
        if self.serial:
            Xg, cells, which = X_loc, own_cells, np.arange(n_cells)
        else:
            # the flat mesh of the cells within three rings of the own ones, in global node
            # numbers (from the whole mesh gathered once: 40 bytes per cell)
            gid = np.concatenate(comm.allgather(g_all[:n_own]))
            Xg = np.empty((imap.size_global, 2))
            Xg[gid] = np.vstack(comm.allgather(X_loc[:n_own]))
            del gid
            all_cells = np.vstack(comm.allgather(own_cells))
            offset = comm.exscan(n_cells) or 0
            near = np.zeros(imap.size_global, bool)
            near[own_cells] = True
            for _ in range(3):
                ring = np.any(near[all_cells], axis=1)
                near[all_cells[ring]] = True
            sub = np.flatnonzero(ring)
            cells = all_cells[sub]
            which = np.searchsorted(sub, offset + np.arange(n_cells))
            del all_cells, near, ring
        nodes, ops, kind = patch_operators(Xg, cells, which)
        del cells
        self.ops, self.kind = ops, kind
        self.n_least_squares = comm.allreduce(int(np.count_nonzero(kind)), op=MPI.SUM)
        self.Vq = compat.function_space(mesh, "DG", 0, dim=NQ)
        self.q = dolfinx.fem.Function(self.Vq, name="patch_derivatives")
        qblk = compat.cell_dofs(self.Vq)[:n_cells, 0]  # DG0: one block per cell
        self.bc_local = np.asarray(bc_dofs, np.int64)
        tri = Xg[own_cells]
        d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        self.cell_area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])  # flat |T|
        self._qblk = None if np.array_equal(qblk, np.arange(n_cells)) else qblk
        # the patch nodes (global numbers, increasing) and the pinned dofs among them
        if self.serial:
            self.patch_nodes = g_all
            pinned = self.bc_local
            self._scatter = self._gathered = None
        else:
            self.patch_nodes = np.unique(nodes[nodes >= 0])
            bc = self.bc_local
            bc_glob = np.unique(np.concatenate(comm.allgather(3 * g_all[bc // 3] + bc % 3)))
            at = np.searchsorted(self.patch_nodes, bc_glob // 3)
            hit = at < len(self.patch_nodes)
            hit[hit] = self.patch_nodes[at[hit]] == bc_glob[hit] // 3
            pinned = 3 * at[hit] + bc_glob[hit] % 3
            nodes = np.where(nodes >= 0, np.searchsorted(self.patch_nodes, nodes), -1)
            dofs = (3 * self.patch_nodes[:, None] + np.arange(3)).reshape(-1)
            self._gathered = PETSc.Vec().createSeq(len(dofs), comm=MPI.COMM_SELF)
            src = PETSc.IS().createGeneral(dofs.astype(PETSc.IntType), comm=MPI.COMM_SELF)
            template = PETSc.Vec().createMPI((3 * n_own, 3 * imap.size_global), comm=comm)
            self._scatter = PETSc.Scatter().create(template, src, self._gathered, None)
            template.destroy()
            src.destroy()
        # q = Q φ and Q_fᵀ g_q cell by cell (C kernels) from each cell's patch slots as
        # patch-node indices and the patch dofs that are not pinned
        n_dof = 3 * len(self.patch_nodes)
        self.local_nodes = nodes                    # patch slots as patch-node indices (−1 unused)
        free = np.ones(n_dof, bool)
        free[pinned] = False
        self.free = free                            # the patch dofs that are not pinned
        self._free8 = free.view(np.uint8)
        self._n_dof = n_dof
        self._ffi, self._lib = _library()
        self._qblk64 = None if self._qblk is None else np.ascontiguousarray(self._qblk, np.int64)

    def _ptr(self, a, ctype="double"):
        return jit.ptr(self._ffi, a, ctype)

    def _qblk_ptr(self):
        return self._ffi.NULL if self._qblk64 is None else self._ptr(self._qblk64, "int64_t")

    def positions_at_patch_nodes(self, w) -> np.ndarray:
        """The values of the position-space function ``w`` at the patch nodes, (n, 3)."""
        if self.serial:
            return w.x.array.reshape(-1, 3)
        self._scatter.scatter(w.vector, self._gathered, addv=PETSc.InsertMode.INSERT,
                              mode=PETSc.ScatterMode.FORWARD)
        return self._gathered.getArray(readonly=True).reshape(-1, 3)

    def update(self, w) -> None:
        """q := Q φ (the patch derivatives of every owned triangle)."""
        self.apply(w, self.q)

    def apply(self, w, q) -> None:
        """q := Q w for a function ``w`` of the position space and ``q`` of the patch field's
        (the patch derivatives of any field of positions, e.g. a direction)."""
        x = self.positions_at_patch_nodes(w)
        self._lib.koiter_apply(len(self.ops), 5, self._ptr(self.ops),
                               self._ptr(self.local_nodes, "int64_t"), self._ptr(x),
                               self._qblk_ptr(), self._ptr(q.x.array))
        if not self.serial:
            q.x.scatter_forward()

    def tangent_area(self, w) -> np.ndarray:
        """|φ,ₓ × φ,ᵧ| of the patch fits of the owned triangles for positions ``w``: the area
        element of the fitted tangents, √det a of the patch (q's first two rows, not stored)."""
        x = self.positions_at_patch_nodes(w)
        t = np.empty((len(self.ops), NQ))
        self._lib.koiter_apply(len(self.ops), 2, self._ptr(self.ops),
                               self._ptr(self.local_nodes, "int64_t"), self._ptr(x),
                               self._ffi.NULL, self._ptr(t))
        return np.linalg.norm(np.cross(t[:, 0:3], t[:, 3:6]), axis=1)

    def add_transpose(self, gq, b: PETSc.Vec) -> None:
        """b += Q_fᵀ g_q (``gq`` the patch field's gradient, a DG0 vector of 15 components)."""
        g = gq.getArray(readonly=True)
        add = np.zeros(self._n_dof)
        self._lib.koiter_add_transpose(len(self.ops), self._ptr(self.ops),
                                       self._ptr(self.local_nodes, "int64_t"),
                                       self._ptr(self._free8, "uint8_t"), self._ptr(g),
                                       self._qblk_ptr(), self._ptr(add))
        if self.serial:
            b.setArray(b.getArray(readonly=True) + add[: b.getLocalSize()])
            return
        self._gathered.setArray(add)
        self._scatter.scatter(self._gathered, b, addv=PETSc.InsertMode.ADD,
                              mode=PETSc.ScatterMode.REVERSE)

    def second_form(self):
        """(b (2x2 UFL), n): b_ij = n·φ,ᵢⱼ, n = φ,ₓ × φ,ᵧ / |·| from the patch fit."""
        q = self.q
        g1, g2, h11, h12, h22 = (ufl.as_vector([q[3 * j + i] for i in range(3)])
                                 for j in range(5))
        N = ufl.cross(g1, g2)
        n = N / ufl.sqrt(ufl.dot(N, N))
        b11, b12, b22 = ufl.dot(n, h11), ufl.dot(n, h12), ufl.dot(n, h22)
        return ufl.as_matrix([[b11, b12], [b12, b22]]), n


def koiter_bending_density(b, abar_):
    """tr(κ)² + tr(κ²) with κ = ā⁻¹ b (2x2 UFL): (12/(μt³)) × the incompressible Koiter
    bending energy per unit area of ā."""
    k = ufl.inv(abar_) * b
    return ufl.tr(k) ** 2 + ufl.tr(k * k)


def koiter_stretch_density(a, abar_):
    """½ [tr(ε)² + tr(ε²)] with ε = ā⁻¹ a − I (2x2 UFL): Koiter's quadratic stretch density of
    the incompressible sheet, (1/(μt)) × 2 × (μt/4)[tr(ε)² + tr(ε²)], so that ½ × this equals
    the standard (t/8) Q(ā⁻¹(a − ā)) with Q = 2μ[tr² + tr(·²)]. It is the small-strain limit
    of the neo-Hookean W (metric.W_membrane): W = ½[tr(ε)² + tr(ε²)] + O(ε³)."""
    e = ufl.inv(abar_) * a - ufl.Identity(2)
    return 0.5 * (ufl.tr(e) ** 2 + ufl.tr(e * e))


def _displs(counts) -> np.ndarray:
    """Displacements of an MPI exchange of ``counts`` items per rank."""
    return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)


def _cell_hessian(patch_energy, q):
    """Expression of the 15 × 15 second derivative of the integrand of ``patch_energy`` (one
    integral over the cells) in the DG0 patch field q, at the centroid: (cells, 225), row by
    row. Every coefficient of the integrand must be cell-wise constant (DG0) and the cells
    affine, so that the cell's block of H_q is its area times this."""
    (integral,) = patch_energy.integrals()
    if integral.integral_type() != "cell":
        raise ValueError("the patch energy must be one integral over the cells")
    e = integral.integrand()
    for c in ufl.algorithms.extract_coefficients(e):
        el = c.ufl_element()
        if el.degree() != 0:
            raise ValueError(f"coefficient {c} of the patch energy is not cell-wise constant")
    qv = ufl.variable(q)
    e = ufl.replace(e, {q: qv})
    H = ufl.diff(ufl.diff(e, qv), qv)
    return compat.expression(H, np.array([[1.0 / 3.0, 1.0 / 3.0]]))


# ------------------------------------------------------------------ the patch kernels in C
# q = Q φ and Q_fᵀ g_q cell by cell (koiter_apply, koiter_add_transpose), and the Hessian's
# H_φ += Q_fᵀ H_q Q_f cell by cell: the block of a cell couples its k patch nodes; with S the
# cell's patch operator (5 × k, rows φ,ₓ … φ,ᵧᵧ of the fit) and H_q its 15 × 15 block
# (component 3j + i: row j of S, coordinate i), the entry of (slot k1, coordinate i) and
# (slot k2, coordinate m) is |T| Σ_jl S[j, k1] H_q[3j + i, 3l + m] S[l, k2]. Own rows are added
# into the CSR values at pos[k1, k2] + 3 m_a i + m (the pattern of _setup_pattern); rows of
# another rank into the send buffer at 9 slot + 3 i + m. Pinned dofs (free = 0) and unused
# slots (node < 0) add nothing. One function per patch size k (K_EXACT, K_MAX) and position
# type: the loops' bounds are constants the compiler unrolls.
_KERNEL_CDEF_UNTYPED = """
void koiter_apply(int64_t nc, int rows, const double *ops, const int64_t *nodes,
                  const double *x, const int64_t *qblk, double *q);
void koiter_add_transpose(int64_t nc, const double *ops, const int64_t *nodes,
                          const uint8_t *free_, const double *g, const int64_t *qblk,
                          double *out);
"""
_KERNEL_CDEF = """
void koiter_add_own_{IT}_{k}(int64_t nc, const int64_t *cells, const double *ops,
    const double *hq, const double *area, const {IT}_t *pos, const int64_t *nodes,
    const {IT}_t *m, const uint8_t *free_, const uint8_t *own, double *data);
void koiter_add_send_{IT}_{k}(int64_t nr, const int64_t *cells, const int64_t *chunk,
    const int64_t *row, const int64_t *slot, const double *ops, const double *hq,
    const double *area, const int64_t *nodes, const uint8_t *free_, double *send);
"""
_KERNEL_BODY = r"""
#include <stdint.h>
#define NQ 15

/* The cell's block for the rows k1 in [r0, r1): B[i][k1][m][k2] = |T| Σ_jl S[j][k1]
   hq[3j + i][3l + m] S[l][k2], in two passes of contiguous inner loops (U = Sᵀ hq by rows,
   then U S); S is the cell's row of ops (5 × K, stride K), k ≤ KMAX slots used. */
static inline void cell_block(int r0, int r1, int k, int K, const double *S, const double *hq,
                       double area, double B[3][KMAX][3][KMAX])
{
    double U[3][KMAX][NQ];
    for (int i = 0; i < 3; ++i)
        for (int k1 = r0; k1 < r1; ++k1) {
            double *u = U[i][k1];
            for (int q = 0; q < NQ; ++q)
                u[q] = 0.0;
            for (int j = 0; j < 5; ++j) {
                const double s = area * S[j * K + k1];
                const double *h = hq + (3 * j + i) * NQ;
                for (int q = 0; q < NQ; ++q)
                    u[q] += s * h[q];
            }
        }
    for (int i = 0; i < 3; ++i)
        for (int k1 = r0; k1 < r1; ++k1)
            for (int m = 0; m < 3; ++m) {
                double *b = B[i][k1][m];
                for (int k2 = 0; k2 < k; ++k2)
                    b[k2] = 0.0;
                for (int l = 0; l < 5; ++l) {
                    const double u = U[i][k1][3 * l + m];
                    const double *sl = S + l * K;
                    for (int k2 = 0; k2 < k; ++k2)
                        b[k2] += u * sl[k2];
                }
            }
}

/* q[qblk(c)][3j + i] = Σ_k S[j][k] x[node k][i] for the operator rows j < rows (q = Q φ;
   rows = 2: the tangents alone); qblk NULL: block c */
void koiter_apply(int64_t nc, int rows, const double *ops, const int64_t *nodes,
                  const double *x, const int64_t *qblk, double *q)
{
    for (int64_t c = 0; c < nc; ++c) {
        const double *S = ops + c * 5 * KMAX;
        const int64_t *nd = nodes + c * KMAX;
        double *out = q + (qblk ? qblk[c] : c) * NQ;
        for (int j = 0; j < rows; ++j)
            for (int i = 0; i < 3; ++i) {
                double s = 0.0;
                for (int a = 0; a < KMAX; ++a)
                    if (nd[a] >= 0)
                        s += S[j * KMAX + a] * x[3 * nd[a] + i];
                out[3 * j + i] = s;
            }
    }
}

/* out[3 node + i] += Σ_j S[j][k] g[qblk(c)][3j + i] over the cells' slots k (Q_fᵀ g: pinned
   dofs and unused slots add nothing) */
void koiter_add_transpose(int64_t nc, const double *ops, const int64_t *nodes,
                          const uint8_t *free_, const double *g, const int64_t *qblk,
                          double *out)
{
    for (int64_t c = 0; c < nc; ++c) {
        const double *S = ops + c * 5 * KMAX;
        const int64_t *nd = nodes + c * KMAX;
        const double *gc = g + (qblk ? qblk[c] : c) * NQ;
        for (int a = 0; a < KMAX; ++a) {
            if (nd[a] < 0)
                continue;
            for (int i = 0; i < 3; ++i) {
                const int64_t dof = 3 * nd[a] + i;
                if (!free_[dof])
                    continue;
                double s = 0.0;
                for (int j = 0; j < 5; ++j)
                    s += S[j * KMAX + a] * gc[3 * j + i];
                out[dof] += s;
            }
        }
    }
}

/* free[3 node + i] of the cell's slots (0 for an unused slot) */
static inline void dof_free(int k, const int64_t *nd, const uint8_t *free_, uint8_t ok[][3])
{
    for (int a = 0; a < k; ++a)
        for (int i = 0; i < 3; ++i)
            ok[a][i] = nd[a] >= 0 && free_[3 * nd[a] + i];
}
"""
_KERNEL_TYPED = r"""
#define k {k}
#define K KMAX
void koiter_add_own_{IT}_{k}(int64_t nc, const int64_t *cells, const double *ops,
    const double *hq, const double *area, const {IT}_t *pos, const int64_t *nodes,
    const {IT}_t *m, const uint8_t *free_, const uint8_t *own, double *data)
{
    double B[3][KMAX][3][KMAX];
    uint8_t ok[KMAX][3];
    for (int64_t c = 0; c < nc; ++c) {
        const int64_t cell = cells[c];
        const int64_t *nd = nodes + cell * K;
        dof_free(k, nd, free_, ok);
        cell_block(0, k, k, K, ops + cell * 5 * K, hq + c * NQ * NQ, area[cell], B);
        for (int k1 = 0; k1 < k; ++k1) {
            if (nd[k1] < 0 || !own[nd[k1]])
                continue;
            const int64_t stride = 3 * (int64_t)m[nd[k1]];
            const {IT}_t *pk = pos + (c * k + k1) * k;
            for (int i = 0; i < 3; ++i) {
                if (!ok[k1][i])
                    continue;
                for (int k2 = 0; k2 < k; ++k2) {
                    double *d = data + (int64_t)pk[k2] + stride * i;
                    for (int mm = 0; mm < 3; ++mm)
                        if (ok[k2][mm])
                            d[mm] += B[i][k1][mm][k2];
                }
            }
        }
    }
}

void koiter_add_send_{IT}_{k}(int64_t nr, const int64_t *cells, const int64_t *chunk,
    const int64_t *row, const int64_t *slot, const double *ops, const double *hq,
    const double *area, const int64_t *nodes, const uint8_t *free_, double *send)
{
    double B[3][KMAX][3][KMAX];
    uint8_t ok[KMAX][3];
    for (int64_t r = 0; r < nr; ++r) {
        const int64_t cell = cells[r];
        const int k1 = (int)row[r];
        dof_free(k, nodes + cell * K, free_, ok);
        cell_block(k1, k1 + 1, k, K, ops + cell * 5 * K, hq + chunk[r] * NQ * NQ, area[cell], B);
        for (int i = 0; i < 3; ++i) {
            if (!ok[k1][i])
                continue;
            for (int k2 = 0; k2 < k; ++k2)
                for (int mm = 0; mm < 3; ++mm)
                    if (ok[k2][mm])
                        send[9 * slot[r * k + k2] + 3 * i + mm] += B[i][k1][mm][k2];
        }
    }
}
#undef k
#undef K
"""


def _library():
    """(ffi, lib) of the patch kernels (q = Q φ, Q_fᵀ g and the Hessian's contraction, the
    latter per position type int32/int64 and patch size k = K_EXACT, K_MAX), compiled on first
    use (:mod:`fem_morph.jit`)."""
    variants = [(t, str(k)) for t in ("int32", "int64") for k in (K_EXACT, K_MAX)]

    def fill(text, t, k):
        return text.replace("{IT}", t).replace("{k}", k)

    return jit.load("koiter_patches",
                    _KERNEL_CDEF_UNTYPED + "".join(fill(_KERNEL_CDEF, *v) for v in variants),
                    f"#define KMAX {K_MAX}\n" + _KERNEL_BODY
                    + "".join(fill(_KERNEL_TYPED, *v) for v in variants))

class PatchEnergyProblem(EnergyProblem):
    """Π(φ) = Π_cell(φ) + Π_patch(Q φ): the first a UFL form of φ (stretch), the second a UFL
    form of the patch field q (bending), combined with the exact chain rule (see the module
    docstring). Used by :func:`minimise.minimise` like any :class:`EnergyProblem`.

    Hessian: H = H_cell + Q_fᵀ H_q Q_f. H_q's 15x15 cell blocks are evaluated a batch of cells
    at a time (a compiled expression of the integrand's second derivative times the cell area,
    no matrix of H_q), contracted with each cell's patch operator and added into the one
    matrix of H by a C kernel (one pass over the cells, no temporaries beyond a cell's block), whose fixed CSR pattern of the rank's rows holds the cell form's entries
    too: dolfinx assembles H_cell into it (2-3× faster than a PETSc PtAP, no matrix of H_cell
    kept); under MPI the blocks of rows another rank owns (patch nodes beyond the partition)
    are summed per node pair and sent to it, once per Hessian. Linear solves: MUMPS LDLᵀ,
    ordered by PORD (:meth:`mumps_controls`; the patch stencil couples two rings of nodes; at
    18k cells one factorisation took 0.47 s against 0.96 s for MUMPS LU with its default
    ordering)."""

    def __init__(self, cell_energy, patch_energy, w, patches: PatchBending, bcs=(),
                 admissible=None, on_state=None, out_of_core=False):
        super().__init__(cell_energy, w, bcs=bcs, admissible=admissible, on_state=on_state,
                         out_of_core=out_of_core)
        self.patches = patches
        q = patches.q
        dq = ufl.TestFunction(q.function_space)
        g = ufl.derivative(patch_energy, q, dq)
        self.Ep = compat.form(patch_energy)
        self.Rp = compat.form(g)
        self.bp = create_vector(self.Rp)
        self._Hq_expr = _cell_hessian(patch_energy, q)
        self._hq = np.empty((CHUNK, NQ * NQ))
        assemble_hessian(self.A, self.H, self.bcs)  # the cell form's matrix: its sparsity ...
        self._setup_pattern(self.A)                 # ... becomes part of H's pattern

    def _setup_pattern(self, cell: PETSc.Mat):
        """The fixed CSR pattern of the rank's rows of H = H_cell + Q_fᵀ H_q Q_f, where each
        contribution goes, and (under MPI) which node pairs go to the rank owning their row;
        ``self.A`` becomes the matrix of that pattern (``cell``, the cell form's assembled
        matrix, gives its entries, block size and local-to-global map, and is destroyed).
        In serial the matrix holds its values in the array ``self._values``, into which the
        Hessian adds the patch blocks in place.

        Every pair of nodes in one patch (or one cell) couples all 3 × 3 of their dofs, so the
        pattern is built on nodes and expanded: in the dof CSR the row of dof 3a + i holds the
        3 m_a columns 3b + j of the m_a nodes b coupled to node a, in order, so the entry
        (3a + i, 3b + j) sits at 9 p_a + 3 m_a i + 3 r_ab + j (p_a: node a's first entry in the
        node pattern, r_ab: b's rank in a's row; a the rank's own node, b global). Pinned dofs
        keep their pattern entries; their patch contributions are zeroed."""
        pt, comm = self.patches, self.comm
        n = cell.getLocalSize()[0]
        nn = n // 3                                   # the rank's own nodes ...
        NN = cell.getSize()[0] // 3                   # ... of all nodes
        r0 = cell.getOwnershipRange()[0] // 3         # (global numbers r0, …, r0 + nn − 1)
        starts = np.asarray(cell.getOwnershipRanges()[:-1], np.int64) // 3
        si, sj, _ = cell.getValuesCSR()
        s_rows = np.repeat(np.arange(n), np.diff(si))
        pnodes = pt.patch_nodes
        own_pn = (pnodes >= r0) & (pnodes < r0 + nn)  # patch nodes whose rows are the rank's
        groups = []
        K = pt.local_nodes.shape[1]
        short = np.all(pt.local_nodes[:, K_EXACT:] < 0, axis=1)
        for cells, k in ((np.flatnonzero(short), K_EXACT), (np.flatnonzero(~short), K)):
            if len(cells) == 0:
                continue
            nd = pt.local_nodes[cells, :k]
            used = nd >= 0
            pair = used[:, :, None] & used[:, None, :]
            na = np.broadcast_to(pnodes[np.maximum(nd, 0)][:, :, None], pair.shape)
            nb = np.broadcast_to(pnodes[np.maximum(nd, 0)][:, None, :], pair.shape)
            own_pair = pair & own_pn[np.maximum(nd, 0)][:, :, None]
            groups.append([cells, k, nd, own_pair, pair & ~own_pair, na, nb])
        remote = np.unique(np.concatenate(
            [np.zeros(0, np.int64)]
            + [g[5][g[4]].astype(np.int64) * NN + g[6][g[4]] for g in groups]))
        received = self._exchange_pairs(remote, NN, starts)
        node_keys = np.unique(np.concatenate(
            [(s_rows // 3).astype(np.int64) * NN + sj // 3, received - r0 * NN]
            + [(g[5][g[3]].astype(np.int64) - r0) * NN + g[6][g[3]] for g in groups]))
        del s_rows, si, sj
        a_of, b_of = node_keys // NN, node_keys % NN
        p_node = np.searchsorted(a_of, np.arange(nn + 1))
        m = np.diff(p_node)                                   # node-pattern row lengths

        def dof_pos(a, i, b, j):
            """Position in the dof CSR of (3a + i, 3b + j) for node pairs in the pattern (a
            the rank's own node, b global)."""
            r_ab = np.searchsorted(node_keys, a.astype(np.int64) * NN + b) - p_node[a]
            return 9 * p_node[a] + 3 * m[a] * i + 3 * r_ab + j

        # dof CSR: row 3a + i has the columns 3b + j of a's nodes b, j = 0, 1, 2
        indptr = np.zeros(n + 1, np.int64)
        indptr[1:] = np.cumsum(np.repeat(3 * m, 3))
        cols = (3 * b_of[:, None] + np.arange(3)).reshape(-1)   # per node row, (b, j) ordered
        node_of_row = np.repeat(np.arange(nn), 3)
        lengths = 3 * m[node_of_row]
        within = np.arange(indptr[-1]) - np.repeat(indptr[:-1], lengths)
        cols_dof = cols[np.repeat(3 * p_node[:-1][node_of_row], lengths) + within]
        self._csr = (indptr.astype(PETSc.IntType), cols_dof.astype(PETSc.IntType))
        itype = np.int32 if len(cols_dof) < np.iinfo(np.int32).max else np.int64
        # the pattern row length of each patch node's row (0 for another rank's row)
        self._m = np.zeros(len(pnodes), itype)
        self._m[own_pn] = m[pnodes[own_pn] - r0]
        self._itype = "int32_t" if itype == np.int32 else "int64_t"
        it = np.dtype(itype).name
        lib = pt._lib
        self._kernel = {k: (getattr(lib, f"koiter_add_own_{it}_{k}"),
                            getattr(lib, f"koiter_add_send_{it}_{k}")) for k in (K_EXACT, K_MAX)}
        self._own8 = np.ascontiguousarray(own_pn).view(np.uint8)
        # the received pairs' positions (at i = j = 0) and their rows' lengths
        ra = (received // NN - r0).astype(np.int64)
        self._recv_pos = (dof_pos(ra, 0, received % NN, 0)[:, None, None]
                          + (3 * m[ra])[:, None, None] * np.arange(3)[:, None]
                          + np.arange(3)).reshape(-1)
        # per group: each cell's node-pair positions at i = j = 0 (int32 where they fit; the
        # 3 × 3 dofs of a pair follow by arithmetic in the kernel); an unused slot or a row of
        # another rank is skipped by the kernel, which sums the block of such a row into the
        # pair's slot of the send buffer (``remote``: the pairs in the order sent)
        self._groups = []
        for cells, k, nd, own_pair, rem_pair, na, nb in groups:
            nd0 = np.where(nd >= 0, nd, nd[:, :1])
            own_slot = own_pn[nd0]
            a_loc = np.where(own_slot, pnodes[nd0] - r0, 0)
            base = dof_pos(np.broadcast_to(a_loc[:, :, None], own_pair.shape), 0,
                           np.broadcast_to(pnodes[nd0][:, None, :], own_pair.shape), 0)
            base = np.where(own_slot[:, :, None], base, -1)
            rem = None
            if rem_pair.any():
                c_r, k_r = np.nonzero(np.any(rem_pair, axis=2))       # cells, row slots
                slot = np.searchsorted(remote, na[c_r, k_r].astype(np.int64) * NN
                                       + nb[c_r, k_r])                # (r, k) pair slots
                slot = np.where(rem_pair[c_r, k_r], slot, len(remote))  # unused: spare slot
                rem = (c_r.astype(np.int64), k_r.astype(np.int64),
                       np.ascontiguousarray(slot, np.int64))
            self._groups.append((np.ascontiguousarray(cells, np.int64), k,
                                 np.ascontiguousarray(base, itype), rem))
        self._n_remote = len(remote)
        self._nnz = len(cols_dof)
        sizes = ((n, 3 * NN), (n, 3 * NN))
        if comm.size == 1:  # the matrix's values are this array (not copied)
            self._values = np.zeros(self._nnz)
            A = PETSc.Mat().createAIJWithArrays(sizes, (*self._csr, self._values), comm=comm)
            A.setBlockSizes(*cell.getBlockSizes())  # (createAIJWithArrays does not set them)
        else:
            self._values = None
            A = PETSc.Mat().createAIJ(sizes, bsize=cell.getBlockSizes(),
                                      csr=(*self._csr, np.zeros(self._nnz)), comm=comm)
        A.setLGMap(*cell.getLGMap())  # the cell form is assembled into it by local dofs
        A.assemble()
        A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        cell.destroy()
        self.A = A

    def _exchange_pairs(self, remote, NN, starts):
        """Send the node pairs ``remote`` (keys a·NN + b, increasing) to the ranks owning their
        rows a (rank r owns the nodes from ``starts[r]`` on); returns the keys this rank
        receives (in the order of the senders' ranks), and keeps the counts for
        :meth:`hessian`'s exchange of their 3 × 3 blocks."""
        comm = self.comm
        owner = np.searchsorted(starts, remote // NN, side="right") - 1
        send = np.bincount(owner, minlength=comm.size).astype(np.int64)
        recv = np.asarray(comm.alltoall(list(send)), np.int64)
        self._counts = (send, recv)
        out = np.empty(int(recv.sum()), np.int64)
        if comm.size > 1:
            comm.Alltoallv([remote.astype(np.int64), (send, _displs(send)), MPI.INT64_T],
                           [out, (recv, _displs(recv)), MPI.INT64_T])
        return out

    def _ldlt(self, solver: str) -> bool:
        return solver == "mumps"

    def mumps_controls(self) -> dict:
        """:meth:`EnergyProblem.mumps_controls` and ICNTL(15) = 0: no 3 × 3 block compression
        of H for the analysis, which PETSc would set from the matrix's block size (ICNTL(15) =
        −3): PORD fills less without it (8.31M against 8.49M entries of L at 18k,
        docs/shell.md)."""
        return {**super().mumps_controls(), "icntl_15": 0}

    def cell_form_hessian(self) -> PETSc.Mat:
        """A new matrix of H_cell alone, the cell form's Hessian at the current state (identity
        rows and columns on the pinned dofs). Collective."""
        M = create_matrix(self.H)
        assemble_hessian(M, self.H, self.bcs)
        return M

    def patch_energy(self) -> float:
        self.patches.update(self.w)
        return self.comm.allreduce(dolfinx.fem.assemble_scalar(self.Ep), op=MPI.SUM)

    def energy(self) -> float:
        self.n_energy += 1
        if self.admissible is not None and self.admissible(self.w) is not None:
            return math.inf
        val = self.comm.allreduce(dolfinx.fem.assemble_scalar(self.E), op=MPI.SUM) \
            + self.patch_energy()
        return val if math.isfinite(val) else math.inf

    def gradient(self, b: PETSc.Vec) -> None:
        super().gradient(b)
        self.patches.update(self.w)
        with self.bp.localForm() as loc:
            loc.set(0.0)
        assemble_vector(self.bp, self.Rp)
        self.bp.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self.patches.add_transpose(self.bp, b)

    def hessian(self, A: PETSc.Mat) -> None:
        """A := H at the current state; ``A`` must be the problem's own matrix ``self.A``
        (its pattern). The cell form is assembled into it by dolfinx (pinned rows and columns
        identity), then the patch blocks Q_fᵀ H_q Q_f are added: in serial straight into the
        matrix's value array, under MPI by one CSR addition of the rank's rows."""
        if A.handle != self.A.handle:
            raise ValueError("PatchEnergyProblem.hessian assembles into its own matrix "
                             "(problem.A), whose pattern holds the patch couplings")
        self.n_hess += 1
        A.zeroEntries()
        assemble_matrix(A, self.H, bcs=self.bcs)  # H_cell, with a flush: its entries are in A
        self.patches.update(self.w)
        data = self._values if self._values is not None else np.zeros(self._nnz)
        send = np.zeros(9 * self._n_remote + 9)  # the 3 × 3 blocks of other ranks' rows
        pt = self.patches
        p = pt._ptr
        shared = (p(pt.ops), p(self._hq), p(pt.cell_area))
        nodes, free, own = p(pt.local_nodes, "int64_t"), p(pt._free8, "uint8_t"), \
            p(self._own8, "uint8_t")
        for cells, k, pos, rem in self._groups:
            for c0 in range(0, len(cells), CHUNK):  # H_q of CHUNK cells at once
                cc = cells[c0:c0 + CHUNK]
                nc = len(cc)
                # H_q's 15 × 15 blocks of these cells (∫_T ∂²e/∂q² = |T| ∂²e/∂q², e constant
                # on T: q and every coefficient of e are DG0; the kernel multiplies by |T|)
                self._Hq_expr.eval(cc.astype(np.int32), self._hq[:nc])
                add_own, add_send = self._kernel[k]
                add_own(nc, p(cc, "int64_t"), *shared, p(pos[c0:c0 + nc], self._itype),
                        nodes, p(self._m, self._itype), free, own, p(data))
                if rem is not None:
                    r0, r1 = np.searchsorted(rem[0], (c0, c0 + nc))
                    if r1 > r0:  # (the arguments' arrays held while the kernel runs)
                        at = rem[0][r0:r1]
                        cr, chunk = cells[at], at - c0
                        add_send(r1 - r0, p(cr, "int64_t"), p(chunk, "int64_t"),
                                    p(rem[1][r0:r1], "int64_t"), p(rem[2][r0:r1], "int64_t"),
                                    *shared, nodes, free, p(send))
        if self.comm.size > 1:
            send_n, recv_n = self._counts
            got = np.empty(9 * int(recv_n.sum()))
            self.comm.Alltoallv([send[:-9], (9 * send_n, _displs(9 * send_n)), MPI.DOUBLE],
                                [got, (9 * recv_n, _displs(9 * recv_n)), MPI.DOUBLE])
            np.add.at(data, self._recv_pos, got)
        if self._values is None:  # (the flush ends the cell form's insertion of the diagonal)
            A.assemble(PETSc.Mat.AssemblyType.FLUSH)
            A.setValuesCSR(*self._csr, data, addv=PETSc.InsertMode.ADD_VALUES)
        A.assemble()
