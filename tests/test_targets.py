"""Tests of fem_morph.targets: the analytic maps behind the named targets and the scenes."""
import math

import numpy as np
import pytest
from mpi4py import MPI

from fem_morph import targets


@pytest.mark.parametrize("kind, params, named", [
    ("cone", {}, lambda: targets.cone(0.85, 0.5, 300, comm=MPI.COMM_SELF)),
    ("twister", {"tau": 0.5}, lambda: targets.twister(0.5, 0.85, 0.5, 300, comm=MPI.COMM_SELF)),
    ("paraboloid", {"a": 0.7, "rho_max": 0.9},
     lambda: targets.paraboloid(0.7, 0.9, 300, comm=MPI.COMM_SELF)),
    ("sphere_cap", {"radius": 1.5, "s_max": 1.2},
     lambda: targets.sphere_cap(1.5, 1.2, 300, comm=MPI.COMM_SELF)),
])
def test_analytic_map_is_the_named_target(kind, params, named):
    # the same reference nodes mapped by both: identical positions (the same formula, to
    # round-off), and the reference domain of the same size
    t = named()
    dom, R = targets.analytic_map(kind, params, 0.85, 0.5)
    assert np.allclose(R(t.X), t.mesh.geometry.x, atol=1e-14)
    assert type(dom) is type(t.reference)


def test_sphere_cap_map_lies_on_its_sphere_and_keeps_geodesic_radius():
    X = np.random.default_rng(0).uniform(-1, 1, (500, 2))
    P = targets.sphere_cap_map(1.5, 2.0)(X)
    assert np.allclose(np.linalg.norm(P - [0, 0, 1.5], axis=1), 1.5, atol=1e-14)
    # the polar angle from the pole times R is the geodesic radius |X|
    ang = np.arccos(np.clip((1.5 - P[:, 2]) / 1.5, -1, 1))
    assert np.allclose(1.5 * ang, np.hypot(*X.T), atol=1e-12)


def test_bad_analytic_targets_are_refused():
    with pytest.raises(targets.TargetError, match="no analytic target"):
        targets.analytic_map("torus", {})
    with pytest.raises(targets.TargetError, match="π R"):
        targets.analytic_map("sphere_cap", {"radius": 1.0, "s_max": 3.5})
    assert math.isclose(targets.cone_semi_angle(0.85, 0.5), math.asin(0.85 ** 1.5))


def test_a_target_carries_the_sheet_of_its_mesh():
    from fem_morph import meshing

    t = targets.paraboloid(0.7, 0.9, 300, hole=0.2, comm=MPI.COMM_SELF)
    assert t.sheet.mesh is t.mesh and t.mesh.geometry.dim == 3
    assert t.sheet.domain == t.reference == meshing.Annulus(0.2, 0.9)
    assert set(t.sheet.facet_tags.values) == {1, 2} and t.sheet.h > 0  # outer 1, hole 2
    # a target of a mesh from elsewhere: its sheet tags every exterior facet 1
    bare = targets.Target(t.mesh, "bare")
    assert bare.sheet.domain is None and bare.sheet.h is None
    assert set(bare.sheet.facet_tags.values) == {1}
    assert sorted(bare.sheet.facet_tags.indices) == sorted(t.sheet.facet_tags.indices)
    with pytest.raises(targets.TargetError, match="its own mesh"):
        targets.Target(t.mesh, "other", sheet=meshing.disk(1.0, n_triangles=50,
                                                           comm=MPI.COMM_SELF))


def test_targets_lie_on_their_surfaces():
    """Each named target's nodes satisfy the surface's own equation, evaluated here from the
    closed forms rather than through the target's map: the cone ρ = Λ|X|, ρ/(−z) = tan β with
    β = arcsin Λ^(1+ν), φ = Θ (the azimuthal disk at λ = Λ, Sec 7.1); the paraboloid
    z = aρ²/2, ρ ≤ ρ_max; the sphere cap |P − R e_z| = R at geodesic radius |X| = R·angle from
    the pole. Round-off only (1e-12: coordinates O(1))."""
    L, nu = 0.85, 0.5
    c = targets.cone(L, nu, 300, comm=MPI.COMM_SELF)
    P, X = c.mesh.geometry.x, c.X
    rho, R = np.hypot(P[:, 0], P[:, 1]), np.hypot(X[:, 0], X[:, 1])
    beta = math.asin(L ** (1 + nu))
    np.testing.assert_allclose(rho, L * R, atol=1e-12)
    np.testing.assert_allclose(rho * math.cos(beta), -P[:, 2] * math.sin(beta), atol=1e-12)
    on = R > 1e-9                                                     # φ = Θ off the apex
    d_phi = np.arctan2(P[on, 1], P[on, 0]) - np.arctan2(X[on, 1], X[on, 0])
    assert np.abs(np.angle(np.exp(1j * d_phi))).max() < 1e-12

    p = targets.paraboloid(0.7, 0.9, 300, comm=MPI.COMM_SELF).mesh.geometry.x
    rho = np.hypot(p[:, 0], p[:, 1])
    np.testing.assert_allclose(p[:, 2], 0.35 * rho**2, atol=1e-12)
    assert rho.max() <= 0.9 + 1e-12 and rho.max() > 0.85

    s = targets.sphere_cap(1.5, 1.2, 300, comm=MPI.COMM_SELF)
    q = s.mesh.geometry.x
    np.testing.assert_allclose(np.linalg.norm(q - [0, 0, 1.5], axis=1), 1.5, atol=1e-12)
    polar = np.arctan2(np.hypot(q[:, 0], q[:, 1]), 1.5 - q[:, 2])  # angle from the pole
    np.testing.assert_allclose(1.5 * polar, np.hypot(s.X[:, 0], s.X[:, 1]), atol=1e-12)
