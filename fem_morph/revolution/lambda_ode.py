r"""Problem II: the λ(r) that makes a fixed director α(r) take one target surface of revolution
(Sec 5; eqs. DE flat to curved rev, DE curved to curved rev), its regular centre values and its
breakdowns.

Problem II, derived here
------------------------
Write ā_θθ = ρ_i² Q(λ, α). Then (★) (see :mod:`.common`) divided by 2ρ_i reads

    ρ_i' Q + (ρ_i/2) (Q_λ λ' + Q_α α') = λ^(1−ν)/W,
    Q_λ = 2(λ s² − ν λ^(-2ν-1) c²),  Q_α = 2 (λ² − λ^-2ν) s c.

Multiplying by λ^(2ν+1) and solving for λ':

    dλ/dr = λ [ −μ/W + ρ_i' (μ² s² + c²) + ρ_i (μ² − 1) c s α' ] / ( ρ_i (ν c² − μ² s²) ),

W evaluated at ρ = ρ_i √(λ² s² + λ^-2ν c²). For the flat sheet ρ_i = r, ρ_i' = 1. **Difference
from the printed equations** (DE flat to curved rev, DE curved to curved rev): they have
2(μ² s² + c²) and 2ρ_i'(μ² s² + c²); the factor 2 is a typo. With it, λ ≡ 1 would not solve the
flat member (bracket −1 + 2 = 1 ≠ 0) nor λ ≡ 1 the initial member of the curved case
(ρ_i' = 1/W_i); without it both hold exactly, and λ ≡ Λ solves the design member because (★)
at λ = Λ is Problem I. Everything else in the printed equations agrees. We use
c s α' = ½ d(s²)/dr, which stays finite at r_max where α' ~ (r_max − r)^(-1/2).

Regular centre values
---------------------
r = 0 is a regular singular point: r λ' = f(λ, r) with f(λ, 0) = λ F(λ, 0)/G(λ, 0),
F(λ, 0) = s0² μ² − μ/W0 + c0², G = ν c² − μ² s². A solution with a finite limit λ(0) = λ* needs
F(λ*, 0) = 0: μ* = 1 or μ* = cot² α0 for a target smooth at the axis (W0 = 1). For the
paraboloid director s0² = 1/(1 + Λ^(1+ν)), so cot² α0 = Λ^(1+ν): λ(0) ∈ {1, Λ} — exactly the
tip-free values (any other λ(0) gives a cone at the defect). Near λ*, λ − λ* ≈ C r^p + (series),
p = ∂f/∂λ = (1+ν) μ* (2 μ* s0² − 1/W0) / (ν c0² − μ*² s0²). p < 0: only C = 0 stays finite,
λ(0) = λ* picks out one solution (started from a series at r0 ≪ 1). p > 0: every C gives a
solution through λ*, so λ(0) does not select one: an error (anchor at r > 0 instead). For
Λ = 0.8, ν = 1/2: λ(0) = 1 has p = (1+ν)(1−L)/(νL−1) ≈ −0.665 (unique); λ(0) = Λ has
p = (1+ν)(L−1)/(ν−L) ≈ +1.98 (not unique), L = Λ^(1+ν). For ν = −1 (isotropic) F(·, 0) ≡ 0 when
W0 = 1: every λ(0) is regular and unique (conformal factors).

Breakdown
---------
:class:`LambdaSolution` flags, and :func:`solve_lambda` raises :class:`LambdaBreakdown` for,
a solution that blows up (λ > lam_max), collapses (λ < lam_min), reaches the singular
denominator ν c² − μ² s² = 0, leaves the target's domain, or stalls the integrator; the
message names the radius. Radii past the breakdown are NaN in a flagged solution.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from .common import (
    LambdaBreakdown,
    NonRegularCentreError,
    RevolutionError,
    _check_Lambda,
    _check_nu,
)
from .design import RevolutionDirector, _as_director
from .geodesic import GeodesicPolar, geodesic_polar

RTOL = 1e-11  # solve_ivp relative tolerance for every λ and ā_θθ integration
ATOL = 1e-13
LAM_MIN, LAM_MAX = 1e-6, 1e6  # "collapse" and "blow-up" thresholds for λ
G_TOL = 1e-7  # |ν c² − μ² s²| / (|ν| c² + μ² s²) below this: "singular denominator"


class _TargetUndefined(Exception):
    pass


@dataclass
class _System:
    """The λ ODE for one director, target, ν and initial surface."""

    d: object
    z_prime: Callable
    nu: float
    geo: GeodesicPolar

    def __post_init__(self):
        d = self.d
        if isinstance(d, RevolutionDirector):  # unchecked formulas: radii are checked up front
            self._s2 = lambda r: d.sin2_formula(r, np)
            self._ds2 = d.dsin2_formula
        else:
            self._s2, self._ds2 = d.sin2, d.dsin2
        self._flat = self.geo.flat

    def parts(self, lam, r, strict=True):
        """(λ F r/ρ_i, G, ...) so that r λ' = f = λ F (r/ρ_i) / G; valid at r = 0 (limits)."""
        nu = self.nu
        s2 = self._s2(r)
        c2 = 1 - s2
        ds2 = self._ds2(r)
        if self._flat:
            ri, dri, r_over_ri, zi2 = r, 1.0, 1.0, 0.0
        else:
            ri, dri = self.geo.rho(r), self.geo.drho(r)
            r_over_ri = 1 / self.geo.rho_over_r(r)
            zi2 = self.geo.z_prime(ri) ** 2
        mu = lam ** (1 + nu)
        rho = ri * np.sqrt(lam**2 * s2 + lam ** (-2 * nu) * c2)
        zp = self.z_prime(rho)
        if strict and not np.all(np.isfinite(zp) | ~np.isfinite(rho)):
            # (a NaN ρ comes from a trial stage with λ < 0: the step is rejected, not an error)
            raise _TargetUndefined(float(np.max(rho)))
        W, Wi = np.sqrt(1 + zp**2), np.sqrt(1 + zi2)
        # F = −μ/W + ρ_i'(μ² s² + c²) + ρ_i (μ² − 1) ½ ds²/dr, rearranged with ρ_i' = 1/W_i so
        # that λ ≡ 1 on the initial surface is exact and 1/W_i − 1/W has no cancellation:
        F = (mu - 1) * (dri * (s2 * (mu + 1) - 1) + ri * (mu + 1) * 0.5 * ds2) \
            + mu * (zp**2 - zi2) / (W * Wi * (W + Wi))
        G = nu * c2 - mu**2 * s2
        return lam * F * r_over_ri, G, nu, c2, mu, s2

    def f(self, lam, r):
        num, G, *_ = self.parts(lam, r)
        return num / G

    last_r: float = float("nan")

    def rhs(self, r, y):
        self.last_r = r
        lam = y[0]
        with np.errstate(invalid="ignore"):  # a trial stage may try λ < 0: NaN, step rejected
            num, G, *_ = self.parts(lam, r)
        return [num / (G * r)]

    def g_norm(self, lam, r):
        _, G, nu, c2, mu, s2 = self.parts(lam, r)
        return G / (abs(nu) * c2 + mu**2 * s2 + 1e-300)

    def dlam(self, lam, r):
        """λ'(r) from the ODE (at r = 0: the series slope)."""
        lam, r = np.asarray(lam, float), np.asarray(r, float)
        with np.errstate(invalid="ignore", divide="ignore"):
            num, G, *_ = self.parts(lam, np.where(r > 0, r, 1.0), strict=False)
        return np.where(r > 0, num / (G * np.where(r > 0, r, 1.0)), np.nan)


def regular_centre_values(director, z_prime, nu, initial_z_prime=None) -> list[dict]:
    """Values λ(0) at which the λ ODE has a solution with that finite limit, with the exponent p
    (λ − λ* ~ C r^p): ``unique`` when p < 0 (or the degenerate isotropic case ν = −1)."""
    sysm = _make_system(director, z_prime, nu, initial_z_prime, None)
    return _centre_roots(sysm)


def _centre_roots(sysm: _System) -> list[dict]:
    nu = sysm.nu
    s0 = float(sysm.d.sin2(np.float64(0.0)))
    c0 = 1 - s0
    W0 = math.sqrt(1 + float(sysm.z_prime(np.float64(0.0))) ** 2)
    if nu == -1:
        return [{"lam0": None, "p": 0.0, "unique": W0 == 1.0, "any": W0 == 1.0}]
    # F(μ, 0) = s0 μ² − μ/W0 + c0 = 0
    if s0 < 1e-14:
        mus = [W0 * c0]
    else:
        disc = 1 / W0**2 - 4 * s0 * c0
        if disc < -1e-14:
            return []
        disc = math.sqrt(max(disc, 0.0))
        mus = sorted({(1 / W0 + disc) / (2 * s0), (1 / W0 - disc) / (2 * s0)})
    out = []
    for mu in mus:
        if mu <= 0:
            continue
        G0 = nu * c0 - mu**2 * s0
        p = (1 + nu) * mu * (2 * mu * s0 - 1 / W0) / G0 if G0 != 0 else math.inf
        out.append({"lam0": mu ** (1 / (1 + nu)), "p": p, "unique": p < 0, "any": False})
    return out


def _make_system(director, z_prime, nu, initial_z_prime, r_top):
    nu = _check_nu(nu)
    d = _as_director(director)
    geo = d.initial
    if initial_z_prime is None:
        if not geo.flat:
            raise RevolutionError(f"director '{d.name}' is designed on a curved initial surface "
                                  f"({geo.name}); pass initial_z_prime")
    else:
        same = False
        if not geo.flat:
            p = np.linspace(0, 2, 9)
            same = np.allclose(np.asarray(initial_z_prime(p), float), geo.z_prime(p),
                               rtol=1e-13, atol=1e-14)
        if not same:
            if not geo.flat:
                raise RevolutionError(f"initial_z_prime differs from the initial surface the "
                                      f"director '{d.name}' was designed on ({geo.name})")
            if r_top is None:
                r_top = 10.0
            geo = geodesic_polar(initial_z_prime, r_top * 1.001)
            if isinstance(d, RevolutionDirector):
                raise RevolutionError(
                    f"director '{d.name}' is a flat-sheet director but initial_z_prime was given; "
                    "design it on the initial surface (paraboloid_to_paraboloid_director, "
                    "design_director(..., initial_z_prime=...))")
            d.initial = geo
    if not callable(z_prime):
        raise RevolutionError("z_prime must be a callable z'(ρ) of the target profile")
    return _System(d, z_prime, nu, geo)


@dataclass
class Breakdown:
    kind: str  # "blow-up", "collapse", "singular denominator", "target undefined", "stalled",
    #            "no limit at r = 0"
    radius: float
    lam: float
    message: str


@dataclass
class LambdaSolution:
    """λ(r) for one target member: ``lam`` at ``r`` (NaN past a breakdown), callables
    ``lam_at(r)`` / ``dlam_at(r)`` (dense output and the ODE slope) on the covered interval."""

    r: np.ndarray
    lam: np.ndarray
    r_anchor: float
    lam_anchor: float
    nu: float
    breakdown: Breakdown | None
    covered: tuple  # (r_lo, r_hi) where λ is known
    _segments: list = field(repr=False, default_factory=list)
    _system: object = field(repr=False, default=None)
    nfev: int = 0

    @property
    def ok(self) -> bool:
        return self.breakdown is None

    def lam_at(self, r):
        r = np.asarray(r, float)
        out = np.full(r.shape, np.nan)
        for lo, hi, fn in self._segments:
            m = (r >= lo) & (r <= hi)
            if np.any(m):
                out[m] = fn(r[m])
        return out

    def dlam_at(self, r):
        r = np.asarray(r, float)
        return self._system.dlam(self.lam_at(r), r)

    def summary(self) -> dict:
        return {"r_anchor": self.r_anchor, "lam_anchor": self.lam_anchor, "nu": self.nu,
                "ok": self.ok, "covered": list(self.covered),
                "lam_min": float(np.nanmin(self.lam)) if np.any(np.isfinite(self.lam)) else None,
                "lam_max": float(np.nanmax(self.lam)) if np.any(np.isfinite(self.lam)) else None,
                "breakdown": None if self.ok else {"kind": self.breakdown.kind,
                                                   "radius": self.breakdown.radius,
                                                   "message": self.breakdown.message},
                "nfev": self.nfev}


def _integrate(sysm: _System, r0, lam0, r1, origin=None):
    """Integrate from (r0, lam0) to r1 (either direction) with breakdown events.
    Returns (dense callable, r_reached, Breakdown | None, nfev)."""
    sigma = math.copysign(1.0, float(sysm.g_norm(lam0, r0)))

    def ev_collapse(r, y):
        return y[0] - LAM_MIN

    def ev_blow(r, y):
        return LAM_MAX - y[0]

    def ev_sing(r, y):
        return sigma * float(sysm.g_norm(y[0], r)) - G_TOL

    for e in (ev_collapse, ev_blow, ev_sing):
        e.terminal = True
    direction = "outward" if r1 > r0 else "inward"
    origin = origin or f"r = {r0:.6g} (λ = {lam0:.6g})"
    try:
        # first_step: scipy's initial-step guess is unbounded when λ' ≈ 0 (e.g. λ ≡ Λ)
        first = 1e-3 * min(abs(r1 - r0), r0 if r0 > 0 else abs(r1 - r0))
        kw = dict(method="DOP853", rtol=RTOL, atol=ATOL, events=(ev_collapse, ev_blow, ev_sing),
                  first_step=first)
        try:
            sol = solve_ivp(sysm.rhs, (r0, r1), [lam0], dense_output=True, **kw)
            dense = sol.sol
        except ValueError:  # scipy 1.10: a stalled run cannot build its dense output
            sol = solve_ivp(sysm.rhs, (r0, r1), [lam0], **kw)
            t, y = sol.t, sol.y[0]
            keep = np.concatenate([[True], np.diff(t) != 0])
            t, y = t[keep], y[keep]
            if t[0] > t[-1]:
                t, y = t[::-1], y[::-1]
            herm = CubicHermiteSpline(t, y, [sysm.rhs(ti, [yi])[0] for ti, yi in zip(t, y)]) \
                if t.size > 1 else (lambda x: y[0] + 0 * np.asarray(x))
            dense = lambda x: np.atleast_2d(herm(x))  # noqa: E731 (partial solution only)
    except _TargetUndefined as e:
        rb = sysm.last_r
        msg = (f"λ(r) integrated {direction} from {origin} leaves the domain "
               f"of the target profile near r = {rb:.6g} (z' undefined at ρ = {e.args[0]:.6g}), "
               f"before r = {r1:.6g}: the director cannot reach this member there")
        return None, r0, Breakdown("target undefined", rb, float("nan"), msg), 0
    r_end = float(sol.t[-1])
    brk = None
    names = ("collapse", "blow-up", "singular denominator")
    what = {"collapse": f"collapses (λ < {LAM_MIN:g})", "blow-up": f"blows up (λ > {LAM_MAX:g})",
            "singular denominator": "hits the singular denominator νc² − λ^(2(1+ν)) s² = 0"}
    for i, te in enumerate(sol.t_events):
        if te.size:
            lam_b = float(sol.y_events[i][0][0])
            rb = float(te[0])
            msg = (f"λ(r) integrated {direction} from {origin} "
                   f"{what[names[i]]} at r = {rb:.8g} (λ = {lam_b:.6g}), before r = {r1:.6g}: "
                   "the director cannot reach this member with this anchor")
            brk = Breakdown(names[i], rb, lam_b, msg)
            break
    if brk is None and sol.status != 0:
        lam_b = float(sol.y[0, -1])
        msg = (f"λ(r) integrated {direction} from {origin} stalls at "
               f"r = {r_end:.8g} (λ = {lam_b:.6g}): {sol.message}")
        brk = Breakdown("stalled", r_end, lam_b, msg)
    return (lambda x: dense(x)[0]), r_end, brk, sol.nfev


def lambda_solution(director, z_prime, nu, r_anchor, lam_anchor, r,
                    initial_z_prime=None, r0_series=1e-4) -> LambdaSolution:
    """Like :func:`solve_lambda`, but returns a :class:`LambdaSolution` flagged with any
    breakdown instead of raising (bad input still raises)."""
    r = np.asarray(r, float)
    if r.ndim != 1 or r.size == 0 or np.any(~np.isfinite(r)) or np.any(r < 0):
        raise RevolutionError("r must be a non-empty 1-d array of finite radii ≥ 0")
    lam_anchor = _check_Lambda(lam_anchor, "λ at the anchor (lam_anchor)")
    r_anchor = float(r_anchor)
    sysm = _make_system(director, z_prime, nu, initial_z_prime, max(r.max(), r_anchor))
    d = sysm.d
    d._check(np.append(r, r_anchor))
    segments, nfev, brk = [], 0, None
    lo_cov, hi_cov = r_anchor, r_anchor

    if r_anchor == 0:
        roots = _centre_roots(sysm)
        if sysm.nu == -1:
            if not roots[0]["any"]:
                raise NonRegularCentreError(
                    "ν = −1 and the target has a cone at the axis (z'(0) ≠ 0): no regular λ(0)")
            lam_star = lam_anchor
        else:
            match = [q for q in roots if abs(q["lam0"] - lam_anchor) <= 1e-8 * lam_anchor]
            vals = ", ".join(f"{q['lam0']:.10g} (p = {q['p']:.4g}, "
                             f"{'unique' if q['unique'] else 'not unique'})" for q in roots)
            if not match:
                raise NonRegularCentreError(
                    f"λ(0) = {lam_anchor:.10g} is not a regular centre value for director "
                    f"'{d.name}' and this target: the solution through it has no finite limit "
                    f"(a tip). Regular values: {vals or 'none (the target cannot be reached '}"
                    f"{'' if vals else 'without a tip)'}")
            q = match[0]
            if not q["unique"]:
                raise NonRegularCentreError(
                    f"λ(0) = {lam_anchor:.10g} is regular but does not pick out a unique "
                    f"solution: λ − λ(0) ~ C r^p with p = {q['p']:.4g} > 0, so every C gives one. "
                    f"Anchor at r > 0 instead (regular values: {vals})")
            lam_star = q["lam0"]
        # series start λ = λ* + λ1 r + λ2 r²  from r λ' = f(λ, r)
        scale = min(d.r_max, 1.0, max(r.max(), 1e-3))
        r0 = r0_series * scale
        h, kk = 1e-3 * scale, 1e-5 * lam_star
        f = sysm.f
        g0, g1, g2 = (float(f(lam_star, x)) for x in (0.0, h, 2 * h))
        fl = (float(f(lam_star + kk, 0.0)) - float(f(lam_star - kk, 0.0))) / (2 * kk)
        fll = (float(f(lam_star + kk, 0.0)) - 2 * g0 + float(f(lam_star - kk, 0.0))) / kk**2
        fr = (4 * (g1 - g0) - (g2 - g0)) / (2 * h)
        frr = ((g2 - g0) - 2 * (g1 - g0)) / h**2
        flr = ((float(f(lam_star + kk, h)) - float(f(lam_star - kk, h))) / (2 * kk) - fl) / h
        l1 = fr / (1 - fl)
        l2 = (0.5 * fll * l1**2 + flr * l1 + 0.5 * frr) / (2 - fl)
        series = lambda x: lam_star + l1 * x + l2 * x**2  # noqa: E731
        segments.append((0.0, r0, series))
        lo_cov, hi_cov = 0.0, r0
        if r.max() > r0:
            fn, r_end, brk, n = _integrate(
                sysm, r0, float(series(r0)), float(r.max()),
                f"the centre (λ(0) = {lam_star:.6g}, series to r = {r0:.3g})")
            nfev += n
            if fn is not None:
                segments.append((r0, r_end, fn))
                hi_cov = r_end
    else:
        if r.max() > r_anchor:
            fn, r_end, brk, n = _integrate(sysm, r_anchor, lam_anchor, float(r.max()))
            nfev += n
            if fn is not None:
                segments.append((r_anchor, r_end, fn))
                hi_cov = r_end
        if r.min() < r_anchor and brk is None:
            r_in = float(r.min()) if r.min() > 0 else 1e-9 * r_anchor
            fn, r_end, brk, n = _integrate(sysm, r_anchor, lam_anchor, r_in)
            nfev += n
            if fn is not None:
                segments.append((r_end, r_anchor, fn))
                lo_cov = r_end
            if brk is None and r.min() == 0:  # the limit λ(0): must be a regular centre value
                lam_in = float(fn(np.array([r_end]))[0])
                roots = _centre_roots(sysm)
                if sysm.nu == -1 and roots[0]["any"]:
                    near = [lam_in]
                else:
                    near = [q["lam0"] for q in roots
                            if abs(q["lam0"] - lam_in) <= 1e-6 * q["lam0"]]
                if near:
                    segments.append((0.0, 0.0, lambda x, v=near[0]: v + 0 * x))
                    lo_cov = 0.0
                else:
                    msg = (f"λ(r) integrated inward from r = {r_anchor:.6g} (λ = "
                           f"{lam_anchor:.6g}) has no regular limit at r = 0: λ = {lam_in:.6g} at"
                           f" r = {r_end:.3g}; regular values "
                           f"{[round(q['lam0'], 10) for q in roots]}")
                    brk = Breakdown("no limit at r = 0", 0.0, lam_in, msg)
    sol = LambdaSolution(r, np.full(r.shape, np.nan), r_anchor, lam_anchor, sysm.nu, brk,
                         (lo_cov, hi_cov), segments, sysm, nfev)
    sol.lam = sol.lam_at(r)
    return sol


def solve_lambda(director, z_prime, nu, r_anchor, lam_anchor, r, initial_z_prime=None):
    """λ(r) at the radii ``r`` that makes ``director`` take the target profile slope z'(ρ)
    (Problem II; the ODE derived in the module docstring), through λ(r_anchor) = lam_anchor,
    integrated inward and outward from the anchor.

    ``r_anchor = 0``: the regular solution through λ(0) = lam_anchor, which must be a regular
    centre value with p < 0 (see :func:`regular_centre_values`), else NonRegularCentreError.
    ``initial_z_prime``: the initial surface z_i'(ρ) for curved → curved (None: flat sheet).
    Raises :class:`LambdaBreakdown` (with ``.kind``, ``.radius``) when the solution blows up,
    collapses, reaches the singular denominator or leaves the target before covering ``r``;
    :func:`lambda_solution` returns the flagged partial solution instead."""
    sol = lambda_solution(director, z_prime, nu, r_anchor, lam_anchor, r, initial_z_prime)
    if not sol.ok:
        b = sol.breakdown
        raise LambdaBreakdown(b.message, b.kind, b.radius, b.lam)
    return sol.lam
