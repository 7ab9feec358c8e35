# # Shape-exact design: the twister the sheet actually takes
#
# A metric design (Sec 6) makes ā equal the target's metric; the activated sheet then takes
# the bend-minimising isometry of ā, which is the target only where the target happens to be
# one (Sec 8: "the issue of bend"). This demo designs the three-lobe twisters of Fig 6
# (Λ = 0.85, ν = ½, azimuthal director, t = 0.01) twice and activates both designs from flat,
# as a user would, measuring the distance to the *target*:
#
# - the metric-only design: λ from the λ-inverse, b̄ = 0;
# - the shape design `[inverse] shape = "bbar"` (`inverse.solve_shape(..., lever="bbar")`):
#   the same ā and a programmed curvature b̄ = the target's second fundamental form, pulled
#   back to the flat sheet by the Koiter shell's own patch operator (docs/shape.md).
#
# ## Maths
# The activated sheet minimises Π/(μt) = ∫ {½ W(a, ā) + (t²/12)[tr(κ)² + tr(κ²)]} √det ā dA
# with κ = ā⁻¹(b − b̄). With b̄ = 0 the stretching force does no work along the target's
# infinitesimal isometries (its flex modes), so the target is an equilibrium only if the
# bending force has no component along them — for the twister it has (docs/shape.md, §3), and
# no λ can remove it. With b̄ = b_T the bending energy of the target is zero, and b̄ breaks the
# mirror symmetry (the mirror image has b = −b_T): what is left is the stretching residual of
# a nematic ā that can only approximate the target's metric.
#
# The case is the bundled scene `shape_twister` (`fem-morph run shape_twister`: the family
# τ ∈ {±1, ±0.75, 0} at 6k cells by continuation from the cone). The demo runs it through
# `fem_morph.scenes` twice: as bundled (the b̄ design) into `<out>/shape_twister/`, and with
# `inverse.shape = ""` (the metric-only design: the chain inverse → activate) into
# `<out>/shape_twister_metric/`. Both activate the same λ-inverse result from flat by the same
# path on the same flat sheet. Per member it measures both activations against the target and
# its mirror image (`inverse.target_distance`, on the nodes the runs wrote: `positions.npz`,
# `design.npz`), and writes `<out>/shape_twister_table.md`, `<out>/shape_twister.json` and
# `<out>/shape_twister.png` (the target and both activations of τ = 0.75, each coloured by its
# distance to the target).

# +
import argparse
import json
from pathlib import Path

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from fem_morph import analysis, inverse, io, plotting, scenes

scene_name = "shape_twister"
p = argparse.ArgumentParser(description="the shape design of the twisters against the metric one")
p.add_argument("--out", default="output")
p.add_argument("--quick", action="store_true", help="1 200 cells, τ ∈ {0, 0.75}: for tests")
args = p.parse_args()
out = Path(args.out)
comm = MPI.COMM_WORLD
overrides = ["domain.n_triangles=1200", "family.values=[0.0, 0.75]"] if args.quick else []
shape_scene = scenes.load(scenes.find(scene_name), overrides)
metric_scene = scenes.load(scenes.find(scene_name), overrides + ['inverse.shape=""'])
t = shape_scene.activate.thickness
# -

# ## Both designs, activated from flat
# Each member: the λ-inverse (continued in τ from the cone), then its flat sheet activated
# from flat — with b̄ = b_T (the shape design) or b̄ = 0 (the metric-only design).

# +
runs = {"bbar": scenes.run(shape_scene, out / scene_name, comm=comm, overwrite=True),
        "metric": scenes.run(metric_scene, out / f"{scene_name}_metric", comm=comm,
                             overwrite=True)}
# -

# ## What a user sees
# Distances after a rigid alignment by rotation and translation only (no reflection), RMS and
# max relative to the target's size; "branch" says whether the activation is closer to the
# target or to its mirror image. The target at each flat node is the shape design's
# `design.npz` → `target`; the metric-only activation is read from its `positions.npz`.

# +
def member_files(kind, member):
    folder = out / (scene_name if kind == "bbar" else f"{scene_name}_metric") / member
    return folder / "positions.npz", folder / "design.npz"


rows, picture = [], {}
if comm.rank == 0:
    members = sorted(runs["bbar"]["results"]["family"], key=lambda m: m["parameters"]["tau"])
    taus = [m["parameters"]["tau"] for m in members]
    drawn = 0.75 if 0.75 in taus else taus[-1]  # the member in the picture
    for m in members:
        tau = m["parameters"]["tau"]
        design = np.load(member_files("bbar", m["dir"])[1])
        X, T = design["reference"], design["target"]
        tree = cKDTree(X)

        def target_of(xy):
            return T[tree.query(np.asarray(xy, float))[1]]

        row = {"tau": tau, "n_cells": m["stats"]["n_cells"], "inverse_solved": m["solved"]}
        for kind in ("metric", "bbar"):
            pos = np.load(member_files(kind, m["dir"])[0])
            P, R = pos["positions"][-1], pos["reference"]
            row[kind] = inverse.target_distance(P, R, target_of, MPI.COMM_SELF)
            if tau == drawn:  # (the node order of design.npz: the same sorted flat nodes)
                picture.update(tau=tau, T=T, cells=cKDTree(X).query(R[pos["cells"]])[1])
                picture[kind] = analysis.align(P, target_of(R), MPI.COMM_SELF)[
                    cKDTree(R).query(X)[1]]
        row["bbar_solved"] = m["activate"]["shape"]["solved"]
        row["bbar_reason"] = m["activate"]["shape"]["reason"]
        row["stable"] = m["activate"]["shape"]["stable"]
        rows.append(row)
    head = ("| τ | cells | design | RMS / size | max / size | branch (mirror RMS / size) |\n"
            "|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        for kind, name in (("metric", "metric only (b̄ = 0)"), ("bbar", "b̄ = b_T")):
            d = r[kind]
            lines.append(f"| {r['tau']:+.2f} | {r['n_cells']} | {name} | {d['rms_rel']:.2e} | "
                         f"{d['max_rel']:.2e} | {d['branch']} ({d['mirror_rms_rel']:.2e}) |")
    table = head + "\n".join(lines) + "\n"
    io.atomic_write_text(out / "shape_twister_table.md", table)
    (out / "shape_twister.json").write_text(json.dumps({"thickness": t, "members": rows},
                                                       indent=1, default=str))
    print(table)
# -

# ## The picture
# The target and both activations of τ = 0.75, each aligned onto the target by rotation and
# translation only (as the distances above), coloured by the node distance to the target.

# +
if comm.rank == 0:
    png = plotting.distance_to_target_png(
        out / "shape_twister.png", picture["cells"], picture["T"],
        {"metric-only design, activated from flat": picture["metric"],
         "b̄ design, activated from flat": picture["bbar"]},
        title=f"twister τ = {picture['tau']:+g}, t = {t:g}")
    print(f"wrote {png}, {out / 'shape_twister_table.md'} and {out / 'shape_twister.json'}")
# -
