# # Projector patterns for the bending channel (paper Sec 7.2, Fig 7)
#
# In the spatiotemporal protocol of Fig 7 one sample is first activated uniformly (λ: 1 → Λ,
# the ribbed channel of `channel.py`), then λ is dialled per cell from Λ to the pattern λ_τ
# that bends the channel's axis into an arc of radius 1.5/τ (`fig7_channel_family.py`). When λ
# is set by light, the projector lights points of the lab, not material points: while the
# sheet curls and bends, the pattern has to follow the material. This demo follows both
# stages with their states kept and renders, for every state, λ as a projector above the
# sheet sees it (`fem_morph.projector`): an orthographic view along +z, each pixel the λ of
# the nearest surface, black (NaN) where there is no sheet, one lab frame for the whole movie.
#
# Writes into `<out>/projector_channel/`: `projector.npz` (frames, extent, t, axis, basis),
# `projector/frame_NNN.png` (one n × n image per state: the pixels as projected),
# `projector.gif` and `projector_frames.png` (six frames with axes and a colour bar).
# t runs 0 → 1 over the uniform activation and 1 → 2 over the dial to λ_τ.
#
# This demo emphasizes
# - `shell.activate(..., keep_states=True)` and `transfer.path_from(...)`: the two stages of the
#   protocol, each a path of kept states;
# - `projector.path_lambda`: λ(t) per cell along each path, as the activation set it;
# - `projector.gather_states` / `auto_extent` / `rasterise` / `save_frames`: two paths on two
#   meshes rendered in one common frame (a single path: `projector.write_frames`).

import argparse
import math
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import directors, inverse, meshing, projector, shell, targets, transfer

# ## Parameters (the paper's, at a coarse default resolution)
Lambda, nu = 0.7, -0.5               # Λ, ν
b, c = math.pi / 4, 6.0              # ψ = b cos(c x)
length, height = 4.0, 2.0            # the pill
t = 0.01                             # sheet thickness
Gamma = 0.005                        # Γ of the inverse problem
tau = 1.0                            # the member: axis bent to radius ρ_m = 1.5/τ

parser = argparse.ArgumentParser(description="projector frames of the Fig 7 channel")
parser.add_argument("--out", default="output")
parser.add_argument("--n", type=int, default=2000, help="triangles of the pill")
parser.add_argument("--step", type=float, default=0.1, help="step in t of each path (a frame "
                    "per step)")
parser.add_argument("--pixels", type=int, default=160, help="pixels per side of a frame")
parser.add_argument("--axis", default="z", help="towards the projector: x, y, z, -z, ...")
parser.add_argument("--tau", type=float, default=tau)
parser.add_argument("--quick", action="store_true",
                    help="800 triangles, 64 px, steps of 0.25: for tests")
args = parser.parse_args()
if args.quick:
    args.n, args.pixels, args.step = 800, 64, 0.25
out = Path(args.out) / "projector_channel"
comm = MPI.COMM_WORLD
director = directors.cosine(b, c)
pill = meshing.Pill(length, height)
clock = time.perf_counter()


def say(msg):
    if comm.rank == 0:
        print(f"[{time.perf_counter() - clock:5.1f} s] {msg}", flush=True)


# ## Stage 1: the uniform activation λ = 1 → Λ, states kept (the ribbed channel)
mesh = meshing.mesh_domain(pill, n_triangles=args.n)
steps = dict(keep_states=True, step=args.step, step_max=args.step)
channel = shell.activate(mesh, director, nu, Lambda, t, **steps)
if not channel.converged:
    raise SystemExit(f"the channel did not activate: {channel.reason}")
say(f"stage 1: {len(channel.states)} states, {channel.iterations} Newton its")

# ## The pattern λ_τ: the inverse problem for the bent channel, pinned to the pill
family = targets.BentChannel(channel, comm, c=1.5)
target = targets.from_map(pill, family.map(0.0), n_triangles=args.n, name="channel")
problem = inverse.InverseProblem(target, director, nu, Gamma=Gamma, pin=inverse.Pin(pill))
sol = problem.solve_family(lambda s: targets.remap(target, family.map(s), params={"tau": s}),
                           [args.tau])[0]
if sol is None or not sol.converged:
    raise SystemExit(f"the inverse problem at τ = {args.tau} did not converge")
sheet = inverse.flat_sheet(target, sol, director)
say(f"λ_τ: {sol.stats['lam_min']:.3f} … {sol.stats['lam_max']:.3f}")

# ## Stage 2: from the activated channel, λ dialled Λ → λ_τ per cell, states kept
kw = transfer.path_from(channel, sheet.mesh, sheet.lam, Lambda)
bent = shell.activate(sheet.mesh, sheet.director, nu, sheet.lam, t, **steps, **kw)
if not bent.converged:
    raise SystemExit(f"the dial to λ_τ did not converge: {bent.reason}")
say(f"stage 2: {len(bent.states)} states, {bent.iterations} Newton its")

# ## The frames: λ(t) per cell of each state, gathered and rasterised in one lab frame
t0 = time.perf_counter()
g1 = projector.gather_states(channel, projector.path_lambda(channel, Lambda))
g2 = projector.gather_states(bent, projector.path_lambda(bent, sheet.lam, kw["lam_path"]))
if comm.rank == 0:
    extent = projector.auto_extent(list(g1["positions"]) + list(g2["positions"]), args.axis)
    F1, _ = projector.rasterise(g1["triangles"], g1["positions"], g1["lam"], args.pixels,
                                args.axis, extent)
    F2, _ = projector.rasterise(g2["triangles"], g2["positions"][1:], g2["lam"][1:],
                                args.pixels, args.axis, extent)  # (its t = 0 is stage 1's end)
    frames = np.concatenate([F1, F2])
    tt = np.concatenate([g1["t"], 1.0 + g2["t"][1:]])
    dt = time.perf_counter() - t0
    files = projector.save_frames(out, frames, extent, tt, args.axis)
    on = np.isfinite(frames).mean(axis=(1, 2))
    say(f"{len(frames)} frames of {args.pixels}² px in {dt:.2f} s (gather + rasterise); "
        f"sheet under {100 * on[0]:.0f} % of the pixels at t = 0, {100 * on[len(F1) - 1]:.0f} % "
        f"at the channel, {100 * on[-1]:.0f} % bent; wrote {len(files)} files into {out}")
