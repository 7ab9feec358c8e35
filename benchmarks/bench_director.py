"""Benchmark: the director inverse (λ fixed, director unknown) against the λ-inverse (director
fixed, λ unknown) on the same targets. Run on demand; not a test.

Cases (ν = ½):
- cone: the cone of semi-angle arcsin Λ^(1+ν), Λ = 0.85 (no node at the tip). λ-inverse:
  azimuthal director, Γ = 0.005 (its default), its multistart; director inverse: λ = Λ,
  Γ = 5e-4, from its default start;
- paraboloid: z = ρ²/2 on the annulus 0.2 ρ_cap ≤ ρ ≤ ρ_cap, ρ_cap the image of r_cap = r_max/2
  of the paraboloid director at Λ = 0.8, the flat outer boundary pinned on the circle r_cap.
  λ-inverse: that director (eq. paraboloid director 1), Γ = 0.005; director inverse: λ = Λ,
  Γ = 5e-4.

For each case and mesh size: setup time (problem build: spaces, rigid-mode pins, forms from a
warm JIT cache — every form is compiled once before timing), solve time, iterations (all starts),
the verdict and W_s < 1e-2 fraction, and the ratio of the solve times; for the director inverse
also the mean |Δψ| against the exact director (cone: e_θ over flat r > 0.3; paraboloid: α(r) of
the closed form, either branch).

Writes the markdown table to stdout, to bench-results/director.md, a JSON with every number to
bench-results/director.json and, with --doc, into the block between the markers
``<!-- bench_director -->`` and ``<!-- /bench_director -->`` of that file (appended if absent),
with its provenance sidecar docs/tables/<block>.json (benchmarks/provenance.py).
With --representations: the director inverse alone with each representation of the director
(inverse.REPRESENTATIONS), to bench-results/director_representations.{md,json} and the
block ``bench_director_representations``. With --lam-bounds: the λ-inverse on the twister
τ = 1 (Λ = 0.85, ν = ½, Γ = 0.005), free and with ``lam_bounds=(None, 1)``, for each λ₀ of
--lam-rests (block ``bench_director_lam_bounds``). With --defect: the director at the cone's
apex (the exact director sampled on the mesh, Γ unweighted, at the --gammas too, and Γ weighted
at the cone point) and the twister centre (τ = ½ and 1, λ from the λ-inverse) (block
``bench_director_defect``; also, per row, the cells with W_s ≥ 1e-3 and the farthest of
them from the cone point in mean edge lengths, and the mean |Δψ| over flat r > 0.5). With
--defect-radii k1,k2,...: the cone at the first size with Γ weighted within k mean edge lengths
of the cone point, for each k (block ``bench_director_defect_radius``). With
--defect-gradings g1,g2,...: the cone meshed finer towards its apex (``meshing.Grading``,
"ratio:radius", or "uniform"), at every size the exact director and the default solve (block
``bench_director_defect_grading``).

Usage:
  .venv/bin/python benchmarks/bench_director.py --doc docs/director.md
  .venv/bin/python benchmarks/bench_director.py --sizes 1500,6000 --representations \\
      --doc docs/director.md
  .venv/bin/python benchmarks/bench_director.py --sizes 18000 --lam-bounds --doc docs/director.md
  .venv/bin/python benchmarks/bench_director.py --sizes 3000,12000,48000 --defect \\
      --doc docs/director.md
  .venv/bin/python benchmarks/bench_director.py --sizes 3000 --defect-radii 2,4,6,8,10,12,16 \\
      --doc docs/director.md
  .venv/bin/python benchmarks/bench_director.py --sizes 3000,12000,48000 \\
      --defect-gradings uniform,0.7:1,0.6:0.5,0.5:1,0.33:0.8 --doc docs/director.md
  .venv/bin/python benchmarks/bench_director.py --sizes 1500      # quick
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from fem_morph import compat, directors, inverse, meshing, revolution, targets  # noqa: E402
from fem_morph.inverse import director  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import provenance  # noqa: E402

NU = 0.5
MEASURES = [*provenance.LAM_INVERSE, "fem_morph/minimise", "fem_morph/metric.py",
            "fem_morph/targets.py", "fem_morph/meshing.py", "fem_morph/transfer.py",
            "fem_morph/directors.py", "fem_morph/revolution", "benchmarks/bench_director.py"]
ROOT = Path(__file__).resolve().parents[1]


def _wrap(d):
    return np.angle(np.exp(2j * np.asarray(d))) / 2


def cone_case(n):
    Lam = 0.85
    t = targets.cone(Lam, NU, n_triangles=n, embed_center=False)

    def lam_problem():
        return inverse.InverseProblem(t, directors.azimuthal(), NU, Gamma=0.005)

    def dir_problem(rep="vector"):
        return inverse.DirectorProblem(t, Lam, NU, Gamma=5e-4, representation=rep)

    def psi_error(res):
        c = res.flat_centroids
        r = np.hypot(c[:, 0], c[:, 1])
        e = np.abs(_wrap(res.psi_cells - np.arctan2(c[:, 1], c[:, 0]) - math.pi / 2))
        return float(e[r > 0.3].mean())

    return t, lam_problem, dir_problem, psi_error


def paraboloid_case(n):
    Lam, a = 0.8, 1.0
    design = revolution.paraboloid_director(Lam, NU, a)
    r_cap = 0.5 * design.r_max
    rho_cap = r_cap * math.sqrt(revolution._parab_q(r_cap, Lam ** (1 - NU), 0.0, a))
    t = targets.paraboloid(a, rho_cap, n_triangles=n, hole=0.2 * rho_cap)
    pin = inverse.Pin(meshing.Disk(r_cap))

    def lam_problem():
        return inverse.InverseProblem(t, design.director(), NU, Gamma=0.005, pin=pin)

    def dir_problem(rep="vector"):
        return inverse.DirectorProblem(t, Lam, NU, Gamma=5e-4, pin=pin,
                                                representation=rep)

    def psi_error(res):
        c = res.flat_centroids
        r = np.hypot(c[:, 0], c[:, 1])
        al = _wrap(res.psi_cells - np.arctan2(c[:, 1], c[:, 0]))
        ex = design.alpha(np.minimum(r, design.r_max))
        return float(min(np.abs(_wrap(al - s * ex)).mean() for s in (1, -1)))

    return t, lam_problem, dir_problem, psi_error


CASES = {"cone": cone_case, "paraboloid": paraboloid_case}


def timed(make):
    t0 = time.perf_counter()
    prob = make()
    t1 = time.perf_counter()
    res = prob.solve()
    t2 = time.perf_counter()
    return {"setup_s": t1 - t0, "solve_s": t2 - t1, "iterations": res.iterations,
            "converged": res.converged, "solved": res.solved,
            "frac_ws_lt_1e-2": res.stats["frac_ws_lt_1e-2"], "n_cells": res.stats["n_cells"],
            "reason": res.reason}, res


def run(sizes, cases):
    rows = []
    for name in cases:
        for n in sizes:
            t, lam_problem, dir_problem, psi_error = CASES[name](n)
            lam_problem().solve(starts=1)   # compile (or load) every form before timing
            dir_problem()
            lam, _ = timed(lam_problem)
            dirn, res = timed(dir_problem)
            dirn["psi_err_mean"] = psi_error(res)
            rows.append({"case": name, "n_cells": lam["n_cells"], "lambda_inverse": lam,
                         "director_inverse": dirn,
                         "ratio_solve": dirn["solve_s"] / lam["solve_s"],
                         "ratio_total": (dirn["setup_s"] + dirn["solve_s"])
                         / (lam["setup_s"] + lam["solve_s"])})
            print(f"{name} {lam['n_cells']}: λ-inverse {lam['solve_s']:.2f} s, director "
                  f"{dirn['solve_s']:.2f} s", flush=True)
    return rows


def run_representations(sizes, cases):
    """The director inverse with each representation of the director (same cases)."""
    rows = []
    for name in cases:
        for n in sizes:
            _, _, dir_problem, psi_error = CASES[name](n)
            for rep in inverse.REPRESENTATIONS:
                dir_problem(rep)   # compile before timing
                d, res = timed(lambda: dir_problem(rep))
                d["psi_err_mean"] = psi_error(res)
                d["energy"] = res.energy
                rows.append({"case": name, "representation": rep, **d})
                print(f"{name} {d['n_cells']} {rep}: {d['solve_s']:.2f} s", flush=True)
    return rows


def table_representations(rows) -> str:
    return "\n".join(provenance.markdown_table(
        ("target", "cells", "representation", "solve (s)", "its", "converged", "solved",
         "W_s < 1e-2", "mean \\|Δψ\\| (rad)", "energy"), rows,
        lambda r: (r["case"], r["n_cells"], r["representation"], f"{r['solve_s']:.2f}",
                   r["iterations"], r["converged"], r["solved"],
                   f"{100 * r['frac_ws_lt_1e-2']:.2f} %", f"{r['psi_err_mean']:.3f}",
                   f"{r['energy']:.6g}")))


def run_lam_bounds(sizes, lam_rests, tau=1.0):
    """The twister τ (Λ = 0.85, ν = ½, Γ = 0.005, azimuthal director) by the λ-inverse, free and
    with λ ≤ 1, for each λ₀ (``lam_rest``, W_r's minimum)."""
    rows = []
    for n in sizes:
        t = targets.twister(tau, 0.85, NU, n_triangles=n)
        for lam_rest in lam_rests:
            for bounds in (None, (None, 1.0)):
                t0 = time.perf_counter()
                res = inverse.solve(t, directors.azimuthal(), NU, 0.005, lam_rest=lam_rest,
                                    lam_bounds=bounds)
                st = res.stats
                rows.append({"tau": tau, "n_cells": st["n_cells"], "lam_rest": lam_rest,
                             "bounds": bounds, "time_s": time.perf_counter() - t0,
                             "iterations": res.iterations, "converged": res.converged,
                             "solved": res.solved, "frac_ws_lt_1e-2": st["frac_ws_lt_1e-2"],
                             "frac_ws_lt_1e-3": st["frac_ws_lt_1e-3"], "lam_min": st["lam_min"],
                             "lam_max": st["lam_max"],
                             "frac_at_bounds": st.get("frac_at_bounds", 0.0),
                             "reason": res.reason})
                print(f"twister {st['n_cells']} λ₀ = {lam_rest} bounds {bounds}: "
                      f"{rows[-1]['time_s']:.1f} s, solved {res.solved}", flush=True)
    return rows


def table_lam_bounds(rows) -> str:
    return "\n".join(provenance.markdown_table(
        ("cells", "λ₀", "λ bounds", "time (s)", "its", "converged", "solved", "W_s < 1e-2",
         "W_s < 1e-3", "λ min", "λ max", "cells on a bound"), rows,
        lambda r: (r["n_cells"], f"{r['lam_rest']:g}", "none" if r["bounds"] is None else "λ ≤ 1",
                   f"{r['time_s']:.1f}", r["iterations"], r["converged"], r["solved"],
                   f"{100 * r['frac_ws_lt_1e-2']:.2f} %", f"{100 * r['frac_ws_lt_1e-3']:.2f} %",
                   f"{r['lam_min']:.3f}", f"{r['lam_max']:.3f}",
                   f"{100 * r['frac_at_bounds']:.2f} %")))


def _cone_psi(res):
    """|Δψ| (deg) against e_θ: (mean over flat r > 0.3, its 99th percentile, mean over flat
    r > 0.5)."""
    c = res.flat_centroids
    r = np.hypot(c[:, 0], c[:, 1])
    e = np.degrees(np.abs(_wrap(res.psi_cells - np.arctan2(c[:, 1], c[:, 0]) - math.pi / 2)))
    return (float(e[r > 0.3].mean()), float(np.percentile(e[r > 0.3], 99)),
            float(e[r > 0.5].mean()))


def _missing(target, ws, defects):
    """The cells with W_s ≥ 1e-3: (how many, the largest distance of their target centroid
    from the nearest defect point in mean edge lengths; nan without defects or misses)."""
    mesh = target.mesh
    miss = np.asarray(ws) >= 1e-3
    if not miss.any() or len(defects) == 0:
        return int(miss.sum()), float("nan")
    n = compat.owned_cells(mesh)
    Y = mesh.geometry.x[compat.cell_geometry_nodes(mesh)[:n]].mean(axis=1)[miss]
    d = np.min(np.linalg.norm(Y[:, None, :] - np.asarray(defects)[None], axis=2), axis=1)
    return int(miss.sum()), float(d.max() / director.mean_edge(mesh))


def _defect_row(case, n_cells, weight, Gamma, t, res, psi, radius, missing=(0, float("nan"))):
    st = res.stats
    return {"case": case, "n_cells": n_cells, "weight": weight, "Gamma": Gamma, "time_s": t,
            "iterations": res.iterations, "converged": res.converged, "solved": res.solved,
            "frac_ws_lt_1e-3": st["frac_ws_lt_1e-3"], "frac_ws_lt_1e-2": st["frac_ws_lt_1e-2"],
            "psi_mean_deg": psi[0], "psi_p99_deg": psi[1], "psi_far_deg": psi[2],
            "defect_radius": radius, "n_missing": missing[0], "missing_reach": missing[1],
            "reason": res.reason}


def run_defect(sizes, gammas, twister_n):
    """The director inverse at the cone's apex: for each size the exact director sampled on the
    mesh (u = X, ψ = θ + π/2: W_s of the discretisation alone), the solve with Γ unweighted
    (``defects=None``) and the default (Γ weighted at the cone point); at the first size also Γ
    unweighted at each of ``gammas``; then the twister τ = ½ and 1 at ``twister_n`` cells with
    λ from the λ-inverse (azimuthal director, Γ = 0.005), unweighted and weighted."""
    Lam, rows = 0.85, []
    for k, n in enumerate(sizes):
        t = targets.cone(Lam, NU, n_triangles=n, embed_center=False)
        prob = inverse.DirectorProblem(t, Lam, NU)
        prob.reset(flat_xy=t.X, psi=lambda c: np.arctan2(c[:, 1], c[:, 0]) + math.pi / 2)
        ws = prob._ws_cells()
        cells = len(ws)
        miss = _missing(t, ws, prob.defects)
        rows.append({"case": "cone", "n_cells": cells, "weight": "exact director", "Gamma": 0,
                     "frac_ws_lt_1e-3": float(np.mean(ws < 1e-3)),
                     "frac_ws_lt_1e-2": float(np.mean(ws < 1e-2)),
                     "defect_radius": prob.defect_radius, "n_missing": miss[0],
                     "missing_reach": miss[1]})
        runs = [(None, 5e-4), ("auto", 5e-4)]
        if k == 0:
            runs[1:1] = [(None, g) for g in gammas]
        for defects, G in runs:
            t0 = time.perf_counter()
            res = inverse.solve_director(t, Lam, NU, Gamma=G, defects=defects)
            dt = time.perf_counter() - t0
            rows.append(_defect_row("cone", res.stats["n_cells"],
                                    "none" if defects is None else "at the cone point", G, dt,
                                    res, _cone_psi(res), res.stats["defect_radius"],
                                    _missing(t, res.ws_cells, prob.defects)))
            print(f"cone {res.stats['n_cells']} {rows[-1]['weight']} Γ = {G:g}: {dt:.1f} s, "
                  f"W_s < 1e-3 {100 * rows[-1]['frac_ws_lt_1e-3']:.2f} %", flush=True)
    for tau in (0.5, 1.0):
        t = targets.twister(tau, Lam, NU, n_triangles=twister_n)
        lam = inverse.solve(t, directors.azimuthal(), NU, 0.005).lam_cells
        for defects in (None, "auto"):
            t0 = time.perf_counter()
            res = inverse.solve_director(t, lam, NU, defects=defects)
            dt = time.perf_counter() - t0
            rows.append(_defect_row(f"twister τ = {tau:g}", res.stats["n_cells"],
                                    "none" if defects is None else "at the cone point", 5e-4,
                                    dt, res, _cone_psi(res), res.stats["defect_radius"],
                                    _missing(t, res.ws_cells, director.cone_points(t.mesh))))
            print(f"twister {tau} {rows[-1]['weight']}: {dt:.1f} s", flush=True)
    return rows


def _reach(r):
    return f"{r['n_missing']}" + ("" if math.isnan(r["missing_reach"])
                                   else f" ({r['missing_reach']:.1f})")


#: the columns the defect tables share after their first ones (:func:`_defect_cells`)
_DEFECT_COLUMNS = ("time (s)", "its", "converged", "solved", "W_s < 1e-3", "W_s < 1e-2",
                   "cells W_s ≥ 1e-3 (farthest, edges)", "mean \\|Δψ\\| r > 0.3 (°)",
                   "99 % \\|Δψ\\| r > 0.3 (°)", "mean \\|Δψ\\| r > 0.5 (°)")


def _defect_cells(r) -> tuple:
    """The cells of :data:`_DEFECT_COLUMNS` of a row: a solve's, or the exact director's (no
    solve, its ψ error 0)."""
    ws = (f"{100 * r['frac_ws_lt_1e-3']:.2f} %", f"{100 * r['frac_ws_lt_1e-2']:.2f} %",
          _reach(r))
    if r["weight"] == "exact director":
        return ("-",) * 4 + ws + ("0",) * 3
    return (f"{r['time_s']:.1f}", r["iterations"], r["converged"], r["solved"], *ws,
            f"{r['psi_mean_deg']:.2f}", f"{r['psi_p99_deg']:.2f}", f"{r['psi_far_deg']:.2f}")


def table_defect(rows) -> str:
    def cells(r):
        exact = r["weight"] == "exact director"
        return (r["case"], r["n_cells"], "exact director (u = X)" if exact else r["weight"],
                "-" if exact else f"{r['Gamma']:g}", *_defect_cells(r),
                "-" if exact or r["weight"] == "none" else f"{r['defect_radius']:.3f}")

    return "\n".join(provenance.markdown_table(
        ("target", "cells", "Γ weight", "Γ", *_DEFECT_COLUMNS, "defect radius"), rows, cells))


def _cone_solve(t, solve, defects, **extra) -> dict:
    """The row (:func:`_defect_row`, then ``extra``) of ``solve()``, timed: the director inverse
    of the cone ``t`` with Γ = 5e-4 weighted at its cone point (``defects``)."""
    t0 = time.perf_counter()
    res = solve()
    dt = time.perf_counter() - t0
    return {**_defect_row("cone", res.stats["n_cells"], "at the cone point", 5e-4, dt, res,
                          _cone_psi(res), res.stats["defect_radius"],
                          _missing(t, res.ws_cells, defects)), **extra}


def run_defect_radii(n, radii):
    """The cone at ``n`` cells with Γ weighted at the cone point within ``defect_radius`` =
    k mean edge lengths, for each k of ``radii``: what the radius trades (the tip cells' W_s
    against ψ about it)."""
    Lam, rows = 0.85, []
    t = targets.cone(Lam, NU, n_triangles=n, embed_center=False)
    h = director.mean_edge(t.mesh)
    for k in radii:
        prob = inverse.DirectorProblem(t, Lam, NU, defect_radius=k * h)
        row = _cone_solve(t, prob.solve, prob.defects, radius_edges=k)
        rows.append(row)
        print(f"cone {row['n_cells']} radius {k:g} edges: {row['time_s']:.1f} s, W_s < 1e-3 "
              f"{100 * row['frac_ws_lt_1e-3']:.2f} %", flush=True)
    return rows


def _grading(spec):
    """``"uniform"`` → None, ``"ratio:radius"`` → meshing.Grading about the origin."""
    if spec == "uniform":
        return None
    ratio, radius = (float(v) for v in spec.split(":"))
    return meshing.Grading(ratio, radius)


def run_defect_gradings(sizes, specs):
    """The cone meshed with its cells graded towards the apex (``meshing.Grading(ratio,
    radius)``: edge length ratio·h at the apex growing linearly to h at flat radius
    ``radius``; "uniform" none), for each size and grading: the exact director sampled on the
    mesh and the default solve (Γ weighted at the cone point)."""
    Lam, rows = 0.85, []
    for n in sizes:
        for spec in specs:
            g = _grading(spec)
            t = targets.cone(Lam, NU, n_triangles=n, embed_center=False, grading=g)
            prob = inverse.DirectorProblem(t, Lam, NU)
            prob.reset(flat_xy=t.X, psi=lambda c: np.arctan2(c[:, 1], c[:, 0]) + math.pi / 2)
            ws = prob._ws_cells()
            miss = _missing(t, ws, prob.defects)
            rows.append({"case": "cone", "grading": spec, "n_cells": len(ws),
                         "weight": "exact director", "frac_ws_lt_1e-3": float(np.mean(ws < 1e-3)),
                         "frac_ws_lt_1e-2": float(np.mean(ws < 1e-2)), "n_missing": miss[0],
                         "missing_reach": miss[1], "defect_radius": prob.defect_radius})
            row = _cone_solve(t, lambda: inverse.solve_director(t, Lam, NU), prob.defects,
                              grading=spec)
            rows.append(row)
            print(f"cone {row['n_cells']} grading {spec}: {row['time_s']:.1f} s, W_s < 1e-3 "
                  f"{100 * row['frac_ws_lt_1e-3']:.2f} %, mean |Δψ| r > 0.3 "
                  f"{row['psi_mean_deg']:.2f}°", flush=True)
    return rows


def table_defect_gradings(rows) -> str:
    return "\n".join(provenance.markdown_table(
        ("cells", "grading (ratio : radius)", "director", *_DEFECT_COLUMNS), rows,
        lambda r: (r["n_cells"], r["grading"].replace(":", " : "),
                   "exact (u = X)" if r["weight"] == "exact director" else "solved",
                   *_defect_cells(r))))


def table_defect_radii(rows) -> str:
    return "\n".join(provenance.markdown_table(
        ("cells", "defect radius (edges)", "defect radius", *_DEFECT_COLUMNS), rows,
        lambda r: (r["n_cells"], f"{r['radius_edges']:g}", f"{r['defect_radius']:.3f}",
                   *_defect_cells(r))))


def table(rows) -> str:
    return "\n".join(provenance.markdown_table(
        ("target", "cells", "λ-inverse solve (s)", "its", "solved", "director solve (s)", "its",
         "solved", "W_s < 1e-2", "mean \\|Δψ\\| (rad)", "director / λ (solve)",
         "director / λ (setup + solve)"), rows,
        lambda r: (r["case"], r["n_cells"], f"{r['lambda_inverse']['solve_s']:.2f}",
                   r["lambda_inverse"]["iterations"], r["lambda_inverse"]["solved"],
                   f"{r['director_inverse']['solve_s']:.2f}",
                   r["director_inverse"]["iterations"], r["director_inverse"]["solved"],
                   f"{100 * r['director_inverse']['frac_ws_lt_1e-2']:.2f} %",
                   f"{r['director_inverse']['psi_err_mean']:.3f}", f"{r['ratio_solve']:.2f}",
                   f"{r['ratio_total']:.2f}")))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default="1500,6000", help="comma-separated triangle counts")
    p.add_argument("--cases", default="cone,paraboloid")
    p.add_argument("--doc", default="", help="also write the table into this file's block")
    p.add_argument("--lam-bounds", action="store_true",
                   help="the λ-inverse on the twister τ = 1, free and with λ ≤ 1, for each λ₀ "
                   "of --lam-rests (block bench_director_lam_bounds)")
    p.add_argument("--lam-rests", default="1,0.95,0.9,0.85,0.8")
    p.add_argument("--defect", action="store_true",
                   help="the director at the cone's apex: Γ unweighted and weighted at the cone "
                   "point, the twister centre (block bench_director_defect)")
    p.add_argument("--gammas", default="5e-5,5e-6",
                   help="with --defect: unweighted Γ also tried at the first size")
    p.add_argument("--twister-n", type=int, default=3000)
    p.add_argument("--defect-gradings", default="",
                   help="comma-separated gradings of the cone's mesh towards its apex, "
                   "'uniform' or ratio:radius (meshing.Grading), each at every size (block "
                   "bench_director_defect_grading)")
    p.add_argument("--defect-radii", default="",
                   help="comma-separated defect radii in mean edge lengths: the cone at the "
                   "first size with Γ weighted within each (block bench_director_defect_radius)")
    p.add_argument("--representations", action="store_true",
                   help="compare the director representations instead (block "
                   "bench_director_representations)")
    args = p.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    flag = (" --representations" if args.representations else
            f" --lam-bounds --lam-rests {args.lam_rests}" if args.lam_bounds else
            f" --defect --gammas {args.gammas} --twister-n {args.twister_n}" if args.defect
            else f" --defect-radii {args.defect_radii}" if args.defect_radii
            else f" --defect-gradings {args.defect_gradings}" if args.defect_gradings else "")
    if args.defect_gradings:
        rows = run_defect_gradings(sizes, args.defect_gradings.split(","))
        body, key = table_defect_gradings(rows), "director_defect_grading"
    elif args.defect_radii:
        rows = run_defect_radii(sizes[0], [float(k) for k in args.defect_radii.split(",")])
        body, key = table_defect_radii(rows), "director_defect_radius"
    elif args.defect:
        rows = run_defect(sizes, [float(g) for g in args.gammas.split(",") if g],
                          args.twister_n)
        body, key = table_defect(rows), "director_defect"
    elif args.lam_bounds:
        rows = run_lam_bounds(sizes, [float(v) for v in args.lam_rests.split(",")])
        body, key = table_lam_bounds(rows), "director_lam_bounds"
    elif args.representations:
        rows = run_representations(sizes, args.cases.split(","))
        body, key = table_representations(rows), "director_representations"
    else:
        rows = run(sizes, args.cases.split(","))
        body, key = table(rows), "director"
    md = (f"{body}\n\nMachine: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, serial, OPENBLAS_NUM_THREADS=1; command: "
          f"`.venv/bin/python benchmarks/bench_director.py --sizes {args.sizes}{flag}`\n")
    print(md)
    out = ROOT / "bench-results"
    out.mkdir(exist_ok=True)
    (out / f"{key}.md").write_text(md)
    (out / f"{key}.json").write_text(json.dumps(rows, indent=2, default=str))
    if args.doc:
        provenance.write_block(args.doc, f"bench_{key}", md, MEASURES)

if __name__ == "__main__":
    main()
