# # Fig 5: from one paraboloid to another, curved → curved
#
# Redraws Fig 5a–b of the paper (Sec 5.2) from `fem_morph.revolution`: a sheet made as the
# paraboloid z_i = a_i ρ²/2 is programmed to become z_f = a_f ρ²/2 at uniform λ = Λ, and then
# driven through the family z_τ = τρ²/2, a_i ≤ τ ≤ a_f, by a spatiotemporal λ(r, τ).
#
# This demo emphasizes:
# - geodesic polar coordinates (r, θ) on the initial surface, r(ρ_i) = ∫ √(1 + z_i'²) dρ;
# - the spiral director of eq. paraboloid_director_ctoc and its r_max (infinite for strong Λ:
#   Λ = 0.75 here would need r_max = ∞, so the panels use Λ = 0.8, 0.85, 0.9);
# - the λ ODE on a curved sheet (eq. DE curved to curved rev, without its spurious factor 2);
# - the azimuthal director needs an inhomogeneous λ even at τ = a_f (Fig 5b).
#
# ## Maths
# On the initial surface the activated metric is ā_rr = λ²c² + λ^-2ν s², ā_rθ = −ρ_i(λ^-2ν −
# λ²)cs, ā_θθ = ρ_i²(λ²s² + λ^-2ν c²), and the target z_τ is reached when
#
#   d ā_θθ/dr = 2 ρ_i λ^(1−ν) / √(1 + z_τ'(√ā_θθ)²),
#
# which at λ = Λ, z_τ = z_f gives the director, and at fixed α gives
#
#   λ' = λ [−μ/W + ρ_i'(μ²s² + c²) + ρ_i(μ² − 1) c s α'] / (ρ_i(νc² − μ²s²)),  μ = λ^(1+ν).
#
# λ(ε, τ) interpolates linearly from 1 (τ = a_i) to Λ (τ = a_f) at ε = 0.01.

# +
import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fem_morph import revolution as rv  # noqa: E402

a_i = 0.5  # a_i: initial paraboloid z_i = a_i ρ_i²/2 (the sheet as made)
a_f = 1.0  # a_f: final paraboloid reached at uniform λ = Λ
Lambdas = (0.8, 0.85, 0.9)  # Λ: design activations, strongest to mildest (left to right)
nu = 0.5  # ν: optothermal Poisson ratio
epsilon = 0.01  # ε: inner radius where λ(ε, τ) is prescribed
taus = np.linspace(a_i, a_f, 11)  # τ: family z_τ = τ ρ²/2
n_r = 200  # radii per curve
# -

# ## Solve and plot
# Panel row (a): the spiral director designed for a_i → a_f; row (b): the azimuthal director on
# the same initial surface, plotted to the same r_max (it could extend further).

# +
def main(out):
    os.makedirs(out, exist_ok=True)
    z_i_prime = lambda rho: a_i * np.asarray(rho, float)  # noqa: E731
    cmap = plt.get_cmap("plasma")
    norm = plt.Normalize(a_i, a_f)
    fig, axs = plt.subplots(2, len(Lambdas), figsize=(13, 7.5), sharey="row",
                            constrained_layout=True)
    worst = 0.0
    for j, Lambda in enumerate(Lambdas):
        spiral = rv.paraboloid_to_paraboloid_director(Lambda, nu, a_i, a_f)
        r_max = spiral.r_max
        print(f"Λ = {Lambda}: r_max = {r_max:.6f} (geodesic radius on z_i), "
              f"ρ_i(r_max) = {spiral.params['rho_i_max']:.6f}")
        azim = rv.azimuthal_director(r_max, initial=spiral.initial)
        r = np.linspace(epsilon, r_max, n_r)
        prot = rv.annulus_protocol(epsilon, Lambda, a_i, a_f)
        for row, d in enumerate((spiral, azim)):
            fam = rv.solve_family(d, rv.paraboloid_family, taus, prot, r, nu, z_i_prime)
            if not fam.ok:
                raise SystemExit(f"Λ = {Lambda}, {d.name}: {fam.summary()['breakdowns']}")
            ax = axs[row, j]
            for tau, sol in zip(taus, fam.solutions):
                ax.plot(r, sol.lam, color=cmap(norm(tau)), lw=1.2)
                P = rv.rebuild_profile(d, sol.lam_at, r, nu, dlam=sol.dlam_at)
                worst = max(worst, P.distance_to(lambda p: 0.5 * tau * p**2))
            ax.set_title(f"({'ab'[row]}) {'spiral' if row == 0 else 'azimuthal'} director, "
                         f"Λ = {Lambda}", fontsize=10)
            ax.set_xlabel("geodesic radius r on z_i")
            ax.set_xlim(0, r_max)
    for row in range(2):
        axs[row, 0].set_ylabel("λ(r, τ)")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=norm)
    fig.colorbar(sm, ax=axs, label="τ", fraction=0.02)
    fig.suptitle(f"Fig 5: λ(r, τ) tracking z_τ = τρ²/2 from a_i = {a_i} to a_f = {a_f} "
                 f"(ν = {nu}, ε = {epsilon}, ε ≤ r ≤ r_max)")
    fig.savefig(os.path.join(out, "fig5_curved_to_curved.png"), dpi=130)
    plt.close(fig)
    print(f"max distance of a rebuilt surface to its paraboloid: {worst:.2e}")
    print(f"wrote fig5_curved_to_curved.png to {out}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="output/", help="directory for the PNGs (default output/)")
    main(p.parse_args().out)
# -
