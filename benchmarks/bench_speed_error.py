"""Benchmark: speed against error, one point per mesh size, PNG + CSV + provenance sidecar.

``--part inverse``: the λ-inverse (Problem III) of the cone (Λ = 0.85, ν = 1/2, Γ = 0.005,
azimuthal director): CPU seconds of the solve (the built InverseProblem excluded, its forms
compiled before the first timed solve) against the mean |λ − Λ| over the cells whose flat
centroid has r > 0.3 (the tip is a defect), for the default solve (multistart, mesh sequencing,
condensed Newton), a single start on the fine mesh (``starts=1, coarse=None``) and, with
``--dynamics``, the paper's lightly damped dynamics (semi-implicit Euler with the lumped mass of
fem_morph.minimise.dynamics, dt = 1, damping 0.01·sqrt(2000/N)) from the same start, stopped
when its energy is within 10⁻⁶ (relative) of the default's or after ``--dyn-cap`` CPU seconds
(then marked not converged). The CSV also has the fraction of cells with W_s < 10⁻².

``--part shell``: the forward shell, the cone activated from flat (Λ = 0.85, ν = 1/2,
t = 0.01): CPU seconds of ``shell.activate`` against |β − arcsin Λ^(1+ν)| (the fitted cone
angle), Koiter and hinge bending.

    .venv/bin/python benchmarks/bench_speed_error.py --part inverse --sizes 2000 4500 9000
    .venv/bin/python benchmarks/bench_speed_error.py --part shell --sizes 2000 4500 9000

Writes docs/img/<part>_speed_error.png and .csv, each with its provenance sidecar (.json,
benchmarks/provenance.py). ``--plot-only`` re-draws the PNG from the CSV.
"""
import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import provenance  # noqa: E402

LAMBDA, NU, GAMMA, T = 0.85, 0.5, 0.005, 0.01
R_ERR = 0.3
MEASURES = {"inverse": ["fem_morph/inverse", "fem_morph/minimise", "fem_morph/metric.py",
                        "fem_morph/targets.py", "fem_morph/meshing.py", "fem_morph/transfer.py",
                        "fem_morph/directors.py", "benchmarks/bench_speed_error.py"],
            "shell": ["fem_morph/shell", "fem_morph/minimise", "fem_morph/metric.py",
                      "fem_morph/analysis.py", "fem_morph/meshing.py", "fem_morph/transfer.py",
                      "fem_morph/directors.py", "benchmarks/bench_speed_error.py"]}
LABELS = {"inverse": {"default": "default (multistart, sequencing, condensed Newton)",
                      "single": "single start on the fine mesh",
                      "dynamics": "damped dynamics (the paper's)"},
          "shell": {"koiter": "Koiter", "hinge": "hinge"}}
FIELDS = {"inverse": ["method", "n_cells", "cpu_s", "wall_s", "converged", "iterations",
                      "err_mean", "err_max", "frac_ws_lt_1e-2"],
          "shell": ["method", "n_cells", "cpu_s", "wall_s", "converged", "iterations",
                    "beta_deg", "error_deg"]}


def dynamics(P, E_ref, n, cap, etol=1e-6, check_every=50):
    """The paper's damped dynamics stepped until E ≤ E_ref + etol·|E_ref| or ``cap`` CPU s."""
    from fem_morph.minimise.dynamics import euler_step, lumped_mass

    P.reset()
    pb = P.problem
    dt, gamma = 1.0, 0.01 * math.sqrt(2000 / n)
    c0 = time.process_time()
    x = pb.state_vector()
    v = x.duplicate()
    v.set(0.0)
    g = pb.b.duplicate()
    m = lumped_mass(pb)
    step, reached = 0, False
    while time.process_time() - c0 < cap:
        step += 1
        pb.set_state(x)
        pb.gradient(g)
        euler_step(x, v, g, m, dt, gamma)
        if step % check_every == 0:
            pb.set_state(x)
            E = pb.energy()
            if not math.isfinite(E):
                break
            if E <= E_ref + etol * abs(E_ref):
                reached = True
                break
    pb.set_state(x)
    return P.result(reached, "reached" if reached else "cap", step, pb.energy()), step


def run_inverse(n, comm, dyn_cap=None):
    from fem_morph import directors, inverse, targets
    tg = targets.cone(LAMBDA, NU, n_triangles=n, embed_center=False)
    P = inverse.InverseProblem(tg, directors.azimuthal(), NU, GAMMA)
    rows = []
    runs = [("default", {}), ("single", {"starts": 1, "coarse": None})]
    if dyn_cap:
        runs.append(("dynamics", None))
    E_ref = None
    for method, kw in runs:
        P.reset()
        c0, w0 = time.process_time(), time.perf_counter()
        if kw is None:
            r, its = dynamics(P, E_ref, n, dyn_cap)
        else:
            r = P.solve(**kw)
            its = r.iterations
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        E_ref = r.energy if E_ref is None else E_ref
        rr = np.hypot(r.flat_centroids[:, 0], r.flat_centroids[:, 1])
        e = np.abs(r.lam_cells[rr > R_ERR] - LAMBDA)
        rows.append({"method": method, "n_cells": r.stats["n_cells"], "cpu_s": cpu,
                     "wall_s": wall, "converged": bool(r.converged), "iterations": its,
                     "err_mean": float(e.mean()), "err_max": float(e.max()),
                     "frac_ws_lt_1e-2": r.stats["frac_ws_lt_1e-2"]})
    return rows


def run_shell(n, comm):
    from fem_morph import analysis, directors, meshing, shell
    from fem_morph.revolution import cone_angle
    beta_exact = float(cone_angle(LAMBDA, NU))
    rows = []
    for bending in ("koiter", "hinge"):
        sheet = meshing.disk(1.0, n_triangles=n)
        sh = shell.Shell(sheet, T, bending=bending)
        c0, w0 = time.process_time(), time.perf_counter()
        r = shell.activate(sheet, directors.azimuthal(), NU, LAMBDA, T, shell=sh)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        beta = analysis.cone_angle(r.positions, comm)
        rows.append({"method": bending, "n_cells": sh.n_cells_global, "cpu_s": cpu,
                     "wall_s": wall, "converged": bool(r.converged), "iterations": r.iterations,
                     "beta_deg": math.degrees(beta),
                     "error_deg": math.degrees(abs(beta - beta_exact))})
    return rows


def warm(part, comm):
    """Compile the forms on a small mesh so that the first timed solve does not pay the JIT."""
    if part == "inverse":
        run_inverse(500, comm)
    else:
        run_shell(500, comm)


def plot(part, csv_path, png_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = list(csv.DictReader(open(csv_path)))
    fig, ax = plt.subplots(figsize=(6.4, 5.4))
    ykey = "err_mean" if part == "inverse" else "error_deg"
    for k, (method, label) in enumerate(LABELS[part].items()):
        rs = sorted((r for r in rows if r["method"] == method), key=lambda r: int(r["n_cells"]))
        if not rs:
            continue
        x = [float(r["cpu_s"]) for r in rs]
        y = [float(r[ykey]) for r in rs]
        ax.plot(x, y, "o-", label=label, ms=5)
        for r, xi, yi in zip(rs, x, y):
            ax.annotate(f"{int(r['n_cells']) / 1000:.1f}k", (xi, yi), textcoords="offset points",
                        xytext=(4, 4 if k % 2 == 0 else -11), fontsize=7)
    ax.set_xscale("log")
    ax.set_yscale("log")
    if part == "inverse":
        ax.set(xlabel="CPU time of the solve (s)",
               ylabel="mean |λ − Λ| over r > 0.3 (dimensionless)",
               title="λ-inverse, cone Λ = 0.85, ν = 1/2, Γ = 0.005")
    else:
        ax.set(xlabel="CPU time of the activation (s)", ylabel="cone-angle error |β − β*| (deg)",
               title="forward shell, cone Λ = 0.85, ν = 1/2, t = 0.01")
    ax.legend(fontsize=8, title="point labels: triangles", title_fontsize=7, loc="upper center",
              bbox_to_anchor=(0.5, -0.14))
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(png_path, dpi=120)
    plt.close(fig)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--part", choices=("inverse", "shell"), required=True)
    p.add_argument("--sizes", type=int, nargs="+", default=[2000, 4500, 9000])
    p.add_argument("--out", default="docs/img")
    p.add_argument("--plot-only", action="store_true")
    p.add_argument("--dynamics", type=int, nargs="*", default=[],
                   help="(inverse) also the damped dynamics at these sizes")
    p.add_argument("--dyn-cap", type=float, default=120.0, help="dynamics CPU cap (s)")
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out / f"{a.part}_speed_error.csv", out / f"{a.part}_speed_error.png"
    provenance.start()
    if not a.plot_only:
        from mpi4py import MPI
        comm = MPI.COMM_WORLD
        warm(a.part, comm)
        rows = []
        for n in a.sizes:
            if a.part == "inverse":
                new = run_inverse(n, comm, a.dyn_cap if n in a.dynamics else None)
            else:
                new = run_shell(n, comm)
            rows += new
            if comm.rank == 0:
                print(*new, sep="\n", flush=True)
                with open(csv_path, "w", newline="") as f:
                    w = csv.DictWriter(f, FIELDS[a.part])
                    w.writeheader()
                    w.writerows(rows)
                provenance.write(csv_path, MEASURES[a.part])
        if comm.rank != 0:
            return
    plot(a.part, csv_path, png_path)
    provenance.write(png_path, MEASURES[a.part],
                     extra={"data": csv_path.name} if a.plot_only else None)


if __name__ == "__main__":
    main()
