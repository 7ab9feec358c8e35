"""λ within the material's range: inverse.solve(..., lam_bounds=(lo, hi)), the bounds in a
family (solve_family / continue_to), and the pinned boundary scaled in size (Pin.scale)."""
import math

import dolfinx
import numpy as np
import pytest
from mpi4py import MPI

from fem_morph import directors, inverse, meshing, targets

LAMBDA, NU = 0.85, 0.5
COMM = MPI.COMM_WORLD


@pytest.fixture(scope="module")
def cone():
    return targets.cone(LAMBDA, NU, n_triangles=1000, embed_center=False)


@pytest.fixture(scope="module")
def cone_fine():
    return targets.cone(LAMBDA, NU, n_triangles=1500, embed_center=False)


def _solve(target, bounds, comm=COMM, **kw):
    return inverse.solve(target, directors.azimuthal(), NU, lam_bounds=bounds, **kw)


def test_inactive_bound_leaves_the_solution(cone_fine):
    """The cone's unbounded solution on 1.5k cells has λ ∈ [0.84, 0.98] (Λ = 0.85 and W_r's pull
    towards 1 at the tip; on 1k cells the tip cells reach 1.03): with λ ≤ 1 no bound is active,
    so the bounded solve must reach the same minimum (energy to 1e-6, relative: both stop on
    gradient tolerances) with no cell at a bound."""
    free = _solve(cone_fine, None)
    bounded = _solve(cone_fine, (None, 1.0))
    assert free.solved and bounded.solved, (free.reason, bounded.reason)
    assert free.stats["lam_max"] < 1.0
    assert bounded.energy == pytest.approx(free.energy, rel=1e-6)
    assert bounded.stats["frac_at_bounds"] == 0.0


def test_active_upper_bound_is_held_exactly(cone):
    """λ ≤ 0.8 excludes the uniform λ = Λ = 0.85 of the cone. Measured: on 1.5k cells the
    multistart finds a solution (W_s < 1e-2 in 99.6 % of the cells, λ ∈ [0.48, 0.80], 58 % of
    the cells on the bound; λ(r) of Problem II is a one-parameter family), on 1k cells only
    λ ≡ 0.8 (90.8 %, not solved). The bound must hold to round-off, cells must sit on it, and
    the verdict must be the criteria's, named once."""
    res = _solve(cone, (None, 0.8))
    assert res.converged, res.reason
    assert res.stats["lam_max"] <= 0.8 * (1 + 1e-12)
    assert res.stats["frac_at_bounds"] > 0.5
    crit = inverse.SolvedCriteria()
    assert res.solved == (res.stats["frac_ws_lt_1e-2"] >= crit.min_fraction)
    assert res.reason.count("not solved") == (0 if res.solved else 1)


def test_unreachable_range_is_not_solved(cone):
    """0.95 ≤ λ ≤ 1: the azimuthal disk makes cones with sin β ≥ 0.95^1.5 = 0.93 at uniform λ in
    that range, the target's is 0.85^1.5 = 0.78; measured: converged, no cell with W_s < 1e-2,
    98 % of the cells on a bound. It must be reported not solved, with λ inside the bounds."""
    res = _solve(cone, (0.95, 1.0))
    assert not res.solved
    assert "not solved" in res.reason
    assert res.stats["lam_min"] >= 0.95 * (1 - 1e-12) and res.stats["lam_max"] <= 1 + 1e-12


@pytest.mark.parametrize("bounds", [(1.0, 0.5), (0.0, 1.0), (-1.0, None), (None, math.nan),
                                    (0.5,), "0.5, 1", (None, math.inf), (True, 1.0)])
def test_bad_bounds_are_refused(cone, bounds):
    with pytest.raises(inverse.InverseInputError, match="bound|lam_bounds"):
        inverse.InverseProblem(cone, directors.azimuthal(), NU, lam_bounds=bounds)


@pytest.mark.mpi
def test_bounded_parallel_equals_serial():
    """The active bound λ ≤ 1 (the tip cells of the 1k-cell cone reach λ = 1.03 unbounded) on
    the same mesh on COMM_WORLD and COMM_SELF: the same energy (relative 1e-7: both stages stop
    on gradient tolerances), the same multiset of λ, the same cells on the bound."""
    out = {}
    for name, comm in (("world", COMM), ("self", MPI.COMM_SELF)):
        t = targets.cone(LAMBDA, NU, n_triangles=1000, embed_center=False, comm=comm)
        r = inverse.InverseProblem(t, directors.azimuthal(), NU, lam_bounds=(None, 1.0)).solve()
        assert r.converged, r.reason
        out[name] = (r.energy, np.sort(np.concatenate(comm.allgather(r.lam_cells))),
                     r.stats["frac_at_bounds"])
    assert out["world"][0] == pytest.approx(out["self"][0], rel=1e-7)
    assert np.allclose(out["world"][1], out["self"][1], atol=1e-5)
    assert out["world"][2] == out["self"][2] > 0


# ----------------------------------------------------------------------------- Pin(scale=s)
CAP = {"radius": 2.0, "s_max": 1.0}  # the cap of a sphere of radius 2 out to geodesic radius 1


def _cap_solve(scale, comm=COMM, n=800):
    """ν = −1: ā = λ² I (eq. nematic metric), a conformal metric; the cap has conformal
    flattenings onto a disk of any radius, so the problem pinned to the disk of radius s is
    solvable for every s > 0."""
    t = targets.sphere_cap(CAP["radius"], CAP["s_max"], n_triangles=n, comm=comm)
    prob = inverse.InverseProblem(t, directors.uniform(), -1.0,
                                  pin=inverse.Pin(meshing.Disk(CAP["s_max"]), scale=scale))
    return prob, prob.solve()


def _areas(prob):
    """(flat area per owned cell, the target's area)."""
    flat = np.abs(prob._signed_areas(prob._flat_triangles()[: len(prob.cell_values()[0])]))
    A_t = prob.mesh.comm.allreduce(dolfinx.fem.assemble_scalar(prob._one_form))
    return flat, A_t


@pytest.fixture(scope="module")
def cap_unscaled():
    return _cap_solve(1.0)


@pytest.mark.parametrize("scale", [0.8, 1.25])
def test_pin_scale_sets_the_flat_size_and_lambda(cap_unscaled, scale):
    """Pinned to the disk of radius s·R (R = 1), the flat boundary must lie on radius s·R to the
    pin tolerance, and λ must follow from the metric: where W_s = 0, √det ā = λ^(1−ν) = λ²
    maps flat area onto target area, ∫_flat λ² dA = A_target (fixed), while the flat area is
    ∝ s², so λ ∝ 1/s — here exactly, since u → s u, λ → λ/s leaves W_s unchanged and only W_r
    (Γ = 0.005) tells the sizes apart. Measured at 800 cells: W_s < 1e-3 in every cell, the
    area identity to 0.08 %, s·(mean λ over the flat area) within 0.04 % of its s = 1 value
    for s = 0.8 and 1.25; the tolerances allow 0.5 %."""
    prob, res = _cap_solve(scale)
    assert res.solved, res.reason
    assert res.stats["frac_ws_lt_1e-3"] == 1.0
    nodes = np.unique(prob._pinned_facet_nodes())
    r = np.hypot(*prob.node_positions()[nodes].T)
    tol = prob.pin_tolerance()
    assert len(r) and np.all(np.abs(r - scale * CAP["s_max"]) <= tol), (r.min(), r.max(), tol)
    assert res.stats["pin_distance_max"] <= tol
    comm = prob.mesh.comm
    flat, A_t = _areas(prob)
    lam = res.lam_cells
    assert comm.allreduce(float(np.sum(lam**2 * flat))) == pytest.approx(A_t, rel=5e-3)
    mean = comm.allreduce(float(np.sum(lam * flat))) / comm.allreduce(float(flat.sum()))
    prob1, res1 = cap_unscaled
    flat1, _ = _areas(prob1)
    mean1 = comm.allreduce(float(np.sum(res1.lam_cells * flat1))) / comm.allreduce(
        float(flat1.sum()))
    assert scale * mean == pytest.approx(mean1, rel=5e-3)


def test_pin_scale_distance():
    """d_s(x) = s·d(x/s): zero on the scaled circle, the signed distance off it; s = 1 is the
    curve's own distance."""
    pin = inverse.Pin(meshing.Disk(1.0), scale=1.5)
    xy = np.array([[1.5, 0.0], [0.0, -2.0], [0.3, 0.4]])
    assert np.allclose(pin.distance(xy), [0.0, 0.5, -1.0])
    assert np.array_equal(inverse.Pin(meshing.Pill()).distance(xy), meshing.Pill().distance(xy))


@pytest.mark.parametrize("scale", [0.0, -1.0, math.nan, math.inf, True, "1"])
def test_bad_pin_scale_is_refused(scale):
    with pytest.raises(inverse.InverseInputError, match="pin scale"):
        inverse.Pin(meshing.Disk(1.0), scale=scale)


@pytest.mark.mpi
def test_pin_scale_parallel_equals_serial():
    """The scaled pin on COMM_WORLD and COMM_SELF: the same energy (relative 1e-7) and the same
    flat boundary radius."""
    out = {}
    for name, comm in (("world", COMM), ("self", MPI.COMM_SELF)):
        prob, res = _cap_solve(1.25, comm)
        assert res.solved, res.reason
        out[name] = (res.energy, res.stats["pin_distance_max"])
    assert out["world"][0] == pytest.approx(out["self"][0], rel=1e-7)
    assert out["world"][1] == pytest.approx(out["self"][1], rel=1e-5)


# ------------------------------------------------------------------- bounds along a family
@pytest.fixture(scope="module")
def twister_family():
    t = targets.twister(0.0, 0.85, NU, n_triangles=1000, embed_center=False)
    prob = inverse.InverseProblem(t, directors.azimuthal(), NU)

    def set_member(tau):
        targets.remap(t, targets.twister_map(tau, 0.85, NU), params={"tau": tau})

    return prob, set_member


def test_family_holds_the_bounds(twister_family):
    """The twister family τ ∈ {0, 1} on 1k cells by continuation: unbounded, λ reaches 1.027
    at τ = 0 and 1.477 at τ = 1 (which, at this resolution, is not solved: W_s < 1e-2 in
    83.5 % of the cells). With lam_bounds=(None, 1) every member must keep λ ≤ 1 to
    round-off, record the bounds, have cells on the bound at τ = 1 (measured 2.0 %), and carry
    the criteria's verdict. The default (None) must leave the problem as it was: its own Π
    and no bounds."""
    prob, set_member = twister_family
    energy_problem = prob.problem
    free = prob.solve_family(set_member, [0.0, 1.0])
    assert all(r.converged for r in free), [r.reason for r in free]
    assert free[1].stats["lam_max"] > 1.05
    assert all("lam_bounds" not in r.stats for r in free)
    bounded = prob.solve_family(set_member, [0.0, 1.0], lam_bounds=(None, 1.0))
    assert prob.problem is energy_problem and prob.lam_bounds is None
    crit = inverse.SolvedCriteria()
    for r in bounded:
        assert r.converged, r.reason
        assert r.stats["lam_bounds"] == (None, 1.0)
        assert np.max(r.lam_cells, initial=0.0) <= 1.0 * (1 + 1e-12)
        assert r.stats["lam_max"] <= 1.0 * (1 + 1e-12)
        assert r.solved == (r.stats["frac_ws_lt_1e-2"] >= crit.min_fraction)
    assert bounded[1].stats["frac_at_bounds"] > 0
    assert "TAO bnls" in bounded[1].reason and bounded[1].minimiser["path_converged"]
    # continue_to alone, from the bounded τ = 0 member's state: the same bounds held
    set_member(0.0)
    prob.reset()
    prob.solve()
    step = prob.continue_to(set_member, 1.0, 0.0, lam_bounds=(None, 1.0))
    assert step.converged and step.stats["lam_max"] <= 1 + 1e-12
    assert step.energy == pytest.approx(bounded[1].energy, rel=1e-5)
