"""Benchmark: shape designs against the metric-only design, every one activated from flat as a
user would (the default ``shell.activate`` path, same thickness), on the twisters (eq.
twister, Λ = 0.85, ν = ½, azimuthal director; ``--lobes``, three by default, six for Fig S2)
or on Fig 7's channel family (``--case channel``: the τ = 0 channel activated from flat at
uniform Λ = 0.7, ν = −½, cosine director on the 4 × 2 pill, bent to ρ_m = 1.5/τ, the
λ-inverse pinned to the pill). Run on demand; not a test.

Per τ: the λ-inverse (:func:`inverse.solve`, Γ, its default start) once; then the designs
(``--designs``, each activated from flat and measured against the target):

- ``metric``: ā from the λ-inverse, b̄ = 0, the default start (what the metric design gives);
- ``lam``: :func:`inverse.solve_shape` with ``lever="lam"`` on that inverse: the metric design
  started bowed to the target's side ("λ, unrefined"), then λ refined by the bilevel design
  (Gauss–Newton on the simulated equilibrium's distance) and activated again ("λ refined");
- ``bbar``: ``lever="bbar"``: b̄ the target's second fundamental form by the Koiter patch
  operator ("b̄, unrefined"), then λ refined with that b̄ ("b̄ + λ refined").

Distances after rigid alignment (rotation and translation only), RMS and max relative to the
target's size (largest extent), the branch reached (the closer of target and mirror image),
stability (Hessian inertia), CPU seconds (process time): the inverse, the design (b̄ pull-back,
the refinement and its start — with b̄ Newton at the target, whose unrefined row is then the
same design activated from flat with ``refine=0``; with λ alone the first activation from
flat), the check activation, and the whole design against the inverse ("× inverse").

Writes the markdown table (with the λ-inverse's W_s median and 99th percentile) to stdout,
bench-results/<block>.md, every number to bench-results/<block>.json (block: --block, default
bench_shape), a picture of τ = the first value (target and the activations coloured by the
distance to the target) to bench-results/<block>_tau.png, and with --doc the table into the
block ``<!-- <block> -->`` … ``<!-- /<block> -->`` of that document with its provenance
sidecar (:func:`provenance.write_block`).

Usage:
  .venv/bin/python benchmarks/bench_shape.py --cells 18000 --doc docs/shape.md
  .venv/bin/python benchmarks/bench_shape.py --cells 3000 --taus 0.75     # quick
  .venv/bin/python benchmarks/bench_shape.py --cells 6000 --lobes 6 --taus 1 \
      --block bench_shape_six --doc docs/shape.md
  .venv/bin/python benchmarks/bench_shape.py --case channel --taus 0,0.5,1,-0.5,-1 \
      --cells 5000 --block bench_shape_channel --doc docs/shape.md
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from mpi4py import MPI

from fem_morph import analysis, directors, inverse, meshing, shell, targets

sys.path.insert(0, str(Path(__file__).resolve().parent))
import provenance  # noqa: E402

NU, GAMMA, T = 0.5, 0.005, 0.01
DESIGNS = ("metric", "lam", "bbar")
CHANNEL = {"nu": -0.5, "Lambda": 0.7, "b": 0.7853981633974483, "c": 6.0, "rho_c": 1.5,
           "length": 4.0, "height": 2.0}  # Fig 7 (fem_morph/scenes/bundled/fig7_channel_family)
MEASURES = ["benchmarks/bench_shape.py", "fem_morph/inverse", "fem_morph/shell", "fem_morph/jit.py",
            "fem_morph/minimise", "fem_morph/targets.py", "fem_morph/directors.py",
            "fem_morph/meshing.py", "fem_morph/metric.py", "fem_morph/analysis.py",
            "fem_morph/transfer.py"]


def cpu():
    return time.process_time()


def channel_family(n_cells, comm):
    """Fig 7's family: the τ = 0 channel activated from flat at uniform Λ on the pill (the
    scene's [domain] at ``n_cells``), as a :class:`targets.BentChannel` (ρ_m = 1.5/τ)."""
    c = CHANNEL
    pill = meshing.Pill(c["length"], c["height"])
    mesh = meshing.mesh_domain(pill, n_cells, comm=comm)
    d = directors.cosine(c["b"], c["c"])
    ch = shell.activate(mesh, d, c["nu"], c["Lambda"], T, keep_states=False)
    if not ch.converged:
        raise RuntimeError(f"the τ = 0 channel did not activate: {ch.reason}")
    return pill, d, targets.BentChannel(ch, comm, c["rho_c"])


def shape_rows(res, unrefined=None) -> list:
    """The unrefined and refined rows of one :func:`inverse.solve_shape` result; ``unrefined``:
    the same design with ``refine=0``, for the unrefined row of a refinement started at the
    target (which activates the unrefined design from flat only when it needs it)."""
    ref = res.stats.get("refine", {})
    st = res.stats
    # the design: b̄'s pull-back, the refinement and its start (Newton at the target, or the
    # unrefined design activated from flat); the check: the result's design from flat
    design_s = st["cpu_bbar_s"] + st.get("cpu_start_s", 0.0) + st.get("cpu_refine_s", 0.0) \
        + (st.get("cpu_activation_s", 0.0) if ref.get("start") == "flat" else 0.0)
    check_s = st.get("cpu_refined_activation_s") if ref.get("kept") else \
        st.get("cpu_activation_s")
    name = {"lam": "λ", "bbar": "b̄"}[res.lever]
    if ref.get("kept"):
        label = f"{name} refined"
    elif ref.get("accepted") == 0 and ref.get("history", [{}])[0].get("goal"):
        label = f"{name} (unrefined: within the goal)"
    else:
        label = f"{name} (refinement not kept)"
    rows = []
    if ref and ref["unrefined"] is None and unrefined is not None:
        u = unrefined.stats
        rows.append({"design": f"{name}, unrefined", **unrefined.distance,
                     "stable": unrefined.stable, "converged": unrefined.activation.converged,
                     "cpu_design_s": u["cpu_bbar_s"], "cpu_activation_s": u["cpu_activation_s"]})
    elif ref and ref["unrefined"] is not None:
        rows.append({"design": f"{name}, unrefined", **ref["unrefined"],
                     "stable": ref["stable_unrefined"], "converged": True,
                     "cpu_design_s": st["cpu_bbar_s"], "cpu_activation_s": st["cpu_activation_s"]})
    rows.append({"design": label, **res.distance, "stable": res.stable,
                 "converged": res.activation.converged, "solved": res.solved,
                 "reason": res.reason,
                 "refine": {k: v for k, v in ref.items() if k != "unrefined"},
                 "cpu_design_s": design_s, "cpu_activation_s": check_s})
    return rows


def one(tau, n_cells, comm, Gamma=GAMMA, designs=DESIGNS, lobes=3, channel=None):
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
    pct = inv.stats.get("ws_percentiles") or {}
    row = {"tau": tau, "n_cells": inv.stats.get("n_cells"), "Gamma": Gamma,
           "case": "channel" if channel is not None else f"twister, {lobes} lobes",
           "inverse_solved": inv.solved, "cpu_inverse_s": t_inv,
           "ws_median": pct.get("p50"), "ws_p99": pct.get("p99"), "designs": []}
    shapes = {}
    metric = inverse.shape_sheet(tg, inv, d, T, bbar=False)
    if "metric" in designs:
        t0 = cpu()
        act_m, dist_m, stable_m = inverse.check_sheet(metric, nu, T)
        row["designs"].append({"design": "metric only (b̄ = 0)", "converged": act_m.converged,
                               "stable": stable_m, **dist_m, "cpu_design_s": 0.0,
                               "cpu_activation_s": cpu() - t0, "reason": act_m.reason})
        shapes["metric only (b̄ = 0), activated from flat"] = (act_m.reference, act_m.positions)
        act_m.close()
    for lever in ("lam", "bbar"):
        if lever not in designs:
            continue
        res = inverse.solve_shape(tg, d, nu, T, lever=lever, start=inv, pin=pin)
        un = None
        if res.stats.get("refine", {}).get("unrefined", {}) is None:
            un = inverse.solve_shape(tg, d, nu, T, lever=lever, start=inv, pin=pin, refine=0)
            un.activation.close()
        row["designs"] += shape_rows(res, un)
        shapes[f"{row['designs'][-1]['design']}, activated from flat"] = (
            res.activation.reference, res.activation.positions)
    return row, shapes, metric


def picture(path, shapes, sheet, tau):
    """The target and the activations (rigidly aligned onto it), coloured by the node distance
    to the target (:func:`plotting.distance_to_target_png`)."""
    from scipy.spatial import cKDTree

    from fem_morph import meshing, plotting

    comm = MPI.COMM_SELF
    X = meshing.cell_vertices(sheet.mesh).reshape(-1, 2)
    X = X[sorted(set(cKDTree(X).query(X)[1]))]  # the flat nodes
    Tg = sheet.target_of(X)
    cells = meshing.cell_vertices(sheet.mesh)  # (m, 3, 2) flat vertices
    tri = cKDTree(X).query(cells.reshape(-1, 2))[1].reshape(-1, 3)
    aligned = {k: analysis.align(P[cKDTree(Xk).query(X)[1]], Tg, comm)
               for k, (Xk, P) in shapes.items()}
    plotting.distance_to_target_png(path, tri, Tg, aligned, title=f"τ = {tau:+g}")


def table(rows) -> str:
    h = ("| τ | cells | design | RMS / size | max / size | RMS (%) | branch (mirror RMS / size) "
         "| stable | CPU s: inverse | CPU s: design | CPU s: check activation | × inverse "
         "| W_s median | W_s p99 |\n" + "|---" * 14 + "|\n")
    lines = []
    for r in rows:
        for d in r["designs"]:
            total = r["cpu_inverse_s"] + d["cpu_design_s"]
            lines.append(
                f"| {r['tau']:+.2f} | {r['n_cells']} | {d['design']}, Γ = {r['Gamma']:g} | "
                f"{d['rms_rel']:.2e} | {d['max_rel']:.2e} | {100 * d['rms_rel']:.2f} % | "
                f"{d['branch']} ({d['mirror_rms_rel']:.2e}) | {d['stable']} | "
                f"{r['cpu_inverse_s']:.1f} | {d['cpu_design_s']:.1f} | "
                f"{d['cpu_activation_s']:.1f} | {total / r['cpu_inverse_s']:.1f} | "
                f"{r['ws_median']:.1e} | {r['ws_p99']:.1e} |")
    return h + "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", type=int, default=18000)
    ap.add_argument("--taus", default="0.75,-0.75,1,-1")
    ap.add_argument("--out", default="bench-results")
    ap.add_argument("--doc", default=None)
    ap.add_argument("--Gamma", type=float, default=GAMMA)
    ap.add_argument("--designs", default=",".join(DESIGNS),
                    help=f"comma-separated, of {DESIGNS}")
    ap.add_argument("--block", default="bench_shape", help="the doc block's marker name")
    ap.add_argument("--case", default="twister", choices=("twister", "channel"))
    ap.add_argument("--lobes", type=int, default=3, help="the twister's lobes (6: Fig S2)")
    args = ap.parse_args()
    designs = tuple(args.designs.split(","))
    if not set(designs) <= set(DESIGNS):
        ap.error(f"--designs: each of {DESIGNS}")
    comm = MPI.COMM_WORLD
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    channel = channel_family(args.cells, comm) if args.case == "channel" else None
    for i, tau in enumerate(float(x) for x in args.taus.split(",")):
        row, shapes, sheet = one(tau, args.cells, comm, args.Gamma, designs, args.lobes,
                                 channel)
        rows.append(row)
        print(json.dumps(row, default=str), flush=True)
        if i == 0 and comm.size == 1 and shapes:
            picture(out / f"{args.block}_tau.png", shapes, sheet, tau)
        (out / f"{args.block}.json").write_text(json.dumps(rows, indent=1, default=str))
    md = table(rows)
    print(md)
    (out / f"{args.block}.md").write_text(md)
    if args.doc and comm.rank == 0:
        provenance.write_block(args.doc, args.block, md, MEASURES)

if __name__ == "__main__":
    main()
