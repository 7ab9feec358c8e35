"""MorphoShell's files: its input VTK read as a case and activated here, its output read and
compared, against MorphoShell's own equilibrium on the same mesh.

The fixture tests/data/morphoshell_cone_h0.05.npz holds a 2 948-triangle disk (gmsh, h = 0.05),
its ā per triangle (azimuthal director, λ = 0.85, ν = ½) and the final equilibrium MorphoShell
reached on it (dial factor 1, t = 0.01 in its convention, damping prefactors 1/1). The files
are written here in MorphoShell's own layouts (legacy ASCII POLYDATA, FIELD blocks in its
order for the input, SCALARS and FIELD blocks for the output)."""
import math
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from fem_morph import analysis
from fem_morph.shell import morphoshell

DATA = np.load(Path(__file__).parent / "data" / "morphoshell_cone_h0.05.npz")


def _polydata(points, triangles, header="fem-morph test"):
    lines = ["# vtk DataFile Version 2.0", header, "ASCII", "DATASET POLYDATA",
             f"POINTS {len(points)} double"]
    lines += [" ".join(f"{v:.17e}" for v in p) for p in points]
    lines.append(f"POLYGONS {len(triangles)} {4 * len(triangles)}")
    lines += [f"3 {a} {b} {c}" for a, b, c in triangles]
    return lines


def write_input(path, points, triangles, abar_rows, t):
    """A MorphoShell input file: CELL_DATA abar_info bbar_info ref_thicknesses
    ref_shear_moduli tri_tags, POINT_DATA constraint_indicators node_tags."""
    P = np.column_stack([points, np.zeros(len(points))])
    M, N = len(triangles), len(points)
    lines = _polydata(P, triangles)
    lines += [f"CELL_DATA {M}", "FIELD tri_quantities 5", f"abar_info 3 {M} double"]
    lines += [" ".join(f"{v:.17e}" for v in r) for r in abar_rows]
    lines += [f"bbar_info 3 {M} double"] + ["0 0 0"] * M
    lines += [f"ref_thicknesses 1 {M} double"] + [f"{t:.17e}"] * M
    lines += [f"ref_shear_moduli 1 {M} double"] + ["1"] * M
    lines += [f"tri_tags 1 {M} int"] + ["0"] * M
    lines += [f"POINT_DATA {N}", "FIELD node_quantities 2", f"constraint_indicators 1 {N} int"]
    lines += ["0"] * N + [f"node_tags 1 {N} int"] + ["0"] * N
    Path(path).write_text("\n".join(lines) + "\n")


def write_output(path, positions, triangles, dial, step):
    """A MorphoShell output step: the header line, a SCALARS cell field, a FIELD block and a
    SCALARS point field."""
    M, N = len(triangles), len(positions)
    lines = _polydata(positions, triangles, f"dial_factor = {dial:.14e}, stepcount = {step}")
    lines[0] = "# vtk DataFile Version 4.2"
    lines += [f"CELL_DATA {M}", "SCALARS gauss_curv double 1", "LOOKUP_TABLE default"]
    lines += ["0"] * M + ["FIELD cauchy_stress_info 1", f"dimless_cauchy_stress_eigval_1 1 {M} double"]
    lines += ["0"] * M + [f"POINT_DATA {N}", "SCALARS angleDeficit double 1",
                          "LOOKUP_TABLE default"] + ["0"] * N
    Path(path).write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("ms")
    write_input(d / "input.vtk", DATA["points"], DATA["triangles"], DATA["abar"],
                float(DATA["t_morphoshell"]))
    write_output(d / "stepcount_638378_output.vtk", DATA["positions"], DATA["triangles"], 1.0,
                 638378)
    write_output(d / "stepcount_2_output.vtk", DATA["positions"], DATA["triangles"], 0.5, 2)
    return d


def test_input_is_read_as_the_case(files):
    case = morphoshell.read_input(files / "input.vtk")
    assert np.array_equal(case.points, DATA["points"])
    assert np.array_equal(case.triangles, DATA["triangles"])
    # MorphoShell's t is twice the standard Koiter thickness (its stretch energy is 4× the
    # standard form)
    assert case.koiter_thickness == pytest.approx(0.5 * float(DATA["t_morphoshell"]), rel=1e-15)
    director, lam = case.director_and_lam(0.5)
    # ā was written from λ = 0.85 and the azimuthal director ψ = θ + π/2 at the centroids:
    # the eigen-decomposition returns them to round-off (ā printed with 17 digits)
    assert np.allclose(lam, 0.85, rtol=0, atol=1e-12)
    C = case.points[case.triangles].mean(axis=1)
    dpsi = director.cell_values - (np.arctan2(C[:, 1], C[:, 0]) + math.pi / 2)
    assert np.allclose(np.sin(dpsi), 0, atol=1e-9)  # equal modulo π (n and −n)


def test_an_abar_of_another_nu_is_refused_with_the_nu_it_fits(files):
    case = morphoshell.read_input(files / "input.vtk")
    with pytest.raises(morphoshell.MorphoShellFileError, match=r"for ν = 0\.5") as e:
        case.director_and_lam(0.0)
    assert "triangle 0" in str(e.value)


def test_outputs_in_step_order_and_their_header(files):
    outs = morphoshell.outputs(files)
    assert [p.name for p in outs] == ["stepcount_2_output.vtk", "stepcount_638378_output.vtk"]
    o = morphoshell.read_output(outs[-1])
    assert (o.dial_factor, o.stepcount) == (1.0, 638378)
    assert np.array_equal(o.positions, DATA["positions"])
    assert set(o.cell_data) >= {"gauss_curv", "dimless_cauchy_stress_eigval_1"}
    assert "angleDeficit" in o.point_data
    # a rigid motion of the same shape is at distance 0 (round-off) after alignment
    th = 0.7
    R = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]])
    d = morphoshell.compare(DATA["positions"] @ R.T + 3.0, o)
    assert d["rms"] < 1e-12


def test_bad_files_are_refused(tmp_path, files):
    with pytest.raises(morphoshell.MorphoShellFileError, match="no such file"):
        morphoshell.read_input(tmp_path / "missing.vtk")
    (tmp_path / "junk.vtk").write_text("not a vtk file\n")
    with pytest.raises(morphoshell.MorphoShellFileError):
        morphoshell.read_input(tmp_path / "junk.vtk")
    with pytest.raises(morphoshell.MorphoShellFileError, match="not a MorphoShell input"):
        morphoshell.read_input(files / "stepcount_2_output.vtk")


@pytest.mark.slow
@pytest.mark.check
def test_activation_of_the_case_lands_on_morphoshells_equilibrium(files):
    """The Koiter shell on MorphoShell's own input lands on its equilibrium, node by node.
    Measured: node RMS 1.17e-4 R after rigid alignment (the hinge model: 1.69e-3), cone angles
    51.5967° here and 51.5975° there (exact 51.5970°). Bound 3e-4 R: 2.5× the measured, 5×
    below the hinge's distance, so a model with the hinge's error fails."""
    case = morphoshell.read_input(files / "input.vtk")
    res = case.activate(0.5, bending="koiter", branches=1)
    assert res.converged, res.reason
    o = morphoshell.read_output(morphoshell.outputs(files)[-1])
    d = morphoshell.compare(res.input_positions, o)
    assert d["rms"] < 3e-4, d
    beta = math.degrees(analysis.cone_angle(res.input_positions, MPI.COMM_SELF))
    assert abs(beta - math.degrees(math.asin(0.85 ** 1.5))) < 0.01
