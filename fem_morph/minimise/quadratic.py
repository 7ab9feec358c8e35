"""The minimiser of a quadratic energy: one exact Newton step.

For Π(w) quadratic in w, the minimiser is w − H⁻¹∇Π from any state, with H constant: one
factorisation and one solve, no line search and no iteration. :func:`solve_quadratic` takes
that step by the problem's own LDLᵀ solver (:meth:`.problem.EnergyProblem.factorise`, its
condensed form for a condensing problem), and checks what makes the step the minimiser: H has
no negative pivot and the gradient after the step meets the Newton tolerances. The energy is
the problem's own, or another quadratic energy on the problem's unknown
(:class:`QuadraticEnergy`) whose Hessian has the problem's sparsity, so that it is factorised by
the problem's solver and reuses its symbolic analysis (the conformal flattening in the
λ-inverse's unknowns, :mod:`fem_morph.inverse.conformal`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import dolfinx
from mpi4py import MPI

from .problem import (
    EnergyProblem,
    MinimiseError,
    MinimiseOptions,
    MinimiseResult,
    assemble_gradient,
    assemble_hessian,
)


@dataclass
class QuadraticEnergy:
    """A quadratic energy on an :class:`EnergyProblem`'s unknown ``w``, by its compiled forms:
    ``E`` (the energy reported), ``R`` (its gradient in ``w``), ``H`` (its Hessian; the sparsity
    must lie in the problem's matrix) and the Dirichlet conditions ``bcs`` on ``w``."""
    E: object
    R: object
    H: object
    bcs: list


def solve_quadratic(problem: EnergyProblem, options: MinimiseOptions | None = None,
                    energy: QuadraticEnergy | None = None) -> MinimiseResult:
    """Minimise the quadratic ``energy`` (default the problem's own Π) from the problem's state
    by one exact Newton step w − H⁻¹∇E, H assembled into ``problem.A`` and factorised by the
    problem's solver. Converged when H has no negative pivot, the solve succeeded and ‖∇E‖
    after the step meets ``options``' ``gtol`` (absolute) or ``rtol`` (relative to the start's):
    a quadratic energy's exact step leaves the round-off of the solve (measured ≈ 1e-14 for the
    conformal flattening at 4.5k–18k cells). The state is left at the step, the energy reported
    is ``energy.E`` there (NaN when not converged). Collective."""
    opt = options or MinimiseOptions()
    t0 = time.perf_counter()
    w, A = problem.w, problem.A

    if energy is None:
        gradient, hessian, value = problem.gradient, problem.hessian, problem.energy
    else:
        def gradient(b):
            assemble_gradient(b, energy.R, energy.H, energy.bcs, w.vector)

        def hessian(M):
            assemble_hessian(M, energy.H, energy.bcs)

        def value():
            return problem.comm.allreduce(dolfinx.fem.assemble_scalar(energy.E), op=MPI.SUM)

    x, g, d = w.vector.copy(), problem.b.duplicate(), problem.b.duplicate()
    try:
        gradient(g)
        g0 = g.norm()
        hessian(A)
        try:
            n_neg = problem.factorise(A)
            ok = problem.solve_factorised(g, d)
        except MinimiseError as e:
            n_neg, ok, why = None, False, str(e)
        else:
            why = ("the matrix of the energy is not positive definite" if n_neg
                   else "the direct solve failed")
        if ok and n_neg == 0:
            x.axpy(-1.0, d)
            problem.set_state(x)
            gradient(g)
            gn = g.norm()
            converged = math.isfinite(gn) and (gn <= opt.gtol or gn <= opt.rtol * g0)
            reason = ("gradient norm below tolerance" if converged
                      else f"gradient {gn:.3g} after the exact step (start {g0:.3g})")
        else:
            converged, gn, reason = False, math.nan, why
        out = MinimiseResult(converged, reason, 1, value() if converged else math.nan, gn,
                             time.perf_counter() - t0, "ldlt")
        out.linear_solves, out.inertia = 1, n_neg
        return out
    finally:
        for v in (x, g, d):
            v.destroy()
