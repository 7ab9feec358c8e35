# # Fig 2a: two designs for a flat disk, two different paths
#
# Two LCE sheets that both become a flat unit disk at uniform λ = Λ (Sec 2, Fig 2a): a
# logarithmic-spiral director (a +1 defect) on a disk, and a uniform director (a monodomain)
# on an ellipse. Dialling λ from 1 to Λ, the monodomain stays flat all the way, while the
# spiral passes through cones that rise and fall again.
#
# This demo emphasizes:
# - deriving the two flat designs (domain and director) from the programmed metric;
# - the λ-dependence of the concentrated curvature at a +1 defect,
#   Ω(λ) = 2π(1 − Q₀/λ^(1−ν)), which vanishes at λ = 1 and at λ = Λ only;
# - the bundled scenes `fig2a_spiral` and `fig2a_ellipse` run through `fem_morph.scenes`
#   (`shell.activate` with every state kept): the height of each sheet along the path, against
#   the ideal cone of the encoded tip angle;
# - the activated shapes checked against the target (flat, unit radius).
#
# ## Maths
# ā = λ² n⊗n + λ^(-2ν) n⊥⊗n⊥ (eq. nematic metric).
#
# *Monodomain* n = e_x: lengths along x scale by λ, along y by λ^(-ν), and ā is constant, so
# the sheet stays flat for every λ. The ellipse with semi-axes 1/Λ (along n) and Λ^ν (across)
# becomes the unit disk at λ = Λ.
#
# *Log spiral* ψ = θ + α₀ (n at the fixed angle α₀ to e_r). In polar coordinates
# ā = A₀ dr² − 2B₀ r dr dθ + Q₀ r² dθ², constant A₀, B₀, Q₀ = λ² sin²α₀ + λ^(-2ν) cos²α₀,
# det ā = λ^(2(1−ν)) r². The metric is flat away from r = 0 and scale invariant, so it is a
# cone of total angle 2πQ₀/λ^(1−ν) (docs/curvature.md): Ω = 2π(1 − Q₀/λ^(1−ν)), and the
# geodesic distance from the apex is d = k r, k = λ^(1−ν)/√Q₀. It is a flat disk iff
# Q₀ = λ^(1−ν); at λ = Λ this fixes
#
#     sin²α₀ = (Λ^(1−ν) − Λ^(-2ν)) / (Λ² − Λ^(-2ν))     (α₀ ≈ 49.8° for Λ = 0.8, ν = ½),
#
# and circles r become circles of radius √Q₀ r = Λ^((1−ν)/2) r, so the disk of radius
# R_s = Λ^(-(1−ν)/2) becomes the unit disk (twisted: φ = θ + varphi(r), varphi ~ log r).
# For 1 > λ > Λ, Q₀ < λ^(1−ν): a positive deficit, a cone of semi-angle sin β = Q₀/λ^(1−ν)
# and slant length k R_s, i.e. height k R_s cos β (ignoring bending at the tip).
#
# The shell (Koiter's, fem_morph/shell/, docs/shell.md):
# Π/(μt) = ∫ {½ W_K(a, ā) + (t²/12) [tr(κ)² + tr(κ²)]} √det ā dA, κ = ā⁻¹b, λ dialled
# from 1 to Λ in adaptive steps. Serial script (pictures use the rank-local node maps).

# +
import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpi4py import MPI  # noqa: E402

from fem_morph import analysis, curvature, plotting, scenes  # noqa: E402

Lambda = 0.8  # Λ: final uniform activation (λ dialled 1 → Λ)
nu = 0.5  # ν: optothermal Poisson ratio (nematic LCE)
t = 0.01  # t: sheet thickness (lengths in units of the target disk radius 1)
R_target = 1.0  # radius of the flat target disk at λ = Λ
n_triangles = 3000  # triangles per sheet, as in the scenes (quick: 600)
step_max = 0.125  # largest path step in t (so that the cone's rise and fall is resolved)
rim_band = 1e-3  # nodes within this fraction of the flat radius from the rim: the rim
# -

parser = argparse.ArgumentParser(description="Fig 2a: two flat-disk designs, two paths")
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small fast version (tests)")
args = parser.parse_args()
out = Path(args.out) / "fig2a"
if args.quick:
    n_triangles, step_max = 600, 0.25
overrides = [f"domain.n_triangles={n_triangles}", f"activate.step={step_max}",
             f"activate.step_max={step_max}"]
comm = MPI.COMM_WORLD
if comm.size > 1:
    raise SystemExit("fig2a_flat_targets.py is a serial demo (run without mpirun)")
out.mkdir(parents=True, exist_ok=True)

# ## The two designs
# The log spiral's α₀ and disk radius from Q₀(Λ) = Λ^(1−ν); the ellipse from the stretches.
# They are the bundled scenes `fig2a_spiral` and `fig2a_ellipse` (`fem-morph run ...`); the
# demo checks that the scenes hold these numbers, runs them through `fem_morph.scenes` into
# `<out>/fig2a_spiral/` and `<out>/fig2a_ellipse/` (every state in `positions.npz`) and
# measures and draws from those folders, in `<out>/fig2a/`.

# +
sin2_alpha0 = (Lambda ** (1 - nu) - Lambda ** (-2 * nu)) / (Lambda**2 - Lambda ** (-2 * nu))
alpha0 = math.asin(math.sqrt(sin2_alpha0))
R_spiral = R_target * Lambda ** (-(1 - nu) / 2)
a_ellipse, b_ellipse = R_target / Lambda, R_target * Lambda**nu  # along n = e_x, across
print(f"log spiral: α₀ = {math.degrees(alpha0):.3f}°, disk radius {R_spiral:.4f}; "
      f"ellipse: semi-axes {a_ellipse:.4f} (along n) × {b_ellipse:.4f}")
print(f"encoded Ω at λ = Λ: {curvature.defect_curvature(alpha0, Lambda, nu):.2e} (flat)")
sheets = {name: scenes.load(scenes.find(scene_name), overrides)
          for name, scene_name in (("spiral", "fig2a_spiral"), ("ellipse", "fig2a_ellipse"))}
sp, el = sheets["spiral"], sheets["ellipse"]
assert math.isclose(sp.domain.radius, R_spiral) and math.isclose(
    sp.director.params["alpha0"], alpha0), "fig2a_spiral holds another design"
assert math.isclose(el.domain.a, a_ellipse) and math.isclose(el.domain.b, b_ellipse), \
    "fig2a_ellipse holds another ellipse"
# -

# ## Activate both sheets, keeping every state
# Height = range of the coordinate normal to the best-fit plane (principal axes); the rim
# radius = distance of the rim nodes from their centroid, in that plane.


# +
def plane_frame(P):
    """P in the principal-axes frame: the best-fit plane is z = 0."""
    c, _, V = analysis.principal_axes(P, comm=MPI.COMM_SELF)
    return (P - c) @ V[:, ::-1]


def cone_height(lam):
    """Height of the ideal cone encoded by the spiral at uniform λ (0 if no deficit)."""
    s2 = math.sin(alpha0) ** 2
    Q0 = lam**2 * s2 + lam ** (-2 * nu) * (1 - s2)
    sin_beta = min(1.0, Q0 / lam ** (1 - nu))
    return lam ** (1 - nu) / math.sqrt(Q0) * R_spiral * math.sqrt(1 - sin_beta**2)


records = {}
for name, scene in sheets.items():
    folder = Path(args.out) / scene.name
    res = scenes.run(scene, folder, comm=comm, verbosity=0, overwrite=True)["results"]["activate"]
    run = dict(np.load(folder / "positions.npz"))
    X = run["reference"]
    r_flat = np.hypot(X[:, 0] / X[:, 0].max(), X[:, 1] / X[:, 1].max())
    rim = r_flat > 1 - rim_band
    rows = []
    for tt, pos in zip(run["t"], run["positions"]):
        lam = 1 + tt * (Lambda - 1)
        Q = plane_frame(pos)
        rim_r = np.hypot(*(Q[rim, :2] - Q[rim, :2].mean(0)).T)
        row = {"t": tt, "lam": lam, "height": float(np.ptp(Q[:, 2])),
               "rim_radius_mean": float(rim_r.mean()), "rim_radius_std": float(rim_r.std())}
        if name == "spiral":
            row["height_ideal_cone"] = cone_height(lam)
            row["Omega_encoded"] = float(curvature.defect_curvature(alpha0, lam, nu))
        rows.append(row)
    records[name] = {"res": res, "run": run, "rows": rows, "folder": str(folder)}
    print(f"{name}: converged={res['converged']} ({res['reason']}), {res['n_steps']} steps, "
          f"{res['iterations']} Newton iterations, {res['time_s']:.1f} s, "
          f"max height along the path {max(r['height'] for r in rows):.4f}")
    for row in rows:
        extra = (f"; ideal cone {row['height_ideal_cone']:.4f}, Ω = {row['Omega_encoded']:.4f}"
                 if name == "spiral" else "")
        print(f"  λ = {row['lam']:.4f}: height {row['height']:.4f}, rim radius "
              f"{row['rim_radius_mean']:.4f} ± {row['rim_radius_std']:.4f}{extra}")
# -

# ## Pictures
# (1) the flat designs with director integral curves, and the final rims (both ≈ the unit
# circle); (2) height along the path; (3) side views of the states, λ = 1 → Λ left to right.

# +
fig, axs = plt.subplots(1, 3, figsize=(13, 4.4))
th = np.linspace(0, 2 * np.pi, 400)
ax = axs[0]
ax.plot(R_spiral * np.cos(th), R_spiral * np.sin(th), "k-")
rr = np.geomspace(1e-3, R_spiral, 300)
for th0 in np.linspace(0, 2 * np.pi, 12, endpoint=False):
    # integral curve of n at α₀ to e_r: dθ/d(ln r) = tan α₀ (a logarithmic spiral)
    ph = th0 + math.tan(alpha0) * np.log(rr / R_spiral)
    ax.plot(rr * np.cos(ph), rr * np.sin(ph), "C0-", lw=0.8)
ax.set(title=f"log spiral, α₀ = {math.degrees(alpha0):.1f}°, R = {R_spiral:.3f}",
       aspect="equal")
ax = axs[1]
ax.plot(a_ellipse * np.cos(th), b_ellipse * np.sin(th), "k-")
for y0 in np.linspace(-b_ellipse, b_ellipse, 11)[1:-1]:
    xe = a_ellipse * math.sqrt(1 - (y0 / b_ellipse) ** 2)
    ax.plot([-xe, xe], [y0, y0], "C1-", lw=0.8)
ax.set(title=f"uniform n = e_x, semi-axes {a_ellipse:.3f} × {b_ellipse:.3f}", aspect="equal")
ax = axs[2]
ax.plot(np.cos(th), np.sin(th), "k:", label="unit circle")
for name, c in (("spiral", "C0"), ("ellipse", "C1")):
    rec = records[name]
    X = rec["run"]["reference"]
    r_flat = np.hypot(X[:, 0] / X[:, 0].max(), X[:, 1] / X[:, 1].max())
    rim = r_flat > 1 - rim_band
    Q = plane_frame(rec["run"]["positions"][-1])
    Q = Q - Q[rim].mean(0)
    ax.plot(Q[rim, 0], Q[rim, 1], ".", color=c, ms=2, label=f"{name}, rim at λ = Λ")
ax.set(title="activated at λ = Λ: both the unit disk", aspect="equal")
ax.legend(loc="lower right", fontsize=8)
for ax in axs:
    ax.set_xlim(-1.35, 1.35)
    ax.set_ylim(-1.15, 1.15)
fig.tight_layout()
fig.savefig(out / "fig2a_designs.png", dpi=110)
plt.close(fig)

lam_fine = np.linspace(1, Lambda, 200)
curves = [(lam_fine, [cone_height(x) for x in lam_fine], "spiral: ideal cone of the encoded Ω")]
for name in records:
    rows = records[name]["rows"]
    curves.append(([r["lam"] for r in rows], [r["height"] for r in rows], f"shell, {name}"))
plotting.line_plot(out / "fig2a_height.png", curves, xlabel="λ", ylabel="height (normal to the "
                   "best-fit plane)", title="cones rise and fall (spiral); flat (ellipse)",
                   markers=True)

fig, axs = plt.subplots(1, 2, figsize=(12, 3.6), sharey=True)
for ax, name in zip(axs, records):
    rec = records[name]
    for tt, pos in zip(rec["run"]["t"], rec["run"]["positions"]):
        Q = plane_frame(pos)
        X = rec["run"]["reference"]
        apex = int(np.argmin(np.hypot(*X.T)))
        if Q[apex, 2] < Q[:, 2].mean():
            Q[:, [1, 2]] *= -1  # apex up
        Q = Q - [Q[apex, 0], Q[apex, 1], Q[:, 2].min()]
        band = np.abs(Q[:, 1]) < 0.04
        order = np.argsort(Q[band, 0])
        lam = 1 + tt * (Lambda - 1)
        ax.plot(Q[band, 0][order], Q[band, 2][order], "-", label=f"λ = {lam:.3f}",
                color=plt.cm.viridis((lam - Lambda) / (1 - Lambda)))
    ax.set(title=f"{name}: cross sections through the centre", xlabel="x (activated)")
axs[0].set_ylabel("z (height above the lowest point; z scale × 5)")
axs[1].legend(fontsize=7, ncol=2)
for ax in axs:
    ax.set_aspect(5.0)
fig.tight_layout()
fig.savefig(out / "fig2a_path.png", dpi=110)
plt.close(fig)
rows = records["spiral"]["rows"]
k_max = int(np.argmax([r["height"] for r in rows]))
run = records["spiral"]["run"]
P = plane_frame(run["positions"][k_max])
if P[int(np.argmin(np.hypot(*run["reference"].T))), 2] < P[:, 2].mean():
    P[:, [1, 2]] *= -1  # apex up
plotting.shape_png(out / "fig2a_spiral_cone.png", P, run["cells"], scalar_name="z",
                   title=f"log spiral at lambda = {rows[k_max]['lam']:.3f}: "
                   f"a cone (height {rows[k_max]['height']:.3f})")
summary = {"Lambda": Lambda, "nu": nu, "t": t, "n_triangles": n_triangles,
           "alpha0_deg": math.degrees(alpha0), "R_spiral": R_spiral,
           "ellipse_semi_axes": [a_ellipse, b_ellipse],
           **{name: {"rows": rec["rows"], "max_height": max(r["height"] for r in rec["rows"]),
                     "run_folder": rec["folder"], **rec["res"]} for name, rec in records.items()}}
(out / "fig2a.json").write_text(json.dumps(summary, indent=2, default=float))
print(f"wrote {out}")
# -
