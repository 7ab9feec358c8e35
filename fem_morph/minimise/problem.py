"""The energy problem every solver of fem-morph minimises, its options and its result.

A solver writes its energy Π(w) as a UFL form of one unknown Function ``w`` (a mixed space if it
has several fields) and hands it to :class:`EnergyProblem`, which compiles Π, its gradient
R = ∂Π/∂w and its Hessian H = ∂²Π/∂w² **once**; parameters are changed afterwards through
dolfinx Constants/Functions, never by rebuilding forms. :class:`MinimiseOptions` says how a
minimisation runs (:mod:`.newton` for the methods), :class:`MinimiseResult` what it did.

Each problem owns one direct solver, MUMPS LDLᵀ (:meth:`EnergyProblem.factorise`): its symbolic
analysis is made once and shared by the Newton steps and the saddle checks of one solve, and
for a problem with a condensable block (``condense``) it factorises the Schur complement
(:mod:`.condensation`). :meth:`EnergyProblem.release` is the one place that frees the PETSc
objects of a problem's solves; :func:`releasing` frees them at the end of a block.
"""
from __future__ import annotations

import contextlib
import dataclasses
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

from .. import compat
from ..errors import InputError
from .condensation import Condensation

METHODS = ("auto", "lm", "newton", "newtontr", "tao", "dynamics")

# Above this many global unknowns the direct solve is MUMPS LDLᵀ instead of MUMPS LU (its
# default ordering): measured on the inverse cone at 145k unknowns, analysis 1.9 s against
# 3.2 s, each later factorisation and solve 0.81 s against 1.0 s. Below it, LU as before.
LDLT_ABOVE = 20000
# The fill-reducing ordering of every MUMPS LDLᵀ factorisation (ICNTL(7)): 4, PORD. The MUMPS
# of the stack has no SCOTCH and no METIS (asked for either, it makes its own choice); of the
# orderings it has, PORD fills least on the shell's, the λ-inverse's and the conformal
# flattening's Hessians at every size measured, where MUMPS's own choice (7) takes AMF on the
# small ones (the shell's coarse path: 25 % more entries in L, 64 % more flops) and PORD on
# the large (docs/scaling.md, "The direct solver's ordering"). Given through the factor's
# options database entries: PETSc resets an ICNTL(7) set by MatMumpsSetIcntl before the
# analysis to 7.
MUMPS_ORDERING = 4


def ldlt_ksp(M: PETSc.Mat, controls: dict, prefix: str) -> tuple[PETSc.KSP, list[str]]:
    """A MUMPS LDLᵀ solver (KSP preonly, PC Cholesky) of the symmetric matrix ``M`` on its
    communicator, its factor's MUMPS ``controls`` (``{"icntl_7": 4, ...}``) given through
    entries of the options database under ``prefix``, which the analysis reads at the first
    ``setUp`` (an ICNTL(7) set by MatMumpsSetIcntl before it is reset by PETSc to 7, MUMPS's
    own choice). Returns the KSP and the names of those entries, for :func:`drop_options`
    once the analysis has read them."""
    ksp = PETSc.KSP().create(M.getComm())
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType("cholesky")
    pc.setFactorSolverType("mumps")
    M.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    ksp.setOperators(M)
    pc.setFactorSetUpSolverType()
    pc.getFactorMatrix().setOptionsPrefix(prefix)
    opts = PETSc.Options()
    names = []
    for key, value in controls.items():
        names.append(f"{prefix}mat_mumps_{key}")
        opts.setValue(names[-1], value)
    return ksp, names


def drop_options(names) -> None:
    """Delete these entries of the PETSc options database (it holds at most 512 in all: an
    entry per solver left in place would stay for good)."""
    opts = PETSc.Options()
    for name in names:
        opts.delValue(name)


_KSP_TYPES = {v for k, v in PETSc.KSP.Type.__dict__.items() if not k.startswith("_")}
_PC_TYPES = {v for k, v in PETSc.PC.Type.__dict__.items() if not k.startswith("_")}


class MinimiseError(RuntimeError):
    """Bad options, or a minimisation that failed where failure was not allowed."""


class MinimiseOptionsError(MinimiseError, InputError):
    """Options that cannot run (an unknown method, a tolerance < 0, PETSc options PETSc
    refuses): bad input, so also an :class:`errors.InputError`."""




@dataclass(frozen=True)
class MinimiseOptions:
    """How :func:`minimise` runs (frozen: :meth:`but` makes a changed copy)."""


    method: str = "auto"
    gtol: float = 1e-9          # stop when ‖∂Π/∂w‖₂ ≤ gtol (absolute) ...
    rtol: float = 1e-10         # ... or ≤ rtol · the initial gradient norm ...
    dtol: float = 1e-14         # ... or (lm) Newton decrement² / 2 ≤ dtol · max(|Π|, tiny)
    max_it: int = 100
    linear_solver: str = "mumps"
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
    # lm with the problem's own LDLᵀ solver: solve a Newton step H d = −g by CG (PETSc KSPCG)
    # preconditioned with the last LDLᵀ factorisation (of an earlier Hessian of the same run,
    # possibly shifted, without a negative pivot), to reuse_rtol of ‖g‖ (the unpreconditioned
    # residual) in at most `reuse` CG iterations; the Hessian is factorised afresh when CG
    # needs more or meets non-positive curvature, after a CG that needed more than half of
    # them, after a step the line search cut, and for shifted steps. 0: factorise every step
    # (exact Newton steps)
    reuse: int = 0
    reuse_rtol: float = 1e-8

    def __post_init__(self):
        if self.method not in METHODS:
            raise MinimiseOptionsError(f"unknown method '{self.method}'; choose from {', '.join(METHODS)}")
        for name in ("gtol", "rtol", "dt", "vtol", "reuse_rtol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise MinimiseOptionsError(f"option {name} must be a finite number ≥ 0; got {v!r}")
        if int(self.max_it) < 1:
            raise MinimiseOptionsError(f"max_it must be ≥ 1; got {self.max_it}")
        if isinstance(self.reuse, bool) or not isinstance(self.reuse, int) or self.reuse < 0:
            raise MinimiseOptionsError(f"reuse must be an integer ≥ 0; got {self.reuse!r}")
        if not 0 < self.reuse_rtol < 1:
            raise MinimiseOptionsError("reuse_rtol must lie in (0, 1) (the CG tolerance relative "
                                       f"to ‖g‖); got {self.reuse_rtol!r}")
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



    def but(self, **changes) -> MinimiseOptions:
        """A copy with ``changes`` (field names of :class:`MinimiseOptions`), validated; an
        unknown name raises :class:`MinimiseOptionsError` naming it."""
        check_keys(changes, MINIMISE_FIELDS, "minimiser", MinimiseOptionsError)
        return dataclasses.replace(self, **changes) if changes else self


MINIMISE_FIELDS = frozenset(f.name for f in dataclasses.fields(MinimiseOptions))


def check_keys(given, known, what: str, error: type) -> None:
    """Raise ``error`` naming the keys of ``given`` that are not in ``known`` (the options of
    ``what``), with the names that are."""
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise error(f"unknown {what} option{'s' if len(unknown) > 1 else ''} "
                    f"{', '.join(repr(k) for k in unknown)}; known: {', '.join(sorted(known))}")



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
    # lm with the problem's own LDLᵀ solver: the negative eigenvalues of the unshifted Hessian
    # at its last factorisation (None if the last step was shifted or never factorised), and
    # the largest change of an unknown since that factorisation (0: the state it factorised)
    inertia: int | None = None
    inertia_step: float = math.inf
    # lm with the problem's own LDLᵀ solver: accepted steps since its last factorisation (> 1
    # only with ``reuse``: the inertia then reports None, the factor being of an older state)
    factor_age: int = 0

    def summary(self) -> dict:
        return {"converged": self.converged, "reason": self.reason, "iterations": self.iterations,
                "energy": self.energy, "grad_norm": self.grad_norm, "time_s": self.time,
                "method": self.method, "attempts": self.attempts,
                "inertia": self.inertia, "inertia_step": self.inertia_step,
                "factor_age": self.factor_age,
                "linear": {"solver": self.linear_solver, "iterations": self.linear_iterations,
                           "solves": self.linear_solves, "reasons": dict(self.linear_reasons),
                           "fallbacks": self.linear_fallbacks}}



def assemble_gradient(b: PETSc.Vec, R, H, bcs, x: PETSc.Vec) -> None:
    """b = ∂Π/∂w from the compiled gradient form ``R`` at the state ``x``, with the Dirichlet
    conditions ``bcs`` (lifting by the Hessian form ``H``): zero on held dofs at their values,
    ``x − value`` where the state is off them. Collective."""
    with b.localForm() as loc:
        loc.set(0.0)
    assemble_vector(b, R)
    apply_lifting(b, [H], bcs=[bcs], x0=[x], scale=-1.0)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    set_bc(b, bcs, x, -1.0)


def assemble_hessian(A: PETSc.Mat, H, bcs) -> None:
    """A = ∂²Π/∂w² from the compiled Hessian form ``H``, identity rows on the dofs held by
    ``bcs``. Collective."""
    A.zeroEntries()
    assemble_matrix(A, H, bcs=bcs)
    A.assemble()


class EnergyProblem:
    """Π(w) with gradient and Hessian forms compiled once.

    ``energy``: a UFL scalar form in ``w`` (set quadrature degrees explicitly: UFL's estimate for
    these energies is degree ~80); ``bcs``: dolfinx DirichletBCs that fix dofs of ``w`` (rigid
    modes, clamps) at their values; ``admissible(w)`` (optional): returns None if the current
    state is admissible, or a message (e.g. inverted triangles), which makes the objective +∞ so
    line searches back off; it must be collective (same answer on every rank). ``condense``
    (optional): local dof indices whose block of the Hessian is diagonal (a DG0 field entering
    Π cell by cell); the direct Newton steps and the inertia then factorise the Schur complement
    on the other dofs (:mod:`condensation`) instead of H. ``on_state`` (optional): called after
    every :meth:`set_state`, for data that follow the state — a shell's rigid-mode pins, whose
    Dirichlet values must be the pinned dofs' values in the state set (else the gradient and
    the Newton step pull those dofs to values of another state); collective. ``out_of_core``:
    the direct solver's factors are written to files (MUMPS ICNTL(22) = 1, in the directory
    ``MUMPS_OOC_TMPDIR`` names, else /tmp) and memory holds only what the factorisation and
    each solve work on: the same factorisation, for the memory of a mesh whose factor does not
    fit (docs/scaling.md).
    """

    def __init__(self, energy, w: dolfinx.fem.Function, bcs=(), admissible: Callable = None,
                 hessian=None, condense=None, on_state: Callable | None = None,
                 out_of_core: bool = False):
        self.w = w
        self.out_of_core = bool(out_of_core)
        self.bcs = list(bcs)
        self.admissible = admissible
        self.on_state = on_state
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
        # (negative pivots, Π, move) of the last unshifted Newton factorisation of a converged
        # direct minimisation: Π its final energy, move the largest change of an unknown since
        # that factorisation (saddle.newton_inertia)
        self.newton_inertia = None
        self.condensation = None
        if condense is not None:
            V = w.function_space
            n_owned = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
            self.condensation = Condensation(self.A, condense, n_owned)

    # -- evaluation (collective) ---------------------------------------------------------
    def set_state(self, x: PETSc.Vec) -> None:
        x.copy(self.w.vector)
        self.w.vector.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        if self.on_state is not None:
            self.on_state()

    def energy(self) -> float:
        self.n_energy += 1
        if self.admissible is not None and self.admissible(self.w) is not None:
            return math.inf
        val = self.comm.allreduce(dolfinx.fem.assemble_scalar(self.E), op=MPI.SUM)
        return val if math.isfinite(val) else math.inf

    def gradient(self, b: PETSc.Vec) -> None:
        self.n_grad += 1
        assemble_gradient(b, self.R, self.H, self.bcs, self.w.vector)

    def hessian(self, A: PETSc.Mat) -> None:
        self.n_hess += 1
        assemble_hessian(A, self.H, self.bcs)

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
        """MUMPS LDLᵀ of ``M`` (default the Hessian matrix ``A``), made once per problem: the
        sparsity never changes, so the symbolic analysis of its first factorisation serves
        every later one — the Newton steps' and the inertia of every saddle check. Its MUMPS
        controls are :meth:`mumps_controls`, given to the factor through its own entries of the
        options database (read at the analysis). Set the operator (``setOperators``) before
        each use; :meth:`factorise` does."""
        if self._direct is None:
            M = self.A if M is None else M
            self._direct, self._direct_options = ldlt_ksp(M, self.mumps_controls(),
                                                          f"fem_morph_ldlt_{id(self)}_")
        return self._direct

    def _drop_direct_options(self) -> None:
        """Delete the options-database entries of :meth:`direct_ksp` once its analysis has
        read them (:func:`drop_options`)."""
        drop_options(getattr(self, "_direct_options", ()))
        self._direct_options = []

    def mumps_controls(self) -> dict:
        """The MUMPS controls of :meth:`direct_ksp`'s factor, ``{"icntl_7": 4, ...}``: the
        ordering ``MUMPS_ORDERING`` (PORD); ICNTL(13) = 1, which keeps the root node off
        ScaLAPACK, without which MUMPS does not count the negative pivots of a parallel
        factorisation; ICNTL(22) = 1 (the factor in files) with ``out_of_core``."""
        out = {"icntl_7": MUMPS_ORDERING, "icntl_13": 1}
        if self.out_of_core:
            out["icntl_22"] = 1
        return out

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
            finally:
                self._drop_direct_options()  # read by the analysis of the first setUp
            if not self.direct_failed():
                return int(ksp.getPC().getFactorMatrix().getMumpsInfog(12))
            self._release_ksp()
        raise MinimiseError("the LDLᵀ factorisation of the Hessian failed twice (MUMPS "
                            "INFOG(1) < 0): the step and the inertia are unknown")

    def has_factor(self) -> bool:
        """Whether the problem holds a factorisation of :meth:`factorise` that
        :meth:`solve_factorised` can solve with (made, not failed, not released)."""
        return self._direct is not None and self._direct_of is not None \
            and not self.direct_failed()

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

    # -- lifetime --------------------------------------------------------------------------
    def release(self, keep_factor: bool = False) -> None:
        """Free the PETSc objects of this problem's solves: the direct solver of
        :meth:`direct_ksp` (its factor; a later use analyses again) and the condensed matrices,
        unless ``keep_factor``; then every PETSc object Python dropped on the problem's
        communicators. dolfinx puts the vectors, the matrix and the mesh on three duplicates of
        the mesh's communicator, and petsc4py parks a dropped object of a parallel communicator
        until a collective clean-up on that very one: without it each Newton step's vectors
        stayed allocated for good (measured: +0.28 MB per dropped vector of an 18k-cell
        inverse; the twister at 1.15M grew past 9 GB per rank). :func:`minimise` runs it with
        ``keep_factor`` after every minimisation; a solver runs it when its solve ends
        (:func:`releasing`). The forms, ``A`` and ``b`` stay: the problem can be solved again.
        Collective."""
        if not keep_factor:
            self._release_ksp()
            if self.condensation is not None:
                self.condensation.destroy()
        for comm in (self.w.vector.getComm(), self.A.getComm(), self.comm):
            PETSc.garbage_cleanup(comm)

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
        """``ksp`` made a direct LU solve by ``solver`` (a minimisation's own, used where the
        steps do not take the problem's LDLᵀ solver: :meth:`shared_direct` false)."""
        ksp.setType("preonly")
        pc = ksp.getPC()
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


def inadmissible_start(problem: EnergyProblem, t0: float, method: str) -> MinimiseResult | None:
    """A not-converged result if the current state has no finite energy, else None: how every
    method refuses to start."""
    if math.isfinite(problem.energy()):
        return None
    msg = problem.admissible(problem.w) if problem.admissible else "energy is not finite"
    return MinimiseResult(False, f"initial state not admissible: {msg}", 0, math.inf, math.nan,
                          time.perf_counter() - t0, method)


@contextlib.contextmanager
def releasing(*problems: EnergyProblem):
    """Within the block the problems keep their direct solvers (one analysis serves every
    factorisation); at its end, however it ends, :meth:`EnergyProblem.release` frees them."""
    try:
        yield
    finally:
        for p in problems:
            p.release()
