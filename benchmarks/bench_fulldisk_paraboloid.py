"""Benchmark: why the full-disk paraboloid λ moves near the defect under refinement.

Target: the paraboloid z = ρ²/2 (the design member, τ = 1) on the full disk (no hole), flat image
at 0.6 of the director's r_max (``paraboloid_cap``), paraboloid director Λ = 0.8, ν ∈ {½, 0};
single bare solves (``solve(starts=1, coarse=None)``, from u = the target's plan view, pole on
the defect, λ = 1) at 2k, 4.5k, 9k, 18k cells, and the default solve (multistart and mesh
sequencing), which lands on a lower minimum with the defect off the pole.

Each FE λ (per cell, at the cell's flat radius r about the defect) is compared with two references:

- λ₁: the regular solution λ(0) = 1 of the λ(r, τ) ODE (``revolution.solve_lambda``);
- λ_Γ: the axisymmetric minimiser of the same Γ-regularised energy with the pole on the defect,
  resolved on a graded 1D mesh (``inverse.axisym.minimiser``): the continuum limit of the FE
  solve if the FE state is axisymmetric.

Candidates probed: the sheet's soft translation (pole held at the defect vs free), Γ (5e-3,
1e-3, 1e-4, pole held: with the sheet free, the bare solves at Γ ≤ 1e-3 leave the defect at 2k
and 4.5k cells, and the one at Γ = 1e-4, 9k cells stalls), quadrature degree (2, 4, 6), a node
at the defect or not, and a tie-breaker centred at λ_rest = Λ (only if
``inverse.InverseProblem`` accepts ``lam_rest``). Columns: mean / max |λ − ref| over cells with
r > 0.1 r_cap, the largest binned error (bins of 0.1 r_cap on [0.1, 0.9] r_cap), the binned
error near the centre (0.1 ≤ r/r_cap < 0.3), λ of the six cells nearest the defect, Π,
∫W_s dA and the pole's flat offset from the defect.

Measured (2 shared cores): holding the pole, quadrature 2/4/6 and the centre node change the
centred FE λ by < 3e-3. The FE λ converges towards λ_Γ, not λ₁: λ_Γ lies above λ₁ (0.11 at
r = 0.06, 0.03 at r = 0.5 for ν = ½, Γ = 5e-3; the gap shrinks ≈ Γ^0.45) and is unbounded at the
defect, because W_r pulls λ towards 1 and the ODE solutions above λ₁ leave λ = 1 towards the
defect (centre exponent p < 0, docs/revolution.md). The default solve finds lower minima with
the defect 0.7 (ν = ½) or 0.35 (ν = 0) off the pole.

Writes bench-results/fulldisk_paraboloid.md and .json.

  .venv/bin/python benchmarks/bench_fulldisk_paraboloid.py            # all cases, ~10 min
  .venv/bin/python benchmarks/bench_fulldisk_paraboloid.py --quick    # N ≤ 4.5k
  .venv/bin/python benchmarks/bench_fulldisk_paraboloid.py --only free,gamma
"""
from __future__ import annotations

import argparse
import inspect
import json
import logging
import math
import time
from pathlib import Path

import numpy as np

from fem_morph import compat, inverse, revolution, targets
from fem_morph.inverse import axisym

LAMBDA = 0.8
SIZES = (2000, 4500, 9000, 18000)
CASES = ("free", "default", "held", "gamma", "quadrature", "no_centre_node", "lam_rest")


def paraboloid_cap(design, nu, a=1.0, Lambda=LAMBDA, frac=0.6):
    """ρ of the target cap whose flat image stays at ``frac`` of the director's disk r ≤ r_max
    (the same rule as benchmarks/bench_inverse_minima.py)."""
    r = design.r_max
    abar_tt = (((1.5 * a**2) * Lambda ** (1 - nu) * r**2 + 1) ** (2 / 3) - 1) / a**2
    return frac * math.sqrt(abar_tt)


class PoleHeld(inverse.InverseProblem):
    """The flat position of the node nearest the reference centre (the pole) held where it
    starts (on the defect), besides the rotation pin: removes the sheet's soft translation."""

    def _rigid_bcs(self, modes):
        return super()._rigid_bcs(tuple(sorted(set(modes) | {"tx", "ty"})))


def has_lam_rest() -> bool:
    return "lam_rest" in inspect.signature(inverse.InverseProblem.__init__).parameters


def errors(lam, r, ref, r_cap):
    """|λ − ref| per cell (cells with r > 0.1 r_cap: mean, max) and of bin averages (9 bins of
    width 0.1 r_cap on [0, 0.9 r_cap], the first left out: largest, and largest of the two bins
    0.1 ≤ r/r_cap < 0.3, "centre")."""
    e = np.abs(lam - ref)[r > 0.1 * r_cap]
    binned = []
    for i in range(1, 9):
        k = (r >= 0.1 * i * r_cap) & (r < 0.1 * (i + 1) * r_cap)
        binned.append(abs(lam[k].mean() - ref[k].mean()) if k.any() else 0.0)
    return {"mean": float(e.mean()), "max": float(e.max()), "bin_max": float(max(binned)),
            "bin_centre": float(max(binned[:2]))}


_REF_CACHE = {}


def axisymmetric_reference(design, nu, Gamma, rho_cap, lam_rest):
    key = (nu, Gamma, lam_rest)
    if key not in _REF_CACHE:
        _REF_CACHE[key] = axisym.minimiser(design, lambda p: p, nu, Gamma, rho_cap,
                                                   n=300, lam_rest=lam_rest)
    return _REF_CACHE[key]


def run(N, nu, Gamma=5e-3, quadrature_degree=2, held=False, embed_center=True, lam_rest=1.0,
        default=False, max_it=800):
    design = revolution.paraboloid_director(LAMBDA, nu, 1.0)
    rho_cap = paraboloid_cap(design, nu)
    target = targets.paraboloid(1.0, rho_cap, n_triangles=N, embed_center=embed_center)
    kw = {"lam_rest": lam_rest} if lam_rest != 1.0 else {}
    cls = PoleHeld if held else inverse.InverseProblem
    prob = cls(target, design.director(), nu, Gamma=Gamma, quadrature_degree=quadrature_degree,
               **kw)
    t0 = time.perf_counter()
    res = (prob.solve(max_it=max_it) if default
           else prob.solve(starts=1, coarse=None, max_it=max_it))
    seconds = time.perf_counter() - t0
    X = target.X
    pole = res.flat_positions[int(np.argmin(np.hypot(X[:, 0], X[:, 1])))]
    c, lam = res.flat_centroids, res.lam_cells
    r = np.hypot(c[:, 0], c[:, 1])
    U = res.flat_positions
    r_cap = float(np.hypot(U[:, 0], U[:, 1]).max())
    lam1 = revolution.solve_lambda(design, lambda p: p, nu, 0.0, 1.0, np.clip(r, 1e-9, None))
    ref = axisymmetric_reference(design, nu, Gamma, rho_cap, lam_rest)
    lamG = ref.lam_at(r)
    geom = compat.cell_geometry_nodes(target.mesh)[: len(lam)]
    Y = target.mesh.geometry.x[geom]
    area = 0.5 * np.linalg.norm(np.cross(Y[:, 1] - Y[:, 0], Y[:, 2] - Y[:, 0]), axis=1)
    near = np.argsort(r)[:6]
    return {"N": int(res.stats["n_cells"]), "nu": nu, "Gamma": Gamma, "qdeg": quadrature_degree,
            "held": held, "default_solve": default, "centre_node": embed_center, "lam_rest": lam_rest,
            "converged": bool(res.converged), "iterations": int(res.iterations),
            "energy": float(res.energy), "ws_energy": float(np.sum(res.ws_cells * area)),
            "seconds": seconds, "pole_offset": float(np.hypot(*pole)), "r_cap": r_cap,
            "near_defect_lam": float(lam[near].mean()), "near_defect_r": float(r[near].mean()),
            "vs_lam1": errors(lam, r, lam1, r_cap), "vs_lamG": errors(lam, r, lamG, r_cap),
            "axisym_energy": ref.energy}


def cases(only, sizes):
    small = tuple(n for n in sizes if n <= 9000)
    if "free" in only:
        for nu in (0.5, 0.0):
            for N in sizes:
                yield "free sheet", dict(N=N, nu=nu)
    if "default" in only:
        for nu in (0.5, 0.0):
            for N in sizes:
                yield "default solve (multistart, sequencing)", dict(N=N, nu=nu, default=True)
    if "held" in only:
        for nu in (0.5, 0.0):
            for N in sizes:
                yield "pole held at the defect", dict(N=N, nu=nu, held=True)
    if "gamma" in only:
        for G in (1e-3, 1e-4):
            for N in sizes:
                yield f"Γ = {G:g}, pole held", dict(N=N, nu=0.5, Gamma=G, held=True)
    if "quadrature" in only:
        for q in (4, 6):
            for N in small[1:3] or small:
                yield f"quadrature degree {q}", dict(N=N, nu=0.5, quadrature_degree=q)
    if "no_centre_node" in only:
        for N in sizes:
            yield "no node at the defect", dict(N=N, nu=0.5, embed_center=False)
    if "lam_rest" in only:
        if not has_lam_rest():
            yield "λ_rest = Λ: not available (InverseProblem has no lam_rest)", None
            return
        for nu in (0.5, 0.0):
            for N in sizes:
                yield "tie-breaker at λ_rest = Λ", dict(N=N, nu=nu, lam_rest=LAMBDA)


def table(rows):
    md = ["| case | ν | Γ | cells | conv | its | Π | ∫W_s | pole offset | λ, 6 cells at defect "
          "| λ−λ₁ mean / max | λ−λ₁ bins max / centre | λ−λ_Γ mean / max | λ−λ_Γ bins max / "
          "centre |", "|" + "---|" * 14]
    for case, r in rows:
        if r is None:
            md.append(f"| {case} |" + " |" * 13)
            continue
        a, b = r["vs_lam1"], r["vs_lamG"]
        md.append(
            f"| {case} | {r['nu']:g} | {r['Gamma']:g} | {r['N']} | "
            f"{'yes' if r['converged'] else 'NO'} "
            f"| {r['iterations']} | {r['energy']:.4e} | {r['ws_energy']:.2e} | "
            f"{r['pole_offset']:.3f} | {r['near_defect_lam']:.3f} | {a['mean']:.4f} / "
            f"{a['max']:.3f} | {a['bin_max']:.4f} / {a['bin_centre']:.4f} | {b['mean']:.4f} / "
            f"{b['max']:.3f} | {b['bin_max']:.4f} / {b['bin_centre']:.4f} |")
    return "\n".join(md) + "\n"


def parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="2k and 4.5k cells only")
    p.add_argument("--only", default=",".join(CASES), help=f"comma list of {', '.join(CASES)}")
    p.add_argument("--max-it", type=int, default=800)
    return p.parse_args()


def main():
    args = parse()
    logging.getLogger().setLevel(logging.WARNING)
    sizes = SIZES[:2] if args.quick else SIZES
    rows = []
    for case, kw in cases(args.only.split(","), sizes):
        r = run(**kw, max_it=args.max_it) if kw is not None else None
        rows.append((case, r))
        if r is not None:
            print(f"{case} ν={r['nu']:g} Γ={r['Gamma']:g} N={r['N']}: conv {r['converged']}, "
                  f"{r['iterations']} its, Π {r['energy']:.4e}, λ−λ₁ centre "
                  f"{r['vs_lam1']['bin_centre']:.4f}, λ−λ_Γ centre {r['vs_lamG']['bin_centre']:.4f}"
                  f", {r['seconds']:.1f} s", flush=True)
    refs = {f"ν={k[0]:g} Γ={k[1]:g} λ_rest={k[2]:g}": {
        "energy": m.energy, "ws_energy": m.ws_energy, "converged": m.converged,
        "lam_at": dict(zip(("1e-3", "1e-2", "0.06", "0.145", "0.5"),
                           m.lam_at([1e-3, 1e-2, 0.06, 0.145, 0.5]).round(4).tolist()))}
        for k, m in _REF_CACHE.items()}
    text = table(rows)
    text += "\nAxisymmetric minimisers λ_Γ (inverse.axisym.minimiser, 300 graded cells):\n\n"
    text += "| case | Π | ∫W_s | λ at r = 1e-3, 1e-2, 0.06, 0.145, 0.5 |\n|---|---|---|---|\n"
    for k, v in refs.items():
        text += (f"| {k} | {v['energy']:.4e} | {v['ws_energy']:.2e} | "
                 f"{', '.join(f'{x:.4f}' for x in v['lam_at'].values())} |\n")
    Path("bench-results").mkdir(exist_ok=True)
    Path("bench-results/fulldisk_paraboloid.md").write_text(text)
    Path("bench-results/fulldisk_paraboloid.json").write_text(
        json.dumps({"rows": [{"case": c, **(r or {})} for c, r in rows], "references": refs},
                   indent=1))
    print(text)


if __name__ == "__main__":
    main()
