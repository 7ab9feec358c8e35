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
# - the bundled scenes `fig4b_uniform` and `fig4b_patterned` run through `fem_morph.scenes`:
#   `revolution.paraboloid_director` (Problem I) and `revolution.solve_lambda` (Problem II)
#   with the regular-centre protocol λ(0, τ) = 1, finite on the whole disk for τ ∈ [0, 1],
#   and `shell.activate` with λ(|xy|, τ = t);
# - `analysis.paraboloid_fit` at every state, and cross sections against the fitted parabolas.
#
# ## Maths
# Director angle α(r) from e_r: sin²α = (1 − Λ^(2ν) q)/(1 − Λ^(2(1+ν))), q = ā_θθ/r² at λ = Λ
# (docs/revolution.md). A disk with α(r) and λ(r) becomes a surface of revolution z(ρ) when
# d ā_θθ/dr = 2rλ^(1−ν)/√(1 + z'(√ā_θθ)²) (★); at fixed α, for z_τ = τρ²/2, this is the ODE
# λ' = λ[−μ/W + (μ²s² + c²) + r(μ² − 1)cs α']/(r(νc² − μ²s²)), μ = λ^(1+ν), singular at r = 0,
# where λ(0) = 1 is a regular (tip-free) centre value. Uniform λ ≠ 1, Λ: the defect has the
# concentrated curvature 2π(1 − Q₀/λ^(1−ν)) ≠ 0, a tip. The shell (Koiter's,
# fem_morph/shell/): Π/(μt) = ∫ {½ W_K(a, ā) + (t²/12) [tr(κ)² + tr(κ²)]} √det ā dA, κ = ā⁻¹b.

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
    revolution as rv,  # noqa: E402
    scenes,
)

band = 0.05  # half-width of the strip through the apex drawn as the cross section
parser = argparse.ArgumentParser(description="Fig 4b: uniform vs patterned activation")
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small fast version (tests)")
args = parser.parse_args()
out = Path(args.out) / "fig4b"
overrides = ["domain.embed_center=true"]  # a node at the defect
if args.quick:
    overrides.append("domain.n_triangles=700")  # the scenes: 3000
comm = MPI.COMM_WORLD
# -

# ## The two scenes: the same director, uniform λ (top) and patterned λ(r, τ) (bottom)
# `fig4b_uniform`: the director of eq. paraboloid director 1 (Λ = 0.8, ν = ½, a = 1) on the
# disk r < r_max, λ dialled 1 → Λ; `fig4b_patterned`: the same sheet with `[activate] lam =
# "revolution"`, λ(r, τ) of Problem II with the regular centre λ(0, τ) = 1 (`[revolution]
# protocol = "centre"`), solved for every τ the path asks for and interpolated in r. Both keep
# the states at t = 0.25, 0.5, 0.75, 1 (`positions.npz`).

# +
names = {"uniform": "fig4b_uniform", "patterned": "fig4b_patterned"}
loaded = {k: scenes.load(scenes.find(n), overrides) for k, n in names.items()}
sc = loaded["uniform"]
Lambda, nu, t = sc.material.Lambda, sc.material.nu, sc.activate.thickness
a = sc.director.params["a"]  # a: design paraboloid z = a ρ²/2 (reached at λ ≡ Λ)
t_values = sc.activate.t_values  # path parameter of the kept states (λ or τ)
r_max = rv.paraboloid_director(Lambda, nu, a).r_max
if comm.rank == 0:
    print(f"paraboloid director: r_max = {r_max:.4f}")
summaries = {k: scenes.run(scene, Path(args.out) / names[k], comm=comm, verbosity=0,
                           overwrite=True)["results"]["activate"] for k, scene in loaded.items()}
# -

# ## The paraboloid fitted to every kept state (`analysis.paraboloid_fit`)

# +
rows = {}
if comm.rank == 0:
    for name, res in summaries.items():
        print(f"{name}: converged={res['converged']} ({res['reason']}), {res['n_steps']} "
              f"steps, {res['iterations']} Newton iterations, {res['time_s']:.1f} s")
        run = np.load(Path(args.out) / names[name] / "positions.npz")
        rows[name] = []
        for tt, pos in zip(run["t"][1:], run["positions"][1:]):
            if not any(abs(tt - s) < 1e-12 for s in t_values):
                continue  # an intermediate step of a cut-back
            fit = analysis.paraboloid_fit(pos, MPI.COMM_SELF)
            row = {"t": float(tt), "a_fit": fit.params["a"], "rms": fit.rms, "max": fit.max,
                   "fit": fit, "pos": pos}
            if name == "uniform":
                row["lam"] = 1 + tt * (Lambda - 1)
                label = f"λ = {row['lam']:.3f}"
            else:
                row["tau"] = float(tt)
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
    out.mkdir(parents=True, exist_ok=True)
    fig, axs = plt.subplots(2, len(t_values), figsize=(3.2 * len(t_values), 4.0), sharex=True,
                            sharey=True)
    for i, name in enumerate(("uniform", "patterned")):
        for j, row in enumerate(rows[name]):
            ax = axs[i, j]
            Q = fit_frame(row["pos"], row["fit"])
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
        "Lambda": Lambda, "nu": nu, "a": a, "t": t, "r_max": r_max,
        **{name: {"rows": [{k: v for k, v in r.items() if k not in ("fit", "pos")}
                           for r in rows[name]], "run_folder": str(Path(args.out) / names[name]),
                  **summaries[name]} for name in summaries}},
        indent=2, default=float))
    print(f"wrote {out}")
# -
