# # Fig 4: one director, a whole family of paraboloids
#
# Redraws Fig 4a, 4c and 4d of the paper (Secs 4–5.1) from `fem_morph.revolution`, plus a check
# panel in the spirit of Fig 4b (bottom): the surfaces rebuilt from each λ(r, τ) lie on their
# target paraboloids.
#
# This demo emphasizes:
# - Problem I: the closed-form director (eq. paraboloid director 1) and its r_max ≈ 1.76;
# - Problem II: the λ(r, τ) ODE (derived in `revolution`'s docstring; the printed
#   eq. DE flat to curved rev has a spurious factor 2) solved with three selection protocols;
# - annular solutions ε ≤ r ≤ r_max that are uniform at τ = 0 and τ = 1 and continuous in τ;
# - every λ(r, τ) checked by rebuilding its surface.
#
# ## Maths
# A flat disk with director angle α(r) from e_r, activated to λ(r, τ), has the metric
# (eq. polarMetric) ā_rr = λ²c² + λ^-2ν s², ā_rθ = −r(λ^-2ν − λ²)cs, ā_θθ = r²(λ²s² + λ^-2ν c²).
# It becomes the surface of revolution z_τ(ρ) when d ā_θθ/dr = 2rλ^(1−ν)/√(1 + z_τ'(√ā_θθ)²).
# At λ = Λ and z = aρ²/2 this gives α(r) (Fig 4a). At fixed α it is a first-order ODE for λ,
#
#   λ' = λ [−μ/W + (μ²s² + c²) + r(μ² − 1) c s α'] / (r(νc² − μ²s²)),   μ = λ^(1+ν),
#
# singular at r = 0, where only λ(0) ∈ {1, Λ} is tip-free. The protocols pick one solution per τ
# (Fig 4c): λ(0, τ) = 1; λ(r_max/4, τ) = (1−τ)(Λ+1)/2 + τΛ; the two joined at τ = 0.55; and
# (Fig 4d) λ(ε, τ) = (1 − τ) + τΛ on annuli.

# +
import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from fem_morph import revolution as rv  # noqa: E402

Lambda = 0.8  # Λ: the uniform activation the director is designed for
nu = 0.5  # ν: optothermal Poisson ratio (nematic LCE)
a = 1.0  # a: design paraboloid z = a ρ²/2
taus = np.linspace(0.0, 1.0, 11)  # τ: family z_τ = τ ρ²/2 (τ = a is the design member)
tau_switch = 0.55  # τ at which the piecewise protocol switches from centre to anchor
epsilons = (0.01, 0.05, 0.1)  # ε: inner radii of the annuli (Fig 4d)
n_r = 200  # radii per λ(r) curve
n_curves = 24  # integral curves drawn in Fig 4a
# -

# ## Problem I: the director and its integral curves (Fig 4a)
# An integral curve of n = cos α e_r + sin α e_θ obeys dθ/dr = tan α / r; it spirals into the
# defect (tan α(0) = Λ^-(1+ν)/2 ≠ 0) and becomes tangent to the circle r = r_max (α = π/2).

# +
def integral_curve(director, theta0, r_start=1e-3):
    # dθ/dr = tan α/r, written with s² = sin²α: tan α = √(s²/(1 − s²)); stop just inside r_max
    # (tan α ~ (r_max − r)^(-1/2) is integrable, the end point is plotted on the circle)
    def rhs(r, th):
        s2 = float(director.sin2(r))
        return [np.sqrt(s2 / max(1 - s2, 1e-300)) / r]
    r_end = director.r_max * (1 - 1e-9)
    sol = solve_ivp(rhs, (r_start, r_end), [theta0], rtol=1e-9, atol=1e-12, dense_output=True,
                    max_step=director.r_max / 200)
    r = np.concatenate([np.geomspace(r_start, 0.2 * r_end, 200), np.linspace(0.2 * r_end, r_end, 400)])
    th = sol.sol(r)[0]
    return r * np.cos(th), r * np.sin(th)


def main(out):
    os.makedirs(out, exist_ok=True)
    d = rv.paraboloid_director(Lambda, nu, a)
    r_max = d.r_max
    print(f"r_max(Λ={Lambda}, ν={nu}, a={a}) = {r_max:.12f}  (paper: ≈ 1.76)")

    fig, ax = plt.subplots(figsize=(5, 5))
    for th0 in np.linspace(0, 2 * np.pi, n_curves, endpoint=False):
        x, y = integral_curve(d, th0)
        ax.plot(x, y, lw=0.8, color="tab:blue")
    t = np.linspace(0, 2 * np.pi, 400)
    ax.plot(r_max * np.cos(t), r_max * np.sin(t), "k-", lw=1)
    ax.set_aspect("equal")
    ax.set_title(f"Fig 4a: director integral curves, Λ={Lambda}, ν={nu}, a={a}\n"
                 f"disk r ≤ r_max = {r_max:.4f}")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "fig4a_director.png"), dpi=130)
    plt.close(fig)
# -

# ## Problem II: three protocols (Fig 4c) and three annuli (Fig 4d)
# Each τ is one ODE solve; a breakdown (blow-up, collapse, singular denominator) would be
# reported, not hidden: the demo stops with the radius where it happened.

# +
    r_disk = np.linspace(0.0, r_max, n_r)
    family = rv.paraboloid_family
    protocols = {
        "λ(0, τ) = 1": rv.centre_protocol(1.0),
        "λ(r_max/4, τ) = (1−τ)(Λ+1)/2 + τΛ": rv.anchor_protocol(r_max / 4, Lambda),
        f"piecewise, switch at τ = {tau_switch}": rv.piecewise_protocol(r_max / 4, Lambda,
                                                                        tau_switch),
    }
    cmap = plt.get_cmap("viridis")
    worst = 0.0
    fig, axs = plt.subplots(1, 3, figsize=(13, 4), sharey=True)
    for ax, (label, prot) in zip(axs, protocols.items()):
        fam = rv.solve_family(d, family, taus, prot, r_disk, nu)
        if not fam.ok:
            raise SystemExit(f"{label}: {fam.summary()['breakdowns']}")
        for tau, sol in zip(taus, fam.solutions):
            ax.plot(r_disk, sol.lam, color=cmap(tau), lw=1.2)
            P = rv.rebuild_profile(d, sol.lam_at, r_disk, nu, dlam=sol.dlam_at)
            worst = max(worst, P.distance_to(lambda p: 0.5 * tau * p**2) if tau > 0 else 0)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("r")
    axs[0].set_ylabel("λ(r, τ)")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, 1))
    fig.colorbar(sm, ax=axs, label="τ", fraction=0.02)
    fig.suptitle(f"Fig 4c: λ(r, τ) tracking z_τ = τρ²/2 (Λ={Lambda}, ν={nu}), 0 ≤ r ≤ r_max")
    fig.savefig(os.path.join(out, "fig4c_protocols.png"), dpi=130)
    plt.close(fig)

    fig, axs = plt.subplots(1, 3, figsize=(13, 4), sharey=True)
    for ax, eps in zip(axs, epsilons):
        r_ann = np.linspace(eps, r_max, n_r)
        fam = rv.solve_family(d, family, taus, rv.annulus_protocol(eps, Lambda), r_ann, nu)
        if not fam.ok:
            raise SystemExit(f"ε = {eps}: {fam.summary()['breakdowns']}")
        for tau, sol in zip(taus, fam.solutions):
            ax.plot(r_ann, sol.lam, color=cmap(tau), lw=1.2)
            P = rv.rebuild_profile(d, sol.lam_at, r_ann, nu, dlam=sol.dlam_at)
            worst = max(worst, P.distance_to(lambda p: 0.5 * tau * p**2))
        ax.set_title(f"ε = {eps}: λ(ε, τ) = (1−τ) + τΛ", fontsize=10)
        ax.set_xlabel("r")
        ax.set_xlim(0, r_max)
    axs[0].set_ylabel("λ(r, τ)")
    fig.colorbar(sm, ax=axs, label="τ", fraction=0.02)
    fig.suptitle(f"Fig 4d: annular solutions ε ≤ r ≤ r_max (Λ={Lambda}, ν={nu})")
    fig.savefig(os.path.join(out, "fig4d_annuli.png"), dpi=130)
    plt.close(fig)
# -

# ## Check: rebuilt cross-sections (cf. Fig 4b bottom)
# ρ = √ā_θθ, z = ∫ √(ā_rr − ρ'² − ρ² varphi'²) dr for the piecewise protocol, against z_τ.

# +
    fig, ax = plt.subplots(figsize=(6, 4))
    prot = rv.piecewise_protocol(r_max / 4, Lambda, tau_switch)
    for tau in taus[::2]:
        ra, la = prot(tau)
        sol = rv.lambda_solution(d, family(tau), nu, ra, la, r_disk)
        P = rv.rebuild_profile(d, sol.lam_at, r_disk, nu, dlam=sol.dlam_at)
        for sgn in (1, -1):
            ax.plot(sgn * P.rho, P.z, color=cmap(tau), lw=2.5, alpha=0.6)
            rho = np.linspace(0, P.rho[-1], 100)
            ax.plot(sgn * rho, 0.5 * tau * rho**2, "k--", lw=0.7)
    ax.set_aspect("equal")
    ax.set_xlabel("ρ")
    ax.set_ylabel("z")
    ax.set_title("rebuilt surfaces (colour) on z_τ = τρ²/2 (dashed), piecewise protocol",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "fig4b_rebuilt_profiles.png"), dpi=130)
    plt.close(fig)
    print(f"max distance of a rebuilt surface (τ > 0) to its paraboloid: {worst:.2e}")
    print(f"wrote fig4a_director.png, fig4b_rebuilt_profiles.png, fig4c_protocols.png, "
          f"fig4d_annuli.png to {out}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="output/", help="directory for the PNGs (default output/)")
    main(p.parse_args().out)
# -
