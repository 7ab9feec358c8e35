"""Hard cases for the λ-inverse solver and the forward shell: where they
must converge to a checked answer, and where they must say clearly that they did not.

One row per case: converged, iterations, time, W_s fractions, λ range, pin distance, the
reason the result carries (what the user is told) and a check against the expected answer.

    .venv/bin/python benchmarks/bench_hard_cases.py --quick      # ~1200 triangles
    .venv/bin/python benchmarks/bench_hard_cases.py              # ~4000 triangles
    .venv/bin/python benchmarks/bench_hard_cases.py --only a,b   # some groups

Writes bench-results/hard_cases.md (the table) and bench-results/hard_cases.json.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import provenance  # benchmarks/provenance.py: the sidecars scripts/stale.py reads

import fem_morph  # noqa: F401  (before dolfinx: VTK/OpenGL load order)
from fem_morph import analysis, directors, inverse, meshing, revolution, shell, targets
from fem_morph.cases import TwoCircles, cone_c_for_pin, poor_mesh_cone, smooth_field
from fem_morph.minimise import minimise
from fem_morph.revolution import cone_angle

ROOT = Path(__file__).resolve().parents[1]
LAMBDA, NU = 0.85, 0.5


# ----------------------------------------------------------------------------- helpers
def lam_err(res, Lambda, r_min=0.3):
    r = np.hypot(*res.flat_centroids.T)
    m = r > r_min
    e = np.abs(res.lam_cells[m] - Lambda)
    return float(e.max()), float(e.mean())


def row_from(res, case, group, expect, check, extra=None, n_cells=None):
    s = res.stats
    row = {
        "group": group, "case": case, "cells": s.get("n_cells", n_cells),
        "converged": bool(res.converged), "iterations": int(res.iterations),
        "time_s": float(res.time), "ws_lt_1e-2": s["frac_ws_lt_1e-2"],
        "ws_lt_1e-3": s["frac_ws_lt_1e-3"], "ws_max": s["ws_max"],
        "lam_min": s["lam_min"], "lam_max": s["lam_max"],
        "pin_distance_max": s.get("pin_distance_max", 0.0),
        "reason": res.reason, "expect": expect, "check": check,
        "method": res.minimiser.get("method", ""),
    }
    att = res.minimiser.get("attempts") or []
    if att:
        row["check"] = f"[{att[0]['method']} first: {att[0]['reason']}, {att[0]['iterations']} it] " \
            + row["check"]
    row.update(extra or {})
    return row


def row_refused(case, group, expect, exc):
    return {"group": group, "case": case, "cells": None, "converged": False, "iterations": 0,
            "time_s": 0.0, "ws_lt_1e-2": None, "ws_lt_1e-3": None, "ws_max": None,
            "lam_min": None, "lam_max": None, "pin_distance_max": None,
            "reason": f"refused: {type(exc).__name__}: {exc}", "expect": expect,
            "check": "refused before solving", "method": ""}


def verdict(res, tol_frac=0.99):
    """What the W_s statistics say, in words (the user's reading of the result)."""
    f3 = res.stats["frac_ws_lt_1e-3"]
    if not res.converged:
        return "not converged"
    if f3 >= tol_frac:
        return f"exact to W_s<1e-3 in {100 * f3:.1f}% of cells"
    return f"minimum is NOT an exact solution (W_s<1e-3 in only {100 * f3:.1f}%)"


# ----------------------------------------------------------------------------- cases
def case_a(n):
    """Pinned boundary, ν > 0 (no solution expected) vs ν < 0 (solvable). Target: a paraboloid
    cap z = ρ²/2, ρ ≤ 1, uniform director, boundary pinned to the unit circle."""
    rows = []
    for nu in (0.5, -0.5):
        t = targets.paraboloid(1.0, 1.0, n_triangles=n)
        free = inverse.solve(t, directors.uniform(0.0), nu, Gamma=0.005, max_it=200)
        rows.append(row_from(free, f"paraboloid a=1, uniform ψ=0, ν={nu:+g}, free boundary",
                             "a", "solvable (no pin)", verdict(free)))
        t = targets.paraboloid(1.0, 1.0, n_triangles=n)
        res = inverse.solve(t, directors.uniform(0.0), nu, Gamma=0.005, max_it=200,
                            pin=meshing.Disk(1.0))
        exp = "no exact solution (hyperbolic, ν>0)" if nu > 0 else "solvable (elliptic, ν<0)"
        rows.append(row_from(res, f"paraboloid a=1, uniform ψ=0, ν={nu:+g}, pinned to r=1",
                             "a", exp, verdict(res)))
    # the twister of the brief: τ = 0.75 pinned to the unit circle, ν = ±1/2
    for nu in (0.5, -0.5):
        t = targets.twister(0.75, LAMBDA, nu, n_triangles=n, embed_center=False)
        res = inverse.solve(t, directors.azimuthal(), nu, Gamma=0.005, max_it=300,
                            pin=meshing.Disk(1.0))
        exp = "no exact solution expected (ν>0)" if nu > 0 else "solvable? (ν<0; defect)"
        rows.append(row_from(res, f"twister τ=0.75, azimuthal, ν={nu:+g}, pinned to r=1",
                             "a", exp, verdict(res)))
    return rows


def case_b(n):
    """Cone pinned to a circle of radius r_p ≠ 1 (natural radius 1): λ must follow
    λ^(1+ν) = sin β + c/r^(1+ν), c from r_p; divergence at the defect cut off by h and Γ."""
    rows = []
    for nu, r_p, Gamma, nn in ((0.5, 0.9, 0.0005, n), (-0.5, 0.9, 0.005, n),
                               (-0.5, 0.9, 0.0005, n), (-0.5, 0.9, 0.0005, 3 * n),
                               (-0.5, 0.8, 0.0005, n)):
        beta = targets.cone_semi_angle(LAMBDA, nu)
        t = targets.cone(LAMBDA, nu, n_triangles=nn, embed_center=False)
        res = inverse.solve(t, directors.azimuthal(), nu, Gamma=Gamma, max_it=200,
                            pin=meshing.Disk(r_p))
        c = cone_c_for_pin(LAMBDA, nu, r_p)
        r = np.hypot(*res.flat_centroids.T)
        lam_cf = revolution.pinned_cone_lambda(r, beta, c, nu)
        m = r > 0.3
        rel = np.abs(res.lam_cells[m] / lam_cf[m] - 1)
        rel0 = np.abs(LAMBDA / lam_cf[m] - 1).mean()   # the unpinned answer λ = Λ, for scale
        # least-squares c from the FE λ(r) over r > 0.3 (linear in c)
        A = r[m] ** -(1 + nu)
        bvec = res.lam_cells[m] ** (1 + nu) - math.sin(beta)
        c_fit = float(A @ bvec / (A @ A))
        inner = r < 2 * t.sheet.h
        lam_tip = float(res.lam_cells[inner].max()) if inner.any() else math.nan
        cf_tip = float(revolution.pinned_cone_lambda(np.array([r[inner].min()]), beta, c, nu)[0]) \
            if inner.any() else math.nan
        check = (f"c={c:.4f}, fitted {c_fit:.4f}; r>0.3: max/mean |λ/λ_cf−1| = "
                 f"{rel.max():.3f}/{rel.mean():.4f} (λ=Λ would give mean {rel0:.3f}); tip: FE "
                 f"λ_max {lam_tip:.2f} vs closed form {cf_tip:.2f} at r={r[inner].min():.3f} "
                 f"(h={t.sheet.h:.3f})")
        exp = ("closed form exists; ν>0: hyperbolic" if nu > 0 else
               "solvable; λ → ∞ at the tip (cut off)")
        rows.append(row_from(res, f"cone Λ={LAMBDA}, ν={nu:+g}, pinned to r={r_p}, Γ={Gamma:g}",
                             "b", exp, check,
                             extra={"c": c, "c_fit": c_fit, "rel_err_max": float(rel.max()),
                                    "rel_err_mean": float(rel.mean()), "lam_tip": lam_tip}))
    return rows


def case_c(n):
    """Annular target (truncated cone Λ = 0.85, 0.3 ≤ R ≤ 1): one or both boundaries pinned.
    ν = −1/2 (elliptic, where a single pin works) isolates the two-boundary effect."""
    rows = []
    for nu, label, pin, exp in [
        (-0.5, "outer pinned to r=1 (natural)", inverse.Pin(meshing.Disk(1.0)),
         "solvable: λ = Λ"),
        (-0.5, "outer pinned to r=0.9", inverse.Pin(meshing.Disk(0.9)),
         "solvable: closed form, c from r_out"),
        (+0.5, "outer pinned to r=0.9", inverse.Pin(meshing.Disk(0.9)),
         "closed form exists; ν>0: hyperbolic"),
        (-0.5, "both pinned, natural radii 0.3 & 1", inverse.Pin(TwoCircles(0.3, 1.0),
                                                                 tags=(1, 2)),
         "solvable: λ = Λ (compatible radii)"),
        (-0.5, "both pinned, natural radii, k=1e5",
         inverse.Pin(TwoCircles(0.3, 1.0), tags=(1, 2), stiffness=1e5),
         "solvable: λ = Λ (compatible radii)"),
        (-0.5, "both pinned, natural radii, tol=h²/(4 r_in)",
         inverse.Pin(TwoCircles(0.3, 1.0), tags=(1, 2), tol=meshing.h_for_count(
             meshing.Annulus(0.3, 1.0).area(), n) ** 2 / 1.2),
         "solvable: λ = Λ (compatible radii)"),
        (-0.5, "both pinned, r_in 0.3→0.25, r_out 1", inverse.Pin(TwoCircles(0.25, 1.0),
                                                                  tags=(1, 2)),
         "no exact solution (c fixed by outer)"),
    ]:
        t = targets.from_map(meshing.Annulus(0.3, 1.0), targets.twister_map(0.0, LAMBDA, nu), n,
                             name="truncated cone")
        res = inverse.solve(t, directors.azimuthal(), nu, Gamma=0.0005, max_it=200, pin=pin)
        r = np.hypot(*res.flat_centroids.T)
        c = cone_c_for_pin(LAMBDA, nu, pin.curve.radius) if isinstance(pin.curve,
                                                                       meshing.Disk) else 0.0
        cf = revolution.pinned_cone_lambda(r, targets.cone_semi_angle(LAMBDA, nu), c, nu)
        rel = np.abs(res.lam_cells / cf - 1)
        rows.append(row_from(res, f"annulus 0.3–1 truncated cone, ν={nu:+g}, {label}", "c", exp,
                             f"{verdict(res)}; vs closed form (c={c:.4f}): max/mean "
                             f"|λ/λ_cf−1| {rel.max():.3f}/{rel.mean():.4f}; flat r range "
                             f"{r.min():.3f}–{r.max():.3f}",
                             extra={"rel_err_max": float(rel.max()),
                                    "rel_err_mean": float(rel.mean())}))
    return rows


# meshing.Rectangle used to take sqrt(0) in UFL (NaN gradient for nodes inside the square);
# the regularisation this study wrote here now lives in meshing itself.
SmoothRectangle = meshing.Rectangle


def case_d(n):
    """Sharp corners in the pin curve, ν = −1/2 (the case where pinning is expected to work)."""
    rows = []
    nu = -0.5
    side = math.sqrt(math.pi)  # the square of the unit disk's area
    R = targets.twister_map(0.0, LAMBDA, nu)
    hexr = math.sqrt(2 * math.pi / (3 * math.sqrt(3)))
    hexagon = meshing.Polygon([(hexr * math.cos(k * math.pi / 3), hexr * math.sin(k * math.pi / 3))
                               for k in range(6)])
    # 1: disk cone pinned to a square / hexagon (corners only in the flat pinned state)
    for label, curve in (("square side √π (meshing.Rectangle)", meshing.Rectangle(side, side)),
                         ("square side √π (smooth-sqrt Rectangle)", SmoothRectangle(side, side)),
                         ("regular hexagon, same area (meshing.Polygon)", hexagon)):
        t = targets.cone(LAMBDA, nu, n_triangles=n, embed_center=False)
        res = inverse.solve(t, directors.azimuthal(), nu, Gamma=0.005, max_it=200,
                            pin=curve)
        rows.append(row_from(res, f"disk cone ν={nu:+g} pinned to {label}", "d",
                             "unknown (corners only in the flat state)", verdict(res)))
    # 2: square patch of the cone, pinned to its own square (corners in both; exact u = X)
    sq = [(-0.8, -0.8), (0.8, -0.8), (0.8, 0.8), (-0.8, 0.8)]
    for label, curve in (("own square (meshing.Rectangle)", meshing.Rectangle(1.6, 1.6)),
                         ("own square (meshing.Polygon)", meshing.Polygon(sq)),
                         ("own square (smooth-sqrt Rectangle)", SmoothRectangle(1.6, 1.6)),
                         ("0.9× square (smooth-sqrt Rectangle)", SmoothRectangle(1.44, 1.44))):
        t = targets.from_map(meshing.Rectangle(1.6, 1.6), R, n, name="square cone patch")
        res = inverse.solve(t, directors.azimuthal(), nu, Gamma=0.005, max_it=200, pin=curve)
        emax, emean = lam_err(res, LAMBDA, 0.3)
        rows.append(row_from(res, f"square cone patch ν={nu:+g} pinned to {label}", "d",
                             "solvable: u = X, λ = Λ" if "own" in label else "unknown",
                             f"{verdict(res)}; |λ−Λ| (r>0.3) max/mean {emax:.3f}/{emean:.4f}"))
    return rows


def radial_cone_map(Lambda, nu):
    """The cone a disk with the radial director makes at λ = Λ > 1: circles scale by Λ^(−ν),
    radii by Λ, so ρ = Λ^(−ν) R, slant s = Λ R, sin β = Λ^(−(1+ν))."""
    s = Lambda ** (-(1 + nu))
    if not 0 < s < 1:
        raise ValueError(f"radial director at Λ = {Lambda}, ν = {nu}: Λ^-(1+ν) = {s:.3g} ≥ 1")
    beta = math.asin(s)

    def R(X):
        Rr, Th = np.hypot(*X.T), np.arctan2(X[:, 1], X[:, 0])
        rho = Lambda**(-nu) * Rr
        return np.stack([rho * np.cos(Th), rho * np.sin(Th), -Lambda * Rr * math.cos(beta)], 1)

    return R, beta


def case_e(n):
    """Extreme λ: cones from Λ far from 1."""
    rows = []
    for Lam, G in ((0.5, 0.005), (0.5, 5e-5), (0.2, 0.005), (0.2, 5e-5)):
        t = targets.cone(Lam, NU, n_triangles=n, embed_center=False)
        res = inverse.solve(t, directors.azimuthal(), NU, Gamma=G, max_it=200)
        emax, emean = lam_err(res, Lam, 0.3)
        beta = math.degrees(targets.cone_semi_angle(Lam, NU))
        rows.append(row_from(res, f"cone Λ={Lam} (β={beta:.1f}°), azimuthal, ν={NU}, Γ={G:g}", "e",
                             f"solvable: λ = {Lam}",
                             f"{verdict(res)}; |λ−Λ| (r>0.3) max/mean {emax:.3f}/{emean:.4f}",
                             extra={"err_max": emax, "err_mean": emean}))
    try:
        targets.cone(1.8, NU, n_triangles=n, embed_center=False)
        rows.append({"group": "e", "case": "cone Λ=1.8 azimuthal", "reason": "built (!)"})
    except Exception as e:  # noqa: BLE001 — the message is the row
        rows.append(row_refused(f"cone Λ=1.8, azimuthal, ν={NU} (Λ^(1+ν) ≥ 1)", "e",
                                "no such cone: must be refused", e))
    for Lam, G in ((1.8, 0.005), (1.8, 5e-5)):
        R, beta = radial_cone_map(Lam, NU)
        t = targets.from_map(meshing.Disk(1.0), R, n, name="radial cone")
        res = inverse.solve(t, directors.radial(), NU, Gamma=G, max_it=200)
        emax, emean = lam_err(res, Lam, 0.3)
        rows.append(row_from(res, f"cone Λ={Lam} (β={math.degrees(beta):.1f}°), radial "
                             f"director, ν={NU}, Γ={G:g}", "e", f"solvable: λ = {Lam}",
                             f"{verdict(res)}; |λ−Λ| (r>0.3) max/mean {emax:.3f}/{emean:.4f}",
                             extra={"err_max": emax, "err_mean": emean}))
    return rows


def case_f(n):
    """Poor meshes: reference nodes moved at random until the minimum angle is < 10°."""
    rows = []
    for target_angle, seed in ((9.0, 1), (3.0, 2)):
        t, q = poor_mesh_cone(n, target_angle, seed)
        res = inverse.solve(t, directors.azimuthal(), NU, Gamma=0.005, max_it=200)
        emax, emean = lam_err(res, LAMBDA, 0.3)
        rows.append(row_from(res, f"cone, perturbed mesh: min angle {q['min_angle_deg']:.1f}°,"
                             f" max aspect {q['max_aspect']:.1f}", "f", "solvable: λ = Λ",
                             f"{verdict(res)}; |λ−Λ| (r>0.3) max/mean {emax:.3f}/{emean:.4f}",
                             extra={"min_angle_deg": q["min_angle_deg"],
                                    "max_aspect": q["max_aspect"], "err_max": emax,
                                    "err_mean": emean}))
    return rows


def case_g(n):
    """Perturbed starts on the cone (free boundary): u = X + δ, λ ~ U[0.7, 1.3] per cell;
    lm vs tao vs auto from the same start."""
    rows = []
    t = targets.cone(LAMBDA, NU, n_triangles=n, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), NU, Gamma=0.005)
    ncell = len(prob.W.sub(1).dofmap.list.array)
    # iid nodal noise of size 0.05 on a mesh with h ≈ 0.08 folds triangles: refused
    rng = np.random.default_rng(0)
    try:
        prob.reset(flat_xy=t.X + rng.uniform(-0.05, 0.05, t.X.shape), lam=1.0)
        rows.append({"group": "g", "case": "iid noise 0.05", "reason": "accepted"})
    except Exception as e:  # noqa: BLE001
        rows.append(row_refused(f"cone, start u = X + iid U[−0.05, 0.05] per node "
                                f"(h={t.sheet.h:.3f})", "g",
                                "folded start must be refused", e))
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        du = smooth_field(t.X, 0.05, rng)
        lam0 = rng.uniform(0.7, 1.3, ncell)
        for method in ("lm", "tao", "auto"):
            prob.reset(flat_xy=t.X + du, lam=lam0)
            res = prob.solve(method=method, max_it=200)
            emax, emean = lam_err(res, LAMBDA, 0.3)
            rows.append(row_from(res, f"cone, smooth δu (‖δu‖∞=0.05) + λ₀~U[0.7,1.3], "
                                 f"seed {seed}, method={method}", "g", "solvable: λ = Λ",
                                 f"E={res.energy:.6e}; |λ−Λ| (r>0.3) max/mean "
                                 f"{emax:.3f}/{emean:.4f}",
                                 extra={"energy": res.energy, "err_max": emax}))
    return rows


def case_h(n):
    """Γ from 1e-6 to 1e-1 on the cone (free boundary)."""
    rows = []
    t = targets.cone(LAMBDA, NU, n_triangles=n, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), NU, Gamma=0.005)
    for G in (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1):
        prob.set_Gamma(G)
        prob.reset()
        res = prob.solve(max_it=200)
        emax, emean = lam_err(res, LAMBDA, 0.3)
        rows.append(row_from(res, f"cone Λ={LAMBDA}, ν={NU}, Γ={G:g}", "h", "solvable: λ = Λ",
                             f"|λ−Λ| (r>0.3) max/mean {emax:.4f}/{emean:.5f}",
                             extra={"Gamma": G, "err_max": emax, "err_mean": emean}))
    return rows


def _shell_row(case, expect, r=None, beta=None, exact=None, exc=None, extra=None):
    if exc is not None:
        return {"kind": "shell", "case": case, "converged": False, "iterations": 0,
                "time_s": 0.0, "reason": f"refused: {type(exc).__name__}: {exc}",
                "expect": expect, "check": "refused before solving"}
    rms = None
    if isinstance(beta, analysis.Fit):
        beta, rms = beta.params["beta"], beta.rms
    err = (math.degrees(beta - exact) if beta is not None and exact is not None
           else None)
    row = {"kind": "shell", "case": case, "cells": r.shell.n_cells_global if r.shell else None,
           "converged": bool(r.converged), "iterations": int(r.iterations),
           "time_s": float(r.time), "stretch_fraction": r.stretch_fraction,
           "n_failed": r.n_failed, "t_reached": r.t_reached, "reason": r.reason,
           "expect": expect,
           "check": "" if err is None else f"β error {err:+.3f}° (fit RMS {rms:.1e})",
           "beta_error_deg": err}
    row.update(extra or {})
    return row


def case_s(n):
    """Forward shell: thin sheets down to t = 0.001, extreme λ, ν = 0, a poor mesh, an
    exactly flat start, bad input."""
    rows = []
    az = directors.azimuthal()
    mesh = meshing.disk(1.0, n_triangles=n)
    for t, tp in ((0.01, None), (0.003, None), (0.001, None), (0.003, "auto"), (0.001, "auto")):
        r = shell.activate(mesh, az, NU, LAMBDA, t, thickness_path=tp)
        b = analysis.cone_fit(r.positions) if r.converged else None
        how = "λ path at t" if tp is None else "default: λ path at 0.01, then thinned"
        rows.append(_shell_row(f"cone Λ={LAMBDA}, ν={NU}, t={t:g} ({how})",
                               "β = arcsin Λ^(1+ν)", r, b, float(cone_angle(LAMBDA, NU))))
        if t == 0.01:
            ref = r
    sh = ref.shell  # the same branch, thinner: continuation in t
    its, t0 = 0, time.perf_counter()
    for t in (0.003, 0.001):
        sh.set_thickness(t)
        m = minimise(sh.problem, method="auto", max_it=100)
        its += m.iterations
        f = analysis.cone_fit(sh.positions())
        err = math.degrees(f.params["beta"] - float(cone_angle(LAMBDA, NU)))
        rows.append({"kind": "shell", "case": f"cone t=0.01 → {t:g} (continued in t)",
                     "cells": sh.n_cells_global, "converged": m.converged, "iterations": its,
                     "time_s": time.perf_counter() - t0, "stretch_fraction": None,
                     "reason": m.reason, "expect": "β = arcsin Λ^(1+ν)",
                     "check": f"β error {err:+.3f}° (fit RMS {f.rms:.1e})"})
    for lam, nu in ((0.5, NU), (0.7, 0.0)):
        r = shell.activate(mesh, az, nu, lam, 0.01)
        b = analysis.cone_fit(r.positions) if r.converged else None
        rows.append(_shell_row(f"cone Λ={lam}, ν={nu:g}, t=0.01", "β = arcsin Λ^(1+ν)", r, b,
                               float(cone_angle(lam, nu))))
    # strong cones on a coarse disk: the default path (at t = 0.01) against a thicker path
    # (t = 0.03, then thinned), which can choose another branch (oval cones: docs/hard-cases.md)
    coarse = meshing.disk(1.0, n_triangles=800, embed_center=True)
    for lam in (0.8, 0.7):
        for how, kw in (("one path, at 0.01: branches=1", {"branches": 1}),
                        ("one path, at 0.03, thinned",
                         {"thickness_path": shell.auto_thickness_path(0.01, start=0.03)}),
                        ("default: both paths, the lower kept", {})):
            r = shell.activate(coarse, az, NU, lam, 0.01, **kw)
            b = analysis.cone_fit(r.positions) if r.converged else None
            row = _shell_row(f"strong cone Λ={lam}, ν={NU}, t=0.01 ({how})",
                             "β = arcsin Λ^(1+ν)", r, b, float(cone_angle(lam, NU)),
                             extra={"energy": r.energy})
            row["check"] += f"; Π = {r.energy:.4g}"
            rows.append(row)
    # a poor mesh: interior nodes moved at random until the smallest angle is below 10°
    poor = meshing.disk(1.0, n_triangles=n)
    X = poor.geometry.x
    rng = np.random.default_rng(1)
    inner = np.hypot(X[:, 0], X[:, 1]) < 0.98
    inner &= np.hypot(X[:, 0], X[:, 1]) > 1e-9  # keep the centre node (the defect)
    X[inner, :2] += rng.uniform(-0.36, 0.36, (int(inner.sum()), 2)) * poor.h
    q = meshing.quality(poor)
    r = shell.activate(poor, az, NU, LAMBDA, 0.01)
    b = analysis.cone_fit(r.positions) if r.converged else None
    rows.append(_shell_row(f"cone on a poor mesh (min angle {q['min_angle_deg']:.1f}°)",
                           "β = arcsin Λ^(1+ν)", r, b, float(cone_angle(LAMBDA, NU))))
    for case, kw in (("exactly flat start (perturbation 0)", {"perturbation": 0}),
                     ("thickness t = 0", {"thickness": 0.0}),
                     ("λ = −0.1", {"lam": -0.1})):
        args = {"lam": LAMBDA, "thickness": 0.01, **kw}
        try:
            r = shell.activate(mesh, az, NU, args.pop("lam"), args.pop("thickness"), **args)
            rows.append(_shell_row(case, "refused", r))
        except shell.ShellInputError as e:
            rows.append(_shell_row(case, "refused", exc=e))
    return rows


def shell_table(rows) -> str:
    head = ("| # | case | cells | conv | it | time s | stretch fraction | expected | "
            "what the user is told (reason) | check |")
    lines = [head, "|" + "---|" * 10]
    for i, r in enumerate(rows):
        lines.append("| " + " | ".join([
            f"s{i}", r["case"], _num(r.get("cells"), "{}"),
            "yes" if r.get("converged") else "**no**", str(r.get("iterations", "")),
            _num(r.get("time_s"), "{:.1f}"), _num(r.get("stretch_fraction"), "{:.2f}"),
            r.get("expect", ""), " ".join(str(r.get("reason", "")).split()).replace("|", "\\|"),
            r.get("check", "")]) + " |")
    return "\n".join(lines)


CASES = {"a": case_a, "b": case_b, "c": case_c, "d": case_d, "e": case_e, "f": case_f,
         "g": case_g, "h": case_h, "s": case_s}


# ----------------------------------------------------------------------------- output
def _pct(v):
    return "–" if v is None else f"{100 * v:.1f}"


def _num(v, fmt="{:.3g}"):
    return "–" if v is None else fmt.format(v)


def table(rows) -> str:
    head = ("| # | case | cells | conv | it | time s | W_s<1e-2 % | W_s<1e-3 % | max W_s | λ range "
            "| pin dist | expected | what the user is told (reason) | check |")
    lines = [head, "|" + "---|" * 14]
    for i, r in enumerate(rows):
        lam = ("–" if r.get("lam_min") is None else f"{r['lam_min']:.3f}–{r['lam_max']:.3f}")
        lines.append("| " + " | ".join([
            f"{r['group']}{i}", r["case"], _num(r.get("cells"), "{}"),
            "yes" if r.get("converged") else "**no**", str(r.get("iterations", "")),
            _num(r.get("time_s"), "{:.2f}"), _pct(r.get("ws_lt_1e-2")),
            _pct(r.get("ws_lt_1e-3")), _num(r.get("ws_max")), lam,
            _num(r.get("pin_distance_max"), "{:.1e}"), r.get("expect", ""),
            " ".join(str(r.get("reason", "")).split()).replace("|", "\\|"),
            " ".join(str(r.get("check", "")).split()).replace("|", "\\|"),
        ]) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="~1200 triangles (default ~4000)")
    ap.add_argument("--only", default="", help="comma-separated groups, e.g. a,b")
    ap.add_argument("--out", default=str(ROOT / "bench-results" / "hard_cases.md"))
    args = ap.parse_args(argv)
    n = 1200 if args.quick else 4000
    groups = [g for g in (args.only.split(",") if args.only else CASES) if g]
    rows = []
    t0 = time.perf_counter()
    for g in groups:
        tg = time.perf_counter()
        try:
            new = CASES[g](n)
        except Exception as e:  # noqa: BLE001 — a crashing case is a row, not a lost run
            traceback.print_exc()
            new = [{"group": g, "case": f"group {g} crashed", "reason": f"{type(e).__name__}: "
                    f"{e}", "check": "benchmark error"}]
        rows += new
        print(f"[{g}] {len(new)} rows in {time.perf_counter() - tg:.1f} s", flush=True)
        for r in new:
            print(f"   {r['case']}: conv={r.get('converged')} it={r.get('iterations')} "
                  f"W<1e-3={r.get('ws_lt_1e-3')} λ=({r.get('lam_min')}, {r.get('lam_max')}) "
                  f"reason={r.get('reason')} | {r.get('check')}", flush=True)
    total = time.perf_counter() - t0
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = "benchmarks/bench_hard_cases.py" + (" --quick" if args.quick else "") + \
        (f" --only {args.only}" if args.only else "")
    md = (f"# Hard cases for the λ-inverse solver\n\nCommand: `.venv/bin/python {cmd}` "
          f"(target ~{n} triangles; serial, 2 shared cores, times noisy); total "
          f"{total:.0f} s.\n\n" + table([r for r in rows if r.get("kind") != "shell"]) + "\n")
    srows = [r for r in rows if r.get("kind") == "shell"]
    if srows:
        md += ("\n## Forward shell\n\nCone from an azimuthal disk unless stated; β fitted "
               "with the tip (r < 0.15) excluded.\n\n" + shell_table(srows) + "\n")
    out.write_text(md)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1, default=float))
    for f in (out, out.with_suffix(".json")):
        provenance.write(f, ["fem_morph/inverse", "fem_morph/shell", "fem_morph/jit.py", "fem_morph/minimise",
                             "fem_morph/metric.py", "fem_morph/analysis.py", "fem_morph/cases.py",
                             "fem_morph/revolution", "fem_morph/targets.py", "fem_morph/meshing.py",
                             "benchmarks/bench_hard_cases.py"])
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
