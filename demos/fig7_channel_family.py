# # The bending channel (paper Sec 7.2, Fig 7), end to end
#
# The τ = 0 member is the activated channel: ψ = π cos(6x)/4 on a pill of length 4 and height
# 2, uniform Λ = 0.7, ν = −½, which curls into a ribbed half-tube (`channel.py`). With the
# activated channel's own coordinates (x̃ along its axis, ỹ across its opening, z̃ its depth),
# the family bends the tube's axis into an arc of radius ρ_m = 1.5/τ:
#
#     ρ = ρ_m − ỹ,   φ = x̃/ρ_m − π/2,   z = z̃        (shifted so that τ → 0 is the identity).
#
# For each τ: the λ-inverse problem with the flat boundary pinned to the original pill (so
# that one physical sample serves the whole family), its W_s statistics (the paper: W_s <
# 0.001 in ≥ 99.8 % of cells; λ extremes ≈ 0.05 and ≈ 2 at |τ| = 1), the target's bend
# relaxation and the activation of the λ pattern, and the distance between the two.
# The activation is spatiotemporal, as in the paper's concept: the one sample starts as the
# activated τ = 0 channel and λ is dialled from the uniform Λ to λ_τ in every cell. Activated
# from flat instead (λ dialled 1 → λ_τ; `--from-flat` adds those columns), the bent members
# land on another branch, 10–24 % higher in energy: a broad trough, 7–9 % (RMS) from the
# relaxation at 5k cells. Writes PNGs per member, `channel_family_table.md` and
# `channel_family.json`. Also a bundled scene: `fem-morph run fig7_channel_family`.
#
# This demo emphasizes
# - a target built from a simulation (`targets.BentChannel`: the activated channel, bent), not
#   a formula;
# - `inverse.Pin` onto the pill: the flat sheet keeps its outline across the family;
# - the same check as Fig 6 (`shell.check_design`): activation of each pattern against the
#   target's bend relaxation;
# - `shell.activate(start=..., lam_path=...)`: activation along a λ path from a curved shape.

import argparse
import math
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import (
    analysis,
    compat,
    directors,
    inverse,
    io,
    meshing,
    plotting,
    shell,
    targets,
    transfer,
)

# ## Parameters (the paper's)
Lambda, nu = 0.7, -0.5               # Λ, ν
b, c = math.pi / 4, 6.0              # ψ = b cos(c x)
length, height = 4.0, 2.0            # the pill
t = 0.01                             # sheet thickness
Gamma = 0.005                        # Γ of the inverse problem
taus = [-1.0, -0.5, 0.0, 0.5, 1.0]
n_triangles = 5000

parser = argparse.ArgumentParser()
parser.add_argument("--out", default="output")
parser.add_argument("--quick", action="store_true", help="800 triangles, τ = 0, 1: for tests")
parser.add_argument("--n", type=int, default=n_triangles, help="triangles of the pill")
parser.add_argument("--taus", type=float, nargs="+", default=taus)
parser.add_argument("--from-flat", action="store_true",
                    help="also activate each pattern from flat (1 → λ_τ), for comparison")
args = parser.parse_args()
n_triangles, taus = args.n, args.taus
if args.quick:
    n_triangles, taus = 800, [0.0, 1.0]
out = Path(args.out)
comm = MPI.COMM_WORLD
director = directors.cosine(b, c)
pill = meshing.Pill(length, height)

# ## τ = 0: activate the channel; the family bends it (targets.BentChannel)
t0 = time.perf_counter()
mesh = meshing.mesh_domain(pill, n_triangles=n_triangles)
channel = shell.activate(mesh, director, nu, Lambda, t)
if not channel.converged:
    raise SystemExit(f"the τ = 0 channel did not activate: {channel.reason}")
family = targets.BentChannel(channel, comm, c=1.5)  # ρ_m = 1.5/τ, in the channel's own frame
if comm.rank == 0:
    print(f"τ = 0 channel: {channel.iterations} Newton its, {channel.time:.1f} s", flush=True)

# ## The family of targets on one mesh, solved by continuation in τ with the pill pinned
target = targets.from_map(pill, family.map(0.0), n_triangles=n_triangles, name="channel")
problem = inverse.InverseProblem(target, director, nu, Gamma=Gamma, pin=inverse.Pin(pill))
rows = []


def set_member(tau):
    targets.remap(target, family.map(tau), params={"tau": tau})


def record(tau, res):
    s = res.stats
    row = {"tau": tau, "converged": res.converged, "reason": res.reason,
           "iterations": res.iterations, "time_s": res.time,
           **{k: s.get(k) for k in ("n_cells", "frac_ws_lt_1e-2", "frac_ws_lt_1e-3", "ws_max",
                                    "lam_min", "lam_max", "pin_distance_max")}}
    flat = np.column_stack([res.flat_positions, np.zeros(len(res.flat_positions))])
    plotting.surface_png(out / f"channel_lambda_tau{tau:+.2f}.png", target.mesh, res.lam_cells,
                         positions=flat, title=f"lambda(x, y), tau = {tau:+.2f}",
                         scalar_name="lambda", view="xy")
    plotting.surface_png(out / f"channel_ws_tau{tau:+.2f}.png", target.mesh,
                         np.log10(np.maximum(res.ws_cells, 1e-12)), positions=flat,
                         title=f"log10 W_s, tau = {tau:+.2f}", scalar_name="log10 W_s",
                         view="xy", cmap="magma", clim=(-6, -1))
    if res.converged:
        sheet = inverse.flat_sheet(target, res, director)
        # rows 2 and 3; row 3 spatiotemporal: from the activated channel, λ dialled Λ → λ_τ
        check = shell.check_design(sheet, nu, t, **transfer.path_from(channel, sheet.mesh,
                                                                   sheet.lam, Lambda))
        row.update(relax_converged=check.relaxed.converged, relax_its=check.relaxed.iterations,
                   act_converged=check.activated.converged, act_its=check.activated.iterations,
                   act_time_s=check.activated.time, act_energy=check.activated.energy,
                   rms_3v2=check.distance["rms"] / check.size,
                   max_3v2=check.distance["max"] / check.size)
        shapes = {"target": check.relaxed, "activated": check.activated}
        if args.from_flat:  # the same pattern dialled 1 → λ_τ from flat: another branch
            flat_act = shell.activate(sheet.mesh, sheet.director, nu, sheet.lam, t)
            d = analysis.distance(flat_act.positions, check.relaxed.positions, comm,
                                  allow_reflection=False)
            row.update(flat_act_converged=flat_act.converged, flat_act_its=flat_act.iterations,
                       flat_act_energy=flat_act.energy, flat_rms_3v2=d["rms"] / check.size,
                       flat_max_3v2=d["max"] / check.size)
            shapes["from_flat"] = flat_act
        goal = np.asarray(sheet.target_of(check.relaxed.reference))  # pictures: target frame
        for name, r in shapes.items():
            if name == "target":
                G = np.asarray(sheet.target_of(r.shell.X))[r.shell.node_to_dof]
            else:
                Rm, cc = analysis.kabsch(r.positions, goal, comm)
                G = r.shell.geometry_positions() @ Rm.T + cc
            z = G[compat.cell_geometry_nodes(sheet.mesh)[: r.shell.n_cells]][:, :, 2].mean(1)
            plotting.surface_png(out / f"channel_{name}_tau{tau:+.2f}.png", sheet.mesh, z,
                                 positions=G, scalar_name="z",
                                 title=f"{name}, tau = {tau:+.2f}")
    rows.append(row)


problem.solve_family(set_member, taus, on_member=record)
rows.sort(key=lambda r: r["tau"])

# ## The table
def _fmt(x):
    return "-" if x is None else f"{x:.1e}"


table = ("| τ | converged | its | time (s) | W_s<0.01 | W_s<0.001 | max W_s | λ min | λ max | "
         "pin dist | act its | RMS act↔relax | max act↔relax | from flat: RMS | max |\n"
         + "|---" * 15 + "|\n")
for r in rows:
    table += (f"| {r['tau']:+.2f} | {r['converged']} | {r['iterations']} | {r['time_s']:.1f} | "
              f"{100 * r['frac_ws_lt_1e-2']:.2f} % | {100 * r['frac_ws_lt_1e-3']:.2f} % | "
              f"{r['ws_max']:.3g} | {r['lam_min']:.3f} | {r['lam_max']:.3f} | "
              f"{_fmt(r['pin_distance_max'])} | "
              f"{r.get('act_its', '-')} | {r.get('rms_3v2', math.nan):.2e} | "
              f"{r.get('max_3v2', math.nan):.2e} | {r.get('flat_rms_3v2', math.nan):.2e} | "
              f"{r.get('flat_max_3v2', math.nan):.2e} |\n")
if comm.rank == 0:
    io.atomic_write_text(out / "channel_family_table.md", table)
    print(table)
    print(f"total {time.perf_counter() - t0:.1f} s")
io.write_json(out / "channel_family.json", {"Lambda": Lambda, "nu": nu, "Gamma": Gamma,
                                             "t": t, "ranks": comm.size, "members": rows})
bad = [r["tau"] for r in rows if not (r["converged"] and r.get("act_converged"))]
if bad:
    raise SystemExit(f"channel members {bad} did not converge; see the table")
