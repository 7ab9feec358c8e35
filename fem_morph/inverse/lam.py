"""The general λ-inverse problem (Problem III, paper Sec 6).

Given a target surface (a triangle mesh in 3D), a director ψ(x, y) on the flat plane and ν,
find flat positions u = (x, y) ∈ CG1 and λ ∈ DG0 on the target mesh minimising

    Π = ∫_T ( W_s(∇u ∇uᵀ, ψ(u), λ, ν) + W_r(λ/λ_rest, Γ) ) dA  [ + (k/2) ∮ dist(u, curve)² ds ]

(eqs. W_s and regularization_energy_density; the optional penalty pins the boundary onto a
prescribed curve, Sec 7.2). With the tangential gradient on the target, F G⁻¹ Fᵀ = ∇u ∇uᵀ, so
no parametrisation of the target is needed. The director is evaluated at the unknown flat
position u, as the paper requires.

Choices, each measured on this stack (see docs/inverse.md):
- λ = exp(s) with s ∈ DG0: λ stays positive by construction, and Newton converges in a few
  steps where Newton in λ wanders to λ < 0;
- rigid zero modes are removed by fixing the fewest dofs that kill exactly the rigid motions
  that leave both the director and the pin curve invariant (translations for a uniform
  director, rotation about the defect for an axisymmetric one, y-shifts for ψ = b cos(cx));
- the minimisation is the shared minimise layer (Newton with an energy line search, TAO bnls
  as fallback); a state with folded flat triangles, or a flat sheet that wanders where the
  director is undefined, is inadmissible (energy +∞), so the line search backs off.
"""
from __future__ import annotations

import contextlib
import math
import time

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import compat, meshing, metric, targets
from ..directors import Director
from ..io import cell_function
from ..minimise import EnergyProblem, MinimiseOptions, minimise, releasing
from . import conformal
from .common import (
    ConformalStartError,
    InverseInputError,
    InverseOptions,
    InverseResult,
    Pin,
    SolvedCriteria,
    ws_statistics,
)
from .strategy import GAMMA_STEPS, OPPOSITE_STEP, SERIAL_LEVELS_BELOW, SHIFT, InverseStrategy

LAM_BOUND_PENALTY = 1e4  # lam_bounds: stiffness of the exterior penalty of the first stage


def _zero_mode_pins(director: Director, nu: float, pin: Pin | None) -> tuple:
    """Rigid motions of u that leave Π invariant: those of the director (for ν = −1, ā = λ² I
    ignores the director, so all of them), restricted to those that map the pin curve onto
    itself."""
    modes = {"tx", "ty", "rot"} if nu == -1 else set(director.zero_modes)
    if pin is not None:
        modes &= set(getattr(pin.curve, "symmetries", ()))
    return tuple(sorted(modes))



def _check_lam_bounds(bounds):
    """``None`` or (lo, hi), each None (an open side) or a finite number > 0, lo < hi."""
    if bounds is None:
        return None
    if not isinstance(bounds, (tuple, list)) or len(bounds) != 2:
        raise InverseInputError(f"lam_bounds must be (lo, hi), None for an open side; got "
                                f"{bounds!r}")
    out = []
    for name, b in zip(("lower", "upper"), bounds):
        if b is not None:
            if isinstance(b, bool) or not isinstance(b, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(float(b)) or float(b) <= 0:
                raise InverseInputError(f"the {name} λ bound must be a finite number > 0 or "
                                        f"None; got {b!r}")
            b = float(b)
        out.append(b)
    if out[0] is not None and out[1] is not None and not out[0] < out[1]:
        raise InverseInputError(f"lam_bounds need lo < hi; got {tuple(out)}")
    return tuple(out)



class InverseProblem(InverseStrategy):
    """Forms for one target mesh, compiled once; solve repeatedly (warm starts, new Γ, or new
    target positions on the same mesh for a family). How it is solved — multistart, saddle
    checks, mesh sequencing, verdict, families — is :class:`InverseStrategy`'s; this class
    adds the λ unknown, its bounds and the conformal start."""

    def __init__(self, target: targets.Target, director: Director, nu: float, Gamma: float = 0.005,
                 pin: Pin | None = None, quadrature_degree: int = 2,
                 criteria: SolvedCriteria | None = None, lam_rest: float = 1.0,
                 lam_bounds: tuple | None = None):
        nu = metric.check_nu(nu)
        lam_bounds = _check_lam_bounds(lam_bounds)
        Gamma = metric.check_gamma(Gamma)
        lam_rest = float(metric.check_lam(lam_rest, "lam_rest"))
        super().__init__(target, nu, Gamma, pin, quadrature_degree, criteria)
        self.lam_bounds = lam_bounds
        self.director = director
        mesh = self.mesh
        cell = mesh.ufl_cell()
        W = compat.mixed_space(mesh, [compat.element("CG", cell, 1, dim=2),
                                      compat.element("DG", cell, 0)])
        self.W = W
        self.w = dolfinx.fem.Function(W, name="u_s")
        # the λ the tie-breaker pulls towards (1: the paper's W_r). With a spiral defect inside a
        # full disk, W_r centred at 1 selects a minimiser singular at the defect (λ = 1 repels
        # towards the defect, docs/revolution.md); centred at a centre value that attracts
        # (Λ for the paraboloid director) it does not (benchmarks/bench_fulldisk_paraboloid.py)
        self.lam_rest = dolfinx.fem.Constant(mesh, PETSc.ScalarType(lam_rest))
        u, s = ufl.split(self.w)
        lam = ufl.exp(s)
        grad_u = ufl.grad(u)                       # 2x3 tangential gradient on the target
        C = grad_u * grad_u.T                      # = F G⁻¹ Fᵀ
        if director.cell_values is not None:
            self.psi_fn = cell_function(mesh, director.cell_values, "psi")
            psi = self.psi_fn
        else:
            psi = director.psi_ufl(u)
        # W_s and W_r are constant on a cell where ψ is (a cell-wise director, or ν = −1, where
        # ā = λ² I does not see ψ): one quadrature point is then exact
        cellwise = nu == -1 or director.cell_values is not None
        dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 0 if cellwise
                                           else quadrature_degree})
        self.Ws_expr = metric.W_s(C, psi, lam, nu)
        energy = (self.Ws_expr + metric.W_r(lam / self.lam_rest, self.Gamma)) * dx
        self._energy_free, self._s, self.k_bounds = energy, s, None
        if self.lam_bounds is not None:
            # lam_bounds: an exterior penalty k (s − log hi)₊² + k (log lo − s)₊² first (see solve)
            energy = energy + self._bound_penalty(self.lam_bounds, dx)
        pin_energy = None
        if pin is not None:
            self.k_pin, pin_energy = pin.penalty(target.sheet, u)
            energy += pin_energy
        self._pin_energy = pin_energy
        self._problems = {}  # EnergyProblems of Π with other λ bounds (_lam_bounds_as)
        self._dx = dx
        self._all_s = self._cell_s = None  # dofs of s: every local cell, owned cells
        self.conformal = None  # the last conformal flattening (reset_conformal)
        self._twin = None      # the serial twin (_serial_twin): None not built, False impossible
        self._setup_indices()
        self.reset()
        self.bcs = self._rigid_bcs(_zero_mode_pins(director, nu, pin))
        # s = log λ (DG0) enters Π cell by cell: its Hessian block is diagonal and the Newton
        # steps are solved on the positions alone (condensation)
        self.problem = EnergyProblem(energy, self.w, bcs=self.bcs, admissible=self._admissible,
                                     condense=self._all_s)
        self._cell_forms(self.Ws_expr, dx)
        self._one_form = compat.form(dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0)) * dx)

    def _bound_penalty(self, bounds, dx):
        """The exterior penalty of ``bounds`` = (lo, hi) on s = log λ (stage 1 of
        :meth:`_solve_bounded`): k (s − log hi)₊² + k (log lo − s)₊², k = ``LAM_BOUND_PENALTY``."""
        if self.k_bounds is None:
            self.k_bounds = dolfinx.fem.Constant(self.mesh, PETSc.ScalarType(LAM_BOUND_PENALTY))
        lo, hi = bounds
        s, out = self._s, 0
        if hi is not None:
            out += self.k_bounds * ufl.max_value(s - math.log(hi), 0) ** 2 * dx
        if lo is not None:
            out += self.k_bounds * ufl.max_value(math.log(lo) - s, 0) ** 2 * dx
        return out

    @contextlib.contextmanager
    def _lam_bounds_as(self, bounds):
        """Within the block, solve with λ ∈ ``bounds`` (see :func:`solve`) instead of the
        problem's own ``lam_bounds``: Π with the exterior penalty of ``bounds`` (compiled once
        per bounds and kept). ``None`` keeps the problem as it is."""
        bounds = _check_lam_bounds(bounds)
        if bounds is None or bounds == self.lam_bounds:
            yield
            return
        prob = self._problems.get(bounds)
        if prob is None:
            energy = self._energy_free + self._bound_penalty(bounds, self._dx)
            if self._pin_energy is not None:
                energy += self._pin_energy
            prob = self._problems[bounds] = EnergyProblem(energy, self.w, bcs=self.bcs,
                                                          admissible=self._admissible,
                                                          condense=self._all_s)
        saved = self.lam_bounds, self.problem
        self.lam_bounds, self.problem = bounds, prob
        try:
            yield
        finally:
            self.lam_bounds, self.problem = saved

    def _setup_indices(self):
        mesh, W = self.mesh, self.W
        n_own = compat.owned_cells(mesh)
        ux = compat.cell_dofs(W.sub(0).sub(0))
        uy = compat.cell_dofs(W.sub(0).sub(1))
        self._cell_ux, self._cell_uy = ux[:n_own], uy[:n_own]
        self._all_s = compat.cell_dofs(W.sub(1))[:, 0]
        self._cell_s = self._all_s[:n_own]
        self._node_ux = compat.node_dofs(W.sub(0).sub(0))
        self._node_uy = compat.node_dofs(W.sub(0).sub(1))

    def reset(self, flat_xy=None, lam=1.0) -> None:
        """Initial state: u = reference X of the target (or ``flat_xy`` per geometry node, or a
        projection on the best-fit plane for a user mesh), λ = ``lam``."""
        self._set_flat(flat_xy)
        a = self.w.x.array
        lam_arr = metric.check_lam(lam, "initial λ")
        a[compat.cell_dofs(self.W.sub(1))[:, 0]] = np.log(lam_arr)
        self.w.x.scatter_forward()
        self._orient()
        self._refresh_bcs()
        self._fresh = flat_xy is None and np.isscalar(lam) and float(lam) == 1.0
        self._origin = "reference" if self._fresh else "given"

    def _energy_problems(self) -> list:
        return [self.problem, *self._problems.values()]

    def _set_uniform_lam(self, lam0: float) -> None:
        self.w.x.array[self._all_s] = math.log(lam0)

    def _uniform_lam(self) -> float | None:
        lam = np.exp(self.w.x.array[self._cell_s])
        comm = self.mesh.comm
        lo = comm.allreduce(float(lam.min(initial=np.inf)), op=MPI.MIN)
        hi = comm.allreduce(float(lam.max(initial=-np.inf)), op=MPI.MAX)
        return lo if math.isfinite(lo) and hi - lo <= 1e-12 * lo else None

    def _conformal_by_default(self) -> bool:
        return self.nu == -1 and self.pin is None

    def reset_conformal(self, keep_factor: bool = False) -> conformal.ConformalFlattening:
        """Initial state: the least-squares conformal flattening of the target
        (:func:`conformal.flatten`, one sparse solve; the reference flattening fixes its
        similarity and orientation), λ per cell from areas, λ = (A_target/A_flat)^(1/(1−ν)),
        and the sheet scaled uniformly to minimise ∫ W_r (:func:`conformal.scale_for_tie_breaker`).
        For ν = −1 (ā = λ² I) W_s vanishes on every conformal flattening, a family (free
        boundary) from which W_r selects; Newton changes only that selection and the
        discretisation's distortion. For other ν a start like any other. Returns the
        flattening (its E_C, held nodes, time).

        The flattening is solved in this problem's own (u, s) unknown with its condensed LDLᵀ
        solver (:class:`conformal.ConformalHost`): E_C's condensed matrix has the sparsity of
        Π's, so one symbolic analysis serves it and every Newton step after. ``keep_factor``:
        keep that solver for the solve that follows (:meth:`solve` does); else it is freed."""
        if not self.nu < 1:
            raise ConformalStartError(f"a conformal start needs ν < 1 (λ from areas, "
                                      f"λ^(1−ν)); got {self.nu}")
        self.reset()
        xy0 = self.node_positions()
        host = conformal.ConformalHost(self.w, self._node_ux, self._node_uy, self.problem)
        try:
            cf = conformal.flatten(self.mesh, xy0, self._orientation, host=host)
            lam = conformal.area_lambda(self.mesh, cf.xy, self.nu)
        except conformal.ConformalInputError as e:
            self.reset()
            raise ConformalStartError(str(e)) from e
        finally:
            if not keep_factor:
                self.problem.release()
        c = conformal.scale_for_tie_breaker(self.mesh, lam, self.nu, float(self.lam_rest.value))
        self.reset(flat_xy=c * cf.xy, lam=lam * c ** (-2.0 / (1.0 - self.nu)))
        self._origin = "conformal"
        self.conformal = cf
        return cf

    def _admissible(self, w):
        P = self._flat_triangles()
        folded = self._folded(P)
        if folded is not None:
            return folded
        if self.director.cell_values is None:
            c = P.mean(axis=1)
            n_out = self.mesh.comm.allreduce(
                int(np.sum(self.director.undefined(c[:, 0], c[:, 1]))))
            if n_out:
                return (f"the flat sheet reaches where director '{self.director.name}' is "
                        f"undefined ({self.director.domain}) in {n_out} cells")
        return None

    def set_lam_rest(self, lam_rest: float) -> None:
        """The λ the tie-breaker W_r pulls towards (see ``__init__``)."""
        self.lam_rest.value = float(metric.check_lam(lam_rest, "lam_rest"))

    def area_matched_lambda(self) -> float:
        """The uniform λ whose programmed area matches the target's on the current flat state:
        √det ā = λ^(1−ν) (eq. nematic metric), so λ = (A_target / A_flat)^(1/(1−ν))."""
        comm = self.mesh.comm
        A_t = comm.allreduce(dolfinx.fem.assemble_scalar(self._one_form), op=MPI.SUM)
        A_f = comm.allreduce(float(np.abs(self._signed_areas(self._flat_triangles())).sum()))
        return float((A_t / A_f) ** (1.0 / (1.0 - self.nu)))

    def cell_values(self):
        """(λ per owned cell, cell-average W_s per owned cell)."""
        return np.exp(self.w.x.array[self._cell_s]), self._ws_cells()

    def ws_one_point(self) -> np.ndarray:
        """W_s per owned cell by the paper's one-point rule: ψ at the cell's flat centroid
        (``ws_cells`` integrates ψ(u) at the quadrature points). On P1 u, ∇u and so
        C = ∇u ∇uᵀ = Du G⁻¹ Duᵀ are constant per cell (Du = [u₁−u₀, u₂−u₀],
        G = EᵀE with E the target edges), so only ψ differs between the two rules."""
        n = compat.owned_cells(self.mesh)
        P = self._flat_triangles()[:n]                       # (n, 3, 2) flat vertices
        C = self._cell_C(P)
        lam = np.exp(self.w.x.array[self._cell_s])
        if self.director.cell_values is not None:
            return metric.W_s(C, np.asarray(self.director.cell_values, float)[:n], lam,
                              self.nu)
        c = P.mean(axis=1)
        out = np.full(n, np.nan)   # NaN where the centroid lies outside the director's domain
        ok = ~self.director.undefined(c[:, 0], c[:, 1])
        out[ok] = metric.W_s(C[ok], self.director.psi(c[ok]), lam[ok], self.nu)
        return out

    def result(self, converged, reason, iterations, energy) -> InverseResult:
        lam, ws = self.cell_values()
        P = self._flat_triangles()
        stats = ws_statistics(ws, lam, self.mesh.comm)
        ws1 = self.ws_one_point()
        one = ws_statistics(ws1, lam, self.mesh.comm)
        stats["one_point"] = {k: one[k] for k in ("frac_ws_lt_1e-2", "frac_ws_lt_1e-3",
                                                  "ws_max", "ws_percentiles")}
        stats["pin_distance_max"] = self.pin_distance()
        return InverseResult(converged, reason, iterations, energy, 0.0, lam, ws,
                             P.mean(axis=1), self.node_positions(), stats, {},
                             ws_cells_1pt=ws1)

    def _starts(self, starts) -> list:
        """The extra starts of a multistart, as (name, λ₀ or None, shift (2,) or None, Γ
        schedule): every start begins at the given flat state, λ₀ uniform (None: the given
        λ), u shifted rigidly, and is minimised at each Γ of the schedule, the last being
        the problem's Γ."""
        if starts in (1, None, False):
            return []
        if starts == "auto" and self._origin == "conformal" and self._conformal_by_default():
            # ā = λ² I: the conformal flattening starts in the minimiser's basin, every other
            # start measured reaches the same minimum (docs/inverse.md, "Conformal start")
            return []
        G = float(self.Gamma.value)
        if starts != "auto":
            return [(f"λ₀={float(v):.4g}", float(v), None, ()) for v in starts]
        lam_a = self.area_matched_lambda()
        out = [(f"λ₀={lam_a:.4g} (area-matched)", lam_a, None, ())]
        if abs(lam_a - 1) > 1e-3:
            lam_o = 1 + math.copysign(OPPOSITE_STEP, 1 - lam_a)
            out.append((f"λ₀={lam_o:g}", lam_o, None, ()))
        if G > 0:
            out.append(("Γ-continuation", None, None, tuple(f * G for f in GAMMA_STEPS)))
        modes = set(_zero_mode_pins(self.director, self.nu, self.pin))
        if not {"tx", "ty"} & modes and self.pin is None:
            d = SHIFT * self._flat_size()
            shifts = [(d, 0.0)] if "rot" in modes else [(d, 0.0), (0.0, d)]
            out += [(f"shift ({sx:.3g}, {sy:.3g})", lam_a, np.array([sx, sy]), ())
                    for sx, sy in shifts]
        return out

    def _choose_start(self, start: str) -> str:
        """Apply ``start`` (see :meth:`solve`); returns a note for the reason ("" if none). In
        ``"auto"`` a conformal flattening that cannot be used (e.g. it folds) falls back to the
        reference start, and the note says why; ``"conformal"`` raises instead."""
        if start == "conformal":
            self.reset_conformal(keep_factor=True)
        elif start == "auto" and self._origin == "reference" and self._conformal_by_default():
            try:
                self.reset_conformal(keep_factor=True)
            except conformal.ConformalInputError as e:
                self.reset()
                return f" (conformal start not used: {e}; reference start)"
        return ""

    def solve(self, options: InverseOptions | MinimiseOptions | None = None,
              **keywords) -> InverseResult:
        """Minimise Π and judge the minimum (:meth:`judge`). ``options``: an
        :class:`InverseOptions` (or a :class:`MinimiseOptions` for the minimiser alone);
        ``keywords``: its fields or the minimiser's, changed (an unknown name is refused,
        named):

        ``start``: the state Newton starts from. ``"auto"`` (default): the current state,
        except that the reference start of an unpinned ν = −1 problem (ā = λ² I) is replaced by
        the conformal flattening (:meth:`InverseProblem.reset_conformal`, one sparse solve; W_s
        vanishes on every conformal flattening and W_r selects among them), solved on this mesh
        from that start alone;
        ``"conformal"``: that start for any ν < 1 (then the multistart below from it);
        ``"reference"``: the current state (the reference flattening after :meth:`reset`).

        ``starts``: the multistart (:meth:`_solve_here`).

        ``coarse``: mesh sequencing. ``"auto"`` (default): an analytic target (one with a
        reference domain and map, :func:`targets.at_resolution`) of more than
        ``SEQUENCE_ABOVE`` cells, solved from the default start (:meth:`reset` without
        arguments), is first solved on coarser meshes of the same target
        (:func:`sequence_levels`: ``COARSE_CELLS``, then ×``LEVEL_FACTOR``), each level started
        from the previous one's u and λ, the finest from the last coarse level; the
        multistart (``starts``) runs on the coarsest level only. A list of cell counts gives
        the levels; ``None`` solves on this mesh only. If the fine Newton does not converge
        from the transferred start, the direct solve is run and the reason says so.
        ``stats["levels"]`` records every level (cells, iterations, energy, time).

        On more than one rank, a problem of fewer than ``SERIAL_LEVELS_BELOW`` cells solved
        from the default start without ``lam_bounds`` is solved by every rank alone on the same
        mesh and its minimum copied onto the partition (:meth:`_solve_on_twin`): every
        decision on the way is the serial run's, and the answer its minimum, polished and
        judged on the partition.

        With ``lam_bounds`` (see :func:`solve`): :meth:`_solve_bounded`. The direct solvers
        are freed at the end (:func:`minimise.releasing`); the problem keeps its state, a warm
        start for the next solve."""
        opt = InverseOptions.of(options, **keywords)
        with releasing(*self._energy_problems()):
            note = self._choose_start(opt.start)
            begun = self._origin
            try:
                if self.lam_bounds is not None:
                    out = self._solve_bounded(opt)
                else:
                    levels = self._levels(opt.coarse)
                    if levels and begun == "conformal":
                        raise InverseInputError(
                            "mesh sequencing starts each level from the coarser one, the "
                            "coarsest from the reference flattening: a conformal start solves "
                            "on this mesh (coarse=None)")
                    twin = self._serial_twin() if begun == "reference" and self._fresh else None
                    out = self._solve_on_twin(twin, opt) if twin is not None else None
                    if out is None:
                        out = (self._solve_sequenced(levels, opt) if levels
                               else self._solve_here(opt))
            finally:
                self._origin = "solved"  # the state is the solve's (a warm start for the next)
        out.stats["start"] = begun
        out.reason += note
        return out

    def _solve_bounded(self, opt: InverseOptions) -> InverseResult:
        """Minimise Π on lo ≤ λ ≤ hi (``lam_bounds``) in two stages. (1) The solve of
        :meth:`solve` (multistart; mesh sequencing, whose coarse levels are unbounded) on Π plus
        the exterior penalty k (s − log hi)₊² + k (log lo − s)₊² (k = ``LAM_BOUND_PENALTY``;
        s = log λ): the robust unconstrained Newton with its saddle check, λ within about
        (force on s)/2k of the bounds. (2) From that state with s
        projected onto [log lo, log hi], TAO's bound-constrained Newton (bnls) on the exact
        bounds (the penalty vanishes inside them). TAO alone from the flat start fails on the
        twister (its first line search meets folded triangles). A stage that does not converge,
        or a final λ outside the bounds beyond round-off, is reported not converged."""
        t0 = time.perf_counter()
        levels = self._levels(opt.coarse)
        first = self._solve_sequenced(levels, opt) if levels else self._solve_here(opt)
        stage1 = first.reason.split("; not solved:")[0]  # the verdict is made again below
        out = self._on_bounds(first.converged, stage1, first.iterations, opt)
        out.minimiser = {"penalised": first.minimiser, **out.minimiser}
        out.stats["starts"] = first.stats.get("starts")
        if "levels" in first.stats:
            out.stats["levels"] = first.stats["levels"]
        out.time = time.perf_counter() - t0
        return self.judge(out)

    def _path_result(self, ok: bool, reason: str, iterations: int,
                     opt: InverseOptions) -> InverseResult:
        """The end of a family path: on the exact bounds (:meth:`_on_bounds`) when λ is
        bounded."""
        if self.lam_bounds is None:
            return super()._path_result(ok, reason, iterations, opt)
        return self._on_bounds(ok, reason, iterations, opt)

    def _on_bounds(self, ok: bool, reason: str, iterations: int,
                   opt: InverseOptions) -> InverseResult:
        """Stage (2) of :meth:`_solve_bounded` from the current state (the minimum of the
        penalised Π; ``ok``: whether it was reached): s projected onto [log lo, log hi], then
        TAO bnls on the exact bounds. The result (not yet judged) records
        ``stats["lam_bounds"]``, ``stats["frac_at_bounds"]`` (cells within 1e-9, relative, of a
        bound) and ``minimiser["bounded"]``; a λ outside the bounds beyond round-off makes it
        not converged."""
        lo, hi = self.lam_bounds
        lo_hi = []
        for k, b in enumerate(self.lam_bounds):
            f = dolfinx.fem.Function(self.W)
            f.x.array[:] = PETSc.NINFINITY if k == 0 else PETSc.INFINITY
            if b is not None:
                f.x.array[self._all_s] = math.log(b)
            lo_hi.append(f)
        a = self.w.x.array
        a[self._all_s] = np.clip(a[self._all_s], lo_hi[0].x.array[self._all_s],
                                 lo_hi[1].x.array[self._all_s])
        self.w.x.scatter_forward()
        self._refresh_bcs()
        polish = minimise(self.problem, opt.minimise.but(method="tao", lower=lo_hi[0],
                                                         upper=lo_hi[1]))
        out = self.result(ok and polish.converged,
                          f"{reason}; on the exact bounds (TAO bnls): {polish.reason}",
                          iterations + polish.iterations, polish.energy)
        out.minimiser = {"bounded": polish.summary()}
        out.stats["lam_bounds"] = self.lam_bounds
        at = np.zeros(len(out.lam_cells), bool)
        if lo is not None:
            at |= out.lam_cells <= lo * (1 + 1e-9)
        if hi is not None:
            at |= out.lam_cells >= hi * (1 - 1e-9)
        out.stats["frac_at_bounds"] = self.mesh.comm.allreduce(int(at.sum())) / max(
            out.stats["n_cells"], 1)
        if ((lo is not None and out.stats["lam_min"] < lo * (1 - 1e-9))
                or (hi is not None and out.stats["lam_max"] > hi * (1 + 1e-9))):
            out.converged = False
            out.reason += (f"; λ outside the bounds: [{out.stats['lam_min']:.6g}, "
                           f"{out.stats['lam_max']:.6g}] ⊄ {self.lam_bounds}")
        return out

    def _not_sequenceable(self) -> str:
        """"" when the problem can be meshed again at other resolutions, else what it lacks."""
        t = self.target
        if t.R is None or t.reference is None or self.director.cell_values is not None:
            return "an analytic target (a reference domain and map) and an analytic director"
        return ""

    def _level(self, n: int) -> InverseProblem:
        """The problem on the ``n``-cell mesh of this target, built (meshed, forms compiled)
        once and kept; later calls move it to the target's current map and parameters. A
        level of fewer than ``SERIAL_LEVELS_BELOW`` cells is meshed and solved by every rank
        alone (``MPI.COMM_SELF``): its Newton paths, the multistart's comparisons on it and the
        state it hands on are the serial run's on any rank count, where a partitioned coarse
        level turned round-off into different minima (the twister τ = 1 at 4.5k, 0.2 % apart
        on 1 and 2 ranks). Only the finer levels are partitioned."""
        prob = self._levels_cache.get(n)
        if prob is None:
            comm = MPI.COMM_SELF if n < SERIAL_LEVELS_BELOW else self.mesh.comm
            prob = self._levels_cache[n] = self._sibling(
                targets.at_resolution(self.target, n, comm=comm))
        return self._follow(prob)

    def _sibling(self, target) -> InverseProblem:
        """This problem (director, ν, Γ, pin, quadrature, criteria, λ_rest) on another mesh of
        its target."""
        return InverseProblem(target, self.director, self.nu, float(self.Gamma.value),
                              self.pin, self.quadrature_degree, self.criteria,
                              float(self.lam_rest.value))

    def _follow(self, prob: InverseProblem) -> InverseProblem:
        """``prob`` (a :meth:`_sibling`) moved to this problem's current target map, Γ and
        λ_rest, and reset to its start."""
        if prob.target.R is not self.target.R:
            targets.remap(prob.target, self.target.R)
        prob.Gamma.value = self.Gamma.value
        prob.lam_rest.value = self.lam_rest.value
        prob.reset()
        return prob

    def _serial_twin(self):
        """This problem on the same mesh held whole by every rank (``MPI.COMM_SELF``), with the
        maps of this rank's geometry nodes and cells to the twin's: (twin, node map, cell map);
        None when it does not apply. It applies to a partitioned problem of fewer than
        ``SERIAL_LEVELS_BELOW`` cells of an analytic target and director
        (:meth:`_not_sequenceable`) without ``lam_bounds``: the mesh rank 0 distributed, its
        nodes and cells gathered from the partition in their input order and mapped by the
        target's R (:func:`targets.serial_copy`), is the mesh a serial run meshes, node for
        node (checked, :meth:`_twin_matches`; else None). Built once and kept, moved to the
        target's current map and parameters on every call. Collective."""
        comm = self.mesh.comm
        n = comm.allreduce(compat.owned_cells(self.mesh))
        if (comm.size == 1 or n >= SERIAL_LEVELS_BELOW or self._not_sequenceable()
                or self.lam_bounds is not None):
            return None
        twin = self._twin
        if twin is None:
            try:
                target, nodes, cells = targets.serial_copy(self.target)
                prob = self._sibling(target)
                prob._verdict = False
            except Exception:  # noqa: BLE001 - the copy failed on this rank: no twin
                prob = None
            if not comm.allreduce(prob is not None, op=MPI.LAND):
                self._twin = False
                return None
            ok = self._twin_matches(prob, nodes, cells)
            twin = self._twin = (prob, nodes, cells) if ok else False
        if twin is False:
            return None
        self._follow(twin[0])
        return twin

    def _twin_matches(self, twin, nodes, cells) -> bool:
        """Whether ``nodes`` and ``cells`` (the index in ``twin`` of each local geometry node
        and local cell) carry this mesh onto the twin's exactly: every node at the same
        reference position X, bit for bit, and every cell with the same nodes in the same
        order, on every rank; the twin has no other cells. Collective."""
        ok = (self.mesh.comm.allreduce(compat.owned_cells(self.mesh))
              == compat.owned_cells(twin.mesh)
              and np.array_equal(twin.target.X[nodes], self.target.X)
              and np.array_equal(compat.cell_geometry_nodes(twin.mesh)[cells],
                                 nodes[compat.cell_geometry_nodes(self.mesh)]))
        return self.mesh.comm.allreduce(bool(ok), op=MPI.LAND)

    def _solve_on_twin(self, twin, opt: InverseOptions) -> InverseResult | None:
        """The solve of :meth:`solve` made by every rank alone on the serial twin
        (:meth:`_serial_twin`) — the multistart, mesh sequencing, saddle checks: every decision
        and Newton path the serial run's — then its state copied node by node and cell by cell
        onto this partitioned mesh, minimised there (:meth:`_minimise`: from a converged state,
        so Newton stops at once or after a step of round-off) and judged there. The ranks'
        solves must agree exactly (energy and Newton steps, compared by allgather): if they do
        not, or one failed, None, and the caller solves on the partition. Collective."""
        t0 = time.perf_counter()
        prob, nodes, cells = twin
        comm = self.mesh.comm
        with releasing(*prob._energy_problems()):
            levels = prob._levels(opt.coarse)
            try:
                tout = prob._solve_sequenced(levels, opt) if levels else prob._solve_here(opt)
                mine = (float(tout.energy), int(tout.iterations))
            except Exception:  # noqa: BLE001 - judged with the other ranks below
                tout, mine = None, None
            # every rank solved the same problem alone: they must agree to the bit, else the
            # partition would receive a patchwork of their states (None: solve partitioned)
            if len(set(map(repr, comm.allgather(mine)))) != 1 or mine is None:
                return None
            b = prob.w.x.array
            a = self.w.x.array
            a[self._node_ux] = b[prob._node_ux][nodes]
            a[self._node_uy] = b[prob._node_uy][nodes]
            a[self._all_s] = b[prob._all_s][cells]
        self.w.x.scatter_forward()
        self._refresh_bcs()
        polish = self._minimise(opt)
        n = self.mesh.comm.allreduce(compat.owned_cells(self.mesh))
        out = self.result(bool(tout.converged and polish.converged),
                          f"{tout.reason}; solved by every rank alone on the same {n}-cell "
                          f"mesh, then {polish.iterations} Newton step(s) on the partitioned "
                          f"mesh: {polish.reason}", tout.iterations + polish.iterations,
                          polish.energy)
        out.minimiser = {**tout.minimiser, "partitioned": polish.summary()}
        for key in ("levels", "starts", "start_spread"):
            if key in tout.stats:
                out.stats[key] = tout.stats[key]
        out.stats["serial_twin"] = {"energy": tout.energy, "iterations": polish.iterations}
        out.time = time.perf_counter() - t0
        self._fresh = False
        return self.judge(out)

    def _cell_state(self) -> np.ndarray:
        """log λ per owned cell, (n, 1)."""
        return self.w.x.array[self._cell_s][:, None]

    def start_from(self, state) -> None:
        """Start from another mesh's state (:meth:`transfer_state`): u linear on its cells at
        this mesh's reference nodes, λ of the cell holding each centroid."""
        TX, TU, S = state
        X = self.target.X
        u = meshing.linear_on_cells(TX, TU, X)
        C = X[compat.cell_geometry_nodes(self.mesh)].mean(axis=1)
        s = meshing.linear_on_cells(TX, S, C)[:, 0]
        self.reset(flat_xy=u, lam=np.exp(s))


def solve(target: targets.Target, director: Director, nu: float, Gamma: float = 0.005,
          pin: Pin | meshing.Domain | None = None,
          options: InverseOptions | MinimiseOptions | None = None,
          quadrature_degree: int = 2, criteria: SolvedCriteria | None = None,
          lam_rest: float = 1.0, lam_bounds: tuple | None = None,
          **keywords) -> InverseResult:
    """Solve Problem III for one target (see module docstring). ``pin``: a meshing.Domain (pin
    the outer boundary onto its curve) or a :class:`Pin`; ``criteria``: when the minimum counts
    as solved (:class:`SolvedCriteria`); ``lam_rest``: the λ the tie-breaker W_r pulls towards
    (default 1, the paper's); ``lam_bounds``: (lo, hi), the range of λ the material reaches
    (None for an open side; :meth:`InverseProblem.solve`). How it is solved: ``options`` (an
    :class:`InverseOptions`, or a :class:`MinimiseOptions` for the minimiser alone) and
    ``keywords``, fields of either that change it — e.g. ``start``: "reference" (u = the
    target's reference flattening, λ = 1), "conformal" (:meth:`InverseProblem.reset_conformal`)
    or "auto" (conformal for ν = −1 without a pin, reference otherwise); ``starts``;
    ``coarse``; ``method="tao"``. An unknown keyword raises :class:`InverseInputError` naming
    it, before anything is built."""
    opt = InverseOptions.of(options, **keywords)
    if isinstance(pin, meshing.Domain):
        pin = Pin(pin)
    prob = InverseProblem(target, director, nu, Gamma, pin, quadrature_degree, criteria,
                          lam_rest, lam_bounds)
    return prob.solve(opt)
