# # fem-morph quick start: an LCE disk, its cone, and the λ pattern that encodes it
#
# A disk of nematic LCE (ν = 1/2) with an azimuthal director n = e_θ (a +1 defect) activated
# at uniform λ = Λ takes the shape of a cone of semi-angle β = arcsin(Λ^(1+ν)) (paper Sec 1).
# This demo runs the λ-inverse problem of Sec 6 on that cone: given the cone as a target mesh,
# the azimuthal director and ν, find flat positions u and a λ field minimising
#
#     Π = ∫ (W_s + W_r) dA,
#     W_s = tr(F G⁻¹ Fᵀ R_ψ B² R_ψᵀ) + (J λ^(1−ν))⁻² − 3       (eq. W_s),
#     W_r = Γ(λ² + λ⁻² − 2)                                   (eq. regularization_energy_density),
#
# (W_s is the neo-Hookean membrane energy of eq. neohookean_membrane evaluated on the mismatch
# between the target's metric G and the nematic metric of eq. nematic metric), and checks that
# the answer is λ ≈ Λ on the unit disk, which is what built the cone.
#
# The case is the bundled scene `quickstart_cone` (`fem-morph run quickstart_cone` runs the
# same thing); the demo loads it, runs it through `fem_morph.scenes` and reads its run folder
# `<out>/quickstart_cone/`:
#
# - `target.png`: the target cone coloured by its height;
# - `lambda_flat.png`: the solved λ(x, y) on the flat domain;
# - `ws_flat.png`: the per-cell stretch mismatch W_s (log10);
# - `target.xdmf`, `flat.xdmf` (ParaView), `lambda_grid.csv` / `.png`, `summary.json`;
#
# and `<out>/cone_summary.json`: the scene's inverse summary with the λ − Λ check below.
#
# This demo emphasizes
# - a scene as the one description of a case: the demo only overrides the mesh size;
# - a target given as a triangle mesh in 3D, built by mapping a meshed disk;
# - the director evaluated at the unknown flat position;
# - the shared Newton-type minimiser and its convergence report (`summary.json`).
#
# The other demos in `demos/` redraw the paper's figures one by one.

import argparse
import math
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import io, scenes

# ## The scene and its parameters (the paper's symbols)
scene_name = "quickstart_cone"
parser = argparse.ArgumentParser(description="Sec 6 quick start: the λ-inverse of the cone")
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small mesh (for tests)")
args = parser.parse_args()
out = Path(args.out)
overrides = ["domain.n_triangles=2000"] if args.quick else []
scene = scenes.load(scenes.find(scene_name), overrides)
Lambda, nu, Gamma = scene.material.Lambda, scene.material.nu, scene.material.Gamma
beta = math.asin(Lambda ** (1 + nu))  # the cone's semi-angle, β = arcsin Λ^(1+ν)
comm = MPI.COMM_WORLD

# ## The inverse solve (the scene's chain: build the cone, solve, write the pictures)
folder = out / scene_name
summary = scenes.run(scene, folder, comm=comm, verbosity=0, overwrite=True)
result = summary["results"]["inverse"]

# ## Check: λ = Λ away from the tip (the bias there is O(Γ)), on the run's λ grid
grid = np.loadtxt(folder / "lambda_grid.csv", delimiter=",", skiprows=1)
far = (np.hypot(grid[:, 0], grid[:, 1]) > 0.3) & np.isfinite(grid[:, 2])
err = float(np.abs(grid[far, 2] - Lambda).max(initial=0.0))

io.write_json(out / "cone_summary.json", {
    "Lambda": Lambda, "nu": nu, "Gamma": Gamma, "beta_deg": math.degrees(beta),
    "wall_time_s": summary["timings_s"].get("inverse"), "run_folder": str(folder),
    "max_abs_lambda_error_r_gt_0.3": err, **result}, comm)
if comm.rank == 0:
    print(f"cone inverse solve: {result['n_cells']} cells, converged={result['converged']} "
          f"({result['reason']}), {result['iterations']} iterations")
    s = result["stats"]
    print(f"  W_s < 0.01 in {100 * s['frac_ws_lt_1e-2']:.2f} % of cells, "
          f"< 0.001 in {100 * s['frac_ws_lt_1e-3']:.2f} %; λ in "
          f"[{s['lam_min']:.4f}, {s['lam_max']:.4f}]; max |λ − Λ| for r > 0.3: "
          f"{err:.4f}")
    print(f"  wrote {folder}/target.png, lambda_flat.png, ws_flat.png, target.xdmf, "
          f"flat.xdmf, summary.json and {out}/cone_summary.json")
if not result["converged"]:
    raise SystemExit(f"inverse solve did not converge: {result['reason']}")
