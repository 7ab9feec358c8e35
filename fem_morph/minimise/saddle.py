"""Minimum or saddle: the inertia of the Hessian at a converged state, a direction of negative
curvature, and leaving a saddle along it. A minimiser that stops on a small gradient can stop
at a saddle; every solver checks its final state with :func:`negative_curvature`."""
from __future__ import annotations

import math

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from .problem import EnergyProblem


def negative_curvature(problem: EnergyProblem, shift: float = 1e-10) -> int:
    """Number of negative eigenvalues of the Hessian at the current state (the inertia of
    its LDLᵀ factorisation by MUMPS, :meth:`EnergyProblem.factorise`), with H shifted by
    ``shift`` × mean |diag H| so that round-off on exactly singular directions is not
    counted. 0 at a minimum; > 0 at a saddle, where a minimiser that stops on a small
    gradient would otherwise report success. Collective. Costs one symmetric factorisation."""
    A = problem.A
    problem.hessian(A)
    A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    diag = A.getDiagonal()
    n = problem.comm.allreduce(diag.getLocalSize(), op=MPI.SUM)
    mean = problem.comm.allreduce(float(np.abs(diag.getArray()).sum()), op=MPI.SUM) / max(n, 1)
    shifted = diag.copy()
    shifted.shift(shift * mean)
    A.setDiagonal(shifted)
    try:
        return problem.factorise(A)
    finally:
        A.setDiagonal(diag)


def newton_inertia(problem: EnergyProblem, max_step: float = math.inf) -> int | None:
    """The number of negative eigenvalues of the unshifted Hessian that the last Newton step
    of the last converged direct minimisation of ``problem`` factorised (LDLᵀ inertia), if the
    current energy is still that minimisation's final one (same state and parameters) and the
    state moved by at most ``max_step`` (the largest change of an unknown) since that
    factorisation; else None. That Hessian H(x₀) is the one at the iterate before the last
    step (or at the final state x, when Newton stopped on its decrement): the eigenvalues of
    H(x) differ from those of H(x₀) by at most ‖H(x) − H(x₀)‖ = O(‖x − x₀‖), so 0 says what
    :func:`negative_curvature` would say unless an eigenvalue lies within that change of zero.
    The forward shell and the λ-inverse read it after any move of a converged Newton run
    (``max_step`` = ∞, measured: docs/shell.md, docs/inverse.md); a count > 0 should
    be checked by :func:`negative_curvature` (its shift discounts round-off on singular
    directions). Collective (one energy evaluation); costs no factorisation."""
    known = getattr(problem, "newton_inertia", None)
    if known is None:
        return None
    n_neg, energy, moved = known
    if moved > max_step:
        return None
    return n_neg if problem.energy() == energy else None


def negative_direction(problem: EnergyProblem, iterations: int = 40):
    """A direction of negative curvature of the Hessian H at the current state, or None.

    With D = |diag H| (the scaling of the fields), the shift σ < 0 is decreased by decades
    until H − σD has no negative pivot (its LDLᵀ inertia), so σ lies below the lowest
    generalised eigenvalue μ₁ of H v = μ D v and above μ₁ by at most a decade; inverse
    iteration with H − σD then converges to the eigenvector of μ₁. Returns (v, μ₁) with
    vᵀDv = 1 if μ₁ < 0, else (None, μ₁). Collective; deterministic (the start vector is D's
    diagonal, the same on any partition)."""
    A = problem.A
    problem.hessian(A)
    A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    diag = A.getDiagonal()
    D = diag.copy()
    D.abs()
    arr = D.getArray()
    floor = max(1e-300, 1e-12 * problem.comm.allreduce(float(arr.max(initial=0.0)), op=MPI.MAX))
    arr[arr < floor] = floor
    sigma = -1e-8
    try:
        while True:
            shifted = diag.copy()
            shifted.axpy(-sigma, D)
            A.setDiagonal(shifted)
            shifted.destroy()
            if problem.factorise(A) == 0:
                break
            sigma *= 10
            if sigma < -1e6:
                return None, math.nan
        x, y, Hx = D.duplicate(), D.duplicate(), D.duplicate()
        D.copy(x)
        mu = math.nan
        for _ in range(iterations):
            x.pointwiseMult(x, D)
            problem.solve_factorised(x, y)
            y.copy(x)
            Dx = x.duplicate()
            Dx.pointwiseMult(x, D)
            x.scale(1.0 / math.sqrt(max(x.dot(Dx), 1e-300)))
            Dx.destroy()
        A.setDiagonal(diag)
        A.mult(x, Hx)
        Dx = x.duplicate()
        Dx.pointwiseMult(x, D)
        mu = Hx.dot(x) / x.dot(Dx)
        Dx.destroy()
        y.destroy()
        Hx.destroy()
        return (x, mu) if mu < 0 else (None, mu)
    finally:
        A.setDiagonal(diag)


def escape_saddle(problem: EnergyProblem) -> bool:
    """Leave a saddle along its direction of negative curvature (:func:`negative_direction`):
    of ±α v, α halved from the largest step that changes some unknown by 0.1, the first that
    lowers Π is taken. Returns whether the state moved. Collective."""
    v, mu = negative_direction(problem)
    if v is None:
        return False
    x0 = problem.state_vector()
    E0 = problem.energy()
    vmax = v.norm(PETSc.NormType.NORM_INFINITY)
    alpha = 0.1 / max(vmax, 1e-300)
    trial = x0.duplicate()
    try:
        for _ in range(40):
            for sign in (1.0, -1.0):
                x0.copy(trial)
                trial.axpy(sign * alpha, v)
                problem.set_state(trial)
                E = problem.energy()
                if math.isfinite(E) and E < E0:
                    return True
            alpha *= 0.5
        problem.set_state(x0)
        return False
    finally:
        trial.destroy()
        x0.destroy()
        v.destroy()
