# # Quick start: a flat disk with an azimuthal director activates into a cone
#
# The most canonical shape change of the paper (Sec 1, Fig 1b): an LCE disk with n = e_θ
# (a +1 defect), uniformly activated to λ = Λ, becomes a cone of semi-angle arcsin(Λ^(1+ν)).
#
# This demo emphasizes:
# - `shell.activate`: λ dialled from 1 to Λ along an adaptive path from a perturbed flat
#   start (the flat state is a saddle);
# - the discrete shell: neo-Hookean stretch ½W(a, ā) plus hinge bending ∝ t² (see shell.py);
# - `analysis.cone_angle`: the fitted semi-angle against arcsin(Λ^(1+ν));
# - intermediate states kept and drawn (the path through shape space).
#
# ## Maths
# ā = λ² e_θ⊗e_θ + λ^(-2ν) e_r⊗e_r (eq. nematic metric): circles of radius r shrink to
# circumference 2πλr, radii grow to λ^(-ν) r, so the surface is a cone with
# sin β = λr/(λ^(-ν) r) = λ^(1+ν). The shell minimises
# Π/(μt) = ∫ ½ W(a, ā) dA + (2/9) t² Σ_e |n⁺ − n⁻|²|e|/d_e over P1 positions.

# +
import argparse
import json
import math
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import analysis, directors, meshing, plotting, shell
from fem_morph.revolution import cone_angle

Lambda = 0.85  # Λ: final activation (λ dialled 1 → Λ)
nu = 0.5  # ν: optothermal Poisson ratio (nematic LCE)
t = 0.01  # t: sheet thickness (disk radius 1)
R = 1.0  # disk radius
n_triangles = 4000  # mesh size (quick: 1000)
# -

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small fast version (tests)")
args = parser.parse_args()
out = Path(args.out) / "cone"
if args.quick:
    n_triangles = 1000
comm = MPI.COMM_WORLD

# ## Activate
# λ(t) = 1 + t(Λ − 1), t ∈ [0, 1] followed adaptively; every state is kept.

# +
mesh = meshing.disk(R, n_triangles=n_triangles)
res = shell.activate(mesh, directors.azimuthal(), nu, Lambda, t, keep_states=True)
beta = analysis.cone_angle(res.positions, comm)
beta_exact = float(cone_angle(Lambda, nu))
if comm.rank == 0:
    print(f"converged: {res.converged} ({res.reason}); {len(res.steps)} steps, "
          f"{res.iterations} Newton iterations, {res.time:.1f} s")
    print(f"cone semi-angle {math.degrees(beta):.3f}° (theory arcsin(Λ^(1+ν)) = "
          f"{math.degrees(beta_exact):.3f}°), stretch fraction {res.stretch_fraction:.2f}")
# -

# ## Pictures: the cone coloured by W (stretch density), and the path (cross sections)

# +
sh = res.shell
P = analysis.axis_frame(sh.geometry_positions(), comm=MPI.COMM_SELF)
plotting.surface_png(out / "cone.png", mesh, sh.cell_stretch(), positions=P,
                     title=f"cone, Lambda = {Lambda}, nu = {nu}, t = {t}: beta = {math.degrees(beta):.2f} deg"
                     f" (theory {math.degrees(beta_exact):.2f})", scalar_name="W")
curves = []
for tt, pos in res.states[1:]:
    Q = analysis.axis_frame(pos, comm=comm)
    Qa = np.vstack(comm.allgather(Q))
    x = Qa[:, 0]
    sel = np.abs(Qa[:, 1]) < 0.03
    order = np.argsort(x[sel])
    lam_t = 1 + tt * (Lambda - 1)
    curves.append((x[sel][order], Qa[sel, 2][order], f"λ = {lam_t:.3f}"))
plotting.line_plot(out / "cone_path.png", curves, xlabel="x", ylabel="z",
                   title="cross sections along the activation path")
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)
    (out / "cone.json").write_text(json.dumps({
        "Lambda": Lambda, "nu": nu, "t": t, "n_cells": sh.n_cells_global,
        "beta_deg": math.degrees(beta), "beta_exact_deg": math.degrees(beta_exact),
        **res.summary()}, indent=2))
# -
