"""The forward chains of a scene: activation (one sheet or a family over Λ, t or K), the
relaxation of a target, a design checked by simulation (relaxation against activation), the
shape design activated from flat and measured against its target, and what they write (shapes,
PNGs, positions, projector frames, the design); figure titles for every chain."""
from __future__ import annotations

import copy
import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from .. import analysis, compat, inverse, io, meshing, plotting, projector, shell
from ..inverse import flat_sheet
from ..io import atomic_write_text, gather_rows
from .build import (
    activate_kw,
    activation_lam,
    build_director,
    cell_centroids,
    forward_sheet,
    from_base_kw,
    size_kw,
    target_map,
    write_lambda_grid,
)
from .report import write_forward_family_table
from .schema import FORWARD_FAMILY, SHAPE_WORDS
from .store import MemberWriter, collect_members, member_dir, prepare_family_folder


def scene_title(ctx, what, member="", n_cells=None, thickness=None, inverse=False):
    """A figure's title (plotting.figure_title): the scene, the family member, what is shown,
    and the key parameters: target and its parameters, Λ, ν, Γ (inverse), t (forward), cells."""
    s = ctx.scene
    m = s.material
    params = {}
    if s.target.kind and ("inverse" in s.solve or "relax" in s.solve):
        tp = ", ".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}"
                       for k, v in sorted(s.target.params.items()))
        params["target"] = s.target.kind + (f" ({tp})" if tp else "")
    params.update({"Lambda": float(m.Lambda), "nu": float(m.nu)})
    if inverse:
        params["Gamma"] = float(m.Gamma)
    if thickness is not None:
        params["t"] = float(thickness)
    if n_cells is not None:
        params["cells"] = int(n_cells)
    return plotting.figure_title(s.name, what, member, params)


def member_of(ctx, folder) -> str:
    """The family member a folder holds (members/.NAME.partial or members/NAME), or ""."""
    folder = Path(folder)
    if folder == ctx.out or folder.parent.name != "members":
        return ""
    name = folder.name
    return name[1:-len(".partial")] if name.startswith(".") and name.endswith(".partial") \
        else name


def run_activate(ctx, folder=None, flat_mesh=None, lam=None, director=None,
                 target_positions=None, extra_kw=None):
    """Activate a flat sheet ([domain], or the flat sheet of an inverse solution) and write
    the results into ``folder`` (default: the run folder); returns the summary."""
    s, comm, a = ctx.scene, ctx.comm, ctx.scene.activate
    folder = ctx.out if folder is None else Path(folder)
    if folder == ctx.out:
        ctx.step = "activate"
    if flat_mesh is None:
        flat_mesh = forward_sheet(ctx)
    n_own = compat.owned_cells(flat_mesh)
    centroids = cell_centroids(flat_mesh)
    if director is None:
        director = build_director(s, None, centroids)
    lam_path, label = None, "per cell (inverse)"
    if lam is None:
        lam, lam_path, label = activation_lam(ctx, centroids)
    t0 = time.perf_counter()
    sh = shell.Shell(flat_mesh, a.thickness)
    ctx.timed("build_shell", t0)
    n = comm.allreduce(n_own)
    ctx.built.update(shell=True, shell_cells=n)
    ctx.progress.info(ctx.progress.labelled(f"activation: {n} triangles, t = {a.thickness}, "
                                            f"λ: {label}"))
    t0 = time.perf_counter()
    kw = dict(activate_kw(ctx), lam_path=lam_path)
    kw.update(extra_kw or {})
    res = shell.activate(flat_mesh, director, s.material.nu, lam, a.thickness, shell=sh, **kw)
    ctx.timed("activate", t0)
    summ = res.summary()
    ctx.progress.info(ctx.progress.labelled(
        f"activation: converged={res.converged} ({res.reason}), {len(res.steps)} steps, "
        f"{res.iterations} its, {res.time:.1f} s"))
    summ.update(_shape_checks(s, res, lam, lam_path, target_positions, comm))
    for w in summ.get("warnings", []):
        ctx.progress.info(f"WARNING: {w}")
    t0 = time.perf_counter()
    lam_cells = np.broadcast_to(np.asarray(lam, float), (n_own,)).copy()
    summ["files"] = _forward_outputs(ctx, folder, sh, res, lam_cells, "activated")
    if s.output.projector:
        info = projector.write_frames(folder, res, projector.path_lambda(res, lam,
                                                                          kw.get("lam_path")),
                                      s.output.projector, axis=s.output.projector_axis)
        summ["projector"] = {k: info[k] for k in ("n", "n_frames", "axis", "extent",
                                                  "lam_range")}
        summ["files"] += info["files"]
    ctx.timed("outputs", t0)
    if folder == ctx.out:
        ctx.results["activate"] = summ
        ctx.files += summ["files"]
    return summ


def run_activate_family(ctx):
    """A family of activations: one [material] or [activate] value varied (FORWARD_FAMILY),
    each member activated from flat into its own folder, written atomically and skipped on a
    rerun once finished."""

    s, comm, fam = ctx.scene, ctx.comm, ctx.scene.family
    values = list(dict.fromkeys(float(v) for v in fam.values))
    names = {v: ctx.add_member(member_dir(fam.parameter, v), fam.parameter, v)
             for v in values}
    prepare_family_folder(ctx)
    done = {v: ctx.is_finished(names[v]) for v in values}
    n_done = sum(done.values())
    ctx.progress.info(f"family of activations, {fam.parameter} ∈ {values}: {n_done} of "
                      f"{len(values)} members finished before")
    i = n_done
    ctx.progress.family(len(values), n_done)
    try:
        for v in values:
            if done[v]:
                ctx.progress.info(f"{names[v]}: finished before, skipped")
                continue
            ctx.step = f"{names[v]}: activate"
            stage = ctx.progress.member(i + 1, f"{fam.parameter} = {v:g}")
            ctx.progress.info(f"{stage}: activate{ctx.progress.eta(i)}")
            member = copy.deepcopy(s)
            setattr(getattr(member, FORWARD_FAMILY[fam.parameter]), fam.parameter, v)
            w = MemberWriter(ctx.out, names[v], comm)
            sub = dataclasses.replace(ctx, scene=member)
            try:
                summ = run_activate(sub, w.tmp)
            finally:
                ctx.step = sub.step
            io.write_json(w.tmp / "summary.json", dict(summ, member=v,
                                                       **ctx.member_record(names[v])), comm)
            w.commit()
            i += 1
            ctx.progress.bar(i, len(values), f"{fam.parameter} = {v:g}: converged="
                             f"{summ['converged']}, {summ['iterations']} its, "
                             f"{summ['time_s']:.1f} s{ctx.progress.eta(i)}")
            ctx.member_done()
    finally:
        ctx.progress.end_family()
        ctx.results["family"] = collect_members(ctx.out, [names[v] for v in values],
                                                 ctx.members)
        if comm.rank == 0:
            write_forward_family_table(ctx)


def _shape_checks(s, res, lam, lam_path, target_positions, comm):
    """:func:`analysis.design_checks` for the scene's design: the target (inverse chain), the
    cone angle (azimuthal, uniform λ), the sphere radius, the paraboloid, the rim's lobes
    (hyperbolic path)."""
    name, uniform = s.director.name, np.ndim(lam) == 0 and lam_path is None
    design = None
    if name in ("azimuthal", "sphere_defect", "sphere_smooth") and uniform:
        design = name
    elif name == "paraboloid" and (uniform or s.activate.lam == "revolution"):
        design = name
    elif s.activate.lam == "hyperbolic":
        design = "hyperbolic"
    return analysis.design_checks(res.positions, res.reference, design,
                                  lam=float(lam) if design == "azimuthal" else None,
                                  nu=s.material.nu, design_params=s.director.params,
                                  target_positions=target_positions, comm=comm)


def _forward_outputs(ctx, folder, sh, res, lam_cells, stem, positions=True):
    """Final shape (XDMF: the 3D shape as geometry, with λ, W and the displacement from flat;
    PNG), λ grid, and every kept state's positions."""
    s, comm = ctx.scene, ctx.comm
    files = []
    if s.output.xdmf:
        # the shape as the mesh geometry (3D positions), the displacement from flat as a field;
        # the owned nodes and cells gathered by global node number, written from rank 0
        imap = sh.V.dofmap.index_map
        G = gather_rows(comm, imap.local_range[0] + np.arange(sh.n_nodes))
        pos = gather_rows(comm, sh.w.x.array.reshape(-1, 3)[: sh.n_nodes])
        flat = gather_rows(comm, sh.X[: sh.n_nodes])
        C = gather_rows(comm, np.asarray(imap.local_to_global(
            sh.cell_dofs[: sh.n_cells].ravel())).reshape(-1, 3))
        cf = {"lambda": gather_rows(comm, np.asarray(lam_cells, float)),
              "W": gather_rows(comm, np.asarray(sh.cell_stretch(), float))}
        if comm.rank == 0:
            P = np.empty((len(G), 3))
            P[G] = pos
            X3 = np.zeros((len(G), 3))
            X3[G, :2] = flat
            io.write_surface_xdmf(folder / f"{stem}.xdmf", P, C, cf,
                                  {"displacement": P - X3})
        comm.barrier()
        files.append(f"{stem}.xdmf")
    if s.output.png:
        what = {"activated": "activated shape", "relaxed": "bend relaxation of the target"}
        plotting.surface_png(folder / f"{stem}.png", sh.mesh, sh.cell_stretch(),
                             positions=sh.geometry_positions(),
                             title=scene_title(ctx, f"{what.get(stem, stem)}: "
                                                 f"{res.reason[:60]}", member_of(ctx, folder),
                                                 n_cells=sh.n_cells_global,
                                                 thickness=float(np.asarray(sh.t.value))),
                             scalar_name="membrane energy density W [-]")
        files.append(f"{stem}.png")
    nodes = compat.cell_geometry_nodes(sh.mesh)[: sh.n_cells]
    tri = sh.mesh.geometry.x[nodes][:, :, :2]
    if np.all(np.isfinite(lam_cells)):  # (a bend relaxation programs a metric, not a λ)
        files += write_lambda_grid(folder, tri, lam_cells, s.output.lambda_grid, comm,
                                   title=scene_title(ctx, "programmed λ", member_of(
                                       ctx, folder)).replace("Lambda", "Λ")
                                   .replace("nu =", "ν ="))
    if positions:
        files += _write_positions(ctx, folder, sh, res)
    return files


def _write_positions(ctx, folder, sh, res):
    """Every material point's 3D position at every kept step, nodes sorted by flat (x, y)."""
    fmt = ctx.scene.output.positions
    if fmt == "none":
        return []
    comm = ctx.comm
    states = res.states if res.states else [(res.t_reached, res.positions)]
    imap = sh.V.dofmap.index_map
    g_own = imap.local_range[0] + np.arange(sh.n_nodes)
    g_cells = np.asarray(imap.local_to_global(sh.cell_dofs[: sh.n_cells].ravel())).reshape(-1, 3)
    G = gather_rows(comm, g_own)
    X = gather_rows(comm, sh.X[: sh.n_nodes])
    C = gather_rows(comm, g_cells)
    Ps = [gather_rows(comm, p) for _, p in states]
    if comm.rank != 0:
        return []
    order = np.lexsort((X[:, 1], X[:, 0]))
    rank_of = np.empty(int(G.max()) + 1, dtype=np.int64)
    rank_of[G[order]] = np.arange(len(order))
    t = np.array([tt for tt, _ in states])
    P = np.stack([p[order] for p in Ps])
    cells = rank_of[C]
    if fmt == "npz":
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".npz")
        os.close(fd)
        np.savez(tmp, t=t, reference=X[order], positions=P, cells=cells)
        os.replace(tmp, folder / "positions.npz")
        return ["positions.npz"]
    names = []
    for k, (tt, Pk) in enumerate(zip(t, P)):
        rows = np.column_stack([X[order], Pk])
        text = "x,y,X,Y,Z\n" + "\n".join(",".join(f"{v:.9g}" for v in r) for r in rows) + "\n"
        nm = f"step{k:03d}_t={tt:.4f}.csv"
        atomic_write_text(folder / "positions" / nm, text)
        names.append(f"positions/{nm}")
    return names


def run_check(ctx, folder, target, res, director) -> dict:
    """Relax the target on the flat sheet of an inverse solution and activate its λ pattern
    (shell.check_design), both at [activate] thickness; write both shapes into ``folder``."""
    s, a = ctx.scene, ctx.scene.activate
    t0 = time.perf_counter()
    sheet = flat_sheet(target, res, director)
    ctx.built["flat_mesh_from_inverse"] = True
    ctx.progress.info(f"check: relax the target and activate the λ pattern, t = {a.thickness}")
    kw = activate_kw(ctx)
    if a.start == "base":
        kw.update(from_base_kw(ctx, target, sheet))
    relax_opt = shell.RelaxOptions()
    relax_opt = dataclasses.replace(relax_opt, minimise=dataclasses.replace(
        relax_opt.minimise, method=s.relax.method, max_it=s.relax.max_it))
    check = shell.check_design(sheet, s.material.nu, a.thickness,
                               relax_options=relax_opt, **kw)
    ctx.built["activation_start"] = a.start
    ctx.timed("check", t0)
    summ = check.summary()
    ctx.built.update(shell=True, shell_cells=check.activated.shell.n_cells_global)
    ctx.progress.info(f"check: relax converged={check.relaxed.converged}, activation "
                      f"converged={check.activated.converged} ({check.activated.reason}); "
                      f"activation ↔ relaxation RMS {summ['rms_activation_to_relaxation']:.2e} "
                      f"of the size {check.size:.3g}")
    t0 = time.perf_counter()
    n_own = check.activated.shell.n_cells
    files = _forward_outputs(ctx, folder, check.relaxed.shell, check.relaxed,
                             np.full(n_own, np.nan), "relaxed", positions=False)
    files += _forward_outputs(ctx, folder, check.activated.shell, check.activated,
                              np.asarray(sheet.lam, float), "activated")
    ctx.timed("outputs", t0)
    summ["files"] = files
    return summ


DISTANCE_KEYS = ("rms", "max", "size", "rms_rel", "max_rel", "mirror_rms", "mirror_max",
                 "mirror_rms_rel", "branch")


def run_shape(ctx, folder, target, res, director, pin=None) -> dict:
    """[inverse] shape: :func:`inverse.solve_shape` with the scene's λ-inverse result ``res``
    as the metric design (``start``), activated from flat at [activate] thickness by the
    scene's [activate] path, measured against the target and its mirror image after a rigid
    alignment by rotation and translation only. Writes into ``folder`` the activation as any
    activation (``activated.xdmf``/``.png``, ``positions.npz``, the λ grid) and ``design.npz``
    (:func:`write_design`); returns the activation's summary with ``shape``: the lever, the
    distance (``rms``, ``max``, ``rms_rel``, ``max_rel`` of the target's size, ``mirror_rms``,
    ``mirror_rms_rel``, ``branch``), ``stable``, ``solved`` (RMS ≤ ``inverse.SOLVED_RMS`` of
    the size on the target's branch, a stable state, the λ-inverse a solution) and
    ``reason``. A design that is not solved is also a warning."""
    s, comm, a = ctx.scene, ctx.comm, ctx.scene.activate
    folder = ctx.out if folder is None else Path(folder)
    lever = s.inverse.shape
    ctx.progress.info(ctx.progress.labelled(
        f"shape design '{lever}' ({SHAPE_WORDS.get(lever, lever)}), activated from flat at t = "
        f"{a.thickness:g}"))
    t0 = time.perf_counter()
    sr = inverse.solve_shape(target, director, s.material.nu, a.thickness, lever=lever,
                             Gamma=s.material.Gamma, pin=pin, start=res,
                             refine=s.inverse.refine, activate_kw=activate_kw(ctx))
    ctx.timed("shape", t0)
    act, sheet = sr.activation, sr.sheet
    ctx.built.update(flat_mesh_from_inverse=True, shell=True,
                     shell_cells=act.shell.n_cells_global, programmed_curvature=True)
    d = sr.distance
    shape = {"lever": lever, "converged": bool(act.converged), "solved": bool(sr.solved),
             "reason": sr.reason, "stable": sr.stable, "design_converged": bool(sr.converged),
             "distance": {k: d[k] for k in DISTANCE_KEYS}, "solved_rms": inverse.SOLVED_RMS,
             "bbar_max": sr.stats.get("bbar_max"),
             "refine": {k: v for k, v in sr.stats.get("refine", {}).items() if k != "unrefined"},
             "cpu_s": {k: sr.stats.get(f"cpu_{k}_s")
                       for k in ("bbar", "activation", "refine", "refined_activation")}}
    summ = act.summary()
    summ["shape"] = shape
    ctx.progress.info(ctx.progress.labelled(
        f"shape design: activation converged={act.converged}, RMS {d['rms_rel']:.2e} and max "
        f"{d['max_rel']:.2e} of the size from the target ({d['branch']} branch; mirror image "
        f"{d['mirror_rms_rel']:.2e}), stable={sr.stable}, solved={sr.solved}"))
    if act.converged and not sr.solved:
        summ.setdefault("warnings", []).append(
            f"the shape design does not reach its target: {sr.reason}")
        ctx.progress.info(f"WARNING: {summ['warnings'][-1]}")
    t0 = time.perf_counter()
    files = _forward_outputs(ctx, folder, act.shell, act, np.asarray(sheet.lam, float),
                             "activated")
    files += write_design(folder, target, sr, act, comm)
    ctx.timed("outputs", t0)
    summ["files"] = files
    if folder == ctx.out:
        ctx.results["activate"] = summ
        ctx.files += files
    return summ


def write_design(folder, target, sr, act, comm) -> list:
    """``design.npz`` of a shape design ``sr`` (:class:`inverse.ShapeResult`) and its
    activation ``act``: per cell of the target mesh, in its input order (``cell``), ``lam``,
    ``bbar`` ((n, 3): b̄_xx, b̄_xy, b̄_yy in the flat coordinates, MorphoShell's layout; zeros
    for λ alone) and ``flat_centroid``; per node of the flat sheet, sorted as positions.npz
    (by x, then y), ``reference``, ``target`` (the target there), ``activated`` (the
    activation from flat) and ``activated_aligned`` (moved onto the target by the rotation and
    translation of the distance). Rank 0 writes."""
    mesh = target.mesh
    n_own = compat.owned_cells(mesh)
    cell = gather_rows(comm, np.asarray(mesh.topology.original_cell_index[:n_own], np.int64))
    lam = gather_rows(comm, np.asarray(sr.lam_cells, float))
    B = (np.asarray(sr.bbar_cells, float).reshape(n_own, 2, 2) if sr.bbar_cells is not None
         else np.zeros((n_own, 2, 2)))
    bbar = gather_rows(comm, np.column_stack([B[:, 0, 0], B[:, 0, 1], B[:, 1, 1]]))
    cent = gather_rows(comm, np.asarray(sr.flat_centroids, float))
    X = gather_rows(comm, np.asarray(act.reference, float))
    P = gather_rows(comm, np.asarray(act.positions, float))
    if comm.rank != 0:
        return []
    k = np.argsort(cell)
    o = np.lexsort((X[:, 1], X[:, 0]))
    X, P = X[o], P[o]
    T = np.asarray(sr.sheet.target_of(X), float)
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".npz")
    os.close(fd)
    np.savez(tmp, cell=cell[k], lam=lam[k], bbar=bbar[k], flat_centroid=cent[k], reference=X,
             target=T, activated=P, activated_aligned=analysis.align(P, T, MPI.COMM_SELF))
    os.replace(tmp, Path(folder) / "design.npz")
    return ["design.npz"]


def run_relax(ctx):
    s, comm = ctx.scene, ctx.comm
    ctx.step = "relax"
    dom, R = target_map(s.target.kind, s.target.params, s.material, ctx)
    t0 = time.perf_counter()
    embed = [(0.0, 0.0)] if s.domain.embed_center and not getattr(dom, "r_in", 0) else []
    flat = meshing.mesh_domain(dom, embed=embed, comm=comm, **size_kw(s))
    ctx.timed("build_flat_mesh", t0)
    t0 = time.perf_counter()
    sh = shell.Shell(flat, s.relax.thickness)
    ctx.timed("build_shell", t0)
    ctx.built.update(shell=True, shell_cells=sh.n_cells_global)
    ctx.progress.info(f"bend relaxation of target '{s.target.kind}': {sh.n_cells_global} "
                      f"triangles, t = {s.relax.thickness}")
    t0 = time.perf_counter()
    res = shell.relax(flat, R, s.relax.thickness, method=s.relax.method,
                      max_it=s.relax.max_it, shell=sh)
    ctx.timed("relax", t0)
    summ = res.summary()
    summ["distance_to_target"] = analysis.distance(res.positions, R(res.reference), comm,
                                                   allow_reflection=False)
    P = np.vstack(comm.allgather(np.asarray(res.positions)))
    summ["distance_to_target"]["size"] = float(np.ptp(P, axis=0).max())
    if isinstance(dom, meshing.Disk):
        summ["rim_modes"] = analysis.rim_modes(res.positions, res.reference, dom.radius, comm)
    ctx.results["relax"] = summ
    ctx.progress.info(f"relax: converged={res.converged} ({res.reason}); distance to target "
                      f"rms {summ['distance_to_target']['rms']:.3g}")
    t0 = time.perf_counter()
    ctx.files += _forward_outputs(ctx, ctx.out, sh, res, np.full(sh.n_cells, np.nan), "relaxed")
    ctx.timed("outputs", t0)


