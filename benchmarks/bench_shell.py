"""Benchmark: forward activation of the cone (Λ = 0.85, ν = 1/2, t = 0.01) from 2k to ~70k
triangles: wall time, path steps, Newton iterations, cone-angle error; a convergence rate in h.
Each size then continues in thickness (t = 0.005, 0.0025, warm-started on the same branch), to
separate the mesh error from the finite-thickness error. ``--compare-direct N`` also runs the
whole path on the N-cell mesh (no mesh sequencing) for the speed ratio in the same run.
``--morphoshell DIR ...`` instead times the Koiter shell against MorphoShell on the inputs of
MorphoShell's runs (``against_morphoshell``; the table block ``bench_shell_morphoshell`` of
docs/shell.md).

    .venv/bin/python benchmarks/bench_shell.py [--sizes 2000 4500 9000 18000 36000 70000]
    .venv/bin/python benchmarks/bench_shell.py --morphoshell RUN_DIR [--repeat 3]

Writes bench-results/shell.md, bench-results/shell.json and bench-results/shell_speed_error.png.
"""
import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import provenance  # benchmarks/provenance.py: the sidecars scripts/stale.py reads
from mpi4py import MPI

from fem_morph import analysis, directors, meshing, plotting, shell
from fem_morph.minimise import minimise
from fem_morph.revolution import cone_angle

Lambda, nu, t = 0.85, 0.5, 0.01  # Λ, ν, thickness (disk radius 1)

p = argparse.ArgumentParser()
p.add_argument("--sizes", type=int, nargs="+", default=[2000, 4500, 9000, 18000])
p.add_argument("--out", default="bench-results")
p.add_argument("--thin", type=float, nargs="*", default=[0.005, 0.0025])
p.add_argument("--compare-direct", type=int, nargs="*", default=[])
p.add_argument("--sphere", type=int, nargs="*", default=[],
               help="also the isotropic sphere (ν = −1, λ = 2/(1 + r²)) at these sizes")
p.add_argument("--bending", default=None, help="koiter or hinge (default: shell.BENDING)")
p.add_argument("--profile", type=int, nargs="*", default=None,
               help="only profile shell.activate of the cone at these sizes (CPU s per phase, "
                    "MUMPS fill, peak memory) and exit")
p.add_argument("--profile-nu", type=float, default=nu)
p.add_argument("--profile-lam", type=float, default=Lambda)
p.add_argument("--profile-t", type=float, default=t)
p.add_argument("--resolve", type=int, nargs="*", default=None,
               help="only the warm re-solves of the cone at these sizes (λ −1 %% in a patch of "
                    "cells, thickness +1 %%; ActivationResult.resolve) and exit")
p.add_argument("--grid", type=int, default=None,
               help="only the robustness grid of cones at this size (Λ × ν × t, ν = −1 the "
                    "sphere cap), one subprocess per case, rows appended to --grid-out; exit")
p.add_argument("--grid-out", default="bench-results/shell_grid.jsonl")
p.add_argument("--grid-timeout", type=float, default=300.0)
p.add_argument("--case", default=None, help=argparse.SUPPRESS)  # one grid case: Λ,ν,t,n
p.add_argument("--morphoshell", nargs="*", default=[],
               help="only fem-morph against MorphoShell on the inputs of these MorphoShell run "
                    "folders (shared/morphoshell/run_case.py; the cone, Λ = 0.85, ν = 1/2), "
                    "a table block written into --doc; exit")
p.add_argument("--repeat", type=int, default=3, help="(--morphoshell) fem-morph runs per case")
p.add_argument("--doc", default="docs/shell.md", help="(--morphoshell) the doc of the table")
args = p.parse_args()
comm = MPI.COMM_WORLD

GRID_LAM = (0.6, 0.7, 0.8, 0.9, 0.95)
GRID_NU = (-1.0, -0.5, 0.0, 0.3, 0.5)
GRID_T = (0.005, 0.01, 0.02)


def grid_case(lam_, nu_, t_, n):
    """One case of the grid: the cone (Λ, ν) with the azimuthal director, or for ν = −1 the
    sphere cap (λ = 2/(1 + r²), Λ unused); shell.activate defaults. Prints one JSON row."""
    import resource
    sheet = meshing.disk(1.0, n_triangles=n)
    t0 = time.process_time()
    if nu_ == -1.0:
        r = shell.activate(sheet, directors.azimuthal(), -1.0,
                           lambda xy: 2.0 / (1.0 + np.sum(xy ** 2, axis=1)), t_)
        err = analysis.sphere_fit(r.positions, comm).params["radius"] - 1.0  # R − 1
    else:
        r = shell.activate(sheet, directors.azimuthal(), nu_, lam_, t_)
        err = math.degrees(analysis.cone_angle(r.positions, comm) - cone_angle(lam_, nu_))
    cpu = time.process_time() - t0
    row = {"Lambda": lam_, "nu": nu_, "t": t_, "n_cells": r.n_cells, "converged": r.converged,
           "fallback": "whole path on the fine mesh" in r.reason, "reason": r.reason,
           "cpu_s": cpu, "newton": r.iterations, "energy": r.energy,
           "levels": [(lv["n_cells"], lv["iterations"], lv["converged"]) for lv in r.levels],
           "error": err, "peak_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    print("ROW " + json.dumps(row), flush=True)


if args.case is not None:
    a = [float(x) for x in args.case.split(",")]
    grid_case(a[0], a[1], a[2], int(a[3]))
    raise SystemExit
if args.grid is not None:
    import subprocess
    import sys
    Path(args.grid_out).parent.mkdir(parents=True, exist_ok=True)
    cases = [(L, n_, tt) for tt in (0.01, 0.005, 0.02) for n_ in GRID_NU for L in GRID_LAM
             if not (n_ == -1.0 and L != GRID_LAM[0])]
    for L, n_, tt in cases:
        try:
            out = subprocess.run([sys.executable, __file__, "--case", f"{L},{n_},{tt},{args.grid}"],
                                 capture_output=True, text=True, timeout=args.grid_timeout).stdout
            rows = [ln[4:] for ln in out.splitlines() if ln.startswith("ROW ")]
            line = rows[0] if rows else json.dumps({"Lambda": L, "nu": n_, "t": tt,
                                                    "error_run": out[-500:]})
        except subprocess.TimeoutExpired:
            line = json.dumps({"Lambda": L, "nu": n_, "t": tt,
                               "timeout_s": args.grid_timeout})
        with open(args.grid_out, "a") as f:
            f.write(line + "\n")
        print(line, flush=True)
    raise SystemExit


def resolves(n):
    """Warm re-solves of the activated n-cell cone (``ActivationResult.resolve``): λ lowered
    by 1 % in the cells within 0.2 of (0.5, 0), then the thickness raised by 1 %, each from
    the state before, with the activation's factor kept (``keep_factor=True``: the symbolic
    analysis reused, the predictor made with the factor) and without the predictor, and with
    the factor freed (analysis again; the first re-solve without a predictor). Newton steps
    and CPU s of each re-solve against the activation; the shape change as node RMS."""
    out = []
    sheet = meshing.disk(1.0, n_triangles=n)
    for keep, predict in ((True, True), (True, False), (False, True)):
        t0 = time.process_time()
        r = shell.activate(sheet, directors.azimuthal(), nu, Lambda, t, keep_factor=keep)
        cpu_act = time.process_time() - t0
        P0 = r.positions.copy()

        def lam_patch(xy):
            near = np.hypot(xy[:, 0] - 0.5, xy[:, 1]) < 0.2
            return np.where(near, 0.99 * Lambda, Lambda)
        rows = []
        for what, kw in (("λ −1 % in a patch", {"lam": lam_patch}),
                         ("thickness +1 %", {"thickness": 1.01 * t})):
            P = r.positions.copy()
            t0 = time.process_time()
            m = r.resolve(predict=predict, **kw)
            rows.append({"change": what, "newton": m.iterations, "converged": m.converged,
                         "predicted": "from the predicted state" in r.reason,
                         "cpu_s": time.process_time() - t0, "energy": r.energy,
                         "rms_change": float(np.sqrt(np.mean(np.sum((r.positions - P) ** 2,
                                                                     axis=1))))})
        out.append({"n_cells": r.n_cells, "keep_factor": keep, "predict": predict,
                    "activate_cpu_s": cpu_act,
                     "resolves": rows,
                     "rms_total": float(np.sqrt(np.mean(np.sum((r.positions - P0) ** 2,
                                                               axis=1))))})
        r.close()
    print(json.dumps(out, indent=1))
    return out


if args.resolve is not None:
    for n in args.resolve:
        resolves(n)
    raise SystemExit


def profile(n, lam_=Lambda, nu_=nu, t_=t):
    """CPU seconds (process time) of each phase of ``shell.activate`` on the n-cell cone, the
    MUMPS fill and memory of the last factorisation, the Newton steps per level, and the peak
    resident memory (ru_maxrss) after each phase."""
    import resource

    from fem_morph.minimise import problem as mproblem
    from fem_morph.shell import activation, energy, koiter

    acc, calls, stack = {}, {}, []

    def wrap(owner, name, label):
        f = getattr(owner, name)

        def g(*a, **k):
            t0 = time.process_time()
            stack.append(label)
            try:
                return f(*a, **k)
            finally:
                stack.pop()
                dt = time.process_time() - t0
                acc[label] = acc.get(label, 0.0) + dt
                calls[label] = calls.get(label, 0) + 1
        setattr(owner, name, g)
        return f

    fill = {}
    orig_fact = mproblem.EnergyProblem.factorise

    def factorise(self, A=None):
        t0 = time.process_time()
        out = orig_fact(self, A)
        F = self._direct.getPC().getFactorMatrix()
        key = "factorise (in saddle checks)" if "saddle checks" in stack else "factorise"
        acc[key] = acc.get(key, 0.0) + time.process_time() - t0
        calls[key] = calls.get(key, 0) + 1
        n_ = self.A.getSize()[0]
        k = fill.get(n_, {}).get("factorisations", 0) + 1
        fill[n_] = {"n": n_, "nnz_A": self.A.getInfo()["nz_used"],
                    "nnz_L": F.getMumpsInfog(29), "mumps_MB": F.getMumpsInfog(19),
                    "factorisations": k}
        return out
    mproblem.EnergyProblem.factorise = factorise
    wrap(koiter, "assemble_matrix", "assembly of the cell form")
    wrap(koiter.PatchEnergyProblem, "hessian", "hessian (assembly + Qᵀ H_q Q)")
    wrap(koiter.PatchEnergyProblem, "energy", "energy")
    wrap(koiter.PatchEnergyProblem, "gradient", "gradient")
    wrap(koiter.PatchBending, "__init__", "patch operators Q")
    wrap(koiter.PatchEnergyProblem, "_setup_pattern", "Hessian pattern")
    wrap(energy.Shell, "__init__", "Shell (all levels)")
    wrap(activation, "negative_curvature", "saddle checks")
    wrap(activation, "_lower_branch", "second branch")
    wrap(activation, "run_path", "path on the coarsest level")
    wrap(activation, "minimise", "Newton on the finer levels")
    from fem_morph.minimise import newton
    if hasattr(newton, "_pcg"):
        wrap(newton, "_pcg", "CG preconditioned by an earlier LDLᵀ")
    solves = {}
    orig_solve = mproblem.EnergyProblem.solve_factorised

    def solve_factorised(self, b, x):
        n_ = self.A.getSize()[0]
        solves[n_] = solves.get(n_, 0) + 1
        return orig_solve(self, b, x)
    mproblem.EnergyProblem.solve_factorised = solve_factorised
    rss = {}
    sheet = meshing.disk(1.0, n_triangles=n)
    rss["mesh"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.process_time()
    w0 = time.perf_counter()
    r = shell.activate(sheet, directors.azimuthal(), nu_, lam_, t_)
    cpu = time.process_time() - t0
    wall = time.perf_counter() - w0
    rss["activate"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    mproblem.EnergyProblem.factorise = orig_fact
    mproblem.EnergyProblem.solve_factorised = orig_solve
    for n_, k in solves.items():
        if n_ in fill:
            fill[n_]["solves"] = k
    h = acc.get("hessian (assembly + Qᵀ H_q Q)", 0) - acc.get("assembly of the cell form", 0)
    acc["Qᵀ H_q Q (hessian − assembly)"] = h
    out = {"n_cells": r.shell.n_cells_global if r.shell else n, "cpu_s": cpu, "wall_s": wall,
           "converged": r.converged, "reason": r.reason, "newton": r.iterations,
           "energy": r.energy, "levels": r.levels, "phases_cpu_s": acc, "calls": calls,
           "fill": sorted(fill.values(), key=lambda d: d["n"]), "peak_rss_MB": rss,
           "load": open("/proc/loadavg").read().split()[:3]}
    print(json.dumps(out, indent=1, default=str))
    return out, r


if args.profile is not None:
    for n in args.profile:
        profile(n, args.profile_lam, args.profile_nu, args.profile_t)
    raise SystemExit


def against_morphoshell(dirs, repeat, doc):
    """fem-morph against MorphoShell on MorphoShell's own cone inputs (Λ = 0.85, ν = ½): for
    each run folder of ``shared/morphoshell/run_case.py`` (``input.vtk``, its outputs,
    ``time_v.txt``) the Koiter shell's ``MorphoShellCase.activate`` with the defaults, ``repeat``
    times (process CPU s, forms compiled before), the node RMS to MorphoShell's equilibrium
    after rigid alignment, reflections allowed (with b̄ = 0 the energy is even in the normal,
    so a shape and its mirror image are equilibria together: the cone pointing up and down,
    as the start picks), both fitted cone angles, MorphoShell's CPU s (GNU
    time, user + sys) and the ratio to the median fem-morph time. Writes the table block
    ``bench_shell_morphoshell`` of ``doc`` with its sidecar."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_speed_error import run_morphoshell  # the run's equilibrium output and CPU s

    from fem_morph.shell import morphoshell
    shell.activate(meshing.disk(1.0, n_triangles=300), directors.azimuthal(), nu, Lambda, t)
    rows = []
    for d in dirs:
        ms, (_, P_ms) = run_morphoshell(d, MPI.COMM_SELF)
        case = morphoshell.read_input(Path(d) / "input.vtk")
        if not np.allclose(case.director_and_lam(nu)[1], Lambda, rtol=0, atol=1e-9):
            raise SystemExit(f"{d}: not the cone's ā (λ = {Lambda} at ν = {nu})")
        cpus = []
        for k in range(repeat):
            t0 = time.process_time()
            r = case.activate(nu)
            cpus.append(time.process_time() - t0)
            if not r.converged:
                raise SystemExit(f"{d}: the activation did not converge: {r.reason}")
            if k < repeat - 1:
                r.close()  # only the last run's shape is measured
        dist = analysis.distance(r.input_positions, P_ms, MPI.COMM_SELF,
                                allow_reflection=not np.any(case.bbar))
        beta = math.degrees(analysis.cone_angle(r.input_positions, MPI.COMM_SELF))
        row = {"case": str(d), "n_cells": ms["n_cells"], "n_nodes": len(case.points),
               "koiter_thickness": case.koiter_thickness, "cpu_s": cpus,
               "iterations": r.iterations, "reason": r.reason, "beta_deg": beta,
               "ms_cpu_s": ms["cpu_s"], "ms_wall_s": ms["wall_s"], "ms_steps": ms["iterations"],
               "ms_beta_deg": ms["beta_deg"], "rms": dist["rms"], "max": dist["max"],
               "ratio": ms["cpu_s"] / float(np.median(cpus))}
        print(json.dumps(row), flush=True)
        rows.append(row)
        r.close()
    exact = math.degrees(float(cone_angle(Lambda, nu)))
    table = provenance.markdown_table(
        ["triangles", "fem-morph CPU s", "Newton its", "MorphoShell CPU s (steps)",
         "MorphoShell / fem-morph", "node RMS (max)", "β − exact: fem-morph, MorphoShell"],
        rows, lambda r: [f"{r['n_cells']:,}".replace(",", " "),
                         ", ".join(f"{c:.2f}" for c in r["cpu_s"]), r["iterations"],
                         f"{r['ms_cpu_s']:.1f} ({r['ms_steps']:,})".replace(",", " "),
                         f"**{r['ratio']:.0f}×**", f"{r['rms']:.2e} ({r['max']:.2e})",
                         f"{r['beta_deg'] - exact:+.4f}°, {r['ms_beta_deg'] - exact:+.4f}°"])
    if doc:
        provenance.write_block(doc, "bench_shell_morphoshell", "\n".join(table),
                               ["fem_morph/shell", "fem_morph/jit.py", "fem_morph/minimise",
                                "fem_morph/metric.py", "fem_morph/analysis.py", "fem_morph/directors.py",
                                "fem_morph/meshing.py", "benchmarks/bench_shell.py",
                                "benchmarks/bench_speed_error.py"])
    print("\n".join(table))


if args.morphoshell:
    against_morphoshell(args.morphoshell, args.repeat, args.doc)
    raise SystemExit
beta_exact = float(cone_angle(Lambda, nu))
rows = []
for n in args.sizes:
    t0 = time.perf_counter()
    sheet = meshing.disk(1.0, n_triangles=n)
    t_mesh = time.perf_counter() - t0
    t1 = time.perf_counter()
    sh = shell.Shell(sheet, t, bending=args.bending)
    t_setup = time.perf_counter() - t1
    r = shell.activate(sheet, directors.azimuthal(), nu, Lambda, t, shell=sh)
    beta = analysis.cone_angle(r.positions, comm)
    levels = "+".join(str(lv["n_cells"]) for lv in r.levels) or "-"
    thin = {}
    for tt in args.thin:  # same branch, thinner sheet
        sh.set_thickness(tt)
        m = minimise(sh.problem, method="auto", max_it=60)
        thin[tt] = {"converged": m.converged, "iterations": m.iterations,
                    "error_deg": math.degrees(abs(analysis.cone_angle(sh.positions(), comm)
                                                  - beta_exact))}
    row = {"n_cells": sh.n_cells_global, "n_dofs": 3 * sh.n_nodes_global, "h": sheet.h,
           "converged": r.converged, "steps": len(r.steps), "failed_steps": r.n_failed,
           "newton_iterations": r.iterations, "time_solve_s": r.time, "time_setup_s": t_setup,
           "time_mesh_s": t_mesh, "beta_deg": math.degrees(beta),
           "error_deg": math.degrees(abs(beta - beta_exact)),
           "s_per_iteration": r.time / max(r.iterations, 1),
           "stretch_fraction": r.stretch_fraction, "levels": levels,
           "thin": {str(k): v for k, v in thin.items()}}
    rows.append(row)
    if comm.rank == 0:
        print(json.dumps(row), flush=True)

direct = []
for n in args.compare_direct:
    sheet = meshing.disk(1.0, n_triangles=n)
    runs = {}
    for mode in ("sequenced", "direct"):
        r = shell.activate(sheet, directors.azimuthal(), nu, Lambda, t,
                           coarse="auto" if mode == "sequenced" else None,
                           bending=args.bending)
        runs[mode] = {"converged": r.converged, "its": r.iterations, "time_s": r.time,
                      "energy": r.energy,
                      "beta_deg": math.degrees(analysis.cone_angle(r.positions, comm))}
    direct.append({"n_cells": r.shell.n_cells_global, **runs})
    if comm.rank == 0:
        print(json.dumps(direct[-1]), flush=True)

sphere = []
for n in args.sphere:  # exact answer: the unit hemisphere (clean h-convergence)
    sheet = meshing.disk(1.0, n_triangles=n)
    r = shell.activate(sheet, directors.uniform(0.0), -1.0, lambda xy: 2 / (1 + (xy**2).sum(1)),
                       t, bending=args.bending)
    f = analysis.sphere_fit(r.positions, comm)
    c = f.params["center"]
    d = analysis.distance_to_surface(r.positions, lambda x: np.linalg.norm(x - c, axis=1) - 1,
                                     comm)
    sphere.append({"n_cells": r.shell.n_cells_global, "h": sheet.h, "converged": r.converged,
                   "its": r.iterations, "time_s": r.time, "rms": d["rms"], "max": d["max"],
                   "radius": f.params["radius"],
                   "levels": "+".join(str(lv["n_cells"]) for lv in r.levels)
                   or "-"})
    if comm.rank == 0:
        print(json.dumps(sphere[-1]), flush=True)

if comm.rank == 0:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "shell.json").write_text(json.dumps({"cone": rows, "direct": direct, "sphere": sphere},
                                               indent=2))
    h = np.array([r["h"] for r in rows])
    e = np.array([r["error_deg"] for r in rows])
    rate = float(np.polyfit(np.log(h), np.log(e), 1)[0]) if len(rows) > 1 else math.nan
    lines = ["# Forward shell benchmark: cone Λ = 0.85, ν = 1/2, t = 0.01",
             "", f"MPI ranks: {comm.size}; exact β = arcsin(Λ^(1+ν)) = "
             f"{math.degrees(beta_exact):.4f}°; method auto (LM-Newton, TAO fallback), "
             "path dt 0.25 adaptive.", "",
             "| triangles | dofs | h | levels | conv | steps (failed) | Newton its | solve s | "
             "setup s | s/it | β (°) | error (°) | "
             + " | ".join(f"error t={tt:g} (its)" for tt in args.thin) + " |",
             "|" + "---|" * (12 + len(args.thin))]
    for r in rows:
        thin_cols = "".join(f" {v['error_deg']:.4f} ({v['iterations']}{'' if v['converged'] else ', NOT converged'}) |"
                            for v in r["thin"].values())
        lines.append(f"| {r['n_cells']} | {r['n_dofs']} | {r['h']:.4f} | {r['levels']} | "
                     f"{r['converged']} | "
                     f"{r['steps']} ({r['failed_steps']}) | {r['newton_iterations']} | "
                     f"{r['time_solve_s']:.1f} | {r['time_setup_s']:.1f} | "
                     f"{r['s_per_iteration']:.3f} | {r['beta_deg']:.4f} | {r['error_deg']:.4f} |"
                     + thin_cols)
    lines += ["", f"Observed rate at t = {t}: error ∝ h^{rate:.2f} (least squares over all sizes).",
              "Levels: the mesh-sequencing chain (path on the first, one Newton solve on each "
              "finer one); Newton its and s/it count every level.", ""]
    for tt in args.thin:
        et = np.array([r["thin"][str(tt)]["error_deg"] for r in rows])
        if len(rows) > 1 and np.all(et > 0):
            lines.append(f"Observed rate at t = {tt}: error ∝ h^"
                         f"{float(np.polyfit(np.log(h), np.log(et), 1)[0]):.2f}.")
    if direct:
        lines += ["", "Mesh sequencing against the whole path on the fine mesh (same run):", "",
                  "| triangles | sequenced its / s | direct its / s | speed-up | "
                  "ΔΠ/Π | Δβ (°) |", "|---|---|---|---|---|---|"]
        for d in direct:
            q, w = d["sequenced"], d["direct"]
            lines.append(f"| {d['n_cells']} | {q['its']} / {q['time_s']:.1f} | {w['its']} / "
                         f"{w['time_s']:.1f} | {w['time_s'] / q['time_s']:.1f}× | "
                         f"{abs(q['energy'] - w['energy']) / w['energy']:.1e} | "
                         f"{abs(q['beta_deg'] - w['beta_deg']):.2e} |")
    if sphere:
        hs = np.array([r["h"] for r in sphere])
        es = np.array([r["rms"] for r in sphere])
        rs = float(np.polyfit(np.log(hs), np.log(es), 1)[0]) if len(sphere) > 1 else math.nan
        lines += ["", f"Isotropic sphere (ν = −1, λ = 2/(1 + r²), t = {t}): distance to the unit "
                  "sphere about the fitted centre:", "",
                  "| triangles | h | levels | conv | Newton its | solve s | RMS | max | fitted R |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in sphere:
            lines.append(f"| {r['n_cells']} | {r['h']:.4f} | {r['levels']} | {r['converged']} | "
                         f"{r['its']} | {r['time_s']:.1f} | {r['rms']:.2e} | {r['max']:.2e} | "
                         f"{r['radius']:.4f} |")
        lines += ["", f"Observed rate: RMS ∝ h^{rs:.2f}."]
    lines.append("")
    (out / "shell.md").write_text("\n".join(lines))
    order = np.argsort([r["n_cells"] for r in rows])
    tt = [rows[i]["time_solve_s"] for i in order]
    curves = [(tt, e[order], f"t = {t}")] + [
        (tt, [rows[i]["thin"][str(x)]["error_deg"] for i in order], f"t = {x} (continued in t)")
        for x in args.thin]
    plotting.line_plot(out / "shell_speed_error.png", curves,
                       xlabel="wall time of the activation (s)", ylabel="cone-angle error (deg)",
                       logx=True, logy=True, markers=True, title="cone Λ=0.85, ν=1/2")
    for f in ("shell.json", "shell.md", "shell_speed_error.png"):
        provenance.write(out / f, ["fem_morph/shell", "fem_morph/jit.py", "fem_morph/minimise",
                                   "fem_morph/metric.py", "fem_morph/analysis.py", "fem_morph/meshing.py",
                                   "fem_morph/transfer.py", "benchmarks/bench_shell.py"])
    print("\n".join(lines))
