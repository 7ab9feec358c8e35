# # Quick start: a flat disk with an azimuthal director activates into a cone
#
# The most canonical shape change of the paper (Sec 1, Fig 1b): an LCE disk with n = e_θ
# (a +1 defect), uniformly activated to λ = Λ, becomes a cone of semi-angle arcsin(Λ^(1+ν)).
#
# This demo emphasizes:
# - the bundled scene `cone_activation` run through `fem_morph.scenes` (`shell.activate`
#   inside: λ dialled from 1 to Λ along an adaptive path from a perturbed flat start, the flat
#   state being a saddle);
# - the discrete shell (Koiter's, the default): stretch ½ W_K(a, ā) plus bending ∝ t², the
#   second fundamental form b from a quadratic fitted per triangle (fem_morph/shell/);
# - the fitted semi-angle (`analysis.cone_angle`) against arcsin(Λ^(1+ν)), in the run's
#   `summary.json`;
# - intermediate states kept (`positions.npz`) and drawn (the path through shape space).
#
# ## Maths
# ā = λ² e_θ⊗e_θ + λ^(-2ν) e_r⊗e_r (eq. nematic metric): circles of radius r shrink to
# circumference 2πλr, radii grow to λ^(-ν) r, so the surface is a cone with
# sin β = λr/(λ^(-ν) r) = λ^(1+ν). The shell minimises
# Π/(μt) = ∫ {½ W_K(a, ā) + (t²/12) [tr(κ)² + tr(κ²)]} √det ā dA over P1 positions, with
# W_K = ½ [tr(ε)² + tr(ε²)], ε = ā⁻¹a − I, and κ = ā⁻¹b (docs/shell.md).

# The case is the bundled scene `cone_activation` (`fem-morph run cone_activation`); the demo
# runs it through `fem_morph.scenes` into `<out>/cone_activation/` (`activated.png`: the cone
# coloured by W; `positions.npz`: every material point at every kept state; `summary.json` →
# `results.activate.cone_angle_deg` against `cone_angle_theory_deg`) and draws from that
# folder, in `<out>/cone/`: `cone.png` (the cone on its axis, coloured by height),
# `cone_path.png` (cross sections along the path) and `cone.json`.

# +
import argparse
import json
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import analysis, plotting, scenes

scene_name = "cone_activation"
parser = argparse.ArgumentParser(description="Fig 1b: an azimuthal disk activates into a cone")
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small fast version (tests)")
args = parser.parse_args()
out = Path(args.out) / "cone"
overrides = ["domain.n_triangles=1000"] if args.quick else []  # the scene: 4000
scene = scenes.load(scenes.find(scene_name), overrides)
Lambda, nu, t = scene.material.Lambda, scene.material.nu, scene.activate.thickness
comm = MPI.COMM_WORLD
# -

# ## Activate
# λ(t) = 1 + t(Λ − 1), t ∈ [0, 1] followed adaptively; every state is kept.

# +
folder = Path(args.out) / scene_name
summary = scenes.run(scene, folder, comm=comm, verbosity=0, overwrite=True)
res = summary["results"]["activate"]
beta, beta_exact = res["cone_angle_deg"], res["cone_angle_theory_deg"]
if comm.rank == 0:
    print(f"converged: {res['converged']} ({res['reason']}); {res['n_steps']} steps, "
          f"{res['iterations']} Newton iterations, {res['time_s']:.1f} s")
    print(f"cone semi-angle {beta:.3f}° (theory arcsin(Λ^(1+ν)) = {beta_exact:.3f}°), "
          f"stretch fraction {res['stretch_energy'] / res['energy']:.2f}")
# -

# ## Pictures: the cone on its axis, and the path (cross sections), from `positions.npz`

# +
if comm.rank == 0:
    states = np.load(folder / "positions.npz")
    P = analysis.axis_frame(states["positions"][-1], comm=MPI.COMM_SELF)
    plotting.shape_png(out / "cone.png", P, states["cells"],
                       title=f"cone, Lambda = {Lambda}, nu = {nu}, t = {t}: beta = {beta:.2f} deg"
                       f" (theory {beta_exact:.2f})")
    curves = []
    for tt, pos in zip(states["t"][1:], states["positions"][1:]):
        Q = analysis.axis_frame(pos, comm=MPI.COMM_SELF)
        sel = np.abs(Q[:, 1]) < 0.03
        order = np.argsort(Q[sel, 0])
        curves.append((Q[sel, 0][order], Q[sel, 2][order], f"λ = {1 + tt * (Lambda - 1):.3f}"))
    plotting.line_plot(out / "cone_path.png", curves, xlabel="x", ylabel="z",
                       title="cross sections along the activation path")
    (out / "cone.json").write_text(json.dumps({
        "Lambda": Lambda, "nu": nu, "t": t, "beta_deg": beta, "beta_exact_deg": beta_exact,
        "run_folder": str(folder), **res}, indent=2, default=str))
# -
