"""Flat domains and their triangle meshes (gmsh → distributed dolfinx mesh), mesh quality.

A *domain* knows its shape: it can build itself in gmsh, and it knows its boundary curve
(distance to it, in numpy and in UFL), which the inverse solver uses to pin a boundary.

    sheet = meshing.disk(1.0, n_triangles=18000)       # a Sheet:
    sheet.mesh                                         # the distributed dolfinx mesh, gdim 2
    sheet.facet_tags                                   # boundary tags (1 = outer, 2 = inner)
    sheet.domain                                       # the Disk it was made from
    sheet.h                                            # the target edge length it was made with

The constructors return a :class:`Sheet`; what takes a flat sheet (``shell.Shell``,
``shell.activate``, ...) takes a Sheet or a bare dolfinx mesh, through :func:`as_sheet`.

Sizes are given by ``h`` (target edge length) or by an approximate triangle count: for
near-equilateral triangles n ≈ 4 A / (√3 h²); one correcting remesh brings the count within
~10 % of the request. A :class:`Grading` makes the edge length grow from a point (e.g. finer
cells at a director defect), the count still the request.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import dolfinx
import gmsh
import numpy as np
import ufl
from mpi4py import MPI
from scipy.spatial import cKDTree

from . import compat
from .errors import InputError


class MeshQualityError(InputError):
    """Degenerate (zero-area) or inverted triangles, or a mesh unusable for another reason."""


# --------------------------------------------------------------------------- domains
@dataclass
class Domain:
    """Base class: a planar region with a closed outer boundary curve."""

    @property
    def symmetries(self) -> tuple:
        """Rigid motions of the plane that map the boundary curve onto itself ("rot": rotation
        about the origin; "tx", "ty": translations)."""
        return ()

    def area(self) -> float:
        raise NotImplementedError

    def build(self, occ) -> int:
        """Add the surface to gmsh's OCC kernel; return its tag."""
        raise NotImplementedError

    def distance(self, xy) -> np.ndarray:
        """Signed distance (negative inside) of points (n, 2) to the outer boundary curve."""
        return self._distance(np.asarray(xy, float)[:, 0], np.asarray(xy, float)[:, 1], np)

    def distance_ufl(self, u):
        """The same signed distance as a UFL expression of a position vector ``u``."""
        return self._distance(u[0], u[1], ufl)

    def _distance(self, x, y, lib):
        raise NotImplementedError


def _max0(a, lib):
    return ufl.max_value(a, 0.0) if lib is ufl else np.maximum(a, 0.0)


_EPS = 1e-9  # regularises the UFL sqrt at 0, whose derivative is NaN there (a node inside a
             # corner region or on a polygon edge); shifts UFL distances by at most _EPS


def _norm(q, lib):
    """sqrt(q) for q ≥ 0; in UFL sqrt(q + ε²) − ε, whose derivative is finite at q = 0."""
    return ufl.sqrt(q + _EPS**2) - _EPS if lib is ufl else np.sqrt(q)


@dataclass
class Disk(Domain):
    radius: float = 1.0
    center: tuple = (0.0, 0.0)

    @property
    def symmetries(self):
        return ("rot",) if tuple(self.center) == (0.0, 0.0) else ()

    def area(self):
        return math.pi * self.radius**2

    def build(self, occ):
        return occ.addDisk(self.center[0], self.center[1], 0, self.radius, self.radius)

    def _distance(self, x, y, lib):
        return lib.sqrt((x - self.center[0]) ** 2 + (y - self.center[1]) ** 2) - self.radius


@dataclass
class Annulus(Domain):
    r_in: float = 0.1
    r_out: float = 1.0

    @property
    def symmetries(self):
        return ("rot",)

    def area(self):
        return math.pi * (self.r_out**2 - self.r_in**2)

    def build(self, occ):
        outer = occ.addDisk(0, 0, 0, self.r_out, self.r_out)
        inner = occ.addDisk(0, 0, 0, self.r_in, self.r_in)
        out, _ = occ.cut([(2, outer)], [(2, inner)])
        return out[0][1]

    def _distance(self, x, y, lib):
        return lib.sqrt(x**2 + y**2) - self.r_out

    def distance_inner(self, xy):
        xy = np.asarray(xy, float)
        return self.r_in - np.hypot(xy[:, 0], xy[:, 1])


@dataclass
class Ellipse(Domain):
    a: float = 1.0  # semi-axis along x
    b: float = 0.5  # semi-axis along y

    def area(self):
        return math.pi * self.a * self.b

    def build(self, occ):
        if self.a >= self.b:
            return occ.addDisk(0, 0, 0, self.a, self.b)
        s = occ.addDisk(0, 0, 0, self.b, self.a)
        occ.rotate([(2, s)], 0, 0, 0, 0, 0, 1, math.pi / 2)
        return s

    def _distance(self, x, y, lib):
        # First-order (Sampson) distance: exact on the curve, with unit gradient there.
        f = (x / self.a) ** 2 + (y / self.b) ** 2 - 1
        g = 2 * lib.sqrt((x / self.a**2) ** 2 + (y / self.b**2) ** 2)
        return f / g


@dataclass
class Rectangle(Domain):
    length: float = 2.0  # along x
    height: float = 1.0  # along y

    def area(self):
        return self.length * self.height

    def build(self, occ):
        return occ.addRectangle(-self.length / 2, -self.height / 2, 0, self.length, self.height)

    def _distance(self, x, y, lib):
        dx = abs(x) - self.length / 2
        dy = abs(y) - self.height / 2
        outside = _norm(_max0(dx, lib) ** 2 + _max0(dy, lib) ** 2, lib)
        inside = ufl.min_value(ufl.max_value(dx, dy), 0.0) if lib is ufl else \
            np.minimum(np.maximum(dx, dy), 0.0)
        return outside + inside


@dataclass
class Pill(Domain):
    """A stadium along x: total length ``length``, height ``height`` (the paper's: 4 and 2)."""

    length: float = 4.0
    height: float = 2.0

    def area(self):
        r = self.height / 2
        return (self.length - self.height) * self.height + math.pi * r**2

    def build(self, occ):
        r, c = self.height / 2, (self.length - self.height) / 2
        rect = occ.addRectangle(-c, -r, 0, 2 * c, 2 * r)
        d1, d2 = occ.addDisk(-c, 0, 0, r, r), occ.addDisk(c, 0, 0, r, r)
        out, _ = occ.fuse([(2, rect)], [(2, d1), (2, d2)])
        occ.synchronize()
        return out[0][1]

    def _distance(self, x, y, lib):
        c = (self.length - self.height) / 2
        return _norm(_max0(abs(x) - c, lib) ** 2 + y**2, lib) - self.height / 2


@dataclass
class Polygon(Domain):
    vertices: list = field(default_factory=lambda: [(0, 0), (1, 0), (0, 1)])

    def __post_init__(self):
        v = np.asarray(self.vertices, float)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
            raise MeshQualityError(f"a polygon needs ≥ 3 vertices (x, y); got {self.vertices!r}")
        signed = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
        if abs(signed) < 1e-14:
            raise MeshQualityError("polygon has zero area")
        self._v = v if signed > 0 else v[::-1]

    def area(self):
        v = self._v
        return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))

    def build(self, occ):
        pts = [occ.addPoint(p[0], p[1], 0) for p in self._v]
        lines = [occ.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
        return occ.addPlaneSurface([occ.addCurveLoop(lines)])

    def _distance(self, x, y, lib):
        # Unsigned distance to the nearest edge, signed by the inside test of a convex polygon
        # (max of edge half-plane functions); exact for convex polygons, a bound otherwise.
        d = None
        half = None
        v = self._v
        for i in range(len(v)):
            p, q = v[i], v[(i + 1) % len(v)]
            e = q - p
            L2 = float(e @ e)
            t = ((x - p[0]) * e[0] + (y - p[1]) * e[1]) / L2
            t = (ufl.min_value(ufl.max_value(t, 0.0), 1.0) if lib is ufl else np.clip(t, 0, 1))
            di = _norm((x - p[0] - t * e[0]) ** 2 + (y - p[1] - t * e[1]) ** 2, lib)
            hi = ((x - p[0]) * e[1] - (y - p[1]) * e[0]) / math.sqrt(L2)  # outward normal
            d = di if d is None else (ufl.min_value(d, di) if lib is ufl else np.minimum(d, di))
            half = hi if half is None else (ufl.max_value(half, hi) if lib is ufl
                                            else np.maximum(half, hi))
        if lib is ufl:
            return ufl.conditional(ufl.gt(half, 0.0), d, -d)
        return np.where(half > 0, d, -d)


# --------------------------------------------------------------------------- sheets
@dataclass(frozen=True)
class Grading:
    """An edge length graded about ``center``: h(X) = h (ratio + (1 − ratio) min(1, |X −
    center| / radius)), ``ratio`` h at the centre growing linearly to h at ``radius`` and
    beyond (h the sheet's edge length, set from the triangle count when one is asked for).
    0 < ratio ≤ 1, radius > 0."""

    ratio: float
    radius: float
    center: tuple = (0.0, 0.0)

    def __post_init__(self):
        if not (math.isfinite(self.ratio) and 0 < self.ratio <= 1):
            raise MeshQualityError(f"the grading ratio must be in (0, 1]; got {self.ratio!r}")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise MeshQualityError(f"the grading radius must be finite and > 0; got "
                                   f"{self.radius!r}")
        c = tuple(float(v) for v in self.center)
        if len(c) != 2 or not all(map(math.isfinite, c)):
            raise MeshQualityError(f"the grading centre must be a finite (x, y); got "
                                   f"{self.center!r}")
        object.__setattr__(self, "center", c)

    def size_expression(self, h: float) -> str:
        """h(X) as a gmsh MathEval expression of x, y."""
        (cx, cy), r = self.center, self.radius
        return (f"{h!r}*({self.ratio!r}+(1-{self.ratio!r})*Min(1,"
                f"Sqrt((x-({cx!r}))*(x-({cx!r}))+(y-({cy!r}))*(y-({cy!r})))/{r!r}))")


@dataclass(frozen=True, eq=False)
class Sheet:
    """A flat sheet: its triangle mesh and what is known of where the mesh came from.

    ``mesh``: the distributed dolfinx mesh (gdim 2, or 3 with z = 0 for mapping to a
    surface, ``targets.from_map``). ``domain``: the :class:`Domain` it was made from (None for
    a mesh from elsewhere); mesh sequencing remeshes it at other sizes, else the mesh's outline.
    ``facet_tags``: dolfinx MeshTags of its boundary facets, 1 = outer boundary, 2 = inner
    (an annulus's hole); a mesh from elsewhere has every exterior facet tagged 1 (what pinning
    a boundary reads). ``h``: the target edge length the mesh was made with (for
    :func:`disk_in_metric`, measured in the metric), None if unknown; ``grading``: the
    :class:`Grading` of that edge length, None for a uniform one.

    The constructors of this module return a Sheet; a function that takes a flat sheet takes
    a Sheet or a bare dolfinx mesh and reads it through :func:`as_sheet`. ``comm``,
    ``geometry`` and ``topology`` are the mesh's, so code that reads only coordinates,
    connectivity or the communicator (``compat.owned_cells``, ``plotting.surface_png``, ...)
    takes a Sheet as it takes a mesh; dolfinx's own constructors (function spaces, forms,
    measures) take ``sheet.mesh``. The fields are fixed; the mesh's coordinates are not (a
    mapped target moves them)."""

    mesh: dolfinx.mesh.Mesh
    domain: Domain | None = None
    facet_tags: object | None = None   # dolfinx MeshTags (int32) of dimension tdim − 1
    h: float | None = None
    grading: Grading | None = None

    @property
    def comm(self):
        return self.mesh.comm

    @property
    def geometry(self):
        return self.mesh.geometry

    @property
    def topology(self):
        return self.mesh.topology


def exterior_facet_tags(mesh):
    """MeshTags (value 1) on every exterior facet of a dolfinx mesh, sorted. Collective."""
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    facets = np.sort(dolfinx.mesh.exterior_facet_indices(mesh.topology)).astype(np.int32)
    return dolfinx.mesh.meshtags(mesh, tdim - 1, facets, np.ones(len(facets), dtype=np.int32))


def as_sheet(obj) -> Sheet:
    """``obj`` as a :class:`Sheet`: a Sheet as it is; a bare dolfinx mesh as a Sheet with no
    domain, every exterior facet tagged 1 (:func:`exterior_facet_tags`) and h None (unknown:
    a shell then takes its pin distance from the mean cell area). Collective for a bare mesh."""
    if isinstance(obj, Sheet):
        return obj
    if isinstance(obj, dolfinx.mesh.Mesh):
        return Sheet(obj, None, exterior_facet_tags(obj), None)
    raise MeshQualityError(f"expected a meshing.Sheet or a dolfinx mesh; got "
                           f"{type(obj).__name__}")


# --------------------------------------------------------------------------- meshing
def h_for_count(area: float, n_triangles: int) -> float:
    """Edge length giving about ``n_triangles`` near-equilateral triangles on ``area``."""
    if n_triangles is None or n_triangles < 2:
        raise MeshQualityError(f"n_triangles must be ≥ 2; got {n_triangles!r}")
    return math.sqrt(4 * area / (math.sqrt(3) * n_triangles))


def _gmsh_mesh(domain: Domain, h: float, embed, grading: Grading | None = None) -> int:
    """Build and mesh the domain in the current gmsh model; return the triangle count."""
    gmsh.model.add("fem_morph")
    occ = gmsh.model.occ
    surf = domain.build(occ)
    occ.synchronize()
    surfaces = [t for (d, t) in gmsh.model.getEntities(2)]
    surf = surfaces[0] if surf not in surfaces else surf
    pts = []
    for p in embed:
        pts.append(occ.addPoint(p[0], p[1], 0))
    occ.synchronize()
    if pts:
        gmsh.model.mesh.embed(0, pts, 2, surf)
    gmsh.model.addPhysicalGroup(2, [surf], 1)
    curves = [abs(t) for (d, t) in gmsh.model.getBoundary([(2, surf)], oriented=False)]
    outer, inner = [], []
    for c in curves:
        xmin, ymin, _, xmax, ymax, _ = gmsh.model.getBoundingBox(1, c)
        # a curve whose bounding box is well inside the domain's is an inner (hole) boundary
        (inner if isinstance(domain, Annulus) and max(abs(xmin), abs(xmax), abs(ymin), abs(ymax))
         < 0.5 * (domain.r_in + domain.r_out) else outer).append(c)
    gmsh.model.addPhysicalGroup(1, outer, 1)
    if inner:
        gmsh.model.addPhysicalGroup(1, inner, 2)
    gmsh.option.setNumber("Mesh.MeshSizeMax", h)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    if grading is None:
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.7 * h)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 1)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 1)
    else:
        # the size is the field's alone (boundary and points do not extend into the domain)
        fields = gmsh.model.mesh.field
        tag = fields.add("MathEval")
        fields.setString(tag, "F", grading.size_expression(h))
        fields.setAsBackgroundMesh(tag)
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.7 * grading.ratio * h)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.option.setNumber("Mesh.Algorithm", 6)  # Frontal-Delaunay: near-equilateral triangles
    gmsh.model.mesh.generate(2)
    types, tags, _ = gmsh.model.mesh.getElements(2)
    return int(sum(len(t) for t in tags))


_GMSH_READY = False


def _gmsh_init():
    global _GMSH_READY
    if not _GMSH_READY:
        gmsh.initialize()
        _GMSH_READY = True


def mesh_domain(domain: Domain, n_triangles: int | None = None, h: float | None = None,
                gdim: int = 2, embed=(), comm=MPI.COMM_WORLD,
                grading: Grading | None = None) -> Sheet:
    """Mesh ``domain`` on rank 0 and distribute it. Give ``n_triangles`` or ``h``.

    ``embed``: points that must be mesh nodes (e.g. a director defect, a pin point).
    ``grading``: a :class:`Grading` of the edge length (h is then its value far from the
    centre; with ``n_triangles`` the correcting remesh scales it to the count).
    Returns a :class:`Sheet`: the dolfinx mesh (gdim 2, or 3 with z = 0 for mapping to a
    surface), its boundary tags (1 = outer, 2 = inner), ``domain`` and the edge length ``h``
    it was meshed with (from ``n_triangles``: after the correcting remesh).
    """
    if (n_triangles is None) == (h is None):
        raise MeshQualityError("give exactly one of n_triangles and h")
    h_target = h if h is not None else h_for_count(domain.area(), n_triangles)
    if not (h_target > 0 and math.isfinite(h_target)):
        raise MeshQualityError(f"mesh size h must be finite and > 0; got {h_target!r}")
    _gmsh_init()
    gmsh.option.setNumber("General.Terminal", 0)
    err = None
    if comm.rank == 0:
        try:
            count = _gmsh_mesh(domain, h_target, embed, grading)
            if n_triangles is not None and abs(count / n_triangles - 1) > 0.1:
                h_target *= math.sqrt(count / n_triangles)
                gmsh.model.remove()
                _gmsh_mesh(domain, h_target, embed, grading)
        except Exception as e:  # gmsh's error: raised on every rank (none waits for rank 0)
            err = e
    msg = None if err is None else f"gmsh could not mesh {domain}: {err}"
    if comm.size > 1:
        msg = comm.bcast(msg, root=0)
    if msg is not None:
        raise MeshQualityError(msg) from err
    h_target = comm.bcast(h_target, root=0)
    mesh, facet_tags = compat.mesh_from_gmsh(gmsh.model, comm, gdim)
    return Sheet(mesh, domain, facet_tags, h_target, grading)


def serial_copy(sheet: Sheet, x=None) -> tuple:
    """The mesh of ``sheet`` held whole by each rank alone (``MPI.COMM_SELF``), made from the
    arrays rank 0 distributed it from, gathered from the partition in their input order
    (:func:`compat.input_arrays`), as :func:`mesh_domain` makes it from gmsh's: the mesh a
    serial :func:`mesh_domain` call makes, node for node and cell for cell, without meshing
    again. ``x``: the node coordinates it takes, one row per local geometry node of ``sheet``
    (default the mesh's). Returns (the :class:`Sheet`, with the domain, h and grading of
    ``sheet``; the index in it of each local geometry node of ``sheet``; of each local cell,
    ghosts included). Collective."""
    a = compat.input_arrays(sheet.mesh, sheet.facet_tags, x)
    mesh, facet_tags = compat.mesh_from_gmsh_arrays(MPI.COMM_SELF, a["cells"], a["x"],
                                                    sheet.mesh.geometry.dim, a["facets"],
                                                    a["facet_values"])
    node_at = np.empty(len(a["x"]), np.int64)
    node_at[mesh.geometry.input_global_indices] = np.arange(len(mesh.geometry.x))
    cell_at = np.empty(len(a["cells"]), np.int64)
    cell_at[mesh.topology.original_cell_index] = np.arange(len(a["cells"]))
    return (Sheet(mesh, sheet.domain, facet_tags, sheet.h, sheet.grading),
            node_at[a["node_index"]], cell_at[a["cell_index"]])


def disk(radius: float = 1.0, n_triangles: int | None = None, h: float | None = None,
         embed_center: bool = True, **kw) -> Sheet:
    """A disk of ``radius`` about the origin, with a node at the centre (a defect's place)."""
    embed = [(0.0, 0.0)] if embed_center else []
    return mesh_domain(Disk(radius), n_triangles, h, embed=embed + list(kw.pop("embed", [])), **kw)


def disk_in_metric(radius: float, a11: float, a22: float, n_triangles=None, h=None,
                   **kw) -> Sheet:
    """A disk of ``radius`` whose triangles are near-equilateral in the constant metric
    diag(a11, a22) rather than in the plane: the ellipse (r√a11, r√a22) is meshed with
    isotropic triangles and mapped back onto the disk (x/√a11, y/√a22). For sheets whose
    programmed metric ā is nearly that everywhere: the hinge bending energy (shell/energy.py) is
    isotropic only on triangles equilateral in ā. ``h`` is measured in the metric. The
    Sheet's domain is the ``Disk(radius)``, its h the ellipse's (in the metric)."""
    if not (a11 > 0 and a22 > 0):
        raise MeshQualityError(f"the metric diag({a11}, {a22}) must be positive definite")
    sx, sy = math.sqrt(a11), math.sqrt(a22)
    ell = mesh_domain(Ellipse(radius * sx, radius * sy), n_triangles, h, **kw)
    ell.mesh.geometry.x[:, 0] /= sx
    ell.mesh.geometry.x[:, 1] /= sy
    return Sheet(ell.mesh, Disk(radius), ell.facet_tags, ell.h)


def annulus(r_in: float, r_out: float, n_triangles=None, h=None, **kw) -> Sheet:
    if not 0 < r_in < r_out:
        raise MeshQualityError(f"annulus needs 0 < r_in < r_out; got {r_in}, {r_out}")
    return mesh_domain(Annulus(r_in, r_out), n_triangles, h, **kw)


def ellipse(a: float, b: float, n_triangles=None, h=None, **kw) -> Sheet:
    return mesh_domain(Ellipse(a, b), n_triangles, h, **kw)


def rectangle(length: float, height: float, n_triangles=None, h=None, **kw) -> Sheet:
    return mesh_domain(Rectangle(length, height), n_triangles, h, **kw)


def pill(length: float = 4.0, height: float = 2.0, n_triangles=None, h=None, **kw) -> Sheet:
    """The paper's channel domain: a stadium of total length 4 and height 2 (Sec 7.2)."""
    if not length > height > 0:
        raise MeshQualityError(f"pill needs length > height > 0; got {length}, {height}")
    return mesh_domain(Pill(length, height), n_triangles, h, **kw)


def polygon(vertices, n_triangles=None, h=None, **kw) -> Sheet:
    return mesh_domain(Polygon(list(vertices)), n_triangles, h, **kw)


def boundary_loops(mesh) -> list[np.ndarray]:
    """The boundary of a 2D triangle mesh as closed loops of vertex coordinates (each (m, 2),
    counter-clockwise for an outer boundary), the same on every rank (boundary edges are
    gathered). Raises :class:`MeshQualityError` if a boundary vertex has more than two
    boundary edges (a pinch point)."""
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    mesh.topology.create_connectivity(tdim - 1, 0)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    n_own = mesh.topology.index_map(tdim - 1).size_local
    facets = facets[facets < n_own]
    f2v = mesh.topology.connectivity(tdim - 1, 0)
    verts = np.array([f2v.links(f) for f in facets], dtype=np.int32).reshape(-1, 2)
    x = mesh.geometry.x[:, :2]
    # vertex -> geometry node (P1: vertices are nodes)
    v2n = compat.vertex_to_node(mesh)
    E = x[v2n[verts]] if len(verts) else np.zeros((0, 2, 2))
    E = np.vstack(mesh.comm.allgather(E.reshape(-1, 4))).reshape(-1, 2, 2)
    if len(E) == 0:
        return []
    pts, idx = np.unique(np.round(E.reshape(-1, 2), 12), axis=0, return_inverse=True)
    edges = idx.reshape(-1, 2)
    nbr = [[] for _ in range(len(pts))]
    for a, b in edges:
        nbr[a].append(b)
        nbr[b].append(a)
    if any(len(n) != 2 for n in nbr):
        raise MeshQualityError("the mesh boundary is not a set of simple closed curves (a "
                               "boundary vertex with more than two boundary edges)")
    seen = np.zeros(len(pts), bool)
    loops = []
    for s0 in range(len(pts)):
        if seen[s0]:
            continue
        loop, prev, cur = [s0], -1, s0
        seen[s0] = True
        while True:
            nxt = nbr[cur][0] if nbr[cur][0] != prev else nbr[cur][1]
            if nxt == s0:
                break
            loop.append(nxt)
            seen[nxt] = True
            prev, cur = cur, nxt
        P = pts[loop]
        signed = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
        loops.append(P if signed > 0 else P[::-1])
    loops.sort(key=lambda P: -abs(Polygon(list(P)).area()))
    return loops


def outline(mesh, spacing: float) -> Polygon:
    """The region of a mesh with one boundary loop as a :class:`Polygon`, its boundary
    resampled to vertices about ``spacing`` apart (for coarse meshes of the same sheet)."""
    loops = boundary_loops(mesh)
    if len(loops) != 1:
        raise MeshQualityError(f"the mesh has {len(loops)} boundary loops; outline() needs one")
    P = loops[0]
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    n = max(12, int(round(s[-1] / spacing)))
    keep = np.unique(np.searchsorted(s[:-1], np.linspace(0, s[-1], n, endpoint=False)))
    return Polygon([tuple(p) for p in P[np.minimum(keep, len(P) - 1)]])


# --------------------------------------------------------------------------- quality
def signed_areas(P) -> np.ndarray:
    """Signed area of each flat triangle ``P`` (n, 3, 2), positive counter-clockwise."""
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def triangle_areas(points, cells) -> np.ndarray:
    """Unsigned area of each triangle ``cells`` (n, 3) of ``points`` (2D or 3D)."""
    P = np.asarray(points, float)[cells]
    if P.shape[-1] == 2:
        return np.abs(signed_areas(P))
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def pick_node(comm, score, points) -> np.ndarray:
    """The position (from ``points``, one row per node, 3D) of the node with the globally
    smallest ``score`` (one per owned node, the first rows of ``points``), ties broken by the
    position itself (x, then y, then z): the same node on any partition. Collective."""
    if len(score):
        keys = np.column_stack([score, points[: len(score)]])
        i = int(np.lexsort(keys.T[::-1])[0])
        best = (float(score[i]), *map(float, points[i]))
    else:
        best = (math.inf,) * (1 + points.shape[1])
    return np.array(comm.allreduce(best, op=MPI.MIN)[1:])


def cell_vertices(mesh) -> np.ndarray:
    """Vertex coordinates (n_owned_cells, 3, gdim) of the owned P1 triangles."""
    nodes = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
    return mesh.geometry.x[nodes][:, :, : mesh.geometry.dim]


def linear_on_cells(TX, TP, xy, k: int = 8) -> np.ndarray:
    """Piecewise-linear interpolation of cell-vertex values TP (m, 3, d) on triangles TX
    (m, 3, 2) at points xy (n, 2): of the k cells with the nearest centroids, the one the point
    is most inside (largest smallest barycentric coordinate; extrapolated outside the mesh).
    Transfers fields between two meshes of one domain (mesh sequencing)."""
    k = min(k, len(TX))
    cand = cKDTree(TX.mean(axis=1)).query(xy, k=k)[1].reshape(len(xy), k)
    A = TX[cand]  # (n, k, 3, 2)
    e1, e2 = A[..., 1, :] - A[..., 0, :], A[..., 2, :] - A[..., 0, :]
    d = xy[:, None, :] - A[..., 0, :]
    det = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
    b1 = (d[..., 0] * e2[..., 1] - d[..., 1] * e2[..., 0]) / det
    b2 = (e1[..., 0] * d[..., 1] - e1[..., 1] * d[..., 0]) / det
    bary = np.stack([1 - b1 - b2, b1, b2], axis=-1)  # (n, k, 3)
    best = np.argmax(bary.min(axis=-1), axis=1)
    rows = np.arange(len(xy))
    return np.einsum("ni,nij->nj", bary[rows, best], TP[cand[rows, best]])


def triangle_stats(P) -> dict:
    """Areas, angles and aspect ratios of triangles with vertices P (n, 3, d), d = 2 or 3."""
    P = np.asarray(P, float)
    if P.shape[-1] == 2:
        P = np.concatenate([P, np.zeros(P.shape[:-1] + (1,))], axis=-1)
    e = [P[:, 1] - P[:, 0], P[:, 2] - P[:, 1], P[:, 0] - P[:, 2]]
    L = np.stack([np.linalg.norm(x, axis=1) for x in e], axis=1)
    cross = np.cross(e[0], -e[2])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cosang = np.stack([np.sum(-e[2] * e[0], 1) / (L[:, 2] * L[:, 0]),
                           np.sum(-e[0] * e[1], 1) / (L[:, 0] * L[:, 1]),
                           np.sum(-e[1] * e[2], 1) / (L[:, 1] * L[:, 2])], axis=1)
        angles = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
        inradius = 2 * area / L.sum(1)
        aspect = L.max(1) / (2 * math.sqrt(3) * inradius)  # 1 for equilateral
    return {"area": area, "signed_area_z": 0.5 * cross[:, 2], "angles": angles, "aspect": aspect,
            "edges": L}


def quality(mesh, comm=None) -> dict:
    """Global mesh-quality report: cell count, minimum angle (degrees), maximum aspect ratio,
    smallest and largest area, (flat meshes) number of inverted cells."""
    comm = comm or mesh.comm
    s = triangle_stats(cell_vertices(mesh))
    loc_min_angle = s["angles"].min() if len(s["area"]) else 180.0
    rep = {
        "n_cells": comm.allreduce(len(s["area"]), op=MPI.SUM),
        "min_angle_deg": comm.allreduce(float(np.nan_to_num(loc_min_angle)), op=MPI.MIN),
        "max_aspect": comm.allreduce(float(np.nan_to_num(s["aspect"], nan=np.inf).max(initial=1)),
                                     op=MPI.MAX),
        "min_area": comm.allreduce(float(s["area"].min(initial=np.inf)), op=MPI.MIN),
        "max_area": comm.allreduce(float(s["area"].max(initial=0)), op=MPI.MAX),
    }
    if mesh.geometry.dim == 2:
        rep["n_inverted"] = comm.allreduce(int(np.count_nonzero(s["signed_area_z"] < 0)),
                                           op=MPI.SUM)
    return rep


def check_triangles(P, rel_tol: float = 1e-10, what: str = "mesh", orientation=None) -> None:
    """Raise MeshQualityError for zero-area triangles (area < rel_tol · mean edge²) and, when
    ``orientation`` (+1 or −1) is given for flat triangles (n, 3, 2), inverted ones."""
    s = triangle_stats(P)
    scale = np.mean(s["edges"]) ** 2 if s["edges"].size else 1.0
    degenerate = ~(s["area"] > rel_tol * scale)
    if np.any(degenerate):
        idx = np.flatnonzero(degenerate)
        raise MeshQualityError(f"{what} has {idx.size} degenerate (zero-area) triangles, first "
                               f"local cell {idx[0]} with area {s['area'][idx[0]]:.3g}")
    if orientation is not None:
        inverted = np.sign(s["signed_area_z"]) != np.sign(orientation)
        if np.any(inverted):
            idx = np.flatnonzero(inverted)
            raise MeshQualityError(f"{what} has {idx.size} inverted triangles (orientation "
                                   f"opposite to the rest), first local cell {idx[0]}")


def check_mesh(mesh) -> dict:
    """Refuse degenerate triangles (any mesh) and inverted ones (flat meshes); return quality."""
    P = cell_vertices(mesh)
    err = None
    try:
        orient = None
        if mesh.geometry.dim == 2:
            n_pos = mesh.comm.allreduce(int(np.sum(triangle_stats(P)["signed_area_z"] > 0)))
            n_all = mesh.comm.allreduce(len(P))
            orient = 1 if 2 * n_pos >= n_all else -1
        check_triangles(P, orientation=orient)
    except MeshQualityError as e:
        err = str(e)
    errs = [e for e in mesh.comm.allgather(err) if e]
    if errs:
        raise MeshQualityError(errs[0])
    return quality(mesh)
