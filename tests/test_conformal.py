"""The conformal flattening (LSCM as a UFL energy) and the conformal start of the λ-inverse."""
import math

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl
from mpi4py import MPI

from fem_morph import compat, directors, errors, inverse, meshing, targets
from fem_morph.inverse import conformal

COMM = MPI.COMM_WORLD


def _gather(mesh, xy):
    """(3D positions, flat positions) of the owned geometry nodes of every rank, sorted by 3D
    position: a node order independent of the partition."""
    n = mesh.geometry.index_map().size_local
    X = np.concatenate(mesh.comm.allgather(mesh.geometry.x[:n]))
    U = np.concatenate(mesh.comm.allgather(np.asarray(xy)[:n]))
    order = np.lexsort(X.T[::-1])
    return X[order], U[order]


def _lscm_reference(X, cells, pins, pin_xy):
    """Least-squares conformal maps in their original complex form (Lévy et al. 2002),
    written independently of fem_morph: per triangle in its own orthonormal frame, the
    residual Σ_j W_j U_j / √(2A) of the Cauchy–Riemann equation, with U = u + i v and
    W_j = z_{j+2} − z_{j+1} the rotated opposite edges; a least-squares solve with two nodes
    held."""
    P = X[cells]
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    l1 = np.linalg.norm(e1, axis=1)
    ex = e1 / l1[:, None]
    nrm = np.cross(e1, e2)
    A2 = np.linalg.norm(nrm, axis=1)
    ey = np.cross(nrm / A2[:, None], ex)
    z = np.stack([np.zeros(len(P)), l1 + 0j, (e2 * ex).sum(1) + 1j * (e2 * ey).sum(1)], axis=1)
    W = np.stack([z[:, 2] - z[:, 1], z[:, 0] - z[:, 2], z[:, 1] - z[:, 0]], axis=1)
    M = sp.csr_matrix(((W / np.sqrt(A2)[:, None]).ravel(),
                       (np.repeat(np.arange(len(P)), 3), cells.ravel())),
                      shape=(len(P), len(X)))
    big = sp.bmat([[M.real, -M.imag], [M.imag, M.real]]).tocsc()
    n = len(X)
    held = np.array([pins[0], pins[1], pins[0] + n, pins[1] + n])
    val = np.array([pin_xy[0, 0], pin_xy[1, 0], pin_xy[0, 1], pin_xy[1, 1]])
    free = np.setdiff1d(np.arange(2 * n), held)
    Af = big[:, free]
    sol = np.zeros(2 * n)
    sol[held] = val
    sol[free] = spl.spsolve((Af.T @ Af).tocsc(), -(Af.T @ (big[:, held] @ val)))
    return np.column_stack([sol[:n], sol[n:]])


def test_lscm_matches_an_independent_implementation():
    """The UFL energy ½|∇u|² − det(∇u J)/|J| is the LSCM energy: on a sphere cap (1.5k cells,
    COMM_SELF) the same two nodes held give the same flattening as the complex-form reference
    to 1e-9 of the size (both are direct solves of the same SPD system; measured 5e-11)."""
    t = targets.sphere_cap(1.0, 1.0, n_triangles=1500, comm=MPI.COMM_SELF)
    cf = conformal.flatten(t.mesh, t.X, 1.0)
    X = t.mesh.geometry.x
    cells = compat.cell_geometry_nodes(t.mesh)
    pins = [int(np.argmin(np.linalg.norm(X - p, axis=1))) for p in cf.pins]
    ref = _lscm_reference(X, cells, pins, cf.xy[pins])
    assert np.max(np.abs(ref - cf.xy)) < 1e-9
    assert cf.energy > 0  # a curved cap has no exactly conformal piecewise-linear flattening


def test_flat_target_is_flattened_onto_itself():
    """A planar target (the unit disk tilted out of the xy plane) is conformal to its reference
    disk by an isometry, so E_C = 0 and the flattening is X itself (the held nodes are at X):
    to round-off (1e-10)."""
    c, s = math.cos(0.4), math.sin(0.4)

    def tilt(P):
        return np.column_stack([P[:, 0], c * P[:, 1], s * P[:, 1]])

    t = targets.from_map(meshing.Disk(1.0), tilt, 800, comm=MPI.COMM_SELF)
    cf = conformal.flatten(t.mesh, t.X, 1.0)
    assert abs(cf.energy) < 1e-12
    assert np.max(np.abs(cf.xy - t.X)) < 1e-10


def _distortion(X3, xy, cells):
    """σ₁/σ₂ − 1 per cell of the piecewise-linear map from the surface triangles to ``xy``
    (σ the singular values of its gradient, each triangle in its own orthonormal frame)."""
    P = X3[cells]
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    l1 = np.linalg.norm(e1, axis=1)
    ex = e1 / l1[:, None]
    nrm = np.cross(e1, e2)
    ey = np.cross(nrm / np.linalg.norm(nrm, axis=1)[:, None], ex)
    T = np.stack([np.column_stack([l1, np.zeros(len(P))]),
                  np.column_stack([(e2 * ex).sum(1), (e2 * ey).sum(1)])], axis=2)
    Q = xy[cells]
    F = np.stack([Q[:, 1] - Q[:, 0], Q[:, 2] - Q[:, 0]], axis=2)
    sv = np.linalg.svd(F @ np.linalg.inv(T), compute_uv=False)
    return sv[:, 0] / sv[:, 1] - 1


def test_conformal_distortion_converges_at_first_order():
    """On a sphere cap the flat triangles of a P1 surface cannot all be mapped conformally, so
    the per-cell distortion σ₁/σ₂ − 1 of the LSCM flattening is O(h): 4× the cells halves it
    (must drop by more than 1.7×; measured 2.0× from 500 to 2k cells, mean 2.3e-2 → 1.2e-2),
    while the geodesic-polar reference flattening stays at 9e-2 (not conformal: > 5× the
    LSCM's at 2k cells)."""
    out = []
    for n in (500, 2000):
        t = targets.sphere_cap(1.0, 1.0, n_triangles=n, comm=MPI.COMM_SELF)
        cells = compat.cell_geometry_nodes(t.mesh)
        cf = conformal.flatten(t.mesh, t.X, 1.0)
        d = _distortion(t.mesh.geometry.x, cf.xy, cells)
        # conformal.distortion: the same quantity from the edge Gram matrices (round-off)
        assert np.max(np.abs(conformal.distortion(t.mesh, cf.xy) - d)) < 1e-10
        out.append((d.mean(),
                    _distortion(t.mesh.geometry.x, t.X, cells).mean()))
    (d1, _), (d2, ref2) = out
    assert d2 < d1 / 1.7, (d1, d2)
    assert ref2 > 5 * d2, (ref2, d2)


@pytest.fixture(scope="module")
def cap_pair():
    """ν = −1 on a sphere cap (3k cells), from the reference start (its multistart) and from
    the conformal start."""
    t = targets.sphere_cap(1.0, 1.0, n_triangles=3000)
    out = {}
    for start in ("reference", "conformal"):
        prob = inverse.InverseProblem(t, directors.uniform(0.0), -1.0, Gamma=1e-3)
        out[start] = (prob, prob.solve(start=start))
    return out


def test_conformal_start_reaches_the_reference_minimum(cap_pair):
    """Both starts end at the same minimum: energy to 1e-10 relative (both stop on the
    gradient norm) and λ cell by cell to 1e-6 (λ is invariant under the rigid motions that
    can separate the two flat sheets); the conformal start in fewer Newton steps than the
    reference start's first (given) start alone."""
    (_, ref), (_, con) = cap_pair["reference"], cap_pair["conformal"]
    assert ref.solved and con.solved, (ref.reason, con.reason)
    assert con.energy == pytest.approx(ref.energy, rel=1e-10)
    assert np.max(np.abs(con.lam_cells - ref.lam_cells)) < 1e-6
    assert "conformal start" in con.reason and con.stats["start"] == "conformal"
    assert con.iterations < ref.stats["starts"][0]["iterations"]


def test_conformal_start_is_near_the_minimum(cap_pair):
    """The start itself (before Newton): its energy lies above the minimum (Newton only
    lowers it) and within 5 % of it (measured 0.6 % on 3k cells, against 314× for the
    reference start): the free-boundary conformal
    maps form a family that W_r selects from, which is all Newton changes."""
    prob, con = cap_pair["conformal"]
    cf = prob.reset_conformal()
    assert cf.energy >= 0
    E0 = prob.problem.energy()
    assert con.energy <= E0 <= 1.05 * con.energy, (E0, con.energy)


def test_auto_start_is_conformal_only_for_unpinned_isotropic_problems():
    t = targets.sphere_cap(1.0, 1.0, n_triangles=600, comm=MPI.COMM_SELF)
    iso = inverse.InverseProblem(t, directors.uniform(0.0), -1.0)
    assert iso._conformal_by_default()
    pinned = inverse.InverseProblem(t, directors.uniform(0.0), -1.0,
                                    pin=inverse.Pin(meshing.Disk(1.0)))
    assert not pinned._conformal_by_default()
    lce = inverse.InverseProblem(t, directors.azimuthal(), 0.5)
    assert not lce._conformal_by_default()


def test_bad_starts_are_refused():
    t = targets.sphere_cap(1.0, 1.0, n_triangles=300, comm=MPI.COMM_SELF)
    with pytest.raises(inverse.InverseInputError, match="unknown start"):
        inverse.solve(t, directors.uniform(0.0), -1.0, start="flat")
    with pytest.raises(conformal.ConformalInputError, match="ν < 1"):
        inverse.InverseProblem(t, directors.azimuthal(), 1.0).reset_conformal()
    with pytest.raises(inverse.InverseInputError, match="ν < 1"):
        inverse.InverseProblem(t, directors.azimuthal(), 1.0).reset_conformal()
    assert issubclass(conformal.ConformalInputError, errors.InputError)


@pytest.mark.mpi
def test_the_flattening_in_the_inverse_unknowns_is_the_standalone_one():
    """The conformal start solves E_C in the λ-inverse's own (u, s) unknown with its condensed
    LDLᵀ solver (one symbolic analysis for it and the Newton steps): its flattening is the
    standalone :func:`conformal.flatten` one node by node (1e-10: two direct solves of one
    system in two dof orderings, the flattening O(1)), with the same E_C and held nodes, on
    any rank count; the factor is freed unless kept."""
    t = targets.sphere_cap(1.0, 1.0, n_triangles=1200, comm=COMM)
    alone = conformal.flatten(t.mesh, t.X, 1.0)
    prob = inverse.InverseProblem(t, directors.uniform(0.0), -1.0, Gamma=1e-3)
    cf = prob.reset_conformal()
    assert np.max(np.abs(cf.xy - alone.xy)) < 1e-10
    assert cf.energy == pytest.approx(alone.energy, rel=1e-10, abs=1e-14)
    assert np.array_equal(cf.pins, alone.pins)
    assert prob.problem._direct is None


def test_conformal_flattening_parallel_equals_serial():
    """The same cap on COMM_WORLD and COMM_SELF: the held nodes are chosen by position, so the
    flattening is the same node by node (1e-10: direct solves of one system in two
    orderings) and so is the ν = −1 minimum (energy 1e-10 relative)."""
    out = {}
    for name, comm in (("world", COMM), ("self", MPI.COMM_SELF)):
        t = targets.sphere_cap(1.0, 1.0, n_triangles=1200, comm=comm)
        cf = conformal.flatten(t.mesh, t.X, 1.0)
        res = inverse.solve(t, directors.uniform(0.0), -1.0, Gamma=1e-3)
        assert res.solved and res.stats["start"] == "conformal", res.reason
        out[name] = (_gather(t.mesh, cf.xy), res.energy)
    (Xw, Uw), Ew = out["world"]
    (Xs, Us), Es = out["self"]
    assert np.max(np.abs(Xw - Xs)) < 1e-12
    assert np.max(np.abs(Uw - Us)) < 1e-10
    assert Ew == pytest.approx(Es, rel=1e-10)


def test_scene_start_key(tmp_path):
    """``[inverse] start``: the scene's names are the solver's; the default for an unpinned
    ν = −1 scene is the conformal start, recorded in summary.json; an unknown name is refused
    naming the key."""
    from fem_morph import scenes
    from fem_morph.scenes import schema

    assert schema.INVERSE_STARTS == inverse.START_KINDS
    text = ("name = 'cap'\nsolve = ['inverse']\n[material]\nnu = -1.0\n[target]\n"
            "kind = 'sphere_cap'\n[director]\nname = 'uniform'\n[domain]\nn_triangles = 500\n")
    p = tmp_path / "cap.toml"
    p.write_text(text)
    summary = scenes.run(scenes.load(p), tmp_path / "out", verbosity=0)
    assert summary["results"]["inverse"]["stats"]["start"] == "conformal"
    assert "conformal start" in summary["results"]["inverse"]["reason"]
    p.write_text(text + "[inverse]\nstart = 'conformall'\n")
    with pytest.raises(scenes.SceneError, match=r"\[inverse\] start.*did you mean 'conformal'"):
        scenes.load(p)


def test_solvers_hold_no_factor_after_a_solve(cap_pair):
    """The shared LDLᵀ solver (EnergyProblem.direct_ksp) is freed at the end of a solve and of
    an activation: no factor stays allocated with a problem or a returned shell."""
    from fem_morph import shell

    for prob, _ in cap_pair.values():
        assert prob.problem._direct is None
    res = shell.activate(meshing.disk(1.0, n_triangles=400, comm=MPI.COMM_SELF),
                         directors.azimuthal(), 0.5, 0.85, 0.02)
    assert res.converged, res.reason
    assert res.shell.problem._direct is None


def test_a_warm_solve_keeps_its_state(cap_pair):
    """After a solve the state is the solve's: solving again (auto start) must start from it,
    not from a new conformal flattening — its given start needs no Newton step (the
    multistart then tries its other starts from there), the same energy."""
    prob, ref = cap_pair["reference"]  # solved from start="reference"
    again = prob.solve()
    assert again.stats["start"] == "solved"
    assert again.stats["starts"][0]["start"] == "given"
    assert again.stats["starts"][0]["iterations"] <= 1
    assert again.energy == pytest.approx(ref.energy, rel=1e-12)


def test_an_unusable_conformal_flattening_falls_back_in_auto(monkeypatch):
    """start="auto" on ν = −1: a conformal flattening that cannot be used (here: made to fail)
    leaves the reference start, and the reason says so; start="conformal" raises."""
    t = targets.sphere_cap(1.0, 1.0, n_triangles=400, comm=MPI.COMM_SELF)

    def folded(*a, **k):
        raise conformal.ConformalInputError("the conformal flattening folds 3 triangles")

    monkeypatch.setattr(conformal, "flatten", folded)
    res = inverse.solve(t, directors.uniform(0.0), -1.0, Gamma=1e-3)
    assert res.converged and res.stats["start"] == "reference", res.reason
    assert "conformal start not used: the conformal flattening folds 3" in res.reason
    with pytest.raises(conformal.ConformalInputError, match="folds"):
        inverse.solve(t, directors.uniform(0.0), -1.0, start="conformal")
    with pytest.raises(inverse.InverseInputError, match="folds"):  # the inverse's own error too
        inverse.solve(t, directors.uniform(0.0), -1.0, start="conformal")


def test_conformal_start_with_explicit_sequencing_is_refused():
    t = targets.sphere_cap(1.0, 1.0, n_triangles=1500, comm=MPI.COMM_SELF)
    prob = inverse.InverseProblem(t, directors.uniform(0.0), -1.0)
    with pytest.raises(inverse.InverseInputError, match="coarse=None"):
        prob.solve(start="conformal", coarse=[600])


def test_a_pinned_conformal_start_keeps_the_multistart():
    """The single-start rule is for unpinned ν = −1 only: pinned, start="conformal" runs the
    multistart from the conformal flattening (stats lists its starts)."""
    t = targets.sphere_cap(2.0, 1.0, n_triangles=600, comm=MPI.COMM_SELF)
    res = inverse.InverseProblem(t, directors.uniform(0.0), -1.0,
                                 pin=inverse.Pin(meshing.Disk(1.0))).solve(start="conformal")
    assert res.stats["start"] == "conformal"
    assert len(res.stats["starts"]) >= 2, res.stats.get("starts")


@pytest.mark.parametrize("surface", ["saddle", "wavy"])
def test_conformal_start_reaches_the_multistart_minimum_on_other_surfaces(surface):
    """ν = −1 beyond the sphere: a negatively curved saddle z = 0.3(x² − y²) and a surface of
    both signs z = 0.15 sin 3x cos 2y over the unit disk (1.2k cells). The single conformal
    start must end at the reference start's multistart minimum (1e-10 relative; measured
    ≤ 1.6e-12 at 2.5k cells for Γ = 5e-3 and 1e-4)."""
    z = {"saddle": lambda x, y: 0.3 * (x**2 - y**2),
         "wavy": lambda x, y: 0.15 * np.sin(3 * x) * np.cos(2 * y)}[surface]
    t = targets.from_map(meshing.Disk(1.0), lambda X: np.column_stack(
        [X[:, 0], X[:, 1], z(X[:, 0], X[:, 1])]), 1200, comm=MPI.COMM_SELF)
    ref = inverse.solve(t, directors.uniform(0.0), -1.0, Gamma=1e-3, start="reference")
    con = inverse.solve(t, directors.uniform(0.0), -1.0, Gamma=1e-3)
    assert ref.solved and con.solved, (ref.reason, con.reason)
    assert con.stats["start"] == "conformal"
    assert con.energy == pytest.approx(ref.energy, rel=1e-10)
