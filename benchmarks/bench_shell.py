"""Benchmark: forward activation of the cone (Λ = 0.85, ν = 1/2, t = 0.01) from 2k to ~70k
triangles: wall time, path steps, Newton iterations, cone-angle error; a convergence rate in h.

    .venv/bin/python benchmarks/bench_shell.py [--sizes 2000 4500 9000 18000 36000 70000]

Writes bench-results/shell.md, bench-results/shell.json and bench-results/shell_speed_error.png.
"""
import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import analysis, directors, meshing, plotting, shell
from fem_morph.revolution import cone_angle

Lambda, nu, t = 0.85, 0.5, 0.01  # Λ, ν, thickness (disk radius 1)

p = argparse.ArgumentParser()
p.add_argument("--sizes", type=int, nargs="+", default=[2000, 4500, 9000, 18000])
p.add_argument("--out", default="bench-results")
args = p.parse_args()
comm = MPI.COMM_WORLD
beta_exact = float(cone_angle(Lambda, nu))
rows = []
for n in args.sizes:
    t0 = time.perf_counter()
    mesh = meshing.disk(1.0, n_triangles=n)
    t_mesh = time.perf_counter() - t0
    t1 = time.perf_counter()
    sh = shell.Shell(mesh, t)
    t_setup = time.perf_counter() - t1
    r = shell.activate(mesh, directors.azimuthal(), nu, Lambda, t, shell=sh)
    beta = analysis.cone_angle(r.positions, comm)
    row = {"n_cells": sh.n_cells_global, "n_dofs": 3 * sh.n_nodes_global, "h": mesh.h,
           "converged": r.converged, "steps": len(r.steps), "failed_steps": r.n_failed,
           "newton_iterations": r.iterations, "time_solve_s": r.time, "time_setup_s": t_setup,
           "time_mesh_s": t_mesh, "beta_deg": math.degrees(beta),
           "error_deg": math.degrees(abs(beta - beta_exact)),
           "s_per_iteration": r.time / max(r.iterations, 1),
           "stretch_fraction": r.stretch_fraction}
    rows.append(row)
    if comm.rank == 0:
        print(json.dumps(row), flush=True)

if comm.rank == 0:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "shell.json").write_text(json.dumps(rows, indent=2))
    h = np.array([r["h"] for r in rows])
    e = np.array([r["error_deg"] for r in rows])
    rate = float(np.polyfit(np.log(h), np.log(e), 1)[0]) if len(rows) > 1 else math.nan
    lines = ["# Forward shell benchmark: cone Λ = 0.85, ν = 1/2, t = 0.01",
             "", f"MPI ranks: {comm.size}; exact β = arcsin(Λ^(1+ν)) = "
             f"{math.degrees(beta_exact):.4f}°; method auto (LM-Newton, TAO fallback), "
             "path dt 0.25 adaptive.", "",
             "| triangles | dofs | h | conv | steps (failed) | Newton its | solve s | setup s "
             "| s/it | β (°) | error (°) |", "|" + "---|" * 11]
    for r in rows:
        lines.append(f"| {r['n_cells']} | {r['n_dofs']} | {r['h']:.4f} | {r['converged']} | "
                     f"{r['steps']} ({r['failed_steps']}) | {r['newton_iterations']} | "
                     f"{r['time_solve_s']:.1f} | {r['time_setup_s']:.1f} | "
                     f"{r['s_per_iteration']:.3f} | {r['beta_deg']:.4f} | {r['error_deg']:.4f} |")
    lines += ["", f"Observed rate: error ∝ h^{rate:.2f} (least squares over all sizes).", ""]
    (out / "shell.md").write_text("\n".join(lines))
    plotting.line_plot(out / "shell_speed_error.png",
                       [([r["time_solve_s"] for r in rows], e, "fem-morph shell (P1 + hinge)")],
                       xlabel="wall time (s)", ylabel="cone-angle error (deg)", logx=True,
                       logy=True, markers=True, title="cone Λ=0.85, ν=1/2, t=0.01")
    print("\n".join(lines))
