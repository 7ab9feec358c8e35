"""Encoded Gauss curvature of ā (fem_morph/curvature.py) and the spherical designs.

Three independent routes are compared: the Brioschi formula with finite differences of the
numpy ā (error ~1e-9 with h = 2e-3, 4th-order stencils), closed forms (Cartan, derived in
docs/curvature.md), and Regge angle deficits of the programmed edge lengths on gmsh meshes,
whose pointwise error is O(h²) (measured; docs/curvature.md), so mesh checks use two sizes and
require the error to fall. Meshes: 1000 and 4000 triangles (≈0.2 s and 0.5 s each).
"""
import math

import numpy as np
import pytest

from fem_morph import curvature as cv, directors, meshing
from fem_morph.directors import DirectorDomainError

NU, LAM, R = 0.5, 0.85, 1.0  # ν, uniform Λ, target sphere radius of the designs
SIZES = (1000, 4000)  # two mesh sizes: h ≈ 0.075 and 0.038 on the unit-ish disks


def _points(rng, r_min, r_max, n=300, box=1.0):
    p = rng.uniform(-box, box, (4 * n, 2))
    r = np.hypot(*p.T)
    return p[(r > r_min) & (r < r_max)][:n]


@pytest.fixture(scope="module")
def disks():
    """Meshes of the radius-0.9 disk (node at the centre) at the two sizes."""
    return {n: meshing.disk(0.9, n_triangles=n) for n in SIZES}


@pytest.fixture(scope="module")
def designs():
    dA = cv.sphere_defect_director(R, LAM, NU)
    return dA, dA.director(), cv.sphere_smooth_director(R, LAM, NU)


def _wavy():
    """A generic smooth director (no symmetry) for the formula cross-checks."""
    return directors.Director("wavy", lambda x, y, lib: 0.7 * lib.sin(1.3 * x + 0.4 * y)
                              + 0.3 * x * y, lambda x, y: np.zeros(np.shape(x), bool),
                              "everywhere")


# ------------------------------------------------------------------ pointwise formulas
def test_brioschi_is_exact_on_known_surfaces():
    """Round sphere in geodesic polar coordinates (u = polar angle), K = 1, and a Euclidean
    metric in skewed linear coordinates, K = 0: the FD Brioschi error is ~1e-9."""
    def sphere(p):  # (u, v) = (colatitude, longitude): du² + sin²u dv²
        g = np.zeros((len(p), 2, 2))
        g[:, 0, 0], g[:, 1, 1] = 1.0, np.sin(p[:, 0]) ** 2
        return g

    p = np.column_stack([np.linspace(0.3, 2.8, 20), np.linspace(-1, 1, 20)])
    assert np.max(np.abs(cv.metric_K(sphere, p) - 1)) < 1e-7

    def skew(p):
        A = np.array([[2.0, 0.7], [0.7, 1.3]])
        return np.broadcast_to(A, (len(p), 2, 2))
    assert np.max(np.abs(cv.metric_K(skew, p))) < 1e-9


@pytest.mark.parametrize("lam,nu", [(0.7, 0.5), (1.2, 0.0), (0.8, -0.3), (1.1, 2.0)])
def test_closed_form_uniform_lambda_matches_brioschi(lam, nu):
    """K = (λ^(2ν) − λ^(-2)) Φ[ψ] for a generic ψ: agrees with Brioschi to FD error (≤ 1e-7 for
    |K| ~ 1). With the literature's λ-factor (λ^(-2ν) − λ²) it would not (checked too)."""
    xy = _points(np.random.default_rng(1), 0.0, 1.0)
    d = _wavy()
    Kb = cv.encoded_K(d, lam, nu, xy)
    Ku = cv.K_uniform(d, lam, nu, xy)
    assert np.max(np.abs(Kb)) > 0.1  # a real test: K is not ~0
    assert np.max(np.abs(Kb - Ku)) < 1e-7
    wrong = (lam ** (-2 * nu) - lam**2) * cv.director_factor(d, xy)
    assert np.max(np.abs(Kb - wrong)) > 1e-2


def test_conformal_factors_encode_constant_curvature():
    """ν = −1, λ = 2/(1 + r²): K = 1; λ = 4/(4 − |K| r²): K = −|K| (|K| = 2, r < 0.9 < 2/√2);
    Brioschi and −Δ ln λ/λ² to FD error (1e-7)."""
    xy = _points(np.random.default_rng(2), 0.0, 0.9)
    sphere = lambda p: 2 / (1 + np.sum(p**2, 1))  # noqa: E731
    hyper = lambda p: 4 / (4 - 2.0 * np.sum(p**2, 1))  # noqa: E731
    u = directors.uniform(0.3)
    assert np.max(np.abs(cv.encoded_K(u, sphere, -1.0, xy) - 1)) < 1e-7
    assert np.max(np.abs(cv.K_conformal(sphere, xy) - 1)) < 1e-7
    assert np.max(np.abs(cv.encoded_K(u, hyper, -1.0, xy) + 2)) < 1e-7
    assert np.max(np.abs(cv.K_conformal(hyper, xy) + 2)) < 1e-7


@pytest.mark.parametrize("n", SIZES)
def test_conformal_factors_on_the_mesh(disks, n):
    """Regge deficits of the same metrics: RMS error of K_v (vertices ≥ 0.1 from the rim)
    ≤ 0.03 at 1000 triangles, ≤ 0.008 at 4000 (measured 0.022, 0.0052: O(h²))."""
    tol = {1000: 0.03, 4000: 0.008}[n]
    for lam, K in ((lambda p: 2 / (1 + np.sum(p**2, 1)), 1.0),
                   (lambda p: 4 / (4 - 2.0 * np.sum(p**2, 1)), -2.0)):
        c = cv.mesh_K(disks[n], directors.uniform(), lam, -1.0)
        ok = c.interior(margin=0.1)
        assert np.sqrt(np.mean((c.K[ok] - K) ** 2)) < tol * abs(K)


# ------------------------------------------------------------------ the azimuthal cone
def test_azimuthal_encodes_zero_pointwise():
    """K = 0 for r ≥ 0.2 (Brioschi; 4th-order FD truncation ~ (h/r)⁴/r² ≈ 1e-6 at r = 0.2,
    measured ≤ 2e-6: tolerance 1e-5)."""
    xy = _points(np.random.default_rng(3), 0.2, 1.0)
    for lam, nu in ((LAM, NU), (1.3, 0.0)):
        assert np.max(np.abs(cv.encoded_K(directors.azimuthal(), lam, nu, xy))) < 1e-5


def test_azimuthal_encodes_zero_on_the_mesh_falling_with_h(disks):
    """RMS of K_v over vertices 0.3 ≤ r ≤ 0.8 falls ~h² (measured 0.070 → 0.015): < 0.1 and
    < 0.025 and by a factor > 3 for h halved."""
    rms = []
    for n in SIZES:
        c = cv.mesh_K(disks[n], directors.azimuthal(), LAM, NU, defect=(0, 0))
        ok = c.interior(margin=0.1, exclude_radius=0.3)
        rms.append(float(np.sqrt(np.mean(c.K[ok] ** 2))))
    assert rms[0] < 0.1 and rms[1] < 0.025 and rms[0] / rms[1] > 3, rms


@pytest.mark.parametrize("lam,nu", [(LAM, NU), (0.7, 0.0), (0.6, -0.5), (1.2, 0.5)])
def test_azimuthal_defect_concentrated_curvature(lam, nu):
    """Gauss–Bonnet loop: Ω = 2π(1 − λ^(1+ν)) = 2π(1 − sin β) to 1e-9 (λ^(1+ν) > 1: an
    anticone, Ω < 0)."""
    exact = 2 * math.pi * (1 - lam ** (1 + nu))
    assert abs(cv.loop_curvature(directors.azimuthal(), lam, nu) - exact) < 1e-9
    assert abs(cv.defect_curvature(math.pi / 2, lam, nu) - exact) < 1e-14


def test_azimuthal_defect_on_the_mesh(disks):
    """Mesh estimate (Σ δ over r < ¼ of the rim distance) → 2π(1 − sin β): |error| ≤ 0.02 at
    1000 and ≤ 2e-3 at 4000 triangles (measured 0.012, 6.4e-4); the bare fan deficit at the
    defect vertex is off by ~0.1 at every h (straight spokes through the singular point),
    which is why it is not used."""
    exact = 2 * math.pi * (1 - LAM ** (1 + NU))
    errs = []
    for n in SIZES:
        c = cv.mesh_K(disks[n], directors.azimuthal(), LAM, NU, defect=(0, 0))
        errs.append(abs(c.defect_deficit - exact))
    assert errs[0] < 0.02 and errs[1] < 2e-3 and errs[1] < errs[0], errs


def test_twisted_defect_closed_form():
    """Log spirals (α0 = 0.3, 0.6, 1.2): loop = 2π(1 − Q₀/λ^(1−ν)) to 1e-9, and this differs
    from the naive 2π(1 − √(Q₀/A₀)) (circumference over spoke length) for twisted defects."""
    for a0 in (0.3, 0.6, 1.2):
        for lam, nu in ((LAM, NU), (1.2, 0.0)):
            Om = cv.defect_curvature(a0, lam, nu)
            assert abs(cv.loop_curvature(directors.log_spiral(a0), lam, nu) - Om) < 1e-9
            s2 = math.sin(a0) ** 2
            Q0, A0 = lam**2 * s2 + lam ** (-2 * nu) * (1 - s2), lam**2 * (1 - s2) + \
                lam ** (-2 * nu) * s2
            assert abs(Om - 2 * math.pi * (1 - math.sqrt(Q0 / A0))) > 1e-2


# ------------------------------------------------------------------ spherical designs
def test_sphere_defect_design_encodes_one_over_R2(designs):
    """Problem I for the sphere: K = 1/R² for 0.2 ≤ r ≤ 0.9 r_max (FD error ≤ 1e-5, as for the
    azimuthal director; measured 2e-6) and no
    concentrated curvature at λ = Λ (loop ≤ 1e-6, the ∫K over the ε = 1e-4 loop is 3e-8); at
    λ between 1 and Λ a positive tip curvature matching the closed form (1e-6)."""
    dA, d, _ = designs
    xy = _points(np.random.default_rng(4), 0.2, 0.9 * dA.r_max)
    assert np.max(np.abs(cv.encoded_K(d, LAM, NU, xy) - 1 / R**2)) < 1e-5
    assert abs(cv.loop_curvature(d, LAM, NU)) < 1e-6
    a0 = float(dA.alpha(np.array([1e-9]))[0])
    for lam in (0.9, 0.95):
        Om = cv.defect_curvature(a0, lam, NU)
        assert Om > 0.01
        assert abs(cv.loop_curvature(d, lam, NU) - Om) < 1e-6
        ratio = cv.lambda_factor(lam, NU) / cv.lambda_factor(LAM, NU)
        assert np.max(np.abs(cv.encoded_K(d, lam, NU, xy) - ratio / R**2)) < 1e-5


def test_sphere_smooth_design_encodes_one_over_R2(designs):
    """ψ = arcsin(x/x_max): K = 1/R² at Λ (Brioschi and closed form, 1e-7), K(λ) = ratio/R²
    at other λ; undefined for |x| ≥ x_max."""
    _, _, s = designs
    xm = s.params["x_max"]
    xy = _points(np.random.default_rng(5), 0.0, 0.9 * xm)
    assert np.max(np.abs(cv.encoded_K(s, LAM, NU, xy) - 1 / R**2)) < 1e-7
    assert np.max(np.abs(cv.K_uniform(s, LAM, NU, xy) - 1 / R**2)) < 1e-7
    ratio = cv.lambda_factor(0.93, NU) / cv.lambda_factor(LAM, NU)
    assert np.max(np.abs(cv.encoded_K(s, 0.93, NU, xy) - ratio / R**2)) < 1e-7
    with pytest.raises(DirectorDomainError):
        s.psi(np.array([[xm, 0.0]]))


def test_sphere_designs_on_the_mesh_falling_with_h(designs):
    """Regge K of both designs at Λ: RMS error of K_v (defect design: 0.3 ≤ r, 0.1 from the rim;
    smooth design: 0.1 from the rim) falls with h (measured A: 0.066 → 0.016, B: 0.026 →
    0.0014); the defect design's concentrated curvature at Λ is ~0 (≤ 0.01, measured 1e-3 and
    2e-4)."""
    dA, d, s = designs
    errA, errB, Om = [], [], []
    for n in SIZES:
        mA = meshing.disk(0.9 * dA.r_max, n_triangles=n)
        c = cv.mesh_K(mA, d, LAM, NU, defect=(0, 0))
        ok = c.interior(margin=0.1, exclude_radius=0.3)
        errA.append(float(np.sqrt(np.mean((c.K[ok] - 1 / R**2) ** 2))))
        Om.append(abs(c.defect_deficit))
        mB = meshing.disk(0.9 * s.params["x_max"], n_triangles=n, embed_center=False)
        c = cv.mesh_K(mB, s, LAM, NU)
        ok = c.interior(margin=0.1)
        errB.append(float(np.sqrt(np.mean((c.K[ok] - 1 / R**2) ** 2))))
    assert errA[1] < 0.03 and errA[0] / errA[1] > 2.5, errA
    assert errB[1] < 0.005 and errB[0] / errB[1] > 4, errB
    assert max(Om) < 0.01, Om


# ------------------------------------------------------------------ per-cell data, errors
def test_per_cell_data_gives_the_same_total_curvature(disks):
    """at='cells' (ā per cell, averaged onto edges) with per-cell ψ and λ, stereographic
    sphere (K = 1): Σ δ over the vertices with r < 0.6 equals their programmed area Σ A_v/3 to
    1 % (midpoint rule) and 2 % (per-cell ā, an O(h) offset of the midpoint value)."""
    mesh = disks[4000]
    pts, cells, _ = cv.mesh_arrays(mesh)
    lam = lambda p: 2 / (1 + np.sum(p**2, 1))  # noqa: E731
    cen = pts[cells].mean(1)
    psi_cells = directors.from_cells(np.arctan2(cen[:, 1], cen[:, 0]))
    a = cv.mesh_K(mesh, directors.uniform(), lam, -1.0)
    b = cv.mesh_K((pts, cells), psi_cells, lam(cen), -1.0, at="cells")
    near = (np.hypot(*a.points.T) < 0.6) & ~a.boundary
    area = a.area[near].sum()  # programmed area of those vertices' dual cells; K = 1
    assert abs(a.total(0.6) - area) < 0.01 * area
    assert abs(b.total(0.6) - area) < 0.02 * area


def test_bad_inputs_are_refused(disks):
    with pytest.raises(cv.CurvatureError, match="no mesh vertex at the defect"):
        cv.mesh_K(disks[1000], directors.azimuthal(), LAM, NU, defect=(0.0123, 0.0))
    with pytest.raises(cv.CurvatureError, match="per-cell"):
        cv.encoded_K(directors.uniform(), np.ones(5), NU, np.zeros((5, 2)) + 0.1)
    with pytest.raises(cv.CurvatureError, match="K > 0"):
        cv.sphere_smooth_director(R, 1.2, NU)
    with pytest.raises(cv.CurvatureError, match="at must be"):
        cv.mesh_K(disks[1000], directors.uniform(), 1.0, NU, at="vertex")


def test_heat_map_png(disks, tmp_path):
    c = cv.mesh_K(disks[1000], directors.azimuthal(), LAM, NU, defect=(0, 0))
    p = cv.heat_map_png(tmp_path / "k.png", disks[1000], c.cell_K, title="K", clim=(-0.5, 0.5))
    assert p.exists() and p.stat().st_size > 5000


def test_spherical_designs_activate_to_spheres_of_radius_R():
    """Fig 2b, both designs (R = 1, Λ = 0.85, ν = ½, t = 0.01, ~1.5k triangles) activated by the
    forward shell: fitted sphere radius. Measured: defect design 1.009 (1.0065 at 3k; the tip
    r < 0.3 r_disk left out of the fit), smooth design on a mesh equilateral in diag(Λ²,
    Λ^(−2ν)) 1.023 (1.018 at 3k). Tolerances 2 % and 4 %: a wrong exponent in the design
    (e.g. x_max from Λ^(−ν)) or the flat-length hinge (1.08) fails them."""
    from fem_morph import analysis, shell

    R, L, nu = 1.0, 0.85, 0.5
    sm = cv.sphere_smooth_director(R, L, nu)
    mesh = meshing.disk_in_metric(0.9 * sm.params["x_max"], L**2, L**(-2 * nu),
                                  n_triangles=1500)
    r = shell.activate(mesh, sm, nu, L, 0.01)
    assert r.converged, r.reason
    R_smooth = analysis.sphere_fit(r.positions, mesh.comm).params["radius"]
    A = cv.sphere_defect_director(R, L, nu)
    rim = 0.9 * A.r_max
    mesh = meshing.disk(rim, n_triangles=1500)
    r = shell.activate(mesh, A.director(), nu, L, 0.01)
    assert r.converged, r.reason
    keep = np.hypot(*r.reference.T) > 0.3 * rim
    R_defect = analysis.sphere_fit(r.positions[keep], mesh.comm).params["radius"]
    assert abs(R_defect - R) < 0.02 * R, R_defect
    assert abs(R_smooth - R) < 0.04 * R, R_smooth
