"""What a scene builds, and only that: target meshes, directors, flat sheets, λ fields, solver
options; progress lines and the λ grid writer."""
from __future__ import annotations

import logging
import math
import subprocess
import sys
import time
from pathlib import Path

import dolfinx
import numpy as np
import petsc4py
from petsc4py import PETSc

import fem_morph

from .. import (
    compat,
    curvature,
    directors,
    meshing,
    plotting,
    revolution as rv,
    shell,
    targets,
    transfer,
    userdata,
)
from ..io import atomic_write_text, gather_rows
from ..minimise import MinimiseOptions
from ..userdata import sample_grid
from .schema import Material, RevolutionSpec, Scene, SceneError, SolveFailed

LOGGER = "fem_morph.progress"  # the run's progress lines (stderr on rank 0, run.log)


def format_eta(seconds) -> str:
    """A remaining time for a person: "ETA 40 s", "ETA 3 min 20 s", "ETA 2 h 05 min"."""
    s = max(0, int(round(seconds)))
    if s < 60:
        return f"ETA {s} s"
    if s < 3600:
        return f"ETA {s // 60} min {s % 60:02d} s"
    return f"ETA {s // 3600} h {(s % 3600) // 60:02d} min"


class _Elapsed(logging.Formatter):
    def __init__(self, t0):
        super().__init__()
        self.t0 = t0

    def format(self, record):
        return f"[{record.created - self.t0:7.1f} s] {record.getMessage()}"


class _AppendFile(logging.Handler):
    """Each record appended to the file by its own open: the run folder may be cleared or
    moved while the run is being set up, and the file is whole at any moment."""

    def __init__(self, path):
        super().__init__()
        self.path = Path(path)

    def emit(self, record):
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(self.format(record) + "\n")
        except Exception:
            self.handleError(record)


class Progress:
    """Progress lines through ``logging`` (logger ``fem_morph.progress``): on rank 0 to stderr
    (level 0 quiet, 1 normal, 2 verbose) and every line to ``run.log``. A family labels its
    lines with the member being made ("member 3/5 (tau = 0.5)", :meth:`member`) and gives an
    ETA from the time the members of this run took (:meth:`eta`); an activation's path bar gives
    one from the path parameter reached."""

    def __init__(self, comm, level=1, log_path=None):
        self.comm, self.level, self.log_path = comm, level, log_path
        self.t0 = time.perf_counter()
        self.stage = ""          # the member being made, "" outside families
        self._family = None      # (clock at the family's start, members done then, total)
        self.logger = logging.getLogger(LOGGER)
        self.logger.propagate = False
        self.logger.setLevel(logging.DEBUG)
        for h in [h for h in self.logger.handlers if getattr(h, "_fem_morph", False)]:
            self.logger.removeHandler(h)
            h.close()
        if comm.rank != 0:
            return
        fmt = _Elapsed(time.time())
        err = logging.StreamHandler(sys.stderr)
        err.setLevel({0: logging.CRITICAL + 1, 1: logging.INFO}.get(level, logging.DEBUG))
        handlers = [err]
        if log_path is not None:
            handlers.append(_AppendFile(log_path))
        for h in handlers:
            h._fem_morph = True
            h.setFormatter(fmt)
            self.logger.addHandler(h)

    def close(self):
        """Detach and close this run's handlers (the log file is complete)."""
        for h in [h for h in self.logger.handlers if getattr(h, "_fem_morph", False)]:
            self.logger.removeHandler(h)
            h.close()

    def _emit(self, msg, level):
        if self.comm.rank != 0:
            return
        self.logger.log(logging.INFO if level <= 1 else logging.DEBUG, msg)
        for h in self.logger.handlers:
            h.flush()

    def info(self, msg):
        self._emit(msg, 1)

    def detail(self, msg):
        self._emit(msg, 2)

    def bar(self, i, n, msg):
        width = 20
        k = int(round(width * i / max(n, 1)))
        self._emit(f"[{'#' * k}{'.' * (width - k)}] {i}/{n} {msg}", 1)

    # ------------------------------------------------------------------ families
    def family(self, n_total, n_done):
        """Start the clock of a family of ``n_total`` members, ``n_done`` finished before."""
        self._family = (time.perf_counter(), n_done, n_total)

    def member(self, i, label):
        """Label the following lines: member ``i`` (1-based) of the family, e.g. tau = 0.5."""
        n = self._family[2] if self._family else i
        self.stage = f"member {i}/{n} ({label})"
        return self.stage

    def eta(self, n_finished) -> str:
        """", ETA ..." for the members left after ``n_finished``, from the mean time of the
        members this run made; "" before the first one or after the last."""
        if not self._family:
            return ""
        t0, n0, n = self._family
        made = n_finished - n0
        if made <= 0 or n_finished >= n:
            return ""
        return ", " + format_eta((time.perf_counter() - t0) / made * (n - n_finished))

    def end_family(self):
        self.stage, self._family = "", None

    def labelled(self, msg) -> str:
        """``msg`` prefixed with the member being made, if any."""
        return f"{self.stage}: {msg}" if self.stage else msg


def versions(comm) -> dict:

    v = {"fem_morph": fem_morph.__version__, "dolfinx": dolfinx.__version__,
         "petsc4py": petsc4py.__version__,
         "petsc": ".".join(str(x) for x in PETSc.Sys.getVersion()),
         "numpy": np.__version__, "python": sys.version.split()[0], "mpi_ranks": comm.size}
    try:
        root = Path(fem_morph.__file__).resolve().parents[1]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=5)
        if out.returncode == 0:
            v["git"] = out.stdout.strip()
    except Exception:
        pass
    return v


def owned_flat_triangles(mesh, flat_positions):
    nodes = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
    return np.asarray(flat_positions, float)[nodes]


def write_lambda_grid(out, triangles, values, n, comm, title="λ on the flat sheet",
                      label="lambda"):
    """``lambda_grid.csv`` (x, y, λ; NaN outside the sheet) and ``lambda_grid.png`` (a raster)
    from the owned flat triangles (n, 3, 2) and their λ on every rank; rank 0 writes."""
    tri = gather_rows(comm, triangles)
    val = gather_rows(comm, values)
    if comm.rank != 0 or n <= 0:
        return []
    xs, ys, V = sample_grid(tri, val, n)
    return write_grid(out, xs, ys, V, title, label)


GRID_LABELS = {"lambda": "stretch λ [–]"}  # colour bar: quantity [unit] of a CSV column


def write_grid(out, xs, ys, V, title, label):
    X, Y = np.meshgrid(xs, ys)
    rows = np.column_stack([X.ravel(), Y.ravel(), V.ravel()])
    lines = [f"x,y,{label}"] + [f"{x:.9g},{y:.9g},{v:.9g}" if np.isfinite(v) else
                                f"{x:.9g},{y:.9g},nan" for x, y, v in rows]
    atomic_write_text(Path(out) / "lambda_grid.csv", "\n".join(lines) + "\n")
    plotting.grid_png(Path(out) / "lambda_grid.png", xs, ys, V,
                      f"{title} ({len(xs)}×{len(ys)} grid)", GRID_LABELS.get(label, label))
    return ["lambda_grid.csv", "lambda_grid.png"]


def target_map(kind, p, m: Material, ctx=None):
    """(reference domain, R(X)) of the scene's target with params ``p``: an analytic one of
    :func:`targets.analytic_map`, or ``bent_channel`` (the run context's channel, activated once
    and cached)."""
    if kind == "bent_channel":
        return flat_domain(ctx.scene), _bent_channel(ctx, p.get("c", 1.5)).map(p.get("tau", 0.0))
    try:
        return targets.analytic_map(kind, p, m.Lambda, m.nu)
    except targets.TargetError as e:
        raise SceneError(f"[target] {e}") from None


def _uniform_activation(ctx, key, mesh_of, what):
    """The scene's [director] activated at uniform Λ and [activate] thickness on the mesh
    ``mesh_of()`` builds — once per run (cached under ``key``, timed as ``activate_<key>``,
    its summary in ``results[key]``); a failure stops the run (:class:`SolveFailed`)."""
    if key not in ctx.cache:
        s = ctx.scene
        step, ctx.step = ctx.step, what
        mesh = mesh_of()
        ctx.progress.info(f"{what}: activating the [director] '{s.director.name}' at uniform "
                          f"Λ = {s.material.Lambda:g}, ν = {s.material.nu:g}")
        t0 = time.perf_counter()
        res = shell.activate(mesh, build_director(s), s.material.nu, s.material.Lambda,
                             s.activate.thickness, **dict(activate_kw(ctx), keep_states=False))
        ctx.timed(f"activate_{key}", t0)
        ctx.results[key] = res.summary()
        if not res.converged:
            raise SolveFailed(f"the {what} did not activate ({res.reason}); the rest of the "
                              "scene starts from it")
        ctx.cache[key] = res
        ctx.step = step
    return ctx.cache[key]


def _bent_channel(ctx, c):
    """Fig 7: the τ = 0 channel — the scene's [director] on its [domain] at uniform Λ — as a
    :class:`targets.BentChannel` family with ρ_m = c/τ."""
    if ("bent", c) not in ctx.cache:
        channel = _uniform_activation(ctx, "channel", lambda: forward_sheet(ctx), "τ = 0 channel")
        ctx.cache[("bent", c)] = targets.BentChannel(channel, ctx.comm, c)
    return ctx.cache[("bent", c)]


def _base_activation(ctx, target):
    """The base shape of a family: the scene's [director] on the target's reference domain
    activated at uniform Λ (for ``bent_channel`` the channel itself), once per run."""
    s = ctx.scene
    if s.target.kind == "bent_channel":
        return _bent_channel(ctx, s.target.params.get("c", 1.5)).channel
    return _uniform_activation(ctx, "base", lambda: meshing.mesh_domain(
        target.reference, comm=ctx.comm, **size_kw(s)), "base shape")


def from_base_kw(ctx, target, sheet) -> dict:
    """shell.activate options for [activate] start = 'base': from the base shape, λ dialled
    from Λ to the sheet's pattern (:func:`transfer.path_from`)."""
    return transfer.path_from(_base_activation(ctx, target), sheet.mesh, sheet.lam,
                              ctx.scene.material.Lambda)


def size_kw(scene):
    d = scene.domain
    return {"n_triangles": d.n_triangles} if d.h is None else {"n_triangles": None, "h": d.h}


def build_target(scene: Scene, comm, params=None, ctx=None):
    """The target mesh of the scene (analytic: meshed reference domain mapped by R(X))."""
    t = scene.target
    if t.kind == "file":
        return targets.from_file(scene.resolve(t.file, "[target] file"), comm)
    p = dict(t.params, **(params or {}))
    dom, R = target_map(t.kind, p, scene.material, ctx)
    embed = [(0.0, 0.0)] if scene.domain.embed_center and not getattr(dom, "r_in", 0) else []
    tg = targets.from_map(dom, R, name=t.kind, embed=embed, comm=comm, params=dict(
        p, Lambda=scene.material.Lambda, nu=scene.material.nu), **size_kw(scene))
    return tg


def build_director(scene: Scene, mesh=None, flat_centroids=None):
    """The scene's director. File data: per-cell values (a mesh-file target, in the file's
    triangle order) or a sampled ψ(x, y) evaluated at ``flat_centroids`` → per-cell values."""
    d, m = scene.director, scene.material
    if d.name == "paraboloid":
        return rv.paraboloid_director(m.Lambda, m.nu, d.params.get("a", 1.0)).director()
    if d.name == "sphere_defect":
        return curvature.sphere_defect_director(d.params.get("R", 1.0), m.Lambda,
                                                m.nu).director()
    if d.name == "sphere_smooth":
        return curvature.sphere_smooth_director(d.params.get("R", 1.0), m.Lambda, m.nu)
    if d.name != "file":
        return directors.by_name(d.name, **d.params)
    path = scene.resolve(d.file, "[director] file")
    table = userdata._load_table(path, "director")
    if table.ndim == 1:
        if mesh is None or scene.target.kind != "file":
            raise SceneError(f"[director] file {d.file}: per-cell ψ (one column) needs a mesh-"
                             "file target (values in its triangle order); for an analytic "
                             "target give columns x, y, psi")
        n_glob = mesh.comm.allreduce(mesh.topology.index_map(2).size_local)
        v = userdata.load_cell_values(path, "director", n_glob)
        return directors.from_cells(v[mesh.topology.original_cell_index[
            : compat.owned_cells(mesh)]])
    f = userdata.load_point_field(path, "director")
    return directors.from_cells(f(flat_centroids))


def solver_options(spec):
    kw = {"method": spec.method, "max_it": spec.max_it}
    if getattr(spec, "petsc_options", None):
        kw["petsc_options"] = dict(spec.petsc_options)
    for k in ("gtol", "rtol"):
        if hasattr(spec, k):
            kw[k] = getattr(spec, k)
    return MinimiseOptions(**kw)


def flat_domain(scene):
    d = scene.domain
    if d.rim > 0:
        return meshing.Disk(d.rim * _natural_radius(scene))
    return {"disk": lambda: meshing.Disk(d.radius), "annulus": lambda: meshing.Annulus(d.r_in,
                                                                                      d.r_out),
            "ellipse": lambda: meshing.Ellipse(d.a, d.b),
            "rectangle": lambda: meshing.Rectangle(d.length, d.height),
            "pill": lambda: meshing.Pill(d.length, d.height)}[d.shape]()


def _natural_radius(scene) -> float:
    """The radius of the disk a design director is defined on: r_max of a revolution design,
    x_max of the smooth sphere design ([domain] rim is a fraction of it)."""
    d, m = scene.director, scene.material
    if d.name == "paraboloid":
        return rv.paraboloid_director(m.Lambda, m.nu, d.params.get("a", 1.0)).r_max
    if d.name == "sphere_defect":
        return curvature.sphere_defect_director(d.params.get("R", 1.0), m.Lambda, m.nu).r_max
    return curvature.sphere_smooth_x_max(d.params.get("R", 1.0), m.Lambda, m.nu)


def forward_sheet(ctx):
    """The flat sheet (a :class:`meshing.Sheet`) of a forward-only scene: [domain] at the
    asked size; a disk with ``mesh_in_metric`` gets triangles equilateral in
    diag(Λ², Λ^(−2ν)) (meshing.disk_in_metric: the hinge bending is isotropic in ā only on
    those)."""
    s, comm = ctx.scene, ctx.comm
    t0 = time.perf_counter()
    dom = flat_domain(s)
    if s.domain.mesh_in_metric:
        m = s.material
        mesh = meshing.disk_in_metric(dom.radius, m.Lambda**2, m.Lambda**(-2 * m.nu),
                                      comm=comm, **size_kw(s))
    else:
        embed = ([(0.0, 0.0)] if s.domain.embed_center and isinstance(dom, meshing.Disk)
                 else [])
        mesh = meshing.mesh_domain(dom, embed=embed, comm=comm, **size_kw(s))
    ctx.timed("build_flat_mesh", t0)
    ctx.built["flat_domain"] = f"{type(dom).__name__}" + (
        f"(radius {dom.radius:.6g})" if isinstance(dom, meshing.Disk) else "")
    return mesh


def activation_lam(ctx, centroids):
    """(λ per cell or uniform, lam_path or None, a label) of [activate] lam."""
    s, a = ctx.scene, ctx.scene.activate
    if a.lam == "file":
        path = s.resolve(a.lam_file, "[activate] lam_file")
        table = userdata._load_table(path, "λ")
        if table.ndim == 1:
            raise SceneError(f"[activate] lam_file {a.lam_file}: give columns x, y, lambda "
                             "(e.g. a lambda_grid.csv); a per-cell column has no mesh to "
                             "belong to here")
        return userdata.load_point_field(path, "λ", positive=True)(centroids), None, "from file"
    if a.lam == "hyperbolic":
        def lam_path(t, xy):  # λ = 4/(4 − |K t| r²): the hyperbolic plane of curvature K t
            if t == 0:
                return np.ones(len(xy))
            return rv.conformal_factor_hyperbolic(np.hypot(xy[:, 0], xy[:, 1]), t * a.K)
        return lam_path(1.0, centroids), lam_path, f"hyperbolic, K = 0 → {a.K:g}"
    if a.lam == "revolution":
        r = s.revolution
        d = rv.paraboloid_director(s.material.Lambda, s.material.nu,
                                   s.director.params.get("a", 1.0))
        tau_end = s.director.params.get("a", 1.0)
        prot = _rev_protocol(r, d, s.material.Lambda)
        lam_path = rv.lambda_path(d, s.material.nu, prot, np.linspace(0, d.r_max, r.n_r),
                                  tau_end=tau_end)
        return (lam_path(1.0, centroids), lam_path,
                f"λ(r, τ) of z_τ = τρ²/2, τ = 0 → {tau_end:g} ({r.protocol} protocol)")
    return s.material.Lambda, None, f"uniform Λ = {s.material.Lambda:g}"


def activate_kw(ctx, folder_label=""):
    """The options of [activate] for shell.activate, with a progress bar over the path."""
    a = ctx.scene.activate

    clock = {"start": time.perf_counter(), "t": 0.0}

    def on_step(t, res):
        if t < clock["t"]:  # a second path from flat (branches): its own clock
            clock["start"] = time.perf_counter()
        clock["t"] = t
        left = (time.perf_counter() - clock["start"]) * (1 - t) / t if 0 < t < 1 else None
        eta = "" if left is None else ", path " + format_eta(left)
        ctx.progress.bar(int(round(100 * t)), 100, ctx.progress.labelled(
            f"activation{folder_label} t = {t:.3f}: {res.iterations} its ({res.method}), "
            f"{res.time:.2f} s{eta}"))

    kw = dict(keep_states=a.keep_states, step=a.step, step_min=a.step_min, step_max=a.step_max,
              coarse=None if a.coarse == "none" else "auto",
              thickness_path=None if a.thickness_path == "none" else (
                  shell.auto_thickness_path(a.thickness, start=a.path_thickness)
                  if a.path_thickness > 0 else "auto"),
              method=a.method, max_it=a.max_it, perturbation=a.perturbation, seed=a.seed,
              branches=a.branches or "auto", on_step=on_step,
              petsc_options=dict(a.petsc_options) or None)
    if a.t_values:
        kw["t_values"] = [float(v) for v in a.t_values]
    return kw


def cell_centroids(mesh):
    nodes = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
    return mesh.geometry.x[nodes][:, :, :2].mean(axis=1)


def revolution_setup(s):
    r, m = s.revolution, s.material
    z0 = None
    tau0, tau1 = 0.0, 1.0
    if r.director == "paraboloid":
        d = rv.paraboloid_director(m.Lambda, m.nu, r.a)
    elif r.director == "paraboloid_to_paraboloid":
        d = rv.paraboloid_to_paraboloid_director(m.Lambda, m.nu, r.a_i, r.a_f)
        z0, tau0, tau1 = (lambda rho: r.a_i * np.asarray(rho, float)), r.a_i, r.a_f
    else:
        d = rv.azimuthal_director(r.r_max)
    if not math.isfinite(d.r_max):
        raise SceneError(f"[revolution] director '{r.director}' at Λ = {m.Lambda} has r_max = ∞;"
                         " choose a milder Λ")
    r_lo = r.eps if r.protocol == "annulus" else 0.0
    return d, _rev_protocol(r, d, m.Lambda, tau0, tau1), np.linspace(r_lo, d.r_max, r.n_r), z0


def _rev_protocol(r: RevolutionSpec, d, Lambda, tau0=0.0, tau1=1.0):
    """The [revolution] protocol τ → (r_anchor, λ_anchor) for the director ``d``."""
    ra = r.r_anchor or d.r_max / 4
    return {"centre": lambda: rv.centre_protocol(r.lam0),
            "anchor": lambda: rv.anchor_protocol(ra, Lambda),
            "piecewise": lambda: rv.piecewise_protocol(ra, Lambda, r.tau_switch),
            "annulus": lambda: rv.annulus_protocol(r.eps, Lambda, tau0, tau1)}[r.protocol]()
