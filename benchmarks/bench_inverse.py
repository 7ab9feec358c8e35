"""Benchmark: the λ-inverse solver (Problem III) against mesh size, and against the paper's
damped-dynamics baseline run to the same energy. Run on demand; not a test.

Cases: the cone (Λ = 0.85, ν = 1/2, Γ = 0.005, azimuthal director) and the twister τ = 1 (same
parameters), at ≈2k, 4.5k, 9k, 18k, 36k, 70k triangles (the twister to --twister-max-n, default
18k: from u = X its Newton crawls, ~1000 iterations at 18k). For each: mesh time, setup time
(InverseProblem: function spaces, rigid-mode pins, forms; the first case compiles the forms with
an empty JIT cache unless --warm-jit), Newton solve time ("auto": LM-shifted Newton, TAO bnls
fallback), iterations, final energy, W_s fractions, λ range and, for the cone, max and mean
|λ − Λ| over cells whose flat centroid has r > 0.3 (away from the tip).

Baseline: the same problem from the same start (u = X, λ = 1) by the paper's scheme, lightly
damped Newtonian dynamics with semi-implicit Euler steps (fem_morph.minimise "dynamics": the
same update, the same lumped mass), stopped when its energy is within --etol (relative) of the
Newton energy, or at the time cap. minimise's dynamics can only stop on velocity or gradient
thresholds, so this script steps the same scheme itself on the shared EnergyProblem (and checks
at 2k that its loop reproduces minimise(method="dynamics") step for step). Time step and damping:
dt = --dt (mass-scaled: the mass is |diag H| at the start, so the stable dt does not depend on
the mesh); damping γ = --damping · sqrt(2000 / N), i.e. ∝ h, close to critical for the slowest
mode (whose frequency falls like h); the light damping that tuning at 2k and 9k found fastest.
The twister, from u = X (W_s ~ 1), folds flat triangles unless dt is ~50× smaller (--dt-twister
0.02). A probe at a larger dt on each 2k problem shows the stability limit (it diverges).

MPI: after the serial runs, the 18k cone is solved again under
``mpirun --allow-run-as-root --oversubscribe -n 2`` (this script with --mpi-only, run as a
child process) and its time compared with the serial time of this run.

Writes a markdown table to bench-results/inverse.md (and to --doc if given), a JSON with every
number to bench-results/inverse.json, and the speed-against-error plot
bench-results/inverse_speed_error.png (cone: time vs mean |λ − Λ|,
Newton and dynamics, with the dynamics' error history).

Usage:
  .venv/bin/python benchmarks/bench_inverse.py --doc docs/benchmarks-inverse.md  # the full run
  .venv/bin/python benchmarks/bench_inverse.py --quick         # 2k and 4.5k only
  .venv/bin/python benchmarks/bench_inverse.py --max-n 18000 --dyn-max-n 9000 --dyn-cap 300
  .venv/bin/python benchmarks/bench_inverse.py --render bench-results/inverse.json  # re-write only
  mpirun --allow-run-as-root --oversubscribe -n 2 .venv/bin/python benchmarks/bench_inverse.py \
      --mpi-only --sizes 18000                                  # any run works under mpirun
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIZES = (2000, 4500, 9000, 18000, 36000, 70000)
LAMBDA, NU, GAMMA, TAU = 0.85, 0.5, 0.005, 1.0
R_ERR = 0.3   # error of λ against Λ over flat r > R_ERR (the tip region is a defect)


def parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--max-n", type=int, default=70000, help="largest mesh (triangles)")
    p.add_argument("--quick", action="store_true", help="2k and 4.5k only")
    p.add_argument("--sizes", type=str, default=None, help="comma-separated triangle counts")
    p.add_argument("--problems", default="cone,twister")
    p.add_argument("--twister-max-n", type=int, default=18000,
                   help="largest mesh for the twister (its Newton from u = X crawls: 584 it at 9k)")
    p.add_argument("--dyn-max-n", type=int, default=18000, help="largest mesh for cone dynamics")
    p.add_argument("--twister-dyn-max-n", type=int, default=4500,
                   help="largest mesh for twister dynamics")
    p.add_argument("--dyn-cap", type=float, default=None,
                   help="dynamics time cap per case (s); default 300, 60 with --quick")
    p.add_argument("--dt", type=float, default=1.0, help="dynamics time step (mass-scaled)")
    p.add_argument("--damping", type=float, default=0.01,
                   help="dynamics damping γ at 2k triangles; scaled by sqrt(2000/N)")
    p.add_argument("--dt-twister", type=float, default=0.02,
                   help="twister dynamics dt (from u = X it folds triangles at 0.05 and above)")
    p.add_argument("--damping-twister", type=float, default=0.05)
    p.add_argument("--probe-cone", type=float, default=1.5, help="dt of the stability probe")
    p.add_argument("--probe-twister", type=float, default=0.05)
    p.add_argument("--newton-max-it", type=int, default=2000,
                   help="max Newton iterations (the twister from u = X needs hundreds)")
    p.add_argument("--etol", type=float, default=1e-6,
                   help="dynamics stop: (E − E_newton) ≤ etol · |E_newton|")
    p.add_argument("--check-every", type=int, default=50, help="dynamics energy check (steps)")
    p.add_argument("--no-mpi", action="store_true", help="skip the mpirun -n 2 run")
    p.add_argument("--mpi-only", action="store_true",
                   help="(child) Newton on the cone only at --sizes; write --json")
    p.add_argument("--mpi-n", type=int, default=18000)
    p.add_argument("--warm-jit", action="store_true", help="keep the JIT cache (no cold compile)")
    p.add_argument("--out", default="bench-results/inverse.md")
    p.add_argument("--doc", default="", help="also write the table to this file, e.g. "
                   "docs/benchmarks-inverse.md (replaces it: its findings section is hand-written)")
    p.add_argument("--json", default=None, help="JSON output (default next to --out)")
    p.add_argument("--render", default=None, metavar="JSON",
                   help="re-write the table and plot from an earlier run's JSON (no solving)")
    a = p.parse_args()
    if a.sizes:
        a.sizes = [int(s) for s in a.sizes.split(",")]
    elif a.quick:
        a.sizes = [2000, 4500]
    else:
        a.sizes = [n for n in SIZES if n <= a.max_n]
    if a.dyn_cap is None:
        a.dyn_cap = 60.0 if a.quick else 300.0
    if a.json is None:
        a.json = str(Path(a.out).with_suffix(".json"))
    return a


ARGS = parse()
if not (ARGS.warm_jit or ARGS.mpi_only or ARGS.render):
    # an empty JIT cache for this process: the first case pays the real compile time
    os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="bench_inverse_jit_")

import numpy as np  # noqa: E402
import provenance  # noqa: E402  (benchmarks/provenance.py: the sidecars scripts/stale.py reads)

MEASURES = [*provenance.LAM_INVERSE, "fem_morph/minimise", "fem_morph/metric.py",
            "fem_morph/targets.py", "fem_morph/meshing.py", "fem_morph/transfer.py",
            "fem_morph/directors.py", "benchmarks/bench_inverse.py"]  # what the numbers measure
from mpi4py import MPI  # noqa: E402

from fem_morph import (  # noqa: E402
    directors,
    inverse,
    minimise,
    targets,
)
from fem_morph.minimise import dynamics as damped  # noqa: E402

logging.getLogger().setLevel(logging.WARNING)
logging.disable(logging.INFO)   # the JIT's build_ext reports on the root logger at INFO
COMM = MPI.COMM_WORLD
RANK = COMM.rank


def say(*a):
    if RANK == 0:
        print(*a, flush=True)


# ----------------------------------------------------------------------------- measures
def lam_error(lam, centroids):
    """(max, mean) |λ − Λ| over owned cells with flat centroid radius > R_ERR (collective)."""
    r = np.hypot(centroids[:, 0], centroids[:, 1])
    e = np.abs(lam[r > R_ERR] - LAMBDA)
    n = COMM.allreduce(len(e))
    s = COMM.allreduce(float(e.sum()))
    mx = COMM.allreduce(float(e.max(initial=0.0)), op=MPI.MAX)
    return mx, s / max(n, 1)


def build(problem, n):
    t0 = time.perf_counter()
    if problem == "cone":
        tg = targets.cone(LAMBDA, NU, n_triangles=n, embed_center=False)
    else:
        tg = targets.twister(TAU, LAMBDA, NU, n_triangles=n, embed_center=False)
    t_mesh = time.perf_counter() - t0
    t0 = time.perf_counter()
    P = inverse.InverseProblem(tg, directors.azimuthal(), NU, GAMMA)
    t_setup = time.perf_counter() - t0
    return P, t_mesh, t_setup


def newton(P, problem, max_it=100):
    P.reset()
    r = P.solve(method="auto", max_it=max_it, starts=1, coarse=None)
    s = r.stats
    row = {"converged": bool(r.converged), "reason": r.reason, "iterations": r.iterations,
           "method": r.minimiser.get("method"), "attempts": len(r.minimiser.get("attempts", [])),
           "time": r.time, "energy": r.energy, "frac_1e-2": s["frac_ws_lt_1e-2"],
           "frac_1e-3": s["frac_ws_lt_1e-3"], "ws_max": s["ws_max"], "lam_min": s["lam_min"],
           "lam_max": s["lam_max"], "n_cells": s["n_cells"]}
    if problem == "cone":
        row["err_max"], row["err_mean"] = lam_error(r.lam_cells, r.flat_centroids)
    return row, r.lam_cells.copy()


def dynamics(P, problem, E_ref, n, dt, gamma, cap, etol, check_every, max_steps=None,
             track=True):
    """The paper's damped dynamics (the update and lumped mass of
    dynamics.damped_dynamics), stepped
    here so that it can stop on the energy. Returns a row; times exclude the error tracking."""
    P.reset()
    pb = P.problem
    paused = 0.0
    t0 = time.perf_counter()
    x = pb.state_vector()
    v = x.duplicate()
    v.set(0.0)
    g = pb.b.duplicate()
    m = damped.lumped_mass(pb)
    history = []          # (time, mean error, relative energy gap) for the cone
    next_track = 1
    step, status, E = 0, "not reached in cap", math.nan
    target = E_ref + etol * abs(E_ref)
    while True:
        step += 1
        pb.set_state(x)
        pb.gradient(g)
        damped.euler_step(x, v, g, m, dt, gamma)
        if max_steps is not None and step >= max_steps:
            status = "max_steps"
            break
        if step % check_every == 0:
            pb.set_state(x)
            E = pb.energy()
            if not math.isfinite(E):
                msg = pb.admissible(pb.w) if pb.admissible else None
                status = f"diverged at step {step} ({msg or 'energy not finite'})"
                break
            if track and problem == "cone" and step >= next_track:
                tp = time.perf_counter()
                res = P.result(False, "", step, E)
                history.append((tp - t0 - paused, lam_error(res.lam_cells, res.flat_centroids)[1],
                                (E - E_ref) / abs(E_ref)))
                next_track = int(step * 1.5) + 1
                paused += time.perf_counter() - tp
            if E <= target:
                status = "reached"
                break
            elapsed = COMM.allreduce(time.perf_counter() - t0 - paused, op=MPI.MAX)
            if elapsed > cap:
                break
    t_run = time.perf_counter() - t0 - paused
    pb.set_state(x)
    E = pb.energy()
    res = P.result(status == "reached", status, step, E)
    row = {"status": status, "steps": step, "time": t_run, "energy": E,
           "rel_gap": (E - E_ref) / abs(E_ref) if math.isfinite(E) and E_ref else math.nan,
           "dt": dt, "damping": gamma, "history": history,
           "frac_1e-2": res.stats["frac_ws_lt_1e-2"], "frac_1e-3": res.stats["frac_ws_lt_1e-3"]}
    if problem == "cone" and math.isfinite(E):
        row["err_max"], row["err_mean"] = lam_error(res.lam_cells, res.flat_centroids)
    row["_lam"] = res.lam_cells.copy()
    return row


def check_loop_matches_minimise(P, steps=300, dt=1.0, gamma=0.01):
    """This script's dynamics loop against minimise(method='dynamics') for ``steps`` steps."""
    P.reset()
    minimise.minimise(P.problem, method="dynamics", dt=dt, damping=gamma, vtol=0.0, gtol=0.0,
                      max_steps=steps)
    a = P.problem.w.x.array.copy()
    dynamics(P, "x", 0.0, 0, dt, gamma, 1e9, 0.0, 10**9, max_steps=steps, track=False)
    b = P.problem.w.x.array
    return COMM.allreduce(float(np.abs(a - b).max(initial=0.0)), op=MPI.MAX)


# ----------------------------------------------------------------------------- output
def fmt(x, spec=".3g"):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return format(x, spec)


def pct(f):
    return f"{100 * f:.2f}"


def table(rows, mpi, meta):
    L = ["# λ-inverse solver benchmark (Problem III): Newton vs the paper's damped dynamics", ""]
    L += [f"Machine: {platform.machine()}, {os.cpu_count()} cores, shared with other engineers' "
          f"jobs (load average at start {meta['load_start']}, at end {meta['load_end']}): "
          "**times are noisy**; each speed ratio compares two runs made back to back in the same "
          "process on the same problem object, so the ratios are more reliable than the absolute "
          "times. Serial unless stated; dolfinx 0.5.2, MUMPS LU.", ""]
    L += [f"Problems: cone (Λ = {LAMBDA}, ν = {NU}, Γ = {GAMMA}, azimuthal director, unit disk, "
          f"no node at the tip) and twister τ = {TAU} (same parameters). Start u = X, λ = 1. "
          "Newton = `InverseProblem.solve(method=\"auto\", starts=1, coarse=None)` (one start, "
          "on the fine mesh only: the default solve's multistart and mesh sequencing are "
          "measured in docs/inverse.md; LM-shifted Newton with an energy "
          "line search, TAO bnls fallback), to ‖∇Π‖ ≤ 1e-9 or the Newton decrement at "
          "round-off. "
          f"Newton max_it = {meta['newton_max_it']} (the twister from u = X needs hundreds; the "
          "default 100 stops short). "
          f"Dynamics = the paper's semi-implicit damped dynamics (minimise's scheme, lumped mass "
          f"|diag H| at the start), from the same start; cone dt = {meta['cfg']['cone']['dt']}, "
          f"damping γ = {meta['cfg']['cone']['damping']}·sqrt(2000/N); twister dt = "
          f"{meta['cfg']['twister']['dt']}, "
          f"γ = {meta['cfg']['twister']['damping']}·sqrt(2000/N); "
          f"stopped when E − E_Newton ≤ {meta['etol']:g}·E_Newton (checked every "
          f"{meta['check_every']} steps), cap {meta['dyn_cap']:g} s per case.", ""]
    L += ["Columns: N = cells; mesh = gmsh + mapping; setup = InverseProblem (spaces, pins, forms; "
          "in brackets the JIT compile of energy, gradient and Hessian: the first row compiled "
          "them with an empty cache, later rows hit it); Newton = solve time; it = "
          "Newton iterations; E = final energy; W_s<1e-2 / <1e-3 = % of cells; err = max / mean "
          f"|λ − Λ| over cells with flat r > {R_ERR} (cone only); dyn = dynamics time and "
          "steps; ratio = dynamics time / Newton solve time; |Δλ| = max over cells of "
          "|λ_dyn − λ_Newton| at the dynamics stop.", ""]
    L += ["| problem | N | mesh s | setup s | Newton s | it | E | W_s<1e-2 % | W_s<1e-3 % | "
          "λ range | err max / mean | dyn s | dyn steps | dyn status | ratio | dyn err mean | "
          "\\|Δλ\\| |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        nw, d = r["newton"], r.get("dyn")
        it = f"{nw['iterations']}" + ("" if nw["converged"] else " (not conv.)")
        if nw.get("attempts"):
            it += f" ({nw['method']} after lm failed)"
        err = (f"{nw['err_max']:.2e} / {nw['err_mean']:.2e}" if "err_max" in nw else "–")
        if d is None:
            dyn = ["not run", "–", "–", "–", "–", "–"]
        else:
            ratio = d["time"] / nw["time"]
            dyn = [f"{d['time']:.1f}", f"{d['steps']}",
                   d["status"] if d["status"] == "reached" else
                   f"{d['status']} (gap {d['rel_gap']:.1e})",
                   f"{ratio:.0f}×" if d["status"] == "reached" else f"> {ratio:.0f}×",
                   f"{d['err_mean']:.2e}" if "err_mean" in d else "–", f"{d['dlam']:.1e}"]
        cells = ["", r["problem"], f"{nw['n_cells']}", f"{r['t_mesh']:.2f}",
                 f"{r['t_setup']:.2f} ({r['t_jit']:.2f})", f"{nw['time']:.2f}", it,
                 f"{nw['energy']:.6e}", pct(nw["frac_1e-2"]), pct(nw["frac_1e-3"]),
                 f"{nw['lam_min']:.3f}–{nw['lam_max']:.3f}", err] + dyn + [""]
        L.append(" | ".join(cells).strip())
    L.append("")
    skipped = sorted({r["problem"] for r in rows if r.get("dyn") is None})
    if skipped:
        lim = {"cone": meta.get("dyn_max_n"), "twister": meta.get("twister_dyn_max_n")}
        L += ["Dynamics \"not run\": above the size limit of this run (" + ", ".join(
            f"{p} ≤ {lim.get(p)} triangles" for p in skipped) + "), to keep the run in its time "
            "budget.", ""]
    if meta.get("loop_check") is not None:
        L += [f"The script's dynamics loop reproduces `minimise(method=\"dynamics\")` (300 steps, "
              f"2k cone): max state difference {meta['loop_check']:.1e}.", ""]
    for prob, p in meta.get("probes", {}).items():
        L += [f"Stability probe, {prob} ({p['n_cells']} cells): the same dynamics at dt = "
              f"{p['dt']} (chosen: {meta['cfg'][prob]['dt']}): {p['status']} after {p['steps']} "
              "steps.", ""]
    if mpi:
        L += ["MPI (`mpirun --allow-run-as-root --oversubscribe -n 2`, the cone, Newton; run as a "
              "child process right after the serial runs):", "",
              "| ranks | N | Newton s | it | E | \\|E − E_serial\\| / E | err max / mean | "
              "serial Newton s (same run) | time ratio MPI/serial |",
              "|---|---|---|---|---|---|---|---|---|"]
        for m in mpi:
            if "error" in m:
                L.append(f"| 2 | – | failed: {m['error']} | | | | | | |")
                continue
            L.append(f"| 2 | {m['n_cells']} | {m['time']:.2f} | {m['iterations']} | "
                     f"{m['energy']:.6e} | "
                     f"{abs(m['energy'] - m['serial_energy']) / abs(m['serial_energy']):.1e} | "
                     f"{m['err_max']:.2e} / {m['err_mean']:.2e} | "
                     f"{m['serial_time']:.2f} | {m['time'] / m['serial_time']:.2f} |")
        L += ["", "Two ranks on a 2-core machine that other jobs also use: a ratio near or above 1 "
              "says more about the load than about scaling.", ""]
    L += ["Speed against error (cone): `bench-results/inverse_speed_error.png`.", "",
          f"Command: `{meta['command']}`; total wall time {meta['wall']:.0f} s.", ""]
    return "\n".join(L)


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.8))
    cone = [r for r in rows if r["problem"] == "cone"]
    tn = [r["newton"]["time"] for r in cone]
    en = [r["newton"]["err_mean"] for r in cone]
    ax.plot(tn, en, "o-", color="C0", label="Newton (LM + line search)")
    for r, t, e in zip(cone, tn, en):
        ax.annotate(f"{r['newton']['n_cells'] / 1000:.1f}k", (t, e), textcoords="offset points",
                    xytext=(4, 4), fontsize=7, color="C0")
    dy = [r for r in cone if r.get("dyn") and "err_mean" in r["dyn"]]
    if dy:
        td = [r["dyn"]["time"] for r in dy]
        ed = [r["dyn"]["err_mean"] for r in dy]
        ax.plot(td, ed, "s-", color="C3", label="damped dynamics, at E within etol of Newton")
        for r, t, e in zip(dy, td, ed):
            lab = f"{r['newton']['n_cells'] / 1000:.1f}k"
            if r["dyn"]["status"] != "reached":
                lab += " (cap)"
            ax.annotate(lab, (t, e), textcoords="offset points", xytext=(-8, -12), fontsize=7,
                        color="C3")
        for i, r in enumerate(dy):
            h = r["dyn"]["history"]
            if len(h) > 1:
                ax.plot([p[0] for p in h], [p[1] for p in h], ":", color="C3", alpha=0.5, lw=1,
                        label="dynamics: error during the run" if i == 0 else None)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set(xlabel="solve time [s] (setup excluded)",
           ylabel=f"mean |λ − Λ| over flat r > {R_ERR}",
           title=f"cone Λ={LAMBDA}, ν={NU}, Γ={GAMMA}: speed vs error (2 shared cores, noisy)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def load():
    try:
        return "/".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "?"


# ----------------------------------------------------------------------------- main
def mpi_child(a):
    out = []
    for n in a.sizes:
        P, t_mesh, t_setup = build("cone", n)
        row, _ = newton(P, "cone")
        row.update({"t_mesh": t_mesh, "t_setup": t_setup, "ranks": COMM.size})
        out.append(row)
        say(f"[mpi {COMM.size}] cone N={row['n_cells']} Newton {row['time']:.2f} s, "
            f"{row['iterations']} it, E={row['energy']:.9e}")
    if RANK == 0:
        Path(a.json).write_text(json.dumps(out, indent=1))


def run_mpi(a, serial_time, serial_energy):
    js = Path(tempfile.mkdtemp(prefix="bench_inverse_mpi_")) / "mpi.json"
    cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable,
           str(Path(__file__).resolve()), "--mpi-only", "--sizes", str(a.mpi_n), "--json", str(js)]
    say("running:", " ".join(cmd))
    # this process is an MPI singleton: its OMPI_/PMIX_ variables would confuse the child mpirun
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "OPAL_", "PRTE_", "HYDRA_", "PMI_"))}
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
    say(p.stdout.strip())
    if p.returncode != 0 or not js.exists():
        say(p.stderr[-2000:])
        return [{"error": f"mpirun exit {p.returncode}: {(p.stderr + p.stdout).strip()[-300:]}"}]
    rows = json.loads(js.read_text())
    for r in rows:
        r["serial_time"] = serial_time
        r["serial_energy"] = serial_energy
    return rows


def main():
    a = ARGS
    if a.mpi_only:
        return mpi_child(a)
    if a.render:
        d = json.loads(Path(a.render).read_text())
        d["meta"].setdefault("dyn_max_n", a.dyn_max_n)
        d["meta"].setdefault("twister_dyn_max_n", a.twister_dyn_max_n)
        return write(a, d["rows"], d["mpi"], d["meta"], json_out=False)
    t_start = time.perf_counter()
    meta = {"dt": a.dt, "damping": a.damping, "etol": a.etol, "check_every": a.check_every,
            "dyn_cap": a.dyn_cap, "load_start": load(),
            "command": " ".join([".venv/bin/python", os.path.relpath(__file__)] + sys.argv[1:])}
    if COMM.size > 1:
        meta["command"] = f"mpirun -n {COMM.size} " + meta["command"]
    rows = []
    problems = a.problems.split(",")
    cfg = {"cone": {"max_n": 10**9, "dyn_max_n": a.dyn_max_n, "dt": a.dt, "damping": a.damping,
                    "probe": a.probe_cone},
           "twister": {"max_n": a.twister_max_n, "dyn_max_n": a.twister_dyn_max_n,
                       "dt": a.dt_twister, "damping": a.damping_twister,
                       "probe": a.probe_twister}}
    meta["cfg"] = cfg
    meta["probes"] = {}
    meta["newton_max_it"] = a.newton_max_it
    meta["dyn_max_n"], meta["twister_dyn_max_n"] = a.dyn_max_n, a.twister_dyn_max_n
    for n in a.sizes:
        for prob in problems:
            c = cfg[prob]
            if n > c["max_n"]:
                continue
            P, t_mesh, t_setup = build(prob, n)
            t_jit = P.problem.compile_time
            nw, lam_n = newton(P, prob, a.newton_max_it)
            say(f"{prob:8s} N={nw['n_cells']:6d} mesh {t_mesh:.2f} s setup {t_setup:.2f} s | "
                f"Newton {nw['time']:.2f} s {nw['iterations']} it conv={nw['converged']} "
                f"E={nw['energy']:.9e} W_s<1e-2 {pct(nw['frac_1e-2'])}% "
                + (f"err {nw['err_max']:.2e}/{nw['err_mean']:.2e}" if prob == "cone" else ""))
            row = {"problem": prob, "n": n, "t_mesh": t_mesh, "t_setup": t_setup,
                   "t_jit": t_jit, "newton": nw}
            if n == a.sizes[0] and n <= 2500:
                if prob == problems[0]:
                    meta["loop_check"] = check_loop_matches_minimise(P, dt=c["dt"],
                                                                     gamma=c["damping"])
                    say(f"  dynamics loop vs minimise(dynamics): max diff "
                        f"{meta['loop_check']:.1e}")
                pr = dynamics(P, prob, nw["energy"], n, c["probe"], c["damping"], 60.0, a.etol,
                              a.check_every, max_steps=20000, track=False)
                meta["probes"][prob] = {"dt": c["probe"], "status": pr["status"],
                                        "steps": pr["steps"], "n_cells": nw["n_cells"]}
                say(f"  dt probe {c['probe']}: {pr['status']} after {pr['steps']} steps")
            if n <= c["dyn_max_n"] and nw["converged"]:
                gamma = c["damping"] * math.sqrt(2000.0 / nw["n_cells"])
                d = dynamics(P, prob, nw["energy"], n, c["dt"], gamma, a.dyn_cap, a.etol,
                             a.check_every)
                lam_d = d.pop("_lam")
                d["dlam"] = COMM.allreduce(float(np.abs(lam_d - lam_n).max(initial=0.0)),
                                           op=MPI.MAX)
                row["dyn"] = d
                say(f"  dynamics dt={c['dt']} γ={gamma:.4f}: {d['status']} {d['steps']} steps "
                    f"{d['time']:.1f} s (ratio {d['time'] / nw['time']:.1f}) gap {d['rel_gap']:.1e}"
                    + (f" err mean {d['err_mean']:.2e}" if "err_mean" in d else "")
                    + f" |Δλ| {d['dlam']:.1e}")
            rows.append(row)
            del P
    mpi = None
    if not a.no_mpi and COMM.size == 1:
        ser = [r for r in rows if r["problem"] == "cone" and r["n"] == a.mpi_n]
        if ser:
            mpi = run_mpi(a, ser[0]["newton"]["time"], ser[0]["newton"]["energy"])
    meta["load_end"] = load()
    meta["wall"] = time.perf_counter() - t_start
    write(a, rows, mpi, meta)


def write(a, rows, mpi, meta, json_out=True):
    if RANK != 0:
        return
    md = table(rows, mpi, meta)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(md)
    if a.doc:
        Path(a.doc).parent.mkdir(parents=True, exist_ok=True)
        Path(a.doc).write_text(md)
    if json_out:
        Path(a.json).write_text(json.dumps({"meta": meta, "rows": rows, "mpi": mpi}, indent=1,
                                           default=float))
    plot(rows, out.parent / "inverse_speed_error.png")
    files = [out, Path(a.json), out.parent / "inverse_speed_error.png"] + (
        [Path(a.doc)] if a.doc else [])
    for f in files:
        provenance.write(f, MEASURES)
    print(md)


if __name__ == "__main__":
    main()
