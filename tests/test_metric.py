"""Tests of fem_morph.metric: the programmed metric ā (eq. nematic metric), its polar form
(eq. polarMetric), W_s (eq. W_s) against the neo-Hookean W(M) (eq. neohookean_membrane), W_r,
the forward-shell W_membrane, input checks, and the UFL back end against the numpy one.

References are built independently here (eigen-decompositions, explicit matrix products,
basis changes), never copied from the module's formulas."""
import math

import dolfinx
import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fem_morph import compat, metric

RNG_SEED = 20240611
N_SAMPLES = 4000


def rot(psi):
    """R_ψ built here, independently of metric.rotation."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s], [s, c]])


def random_params(rng, n):
    """ψ ∈ [−π, π], λ ∈ [0.3, 3] (log-uniform), ν ∈ [−1, 1]: the paper's range of materials
    (ν = −1 isotropic gel ... ν = 1/2 LCE) and of activations."""
    psi = rng.uniform(-math.pi, math.pi, n)
    lam = np.exp(rng.uniform(math.log(0.3), math.log(3.0), n))
    nu = rng.uniform(-1.0, 1.0, n)
    return psi, lam, nu


def random_C(rng, n):
    """C = F Fᵀ for random tangent matrices F (2x3): symmetric positive definite a.s."""
    F = rng.normal(size=(n, 2, 3))
    return F @ np.swapaxes(F, -1, -2)


# ----------------------------------------------------------------------------- ā


@pytest.mark.parametrize("psi,lam,nu", [(0.0, 0.8, 0.5), (0.7, 1.3, 0.5), (-2.1, 0.6, -1.0),
                                        (math.pi / 2, 2.0, 0.0), (3.0, 0.9, 0.25)])
def test_abar_eigenpairs_are_lam2_along_n_and_lam_m2nu_across(psi, lam, nu):
    A = metric.abar(psi, lam, nu)
    n = np.array([math.cos(psi), math.sin(psi)])
    n_perp = np.array([-math.sin(psi), math.cos(psi)])
    # round-off: entries are O(max(λ², λ^-2ν)) ≤ 4, a few ulps each
    assert np.allclose(A @ n, lam**2 * n, rtol=0, atol=1e-14)
    assert np.allclose(A @ n_perp, lam ** (-2 * nu) * n_perp, rtol=0, atol=1e-14)
    assert np.allclose(A, A.T, rtol=0, atol=0)
    assert np.allclose(np.sort(np.linalg.eigvalsh(A)), np.sort([lam**2, lam ** (-2 * nu)]),
                       rtol=0, atol=1e-14)


def test_abar_equals_R_B2_Rt_vectorised():
    rng = np.random.default_rng(RNG_SEED)
    psi, lam, nu = random_params(rng, 200)
    A = metric.abar(psi, lam, nu)
    assert A.shape == (200, 2, 2)
    for k in range(200):
        R = rot(psi[k])
        B = np.diag([lam[k], lam[k] ** -nu[k]])
        # relative round-off of a few products of O(10) numbers
        assert np.allclose(A[k], R @ B @ B @ R.T, rtol=1e-13, atol=1e-13)
    # the module's own rotation is the anticlockwise one
    assert np.allclose(metric.rotation(psi), np.stack([rot(p) for p in psi]), atol=1e-15)


def test_isotropic_abar_is_lam_squared_identity_for_every_director():
    # ν = −1 takes the shortcut ā = λ² I; it must equal R_ψ diag(λ², λ²) R_ψᵀ for any ψ, in numpy
    # (broadcast over ψ and λ) and in UFL (the form the inverse problem assembles)
    rng = np.random.default_rng(RNG_SEED + 9)
    psi, lam, _ = random_params(rng, 100)
    A = metric.abar(psi, lam, -1.0)
    expect = np.stack([rot(p) @ np.diag([l**2, l**2]) @ rot(p).T for p, l in zip(psi, lam)])
    assert np.allclose(A, expect, rtol=1e-13, atol=1e-13)
    assert metric.abar(psi, 1.5, -1).shape == (100, 2, 2)
    mesh = dolfinx.mesh.create_unit_square(MPI.COMM_SELF, 2, 2)
    lam_c = dolfinx.fem.Constant(mesh, 1.3)
    a = metric.abar(ufl.SpatialCoordinate(mesh)[0], lam_c, -1)
    val = dolfinx.fem.assemble_scalar(compat.form(ufl.inner(a, a) * ufl.dx(domain=mesh)))
    assert abs(val - 2 * 1.3**4) < 1e-12


def test_abar_polar_is_cartesian_abar_in_polar_coordinate_basis():
    rng = np.random.default_rng(RNG_SEED + 1)
    n = 500
    alpha = rng.uniform(-math.pi, math.pi, n)
    lam = np.exp(rng.uniform(-1, 1, n))
    nu = rng.uniform(-1, 1, n)
    r = rng.uniform(0.05, 3.0, n)
    theta = rng.uniform(-math.pi, math.pi, n)
    A = metric.abar(theta + alpha, lam, nu)  # ψ = θ + α: α is measured from e_r
    # coordinate basis of (r, θ): ∂x/∂r = e_r, ∂x/∂θ = r e_θ
    e_r = np.stack([np.cos(theta), np.sin(theta)], -1)
    e_t = r[:, None] * np.stack([-np.sin(theta), np.cos(theta)], -1)
    rr = np.einsum("ni,nij,nj->n", e_r, A, e_r)
    rt = np.einsum("ni,nij,nj->n", e_r, A, e_t)
    tt = np.einsum("ni,nij,nj->n", e_t, A, e_t)
    prr, prt, ptt = metric.abar_polar(alpha, lam, nu, r)
    scale = np.maximum(lam**2, lam ** (-2 * nu)) * np.maximum(1, r**2)
    for got, want in ((prr, rr), (prt, rt), (ptt, tt)):
        assert np.max(np.abs(got - want) / scale) < 1e-13  # round-off relative to the size


# ----------------------------------------------------------------------------- W_s


def neo_hookean_W(M):
    """W(M) = tr M + 1/det M − 3 (eq. neohookean_membrane), from M itself."""
    return np.trace(M, axis1=-2, axis2=-1) + 1 / np.linalg.det(M) - 3


def test_M_matrix_is_B_Rt_C_R_B():
    rng = np.random.default_rng(RNG_SEED + 2)
    psi, lam, nu = random_params(rng, 50)
    C = random_C(rng, 50)
    M = metric.M_matrix(C, psi, lam, nu)
    for k in range(50):
        R, B = rot(psi[k]), np.diag([lam[k], lam[k] ** -nu[k]])
        want = B @ R.T @ C[k] @ R @ B
        assert np.allclose(M[k], want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_W_s_equals_neo_hookean_W_of_M():
    rng = np.random.default_rng(RNG_SEED + 3)
    psi, lam, nu = random_params(rng, N_SAMPLES)
    C = random_C(rng, N_SAMPLES)
    Ws = metric.W_s(C, psi, lam, nu)
    W = neo_hookean_W(metric.M_matrix(C, psi, lam, nu))
    # W values span many decades (det M can be small); compare relative to 1 + |W|
    assert np.max(np.abs(Ws - W) / (1 + np.abs(W))) < 1e-10


def test_W_s_nonnegative_for_random_F_psi_lam_nu():
    rng = np.random.default_rng(RNG_SEED + 4)
    psi, lam, nu = random_params(rng, N_SAMPLES)
    C = random_C(rng, N_SAMPLES)
    Ws = metric.W_s(C, psi, lam, nu)
    assert np.all(np.isfinite(Ws))
    # m1 + m2 + 1/(m1 m2) ≥ 3 (AM-GM on the eigenvalues of M); allow round-off of the O(W) sum
    assert np.all(Ws >= -1e-12 * (1 + np.abs(Ws)))
    assert np.median(Ws) > 0.1  # a random F is far from the programmed metric


def test_W_s_vanishes_exactly_when_M_is_identity_and_grows_off_it():
    rng = np.random.default_rng(RNG_SEED + 5)
    psi, lam, nu = random_params(rng, N_SAMPLES)
    # C = ā⁻¹ = (R_ψ B² R_ψᵀ)⁻¹ gives M = B Rᵀ C R B = I
    Abar = np.stack([rot(p) @ np.diag([l**2, l ** (-2 * v)]) @ rot(p).T
                     for p, l, v in zip(psi, lam, nu)])
    C0 = np.linalg.inv(Abar)
    M0 = metric.M_matrix(C0, psi, lam, nu)
    assert np.allclose(M0, np.eye(2), atol=1e-12)
    W0 = metric.W_s(C0, psi, lam, nu)
    assert np.max(np.abs(W0)) < 1e-12  # round-off only: the sum of O(1) terms cancels to 0
    # a symmetric perturbation of size ε moves M off I by O(ε) and W by O(ε²) ≫ round-off
    eps = 1e-3
    S = rng.normal(size=(N_SAMPLES, 2, 2))
    S = 0.5 * (S + np.swapaxes(S, -1, -2))
    C1 = C0 + eps * S * np.linalg.norm(C0, axis=(1, 2))[:, None, None]
    W1 = metric.W_s(C1, psi, lam, nu)
    assert np.all(W1 > 1e-10)


def test_W_s_scalar_and_broadcast_inputs():
    C = np.array([[1.2, 0.1], [0.1, 0.7]])
    # λ = 1 is no activation: ā = I, W_s = tr C + 1/det C − 3 for any ψ, ν
    w = metric.W_s(C, 0.4, 1.0, 0.5)
    assert w == pytest.approx(np.trace(C) + 1 / np.linalg.det(C) - 3, abs=1e-14)
    W = metric.W_s(np.broadcast_to(C, (5, 2, 2)), np.linspace(0, 1, 5), 1.0, 0.5)
    assert np.allclose(W, w, atol=1e-14)


def test_W_r_nonnegative_zero_at_lam_one():
    lam = np.exp(np.linspace(-2, 2, 101))
    Wr = metric.W_r(lam, 0.3)
    assert np.allclose(Wr, 0.3 * (lam - 1 / lam) ** 2, rtol=1e-12, atol=1e-14)
    assert metric.W_r(1.0, 5.0) == 0.0


# ----------------------------------------------------------------------------- W_membrane


def random_spd(rng, n):
    L = rng.normal(size=(n, 2, 2))
    return L @ np.swapaxes(L, -1, -2) + 0.05 * np.eye(2)


def test_W_membrane_nonnegative_and_zero_iff_a_equals_abar():
    rng = np.random.default_rng(RNG_SEED + 6)
    a, ab = random_spd(rng, N_SAMPLES), random_spd(rng, N_SAMPLES)
    W = metric.W_membrane(a, ab)
    # independent: μ_i eigenvalues of ā⁻¹a, W = μ1 + μ2 + 1/(μ1 μ2) − 3 ≥ 0
    mu = np.linalg.eigvals(np.linalg.solve(ab, a)).real
    want = mu.sum(1) + 1 / mu.prod(1) - 3
    assert np.max(np.abs(W - want) / (1 + np.abs(want))) < 1e-9
    assert np.all(W >= -1e-12 * (1 + np.abs(W)))
    assert np.max(np.abs(metric.W_membrane(ab, ab))) < 1e-12
    # a = s ā with s ≠ 1 is not ā: W = 2s + 1/s² − 3 > 0
    for s in (0.9, 1.01, 1.5):
        assert np.allclose(metric.W_membrane(s * ab, ab), 2 * s + 1 / s**2 - 3, rtol=1e-10)
        assert np.all(metric.W_membrane(s * ab, ab) > 0)


def test_pullback_metric_of_graph_map():
    # dR of the graph z = a x + b y is [[1, 0], [0, 1], [a, b]]: metric I + (a, b)⊗(a, b)
    a_, b_ = 0.3, -0.7
    dR = np.array([[1.0, 0.0], [0.0, 1.0], [a_, b_]])
    g = np.eye(2) + np.outer([a_, b_], [a_, b_])
    assert np.allclose(metric.pullback_metric(dR), g, atol=1e-15)


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("lam,parts", [
    (0.0, ["λ", "> 0", "0"]),
    (-0.2, ["> 0", "-0.2"]),
    (float("nan"), ["finite", "nan"]),
    (np.array([1.0, -0.2, 0.5, np.nan, 0.9]), ["in 2 of 5 values", "smallest -0.2"]),
])
def test_check_lam_names_the_problem(lam, parts):
    with pytest.raises(metric.MetricInputError) as e:
        metric.check_lam(lam)
    for p in parts:
        assert p in str(e.value)


def test_check_lam_accepts_positive_and_names_the_field():
    assert np.array_equal(metric.check_lam([0.5, 2.0]), [0.5, 2.0])
    with pytest.raises(metric.MetricInputError, match="Λ"):
        metric.check_lam(-1.0, what="Λ")


@pytest.mark.parametrize("nu,parts", [
    (float("nan"), ["ν", "finite", "nan"]),
    (float("inf"), ["finite", "inf"]),
    (-np.inf, ["finite"]),
    ("0.5", ["real number", "'0.5'", "str"]),
    (None, ["real number", "NoneType"]),
    (True, ["real number", "bool"]),
])
def test_check_nu_names_the_problem(nu, parts):
    with pytest.raises(metric.MetricInputError) as e:
        metric.check_nu(nu)
    for p in parts:
        assert p in str(e.value)


def test_check_nu_accepts_reals():
    assert metric.check_nu(0.5) == 0.5
    assert metric.check_nu(np.float64(-1)) == -1.0
    assert metric.check_nu(0) == 0.0


@pytest.mark.parametrize("gamma", [-0.1, float("nan"), float("inf"), "1"])
def test_check_gamma_names_the_problem(gamma):
    with pytest.raises(metric.MetricInputError) as e:
        metric.check_gamma(gamma)
    assert "Γ" in str(e.value) and "≥ 0" in str(e.value) and repr(gamma) in str(e.value)


def test_check_gamma_accepts_zero_and_positive():
    assert metric.check_gamma(0) == 0.0
    assert metric.check_gamma(np.float64(0.25)) == 0.25


# ----------------------------------------------------------------------------- UFL = numpy


@pytest.fixture(scope="module")
def small_mesh():
    return dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, 3, 2)


def dg0(mesh, values):
    """DG0 function with values[c] on local cell c (owned and ghost)."""
    V = compat.function_space(mesh, "DG", 0)
    f = dolfinx.fem.Function(V)
    n = mesh.topology.index_map(2).size_local + mesh.topology.index_map(2).num_ghosts
    for c in range(n):
        f.x.array[V.dofmap.cell_dofs(c)[0]] = values[c]
    return f


def cell_areas(mesh):
    n = mesh.topology.index_map(2).size_local
    P = mesh.geometry.x[compat.cell_geometry_nodes(mesh)[:n]][:, :, :2]
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def integrate(mesh, expr):
    form = compat.form(expr * ufl.dx(metadata={"quadrature_degree": 2}))
    return mesh.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)


@pytest.mark.mpi
def test_ufl_W_s_W_r_W_membrane_agree_with_numpy_per_cell(small_mesh):
    mesh = small_mesh
    comm = mesh.comm
    rng = np.random.default_rng(RNG_SEED + 7)
    n_loc = mesh.topology.index_map(2).size_local + mesh.topology.index_map(2).num_ghosts
    # per-cell data from the cell's global index, so every rank sees the same field
    im = mesh.topology.index_map(2)
    gidx = im.local_to_global(np.arange(n_loc, dtype=np.int32))
    n_glob = im.size_global
    psi_all, lam_all, _ = random_params(rng, n_glob)
    C_all = random_C(rng, n_glob)
    ab_all = random_spd(rng, n_glob)
    psi, lam, C, ab = psi_all[gidx], lam_all[gidx], C_all[gidx], ab_all[gidx]
    nu = 0.37  # a non-special ν
    psi_f, lam_f = dg0(mesh, psi), dg0(mesh, lam)
    c = [dg0(mesh, C[:, i, j]) for i, j in ((0, 0), (0, 1), (1, 1))]
    C_ufl = ufl.as_matrix([[c[0], c[1]], [c[1], c[2]]])
    b = [dg0(mesh, ab[:, i, j]) for i, j in ((0, 0), (0, 1), (1, 1))]
    ab_ufl = ufl.as_matrix([[b[0], b[1]], [b[1], b[2]]])
    nu_c = dolfinx.fem.Constant(mesh, nu)
    area = cell_areas(mesh)
    n_own = im.size_local

    def numpy_integral(vals):
        return comm.allreduce(float(np.sum(vals[:n_own] * area)), op=MPI.SUM)

    # the integrands are constant per cell, so any quadrature is exact: round-off only
    cases = [
        (metric.W_s(C_ufl, psi_f, lam_f, nu_c), metric.W_s(C, psi, lam, nu)),
        (metric.W_s(C_ufl, psi_f, lam_f, nu), metric.W_s(C, psi, lam, nu)),
        (metric.W_r(lam_f, 0.7), metric.W_r(lam, 0.7)),
        (metric.W_membrane(C_ufl, ab_ufl), metric.W_membrane(C, ab)),
        (metric.W_membrane(C_ufl, metric.abar(psi_f, lam_f, nu_c)),
         metric.W_membrane(C, metric.abar(psi, lam, nu))),
    ]
    for k, (ufl_expr, np_vals) in enumerate(cases):
        got, want = integrate(mesh, ufl_expr), numpy_integral(np_vals)
        assert got == pytest.approx(want, rel=1e-11), f"case {k}"
    # ā and its polar form, entry by entry
    A = metric.abar(psi, lam, nu)
    A_ufl = metric.abar(psi_f, lam_f, nu_c)
    for i, j in ((0, 0), (0, 1), (1, 1)):
        assert integrate(mesh, A_ufl[i, j]) == pytest.approx(numpy_integral(A[:, i, j]),
                                                              rel=1e-12, abs=1e-14)
    r_f = dg0(mesh, 0.2 + lam)
    for k in range(3):
        got = integrate(mesh, metric.abar_polar(psi_f, lam_f, nu_c, r_f)[k])
        want = numpy_integral(metric.abar_polar(psi, lam, nu, 0.2 + lam)[k])
        assert got == pytest.approx(want, rel=1e-12, abs=1e-14)


def test_ufl_W_s_of_a_gradient_matches_numpy_for_affine_map(small_mesh):
    """C = ∇u ∇uᵀ for an affine u (constant gradient): ∫ W_s = W_s(numpy) × area."""
    mesh = small_mesh
    G = np.array([[1.1, 0.2], [-0.3, 0.8]])
    x = ufl.SpatialCoordinate(mesh)
    u = ufl.as_vector([G[0, 0] * x[0] + G[0, 1] * x[1], G[1, 0] * x[0] + G[1, 1] * x[1]])
    Fu = ufl.grad(u)
    psi, lam, nu = 0.9, 0.8, 0.5
    got = integrate(mesh, metric.W_s(Fu * Fu.T, dolfinx.fem.Constant(mesh, psi),
                                     dolfinx.fem.Constant(mesh, lam), nu))
    # unit square: area 1
    assert got == pytest.approx(float(metric.W_s(G @ G.T, psi, lam, nu)), rel=1e-12)
