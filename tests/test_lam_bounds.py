"""λ within the material's range: inverse.solve(..., lam_bounds=(lo, hi))."""
import math

import numpy as np
import pytest
from mpi4py import MPI

from fem_morph import directors, inverse, targets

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
