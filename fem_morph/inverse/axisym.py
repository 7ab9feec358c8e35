"""The λ-inverse problem (Problem III) restricted to axisymmetric states: a reference for
full-disk FE solves of surfaces of revolution with a director that has its defect at the pole.

With the flat sheet's pole on the director's +1 defect, an axisymmetric state maps the target
point (ρ, θ_t) (ρ the target's cylindrical radius) to the flat point (R(ρ), θ_t − φ(ρ)), with
λ = λ(ρ). In the target's orthonormal frame (e_ρ/W, e_θ/ρ), W = √(1 + z'(ρ)²), and the flat
polar frame (e_r, e_θ), the gradient of the flat map is

    F = [[R'/W, 0], [−R φ'/W, R/ρ]],   C = F Fᵀ,

and the director makes the angle α(R) with e_r, so the 2D energy density becomes

    Π = 2π ∫₀^ρ_cap ( W_s(C, α(R), λ, ν) + Γ((λ/λ_rest)² + (λ_rest/λ)² − 2) ) W ρ dρ

with the pole held at the defect (R(0) = 0) and the rotation fixed (φ(0) = 0); the outer edge is
free, as in ``inverse.solve`` without a pin. It is discretised here on a 1D mesh graded towards
the pole (R, φ ∈ CG1, s = log λ ∈ DG0) and minimised with the same Newton layer.

Why this exists (benchmarks/bench_fulldisk_paraboloid.py): the Γ-regularised full-disk minimiser
is *not* the regular solution λ(0) = 1 of the λ ODE. For the paraboloid director the centre
value λ = 1 repels inward (exponent p < 0, docs/revolution.md), the pull of W_r towards 1 lifts
λ above the regular solution, and the minimiser becomes singular at the defect (λ unbounded
there). This module resolves that singular minimiser, so 2D solves can be compared with their
own continuum limit. For λ_rest = Λ and the design member (z = a ρ²/2 with the director
designed for a) the minimiser is λ ≡ Λ, Π = 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import dolfinx
import numpy as np
import ufl
from mpi4py import MPI

from .. import compat, metric
from ..errors import InputError
from ..minimise import EnergyProblem, MinimiseOptions, minimise


class AxisymmetricInputError(InputError):
    """A director the axisymmetric reduction cannot use, or bad numbers."""


@dataclass
class AxisymmetricMinimiser:
    """The minimiser on the 1D mesh: per cell, its flat radius ``r`` (midpoint, from the
    linear R), target radius ``rho`` and ``lam``; ``energy`` Π, ``ws_energy`` ∫W_s dA."""

    converged: bool
    reason: str
    iterations: int
    energy: float
    ws_energy: float
    r: np.ndarray
    rho: np.ndarray
    lam: np.ndarray
    r_cap: float           # flat radius of the rim

    def lam_at(self, r) -> np.ndarray:
        """λ at flat radii ``r`` (linear between cell midpoints, constant beyond the ends)."""
        return np.interp(np.asarray(r, float), self.r, self.lam)


def minimiser(director, z_prime, nu: float, Gamma: float, rho_cap: float, n: int = 300,
              grade: float = 2.0, lam_rest: float = 1.0, max_it: int = 300,
              options: MinimiseOptions | None = None) -> AxisymmetricMinimiser:
    """Axisymmetric minimiser of Π for the flat-sheet ``director`` (a
    ``revolution.RevolutionDirector`` with a UFL form, e.g. ``paraboloid_director``) and the
    target z(ρ), ρ ≤ ``rho_cap``, given by ``z_prime`` (called on a UFL expression, e.g.
    ``lambda p: a * p``). ``n`` cells, nodes at ρ_cap (i/n)^``grade``; ``lam_rest``: the λ the
    tie-breaker pulls towards (1: the paper's W_r). Serial (COMM_SELF)."""
    if not getattr(director, "ufl_ok", False) or not director.initial.flat:
        raise AxisymmetricInputError("the director must be a flat-sheet RevolutionDirector with "
                                     "a UFL form (e.g. revolution.paraboloid_director)")
    if not (n >= 4 and grade >= 1 and rho_cap > 0 and Gamma >= 0 and lam_rest > 0):
        raise AxisymmetricInputError(f"need n ≥ 4, grade ≥ 1, rho_cap > 0, Γ ≥ 0, λ_rest > 0; "
                                     f"got {n}, {grade}, {rho_cap}, {Gamma}, {lam_rest}")
    nu = metric.check_nu(nu)
    mesh = dolfinx.mesh.create_interval(MPI.COMM_SELF, int(n), [0.0, 1.0])
    mesh.geometry.x[:, 0] = rho_cap * mesh.geometry.x[:, 0] ** grade
    cell = mesh.ufl_cell()
    V = compat.mixed_space(mesh, [compat.element("CG", cell, 1), compat.element("CG", cell, 1),
                                  compat.element("DG", cell, 0)])
    w = dolfinx.fem.Function(V)
    R, ph, s = ufl.split(w)
    lam = ufl.exp(s)
    rho = ufl.SpatialCoordinate(mesh)[0]
    W = ufl.sqrt(1 + z_prime(rho) ** 2)
    Rp, php = R.dx(0), ph.dx(0)
    c11 = Rp**2 / W**2
    c12 = -Rp * R * php / W**2
    c22 = R**2 * php**2 / W**2 + R**2 / rho**2
    C = ufl.as_matrix([[c11, c12], [c12, c22]])
    s2 = director.sin2_formula(R, ufl)
    alpha = ufl.asin(ufl.sqrt(ufl.max_value(ufl.min_value(s2, 1.0), 0.0)))
    dx = ufl.dx(metadata={"quadrature_degree": 3})
    area = 2 * math.pi * W * rho
    ws = metric.W_s(C, alpha, lam, nu)
    energy = (ws + metric.W_r(lam / lam_rest, Gamma)) * area * dx

    maps = [V.sub(i).collapse() for i in range(3)]
    coords = [Vc.tabulate_dof_coordinates()[:, 0] for Vc, _ in maps]
    a = w.x.array
    a[maps[0][1]] = coords[0]          # R = ρ: the target's plan view
    a[maps[1][1]] = 0.0
    a[maps[2][1]] = 0.0                # λ = 1
    bcs = []
    for i in (0, 1):
        Vc, _ = maps[i]
        dofs = dolfinx.fem.locate_dofs_geometrical((V.sub(i), Vc),
                                                   lambda X: np.isclose(X[0], 0.0))
        g = dolfinx.fem.Function(Vc)
        bcs.append(dolfinx.fem.dirichletbc(g, dofs, V.sub(i)))
    order_R = np.asarray(maps[0][1])[np.argsort(coords[0])]

    def admissible(w_):
        Rn = w_.x.array[order_R]
        if np.any(np.diff(Rn) <= 0):
            return "the flat radius R(ρ) is not increasing (folded rings)"
        if Rn[-1] > director.r_max:
            return f"the flat sheet leaves the director's disk r ≤ {director.r_max:.6g}"
        return None

    prob = EnergyProblem(energy, w, bcs=bcs, admissible=admissible)
    res = minimise(prob, options, max_it=max_it)
    Es = float(dolfinx.fem.assemble_scalar(dolfinx.fem.form(ws * area * dx)))
    Rn = w.x.array[order_R]
    rn = np.sort(coords[0])
    oc = np.argsort(coords[2])
    rho_c = coords[2][oc]
    lam_c = np.exp(w.x.array[maps[2][1]][oc])
    return AxisymmetricMinimiser(bool(res.converged), res.reason, int(res.iterations),
                                 float(res.energy), Es, np.interp(rho_c, rn, Rn), rho_c, lam_c,
                                 float(Rn[-1]))
