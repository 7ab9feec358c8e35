# # The active channel of Sec 7.2 (τ = 0): a ribbed half-tube from a cosine director
#
# ψ = π cos(6x)/4 on a pill (length 4, height 2), uniform Λ = 0.7, ν = −½ (Sec 7.2,
# Fig 7 row 1, τ = 0): the sheet curls about the x axis into a channel with ribs across it, a
# partial surface of revolution with an oscillating profile. It carries Gauss curvature, so
# unlike a Gauss-flat half-cylinder it cannot bend back flat without stretching. It is the
# central member of the bending-channel family whose other members need patterned λ(x, y)
# (the inverse solver); this demo only activates the uniform design.
#
# This demo emphasizes:
# - a director that is translation invariant along y and oscillates along x
#   (`directors.cosine(b, c)`, ψ = b cos(cx)) on the stadium `meshing.pill`;
# - the bundled scene `channel` run through `fem_morph.scenes` (`shell.activate` at uniform λ
#   from 1 to Λ);
# - measuring the activated shape: axis, envelope radius (circle fit to the cross section),
#   the angle it wraps, and the rib amplitude.
#
# ## Maths
# ā = λ² n⊗n + λ^(-2ν) n⊥⊗n⊥ (eq. nematic metric) with ν = −½: along n the sheet shrinks by λ,
# across by λ^½ (both shrink). For ψ = ψ(x), K = (λ^(2ν) − λ^(-2)) · ¼ (cos 2ψ)''
# (docs/curvature.md): K alternates in sign with x (period π/6), the ribs. The shell (Koiter's,
# fem_morph/shell/) minimises Π/(μt) = ∫ {½ W_K(a, ā) + (t²/12) [tr(κ)² + tr(κ²)]} √det ā dA, κ = ā⁻¹b.

# The case is the bundled scene `channel` (`fem-morph run channel`); the demo runs it through
# `fem_morph.scenes` into `<out>/channel_run/` (`activated.png`: the channel coloured by W,
# `positions.npz`, `summary.json`) and measures and draws the final shape from that folder,
# in `<out>/channel/`.

# +
import argparse
import json
import math
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import analysis, plotting, scenes

scene_name = "channel"
parser = argparse.ArgumentParser(description="Sec 7.2: the τ = 0 active channel")
parser.add_argument("--out", default="output", help="output folder")
parser.add_argument("--quick", action="store_true", help="a small fast version (tests)")
args = parser.parse_args()
out = Path(args.out) / "channel"
# the final shape is all this demo measures: no states kept (which leaves the solver its mesh
# sequencing and second path)
overrides = ["activate.keep_states=false"]
if args.quick:
    overrides.append("domain.n_triangles=800")  # the scene: 5000
scene = scenes.load(scenes.find(scene_name), overrides)
Lambda, nu, t = scene.material.Lambda, scene.material.nu, scene.activate.thickness
b, c = scene.director.params["b"], scene.director.params["c"]  # ψ = b cos(c x)
length, height = scene.domain.length, scene.domain.height  # the pill
comm = MPI.COMM_WORLD
# -

# ## Activate

# +
folder = Path(args.out) / "channel_run"
summary = scenes.run(scene, folder, comm=comm, verbosity=0, overwrite=True)
res = summary["results"]["activate"]
if comm.rank == 0:
    print(f"converged={res['converged']} ({res['reason']}), {res['n_steps']} steps, "
          f"{res['iterations']} Newton iterations, {res['time_s']:.1f} s, stretch fraction "
          f"{res['stretch_energy'] / res['energy']:.3f}")
# -

# ## Measure: the channel axis is the principal direction of largest extent; a circle fitted to
# the projection on the plane normal to it gives the envelope radius and the wrap angle; the
# ribs are the oscillation of the distance from that circle's centre along the axis.

# +
if comm.rank == 0:
    states = np.load(folder / "positions.npz")
    P, X, cells = states["positions"][-1], states["reference"], states["cells"]
    c0, ev, V = analysis.principal_axes(P, comm=MPI.COMM_SELF)
    Q = (P - c0) @ V[:, ::-1]  # columns: along the axis, then the two transverse directions
    A = np.column_stack([2 * Q[:, 1], 2 * Q[:, 2], np.ones(len(Q))])
    sol = np.linalg.lstsq(A, Q[:, 1] ** 2 + Q[:, 2] ** 2, rcond=None)[0]
    centre = sol[:2]
    R_env = math.sqrt(sol[2] + centre @ centre)
    rho = np.hypot(Q[:, 1] - centre[0], Q[:, 2] - centre[1])
    phi = np.arctan2(Q[:, 2] - centre[1], Q[:, 1] - centre[0])
    mid = np.abs(X[:, 0]) < 0.5 * (length - height)  # the straight part of the pill
    phi_mean = np.angle(np.mean(np.exp(1j * phi[mid])))
    wrap = np.degrees(np.ptp(np.angle(np.exp(1j * (phi[mid] - phi_mean)))))
    ribs = rho[mid & (np.abs(X[:, 1]) < 0.1)]  # along the centre line y = 0
    rib_amp = 0.5 * float(np.ptp(ribs))
    print(f"extent along the axis / across: {np.ptp(Q[:, 0]):.3f} / {np.ptp(Q[:, 1]):.3f} / "
          f"{np.ptp(Q[:, 2]):.3f}; envelope radius {R_env:.3f}, wraps {wrap:.0f}° (straight "
          f"part), rib amplitude {rib_amp:.3f} on the centre line")
# -

# ## Pictures: iso view and end view, coloured by the distance from the envelope's axis
# ## minus its radius (the ribs)

# +
if comm.rank == 0:
    dr = (rho - R_env)[cells].mean(axis=1)
    plotting.shape_png(out / "channel.png", Q, cells, dr, scalar_name="rho - R [length]",
                       title=f"channel: psi = pi cos(6x)/4, Lambda = {Lambda}, nu = {nu}")
    plotting.shape_png(out / "channel_end.png", Q[:, [1, 2, 0]], cells, dr, view="xy",
                       scalar_name="rho - R [length]",
                       title=f"end view: envelope radius {R_env:.2f}, wraps {wrap:.0f} deg")
    summary = {"Lambda": Lambda, "nu": nu, "b": b, "c": c, "pill": [length, height], "t": t,
               "extent": np.ptp(Q, axis=0).tolist(), "envelope_radius": R_env,
               "wrap_deg": float(wrap), "rib_amplitude": rib_amp, "run_folder": str(folder),
               **res}
    (out / "channel.json").write_text(json.dumps(summary, indent=2, default=str))
    print(f"wrote {out}")
# -
