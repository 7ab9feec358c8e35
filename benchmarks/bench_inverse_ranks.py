"""Benchmark: the same λ-inverse minimum on any rank count.

Solves each case with the defaults (mesh sequencing, multistart, saddle checks) on
COMM_WORLD and on COMM_SELF inside one ``mpirun`` and compares: energy (relative), λ per cell
matched by the target cell's centroid (the partition renumbers cells; largest relative
difference), wall times, the kept start. Run under ``mpirun -n 2``.

  mpirun -n 2 .venv/bin/python benchmarks/bench_inverse_ranks.py --n 4500,18000
  mpirun -n 2 .venv/bin/python benchmarks/bench_inverse_ranks.py --n 4500 --no-twin \
      --cases "twister τ=1 centre node"
  mpirun -n 2 .venv/bin/python benchmarks/bench_inverse_ranks.py --n 4500 \
      --cases "channel τ=0 ν=−½ pinned,channel τ=0.5 ν=−½ pinned,channel τ=-0.5 ν=−½ pinned,channel τ=-1 ν=−½ pinned"
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from fem_morph import directors, inverse, meshing, shell, targets

_CHANNEL = {}


def channel(tau: float, n: int, comm):
    """Fig 7's bent channel member ``tau`` (ψ = π cos(6x)/4 on the 4 × 2 pill, Λ = 0.7,
    ν = −½; the τ = 0 channel activated at t = 0.01 on 2 000 cells by every rank alone, so
    that the target is the same on any rank count), meshed at ``n`` cells on ``comm``."""
    if "family" not in _CHANNEL:
        mesh = meshing.mesh_domain(meshing.Pill(4.0, 2.0), 2000, comm=MPI.COMM_SELF)
        ch = shell.activate(mesh, directors.cosine(np.pi / 4, 6.0), -0.5, 0.7, 0.01)
        if not ch.converged:
            raise SystemExit(f"the τ = 0 channel did not activate: {ch.reason}")
        _CHANNEL["family"] = targets.BentChannel(ch, MPI.COMM_SELF, c=1.5)
    return targets.from_map(meshing.Pill(4.0, 2.0), _CHANNEL["family"].map(tau),
                            n_triangles=n, name="channel", comm=comm)


CASES = {
    "twister τ=1 Λ=0.85 ν=½": (lambda n, c: targets.twister(1.0, 0.85, 0.5, n_triangles=n,
                                                            embed_center=False, comm=c), 0.5),
    "cone Λ=0.8 ν=0.3": (lambda n, c: targets.cone(0.8, 0.3, n_triangles=n,
                                                   embed_center=False, comm=c), 0.3),
    "twister τ=1 centre node": (lambda n, c: targets.twister(1.0, n_triangles=n, comm=c), 0.5),
    "channel τ=1 ν=−½ pinned": (lambda n, c: channel(1.0, n, c), -0.5),
}
# the rest of Fig 7's family (``--cases "channel τ=0 ν=−½ pinned,..."``)
CASES.update({f"channel τ={tau:g} ν=−½ pinned": (lambda n, c, tau=tau: channel(tau, n, c), -0.5)
              for tau in (0.0, 0.5, -0.5, -1.0)})


def _director(name):
    return directors.cosine(np.pi / 4, 6.0) if name.startswith("channel") else \
        directors.azimuthal()


def _pin(name):
    return inverse.Pin(meshing.Pill(4.0, 2.0)) if name.startswith("channel") else None


def _kept(r) -> str:
    """The kept start and how many converged, from the reason."""
    text = r.reason.split("lowest of ")[-1]
    k, rest = text.split(" converged starts: ", 1)
    kept = rest.split(";")[0].split(" (")[0].rstrip(")")
    return f"{kept} ({k} converged)"


def run(name, make, nu, n, comm):
    t = make(n, comm)
    t0 = time.perf_counter()
    r = inverse.solve(t, _director(name), nu, Gamma=5e-3, pin=_pin(name))
    s = time.perf_counter() - t0
    k = len(r.lam_cells)
    geom = t.mesh.geometry.dofmap.array.reshape(-1, 3)[:k]
    cent = t.mesh.geometry.x[geom].mean(axis=1)
    if comm.size > 1:
        cent = np.vstack(comm.allgather(cent))
        lam = np.concatenate(comm.allgather(r.lam_cells))
    else:
        lam = r.lam_cells
    s = comm.allreduce(s, op=MPI.MAX)
    return r, s, cent, lam


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", default="4500")
    p.add_argument("--cases", default=",".join(CASES))
    p.add_argument("--no-twin", action="store_true",
                   help="solve the fine mesh partitioned below SERIAL_LEVELS_BELOW cells too "
                        "(the serial twin off: the solve as it was before the twin)")
    args = p.parse_args()
    if args.no_twin:
        inverse.InverseProblem._serial_twin = lambda self: None
    world = MPI.COMM_WORLD
    rows = []
    load0 = os.getloadavg()
    for n in (int(v) for v in args.n.split(",")):
        for name in args.cases.split(","):
            make, nu = CASES[name]
            rw, sw, cw, lw = run(name, make, nu, n, world)
            rs, ss, cs, ls = run(name, make, nu, n, MPI.COMM_SELF)
            if world.rank == 0:
                for label, r in (("ranks", rw), ("1 rank", rs)):
                    print(f"  {name} {n} {label}: " + "; ".join(
                        f"{d['start']} {d['energy']:.12e}"
                        f"{' (joined ' + d['joined'] + ')' if 'joined' in d else ''}"
                        f"{'' if d['converged'] else ' failed'}"
                        for d in r.stats.get("starts", []))
                          + (f"; polished on the partition in {r.stats['serial_twin']['iterations']}"
                             " Newton steps" if "serial_twin" in r.stats else ""), flush=True)
            dist, idx = cKDTree(cs).query(cw)
            dE = abs(rw.energy - rs.energy) / abs(rs.energy)
            dl = float(np.max(np.abs(lw / ls[idx] - 1)))
            rows.append(f"| {name} | {rw.stats['n_cells']} | {world.size} | {sw:.1f} | {ss:.1f} | "
                        f"{rw.energy:.10e} | {rs.energy:.10e} | {dE:.1e} | {dl:.1e} | "
                        f"{dist.max():.0e} | {_kept(rw)} |")
            if world.rank == 0:
                print(rows[-1], flush=True)
    if world.rank == 0:
        print(f"\nload average (1 min) {load0[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at "
              "the end (2 cores)\n")
        print("| case | cells | ranks | s (ranks) | s (1 rank, alongside) | Π (ranks) | Π (1 rank) "
              "| Π rel. diff | max λ rel. diff | centroid match | kept |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        print("\n".join(rows))


if __name__ == "__main__":
    main()
