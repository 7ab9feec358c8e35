"""The run store through the command line: a folder holds one scene's results (manifest,
fingerprints; another scene's rerun is refused unless --overwrite, matching members reused),
a resumed family equals an uninterrupted one bit for bit, single runs are atomic, a failed run
says so and keeps the last finished results, an unsolved inverse does not exit 0, and bad input
gives a scene-level message, never a traceback."""
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "fem_morph.cli"]
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
           FEM_MORPH_STOP_AFTER="")
MPIRUN = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2"]

FAMILY = """
name = "store_family"
solve = ["inverse"]
[target]
kind = "twister"
[domain]
n_triangles = 300
[family]
values = [0.0, 0.25]
[output]
png = false
xdmf = false
lambda_grid = 0
"""
# 300-cell twister members converge but are not solutions (97.7 % of the cells below
# W_s = 0.01; a solution needs 99 %): such family runs exit 4.
NOT_SOLVED = 4

# The family whose resumption used to differ from an uninterrupted run (800 cells: max |Δλ|
# 1.09 at τ = −1 after --stop-after 2, from the exp/log round trip of the saved λ).
RESUME = """
name = "resume"
solve = ["inverse"]
[target]
kind = "twister"
[domain]
n_triangles = 800
[family]
values = [-1.0, -0.5, 0.0, 0.5, 1.0]
[output]
png = false
xdmf = false
lambda_grid = 0
"""

SINGLE = """
name = "single"
solve = ["inverse", "activate"]
[target]
kind = "cone"
[domain]
n_triangles = 300
[activate]
thickness = 0.05
[output]
png = false
lambda_grid = 21
"""


def run(args, timeout=600, env=ENV, cwd=ROOT):
    return subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env=env)


def scene(folder, text, name="scene.toml"):
    p = Path(folder) / name
    p.write_text(textwrap.dedent(text))
    return p


def summary(out):
    return json.loads((Path(out) / "summary.json").read_text())


def stamps(folder):
    """Every file under ``folder`` with its modification time (ns)."""
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns
            for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def kill_when(args, marker, env=ENV):
    """Start ``args``, SIGKILL the process group when a stderr line contains ``marker``."""
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if marker in line:
            os.killpg(proc.pid, signal.SIGKILL)
            break
    proc.wait(timeout=120)
    assert proc.returncode != 0 and marker in "".join(seen), "".join(seen)[-2000:]
    return "".join(seen)


def write_stl(path, P, T):
    with open(path, "wb") as f:
        f.write(b"binary".ljust(80, b"\0") + struct.pack("<I", len(T)))
        for t in T:
            f.write(struct.pack("<12fH", 0, 0, 1, *np.asarray(P[t], float).ravel(), 0))


def target_stl(path, tg):
    from fem_morph import compat

    write_stl(path, tg.mesh.geometry.x, compat.cell_geometry_nodes(tg.mesh))


# ----------------------------------------------------------------------------- the store
@pytest.mark.slow
def test_rerun_with_other_parameters_refused_unless_overwrite(tmp_path, fem_morph_cli):
    s = scene(tmp_path, FAMILY)
    out = tmp_path / "out"
    first = fem_morph_cli(["run", str(s), "--out", str(out), "-q"])
    assert first.returncode == NOT_SOLVED, first.stderr[-2000:]
    man = json.loads((out / "manifest.json").read_text())
    assert man["fingerprint"] == summary(out)["fingerprint"]
    assert man["resolved"]["scene"]["domain"]["n_triangles"] == 300
    before = stamps(out)
    # other parameters: refused, the differing key named, nothing touched
    p = fem_morph_cli(["run", str(s), "--out", str(out), "--set", "domain.n_triangles=200"])
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert "domain.n_triangles: 300 → 200" in p.stderr and "--overwrite" in p.stderr
    p = fem_morph_cli(["run", str(s), "--out", str(out), "--set", "family.values=[0.0, 0.25, 0.5]"])
    assert p.returncode == 1 and "family.values: [0.0, 0.25] → [0.0, 0.25, 0.5]" in p.stderr
    assert stamps(out) == before
    # --overwrite with one member more: the two made with the same parameters are reused
    p = fem_morph_cli(["run", str(s), "--out", str(out), "--set", "family.values=[0.0, 0.25, 0.5]",
                   "--overwrite"])
    assert p.returncode == NOT_SOLVED, p.stderr[-2000:]
    assert "tau=0.0: finished before" in p.stderr and "tau=0.25: finished before" in p.stderr
    for k in ("members/tau=0.0/summary.json", "members/tau=0.25/summary.json"):
        assert (out / k).stat().st_mtime_ns == before[k]
    d = summary(out)
    fams = d["results"]["family"]
    assert [m["parameters"] for m in fams] == [{"tau": 0.0}, {"tau": 0.25}, {"tau": 0.5}]
    assert len({m["fingerprint"] for m in fams}) == 3
    assert d["scene"]["family"]["values"] == [0.0, 0.25, 0.5]
    # --overwrite with another mesh: every member is made again, none of the old ones is left
    p = fem_morph_cli(["run", str(s), "--out", str(out), "--set", "family.values=[0.0, 0.25]",
                   "--set", "domain.n_triangles=200", "--overwrite"])
    assert p.returncode in (0, NOT_SOLVED), p.stderr[-2000:]
    assert sorted(q.name for q in (out / "members").iterdir()) == ["tau=0.0", "tau=0.25"]
    d = summary(out)
    cells = {m["stats"]["n_cells"] for m in d["results"]["family"]}
    assert cells == {d["built"]["target_cells"]} and cells != {303}
    table = (out / "family_table.md").read_text()
    assert table.count("| members/") == 2


@pytest.mark.slow
@pytest.mark.check
def test_resumed_family_equals_uninterrupted(tmp_path):
    """--stop-after and a SIGKILL, then a rerun: every member's state equals the one of an
    uninterrupted run exactly (same machine, same ranks: two uninterrupted runs are
    bit-identical, so any difference is the resumption's)."""
    s = scene(tmp_path, RESUME)
    full, stopped, killed = tmp_path / "full", tmp_path / "stopped", tmp_path / "killed"
    assert run(CLI + ["run", str(s), "--out", str(full), "-q"]).returncode in (0, NOT_SOLVED)
    p = run(CLI + ["run", str(s), "--out", str(stopped), "-q", "--stop-after", "2"])
    assert p.returncode == 3, p.stderr[-2000:]
    assert run(CLI + ["run", str(s), "--out", str(stopped), "-q"]).returncode in (0, NOT_SOLVED)
    kill_when(CLI + ["run", str(s), "--out", str(killed)], "] 4/5 ")
    assert run(CLI + ["run", str(s), "--out", str(killed), "-q"]).returncode in (0, NOT_SOLVED)
    ref = summary(full)["results"]["family"]
    assert [m["member"] for m in ref] == [-1.0, -0.5, 0.0, 0.5, 1.0]
    for other in (stopped, killed):
        for a, b in zip(ref, summary(other)["results"]["family"]):
            assert a["dir"] == b["dir"] and a["stats"] == b["stats"], (other.name, a["dir"])
            za, zb = np.load(full / a["dir"] / "state.npz"), np.load(other / b["dir"] / "state.npz")
            assert np.array_equal(za["lam"], zb["lam"]), (other.name, a["dir"])
            assert np.array_equal(za["u"], zb["u"]), (other.name, a["dir"])


@pytest.mark.slow
def test_single_run_is_atomic(tmp_path, fem_morph_cli):
    """A successful rerun leaves no file of the previous run (an inverse-only rerun after an
    inverse + activation); a run killed mid-way leaves the folder as it was."""
    s = scene(tmp_path, SINGLE)
    out = tmp_path / "out"
    assert fem_morph_cli(["run", str(s), "--out", str(out), "-q"]).returncode in (0, NOT_SOLVED)
    assert (out / "activated.xdmf").exists() and (out / "positions.npz").exists()
    p = fem_morph_cli(["run", str(s), "--out", str(out), "-q", "--overwrite", "--set",
                   "solve=['inverse']"])
    assert p.returncode in (0, NOT_SOLVED), p.stderr[-2000:]
    d = summary(out)
    left = {q.name for q in out.iterdir()} - {"summary.json", "manifest.json", "run.log"}
    assert left == set(d["files"]) | {"target.h5", "flat.h5"}, left
    assert d["scene"]["solve"] == ["inverse"]
    # killed while activating: the folder is untouched, the half-made run is beside it
    before = stamps(out)
    kill_when(CLI + ["run", str(s), "--out", str(out), "--overwrite"], "activation:")
    assert stamps(out) == before
    assert (tmp_path / ".out.partial").is_dir()
    shown = fem_morph_cli(["show", str(out)]).stdout
    assert "a later run into this folder was interrupted" in shown
    p = fem_morph_cli(["run", str(s), "--out", str(out), "-q", "--overwrite"])
    assert p.returncode in (0, NOT_SOLVED), p.stderr[-2000:]
    assert not (tmp_path / ".out.partial").exists() and (out / "activated.xdmf").exists()
    assert summary(out)["scene"]["solve"] == ["inverse", "activate"]
    assert fem_morph_cli(["run", str(s), "--out", str(out), "-q"]).returncode in (0, NOT_SOLVED)
    log = (out / "run.log").read_text()  # one log across the reruns (the killed one too)
    assert log.count("scene 'single'") == 5


def test_failed_run_records_the_error_and_keeps_the_last_results(tmp_path, fem_morph_cli):
    """A run that fails (an annulus pinned onto one outline: refused when the pin is built)
    into a finished folder: status failed, the error and step in summary.json and run.log,
    the finished results moved to previous/ (kept there across a second failure)."""
    from fem_morph import meshing, targets

    ann = targets.from_map(meshing.Annulus(0.3, 1.0), lambda X: np.column_stack(
        [X, 0 * X[:, 0]]), n_triangles=120, comm=MPI.COMM_SELF)
    target_stl(tmp_path / "ann.stl", ann)
    th = np.linspace(0, 2 * np.pi, 33)[:-1]
    np.savetxt(tmp_path / "outline.csv", np.column_stack([np.cos(th), np.sin(th)]),
               delimiter=",", header="x,y", comments="")
    s = scene(tmp_path, 'name = "ann"\nsolve = ["inverse"]\n[target]\nkind = "file"\n'
              'file = "ann.stl"\n[director]\nname = "uniform"\n[output]\npng = false\n'
              'lambda_grid = 0\n')
    out = tmp_path / "out"
    ok = fem_morph_cli(["run", str(s), "--out", str(out), "-q"])
    assert ok.returncode in (0, NOT_SOLVED), ok.stderr[-2000:]
    good = summary(out)
    assert good["status"] == "finished" and "flat.xdmf" in good["files"]
    pin = ["--set", "inverse.pin=true", "--set", "inverse.pin_outline='outline.csv'"]
    for _attempt in (1, 2):
        p = fem_morph_cli(["run", str(s), "--out", str(out), "-q", "--overwrite"] + pin)
        assert p.returncode == 1 and "2 boundary loops" in p.stderr, p.stderr[-2000:]
        assert "Traceback" not in p.stderr
        d = summary(out)
        assert d["status"] == "failed" and d["error"]["step"] == "build inverse forms"
        assert "2 boundary loops" in d["error"]["message"]
        assert d["previous_results"] == "previous/"
        prev = summary(out / "previous")
        assert prev["status"] == "finished" and prev["fingerprint"] == good["fingerprint"]
        assert (out / "previous" / "flat.xdmf").exists() and not (out / "flat.xdmf").exists()
        assert "FAILED in step 'build inverse forms'" in (out / "run.log").read_text()
    shown = fem_morph_cli(["show", str(out)])
    assert shown.returncode == 0
    assert "status: failed" in shown.stdout and "2 boundary loops" in shown.stdout
    assert "previous/" in shown.stdout


def test_a_bad_data_file_is_refused_before_the_run_and_a_changed_one_is_a_new_scene(
        tmp_path, fem_morph_cli):
    """A family of activations whose λ file has a negative value is refused before anything is
    written or solved (exit 1, no folder); with the file fixed it runs, and after the file is
    changed the rerun is refused (its contents are part of the fingerprint) until
    --overwrite."""
    (tmp_path / "lam.csv").write_text("x,y,lambda\n0,0,0.9\n1,0,-0.9\n0,1,0.9\n-1,-1,0.9\n")
    s = scene(tmp_path, 'name = "fam"\nsolve = ["activate"]\n[domain]\nn_triangles = 60\n'
              '[activate]\nlam = "file"\nlam_file = "lam.csv"\nthickness = 0.05\n[family]\n'
              'parameter = "thickness"\nvalues = [0.05, 0.1]\n[output]\npng = false\n'
              'xdmf = false\nlambda_grid = 0\n')
    out = tmp_path / "out"
    p = fem_morph_cli(["run", str(s), "--out", str(out), "-q"])
    assert p.returncode == 1 and "λ must be > 0" in p.stderr, p.stderr[-2000:]
    assert not out.exists()
    (tmp_path / "lam.csv").write_text("x,y,lambda\n0,0,0.9\n1,0,0.9\n0,1,0.9\n-1,-1,0.9\n")
    p = fem_morph_cli(["run", str(s), "--out", str(out), "-q"])
    assert p.returncode in (0, 2), p.stderr[-2000:]
    assert summary(out)["status"] == "finished"
    (tmp_path / "lam.csv").write_text("x,y,lambda\n0,0,0.8\n1,0,0.8\n0,1,0.8\n-1,-1,0.8\n")
    p = fem_morph_cli(["run", str(s), "--out", str(out), "-q"])
    assert p.returncode == 1 and "activate.lam_file (contents): changed" in p.stderr


def test_show_reads_an_interrupted_family(tmp_path, fem_morph_cli):
    s = scene(tmp_path, FAMILY)
    out = tmp_path / "out"
    kill_when(CLI + ["run", str(s), "--out", str(out)], "] 1/2 ")
    p = fem_morph_cli(["show", str(out)])
    assert p.returncode == 0, p.stderr[-2000:]
    assert "interrupted" in p.stdout and "members/tau=0.0: converged=True" in p.stdout


# ----------------------------------------------------------------------------- verdicts
def test_unsolved_inverse_does_not_exit_0(tmp_path, fem_morph_cli):
    """A sphere cap of radius 0.6 asked at 10 cells (7 made) from the azimuthal director: the
    minimisation converges, but W_s ≥ 0.01 in every cell (measured 0.043 in each): exit 4,
    said on stderr even with -q, in summary.json's warnings and in the inverse's verdict."""
    s = scene(tmp_path, 'name = "unsolvable"\nsolve = ["inverse"]\n[target]\n'
              'kind = "sphere_cap"\nparams = {radius = 0.6, s_max = 1.0}\n[domain]\n'
              'n_triangles = 10\n[output]\npng = false\nxdmf = false\nlambda_grid = 0\n')
    out = tmp_path / "out"
    p = fem_morph_cli(["run", str(s), "--out", str(out), "-q"])
    d = summary(out)
    inv = d["results"]["inverse"]
    assert inv["stats"]["n_cells"] <= 10 and inv["stats"]["frac_ws_lt_1e-2"] == 0.0
    assert inv["converged"] is True
    assert p.returncode == 4, p.stderr
    assert "not a solution" in p.stderr
    assert d["solved"] is False and d["steps"]["inverse"].startswith("not a solution")
    assert any("not a solution" in w for w in d["warnings"])
    shown = fem_morph_cli(["show", str(out)]).stdout
    assert "solved=False" in shown and "WARNING: the inverse minimum is not a solution" in shown


def test_unconverged_solve_says_so_under_quiet(tmp_path, fem_morph_cli):
    """An inverse solve stopped after one iteration: exit 2, and one line on stderr even with
    -q (a run that did not converge used to print nothing under -q)."""
    s = scene(tmp_path, FAMILY.replace("[family]\nvalues = [0.0, 0.25]\n", "")
              + "[inverse]\nmethod = 'lm'\nmax_it = 1\n")
    out = tmp_path / "out"
    p = fem_morph_cli(["run", str(s), "--out", str(out), "-q"])
    assert p.returncode == 2, p.stderr
    assert "a solve did not converge: inverse: not converged (max_it 1 reached" in p.stderr
    d = summary(out)
    assert d["converged"] is False and d["steps"]["inverse"].startswith("not converged")


def test_help_documents_exit_statuses_and_version(fem_morph_cli):
    p = fem_morph_cli(["--help"])
    assert p.returncode == 0
    for code in ("0  finished", "1  bad scene", "2  a solve did not converge", "3  stopped",
                 "4  finished, but an inverse minimum is not a solution"):
        assert code in p.stdout, code
    v = fem_morph_cli(["--version"])
    import fem_morph

    assert v.returncode == 0 and v.stdout.strip() == f"fem-morph {fem_morph.__version__}"


def test_check_prints_the_resolved_scene_and_chain(tmp_path, fem_morph_cli):
    s = scene(tmp_path, FAMILY)
    p = fem_morph_cli(["check", str(s), "--set", "family.values=[0.0, 0.90001, 0.9]"])
    assert p.returncode == 0, p.stderr
    assert "valid" in p.stdout and "fingerprint:" in p.stdout
    assert "members/tau=0.9, members/tau=0.90001" in p.stdout
    assert "inverse: λ(x, y) for the target twister" in p.stdout
    assert '"n_triangles": 300' in p.stdout and '"Gamma": 0.005' in p.stdout  # defaults filled
    bad = fem_morph_cli(["check", str(s), "--set", "material.nu=0.7"])
    assert bad.returncode == 1 and "nu = 0.7 is outside [−1, ½]" in bad.stderr


# ----------------------------------------------------------------------------- bad input
def _two_pieces(path):
    from fem_morph import compat, targets

    tg = targets.cone(0.85, 0.5, n_triangles=40, comm=MPI.COMM_SELF)
    P, T = tg.mesh.geometry.x, compat.cell_geometry_nodes(tg.mesh)
    write_stl(path, np.vstack([P, P + [3.0, 0, 0]]), np.vstack([T, T + len(P)]))


def _overhang(path):
    from fem_morph import targets

    target_stl(path, targets.sphere_cap(1.0, 2.4, n_triangles=80, comm=MPI.COMM_SELF))


def _nan_obj(path):
    lines = [f"v {x} {y} 0" for x in range(4) for y in range(4)]
    lines[5] = "v nan 1 0"
    f = [f"f {1 + i * 4 + j} {1 + (i + 1) * 4 + j} {2 + (i + 1) * 4 + j}\n"
         f"f {1 + i * 4 + j} {2 + (i + 1) * 4 + j} {2 + i * 4 + j}" for i in range(3)
         for j in range(3)]
    Path(path).write_text("\n".join(lines + f) + "\n")


@pytest.mark.parametrize("case,expected", [
    ("folder", "is a folder, not a scene file"),
    ("binary", "not a text scene file (not UTF-8"),
    ("out_file", "is a file, not a folder"),
    ("out_below_file", "is a file, not a folder"),
    ("nu", "[material] nu = 0.7 is outside [−1, ½]"),
    ("perturbation", "[activate] perturbation = 0"),
    ("two_pieces", "2 separate pieces"),
    ("nan_obj", "1 vertices with non-finite coordinates (NaN or infinity), first vertex 5"),
    ("overhang", "the target's projection on its best-fit plane folds"),
    ("not_run_folder", "is not empty and is not a fem-morph run folder"),
])
def test_bad_input_gives_a_scene_level_message(tmp_path, case, expected, fem_morph_cli):
    text = 'name = "bad"\nsolve = ["inverse"]\n[target]\nkind = "cone"\n[domain]\n' \
        'n_triangles = 40\n[output]\npng = false\nxdmf = false\nlambda_grid = 0\n'
    out = tmp_path / "out"
    target = None
    if case == "folder":
        target = tmp_path
    elif case == "binary":
        (tmp_path / "b.toml").write_bytes(b"name = 'x'\n\xff\xfe\x00\n")
        target = tmp_path / "b.toml"
    elif case == "out_file":
        out.write_text("a file")
    elif case == "out_below_file":
        (tmp_path / "f").write_text("a file")
        out = tmp_path / "f" / "out"
    elif case == "nu":
        text = text.replace("[target]", "[material]\nnu = 0.7\n[target]")
    elif case == "perturbation":
        text = text.replace('["inverse"]', '["inverse", "activate"]') + \
            "[activate]\nperturbation = 0.0\n"
    elif case in ("two_pieces", "nan_obj", "overhang"):
        name = {"two_pieces": "m.stl", "nan_obj": "m.obj", "overhang": "m.stl"}[case]
        {"two_pieces": _two_pieces, "nan_obj": _nan_obj, "overhang": _overhang}[case](
            tmp_path / name)
        text = text.replace('kind = "cone"', f'kind = "file"\nfile = "{name}"')
    elif case == "not_run_folder":
        out.mkdir()
        (out / "thesis.tex").write_text("keep me")
    if target is None:
        target = scene(tmp_path, text)
    p = fem_morph_cli(["run", str(target), "--out", str(out), "-q"])
    assert p.returncode == 1, (p.returncode, p.stderr[-2000:])
    assert expected in p.stderr, p.stderr[-2000:]
    assert "Traceback" not in p.stderr and "flat_xy" not in p.stderr
    assert "Error:" not in p.stderr  # no exception class names (ShellInputError: ...)
    if case == "not_run_folder":
        assert (out / "thesis.tex").read_text() == "keep me"
    if case in ("two_pieces", "nan_obj"):  # fem-morph check reads the mesh as a run would
        q = fem_morph_cli(["check", str(target)])
        assert q.returncode == 1 and expected in q.stderr, q.stderr[-2000:]
    if case == "nu":  # meant: accepted
        q = fem_morph_cli(["check", str(target), "--set", "material.nu_outside_range=true"])
        assert q.returncode == 0, q.stderr
