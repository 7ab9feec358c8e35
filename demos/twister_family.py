# # The twister family (paper Sec 7.1, Fig 6 rows 1 and 4)
#
# An LCE disk (ν = 1/2) with an azimuthal director activated at uniform Λ = 0.85 makes a cone.
# The twister family deforms that cone (eq. twister), with τ ∈ [−1, 1] setting the twist's
# sense and size:
#
#     ρ = Λ R (1 + 0.3 τ² sin 3Θ),  z = −(Λ R / tan β)(1 + τ² R),  φ = Θ + τ π z / 3.
#
# For each member we solve the λ-inverse problem (Sec 6): find flat positions u and λ(x, y)
# minimising ∫ (W_s + W_r) dA with Γ = 0.005, keeping the same director. The paper reports
# W_s < 0.01 in at least 99.9 % of ~18 000 cells for every member. This script writes the
# targets (row 1) and the λ(x, y) patterns (row 4) as PNGs, with a table of W_s statistics and
# solve times (`twister_table.md`, `twister_summary.json`).
#
# This demo emphasizes
# - one mesh and one set of compiled forms for the whole family (`targets.remap` moves the
#   target; nothing is recompiled);
# - the director evaluated at the unknown flat position (the defect stays at the origin);
# - the W_s statistics that tell whether each λ pattern really encodes its target.

import argparse
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import directors, inverse, io, plotting, targets

# ## Parameters (the paper's)
Lambda = 0.85                       # Λ of the τ = 0 cone
nu = 0.5                            # ν, LCE
Gamma = 0.005                       # Γ
taus = [-1.0, -0.75, 0.0, 0.75, 1.0]  # τ, the family members of Fig 6
n_triangles = 18000                 # ≈ the paper's mesh

parser = argparse.ArgumentParser()
parser.add_argument("--out", default="output")
parser.add_argument("--quick", action="store_true", help="2k triangles, for tests")
args = parser.parse_args()
if args.quick:
    n_triangles = 2000
out = Path(args.out)
comm = MPI.COMM_WORLD

# ## One target mesh, one inverse problem, moved through the family
#
# Each member starts from the solution of its neighbour (continuation in τ from the cone at
# τ = 0, in adaptive steps): from the reference disk itself, the twisted members start with
# W_s ~ 1 and Newton crawls.
target = targets.twister(0.0, Lambda, nu, n_triangles=n_triangles, embed_center=False)
problem = inverse.InverseProblem(target, directors.azimuthal(), nu, Gamma=Gamma)
rows = []


def set_member(tau):
    targets.remap(target, targets.twister_map(tau, Lambda, nu), params={"tau": tau})


def record(tau, res):
    """Row 1: the target coloured by height; row 4: λ(x, y) on the flat sheet."""
    s = res.stats
    rows.append({"tau": tau, "converged": res.converged, "reason": res.reason,
                 "iterations": res.iterations, "time_s": res.time, **{k: s[k] for k in (
                     "n_cells", "frac_ws_lt_1e-2", "frac_ws_lt_1e-3", "ws_max", "lam_min",
                     "lam_max")}})
    nodes = target.mesh.geometry.dofmap.array.reshape(-1, 3)[: len(res.lam_cells)]
    z = target.mesh.geometry.x[nodes][:, :, 2].mean(axis=1)
    plotting.surface_png(out / f"twister_target_tau{tau:+.2f}.png", target.mesh, z,
                         title=f"target, tau = {tau:+.2f}", scalar_name="z")
    flat = np.column_stack([res.flat_positions, np.zeros(len(res.flat_positions))])
    plotting.surface_png(out / f"twister_lambda_tau{tau:+.2f}.png", target.mesh, res.lam_cells,
                         positions=flat, title=f"lambda(x, y), tau = {tau:+.2f}",
                         scalar_name="lambda", view="xy", clim=(0.6, 1.2))
    io.write_xdmf(out / f"twister_tau{tau:+.2f}.xdmf", target.mesh,
                  {"lambda": res.lam_cells, "W_s": res.ws_cells})


t_family = time.perf_counter()
problem.solve_family(set_member, taus, on_member=record)
t_family = time.perf_counter() - t_family
rows.sort(key=lambda r: r["tau"])

# ## The table
header = ("| τ | converged | Newton its | time (s) | cells | W_s<0.01 | W_s<0.001 | max W_s "
          "| λ min | λ max |\n|---|---|---|---|---|---|---|---|---|---|\n")
lines = [f"| {r['tau']:+.2f} | {r['converged']} | {r['iterations']} | {r['time_s']:.2f} | "
         f"{r['n_cells']} | {100 * r['frac_ws_lt_1e-2']:.3f} % | {100 * r['frac_ws_lt_1e-3']:.2f} % "
         f"| {r['ws_max']:.3g} | {r['lam_min']:.3f} | {r['lam_max']:.3f} |" for r in rows]
table = header + "\n".join(lines) + "\n"
if comm.rank == 0:
    io.atomic_write_text(out / "twister_table.md", table)
    print(table)
    print(f"whole family: {t_family:.1f} s")
io.write_json(out / "twister_summary.json", {"Lambda": Lambda, "nu": nu, "Gamma": Gamma,
                                             "ranks": comm.size, "members": rows})
if not all(r["converged"] for r in rows):
    raise SystemExit("some twister member did not converge; see the table")
