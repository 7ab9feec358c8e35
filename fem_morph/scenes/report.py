"""Verdicts and reports: which steps converged or solved, warnings, family tables, ``fem-morph
show`` and ``fem-morph check``."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import userdata
from ..inverse import SOLVED_RMS
from ..io import atomic_write_text
from ..metric import MetricInputError
from .build import build_director, flat_domain, revolution_setup, target_map
from .schema import SHAPE_WORDS, Scene, SceneError
from .store import (
    MANIFEST,
    check_output,
    fingerprint,
    lock_holder,
    member_dir,
    read_json,
    resolved,
)


def inverse_solved(res) -> bool:
    """Whether an inverse result is a solution (``InverseResult.solved``: W_s < 1e-2 in
    ≥ 99 % of the cells and the pin reached); results without that field are judged here by
    the same default criteria."""
    s = getattr(res, "solved", None)
    if s is None:
        return bool(res.converged and res.stats.get("frac_ws_lt_1e-2", 0.0) >= 0.99)
    return bool(s)


def _step_verdict(r: dict) -> str:
    """One step's verdict from its summary: solved / not a solution / converged / not
    converged / skipped."""
    if "skipped" in r:
        return "skipped: " + str(r["skipped"])
    if not r.get("converged"):
        return f"not converged ({r.get('reason')})"
    if "solved" in r:
        return "solved" if r["solved"] else f"not a solution ({r.get('reason')})"
    return "converged"


def run_verdict(results: dict) -> dict:
    """``solved`` (every inverse result a solution and every shape design's activation from
    flat on its target, ``[inverse] shape``; None without an inverse step) and ``steps``: per
    step of the chain its verdict (families: counted over the members)."""
    steps, inv = {}, []

    def one(key, r, where=""):
        if not isinstance(r, dict) or not r:
            return
        v = _step_verdict(r)
        steps.setdefault(key, []).append(f"{where}{v}")
        if key in ("inverse", "shape") and r.get("converged") is not None:
            inv.append(bool(r.get("solved", False)) and bool(r.get("converged")))

    for key in ("inverse", "activate", "relax", "check"):
        if key in results:
            one(key, results[key])
    if isinstance(results.get("activate"), dict) and "shape" in results["activate"]:
        one("shape", results["activate"]["shape"])
    for m in results.get("family", []):
        if m.get("status") == "not finished":
            steps.setdefault("members", []).append(f"{m['dir']}: not finished")
            continue
        if "stats" in m:
            one("inverse", m, f"{m['dir']}: ")
            for key in ("activate", "check"):
                if key in m:
                    one(key, m[key], f"{m['dir']}: ")
            if isinstance(m.get("activate"), dict) and "shape" in m["activate"]:
                one("shape", m["activate"]["shape"], f"{m['dir']}: ")
        elif "n_steps" in m or "ok" in m:
            one("activate" if "n_steps" in m else "revolution",
                dict(m, converged=m.get("converged", m.get("ok"))), f"{m['dir']}: ")
    out = {}
    for key, vs in steps.items():
        if len(vs) == 1 and not vs[0].startswith("members/"):
            out[key] = vs[0]
        else:
            good = sum(v.split(": ", 1)[-1] in ("solved", "converged") for v in vs)
            out[key] = {"ok": good, "of": len(vs), "members": vs}
    return {"solved": (all(inv) if inv else None), "steps": out}


def all_warnings(results) -> list:
    """Every shape-check warning of the run (members prefixed with their folder)."""
    out = []

    def walk(x, where):
        if isinstance(x, dict):
            where = f"{x['dir']}: " if "dir" in x else where
            out.extend(f"{where}{w}" for w in x.get("warnings", []))
            for k, v in x.items():
                if k != "warnings":
                    walk(v, where)
        elif isinstance(x, list):
            for v in x:
                walk(v, where)

    walk(results, "")
    return out


_ALTERNATIVES = ("minimiser", "stats", "branches", "attempts", "starts")
#   (the minimiser's own attempts, an inverse solve's starts, the paths an activation compared:
#    alternatives to the result kept; the result's own converged flag is the verdict)


def all_converged(results):
    """Every step's result converged (True), one did not (False), no step ran (None): the
    steps' own flags, not those of the alternatives a step tried (_ALTERNATIVES)."""
    flags = []

    def walk(x):
        if isinstance(x, dict):
            if "converged" in x and isinstance(x["converged"], (bool, np.bool_)):
                flags.append(bool(x["converged"]))
            if "ok" in x and isinstance(x["ok"], (bool, np.bool_)):
                flags.append(bool(x["ok"]))
            for k, v in x.items():
                if k not in _ALTERNATIVES:
                    walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    walk(results)
    return all(flags) if flags else None


def write_family_table(ctx, values, names):
    """``family_table.md``: per member the inverse solve's convergence and W_s statistics, and
    (chains that simulate the pattern) the activation's distance to the target or to the
    target's bend relaxation, relative to the shape's size."""
    checked = any("check" in m or "activate" in m for m in ctx.results["family"])
    head = ("| member | converged | iterations | time (s) | W_s<0.01 | W_s<0.001 | max W_s | λ min "
            "| λ max |")
    shape = any("shape" in (m.get("activate") or {}) for m in ctx.results["family"])
    if shape:
        head += (" shape design | RMS / size (to the target) | max / size | branch (mirror RMS / "
                 "size) | stable | solved |")
    elif any("check" in m for m in ctx.results["family"]):
        head += " simulated | RMS activation↔relaxation | relaxation↔target |"
    elif checked:
        head += " simulated | RMS activation↔target | coverage of the target |"
    rows = [head, "|---" * (head.count("|") - 1) + "|"]
    for m in ctx.results["family"]:
        st = m.get("stats", {})
        if not st:
            rows.append(f"| {m['dir']} | not finished |" + " |" * (head.count("|") - 3))
            continue
        row = (f"| {m['dir']} | {m['converged']} | {m['iterations']} | {m['time_s']:.2f} | "
               f"{100 * st['frac_ws_lt_1e-2']:.2f} % | {100 * st['frac_ws_lt_1e-3']:.2f} % | "
               f"{st['ws_max']:.3g} | {st['lam_min']:.3f} | {st['lam_max']:.3f} |")
        if checked:
            c = m.get("check") or {}
            a = m.get("activate") or {}
            if shape and "shape" in a:
                sh = a["shape"]
                d = sh["distance"]
                row += (f" {sh['lever']} | {d['rms_rel']:.2e} | {d['max_rel']:.2e} | "
                        f"{d['branch']} ({d['mirror_rms_rel']:.2e}) | {sh['stable']} | "
                        f"{sh['solved']} |")
            elif shape:
                row += f" {a.get('skipped') or '-'} | | | | | |"
            elif "rms_activation_to_relaxation" in c:
                row += (f" {c['converged']} | {c['rms_activation_to_relaxation']:.2e} | "
                        f"{c['rms_relaxation_to_target']:.2e} |")
            elif "distance_to_target" in a:
                d = a["distance_to_target"]
                cov = f"coverage {100 * a['coverage']:.1f} %" if "coverage" in a else ""
                row += f" {a['converged']} | {d['rms'] / d['target_size']:.2e} | {cov} |"
            else:
                row += f" {c.get('skipped') or a.get('skipped') or '-'} | | |"
        rows.append(row)
    atomic_write_text(ctx.out / "family_table.md", "\n".join(rows) + "\n")
    ctx.files.append("family_table.md")


def _check_line(m) -> str:
    """The shape check of a forward member, in a few words."""
    if m.get("cone_angle_deg") is not None:
        return (f"cone β {m['cone_angle_deg']:.3f}° (theory {m['cone_angle_theory_deg']:.3f}°)")
    for key, q in (("sphere_fit", "radius"), ("paraboloid_fit", "a")):
        if key in m:
            return f"{key} {q} {m[key][q]:.4f} (error {100 * m[key]['relative_error']:+.2f} %)"
    if "rim_modes" in m:
        return f"{m['rim_modes']['lobes']} lobes, height {m['rim_modes']['height']:.3f}"
    return m.get("shape_check_error", "")


def write_forward_family_table(ctx):
    rows = ["| member | converged | steps | iterations | time (s) | check |",
            "|---|---|---|---|---|---|"]
    for m in ctx.results["family"]:
        if "converged" not in m:
            rows.append(f"| {m['dir']} | not finished | | | | |")
            continue
        rows.append(f"| {m['dir']} | {m['converged']} | {m['n_steps']} | {m['iterations']} | "
                    f"{m['time_s']:.1f} | {_check_line(m)} |")
    atomic_write_text(ctx.out / "family_table.md", "\n".join(rows) + "\n")
    ctx.files.append("family_table.md")


def _shape_line(a) -> str:
    """The shape design of an activation summary (``[inverse] shape``), in a few words."""
    sh = (a or {}).get("shape") if isinstance(a, dict) else None
    if not sh:
        return ""
    d = sh["distance"]
    return (f"; shape design '{sh['lever']}' activated from flat: RMS {d['rms_rel']:.2e}, max "
            f"{d['max_rel']:.2e} of the size from the target, {d['branch']} branch (mirror "
            f"image {d['mirror_rms_rel']:.2e}), stable={sh['stable']}, solved={sh['solved']}")


def _simulated_line(c) -> str:
    if not c or "rms_activation_to_relaxation" not in c:
        return ""
    return (f"; simulated: converged={c['converged']}, activation ↔ relaxation RMS "
            f"{c['rms_activation_to_relaxation']:.2e}, relaxation ↔ target "
            f"{c['rms_relaxation_to_target']:.2e} (of the size)")


def chain_description(scene: Scene) -> list:
    """The steps a scene runs, one line each (``fem-morph check``)."""
    s, m, a = scene, scene.material, scene.activate
    size = f"h = {s.domain.h:g}" if s.domain.h is not None else \
        f"{s.domain.n_triangles} triangles"
    lines = []
    chain = tuple(s.solve)
    fam = s.family
    if fam is not None:
        vals = [float(v) for v in fam.values]
        how = (f"by continuation from {fam.parameter} = {fam.start:g} (step {fam.step:g})"
               if chain[0] == "inverse" else "each member on its own")
        if chain[0] == "inverse":
            vals = sorted(set(vals) | {float(fam.start)})
        lines.append(f"family: {fam.parameter} ∈ {vals}, {how}; member folders "
                     + ", ".join(f"members/{member_dir(fam.parameter, v)}" for v in vals))
    for step in chain:
        if step == "revolution":
            r = s.revolution
            lines.append(f"revolution: λ(r, τ) of the '{r.director}' director, protocol "
                         f"'{r.protocol}', {r.n_r} radii (no finite elements)")
        elif step == "inverse":
            t = s.target
            what = f"file {t.file}" if t.kind == "file" else f"{t.kind} {t.params or ''}"
            onto = (f"the outline {s.inverse.pin_outline}" if s.inverse.pin_outline
                    else "the reference domain")
            pin = f", pinned onto {onto}" if s.inverse.pin else ""
            lines.append(f"inverse: λ(x, y) for the target {what.strip()}, director "
                         f"'{s.director.name}', ν = {m.nu:g}, Γ = {m.Gamma:g}, {size}{pin}; "
                         "a solution needs W_s < 0.01 in ≥ 99 % of the cells")
        elif step == "relax":
            lines.append(f"relax: the target's bend relaxation on the flat sheet, t = "
                         f"{a.thickness if chain[0] == 'inverse' else s.relax.thickness:g}")
        elif step == "activate":
            lam = a.lam if a.lam != "auto" else ("inverse" if chain[0] == "inverse"
                                                 else "Lambda")
            sheet = ("the inverse's flat sheet" if a.sheet == "inverse" else "the [domain]") \
                if chain[0] == "inverse" else f"the [domain] {s.domain.shape}, {size}"
            if s.inverse.shape:
                lines.append(f"activate: the shape design '{s.inverse.shape}' "
                             f"({SHAPE_WORDS[s.inverse.shape]}) of the inverse's λ, from flat "
                             f"on its flat sheet, director '{s.director.name}', ν = {m.nu:g}, t "
                             f"= {a.thickness:g}; measured against the target and its mirror "
                             "image (rotation and translation only); solved needs RMS ≤ "
                             f"{SOLVED_RMS:g} of the size on the target's branch, stable")
                continue
            lines.append(f"activate: λ = {lam}{f' (Λ = {m.Lambda:g})' if lam == 'Lambda' else ''}"
                         f" on {sheet}, director '{s.director.name}', ν = {m.nu:g}, t = "
                         f"{a.thickness:g}, from {a.start}")
    return lines


def check_inputs(scene: Scene) -> list:
    """Read and check every data file the scene uses, as a run would (a mesh's degenerate
    triangles, orientation, pieces; a field's values; a pin outline): a UserDataError names
    the first problem. Returns one line per file."""
    lines = []
    chain = tuple(scene.solve)
    if scene.target.kind == "file" and ("inverse" in chain or "relax" in chain):
        path = scene.resolve(scene.target.file, "[target] file")
        P, T = userdata.read_surface(path)
        info = userdata.check_surface(P, T, str(path))
        if info["n_boundary_edges"] == 0:
            raise userdata.UserDataError(
                f"{path}: a closed surface (no boundary edges): a sheet to flatten needs a "
                "boundary; cut the surface open")
        lines.append(f"[target] file {scene.target.file}: {info['n_triangles']} triangles, "
                     f"{info['n_vertices']} vertices, one piece")
    if scene.director.name == "file":
        path = scene.resolve(scene.director.file, "[director] file")
        table = userdata._load_table(path, "director")
        what = "per cell" if table.ndim == 1 else "samples x, y, psi"
        if table.ndim == 1:
            userdata.load_cell_values(path, "director")
        else:
            userdata.load_point_field(path, "director")
        lines.append(f"[director] file {scene.director.file}: {len(table)} values ({what})")
    if scene.activate.lam == "file" and "activate" in chain:
        path = scene.resolve(scene.activate.lam_file, "[activate] lam_file")
        userdata.load_point_field(path, "λ", positive=True)
        lines.append(f"[activate] lam_file {scene.activate.lam_file}: samples x, y, lambda")
    if scene.inverse.pin_outline:
        path = scene.resolve(scene.inverse.pin_outline, "[inverse] pin_outline")
        lines.append(f"[inverse] pin_outline {scene.inverse.pin_outline}: "
                     f"{len(userdata.read_outline(path))} vertices")
    return lines


GRID_BYTES_PER_POINT = 600
# the λ grid's peak memory per grid point: 480 B measured (tracemalloc) for sample_grid and the
# CSV text on a 3920-cell disk at 300, 600 and 1200 points a side, plus the PNG's raster


def available_memory() -> int | None:
    """MemAvailable of /proc/meminfo in bytes (None where there is none)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _gib(b) -> str:
    return f"{b / 2**30:.3g} GiB" if b < 2**40 else f"{b / 2**40:.3g} TiB"


def _check_grid(n, what, avail):
    need = GRID_BYTES_PER_POINT * float(n) ** 2
    if avail is not None and need > avail:
        n_max = int((avail / GRID_BYTES_PER_POINT) ** 0.5)
        raise SceneError(f"{what} = {n} needs about {_gib(need)} for its {float(n)**2:.3g} grid "
                         f"points (≈ {GRID_BYTES_PER_POINT} B each); {_gib(avail)} of memory is "
                         f"available here: choose at most {n_max}")
    return need


def _check_analytic(scene: Scene) -> list:
    """Build what needs no mesh and no solve, as a run would: every member's analytic target
    map (and its reference domain), the flat domain, the director, the revolution design."""
    lines, chain, fam = [], tuple(scene.solve), scene.family
    t = scene.target
    if ("inverse" in chain or "relax" in chain) and t.kind not in ("file", "bent_channel"):
        values = [None]
        if fam is not None and fam.parameter in t.params or (
                fam is not None and chain[0] == "inverse"):
            values = sorted({float(v) for v in fam.values} | {float(fam.start)})
        for v in values:
            p = dict(t.params, **({fam.parameter: v} if v is not None else {}))
            try:
                dom, R = target_map(t.kind, p, scene.material)
                _check_domain(dom, f"[target] {t.kind}")
                X = np.array([[0.0, 0.0]]) if not getattr(dom, "r_in", 0) else \
                    np.array([[dom.r_in, 0.0]])
                if not np.all(np.isfinite(R(X))):
                    raise SceneError(f"[target] {t.kind} {p}: the map is not finite")
            except SceneError:
                raise
            except (ValueError, ArithmeticError) as e:
                where = f" ({fam.parameter} = {v:g})" if v is not None else ""
                raise SceneError(f"[target] {t.kind}{where}: {e}") from None
        lines.append(f"[target] {t.kind}: the map of every member is defined")
    if "activate" in chain and chain[0] != "inverse" or t.kind == "bent_channel" or (
            "activate" in chain and scene.activate.sheet == "domain"):
        try:
            dom = flat_domain(scene)
        except SceneError:
            raise
        except (ValueError, ArithmeticError) as e:
            raise SceneError(f"[domain]: {e}") from None
        _check_domain(dom, "[domain]")
        lines.append(f"[domain] {type(dom).__name__}: defined")
    if chain[0] != "revolution" and scene.director.name != "file" and not (
            chain[0] == "inverse" and scene.inverse.unknown == "director"):
        try:
            build_director(scene)
        except SceneError:
            raise
        except (ValueError, ArithmeticError) as e:
            raise SceneError(f"[director] {scene.director.name}: {e}") from None
    if chain[0] == "revolution" or scene.activate.lam == "revolution":
        try:
            if chain[0] == "revolution":
                revolution_setup(scene)
        except SceneError:
            raise
        except (ValueError, ArithmeticError) as e:
            raise SceneError(f"[revolution]: {e}") from None
    return lines


def _check_domain(dom, what):
    for k in ("radius", "r_in", "r_out", "a", "b", "length", "height"):
        v = getattr(dom, k, None)
        if v is not None and not (np.isfinite(v) and v > 0):
            raise SceneError(f"{what}: {k} must be a finite number > 0; got {v}")
    if getattr(dom, "r_in", 0) and not dom.r_in < dom.r_out:
        raise SceneError(f"{what}: r_in = {dom.r_in} must be < r_out = {dom.r_out}")


def preflight(scene: Scene) -> list:
    """Every check of the scene that needs no solve, as ``fem-morph check`` and (before any
    solve) ``fem-morph run`` do it: the analytic targets, domain and director
    (:func:`_check_analytic`), every data file (:func:`check_inputs`, with a mesh file's
    boundary), and the grids' memory against what is available. Returns one line per check;
    a SceneError or UserDataError names the first problem."""
    try:
        lines = _check_analytic(scene)
    except MetricInputError as e:
        raise SceneError(str(e)) from None
    lines += check_inputs(scene)
    avail = available_memory()
    o = scene.output
    grids = [("[output] lambda_grid", o.lambda_grid)] if o.lambda_grid else []
    if o.projector:
        grids.append(("[output] projector", o.projector))
    for what, n in grids:
        need = _check_grid(n, what, avail)
        lines.append(f"{what} = {n}: about {_gib(need)} (available: "
                     f"{_gib(avail) if avail is not None else 'unknown'})")
    return lines


def describe(scene: Scene, path=None, out=None) -> str:
    """The validated scene, resolved (every default filled in), its fingerprint and the chain
    it would run, after every check that needs no solve (:func:`preflight`) and, with ``out``,
    of the output folder (:func:`store.check_output`) (``fem-morph check``)."""
    r = resolved(scene)
    out_line = check_output(Path(out), r) if out is not None else None
    lines = [f"scene '{scene.name}'" + (f" ({path})" if path else "") + ": valid",
             f"fingerprint: {fingerprint(r)} (fem-morph {r['fem_morph']})", "chain:"]
    lines += [f"  {x}" for x in chain_description(scene)]
    for k, v in r["inputs"].items():
        lines.append(f"input {k}: {v['path']} (sha256 {v['sha256'][:12]})")
    lines += [f"checked {x}" for x in preflight(scene)]
    if out_line:
        lines.append(f"checked --out {out_line}")
    lines.append("resolved scene:")
    lines += ["  " + x for x in json.dumps(r["scene"], indent=2, ensure_ascii=False,
                                           sort_keys=True).splitlines()]
    return "\n".join(lines)


def _fmt(x, spec):
    try:
        return format(x, spec)
    except (TypeError, ValueError):
        return str(x)


def _member_line(m) -> str:
    if m.get("status") == "not finished":
        return f"  {m['dir']}: not finished"
    if "stats" in m:
        st = m["stats"]
        verdict = "" if m.get("solved", True) or not m.get("converged") else \
            ", NOT A SOLUTION"
        return (f"  {m['dir']}: converged={m.get('converged')}{verdict}, {m.get('iterations')} "
                f"its, W_s<0.01 in {_fmt(100 * st.get('frac_ws_lt_1e-2', float('nan')), '.2f')} "
                f"%, λ in [{_fmt(st.get('lam_min'), '.3f')}, {_fmt(st.get('lam_max'), '.3f')}]"
                + _simulated_line(m.get("check")) + _shape_line(m.get("activate")))
    if "ok" in m:
        return (f"  {m['dir']}: ok={m['ok']}, λ in [{m.get('lam_min')}, {m.get('lam_max')}], "
                f"profile distance {m.get('profile_distance')}")
    if "n_steps" in m:
        return (f"  {m['dir']}: converged={m.get('converged')}, {m.get('iterations')} its, "
                f"{_fmt(m.get('time_s'), '.1f')} s; {_check_line(m)}")
    return f"  {m['dir']}: {m.get('status')}"


def show(result_dir) -> str:
    """A text summary of a run folder: finished, stopped, failed, or interrupted (a killed
    family: its members are read from ``members/``)."""
    folder = Path(result_dir)
    p, mp = folder / "summary.json", folder / MANIFEST
    partial = folder.resolve().parent / f".{folder.resolve().name}.partial"
    if not folder.is_dir():
        if partial.is_dir():
            raise SceneError(f"{result_dir}: no such folder; a run into it was interrupted "
                             f"before it finished: its partial outputs are in {partial} "
                             "(removed by the next run)")
        raise SceneError(f"{result_dir}: no such folder")
    if not p.exists() and not mp.exists():
        raise SceneError(f"{result_dir}: no summary.json (not a fem-morph run folder, or the "
                         "run has not written it yet)")
    d = read_json(p) if p.exists() else {}
    man = read_json(mp) if mp.exists() else {}
    if p.exists() and not d:
        d = {"status": "unreadable summary.json"}
    sc = d.get("scene") or dict(man.get("resolved", {}).get("scene", {}), name=man.get("name"))
    v = d.get("versions", {})
    status = d.get("status", "interrupted (no summary.json)")
    holder = lock_holder(folder)
    if status == "running":
        status = ("running" if holder and not holder.get("stale") else
                  "interrupted (killed before it could finish)" if holder else
                  "running, or interrupted (killed before it could finish)")
    lines = [f"scene: {sc.get('name')}  ({d.get('scene_file') or man.get('scene_file')})",
             f"solve: {sc.get('solve')}   status: {status}   converged: "
             f"{d.get('converged')}   solved: SOLVED"]
    if man.get("fingerprint"):
        lines.append(f"fingerprint: {man['fingerprint'][:12]}")
    if holder:
        lines.append(("a stale lock of a run that is gone (removed by the next run): "
                      if holder.get("stale") else "a run is writing into this folder now: ")
                     + f"pid {holder.get('pid')} on host {holder.get('host')}"
                     + (f", started {holder['started']}" if holder.get("started") else ""))
    if d.get("error"):
        e = d["error"]
        lines.append(f"FAILED in step '{e.get('step')}': {e.get('message')}")
    if d.get("previous_results"):
        lines.append(f"the last finished results are in {d['previous_results']}")
    if partial.is_dir():
        lines.append(f"a later run into this folder was interrupted: its partial outputs are in "
                     f"{partial} (removed by the next run); the results here are unchanged")
    if v:
        lines.append(f"versions: fem_morph {v.get('fem_morph')}, dolfinx {v.get('dolfinx')}, "
                     f"petsc {v.get('petsc')}, {v.get('mpi_ranks')} rank(s)"
                     + (f", git {v['git']}" if v.get("git") else ""))
    if d.get("timings_s"):
        lines.append("timings (s): " + ", ".join(
            f"{k} {_fmt(t, '.2f')}" for k, t in d["timings_s"].items() if t is not None))
    if d.get("built"):
        lines.append("built: " + ", ".join(f"{k}={val}" for k, val in d["built"].items()))
    res = d.get("results", {})
    for key in ("inverse", "activate", "relax"):
        if key in res:
            r = res[key]
            line = f"{key}: converged={r.get('converged')} ({r.get('reason')})"
            if "solved" in r:
                line += f", solved={r['solved']}"
            if "iterations" in r:
                line += f", {r['iterations']} iterations"
            if r.get("stats"):
                st = r["stats"]
                line += (f"; {st.get('n_cells')} cells, W_s<0.01 in "
                         f"{_fmt(100 * st.get('frac_ws_lt_1e-2', float('nan')), '.2f')} %, λ in "
                         f"[{_fmt(st.get('lam_min'), '.4f')}, {_fmt(st.get('lam_max'), '.4f')}]")
            for k in ("cone_angle_deg", "cone_angle_theory_deg"):
                if r.get(k) is not None:
                    line += f"; {k} {r[k]:.3f}"
            if r.get("distance_to_target"):
                line += f"; distance to target rms {r['distance_to_target']['rms']:.3g}"
            line += _shape_line(r)
            lines.append(line)
            lines += [f"  WARNING: {w}" for w in r.get("warnings", [])]
    if "check" in res:
        lines.append("check" + _simulated_line(res["check"]))
    family = res.get("family")
    if (folder / "members").is_dir():  # what is on disk now (a killed run's summary lags)
        listed = {m.get("dir"): m for m in family or []}
        for q in sorted((folder / "members").iterdir()):
            key = f"members/{q.name}"
            if q.name.startswith(".") or (key in listed and listed[key].get("status")
                                          != "not finished"):
                continue
            m = read_json(q / "summary.json")
            if m:
                m.pop("minimiser", None)
                listed[key] = dict(m, dir=key)
        family = list(listed.values())
    if (folder / "members").is_dir():
        for q in sorted((folder / "members").iterdir()):
            if q.name.startswith(".") and q.name.endswith(".partial"):
                lines.append(f"members/{q.name}: an interrupted member's partial outputs "
                             "(removed by the next run)")
    solved = d.get("solved")
    if d.get("status") != "finished":  # what was made so far says nothing of the run
        n_done = sum(m.get("status") != "not finished" for m in family or [])
        state = d.get("status", "interrupted")
        state = "interrupted" if state == "running" else state
        solved = (f"not known ({state}: {n_done} of {len(family)} members finished)"
                  if family else f"not known ({state})")
    lines[1] = lines[1].replace("SOLVED", str(solved))
    for m in family or []:
        lines.append(_member_line(m))
        lines += [f"    WARNING: {w}" for w in m.get("warnings", [])
                  + ((m.get("activate") or {}).get("warnings", []) if isinstance(
                      m.get("activate"), dict) else [])]
    if d.get("warnings"):
        lines.append(f"{len(d['warnings'])} warning(s): see above")
    for key, verdict in (d.get("steps") or {}).items():
        if isinstance(verdict, dict):
            verdict = f"{verdict.get('ok')} of {verdict.get('of')} ok"
        lines.append(f"step {key}: {verdict}")
    lines.append("files: " + ", ".join(d.get("files", [])))
    return "\n".join(lines)
