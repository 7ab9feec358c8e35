# # Fig 2c: a swelling disk with K dialled from 0 to −2: saddle, then Amsler-like shapes
#
# A unit disk swells isotropically (a gel, ν = −1) with λ(r) = 4/(4 − |K| r²), the conformal
# factor of the hyperbolic plane of curvature K (Sec 2, Fig 2c). Dialling K from 0 to −2, the
# encoded geometry is homogeneous at every instant, yet the shape changes qualitatively: a
# saddle first, then an n-fold symmetric wavy (Amsler-like) surface, with sudden switches.
#
# This demo emphasizes:
# - the bundled scene `fig2c_hyperbolic` run through `fem_morph.scenes` (`[activate] lam =
#   "hyperbolic"`: `shell.activate` with the patterned activation path λ(r, t), K = −2t);
# - every state kept, the shape measured along the path (height range, Fourier content of the
#   rim height, number of lobes);
# - where the shape changes abruptly although λ(r, t) is smooth in t.
#
# ## Maths
# ν = −1: ā = λ² I for any director. K of a conformal metric is −Δ(ln λ)/λ², and
# Δ ln(4 − |K| r²) = −16|K|/(4 − |K|r²)², so λ = 4/(4 − |K|r²) encodes the constant K = −|K|
# (docs/curvature.md). The disk r ≤ 1 has encoded radius ∫ λ dr = (2/√|K|) artanh(√|K|/2).
# A hyperbolic disk has no isometric embedding without waves once |K| R² is large enough for
# its thickness; the bending energy ∝ t² chooses among the isometries (Gemmer & Venkataramani
# 2013): a saddle (2 lobes) for small |K|, then 3, 4, … lobes. The shell minimises
# Π/(μt) = ∫ ½ W(a, ā) dA + (2/9) t² Σ_e |n⁺ − n⁻|²|e|/d_e over P1 positions.
#
# Lobes: the rim height h(θ) (normal to the best-fit plane, mean removed) is expanded in
# cos kθ, sin kθ; the dominant k ≥ 2 is the number of lobes (h has 2k sign changes).

# The case is the bundled scene `fig2c_hyperbolic` (`fem-morph run fig2c_hyperbolic`): the demo
# runs it through `fem_morph.scenes` into `<out>/fig2c_hyperbolic/` (`activated.png`,
# `positions.npz` with every accepted state, `summary.json` → `rim_modes` of the final rim) and
# measures every state and draws from that folder, in `<out>/fig2c/`.

# +
import argparse
import json
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import analysis, plotting, scenes

scene_name = "fig2c_hyperbolic"
rim_band = 0.02  # nodes with r > R (1 − rim_band) form the rim
k_max = 8  # Fourier modes of the rim height analysed
parser = argparse.ArgumentParser(description="Fig 2c: hyperbolic disk, K dialled 0 → −2")
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small fast version (tests)")
args = parser.parse_args()
out = Path(args.out) / "fig2c"
# the scene: 1500 triangles, path steps dt ≤ 0.1 (resolving the switches between shapes),
# up to 150 Newton iterations a step (near flat the disk has soft buckling modes)
overrides = ["domain.embed_center=true"]  # a node at the centre
if args.quick:
    overrides += ["domain.n_triangles=700", "activate.step=0.25", "activate.step_max=0.25"]
scene = scenes.load(scenes.find(scene_name), overrides)
K_final = scene.activate.K  # K: the encoded Gauss curvature at the end of the path (K = t K_final)
nu, t, R = scene.material.nu, scene.activate.thickness, scene.domain.radius
comm = MPI.COMM_WORLD
# -

# ## Activate along K = t K_final
# λ(r, t) = 4/(4 − |K(t)| r²) at the cell centroids; λ(r, 0) = 1 (flat).

# +
folder = Path(args.out) / scene_name
summary = scenes.run(scene, folder, comm=comm, overwrite=True)
res = summary["results"]["activate"]
if comm.rank == 0:
    print(f"converged={res['converged']} ({res['reason']}), {res['n_steps']} steps, "
          f"{res['iterations']} Newton iterations, {res['time_s']:.1f} s")
# -

# ## Measure each state: height range and lobes


# +
def plane_frame(P):
    """P in the principal-axes frame: the best-fit plane is z = 0."""
    c, _, V = analysis.principal_axes(P, comm=MPI.COMM_SELF)
    return (P - c) @ V[:, ::-1]


if comm.rank == 0:
    run = np.load(folder / "positions.npz")
    states = list(zip(run["t"][1:], run["positions"][1:]))
    rows = []
    for tt, pos in states:
        m = analysis.rim_modes(pos, run["reference"], R, comm=MPI.COMM_SELF, band=rim_band,
                               k_max=k_max)
        amp = m["mode_amplitudes"]
        rows.append({"t": float(tt), "K": float(tt * K_final), **m})
        print(f"  K = {tt * K_final:+.3f}: height {m['height']:.4f}, rim height range "
              f"{m['rim_height_range']:.4f}, {m['lobes']} lobes (amplitude of k = 2, 3, 4: "
              f"{amp[2]:.3f}, {amp[3]:.3f}, {amp[4]:.3f}), {m['rim_sign_changes']} sign "
              "changes on the rim")
    switches = [(rows[i - 1]["K"], rows[i]["K"], rows[i - 1]["lobes"], rows[i]["lobes"])
                for i in range(1, len(rows)) if rows[i]["lobes"] != rows[i - 1]["lobes"]]
    for a, b, la, lb in switches:
        print(f"switch {la} → {lb} lobes between K = {a:+.3f} and {b:+.3f}")
# -

# ## Pictures: a few states (iso views, coloured by height) and the measures along the path

# +
if comm.rank == 0:
    picks = sorted({min(range(len(states)), key=lambda i: abs(states[i][0] - s))
                    for s in (0.25, 0.5, 0.75, 1.0)})
    for i in picks:
        tt, pos = states[i]
        plotting.shape_png(out / f"fig2c_K{tt * K_final:+.2f}.png", plane_frame(pos),
                           run["cells"], scalar_name="z", cmap="coolwarm",
                           title=f"K = {tt * K_final:.2f}: {rows[i]['lobes']} lobes")
    Ks = [-r["K"] for r in rows]
    plotting.line_plot(out / "fig2c_path.png", [
        (Ks, [r["height"] for r in rows], "height range"),
        (Ks, [r["mode_amplitudes"][2] for r in rows], "rim mode k = 2 (saddle)"),
        (Ks, [r["mode_amplitudes"][3] for r in rows], "rim mode k = 3"),
        (Ks, [r["mode_amplitudes"][4] for r in rows], "rim mode k = 4")],
        xlabel="|K|", ylabel="height / amplitude", title="shape along the path K = 0 → −2",
        markers=True)
    (out / "fig2c.json").write_text(json.dumps({
        "K_final": K_final, "nu": nu, "t": t, "rows": rows, "switches": switches,
        "run_folder": str(folder), **res}, indent=2, default=float))
    print(f"wrote {out}")
# -
