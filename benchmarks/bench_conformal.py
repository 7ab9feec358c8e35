"""Benchmark: the isotropic (ν = −1) inverse problem against a least-squares conformal map, and
the conformal start of the λ-inverse for other ν. Run on demand, serial; not a test.

Part 1 (ν = −1, ā = λ² I): on the cap of the unit sphere out to geodesic radius 1, for each mesh
size, in one run on one mesh:
- ``lscm``: fem_morph's conformal flattening (:func:`fem_morph.inverse.conformal.flatten`, one sparse
  solve), warm JIT cache, best of 3;
- ``igl``: libigl's ``igl.lscm`` on the same vertices, faces and held nodes (best of 5), run in
  another interpreter given by ``--igl-python`` (libigl wants its own numpy, so it lives in a
  separate venv: ``python3 -m venv igl && igl/bin/pip install libigl``); skipped without it;
- ``inverse (conformal start)``: ``inverse.solve(target, uniform, −1, Γ)``, the default (the
  conformal start, Newton on this mesh), best of 3 like the LSCMs (the problem built each
  time); ``inverse (reference start)``: ``start="reference"`` (mesh sequencing and the
  multistart from u = X, λ = 1), once;
each with wall time, Newton iterations, energy Π, and the mean and max conformal distortion
σ₁/σ₂ − 1 of its flattening (:func:`fem_morph.inverse.conformal.distortion`); the node distance between
fem_morph's and libigl's LSCM after the same held nodes.

Part 2 (``--other-nu``): the λ-inverse from its reference start and from the conformal start
(``start="conformal"``, then the same multistart), on the cone (Λ = 0.85, ν = ½, 0, −½),
the twister τ = 1 (ν = ½) and the pinned-free sphere cap (ν = −1, Γ = 1e-4): energy, time,
iterations, verdict.

Part 3 (``--inertia-drift``): what the saddle check's read of Newton's last factorisation
accepts on the ν = −1 cap: the lowest generalised eigenvalue μ₁ of H v = μ |diag H| v
(:func:`fem_morph.minimise.negative_direction`) at the iterate x₀ whose Hessian Newton
factorised last and at the final state x, and the move between them.

Writes a markdown table to stdout, bench-results/conformal.{md,json} and, with --doc, into the
block ``<!-- bench_conformal -->`` … ``<!-- /bench_conformal -->`` of that file, with a
provenance sidecar (benchmarks/provenance.py).

Usage:
  .venv/bin/python benchmarks/bench_conformal.py --sizes 4500,18000 --igl-python igl/bin/python
  .venv/bin/python benchmarks/bench_conformal.py --sizes 18000 --other-nu --n-other 4000 \\
      --igl-python igl/bin/python --doc docs/inverse.md
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from fem_morph import compat, directors, inverse, targets  # noqa: E402
from fem_morph.inverse import conformal  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
import provenance  # noqa: E402

MEASURES = [*provenance.LAM_INVERSE, "fem_morph/minimise", "fem_morph/metric.py",
            "fem_morph/targets.py", "fem_morph/meshing.py", "fem_morph/directors.py",
            "benchmarks/bench_conformal.py"]

IGL_SCRIPT = """
import json, sys, time
import numpy as np
import igl
d = np.load(sys.argv[1])
clock = time.process_time if sys.argv[3] == "cpu" else time.perf_counter
V, F, b, bc = d["V"], d["F"].astype(np.int64), d["b"].astype(np.int64), d["bc"]
best, uv = float("inf"), None
for _ in range(5):
    t0 = clock()
    out = igl.lscm(V, F, b, bc)
    best = min(best, clock() - t0)
    uv = out[0] if isinstance(out, tuple) else out
    if not isinstance(uv, np.ndarray):  # older bindings return (ok, uv)
        uv = out[1]
np.save(sys.argv[2], uv)
print(json.dumps({"time": best}))
"""


CLOCK = {"name": "wall"}  # --cpu: process (CPU) time in both interpreters, for a loaded machine


def _clock():
    return time.process_time() if CLOCK["name"] == "cpu" else time.perf_counter()


def _best_of(k, f):
    best, out = float("inf"), None
    for _ in range(k):
        t0 = _clock()
        out = f()
        best = min(best, _clock() - t0)
    return best, out


def _igl(python, V, F, pins, pin_xy):
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "mesh.npz", Path(tmp) / "uv.npy"
        np.savez(src, V=V, F=F, b=np.asarray(pins), bc=np.asarray(pin_xy))
        run = subprocess.run([python, "-c", IGL_SCRIPT, str(src), str(dst), CLOCK["name"]],
                             capture_output=True,
                             text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
        if run.returncode:
            raise RuntimeError(f"libigl run failed: {run.stderr.strip()[-400:]}")
        return json.loads(run.stdout.strip().splitlines()[-1])["time"], np.load(dst)


def isotropic(n, Gamma, igl_python):
    t = targets.sphere_cap(1.0, 1.0, n_triangles=n)
    mesh = t.mesh
    if mesh.comm.size > 1:
        raise SystemExit("bench_conformal runs serial")
    cells = compat.cell_geometry_nodes(mesh)
    n_cells = len(cells)
    conformal.flatten(mesh, t.X, 1.0)  # JIT
    t_lscm, cf = _best_of(3, lambda: conformal.flatten(mesh, t.X, 1.0))
    d = conformal.distortion(mesh, cf.xy)
    rows = [{"n_cells": n_cells, "method": "lscm (fem_morph)", "s": t_lscm, "its": 1,
             "energy": None, "dist_mean": float(d.mean()), "dist_max": float(d.max())}]
    X = mesh.geometry.x
    pins = [int(np.argmin(np.linalg.norm(X - p, axis=1))) for p in cf.pins]
    t_igl = None
    if igl_python:
        t_igl, uv = _igl(igl_python, X.copy(), cells.astype(np.int64), pins, cf.xy[pins])
        di = conformal.distortion(mesh, uv)
        rows.append({"n_cells": n_cells, "method": "lscm (libigl)", "s": t_igl, "its": 1,
                     "energy": None, "dist_mean": float(di.mean()), "dist_max": float(di.max()),
                     "node_diff": float(np.max(np.abs(uv - cf.xy)))})
    director = directors.uniform(0.0)
    inverse.solve(t, director, -1.0, Gamma=Gamma)  # JIT of the inverse forms
    times = {}
    for start, label, k in (("auto", "inverse (conformal start)", 3),
                            ("reference", "inverse (reference start)", 1)):
        times[start], r = _best_of(k, lambda: inverse.solve(t, director, -1.0, Gamma=Gamma,
                                                            start=start))
        dr = conformal.distortion(mesh, r.flat_positions)
        rows.append({"n_cells": n_cells, "method": label, "s": times[start],
                     "its": r.iterations, "energy": r.energy, "solved": r.solved,
                     "dist_mean": float(dr.mean()), "dist_max": float(dr.max())})
    ratios = {"n_cells": n_cells, "Gamma": Gamma,
              "inverse/lscm (fem_morph)": times["auto"] / t_lscm,
              "reference/conformal start": times["reference"] / times["auto"]}
    if t_igl is not None:
        ratios["inverse/lscm (libigl)"] = times["auto"] / t_igl
        ratios["lscm fem_morph/libigl"] = t_lscm / t_igl
        ratios["node diff"] = rows[1]["node_diff"]
    e = [r["energy"] for r in rows if r["energy"] is not None]
    ratios["energy rel. diff"] = abs(e[0] - e[1]) / abs(e[1])
    return rows, ratios


def other_nu(n):
    cases = []
    for nu in (0.5, 0.0, -0.5):
        t = targets.cone(0.85, nu, n_triangles=n, embed_center=False)
        cases.append((f"cone Λ=0.85 ν={nu:g}", t, directors.azimuthal(), nu, 5e-3))
    cases.append(("twister τ=1 Λ=0.85 ν=½",
                  targets.twister(1.0, 0.85, 0.5, n_triangles=n, embed_center=False),
                  directors.azimuthal(), 0.5, 5e-3))
    cases.append(("sphere cap ν=−1 Γ=1e-4", targets.sphere_cap(1.0, 1.0, n_triangles=n),
                  directors.uniform(0.0), -1.0, 1e-4))
    rows = []
    for name, t, d, nu, G in cases:
        for start in ("reference", "conformal"):
            t0 = _clock()
            r = inverse.InverseProblem(t, d, nu, Gamma=G).solve(start=start)
            rows.append({"case": name, "n_cells": t.mesh.comm.allreduce(len(r.lam_cells)),
                         "start": start, "s": _clock() - t0, "its": r.iterations,
                         "energy": r.energy, "solved": r.solved,
                         "spread": r.stats.get("start_spread")})
    best = {}
    for r in rows:
        if np.isfinite(r["energy"]):
            best[r["case"]] = min(best.get(r["case"], np.inf), r["energy"])
    for r in rows:
        r["above_best"] = r["energy"] / best[r["case"]] - 1 if r["case"] in best else None
    return rows


def inertia_drift(n, Gamma):
    """μ₁ at x₀ (the iterate before Newton's last step) and at the final state x of the
    conformal-start solve, the move ‖x − x₀‖_∞ and Newton's last inertia."""
    from fem_morph.minimise import minimise, negative_direction
    t = targets.sphere_cap(1.0, 1.0, n_triangles=n)
    p = inverse.InverseProblem(t, directors.uniform(0.0), -1.0, Gamma=Gamma)
    p.reset_conformal()
    x = p.problem.state_vector()
    full = minimise(p.problem)
    p.problem.set_state(x)
    minimise(p.problem, max_it=full.iterations - 1)
    _, mu0 = negative_direction(p.problem, iterations=60)
    p.problem.set_state(x)
    full = minimise(p.problem)
    _, mu1 = negative_direction(p.problem, iterations=60)
    x.destroy()
    return {"n_cells": t.mesh.comm.allreduce(compat.owned_cells(t.mesh)), "Gamma": Gamma,
            "its": full.iterations, "move": full.inertia_step, "inertia": full.inertia,
            "mu0": mu0, "mu1": mu1}


def _fmt(v, spec):
    return "—" if v is None else format(v, spec)


def table(iso, other, drift=()) -> str:
    tables = [
        provenance.markdown_table(
            ("cells", "Γ", "method", "time s", "Newton its", "Π", "mean σ₁/σ₂−1", "max σ₁/σ₂−1"),
            [{**r, "Gamma": ratios["Gamma"]} for rows, ratios in iso for r in rows],
            lambda r: (r["n_cells"], f"{r['Gamma']:g}", r["method"], f"{r['s']:.3f}", r["its"],
                       _fmt(r["energy"], ".8e"), f"{r['dist_mean']:.2e}",
                       f"{r['dist_max']:.2e}")),
        provenance.markdown_table(
            ("cells", "Γ", "inverse / LSCM (fem_morph)", "inverse / LSCM (libigl)",
             "LSCM fem_morph / libigl", "LSCM node diff", "reference / conformal start",
             "Π rel. diff"), [q for _, q in iso],
            lambda q: (q["n_cells"], f"{q['Gamma']:g}", f"{q['inverse/lscm (fem_morph)']:.2f}",
                       _fmt(q.get("inverse/lscm (libigl)"), ".2f"),
                       _fmt(q.get("lscm fem_morph/libigl"), ".2f"),
                       _fmt(q.get("node diff"), ".1e"), f"{q['reference/conformal start']:.2f}",
                       f"{q['energy rel. diff']:.1e}"))]
    if other:
        tables.append(provenance.markdown_table(
            ("case", "cells", "start", "time s", "Newton its", "Π", "above the lower", "solved",
             "start spread"), other,
            lambda r: (r["case"], r["n_cells"], r["start"], f"{r['s']:.2f}", r["its"],
                       f"{r['energy']:.8e}",
                       _fmt(None if r["above_best"] is None else 100 * r["above_best"], ".3f")
                       + " %", r["solved"], _fmt(r["spread"], ".2g"))))
    if drift:
        tables.append(provenance.markdown_table(
            ("cells", "Γ", "Newton its", "last move", "last inertia", "μ₁ at x₀", "μ₁ at x",
             "relative change"), drift,
            lambda d: (d["n_cells"], f"{d['Gamma']:g}", d["its"], f"{d['move']:.2e}",
                       d["inertia"], f"{d['mu0']:.6e}", f"{d['mu1']:.6e}",
                       f"{abs(d['mu1'] - d['mu0']) / abs(d['mu1']):.1e}")))
    out = [f"Machine: {platform.processor() or platform.machine()}, serial, "
           f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}; "
           f"{'CPU (process) time' if CLOCK['name'] == 'cpu' else 'wall time'}, load average "
           f"(1 min) {os.getloadavg()[0]:.1f} at the end."]
    for lines in tables:
        out += ["", *lines]
    return "\n".join(out) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="18000")
    ap.add_argument("--gammas", default="0.005,0.0001")
    ap.add_argument("--igl-python", default=None, help="an interpreter with libigl")
    ap.add_argument("--other-nu", action="store_true")
    ap.add_argument("--n-other", type=int, default=4000)
    ap.add_argument("--inertia-drift", action="store_true")
    ap.add_argument("--cpu", action="store_true",
                    help="time by process (CPU) time, not wall time, in both interpreters")
    ap.add_argument("--doc", default=None)
    args = ap.parse_args()
    CLOCK["name"] = "cpu" if args.cpu else "wall"
    iso = [isotropic(int(n), float(G), args.igl_python)
           for n in args.sizes.split(",") for G in args.gammas.split(",")]
    other = other_nu(args.n_other) if args.other_nu else []
    drift = ([inertia_drift(int(n), float(G)) for n in args.sizes.split(",")
              for G in args.gammas.split(",")] if args.inertia_drift else [])
    md = table(iso, other, drift)
    print(md)
    res = ROOT / "bench-results"
    res.mkdir(exist_ok=True)
    (res / "conformal.md").write_text(md)
    (res / "conformal.json").write_text(json.dumps({"isotropic": iso, "other_nu": other,
                                                    "inertia_drift": drift},
                                                   indent=1, default=float))
    if args.doc:
        provenance.write_block(args.doc, "bench_conformal", md, MEASURES)


if __name__ == "__main__":
    main()
