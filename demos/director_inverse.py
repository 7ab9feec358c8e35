# # The director inverse: which director makes a paraboloid at a fixed activation?
#
# The λ-inverse (Sec 6) fixes the director and solves for λ. Here λ ≡ Λ is fixed and the
# director is the unknown (the "n-inverse problem" of Sec 8): flat positions u and a director
# field on the target minimise ∫ W_s + Γ|∇ψ|² dA. The target is the paraboloid z = ρ²/2 of
# Sec 5, for which the axisymmetric answer is known in closed form (eq. paraboloid director 1),
# so the demo ends by comparing the two.
#
# This demo emphasizes:
# - `inverse.solve_director`: λ a number, the director ψ per target cell the output;
# - the pin: the outer boundary of the flat sheet is held on the circle r_cap, which selects
#   the axisymmetric solution among the many exact ones (an annulus avoids the spiral defect);
# - the picture of ψ on the flat sheet, and α(r) = ψ − θ against the closed form.
#
# The bundled scene `director_cone` runs the same solve on the cone (`[inverse] unknown =
# "director"`); this paraboloid, pinned on a circle of another radius than its own, is a case
# of its own.
#
# ## Maths
# ā = ½(λ² + λ^(−2ν)) I + ½(λ² − λ^(−2ν)) [[cos 2ψ, sin 2ψ], [sin 2ψ, −cos 2ψ]]: the unknown is
# the double angle q = (cos 2ψ, sin 2ψ), so ψ and ψ + π are one director. At λ = Λ the closed
# form is sin²α = (1 − Λ^(2ν) q(r))/(1 − Λ^(2+2ν)), q = ā_θθ/r², and ρ(r) = r √q(r).

# +
import argparse
import json
import math
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import inverse, meshing, plotting, revolution, targets

Lambda = 0.8  # Λ: the fixed activation
nu = 0.5  # ν: nematic LCE
a = 1.0  # paraboloid z = a ρ²/2
Gamma = 5e-4  # Γ: weight of the director's smoothness Γ|∇ψ|²
n_triangles = 3000  # mesh size (quick: 1500)
# -

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small fast version (tests)")
args = parser.parse_args()
out = Path(args.out) / "director_inverse"
if args.quick:
    n_triangles = 1500
comm = MPI.COMM_WORLD

# ## The target: a paraboloid annulus, and the flat radius it comes from
# The closed-form design covers r ≤ r_max; half of it, r ≤ r_cap, maps to ρ ≤ ρ_cap.

# +
design = revolution.paraboloid_director(Lambda, nu, a)
r_cap = 0.5 * design.r_max
s2 = float(design.sin2(r_cap))  # ā_θθ = r²(Λ² sin²α + Λ^(−2ν) cos²α) (eq. nematic metric)
rho_cap = r_cap * math.sqrt(Lambda**2 * s2 + Lambda ** (-2 * nu) * (1 - s2))
target = targets.paraboloid(a, rho_cap, n_triangles=n_triangles, hole=0.2 * rho_cap)
# -

# ## Solve: λ ≡ Λ fixed, the flat outer boundary pinned on the circle r_cap

# +
res = inverse.solve_director(target, Lambda, nu, Gamma=Gamma, pin=meshing.Disk(r_cap))
if comm.rank == 0:
    print(f"converged: {res.converged}, solved: {res.solved} ({res.reason}); "
          f"{res.iterations} iterations, {res.time:.1f} s")
    print(f"W_s < 1e-2 in {100 * res.stats['frac_ws_lt_1e-2']:.2f} % of "
          f"{res.stats['n_cells']} cells")
# -

# ## Compare α(r) = ψ − θ with the closed form (either branch ±α: the mirror design)

# +
c = res.flat_centroids
r = np.hypot(c[:, 0], c[:, 1])
alpha = np.angle(np.exp(2j * (res.psi_cells - np.arctan2(c[:, 1], c[:, 0])))) / 2
r_all = np.concatenate(comm.allgather(r))
alpha_all = np.concatenate(comm.allgather(alpha))
sign = 1.0 if np.mean(alpha_all) > 0 else -1.0
exact = sign * design.alpha(np.minimum(r_all, design.r_max))
err = np.abs(np.angle(np.exp(2j * (alpha_all - exact))) / 2)
edges = np.linspace(r_all.min(), r_all.max(), 13)
mid = 0.5 * (edges[1:] + edges[:-1])
binned = [alpha_all[(r_all >= lo) & (r_all < hi)].mean() for lo, hi in zip(edges[:-1], edges[1:])]
if comm.rank == 0:
    print(f"|α − α_exact|: mean {err.mean():.4f} rad, 90th percentile {np.percentile(err, 90):.4f}")
# -

# ## Pictures: the target, W_s and ψ on the flat sheet (`plotting.inverse_pngs`; ψ in a cyclic
# ## colour map: ψ and ψ ± π are one director), and α(r)

# +
plotting.inverse_pngs(res, out, target.mesh, prefix="director_", title=lambda what: (
    f"director inverse, paraboloid a = {a}, Lambda = {Lambda}, nu = {nu}: {what}"))
rr = np.linspace(r_all.min(), r_all.max(), 200)
plotting.line_plot(out / "director_alpha_r.png",
                   [(mid, np.array(binned), "director inverse (ring means)"),
                    (rr, sign * design.alpha(rr), "closed form, eq. paraboloid director 1")],
                   xlabel="flat radius r", ylabel="alpha = psi - theta (rad)",
                   title="director angle from e_r")
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)
    (out / "director_inverse.json").write_text(json.dumps({
        "Lambda": Lambda, "nu": nu, "a": a, "Gamma": Gamma, "r_cap": r_cap, "rho_cap": rho_cap,
        "alpha_err_mean": float(err.mean()), "alpha_err_p90": float(np.percentile(err, 90)),
        **{k: v for k, v in res.summary().items() if k != "minimiser"}}, indent=2, default=str))
# -
