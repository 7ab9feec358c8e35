# # Fig 2b: two directors that activate to patches of the same sphere
#
# Two LCE sheets, both programmed (at uniform λ = Λ) with the metric of a sphere of radius R
# (Sec 2, Fig 2b): a circularly symmetric +1 defect design, and a smooth design that varies
# along x only. Dialling λ from 1 to Λ, the defect design passes through *spindles* with a
# sharp tip, the smooth one through smooth spherical patches.
#
# This demo emphasizes:
# - the encoded curvature of ā, computed before any simulation (`curvature.mesh_K`, Regge
#   angle deficits of the programmed edge lengths), drawn as heat maps on the flat sheet;
# - the two spherical designs: Problem I for a sphere (`curvature.sphere_defect_director`)
#   and ψ = arcsin(x/x_max) (`curvature.sphere_smooth_director`);
# - the λ-dependence: smooth K(λ) = (λ^(2ν) − λ^(-2))/(Λ^(2ν) − Λ^(-2)) / R² for both,
#   plus, at the defect, a tip of concentrated curvature Ω(λ) = 2π(1 − Q₀/λ^(1−ν)) that
#   vanishes at λ = 1 and λ = Λ;
# - the bundled scenes `fig2b_sphere_defect` and `fig2b_sphere_smooth` run through
#   `fem_morph.scenes` (`shell.activate` along the path, states kept in `positions.npz`), the
#   fitted sphere radius and the tip semi-angle against those predictions, measured on the run
#   folders `<out>/fig2b_sphere_defect/`, `<out>/fig2b_sphere_smooth/`; the demo's pictures
#   and `fig2b.json` in `<out>/fig2b/`.
#
# ## Maths
# ā = λ² n⊗n + λ^(-2ν) n⊥⊗n⊥ (eq. nematic metric). For uniform λ (docs/curvature.md):
#
#     K = (λ^(2ν) − λ^(-2)) Φ[ψ],   Φ = ¼ (∂x² − ∂y²) cos 2ψ + ½ ∂x∂y sin 2ψ.
#
# Smooth design: ψ = ψ(x) gives Φ = ¼ (cos 2ψ)''; K = 1/R² at Λ makes cos 2ψ quadratic:
# sin ψ = x/x_max, x_max = R √(Λ^(-2) − Λ^(2ν)). Defect design: α(r) from (★) of
# docs/revolution.md with z(ρ) of the sphere; at the defect α → α₀, and the defect is a cone
# apex of total angle 2π sin β_tip, sin β_tip = Q₀/λ^(1−ν), Q₀ = λ² sin²α₀ + λ^(-2ν) cos²α₀.
# Along the path both designs encode spheres of radius R(λ) = R √(f(Λ)/f(λ)), f = λ^(2ν) − λ^(-2).
#
# The shell (Koiter's, fem_morph/shell/, docs/shell.md):
# Π/(μt) = ∫ {½ W_K(a, ā) + (t²/12) [tr(κ)² + tr(κ²)]} √det ā dA, κ = ā⁻¹b. The tip is
# measured on the activated surface as the angle deficit Σ δ of the nodes within ρ of the
# defect minus the smooth part (mean K of the ring ρ..1.5ρ times the area), then
# β_tip = arcsin(1 − Ω/2π).

# +
import argparse
import json
import math
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import analysis, curvature, plotting, scenes

rho_tip = 0.25  # ρ/r_disk: the patch around the defect whose deficit is the tip's Ω
rho_fit = 0.3  # the defect design's sphere fit leaves out the nodes with r < rho_fit r_disk
core_fit = 0.7  # a second fit uses only r < core_fit r_disk (away from the free rim)
parser = argparse.ArgumentParser(description="Fig 2b: spindles vs spherical patches")
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small fast version (tests)")
args = parser.parse_args()
out = Path(args.out) / "fig2b"
overrides = ["domain.n_triangles=600"] if args.quick else []  # the scenes: 2000 triangles each
names = {"defect": "fig2b_sphere_defect", "smooth": "fig2b_sphere_smooth"}
loaded = {k: scenes.load(scenes.find(n), overrides) for k, n in names.items()}
sc = loaded["defect"]
Lambda, nu, t = sc.material.Lambda, sc.material.nu, sc.activate.thickness
R = sc.director.params["R"]  # R: radius of the target sphere at λ = Λ
rim = sc.domain.rim  # flat disk radius as a fraction of r_max (defect) or x_max (smooth)
comm = MPI.COMM_WORLD
# -

# ## Activate both sheets from λ = 1 to Λ
# λ(t) = 1 + t(Λ − 1), adaptive steps, every state kept (`[activate] keep_states = true`). The
# defect design's disk has a node at the defect; the smooth design's is meshed with triangles
# equilateral in diag(Λ², Λ^(−2ν)), on which the hinge bending is isotropic in ā (docs/shell.md;
# on an isotropic mesh the sphere comes out 5 % too large).

# +
summaries = {k: scenes.run(scene, Path(args.out) / names[k], comm=comm, verbosity=0,
                           overwrite=True)["results"]["activate"] for k, scene in loaded.items()}
if comm.rank != 0:
    raise SystemExit(0)  # the rest reads the run folders: rank 0 alone
runs = {k: dict(np.load(Path(args.out) / n / "positions.npz")) for k, n in names.items()}
out.mkdir(parents=True, exist_ok=True)
# -

# ## The two designs and the curvature they encode
# Regge angle deficits of the programmed lengths ℓ_e² = e·ā(m_e)·e on the runs' flat sheets,
# per vertex over a third of the programmed areas; the defect's concentrated curvature from
# Σ δ over r < ρ.

# +
design_A = curvature.sphere_defect_director(R, Lambda, nu)
alpha0 = float(design_A.alpha(np.array([1e-9]))[0])
smooth = curvature.sphere_smooth_director(R, Lambda, nu)
sheets = {
    "defect": (design_A.director(), rim * design_A.r_max, True),
    "smooth": (smooth, rim * smooth.params["x_max"], False),
}
lam_mid = 0.5 * (1 + Lambda)
encoded = {}
for name, (d, radius, has_defect) in sheets.items():
    flat = (runs[name]["reference"], runs[name]["cells"])
    for lam in (lam_mid, Lambda):
        c = curvature.mesh_K(flat, d, lam, nu, defect=(0, 0) if has_defect else None)
        ok = c.interior(margin=0.1 * radius, exclude_radius=0.3 * radius if has_defect else 0)
        K_pred = curvature.lambda_factor(lam, nu) / curvature.lambda_factor(Lambda, nu) / R**2
        encoded[(name, lam)] = {
            "K_predicted": K_pred, "K_rms_error": float(np.sqrt(np.mean((c.K[ok] - K_pred)**2))),
            "Omega_mesh": c.defect_deficit if has_defect else None,
            "Omega_predicted": float(curvature.defect_curvature(alpha0, lam, nu))
            if has_defect else None, "h": c.info["h_mean_edge"]}
        if lam == Lambda:
            cell_K = np.where(np.isnan(c.cell_K), np.nanmean(c.cell_K), c.cell_K)
            plotting.shape_png(
                out / f"fig2b_K_{name}.png", flat[0], flat[1], cell_K, clim=(0.8, 1.2),
                scalar_name="K", cmap="coolwarm", view="xy",
                title=f"encoded K at lambda = {Lambda}: {name} design (1/R^2 = {1 / R**2:g})")
for k, v in encoded.items():
    print(f"encoded K, {k[0]} design, λ = {k[1]:.3f}: predicted {v['K_predicted']:.4f}, RMS "
          f"error {v['K_rms_error']:.2e} (h = {v['h']:.3f})"
          + (f"; Ω mesh {v['Omega_mesh']:.4f} vs {v['Omega_predicted']:.4f}"
             if v["Omega_mesh"] is not None else ""))
# -

# ## Measure every state: the fitted sphere, and the tip's angle deficit


# +
def tip_omega(P, X, cells, radius):
    """Ω of the surface P (n, 3) at the defect: Σ deficit (r < ρ) − K_ring · area (r < ρ), with
    the angle deficit 2π − Σ angles and a third of the areas per node (no boundary node lies
    within 1.5ρ of the centre)."""
    Pc = P[cells]
    ang = np.zeros(cells.shape)
    for k in range(3):
        u, v = Pc[:, (k + 1) % 3] - Pc[:, k], Pc[:, (k + 2) % 3] - Pc[:, k]
        ang[:, k] = np.arctan2(np.linalg.norm(np.cross(u, v), axis=1), np.sum(u * v, 1))
    tri_area = 0.5 * np.linalg.norm(np.cross(Pc[:, 1] - Pc[:, 0], Pc[:, 2] - Pc[:, 0]), axis=1)
    deficit = 2 * np.pi - np.bincount(cells.ravel(), ang.ravel(), len(P))
    area = np.bincount(cells.ravel(), np.repeat(tri_area / 3, 3), len(P))
    r = np.hypot(*X.T)
    rho = rho_tip * radius
    inner, ring = r < rho, (r >= rho) & (r < 1.5 * rho)
    return float(deficit[inner].sum() - deficit[ring].sum() / area[ring].sum() * area[inner].sum())


records = {}
for name, (_, radius, has_defect) in sheets.items():
    res, run = summaries[name], runs[name]
    r_flat = np.hypot(*run["reference"].T)
    rows = []
    for tt, pos in zip(run["t"][1:], run["positions"][1:]):
        lam = 1 + tt * (Lambda - 1)
        keep = r_flat > rho_fit * radius if has_defect else np.ones(len(pos), bool)
        fit = analysis.sphere_fit(pos[keep], comm=MPI.COMM_SELF)
        core = analysis.sphere_fit(pos[keep & (r_flat < core_fit * radius)], comm=MPI.COMM_SELF)
        row = {"t": float(tt), "lam": lam, "R_fit": fit.params["radius"], "rms": fit.rms,
               "R_fit_core": core.params["radius"], "rms_core": core.rms,
               "R_predicted": float(curvature.sphere_radius_along_path(lam, R, Lambda, nu))}
        if has_defect:
            Om = tip_omega(pos, run["reference"], run["cells"], radius)
            row.update(Omega=Om, beta_tip_deg=math.degrees(math.asin(min(1.0, 1 - Om / (2 * math.pi)))),
                       beta_tip_predicted_deg=math.degrees(float(
                           curvature.tip_semi_angle(alpha0, lam, nu))))
        rows.append(row)
    records[name] = {"converged": res["converged"], "reason": res["reason"], "rows": rows,
                     "summary": res, "run_folder": str(Path(args.out) / names[name])}
    print(f"{name} design: converged={res['converged']} ({res['reason']}), {res['n_steps']} "
          f"steps, {res['iterations']} Newton iterations, {res['time_s']:.1f} s")
    for row in rows:
        extra = (f", tip β = {row['beta_tip_deg']:.1f}° (predicted "
                 f"{row['beta_tip_predicted_deg']:.1f}°)") if has_defect else ""
        print(f"  λ = {row['lam']:.4f}: sphere fit R = {row['R_fit']:.4f} (predicted "
              f"{row['R_predicted']:.4f}), RMS distance {row['rms']:.2e}; without the rim "
              f"R = {row['R_fit_core']:.4f}, RMS {row['rms_core']:.2e}{extra}")
# -

# ## Pictures: side views along the path, fitted radius and tip angle against λ

# +
for name in records:
    run = runs[name]
    states = list(zip(run["t"][1:], run["positions"][1:]))
    chosen = [min(states, key=lambda st: abs(st[0] - tt)) for tt in (0.25, 0.5, 0.75, 1.0)]
    centre = int(np.argmin(np.hypot(*run["reference"].T)))
    soups, vals, x0 = [], [], 0.0
    for tt, pos in chosen:
        P = analysis.axis_frame(pos, comm=MPI.COMM_SELF)
        P = P - [P[:, 0].min() - x0, 0, 0]
        if P[centre, 2] < P[:, 2].mean():
            P[:, 2] *= -1  # dome up: the centre above the mean height
        x0 = P[:, 0].max() + 0.3 * R
        soups.append(P[run["cells"]].reshape(-1, 3))
        vals.append(np.full(len(run["cells"]), 1 + tt * (Lambda - 1)))
    plotting.soup_png(out / f"fig2b_path_{name}.png", np.vstack(soups), np.concatenate(vals),
                      title=f"{name} design, lambda 1 -> {Lambda} (left to right)",
                      scalar_name="lambda", view="xz", window=(1600, 600))
lam_fine = np.linspace(Lambda, 1 - 1e-3, 200)
curves = [(lam_fine, curvature.sphere_radius_along_path(lam_fine, R, Lambda, nu),
           "encoded R(λ) (both designs)")]
for name, rec in records.items():
    curves.append(([r["lam"] for r in rec["rows"]], [r["R_fit"] for r in rec["rows"]],
                   f"shell, {name} design"))
plotting.line_plot(out / "fig2b_radius.png", curves, xlabel="λ", ylabel="fitted sphere radius",
                   title="sphere radius along the path (defect design: tip left out)", logy=True,
                   markers=False)
rowsA = records["defect"]["rows"]
plotting.line_plot(out / "fig2b_tip_angle.png", [
    (lam_fine, np.degrees(curvature.tip_semi_angle(alpha0, lam_fine, nu)),
     "encoded: sin β = Q₀/λ^(1−ν)"),
    ([r["lam"] for r in rowsA], [r["beta_tip_deg"] for r in rowsA], "shell (angle deficit)")],
    xlabel="λ", ylabel="tip semi-angle β (deg)", title="defect design: the spindle's tip")
summary = {"Lambda": Lambda, "nu": nu, "R": R, "t": t,
           "alpha0": alpha0, "r_max": design_A.r_max, "x_max": smooth.params["x_max"],
           "encoded": {f"{k[0]} lam={k[1]:.4f}": v for k, v in encoded.items()},
           **records}
(out / "fig2b.json").write_text(json.dumps(summary, indent=2, default=float))
print(f"wrote {out}")
# -
