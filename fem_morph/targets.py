"""Target surfaces as triangle meshes with 2D cells in 3D (gdim 3).

An analytic target is built by meshing a planar reference domain (coordinates X) and mapping
its nodes by R(X) into 3D; the reference coordinates are kept on the target (``target.X``, one
row per geometry node) because they are a natural initial flattening for the inverse solver.
A user's own surface mesh (gmsh .msh) works the same way, with no X.

    target = targets.cone(0.85, 0.5, n_triangles=18000)   # the azimuthal-disk cone
    target = targets.twister(tau=0.75)                      # eq. twister, Fig 6
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mpi4py import MPI

from . import analysis, meshing, transfer
from .errors import InputError
from .metric import MetricInputError, check_lam, check_nu
from .userdata import mesh_from_file


class TargetError(InputError):
    """A target that cannot be built (bad parameters, unreadable file, bad triangles)."""


@dataclass
class Target:
    """A target surface: ``mesh`` the dolfinx mesh (2D cells, gdim 3) and ``sheet`` the
    :class:`meshing.Sheet` of that same mesh (its boundary tags, which a pin reads; for an
    analytic target also the reference domain and the edge length h it was meshed with in
    the reference plane). A Target made without a sheet gets :func:`meshing.as_sheet` of its
    mesh (every exterior facet tagged 1)."""

    mesh: object                      # dolfinx mesh, 2D cells, gdim 3
    name: str
    params: dict = field(default_factory=dict)
    X: np.ndarray | None = None       # reference flat coordinates per geometry node (n, 2)
    reference: object = None          # the meshing.Domain of X, if any
    R: Callable | None = None         # the map X -> 3D position, if analytic
    embed: tuple = ()                 # points of the reference domain meshed as nodes
    sheet: meshing.Sheet | None = None  # the mesh with its boundary tags (see above)

    def __post_init__(self):
        if self.sheet is None:
            self.sheet = meshing.as_sheet(self.mesh)
        elif self.sheet.mesh is not self.mesh:
            raise TargetError("a target's sheet must be the sheet of its own mesh")

    def summary(self) -> dict:
        q = meshing.quality(self.mesh)
        return {"name": self.name, "params": self.params, "n_cells": q["n_cells"],
                "min_angle_deg": q["min_angle_deg"]}


def from_map(domain: meshing.Domain, R: Callable, n_triangles: int | None = None,
             h: float | None = None, name: str = "mapped", params: dict | None = None,
             embed=(), comm=MPI.COMM_WORLD, grading: meshing.Grading | None = None) -> Target:
    """Mesh ``domain`` in the plane and map every node by ``R(X) -> (n, 3)``; ``grading``: a
    :class:`meshing.Grading` of the edge length in the reference plane (kept on
    ``target.sheet``, and by :func:`at_resolution`)."""
    return from_sheet(meshing.mesh_domain(domain, n_triangles, h, gdim=3, embed=embed,
                                          comm=comm, grading=grading),
                      R, name, params, embed)


def from_sheet(sheet: meshing.Sheet, R: Callable, name: str = "mapped",
               params: dict | None = None, embed=()) -> Target:
    """The target of a flat ``sheet`` (gdim 3, z = 0; meshed from its ``domain``, the
    reference domain, with ``embed`` as nodes) with every node mapped by ``R(X) -> (n, 3)``:
    what :func:`from_map` makes of the mesh it meshes."""
    mesh = sheet.mesh
    X = mesh.geometry.x[:, :2].copy()
    Y = np.asarray(R(X), dtype=float)
    if Y.shape != (len(X), 3) or not np.all(np.isfinite(Y)):
        raise TargetError(f"target map for '{name}' must return finite (n, 3) positions; got "
                          f"shape {Y.shape}")
    mesh.geometry.x[:] = Y
    meshing.check_mesh(mesh)
    return Target(mesh, name, dict(params or {}), X, sheet.domain, R, tuple(map(tuple, embed)),
                  sheet)


def serial_copy(target: Target) -> tuple:
    """An analytic ``target`` held whole by each rank alone (``MPI.COMM_SELF``): its mesh as
    rank 0 distributed it (:func:`meshing.serial_copy`, nodes at the reference X), mapped by
    its R as :func:`from_map` maps it, so the target a serial :func:`from_map` call makes,
    without meshing again. Returns (the Target, the index in it of each local geometry node of
    ``target``, of each local cell). Collective."""
    if target.R is None or target.X is None:
        raise TargetError(f"target '{target.name}' has no reference coordinates and map")
    X = np.zeros((len(target.X), 3))
    X[:, :2] = target.X
    sheet, nodes, cells = meshing.serial_copy(target.sheet, X)
    return from_sheet(sheet, target.R, target.name, target.params, target.embed), nodes, cells


def at_resolution(target: Target, n_triangles: int, comm=None) -> Target:
    """The same analytic target (reference domain, map R, embedded points) meshed with about
    ``n_triangles`` cells: the levels of mesh sequencing."""
    if target.R is None or target.reference is None:
        raise TargetError(f"target '{target.name}' has no reference domain and map to re-mesh")
    return from_map(target.reference, target.R, n_triangles, name=target.name,
                    params=target.params, embed=target.embed, comm=comm or target.mesh.comm,
                    grading=target.sheet.grading)


def _polar(X):
    return np.hypot(X[:, 0], X[:, 1]), np.arctan2(X[:, 1], X[:, 0])


def _cylindrical(rho, phi, z):
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def cone_semi_angle(Lambda: float, nu: float) -> float:
    """β = arcsin(Λ^(1+ν)) of the cone an azimuthal disk makes at uniform λ = Λ."""
    nu = check_nu(nu)
    check_lam(Lambda, "Λ")
    s = Lambda ** (1 + nu)
    if not 0 < s < 1:
        raise MetricInputError(f"an azimuthal disk at Λ = {Lambda}, ν = {nu} has Λ^(1+ν) = {s:.4g}"
                               " ≥ 1: it makes no cone (it would need a saddle-like excess cone)")
    return math.asin(s)


def cone(Lambda: float, nu: float, n_triangles: int = 4000, radius: float = 1.0,
         **kw) -> Target:
    """The cone that a disk of ``radius`` with the azimuthal director takes at λ = Λ:
    ρ = Λ R, z = −Λ R / tan β, φ = Θ, β = arcsin Λ^(1+ν) (Sec 7.1, eqs. below eq. twister).
    ``grading=meshing.Grading(ratio, r)``: cells finer towards the apex (the director's +1
    defect; docs/director.md, "The director at a defect")."""
    return twister(0.0, Lambda, nu, n_triangles, radius=radius, **kw)


def twister_map(tau: float, Lambda: float = 0.85, nu: float = 0.5, lobes: int = 3) -> Callable:
    """R(X) of the twister family of Fig 6 (eq. twister) on the reference disk:

        ρ = Λ R (1 + 0.3 τ² sin(lobes Θ)),  z = −(Λ R / tan β)(1 + τ² R),  φ = Θ + τ π z / 3.

    τ = 0 is the cone of semi-angle β = arcsin Λ^(1+ν); ``lobes`` = 6 gives the counter-example
    of Supplementary Fig S2."""
    beta = cone_semi_angle(Lambda, nu)
    if not math.isfinite(tau):
        raise TargetError(f"τ must be finite; got {tau}")

    def R(X):
        Rr, Th = _polar(X)
        rho = Lambda * Rr * (1 + 0.3 * tau**2 * np.sin(lobes * Th))
        z = -(Lambda * Rr / math.tan(beta)) * (1 + tau**2 * Rr)
        return _cylindrical(rho, Th + tau * math.pi * z / 3, z)

    return R


def twister(tau: float, Lambda: float = 0.85, nu: float = 0.5, n_triangles: int = 4000,
            radius: float = 1.0, lobes: int = 3, embed_center: bool = True, **kw) -> Target:
    """A member of the twister family (see :func:`twister_map`) as a target mesh."""
    R = twister_map(tau, Lambda, nu, lobes)
    name = "cone" if tau == 0 and lobes == 3 else "twister"
    return from_map(meshing.Disk(radius), R, n_triangles, name=name,
                    params={"tau": tau, "Lambda": Lambda, "nu": nu, "lobes": lobes,
                            "beta": cone_semi_angle(Lambda, nu), "radius": radius},
                    embed=[(0.0, 0.0)] if embed_center else [], **kw)


def remap(target: Target, R: Callable, name: str | None = None, params: dict | None = None):
    """Move ``target`` in place to R(X) of its reference coordinates (same mesh, same cells):
    a new member of a family whose solver forms need no recompiling."""
    if target.X is None:
        raise TargetError("remap needs a target with reference coordinates X")
    Y = np.asarray(R(target.X), dtype=float)
    if Y.shape != (len(target.X), 3) or not np.all(np.isfinite(Y)):
        raise TargetError("remap: R must return finite (n, 3) positions")
    target.mesh.geometry.x[:] = Y
    meshing.check_mesh(target.mesh)
    target.R = R
    if name:
        target.name = name
    target.params.update(params or {})
    return target


class BentChannel:
    """Fig 7's family (Sec 7.2), built from a simulation: an activated channel (a shell
    result on the flat sheet, e.g. ψ = π cos(6x)/4 on the pill at Λ = 0.7, ν = −½) in its own
    frame — x̃ along its axis (the largest principal extent), ỹ across its opening, z̃ its
    depth — with the axis bent into an arc of radius ρ_m = ``c``/τ:

        ρ = ρ_m − ỹ,   φ = x̃/ρ_m − π/2,   z = z̃

    written as (ρ_m − ỹ) sin(x̃/ρ_m), ρ_m − (ρ_m − ỹ) cos(x̃/ρ_m), z̃: the same map shifted and
    rotated so that τ → 0 is the channel itself (x̃, ỹ, z̃). ``map(tau)`` is a map R(X) of flat
    points (the channel's shape at X is the C¹ interpolant ``transfer.prolong``, evaluated once
    per set of points and cached). Collective (the interpolant gathers the channel)."""

    def __init__(self, channel, comm=MPI.COMM_WORLD, c: float = 1.5):
        self.channel, self.comm, self.c = channel, comm, float(c)
        P = np.vstack(comm.allgather(np.asarray(channel.positions, float)))
        self.center, _, V = analysis.principal_axes(P, MPI.COMM_SELF)
        self.frame = V[:, ::-1]  # columns: x̃ (largest extent), ỹ, z̃ (smallest: the depth)
        if np.linalg.det(self.frame) < 0:
            self.frame[:, 2] *= -1  # a rotation, not a reflection: the family is of the channel
            #                         itself, not of its mirror image (another isometry)
        self._cache = (None, None)

    def channel_at(self, X) -> np.ndarray:
        """The activated channel at flat points X (n, 2), in its own frame (x̃, ỹ, z̃)."""
        X = np.asarray(X, float)
        key = (X.shape, X.tobytes())
        if not self.comm.allreduce(self._cache[0] == key, op=MPI.LAND):  # collective
            Q = (transfer.prolong(self.channel, X, self.comm) - self.center) @ self.frame
            self._cache = (key, Q)
        return self._cache[1]

    def bend(self, Q, tau: float) -> np.ndarray:
        """Points Q (x̃, ỹ, z̃) of the channel bent to the member τ."""
        if tau == 0:
            return np.array(Q, float)
        rm = self.c / tau
        x, y, z = np.asarray(Q, float).T
        return np.column_stack([(rm - y) * np.sin(x / rm), rm - (rm - y) * np.cos(x / rm), z])

    def map(self, tau: float) -> Callable:
        """R(X) of the member τ."""
        return lambda X: self.bend(self.channel_at(X), float(tau))


def surface_of_revolution(z: Callable, rho_max: float, n_triangles: int = 4000, name="revolution",
                          params=None, embed_center: bool = True, hole: float = 0.0,
                          **kw) -> Target:
    """The graph z(ρ) over the disk ρ ≤ rho_max (reference X = (x, y) of the graph).

    ``embed_center``: put a node on the axis. For a director with a defect there, measured:
    the inverse solve converges in far fewer iterations with no node at the defect.
    ``hole`` > 0: an annular patch ``hole`` ≤ ρ ≤ rho_max instead (the paper's annular
    solutions, Fig 4d, which avoid the defect: there a spiral director twists material circles
    without bound, varphi ~ log r, which no mesh resolves)."""
    def R(X):
        rho, _ = _polar(X)
        return np.column_stack([X, z(rho)])

    if hole > 0:
        return from_map(meshing.Annulus(hole, rho_max), R, n_triangles, name=name,
                        params=dict(params or {}, hole=hole), **kw)
    return from_map(meshing.Disk(rho_max), R, n_triangles, name=name, params=params or {},
                    embed=[(0.0, 0.0)] if embed_center else [], **kw)


def paraboloid(a: float, rho_max: float, n_triangles: int = 4000, **kw) -> Target:
    """z = a ρ² / 2 for ρ ≤ rho_max (focal length 1/(2a))."""
    return surface_of_revolution(lambda rho: 0.5 * a * rho**2, rho_max, n_triangles,
                                 name="paraboloid", params={"a": a, "rho_max": rho_max}, **kw)


def sphere_cap_map(radius: float, s_max: float) -> Callable:
    """R(X) of the cap of the sphere of ``radius`` in geodesic polar coordinates about its pole
    (|X| = geodesic radius s ≤ ``s_max``): ρ = R sin(s/R), z = R(1 − cos(s/R))."""
    if not (math.isfinite(radius) and radius > 0 and 0 < s_max < math.pi * radius):
        raise TargetError(f"sphere cap needs R > 0 and 0 < s_max < π R; got s_max = {s_max}, "
                          f"R = {radius}")

    def R(X):
        s, th = _polar(X)
        return _cylindrical(radius * np.sin(s / radius), th, radius * (1 - np.cos(s / radius)))

    return R


def sphere_cap(radius: float, s_max: float, n_triangles: int = 4000, **kw) -> Target:
    """A cap of the sphere of ``radius`` out to geodesic radius ``s_max`` from its pole, meshed in
    geodesic polar coordinates (:func:`sphere_cap_map`)."""
    return from_map(meshing.Disk(s_max), sphere_cap_map(radius, s_max), n_triangles,
                    name="sphere_cap", params={"radius": radius, "s_max": s_max},
                    embed=[(0.0, 0.0)], **kw)


#: the analytic target kinds of :func:`analytic_map` and their parameters with defaults
ANALYTIC = {"cone": {"radius": 1.0},
            "twister": {"tau": 0.0, "radius": 1.0, "lobes": 3},
            "paraboloid": {"a": 1.0, "hole": 0.0, "rho_max": 1.0},
            "sphere_cap": {"radius": 1.0, "s_max": 1.0}}


def analytic_map(kind: str, params: dict, Lambda: float = 0.85, nu: float = 0.5) -> tuple:
    """(reference domain, R(X)) of an analytic target ``kind`` with ``params`` (missing ones take
    the defaults of :data:`ANALYTIC`; Λ and ν set the cone and twister's semi-angle)."""
    if kind not in ANALYTIC:
        raise TargetError(f"no analytic target '{kind}'; known: {', '.join(ANALYTIC)}")
    p = dict(ANALYTIC[kind], **params)
    if kind in ("cone", "twister"):
        tau = p["tau"] if kind == "twister" else 0.0
        return meshing.Disk(p["radius"]), twister_map(tau, Lambda, nu, int(p["lobes"])
                                                      if kind == "twister" else 3)
    if kind == "paraboloid":
        a, hole, rho_max = p["a"], p["hole"], p["rho_max"]
        dom = meshing.Annulus(hole, rho_max) if hole > 0 else meshing.Disk(rho_max)
        return dom, lambda X: np.column_stack([X, 0.5 * a * (X[:, 0]**2 + X[:, 1]**2)])
    return meshing.Disk(p["s_max"]), sphere_cap_map(p["radius"], p["s_max"])


def from_file(path, comm=MPI.COMM_WORLD) -> Target:
    """A user's triangle surface mesh (.msh, .stl, .obj, .vtu, .vtp) as a target, checked on
    load (degenerate triangles, non-manifold edges, orientation, pieces;
    :func:`userdata.mesh_from_file`); its sheet has every exterior facet tagged 1."""
    mesh, info = mesh_from_file(path, comm)
    return Target(mesh, Path(path).stem, info, sheet=meshing.as_sheet(mesh))
