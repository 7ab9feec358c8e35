"""Director fields n = (cos ψ, sin ψ) on the flat sheet.

A :class:`Director` gives ψ as a function of the flat position (x, y), both as numpy values
(``director.psi(xy)``) and as a UFL expression of a UFL position vector (``director.psi_ufl(u)``),
from one formula evaluated with either library. It knows where it is defined: numpy evaluation
outside that set raises :class:`DirectorDomainError` naming the offending points, and solvers
call :meth:`Director.check` on positions that UFL evaluated (the inverse problem evaluates ψ at
the unknown flat position, so the check is made on the solution).

A director is a line field: ψ and ψ + π are the same director, so the 2π jump of atan2 across
the negative x-axis is harmless (ā depends on ψ only through cos 2ψ, sin 2ψ).

``zero_modes`` lists the rigid motions of the flat plane that leave the director field
invariant (and hence are zero-energy modes of the inverse problem): ``"tx"``, ``"ty"``
(translations) and ``"rot"`` (rotation about the origin).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import ufl

from .errors import InputError


class DirectorDomainError(InputError):
    """A director was evaluated where it is not defined."""


def _atan2(y, x, lib):
    return ufl.atan_2(y, x) if lib is ufl else np.arctan2(y, x)


def _radius(x, y, lib):
    return lib.sqrt(x**2 + y**2)


@dataclass
class Director:
    """ψ(x, y) with its domain of definition; build one with the functions below."""

    name: str
    formula: Callable  # formula(x, y, lib) -> psi, lib is numpy or ufl
    undefined: Callable  # undefined(x, y) -> bool mask (numpy) of points outside the domain
    domain: str  # words for the error message
    zero_modes: tuple = ()
    params: dict = field(default_factory=dict)
    cell_values: np.ndarray | None = None  # set for per-cell (material) data

    def check(self, xy) -> None:
        """Raise DirectorDomainError if any point of ``xy`` (n, 2) is outside the domain."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        if self.cell_values is not None:
            return
        bad = self.undefined(xy[:, 0], xy[:, 1]) | ~np.all(np.isfinite(xy), axis=1)
        if np.any(bad):
            pts = xy[bad]
            r = np.hypot(pts[:, 0], pts[:, 1])
            shown = ", ".join(f"({p[0]:.4g}, {p[1]:.4g})" for p in pts[:3])
            raise DirectorDomainError(
                f"director '{self.name}' is undefined at {len(pts)} of {len(xy)} points "
                f"(it is defined {self.domain}); e.g. at {shown} (r = {r.min():.4g} to "
                f"{r.max():.4g})")

    def psi(self, xy) -> np.ndarray:
        """ψ at flat positions ``xy`` (n, 2), radians from the x axis."""
        if self.cell_values is not None:
            raise DirectorDomainError(
                f"director '{self.name}' is per-cell data; use .cell_values, not positions")
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        self.check(xy)
        return np.broadcast_to(self.formula(xy[:, 0], xy[:, 1], np), (len(xy),)).astype(float)

    def psi_ufl(self, u):
        """ψ as a UFL expression of the flat position vector ``u`` (2 components)."""
        if self.cell_values is not None:
            raise DirectorDomainError(
                f"director '{self.name}' is per-cell data and has no formula in (x, y)")
        return self.formula(u[0], u[1], ufl)

    def director(self, xy) -> np.ndarray:
        """n = (cos ψ, sin ψ) at ``xy``, shape (n, 2)."""
        p = self.psi(xy)
        return np.stack([np.cos(p), np.sin(p)], axis=1)


def _nowhere(x, y):
    return np.zeros(np.broadcast(x, y).shape, dtype=bool)


def _at_origin(x, y):
    return np.hypot(x, y) < 1e-12


def uniform(psi0: float = 0.0) -> Director:
    """n at the fixed angle ψ0 to the x axis (a monodomain)."""
    return Director("uniform", lambda x, y, lib: psi0 + 0 * x, _nowhere, "everywhere",
                    ("tx", "ty"), {"psi0": psi0})


def axisymmetric(alpha: Callable, r_max: float = math.inf, name: str = "axisymmetric",
                 params: dict | None = None) -> Director:
    """ψ = θ + α(r), α the angle from e_r: a +1 defect at the origin.

    ``alpha(r, lib)`` must evaluate with ``lib`` = numpy (arrays) or ufl (expressions); a plain
    ``alpha(r)`` callable that only takes numpy is accepted, then the director has no UFL form.
    Undefined at r = 0 and beyond ``r_max``.
    """
    try:
        alpha(np.array([0.5 * min(r_max, 1.0)]), np)
        two_args = True
    except (TypeError, AttributeError):  # a numpy-only alpha(r)
        two_args = False

    def formula(x, y, lib):
        r = _radius(x, y, lib)
        if two_args:
            a = alpha(r, lib)
        elif lib is np:
            a = alpha(r)
        else:
            raise DirectorDomainError(
                f"director '{name}' has α(r) only as a numpy callable; give alpha(r, lib) to "
                "use it in a UFL form (the inverse problem)")
        return _atan2(y, x, lib) + a

    def undefined(x, y):
        r = np.hypot(x, y)
        return (r < 1e-12) | (r > r_max * (1 + 1e-12))

    where = "for 0 < r" + ("" if math.isinf(r_max) else f" ≤ r_max = {r_max:.6g}")
    return Director(name, formula, undefined, where, ("rot",), dict(params or {}, r_max=r_max))


def azimuthal() -> Director:
    """n = e_θ (α = π/2): the +1 defect that makes a disk a cone of semi-angle arcsin λ^(1+ν)."""
    return axisymmetric(lambda r, lib: math.pi / 2 + 0 * r, name="azimuthal")


def radial() -> Director:
    """n = e_r (α = 0): a +1 aster."""
    return axisymmetric(lambda r, lib: 0 * r, name="radial")


def log_spiral(alpha0: float = math.pi / 4) -> Director:
    """n at the constant angle α0 to e_r: integral curves are logarithmic spirals (Fig 2a)."""
    return axisymmetric(lambda r, lib: alpha0 + 0 * r, name="log_spiral", params={"alpha0": alpha0})


def cosine(b: float = math.pi / 4, c: float = 6.0) -> Director:
    """ψ = b cos(c x), the channel director of Sec 7.2 (b = π/4, c = 6); invariant under y shifts."""
    return Director("cosine", lambda x, y, lib: b * lib.cos(c * x) + 0 * y, _nowhere, "everywhere",
                    ("ty",), {"b": b, "c": c})


def from_cells(values) -> Director:
    """User data: one ψ per cell of the mesh it was made for, attached to the material (cells),
    not to flat positions. Values must be finite."""
    v = np.asarray(values, dtype=float).ravel()
    if not np.all(np.isfinite(v)):
        bad = np.flatnonzero(~np.isfinite(v))
        raise DirectorDomainError(f"director data has {bad.size} non-finite values "
                                  f"(first at cell {bad[0]})")
    return Director("cells", lambda x, y, lib: None, _nowhere, "per cell", ("tx", "ty"),
                    {"n_cells": v.size}, cell_values=v)


NAMED = {"uniform": uniform, "azimuthal": azimuthal, "radial": radial, "log_spiral": log_spiral,
         "cosine": cosine}


def by_name(name: str, **params) -> Director:
    """A named director with its parameters, e.g. ``by_name("cosine", b=0.785, c=6)``."""
    if name not in NAMED:
        raise DirectorDomainError(f"unknown director '{name}'; known: {', '.join(sorted(NAMED))}"
                                  " (and axisymmetric(alpha), from_cells(values) in code)")
    try:
        return NAMED[name](**params)
    except TypeError as e:
        raise DirectorDomainError(f"director '{name}': bad parameters {params}: {e}") from None
