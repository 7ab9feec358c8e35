"""Tests of fem_morph.meshing: areas against the analytic ones (with the polygonal-boundary error
accounted for), triangle counts, boundary tags, quality, refusals of bad triangles, the boundary
distance functions, and (MPI) distributed meshes and the flat → surface mapping."""
import dataclasses
import logging
import math

import dolfinx
import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fem_morph import compat, meshing

N_TRI = 400  # small meshes: each builds in ~0.03 s


def area(mesh):
    form = compat.form(dolfinx.fem.Constant(mesh, 1.0) * ufl.dx(domain=mesh))
    return mesh.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)


def boundary_edges(mesh):
    """Endpoints (n, 2, gdim) of the locally owned exterior facets."""
    mesh.topology.create_connectivity(1, 2)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    facets = facets[facets < mesh.topology.index_map(1).size_local]
    g = dolfinx.cpp.mesh.entities_to_geometry(mesh._mesh, 1, facets, False)
    return facets, mesh.geometry.x[g][:, :, : mesh.geometry.dim]


def circle_segments(edges, radius):
    """Area between chords (edges with both ends on a circle of ``radius``) and the arcs."""
    L = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    theta = 2 * np.arcsin(np.minimum(L / (2 * radius), 1.0))
    return 0.5 * radius**2 * (theta - np.sin(theta))


def chord_deficit_bound(edges, rho_min):
    """Upper bound Σ L³/(12 ρ_min) (×1.1 for the higher-order terms) of the area between the
    boundary edges and a convex boundary curve of curvature radius ≥ ρ_min: the polygonal
    approximation's O(h²) area error."""
    L = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    return 1.1 * float(np.sum(L**3)) / (12 * rho_min)


def n_cells(mesh):
    return mesh.topology.index_map(2).size_global


# ----------------------------------------------------------------------------- areas


def test_disk_area_is_pi_r2_up_to_the_circular_segments():
    mesh = meshing.disk(1.3, n_triangles=N_TRI).mesh
    _, edges = boundary_edges(mesh)
    # boundary nodes lie on the circle: mesh area + Σ segments is the disk, to round-off
    assert area(mesh) + circle_segments(edges, 1.3).sum() == pytest.approx(math.pi * 1.3**2,
                                                                         rel=1e-12)
    assert 0 < math.pi * 1.3**2 - area(mesh) <= chord_deficit_bound(edges, 1.3)


def test_annulus_area_and_inner_outer_tags():
    r_in, r_out = 0.35, 1.0
    sheet = meshing.annulus(r_in, r_out, n_triangles=N_TRI)
    mesh = sheet.mesh
    facets, edges = boundary_edges(mesh)
    tags = dict(zip(sheet.facet_tags.indices, sheet.facet_tags.values))
    tag = np.array([tags.get(f, 0) for f in facets])
    assert set(tag) == {1, 2}  # every boundary facet tagged, outer 1, inner 2
    mid_r = np.linalg.norm(edges.mean(axis=1), axis=1)
    L = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    # a chord's midpoint lies inside its circle by the sagitta ≈ L²/(8 r)
    assert np.allclose(mid_r[tag == 2], r_in, atol=np.max(L) ** 2 / (8 * r_in) * 1.1)
    assert np.allclose(mid_r[tag == 1], r_out, atol=np.max(L) ** 2 / (8 * r_out) * 1.1)
    # outer chords cut off segments; inner chords add the hole's segments back
    exact = math.pi * (r_out**2 - r_in**2)
    got = area(mesh) + circle_segments(edges[tag == 1], r_out).sum() \
        - circle_segments(edges[tag == 2], r_in).sum()
    assert got == pytest.approx(exact, rel=1e-12)
    # ∫ ds over tag 1 / tag 2 are the polygon perimeters ≤ 2π r (chords are shorter than arcs)
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=sheet.facet_tags)
    one = dolfinx.fem.Constant(mesh, 1.0)
    for t, r in ((1, r_out), (2, r_in)):
        per = dolfinx.fem.assemble_scalar(compat.form(one * ds(t)))
        assert 0.99 * 2 * math.pi * r < per < 2 * math.pi * r  # N ≥ 20 chords: > 0.99 of arc


@pytest.mark.parametrize("a,b", [(1.5, 0.6), (0.5, 1.2)])
def test_ellipse_area_pi_a_b_within_polygonal_error(a, b):
    mesh = meshing.ellipse(a, b, n_triangles=N_TRI).mesh
    _, edges = boundary_edges(mesh)
    deficit = math.pi * a * b - area(mesh)
    rho_min = min(a, b) ** 2 / max(a, b)  # smallest curvature radius of an ellipse
    assert 0 < deficit <= chord_deficit_bound(edges, rho_min)
    xmax = mesh.comm.allreduce(np.abs(mesh.geometry.x[:, 0]).max(), op=MPI.MAX)
    ymax = mesh.comm.allreduce(np.abs(mesh.geometry.x[:, 1]).max(), op=MPI.MAX)
    # the semi-axis a is along x whichever is longer: the extreme nodes are within the sagitta
    # (L/2)²/(2ρ) of the extreme points (ρ = curvature radius there; ×2 because the curvature
    # grows away from the end of the longer axis, so the osculating circle under-estimates)
    Lmax = np.max(np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1))
    assert a - (Lmax / 2) ** 2 / (b**2 / a) <= xmax <= a * (1 + 1e-12)
    assert b - (Lmax / 2) ** 2 / (a**2 / b) <= ymax <= b * (1 + 1e-12)


def test_rectangle_and_polygon_areas_exact():
    assert area(meshing.rectangle(2.0, 0.7, n_triangles=N_TRI).mesh) == pytest.approx(1.4,
                                                                                   rel=1e-12)
    # an L-shaped (non-convex) polygon given clockwise: area 3
    L_shape = [(0, 0), (0, 2), (1, 2), (1, 1), (2, 1), (2, 0)]
    assert area(meshing.polygon(L_shape, n_triangles=N_TRI).mesh) == pytest.approx(3.0,
                                                                                rel=1e-12)


def test_pill_area_within_polygonal_error():
    mesh = meshing.pill(n_triangles=N_TRI).mesh  # the paper's: length 4, height 2
    _, edges = boundary_edges(mesh)
    exact = 2 * 2 + math.pi  # rectangle 2 × 2 plus two half disks of radius 1
    deficit = exact - area(mesh)
    assert 0 <= deficit <= chord_deficit_bound(edges, 1.0)
    assert deficit > 0  # the caps are curved


# ----------------------------------------------------------------------------- counts, tags, quality


@pytest.mark.parametrize("build", [
    lambda n: meshing.disk(1.0, n_triangles=n),
    lambda n: meshing.annulus(0.3, 1.0, n_triangles=n),
    lambda n: meshing.ellipse(1.0, 0.5, n_triangles=n),
    lambda n: meshing.rectangle(2.0, 1.0, n_triangles=n),
    lambda n: meshing.pill(n_triangles=n),
    lambda n: meshing.polygon([(0, 0), (2, 0), (1.5, 1), (0.2, 1.3)], n_triangles=n),
], ids=["disk", "annulus", "ellipse", "rectangle", "pill", "polygon"])
@pytest.mark.parametrize("n", [300, 1200])
def test_count_tags_quality(build, n):
    sheet = build(n)
    mesh = sheet.mesh
    assert abs(n_cells(mesh) / n - 1) <= 0.15
    assert 1 in set(sheet.facet_tags.values)
    facets, _ = boundary_edges(mesh)
    assert set(facets) <= set(sheet.facet_tags.indices)  # all of the boundary is tagged
    q = meshing.check_mesh(mesh)
    assert q["n_cells"] == n_cells(mesh)
    assert q["min_angle_deg"] > 25 and q["n_inverted"] == 0
    assert 1 <= q["max_aspect"] < 3


def test_sizing_by_h():
    sheet = meshing.rectangle(2.0, 1.0, h=0.1)
    assert sheet.h == 0.1
    mesh = sheet.mesh
    _, edges = boundary_edges(mesh)
    L = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    assert L.max() <= 0.1 * (1 + 1e-9) and L.min() >= 0.5 * 0.1
    # n ≈ 4 A / (√3 h²) for near-equilateral triangles (of sizes between 0.7 h and h)
    n_eq = 4 * 2.0 / (math.sqrt(3) * 0.1**2)
    assert n_eq * 0.9 < n_cells(mesh) < n_eq / 0.7**2


def test_disk_has_node_at_centre():
    mesh = meshing.disk(1.0, n_triangles=200).mesh
    d = mesh.comm.allreduce(np.hypot(*mesh.geometry.x[:, :2].T).min(), op=MPI.MIN)
    assert d == 0.0


def test_bad_sizes_and_shapes_are_refused():
    with pytest.raises(meshing.MeshQualityError, match="exactly one"):
        meshing.disk(1.0)
    with pytest.raises(meshing.MeshQualityError, match="n_triangles must be"):
        meshing.disk(1.0, n_triangles=1)
    with pytest.raises(meshing.MeshQualityError, match="r_in < r_out"):
        meshing.annulus(1.0, 0.5, n_triangles=100)
    with pytest.raises(meshing.MeshQualityError, match="length > height"):
        meshing.pill(2.0, 3.0, n_triangles=100)
    with pytest.raises(meshing.MeshQualityError, match="zero area"):
        meshing.Polygon([(0, 0), (1, 1), (2, 2)])
    with pytest.raises(meshing.MeshQualityError, match="≥ 3 vertices"):
        meshing.Polygon([(0, 0), (1, 1)])


@pytest.mark.parametrize("center", [(0.0, 0.0), (0.3, -0.2)])
def test_graded_mesh_follows_its_edge_length(center):
    """A Grading(ratio, radius) about ``center``: the edge length h (ratio + (1 − ratio) min(1,
    |X − c|/radius)). Each cell's equilateral edge √(4A/√3) against that function at its
    centroid must average 1 near the centre (|X − c| < 0.1) and far from it (> 0.6) within 10 %
    (Frontal-Delaunay triangles are near-equilateral, not exactly of the asked size: measured
    0.98–1.01 on 3k cells of this grading, 0.98–1.00 uniform), the count within the 10 % of
    the request (the correcting remesh), and the sheet keeps its grading."""
    g = meshing.Grading(0.5, 0.5, center=center)
    sheet = meshing.mesh_domain(meshing.Disk(1.0), n_triangles=3000, grading=g)
    assert sheet.grading == g
    mesh = sheet.mesh
    assert abs(n_cells(mesh) / 3000 - 1) <= 0.1
    n = compat.owned_cells(mesh)
    P = mesh.geometry.x[compat.cell_geometry_nodes(mesh)[:n]][:, :, :2]
    edge = np.sqrt(4 * np.abs(meshing.signed_areas(P)) / math.sqrt(3))
    d = np.hypot(*(P.mean(axis=1) - np.array(center)).T)
    rel = edge / (sheet.h * (0.5 + 0.5 * np.minimum(1, d / 0.5)))
    for sel in (d < 0.1, d > 0.6):
        s_, k = mesh.comm.allreduce(float(rel[sel].sum())), mesh.comm.allreduce(int(sel.sum()))
        assert k > 0 and abs(s_ / k - 1) < 0.1, (center, s_ / k)


def test_bad_gradings_are_refused():
    for ratio, radius, center, match in [(0.0, 0.5, (0, 0), "ratio"), (1.5, 0.5, (0, 0), "ratio"),
                                         (0.5, -1.0, (0, 0), "radius"),
                                         (0.5, 0.5, (0, math.nan), "centre")]:
        with pytest.raises(meshing.MeshQualityError, match=match):
            meshing.Grading(ratio, radius, center)


# ----------------------------------------------------------------------------- sheets


def test_constructors_return_a_sheet_of_mesh_domain_tags_and_h():
    sheet = meshing.annulus(0.3, 1.0, n_triangles=N_TRI)
    assert isinstance(sheet, meshing.Sheet) and isinstance(sheet.mesh, dolfinx.mesh.Mesh)
    assert sheet.domain == meshing.Annulus(0.3, 1.0)
    ft = sheet.facet_tags
    assert ft.dim == 1 and set(ft.values) == {1, 2}
    # h: the edge length it was meshed with (after the count's correcting remesh): no boundary
    # edge is longer (gmsh's largest size), none shorter than half of it
    _, edges = boundary_edges(sheet.mesh)
    L = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    assert L.max() <= sheet.h * (1 + 1e-9) and L.min() >= 0.5 * sheet.h
    # the mesh's comm, geometry and topology, read through the sheet
    assert MPI.Comm.Compare(sheet.comm, sheet.mesh.comm) == MPI.IDENT
    assert sheet.topology.dim == 2
    assert compat.owned_cells(sheet) == compat.owned_cells(sheet.mesh)
    assert np.shares_memory(sheet.geometry.x, sheet.mesh.geometry.x)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sheet.h = 1.0
    for name in ("facet_tags", "domain", "h"):  # nothing stored on the dolfinx mesh
        assert name not in vars(sheet.mesh)


@pytest.mark.mpi
def test_a_bare_mesh_is_a_sheet_with_its_exterior_facets_tagged_1(comm):
    mesh = dolfinx.mesh.create_unit_square(comm, 6, 5)
    sheet = meshing.as_sheet(mesh)
    assert sheet.mesh is mesh and sheet.domain is None and sheet.h is None
    assert meshing.as_sheet(sheet) is sheet
    facets, _ = boundary_edges(mesh)
    tags = dict(zip(sheet.facet_tags.indices, sheet.facet_tags.values))
    assert {tags.get(f) for f in facets} <= {1} and set(tags.values()) <= {1}
    mesh.topology.create_connectivity(1, 2)
    assert sorted(tags) == sorted(dolfinx.mesh.exterior_facet_indices(mesh.topology))
    # ∫ ds(1) is the perimeter of the unit square, on any number of ranks
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=sheet.facet_tags)
    per = dolfinx.fem.assemble_scalar(compat.form(dolfinx.fem.Constant(mesh, 1.0) * ds(1)))
    assert comm.allreduce(per, op=MPI.SUM) == pytest.approx(4.0, rel=1e-12)
    with pytest.raises(meshing.MeshQualityError, match="Sheet or a dolfinx mesh"):
        meshing.as_sheet((np.zeros((3, 2)), np.array([[0, 1, 2]])))


# ----------------------------------------------------------------------------- refusals


def test_check_triangles_names_the_degenerate_one():
    P = np.array([[[0, 0], [1, 0], [0, 1]],
                  [[0, 0], [1, 1], [2, 2]],          # collinear: zero area
                  [[0, 0], [1, 0], [1, 1]]], float)
    with pytest.raises(meshing.MeshQualityError) as e:
        meshing.check_triangles(P)
    assert "1 degenerate" in str(e.value) and "cell 1" in str(e.value)
    # a repeated vertex, in 3D
    P3 = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 1], [0, 0, 1], [1, 2, 3]]], float)
    with pytest.raises(meshing.MeshQualityError, match="cell 1"):
        meshing.check_triangles(P3)


def test_check_triangles_refuses_an_inverted_one_when_orientation_given():
    P = np.array([[[0, 0], [1, 0], [0, 1]],
                  [[1, 0], [1, 1], [2, 0]],          # clockwise
                  [[0, 0], [1, 0], [1, 1]]], float)
    assert meshing.check_triangles(P) is None            # no orientation asked: fine
    cw = P[1:2]
    assert meshing.check_triangles(cw, orientation=-1) is None      # clockwise, as asked
    assert meshing.check_triangles(-cw, orientation=-1) is None     # a half turn keeps it cw
    with pytest.raises(meshing.MeshQualityError, match="1 inverted"):
        meshing.check_triangles(cw, orientation=+1)
    mirrored = cw * [-1.0, 1.0]                                     # x → −x: anticlockwise
    assert meshing.check_triangles(mirrored, orientation=+1) is None
    with pytest.raises(meshing.MeshQualityError, match="1 inverted"):
        meshing.check_triangles(mirrored, orientation=-1)
    with pytest.raises(meshing.MeshQualityError) as e:
        meshing.check_triangles(P, orientation=+1)
    assert "1 inverted" in str(e.value) and "cell 1" in str(e.value)


def test_check_mesh_refuses_a_collapsed_mesh():
    mesh = meshing.rectangle(1.0, 1.0, n_triangles=100).mesh
    mesh.geometry.x[:, 1] = 0.0  # every triangle flattened onto the x axis
    with pytest.raises(meshing.MeshQualityError, match="degenerate"):
        meshing.check_mesh(mesh)


def test_check_mesh_refuses_a_folded_mesh():
    mesh = meshing.rectangle(1.0, 1.0, n_triangles=100).mesh
    x = mesh.geometry.x
    # push one interior node far across its neighbours: its triangles invert
    interior = np.flatnonzero(np.max(np.abs(x[:, :2]), axis=1) < 0.3)
    x[interior[0], 0] += 2.0
    with pytest.raises(meshing.MeshQualityError, match="inverted"):
        meshing.check_mesh(mesh)


# ----------------------------------------------------------------------------- distances


DOMAINS = [meshing.Disk(1.2), meshing.Annulus(0.3, 1.0), meshing.Ellipse(1.5, 0.7),
           meshing.Rectangle(2.0, 1.0), meshing.Pill(4.0, 2.0),
           meshing.Polygon([(-1, -1), (1.5, -1), (1.2, 1), (-1, 0.8)])]


@pytest.fixture(scope="module")
def probe_space():
    """CG2 nodes on [−3, 3] × [−2, 2]: points inside, on and outside every domain above."""
    mesh = dolfinx.mesh.create_rectangle(MPI.COMM_WORLD, [[-3, -2], [3, 2]], [12, 8])
    return compat.function_space(mesh, "CG", 2)


@pytest.mark.parametrize("domain", DOMAINS, ids=lambda d: type(d).__name__)
def test_distance_ufl_agrees_with_numpy(probe_space, domain):
    V = probe_space
    x = ufl.SpatialCoordinate(V.mesh)
    f = dolfinx.fem.Function(V)
    f.interpolate(dolfinx.fem.Expression(domain.distance_ufl(x), V.element.interpolation_points()))
    xy = V.tabulate_dof_coordinates()[:, :2]
    # the ellipse's first-order (Sampson) distance is 0/0 at its centre: compare elsewhere
    keep = np.hypot(xy[:, 0], xy[:, 1]) > 1e-9 if isinstance(domain, meshing.Ellipse) else ...
    err = np.max(np.abs(f.x.array[keep] - domain.distance(xy[keep])), initial=0.0)
    # same formula, except that UFL regularises sqrt at 0 as sqrt(q + ε²) − ε (ε =
    # meshing._EPS = 1e-9, for a finite derivative), which shifts it by at most ε
    assert V.mesh.comm.allreduce(err, op=MPI.MAX) < meshing._EPS + 1e-13


@pytest.mark.parametrize("build", [
    lambda: meshing.disk(1.2, n_triangles=300), lambda: meshing.ellipse(1.5, 0.7, n_triangles=300),
    lambda: meshing.rectangle(2.0, 1.0, n_triangles=300), lambda: meshing.pill(n_triangles=300),
    lambda: meshing.polygon([(-1, -1), (1.5, -1), (1.2, 1), (-1, 0.8)], n_triangles=300)],
    ids=["disk", "ellipse", "rectangle", "pill", "polygon"])
def test_distance_is_zero_on_boundary_nodes_and_negative_inside(build):
    sheet = build()
    _, edges = boundary_edges(sheet.mesh)
    bnodes = edges.reshape(-1, 2)
    # gmsh places boundary nodes on the exact curves (to its geometric tolerance ~1e-12)
    assert np.max(np.abs(sheet.domain.distance(bnodes))) < 1e-9
    inside = sheet.mesh.geometry.x[:, :2]
    assert np.all(sheet.domain.distance(inside) < 1e-9)


def test_annulus_inner_distance_zero_on_inner_boundary():
    sheet = meshing.annulus(0.3, 1.0, n_triangles=300)
    facets, edges = boundary_edges(sheet.mesh)
    tags = dict(zip(sheet.facet_tags.indices, sheet.facet_tags.values))
    inner = edges[np.array([tags[f] == 2 for f in facets])].reshape(-1, 2)
    outer = edges[np.array([tags[f] == 1 for f in facets])].reshape(-1, 2)
    assert np.max(np.abs(sheet.domain.distance_inner(inner))) < 1e-9
    assert np.max(np.abs(sheet.domain.distance(outer))) < 1e-9


def test_pill_distance_at_known_points():
    pill = meshing.Pill(4.0, 2.0)  # straight part |x| ≤ 1, caps of radius 1 centred at (±1, 0)
    s = math.sqrt(0.5)
    pts = [((0, 0), -1.0), ((2, 0), 0.0), ((3, 0), 1.0), ((-3.5, 0), 1.5), ((0, 1), 0.0),
           ((0.7, -2.5), 1.5), ((1.5, 0), -0.5), ((1 + 2 * s, 2 * s), 1.0), ((0.5, 0.5), -0.5),
           ((-1 - s, -s), 0.0)]
    xy = np.array([p for p, _ in pts], float)
    assert np.allclose(pill.distance(xy), [d for _, d in pts], atol=1e-14)


def test_rectangle_and_polygon_distance_at_known_points():
    rect = meshing.Rectangle(2.0, 1.0)
    assert np.allclose(rect.distance(np.array([[0, 0], [2, 0], [2, 1.5], [0.9, 0.1]])),
                       [-0.5, 1.0, math.sqrt(2), -0.1], atol=1e-14)
    sq = meshing.Polygon([(0, 0), (0, 1), (1, 1), (1, 0)])  # clockwise on purpose
    assert sq.area() == pytest.approx(1.0)
    assert np.allclose(sq.distance(np.array([[0.5, 0.5], [2, 0.5], [2, 2], [0.9, 0.5]])),
                       [-0.5, 1.0, math.sqrt(2), -0.1], atol=1e-14)


# ----------------------------------------------------------------------------- MPI


@pytest.mark.mpi
def test_distributed_disk_cell_count_and_area(comm):
    mesh = meshing.disk(1.0, n_triangles=800).mesh
    local = compat.owned_cells(mesh)
    assert comm.allreduce(local, op=MPI.SUM) == n_cells(mesh)
    assert comm.allreduce(int(local > 0), op=MPI.MIN) == 1  # every rank got a share
    assert abs(n_cells(mesh) / 800 - 1) <= 0.15
    _, edges = boundary_edges(mesh)
    seg = comm.allreduce(float(circle_segments(edges, 1.0).sum()), op=MPI.SUM)
    assert area(mesh) + seg == pytest.approx(math.pi, rel=1e-12)
    q = meshing.check_mesh(mesh)
    assert q["n_cells"] == n_cells(mesh) and q["min_angle_deg"] > 25


@pytest.mark.mpi
def test_flat_gdim3_mesh_mapped_to_paraboloid_cap_has_its_area(comm):
    """R(x, y) = (x, y, a r²) over the disk r ≤ R: area π/(6a²) ((1 + 4a²R²)^{3/2} − 1)."""
    a, R = 0.8, 1.0
    exact = math.pi / (6 * a**2) * ((1 + 4 * a**2 * R**2) ** 1.5 - 1)
    errs = []
    for n in (500, 2000):
        mesh = meshing.mesh_domain(meshing.Disk(R), n_triangles=n, gdim=3).mesh
        assert mesh.geometry.dim == 3
        x = mesh.geometry.x  # owned and ghost nodes: every rank maps its own copy
        x[:, 2] = a * (x[:, 0] ** 2 + x[:, 1] ** 2)
        errs.append((exact - area(mesh)) / exact)
        q = meshing.check_mesh(mesh)  # gdim 3: no orientation test, degenerate check only
        assert "n_inverted" not in q
    # inscribed triangles and chords under-estimate; the error is O(h²): ×4 cells ⇒ ÷4 error
    assert 0 < errs[1] < errs[0] < 0.02
    assert 2.5 < errs[0] / errs[1] < 6


def test_disk_in_metric_is_the_disk():
    # the ellipse mesh mapped back: every node in the closed disk, the boundary on the circle
    # (to the gmsh curve's round-off), area of the disk (chords: −O(h²))
    from mpi4py import MPI

    sheet = meshing.disk_in_metric(0.7, 0.7225, 1.176, n_triangles=800)
    X = sheet.geometry.x[:, :2]
    r = np.hypot(X[:, 0], X[:, 1])
    assert r.max() <= 0.7 + 1e-9
    P = meshing.cell_vertices(sheet)
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    area = MPI.COMM_WORLD.allreduce(float(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()))
    assert abs(area - np.pi * 0.49) < 0.01 * np.pi * 0.49
    assert isinstance(sheet, meshing.Sheet) and sheet.domain == meshing.Disk(0.7)
    assert set(sheet.facet_tags.values) == {1} and sheet.h > 0  # the ellipse's tags, its h (in ā)


def test_fem_morph_leaves_the_root_logger_as_it_was():
    """Importing fem-morph and compiling its forms (compat.form holds the JIT's chatter back
    only while it compiles) leave the root logger's level and filters as the user set them."""
    import os
    import subprocess
    import sys

    code = ("import logging\nroot = logging.getLogger()\nroot.setLevel(logging.DEBUG)\n"
            "from fem_morph import compat, meshing, scenes, shell\n"
            "shell.Shell(meshing.disk(1.0, n_triangles=100), 0.01)\n"
            "print(root.level, len(root.filters), compat.DOLFINX_VERSION)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ), timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[:2] == [str(logging.DEBUG), "0"], out.stdout
