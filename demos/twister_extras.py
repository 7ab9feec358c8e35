# # Around the twister family (paper Sec 7.1): the six-lobe counter-example, the cookie
# # cutter, and the non-reciprocal loop
#
# Three questions about the twister designs of `twister_family.py`:
#
# 1. **Six lobes** (Supplementary Fig S2). The twister's ρ = ΛR(1 + 0.3τ² sin 3Θ) with six
#    lobes instead of three: its bend relaxation (the target's own metric, t = 0.01, relaxed
#    from the target) does not stay six-fold symmetric. We measure the rim's Fourier modes
#    ρ(Θ) before and after.
# 2. **Cookie cutter.** Each member's flat sheet u has its own outline. The largest disk about
#    the defect inside all of them can carry every member's pattern: we activate that disk
#    alone, with each member's λ, and report the part of the target it no longer covers and
#    its distance to the target.
# 3. **Non-reciprocal loop.** On that disk, the τ = 1 pattern is rotated about the axis in
#    steps through a full period (2π/3 for three lobes); at each step the sheet relaxes from
#    the last shape. The pattern returns to itself; we measure how far the sheet has turned
#    about its axis, and draw the path of material points on the rim.
#
# Part 1 is the bundled scene `twister_six_lobes`, run through `fem_morph.scenes`. Parts 2
# and 3 call the library: the cookie's radius is measured here from the members' own flat
# outlines (the bundled scene `twister_cookie_cutter` runs the cookie cutter on the disk of
# radius 0.998 measured at 6k cells), and the loop works on the cookie's shell.
#
# This demo emphasizes
# - `transfer.sample_cells` to move a per-cell λ to another mesh (and to rotate it);
# - `shell.Shell` used directly for a path of programmed metrics (set_abar, minimise);
# - `analysis.kabsch` for the net rotation of the sheet.

import argparse
import math
from pathlib import Path

import numpy as np
from mpi4py import MPI

from fem_morph import (
    analysis,
    directors,
    inverse,
    io,
    meshing,
    metric,
    plotting,
    scenes,
    shell,
    targets,
    transfer,
)
from fem_morph.minimise import MinimiseOptions, follow_path

Lambda, nu, Gamma, t = 0.85, 0.5, 0.005, 0.01
taus = [0.0, 0.5, 1.0]
n_triangles = 6000
n_loop = 24                               # rotation steps per period

parser = argparse.ArgumentParser()
parser.add_argument("--out", default="output")
parser.add_argument("--quick", action="store_true", help="coarse, few steps: for tests")
args = parser.parse_args()
if args.quick:
    n_triangles, n_loop = 1200, 6
out = Path(args.out)
comm = MPI.COMM_WORLD
report = {}


def rim_fourier(positions, reference, r_rim, axis=None):
    """Complex Fourier coefficients c_m (m = 0..8) of ρ(Θ) along the rim (nodes with reference
    radius > 0.999 r_rim, ordered by reference angle Θ), ρ measured from the line through the
    centroid along ``axis`` (default: the shape's direction of least spread)."""
    X = np.vstack(comm.allgather(reference))
    P = np.vstack(comm.allgather(positions))
    rim = np.hypot(X[:, 0], X[:, 1]) > 0.999 * r_rim
    th = np.arctan2(X[rim, 1], X[rim, 0])
    o = np.argsort(th)
    c, _, V = analysis.principal_axes(P, MPI.COMM_SELF)
    axis = V[:, 0] if axis is None else np.asarray(axis, float)
    Q = P[rim][o] - c
    rho = np.linalg.norm(Q - np.outer(Q @ axis, axis), axis=1)
    g = np.linspace(-np.pi, np.pi, 256, endpoint=False)
    return np.fft.rfft(np.interp(g, th[o], rho, period=2 * np.pi))[:9] / len(g)


# ## 1. The six-lobe twister relaxes without its symmetry
# The bundled scene `twister_six_lobes` (`fem-morph run twister_six_lobes`): the τ = 1 twister
# with six lobes relaxed at t = 0.01 on its reference disk (here with a node at the centre);
# run through `fem_morph.scenes`
# into `<out>/twister_six_lobes/` (`relaxed.png` coloured by W, `positions.npz`), the rim's
# modes measured and the target and the relaxed shape drawn from that folder.
six = scenes.load(scenes.find("twister_six_lobes"), [  # a node at the defect, as the cookie's
    f"domain.n_triangles={n_triangles}", "domain.embed_center=true"])
folder6 = out / "twister_six_lobes"
relax6 = scenes.run(six, folder6, comm=comm, verbosity=0, overwrite=True)["results"]["relax"]
R6 = targets.twister_map(six.target.params["tau"], Lambda, nu, lobes=six.target.params["lobes"])
run6 = np.load(folder6 / "positions.npz")  # every rank reads the gathered nodes
X6, P6 = run6["reference"], run6["positions"][-1]
mine = slice(comm.rank, None, comm.size)  # rim_fourier and distance gather over the ranks
m_target = np.abs(rim_fourier(R6(X6[mine]), X6[mine], 1.0))
m_relax = np.abs(rim_fourier(P6[mine], X6[mine], 1.0))
d6 = relax6["distance_to_target"]
report["six_lobe"] = {"relax_converged": relax6["converged"], "relax_its": relax6["iterations"],
                      "rms_to_target": d6["rms"], "max_to_target": d6["max"],
                      "rim_modes_target": m_target.tolist(), "rim_modes_relaxed": m_relax.tolist(),
                      "run_folder": str(folder6)}
plotting.shape_png(out / "six_lobe_target.png", R6(X6), run6["cells"],
                   title="six-lobe twister: target")
plotting.shape_png(out / "six_lobe_relaxed.png", P6, run6["cells"],
                   title="six-lobe twister: bend relaxation")

# ## 2. The cookie cutter
target = targets.twister(0.0, Lambda, nu, n_triangles=n_triangles, embed_center=False)
problem = inverse.InverseProblem(target, directors.azimuthal(), nu, Gamma=Gamma)
members = {}


def set_member(tau):
    targets.remap(target, targets.twister_map(tau, Lambda, nu), params={"tau": tau})


def keep(tau, res):
    """Each member's flat sheet (λ and the target over it) and the inner radius of its rim."""
    sheet = inverse.flat_sheet(target, res, directors.azimuthal())
    loop = meshing.boundary_loops(sheet.mesh)[0]
    members[tau] = {"sheet": sheet, "r_edge": float(np.hypot(*loop.T).min()),
                    "converged": res.converged, "lam": np.asarray(sheet.lam),
                    "centroids": meshing.cell_vertices(sheet.mesh).mean(axis=1)}


problem.solve_family(set_member, taus, on_member=keep)
r_cookie = min(m["r_edge"] for m in members.values())
cookie = meshing.disk(r_cookie, n_triangles=n_triangles // 2)
report["cookie"] = {"radius": r_cookie, "members": {}}
for tau, m in members.items():
    cut = inverse.carry_pattern(m["sheet"], cookie, meshing.Disk(r_cookie))
    lam = cut.lam
    act = shell.activate(cookie, directors.azimuthal(), nu, lam, t, perturbation=-0.01)
    d = analysis.distance(act.positions, cut.target_of(act.reference), comm,
                          allow_reflection=False)
    report["cookie"]["members"][tau] = {"converged": act.converged, "its": act.iterations,
                                        "target_area_lost": 1 - cut.coverage, "rms_to_target":
                                        d["rms"], "max_to_target": d["max"]}
    plotting.surface_png(out / f"cookie_tau{tau:+.2f}.png", cookie, lam,
                         positions=act.shell.geometry_positions(), scalar_name="lambda",
                         title=f"cookie cutter r = {r_cookie:.3f}, tau = {tau:+.2f}")
    if tau == 1.0:
        loop_shell, loop_start = act.shell, act

# ## 3. The non-reciprocal loop: the τ = 1 pattern rotated through one period
#
# λ_a(x) = λ(R(−a) x) on the cookie disk, a = 0 … 2π/3 in n_loop steps, each relaxed from the
# last shape. We record the lobes' angle (phase of the rim's m = 3 Fourier mode, which should
# follow a), and the paths of rim material points; the loop closes when the pattern does.
period = 2 * math.pi / 3
psi = directors.azimuthal().psi(loop_shell.centroids)
X = loop_shell.X[: loop_shell.n_nodes]
states, phases = [loop_shell.positions()], []


def lobe_angle(P):
    """Angle of the lobes: the phase of the rim's m = 3 mode about the pinned frame's z axis
    (the shell's pins keep the tangent plane at the centre horizontal)."""
    return -np.angle(rim_fourier(P, X, r_cookie, axis=(0, 0, 1))[3]) / 3


phases.append(lobe_angle(states[0]))


def rotate_pattern(a):
    """Program λ_a(x) = λ(R(−a) x), the τ = 1 pattern turned by a about the axis."""
    c, s = math.cos(a), math.sin(a)
    back = loop_shell.centroids @ np.array([[c, s], [-s, c]]).T  # rows R(−a) x
    lam_a = transfer.sample_cells(members[1.0]["lam"], members[1.0]["centroids"], back, comm)
    loop_shell.set_abar(metric.abar(psi, lam_a, nu))


energies = [loop_start.energy]


def keep_state(a, res):
    if any(abs(a - k * period / n_loop) < 1e-12 for k in range(1, n_loop + 1)):
        states.append(loop_shell.positions())
        phases.append(lobe_angle(states[-1]))
        energies.append(sum(loop_shell.energies()))


# the requested rotations, each from the last shape; follow_path subdivides a step that fails
path = follow_path(loop_shell.problem, rotate_pattern, t_values=[k * period / n_loop for k in
                                                                 range(1, n_loop + 1)],
                   options=MinimiseOptions(method="auto", max_it=100, gtol=1e-10, rtol=1e-8),
                   on_step=keep_state)
if not path.converged:
    raise SystemExit(f"the loop stopped: {path.reason}")
turns = np.degrees(np.unwrap(3 * np.array(phases)) / 3 - phases[0])
rim = np.flatnonzero(np.hypot(X[:, 0], X[:, 1]) > 0.999 * r_cookie)
paths = np.stack([S[rim] for S in states])  # (steps + 1, n_rim, 3)
xy = paths[:, :, :2]
enclosed = 0.5 * np.abs(np.sum(xy[:-1, :, 0] * xy[1:, :, 1] - xy[1:, :, 0] * xy[:-1, :, 1],
                               axis=0))  # shoelace area of each closed rim-point path
report["loop"] = {"steps": n_loop, "period_deg": math.degrees(period),
                  "lobe_turn_deg": turns.tolist(), "energies": energies,
                  "closure_rms": analysis.distance(states[-1], states[0], comm,
                                                   aligned=True)["rms"],
                  "rim_path_area_mean": comm.allreduce(float(enclosed.sum())) /
                  max(comm.allreduce(len(enclosed)), 1)}
curves = [(np.linspace(0, math.degrees(period), n_loop + 1), turns, "lobes"),
          (np.linspace(0, math.degrees(period), n_loop + 1),
           np.linspace(0, math.degrees(period), n_loop + 1), "pattern")]
plotting.line_plot(out / "loop_lobe_angle.png", curves, xlabel="pattern rotation (deg)",
                   ylabel="lobe rotation (deg)", title="tau = 1 pattern turned one period",
                   markers=True)
if len(rim):
    plotting.line_plot(out / f"loop_rim_paths_rank{comm.rank}.png",
                       [(xy[:, j, 0], xy[:, j, 1], f"rim node {j}") for j in range(min(4, len(rim)))],
                       xlabel="x", ylabel="y", title="rim material points over one period")
io.write_json(out / "twister_extras.json", report)
if comm.rank == 0:
    print(report)
