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
# relaxation at 5k cells.
#
# The case is the bundled scene `fig7_channel_family` (`fem-morph run fig7_channel_family`);
# the demo runs it through `fem_morph.scenes` into `<out>/fig7_channel_family/` (per member
# `members/tau=<τ>/`: `target.png`, `lambda_flat.png`, `ws_flat.png`, `relaxed.png`,
# `activated.png`, `summary.json`) and, with `--from-flat`, the same scene with `[activate]
# start = "flat"` into `<out>/fig7_channel_family_from_flat/`; it writes the table of the
# family from the members' summaries: `channel_family_table.md` and `channel_family.json`.
#
# This demo emphasizes
# - a target built from a simulation (`targets.BentChannel`: the activated channel, bent), not
#   a formula (`[target] kind = "bent_channel"`);
# - `inverse.Pin` onto the pill (`[inverse] pin = true`): the flat sheet keeps its outline
#   across the family;
# - the same check as Fig 6 (`shell.check_design`): activation of each pattern against the
#   target's bend relaxation;
# - activation along a λ path from a curved shape (`[activate] start = "base"`).

import argparse
from pathlib import Path

from mpi4py import MPI

from fem_morph import io, scenes

scene_name = "fig7_channel_family"
parser = argparse.ArgumentParser(description="Fig 7: the bending channel family")
parser.add_argument("--out", default="output")
parser.add_argument("--quick", action="store_true", help="800 triangles, τ = 0, 1: for tests")
parser.add_argument("--n", type=int, default=None, help="triangles of the pill (scene: 5000)")
parser.add_argument("--taus", type=float, nargs="+", default=None,
                    help="the members τ (scene: −1, −0.5, 0, 0.5, 1)")
parser.add_argument("--from-flat", action="store_true",
                    help="also activate each pattern from flat (1 → λ_τ), for comparison")
args = parser.parse_args()
n_triangles, taus = (800, [0.0, 1.0]) if args.quick else (args.n, args.taus)
overrides = ([f"domain.n_triangles={n_triangles}"] if n_triangles else []) + (
    [f"family.values={[float(x) for x in taus]}"] if taus else [])
scene = scenes.load(scenes.find(scene_name), overrides)  # Λ = 0.7, ν = −½, Γ = 0.005, t = 0.01
Lambda, nu, Gamma = scene.material.Lambda, scene.material.nu, scene.material.Gamma
t = scene.activate.thickness
out = Path(args.out)
comm = MPI.COMM_WORLD

# ## The family of targets on one mesh, solved by continuation in τ with the pill pinned
# τ = 0 first: the channel activated at uniform Λ, which `targets.BentChannel` bends
# (ρ_m = 1.5/τ, in the channel's own frame); then per member the inverse solve, and rows 2
# and 3 on its flat sheet, row 3 spatiotemporal: from the activated channel, λ dialled Λ → λ_τ.


def members(folder, scene):
    """τ → the member summaries of a run of ``scene`` into ``folder``."""
    summary = scenes.run(scene, folder, comm=comm, overwrite=True)
    return {m["parameters"]["tau"]: m for m in summary["results"]["family"]}


runs = {"base": members(out / scene_name, scene)}
if args.from_flat:  # the same patterns dialled 1 → λ_τ from flat: another branch
    runs["flat"] = members(out / f"{scene_name}_from_flat",
                           scenes.load(scenes.find(scene_name),
                                       overrides + ['activate.start="flat"']))
rows = []
for tau, m in sorted(runs["base"].items()):
    s = m["stats"]
    row = {"tau": tau, "folder": m["dir"], "converged": m["converged"], "solved": m["solved"],
           "reason": m["reason"], "iterations": m["iterations"], "time_s": m["time_s"],
           **{k: s.get(k) for k in ("n_cells", "frac_ws_lt_1e-2", "frac_ws_lt_1e-3", "ws_max",
                                    "lam_min", "lam_max", "pin_distance_max")}}
    check = m.get("check")
    if check:
        row.update(relax_converged=check["relax"]["converged"],
                   relax_its=check["relax"]["iterations"],
                   act_converged=check["activate"]["converged"],
                   act_its=check["activate"]["iterations"],
                   act_time_s=check["activate"]["time_s"],
                   act_energy=check["activate"]["energy"],
                   rms_3v2=check["distance"]["rms"] / check["size"],
                   max_3v2=check["distance"]["max"] / check["size"])
    flat = runs.get("flat", {}).get(tau, {}).get("check")
    if flat:
        row.update(flat_act_converged=flat["activate"]["converged"],
                   flat_act_its=flat["activate"]["iterations"],
                   flat_act_energy=flat["activate"]["energy"],
                   flat_rms_3v2=flat["distance"]["rms"] / flat["size"],
                   flat_max_3v2=flat["distance"]["max"] / flat["size"])
    rows.append(row)


# ## The table
def _fmt(x, spec=".1e"):
    """A value of the table, "-" where it was not measured (no --from-flat run)."""
    return "-" if x is None else format(x, spec)


table = ("| τ | converged | its | time (s) | W_s<0.01 | W_s<0.001 | max W_s | λ min | λ max | "
         "pin dist | act its | RMS act↔relax | max act↔relax | from flat: RMS | max |\n"
         + "|---" * 15 + "|\n")
for r in rows:
    table += (f"| {r['tau']:+.2f} | {r['converged']} | {r['iterations']} | {r['time_s']:.1f} | "
              f"{100 * r['frac_ws_lt_1e-2']:.2f} % | {100 * r['frac_ws_lt_1e-3']:.2f} % | "
              f"{r['ws_max']:.3g} | {r['lam_min']:.3f} | {r['lam_max']:.3f} | "
              f"{_fmt(r['pin_distance_max'])} | "
              f"{r.get('act_its', '-')} | {_fmt(r.get('rms_3v2'), '.2e')} | "
              f"{_fmt(r.get('max_3v2'), '.2e')} | {_fmt(r.get('flat_rms_3v2'), '.2e')} | "
              f"{_fmt(r.get('flat_max_3v2'), '.2e')} |\n")
if comm.rank == 0:
    io.atomic_write_text(out / "channel_family_table.md", table)
    print(table)
    print(f"pictures per member in {out / scene_name}/members/")
io.write_json(out / "channel_family.json", {"Lambda": Lambda, "nu": nu, "Gamma": Gamma,
                                             "t": t, "ranks": comm.size,
                                             "run_folder": str(out / scene_name),
                                             "members": rows})
bad = [r["tau"] for r in rows if not (r["converged"] and r.get("act_converged"))]
if bad:
    raise SystemExit(f"channel members {bad} did not converge; see the table")
