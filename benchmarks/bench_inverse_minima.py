"""Benchmark: does the default λ-inverse solve land on the lowest minimum?

Problem III is not convex: at λ = 1 the programmed metric does not see the director, and the
flat sheet's offset from the director's defect is a soft mode with local minima. For each case
this study solves the same InverseProblem from probe starts that the default solve does not
use (other uniform λ₀, other rigid shifts of the flat reference, a shorter Γ-continuation),
each on the target mesh itself, and compares the default solve with the lowest energy reached
by any of them or by the default.

Cases: cones Λ ∈ {0.95, 0.85, 0.7, 0.5} × ν ∈ {−½, 0, ½} × Γ ∈ {5e-3, 1e-4} (ν = −1 makes no
cone: an isotropic azimuthal disk stays flat; its row is the sphere cap), the twister τ = 1 and
paraboloid family members (annulus, the Fig 4d patch).

With ``--design-rows N`` the same run then adds the design rows: the default solve of the
cones Λ ∈ {0.7, 0.8, 0.9} × ν ∈ {−½, 0, 0.3} at N cells against the ν = ½ cone Λ = 0.85 (time)
and against the solve started at the exact design (energy), as ``--design``.

Writes bench-results/inverse_minima.md and .json; with --doc, the tables into the block
``<!-- bench_inverse_minima -->`` of that markdown file with a provenance sidecar
(benchmarks/provenance.py).

  .venv/bin/python benchmarks/bench_inverse_minima.py --n 2000
  .venv/bin/python benchmarks/bench_inverse_minima.py --n 2000 --only cone --quick
  .venv/bin/python benchmarks/bench_inverse_minima.py --speed 18000   # cone vs twister
  .venv/bin/python benchmarks/bench_inverse_minima.py --design 18000  # cones ν < ½ vs ν = ½
  .venv/bin/python benchmarks/bench_inverse_minima.py --n 2000 --design-rows 18000 \
      --doc docs/inverse.md        # both in one run, into the document
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from fem_morph import directors, inverse, revolution, targets  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import provenance  # noqa: E402

MEASURES = [*provenance.LAM_INVERSE, "fem_morph/minimise", "fem_morph/metric.py",
            "fem_morph/targets.py", "fem_morph/meshing.py", "fem_morph/transfer.py",
            "fem_morph/directors.py", "fem_morph/revolution", "benchmarks/bench_inverse_minima.py"]


def parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=2000, help="triangles per target")
    p.add_argument("--only", default="cone,sphere,twister,paraboloid")
    p.add_argument("--quick", action="store_true", help="cones at Λ = 0.85, 0.5 only")
    p.add_argument("--lams", default=None, help="comma-separated cone Λ (default all four)")
    p.add_argument("--max-it", type=int, default=300)
    p.add_argument("--doc", default=None,
                   help="also write the tables into the block bench_inverse_minima of this file")
    p.add_argument("--design-rows", type=int, default=0, metavar="N",
                   help="after the probe rows, in the same run: the design rows at N cells "
                        "(cones Λ ∈ {0.7, 0.8, 0.9} × ν ∈ {−½, 0, 0.3}, see --design)")
    p.add_argument("--speed", type=int, default=0, metavar="N",
                   help="instead: the default solve of the cone and the twister τ = ±1 at N "
                        "cells side by side, and the cone's bare single direct solve")
    p.add_argument("--design", type=int, default=0, metavar="N",
                   help="instead: the default solve of the cones Λ ∈ {0.7, 0.8, 0.9} × "
                        "ν ∈ {−½, 0, 0.3, ½} at N cells against the solve started at the exact "
                        "design (u = X, λ = Λ; one start, no sequencing), in one run")
    p.add_argument("--rules", default=None, metavar="JSON",
                   help="instead: from the design rows of a run (its JSON), what each "
                        "stopping rule of the multistart would keep and cost")
    p.add_argument("--gammas", default="0.005", help="with --design: comma-separated Γ")
    p.add_argument("--nus", default="-0.5,0,0.3,0.5", help="with --design: comma-separated ν")
    p.add_argument("--direct-twister", action="store_true",
                   help="with --speed: also the twister's bare direct solve (slow)")
    return p.parse_args()


def _probe(prob, flat_xy, lam0, Gamma=None, **kw):
    """One solve from (flat_xy, λ₀) with the single given start (no multistart)."""
    t0 = time.perf_counter()
    try:
        prob.reset(flat_xy=flat_xy, lam=lam0)
    except inverse.InverseInputError as e:
        return {"energy": math.inf, "converged": False, "its": 0, "s": 0.0, "note": str(e)}
    if Gamma is not None:
        prob.set_Gamma(Gamma)
    r = prob.solve(starts=1, coarse=None, **kw)
    return {"energy": r.energy, "converged": r.converged, "its": r.iterations,
            "s": time.perf_counter() - t0}


def explore(prob, Gamma, max_it):
    """Energies from probe starts / strategies that the default does not use (other λ₀,
    other shifts of the sheet, a shorter Γ-continuation), then the default; {name: dict}."""
    X = prob.target.X
    out = {}
    lam_a = prob.area_matched_lambda()
    for lam0 in (0.8, 0.9, 0.95, 1.1):
        out[f"λ₀={lam0:g}"] = _probe(prob, X, lam0, Gamma, max_it=max_it)
    size = prob._flat_size()
    for dx, dy in ((0.05, 0), (0.1, 0), (-0.2, 0), (0.3, 0), (0, 0.1)):
        out[f"λ₀={lam_a:.3g}, shift ({dx:g}, {dy:g})·R"] = _probe(
            prob, X + [dx * size, dy * size], lam_a, Gamma, max_it=max_it)
    t0 = time.perf_counter()
    prob.reset()
    prob.set_Gamma(10 * Gamma)
    r1 = prob.solve(starts=1, coarse=None, max_it=max_it)
    prob.set_Gamma(Gamma)
    r = prob.solve(starts=1, coarse=None, max_it=max_it)
    out["Γ-continuation 10Γ → Γ"] = {"energy": r.energy, "converged": r.converged,
                                     "its": r1.iterations + r.iterations,
                                     "s": time.perf_counter() - t0}
    t0 = time.perf_counter()
    prob.reset()
    r = prob.solve(max_it=max_it)
    out["default"] = {"energy": r.energy, "converged": r.converged, "its": r.iterations,
                      "s": time.perf_counter() - t0, "solved": r.solved,
                      "spread": r.stats.get("start_spread"), "starts": r.stats.get("starts"),
                      "levels": r.stats.get("levels")}
    return out


def cases(args):
    n = args.n
    only = args.only.split(",")
    if "cone" in only:
        lams = (0.85, 0.5) if args.quick else (0.95, 0.85, 0.7, 0.5)
        if args.lams:
            lams = tuple(float(v) for v in args.lams.split(","))
        for Lam in lams:
            for nu in (-0.5, 0.0, 0.5):
                t = targets.cone(Lam, nu, n_triangles=n, embed_center=False)
                for G in (5e-3, 1e-4):
                    yield (f"cone Λ={Lam:g} ν={nu:g} Γ={G:g}",
                           lambda t=t, nu=nu, G=G: inverse.InverseProblem(
                               t, directors.azimuthal(), nu, Gamma=G), G)
    if "sphere" in only:
        t = targets.sphere_cap(1.0, 0.8, n_triangles=n) if hasattr(targets, "sphere_cap") else None
        if t is not None:
            for G in (5e-3, 1e-4):
                yield (f"sphere cap ν=−1 Γ={G:g}",
                       lambda t=t, G=G: inverse.InverseProblem(t, directors.uniform(0.0), -1.0,
                                                               Gamma=G), G)
    if "twister" in only:
        t = targets.twister(1.0, 0.85, 0.5, n_triangles=n, embed_center=False)
        yield ("twister τ=1 Λ=0.85 ν=½ Γ=0.005",
               lambda: inverse.InverseProblem(t, directors.azimuthal(), 0.5, Gamma=5e-3), 5e-3)
    if "paraboloid" in only:
        for nu in (0.5, 0.0):
            d = revolution.paraboloid_director(0.8, nu, 1.0)
            yield (f"paraboloid a=1, full disk, ν={nu:g}",
                   lambda d=d, nu=nu: inverse.InverseProblem(
                       targets.paraboloid(1.0, paraboloid_cap(d, nu), n_triangles=n),
                       d.director(), nu, Gamma=5e-3), 5e-3)


def paraboloid_cap(design, nu, a=1.0, Lambda=0.8, frac=0.6):
    """ρ of the target cap whose flat image stays at ``frac`` of the director's disk r ≤ r_max."""
    r = design.r_max
    abar_tt = (((1.5 * a**2) * Lambda ** (1 - nu) * r**2 + 1) ** (2 / 3) - 1) / a**2
    return frac * math.sqrt(abar_tt)


def speed(args):
    """Default solves side by side in one run: wall time, Newton iterations (all levels and
    starts), energy, verdict."""
    n = args.speed
    cone = targets.cone(0.85, 0.5, n_triangles=n, embed_center=False)
    rows = []

    def run(name, t, **kw):
        t0 = time.perf_counter()
        r = inverse.solve(t, directors.azimuthal(), 0.5, Gamma=5e-3, **kw)
        s = time.perf_counter() - t0
        lv = r.stats.get("levels") or []
        its = sum(d["iterations"] for d in lv) + r.iterations
        rows.append({"case": name, "n": r.stats["n_cells"], "s": s, "its": its,
                     "fine_its": r.minimiser.get("iterations"), "E": r.energy,
                     "solved": r.solved, "ws": r.stats["frac_ws_lt_1e-2"], "reason": r.reason})
        print(rows[-1], flush=True)

    run("cone, default", cone)
    run("cone, single start, no sequencing", cone, starts=1, coarse=None)
    for tau in (1.0, -1.0):
        tw = targets.twister(tau, 0.85, 0.5, n_triangles=n, embed_center=False)
        run(f"twister τ={tau:+g}, default", tw)
        if args.direct_twister:
            run(f"twister τ={tau:+g}, single start, no sequencing", tw, starts=1, coarse=None,
                max_it=3000)
    base = rows[0]["s"]
    md = ["| case | cells | s | s / cone default | Newton its (all levels, starts) | fine its | "
          "Π | solved | W_s<0.01 |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['case']} | {r['n']} | {r['s']:.1f} | {r['s'] / base:.1f} | {r['its']} "
                  f"| {r['fine_its']} | {r['E']:.6e} | {r['solved']} | {100 * r['ws']:.2f} % |")
    text = "\n".join(md) + "\n"
    Path("bench-results").mkdir(exist_ok=True)
    Path(f"bench-results/inverse_speed_{n}.md").write_text(text)
    print(text)


def design(args, n=None, nus=None):
    """Cones whose exact design is known (u = X, λ = Λ has W_s = 0): the default solve's time
    and energy against the ν = ½ cone's default time and against the solve started at the
    design itself, side by side in one run. Returns (markdown, rows)."""
    n = n or args.design
    nus = nus or args.nus
    lams = tuple(float(v) for v in (args.lams or "0.7,0.8,0.9").split(","))
    rows = []
    load0 = os.getloadavg()
    for G in (float(g) for g in args.gammas.split(",")):
        ref = targets.cone(0.85, 0.5, n_triangles=n, embed_center=False)
        t0 = time.perf_counter()
        r = inverse.solve(ref, directors.azimuthal(), 0.5, Gamma=G)
        base = time.perf_counter() - t0
        rows.append({"case": f"cone Λ=0.85 ν=0.5 Γ={G:g} (reference)", "n": r.stats["n_cells"],
                     "s": base, "ratio": 1.0, "its": r.iterations, "E": r.energy,
                     "E_design": math.nan, "starts": r.stats.get("starts") or [],
                     "solved": r.solved})
        print(rows[-1]["case"], f"{base:.1f} s", flush=True)
        for Lam in lams:
            for nu in (float(v) for v in nus.split(",")):
                t = targets.cone(Lam, nu, n_triangles=n, embed_center=False)
                t0 = time.perf_counter()
                r = inverse.solve(t, directors.azimuthal(), nu, Gamma=G)
                s = time.perf_counter() - t0
                p = inverse.InverseProblem(t, directors.azimuthal(), nu, Gamma=G)
                p.reset(lam=Lam)
                t1 = time.perf_counter()
                d = p.solve(starts=1, coarse=None, max_it=500)
                rows.append({"case": f"cone Λ={Lam:g} ν={nu:g} Γ={G:g}",
                             "n": r.stats["n_cells"], "s": s, "ratio": s / base,
                             "its": r.iterations, "E": r.energy, "E_design": d.energy,
                             "design_converged": d.converged,
                             "design_s": time.perf_counter() - t1,
                             "starts": r.stats.get("starts") or [], "solved": r.solved})
                print({k: v for k, v in rows[-1].items() if k != "starts"}, flush=True)
    load1 = os.getloadavg()
    md = [f"Load average (1 min) {load0[0]:.1f} at the start, {load1[0]:.1f} at the end, "
          "2 cores, serial.", "",
          "| case | cells | s | s / ν=½ cone | Newton its | starts: converged (of them joined) / "
          "failed / not tried | Π default | Π from the design | (default − design) / design | "
          "solved |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        st = r["starts"]  # converged counts the joined ones (they share a fine minimum)
        tried = [x for x in st if not x.get("not_tried")]
        conv = sum(1 for x in tried if x["converged"])
        joined = sum(1 for x in tried if x.get("joined"))
        failed = sum(1 for x in tried if not x["converged"])
        skipped = len(st) - len(tried)
        rel = ((r["E"] - r["E_design"]) / r["E_design"] if math.isfinite(r["E_design"])
               else math.nan)
        md.append(f"| {r['case']} | {r['n']} | {r['s']:.1f} | {r['ratio']:.2f} | {r['its']} | "
                  f"{conv} ({joined}) / {failed} / {skipped} | {r['E']:.9e} | "
                  + (f"{r['E_design']:.9e} | {rel:.1e} |" if math.isfinite(rel) else "— | — |")
                  + f" {r['solved']} |")
    text = "\n".join(md) + "\n"
    Path("bench-results").mkdir(exist_ok=True)
    Path(f"bench-results/inverse_design_{n}.md").write_text(text)
    Path(f"bench-results/inverse_design_{n}.json").write_text(json.dumps(rows, indent=1,
                                                                         default=str))
    print(text)
    return text, rows


AGREE = inverse.strategy.AGREE


def _kept(starts):
    """The multistart's kept minimum among ``starts`` (records of ``stats["starts"]``, in
    order): the first converged one, replaced only by one lower by more than AGREE."""
    best = None
    for x in starts:
        if x["converged"] and (best is None or (x["energy"] < best
                                                and abs(x["energy"] - best) > AGREE * best)):
            best = x["energy"]
    return best


def _stop_after(starts, rule):
    """How many of ``starts`` a stopping rule runs: "agree" (the default's: the first two
    converged starts agree), "witnessed" (the lowest so far reached by a second start),
    "three" (the first three starts), "no shifts" (every start before the shifted ones)."""
    for k in range(1, len(starts) + 1):
        done = starts[:k]
        ok = [x for x in done if x["converged"]]
        if rule == "agree" and len(ok) >= 2 and abs(ok[0]["energy"] - ok[1]["energy"]) <= (
                AGREE * max(ok[0]["energy"], ok[1]["energy"])):
            return k
        if rule == "witnessed" and len(ok) >= 2:
            lo = _kept(done)
            if sum(1 for x in ok if abs(x["energy"] - lo) <= AGREE * lo) >= 2:
                return k
        if rule == "three" and k == 3:
            return k
        if rule == "no shifts" and k < len(starts) and starts[k]["start"].startswith("shift"):
            return k
    return len(starts)


def rules(path):
    """From the design rows of a run (bench-results/inverse_minima_design.json): per cone,
    which start the default kept, and what each stopping rule would have kept and cost
    (Newton iterations of the starts it runs, the default's starts' records)."""
    rows = json.loads(Path(path).read_text())
    names = ("agree", "witnessed", "three", "no shifts")
    md = ["| case | starts run by the default | kept | " + " | ".join(
        f"{n}: its / kept above default" for n in names) + " |",
        "|---|---|---|" + "---|" * len(names)]
    for r in rows:
        st = [x for x in r["starts"] if not x.get("not_tried")]
        if not st:
            continue
        E = _kept(st)
        kept = next(x["start"] for x in st if x["converged"] and x["energy"] == E)
        its = sum(x["iterations"] for x in st)
        cells = []
        for n in names:
            k = _stop_after(st, n)
            e, its_k = _kept(st[:k]), sum(x["iterations"] for x in st[:k])
            cells.append(f"{its_k} ({its_k / its:.0%}) / {(e - E) / E:.1e}" if e is not None
                         else "— / —")
        md.append(f"| {r['case']} | {len(st)} ({its} its) | {kept} | " + " | ".join(cells) + " |")
    text = "\n".join(md) + "\n"
    print(text)
    return text


def main():
    args = parse()
    if args.rules:
        rules(args.rules)
        return
    logging.getLogger().setLevel(logging.WARNING)
    if args.speed:
        return speed(args)
    if args.design:
        design(args)
        return
    rows = []
    load0 = os.getloadavg()
    for name, make, G in cases(args):
        prob = make()
        out = explore(prob, G, args.max_it)
        E_best = min(v["energy"] for v in out.values())
        for v in out.values():
            v["gap"] = (v["energy"] - E_best) / abs(E_best) if math.isfinite(v["energy"]) else math.inf
        rows.append({"case": name, "E_best": E_best, "runs": out})
        worst = max((v["gap"] for k, v in out.items() if k != "default"), default=0)
        print(f"{name}: default gap {100 * out['default']['gap']:.3f} % "
              f"({out['default']['its']} its, {out['default']['s']:.1f} s); worst start "
              f"{100 * worst:.1f} %", flush=True)
    md = ["| case | E_best | default gap | default its | default s | worst other start | "
          "default starts: converged / failed / not tried |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        d = r["runs"]["default"]
        others = [v["gap"] for k, v in r["runs"].items() if k != "default"]
        st = d.get("starts") or []
        tried = [x for x in st if not x.get("not_tried")]
        conv = sum(1 for x in tried if x["converged"])
        md.append(f"| {r['case']} | {r['E_best']:.5e} | {100 * d['gap']:.3f} % | {d['its']} | "
                  f"{d['s']:.1f} | {100 * max(others):.1f} % | "
                  f"{conv} / {len(tried) - conv} / {len(st) - len(tried)} |")
    within = sum(1 for r in rows if r["runs"]["default"]["gap"] <= 5e-3)
    text = (f"{args.n} triangles per target, serial, load average (1 min) {load0[0]:.1f} at the "
            f"start. The default within 0.5 % of the lowest energy found in {within} of "
            f"{len(rows)} rows.\n\n" + "\n".join(md) + "\n")
    Path("bench-results").mkdir(exist_ok=True)
    Path("bench-results/inverse_minima.md").write_text(text)
    Path("bench-results/inverse_minima.json").write_text(json.dumps(rows, indent=1, default=str))
    print(text, flush=True)
    if args.design_rows:
        dtext, drows = design(args, n=args.design_rows, nus="-0.5,0,0.3")
        Path("bench-results/inverse_minima_design.json").write_text(
            json.dumps(drows, indent=1, default=str))
        text += f"\nThe design rows, {args.design_rows} triangles, the same run:\n\n" + dtext
    if args.doc:
        provenance.write_block(args.doc, "bench_inverse_minima", text, MEASURES)


if __name__ == "__main__":
    main()
