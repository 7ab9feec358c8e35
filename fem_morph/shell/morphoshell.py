"""MorphoShell's files in fem-morph: its legacy-VTK input (a flat triangle mesh with ā per
triangle) as a case to activate here, and its output (the deformed mesh) to compare with.

MorphoShell (Duffy & Biggins, the C++ damped-dynamics shell code the paper used) reads a
legacy VTK POLYDATA: the flat nodes (z = 0), the triangles, and per triangle a field
``abar_info`` (ā_xx, ā_xy, ā_yy), ``bbar_info`` (b̄_xx, b̄_xy, b̄_yy, the programmed curvature
in flat coordinates), ``ref_thicknesses`` and
``ref_shear_moduli``; per node ``constraint_indicators`` and ``node_tags``. It writes one
POLYDATA per output step with the same nodes and triangles in the same order, its second line
``dial_factor = ..., stepcount = ...``. Files are read with pyvista (VTK's own reader).

Sign of b: MorphoShell's second fundamental form is b_ij = −n·φ,ᵢⱼ (n = φ,ₓ × φ,ᵧ/|·|),
fem-morph's b_ij = +n·φ,ᵢⱼ (:mod:`patch_bending`); :func:`read_input` returns
``MorphoShellCase.bbar`` in fem-morph's sign, −``bbar_info`` (docs/shape.md: with the raw sign
the two codes reach mirror images of each other).

Thickness: MorphoShell's stretch energy is four times the standard Koiter form, so its t is
twice the standard Koiter thickness t_K that :func:`shell.activate` takes (docs/shell.md):
``MorphoShellCase.koiter_thickness`` = t / 2.

ā is activated here as the nematic metric ā = λ² n⊗n + λ^(−2ν) n⊥⊗n⊥ (eq. nematic metric):
:meth:`MorphoShellCase.director_and_lam` recovers (ψ, λ) per triangle for the material's ν
from ā's eigenpairs, and refuses an ā that is not of that form.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mpi4py import MPI

from .. import analysis, directors
from ..errors import InputError
from ..metric import check_nu
from . import activation

ABAR_RTOL = 1e-8  # ā must match λ² n⊗n + λ^(−2ν) n⊥⊗n⊥ to this relative accuracy


class MorphoShellFileError(InputError):
    """A file that is not a readable MorphoShell input or output."""


def _read(path):
    path = Path(path)
    if not path.is_file():
        raise MorphoShellFileError(f"{path}: no such file")
    try:
        import pyvista as pv  # (here: pyvista, VTK's reader, is optional for the numerics)

        mesh = pv.read(str(path))
    except Exception as e:  # VTK's reader raises many kinds of errors on a bad file
        raise MorphoShellFileError(f"{path}: not a readable VTK file ({e})") from None
    if mesh.n_points == 0 or mesh.n_cells == 0:
        raise MorphoShellFileError(f"{path}: no points or no triangles")
    faces = np.asarray(getattr(mesh, "faces", []))
    if faces.size != 4 * mesh.n_cells or np.any(faces.reshape(-1, 4)[:, 0] != 3):
        raise MorphoShellFileError(f"{path}: MorphoShell files hold triangles only (POLYGONS "
                                   "of 3 nodes)")
    P = np.asarray(mesh.points, float)
    if not np.all(np.isfinite(P)):
        raise MorphoShellFileError(f"{path}: non-finite node coordinates")
    return mesh, P, faces.reshape(-1, 4)[:, 1:].astype(np.int64)


def _sym(rows) -> np.ndarray:
    """(M, 3) rows (xx, xy, yy) → (M, 2, 2) symmetric matrices."""
    r = np.asarray(rows, float)
    return np.stack([np.stack([r[:, 0], r[:, 1]], -1), np.stack([r[:, 1], r[:, 2]], -1)], -2)


@dataclass
class MorphoShellCase:
    """A MorphoShell input: flat ``points`` (N, 2), ``triangles`` (M, 3), ``abar`` and
    ``bbar`` (M, 2, 2; b̄ in fem-morph's sign, −``bbar_info``), ``thickness`` (M,) in
    MorphoShell's convention, ``shear_moduli``
    (M,), ``constrained`` (N,) node constraint indicators."""

    points: np.ndarray
    triangles: np.ndarray
    abar: np.ndarray
    bbar: np.ndarray
    thickness: np.ndarray
    shear_moduli: np.ndarray
    constrained: np.ndarray
    path: str = ""

    @property
    def koiter_thickness(self) -> float:
        """The standard Koiter thickness of this case: half MorphoShell's (uniform only)."""
        t = np.asarray(self.thickness, float)
        if not np.allclose(t, t[0], rtol=1e-12, atol=0):
            raise MorphoShellFileError(f"{self.path}: thicknesses vary from {t.min():g} to "
                                       f"{t.max():g}; fem-morph's shell has one thickness")
        return 0.5 * float(t[0])

    def director_and_lam(self, nu: float):
        """(director, λ): the per-triangle director (``directors.from_cells`` of ψ) and λ (M,)
        whose nematic metric at ``nu`` is this case's ā. ā's eigenvalues must be λ² (along n)
        and λ^(−2ν) (across), to ABAR_RTOL; where ā is isotropic ψ is 0 (any ψ gives it)."""
        nu = check_nu(nu)
        psi, lam = abar_to_director(self.abar, nu, where=self.path)
        return directors.from_cells(psi), lam

    def activate(self, nu: float, **kw):
        """:func:`shell.activate` of this case on its own mesh at its Koiter thickness: the
        result's ``input_positions`` are in the case's node order, comparable with
        :func:`read_output`'s positions. A nonzero ``bbar_info`` is the programmed curvature
        b̄ (flat coordinates, dialled linearly with ā as in MorphoShell: ``activate(...,
        bbar=...)``, Koiter bending)."""
        director, lam = self.director_and_lam(nu)
        if np.any(np.abs(self.bbar) > 0):
            kw.setdefault("bbar", self.bbar)
        return activation.activate((self.points, self.triangles), director, nu, lam,
                              self.koiter_thickness, **kw)


def abar_to_director(abar, nu: float, where: str = "") -> tuple[np.ndarray, np.ndarray]:
    """(ψ, λ) per triangle with λ² n⊗n + λ^(−2ν) n⊥⊗n⊥ = ā, n = (cos ψ, sin ψ), ψ ∈ (−π/2, π/2]
    (eq. nematic metric). Of ā's eigenpairs (μ_a, v_a), (μ_b, v_b), the one taken as n's has
    μ_b = μ_a^(−ν); an ā with neither assignment is refused, naming the first such triangle."""
    A = np.asarray(abar, float)
    mu, V = np.linalg.eigh(A)  # ascending eigenvalues, columns eigenvectors
    if np.any(~(mu[:, 0] > 0)):
        k = int(np.flatnonzero(~(mu[:, 0] > 0))[0])
        raise MorphoShellFileError(f"{where}: ā of triangle {k} is not positive definite "
                                   f"(eigenvalues {mu[k, 0]:.6g}, {mu[k, 1]:.6g})")
    psi = np.zeros(len(A))
    lam = np.empty(len(A))
    ok = np.zeros(len(A), bool)
    for a, b in ((0, 1), (1, 0)):  # n along eigenvector a: λ² = μ_a, λ^(−2ν) = μ_b
        fits = ~ok & (np.abs(mu[:, a] ** (-nu) - mu[:, b]) <= ABAR_RTOL * mu[:, b])
        lam[fits] = np.sqrt(mu[fits, a])
        v = V[fits, :, a]
        psi[fits] = np.arctan2(v[:, 1], v[:, 0])
        ok |= fits
    if not np.all(ok):
        k = int(np.flatnonzero(~ok)[0])
        m0, m1 = mu[k]
        nus = [-math.log(m1) / math.log(m0) if m0 != 1 else math.nan,
               -math.log(m0) / math.log(m1) if m1 != 1 else math.nan]
        raise MorphoShellFileError(
            f"{where}: ā of triangle {k} (eigenvalues {m0:.8g}, {m1:.8g}) is not "
            f"λ² n⊗n + λ^(−2ν) n⊥⊗n⊥ for ν = {nu:g}; it would be for ν = "
            + " or ".join(f"{x:.6g}" for x in nus if math.isfinite(x)))
    isotropic = np.abs(mu[:, 1] - mu[:, 0]) <= ABAR_RTOL * mu[:, 1]
    psi[isotropic] = 0.0
    psi = np.where(psi > math.pi / 2, psi - math.pi, psi)
    psi = np.where(psi <= -math.pi / 2, psi + math.pi, psi)
    return psi, lam


def read_input(path) -> MorphoShellCase:
    """A MorphoShell input VTK as a :class:`MorphoShellCase`; the flat mesh must lie in z = 0."""
    mesh, P, T = _read(path)
    where = str(path)
    need = ("abar_info", "ref_thicknesses")
    missing = [k for k in need if k not in mesh.cell_data]
    if missing:
        raise MorphoShellFileError(f"{where}: not a MorphoShell input (no cell field "
                                   f"{', '.join(missing)}; has {list(mesh.cell_data)})")
    if np.any(np.abs(P[:, 2]) > 1e-12 * max(1.0, float(np.abs(P).max()))):
        raise MorphoShellFileError(f"{where}: the flat mesh must have z = 0")
    M = len(T)

    def cell(name, default):
        return np.asarray(mesh.cell_data[name], float) if name in mesh.cell_data else default

    abar = _sym(cell("abar_info", None).reshape(M, 3))
    bbar = -_sym(cell("bbar_info", np.zeros((M, 3))).reshape(M, 3))  # b = +n·φ,ᵢⱼ here
    t = cell("ref_thicknesses", None).reshape(M)
    if not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise MorphoShellFileError(f"{where}: thicknesses must be finite and > 0")
    constrained = np.asarray(mesh.point_data["constraint_indicators"], int).reshape(-1) \
        if "constraint_indicators" in mesh.point_data else np.zeros(len(P), int)
    return MorphoShellCase(P[:, :2].copy(), T, abar, bbar, t,
                           cell("ref_shear_moduli", np.ones(M)).reshape(M), constrained, where)


@dataclass
class MorphoShellOutput:
    """One MorphoShell output step: ``positions`` (N, 3) in the input's node order,
    ``triangles`` (M, 3), ``dial_factor`` and ``stepcount`` (from the header; NaN / −1 if
    absent), and its cell and point fields by name."""

    positions: np.ndarray
    triangles: np.ndarray
    dial_factor: float = math.nan
    stepcount: int = -1
    cell_data: dict = field(default_factory=dict)
    point_data: dict = field(default_factory=dict)


def read_output(path) -> MorphoShellOutput:
    """A MorphoShell output VTK (``stepcount_*_output.vtk``)."""
    mesh, P, T = _read(path)
    dial, step = math.nan, -1
    with open(path, "rb") as f:
        f.readline()
        header = f.readline().decode("utf-8", "replace")
    for part in header.split(","):
        k, _, v = part.partition("=")
        try:
            if k.strip() == "dial_factor":
                dial = float(v)
            elif k.strip() == "stepcount":
                step = int(v)
        except ValueError:
            pass
    return MorphoShellOutput(P, T, dial, step,
                             {k: np.asarray(v) for k, v in mesh.cell_data.items()},
                             {k: np.asarray(v) for k, v in mesh.point_data.items()})


def outputs(folder) -> list[Path]:
    """A run's output files in step order (``stepcount_<n>_output.vtk``)."""
    def step(p):
        try:
            return int(p.name.split("_")[1])
        except (IndexError, ValueError):
            return -1

    return sorted(Path(folder).glob("stepcount_*_output.vtk"), key=step)


def compare(positions, output: MorphoShellOutput, comm=None) -> dict:
    """Node-by-node distance between ``positions`` (N, 3, the case's node order, e.g. an
    activation's ``input_positions``) and a MorphoShell output, after rigid alignment (no
    reflection): ``analysis.distance`` (rms, max)."""
    P = np.asarray(positions, float)
    if P.shape != output.positions.shape:
        raise MorphoShellFileError(f"positions {P.shape} and the output's "
                                   f"{output.positions.shape} are not the same nodes")
    return analysis.distance(P, output.positions, comm or MPI.COMM_SELF, allow_reflection=False)
