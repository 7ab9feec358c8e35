"""Benchmark: JIT-compile time of the metric energy forms (ffcx + cffi + C compiler).

The λ-inverse energy ∫ (W_s + W_r) dA (eq. W_s, eq. regularization_energy_density) on a target
mesh (2D cells in 3D), unknown w = (u, λ) ∈ CG1² × DG0, C = ∇u ∇uᵀ with the tangential
gradient, ψ = azimuthal director evaluated at u; quadrature degree 2. Times the energy form,
its gradient ∂Π/∂w and its Hessian ∂²Π/∂w², each compiled
  * cold: in a fresh child process with an empty JIT cache (XDG_CACHE_HOME → a temp dir),
  * then three more times, each in a fresh process sharing that cache. Measured here: the
    2nd process re-compiles the gradient and the 3rd the Hessian (their cache keys depend on
    what the process compiled before, a UFL/ffcx quirk); from the 4th on everything hits.
Nothing is asserted; writes a markdown table to bench-results/jit.md and stdout.
Usage: .venv/bin/python benchmarks/bench_jit.py [--out bench-results/jit.md]
"""
import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def child():
    """Compile the three forms in this process; print their times as JSON."""
    t_imp = time.perf_counter()
    import dolfinx
    import numpy as np
    import ufl
    from mpi4py import MPI

    from fem_morph import compat, directors, metric

    t_imp = time.perf_counter() - t_imp
    mesh = dolfinx.mesh.create_unit_square(MPI.COMM_SELF, 4, 4)
    # a gdim-3 target: lift the flat unit square onto a paraboloid z = x² + y²
    cells = compat.cell_geometry_nodes(mesh)
    x = mesh.geometry.x
    x3 = np.column_stack([x[:, 0], x[:, 1], x[:, 0] ** 2 + x[:, 1] ** 2])
    cell = ufl.Cell("triangle", geometric_dimension=3)
    domain = ufl.Mesh(ufl.VectorElement("Lagrange", cell, 1))
    target = dolfinx.mesh.create_mesh(MPI.COMM_SELF, cells, x3, domain)
    el_u = ufl.VectorElement("CG", target.ufl_cell(), 1, dim=2)
    el_l = ufl.FiniteElement("DG", target.ufl_cell(), 0)
    W = dolfinx.fem.FunctionSpace(target, ufl.MixedElement([el_u, el_l]))
    w = dolfinx.fem.Function(W)
    u, lam = ufl.split(w)
    F = ufl.grad(u)                      # 2x3 tangential gradient
    C = F * F.T
    psi = directors.azimuthal().psi_ufl(u)
    nu = dolfinx.fem.Constant(target, 0.5)
    Gamma = dolfinx.fem.Constant(target, 1e-3)
    dx = ufl.dx(metadata={"quadrature_degree": 2})
    energy = (metric.W_s(C, psi, lam, nu) + metric.W_r(lam, Gamma)) * dx
    grad = ufl.derivative(energy, w, ufl.TestFunction(W))
    hess = ufl.derivative(grad, w, ufl.TrialFunction(W))
    times = {"import_s": t_imp}
    for name, form in (("energy", energy), ("gradient", grad), ("hessian", hess)):
        t0 = time.perf_counter()
        compat.form(form)
        times[name + "_s"] = time.perf_counter() - t0
    print(json.dumps(times))


def run_child(cache):
    env = dict(os.environ, XDG_CACHE_HOME=cache)
    out = subprocess.run([sys.executable, __file__, "--child"], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--out", default="bench-results/jit.md")
    p.add_argument("--child", action="store_true")
    a = p.parse_args()
    if a.child:
        return child()
    with tempfile.TemporaryDirectory(prefix="fem-morph-jit-") as cache:
        runs = [run_child(cache) for _ in range(4)]
    cold = runs[0]
    lines = ["# JIT-compile time of the metric energy forms (dolfinx 0.5.2, ffcx, cffi -O2)", "",
             f"Machine: {platform.node()}, {os.cpu_count()} cores; one process, serial.", "",
             "Form: ∫ (W_s + W_r) dA on a gdim-3 target, w = (u, λ) ∈ CG1² × DG0, "
             "ψ = azimuthal(u), quadrature degree 2.", "",
             "| form | cold cache (s) | 2nd process (s) | 3rd process (s) | warm, 4th (s) |",
             "|---|---|---|---|---|"]
    keys = ("energy", "gradient", "hessian")
    for k in keys:
        lines.append("| " + k + " | " + " | ".join(f"{r[k + '_s']:.3f}" for r in runs) + " |")
    lines.append("| **all three** | " + " | ".join(f"{sum(r[k + '_s'] for k in keys):.3f}"
                                                  for r in runs) + " |")
    lines += ["", f"(import of dolfinx + fem_morph: {cold['import_s']:.2f} s, not included)", ""]
    text = "\n".join(lines)
    print(text)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)


if __name__ == "__main__":
    main()
