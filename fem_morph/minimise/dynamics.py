"""The paper's baseline minimiser (Sec 6.2): lightly damped Newtonian dynamics with
semi-implicit Euler steps and lumped masses, stopped when the velocities fall below a
threshold. ``minimise(problem, method="dynamics")`` runs it; kept to compare the Newton
methods of :mod:`.newton` with."""
from __future__ import annotations

import math
import time

from mpi4py import MPI
from petsc4py import PETSc

from .problem import EnergyProblem, MinimiseOptions, MinimiseResult, inadmissible_start


def lumped_mass(problem: EnergyProblem) -> PETSc.Vec:
    """Diagonal masses: the row sums of |H| at the start (an energy-scaled mass that makes one
    explicit time step dt meaningful for every field of a mixed unknown)."""
    problem.hessian(problem.A)
    m = problem.b.duplicate()
    problem.A.getDiagonal(m)
    m.abs()
    arr = m.getArray()
    floor = max(1e-12, 1e-8 * float(problem.comm.allreduce(arr.max(initial=0.0), op=MPI.MAX)))
    arr[arr < floor] = floor
    return m


def euler_step(x: PETSc.Vec, v: PETSc.Vec, g: PETSc.Vec, m: PETSc.Vec, dt: float,
               damping: float) -> None:
    """One semi-implicit (symplectic) Euler step of m v' = −∂Π/∂w − γ m v, w' = v (paper Sec
    6.2), in place, given g = ∂Π at x (overwritten by m⁻¹ g): v ← (1 − γ dt) v − dt m⁻¹ ∂Π,
    then x ← x + dt v."""
    g.pointwiseDivide(g, m)
    v.scale(1.0 - damping * dt)
    v.axpy(-dt, g)
    x.axpy(dt, v)


def damped_dynamics(problem: EnergyProblem, opt: MinimiseOptions) -> MinimiseResult:
    """Semi-implicit (symplectic) Euler on  m v' = −∂Π/∂w − γ m v,  w' = v  (paper Sec 6.2)."""
    t0 = time.perf_counter()
    x = problem.state_vector()
    problem.set_state(x)
    bad = inadmissible_start(problem, t0, "dynamics")
    if bad is not None:
        return bad
    v = x.duplicate()
    v.set(0.0)
    g = problem.b.duplicate()
    m = lumped_mass(problem)
    g0 = None
    for step in range(1, opt.max_steps + 1):
        problem.set_state(x)
        msg = problem.admissible(problem.w) if problem.admissible else None
        if msg is not None:
            return MinimiseResult(False, f"state became inadmissible at step {step} ({msg}); "
                                  "time step too large?", step, math.inf, math.nan,
                                  time.perf_counter() - t0, "dynamics")
        problem.gradient(g)
        gn = g.norm()
        g0 = gn if g0 is None else g0
        if not math.isfinite(gn):
            return MinimiseResult(False, "gradient became non-finite (time step too large?)",
                                  step, math.inf, gn, time.perf_counter() - t0, "dynamics")
        euler_step(x, v, g, m, opt.dt, opt.damping)
        vmax = v.norm(PETSc.NormType.NORM_INFINITY)
        if step > 10 and vmax < opt.vtol:
            problem.set_state(x)
            problem.gradient(g)
            return MinimiseResult(True, f"max velocity {vmax:.3g} < vtol", step, problem.energy(),
                                  g.norm(), time.perf_counter() - t0, "dynamics")
        if opt.gtol > 0 and gn <= opt.gtol:
            return MinimiseResult(True, "gradient below gtol", step, problem.energy(), gn,
                                  time.perf_counter() - t0, "dynamics")
    problem.set_state(x)
    return MinimiseResult(False, f"max_steps {opt.max_steps} reached", opt.max_steps,
                          problem.energy(), math.nan, time.perf_counter() - t0, "dynamics")
