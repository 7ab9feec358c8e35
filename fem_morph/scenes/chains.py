"""Running a scene: :func:`run`, the run folder's life cycle, and the inverse and revolution
chains (one target, families by continuation); the forward chains are :mod:`.forward`'s."""
from __future__ import annotations

import os
import shutil
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mpi4py import MPI

from .. import inverse, io, meshing, plotting, revolution as rv, targets, userdata
from ..errors import InputError
from ..inverse import carry_pattern, flat_sheet
from ..metric import MetricInputError
from ..userdata import UserDataError
from .build import (
    Progress,
    build_director,
    build_target,
    cell_centroids,
    flat_domain,
    forward_sheet,
    from_base_kw,
    owned_flat_triangles,
    revolution_setup,
    solver_options,
    target_map,
    versions,
    write_grid,
    write_lambda_grid,
)
from .collective import all_arrive, channel
from .forward import (
    member_of,
    run_activate,
    run_activate_family,
    run_check,
    run_relax,
    run_shape,
    scene_title,
)
from .report import (
    all_converged,
    all_warnings,
    inverse_solved,
    preflight,
    run_verdict,
    write_family_table,
)
from .schema import STOP_ENV, Scene, SceneError, SolveFailed, StopRequested
from .store import (
    MANIFEST,
    FolderLock,
    MemberWriter,
    check_folder,
    collect_members,
    fingerprint,
    finished,
    load_state,
    member_dir,
    member_fingerprint,
    prepare_family_folder,
    publish,
    read_json,
    resolved,
    save_state,
    written_entries,
)


@dataclass
class RunContext:
    scene: Scene
    out: Path                  # where this run writes (single runs: a temporary folder)
    comm: object
    progress: Progress
    stop_after: int | None = None
    timings: dict = field(default_factory=dict)
    built: dict = field(default_factory=dict)
    results: dict = field(default_factory=dict)
    files: list = field(default_factory=list)
    computed: int = 0
    cache: dict = field(default_factory=dict)   # built once per run (e.g. Fig 7's channel)
    resolved: dict = field(default_factory=dict)
    overwrite: bool = False
    step: str = "setup"        # what the run is doing (named in a failure)
    members: dict = field(default_factory=dict)  # folder name → {fingerprint, parameters}
    replacing: bool = False    # --overwrite over another scene's results

    def timed(self, key, t0):
        self.timings[key] = self.timings.get(key, 0.0) + time.perf_counter() - t0

    def member_done(self):
        self.computed += 1
        if self.stop_after is not None and self.computed >= self.stop_after:
            raise StopRequested(f"stopped after {self.computed} member(s) as requested; rerun "
                                "to resume")

    def add_member(self, name, parameter, value, path=None):
        """Register a family member: its folder, exact parameters and fingerprint."""
        self.members[name] = {
            "fingerprint": member_fingerprint(self.resolved, value, path),
            "parameters": {parameter: float(value)},
            **({"path_values": [float(v) for v in path]} if path is not None else {})}
        return name

    def is_finished(self, name) -> bool:
        """The member's folder is complete and was made with this run's parameters."""
        fp = self.members[name]["fingerprint"] if name in self.members else None
        ok = finished(self.out, name, fp) if self.comm.rank == 0 else None
        return self.comm.bcast(ok, root=0)

    def member_record(self, name) -> dict:
        return dict(self.members[name])


_API_WORDS = (  # library wording → the scene's
    ("; give a flattening without folds (flat_xy)", " (the target's projection on its best-fit "
     "plane folds: the surface overhangs every plane; a mesh-file target must be a graph over "
     "some plane to start the inverse solve)"),
    ("thickness t must", "[activate] thickness must"),
)


def _scene_message(e) -> str:
    msg = str(e)
    for a, b in _API_WORDS:
        msg = msg.replace(a, b)
    return msg


def _library_input_error(e) -> bool:
    """Bad input named by the library (:class:`errors.InputError`, which every module's input
    error derives from), or a ValueError a library call raised on a scene's values."""
    return isinstance(e, (InputError, ValueError))


def run(scene: Scene, out, comm=None, verbosity=1, stop_after=None, scene_file=None,
        overwrite=False) -> dict:
    """Run a scene into folder ``out``; returns the summary (also in ``out/summary.json``).

    The folder holds ``manifest.json`` (the resolved scene and its fingerprint). A folder
    holding another scene's results is refused (:class:`RunConflict`, the differing keys
    named) unless ``overwrite``. A single run is written into a temporary folder beside
    ``out`` and moved into place when done; a family writes members into ``out/members``
    one by one (a rerun reuses members made with the same parameters). A run that fails
    records ``status: failed``, the error and the step in ``summary.json`` and ``run.log``,
    and re-raises (a library input error as a :class:`SceneError` in the scene's words)."""

    comm = comm or MPI.COMM_WORLD
    channel(comm)  # (the error agreement's own communicator, made while every rank is here)
    out = Path(comm.bcast(str(Path(out).resolve()), root=0))
    if stop_after is None and os.environ.get(STOP_ENV):
        try:
            stop_after = int(os.environ[STOP_ENV])
        except ValueError:
            raise SceneError(f"{STOP_ENV} must be a whole number; got "
                             f"'{os.environ[STOP_ENV]}'") from None
    lock = FolderLock(out, comm).acquire()
    try:
        return _run(scene, out, comm, verbosity, stop_after, scene_file, overwrite, lock)
    finally:
        lock.release()


def _run(scene, out, comm, verbosity, stop_after, scene_file, overwrite, lock):
    """:func:`run` with the folder's lock held."""
    res_scene = resolved(scene)
    fp = fingerprint(res_scene)
    if comm.rank == 0:  # an interrupted swap: the previous folder is still beside
        old = out.parent / f".{out.name}.old"
        if old.exists() and not out.exists():
            os.replace(old, out)
    comm.barrier()
    previous = check_folder(out, res_scene, overwrite, comm)
    # every check that needs no solve, before anything is written or solved (rank 0 reads
    # the files; the error is raised on every rank)
    err = None
    if comm.rank == 0:
        try:
            preflight(scene)
        except (SceneError, UserDataError, MetricInputError) as e:
            err = SceneError(str(e)) if not isinstance(e, SceneError) else e
    err = comm.bcast(err, root=0)
    if err is not None:
        raise err
    single = scene.family is None
    work = out.parent / f".{out.name}.partial" if single else out
    replacing = None
    if comm.rank == 0:
        replacing = overwrite and out.is_dir() and (
            previous.get("fingerprint") != fp if previous is not None
            else any(p.name != "run.log" for p in out.iterdir()))
        if replacing and not single:  # another scene's top-level outputs go
            for p in out.iterdir():
                if p.name not in ("members", "run.log"):
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
        if single:
            # the log runs on across reruns, an interrupted one's (left in work) included
            log = None
            if (work / "run.log").is_file():
                log = (work / "run.log").read_text(errors="replace") + \
                    "(the run above was interrupted before it finished)\n"
            elif (out / "run.log").is_file():
                log = (out / "run.log").read_text(errors="replace")
            if work.exists():
                shutil.rmtree(work)
            work.mkdir(parents=True)
            if log is not None:
                (work / "run.log").write_text(log)
        else:
            out.mkdir(parents=True, exist_ok=True)
    replacing = comm.bcast(replacing, root=0)
    ctx = RunContext(scene, work, comm, Progress(comm, verbosity, work / "run.log"), stop_after,
                     resolved=res_scene, overwrite=overwrite, replacing=replacing)
    t_all = time.perf_counter()
    ctx.progress.info(f"scene '{scene.name}': solve {scene.solve} on {comm.size} rank(s) → {out}"
                      f" (fingerprint {fp[:12]})")
    if lock.stale:
        ctx.progress.info(lock.stale)
    manifest = {"name": scene.name, "fingerprint": fp, "resolved": res_scene,
                "scene_file": str(scene_file) if scene_file else None,
                "kind": "single" if single else "family",
                # (a family's folder keeps what earlier runs wrote, also if this one is killed)
                "written": [] if single else (previous or {}).get("written", [])}
    summary = {"scene": scene.as_dict(), "scene_file": manifest["scene_file"],
               "versions": versions(comm), "fingerprint": fp, "status": "running"}
    io.write_json(work / MANIFEST, manifest, comm)
    io.write_json(work / "summary.json", summary, comm)  # (a killed run leaves "running")
    status, failure, alone = "finished", None, False
    try:
        chain = tuple(scene.solve)
        if chain == ("revolution",):
            run_revolution(ctx)
        elif chain[0] == "inverse" and scene.family is not None:
            run_inverse_family(ctx)
        elif chain[0] == "inverse":
            run_inverse(ctx)
        elif chain == ("activate",) and scene.family is not None:
            run_activate_family(ctx)
        elif chain == ("activate",):
            run_activate(ctx)
        elif chain == ("relax",):
            run_relax(ctx)
    except StopRequested as e:
        status = "stopped"
        ctx.progress.info(str(e))
        summary["stop_reason"] = str(e)
    except BaseException as e:  # noqa: B902 (recorded, then raised again)
        status, failure = "failed", e
        known = isinstance(e, SolveFailed) or _library_input_error(e)
        msg = _scene_message(e) if known else f"{type(e).__name__}: {e}"
        summary["error"] = {"step": ctx.step, "message": msg, "type": type(e).__name__}
        ctx.progress.info(f"FAILED in step '{ctx.step}': {msg}")
        if not known and comm.rank == 0:
            with open(work / "run.log", "a") as f:
                f.write(traceback.format_exc())
        if not all_arrive(comm):  # raised on this rank only: the others wait elsewhere
            alone = True
            e.failed_alone = True  # (read by the command line: it ends the job at once)
            if comm.rank == 0:  # what can be recorded without the other ranks
                summary.update(status="failed", files=sorted(set(ctx.files)))
                io.write_json(work / "summary.json", summary, MPI.COMM_SELF)
    finally:
        if alone:  # no collective call: cli ends the job (collective.end_alone)
            raise failure
        ctx.timings["total"] = time.perf_counter() - t_all
        converged = all_converged(ctx.results)
        summary.update(status=status, converged=converged, timings_s=ctx.timings, built=ctx.built,
                       results=ctx.results, files=sorted(set(ctx.files)),
                       warnings=all_warnings(ctx.results))
        summary.update(run_verdict(ctx.results))
        if status != "finished" and summary["solved"]:  # what was made so far, not the run
            summary["solved"] = None
        ctx.progress.info(f"{status}: converged={summary['converged']}, solved="
                          f"{summary['solved']}, {ctx.timings['total']:.1f} s; summary in "
                          f"{out / 'summary.json'}")
        if single:
            # where the last finished results go is known before the move: say it first
            prev = None
            if status == "failed" and comm.rank == 0 and out.exists():
                if (out / "previous").is_dir() or read_json(out / "summary.json").get(
                        "status") == "finished":
                    prev = "previous/"
            summary["previous_results"] = comm.bcast(prev, root=0)
        io.write_json(work / "summary.json", summary, comm)
        ctx.progress.close()  # run.log complete before the folder moves
        if comm.rank == 0:  # what this folder's runs wrote: what a rerun may replace
            manifest["written"] = written_entries(work)
        io.write_json(work / MANIFEST, manifest, comm)
        comm.barrier()
        if single:
            publish(work, out, status, comm)
            comm.barrier()
    if status == "stopped":
        raise StopRequested(summary["stop_reason"])
    if failure is not None:
        if isinstance(failure, (SceneError, SolveFailed, UserDataError, MetricInputError)) \
                or not _library_input_error(failure):
            raise failure
        raise SceneError(f"{ctx.step}: {_scene_message(failure)}") from failure
    return summary


def _pin(ctx, target):
    """The [inverse] pin of the scene (None when not pinned)."""
    s = ctx.scene
    if not s.inverse.pin:
        return None
    curve = target.reference
    if s.inverse.pin_outline:
        path = s.resolve(s.inverse.pin_outline, "[inverse] pin_outline")
        curve = meshing.Polygon(userdata.read_outline(path).tolist())
        ctx.built["pin_outline"] = str(path)
    loops = target.params.get("boundary_loops", 1)
    if loops != 1:
        raise SceneError(f"[inverse] pin: the target has {loops} boundary loops; pinning "
                         "onto one outline needs a sheet with a single boundary")
    return inverse.Pin(curve, stiffness=s.inverse.pin_stiffness, scale=s.inverse.pin_scale)


def _director_inverse(ctx, target):
    """[inverse] unknown = 'director': :func:`inverse.solve_director` at λ = Λ; returns the
    result and the director it found (per cell)."""
    s = ctx.scene
    pin = _pin(ctx, target)
    ctx.built.update(inverse_forms=True, pin_form=pin is not None, director="(unknown)")
    ctx.step = "inverse"
    ctx.progress.info(f"director inverse at λ = Λ = {s.material.Lambda:g} ...")
    t0 = time.perf_counter()
    res = inverse.solve_director(target, s.material.Lambda, s.material.nu, s.material.Gamma,
                                 pin=pin, options=solver_options(s.inverse))
    ctx.timed("inverse", t0)
    return res, res.director()


def _make_inverse(ctx, target):
    s = ctx.scene
    t0 = time.perf_counter()
    flat_c = None
    if s.director.name == "file":
        mesh = target.mesh
        X = target.X if target.X is not None else inverse.plane_projection(mesh)
        flat_c = owned_flat_triangles(mesh, X).mean(axis=1)
    director = build_director(s, target.mesh, flat_c)
    pin = _pin(ctx, target)
    prob = inverse.InverseProblem(target, director, s.material.nu, s.material.Gamma, pin,
                                  s.inverse.quadrature_degree)
    ctx.timed("build_inverse_forms", t0)
    ctx.built.update(inverse_forms=True, pin_form=prob.k_pin is not None,
                     director=director.name)
    return prob, director


def _inverse_outputs(ctx, folder, target, res, label=""):
    """λ and W_s on the target and on the flat sheet: XDMF, PNGs, lambda_grid."""
    s, comm = ctx.scene, ctx.comm
    mesh = target.mesh
    files = []
    tri = owned_flat_triangles(mesh, res.flat_positions)
    psi = getattr(res, "psi_cells", None)  # the director inverse's unknown
    ws_1pt = getattr(res, "ws_cells_1pt", None)
    if s.output.xdmf:
        fields = {"lambda": res.lam_cells, "W_s": res.ws_cells}
        fields.update({"W_s_1pt": ws_1pt} if ws_1pt is not None else {"psi": psi})
        io.write_xdmf(folder / "target.xdmf", mesh, fields)
        x_saved = mesh.geometry.x.copy()
        mesh.geometry.x[:, :2] = res.flat_positions
        mesh.geometry.x[:, 2] = 0.0
        try:
            io.write_xdmf(folder / "flat.xdmf", mesh, fields)
        finally:
            mesh.geometry.x[:] = x_saved
        files += ["target.xdmf", "flat.xdmf"]
    if s.output.png:
        n_c = mesh.topology.index_map(2).size_global
        member = label or member_of(ctx, folder)
        files += plotting.inverse_pngs(res, folder, mesh, title=lambda what: scene_title(
            ctx, what, member, n_cells=n_c, inverse=True))
    files += write_lambda_grid(folder, tri, res.lam_cells, s.output.lambda_grid, comm,
                               title=scene_title(ctx, "λ(x, y)", label or member_of(
                                   ctx, folder), inverse=True).replace("Lambda", "Λ")
                               .replace("nu =", "ν =").replace("Gamma", "Γ"))
    return files


def _inverse_summary(res, target):
    out = res.summary()
    out["n_cells"] = res.stats.get("n_cells")
    out["target"] = {"name": target.name, "params": target.params}
    out["solved"] = inverse_solved(res)
    if res.converged and not out["solved"]:
        frac = res.stats.get("frac_ws_lt_1e-2", float("nan"))
        why = res.reason.split("not solved: ", 1)[1] if "not solved: " in res.reason else (
            f"W_s < 0.01 in only {100 * frac:.2f} % of cells (needs 99 %)")
        out.setdefault("warnings", []).append(f"the inverse minimum is not a solution: {why}")
    return out


def _forward_after_inverse(ctx, folder, target, res, director):
    """The rest of the chain after an inverse solve: 'activate' (the λ pattern on its flat
    sheet, compared with the target) or 'relax', 'activate' (shell.check_design); None when
    the chain ends at the inverse or the solve failed (nothing to simulate)."""
    chain = tuple(ctx.scene.solve)
    if len(chain) == 1:
        return None
    if not res.converged:
        ctx.progress.info("inverse did not converge: its pattern is not simulated")
        return {"skipped": "the inverse solve did not converge"}
    if chain == ("inverse", "relax", "activate"):
        return run_check(ctx, folder, target, res, director)
    if ctx.scene.inverse.shape:
        return run_shape(ctx, folder, target, res, director, _pin(ctx, target))
    sheet = flat_sheet(target, res, director)
    ctx.built["flat_mesh_from_inverse"] = True
    if ctx.scene.activate.sheet == "domain":
        mesh = forward_sheet(ctx)
        cut = carry_pattern(sheet, mesh, flat_domain(ctx.scene))
        summ = run_activate(ctx, folder, flat_mesh=mesh, lam=cut.lam,
                            director=build_director(ctx.scene, None, cell_centroids(mesh)),
                            target_positions=cut.target_of)
        summ["coverage"] = cut.coverage  # of the target's area, by the [domain]
        return summ
    extra = from_base_kw(ctx, target, sheet) if ctx.scene.activate.start == "base" else {}
    return run_activate(ctx, folder, flat_mesh=sheet.mesh, lam=sheet.lam,
                        director=sheet.director, target_positions=sheet.target_of,
                        extra_kw=extra)


def run_inverse(ctx):
    s, comm = ctx.scene, ctx.comm
    ctx.step = "build target"
    t0 = time.perf_counter()
    target = build_target(s, comm, ctx=ctx)
    ctx.timed("build_target", t0)
    n = comm.allreduce(target.mesh.topology.index_map(2).size_local)
    ctx.built["target_cells"] = n
    ctx.progress.info(f"target '{target.name}': {n} triangles")
    ctx.step = "build inverse forms"
    if s.inverse.unknown == "director":
        res, director = _director_inverse(ctx, target)
    else:
        prob, director = _make_inverse(ctx, target)
        ctx.step = "inverse"
        ctx.progress.info("inverse solve ...")
        t0 = time.perf_counter()
        res = prob.solve(solver_options(s.inverse), start=s.inverse.start)
        ctx.timed("inverse", t0)
    ctx.progress.info(f"inverse: converged={res.converged} ({res.reason}), {res.iterations} "
                      f"iterations, {res.time:.2f} s; W_s<0.01 in "
                      f"{100 * res.stats['frac_ws_lt_1e-2']:.2f} % of cells")
    ctx.results["inverse"] = _inverse_summary(res, target)
    for w in ctx.results["inverse"].get("warnings", []):
        ctx.progress.info(f"WARNING: {w}")
    ctx.step = "inverse outputs"
    t0 = time.perf_counter()
    ctx.files += _inverse_outputs(ctx, ctx.out, target, res)
    ctx.timed("outputs", t0)
    ctx.step = "/".join(s.solve[1:]) or "inverse outputs"
    fwd = _forward_after_inverse(ctx, ctx.out, target, res, director)
    if fwd is not None and tuple(s.solve) == ("inverse", "relax", "activate"):
        ctx.results["check"] = fwd
        ctx.files += fwd.get("files", [])


def _continuation_paths(values, start) -> dict:
    """value → the values a continuation family passes through from ``start`` to it."""
    paths = {start: [start]}
    for side in (+1, -1):
        chain = [start]
        for v in sorted((x for x in values if side * (x - start) > 0),
                        key=lambda x: abs(x - start)):
            chain = chain + [v]
            paths[v] = chain
    return paths


def run_inverse_family(ctx):
    """An inverse family by continuation from ``[family] start``, outward on each side; each
    member written atomically with its exact solver state, so that a resumed family continues
    from the state an uninterrupted run would have (bit for bit on the same ranks)."""
    s, comm, fam = ctx.scene, ctx.comm, ctx.scene.family
    values = sorted(set(float(v) for v in fam.values) | {float(fam.start)})
    paths = _continuation_paths(values, float(fam.start))
    names = {v: ctx.add_member(member_dir(fam.parameter, v), fam.parameter, v, paths[v])
             for v in values}
    prepare_family_folder(ctx)
    done = {v: ctx.is_finished(names[v]) for v in values}
    if all(done.values()):  # nothing to solve, nothing built
        ctx.progress.info(f"family {fam.parameter} ∈ {values}: every member finished before")
        ctx.results["family"] = collect_members(ctx.out, [names[v] for v in values],
                                                 ctx.members)
        if comm.rank == 0:
            write_family_table(ctx, values, names)
        return
    ctx.step = "build target"
    t0 = time.perf_counter()
    target = build_target(s, comm, {fam.parameter: fam.start}, ctx=ctx)
    ctx.timed("build_target", t0)
    n = comm.allreduce(target.mesh.topology.index_map(2).size_local)
    ctx.built["target_cells"] = n
    ctx.step = "build inverse forms"
    prob, director = _make_inverse(ctx, target)
    base_params = dict(s.target.params)

    def set_member(v):
        _, R = target_map(s.target.kind, dict(base_params, **{fam.parameter: v}), s.material,
                           ctx)
        targets.remap(target, R, params={fam.parameter: v})

    def member_converged(v):
        ok = read_json(ctx.out / "members" / names[v] / "summary.json").get("converged") \
            if comm.rank == 0 else None
        return bool(comm.bcast(ok, root=0))

    opt = solver_options(s.inverse)
    n_total, n_done = len(values), sum(done.values())
    ctx.progress.info(f"family {fam.parameter} ∈ {values}: {n} triangles, {n_done} of "
                      f"{n_total} members already finished")
    i_member = [n_done]
    spent = [0.0]  # time in record(): outputs and simulations, not the inverse solves
    ctx.progress.family(n_total, n_done)

    def begin(v):
        """Label the progress lines with the member about to be solved."""
        stage = ctx.progress.member(i_member[0] + 1, f"{fam.parameter} = {v:g}")
        ctx.progress.info(f"{stage}: inverse{ctx.progress.eta(i_member[0])}")

    def record(v, res, extra):
        """Write one finished member atomically."""
        t_rec = t0 = time.perf_counter()
        ctx.step = f"{names[v]}: outputs"
        w = MemberWriter(ctx.out, names[v], comm)
        label = f"{fam.parameter} = {v:+.3f}"
        files = _inverse_outputs(ctx, w.tmp, target, res, label)
        save_state(w.tmp / "state.npz", prob, comm)
        summ = dict(_inverse_summary(res, target), **extra, member=v, files=files + ["state.npz"],
                    **ctx.member_record(names[v]))
        ctx.timed("outputs", t0)
        ctx.step = f"{names[v]}: {'/'.join(s.solve[1:]) or 'outputs'}"
        fwd = _forward_after_inverse(ctx, w.tmp, target, res, director)  # timed inside
        if fwd is not None:
            summ["check" if len(s.solve) == 3 else "activate"] = fwd
            summ["files"] += fwd.get("files", [])
        t0 = time.perf_counter()
        io.write_json(w.tmp / "summary.json", summ, comm)
        w.commit()
        ctx.timed("outputs", t0)
        spent[0] += time.perf_counter() - t_rec
        i_member[0] += 1
        verdict = "" if summ["solved"] or not res.converged else " (not a solution)"
        ctx.progress.bar(i_member[0], n_total, f"{label}: converged={res.converged}{verdict}, "
                         f"{res.iterations} its, {res.time:.2f} s, W_s<0.01 in "
                         f"{100 * res.stats['frac_ws_lt_1e-2']:.2f} %"
                         f"{ctx.progress.eta(i_member[0])}")
        ctx.member_done()

    start = float(fam.start)
    t0 = time.perf_counter()
    try:
        ctx.step = f"{names[start]}: inverse"
        if done[start]:
            ctx.progress.info(f"{names[start]}: finished before, skipped (state loaded)")
            set_member(start)
            load_state(ctx.out / "members" / names[start] / "state.npz", prob, comm)
            start_ok = member_converged(start)
        else:
            begin(start)
            set_member(start)
            prob.reset()
            res = prob.solve(opt, start=s.inverse.start)
            start_ok = res.converged
            record(start, res, {"path": f"solved from the {res.stats['start']} flattening"})
        start_state = prob.problem.state_vector()
        for side in (+1, -1):
            prob.problem.set_state(start_state)
            set_member(start)
            prev, alive, state_from = start, start_ok, None
            for v in sorted((x for x in values if side * (x - start) > 0),
                            key=lambda x: abs(x - start)):
                if not alive:
                    ctx.progress.info(f"{names[v]}: not reached (an earlier member failed)")
                    continue
                if done[v]:
                    ctx.progress.info(f"{names[v]}: finished before, skipped")
                    prev, state_from = v, v
                    alive = member_converged(v)
                    continue
                if state_from is not None:
                    set_member(state_from)
                    load_state(ctx.out / "members" / names[state_from] / "state.npz", prob,
                                comm)
                    state_from = None
                ctx.step = f"{names[v]}: inverse"
                begin(v)
                ctx.progress.detail(f"continuation {fam.parameter}: {prev:+.4f} → {v:+.4f}")
                res = prob.continue_to(set_member, v, prev, fam.step, opt)
                record(v, res, {"path": {"from": prev, "steps": res.minimiser["taus"],
                                         "failed_steps": res.minimiser["failed_steps"]}})
                alive, prev = res.converged, v
    finally:
        ctx.progress.end_family()
        ctx.timings["inverse"] = ctx.timings.get("inverse", 0.0) + (
            time.perf_counter() - t0 - spent[0])
        ctx.results["family"] = collect_members(ctx.out, [names[v] for v in values],
                                                 ctx.members)
        if comm.rank == 0:  # (a table, not a picture: written whatever [output] png says)
            write_family_table(ctx, values, names)


def run_revolution(ctx):
    """λ(r, τ) per family member (pure numpy/scipy: no mesh, no forms), each member written
    atomically; the λ pattern on the flat disk as a grid; the rebuilt profile's distance."""
    s, comm, fam = ctx.scene, ctx.comm, ctx.scene.family
    t0 = time.perf_counter()
    d, prot, r, z0 = revolution_setup(s)
    ctx.built.update(finite_elements=False, director=d.name, r_max=d.r_max)
    names = {float(v): ctx.add_member(member_dir("tau", float(v)), "tau", float(v))
             for v in fam.values}
    prepare_family_folder(ctx)
    n_total = len(names)
    done = {nm: ctx.is_finished(nm) for nm in names.values()}
    n_done = sum(done.values())
    ctx.progress.info(f"revolution family: director '{d.name}', r_max = {d.r_max:.6g}, "
                      f"protocol '{s.revolution.protocol}', {n_total} members ({n_done} "
                      "finished before)")
    i = n_done
    ctx.progress.family(n_total, n_done)
    try:
        for tau, nm in names.items():
            if done[nm]:
                ctx.progress.info(f"{nm}: finished before, skipped")
                continue
            ctx.step = f"{nm}: revolution"
            t1 = time.perf_counter()
            ra, la = prot(tau)
            sol = rv.lambda_solution(d, rv.paraboloid_family(tau), s.material.nu, ra, la, r, z0)
            summ = {"member": tau, "r_anchor": ra, "lam_anchor": la, **sol.summary(),
                    **ctx.member_record(nm)}
            if sol.ok:
                P = rv.rebuild_profile(d, sol.lam_at, r, s.material.nu, dlam=sol.dlam_at)
                summ["profile_distance"] = P.distance_to(lambda p: 0.5 * tau * p**2)
                summ["profile"] = P.summary()
            summ["time_s"] = time.perf_counter() - t1
            w = MemberWriter(ctx.out, nm, comm)
            if comm.rank == 0:
                text = "r,lambda\n" + "".join(f"{a:.12g},{b:.12g}\n" for a, b in zip(r, sol.lam))
                io.atomic_write_text(w.tmp / "lambda_r.csv", text)
                files = ["lambda_r.csv"]
                if s.output.lambda_grid:
                    files += _revolution_grid(w.tmp, r, sol.lam, s.output.lambda_grid, tau,
                                          f"{s.name}  [{names[tau]}]")
                summ["files"] = files
            io.write_json(w.tmp / "summary.json", summ, comm)
            w.commit()
            i += 1
            ctx.progress.bar(i, n_total, f"τ = {tau:+.3f}: ok={sol.ok}, λ in "
                             f"[{summ['lam_min']}, {summ['lam_max']}]{ctx.progress.eta(i)}")
            ctx.member_done()
    finally:
        ctx.progress.end_family()
        ctx.timed("revolution", t0)
        ctx.results["family"] = collect_members(ctx.out, list(names.values()), ctx.members)
        if comm.rank == 0 and s.output.png:
            _revolution_plot(ctx, names)


def _revolution_grid(folder, r, lam, n, tau, head=""):
    """λ(r) of one member on the flat disk (x, y) grid: NaN outside r_lo ≤ r ≤ r_max."""
    R = float(r[-1])
    xs = np.linspace(-R, R, n)
    X, Y = np.meshgrid(xs, xs)
    rr = np.hypot(X, Y)
    ok = np.isfinite(lam)
    V = np.interp(rr, r[ok], lam[ok], left=np.nan, right=np.nan) if ok.sum() > 1 else \
        np.full(rr.shape, np.nan)
    V[(rr < r[0]) | (rr > R)] = np.nan
    return write_grid(folder, xs, xs, V, (head + "\n" if head else "")
                       + f"λ(x, y) of Problem II, τ = {tau:+.3f}", "lambda")


def _revolution_plot(ctx, names):
    curves = []
    for tau, nm in names.items():
        p = ctx.out / "members" / nm / "lambda_r.csv"
        if p.exists():
            a = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
            curves.append((a[:, 0], a[:, 1], f"τ = {tau:.2f}"))
    if curves:
        plotting.line_plot(ctx.out / "lambda_family.png", curves, xlabel="r", ylabel="λ(r, τ)",
                           title=f"{ctx.scene.name}: λ(r, τ)")
        ctx.files.append("lambda_family.png")
