"""The minimisation methods: :func:`minimise` runs one of them on an :class:`EnergyProblem`
(:mod:`.problem`) from its current state:

``"lm"``           Newton with a Levenberg–Marquardt shift H + μ|diag H| (μ raised until the
                   step is a descent direction, lowered after full steps) and an Armijo
                   backtracking line search on Π, stopped on the gradient norm or when the
                   Newton decrement g·H⁻¹g/2 of an unshifted step falls to round-off (a shifted
                   step's decrement tends to 0 with μ whatever g is: it stops nothing);
                   PETSc KSP/LU does the algebra.
                   Needed because these energies have indefinite Hessians away from the
                   minimiser (soft modes, defects), where plain Newton steps go uphill;
``"newton"``       PETSc SNES ``newtonls`` with the energy as SNES objective, so the backtracking
                   line search (``bt``) decreases Π itself, not the residual norm;
``"newtontr"``     SNES trust-region Newton;
``"tao"``          PETSc TAO ``bnls``: bound-constrained Newton line search, robust on
                   indefinite Hessians (it falls back to gradient steps and shifts the Hessian);
                   optional bounds on w;
``"dynamics"``     the paper's baseline (Sec 6.2): lightly damped Newtonian dynamics with
                   semi-implicit Euler steps and lumped masses, stopped when the velocities fall
                   below a threshold (:mod:`.dynamics`);
``"auto"``         (default) ``lm`` first; if it does not converge, restart from the same
                   initial state with ``tao``.

Every call returns a :class:`MinimiseResult` that says whether it converged, why it stopped,
how many iterations it took, the energy, the gradient norm and the wall time, and how the
linear systems of the Newton steps were solved (``linear_solver``, ``linear_iterations``, the
KSP converged reasons, fallbacks).

Linear systems: by default a direct factorisation (MUMPS, so that it runs in parallel; LDLᵀ for
the Koiter shell), which on these sparse 2D Hessians beat every Krylov method measured (see
docs/scaling.md). ``MinimiseOptions.petsc_options`` hands the solve of each Newton step to any
PETSc KSP/PC instead, the dolfinx way: a dict of options (applied under a unique prefix) or the
prefix of options already set in ``PETSc.Options()``. A Krylov solve is inexact-Newton (an
Eisenstat–Walker forcing term sets its relative tolerance unless the options set ``ksp_rtol``);
a solve that fails (negative KSP converged reason) is never accepted: ``lm`` raises its shift
and, after ``krylov_failures`` failures in one Newton step, factorises directly for the rest of
the run. The inertia of a saddle check (:mod:`.saddle`) always factorises directly.

Reusing factorisations (``MinimiseOptions.reuse``, ``lm`` with the problem's own LDLᵀ solver):
a Newton step solves H d = −g by conjugate gradients (PETSc KSPCG, :func:`factor_cg`) with
the LDLᵀ of an earlier Hessian of the same run (possibly shifted, without a negative pivot) as
a shell preconditioner, to ``reuse_rtol`` ‖g‖ in the unpreconditioned residual (inexact
Newton; the stop on the Newton decrement is taken only on an exact step),
and factorises H afresh when CG needs more than ``reuse`` iterations or meets non-positive
curvature, after a CG that needed more than half of them, and after a step the line search
cut. The inertia of a factorisation (``saddle.newton_inertia``, ``MinimiseResult.inertia``) is
reported only when the final state is the factorised one or one step from it
(``MinimiseResult.factor_age`` ≤ 1); otherwise a saddle check factorises the final Hessian.
"""
from __future__ import annotations

import logging
import math
import time

from petsc4py import PETSc

from .dynamics import damped_dynamics
from .problem import (
    EnergyProblem,
    MinimiseError,
    MinimiseOptions,
    MinimiseOptionsError,
    MinimiseResult,
    inadmissible_start,
)

log = logging.getLogger("fem_morph.minimise")

# lm: an exact Newton step on a positive definite Hessian whose decrease Π does not resolve at
# any step length ends the run when the decrease is at most this fraction of |Π| (1e4 × dtol:
# the round-off of Π summed over ~10⁴ cells; measured on a 2 000-cell cone of the λ-inverse:
# 2.2e-13 |Π| at its floor, docs/inverse.md)
ROUNDOFF_DECREMENT = 1e-10

# Above this many global unknowns the Newton steps of ``lm`` use KRYLOV_DEFAULTS instead of the
# direct factorisation when petsc_options is not given. None: always direct. Measured on the
# inverse cone (145k unknowns, docs/scaling.md) one MUMPS factorisation and solve took 1.0–1.6 s,
# BoomerAMG-preconditioned MINRES/GMRES 14–18 s (127–159 iterations) on the LM-shifted Hessian
# and did not converge in 1000 iterations on the unshifted one; no crossover was found.
KRYLOV_ABOVE = None


def krylov_defaults(comm=None) -> dict:
    """The Krylov options of an inexact Newton step: MINRES (the shifted Hessian is symmetric)
    preconditioned by BoomerAMG if PETSc has hypre, else GAMG (with the per-field constant
    vectors as near-nullspace, set by :class:`EnergyProblem`)."""
    opts = {"ksp_type": "minres", "ksp_max_it": 500}
    if PETSc.Sys.hasExternalPackage("hypre"):
        opts.update({"pc_type": "hypre", "pc_hypre_type": "boomeramg"})
    else:
        opts.update({"pc_type": "gamg"})
    return opts


_CG_STOPS = (PETSc.KSP.ConvergedReason.CONVERGED_CG_NEG_CURVE,
             PETSc.KSP.ConvergedReason.CONVERGED_CG_CONSTRAINED)
_KSP_REASONS = {v: k for k, v in PETSc.KSP.ConvergedReason.__dict__.items()
                if not k.startswith("_") and isinstance(v, int)}



# ----------------------------------------------------------------------------- linear solves
class _Linear:
    """The linear solver of one minimisation: its KSP, whether it is a Krylov method, the
    options prefix it owns (deleted at the end), and the counts reported in the result."""

    def __init__(self, problem: EnergyProblem, ksp: PETSc.KSP, opt: MinimiseOptions,
                 force_direct: bool = False, shared: bool = False):
        self.problem, self.ksp, self.opt = problem, ksp, opt
        self.prefix = None
        self.iterations = self.solves = self.fallbacks = 0
        self.reasons: dict = {}
        self.label = "direct"
        self.krylov = False
        self.user_rtol = False
        po = None if force_direct else linear_options(problem, opt)
        if po is None:
            if not shared:
                problem._lu(ksp, opt.linear_solver)
            return
        opts = PETSc.Options()
        if isinstance(po, str):
            prefix = po
        else:
            prefix = self.prefix = f"fm_ksp_{id(ksp)}_"
            for k, v in po.items():
                opts[prefix + k] = "" if v is None else (str(v).lower() if isinstance(v, bool)
                                                         else v)
        ksp.setOptionsPrefix(prefix)
        try:
            ksp.setFromOptions()
        except PETSc.Error as e:
            self.cleanup()
            raise MinimiseOptionsError(f"petsc_options {po!r} rejected by PETSc: {e}") from None
        pc = ksp.getPC()
        self.krylov = ksp.getType() != "preonly"
        self.user_rtol = opts.hasName(prefix + "ksp_rtol")
        self.label = f"{ksp.getType()}+{pc.getType()}"
        if pc.getType() == "gamg":
            problem.A.setNearNullSpace(problem.near_nullspace())

    def record(self, reason, its: int) -> None:
        self.solves += 1
        self.iterations += int(its)
        name = _KSP_REASONS.get(reason, str(reason))
        self.reasons[name] = self.reasons.get(name, 0) + 1

    def cleanup(self) -> None:
        if self.prefix is not None:
            opts = PETSc.Options()
            for k in list(opts.getAll()):
                if k.startswith(self.prefix):
                    del opts[k]
            self.prefix = None

    def report(self, res: MinimiseResult, fallback_label: str = "") -> MinimiseResult:
        res.linear_solver = self.label + fallback_label
        res.linear_iterations = self.iterations
        res.linear_solves = self.solves
        res.linear_reasons = dict(self.reasons)
        res.linear_fallbacks = self.fallbacks
        return res


def linear_options(problem: EnergyProblem, opt: MinimiseOptions):
    """The PETSc options of the Newton steps' linear solves (dict or prefix), or None for the
    direct factorisation: ``opt.petsc_options`` if set, else :func:`krylov_defaults` above
    ``KRYLOV_ABOVE`` global unknowns, else None."""
    if opt.petsc_options is not None:
        return opt.petsc_options
    if KRYLOV_ABOVE is not None and problem.A.getSize()[0] > KRYLOV_ABOVE:
        return krylov_defaults(problem.comm)
    return None


def _forcing(gn: float, gn_prev: float | None, eta_prev: float | None) -> float:
    """Eisenstat–Walker forcing term (their choice 2, γ = 0.9, α = 2, with their safeguard):
    the relative tolerance of an inexact Newton step, in [1e-10, 1e-2]."""
    if gn_prev is None or eta_prev is None or not (gn_prev > 0):
        return 1e-2
    eta = 0.9 * (gn / gn_prev) ** 2
    if 0.9 * eta_prev ** 2 > 0.1:
        eta = max(eta, 0.9 * eta_prev ** 2)
    return min(1e-2, max(1e-10, eta))



def _finish(problem: EnergyProblem, x, converged: bool, reason: str, iterations: int,
            t0: float, method: str, grad: bool = True) -> MinimiseResult:
    """Leave the problem at state ``x`` and report it (energy, gradient norm, time)."""
    problem.set_state(x)
    gn = math.nan
    if grad:
        G = problem.b.duplicate()
        problem.gradient(G)
        gn = G.norm()
        G.destroy()
    return MinimiseResult(converged, reason, iterations, problem.energy(), gn,
                          time.perf_counter() - t0, method)


_SNES_REASONS = {v: k for k, v in PETSc.SNES.ConvergedReason.__dict__.items()
                 if not k.startswith("_")}
_TAO_REASONS = {v: k for k, v in PETSc.TAO.Reason.__dict__.items() if not k.startswith("_")}


def _snes(problem: EnergyProblem, opt: MinimiseOptions, kind: str) -> MinimiseResult:
    t0 = time.perf_counter()
    snes = PETSc.SNES().create(problem.comm)
    prefix = f"fm_snes_{id(snes)}_"
    snes.setOptionsPrefix(prefix)
    opts = PETSc.Options()
    snes.setType(kind)
    if kind == "newtonls":
        opts[prefix + "snes_linesearch_type"] = "bt"
        opts[prefix + "snes_linesearch_max_it"] = 40
    if opt.verbose:
        opts[prefix + "snes_monitor"] = ""
        opts[prefix + "snes_linesearch_monitor"] = ""
    x = problem.state_vector()

    def objective(snes_, xv):
        problem.set_state(xv)
        return problem.energy()

    def residual(snes_, xv, F):
        problem.set_state(xv)
        problem.gradient(F)

    def jacobian(snes_, xv, J, P):
        problem.set_state(xv)
        problem.hessian(J)

    snes.setObjective(objective)
    snes.setFunction(residual, problem.b.duplicate())
    snes.setJacobian(jacobian, problem.A)
    snes.setTolerances(atol=opt.gtol, rtol=opt.rtol, stol=0.0, max_it=opt.max_it)
    snes.setFromOptions()
    try:
        lin = _Linear(problem, snes.getKSP(), opt)
    except MinimiseError:
        _destroy(snes)
        raise
    problem.set_state(x)
    res = inadmissible_start(problem, t0, f"snes-{kind}")
    if res is None:
        try:
            snes.solve(None, x)
            reason = snes.getConvergedReason()
            res = _finish(problem, x, reason > 0, _SNES_REASONS.get(reason, str(reason)),
                          snes.getIterationNumber(), t0, f"snes-{kind}")
        except PETSc.Error as e:  # e.g. a factorisation failure
            res = _finish(problem, x, False, f"PETSc error in SNES: {e}",
                          snes.getIterationNumber(), t0, f"snes-{kind}", grad=False)
        if lin.krylov:
            lin.iterations = snes.getLinearSolveIterations()
            lin.solves = snes.getIterationNumber()
            lin.reasons = {"failed solves": snes.getLinearSolveFailures()}
        lin.report(res)
    for k in list(opts.getAll()):  # this solver's options only; the SNES is freed either way
        if k.startswith(prefix):
            del opts[k]
    lin.cleanup()
    _destroy(snes)
    return res


def _destroy(solver) -> None:
    """Destroy a SNES or TAO and, first, its KSP's factorisation: ``destroy`` alone left the
    factor alive (measured: 25 MB per TAO minimisation of an 18k-cell inverse, never freed)."""
    solver.getKSP().reset()
    solver.destroy()


def _tao(problem: EnergyProblem, opt: MinimiseOptions) -> MinimiseResult:
    t0 = time.perf_counter()
    tao = PETSc.TAO().create(problem.comm)
    tao.setType("bnls")
    x = problem.state_vector()

    def objgrad(tao_, xv, G):
        problem.set_state(xv)
        f = problem.energy()
        problem.gradient(G)
        return f

    def hessian(tao_, xv, H, P):
        problem.set_state(xv)
        problem.hessian(H)

    tao.setObjectiveGradient(objgrad, problem.b.duplicate())
    tao.setHessian(hessian, problem.A)
    tao.setTolerances(gatol=opt.gtol, grtol=0.0, gttol=opt.rtol)
    tao.setMaximumIterations(opt.max_it)
    if opt.lower is not None or opt.upper is not None:
        lo = x.duplicate()
        hi = x.duplicate()
        lo.set(PETSc.NINFINITY)
        hi.set(PETSc.INFINITY)
        if opt.lower is not None:
            (opt.lower.vector if hasattr(opt.lower, "vector") else opt.lower).copy(lo)
        if opt.upper is not None:
            (opt.upper.vector if hasattr(opt.upper, "vector") else opt.upper).copy(hi)
        tao.setVariableBounds(lo, hi)
    tao.setFromOptions()
    try:
        lin = _Linear(problem, tao.getKSP(), opt)
    except MinimiseError:
        _destroy(tao)
        raise
    tao.getKSP().getPC().setReusePreconditioner(False)
    problem.set_state(x)
    bad = inadmissible_start(problem, t0, "tao-bnls")
    if bad is not None:
        lin.cleanup()
        _destroy(tao)
        return bad
    try:
        tao.solve(x)
        reason = tao.getConvergedReason()
        res = _finish(problem, x, reason > 0, _TAO_REASONS.get(reason, str(reason)),
                      tao.getIterationNumber(), t0, "tao-bnls")
    except PETSc.Error as e:
        res = _finish(problem, x, False, f"PETSc error in TAO: {e}", tao.getIterationNumber(),
                      t0, "tao-bnls", grad=False)
    if lin.krylov:
        lin.iterations = tao.getKSP().getIterationNumber()  # the last solve's (TAO keeps no
        lin.solves = tao.getIterationNumber()                # total that petsc4py reads)
    lin.report(res)
    lin.cleanup()
    _destroy(tao)
    return res


def _lm_solve(ksp, A, g, d) -> bool:
    """Solve A d = g by a fresh factorisation of A (the run's own preonly KSP); False on a
    failed factorisation or solve."""
    ksp.setOperators(A)
    try:
        ksp.solve(g, d)
        return ksp.getConvergedReason() >= 0
    except PETSc.Error:
        return False


class _FactorPC:
    """The shell preconditioner (PETSc PC type ``python``, petsc4py's PCSHELL) of
    :func:`factor_cg`: z = M⁻¹ r by the problem's last factorisation M,
    :meth:`EnergyProblem.solve_factorised` (through the condensed system where the problem
    condenses). A failed solve fills z with NaN, so that KSPCG stops with
    DIVERGED_NANORINF on every rank."""

    def __init__(self, problem: EnergyProblem):
        self.problem = problem

    def apply(self, pc, r, z):
        if not self.problem.solve_factorised(r, z):
            z.set(math.nan)


def factor_cg(problem: EnergyProblem, rtol: float, max_it: int) -> PETSc.KSP:
    """The KSP of :func:`_pcg`: PETSc KSPCG on the Hessian, preconditioned by a shell PC that
    applies the problem's last LDLᵀ factorisation (:class:`_FactorPC`), stopped when the
    unpreconditioned residual ‖b − A x‖ ≤ rtol ‖b‖ (KSPSetNormType UNPRECONDITIONED, so that
    the test is on the true residual and not on KSPCG's default preconditioned one; with a
    nonzero initial guess PETSc's default test measures against ‖b‖; no divergence test), in
    at most ``max_it`` ≥ 1 iterations. It records the Lanczos coefficients (Ritz values) of
    each solve, which :func:`_pcg` reads for the curvature. Collective; destroy it after use."""
    if int(max_it) < 1:
        raise ValueError(f"factor_cg needs max_it ≥ 1; got {max_it!r}")
    ksp = PETSc.KSP().create(problem.comm)
    ksp.setType("cg")
    ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
    ksp.setTolerances(rtol=float(rtol), atol=0.0, divtol=1e300, max_it=int(max_it))
    ksp.setInitialGuessNonzero(True)
    ksp.setComputeEigenvalues(True)
    pc = ksp.getPC()
    pc.setType("python")
    pc.setPythonContext(_FactorPC(problem))
    return ksp


def _pcg(problem: EnergyProblem, cg: PETSc.KSP, A: PETSc.Mat, b: PETSc.Vec,
         x: PETSc.Vec) -> tuple[bool, int]:
    """Solve A x = b by the KSPCG ``cg`` of :func:`factor_cg` (preconditioned with the problem's
    last LDLᵀ factorisation M, kept as it is: the matrix A may hold another Hessian since),
    from x₀ = M⁻¹ b, until ‖b − A x‖ ≤ rtol ‖b‖ (the unpreconditioned residual; ``cg``'s
    rtol and max_it). Returns (converged, CG iterations); not converged after max_it
    iterations, on non-positive curvature or a failed solve.

    Non-positive curvature: KSPCG stops with DIVERGED_INDEFINITE_MAT when pᵀAp is 0 or
    changes sign from the iteration before, and DIVERGED_INDEFINITE_PC when rᵀM⁻¹r does; a
    pᵀAp of one sign in every iteration is accepted by KSPCG, so a converged solve whose
    Lanczos matrix (its Ritz values, the same on every rank) is not positive definite — some
    pᵀAp ≤ 0, as M is positive definite — is reported not converged too. Collective."""
    pc = problem._direct.getPC() if problem._direct is not None else None
    if pc is None:
        return False, 0
    pc.setReusePreconditioner(True)  # a solve must not refactorise A's new values
    try:
        if not problem.solve_factorised(b, x):
            return False, 0
        cg.setOperators(A)
        try:
            cg.solve(b, x)
        except PETSc.Error:
            return False, cg.getIterationNumber()
        its = cg.getIterationNumber()
        ok = cg.getConvergedReason() > 0
        if ok and its > 0:
            ok = bool(min(e.real for e in cg.computeEigenvalues()) > 0)
        return ok, its
    finally:
        pc.setReusePreconditioner(False)


def _krylov_solve(ksp, A, g, d, lin: _Linear) -> bool:
    """Solve A d = g by the Krylov method of ``lin``; True only if the KSP converged (a
    positive converged reason). Every solve's reason and iterations are recorded."""
    ksp.setOperators(A)
    try:
        ksp.solve(g, d)
        reason = ksp.getConvergedReason()
    except PETSc.Error:
        reason = "PETSc error"
    lin.record(reason, ksp.getIterationNumber())
    # CG stopped on negative curvature has not solved the system: the shift must rise
    return isinstance(reason, int) and reason > 0 and reason not in _CG_STOPS


def _lm(problem: EnergyProblem, opt: MinimiseOptions) -> MinimiseResult:
    """Levenberg–Marquardt-shifted Newton with Armijo backtracking on the energy."""
    t0 = time.perf_counter()
    x = problem.state_vector()
    problem.set_state(x)
    bad = inadmissible_start(problem, t0, "lm")
    if bad is not None:
        return bad
    E = problem.energy()
    problem.newton_inertia = None
    g, d, diag, xt = (problem.b.duplicate() for _ in range(4))
    absdiag = None
    # the problem's own LDLᵀ solver where the steps factorise by LDLᵀ: its analysis is reused
    shared = (linear_options(problem, opt) is None
              and problem.shared_direct(opt.linear_solver))
    ksp = None if shared else PETSc.KSP().create(problem.comm)
    lin = _Linear(problem, ksp, opt, shared=shared)
    fallback = ""
    A = problem.A
    gn_prev = eta = None
    mu, mu_min, mu_max = 0.0, 1e-8, 1e12
    # the inertia of the last unshifted factorisation (problem.factorise) and the largest
    # change of an unknown since: a saddle check can read it instead of factorising again
    inertia, inertia_step = None, math.inf
    # reuse: CG preconditioned by the last factorisation (this run's, possibly shifted,
    # without a negative pivot);
    # factor_age counts the accepted steps since it, refactor asks for a fresh one
    reuse = int(opt.reuse) if shared else 0
    cg = factor_cg(problem, opt.reuse_rtol, reuse) if reuse else None
    factor_ok, factor_age, refactor = False, 0, True
    problem.gradient(g)
    gn = g0 = g.norm()
    it = 0
    reason, converged = f"max_it {opt.max_it} reached", False
    while True:
        if not math.isfinite(gn):
            reason = "gradient not finite"
            break
        if gn <= opt.gtol or gn <= opt.rtol * g0:
            reason, converged = "gradient norm below tolerance", True
            break
        if it >= opt.max_it:
            break
        it += 1
        problem.hessian(A)
        A.getDiagonal(diag)
        if absdiag is not None:
            absdiag.destroy()
        absdiag = diag.copy()
        absdiag.abs()
        arr = absdiag.getArray()
        arr[arr == 0] = 1.0
        accepted = False
        failures = 0
        exact_tried, stalled = False, ""  # an unshifted factorised step tried at this iterate
        if lin.krylov:
            eta = _forcing(gn, gn_prev, eta)
            if not lin.user_rtol:
                ksp.setTolerances(rtol=eta, atol=0.0)
        while mu <= mu_max:
            by_cg = False  # whether this try's step is CG's (inexact) rather than the factor's
            exact_pd = False  # ... the exact step on a factorisation without negative pivots
            if mu > 0:
                shifted = diag.copy()
                shifted.axpy(mu, absdiag)
                A.setDiagonal(shifted)
                shifted.destroy()
            if lin.krylov:
                ok = _krylov_solve(ksp, A, g, d, lin)
                if not ok:
                    failures += 1
                    if failures >= opt.krylov_failures:
                        # the Krylov method fails on this Hessian: factorise from here on
                        log.info("lm: %d failed Krylov solves (%s) at Newton step %d; direct "
                                 "factorisation for the rest of the run", failures,
                                 lin.label, it)
                        lin.cleanup()
                        ksp.destroy()
                        # the problem's own (condensed) factorisation where it has one
                        shared = problem.shared_direct(opt.linear_solver)
                        ksp = None if shared else PETSc.KSP().create(problem.comm)
                        counts = (lin.iterations, lin.solves, lin.reasons, lin.fallbacks + 1)
                        label = lin.label
                        lin = _Linear(problem, ksp, opt, force_direct=True, shared=shared)
                        (lin.iterations, lin.solves, lin.reasons, lin.fallbacks) = counts
                        lin.label, fallback = label, " then direct"
            elif shared:
                ok = False
                if reuse and mu == 0 and factor_ok and not refactor:
                    ok, its = _pcg(problem, cg, A, g, d)
                    lin.record("CG preconditioned by an earlier LDLᵀ" if ok else
                               "CG not converged: refactorised", its)
                    # the factor ages: after a slow CG (more than half the bound) the next
                    # step factorises instead of failing at the bound
                    refactor = 2 * its > reuse
                    by_cg = ok
                if not ok:
                    try:
                        n_neg = problem.factorise(A)
                        ok = problem.solve_factorised(g, d)
                    except MinimiseError:
                        n_neg, ok = None, False  # released: the next try analyses afresh
                    inertia, inertia_step = (n_neg, 0.0) if mu == 0 else (None, math.inf)
                    exact_tried = exact_tried or mu == 0
                    exact_pd = mu == 0 and n_neg == 0
                    factor_ok, factor_age, refactor = n_neg == 0, 0, False
                    lin.solves += 1  # a converged CG counted its solve in lin.record
            else:
                ok = _lm_solve(ksp, A, g, d)
                lin.solves += 1
                exact_tried = exact_tried or mu == 0
            d.scale(-1.0)
            slope = g.dot(d) if ok else math.inf
            if mu > 0:
                A.setDiagonal(diag)
            if not (ok and math.isfinite(slope) and slope < -1e-14 * gn * d.norm()):
                mu = max(10 * mu, mu_min)
                continue
            if -0.5 * slope <= opt.dtol * max(abs(E), 1e-300):
                if by_cg:
                    # an inexact (CG) step's decrement bounds nothing: the exact step decides
                    by_cg, refactor = False, True
                    continue
                if mu > 0:
                    # nor does a shifted one's (gᵀ(H + μD)⁻¹g → 0 as μ grows, whatever g is):
                    # the unshifted step decides; tried already at this iterate, it gave no
                    # descent, and Π cannot be lowered by a step it resolves
                    if not exact_tried:
                        mu = 0.0
                        continue
                    stalled = (f"no descent step: the shifted steps' decrease is below round-off "
                               f"of Π while |g| = {gn:.3e} (a non-smooth or ill-defined Π)")
                    break
                accepted = True
                reason, converged = "Newton decrement at round-off level", True
                break
            t = 1.0
            while t > 1e-10:
                x.copy(xt)
                xt.axpy(t, d)
                problem.set_state(xt)
                Et = problem.energy()
                if Et <= E + 1e-4 * t * slope:
                    break
                t *= 0.5
            if t > 1e-10:
                xt.copy(x)
                E = Et
                accepted = True
                inertia_step += t * d.norm(PETSc.NormType.NORM_INFINITY)
                # the line search measures how good the quadratic model was: full steps relax
                # the shift, short ones raise it (trust-region-like control of μ)
                if t == 1.0:
                    mu = 0.0 if mu <= mu_min else mu / 4
                elif t < 0.5:
                    mu = max(4 * mu, 1e-4)
                factor_age += shared
                refactor = refactor or t < 1.0  # a cut step: factorise the next Hessian
                break
            problem.set_state(x)
            if exact_pd and -0.5 * slope <= ROUNDOFF_DECREMENT * max(abs(E), 1e-300):
                # the exact step of a positive definite Hessian predicts a decrease that Π does
                # not resolve at any step length: Π is at its round-off floor
                accepted = True
                reason, converged = ("Newton decrement at round-off level (Π does not resolve "
                                     "the exact step's decrease)"), True
                break
            mu = max(10 * mu, mu_min)
        if not accepted:
            reason = stalled or "no descent step found even with the largest shift"
            break
        if converged:
            break
        problem.set_state(x)
        problem.gradient(g)
        gn_prev = gn
        gn = g.norm()
        if opt.verbose and problem.comm.rank == 0:
            print(f"  lm {it:3d}  E = {E:.12e}  |g| = {gn:.3e}  mu = {mu:.1e}  t = {t:.3g}"
                  + (f"  ksp its {lin.iterations}" if lin.krylov else ""), flush=True)
    problem.set_state(x)
    # read by saddle.newton_inertia while Π is this E: only a factorisation of the Hessian at
    # the final state or at the iterate before the last step (not one reused for longer)
    if converged and inertia is not None and factor_age <= 1:
        problem.newton_inertia = (inertia, E, inertia_step)
    lin.cleanup()
    for solver in (ksp, cg):
        if solver is not None:
            solver.destroy()
    for v in (x, g, d, diag, xt, absdiag):
        if v is not None:
            v.destroy()
    out = MinimiseResult(converged, reason, it, E, gn, time.perf_counter() - t0, "lm")
    out.factor_age = factor_age
    if factor_age <= 1:
        out.inertia, out.inertia_step = inertia, inertia_step
    return lin.report(out, fallback)


def minimise(problem: EnergyProblem, options: MinimiseOptions | None = None,
             **changes) -> MinimiseResult:
    """Minimise ``problem`` from its current state; the state is left at the result.

    ``changes``: fields of :class:`MinimiseOptions` that override those of ``options`` (an
    unknown name raises :class:`MinimiseOptionsError` naming it). With ``method="auto"`` a
    failed Newton run is retried with TAO bnls from the same initial state; the result lists
    both attempts. After the run the PETSc objects Python dropped are freed
    (:meth:`EnergyProblem.release` with ``keep_factor``)."""
    opt = (options or MinimiseOptions()).but(**changes)
    try:
        return _minimise(problem, opt)
    finally:
        problem.release(keep_factor=True)


def _minimise(problem: EnergyProblem, opt: MinimiseOptions) -> MinimiseResult:
    if opt.method not in ("lm", "auto"):
        problem.release()  # SNES, TAO and dynamics make their own solvers
    if opt.method == "lm":
        return _lm(problem, opt)
    if opt.method == "newton":
        return _snes(problem, opt, "newtonls")
    if opt.method == "newtontr":
        return _snes(problem, opt, "newtontr")
    if opt.method == "tao":
        return _tao(problem, opt)
    if opt.method == "dynamics":
        return damped_dynamics(problem, opt)
    start = problem.state_vector()
    first = _lm(problem, opt)
    if first.converged:
        start.destroy()
        return first
    log.info("lm did not converge (%s); retrying with TAO bnls", first.reason)
    problem.release()
    problem.set_state(start)
    start.destroy()
    second = _tao(problem, opt)
    second.attempts = [first.summary()]
    second.time += first.time
    return second
