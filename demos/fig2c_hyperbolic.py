# # Fig 2c: a swelling disk with K dialled from 0 to −2: saddle, then Amsler-like shapes
#
# A unit disk swells isotropically (a gel, ν = −1) with λ(r) = 4/(4 − |K| r²), the conformal
# factor of the hyperbolic plane of curvature K (Sec 2, Fig 2c). Dialling K from 0 to −2, the
# encoded geometry is homogeneous at every instant, yet the shape changes qualitatively: a
# saddle first, then an n-fold symmetric wavy (Amsler-like) surface, with sudden switches.
#
# This demo emphasizes:
# - `shell.activate` with a patterned activation path `lam_path(t, xy)` (K = −2t);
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
# Serial script (pictures use the rank-local node maps).

# +
import argparse
import json
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import analysis, compat, directors, meshing, plotting, shell

K_final = -2.0  # K: the encoded Gauss curvature at the end of the path (K = t K_final)
nu = -1.0  # ν: isotropic swelling (a gel)
t = 0.01  # t: sheet thickness (disk radius 1)
R = 1.0  # radius of the flat disk
n_triangles = 1500  # mesh size (quick: 700)
dt_max = 0.1  # largest path step in t (resolves the switches between shapes)
rim_band = 0.02  # nodes with r > R (1 − rim_band) form the rim
k_max = 8  # Fourier modes of the rim height analysed
max_it = 150  # Newton iterations allowed per path step (40 per step failed at K ≈ −0.25:
#               near flat the disk has soft buckling modes and steps take 80–150 iterations)
# -

parser = argparse.ArgumentParser(description="Fig 2c: hyperbolic disk, K dialled 0 → −2")
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small fast version (tests)")
args = parser.parse_args()
out = Path(args.out) / "fig2c"
if args.quick:
    n_triangles, dt_max = 700, 0.25
comm = MPI.COMM_WORLD
if comm.size > 1:
    raise SystemExit("fig2c_hyperbolic.py is a serial demo (run without mpirun)")
out.mkdir(parents=True, exist_ok=True)

# ## Activate along K = t K_final
# λ(r, t) = 4/(4 − |K(t)| r²) at the cell centroids; λ(r, 0) = 1 (flat).


# +
def lam_path(tt, xy):
    return 4.0 / (4.0 - abs(tt * K_final) * np.sum(xy**2, axis=1))


mesh = meshing.disk(R, n_triangles=n_triangles)
res = shell.activate(mesh, directors.uniform(0.0), nu, lambda xy: lam_path(1.0, xy), t,
                     lam_path=lam_path, keep_states=True, dt=dt_max, dt_max=dt_max,
                     max_it=max_it, on_step=lambda tt, r: print(
                         f"  accepted K = {tt * K_final:+.4f} ({r.iterations} iterations)", flush=True))
print(f"converged={res.converged} ({res.reason}), {len(res.steps)} steps, {res.iterations} "
      f"Newton iterations, {res.time:.1f} s")
# -

# ## Measure each state: height range and lobes


# +
def plane_frame(P):
    """P in the principal-axes frame: the best-fit plane is z = 0."""
    c, _, V = analysis.principal_axes(P, comm=MPI.COMM_SELF)
    return (P - c) @ V[:, ::-1]


energy_at = {s["t"]: s["energy"] for s in res.steps}
rows = []
for tt, pos in res.states[1:]:
    m = analysis.rim_modes(pos, res.reference, R, comm=MPI.COMM_SELF, band=rim_band, k_max=k_max)
    amp = m["mode_amplitudes"]
    rows.append({"t": tt, "K": tt * K_final, **m, "energy": energy_at.get(tt)})
    print(f"  K = {tt * K_final:+.3f}: height {m['height']:.4f}, rim height range "
          f"{m['rim_height_range']:.4f}, {m['lobes']} lobes (amplitude of k = 2, 3, 4: "
          f"{amp[2]:.3f}, {amp[3]:.3f}, {amp[4]:.3f}), {m['rim_sign_changes']} sign changes on "
          "the rim")
switches = [(rows[i - 1]["K"], rows[i]["K"], rows[i - 1]["lobes"], rows[i]["lobes"])
            for i in range(1, len(rows)) if rows[i]["lobes"] != rows[i - 1]["lobes"]]
for a, b, la, lb in switches:
    print(f"switch {la} → {lb} lobes between K = {a:+.3f} and {b:+.3f}")
# -

# ## Pictures: a few states (iso views, coloured by height) and the measures along the path

# +
nodes = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
states = res.states[1:]
picks = sorted({min(range(len(states)), key=lambda i: abs(states[i][0] - s))
                for s in (0.25, 0.5, 0.75, 1.0)})
for i in picks:
    tt, pos = states[i]
    P = plane_frame(pos)[res.shell.node_to_dof]  # serial: owned nodes = all nodes
    plotting.surface_png(out / f"fig2c_K{tt * K_final:+.2f}.png", mesh, P[nodes, 2].mean(1),
                         positions=P, scalar_name="z", cmap="coolwarm",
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
    "K_final": K_final, "nu": nu, "t": t, "n_triangles": n_triangles, "rows": rows,
    "switches": switches, **res.summary()}, indent=2, default=float))
print(f"wrote {out}")
# -
