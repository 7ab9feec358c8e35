"""Benchmark: MUMPS's fill-reducing orderings on the Hessians fem_morph factorises. Run on
demand, serial; not a test.

Every LDLᵀ factorisation of the Newton layer is MUMPS's (``EnergyProblem.direct_ksp``), ordered
by ``minimise.problem.MUMPS_ORDERING``. This benchmark takes the matrices that layer factorised
last in three solves, each at ``--sizes`` triangles:

- ``shell``: ``shell.activate`` of the azimuthal disk, Λ = 0.85, ν = ½, t = 0.01 (the Koiter
  cone): its fine Hessian and the Hessian of the coarse path (mesh sequencing's first level);
- ``inverse``: ``inverse.solve`` of the cone target, Λ = 0.85, ν = ½, Γ = 5e-3 (the condensed
  Hessian S of the λ-inverse);
- ``conformal``: ``inverse.solve`` of the unit sphere cap, ν = −1, Γ = 1e-4 (the conformal
  start: S of the (u, s) problem, factorised by the flattening and every Newton step);

and factorises each again with every ordering of MUMPS (ICNTL(7): 0 AMD, 2 AMF, 4 PORD, 6 QAMD,
7 MUMPS's own choice; 3 SCOTCH and 5 METIS are listed when the MUMPS has them, else MUMPS runs
PORD for them), with the problem's other controls (``mumps_controls``). Per matrix and ordering:
the ordering MUMPS used (INFOG(7)), the entries of the factor (INFOG(29)), its flops (RINFOG(3)),
the CPU s of the analysis with the first factorisation, and of a numerical refactorisation
(best of 5, the analysis kept), and the cost of k factorisations per analysis (analysis +
k refactorisations, k = the Newton steps the solve took on that matrix).

Writes a markdown table to stdout, bench-results/ordering.{md,json} and, with --doc, into the
block ``<!-- bench_ordering -->`` … ``<!-- /bench_ordering -->`` of that file, with a
provenance sidecar (benchmarks/provenance.py).

Usage:
  .venv/bin/python benchmarks/bench_ordering.py --sizes 18000,72000 --doc docs/scaling.md
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from fem_morph import directors, inverse, meshing, shell, targets  # noqa: E402
from fem_morph.minimise import problem as mproblem  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
import provenance  # noqa: E402

MEASURES = [*provenance.LAM_INVERSE, "fem_morph/minimise", "fem_morph/shell", "fem_morph/jit.py",
            "fem_morph/metric.py", "fem_morph/targets.py", "fem_morph/meshing.py",
            "fem_morph/directors.py", "fem_morph/transfer.py", "benchmarks/bench_ordering.py"]

ORDERINGS = {0: "AMD", 2: "AMF", 3: "SCOTCH", 4: "PORD", 5: "METIS", 6: "QAMD", 7: "MUMPS's choice"}


class Captured:
    """The matrices ``EnergyProblem.factorise`` factorised, the last one per size, with the
    problem's MUMPS controls and the number of factorisations of that size."""

    def __init__(self):
        self.mats, self.controls, self.count = {}, {}, {}
        self._orig = mproblem.EnergyProblem.factorise
        cap = self

        def factorise(problem, A=None):
            out = cap._orig(problem, A)
            M = problem._direct.getOperators()[0]
            n = M.getSize()[0]
            old = cap.mats.pop(n, None)
            if old is not None:
                old.destroy()
            cap.mats[n] = M.copy()
            cap.controls[n] = problem.mumps_controls()
            cap.count[n] = cap.count.get(n, 0) + 1
            return out
        mproblem.EnergyProblem.factorise = factorise

    def take(self):
        """The captures so far, then forget them."""
        out = (self.mats, self.controls, self.count)
        self.mats, self.controls, self.count = {}, {}, {}
        return out

    def close(self):
        mproblem.EnergyProblem.factorise = self._orig


def factor_costs(M, controls, ordering, tag):
    """One ordering on one matrix: INFOG(7), INFOG(29), RINFOG(3), analysis s, refactor s."""
    ksp, names = mproblem.ldlt_ksp(M, {**controls, "icntl_7": ordering},
                                   f"bench_ordering_{tag}_{ordering}_")
    t0 = time.process_time()
    ksp.setUp()
    first = time.process_time() - t0
    mproblem.drop_options(names)
    F = ksp.getPC().getFactorMatrix()
    out = {"used": int(F.getMumpsInfog(7)), "nnz_L": int(F.getMumpsInfog(29)),
           "flops": float(F.getMumpsRinfog(3)), "first_s": first}
    refac = []
    for _ in range(5):
        M.scale(1.0 + 1e-13)  # new values, same pattern: a numerical factorisation
        ksp.setOperators(M)
        t0 = time.process_time()
        ksp.setUp()
        refac.append(time.process_time() - t0)
    out["refactor_s"] = min(refac)
    out["analysis_s"] = max(first - out["refactor_s"], 0.0)
    ksp.destroy()
    return out


def solves(n):
    """(label, solve) of the three problems at n triangles."""
    def cone_shell():
        mesh = meshing.disk(1.0, n_triangles=n)
        r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, 0.01)
        assert r.converged, r.reason

    def cone_inverse():
        t = targets.cone(0.85, 0.5, n_triangles=n, embed_center=False)
        r = inverse.solve(t, directors.azimuthal(), 0.5)
        assert r.converged, r.reason

    def cap_conformal():
        t = targets.sphere_cap(1.0, 1.0, n_triangles=n)
        r = inverse.solve(t, directors.uniform(0.0), -1.0, Gamma=1e-4)
        assert r.converged, r.reason
    return [("shell", cone_shell), ("inverse", cone_inverse), ("conformal", cap_conformal)]


def run(sizes):
    cap = Captured()
    rows = []
    try:
        for n in sizes:
            for label, solve in solves(n):
                solve()
                mats, controls, count = cap.take()
                keep = sorted(mats)
                # the shell: its fine Hessian and its coarse path's (the smallest matrix)
                keep = [keep[-1]] if label != "shell" else sorted({keep[0], keep[-1]})
                for size in keep:
                    M = mats[size]
                    base = {"problem": label, "cells": n, "unknowns": size,
                            "nnz_A": int(M.getInfo()["nz_used"]), "factorisations": count[size],
                            "level": "fine" if size == max(mats) else "coarse path"}
                    for o in ORDERINGS:
                        c = factor_costs(M, controls[size], o, f"{label}{n}_{size}")
                        k = count[size]
                        rows.append({**base, "ordering": o, **c,
                                     "k_cost_s": c["analysis_s"] + k * c["refactor_s"]})
                        print(json.dumps(rows[-1]), flush=True)
                for M in mats.values():
                    M.destroy()
    finally:
        cap.close()
    return rows


def table(rows) -> str:
    cols = ["problem", "cells", "matrix: unknowns, nnz", "factorisations", "ICNTL(7) asked",
            "used (INFOG(7))", "nnz(L)", "flops", "analysis s", "refactorisation s",
            "analysis + k refactorisations s"]

    def cells(r):
        return [r["problem"], r["cells"], f"{r['level']}: {r['unknowns']}, {r['nnz_A']}",
                r["factorisations"], f"{r['ordering']} ({ORDERINGS[r['ordering']]})",
                f"{r['used']} ({ORDERINGS.get(r['used'], '?')})", f"{r['nnz_L'] / 1e6:.2f}M",
                f"{r['flops']:.2e}", f"{r['analysis_s']:.3f}", f"{r['refactor_s']:.3f}",
                f"{r['k_cost_s']:.2f}"]
    load = os.getloadavg()[0]
    head = (f"Machine: {platform.machine()}, serial, OPENBLAS_NUM_THREADS=1; CPU (process) s; "
            f"load average (1 min) {load:.1f} at the end. k: the factorisations of that matrix "
            "in the solve (its Newton steps, saddle checks and, for the conformal start, the "
            "flattening).")
    return "\n".join([head, "", *provenance.markdown_table(cols, rows, cells)])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="18000")
    ap.add_argument("--doc", default=None)
    args = ap.parse_args()
    rows = run([int(s) for s in args.sizes.split(",")])
    md = table(rows)
    print(md)
    res = ROOT / "bench-results"
    res.mkdir(exist_ok=True)
    (res / "ordering.md").write_text(md)
    (res / "ordering.json").write_text(json.dumps(rows, indent=1))
    if args.doc:
        provenance.write_block(args.doc, "bench_ordering", md, MEASURES)


if __name__ == "__main__":
    main()
