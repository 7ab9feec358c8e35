"""Benchmark: the shape design with a programmed curvature b̄ against the metric-only design, both
activated from flat as a user would (the default ``shell.activate`` path, same thickness), on
the targets beyond benchmarks/bench_shape.py's three-lobe twisters: the six-lobe twister of
Fig S2 (eq. twister with ``--lobes 6``, Λ = 0.85, ν = ½, azimuthal director) and Fig 7's
channel family (``--case channel``: ψ = π cos(6x)/4 on the 4 × 2 pill, Λ = 0.7, ν = −½, the
τ = 0 channel activated from flat at uniform Λ and bent to ρ_m = 1.5/τ,
``targets.BentChannel``; the λ-inverse pinned to the pill, as the bundled scene
``fig7_channel_family``). Run on demand; not a test.

Per τ: the λ-inverse (:func:`inverse.solve`, Γ = 0.005, its default start) once; the metric
design (ā from it, b̄ = 0) and the b̄ design (:func:`inverse.solve_shape` with that
inverse as its metric: b̄ the target's second fundamental form by the Koiter patch operator)
activated from flat; distance to the target and to its mirror image after rigid alignment
(rotation and translation only), RMS and max relative to the target's size (largest extent),
the branch reached, stability (Hessian inertia), CPU seconds (process time: the inverse, the
b̄ pull-back, each activation), and the λ-inverse's W_s (median and 99th percentile over the
cells: with b̄ = b_T the bending force at the target is zero and W_s is what is left to move
the sheet off it).

Writes the markdown table to stdout, bench-results/<block>.md, every number to
bench-results/<block>.json, a picture of the first τ (target, metric-only and b̄ activations
coloured by the distance to the target) to bench-results/<block>_tau.png, and with --doc the
table into the block between ``<!-- <block> -->`` and ``<!-- /<block> -->``. ``--Gamma`` sets
the λ-inverse's Γ, ``--bbar-only`` skips the metric-only activation.

Usage:
  .venv/bin/python benchmarks/bench_shape_targets.py --lobes 6 --taus 1 --cells 6000 \
      --block bench_shape_six --doc docs/shape.md
  .venv/bin/python benchmarks/bench_shape_targets.py --case channel --taus 0,0.5,1,-0.5,-1 \
      --cells 5000 --block bench_shape_channel --doc docs/shape.md
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mpi4py import MPI

from fem_morph import analysis, directors, inverse, meshing, shell, targets

NU, GAMMA, T = 0.5, 0.005, 0.01
CHANNEL = {"nu": -0.5, "Lambda": 0.7, "b": 0.7853981633974483, "c": 6.0, "rho_c": 1.5,
           "length": 4.0, "height": 2.0}  # Fig 7 (fem_morph/scenes/bundled/fig7_channel_family)


def cpu():
    return time.process_time()


def channel_family(n_cells, comm):
    """Fig 7's family: the τ = 0 channel activated from flat at uniform Λ on the pill (the
    scene's [domain] at ``n_cells``), as a :class:`targets.BentChannel` (ρ_m = 1.5/τ)."""
    c = CHANNEL
    pill = meshing.Pill(c["length"], c["height"])
    mesh = meshing.mesh_domain(pill, n_cells, comm=comm)
    d = directors.cosine(c["b"], c["c"])
    t0 = cpu()
    ch = shell.activate(mesh, d, c["nu"], c["Lambda"], T, keep_states=False)
    if not ch.converged:
        raise RuntimeError(f"the τ = 0 channel did not activate: {ch.reason}")
    print(f"channel: {ch.reason}, {cpu() - t0:.1f} s", flush=True)
    return pill, d, targets.BentChannel(ch, comm, c["rho_c"])


def one(tau, n_cells, comm, Gamma=GAMMA, bbar_only=False, lobes=3, channel=None):
    if channel is None:
        tg = targets.twister(tau, n_triangles=n_cells, lobes=lobes, comm=comm)
        d, nu, pin = directors.azimuthal(), NU, None
    else:
        pill, d, bent = channel
        tg = targets.from_map(pill, bent.map(tau), n_triangles=n_cells, name="bent_channel",
                              params={"tau": tau}, comm=comm)
        nu, pin = CHANNEL["nu"], inverse.Pin(pill)
    t0 = cpu()
    inv = inverse.solve(tg, d, nu, Gamma, pin)
    t_inv = cpu() - t0
    t0 = cpu()
    metric = inverse.shape_sheet(tg, inv, d, T, bbar=False)
    if bbar_only:
        act_m, dist_m, stable_m = None, None, None
    else:
        act_m, dist_m, stable_m = inverse.check_sheet(metric, nu, T)
    t_act_m = cpu() - t0
    t0 = cpu()
    res = inverse.solve_shape(tg, d, nu, T, start=inv)
    t_shape = cpu() - t0
    pct = inv.stats.get("ws_percentiles") or {}
    row = {"tau": tau, "n_cells": inv.stats.get("n_cells"), "Gamma": Gamma,
           "case": "channel" if channel is not None else f"twister, {lobes} lobes",
           "inverse_solved": inv.solved, "cpu_inverse_s": t_inv,
           "ws_median": pct.get("p50"), "ws_p99": pct.get("p99"),
           "frac_ws_lt_1e-2": inv.stats.get("frac_ws_lt_1e-2"),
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
    plotting.distance_to_target_png(path, tri, Tg, aligned, title=f"τ = {tau:+g}")


def table(rows, ws=False) -> str:
    """The markdown table; ``ws``: with the λ-inverse's W_s columns (median, p99)."""
    h = ("| τ | cells | design | RMS / size | max / size | RMS (%) | branch (mirror RMS / size) "
         "| stable | CPU s: inverse | CPU s: b̄ pull-back | CPU s: activation |"
         + (" W_s median | W_s p99 |" if ws else "") + "\n"
         + "|---" * (13 if ws else 11) + "|\n")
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
                + f" | {d['cpu_activation_s']:.1f} |"
                + (f" {r['ws_median']:.1e} | {r['ws_p99']:.1e} |" if ws else ""))
    return h + "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", type=int, default=6000)
    ap.add_argument("--taus", default="1")
    ap.add_argument("--out", default="bench-results")
    ap.add_argument("--doc", default=None)
    ap.add_argument("--Gamma", type=float, default=GAMMA)
    ap.add_argument("--bbar-only", action="store_true", help="the b̄ design alone")
    ap.add_argument("--block", default="bench_shape_six", help="the doc block's marker name")
    ap.add_argument("--case", default="twister", choices=("twister", "channel"))
    ap.add_argument("--lobes", type=int, default=6, help="the twister's lobes (6: Fig S2)")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    channel = channel_family(args.cells, comm) if args.case == "channel" else None
    for i, tau in enumerate(float(x) for x in args.taus.split(",")):
        row, shapes, sheet, res = one(tau, args.cells, comm, args.Gamma, args.bbar_only,
                                      args.lobes, channel)
        rows.append(row)
        print(json.dumps(row, default=str), flush=True)
        if i == 0 and comm.size == 1 and shapes is not None:
            picture(out / f"{args.block}_tau.png", shapes, sheet, tau)
        (out / f"{args.block}.json").write_text(json.dumps(rows, indent=1, default=str))
    md = table(rows, ws=True)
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
