"""Constructed hard cases for stability studies of the solvers: pin curves, distorted meshes of
an exact target, smooth random fields, and the pinned cone's constant (docs/hard-cases.md;
used by benchmarks/bench_hard_cases.py and tests/test_hard_cases.py)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import compat, meshing, targets


@dataclass
class TwoCircles(meshing.Annulus):
    """Pin curve for an annulus with *both* boundaries pinned: the circles r = r_in and r_out.
    "distance" is (r − r_in)(r − r_out)/(r_out − r_in): zero on both circles, unit slope there,
    so the penalty is (k/2) dist² to whichever circle a node is near. (Area and rotation
    symmetry are the annulus's.)"""

    r_in: float = 0.3
    r_out: float = 1.0

    def _distance(self, x, y, lib):
        r = lib.sqrt(x**2 + y**2)
        return (r - self.r_in) * (r - self.r_out) / (self.r_out - self.r_in)


def cone_c_for_pin(Lambda, nu, r_pin, rho_b=None):
    """c fixed by the pinned flat radius: λ(r_p) r_p = ρ_b (the target's boundary radius,
    Λ for the unit-disk cone) and sin β = Λ^(1+ν)."""
    rho_b = Lambda if rho_b is None else rho_b
    s = Lambda ** (1 + nu)
    return r_pin ** (1 + nu) * ((rho_b / r_pin) ** (1 + nu) - s)


def poor_mesh_cone(n, min_angle_target, seed=0, Lambda=0.85, nu=0.5):
    """A cone target whose reference nodes are moved at random (interior nodes only) until the
    minimum angle drops below ``min_angle_target`` without inverting a flat triangle; the 3D
    nodes are the cone map of the moved X, so u = X, λ = Λ is still exact."""
    t = targets.cone(Lambda, nu, n_triangles=n, embed_center=False)
    X0 = t.X.copy()
    R = targets.twister_map(0.0, Lambda, nu)
    rng = np.random.default_rng(seed)
    interior = np.hypot(*X0.T) < 1 - 1e-8
    h = t.sheet.h
    cells = compat.cell_geometry_nodes(t.mesh)
    amp = 0.02
    best = None
    for _ in range(200):
        d = rng.uniform(-1, 1, X0.shape) * amp * h
        d[~interior] = 0
        X = X0 + d
        P = X[cells]
        s = meshing.triangle_stats(P)
        if np.any(s["signed_area_z"] <= 0) or np.any(np.hypot(*X.T)[interior] < 1e-3):
            amp *= 0.9
            continue
        best = X
        if s["angles"].min() < min_angle_target:
            break
        amp *= 1.05
    t.X[:] = best
    t.mesh.geometry.x[:] = R(best)
    return t, meshing.quality(t.mesh)


def smooth_field(X, amp, rng, modes=4):
    """A smooth random displacement of sup-norm ≈ amp (a few random Fourier modes)."""
    d = np.zeros_like(X)
    for _ in range(modes):
        k = rng.normal(0, 2.0, 2)
        ph = rng.uniform(0, 2 * math.pi, 2)
        a = rng.normal(0, 1, 2)
        arg = X @ k
        d[:, 0] += a[0] * np.sin(arg + ph[0])
        d[:, 1] += a[1] * np.sin(arg + ph[1])
    return amp * d / np.abs(d).max()
