"""The linear solves of the Newton steps (fem_morph.minimise ``petsc_options``): a Krylov
method chosen through PETSc options reaches the direct solver's answer, a failing inner solve
is detected and replaced by a direct factorisation (never accepted), bad options are refused
with a clear error, the options prefix is cleaned up, and under MPI 2 ranks give the serial
answer."""
import math

import dolfinx
import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from fem_morph import compat, directors, inverse, minimise as mn, targets

KRYLOV = {"ksp_type": "minres", "pc_type": "hypre"} if PETSc.Sys.hasExternalPackage(
    "hypre") else {"ksp_type": "minres", "pc_type": "gamg"}
DX = ufl.dx(metadata={"quadrature_degree": 4})


def quartic(comm=MPI.COMM_WORLD, n=8):
    """Π(u) = ∫ ½|∇u|² + ½u² + ¼u⁴ − f u on the unit square (convex, one minimiser)."""
    mesh = dolfinx.mesh.create_unit_square(comm, n, n)
    V = compat.function_space(mesh, "CG", 1)
    u = dolfinx.fem.Function(V)
    x = ufl.SpatialCoordinate(mesh)
    f = 10 * ufl.cos(math.pi * x[0]) * ufl.cos(math.pi * x[1])
    energy = (0.5 * ufl.inner(ufl.grad(u), ufl.grad(u)) + 0.5 * u**2 + 0.25 * u**4 - f * u) * DX
    return mn.EnergyProblem(energy, u), u


def owned(u):
    return u.x.array[: u.function_space.dofmap.index_map.size_local].copy()


def fm_options():
    return [k for k in PETSc.Options().getAll() if k.startswith("fm_ksp_")]


def test_default_is_direct_and_reports_it():
    pr, u = quartic()
    res = mn.minimise(pr, mn.MinimiseOptions(method="lm"))
    assert res.converged, res.reason
    assert res.linear_solver == "direct" and res.linear_iterations == 0
    assert res.linear_solves == res.iterations and res.linear_fallbacks == 0
    assert res.summary()["linear"]["solver"] == "direct"


@pytest.mark.parametrize("opts", [KRYLOV, {"ksp_type": "gmres", "pc_type": "gamg"},
                                  {"ksp_type": "cg", "pc_type": "jacobi", "ksp_rtol": 1e-12}])
def test_krylov_reaches_the_direct_minimiser(opts):
    pr, u = quartic()
    direct = mn.minimise(pr, mn.MinimiseOptions(method="lm"))
    ref = owned(u)
    u.x.array[:] = 0.0
    res = mn.minimise(pr, mn.MinimiseOptions(method="lm", petsc_options=opts))
    assert res.converged, res.reason
    assert res.linear_solver == f"{opts['ksp_type']}+{opts['pc_type']}"
    assert res.linear_iterations > res.linear_solves > 0  # inner iterations counted
    assert all(k.startswith("CONVERGED") for k in res.linear_reasons), res.linear_reasons
    assert res.linear_fallbacks == 0
    # the same minimiser: gradient tolerance 1e-9 on an O(1) solution (measured ~1e-12)
    assert np.max(np.abs(owned(u) - ref)) < 1e-8
    assert abs(res.energy - direct.energy) < 1e-12 * abs(direct.energy)
    assert not fm_options()  # the options under the solver's prefix are gone


def test_failing_inner_solve_is_detected_and_replaced_by_direct():
    # CG with one iteration cannot reach rtol 1e-12: every Krylov solve fails (DIVERGED_MAX_IT);
    # lm must not take those steps: after krylov_failures failures it factorises directly
    pr, u = quartic()
    direct = mn.minimise(pr, mn.MinimiseOptions(method="lm"))
    ref = owned(u)
    u.x.array[:] = 0.0
    res = mn.minimise(pr, mn.MinimiseOptions(
        method="lm", petsc_options={"ksp_type": "cg", "pc_type": "jacobi", "ksp_max_it": 1,
                                    "ksp_rtol": 1e-12}))
    assert res.converged, res.reason
    assert res.linear_reasons.get("DIVERGED_MAX_IT") == 3, res.linear_reasons
    assert res.linear_fallbacks == 1 and res.linear_solver == "cg+jacobi then direct"
    assert np.max(np.abs(owned(u) - ref)) < 1e-8
    assert abs(res.energy - direct.energy) < 1e-12 * abs(direct.energy)


def test_snes_reports_a_failing_inner_solve():
    pr, u = quartic()
    res = mn.minimise(pr, mn.MinimiseOptions(
        method="newton", petsc_options={"ksp_type": "cg", "pc_type": "none", "ksp_max_it": 1,
                                        "ksp_rtol": 1e-12}))
    assert not res.converged and "LINEAR" in res.reason, res.reason


def test_bad_options_give_a_clear_error():
    with pytest.raises(mn.MinimiseError, match="not a PETSc KSP type"):
        mn.MinimiseOptions(petsc_options={"ksp_type": "no_such_krylov"})
    with pytest.raises(mn.MinimiseError, match="not a PETSc PC type"):
        mn.MinimiseOptions(petsc_options={"pc_type": "boomeramg"})
    with pytest.raises(mn.MinimiseError, match="without '-'"):
        mn.MinimiseOptions(petsc_options={"-ksp_type": "cg"})
    with pytest.raises(mn.MinimiseError, match="dict of PETSc options"):
        mn.MinimiseOptions(petsc_options=["ksp_type", "cg"])
    # a prefix of options set by the user: checked by PETSc when the solver is set up
    opts = PETSc.Options()
    opts["badsolver_ksp_type"] = "no_such_krylov"
    pr, _ = quartic()
    try:
        with pytest.raises(mn.MinimiseError, match="rejected by PETSc"):
            mn.minimise(pr, mn.MinimiseOptions(method="lm", petsc_options="badsolver_"))
    finally:
        del opts["badsolver_ksp_type"]


def test_prefix_options_are_used():
    opts = PETSc.Options()
    opts["mysolve_ksp_type"] = "gmres"
    opts["mysolve_pc_type"] = "jacobi"
    pr, _ = quartic()
    try:
        res = mn.minimise(pr, mn.MinimiseOptions(method="lm", petsc_options="mysolve_"))
    finally:
        del opts["mysolve_ksp_type"]
        del opts["mysolve_pc_type"]
    assert res.converged and res.linear_solver == "gmres+jacobi", res.linear_solver


def _inverse_cone(n, comm=MPI.COMM_WORLD, petsc_options=None):
    tg = targets.cone(0.85, 0.5, n_triangles=n, comm=comm)
    P = inverse.InverseProblem(tg, directors.azimuthal(), 0.5, 0.005)
    return P.solve(options=mn.MinimiseOptions(petsc_options=petsc_options))


def test_inverse_cone_krylov_equals_direct():
    # 4k cells, mesh sequencing: measured λ equal to 5e-11, energies to 1e-15 (relative)
    direct = _inverse_cone(4000)
    kry = _inverse_cone(4000, petsc_options=KRYLOV)
    assert direct.converged and kry.converged, (direct.reason, kry.reason)
    assert kry.minimiser["linear"]["solver"] == f"{KRYLOV['ksp_type']}+{KRYLOV['pc_type']}"
    assert kry.minimiser["linear"]["iterations"] > 0
    assert np.max(np.abs(kry.lam_cells - direct.lam_cells)) < 1e-7
    assert abs(kry.energy - direct.energy) < 1e-9 * abs(direct.energy)


def test_forward_cone_krylov_equals_direct():
    from fem_morph import analysis, meshing, shell

    # the Koiter shell (patch bending, LDLᵀ by default), 800 cells, one path: measured
    # energies equal to 1e-15 (relative)
    out = {}
    for name, po in (("direct", None), ("krylov", KRYLOV)):
        lin = []
        mesh = meshing.disk(1.0, n_triangles=800)
        r = shell.activate(mesh, directors.azimuthal(), 0.5, 0.85, 0.05, coarse=None,
                           bending="koiter", petsc_options=po,
                           on_step=lambda t, res: lin.append(res))
        assert r.converged, r.reason
        out[name] = (r.energy, analysis.cone_angle(r.positions, mesh.comm), lin)
    (e_d, b_d, lin_d), (e_k, b_k, lin_k) = out["direct"], out["krylov"]
    assert all(res.linear_solver == "direct" for res in lin_d)
    assert any(res.linear_solver.startswith(KRYLOV["ksp_type"]) for res in lin_k)
    assert abs(e_k - e_d) < 1e-8 * abs(e_d), (e_k, e_d)
    assert abs(b_k - b_d) < 1e-6, (b_k, b_d)


@pytest.mark.mpi
def test_krylov_on_two_ranks_equals_serial():
    # under mpirun -n 2: the inverse cone with the Krylov path on COMM_WORLD and on COMM_SELF
    world = _inverse_cone(3000, MPI.COMM_WORLD, KRYLOV)
    serial = _inverse_cone(3000, MPI.COMM_SELF, KRYLOV)
    assert world.converged and serial.converged, (world.reason, serial.reason)
    assert world.minimiser["linear"]["iterations"] > 0
    assert abs(world.energy - serial.energy) < 1e-9 * abs(serial.energy)
    assert abs(world.stats["lam_min"] - serial.stats["lam_min"]) < 1e-7
    assert abs(world.stats["lam_max"] - serial.stats["lam_max"]) < 1e-7


def _resident_mb() -> float:
    import gc

    gc.collect()
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


@pytest.mark.parametrize("method, n", [("tao", 4000), ("newton", 4000), ("lm", 18000)])
def test_repeated_minimisations_free_what_they_made(method, n):
    # TAO's destroy alone kept its KSP's LU alive: +6.7 MB of resident memory per call on the
    # 4k-cell inverse (+27 MB over five calls), never freed; before minimise collected
    # petsc4py's parked objects, each lm run of the 18k-cell inverse (5 Newton steps) left
    # +2.5 MB for good (+12 MB over five). After the first call (which allocates what stays:
    # forms, pools) five more may add at most 3 MB (allocator noise measured below 1 MB)
    t = targets.cone(0.85, 0.5, n_triangles=n, embed_center=False, comm=MPI.COMM_SELF)
    P = inverse.InverseProblem(t, directors.azimuthal(), 0.5, 0.005)
    mem = []
    for _ in range(6):
        P.reset(lam=0.9)
        mn.minimise(P.problem, method=method, max_it=5)
        mem.append(_resident_mb())
    assert mem[-1] - mem[0] < 3.0, mem


def test_vectors_dropped_between_minimisations_are_freed_by_the_next_one():
    # a caller's dropped copies of the state (paths and multistarts make them) are parked by
    # petsc4py until a collective clean-up; minimise makes one: three rounds of 200 dropped
    # copies (56 MB each here) must cost one round, not three
    t = targets.cone(0.85, 0.5, n_triangles=18000, embed_center=False, comm=MPI.COMM_SELF)
    P = inverse.InverseProblem(t, directors.azimuthal(), 0.5, 0.005)
    mem = []
    for _ in range(3):
        for _ in range(200):
            P.problem.state_vector()
        mn.minimise(P.problem, method="lm", max_it=1)
        mem.append(_resident_mb())
    assert mem[-1] - mem[0] < 5.0, mem
