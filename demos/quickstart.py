# # fem-morph quick start: an LCE disk, its cone, and the λ pattern that encodes it
#
# A disk of nematic LCE (ν = 1/2) with an azimuthal director n = e_θ (a +1 defect) activated
# at uniform λ = Λ takes the shape of a cone of semi-angle β = arcsin(Λ^(1+ν)) (paper Sec 1).
# This demo runs the inverse problem of Sec 6 on that cone: given the cone as a target mesh,
# the azimuthal director and ν, find flat positions u and a λ field minimising
#
#     Π = ∫ (W_s + W_r) dA,   W_s = tr(∇u∇uᵀ ā) + (J λ^(1−ν))⁻² − 3,   W_r = Γ(λ² + λ⁻² − 2),
#
# and checks that the answer is λ ≈ Λ on the unit disk, which is what built the cone. It
# writes, under the output folder:
#
# - `cone_target.png`: the target cone coloured by its height;
# - `cone_lambda_flat.png`: the solved λ(x, y) on the flat domain;
# - `cone_ws_flat.png`: the per-cell stretch mismatch W_s (log10);
# - `cone_inverse.xdmf` (ParaView) and `cone_summary.json`.
#
# This demo emphasizes
# - a target given as a triangle mesh in 3D, built by mapping a meshed disk;
# - the director evaluated at the unknown flat position;
# - the shared Newton-type minimiser and its convergence report.
#
# The other demos in `demos/` redraw the paper's figures one by one.

import argparse
import math
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import directors, inverse, io, plotting, targets

# ## Parameters (named once, with the paper's symbols)
Lambda = 0.85        # Λ, the activation that made the cone
nu = 0.5             # ν, nematic LCE
Gamma = 0.005        # Γ, the tie-breaking regularisation (paper: 0.005)
n_triangles = 18000  # mesh size, as in the paper's examples

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small mesh (for tests)")
args = parser.parse_args()
out = Path(args.out)
if args.quick:
    n_triangles = 2000
comm = MPI.COMM_WORLD

# ## The target: the cone of semi-angle β = arcsin Λ^(1+ν)
beta = math.asin(Lambda ** (1 + nu))
target = targets.cone(Lambda, nu, n_triangles=n_triangles, embed_center=False)
z_cells = target.mesh.geometry.x[
    target.mesh.geometry.dofmap.array.reshape(-1, 3)[: target.mesh.topology.index_map(2).size_local]
][:, :, 2].mean(axis=1)

# ## The inverse solve
t0 = time.perf_counter()
result = inverse.solve(target, directors.azimuthal(), nu, Gamma=Gamma)
wall = time.perf_counter() - t0

# ## Check: λ = Λ away from the tip (the bias there is O(Γ))
c = result.flat_centroids
far = np.hypot(c[:, 0], c[:, 1]) > 0.3
err = comm.allreduce(float(np.abs(result.lam_cells[far] - Lambda).max(initial=0.0)), op=MPI.MAX)

# ## Output
plotting.surface_png(out / "cone_target.png", target.mesh, z_cells, title=(
    f"target cone, beta = {math.degrees(beta):.2f} deg"), scalar_name="z")
flat = np.column_stack([result.flat_positions, np.zeros(len(result.flat_positions))])
plotting.surface_png(out / "cone_lambda_flat.png", target.mesh, result.lam_cells, positions=flat,
                     title="lambda(x, y) on the flat sheet", scalar_name="lambda", view="xy")
plotting.surface_png(out / "cone_ws_flat.png", target.mesh,
                     np.log10(np.maximum(result.ws_cells, 1e-12)), positions=flat,
                     title="log10 W_s on the flat sheet", scalar_name="log10 W_s", view="xy",
                     cmap="magma")
io.write_xdmf(out / "cone_inverse.xdmf", target.mesh,
              {"lambda": result.lam_cells, "W_s": result.ws_cells})
summary = {"Lambda": Lambda, "nu": nu, "Gamma": Gamma, "beta_deg": math.degrees(beta),
           "wall_time_s": wall, "max_abs_lambda_error_r_gt_0.3": err, **result.summary()}
io.write_json(out / "cone_summary.json", summary)
if comm.rank == 0:
    s = result.stats
    print(f"cone inverse solve: {s['n_cells']} cells, converged={result.converged} "
          f"({result.reason}), {result.iterations} iterations, {wall:.2f} s")
    print(f"  W_s < 0.01 in {100 * s['frac_ws_lt_1e-2']:.2f} % of cells, "
          f"< 0.001 in {100 * s['frac_ws_lt_1e-3']:.2f} %; λ in [{s['lam_min']:.4f}, "
          f"{s['lam_max']:.4f}]; max |λ − Λ| for r > 0.3: {err:.4f}")
    print(f"  wrote {out}/cone_target.png, cone_lambda_flat.png, cone_ws_flat.png, "
          "cone_inverse.xdmf, cone_summary.json")
if not result.converged:
    raise SystemExit(f"inverse solve did not converge: {result.reason}")
