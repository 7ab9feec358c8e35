r"""Tracking a family of surfaces of revolution z_τ (Sec 5): a selection protocol τ →
(r_anchor, λ_anchor) picks one solution of the Problem II ODE (:mod:`.lambda_ode`) per member
(Fig 4c–d, Fig 5), :func:`solve_family` solves the family λ(r, τ), and :func:`lambda_path`
turns it into the activation path λ(|xy|, τ(t)) of a patterned sheet for ``shell.activate``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lambda_ode import lambda_solution, solve_lambda


def centre_protocol(lam0=1.0):
    """λ(0, τ) = lam0 (Fig 4c left)."""
    return lambda tau: (0.0, lam0)


def anchor_protocol(r_a, Lambda):
    """λ(r_a, τ) = (1 − τ)(Λ + 1)/2 + τΛ at an interior radius (Fig 4c centre, r_a = r_max/4)."""
    return lambda tau: (r_a, (1 - tau) * (Lambda + 1) / 2 + tau * Lambda)


def piecewise_protocol(r_a, Lambda, tau_switch=0.55):
    """Centre λ(0) = 1 for τ ≤ τ_switch, then the anchor protocol (Fig 4c right)."""
    c, a = centre_protocol(1.0), anchor_protocol(r_a, Lambda)
    return lambda tau: c(tau) if tau <= tau_switch else a(tau)


def annulus_protocol(eps, Lambda, tau0=0.0, tau1=1.0):
    """λ(ε, τ) interpolating linearly from 1 at τ0 to Λ at τ1 (Fig 4d: (1 − τ) + τΛ; Fig 5)."""
    return lambda tau: (eps, 1 + (Lambda - 1) * (tau - tau0) / (tau1 - tau0))


def paraboloid_family(tau):
    """z_τ'(ρ) = τ ρ of the paraboloid family z_τ = τ ρ²/2."""
    return lambda rho: tau * np.asarray(rho, float)


def lambda_path(director, nu, protocol, r, tau_end=1.0, tau_start=0.0,
                z_prime_of_tau=paraboloid_family, initial_z_prime=None):
    """The activation path λ(|xy|, τ(t)) of a patterned sheet, for ``shell.activate(...,
    lam_path=...)``: τ(t) = τ_start + t (τ_end − τ_start), the profile λ(r, τ) of Problem II
    through ``protocol(τ)`` = (r_anchor, λ_anchor), solved when first asked for on the radii
    ``r`` (cached) and interpolated linearly in r. The flat member of a flat sheet (τ = 0, no
    ``initial_z_prime``) is λ ≡ 1. A profile that breaks down raises :class:`LambdaBreakdown`
    (a path through it cannot be simulated)."""
    r = np.asarray(r, float)
    cache = {}

    def profile(tau):
        if tau not in cache:
            if tau == 0 and initial_z_prime is None:
                cache[tau] = np.ones_like(r)
            else:
                ra, la = protocol(tau)
                cache[tau] = solve_lambda(director, z_prime_of_tau(tau), nu, ra, la, r,
                                          initial_z_prime)
        return cache[tau]

    def lam_path(t, xy):
        tau = float(tau_start + t * (tau_end - tau_start))
        return np.interp(np.hypot(xy[:, 0], xy[:, 1]), r, profile(tau))

    return lam_path


@dataclass
class FamilySolution:
    taus: np.ndarray
    r: np.ndarray
    lam: np.ndarray  # (n_tau, n_r), NaN past a breakdown
    solutions: list

    @property
    def ok(self):
        return all(s.ok for s in self.solutions)

    def summary(self) -> dict:
        bad = [(float(t), s.breakdown.kind, s.breakdown.radius)
               for t, s in zip(self.taus, self.solutions) if not s.ok]
        return {"n_tau": len(self.taus), "n_r": len(self.r), "ok": self.ok, "breakdowns": bad,
                "lam_range": [float(np.nanmin(self.lam)), float(np.nanmax(self.lam))]}


def solve_family(director, z_prime_of_tau, taus, protocol, r, nu, initial_z_prime=None):
    """λ(r, τ) for each τ: target z_prime_of_tau(τ), anchor protocol(τ) = (r_anchor, λ_anchor).
    Breakdowns are flagged per member (see :class:`FamilySolution.summary`)."""
    taus = np.asarray(taus, float)
    sols = []
    for tau in taus:
        ra, la = protocol(float(tau))
        sols.append(lambda_solution(director, z_prime_of_tau(float(tau)), nu, ra, la, r,
                                    initial_z_prime))
    return FamilySolution(taus, np.asarray(r, float), np.array([s.lam for s in sols]), sols)
