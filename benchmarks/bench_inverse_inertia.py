"""Benchmark: the saddle check of the λ-inverse answered by Newton's last factorisation.

After a converged Newton run the inverse solver checks that the state is a minimum by the
LDLᵀ inertia of the Hessian. When Newton's last step factorised the unshifted Hessian at a
state at most ``inverse.INERTIA_STEP`` from the final one and found no negative pivot, that
factorisation is read instead of a new one (``InverseStrategy._inertia``). This solves the
ν = −1 sphere cap (geodesic radius 1, the conformal start, Newton on this mesh) with the read
on and off (``INERTIA_STEP = -1``: every check factorises), alternating, best and median of
``--reps``, and reports time, Newton iterations, energy and how each check was answered.

  .venv/bin/python benchmarks/bench_inverse_inertia.py --n 18000 --reps 5
"""
from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

from fem_morph import directors, inverse, targets
from fem_morph.inverse import strategy


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=18000)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--gammas", default="0.005,0.0001")
    args = p.parse_args()
    t = targets.sphere_cap(1.0, 1.0, n_triangles=args.n)
    director = directors.uniform(0.0)
    step = strategy.INERTIA_STEP
    load0 = os.getloadavg()
    rows = []
    for G in (float(g) for g in args.gammas.split(",")):
        inverse.solve(t, director, -1.0, Gamma=G)  # JIT
        times = {"read": [], "separate": []}
        info = {}
        for _ in range(args.reps):
            for mode in ("read", "separate"):
                strategy.INERTIA_STEP = step if mode == "read" else -1.0
                prob = inverse.InverseProblem(t, director, -1.0, Gamma=G)
                t0 = time.perf_counter()
                r = prob.solve()
                times[mode].append(time.perf_counter() - t0)
                info[mode] = (r.iterations, r.energy, prob._inertia_reads,
                              prob._inertia_checks, r.minimiser.get("inertia_step"))
        strategy.INERTIA_STEP = step
        for mode in ("read", "separate"):
            its, E, reads, checks, st = info[mode]
            rows.append(f"| {r.stats['n_cells']} | {G:g} | {mode} | {min(times[mode]):.3f} | "
                        f"{statistics.median(times[mode]):.3f} | {its} | {E:.10e} | {reads} | "
                        f"{checks} | {st:.1e} |")
        print("\n".join(rows[-2:]), flush=True)
    load1 = os.getloadavg()
    text = "\n".join([
        f"Serial; load average (1 min) {load0[0]:.1f} at the start, {load1[0]:.1f} at the end "
        f"(2 cores); {args.reps} alternating repetitions.", "",
        "| cells | Γ | saddle check | best s | median s | Newton its | Π | read from Newton "
        "| factorised | last move |", "|---|---|---|---|---|---|---|---|---|---|", *rows]) + "\n"
    Path("bench-results").mkdir(exist_ok=True)
    Path("bench-results/inverse_inertia.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
