# # Fig 4b: the paraboloid director, uniform λ (tips) against patterned λ(r, τ) (paraboloids)
#
# One director (Sec 4, eq. paraboloid director 1, Λ = 0.8, ν = ½, a = 1) on the disk
# r ≤ r_max ≈ 1.76, activated two ways (Sec 5, Fig 4b):
# - top: uniform λ dialled from 1 to Λ. Only λ = Λ gives the paraboloid z = ρ²/2; in between,
#   the +1 defect makes a sharp tip and even the best-fitting parabola is off;
# - bottom: the patterned λ(r, τ) of Problem II (eq. DE flat to curved rev) that encodes the
#   paraboloid z = τρ²/2 at each τ, dialled τ = 0 → 1: the fitted a follows τ.
#
# This demo emphasizes:
# - `revolution.paraboloid_director` (Problem I) and `revolution.solve_lambda` (Problem II)
#   with the regular-centre protocol λ(0, τ) = 1, finite on the whole disk for τ ∈ [0, 1];
# - `shell.activate` with `lam_path(t, xy)` = λ(|xy|, τ = t);
# - `analysis.paraboloid_fit` at every state, and cross sections against the fitted parabolas.
#
# ## Maths
# Director angle α(r) from e_r: sin²α = (1 − Λ^(2ν) q)/(1 − Λ^(2(1+ν))), q = ā_θθ/r² at λ = Λ
# (docs/revolution.md). A disk with α(r) and λ(r) becomes a surface of revolution z(ρ) when
# d ā_θθ/dr = 2rλ^(1−ν)/√(1 + z'(√ā_θθ)²) (★); at fixed α, for z_τ = τρ²/2, this is the ODE
# λ' = λ[−μ/W + (μ²s² + c²) + r(μ² − 1)cs α']/(r(νc² − μ²s²)), μ = λ^(1+ν), singular at r = 0,
# where λ(0) = 1 is a regular (tip-free) centre value. Uniform λ ≠ 1, Λ: the defect has the
# concentrated curvature 2π(1 − Q₀/λ^(1−ν)) ≠ 0, a tip. The shell (shell.py):
# Π/(μt) = ∫ ½ W(a, ā) dA + (2/9) t² Σ_e |n⁺ − n⁻|²|e|/d_e.

# +
import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpi4py import MPI  # noqa: E402

from fem_morph import (  # noqa: E402
    analysis,
    meshing,
    revolution as rv,  # noqa: E402
    shell,
)

Lambda = 0.8  # Λ: the uniform activation the director is designed for
nu = 0.5  # ν: optothermal Poisson ratio (nematic LCE)
a = 1.0  # a: design paraboloid z = a ρ²/2 (reached at λ ≡ Λ)
t = 0.01  # t: sheet thickness
rim = 1 - 1e-9  # flat disk radius as a fraction of r_max (the director is undefined beyond)
lam_centre = 1.0  # λ(0, τ): the regular centre value selecting λ(r, τ) (Fig 4c left)
t_values = [0.25, 0.5, 0.75, 1.0]  # path parameter of the kept states (λ or τ)
n_triangles = 3000  # mesh size (quick: 700)
n_r = 400  # radii of each λ(r, τ) profile (interpolated to the cell centroids)
band = 0.05  # half-width of the strip through the apex drawn as the cross section
# -

parser = argparse.ArgumentParser(description="Fig 4b: uniform vs patterned activation")
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small fast version (tests)")
args = parser.parse_args()
out = Path(args.out) / "fig4b"
if args.quick:
    n_triangles = 700
comm = MPI.COMM_WORLD
out.mkdir(parents=True, exist_ok=True)

director = rv.paraboloid_director(Lambda, nu, a)
r_disk = rim * director.r_max
mesh = meshing.disk(r_disk, n_triangles=n_triangles)
print(f"paraboloid director: r_max = {director.r_max:.4f}; {mesh.topology.index_map(2).size_global}"
      " triangles")

# ## λ(r, τ): Problem II with λ(0, τ) = 1
# Solved on demand for every τ the path asks for (a few ms each) and interpolated in r.

# +
r_grid = np.linspace(0, director.r_max, n_r)
lam_path = rv.lambda_path(director, nu, rv.centre_protocol(lam_centre), r_grid)

for tau in t_values:
    lp = lam_path(tau, np.column_stack([r_grid, 0 * r_grid]))
    print(f"  τ = {tau:.2f}: λ(r) ∈ [{lp.min():.4f}, {lp.max():.4f}]")
# -

# ## Activate: uniform λ (top) and patterned λ(r, τ) (bottom)

# +
runs = {
    "uniform": shell.activate(mesh, director.director(), nu, Lambda, t, keep_states=True,
                              t_values=t_values),
    "patterned": shell.activate(mesh, director.director(), nu, lambda xy: lam_path(1.0, xy), t,
                                lam_path=lam_path, keep_states=True, t_values=t_values),
}
rows = {}
for name, res in runs.items():
    print(f"{name}: converged={res.converged} ({res.reason}), {len(res.steps)} steps, "
          f"{res.iterations} Newton iterations, {res.time:.1f} s")
    rows[name] = []
    for tt, pos in res.states[1:]:
        if not any(abs(tt - s) < 1e-12 for s in t_values):
            continue  # an intermediate step of a cut-back
        fit = analysis.paraboloid_fit(pos, comm)
        row = {"t": tt, "a_fit": fit.params["a"], "rms": fit.rms, "max": fit.max,
               "fit": fit, "pos": pos}
        if name == "uniform":
            row["lam"] = 1 + tt * (Lambda - 1)
            label = f"λ = {row['lam']:.3f}"
        else:
            row["tau"] = tt
            label = f"τ = {tt:.2f} (a target {tt:.2f})"
        rows[name].append(row)
        print(f"  {label}: fitted a = {row['a_fit']:.4f}, RMS residual {fit.rms:.2e}, "
              f"max {fit.max:.2e}")
# -

# ## Cross sections (Fig 4b): the strip |y'| < band through the fitted apex, in the fitted
# parabola's frame (apex at 0, axis along z), against z = a_fit ρ²/2 (and the target τρ²/2)


# +
def fit_frame(P, fit):
    e = fit.params["axis"]
    u = np.cross(e, [1.0, 0, 0] if abs(e[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = P - fit.params["apex"]
    Q = np.column_stack([v @ u, v @ np.cross(e, u), v @ e])
    return Q if np.mean(Q[:, 2]) >= 0 else Q * [1, -1, -1]


if comm.rank == 0:
    fig, axs = plt.subplots(2, len(t_values), figsize=(3.2 * len(t_values), 4.0), sharex=True,
                            sharey=True)
    for i, name in enumerate(("uniform", "patterned")):
        for j, row in enumerate(rows[name]):
            ax = axs[i, j]
            Q = fit_frame(analysis._all(row["pos"], comm), row["fit"])
            sel = np.abs(Q[:, 1]) < band
            order = np.argsort(Q[sel, 0])
            x = np.linspace(Q[sel, 0].min(), Q[sel, 0].max(), 200)
            ax.plot(x, row["a_fit"] * x**2 / 2, "C0-", lw=2.5, label="best-fit parabola")
            if name == "patterned":
                ax.plot(x, row["tau"] * x**2 / 2, "k:", lw=1, label="target τρ²/2")
            ax.plot(Q[sel, 0][order], Q[sel, 2][order], "-", color="#e0b000", lw=1.3,
                    label="shell")
            ax.set_title((f"λ = {row['lam']:.2f}" if name == "uniform" else
                          f"τ = {row['tau']:.2f}") + f": a = {row['a_fit']:.3f}", fontsize=9)
            ax.set_aspect("equal")
        axs[i, 0].set_ylabel(f"{name} λ\nz")
    axs[0, 0].legend(fontsize=7, loc="upper center")
    axs[1, 0].legend(fontsize=7, loc="upper center")
    fig.suptitle("Fig 4b: uniform activation (top, tips) vs patterned λ(r, τ) (bottom)")
    fig.tight_layout()
    fig.savefig(out / "fig4b_cross_sections.png", dpi=110)
    plt.close(fig)

    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
    u, p = rows["uniform"], rows["patterned"]
    axs[0].plot([r["t"] for r in u], [r["rms"] for r in u], "o-", label="uniform λ (x = t)")
    axs[0].plot([r["t"] for r in p], [r["rms"] for r in p], "s-", label="patterned (x = τ)")
    axs[0].set(xlabel="path parameter", ylabel="RMS residual of the parabola fit",
               yscale="log", title="fit quality")
    axs[0].legend()
    axs[1].plot([0, 1], [0, 1], "k:", label="a = τ")
    axs[1].plot([r["t"] for r in p], [r["a_fit"] for r in p], "s-", label="patterned, fitted a")
    axs[1].set(xlabel="τ", ylabel="fitted a", title="patterned λ(r, τ) tracks z = τρ²/2")
    axs[1].legend()
    fig.tight_layout()
    fig.savefig(out / "fig4b_fits.png", dpi=110)
    plt.close(fig)
    (out / "fig4b.json").write_text(json.dumps({
        "Lambda": Lambda, "nu": nu, "a": a, "t": t, "r_max": director.r_max,
        "n_cells": runs["uniform"].shell.n_cells_global,
        **{name: {"rows": [{k: v for k, v in r.items() if k not in ("fit", "pos")}
                           for r in rows[name]], **runs[name].summary()} for name in runs}},
        indent=2, default=float))
    print(f"wrote {out}")
# -
