"""What the inverse problems share: their input errors, the pin of a boundary (:class:`Pin`),
the verdict (:class:`SolvedCriteria`), the λ-inverse's result (:class:`InverseResult`), the
statistics of W_s, and how a solve runs (:class:`InverseOptions`)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from .. import meshing
from ..errors import InputError
from ..minimise import MinimiseOptions
from ..minimise.problem import MINIMISE_FIELDS, check_keys
from .conformal import ConformalInputError


class InverseInputError(InputError):
    """Bad input to the inverse solver (Γ < 0, non-finite ν, a pin the mesh cannot reach...)."""


class ConformalStartError(InverseInputError, ConformalInputError):
    """A conformal start the inverse solver cannot use (:meth:`InverseProblem.reset_conformal`):
    caught as either an :class:`InverseInputError` or a :class:`conformal.ConformalInputError`."""


START_KINDS = ("auto", "reference", "conformal")  # InverseOptions.start


@dataclass(frozen=True)
class InverseOptions:
    """How an inverse problem is solved (:meth:`InverseProblem.solve`; frozen, :meth:`but`
    makes a changed copy):

    ``start``: the state Newton begins from, one of ``START_KINDS`` — ``"auto"`` (the current
    state; for an unpinned ν = −1 problem its reference start replaced by the conformal
    flattening), ``"reference"`` (the current state) or ``"conformal"``;
    ``starts``: the other starts of the multistart — ``"auto"``, ``1`` (none) or a list of
    uniform λ₀;
    ``coarse``: mesh sequencing — ``"auto"``, ``None`` (this mesh only) or a list of cell
    counts;
    ``minimise``: the options of every minimisation of the solve (:class:`MinimiseOptions`).

    The director inverse (:meth:`DirectorProblem.solve`) reads ``coarse`` and ``minimise``."""

    minimise: MinimiseOptions = field(default_factory=MinimiseOptions)
    start: str = "auto"
    starts: object = "auto"
    coarse: object = "auto"

    def __post_init__(self):
        if not isinstance(self.minimise, MinimiseOptions):
            raise InverseInputError(f"InverseOptions.minimise must be a MinimiseOptions; got "
                                    f"{type(self.minimise).__name__}")
        if self.start not in START_KINDS:
            raise InverseInputError(f"unknown start '{self.start}'; choose from "
                                    f"{', '.join(START_KINDS)}")

    def but(self, **changes) -> InverseOptions:
        """A copy with ``changes``: field names of :class:`InverseOptions` or of
        :class:`MinimiseOptions` (those change ``minimise``); an unknown name raises
        :class:`InverseInputError` naming it."""
        check_keys(changes, INVERSE_FIELDS | MINIMISE_FIELDS, "inverse", InverseInputError)
        own = {k: v for k, v in changes.items() if k in INVERSE_FIELDS}
        minimiser = {k: v for k, v in changes.items() if k in MINIMISE_FIELDS}
        if minimiser:
            own["minimise"] = own.get("minimise", self.minimise).but(**minimiser)
        return dataclasses.replace(self, **own) if own else self

    @classmethod
    def of(cls, options=None, **keywords) -> InverseOptions:
        """The options of a public entry point: ``options`` (an :class:`InverseOptions`, a
        :class:`MinimiseOptions` for the minimiser alone, or None for the defaults) changed by
        its ``keywords`` (:meth:`but`)."""
        if options is None:
            options = cls()
        elif isinstance(options, MinimiseOptions):
            options = cls(minimise=options)
        elif not isinstance(options, cls):
            raise InverseInputError(f"options must be InverseOptions or MinimiseOptions; got "
                                    f"{type(options).__name__}")
        return options.but(**keywords)


INVERSE_FIELDS = frozenset(f.name for f in dataclasses.fields(InverseOptions))


@dataclass
class Pin:
    """Pin the boundary facets tagged ``tags`` onto the outer curve of ``curve`` scaled by
    ``scale`` about the origin: the penalty (k/2) ∮ d_s(u)² ds with d_s(x) = s·d(x/s), d the
    curve's signed distance (exact for the scaled curve wherever d is exact).

    ``scale`` sets the size of the flat sheet against the target, and with it the level of λ:
    where W_s = 0 the programmed areal factor √det ā = λ^(1−ν) (eq. nematic metric) maps the
    flat sheet onto the target, ∫_flat λ^(1−ν) dA = A_target, so scaling the flat boundary by
    s scales the flat-area mean of λ^(1−ν) by 1/s². For ν < 1 a larger pinned sheet (s > 1)
    lowers λ — the remedy of Sec 8 for materials that only contract (λ ≤ 1) — and a smaller
    one (s < 1) raises it."""

    curve: meshing.Domain
    tags: tuple = (1,)
    stiffness: float = 1e4
    tol: float = 1e-3  # a solve whose boundary ends farther than this from the curve failed
    # The straight P1 boundary edges cannot lie on a curved pin curve: their nodes settle off
    # it by about the chord sagitta h²/(8R), whatever the stiffness (measured: 1.46e-3 on a
    # circle of radius 0.3 at h ≈ 0.078, the same for k = 1e4 … 1e6). The check therefore
    # allows max(tol, h_b²), h_b the longest pinned boundary edge (the sagitta bound for R ≥ 1/8).
    scale: float = 1.0

    def __post_init__(self):
        s = self.scale
        if (isinstance(s, bool) or not isinstance(s, (int, float, np.floating, np.integer))
                or not math.isfinite(float(s)) or float(s) <= 0):
            raise InverseInputError(f"pin scale must be a finite number > 0; got {s!r}")
        self.scale = float(s)

    def distance(self, xy) -> np.ndarray:
        """Signed distance (negative inside) of points (n, 2) to the scaled curve."""
        s = self.scale
        if s == 1.0:
            return self.curve.distance(xy)
        return s * self.curve.distance(np.asarray(xy, float) / s)

    def penalty(self, mesh, u):
        """(k, the penalty form (k/2) Σ_tags ∮ d_s(u)² ds) on the target ``mesh`` for the flat
        positions ``u``; k a Constant (the stiffness). ``mesh``: the target's
        :class:`meshing.Sheet` (``target.sheet``, its boundary tags), or a bare dolfinx mesh
        (:func:`meshing.as_sheet`: every exterior facet tagged 1). Refuses a sheet without
        the tags."""
        if not self.stiffness > 0:
            raise InverseInputError(f"pin stiffness must be > 0; got {self.stiffness}")
        sheet = meshing.as_sheet(mesh)
        mesh, ft = sheet.mesh, sheet.facet_tags
        if ft is None:
            raise InverseInputError("pinning needs boundary tags on the target mesh")
        n_tagged = mesh.comm.allreduce(int(np.isin(ft.values, self.tags).sum()))
        if n_tagged == 0:
            raise InverseInputError(f"no boundary facets tagged {self.tags} to pin")
        k = dolfinx.fem.Constant(mesh, PETSc.ScalarType(self.stiffness))
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=ft, metadata={"quadrature_degree": 2})
        d = self.distance_ufl(u)
        return k, sum(0.5 * k * d**2 * ds(t) for t in self.tags)

    def distance_ufl(self, u):
        """The same signed distance as a UFL expression of the flat position ``u``."""
        s = self.scale
        if s == 1.0:
            return self.curve.distance_ufl(u)
        return s * self.curve.distance_ufl(u / s)


@dataclass
class SolvedCriteria:
    """When an inverse minimum counts as a solution of Problem III: W_s < ``ws_tol`` in at least
    ``min_fraction`` of the cells (the paper's measure of an exact solution, Sec 6.3), and a
    pinned boundary within its tolerance (:class:`Pin`). The defaults separate the converged
    minima of the bundled targets (≥ 99.3 % of cells below 1e-2) from minima that solve nothing
    (docs/inverse.md, "verdict")."""

    ws_tol: float = 1e-2
    min_fraction: float = 0.99

    def __post_init__(self):
        if not (math.isfinite(self.ws_tol) and self.ws_tol > 0):
            raise InverseInputError(f"ws_tol must be > 0; got {self.ws_tol}")
        if not (0 < self.min_fraction <= 1):
            raise InverseInputError(f"min_fraction must be in (0, 1]; got {self.min_fraction}")


@dataclass
class InverseResult:
    """``converged``: the minimiser reached a stationary point (an admissible one, with the pin
    reached); ``solved``: that minimum is a solution of the inverse problem by
    :class:`SolvedCriteria` (``reason`` names the criterion that fails). Data only: the
    problem that made it stays with the caller (:class:`InverseProblem`)."""

    converged: bool
    reason: str
    iterations: int
    energy: float
    time: float
    lam_cells: np.ndarray            # λ per owned cell
    ws_cells: np.ndarray             # cell-average W_s per owned cell
    flat_centroids: np.ndarray       # (n_owned_cells, 2)
    flat_positions: np.ndarray       # (n_local_geometry_nodes, 2): u at every geometry node
    stats: dict = field(default_factory=dict)
    minimiser: dict = field(default_factory=dict)
    solved: bool = False
    ws_cells_1pt: np.ndarray | None = None  # W_s with ψ at the flat centroid (the paper's rule)

    def summary(self) -> dict:
        return {"converged": self.converged, "solved": self.solved, "reason": self.reason,
                "iterations": self.iterations, "energy": self.energy, "time_s": self.time,
                "stats": self.stats, "minimiser": self.minimiser}



def ws_statistics(ws, lam, comm=MPI.COMM_WORLD) -> dict:
    """Fractions of cells with W_s < 0.01 and < 0.001, max and percentiles of W_s, λ range."""
    n = comm.allreduce(len(ws))
    all_ws = comm.gather(np.asarray(ws), root=0)
    pct = None
    if comm.rank == 0:
        a = np.concatenate(all_ws)
        pct = {f"p{p}": float(np.percentile(a, p)) for p in (50, 90, 99, 99.9)}
    pct = comm.bcast(pct, root=0)
    return {
        "n_cells": n,
        "frac_ws_lt_1e-2": comm.allreduce(int(np.sum(ws < 1e-2))) / n,
        "frac_ws_lt_1e-3": comm.allreduce(int(np.sum(ws < 1e-3))) / n,
        "ws_max": comm.allreduce(float(np.max(ws, initial=0.0)), op=MPI.MAX),
        "ws_percentiles": pct,
        "lam_min": comm.allreduce(float(np.min(lam, initial=np.inf)), op=MPI.MIN),
        "lam_max": comm.allreduce(float(np.max(lam, initial=0.0)), op=MPI.MAX),
    }


def plane_projection(mesh) -> np.ndarray:
    """Project the surface on its best-fit plane (PCA): an initial flattening for user meshes."""
    x = mesh.geometry.x
    n = mesh.geometry.index_map().size_local
    comm = mesh.comm
    s = np.array(comm.allreduce(np.append(x[:n].sum(0), n), op=MPI.SUM))
    c = s[:3] / s[3]
    cov = comm.allreduce((x[:n] - c).T @ (x[:n] - c), op=MPI.SUM)
    _, vecs = np.linalg.eigh(cov)
    e1, e2 = vecs[:, 2], vecs[:, 1]
    return np.column_stack([(x - c) @ e1, (x - c) @ e2])
