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
# Writes PNGs per member, `channel_family_table.md` and `channel_family.json`.
#
# This demo emphasizes
# - a target built from a simulation (`shell.prolong` of the activated channel), not a formula;
# - `inverse.Pin` onto the pill: the flat sheet keeps its outline across the family;
# - the same check as Fig 6: activation of each pattern against the target's bend relaxation.

import argparse
import math
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import analysis, compat, directors, inverse, io, meshing, plotting, shell
from fem_morph import targets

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
args = parser.parse_args()
n_triangles, taus = args.n, args.taus
if args.quick:
    n_triangles, taus = 800, [0.0, 1.0]
out = Path(args.out)
comm = MPI.COMM_WORLD
director = directors.cosine(b, c)
pill = meshing.Pill(length, height)

# ## τ = 0: activate the channel, and find its own frame
t0 = time.perf_counter()
mesh = meshing.mesh_domain(pill, n_triangles=n_triangles)
channel = shell.activate(mesh, director, nu, Lambda, t)
if not channel.converged:
    raise SystemExit(f"the τ = 0 channel did not activate: {channel.reason}")
P = np.vstack(comm.allgather(channel.positions))
c0, _, V = analysis.principal_axes(P, MPI.COMM_SELF)
frame = V[:, ::-1]  # columns: x̃ along the axis (largest extent), ỹ across, z̃ depth
if comm.rank == 0:
    print(f"τ = 0 channel: {channel.iterations} Newton its, {channel.time:.1f} s", flush=True)


def channel_at(X):
    """The activated channel at reference points X of the pill, in its own frame (x̃, ỹ, z̃)."""
    return (shell.prolong(channel, X, comm) - c0) @ frame


def bend(Q, tau):
    """ρ = ρ_m − ỹ, φ = x̃/ρ_m − π/2, z = z̃ with ρ_m = 1.5/τ, shifted so that τ = 0 is Q."""
    if tau == 0:
        return Q.copy()
    rm = 1.5 / tau
    x, y, z = Q.T
    return np.column_stack([(rm - y) * np.sin(x / rm), rm - (rm - y) * np.cos(x / rm), z])


# ## The family of targets on one mesh, solved by continuation in τ with the pill pinned
target = targets.from_map(pill, channel_at, n_triangles=n_triangles, name="channel")
Q0 = channel_at(target.X)
problem = inverse.InverseProblem(target, director, nu, Gamma=Gamma,
                                 pin=inverse.Pin(pill))
rows = []


def set_member(tau):
    targets.remap(target, lambda X: bend(Q0, tau), params={"tau": tau})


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
        relaxed = shell.relax(sheet.mesh, sheet.target_of, t)
        active = shell.activate(sheet.mesh, sheet.director, nu, sheet.lam, t)
        d = analysis.distance(active.positions, relaxed.positions, comm)
        size = float(np.ptp(np.vstack(comm.allgather(relaxed.positions)), axis=0).max())
        row.update(relax_converged=relaxed.converged, relax_its=relaxed.iterations,
                   act_converged=active.converged, act_its=active.iterations,
                   act_time_s=active.time, rms_3v2=d["rms"] / size, max_3v2=d["max"] / size)
        Rm, cc = analysis.kabsch(active.positions, relaxed.positions, comm)
        for name, r, (Rr, ct) in (("target", relaxed, (np.eye(3), 0.0)),
                                  ("activated", active, (Rm, cc))):
            G = (r.shell.geometry_positions() @ Rr.T + ct) if name != "target" else \
                np.asarray(sheet.target_of(r.shell.X))[r.shell.node_to_dof]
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
         "pin dist | act its | RMS act↔relax | max act↔relax |\n" + "|---" * 13 + "|\n")
for r in rows:
    table += (f"| {r['tau']:+.2f} | {r['converged']} | {r['iterations']} | {r['time_s']:.1f} | "
              f"{100 * r['frac_ws_lt_1e-2']:.2f} % | {100 * r['frac_ws_lt_1e-3']:.2f} % | "
              f"{r['ws_max']:.3g} | {r['lam_min']:.3f} | {r['lam_max']:.3f} | "
              f"{_fmt(r['pin_distance_max'])} | "
              f"{r.get('act_its', '-')} | {r.get('rms_3v2', math.nan):.2e} | "
              f"{r.get('max_3v2', math.nan):.2e} |\n")
if comm.rank == 0:
    io.atomic_write_text(out / "channel_family_table.md", table)
    print(table)
    print(f"total {time.perf_counter() - t0:.1f} s")
io.write_json(out / "channel_family.json", {"Lambda": Lambda, "nu": nu, "Gamma": Gamma,
                                             "t": t, "ranks": comm.size, "members": rows})
bad = [r["tau"] for r in rows if not (r["converged"] and r.get("act_converged"))]
if bad:
    raise SystemExit(f"channel members {bad} did not converge; see the table")
