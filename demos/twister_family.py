# # The twister family, end to end (paper Sec 7.1, Fig 6, all four rows)
#
# An LCE disk (ν = 1/2) with an azimuthal director activated at uniform Λ = 0.85 makes a cone.
# The twister family deforms that cone (eq. twister), with τ ∈ [−1, 1] setting the twist's
# sense and size:
#
#     ρ = Λ R (1 + 0.3 τ² sin 3Θ),  z = −(Λ R / tan β)(1 + τ² R),  φ = Θ + τ π z / 3.
#
# For each member:
# - row 1, the target;
# - row 4, the λ(x, y) pattern: the λ-inverse problem (Sec 6), flat positions u and λ
#   minimising ∫ (W_s + W_r) dA with Γ = 0.005 and the same director (the paper: W_s < 0.01 in
#   ≥ 99.9 % of ~18 000 cells for every member);
# - row 2, the target's bend relaxation: the target's own metric programmed into a sheet of
#   thickness t = 0.01, relaxed from the target to its nearest bend-minimising isometry;
# - row 3, the activation of the λ(x, y) solution: the flat sheet u with the director and λ,
#   dialled from λ = 1 (the forward shell), to check the pattern by simulating it.
# The distance between rows 3 and 2 after rigid alignment says whether the pattern makes the
# shape the target's metric would make. Everything is written to `--out`: PNGs per row and
# member, `twister_table.md` and `twister_summary.json`.
#
# This demo emphasizes
# - one mesh and one set of compiled inverse forms for the whole family (`targets.remap`);
# - `inverse.flat_sheet`: an inverse solution as a flat sheet the forward shell can activate;
# - the row-3 ↔ row-2 comparison on the same nodes (both shells live on the flat sheet's mesh).

import argparse
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import analysis, compat, directors, inverse, io, plotting, shell, targets

# ## Parameters (the paper's)
Lambda = 0.85                       # Λ of the τ = 0 cone
nu = 0.5                            # ν, LCE
Gamma = 0.005                       # Γ
t = 0.01                            # sheet thickness (disk radius 1) for rows 2 and 3
taus = [-1.0, -0.75, 0.0, 0.75, 1.0]  # τ, the family members of Fig 6
n_triangles = 18000                 # ≈ the paper's mesh

parser = argparse.ArgumentParser()
parser.add_argument("--out", default="output")
parser.add_argument("--quick", action="store_true", help="2k triangles, τ = 0, 1: for tests")
parser.add_argument("--no-forward", action="store_true", help="rows 1 and 4 only")
args = parser.parse_args()
if args.quick:
    n_triangles, taus = 2000, [0.0, 1.0]
out = Path(args.out)
comm = MPI.COMM_WORLD
director = directors.azimuthal()

# ## One target mesh, one inverse problem, moved through the family
#
# Each member starts from the solution of its neighbour (continuation in τ from the cone at
# τ = 0, in adaptive steps): from the reference disk itself, the twisted members start with
# W_s ~ 1 and Newton crawls.
target = targets.twister(0.0, Lambda, nu, n_triangles=n_triangles, embed_center=False)
problem = inverse.InverseProblem(target, director, nu, Gamma=Gamma)
rows = []


def set_member(tau):
    targets.remap(target, targets.twister_map(tau, Lambda, nu), params={"tau": tau})


def forward(tau, res):
    """Rows 2 and 3 on the flat sheet of the solution, and their distance."""
    sheet = inverse.flat_sheet(target, res, director)
    # the target's rim hangs below its tip: start the activation bending the same way (a
    # downward bowl), as an experiment would bias it; the mirror image has the other twist
    check = shell.check_design(sheet, nu, t, perturbation=-0.01)
    relaxed, active = check.relaxed, check.activated
    dm = analysis.distance(active.positions, relaxed.positions, comm, allow_reflection=True)
    Rm, c = analysis.kabsch(active.positions, relaxed.positions, comm)  # draw row 3 on row 2
    for name, r, (Rr, cc) in (("relaxed", relaxed, (np.eye(3), 0.0)), ("activated", active,
                                                                       (Rm, c))):
        P = r.shell.geometry_positions() @ Rr.T + cc
        z = P[compat.cell_geometry_nodes(sheet.mesh)[: r.shell.n_cells]][:, :, 2].mean(axis=1)
        plotting.surface_png(out / f"twister_{name}_tau{tau:+.2f}.png", sheet.mesh, z,
                             positions=P, scalar_name="z", title=f"{name}, tau = {tau:+.2f}")
    return {"relax_converged": relaxed.converged, "relax_its": relaxed.iterations,
            "relax_time_s": relaxed.time, "relax_to_target_rms": check.relax_to_target["rms"],
            "act_converged": active.converged, "act_reason": active.reason,
            "act_its": active.iterations, "act_time_s": active.time,
            "rms_3v2": check.distance["rms"], "max_3v2": check.distance["max"],
            "rms_3v2_mirror": dm["rms"], "size": check.size}


def record(tau, res):
    """Row 1: the target coloured by height; row 4: λ(x, y) on the flat sheet; rows 2–3."""
    s = res.stats
    row = {"tau": tau, "converged": res.converged, "reason": res.reason,
           "iterations": res.iterations, "time_s": res.time, **{k: s[k] for k in (
               "n_cells", "frac_ws_lt_1e-2", "frac_ws_lt_1e-3", "ws_max", "lam_min",
               "lam_max")}}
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
    if not args.no_forward and res.converged:
        row.update(forward(tau, res))
    rows.append(row)


t_family = time.perf_counter()
problem.solve_family(set_member, taus, on_member=record)
t_family = time.perf_counter() - t_family
rows.sort(key=lambda r: r["tau"])

# ## The tables: the inverse solutions (rows 1, 4) and the forward checks (rows 2, 3)
header = ("| τ | converged | Newton its | time (s) | cells | W_s<0.01 | W_s<0.001 | max W_s "
          "| λ min | λ max |\n|---|---|---|---|---|---|---|---|---|---|\n")
lines = [f"| {r['tau']:+.2f} | {r['converged']} | {r['iterations']} | {r['time_s']:.2f} | "
         f"{r['n_cells']} | {100 * r['frac_ws_lt_1e-2']:.3f} % | {100 * r['frac_ws_lt_1e-3']:.2f} % "
         f"| {r['ws_max']:.3g} | {r['lam_min']:.3f} | {r['lam_max']:.3f} |" for r in rows]
table = header + "\n".join(lines) + "\n"
if not args.no_forward:
    table += ("\nRow 2 (bend relaxation of the target) and row 3 (activation of the λ pattern), "
              f"t = {t}; distances after rigid alignment (rotation only; 'mirror' allows a "
              "reflection), relative to the shape's size:\n\n"
              "| τ | relax its | relaxed ↔ target RMS | activation its (s) | RMS 3↔2 | max 3↔2 "
              "| RMS 3↔2 mirror |\n|---|---|---|---|---|---|---|\n")
    table += "\n".join(
        f"| {r['tau']:+.2f} | {r.get('relax_its', '-')} | "
        f"{r.get('relax_to_target_rms', np.nan) / r.get('size', 1):.2e} | "
        f"{r.get('act_its', '-')} ({r.get('act_time_s', np.nan):.1f}) | "
        f"{r.get('rms_3v2', np.nan) / r.get('size', 1):.2e} | "
        f"{r.get('max_3v2', np.nan) / r.get('size', 1):.2e} | "
        f"{r.get('rms_3v2_mirror', np.nan) / r.get('size', 1):.2e} |" for r in rows) + "\n"
if comm.rank == 0:
    io.atomic_write_text(out / "twister_table.md", table)
    print(table)
    print(f"whole family: {t_family:.1f} s")
io.write_json(out / "twister_summary.json", {"Lambda": Lambda, "nu": nu, "Gamma": Gamma,
                                             "thickness": t, "ranks": comm.size,
                                             "members": rows})
bad = [r["tau"] for r in rows if not r["converged"]
       or (not args.no_forward and not (r.get("relax_converged") and r.get("act_converged")))]
if bad:
    raise SystemExit(f"twister members {bad} did not converge (inverse, relaxation or "
                     "activation); see the table")
