"""How the λ-inverse problem is solved: the starts of a multistart and the lowest minimum kept,
the saddle check after every minimisation, mesh sequencing (coarse levels built once and
followed to the fine mesh), the bounded solve of ``lam_bounds``, the verdict, and family
members by continuation. :class:`SolveStrategy` is the part of :class:`inverse.InverseProblem`
that does it; the energy, its fields and its constraints are :mod:`inverse`'s (docs/inverse.md).
"""
from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import dolfinx
import numpy as np
from petsc4py import PETSc

from . import compat, meshing, targets
from .minimise import MinimiseOptions, escape_saddle, follow_path, minimise, negative_curvature

if TYPE_CHECKING:
    from .inverse import InverseProblem, InverseResult

OPPOSITE_STEP = 0.05     # solve(starts="auto"): also λ₀ = 1 ± this, on the other side of 1
GAMMA_STEPS = (100.0, 10.0)  # ... a start through Γ-continuation 100Γ → 10Γ → Γ
SHIFT = 0.2              # ... and starts with the sheet shifted by SHIFT × its size
SADDLE_TRIES = 2         # perturbed restarts when a minimisation ends at a saddle
AGREE = 1e-6             # the multistart stops after two starts whose energies agree to this
START_KINDS = ("auto", "reference", "conformal")  # solve(start=...)
SPREAD_WARN = AGREE      # the reason warns when the starts' minima differ by more than this:
                         # when they are not one minimum (AGREE), however close in energy


def _spread(energies) -> float:
    """Relative gap between the highest and the lowest of the finite ``energies``."""
    e = [v for v in energies if math.isfinite(v)]
    return (max(e) - min(e)) / abs(min(e)) if len(e) > 1 and min(e) != 0 else 0.0


def _spread_warning(spread: float) -> str:
    """The reason's warning when a multistart's minima differ by more than SPREAD_WARN."""
    if spread <= SPREAD_WARN:
        return ""
    return (f"; the starts reached different minima, up to {100 * spread:.2g} % apart in "
            "energy: the lowest is kept, a lower one may exist")


def _same_minimum(a, b) -> bool:
    """Two converged minimisations that ended at the same energy (to ``AGREE``, relative);
    False when either start did not reach the fine mesh (None)."""
    return (a is not None and b is not None and a.converged and b.converged
            and math.isfinite(a.energy)
            and abs(a.energy - b.energy) <= AGREE * max(abs(a.energy), abs(b.energy)))
SEQUENCE_ABOVE = 4000    # solve(coarse="auto") sequences targets with more cells than this
COARSE_CELLS = 600       # cells of the coarsest level
LEVEL_FACTOR = 6         # cell-count ratio between levels


def sequence_levels(n_cells: int, coarse: int = COARSE_CELLS,
                    factor: int = LEVEL_FACTOR) -> list:
    """Cell counts of the coarse levels below a mesh of ``n_cells``: ``coarse``, ×``factor``,
    … while a further level would leave less than 1.5× to the fine mesh."""
    levels = [coarse]
    while levels[-1] * factor * 1.5 < n_cells:
        levels.append(levels[-1] * factor)
    return levels


def _better(a, b) -> bool:
    """Is minimisation result ``a`` a better minimum than ``b`` (converged first, then lower)?"""
    if a.converged != b.converged:
        return a.converged
    return math.isfinite(a.energy) and (not math.isfinite(b.energy) or a.energy < b.energy)


def _inverse():
    """The :mod:`inverse` module (which builds on this one): its result and error classes."""
    from . import inverse

    return inverse


class SolveStrategy:
    """The solve of an :class:`inverse.InverseProblem` (see the module docstring)."""

    _start = "reference"  # how the state was made: reference, given, conformal or solved

    def _starts(self, starts) -> list:
        """The extra starts of a multistart, as (name, λ₀ or None, shift (2,) or None, Γ
        schedule): every start begins at the given flat state, λ₀ uniform (None: the given
        λ), u shifted rigidly, and is minimised at each Γ of the schedule, the last being
        the problem's Γ."""
        if starts in (1, None, False):
            return []
        if starts == "auto" and self._start == "conformal" and self._conformal_by_default():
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
        from .inverse import _zero_mode_pins

        modes = set(_zero_mode_pins(self.director, self.nu, self.pin))
        if not {"tx", "ty"} & modes and self.pin is None:
            d = SHIFT * self._flat_size()
            shifts = [(d, 0.0)] if "rot" in modes else [(d, 0.0), (0.0, d)]
            out += [(f"shift ({sx:.3g}, {sy:.3g})", lam_a, np.array([sx, sy]), ())
                    for sx, sy in shifts]
        return out

    def _minimise(self, options, **kw):
        """One minimisation from the current state that ends at a minimum, not a saddle.

        Newton stops on a small gradient, so it can stop at a saddle — measured on the
        800-cell cone Λ = 0.85, ν = −½, Γ = 5e-3 from λ = 1: "converged" with one Hessian
        eigenvalue −4.9e-4. A converged state is therefore checked for negative curvature
        (:func:`minimise.negative_curvature`, one LDLᵀ factorisation); a saddle is left along
        its direction of negative curvature (:func:`minimise.escape_saddle`) and minimised
        again, up to ``SADDLE_TRIES`` times; a state still at a saddle is reported not
        converged."""
        r = minimise(self.problem, options, **kw)
        if not r.converged:
            return r
        n_neg = negative_curvature(self.problem)
        tries = 0
        while n_neg > 0 and tries < SADDLE_TRIES:
            tries += 1
            if not escape_saddle(self.problem):
                break
            self._refresh_bcs()
            r2 = minimise(self.problem, options, **kw)
            r2.iterations += r.iterations
            r = r2
            if not r.converged:
                break
            n_neg = negative_curvature(self.problem)
        if r.converged and n_neg > 0:
            r.converged = False
            r.reason = (f"{r.reason}, but at a saddle ({n_neg} negative Hessian directions) "
                        f"after {tries} attempt(s) to leave it")
        elif tries:
            r.reason = f"{r.reason} (left {tries} saddle(s) along negative curvature)"
        return r

    def _flat_size(self) -> float:
        """√(area / π) of the current flat state: the radius of a disk of its area."""
        A = self.mesh.comm.allreduce(
            float(np.abs(self._signed_areas(self._flat_triangles()[: compat.owned_cells(
                self.mesh)])).sum()))
        return math.sqrt(A / math.pi)

    def _begin(self, x0, lam0, shift, gammas, options, **kw):
        """Put the problem at a start of :meth:`_starts` from state ``x0`` and run its Γ
        schedule (the problem's Γ restored after). Returns the iterations spent, or None if
        the start is not admissible."""
        self._apply_start(x0, lam0, shift)
        if not math.isfinite(self.problem.energy()):
            return None
        its, G = 0, float(self.Gamma.value)
        for g in gammas:
            self.Gamma.value = g
            its += minimise(self.problem, options, **kw).iterations
        self.Gamma.value = G
        return its

    def _apply_start(self, x0, lam0, shift) -> None:
        self.problem.set_state(x0)
        a = self.w.x.array
        if lam0 is not None:
            a[self._all_s] = math.log(lam0)
        if shift is not None:
            a[self._node_ux] += shift[0]
            a[self._node_uy] += shift[1]
        self.w.x.scatter_forward()
        self._refresh_bcs()

    def _refresh_bcs(self) -> None:
        """The rigid-mode pins hold the current state's values (a new start, a shift)."""
        for g, dofs in self._bc_values:
            g.x.array[dofs[1]] = self.w.x.array[dofs[0]]

    def _conformal_by_default(self) -> bool:
        """Whether ``start="auto"`` replaces the reference start by the conformal one."""
        return False

    def reset_conformal(self):
        raise _inverse().InverseInputError("a conformal start needs the λ-inverse problem")

    def _choose_start(self, start: str) -> str:
        """Apply ``start`` (see :meth:`solve`); returns a note for the reason ("" if none). In
        ``"auto"`` a conformal flattening that cannot be used (e.g. it folds) falls back to the
        reference start, and the note says why; ``"conformal"`` raises instead."""
        if start not in START_KINDS:
            raise _inverse().InverseInputError(f"unknown start '{start}'; choose from "
                                               f"{', '.join(START_KINDS)}")
        if start == "conformal":
            self.reset_conformal()
        elif start == "auto" and self._start == "reference" and self._conformal_by_default():
            from .conformal import ConformalInputError

            try:
                self.reset_conformal()
            except ConformalInputError as e:
                self.reset()
                return f" (conformal start not used: {e}; reference start)"
        return ""

    def solve(self, options: MinimiseOptions | None = None, starts="auto", coarse="auto",
              start: str = "auto", **kw) -> InverseResult:
        """Minimise Π and judge the minimum (:meth:`judge`).

        ``start``: the state Newton starts from. ``"auto"`` (default): the current state,
        except that the reference start of an unpinned ν = −1 problem (ā = λ² I) is replaced by
        the conformal flattening (:meth:`InverseProblem.reset_conformal`, one sparse solve; W_s
        vanishes on every conformal flattening and W_r selects among them), solved on this mesh
        from that start alone;
        ``"conformal"``: that start for any ν < 1 (then the multistart below from it);
        ``"reference"``: the current state (the reference flattening after :meth:`reset`).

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

        With ``lam_bounds`` (see :func:`solve`): :meth:`_solve_bounded`."""
        note = self._choose_start(start)
        begun = self._start
        try:
            if self.lam_bounds is not None:
                out = self._solve_bounded(options, starts, coarse, **kw)
            else:
                levels = self._levels(coarse)
                if levels and begun == "conformal":
                    raise _inverse().InverseInputError(
                        "mesh sequencing starts each level from the coarser one, the coarsest "
                        "from the reference flattening: a conformal start solves on this mesh "
                        "(coarse=None)")
                out = (self._solve_sequenced(levels, options, starts, **kw) if levels
                       else self._solve_here(options, starts, **kw))
        finally:
            self._release_factors()
            self._start = "solved"  # the state is the solve's (a warm start for the next)
        out.stats["start"] = begun
        out.reason += note
        return out

    def _energy_problems(self) -> list:
        return [self.problem]

    def _release_factors(self) -> None:
        """Free the direct solvers' factors (:meth:`EnergyProblem.release_direct`) at the end
        of a solve: they are reused within one, and would otherwise stay allocated with the
        problem while the caller goes on (e.g. to activate the pattern)."""
        for p in self._energy_problems():
            p.release()

    def _solve_bounded(self, options, starts, coarse, **kw) -> InverseResult:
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
        levels = self._levels(coarse)
        first = (self._solve_sequenced(levels, options, starts, **kw) if levels
                 else self._solve_here(options, starts, **kw))
        stage1 = first.reason.split("; not solved:")[0]  # the verdict is made again below
        out = self._on_bounds(first.converged, stage1, first.iterations, options, **kw)
        out.minimiser = {"penalised": first.minimiser, **out.minimiser}
        out.stats["starts"] = first.stats.get("starts")
        if "levels" in first.stats:
            out.stats["levels"] = first.stats["levels"]
        out.time = time.perf_counter() - t0
        return self.judge(out)

    def _on_bounds(self, ok: bool, reason: str, iterations: int, options, **kw) -> InverseResult:
        """Stage (2) of :meth:`_solve_bounded` from the current state (the minimum of the
        penalised Π; ``ok``: whether it was reached): s projected onto [log lo, log hi], then
        TAO bnls on the exact bounds. The result (not yet judged) records
        ``stats["lam_bounds"]``, ``stats["frac_at_bounds"]`` (cells within 1e-9, relative, of a
        bound) and ``minimiser["bounded"]``; a λ outside the bounds beyond round-off makes it
        not converged."""
        lo, hi = self.lam_bounds
        opt = options or MinimiseOptions()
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
        polish = minimise(self.problem, MinimiseOptions(**{
            **opt.__dict__, **kw, "method": "tao", "lower": lo_hi[0], "upper": lo_hi[1]}))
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

    def _levels(self, coarse) -> list:
        if coarse is None or coarse is False:
            return []
        why = self._not_sequenceable()
        if why:
            if coarse == "auto":
                return []
            raise _inverse().InverseInputError(f"mesh sequencing needs {why}")
        n = self.mesh.comm.allreduce(compat.owned_cells(self.mesh))
        if coarse == "auto":
            return sequence_levels(n) if (self._fresh and n > SEQUENCE_ABOVE) else []
        levels = [int(c) for c in coarse]
        if any(c < 10 or c >= n for c in levels) or levels != sorted(levels):
            raise _inverse().InverseInputError(f"coarse levels must increase and lie in "
                                               f"[10, {n}) cells; got {levels}")
        return levels

    def _not_sequenceable(self) -> str:
        """"" when the problem can be meshed again at other resolutions, else what it lacks."""
        t = self.target
        if t.R is None or t.reference is None or self.director.cell_values is not None:
            return "an analytic target (a reference domain and map) and an analytic director"
        return ""

    def _solve_sequenced(self, levels, options, starts, **kw) -> InverseResult:
        """Each start of the multistart followed through every level to this mesh, the
        lowest fine minimum kept: the coarse energies do not rank the fine minima (measured on
        the 18k cone Λ = 0.85, ν = −½, Γ = 1e-4: the coarse minimum lowest by 16 % refines to
        the fine minimum highest by 19 %). The starts after the area-matched one run only when
        the first two disagree on this mesh (``AGREE``)."""
        t0 = time.perf_counter()
        probs = [self._level(n) for n in levels]
        first = probs[0]
        specs = [("given", None, None, ())] + first._starts(starts)
        x0 = first.problem.state_vector()
        runs, best, best_x = [], None, None
        for k, (name, lam0, shift, gammas) in enumerate(specs):
            if (k == 2 and starts == "auto" and len(runs) == 2
                    and _same_minimum(runs[0]["fine"], runs[1]["fine"])):
                break  # the given and the area-matched start agree on the fine mesh
            its = first._begin(x0, lam0, shift, gammas, options, **kw)
            if its is None:
                continue
            info, note = self._follow_levels(probs, options, its, **kw)
            if note:
                runs.append({"start": name, "levels": info, "fine": None, "note": note})
                continue
            self.start_from(probs[-1].transfer_state())
            fine = self._minimise(options, **kw)
            self.problem.release()  # not alive beside the next start's coarse levels
            runs.append({"start": name, "levels": info, "fine": fine})
            if best is None or _better(fine, best["fine"]):
                best = runs[-1]
                if best_x is not None:
                    best_x.destroy()
                best_x = self.problem.state_vector()
        x0.destroy()
        done = [r for r in runs if r["fine"] is not None]
        if best is None or not best["fine"].converged:
            why = "; ".join(r.get("note") or r["fine"].reason for r in runs) or "no start"
            self.reset()
            out = self._solve_here(options, starts, **kw)
            out.reason = f"{out.reason} (direct solve: mesh sequencing failed: {why})"
            out.stats["levels"] = [d for r in runs for d in r["levels"]]
            out.time = time.perf_counter() - t0
            return out
        self.problem.set_state(best_x)
        self._refresh_bcs()
        best_x.destroy()
        res = best["fine"]
        out = self.result(res.converged, res.reason, res.iterations, res.energy)
        out.minimiser = res.summary()
        out.stats["levels"] = best["levels"]
        out.stats["starts"] = [{"start": r["start"], "converged": r["fine"] is not None
                                and r["fine"].converged,
                                "energy": r["fine"].energy if r["fine"] else math.nan,
                                "coarse_energy": r["levels"][0]["energy"],
                                "iterations": sum(d["iterations"] for d in r["levels"])
                                + (r["fine"].iterations if r["fine"] else 0)} for r in runs]
        out.stats["start_spread"] = _spread(
            [r["fine"].energy for r in done if r["fine"].converged])
        out.iterations = sum(s["iterations"] for s in out.stats["starts"])
        out.reason = (f"{out.reason} (mesh sequencing "
                      f"{' → '.join(str(d['n_cells']) for d in best['levels'])} → "
                      f"{out.stats['n_cells']} cells; lowest of {len(runs)} starts: "
                      f"{best['start']}){_spread_warning(out.stats['start_spread'])}")
        out.time = time.perf_counter() - t0
        self._fresh = False
        return self.judge(out)

    @staticmethod
    def _follow_levels(probs, options, first_its: int = 0, **kw) -> tuple:
        """Minimise each coarse level of ``probs`` (coarsest first) from the one below (the
        first from its current state), with the saddle check, and free its factor. Returns
        (one record per level up to where it stopped, "" or why a level did not converge);
        ``first_its``: iterations already spent on the first level (its start)."""
        info, note = [], ""
        for i, p in enumerate(probs):
            if i:
                p.start_from(probs[i - 1].transfer_state())
            r = p._minimise(options, **kw)
            p.problem.release()  # a kept coarse level holds no factor
            info.append({"n_cells": p.mesh.comm.allreduce(compat.owned_cells(p.mesh)),
                         "iterations": r.iterations + (first_its if i == 0 else 0),
                         "energy": r.energy, "converged": r.converged})
            if not r.converged:
                note = f"level of {info[-1]['n_cells']} cells: {r.reason}"
                break
        return info, note

    def _level(self, n: int) -> InverseProblem:
        """The problem on the ``n``-cell mesh of this target, built (meshed, forms compiled)
        once and kept; later calls move it to the target's current map and parameters."""
        prob = self._levels_cache.get(n)
        if prob is None:
            from .inverse import InverseProblem

            prob = self._levels_cache[n] = InverseProblem(
                targets.at_resolution(self.target, n), self.director, self.nu,
                float(self.Gamma.value), self.pin, self.quadrature_degree, self.criteria,
                float(self.lam_rest.value))
        else:
            if prob.target.R is not self.target.R:
                targets.remap(prob.target, self.target.R)
            prob.Gamma.value = self.Gamma.value
            prob.lam_rest.value = self.lam_rest.value
        prob.reset()
        return prob

    def transfer_state(self) -> tuple:
        """The current state on every rank as arrays of the reference domain: (TX (m, 3, 2)
        reference X of the owned cells' vertices, TU (m, 3, 2) u there, S (m, 3, 1) log λ per
        cell), for :meth:`start_from` of another mesh of the same target. Collective."""
        n = compat.owned_cells(self.mesh)
        geom = compat.cell_geometry_nodes(self.mesh)[:n]
        comm = self.mesh.comm
        TX = np.vstack(comm.allgather(self.target.X[geom]))
        TU = np.vstack(comm.allgather(self.node_positions()[geom]))
        S = np.concatenate(comm.allgather(self.w.x.array[self._cell_s]))
        return TX, TU, np.repeat(S[:, None, None], 3, axis=1)

    def start_from(self, state) -> None:
        """Start from another mesh's state (:meth:`transfer_state`): u linear on its cells at
        this mesh's reference nodes, λ of the cell holding each centroid."""
        TX, TU, S = state
        X = self.target.X
        u = meshing.linear_on_cells(TX, TU, X)
        C = X[compat.cell_geometry_nodes(self.mesh)].mean(axis=1)
        s = meshing.linear_on_cells(TX, S, C)[:, 0]
        self.reset(flat_xy=u, lam=np.exp(s))

    def _solve_here(self, options: MinimiseOptions | None = None, starts="auto",
                    **kw) -> InverseResult:
        """Minimise Π from the current state (see :meth:`reset`) and judge the minimum.

        Problem III is not convex: at λ = 1 the programmed metric ā = I does not see the
        director, and the flat sheet's offset from a defect is a soft mode with several local
        minima. ``starts="auto"`` therefore also solves from the same flat start with uniform
        λ₀ = the area-matched λ (:meth:`area_matched_lambda`), λ₀ = 1 ± ``OPPOSITE_STEP`` (the
        degeneracy of λ = 1 broken the other way), through a Γ-continuation (``GAMMA_STEPS``
        × Γ, then Γ) and, where translations are not rigid modes and nothing is pinned, with
        the sheet shifted by ``SHIFT`` × its size off the director's features; it keeps the
        lowest admissible converged minimum. The starts after the area-matched one run only
        when it and the given start end at different energies (``AGREE``): a landscape where
        they agree has, in every case measured, one minimum. ``stats["starts"]`` lists every
        start's energy, ``stats["start_spread"]`` is the relative gap between the lowest and
        highest converged minimum, and the reason warns when it exceeds ``SPREAD_WARN``
        (docs/inverse.md, "Minima"). ``starts=1``: the current state only; a list: these
        uniform λ₀ as extra starts."""
        t0 = time.perf_counter()
        given = self._start
        extra = self._starts(starts)
        x0 = self.problem.state_vector() if extra else None
        res = self._minimise(options, **kw)
        runs = [("given", res)]
        best_x = self.problem.state_vector() if extra else None
        for k, (name, lam0, shift, gammas) in enumerate(extra):
            if (k == 1 and starts == "auto" and len(runs) == 2
                    and _same_minimum(runs[0][1], runs[1][1])):
                break  # the given and the area-matched start agree: a benign landscape
            its = self._begin(x0, lam0, shift, gammas, options, **kw)
            if its is None:
                continue  # a shift that leaves the director's domain
            r = self._minimise(options, **kw)
            r.iterations += its
            runs.append((name, r))
            if _better(r, res):
                best_x.destroy()
                res, best_x = r, self.problem.state_vector()
        if extra:
            self.problem.set_state(best_x)
            self._refresh_bcs()
            x0.destroy()
            best_x.destroy()
        out = self.result(res.converged, res.reason, res.iterations, res.energy)
        out.minimiser = res.summary()
        if given == "conformal":
            out.reason = f"{out.reason} (conformal start)"
        if extra:
            out.iterations = sum(r.iterations for _, r in runs)
            out.stats["starts"] = [{"start": n, "energy": r.energy, "converged": r.converged,
                                    "iterations": r.iterations} for n, r in runs]
            out.stats["start_spread"] = _spread([r.energy for _, r in runs if r.converged])
            best = [n for n, r in runs if r is res][0]
            out.reason = (f"{out.reason} (lowest of {len(runs)} starts: {best})"
                          f"{_spread_warning(out.stats['start_spread'])}")
        out.time = time.perf_counter() - t0
        self._fresh = False
        return self.judge(out)

    def judge(self, out: InverseResult) -> InverseResult:
        """What a converged minimisation does not guarantee, checked on the current state and
        written into ``out``: the flat sheet admissible (no folded triangle, the director
        defined) and a pinned boundary on its curve (else ``converged=False``); W_s below
        ``criteria.ws_tol`` in ``criteria.min_fraction`` of the cells (else the minimum is not a
        solution). ``out.solved`` is True only when it converged and every criterion holds;
        ``out.reason`` names each criterion that fails."""
        crit = self.criteria
        msg = self._admissible(self.w)
        if msg is not None:
            out.converged, out.reason = False, f"{out.reason}; final state not admissible: {msg}"
        n = out.stats["n_cells"]
        frac = self.mesh.comm.allreduce(int(np.sum(out.ws_cells < crit.ws_tol))) / max(n, 1)
        out.stats["frac_ws_lt_tol"] = frac
        out.stats["solved_criteria"] = {"ws_tol": crit.ws_tol, "min_fraction": crit.min_fraction}
        failed = []
        if frac < crit.min_fraction:
            # a stationary point with W_s ≫ 0 in many cells does not solve the inverse problem
            # (paper Sec 7.2: pinned ν > 0, incompatible targets)
            failed.append(f"not solved: W_s < {crit.ws_tol:g} in only {100 * frac:.2f} % of "
                          f"cells (needs {100 * crit.min_fraction:g} %)")
        if self.pin is not None:
            tol = self.pin_tolerance()
            out.stats["pin_tolerance"] = tol
            if out.stats["pin_distance_max"] > tol:
                out.converged = False
                failed.append(f"the boundary did not reach the pin curve: max distance "
                              f"{out.stats['pin_distance_max']:.3g} > tol {tol:.3g}")
        if failed:
            out.reason = "; ".join([out.reason, *failed])
        out.solved = bool(out.converged and not failed)
        return out

    def solve_family(self, set_member, taus, tau_start: float = 0.0, dt: float = 0.25,
                     options: MinimiseOptions | None = None, on_member=None,
                     lam_bounds: tuple | None = None) -> list:
        """Solve a family of targets by continuation: ``set_member(τ)`` moves the target (e.g.
        ``targets.remap``); starting from the solved member at ``tau_start`` (solved here
        first), each requested τ is reached from the previous one in adaptive steps with
        warm starts (``minimise.follow_path``). Members are visited outward from
        ``tau_start`` on each side. Returns one InverseResult per requested τ, in the order
        given. A member whose path fails is returned with converged=False and the reason.

        ``lam_bounds``: (lo, hi), every member solved with λ in that range (:func:`solve`):
        the start member by :meth:`_solve_bounded`, the others by :meth:`continue_to` with the
        same bounds. ``None``: the problem's own ``lam_bounds``."""
        try:
            with self._lam_bounds_as(lam_bounds):
                return self._solve_family(set_member, taus, tau_start, dt, options, on_member)
        finally:
            self._release_factors()

    def _solve_family(self, set_member, taus, tau_start, dt, options, on_member) -> list:
        results = {}
        set_member(tau_start)
        self.reset()
        base = self.solve(options)
        start_state = self.problem.state_vector()
        results_start = base
        if on_member is not None and tau_start in taus:
            on_member(tau_start, base)
        for side in (+1, -1):
            self.problem.set_state(start_state)
            set_member(tau_start)
            t_prev = tau_start
            alive = True
            for tau in sorted((t for t in taus if side * (t - tau_start) > 0),
                              key=lambda t: abs(t - tau_start)):
                if not alive:
                    results[tau] = None
                    continue
                res = results[tau] = self.continue_to(set_member, tau, t_prev, dt, options)
                if on_member is not None:
                    on_member(tau, res)
                alive, t_prev = res.minimiser["path_converged"], tau
        if tau_start in taus:
            results[tau_start] = results_start
        out = []
        for tau in taus:
            r = results.get(tau)
            if r is None:
                r = _inverse().InverseResult(False, f"not reached: an earlier member on the path to τ = {tau}"
                                  " failed", 0, math.nan, 0.0, np.zeros(0), np.zeros(0),
                                  np.zeros((0, 2)), np.zeros((0, 2)))
            out.append(r)
        return out

    def continue_to(self, set_member, tau: float, tau_from: float, dt: float = 0.25,
                    options: MinimiseOptions | None = None,
                    lam_bounds: tuple | None = None) -> InverseResult:
        """From the current state, the solved member ``tau_from``, follow the family to member
        ``tau`` (``set_member(τ)`` moves the target) in adaptive steps with warm starts
        (``minimise.follow_path``); the end state is checked for negative curvature (see
        :meth:`_minimise`) and judged. ``minimiser`` records the path (``path_steps``,
        ``failed_steps``, ``taus``, ``path_converged``).

        ``lam_bounds``: (lo, hi), λ held in that range (:func:`solve`): the path on Π plus the
        exterior penalty of the bounds, then the end state on the exact bounds (TAO bnls,
        :meth:`_on_bounds`). ``None``: the problem's own ``lam_bounds`` (an unbounded problem
        follows the path on Π alone)."""
        try:
            with self._lam_bounds_as(lam_bounds):
                return self._continue_to(set_member, tau, tau_from, dt, options)
        finally:
            self._release_factors()

    def _continue_to(self, set_member, tau, tau_from, dt, options) -> InverseResult:
        t0 = time.perf_counter()
        path = follow_path(self.problem, set_member, t_end=tau, t_start=tau_from, step=dt,
                           step_max=dt, options=options)
        ok = bool(path.converged and path.steps and path.steps[-1].result.converged)
        reason, its = path.reason, path.iterations
        if ok:
            end = self._minimise(options)
            ok, its = end.converged, its + end.iterations
            if "saddle" in end.reason:
                reason = f"{reason}; {end.reason}"
        if getattr(self, "lam_bounds", None) is None:
            res = self.result(ok, reason, its, self.problem.energy())
        else:
            res = self._on_bounds(ok, reason, its, options)
        res.time = time.perf_counter() - t0
        res.minimiser = {**res.minimiser, "path_steps": len(path.steps),
                         "failed_steps": path.n_failed, "taus": [st.t for st in path.steps],
                         "path_converged": path.converged}
        return self.judge(res)
