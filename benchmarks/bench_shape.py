"""Benchmark: the shape design with a programmed curvature b̄ against the metric-only design, both
activated from flat as a user would (the default ``shell.activate`` path, same thickness), on
the three-lobe twisters (eq. twister, Λ = 0.85, ν = ½, azimuthal director). Run on demand; not
a test.

Per τ: the λ-inverse (:func:`inverse.solve`, Γ = 0.005, its default start) once; the metric
design (ā from it, b̄ = 0) and the b̄ design (:func:`inverse.solve_shape` with that
inverse as its metric: b̄ the target's second fundamental form by the Koiter patch operator)
activated from flat; distance to the target and to its mirror image after rigid alignment
(rotation and translation only), RMS and max relative to the target's size (largest extent),
the branch reached, stability (Hessian inertia), and CPU seconds (process time): the inverse,
the b̄ pull-back, each activation.

Writes the markdown table to stdout, bench-results/<block>.md, every number to
bench-results/<block>.json (block: --block, default bench_shape), a picture of τ = the first value (target, metric-only and b̄
activations coloured by the distance to the target) to bench-results/shape_tau.png, and with
--doc the table into the block between ``<!-- <block> -->`` and ``<!-- /<block> -->``.
``--Gamma`` sets the λ-inverse's Γ, ``--bbar-only`` skips the metric-only activation.

Usage:
  .venv/bin/python benchmarks/bench_shape.py --cells 18000 --doc docs/shape.md
  .venv/bin/python benchmarks/bench_shape.py --cells 3000 --taus 0.75     # quick
  .venv/bin/python benchmarks/bench_shape.py --cells 18000 --Gamma 0.0005 --bbar-only \
      --block bench_shape_gamma --doc docs/shape.md
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mpi4py import MPI

from fem_morph import analysis, directors, inverse, targets

NU, GAMMA, T = 0.5, 0.005, 0.01


def cpu():
    return time.process_time()


def one(tau, n_cells, comm, Gamma=GAMMA, bbar_only=False):
    tg = targets.twister(tau, n_triangles=n_cells, comm=comm)
    d = directors.azimuthal()
    t0 = cpu()
    inv = inverse.solve(tg, d, NU, Gamma)
    t_inv = cpu() - t0
    t0 = cpu()
    metric = inverse.shape_sheet(tg, inv, d, T, bbar=False)
    if bbar_only:
        act_m, dist_m, stable_m = None, None, None
    else:
        act_m, dist_m, stable_m = inverse.check_sheet(metric, NU, T)
    t_act_m = cpu() - t0
    t0 = cpu()
    res = inverse.solve_shape(tg, d, NU, T, start=inv)
    t_shape = cpu() - t0
    row = {"tau": tau, "n_cells": inv.stats.get("n_cells"), "Gamma": Gamma,
           "inverse_solved": inv.solved, "cpu_inverse_s": t_inv,
           "metric": None if act_m is None else {
               "converged": act_m.converged, "stable": stable_m, **dist_m,
               "cpu_activation_s": t_act_m, "reason": act_m.reason},
           "bbar": {"converged": res.activation.converged, "stable": res.stable,
                    "solved": res.solved, "reason": res.reason, **res.distance,
                    "cpu_bbar_s": res.stats["cpu_bbar_s"],
                    "cpu_activation_s": res.stats["cpu_activation_s"], "cpu_total_s": t_shape}}
    ref = res.activation.reference
    shapes = None if act_m is None else {
        "target": (ref, metric.target_of(ref)), "metric": (act_m.reference, act_m.positions),
        "bbar": (ref, res.activation.positions)}
    return row, shapes, metric, res


def picture(path, shapes, sheet, tau):
    """Target and the two activations (rigidly aligned onto it), coloured by the node distance
    to the target (:func:`plotting.distance_to_target_png`)."""
    from scipy.spatial import cKDTree

    from fem_morph import meshing, plotting

    comm = MPI.COMM_SELF
    X, Tg = shapes["target"]
    cells = meshing.cell_vertices(sheet.mesh)  # (m, 3, 2) flat vertices
    tri = cKDTree(X).query(cells.reshape(-1, 2))[1].reshape(-1, 3)
    titles = {"metric": "metric-only design, activated from flat",
              "bbar": "b̄ design, activated from flat"}
    aligned = {}
    for k in ("metric", "bbar"):
        Xk, Pk = shapes[k]
        aligned[titles[k]] = analysis.align(Pk[cKDTree(Xk).query(X)[1]], Tg, comm)
    plotting.distance_to_target_png(path, tri, Tg, aligned, title=f"twister τ = {tau:+g}")


def table(rows) -> str:
    h = ("| τ | cells | design | RMS / size | max / size | RMS (%) | branch (mirror RMS / size) "
         "| stable | CPU s: inverse | CPU s: b̄ pull-back | CPU s: activation |\n"
         "|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        for k, name in (("metric", "metric only (b̄ = 0)"), ("bbar", "b̄ = b_T")):
            d = r[k]
            if d is None:
                continue
            lines.append(
                f"| {r['tau']:+.2f} | {r['n_cells']} | {name}, Γ = {r['Gamma']:g} | {d['rms_rel']:.2e} | "
                f"{d['max_rel']:.2e} | {100 * d['rms_rel']:.2f} % | {d['branch']} "
                f"({d['mirror_rms_rel']:.2e}) | {d['stable']} | {r['cpu_inverse_s']:.1f} | "
                + (f"{d['cpu_bbar_s']:.1f}" if k == "bbar" else "–")
                + f" | {d['cpu_activation_s']:.1f} |")
    return h + "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", type=int, default=18000)
    ap.add_argument("--taus", default="0.75,-0.75,1,-1")
    ap.add_argument("--out", default="bench-results")
    ap.add_argument("--doc", default=None)
    ap.add_argument("--Gamma", type=float, default=GAMMA)
    ap.add_argument("--bbar-only", action="store_true", help="the b̄ design alone")
    ap.add_argument("--block", default="bench_shape", help="the doc block's marker name")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, tau in enumerate(float(x) for x in args.taus.split(",")):
        row, shapes, sheet, res = one(tau, args.cells, comm, args.Gamma, args.bbar_only)
        rows.append(row)
        print(json.dumps(row, default=str), flush=True)
        if i == 0 and comm.size == 1 and shapes is not None:
            picture(out / "shape_tau.png", shapes, sheet, tau)
        (out / f"{args.block}.json").write_text(json.dumps(rows, indent=1, default=str))
    md = table(rows)
    print(md)
    (out / f"{args.block}.md").write_text(md)
    if args.doc:
        doc = Path(args.doc)
        text = doc.read_text()
        a, b = f"<!-- {args.block} -->", f"<!-- /{args.block} -->"
        block = f"{a}\n{md}{b}"
        if a in text and b in text:
            text = text[: text.index(a)] + block + text[text.index(b) + len(b):]
        else:
            text += "\n" + block + "\n"
        doc.write_text(text)


if __name__ == "__main__":
    main()
