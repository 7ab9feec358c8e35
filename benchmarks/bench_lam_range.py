"""λ within the material's range on the paper's families: λ ≤ 1 (LCEs only contract, Sec 8)
and the remedies of Sec 8 — the regulariser W_r centred at λ₀ < 1 (``lam_rest``) and scaling a
pinned boundary (``inverse.Pin(scale=s)``).

- ``channel``: the Fig 7 family (Sec 7.2): ψ = π cos(6x)/4 on the 4 × 2 pill activated at
  Λ = 0.7, ν = −½ (the τ = 0 member), bent to ρ_m = 1.5/τ (``targets.BentChannel``), the flat
  boundary pinned to the pill (scaled by s), Γ = 0.005, solved as a family by continuation
  (``InverseProblem.solve_family``).
- ``twister``: the Fig 6 family (eq. twister), Λ = 0.85, ν = ½, azimuthal director, Γ = 0.005,
  free boundary; each member solved from flat (mesh sequencing), or as a family with
  ``--twister-family``.

Every row is checked: a member reported solved must have W_s < 1e-2 in ≥ 99 % of its cells
(recounted from the cell values) and its pinned boundary within tolerance, and a bounded solve
must not return λ > hi. Writes a markdown table (``--out``; ``--doc`` also replaces the table
between the ``<!-- bench_lam_range -->`` markers of that file) and a JSON file next to it.

    .venv/bin/python benchmarks/bench_lam_range.py --case channel --out bench-results/lam_range_channel.md
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import re
import sys
import time
from pathlib import Path

import dolfinx
import numpy as np
from mpi4py import MPI

from fem_morph import compat, directors, inverse, meshing, shell, targets

COMM = MPI.COMM_WORLD
GAMMA = 0.005
HI = 1.0


def _floats(s):
    return [float(v) for v in s.split(",") if v.strip()]


def _bounds_text(b):
    return "none" if b is None else "λ ≤ 1"


def check(res, bounds, crit=inverse.SolvedCriteria()) -> str:
    """'ok', or what is wrong with the result's verdict or bounds (recounted from cells)."""
    if res.stats.get("n_cells") is None:
        return "ok (not reached)"
    ws = np.concatenate(COMM.allgather(np.asarray(res.ws_cells)))
    lam = np.concatenate(COMM.allgather(np.asarray(res.lam_cells)))
    bad = []
    frac = float(np.mean(ws < crit.ws_tol))
    if res.solved and frac < crit.min_fraction:
        bad.append(f"solved with W_s < {crit.ws_tol:g} in {100 * frac:.2f} %")
    if res.solved and res.stats.get("pin_distance_max", 0) > res.stats.get("pin_tolerance",
                                                                            math.inf):
        bad.append("solved off the pin curve")
    if bounds is not None and bounds[1] is not None and lam.max() > bounds[1] * (1 + 1e-9):
        bad.append(f"λ max {lam.max():.6g} > {bounds[1]:g}")
    if bounds is not None and "lam_bounds" not in res.stats:
        bad.append("bounds not recorded")
    return "; ".join(bad) or "ok"


def area_stats(prob, res) -> dict:
    """On the member's current target: the flat-area mean of λ and ∫_flat λ^(1−ν) dA / A_target
    (1 where W_s = 0: √det ā = λ^(1−ν) maps flat area onto target area, eq. nematic metric)."""
    mesh, comm = prob.mesh, prob.mesh.comm
    n = compat.owned_cells(mesh)
    P = np.asarray(res.flat_positions)[compat.cell_geometry_nodes(mesh)[:n]]
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    A = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    lam = np.asarray(res.lam_cells)
    A_t = comm.allreduce(dolfinx.fem.assemble_scalar(prob._one_form))
    A_f = comm.allreduce(float(A.sum()))
    return {"lam_mean": comm.allreduce(float(np.sum(lam * A))) / A_f,
            "area_identity": comm.allreduce(float(np.sum(lam ** (1 - prob.nu) * A))) / A_t}


def row(case, tau, res, bounds, lam_rest, scale, cells, extra=None) -> dict:
    s = res.stats
    return {"case": case, "tau": tau, "lam_rest": lam_rest, "scale": scale,
            "bounds": _bounds_text(bounds), "cells": cells, "time_s": res.time,
            "iterations": res.iterations, "converged": res.converged, "solved": res.solved,
            "frac_ws_lt_1e-2": s.get("frac_ws_lt_1e-2", math.nan),
            "frac_ws_lt_1e-3": s.get("frac_ws_lt_1e-3", math.nan),
            "lam_min": s.get("lam_min", math.nan), "lam_max": s.get("lam_max", math.nan),
            "frac_at_bounds": s.get("frac_at_bounds", 0.0 if bounds is None else math.nan),
            "pin_distance": s.get("pin_distance_max"), "check": check(res, bounds),
            "reason": res.reason, **(extra or {})}


def channel(args) -> list:
    director = directors.cosine(math.pi / 4, 6.0)
    nu, Lambda = -0.5, 0.7
    pill = meshing.Pill(4.0, 2.0)
    t0 = time.perf_counter()
    mesh = meshing.mesh_domain(pill, n_triangles=args.n)
    ch = shell.activate(mesh, director, nu, Lambda, 0.01)
    if not ch.converged:
        raise SystemExit(f"the τ = 0 channel did not activate: {ch.reason}")
    family = targets.BentChannel(ch, COMM, c=1.5)
    target = targets.from_map(pill, family.map(0.0), n_triangles=args.n, name="channel")
    cells = COMM.allreduce(target.mesh.topology.index_map(2).size_local)
    if COMM.rank == 0:
        print(f"channel activated ({ch.iterations} its, {time.perf_counter() - t0:.1f} s), "
              f"target {cells} cells", flush=True)

    def set_member(tau):
        targets.remap(target, family.map(tau), params={"tau": tau})

    configs = [(None, 1.0, 1.0)] if args.free else []
    configs += [((None, HI), lr, 1.0) for lr in args.lam_rests]
    configs += [((None, HI), 1.0, s) for s in args.scales if s != 1.0]
    configs += [(None, 1.0, s) for s in args.free_scales]
    rows = []
    for bounds, lr, sc in configs:
        prob = inverse.InverseProblem(target, director, nu, Gamma=GAMMA,
                                      pin=inverse.Pin(pill, scale=sc), lam_rest=lr)
        t1 = time.perf_counter()
        areas = {}
        res = prob.solve_family(set_member, args.taus, lam_bounds=bounds,
                                on_member=lambda tau, r: areas.update({tau: area_stats(prob, r)}))
        for tau, r in zip(args.taus, res):
            rows.append(row("channel", tau, r, bounds, lr, sc, cells, areas.get(tau)))
            _print(rows[-1])
        if COMM.rank == 0:
            print(f"  family {time.perf_counter() - t1:.1f} s", flush=True)
    return rows


def twister(args) -> list:
    director, nu, Lambda = directors.azimuthal(), 0.5, 0.85
    configs = [(None, 1.0)] if args.free else []
    configs += [((None, HI), lr) for lr in args.lam_rests]
    configs += [(None, lr) for lr in args.free_lam_rests]
    rows = []
    if args.twister_family:
        target = targets.twister(0.0, Lambda, nu, n_triangles=args.twister_n,
                                 embed_center=False)
        cells = COMM.allreduce(target.mesh.topology.index_map(2).size_local)

        def set_member(tau):
            targets.remap(target, targets.twister_map(tau, Lambda, nu), params={"tau": tau})

        for bounds, lr in configs:
            prob = inverse.InverseProblem(target, director, nu, Gamma=GAMMA, lam_rest=lr)
            areas = {}
            res = prob.solve_family(
                set_member, args.taus, lam_bounds=bounds,
                on_member=lambda tau, r: areas.update({tau: area_stats(prob, r)}))
            for tau, r in zip(args.taus, res):
                rows.append(row("twister (family)", tau, r, bounds, lr, None, cells,
                                areas.get(tau)))
                _print(rows[-1])
        return rows
    for tau in args.taus:
        target = targets.twister(tau, Lambda, nu, n_triangles=args.twister_n)
        cells = COMM.allreduce(target.mesh.topology.index_map(2).size_local)
        for bounds, lr in configs:
            prob = inverse.InverseProblem(target, director, nu, Gamma=GAMMA, lam_rest=lr,
                                          lam_bounds=bounds)
            r = prob.solve()
            rows.append(row("twister", tau, r, bounds, lr, None, cells, area_stats(prob, r)))
            _print(rows[-1])
    return rows


def _print(r):
    if COMM.rank == 0:
        print(f"{r['case']} τ={r['tau']:g} λ₀={r['lam_rest']:g} s={r['scale']} {r['bounds']}: "
              f"solved={r['solved']} conv={r['converged']} "
              f"{100 * r['frac_ws_lt_1e-2']:.2f}/{100 * r['frac_ws_lt_1e-3']:.2f} % "
              f"λ∈[{r['lam_min']:.3f}, {r['lam_max']:.3f}] at bound "
              f"{100 * r['frac_at_bounds']:.2f} % {r['time_s']:.1f} s check={r['check']}"
              + ("" if r["solved"] else f"\n    {r['reason'][-300:]}"), flush=True)


def _f(x, spec):
    return "-" if x is None else format(x, spec)


def table(rows) -> str:
    head = ("| family | τ | cells | λ₀ | pin scale | λ bounds | time (s) | its | converged | "
            "solved | W_s < 1e-2 | W_s < 1e-3 | λ min | λ max | λ mean (flat) | "
            "∫λ^(1−ν) dA / A_target | cells on the bound | check |\n" + "|---" * 18 + "|\n")
    out = head
    for r in rows:
        sc = "-" if r["scale"] is None else f"{r['scale']:g}"
        out += (f"| {r['case']} | {r['tau']:g} | {r['cells']} | {r['lam_rest']:g} | {sc} | "
                f"{r['bounds']} | {r['time_s']:.1f} | {r['iterations']} | {r['converged']} | "
                f"{r['solved']} | {100 * r['frac_ws_lt_1e-2']:.2f} % | "
                f"{100 * r['frac_ws_lt_1e-3']:.2f} % | {r['lam_min']:.3f} | "
                f"{r['lam_max']:.3f} | {_f(r.get('lam_mean'), '.3f')} | "
                f"{_f(r.get('area_identity'), '.4f')} | {100 * r['frac_at_bounds']:.2f} % | "
                f"{r['check']} |\n")
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--case", choices=["channel", "twister", "both"], default="both")
    p.add_argument("--n", type=int, default=5000, help="cells of the channel's pill")
    p.add_argument("--twister-n", type=int, default=18000)
    p.add_argument("--twister-family", action="store_true",
                   help="solve the twister members by continuation (solve_family)")
    p.add_argument("--taus", type=_floats, default=[0.0, 0.5, 1.0])
    p.add_argument("--lam-rests", type=_floats, default=[1.0, 0.9, 0.8],
                   help="λ₀ of the bounded solves")
    p.add_argument("--scales", type=_floats, default=[1.0, 0.95, 0.9, 0.85],
                   help="channel: pin scales of the bounded solves (λ₀ = 1)")
    p.add_argument("--free-scales", type=_floats, default=[],
                   help="channel: pin scales of unbounded solves (λ₀ = 1)")
    p.add_argument("--free-lam-rests", type=_floats, default=[],
                   help="twister: λ₀ of unbounded solves")
    p.add_argument("--no-free", dest="free", action="store_false",
                   help="skip the unbounded λ₀ = 1 reference")
    p.add_argument("--out", default="bench-results/lam_range.md")
    p.add_argument("--doc", default=None)
    args = p.parse_args(argv)
    rows = []
    if args.case in ("channel", "both"):
        rows += channel(args)
    if args.case in ("twister", "both"):
        rows += twister(args)
    argl = list(argv if argv is not None else sys.argv[1:])
    if "--doc" in argl:
        i = argl.index("--doc")
        del argl[i:i + 2]
    cmd = " ".join([".venv/bin/python benchmarks/bench_lam_range.py", *argl])
    md = table(rows) + (f"\nMachine: {platform.machine()}, {COMM.size} rank(s), "
                        f"OPENBLAS_NUM_THREADS=1; command: `{cmd.strip()}`\n")
    if COMM.rank == 0:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(md)
        out.with_suffix(".json").write_text(json.dumps(rows, indent=1, default=str))
        print(md)
        if args.doc:
            doc = Path(args.doc)
            text = doc.read_text()
            block = f"<!-- bench_lam_range -->\n{md}<!-- /bench_lam_range -->"
            pat = re.compile(r"<!-- bench_lam_range -->.*?<!-- /bench_lam_range -->", re.S)
            text = pat.sub(lambda _: block, text) if pat.search(text) else text + "\n" + block + "\n"
            doc.write_text(text)


if __name__ == "__main__":
    main()
