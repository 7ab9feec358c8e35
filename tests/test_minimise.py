"""Tests of fem_morph.minimise on small convex energies with known minimisers.

Π(u) = ∫ ½|∇u|² + ½u² + ¼u⁴ − f u dx on the unit square (natural boundary conditions), with f
manufactured from u* = cos πx cos πy (∂u*/∂n = 0 on the boundary): −Δu* + u* + u*³ = f. Every
method must reach the same discrete minimiser, which is computed independently here with
dolfinx's own NewtonSolver on the Euler–Lagrange residual; the discrete minimiser is within
O(h²) of u*. Constant data f ≡ t gives the constant minimiser c + c³ = t (continuation tests).
"""
import dataclasses
import math

import dolfinx
import dolfinx.fem.petsc
import dolfinx.nls.petsc
import numpy as np
import pytest
import ufl
from mpi4py import MPI

from fem_morph import compat, minimise as mn
from fem_morph.minimise import newton

N = 6            # 6×6×2 triangles: 49 P1 dofs
QDEG = 4         # exact for the u⁴ term of P1 functions
DX = ufl.dx(metadata={"quadrature_degree": QDEG})


def u_star(x, lib=ufl):
    return lib.cos(math.pi * x[0]) * lib.cos(math.pi * x[1])


def make_problem(comm=MPI.COMM_WORLD, f=None, admissible=None, start=0.0):
    mesh = dolfinx.mesh.create_unit_square(comm, N, N)
    V = compat.function_space(mesh, "CG", 1)
    u = dolfinx.fem.Function(V)
    u.x.array[:] = start
    x = ufl.SpatialCoordinate(mesh)
    if f is None:
        us = u_star(x)
        f = 2 * math.pi**2 * us + us + us**3
    elif callable(f):
        f = f(x, mesh)
    energy = (0.5 * ufl.inner(ufl.grad(u), ufl.grad(u)) + 0.5 * u**2 + 0.25 * u**4 - f * u) * DX
    return mn.EnergyProblem(energy, u, admissible=admissible), u, f


def reference_solution(u, f):
    """The discrete minimiser from dolfinx's NewtonSolver on δΠ = 0 (independent of minimise)."""
    V = u.function_space
    ur = dolfinx.fem.Function(V)
    v = ufl.TestFunction(V)
    F = (ufl.inner(ufl.grad(ur), ufl.grad(v)) + (ur + ur**3 - f) * v) * DX
    problem = dolfinx.fem.petsc.NonlinearProblem(F, ur)
    solver = dolfinx.nls.petsc.NewtonSolver(V.mesh.comm, problem)
    solver.atol, solver.rtol = 1e-13, 1e-13
    n, ok = solver.solve(ur)
    assert ok
    return ur


def max_diff(a, b, comm):
    n = a.function_space.dofmap.index_map.size_local
    return comm.allreduce(float(np.max(np.abs(a.x.array[:n] - b.x.array[:n]), initial=0)),
                          op=MPI.MAX)


def min_owned(u):
    n = u.function_space.dofmap.index_map.size_local
    return u.function_space.mesh.comm.allreduce(float(u.x.array[:n].min(initial=np.inf)),
                                                op=MPI.MIN)


@pytest.fixture(scope="module")
def reference():
    _, u, f = make_problem()
    return reference_solution(u, f)


# ----------------------------------------------------------------------------- all methods


# Newton-type methods stop at ‖g‖ ≤ gtol = 1e-9 (the default; tighter makes SNES newtonls report
# DIVERGED_LINE_SEARCH, its energy decrease being below round-off); the state error is then
# ≲ ‖H⁻¹‖ gtol ≤ gtol / λ_min(H) with λ_min(H) ≥ λ_min(mass) ≈ h²/12 ≈ 2e-3: tolerance 1e-6
# would be the bound, measured errors are ~3e-10, so 1e-8 leaves a margin and still catches
# a method that stops early.
@pytest.mark.parametrize("method,kw,tol", [
    ("auto", {}, 1e-8),
    ("lm", {}, 1e-8),
    # Newton steps by CG on an earlier LDLᵀ (on the problem's own LDLᵀ: see the test body);
    # dtol 0: stopped on the gradient like the others (the decrement stop: tested below)
    ("lm", {"reuse": 15, "reuse_rtol": 1e-2, "dtol": 0.0}, 1e-8),
    ("newton", {}, 1e-8),
    ("newtontr", {}, 1e-8),
    ("tao", {}, 1e-8),
    # the damped dynamics stops on max |v| < vtol: the residual error is ~ vtol · γ / (κ dt)
    # with κ the mass-scaled stiffness; 1e-6 at the 1e-9 velocity stop measured well inside
    ("dynamics", {"dt": 0.5, "damping": 1.0, "vtol": 1e-9, "gtol": 0.0}, 1e-6),
])
def test_every_method_reaches_the_same_minimiser(method, kw, tol, reference, monkeypatch):
    if kw.get("reuse"):
        monkeypatch.setattr(mn.problem, "LDLT_ABOVE", 10)  # 49 dofs on the problem's LDLᵀ
    problem, u, f = make_problem()
    res = mn.minimise(problem, method=method, **kw)
    assert res.converged, res.summary()
    if kw.get("reuse"):
        assert res.linear_iterations > 0, res.summary()  # CG steps were taken
    assert res.iterations >= 1 and res.time > 0 and math.isfinite(res.energy)
    assert res.grad_norm <= (1e-9 if method != "dynamics" else 1e-5)
    assert max_diff(u, reference, u.function_space.mesh.comm) < tol
    # the energy reported is the energy of the state left in u
    E = u.function_space.mesh.comm.allreduce(dolfinx.fem.assemble_scalar(problem.E), op=MPI.SUM)
    assert res.energy == pytest.approx(E, rel=1e-12)
    assert set(res.summary()) >= {"converged", "reason", "iterations", "energy", "time_s"}


@pytest.mark.parametrize("ordering,out_of_core", [(None, False), (0, False), (None, True)])
def test_the_ldlt_factor_has_the_controls_it_is_given(ordering, out_of_core, monkeypatch):
    # direct_ksp's factor is analysed with mumps_controls: the ordering MUMPS_ORDERING (4,
    # PORD; and 0, AMD: both in every MUMPS), used as asked (INFOG(7)) — an ICNTL(7) set by
    # MatMumpsSetIcntl before the analysis is reset by PETSc to 7, MUMPS's own choice, which
    # is AMF on this 49-unknown matrix: that fails here; ICNTL(13) = 1 (negative pivots
    # counted under MPI too); the factor in files with out_of_core
    if ordering is not None:
        monkeypatch.setattr(mn.problem, "MUMPS_ORDERING", ordering)
    problem, u, f = make_problem()
    problem.out_of_core = out_of_core
    problem.hessian(problem.A)
    assert problem.factorise() == 0  # a convex energy: no negative pivot
    F = problem.direct_ksp().getPC().getFactorMatrix()
    assert F.getMumpsIcntl(7) == mn.problem.MUMPS_ORDERING == F.getMumpsInfog(7)
    assert F.getMumpsIcntl(13) == 1
    assert F.getMumpsIcntl(22) == int(out_of_core)
    problem.release()


def test_discrete_minimiser_is_within_O_h2_of_the_manufactured_solution(reference):
    xy = reference.function_space.tabulate_dof_coordinates()
    err = np.max(np.abs(reference.x.array - u_star(xy.T, np)))
    # P1 nodal error ≲ C h² |u*|_{W2,∞} with |u*|_{W2,∞} = π²; C = 1/4 is generous for h = 1/6
    assert err < 0.25 * (1 / N) ** 2 * math.pi**2
    assert err > 1e-4  # and it is a discretisation, not the exact u*


@pytest.mark.mpi
def test_parallel_minimise_matches_parallel_reference(comm):
    problem, u, f = make_problem(comm)
    ref = reference_solution(u, f)
    for method in ("auto", "tao"):
        u.x.array[:] = 0.0
        res = mn.minimise(problem, method=method, gtol=1e-11)
        assert res.converged, res.summary()
        assert max_diff(u, ref, comm) < 1e-8  # as in the serial test


# ----------------------------------------------------------------------------- auto fallback


def nonnegative(u):
    """Admissible iff u ≥ 0 everywhere (collective)."""
    m = min_owned(u)
    return None if m >= 0 else f"u < 0 (min {m:.3g})"


def test_auto_falls_back_to_tao_and_lists_the_attempt():
    """f = 4x − 3 pulls u below 0 on the left; admissible only for u ≥ 0. LM (no bounds) can
    only creep towards the constraint with backtracked steps and runs out of iterations; TAO
    bnls with the bound u ≥ 0 solves the obstacle problem."""
    problem, u, _ = make_problem(f=lambda x, mesh: 4 * x[0] - 3, admissible=nonnegative,
                                 start=1.0)
    lower = dolfinx.fem.Function(u.function_space)  # 0
    res = mn.minimise(problem, method="auto", lower=lower, max_it=30)
    assert res.converged and res.method == "tao-bnls", res.summary()
    assert len(res.attempts) == 1 and res.attempts[0]["method"] == "lm"
    assert res.attempts[0]["converged"] is False
    assert res.time >= res.attempts[0]["time_s"]
    # the obstacle is active somewhere and respected everywhere
    assert min_owned(u) >= 0.0
    n = u.function_space.dofmap.index_map.size_local
    assert np.any(u.x.array[:n] == 0.0) and np.any(u.x.array[:n] > 1e-3)


def test_auto_restarts_from_the_initial_state(monkeypatch):
    """Whatever the first method did to the state, TAO starts from the caller's state."""
    problem, u, f = make_problem(start=0.3)
    seen = {}
    real_tao = newton._tao

    def failing_lm(problem_, opt):
        problem_.w.x.array[:] = 1e3  # a failed run leaves garbage behind
        return mn.MinimiseResult(False, "forced failure", 7, math.inf, math.nan, 0.01, "lm")

    def spy_tao(problem_, opt):
        seen["start"] = problem_.w.x.array.copy()
        return real_tao(problem_, opt)

    monkeypatch.setattr(newton, "_lm", failing_lm)
    monkeypatch.setattr(newton, "_tao", spy_tao)
    res = mn.minimise(problem)
    assert np.all(seen["start"] == 0.3)
    assert res.converged and res.attempts[0]["reason"] == "forced failure"


# ----------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("method", ["auto", "lm", "newton", "newtontr", "tao"])
def test_inadmissible_start_is_not_converged_with_message(method):
    problem, u, _ = make_problem(admissible=nonnegative, start=-1.0)
    res = mn.minimise(problem, method=method)
    assert not res.converged
    assert "not admissible" in res.reason and "u < 0" in res.reason


def test_inadmissible_start_dynamics():
    problem, u, _ = make_problem(admissible=nonnegative, start=-1.0)
    res = mn.minimise(problem, method="dynamics", dt=0.5, vtol=1e-6, max_steps=2000)
    assert not res.converged and "not admissible" in res.reason


def test_unknown_method_and_bad_options_raise():
    with pytest.raises(mn.MinimiseError) as e:
        mn.MinimiseOptions(method="bfgs")
    for m in mn.METHODS:
        assert m in str(e.value)
    problem, _, _ = make_problem()
    with pytest.raises(mn.MinimiseError, match="unknown method 'nope'"):
        mn.minimise(problem, method="nope")
    with pytest.raises(mn.MinimiseError, match="gtol"):
        mn.MinimiseOptions(gtol=float("nan"))
    with pytest.raises(mn.MinimiseError, match="max_it"):
        mn.MinimiseOptions(max_it=0)


def test_an_unknown_option_is_refused_by_name():
    """A misspelt option is named in the error (an input error), and the frozen options are
    changed only through but()."""
    problem, _, _ = make_problem()
    with pytest.raises(mn.MinimiseOptionsError, match="'gtoll'"):
        mn.minimise(problem, gtoll=1e-9)
    opt = mn.MinimiseOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        opt.gtol = 1.0
    assert opt.but(gtol=1e-3).gtol == 1e-3 and opt.gtol == 1e-9


# ----------------------------------------------------------------------------- continuation


def cubic_root(t):
    """The real c with c + c³ = t (Cardano)."""
    s = math.sqrt(t**2 / 4 + 1 / 27)
    return math.copysign(abs(t / 2 + s) ** (1 / 3), t / 2 + s) + \
        math.copysign(abs(t / 2 - s) ** (1 / 3), t / 2 - s)


def constant_load_problem(admissible=None):
    mesh = dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, 3, 3)
    t = dolfinx.fem.Constant(mesh, 0.0)
    V = compat.function_space(mesh, "CG", 1)
    u = dolfinx.fem.Function(V)
    energy = (0.5 * ufl.inner(ufl.grad(u), ufl.grad(u)) + 0.5 * u**2 + 0.25 * u**4 - t * u) * DX
    adm = None if admissible is None else (lambda w: admissible(w, float(t.value)))
    return mn.EnergyProblem(energy, u, admissible=adm), u, t


def test_follow_path_reaches_t_end_with_the_analytic_states():
    problem, u, t = constant_load_problem()

    def set_t(value):
        t.value = value

    path = mn.follow_path(problem, set_t, t_end=2.0, step=0.25, keep_states=True,
                          options=mn.MinimiseOptions(gtol=1e-11))
    assert path.converged and path.t_reached == pytest.approx(2.0, abs=1e-14)
    ts = [s.t for s in path.steps]
    assert ts == sorted(ts) and ts[-1] == pytest.approx(2.0, abs=1e-14)
    for s in path.steps:
        assert np.allclose(s.state, cubic_root(s.t), atol=1e-10), s.t  # c + c³ = t, round-off
    assert np.allclose(u.x.array, cubic_root(2.0), atol=1e-10)
    assert path.n_failed == 0 and path.iterations >= len(path.steps)


def test_follow_path_marks_not_converged_and_keeps_last_good_state():
    """Beyond t = 0.55 every state is refused: the step cannot be rescued by halving."""
    def refuse_beyond(w, t_value):
        return None if t_value <= 0.55 else f"t = {t_value:.3g} is beyond the admissible range"

    problem, u, t = constant_load_problem(refuse_beyond)

    def set_t(value):
        t.value = value

    path = mn.follow_path(problem, set_t, t_end=1.0, step=0.2, step_min=1e-3,
                          options=mn.MinimiseOptions(gtol=1e-11))
    assert not path.converged
    assert "last good state kept" in path.reason and "step_min" in path.reason
    assert path.n_failed >= 1
    assert 0.4 <= path.t_reached <= 0.55
    assert path.steps[-1].t == pytest.approx(path.t_reached)
    # the state left in u is the solution at t_reached, and t is set back to it
    assert float(t.value) == pytest.approx(path.t_reached)
    assert np.allclose(u.x.array, cubic_root(path.t_reached), atol=1e-10)


def test_follow_path_settle_decides_each_step_before_it_is_accepted():
    """``settle(t, res)`` sees each converged step before it is accepted, and what it returns
    decides: a result marked not converged (here every step beyond t = 0.55) fails the step
    like a failed Newton (halved, then the last good state kept); a settle that moves the state
    (pushed by 0.1, then minimised again) hands on the state it reached, which is what
    ``on_step`` and the kept states see (the analytic root c + c³ = t, to round-off)."""
    problem, u, t = constant_load_problem()
    opt = mn.MinimiseOptions(gtol=1e-11)
    offered, accepted = [], []

    def set_t(value):
        t.value = value

    def settle(tv, res):
        offered.append(tv)
        if tv > 0.55:
            return dataclasses.replace(res, converged=False)
        u.x.array[:] += 0.1
        u.x.scatter_forward()
        return mn.minimise(problem, opt)

    path = mn.follow_path(problem, set_t, t_end=1.0, step=0.2, step_min=1e-3, keep_states=True,
                          options=opt, settle=settle,
                          on_step=lambda tv, res: accepted.append(tv))
    assert not path.converged and 0.4 <= path.t_reached <= 0.55
    assert any(tv > 0.55 for tv in offered) and set(accepted) <= set(offered)
    assert accepted == [s.t for s in path.steps] and max(accepted) <= 0.55
    for s in path.steps:
        assert np.allclose(s.state, cubic_root(s.t), atol=1e-10), s.t
    assert np.allclose(u.x.array, cubic_root(path.t_reached), atol=1e-10)


def test_follow_path_through_given_values():
    problem, u, t = constant_load_problem()
    seen = []

    def set_t(value):
        t.value = value

    path = mn.follow_path(problem, set_t, t_values=[0.5, 1.0, 3.0],
                          on_step=lambda tv, res: seen.append((tv, res.converged)))
    assert path.converged
    assert [tv for tv, _ in seen][-1] == 3.0 and {tv for tv, _ in seen} >= {0.5, 1.0, 3.0}
    assert np.allclose(u.x.array, cubic_root(3.0), atol=1e-8)


# ----------------------------------------------------------------------------- quadratic energies


def _quadratic(sign=1.0, comm=MPI.COMM_WORLD):
    """Π(u) = ∫ ½|∇u|² + sign·½u² − f u dx (quadratic; convex for sign = +1) and its unknown."""
    mesh = dolfinx.mesh.create_unit_square(comm, N, N)
    V = compat.function_space(mesh, "CG", 1)
    u = dolfinx.fem.Function(V)
    u.x.array[:] = 0.3  # the exact step's answer does not depend on where it starts
    x = ufl.SpatialCoordinate(mesh)
    f = 1.0 + x[0] * x[1]
    energy = (0.5 * ufl.inner(ufl.grad(u), ufl.grad(u)) + sign * 0.5 * u**2 - f * u) * DX
    return mn.EnergyProblem(energy, u), u, f


def test_solve_quadratic_is_the_linear_solve_of_the_euler_lagrange_equation():
    """One exact step lands on the minimiser that dolfinx's LinearProblem (its own LU) finds for
    (∇u, ∇v) + (u, v) = (f, v): both are the same linear system solved directly, so they agree
    to round-off (1e-12 on values of order 1); the energy reported is Π there."""
    problem, u, f = _quadratic()
    res = mn.solve_quadratic(problem)
    V = u.function_space
    a_, v_ = ufl.TrialFunction(V), ufl.TestFunction(V)
    ref = dolfinx.fem.petsc.LinearProblem(
        (ufl.inner(ufl.grad(a_), ufl.grad(v_)) + a_ * v_) * DX, f * v_ * DX,
        petsc_options={"ksp_type": "preonly", "pc_type": "lu"}).solve()
    assert res.converged and res.iterations == 1 and res.inertia == 0
    assert max_diff(u, ref, MPI.COMM_WORLD) < 1e-12
    assert res.energy == pytest.approx(problem.energy(), rel=1e-14)
    problem.release()


def test_solve_quadratic_of_another_energy_on_the_same_unknown():
    """A QuadraticEnergy given by its forms is minimised in the problem's unknown (its Hessian
    in the problem's matrix): the same minimiser as that energy's own problem (1e-12)."""
    host, u, f = _quadratic(sign=-1.0)   # the host's own energy is not even convex
    own, u_own, _ = _quadratic()
    ref = mn.solve_quadratic(own)
    V = u.function_space
    E = (0.5 * ufl.inner(ufl.grad(u), ufl.grad(u)) + 0.5 * u**2 - f * u) * DX
    R = ufl.derivative(E, u, ufl.TestFunction(V))
    H = ufl.derivative(R, u, ufl.TrialFunction(V))
    res = mn.solve_quadratic(host, energy=mn.QuadraticEnergy(
        compat.form(E), compat.form(R), compat.form(H), []))
    assert res.converged and ref.converged
    n = V.dofmap.index_map.size_local
    assert np.max(np.abs(u.x.array[:n] - u_own.x.array[:n])) < 1e-12
    assert res.energy == pytest.approx(ref.energy, rel=1e-12)
    host.release()
    own.release()


def test_solve_quadratic_refuses_an_indefinite_energy():
    """Π with −½u² has negative eigenvalues on this mesh (the smallest stiffness eigenvalue, 0
    for the constant, minus the mass): the step is not a minimiser; not converged, the state
    left where it was."""
    problem, u, _ = _quadratic(sign=-1.0)
    before = u.x.array.copy()
    res = mn.solve_quadratic(problem)
    assert not res.converged and res.inertia and res.inertia > 0
    assert "not positive definite" in res.reason
    assert np.array_equal(u.x.array, before)
    problem.release()


# ----------------------------------------------------------------------------- reused factorisations


def test_reuse_options_are_validated():
    for bad in ({"reuse": 1.5}, {"reuse": -1}, {"reuse": True}, {"reuse_rtol": 0.0},
                {"reuse_rtol": 1.0}):
        with pytest.raises(mn.MinimiseOptionsError):
            mn.MinimiseOptions(**bad)


def test_reuse_stops_on_the_newton_decrement_of_an_exact_step_only(monkeypatch, reference):
    """With CG steps on an earlier factorisation to a loose tolerance (½ of ‖g‖) and the gradient
    tests off, only the Newton decrement can stop the run: a CG step's decrement bounds nothing
    (its error is up to the CG tolerance), so the stop must come on a freshly factorised step
    (``factor_age`` 0), and then the state is within the decrement's bound of the minimiser:
    ½ gᵀH⁻¹g ≤ dtol |Π| gives ‖e‖_H ≤ √(2 dtol |Π|), and ‖e‖_∞ ≤ ‖e‖_H / √λ_min(H) with
    λ_min(H) ≥ h²/12 ≈ 2e-3 (the mass term; see the method tests above)."""
    monkeypatch.setattr(mn.problem, "LDLT_ABOVE", 10)  # this 49-dof problem on its own LDLᵀ
    problem, u, _ = make_problem()
    res = mn.minimise(problem, mn.MinimiseOptions(method="lm", reuse=15, reuse_rtol=0.5,
                                                  gtol=0.0, rtol=0.0))
    assert res.converged and "decrement" in res.reason
    assert res.linear_iterations > 0  # CG steps were taken
    assert res.factor_age == 0
    bound = math.sqrt(2 * mn.MinimiseOptions().dtol * abs(res.energy) / 2e-3)
    assert max_diff(u, reference, MPI.COMM_WORLD) < bound
    problem.release()


def test_a_shifted_step_s_decrement_does_not_stop_lm_at_a_kink():
    """Π = ∫ 10⁻³|u − 1| + ½·10⁻⁴ u² + 10⁶ dx has its minimiser at the kink u = 1, where the
    gradient does not vanish (±10⁻³ per unit area on either side) and the Hessian (the u² term)
    predicts steps far past it. The line search cuts them and the LM shift μ grows until a
    shifted step's gᵀ(H + μD)⁻¹g/2 falls below dtol |Π| (10⁻⁸ with the 10⁶): that says nothing
    of g, and |g| stays ≈ 2·10⁻⁴ (rtol 10⁻⁸ of the start's). Only an unshifted decrement may
    stop the run: not converged, with the gradient left in the result."""
    mesh = dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, 4, 4)
    u = dolfinx.fem.Function(compat.function_space(mesh, "CG", 1))
    u.x.array[:] = 1.3
    dx = ufl.dx(metadata={"quadrature_degree": 2})
    problem = mn.EnergyProblem((1e-3 * abs(u - 1.0) + 0.5e-4 * u**2 + 1e6) * dx, u)
    res = mn.minimise(problem, mn.MinimiseOptions(method="lm", max_it=60))
    assert abs(u.x.array - 1.0).max() < 1e-3  # it went to the kink ...
    assert res.grad_norm > 1e-4               # ... where the gradient is not small
    assert not res.converged and "decrement" not in res.reason


def _factorised_start(monkeypatch):
    """The 49-dof problem at its start u = 0 on its own LDLᵀ, H₀ = its Hessian factorised (no
    negative pivot), g its gradient: (problem, g)."""
    monkeypatch.setattr(mn.problem, "LDLT_ABOVE", 10)
    problem, u, _ = make_problem()
    problem.hessian(problem.A)
    assert problem.factorise(problem.A) == 0
    g = problem.b.duplicate()
    problem.gradient(g)
    assert g.norm() > 0
    return problem, g


@pytest.mark.mpi
def test_factor_cg_solves_in_one_iteration_on_a_multiple_of_the_factorised_matrix(monkeypatch):
    """KSPCG preconditioned by the LDLᵀ of H₀ on A = 2 H₀: M⁻¹A = 2 I, so from x₀ = H₀⁻¹ g
    (residual −g, not below 1e-10 ‖g‖) one CG iteration gives A⁻¹ g = ½ H₀⁻¹ g exactly in
    exact arithmetic (α = ½); to 1e-12 relative (round-off of two factor solves; the system
    is well conditioned relative to M)."""
    problem, g = _factorised_start(monkeypatch)
    x, ref = g.duplicate(), g.duplicate()
    assert problem.solve_factorised(g, ref)
    ref.scale(0.5)
    problem.A.scale(2.0)
    cg = newton.factor_cg(problem, 1e-10, 5)
    ok, its = newton._pcg(problem, cg, problem.A, g, x)
    assert ok and its == 1, (ok, its, cg.getConvergedReason())
    x.axpy(-1.0, ref)
    assert x.norm() <= 1e-12 * ref.norm(), x.norm() / ref.norm()
    cg.destroy()
    problem.release()


@pytest.mark.mpi
def test_factor_cg_refuses_negative_curvature_that_kspcg_accepts(monkeypatch):
    """A = −H₀ with the LDLᵀ of H₀ as preconditioner: M⁻¹A = −I, every pᵀAp < 0. KSPCG's own
    test (a change of sign of pᵀAp, or pᵀAp = 0) lets it converge in one iteration (to
    A⁻¹ g = −H₀⁻¹ g, α = −1); the step must still be refused (non-positive curvature: its
    Ritz value is −1), so that the Newton step factorises."""
    problem, g = _factorised_start(monkeypatch)
    problem.A.scale(-1.0)
    x = g.duplicate()
    cg = newton.factor_cg(problem, 1e-10, 5)
    ok, its = newton._pcg(problem, cg, problem.A, g, x)
    assert cg.getConvergedReason() > 0 and its == 1   # KSPCG alone accepts it
    assert not ok
    assert cg.computeEigenvalues().real == pytest.approx([-1.0], rel=1e-10)
    cg.destroy()
    problem.release()


def _condensable(comm=MPI.COMM_WORLD, condense=True):
    """Π(u, s) = ∫ ½|∇u|² + ½u² + ¼u⁴ + ½s² + ¼s⁴ + ½us − f u dx, u ∈ CG1, s ∈ DG0 (the s block
    of the Hessian is diagonal, and positive: 1 + 3s² per cell), f as in the module's
    problem; strictly convex (the pointwise Hessian [[1 + 3u², ½], [½, 1 + 3s²]] is positive
    definite). With ``condense`` the direct steps factorise the Schur complement on u."""
    mesh = dolfinx.mesh.create_unit_square(comm, N, N)
    cell = mesh.ufl_cell()
    W = compat.mixed_space(mesh, [compat.element("CG", cell, 1), compat.element("DG", cell, 0)])
    w = dolfinx.fem.Function(W)
    u, s = ufl.split(w)
    x = ufl.SpatialCoordinate(mesh)
    us = u_star(x)
    f = 2 * math.pi**2 * us + us + us**3
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": QDEG})
    E = (0.5 * ufl.inner(ufl.grad(u), ufl.grad(u)) + 0.5 * u**2 + 0.25 * u**4 + 0.5 * s**2
         + 0.25 * s**4 + 0.5 * u * s - f * u) * dx
    dofs = compat.cell_dofs(W.sub(1)).ravel() if condense else None
    return mn.EnergyProblem(E, w, condense=dofs), w


@pytest.mark.mpi
def test_reuse_through_the_condensed_solve_reaches_the_uncondensed_minimiser(cg_steps):
    """CG steps whose preconditioner is the condensed factorisation (Schur complement on u,
    :mod:`condensation`) against exact Newton on the whole Hessian (a private LU, no
    condensation, no reuse): the same minimiser. Each stops at ‖g‖ ≤ 1e-9 or on the Newton
    decrement of a factorised step, so the two states differ by at most (‖g₁‖ + ‖g₀‖) /
    λ_min(H) to first order, λ_min(H) = 0.0118 at the minimiser (measured, dense
    eigenvalues; 0.01 taken). (A tighter gtol with dtol 0 is below what the line search on Π
    resolves: a step's decrease ½ gᵀH⁻¹g is then under Π's round-off and the run may stall.)"""
    runs = {}
    for name, condense, kw in (("reuse", True, {"reuse": 15, "reuse_rtol": 1e-2}),
                               ("exact", False, {})):
        problem, w = _condensable(condense=condense)
        res = mn.minimise(problem, method="lm", rtol=0.0, **kw)
        assert res.converged, res.summary()
        if condense:
            assert problem._direct_of == "condensed"
        runs[name] = (w, res)
        problem.release()
    assert cg_steps["n"] > 0 and runs["reuse"][1].linear_iterations > 0, cg_steps
    (w1, r1), (w0, r0) = runs["reuse"], runs["exact"]
    n = w0.function_space.dofmap.index_map.size_local * w0.function_space.dofmap.index_map_bs
    diff = MPI.COMM_WORLD.allreduce(float(np.max(np.abs(w1.x.array[:n] - w0.x.array[:n]),
                                                 initial=0)), op=MPI.MAX)
    assert diff <= (r1.grad_norm + r0.grad_norm) / 0.01, (diff, r1.grad_norm, r0.grad_norm)
    assert r1.energy == pytest.approx(r0.energy, rel=1e-12)


@pytest.mark.mpi
def test_parallel_reuse_matches_parallel_reference(comm, monkeypatch):
    """Under MPI: the CG steps on an earlier LDLᵀ (``reuse``) reach the reference minimiser
    of the same distributed problem: within ‖g‖ / λ_min(H) of it (λ_min(H) ≥ h²/12 ≈ 2e-3,
    as above; the reference's own error, ≤ 1e-13 / 2e-3, is added)."""
    monkeypatch.setattr(mn.problem, "LDLT_ABOVE", 10)
    problem, u, f = make_problem(comm)
    ref = reference_solution(u, f)
    res = mn.minimise(problem, method="lm", reuse=15, reuse_rtol=1e-2)
    assert res.converged and res.linear_iterations > 0, res.summary()
    assert max_diff(u, ref, comm) <= (res.grad_norm + 1e-13) / 2e-3
    problem.release()
