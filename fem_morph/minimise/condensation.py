"""Static condensation of a diagonal block of a Hessian: the Newton steps of the λ-inverse
solved on the positions alone.

The λ-inverse's second unknown s = log λ is piecewise constant (DG0) and enters Π (eq. W_s with
eq. regularization_energy_density) only through its own cell, so with w = (u, s) the Hessian is

    H = [[A, B], [Bᵀ, D]],    D diagonal,

and H d = g is solved exactly (not preconditioned) as

    S d_u = g_u − B D⁻¹ g_s,    d_s = D⁻¹ (g_s − Bᵀ d_u),    S = A − B D⁻¹ Bᵀ,

the Schur complement: the Hessian of Π with s minimised out to second order. S has the
positions' sparsity (B D⁻¹ Bᵀ couples the nodes of one cell, which A couples already) and only
their unknowns, so its factorisation is about half the cost of H's (docs/inverse.md). When D > 0,
H and S have equally many negative eigenvalues (Haynsworth's inertia additivity,
In H = In D + In S), so the inertia of a saddle check is read off the factorisation of S.
For the λ-inverse ∂²Π/∂s² > 0 in every cell (each term of W_s and W_r is a positive multiple of
an exponential of s); a D that is not positive everywhere (a shifted or foreign energy) is
reported and the caller factorises H itself.
"""
from __future__ import annotations

import numpy as np
from petsc4py import PETSc


class CondensationError(RuntimeError):
    """The dofs given as condensable couple to each other in the Hessian."""


class Condensation:
    """The condensed Newton system of the Hessian matrix ``A`` (PETSc, assembled) for the dofs
    ``local_dofs`` (local indices into the problem's vector, ghosts allowed: only owned ones are
    used), whose block of ``A`` must be diagonal. Collective."""

    def __init__(self, A: PETSc.Mat, local_dofs, n_owned: int):
        comm = A.getComm()
        rstart, rend = A.getOwnershipRange()
        local = np.unique(np.asarray(local_dofs, dtype=np.int64))
        local = local[local < n_owned]
        is_s = np.zeros(rend - rstart, dtype=bool)
        is_s[local] = True
        idx = np.arange(rstart, rend, dtype=PETSc.IntType)
        self.is_s = PETSc.IS().createGeneral(idx[is_s], comm=comm)
        self.is_u = PETSc.IS().createGeneral(idx[~is_s], comm=comm)
        self.S = self.B = self.C = self.P = self.Dinv = None
        self._checked = False
        self._scatters = None

    def update(self, A: PETSc.Mat) -> PETSc.Mat | None:
        """S = A_uu − B D⁻¹ Bᵀ from ``A``'s current values (the same matrix object each call, so
        that a factorisation of S keeps its symbolic analysis), or None if D is not positive in
        every condensed dof (then S does not carry H's inertia). Collective."""
        if not self._checked:
            Dm = A.createSubMatrix(self.is_s, self.is_s)
            n, nz = Dm.getSize()[0], Dm.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)["nz_used"]
            Dm.destroy()
            if nz > n:
                raise CondensationError(f"the condensed block of the Hessian is not diagonal "
                                        f"({int(nz)} entries in {n} rows)")
            self._checked = True
        diag = A.getDiagonal()
        D = diag.getSubVector(self.is_s)
        positive = D.min()[1] > 0
        if positive:
            if self.Dinv is None:
                self.Dinv = D.copy()
            else:
                D.copy(self.Dinv)
            self.Dinv.reciprocal()
        diag.restoreSubVector(self.is_s, D)
        diag.destroy()
        if not positive:
            return None
        self.S = A.createSubMatrix(self.is_u, self.is_u, submat=self.S)
        self.B = A.createSubMatrix(self.is_u, self.is_s, submat=self.B)
        # (petsc4py transposes in place when given no output matrix)
        self.C = self.B.transpose(self.C if self.C is not None else PETSc.Mat())
        self.C.diagonalScale(L=self.Dinv)                 # C = D⁻¹ Bᵀ
        self.P = self.B.matMult(self.C, result=self.P)    # P = B D⁻¹ Bᵀ
        self.S.axpy(-1.0, self.P, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        self.S.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        return self.S

    def _vectors(self, g: PETSc.Vec):
        if self._scatters is None:
            gu, gs = self.S.createVecRight(), self.Dinv.duplicate()
            self._scatters = (PETSc.Scatter().create(g, self.is_u, gu, None),
                              PETSc.Scatter().create(g, self.is_s, gs, None),
                              gu, gs, gu.duplicate(), gu.duplicate(), gs.duplicate())
        return self._scatters

    def solve(self, ksp: PETSc.KSP, g: PETSc.Vec, d: PETSc.Vec) -> None:
        """d = H⁻¹ g by the condensed system; ``ksp`` holds the factorisation of S."""
        su, ss, gu, gs, rhs, du, ds = self._vectors(g)
        fwd, rev = PETSc.ScatterMode.FORWARD, PETSc.ScatterMode.REVERSE
        ins = PETSc.InsertMode.INSERT_VALUES
        su.scatter(g, gu, ins, fwd)
        ss.scatter(g, gs, ins, fwd)
        ds.pointwiseMult(self.Dinv, gs)                   # D⁻¹ g_s
        self.B.mult(ds, rhs)
        rhs.aypx(-1.0, gu)                                # g_u − B D⁻¹ g_s
        ksp.solve(rhs, du)
        self.C.mult(du, gs)                               # D⁻¹ Bᵀ d_u
        ds.axpy(-1.0, gs)                                 # D⁻¹ (g_s − Bᵀ d_u)
        su.scatter(du, d, ins, rev)
        ss.scatter(ds, d, ins, rev)

    def destroy(self) -> None:
        for m in (self.S, self.B, self.C, self.P, self.Dinv):
            if m is not None:
                m.destroy()
        self.S = self.B = self.C = self.P = self.Dinv = None
        if self._scatters is not None:
            for obj in self._scatters:
                obj.destroy()
            self._scatters = None
