"""One energy-minimisation layer for every solver in fem-morph.

A solver writes its energy Π(w) as a UFL form of one unknown Function ``w`` (a mixed space if it
has several fields) and hands it to :class:`EnergyProblem`, which compiles Π, its gradient
R = ∂Π/∂w and its Hessian H = ∂²Π/∂w² **once**; parameters are changed afterwards through
dolfinx Constants/Functions, never by rebuilding forms. :func:`minimise` then runs one of

``"lm"``           Newton with a Levenberg–Marquardt shift H + μ|diag H| (μ raised until the
                   step is a descent direction, lowered after full steps) and an Armijo
                   backtracking line search on Π, stopped on the gradient norm or when the
                   Newton decrement g·H⁻¹g/2 falls to round-off; PETSc KSP/LU does the algebra.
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
                   below a threshold;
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
the run. :func:`negative_curvature` (the inertia) always factorises directly.

:func:`follow_path` is the continuation driver shared by the forward activation (λ dialled from
1 to its target) and by families of inverse problems: warm starts, adaptive steps that grow on
easy steps and are cut back on failure, the last good state kept.
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import dolfinx
import numpy as np
import ufl
from dolfinx.fem.petsc import (
    apply_lifting,
    assemble_matrix,
    assemble_vector,
    create_matrix,
    create_vector,
    set_bc,
)
from mpi4py import MPI
from petsc4py import PETSc

from . import compat
from .condensation import Condensation
from .errors import InputError

log = logging.getLogger("fem_morph.minimise")

METHODS = ("auto", "lm", "newton", "newtontr", "tao", "dynamics")

# Above this many global unknowns the Newton steps of ``lm`` use KRYLOV_DEFAULTS instead of the
# direct factorisation when petsc_options is not given. None: always direct. Measured on the
# inverse cone (145k unknowns, docs/scaling.md) one MUMPS factorisation and solve took 1.0–1.6 s,
# BoomerAMG-preconditioned MINRES/GMRES 14–18 s (127–159 iterations) on the LM-shifted Hessian
# and did not converge in 1000 iterations on the unshifted one; no crossover was found.
KRYLOV_ABOVE = None
# Above this many global unknowns the direct solve is MUMPS LDLᵀ (SCOTCH ordering) instead of
# MUMPS LU (its default ordering): measured on the inverse cone at 145k unknowns, analysis 1.9 s
# against 3.2 s, each later factorisation and solve 0.81 s against 1.0 s. Below it, LU as before.
LDLT_ABOVE = 20000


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


_KSP_TYPES = {v for k, v in PETSc.KSP.Type.__dict__.items() if not k.startswith("_")}
_PC_TYPES = {v for k, v in PETSc.PC.Type.__dict__.items() if not k.startswith("_")}
_CG_STOPS = (PETSc.KSP.ConvergedReason.CONVERGED_CG_NEG_CURVE,
             PETSc.KSP.ConvergedReason.CONVERGED_CG_CONSTRAINED)
_KSP_REASONS = {v: k for k, v in PETSc.KSP.ConvergedReason.__dict__.items()
                if not k.startswith("_") and isinstance(v, int)}


class MinimiseError(RuntimeError):
    """Bad options, or a minimisation that failed where failure was not allowed."""


class MinimiseOptionsError(MinimiseError, InputError):
    """Options that cannot run (an unknown method, a tolerance < 0, PETSc options PETSc
    refuses): bad input, so also an :class:`errors.InputError`."""


@dataclass
class MinimiseOptions:
    method: str = "auto"
    gtol: float = 1e-9          # stop when ‖∂Π/∂w‖₂ ≤ gtol (absolute) ...
    rtol: float = 1e-10         # ... or ≤ rtol · the initial gradient norm ...
    dtol: float = 1e-14         # ... or (lm) Newton decrement² / 2 ≤ dtol · max(|Π|, tiny)
    max_it: int = 100
    linear_solver: str = "mumps"
    lag: int = 1                # lm: refactorise the Hessian every `lag` iterations; between,
                                # GMRES preconditioned by the last LU (cheap when H varies slowly)
    # damped dynamics (baseline): time step, damping rate γ, stop when max |v| < vtol
    dt: float = 0.05
    damping: float = 1.0
    vtol: float = 1e-6
    max_steps: int = 200000
    lower: object = None        # TAO bounds: Function/Vec or None
    upper: object = None
    verbose: bool = False
    # the linear solve of each Newton step: None (direct, or KRYLOV_DEFAULTS above
    # KRYLOV_ABOVE unknowns), a dict of PETSc options (without prefix, e.g. {"ksp_type":
    # "minres", "pc_type": "hypre"}), or the prefix (str) of options set in PETSc.Options()
    petsc_options: object = None
    krylov_failures: int = 3    # lm: failed Krylov solves in one Newton step before direct

    def __post_init__(self):
        if self.method not in METHODS:
            raise MinimiseOptionsError(f"unknown method '{self.method}'; choose from {', '.join(METHODS)}")
        for name in ("gtol", "rtol", "dt", "vtol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise MinimiseOptionsError(f"option {name} must be a finite number ≥ 0; got {v!r}")
        if int(self.max_it) < 1:
            raise MinimiseOptionsError(f"max_it must be ≥ 1; got {self.max_it}")
        po = self.petsc_options
        if po is not None and not isinstance(po, (dict, str)):
            raise MinimiseOptionsError("petsc_options must be a dict of PETSc options or an options "
                                f"prefix (str); got {type(po).__name__}")
        if isinstance(po, dict):
            for key in po:
                if not isinstance(key, str) or key.startswith("-"):
                    raise MinimiseOptionsError(f"petsc_options key {key!r}: give option names without "
                                        "'-' or prefix, e.g. 'ksp_type'")
            for key, known, what in (("ksp_type", _KSP_TYPES, "KSP"), ("pc_type", _PC_TYPES, "PC")):
                if key in po and str(po[key]) not in known:
                    raise MinimiseOptionsError(f"petsc_options {key}={po[key]!r} is not a PETSc {what} "
                                        f"type; choose from {', '.join(sorted(known))}")



@dataclass
class MinimiseResult:
    converged: bool
    reason: str
    iterations: int
    energy: float
    grad_norm: float
    time: float
    method: str
    attempts: list = field(default_factory=list)  # earlier tries (auto), as dicts
    # the linear solves: "direct" or "<ksp>+<pc>", total Krylov iterations, number of solves,
    # {KSP converged reason: count}, and failed Krylov steps replaced by direct factorisations
    linear_solver: str = "direct"
    linear_iterations: int = 0
    linear_solves: int = 0
    linear_reasons: dict = field(default_factory=dict)
    linear_fallbacks: int = 0

    def summary(self) -> dict:
        return {"converged": self.converged, "reason": self.reason, "iterations": self.iterations,
                "energy": self.energy, "grad_norm": self.grad_norm, "time_s": self.time,
                "method": self.method, "attempts": self.attempts,
                "linear": {"solver": self.linear_solver, "iterations": self.linear_iterations,
                           "solves": self.linear_solves, "reasons": dict(self.linear_reasons),
                           "fallbacks": self.linear_fallbacks}}


class EnergyProblem:
    """Π(w) with gradient and Hessian forms compiled once.

    ``energy``: a UFL scalar form in ``w`` (set quadrature degrees explicitly: UFL's estimate for
    these energies is degree ~80); ``bcs``: dolfinx DirichletBCs that fix dofs of ``w`` (rigid
    modes, clamps) at their values; ``admissible(w)`` (optional): returns None if the current
    state is admissible, or a message (e.g. inverted triangles), which makes the objective +∞ so
    line searches back off; it must be collective (same answer on every rank). ``condense``
    (optional): local dof indices whose block of the Hessian is diagonal (a DG0 field entering
    Π cell by cell); the direct Newton steps and the inertia then factorise the Schur complement
    on the other dofs (:mod:`condensation`) instead of H.
    """

    def __init__(self, energy, w: dolfinx.fem.Function, bcs=(), admissible: Callable = None,
                 hessian=None, condense=None):
        self.w = w
        self.bcs = list(bcs)
        self.admissible = admissible
        self.comm = w.function_space.mesh.comm
        t0 = time.perf_counter()
        dw = ufl.TestFunction(w.function_space)
        ddw = ufl.TrialFunction(w.function_space)
        grad = ufl.derivative(energy, w, dw)
        hess = ufl.derivative(grad, w, ddw) if hessian is None else hessian
        self.E = compat.form(energy)
        self.R = compat.form(grad)
        self.H = compat.form(hess)
        self.compile_time = time.perf_counter() - t0
        self.A = create_matrix(self.H)
        self.b = create_vector(self.R)
        self.n_energy = self.n_grad = self.n_hess = 0
        self._direct = None  # the LDLᵀ solver, made once (direct_ksp)
        self._direct_of = None  # what it factorises: "condensed" (S) or "full" (A)
        self.condensation = None
        if condense is not None:
            V = w.function_space
            n_owned = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
            self.condensation = Condensation(self.A, condense, n_owned)

    # -- evaluation (collective) ---------------------------------------------------------
    def set_state(self, x: PETSc.Vec) -> None:
        x.copy(self.w.vector)
        self.w.vector.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def energy(self) -> float:
        self.n_energy += 1
        if self.admissible is not None and self.admissible(self.w) is not None:
            return math.inf
        val = self.comm.allreduce(dolfinx.fem.assemble_scalar(self.E), op=MPI.SUM)
        return val if math.isfinite(val) else math.inf

    def gradient(self, b: PETSc.Vec) -> None:
        self.n_grad += 1
        with b.localForm() as loc:
            loc.set(0.0)
        assemble_vector(b, self.R)
        apply_lifting(b, [self.H], bcs=[self.bcs], x0=[self.w.vector], scale=-1.0)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        set_bc(b, self.bcs, self.w.vector, -1.0)

    def hessian(self, A: PETSc.Mat) -> None:
        self.n_hess += 1
        A.zeroEntries()
        assemble_matrix(A, self.H, bcs=self.bcs)
        A.assemble()

    def state_vector(self) -> PETSc.Vec:
        return self.w.vector.copy()

    def _ldlt(self, solver: str) -> bool:
        """Whether the direct solve of the Newton steps is MUMPS LDLᵀ (above ``LDLT_ABOVE``)."""
        return solver == "mumps" and LDLT_ABOVE is not None and self.A.getSize()[0] > LDLT_ABOVE

    def shared_direct(self, solver: str) -> bool:
        """Whether the direct Newton steps use the problem's own LDLᵀ solver (:meth:`factorise`):
        always for a condensed problem, else above ``LDLT_ABOVE`` unknowns."""
        return solver == "mumps" and (self.condensation is not None or self._ldlt(solver))

    def direct_ksp(self, M: PETSc.Mat | None = None) -> PETSc.KSP:
        """MUMPS LDLᵀ (SCOTCH ordering) of ``M`` (default the Hessian matrix ``A``), made once
        per problem: the sparsity never changes, so the symbolic analysis of its first
        factorisation serves every later one — the Newton steps' and the inertia of every
        saddle check. ICNTL(13) = 1 keeps the root node off ScaLAPACK, without which MUMPS does
        not count the negative pivots of a parallel factorisation. Set the operator
        (``setOperators``) before each use; :meth:`factorise` does."""
        if self._direct is None:
            M = self.A if M is None else M
            ksp = PETSc.KSP().create(self.comm)
            ksp.setType("preonly")
            pc = ksp.getPC()
            pc.setType("cholesky")
            pc.setFactorSolverType("mumps")
            M.setOption(PETSc.Mat.Option.SYMMETRIC, True)
            ksp.setOperators(M)
            pc.setFactorSetUpSolverType()
            F = pc.getFactorMatrix()
            F.setMumpsIcntl(7, 3)
            F.setMumpsIcntl(13, 1)
            self._direct = ksp
        return self._direct

    def factorise(self, A: PETSc.Mat | None = None) -> int:
        """LDLᵀ-factorise the Hessian matrix (``A``, default the problem's, with its values as
        they are now) by the problem's own solver (:meth:`direct_ksp`); for a condensed problem
        its Schur complement S (:mod:`condensation`) when D > 0, else H. Returns the number of
        negative eigenvalues of H (MUMPS INFOG(12), equal for H and S). A failed factorisation
        is made afresh once (MUMPS factorises no more after a failure); a second failure raises
        :class:`MinimiseError`. Collective. :meth:`solve_factorised` then solves with it."""
        A = self.A if A is None else A
        M, of = A, "full"
        if self.condensation is not None:
            S = self.condensation.update(A)
            if S is not None:
                M, of = S, "condensed"
        if self._direct_of != of:
            self._release_ksp()
        for _ in range(2):
            ksp = self.direct_ksp(M)
            self._direct_of = of
            ksp.setOperators(M)
            try:
                ksp.setUp()
            except PETSc.Error:
                pass
            if not self.direct_failed():
                return int(ksp.getPC().getFactorMatrix().getMumpsInfog(12))
            self._release_ksp()
        raise MinimiseError("the LDLᵀ factorisation of the Hessian failed twice (MUMPS "
                            "INFOG(1) < 0): the step and the inertia are unknown")

    def solve_factorised(self, b: PETSc.Vec, x: PETSc.Vec) -> bool:
        """x = H⁻¹ b with the factorisation of the last :meth:`factorise`; False if the solve
        failed (a negative KSP converged reason or a PETSc error). Collective."""
        ksp = self._direct
        try:
            if self._direct_of == "condensed":
                self.condensation.solve(ksp, b, x)
            else:
                ksp.solve(b, x)
        except PETSc.Error:
            return False
        return ksp.getConvergedReason() >= 0

    def collect_garbage(self) -> None:
        """Free the PETSc objects that Python dropped on this problem's communicators: dolfinx
        puts the vectors, the matrix and the mesh on three duplicates of the mesh's
        communicator, and petsc4py parks a dropped object of a parallel communicator until a
        collective clean-up on that very one. Collective."""
        for comm in (self.w.vector.getComm(), self.A.getComm(), self.comm):
            PETSc.garbage_cleanup(comm)

    def release_direct(self) -> None:
        """Free :meth:`direct_ksp` (its factor; a later use analyses again) and the condensed
        matrices."""
        self._release_ksp()
        if self.condensation is not None:
            self.condensation.destroy()

    def _release_ksp(self) -> None:
        if self._direct is not None:
            self._direct.destroy()
            self._direct = None
        self._direct_of = None

    def direct_failed(self) -> bool:
        """Whether the last factorisation of :meth:`direct_ksp` failed (MUMPS INFOG(1) < 0):
        MUMPS then refuses every later factorisation of the same instance, so the solver must
        be released and made again. Collective."""
        if self._direct is None or self._direct.getPC().getType() != "cholesky":
            return False
        try:
            F = self._direct.getPC().getFactorMatrix()
            return int(F.getMumpsInfog(1)) < 0
        except PETSc.Error:
            return False

    def _lu(self, ksp: PETSc.KSP, solver: str) -> None:
        ksp.setType("preonly")
        pc = ksp.getPC()
        if self._ldlt(solver):
            # large: MUMPS LDLᵀ of the symmetric Hessian with the SCOTCH ordering
            prefix = f"fem_morph_direct_{id(self)}_"
            ksp.setOptionsPrefix(prefix)
            PETSc.Options().setValue(f"{prefix}mat_mumps_icntl_7", 3)
            self.A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
            pc.setType("cholesky")
            pc.setFactorSolverType("mumps")
            return
        pc.setType("lu")
        if self.comm.size > 1 or solver == "mumps":
            pc.setFactorSolverType(solver)

    def near_nullspace(self) -> PETSc.NullSpace:
        """One constant vector per scalar component of ``w`` (each field of a mixed space, each
        component of a vector field), normalised: the near-nullspace that GAMG builds its
        coarse spaces from."""
        V = self.w.function_space
        leaves = []

        def walk(S):
            if S.num_sub_spaces == 0:
                leaves.append(S)
            for i in range(S.num_sub_spaces):
                walk(S.sub(i))

        walk(V)
        vecs = []
        for S in leaves:
            f = dolfinx.fem.Function(V)
            if S is V:
                f.x.array[:] = 1.0
            else:
                f.x.array[np.asarray(S.collapse()[1], np.int64)] = 1.0
            v = f.vector.copy()
            v.normalize()
            vecs.append(v)
        return PETSc.NullSpace().create(vectors=vecs, comm=self.comm)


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


# ----------------------------------------------------------------------------- methods
def _inadmissible_start(problem: EnergyProblem, t0: float, method: str):
    """A not-converged result if the current state has no finite energy, else None."""
    if math.isfinite(problem.energy()):
        return None
    msg = problem.admissible(problem.w) if problem.admissible else "energy is not finite"
    return MinimiseResult(False, f"initial state not admissible: {msg}", 0, math.inf, math.nan,
                          time.perf_counter() - t0, method)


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
    res = _inadmissible_start(problem, t0, f"snes-{kind}")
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
    bad = _inadmissible_start(problem, t0, "tao-bnls")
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


def _lm_solve(ksp, A, g, d, lagged) -> bool:
    """Solve A d = g: a fresh LU (lagged None), or GMRES preconditioned by the LU of an
    earlier Hessian, refactorising when that LU is too old or GMRES does not converge."""
    def attempt(refactor):
        if lagged is None:
            ksp.setOperators(A)
        else:
            if refactor:
                if lagged["P"] is None:
                    lagged["P"] = A.copy()
                else:
                    A.copy(lagged["P"], structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
                lagged["age"] = 0
            ksp.setOperators(A, lagged["P"])
            ksp.getPC().setReusePreconditioner(not refactor)
        try:
            ksp.solve(g, d)
            return ksp.getConvergedReason() > 0 or (lagged is None and
                                                    ksp.getConvergedReason() >= 0)
        except PETSc.Error:
            return False

    if lagged is None:
        return attempt(True)
    fresh = lagged["P"] is None or lagged["age"] >= lagged["lag"]
    ok = attempt(fresh)
    if not ok and not fresh:
        ok = attempt(True)
    lagged["age"] += 1
    return ok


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
    bad = _inadmissible_start(problem, t0, "lm")
    if bad is not None:
        return bad
    E = problem.energy()
    g, d, diag, xt = (problem.b.duplicate() for _ in range(4))
    absdiag = None
    # the problem's own LDLᵀ solver where the steps factorise by LDLᵀ: its analysis is reused
    shared = (opt.lag <= 1 and linear_options(problem, opt) is None
              and problem.shared_direct(opt.linear_solver))
    ksp = None if shared else PETSc.KSP().create(problem.comm)
    lin = _Linear(problem, ksp, opt, shared=shared)
    fallback = ""
    A = problem.A
    lagged = None
    gn_prev = eta = None
    if opt.lag > 1 and not lin.krylov:
        ksp.setType("gmres")
        ksp.setTolerances(rtol=1e-10, atol=0.0, max_it=40)
        lagged = {"P": None, "age": 0, "lag": int(opt.lag)}
    mu, mu_min, mu_max = 0.0, 1e-8, 1e12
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
        if lin.krylov:
            eta = _forcing(gn, gn_prev, eta)
            if not lin.user_rtol:
                ksp.setTolerances(rtol=eta, atol=0.0)
        while mu <= mu_max:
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
                        shared = opt.lag <= 1 and problem.shared_direct(opt.linear_solver)
                        ksp = None if shared else PETSc.KSP().create(problem.comm)
                        counts = (lin.iterations, lin.solves, lin.reasons, lin.fallbacks + 1)
                        label = lin.label
                        lin = _Linear(problem, ksp, opt, force_direct=True, shared=shared)
                        (lin.iterations, lin.solves, lin.reasons, lin.fallbacks) = counts
                        lin.label, fallback = label, " then direct"
            elif shared:
                try:
                    problem.factorise(A)
                    ok = problem.solve_factorised(g, d)
                except MinimiseError:
                    ok = False  # released: the next (shifted) try analyses afresh
                lin.solves += 1
            else:
                ok = _lm_solve(ksp, A, g, d, lagged)
                lin.solves += 1
            d.scale(-1.0)
            slope = g.dot(d) if ok else math.inf
            if mu > 0:
                A.setDiagonal(diag)
            if not (ok and math.isfinite(slope) and slope < -1e-14 * gn * d.norm()):
                mu = max(10 * mu, mu_min)
                continue
            if -0.5 * slope <= opt.dtol * max(abs(E), 1e-300):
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
                # the line search measures how good the quadratic model was: full steps relax
                # the shift, short ones raise it (trust-region-like control of μ)
                if t == 1.0:
                    mu = 0.0 if mu <= mu_min else mu / 4
                elif t < 0.5:
                    mu = max(4 * mu, 1e-4)
                break
            problem.set_state(x)
            mu = max(10 * mu, mu_min)
        if not accepted:
            reason = "no descent step found even with the largest shift"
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
    lin.cleanup()
    if ksp is not None:
        ksp.destroy()
    for v in (x, g, d, diag, xt, absdiag):
        if v is not None:
            v.destroy()
    return lin.report(MinimiseResult(converged, reason, it, E, gn, time.perf_counter() - t0,
                                     "lm"), fallback)


def minimise(problem: EnergyProblem, options: MinimiseOptions | None = None,
             **kw) -> MinimiseResult:
    """Minimise ``problem`` from its current state; the state is left at the result.

    Keyword arguments override fields of ``options``. With ``method="auto"`` a failed Newton
    run is retried with TAO bnls from the same initial state; the result lists both attempts.
    """
    opt = options or MinimiseOptions()
    if kw:
        opt = MinimiseOptions(**{**opt.__dict__, **kw})
    try:
        return _minimise(problem, opt)
    finally:
        # petsc4py parks the PETSc objects of a parallel communicator that Python drops (every
        # vector here: dolfinx's are on the mesh's) until a collective clean-up: without it
        # each Newton step's vectors stayed allocated for good (measured: +0.28 MB per dropped
        # vector of an 18k-cell inverse; the twister at 1.15M grew past 9 GB per rank)
        problem.collect_garbage()


def _minimise(problem: EnergyProblem, opt: MinimiseOptions) -> MinimiseResult:
    if opt.method not in ("lm", "auto"):
        problem.release_direct()  # SNES, TAO and dynamics make their own solvers
    if opt.method == "lm":
        return _lm(problem, opt)
    if opt.method == "newton":
        return _snes(problem, opt, "newtonls")
    if opt.method == "newtontr":
        return _snes(problem, opt, "newtontr")
    if opt.method == "tao":
        return _tao(problem, opt)
    if opt.method == "dynamics":
        from .dynamics import damped_dynamics

        return damped_dynamics(problem, opt)
    start = problem.state_vector()
    first = _lm(problem, opt)
    if first.converged:
        start.destroy()
        return first
    log.info("lm did not converge (%s); retrying with TAO bnls", first.reason)
    problem.release_direct()
    problem.set_state(start)
    start.destroy()
    second = _tao(problem, opt)
    second.attempts = [first.summary()]
    second.time += first.time
    return second


# ----------------------------------------------------------------------------- continuation


# Saddle tools (:mod:`saddle`) and paths of minimisations (:mod:`paths`) are read through this
# module too: ``minimise.negative_curvature``, ``minimise.follow_path``, …
from .saddle import (  # noqa: E402  (after the classes they use)
    escape_saddle as escape_saddle,
    negative_curvature as negative_curvature,
    negative_direction as negative_direction,
)

_PATHS = ("follow_path", "PathStep", "PathResult")


def __getattr__(name):
    if name in _PATHS:
        from . import paths

        return getattr(paths, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
