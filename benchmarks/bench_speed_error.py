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

The second panel: CPU seconds against the fraction of cells with W_s ≥ 10⁻² (one minus the
fraction below it: the cells where the metric is not met).

``--part shell``: the forward shell, the cone activated from flat (Λ = 0.85, ν = 1/2,
t = 0.01): CPU seconds of ``shell.activate`` against |β − arcsin Λ^(1+ν)| (the fitted cone
angle), Koiter and hinge bending; second panel: against the RMS node distance to a reference
solution (Koiter on ``--ref`` triangles, default twice the largest size), the reference's P1
deformed map evaluated at each mesh's flat nodes (barycentric in the reference triangle that
holds the node in the flat plane; a boundary node outside the reference polygon takes the
linear extension of the nearest reference triangle), then rigidly aligned, reflections allowed
(the cone pointing up and down are one shape): ``analysis.distance``. ``--write-meshes DIR``
writes the flat meshes of ``--sizes`` (``disk_<n>.npz``: points, triangles) for such runs. ``--morphoshell DIR ...``
adds MorphoShell's points: the case directories of its runs on the same meshes (``input.vtk``, the
outputs in ``output_using_settings.txt/``, the run's GNU ``time -v`` record ``time_v.txt``),
read by ``fem_morph.shell.morphoshell``: the last output, which must be the one its ``log.txt``
says it wrote at equilibrium at dial factor 1; its CPU time user + sys from ``time_v.txt``.

``--part director``: the director inverse (λ = Λ fixed, director unknown, Γ = 5·10⁻⁴, its
defaults) against the λ-inverse (azimuthal director fixed, Γ = 0.005, its defaults) on the same
cone target: CPU seconds of the solve against the mean W_s over the cells with flat r > 0.3 and
against the fraction of cells with W_s ≥ 10⁻²; the CSV also has |Δψ| (director) and |λ − Λ|
(λ-inverse). Also writes the table block ``director_speed_error`` into docs/speed-error.md
with its provenance sidecar (``provenance.write_block``).

    .venv/bin/python benchmarks/bench_speed_error.py --part inverse --sizes 2000 4500 9000
    .venv/bin/python benchmarks/bench_speed_error.py --part shell --sizes 2000 4500 9000
    .venv/bin/python benchmarks/bench_speed_error.py --part director --sizes 2000 4500 9000

Writes docs/img/<part>_speed_error.png and .csv, each with its provenance sidecar (.json,
benchmarks/provenance.py). ``--plot-only`` re-draws the PNG from the CSV.
"""
import argparse
import csv
import math
import re
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import provenance  # noqa: E402

LAMBDA, NU, GAMMA, T = 0.85, 0.5, 0.005, 0.01
GAMMA_DIRECTOR = 5e-4
R_ERR = 0.3
DOC = "docs/speed-error.md"
BLOCK = "director_speed_error"
MEASURES = {"inverse": [*provenance.LAM_INVERSE, "fem_morph/minimise", "fem_morph/metric.py",
                        "fem_morph/targets.py", "fem_morph/meshing.py", "fem_morph/transfer.py",
                        "fem_morph/directors.py", "benchmarks/bench_speed_error.py"],
            "shell": ["fem_morph/shell", "fem_morph/jit.py", "fem_morph/minimise", "fem_morph/metric.py",
                      "fem_morph/analysis.py", "fem_morph/meshing.py", "fem_morph/transfer.py",
                      "fem_morph/directors.py", "benchmarks/bench_speed_error.py"],
            "director": [*provenance.LAM_INVERSE, "fem_morph/minimise", "fem_morph/metric.py",
                         "fem_morph/targets.py", "fem_morph/meshing.py", "fem_morph/transfer.py",
                         "fem_morph/directors.py", "benchmarks/bench_speed_error.py"]}
LABELS = {"inverse": {"default": "default (multistart, sequencing, condensed Newton)",
                      "single": "single start on the fine mesh",
                      "dynamics": "damped dynamics (the paper's)"},
          "shell": {"koiter": "Koiter", "hinge": "hinge",
                    "morphoshell": "MorphoShell (damped dynamics, C++)"},
          "director": {"lambda": "λ-inverse (director fixed, λ unknown)",
                       "director": "director inverse (λ fixed, director unknown)"}}
FIELDS = {"inverse": ["method", "n_cells", "cpu_s", "wall_s", "converged", "iterations",
                      "err_mean", "err_max", "frac_ws_lt_1e-2"],
          "shell": ["method", "n_cells", "cpu_s", "wall_s", "converged", "iterations",
                    "beta_deg", "error_deg", "dist_rms", "dist_max"],
          "director": ["method", "n_cells", "cpu_s", "wall_s", "converged", "solved",
                       "iterations", "ws_mean", "frac_ws_lt_1e-2", "err_mean"]}
PANELS = {"inverse": [("err_mean", "mean |λ − Λ| over r > 0.3 (dimensionless)"),
                      ("frac_ws_ge", "fraction of cells with W_s ≥ 10⁻² (dimensionless)")],
          "shell": [("error_deg", "cone-angle error |β − β*| (deg)"),
                    ("dist_rms", "RMS node distance to the reference (units of R)")],
          "director": [("ws_mean", "mean W_s over r > 0.3 (dimensionless)"),
                       ("frac_ws_ge", "fraction of cells with W_s ≥ 10⁻² (dimensionless)")]}
TITLES = {"inverse": "λ-inverse, cone Λ = 0.85, ν = 1/2, Γ = 0.005",
          "shell": "forward shell, cone Λ = 0.85, ν = 1/2, t = 0.01",
          "director": "director inverse against λ-inverse, cone Λ = 0.85, ν = 1/2"}
XLABELS = {"inverse": "CPU time of the solve (s)", "shell": "CPU time of the activation (s)",
           "director": "CPU time of the solve (s)"}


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


def run_director(n, comm):
    """The λ-inverse and the director inverse of one cone target, each from its default start
    with its default options; W_s and the error of the unknown over the cells with r > 0.3."""
    from fem_morph import directors, inverse, targets
    tg = targets.cone(LAMBDA, NU, n_triangles=n, embed_center=False)
    rows = []
    for method in ("lambda", "director"):
        if method == "lambda":
            P = inverse.InverseProblem(tg, directors.azimuthal(), NU, GAMMA)
        else:
            P = inverse.DirectorProblem(tg, LAMBDA, NU, Gamma=GAMMA_DIRECTOR)
        c0, w0 = time.process_time(), time.perf_counter()
        r = P.solve()
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        c = r.flat_centroids
        far = np.hypot(c[:, 0], c[:, 1]) > R_ERR
        if method == "lambda":
            e = np.abs(r.lam_cells[far] - LAMBDA)
        else:  # |Δψ| to the azimuthal director, modulo π
            d = r.psi_cells - np.arctan2(c[:, 1], c[:, 0]) - math.pi / 2
            e = np.abs(np.angle(np.exp(2j * d)) / 2)[far]
        rows.append({"method": method, "n_cells": r.stats["n_cells"], "cpu_s": cpu,
                     "wall_s": wall, "converged": bool(r.converged), "solved": bool(r.solved),
                     "iterations": r.iterations, "ws_mean": float(np.mean(r.ws_cells[far])),
                     "frac_ws_lt_1e-2": r.stats["frac_ws_lt_1e-2"],
                     "err_mean": float(e.mean())})
    return rows


def shell_shape(sh, res):
    """(flat xy (N, 2), deformed positions (N, 3), triangles (M, 3)) of a serial shell result,
    the triangles indexing the shell's nodes."""
    tri = sh.V.dofmap.list.array.reshape(-1, 3)
    return np.asarray(res.reference, float), np.asarray(res.positions, float), tri


def evaluate_shape(ref, xy):
    """The P1 map of ``ref`` = (flat xy, positions, triangles) at the flat points ``xy`` (K, 2):
    barycentric in the reference triangle holding each point; a point in none (a boundary node
    outside the reference's polygon) takes the linear extension of the triangle whose centroid
    is nearest."""
    import matplotlib.tri as mtri
    from scipy.spatial import cKDTree
    X, P, tri = ref
    xy = np.asarray(xy, float)
    k = np.asarray(mtri.Triangulation(X[:, 0], X[:, 1], tri).get_trifinder()(xy[:, 0], xy[:, 1]))
    out = k < 0
    if out.any():
        k[out] = cKDTree(X[tri].mean(axis=1)).query(xy[out])[1]
    A, B, C = X[tri[k, 0]], X[tri[k, 1]], X[tri[k, 2]]
    M = np.stack([B - A, C - A], axis=-1)                  # (K, 2, 2)
    st = np.linalg.solve(M, (xy - A)[..., None])[..., 0]  # (K, 2)
    w = np.column_stack([1 - st.sum(axis=1), st])
    return np.einsum("kj,kjd->kd", w, P[tri[k]])


def shape_distance(ref, xy, positions):
    """RMS and max node distance of ``positions`` (at the flat points ``xy``) to the reference
    shape, after rigid alignment with reflections allowed."""
    from mpi4py import MPI

    from fem_morph import analysis
    Q = evaluate_shape(ref, xy)
    return analysis.distance(np.asarray(positions, float), Q, MPI.COMM_SELF,
                             allow_reflection=True)


def run_shell(n, comm, with_shapes=False, methods=("koiter", "hinge")):
    from fem_morph import analysis, directors, meshing, shell
    from fem_morph.revolution import cone_angle
    beta_exact = float(cone_angle(LAMBDA, NU))
    rows, shapes = [], []
    for bending in methods:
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
        shapes.append(shell_shape(sh, r) if with_shapes else None)
    return (rows, shapes) if with_shapes else rows


def gnu_time(path):
    """(user + system CPU seconds, elapsed wall seconds) from a GNU ``time -v`` record."""
    text = Path(path).read_text()
    vals = {}
    for key in ("User time (seconds)", "System time (seconds)",
                "Elapsed (wall clock) time (h:mm:ss or m:ss)"):
        m = re.search(re.escape(key) + r":\s*([0-9:.]+)", text)
        if not m:
            raise ValueError(f"{path}: no '{key}' line (not a GNU time -v record)")
        vals[key] = sum(float(v) * 60 ** k for k, v in enumerate(reversed(m.group(1).split(":"))))
    return vals["User time (seconds)"] + vals["System time (seconds)"], vals[key]


def run_morphoshell(case_dir, comm):
    """MorphoShell's point of one run: its last output, read with ``fem_morph.shell.morphoshell``,
    which must be the one its log.txt says it wrote at equilibrium at dial factor 1; the run's
    CPU s from its ``time_v.txt``."""
    from fem_morph import analysis
    from fem_morph.revolution import cone_angle
    from fem_morph.shell import morphoshell
    d = Path(case_dir)
    case = morphoshell.read_input(d / "input.vtk")
    outs = morphoshell.outputs(d / "output_using_settings.txt")
    if not outs:
        raise FileNotFoundError(f"{d}: no MorphoShell outputs")
    o = morphoshell.read_output(outs[-1])
    log = d / "output_using_settings.txt" / "log.txt"
    m = re.search(r"Equilibrium reached\. Writing VTK output .*?stepcount = (\d+)",
                  log.read_text() if log.exists() else "")
    if not (o.dial_factor == 1.0 and m and int(m.group(1)) == o.stepcount):
        raise ValueError(f"{outs[-1]}: not the equilibrium at dial factor 1 (dial factor "
                         f"{o.dial_factor}, step {o.stepcount}; log.txt: "
                         + (f"equilibrium at step {m.group(1)})" if m else "no equilibrium)"))
    beta = analysis.cone_angle(o.positions, comm)
    cpu, wall = gnu_time(d / "time_v.txt")
    row = {"method": "morphoshell", "n_cells": len(case.triangles), "cpu_s": cpu,
           "wall_s": wall, "converged": True, "iterations": o.stepcount,
           "beta_deg": math.degrees(beta),
           "error_deg": math.degrees(abs(beta - float(cone_angle(LAMBDA, NU))))}
    return row, (case.points, o.positions)


def warm(part, comm):
    """Compile the forms on a small mesh so that the first timed solve does not pay the JIT."""
    {"inverse": run_inverse, "shell": run_shell, "director": run_director}[part](500, comm)


def plot(part, csv_path, png_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = list(csv.DictReader(open(csv_path)))
    for r in rows:
        if "frac_ws_lt_1e-2" in r:
            r["frac_ws_ge"] = 1 - float(r["frac_ws_lt_1e-2"])
    panels = PANELS[part]
    fig, axes = plt.subplots(1, len(panels), figsize=(11.5, 5.2))
    markers = {"dynamics": "s-", "morphoshell": "D-", "director": "s-"}
    for ax, (ykey, ylabel) in zip(axes, panels):
        zero = []  # methods whose every value is 0: no point on a log axis, said in the panel
        for k, (method, label) in enumerate(LABELS[part].items()):
            given = [r for r in rows if r["method"] == method and r.get(ykey) not in ("", None)]
            rs = sorted((r for r in given if float(r[ykey]) > 0),
                        key=lambda r: int(r["n_cells"]))
            if given and not rs:
                zero.append((f"C{k}", label.split(" (")[0]))
            if not rs:
                continue
            x = [float(r["cpu_s"]) for r in rs]
            y = [float(r[ykey]) for r in rs]
            line, = ax.plot(x, y, markers.get(method, "o-"), label=label, ms=5)
            for r, xi, yi in zip(rs, x, y):
                ax.annotate(f"{int(r['n_cells']) / 1000:.1f}k", (xi, yi),
                            textcoords="offset points", color=line.get_color(),
                            xytext=(4, 4 if k % 2 == 0 else -11), fontsize=7)
        for i, (colour, label) in enumerate(zero):
            ax.text(0.03, 0.04 + 0.07 * i, f"{label}: 0 at every size (none drawn)",
                    transform=ax.transAxes, color=colour, fontsize=8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set(xlabel=XLABELS[part], ylabel=ylabel)
        ax.grid(alpha=0.3, which="both")
    ref = [r for r in rows if r["method"] == "reference"]
    sub = f" (reference: Koiter, {int(ref[0]['n_cells']) / 1000:.1f}k cells)" if ref else ""
    fig.suptitle(TITLES[part] + sub, fontsize=11)
    h, lab = axes[0].get_legend_handles_labels()
    for ax in axes[1:]:
        for hh, ll in zip(*ax.get_legend_handles_labels()):
            if ll not in lab:
                h.append(hh)
                lab.append(ll)
    fig.legend(h, lab, fontsize=8, title="point labels: triangles (in the method's colour)",
               title_fontsize=7,
               loc="lower center", ncol=min(3, len(lab)))
    fig.tight_layout(rect=(0, 0.1, 1, 0.95))
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


def director_table(rows) -> str:
    """The markdown table of the director part (one row per size and method)."""
    lines = ["| cells | method | CPU s | its | converged | solved | mean W_s (r > 0.3) | "
             "W_s ≥ 1e-2 | mean error (r > 0.3) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (int(r["n_cells"]), r["method"] != "lambda")):
        err = (f"\\|λ − Λ\\| {float(r['err_mean']):.2e}" if r["method"] == "lambda"
               else f"\\|Δψ\\| {float(r['err_mean']):.2e} rad")
        lines.append(f"| {r['n_cells']} | {r['method']} | {float(r['cpu_s']):.2f} | "
                     f"{r['iterations']} | {r['converged']} | {r['solved']} | "
                     f"{float(r['ws_mean']):.2e} | "
                     f"{100 * (1 - float(r['frac_ws_lt_1e-2'])):.2f} % | {err} |")
    return "\n".join(lines)


def write_csv(path, part, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, FIELDS[part], extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--part", choices=("inverse", "shell", "director"), required=True)
    p.add_argument("--sizes", type=int, nargs="+", default=[2000, 4500, 9000])
    p.add_argument("--out", default="docs/img")
    p.add_argument("--plot-only", action="store_true")
    p.add_argument("--dynamics", type=int, nargs="*", default=[],
                   help="(inverse) also the damped dynamics at these sizes")
    p.add_argument("--dyn-cap", type=float, default=120.0, help="dynamics CPU cap (s)")
    p.add_argument("--ref", type=int, default=0,
                   help="(shell) triangles of the Koiter reference (default 2 × the largest size)")
    p.add_argument("--morphoshell", nargs="*", default=[],
                   help="(shell) MorphoShell case directories run on these meshes")
    p.add_argument("--write-meshes", default="",
                   help="(shell) write the flat meshes of --sizes to this folder and stop")
    p.add_argument("--doc", default=DOC, help="(director) the doc whose table block is written")
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out / f"{a.part}_speed_error.csv", out / f"{a.part}_speed_error.png"
    provenance.start()
    if a.write_meshes:
        from fem_morph import meshing
        Path(a.write_meshes).mkdir(parents=True, exist_ok=True)
        for n in a.sizes:
            s = meshing.disk(1.0, n_triangles=n)
            np.savez(Path(a.write_meshes) / f"disk_{n}.npz", points=s.mesh.geometry.x[:, :2],
                     triangles=s.mesh.geometry.dofmap.array.reshape(-1, 3).astype(np.int64))
        return
    if not a.plot_only:
        from mpi4py import MPI
        comm = MPI.COMM_WORLD
        if a.part == "shell" and comm.size > 1:
            sys.exit("--part shell runs serially (the node distance gathers no shapes)")
        warm(a.part, comm)
        rows, shapes = [], []
        for n in a.sizes:
            if a.part == "inverse":
                new = run_inverse(n, comm, a.dyn_cap if n in a.dynamics else None)
            elif a.part == "director":
                new = run_director(n, comm)
            else:
                new, sh = run_shell(n, comm, with_shapes=True)
                shapes += sh
            rows += new
            if comm.rank == 0:
                print(*new, sep="\n", flush=True)
                write_csv(csv_path, a.part, rows)
                provenance.write(csv_path, MEASURES[a.part])
        if a.part == "shell":
            n_ref = a.ref or 2 * max(a.sizes)
            (ref_row,), (ref,) = run_shell(n_ref, comm, True, methods=("koiter",))
            ref_row["method"] = "reference"
            print(ref_row, flush=True)
            for r, (X, P, _) in zip(rows, shapes):
                r.update({"dist_" + k: v for k, v in shape_distance(ref, X, P).items()})
            for d in a.morphoshell:
                row, (X, P) = run_morphoshell(d, comm)
                row.update({"dist_" + k: v for k, v in shape_distance(ref, X, P).items()})
                print(row, flush=True)
                rows.append(row)
            rows.append(ref_row)
            write_csv(csv_path, a.part, rows)
            provenance.write(csv_path, MEASURES[a.part])
        if comm.rank != 0:
            return
    plot(a.part, csv_path, png_path)
    provenance.write(png_path, MEASURES[a.part],
                     extra={"data": csv_path.name} if a.plot_only else None)
    if a.part == "director":
        rows = list(csv.DictReader(open(csv_path)))
        provenance.write_block(a.doc, BLOCK, director_table(rows) + "\n\n"
                               f"Data: `{csv_path.as_posix()}`.", MEASURES[a.part])


if __name__ == "__main__":
    main()
