"""Benchmark: time to compute a 100-member family λ(r, τ) on 200 radii (fem_morph.revolution).

Paraboloid director (Λ = 0.8, ν = 1/2, a = 1), family z_τ = τρ²/2, τ ∈ [0, 1], for the centre
protocol λ(0, τ) = 1, the annulus protocol ε = 0.05, and curved → curved (a_i = 0.5 → a_f = 1,
Λ = 0.85, ε = 0.01). Writes a markdown table to bench-results/revolution.md and stdout.
Usage: .venv/bin/python benchmarks/bench_revolution.py [--members 100] [--radii 200]
"""
import argparse
import os
import platform
import time

import numpy as np

from fem_morph import revolution as rv


def bench(label, director, taus, protocol, r, nu, zi=None):
    t0 = time.perf_counter()
    fam = rv.solve_family(director, rv.paraboloid_family, taus, protocol, r, nu, zi)
    dt = time.perf_counter() - t0
    nfev = sum(s.nfev for s in fam.solutions)
    return {"case": label, "members": len(taus), "radii": len(r), "seconds": dt,
            "ms_per_member": 1e3 * dt / len(taus), "rhs_evals": nfev, "ok": fam.ok}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--members", type=int, default=100)
    p.add_argument("--radii", type=int, default=200)
    p.add_argument("--out", default="bench-results/revolution.md")
    a = p.parse_args()
    Lambda, nu = 0.8, 0.5
    d = rv.paraboloid_director(Lambda, nu, 1.0)
    taus = np.linspace(0, 1, a.members)
    rows = [
        bench("flat, centre λ(0)=1", d, taus, rv.centre_protocol(1.0),
              np.linspace(0, d.r_max, a.radii), nu),
        bench("flat, annulus ε=0.05", d, taus, rv.annulus_protocol(0.05, Lambda),
              np.linspace(0.05, d.r_max, a.radii), nu),
    ]
    dc = rv.paraboloid_to_paraboloid_director(0.85, nu, 0.5, 1.0)
    rows.append(bench("curved 0.5→1 (Λ=0.85), annulus ε=0.01", dc, np.linspace(0.5, 1, a.members),
                      rv.annulus_protocol(0.01, 0.85, 0.5, 1.0),
                      np.linspace(0.01, dc.r_max, a.radii), nu, lambda x: 0.5 * np.asarray(x)))
    lines = ["# revolution: λ(r, τ) family timing", "",
             f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, "
             f"numpy {np.__version__}; solve_ivp DOP853 rtol {rv.RTOL:g}", "",
             "| case | members | radii | time [s] | ms / member | RHS evals | all ok |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['members']} | {r['radii']} | {r['seconds']:.2f} | "
                     f"{r['ms_per_member']:.1f} | {r['rhs_evals']} | {r['ok']} |")
    text = "\n".join(lines) + "\n"
    print(text)
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    with open(a.out, "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
