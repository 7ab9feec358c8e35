"""Tests of fem_morph.directors: each named director against its geometric definition, UFL
against numpy at mesh nodes, refusals where undefined, and clear errors on bad names/data."""
import math

import dolfinx
import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fem_morph import compat, directors as dr


def line_angle_diff(a, b):
    """Difference of two director angles as line fields (ψ ≡ ψ + π), in (−π/2, π/2]."""
    return np.angle(np.exp(2j * (np.asarray(a) - np.asarray(b)))) / 2


@pytest.fixture(scope="module")
def points():
    """Random points in the annulus 0.1 < r < 2 (away from every director's defect)."""
    rng = np.random.default_rng(7)
    r = rng.uniform(0.1, 2.0, 300)
    t = rng.uniform(-math.pi, math.pi, 300)
    return np.column_stack([r * np.cos(t), r * np.sin(t)])


def test_azimuthal_is_perpendicular_to_the_radius(points):
    psi = dr.azimuthal().psi(points)
    n = np.column_stack([np.cos(psi), np.sin(psi)])
    e_r = points / np.linalg.norm(points, axis=1)[:, None]
    assert np.max(np.abs(np.sum(n * e_r, 1))) < 1e-14  # n ⊥ e_r, to round-off
    # and it is θ + π/2 (the line field, independent of atan2's branch)
    theta = np.arctan2(points[:, 1], points[:, 0])
    assert np.max(np.abs(line_angle_diff(psi, theta + math.pi / 2))) < 1e-14


def test_radial_is_along_the_radius(points):
    n = dr.radial().director(points)
    e_r = points / np.linalg.norm(points, axis=1)[:, None]
    assert np.max(np.abs(n[:, 0] * e_r[:, 1] - n[:, 1] * e_r[:, 0])) < 1e-14  # n × e_r = 0


@pytest.mark.parametrize("alpha0", [math.pi / 4, 0.3, -1.1])
def test_log_spiral_makes_constant_angle_with_radius(points, alpha0):
    n = dr.log_spiral(alpha0).director(points)
    e_r = points / np.linalg.norm(points, axis=1)[:, None]
    cos_a = np.sum(n * e_r, 1)
    sin_a = e_r[:, 0] * n[:, 1] - e_r[:, 1] * n[:, 0]  # anticlockwise angle from e_r to n
    assert np.max(np.abs(line_angle_diff(np.arctan2(sin_a, cos_a), alpha0))) < 1e-13


def test_cosine_director_definition_and_y_invariance(points):
    b, c = 0.785, 6.0
    d = dr.cosine(b, c)
    assert np.allclose(d.psi(points), b * np.cos(c * points[:, 0]), rtol=0, atol=1e-15)
    shifted = points + [0.0, 3.7]
    assert np.array_equal(d.psi(points), d.psi(shifted))
    assert d.zero_modes == ("ty",)


def test_uniform_is_constant_everywhere_incl_origin(points):
    d = dr.uniform(0.3)
    xy = np.vstack([points, [[0.0, 0.0]], [[1e6, -1e6]]])
    assert np.array_equal(d.psi(xy), np.full(len(xy), 0.3))


def test_axisymmetric_alpha_of_r():
    d = dr.axisymmetric(lambda r, lib: 0.5 * r**2, r_max=1.5)
    xy = np.array([[0.5, 0.0], [0.0, 1.0], [-1.2, 0.3]])
    r = np.hypot(xy[:, 0], xy[:, 1])
    want = np.arctan2(xy[:, 1], xy[:, 0]) + 0.5 * r**2
    assert np.max(np.abs(line_angle_diff(d.psi(xy), want))) < 1e-14


def test_by_name_builds_the_named_directors(points):
    assert dr.by_name("cosine", b=1.0, c=2.0).params == {"b": 1.0, "c": 2.0}
    for name in ("uniform", "azimuthal", "radial", "log_spiral", "cosine"):
        d = dr.by_name(name)
        assert d.name == name
        assert np.all(np.isfinite(d.psi(points)))


# ----------------------------------------------------------------------------- UFL = numpy


@pytest.fixture(scope="module")
def node_space():
    """CG2 space on a mesh of [0.2, 1.7] × [−1.3, 0.9] (no origin; crosses θ = 0, not the
    negative x axis where atan2 jumps by 2π, which is harmless but not what is tested here)."""
    mesh = dolfinx.mesh.create_rectangle(MPI.COMM_WORLD, [[0.2, -1.3], [1.7, 0.9]], [4, 5])
    return compat.function_space(mesh, "CG", 2)


@pytest.mark.mpi
@pytest.mark.parametrize("director", [
    dr.azimuthal(), dr.radial(), dr.log_spiral(0.4), dr.cosine(math.pi / 4, 6.0), dr.uniform(0.2),
    dr.axisymmetric(lambda r, lib: 0.3 * lib.sin(2 * r), name="sin-alpha")],
    ids=lambda d: d.name)
def test_psi_ufl_agrees_with_numpy_at_nodes(node_space, director):
    V = node_space
    x = ufl.SpatialCoordinate(V.mesh)
    zero = dolfinx.fem.Constant(V.mesh, 0.0)  # gives a constant ψ (uniform) a domain
    expr = dolfinx.fem.Expression(director.psi_ufl(x) + zero, V.element.interpolation_points())
    f = dolfinx.fem.Function(V)
    f.interpolate(expr)  # CG2 interpolation: nodal values of the UFL expression itself
    xy = V.tabulate_dof_coordinates()[:, :2]
    err = np.max(np.abs(line_angle_diff(f.x.array, director.psi(xy))), initial=0.0)
    assert V.mesh.comm.allreduce(err, op=MPI.MAX) < 1e-13  # C libm vs numpy: round-off


def test_numpy_only_alpha_has_no_ufl_form():
    d = dr.axisymmetric(lambda r: np.sin(r), name="np-only")
    assert d.psi([[1.0, 0.0]])[0] == pytest.approx(math.sin(1.0), abs=1e-15)
    with pytest.raises(dr.DirectorDomainError, match="only as a numpy callable"):
        d.psi_ufl(ufl.as_vector([1.0, 2.0]))


# ----------------------------------------------------------------------------- refusals


def test_azimuthal_at_origin_raises_and_says_where():
    with pytest.raises(dr.DirectorDomainError) as e:
        dr.azimuthal().psi([[0.5, 0.5], [0.0, 0.0], [1.0, 0.0]])
    msg = str(e.value)
    assert "azimuthal" in msg and "1 of 3 points" in msg
    assert "(0, 0)" in msg and "r = 0" in msg and "0 < r" in msg


def test_axisymmetric_beyond_r_max_raises_and_says_where():
    d = dr.axisymmetric(lambda r, lib: 0 * r, r_max=0.8, name="capped")
    assert np.isfinite(d.psi([[0.8, 0.0]])[0])  # r = r_max itself is allowed
    with pytest.raises(dr.DirectorDomainError) as e:
        d.psi([[0.5, 0.0], [1.0, 0.0], [0.0, -1.2]])
    msg = str(e.value)
    assert "capped" in msg and "2 of 3 points" in msg and "r_max = 0.8" in msg
    assert "(1, 0)" in msg and "r = 1 to 1.2" in msg


def test_check_refuses_non_finite_positions():
    with pytest.raises(dr.DirectorDomainError, match="1 of 2 points"):
        dr.uniform().check([[0.0, 0.0], [np.nan, 1.0]])


def test_unknown_name_lists_known_names():
    with pytest.raises(dr.DirectorDomainError) as e:
        dr.by_name("nope")
    msg = str(e.value)
    assert "'nope'" in msg
    for name in ("uniform", "azimuthal", "radial", "log_spiral", "cosine"):
        assert name in msg


def test_bad_parameters_are_named():
    with pytest.raises(dr.DirectorDomainError, match="cosine.*bad parameters.*wavelength"):
        dr.by_name("cosine", wavelength=2.0)


def test_from_cells_refuses_nan_and_names_cell():
    with pytest.raises(dr.DirectorDomainError) as e:
        dr.from_cells([0.1, 0.2, np.nan, np.inf])
    assert "2 non-finite" in str(e.value) and "cell 2" in str(e.value)


def test_from_cells_is_cell_data_not_a_position_field():
    d = dr.from_cells(np.array([[0.1, 0.2], [0.3, 0.4]]))
    assert np.array_equal(d.cell_values, [0.1, 0.2, 0.3, 0.4])
    with pytest.raises(dr.DirectorDomainError, match="per-cell"):
        d.psi([[0.0, 0.0]])
    with pytest.raises(dr.DirectorDomainError, match="per-cell"):
        d.psi_ufl(ufl.as_vector([0.0, 0.0]))
