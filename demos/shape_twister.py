# # Shape-exact design: the twister the sheet actually takes
#
# A metric design (Sec 6) makes ā equal the target's metric; the activated sheet then takes
# the bend-minimising isometry of ā, which is the target only where the target happens to be
# one (Sec 8: "the issue of bend"). This demo designs the three-lobe twister of Fig 6
# (τ = 0.75, Λ = 0.85, ν = ½, azimuthal director) twice and activates both designs from flat,
# as a user would, measuring the distance to the *target*:
#
# - the metric-only design: λ from the λ-inverse, b̄ = 0;
# - the shape design `inverse.solve_shape(..., lever="bbar")`: the same ā and a programmed
#   curvature b̄ = the target's second fundamental form, pulled back to the flat sheet by the
#   Koiter shell's own patch operator (docs/shape.md).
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
# Writes `<out>/shape_twister/`: `shape_twister.png` (target and both activations, each
# coloured by its distance to the target) and `shape_twister.json` (the distances, the branch
# each reached, CPU seconds).

# +
import argparse
import json
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from fem_morph import analysis, directors, inverse, meshing, plotting, targets

p = argparse.ArgumentParser(description=__doc__)
p.add_argument("--out", default="output")
p.add_argument("--quick", action="store_true", help="a small mesh (about 1 200 cells)")
args = p.parse_args()
out = Path(args.out) / "shape_twister"
comm = MPI.COMM_WORLD
tau, Lambda, nu, t = 0.75, 0.85, 0.5, 0.01
n_cells = 1200 if args.quick else 6000
# -

# ## The target and its metric design
# The λ-inverse on the target mesh (paper Sec 6): flat positions and λ per cell minimising
# ∫ (W_s + W_r) dA.

# +
target = targets.twister(tau, Lambda, nu, n_triangles=n_cells, comm=comm)
director = directors.azimuthal()
t0 = time.process_time()
metric_design = inverse.solve(target, director, nu, Gamma=0.005)
cpu_inverse = time.process_time() - t0
# -

# ## Both designs activated from flat
# The metric-only design's flat sheet (`inverse.flat_sheet`) activated by the default path
# of `shell.activate`; the shape design from the same metric design, with b̄ (its flat sheet
# carries b̄: `inverse.flat_sheet(target, shape).activate(nu, t)` does the same).

# +
metric_sheet = inverse.flat_sheet(target, metric_design, director)
t0 = time.process_time()
metric_act = metric_sheet.activate(nu, t)
cpu_metric = time.process_time() - t0
d_metric = inverse.target_distance(metric_act.positions, metric_act.reference,
                                   metric_sheet.target_of, comm)
t0 = time.process_time()
shape = inverse.solve_shape(target, director, nu, t, start=metric_design)
cpu_shape = time.process_time() - t0
d_shape = shape.distance
# -

# ## What a user sees
# Distances after a rigid alignment by rotation and translation only (no reflection), RMS and
# max relative to the target's size; "branch" says whether the activation is closer to the
# target or to its mirror image.

# +
summary = {"tau": tau, "n_cells": metric_design.stats["n_cells"], "thickness": t,
           "metric_only": {k: d_metric[k] for k in ("rms_rel", "max_rel", "branch",
                                                     "mirror_rms_rel")},
           "bbar": {k: d_shape[k] for k in ("rms_rel", "max_rel", "branch", "mirror_rms_rel")},
           "bbar_solved": shape.solved, "bbar_reason": shape.reason, "stable": shape.stable,
           "cpu_s": {"inverse": cpu_inverse, "metric_activation": cpu_metric,
                     "shape_design_and_activation": cpu_shape}}
if comm.rank == 0:
    for name in ("metric_only", "bbar"):
        d = summary[name]
        print(f"{name:12s} RMS {100 * d['rms_rel']:.2f} % of the size, max "
              f"{100 * d['max_rel']:.2f} %, {d['branch']} branch")
# -

# ## The picture
# The target and both activations, each aligned onto the target by rotation and translation
# only (as the distances above), coloured by the node distance to the target.

# +
def gathered(a):
    return np.vstack(comm.allgather(np.asarray(a, float)))


X = gathered(shape.activation.reference)
Tg = shape.sheet.target_of(X)
Xm, Pm = gathered(metric_act.reference), gathered(metric_act.positions)
Pb = gathered(shape.activation.positions)
cells = np.vstack(comm.allgather(meshing.cell_vertices(shape.sheet.mesh).reshape(-1, 2)))
tri = cKDTree(X).query(cells)[1].reshape(-1, 3)
metric_on_X = Pm[cKDTree(Xm).query(X)[1]]
shapes = {f"metric-only design, activated from flat ({d_metric['branch']} branch)":
          analysis.align(metric_on_X, Tg, MPI.COMM_SELF),
          f"b̄ design, activated from flat ({d_shape['branch']} branch)":
          analysis.align(Pb, Tg, MPI.COMM_SELF)}
png = plotting.distance_to_target_png(out / "shape_twister.png", tri, Tg, shapes,
                                      title=f"twister τ = {tau:+g}, t = {t:g}")
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)
    (out / "shape_twister.json").write_text(json.dumps(summary, indent=1, default=str))
    print(f"wrote {png} and {out / 'shape_twister.json'}")
# -
