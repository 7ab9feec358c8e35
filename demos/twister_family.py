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
# The distance between rows 3 and 2 after rigid alignment (rotation only, no reflection) says
# whether the pattern makes the shape the target's metric would make.
#
# The case is the bundled scene `twister_family` (`fem-morph run twister_family`); the demo
# runs it through `fem_morph.scenes` into `<out>/twister_family/`, one folder per member
# (`members/tau=<τ>/`: row 1 `target.png`, row 4 `lambda_flat.png` and `ws_flat.png`, row 2
# `relaxed.png`, row 3 `activated.png`, `summary.json`), and writes the tables of the family
# from the members' summaries: `<out>/twister_table.md` and `<out>/twister_summary.json`.
#
# This demo emphasizes
# - one mesh and one set of compiled inverse forms for the whole family (`targets.remap`,
#   inside the scene's inverse chain), each member continued from its neighbour's solution;
# - `inverse.flat_sheet`: an inverse solution as a flat sheet the forward shell can activate
#   (`[solve] = ["inverse", "relax", "activate"]`, `shell.check_design`);
# - the row-3 ↔ row-2 comparison on the same nodes (both shells live on the flat sheet's mesh).

import argparse
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import io, scenes

scene_name = "twister_family"
parser = argparse.ArgumentParser(description="Fig 6: the twister family, all four rows")
parser.add_argument("--out", default="output")
parser.add_argument("--quick", action="store_true", help="2k triangles, τ = 0, 1: for tests")
parser.add_argument("--no-forward", action="store_true", help="rows 1 and 4 only")
args = parser.parse_args()
overrides = (["domain.n_triangles=2000", "family.values=[0.0, 1.0]"] if args.quick else [])
if args.no_forward:
    overrides.append('solve=["inverse"]')
scene = scenes.load(scenes.find(scene_name), overrides)  # Λ = 0.85, ν = ½, Γ = 0.005, 18k cells
Lambda, nu, Gamma = scene.material.Lambda, scene.material.nu, scene.material.Gamma
t = scene.activate.thickness  # sheet thickness (disk radius 1) for rows 2 and 3
out = Path(args.out)
comm = MPI.COMM_WORLD

# ## The family: one target mesh, one inverse problem, moved through τ
#
# Each member starts from the solution of its neighbour (continuation in τ from the cone at
# τ = 0, in adaptive steps): from the reference disk itself, the twisted members start with
# W_s ~ 1 and Newton crawls. Per member, rows 2 and 3 on the flat sheet of its solution; the
# activation starts bending down (`[activate] perturbation = -0.01`), as the target's rim
# hangs below its tip (the mirror image has the other twist).
folder = out / scene_name
summary = scenes.run(scene, folder, comm=comm, overwrite=True)
rows = []
for m in sorted(summary["results"]["family"], key=lambda m: m["parameters"]["tau"]):
    s, check = m["stats"], m.get("check", {})
    row = {"tau": m["parameters"]["tau"], "folder": m["dir"], "converged": m["converged"],
           "solved": m["solved"], "reason": m["reason"], "iterations": m["iterations"],
           "time_s": m["time_s"], **{k: s[k] for k in ("n_cells", "frac_ws_lt_1e-2",
                                                        "frac_ws_lt_1e-3", "ws_max", "lam_min",
                                                        "lam_max")}}
    if check:
        relaxed, active = check["relax"], check["activate"]
        row.update(relax_converged=relaxed["converged"], relax_its=relaxed["iterations"],
                   relax_time_s=relaxed["time_s"],
                   relax_to_target_rms=check["relax_to_target"]["rms"],
                   act_converged=active["converged"], act_reason=active["reason"],
                   act_its=active["iterations"], act_time_s=active["time_s"],
                   rms_3v2=check["distance"]["rms"], max_3v2=check["distance"]["max"],
                   size=check["size"])
    rows.append(row)

# ## The tables: the inverse solutions (rows 1, 4) and the forward checks (rows 2, 3)
header = ("| τ | converged | Newton its | time (s) | cells | W_s<0.01 | W_s<0.001 | max W_s "
          "| λ min | λ max |\n|---|---|---|---|---|---|---|---|---|---|\n")
lines = [f"| {r['tau']:+.2f} | {r['converged']} | {r['iterations']} | {r['time_s']:.2f} | "
         f"{r['n_cells']} | {100 * r['frac_ws_lt_1e-2']:.3f} % | {100 * r['frac_ws_lt_1e-3']:.2f} % "
         f"| {r['ws_max']:.3g} | {r['lam_min']:.3f} | {r['lam_max']:.3f} |" for r in rows]
table = header + "\n".join(lines) + "\n"
if not args.no_forward:
    table += ("\nRow 2 (bend relaxation of the target) and row 3 (activation of the λ pattern), "
              f"t = {t}; distances after rigid alignment (rotation only), relative to the "
              "shape's size:\n\n"
              "| τ | relax its | relaxed ↔ target RMS | activation its (s) | RMS 3↔2 | max 3↔2 "
              "|\n|---|---|---|---|---|---|\n")
    table += "\n".join(
        f"| {r['tau']:+.2f} | {r.get('relax_its', '-')} | "
        f"{r.get('relax_to_target_rms', np.nan) / r.get('size', 1):.2e} | "
        f"{r.get('act_its', '-')} ({r.get('act_time_s', np.nan):.1f}) | "
        f"{r.get('rms_3v2', np.nan) / r.get('size', 1):.2e} | "
        f"{r.get('max_3v2', np.nan) / r.get('size', 1):.2e} |" for r in rows) + "\n"
if comm.rank == 0:
    io.atomic_write_text(out / "twister_table.md", table)
    print(table)
    print(f"whole family: {summary['timings_s'].get('total', np.nan):.1f} s; pictures per member "
          f"in {folder}/members/")
io.write_json(out / "twister_summary.json", {"Lambda": Lambda, "nu": nu, "Gamma": Gamma,
                                             "thickness": t, "ranks": comm.size,
                                             "run_folder": str(folder), "members": rows})
bad = [r["tau"] for r in rows if not r["converged"]
       or (not args.no_forward and not (r.get("relax_converged") and r.get("act_converged")))]
if bad:
    raise SystemExit(f"twister members {bad} did not converge (inverse, relaxation or "
                     "activation); see the table")
