"""Benchmark: cost against mesh size and ranks for the three solvers at scale. Run on demand;
not a test.

Cases (each in a fresh process, so that peak memory is the case's own):
  inverse_cone    the λ-inverse of the cone, targets.cone(0.85, 0.5, n_triangles=N), azimuthal
                  director, ν = 1/2, Γ = 0.005, InverseProblem.solve() with its defaults (mesh
                  sequencing, multistart on the coarsest level, saddle check);
  twister         the same for the twister member τ = 1, targets.twister(1.0, 0.85, 0.5, ...);
  forward_cone    shell.activate(meshing.disk(1.0, n_triangles=N), directors.azimuthal(),
                  0.5, 0.85, 0.01) with its defaults;
  mesh            meshing.disk(1.0, n_triangles=N) alone: gmsh on rank 0 and the distribution.

For each: wall time of the mesh (gmsh + distribution), of the solve and in total, Newton steps,
the linear solver and its inner (Krylov) iterations, peak memory per rank (ru_maxrss), the
energy (to compare solvers: a run with --petsc-options is compared with the direct run of the
same case, size and ranks); for forward_cone also the resident memory by stage on every rank
(:func:`memory_stages`: the fine Shell's patch operators and patch problem, the MUMPS factor).
Serial runs and ``mpirun -n 2`` runs (--ranks) are child processes of this script, each cut at
--timeout seconds.

Writes a markdown table to stdout and bench-results/scaling.md, every number to
bench-results/scaling.json (runs accumulate there: a later run replaces the same row; each row
records the code it was measured with, and Δ and the size ratios pair rows of one code only).

Usage:
  OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_scaling.py \\
      --sizes 18000,72000 --ranks 1,2                         # the three solvers, defaults
  .venv/bin/python benchmarks/bench_scaling.py --problems inverse_cone --sizes 72000 \\
      --ranks 1 --petsc-options '{"ksp_type": "minres", "pc_type": "hypre"}'
  .venv/bin/python benchmarks/bench_scaling.py --problems mesh --sizes 288000 --ranks 1,2
  .venv/bin/python benchmarks/bench_scaling.py --problems forward_cone --sizes 1150000 \\
      --ranks 2 --out-of-core --timeout 2400          # factors in files (MUMPS_OOC_TMPDIR)
  .venv/bin/python benchmarks/bench_scaling.py --problems forward_cone --sizes 1150000 \\
      --ranks 2 --out-of-core --reuse 0 --log         # every step factorised, steps logged
  .venv/bin/python benchmarks/bench_scaling.py --linear-probe 72000  # one Hessian, each solver
  .venv/bin/python benchmarks/bench_scaling.py --render             # re-write the table only
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench-results"  # the children's results and logs, the table and its JSON
PROBLEMS = ("inverse_cone", "twister", "forward_cone", "mesh")
MPIRUN = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n"]


def parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default="18000,72000", help="comma-separated triangle counts")
    p.add_argument("--problems", default="inverse_cone,twister,forward_cone")
    p.add_argument("--ranks", default="1,2", help="comma-separated rank counts")
    p.add_argument("--petsc-options", default=None,
                   help="JSON dict of PETSc options for the Newton steps' linear solves")
    p.add_argument("--timeout", type=float, default=600, help="seconds per run")
    p.add_argument("--out-of-core", action="store_true",
                   help="forward_cone: the shell's LDLᵀ factors in files (MUMPS out-of-core, "
                        "in MUMPS_OOC_TMPDIR, else /tmp)")
    p.add_argument("--reuse", type=int, default=None, metavar="N",
                   help="forward_cone: CG iterations on an earlier LDLᵀ allowed per Newton step "
                        "(MinimiseOptions.reuse; 0: every step factorises) [the activation's]")
    p.add_argument("--log", action="store_true",
                   help="forward_cone: every Newton step (rank 0) written, as it is taken, to "
                        "bench-results/scaling_<case>_<n>_<ranks>.log (kept when a run is cut)")
    p.add_argument("--out", default="bench-results/scaling.md")
    p.add_argument("--json", default="bench-results/scaling.json")
    p.add_argument("--render", action="store_true", help="re-write the table from the JSON")
    p.add_argument("--linear-probe", type=int, default=0, metavar="N",
                   help="time each linear solver on the inverse cone's Hessian at N triangles")
    p.add_argument("--case", default=None, help=argparse.SUPPRESS)  # child
    p.add_argument("--n", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--result", default=None, help=argparse.SUPPRESS)
    p.add_argument("--log-file", default=None, help=argparse.SUPPRESS)
    return p.parse_args()


def code_version() -> str:
    """The code a row was measured with: the commit, and a hash of the uncommitted changes to
    fem_morph/ and benchmarks/ if there are any ("<commit>+<diff hash>"); "unknown" outside git."""
    import hashlib

    def git(*args):
        return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True,
                              text=True).stdout
    head = git("rev-parse", "--short", "HEAD").strip()
    if not head:
        return "unknown"
    diff = git("diff", "HEAD", "--", "fem_morph", "benchmarks")
    return head if not diff else f"{head}+{hashlib.sha1(diff.encode()).hexdigest()[:7]}"


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rss_mb() -> float:
    """Resident memory now (MB), from /proc/self/statm."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def memory_stages():
    """Resident memory of the forward shell's stages on this rank: the growth while the first
    Shell (the fine level's, built first) makes its patch operators (``PatchBending``) and its
    patch problem (the fixed pattern of the rank's Hessian rows), and MUMPS INFO(16) (MB of
    the factor on this rank) and the rank's matrices (MB of values and column indices) at the
    largest factorisation. Returns ``finish``, which restores the wrapped methods and returns
    the figures."""
    from fem_morph.minimise import problem as mproblem
    from fem_morph.shell import koiter

    rec = {"start_MB": rss_mb()}
    saved = []

    def grow(owner, name, label):
        f = getattr(owner, name)
        saved.append((owner, name, f))

        def g(*a, **k):
            r0 = rss_mb()
            out = f(*a, **k)
            rec.setdefault(label, rss_mb() - r0)  # the first call: the fine level's Shell
            return out
        setattr(owner, name, g)

    grow(koiter.PatchBending, "__init__", "patch_operators_MB")
    grow(koiter.PatchEnergyProblem, "__init__", "patch_problem_MB")
    fact = mproblem.EnergyProblem.factorise
    saved.append((mproblem.EnergyProblem, "factorise", fact))

    def factorise(self, A=None):
        n_neg = fact(self, A)
        rows = self.A.getSize()[0]
        if rows > rec.get("factor_rows", 0):
            F = self._direct.getPC().getFactorMatrix()
            rec.update(factor_rows=rows, mumps_factor_MB=int(F.getMumpsInfo(16)))
            # the matrix of this rank (values and column indices, 12 bytes per nonzero): H
            # (the cell form is assembled into it; a serial H holds exactly its entries)
            rec["matrices_MB"] = {"H": self.A.getInfo(self.A.InfoType.LOCAL)["nz_used"]
                                  * 12 / 2**20}
        return n_neg
    mproblem.EnergyProblem.factorise = factorise

    def finish() -> dict:
        for owner, name, f in saved:
            setattr(owner, name, f)
        rec["peak_MB"] = peak_mb()
        return rec
    return finish


# ----------------------------------------------------------------------------- child
def run_case(case: str, n: int, petsc_options, out_of_core: bool = False, reuse=None,
             log_file=None) -> dict:
    from mpi4py import MPI

    import fem_morph  # noqa: F401  (before dolfinx)
    from fem_morph import analysis, directors, inverse, io, meshing, shell, targets
    from fem_morph.minimise import MinimiseOptions

    comm = MPI.COMM_WORLD
    out = {"case": case, "n": n, "ranks": comm.size}
    mem0 = peak_mb()
    t0 = time.perf_counter()
    linear = {"solver": set(), "iterations": 0, "solves": 0, "fallbacks": 0, "reasons": {}}

    def add_linear(res):
        linear["solver"].add(res.linear_solver)
        linear["iterations"] += res.linear_iterations
        linear["solves"] += res.linear_solves
        linear["fallbacks"] += res.linear_fallbacks
        for k, v in res.linear_reasons.items():
            linear["reasons"][k] = linear["reasons"].get(k, 0) + v

    if case == "mesh":
        mesh = meshing.disk(1.0, n_triangles=n)
        out["mesh_s"] = time.perf_counter() - t0
        out["cells"] = mesh.topology.index_map(2).size_global
        out["cells_per_rank"] = comm.allgather(mesh.topology.index_map(2).size_local)
    elif case in ("inverse_cone", "twister"):
        tg = (targets.cone(0.85, 0.5, n_triangles=n) if case == "inverse_cone"
              else targets.twister(1.0, 0.85, 0.5, n_triangles=n))
        out["mesh_s"] = time.perf_counter() - t0
        P = inverse.InverseProblem(tg, directors.azimuthal(), 0.5, 0.005)
        import fem_morph.inverse.strategy as solve_mod
        import fem_morph.minimise as mn
        orig = mn.minimise

        def counted(problem, options=None, **kw):  # every Newton run of the solve
            res = orig(problem, options, **kw)
            add_linear(res)
            return res

        mn.minimise = solve_mod.minimise = counted
        t1 = time.perf_counter()
        r = P.solve(options=MinimiseOptions(petsc_options=petsc_options))
        out["solve_s"] = time.perf_counter() - t1
        mn.minimise = solve_mod.minimise = orig
        out.update(converged=bool(r.converged), reason=r.reason[:200], newton=r.iterations,
                   energy=float(r.energy), cells=r.stats.get("n_cells"),
                   lam_min=float(r.stats.get("lam_min", float("nan"))),
                   lam_max=float(r.stats.get("lam_max", float("nan"))))
        # the parallel output of a scene's inverse step: the target mesh with λ and W_s
        folder = RESULTS / f".xdmf_{case}_{n}_{comm.size}"
        comm.barrier()
        t2 = time.perf_counter()
        io.write_xdmf(folder / "target.xdmf", tg.mesh, {"lambda": r.lam_cells, "W_s": r.ws_cells})
        comm.barrier()
        out["xdmf_s"] = time.perf_counter() - t2
        if comm.rank == 0:
            out["xdmf_mb"] = sum(f.stat().st_size for f in folder.iterdir()) / 2**20
            for f in folder.iterdir():
                f.unlink()
            folder.rmdir()
    elif case == "forward_cone":
        mesh = meshing.disk(1.0, n_triangles=n)
        out["mesh_s"] = time.perf_counter() - t0
        stages_done = memory_stages()
        newton = shell.ActivationOptions().minimise
        if reuse is not None:
            newton = newton.but(reuse=reuse)
        if log_file is not None:
            newton = newton.but(verbose=True)  # the Newton steps print on rank 0, into the log
        to_log = log_file is not None and comm.rank == 0
        log = open(log_file, "a", buffering=1) if to_log else contextlib.nullcontext(sys.stdout)
        t1 = time.perf_counter()

        def on_step(t, res):
            add_linear(res)
            if to_log:
                print(f"[{time.perf_counter() - t1:8.1f} s] t = {t:.4g}: {res.iterations} "
                      f"Newton steps, {res.time:.1f} s, {res.reason}")
        with log as stream, contextlib.redirect_stdout(stream):  # restored however it ends
            r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, 0.01,
                               petsc_options=petsc_options, out_of_core=out_of_core,
                               minimise=newton, on_step=on_step)
        out["solve_s"] = time.perf_counter() - t1
        out["memory_stages"] = comm.allgather(stages_done())
        out.update(converged=bool(r.converged), reason=r.reason[:200], newton=r.iterations,
                   energy=float(r.energy), cells=mesh.topology.index_map(2).size_global,
                   cone_angle=float(analysis.cone_angle(r.positions, comm)))
    else:
        raise SystemExit(f"unknown case {case}")
    out["total_s"] = time.perf_counter() - t0
    linear["solver"] = " / ".join(sorted(linear["solver"])) or "direct"
    out["linear"] = linear
    out["peak_mb"] = comm.allgather(peak_mb())
    out["mb_before"] = comm.allgather(mem0)
    return out


# ----------------------------------------------------------------------------- probe
def linear_probe(n: int, max_it: int = 300) -> list:
    """The inverse cone's Hessian after 3 LM steps from the default start, unshifted and with
    the LM shift μ = 1e-3: one solve by each linear solver (time, iterations, reason)."""
    from petsc4py import PETSc

    import fem_morph  # noqa: F401
    from fem_morph import directors, inverse, targets
    from fem_morph.minimise import MinimiseOptions, minimise

    P = inverse.InverseProblem(targets.cone(0.85, 0.5, n_triangles=n), directors.azimuthal(),
                               0.5, 0.005)
    pr = P.problem
    minimise(pr, MinimiseOptions(method="lm", max_it=3))
    A = pr.A
    pr.hessian(A)
    g = pr.b.duplicate()
    pr.gradient(g)
    diag = A.getDiagonal()
    ad = diag.copy()
    ad.abs()
    solvers = {
        "MUMPS LU": {"ksp_type": "preonly", "pc_type": "lu",
                     "pc_factor_mat_solver_type": "mumps"},
        "MUMPS LU, SCOTCH": {"ksp_type": "preonly", "pc_type": "lu",
                             "pc_factor_mat_solver_type": "mumps", "mat_mumps_icntl_7": 3},
        "MUMPS LDLᵀ, SCOTCH": {"ksp_type": "preonly", "pc_type": "cholesky",
                               "pc_factor_mat_solver_type": "mumps", "mat_mumps_icntl_7": 3},
        "MINRES + BoomerAMG": {"ksp_type": "minres", "pc_type": "hypre"},
        "GMRES(100) + BoomerAMG": {"ksp_type": "gmres", "ksp_gmres_restart": 100,
                                   "pc_type": "hypre"},
        "GMRES(100) + GAMG": {"ksp_type": "gmres", "ksp_gmres_restart": 100, "pc_type": "gamg"},
        "GMRES(100) + ILU(0)": {"ksp_type": "gmres", "ksp_gmres_restart": 100,
                                "pc_type": "ilu"},
    }
    # the same solvers on the condensed system S d_u = g_u − B D⁻¹ g_s (the default's), the time
    # including the forming of S and the back-substitution of d_s
    condensed = {
        "condensed: MUMPS LDLᵀ, SCOTCH": solvers["MUMPS LDLᵀ, SCOTCH"],
        "condensed: CG + BoomerAMG": {"ksp_type": "cg", "pc_type": "hypre"},
        "condensed: MINRES + BoomerAMG": {"ksp_type": "minres", "pc_type": "hypre"},
        "condensed: GMRES(100) + GAMG": {"ksp_type": "gmres", "ksp_gmres_restart": 100,
                                         "pc_type": "gamg"},
    }
    rows = []
    for mu in (0.0, 1e-3):
        for name, o in {**solvers, **condensed}.items():
            sh = diag.copy()
            sh.axpy(mu, ad)
            A.setDiagonal(sh)
            ksp = PETSc.KSP().create(pr.comm)
            prefix = f"probe{len(rows)}_"
            ksp.setOptionsPrefix(prefix)
            opts = PETSc.Options()
            for k, v in {**o, "ksp_rtol": 1e-8, "ksp_max_it": max_it}.items():
                opts[prefix + k] = v
            ksp.setFromOptions()
            d = g.duplicate()
            t0 = time.perf_counter()
            if name in condensed:
                ksp.setOperators(pr.condensation.update(A))
                pr.condensation.solve(ksp, g, d)
            else:
                if o["pc_type"] == "gamg":
                    A.setNearNullSpace(pr.near_nullspace())
                ksp.setOperators(A)
                ksp.solve(g, d)
            dt = time.perf_counter() - t0
            r = g.duplicate()
            A.mult(d, r)
            r.axpy(-1.0, g)
            rows.append({"solver": name, "mu": mu, "time_s": dt,
                         "iterations": ksp.getIterationNumber(),
                         "reason": int(ksp.getConvergedReason()),
                         "rel_residual": r.norm() / g.norm()})
            A.setDiagonal(diag)
            ksp.destroy()
    return rows, A.getSize()[0]


# ----------------------------------------------------------------------------- driver
def key(r) -> str:
    return f"{r['case']}|{r['n']}|{r['ranks']}|{r.get('options_label', 'default')}"


def render(rows: list, probe=None) -> str:
    lines = ["| case | triangles | ranks | linear solves | mesh s | solve s | total s | Newton "
             "steps | inner its | peak MB/rank | energy | Δ vs direct | XDMF s (MB) | code |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    base = {(r["case"], r["n"], r["ranks"]): r for r in rows
            if r.get("options_label", "default") == "default" and "energy" in r}
    code = {id(r): r.get("code", "unrecorded") for r in rows}
    order = {c: i for i, c in enumerate(PROBLEMS)}
    for r in sorted(rows, key=lambda r: (order.get(r["case"], 9), r["n"], r["ranks"],
                                         r.get("options_label", ""))):
        if "error" in r:
            lines.append(f"| {r['case']} | {r['n']} | {r['ranks']} | "
                         f"{r.get('options_label', 'default')} | {r['error']} |||||||||| "
                         f"{code[id(r)]} |")
            continue
        lin = r.get("linear", {})
        solver = lin.get("solver", "—") if r["case"] != "mesh" else "—"
        if r.get("options_label", "default") != "default":
            solver = f"{solver} ({r['options_label']})"
        b = base.get((r["case"], r["n"], r["ranks"]))
        delta = "—"
        if b is not None and b is not r and "energy" in r and code[id(b)] == code[id(r)]:
            delta = f"{abs(r['energy'] - b['energy']) / abs(b['energy']):.1e} (rel. energy)"
        conv = "" if r.get("converged", True) else " (not converged)"
        lines.append(
            f"| {r['case']}{conv} | {r.get('cells') or r['n']} | {r['ranks']} | {solver} | "
            f"{r.get('mesh_s', float('nan')):.1f} | {r.get('solve_s', float('nan')):.1f} | "
            f"{r['total_s']:.1f} | {r.get('newton', '—')} | {lin.get('iterations', '—')} | "
            f"{' / '.join(f'{m:.0f}' for m in r['peak_mb'])} | "
            f"{r.get('energy', float('nan')):.10g} | {delta} | "
            + (f"{r['xdmf_s']:.2f} ({r.get('xdmf_mb', 0):.0f}) |" if "xdmf_s" in r else "— |")
            + f" {code[id(r)]} |")
    # cost ratios 72k / 18k (default options), only between rows of the same code
    ratios = []
    for (case, n, ranks), r in sorted(base.items()):
        small = base.get((case, n // 4, ranks)) if n % 4 == 0 else None
        if small is not None and "total_s" in small and code[id(small)] == code[id(r)]:
            ratios.append(f"| {case} | {n // 4} → {n} | {ranks} | "
                          f"{r['total_s'] / small['total_s']:.2f} | "
                          f"{r.get('solve_s', 0) / max(small.get('solve_s', 1e-9), 1e-9):.2f} |")
    stage_rows = [r for r in rows if r.get("memory_stages")]
    if stage_rows:
        lines += ["", "Forward shell, resident memory by stage (MB per rank; the fine level's "
                  "Shell is built first; the growth while it builds its patch operators and its "
                  "patch problem; MUMPS INFO(16) of the finest factorisation):", "",
                  "| triangles | ranks | mesh | patch operators | patch problem | MUMPS factor "
                  "| peak | code |", "|---|---|---|---|---|---|---|---|"]
        for r in sorted(stage_rows, key=lambda r: (r["n"], r["ranks"])):
            st = r["memory_stages"]

            def col(k, st=st):
                return " / ".join(f"{d.get(k, float('nan')):.0f}" for d in st)
            lines.append(f"| {r.get('cells') or r['n']} | {r['ranks']} | {col('start_MB')} | "
                         f"{col('patch_operators_MB')} | {col('patch_problem_MB')} | "
                         f"{col('mumps_factor_MB')} | {col('peak_MB')} | {code[id(r)]} |")
    versions = sorted(set(code.values()))
    text = "\n".join(lines)
    if len(versions) > 1:
        text += (f"\n\nThe rows come from {len(versions)} versions of the code (column code: "
                 "the commit, +hash of uncommitted changes); Δ and the ratios below pair rows "
                 "of one version only.")
    if ratios:
        text += ("\n\n| case | triangles | ranks | total time ratio | solve time ratio |\n"
                 "|---|---|---|---|---|\n" + "\n".join(ratios))
    if probe:
        rows_p, ndof = probe[:2]
        where = f", code {probe[2]}" if len(probe) > 2 else ""
        text += (f"\n\nOne linear solve of the inverse cone's Hessian ({ndof} unknowns, after "
                 f"3 LM steps{where}), rtol 1e-8:\n\n| solver | LM shift μ | time s | iterations | "
                 "KSP reason | ‖Ad − g‖/‖g‖ |\n|---|---|---|---|---|---|\n")
        text += "\n".join(f"| {p['solver']} | {p['mu']:g} | {p['time_s']:.2f} | "
                          f"{p['iterations']} | {p['reason']} | {p['rel_residual']:.1e} |"
                          for p in rows_p)
    return text + "\n"


def main():
    a = parse()
    po = json.loads(a.petsc_options) if a.petsc_options else None
    if a.case:
        from mpi4py import MPI

        res = run_case(a.case, a.n, po, a.out_of_core, a.reuse, a.log_file)
        if MPI.COMM_WORLD.rank == 0:
            Path(a.result).write_text(json.dumps(res))
        return
    jpath = ROOT / a.json
    RESULTS.mkdir(exist_ok=True)
    jpath.parent.mkdir(parents=True, exist_ok=True)
    store = json.loads(jpath.read_text()) if jpath.exists() else {"rows": {}, "probe": None}
    if a.linear_probe:
        store["probe"] = [*linear_probe(a.linear_probe), code_version()]
    elif not a.render:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
        label = (", ".join(f"{k}={v}" for k, v in po.items()) if po else "default")
        if a.out_of_core:
            label = "out-of-core" if label == "default" else f"{label}, out-of-core"
        if a.reuse is not None:
            label = f"reuse={a.reuse}" if label == "default" else f"{label}, reuse={a.reuse}"
        version = code_version()
        for case in a.problems.split(","):
            for n in (int(s) for s in a.sizes.split(",")):
                for ranks in (int(s) for s in a.ranks.split(",")):
                    tmp = RESULTS / f".scaling_{case}_{n}_{ranks}.json"
                    cmd = [sys.executable, __file__, "--case", case, "--n", str(n),
                           "--result", str(tmp)]
                    if a.petsc_options:
                        cmd += ["--petsc-options", a.petsc_options]
                    if a.out_of_core:
                        cmd += ["--out-of-core"]
                    if a.reuse is not None:
                        cmd += ["--reuse", str(a.reuse)]
                    if a.log:
                        log = RESULTS / f"scaling_{case}_{n}_{ranks}.log"
                        cmd += ["--log-file", str(log)]
                    if ranks > 1:
                        cmd = MPIRUN + [str(ranks)] + cmd
                    t0 = time.perf_counter()
                    try:
                        p = subprocess.run(cmd, env=env, cwd=ROOT, timeout=a.timeout,
                                           capture_output=True, text=True)
                        if p.returncode == 0 and tmp.exists():
                            r = json.loads(tmp.read_text())
                        else:
                            r = {"case": case, "n": n, "ranks": ranks,
                                 "error": f"exit {p.returncode}: "
                                          f"{p.stderr.strip().splitlines()[-1:] }"}
                    except subprocess.TimeoutExpired:
                        r = {"case": case, "n": n, "ranks": ranks,
                             "error": f"over {a.timeout:.0f} s"}
                    tmp.unlink(missing_ok=True)
                    r["options_label"] = label
                    r["wall_s"] = time.perf_counter() - t0
                    r["code"] = version
                    r["date"] = time.strftime("%Y-%m-%d %H:%M")
                    store["rows"][key(r)] = r
                    print(json.dumps(r), flush=True)
                    jpath.write_text(json.dumps(store, indent=1))
    jpath.write_text(json.dumps(store, indent=1))
    text = render(list(store["rows"].values()), store.get("probe"))
    (ROOT / a.out).write_text("# Scaling benchmark\n\n" + text)
    print(text)


if __name__ == "__main__":
    main()
