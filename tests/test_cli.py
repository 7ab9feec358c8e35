"""The fem-morph command line end to end: a small scene serially and under mpirun -n 2 with
every promised output, a family run that is interrupted and resumed without recomputing
finished members, and its progress lines (subprocesses: the process's exit status and stderr);
list/show and bad scenes (in this process, ``fem_morph_cli``)."""
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "fem_morph.cli"]
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")

CHAIN = """
name = "small_chain"
solve = ["inverse", "activate"]
[material]
nu = 0.5
Lambda = 0.85
[target]
kind = "cone"
[director]
name = "azimuthal"
[domain]
n_triangles = 800
[activate]
lam = "inverse"
thickness = 0.05
[output]
lambda_grid = 41
positions = "npz"
"""

FAMILY = """
name = "small_family"
solve = ["inverse"]
[target]
kind = "twister"
[domain]
n_triangles = 300
[family]
values = [0.0, 0.25, 0.5]
[output]
png = false
xdmf = false
lambda_grid = 20
"""
# The 300-cell twister members converge but are not solutions: W_s ≥ 0.01 in 2.3 % of the
# cells (the tip), a solution needs ≤ 1 % (measured 97.7 % below 0.01 at τ = 0, 0.25, 0.5);
# at 800 cells the cone has 99.3 % (CHAIN). Such a family run exits 4.
FAMILY_EXIT = 4


def run(args, timeout=300, cwd=ROOT, env=ENV):
    return subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env=env)


def scene(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def check_chain_outputs(out):
    d = json.loads((out / "summary.json").read_text())
    assert d["status"] == "finished" and d["converged"] is True
    assert {"fem_morph", "dolfinx", "petsc", "mpi_ranks"} <= set(d["versions"])
    assert d["versions"]["dolfinx"] == "0.5.2"
    assert {"inverse", "activate", "outputs", "total"} <= set(d["timings_s"])
    inv, act = d["results"]["inverse"], d["results"]["activate"]
    # measured (serial and 2 ranks alike): 99.28 % of the cells below 1e-2 (the others at the
    # tip), 100 % by the paper's one-point rule (ψ varies inside the cells near the azimuthal
    # defect, so the two differ); bound 98 %: three times as many failing cells
    assert inv["converged"] and inv["stats"]["frac_ws_lt_1e-2"] > 0.98
    assert inv["stats"]["one_point"]["frac_ws_lt_1e-2"] > 0.98
    # the activation's RMS distance to the target: measured 0.0056 (of a size 1.7); bound 0.015
    assert act["converged"] and act["distance_to_target"]["rms"] < 0.015
    for f in ("target.xdmf", "flat.xdmf", "activated.xdmf", "target.png", "lambda_flat.png",
              "ws_flat.png", "ws_flat_1pt.png", "activated.png", "lambda_grid.png", "lambda_grid.csv", "positions.npz"):
        assert (out / f).exists() and (out / f).stat().st_size > 0, f
        assert f in d["files"], f
    g = np.genfromtxt(out / "lambda_grid.csv", delimiter=",", skip_header=1)
    assert g.shape[1] == 3 and len(g) == 41 * 41
    r = np.hypot(g[:, 0], g[:, 1])
    assert np.all(np.isnan(g[r > 1.05, 2]))          # outside the (about unit-disk) sheet
    assert np.sum(np.isnan(g[:, 2])) > 0.15 * len(g)
    assert np.all(np.isfinite(g[r < 0.9, 2]))        # inside it
    inner = g[(r > 0.4) & (r < 0.9), 2]
    assert np.all(np.abs(inner - 0.85) < 0.04)       # λ ≈ Λ away from the tip (max 0.020 measured)
    z = np.load(out / "positions.npz")
    n = z["reference"].shape[0]
    # activated.xdmf holds the activated shape as its geometry (gdim 3, the final positions
    # up to node order), the displacement from flat beside it
    import dolfinx.io
    from mpi4py import MPI

    import fem_morph  # noqa: F401 (VTK's libraries before dolfinx's)

    with dolfinx.io.XDMFFile(MPI.COMM_SELF, str(out / "activated.xdmf"), "r") as f:
        shape = f.read_mesh(name="mesh")
    x = shape.geometry.x
    final = z["positions"][-1]
    assert x.shape == (n, 3) and np.ptp(x[:, 2]) > 0.1   # a cone, not the flat sheet
    key = lambda a: a[np.lexsort(np.round(a, 9).T[::-1])]  # noqa: E731 (rows sorted)
    assert np.allclose(key(x), key(final), atol=1e-12)   # stored as float64: exact
    xml = (out / "activated.xdmf").read_text()
    assert 'Name="displacement"' in xml and 'Name="lambda"' in xml and 'Name="W"' in xml
    assert z["positions"].shape == (len(z["t"]), n, 3) and z["t"][-1] == 1.0
    assert z["cells"].shape[1] == 3 and z["cells"].max() == n - 1
    assert np.allclose(z["positions"][0][:, :2], z["reference"], atol=0.05)  # near-flat start
    return d


def test_list_names_every_bundled_scene(fem_morph_cli):
    p = fem_morph_cli(["list"])
    assert p.returncode == 0, p.stderr
    for name in ("quickstart_cone", "twister_family", "paraboloid_family", "curved_to_curved",
                 "cone_activation"):
        assert name in p.stdout


def test_small_scene_end_to_end_serial(tmp_path):
    s = scene(tmp_path, CHAIN)
    out = tmp_path / "out"
    p = run(CLI + ["run", str(s), "--out", str(out)])
    assert p.returncode == 0, p.stderr[-3000:]
    assert "activation t = 1.000" in p.stderr and "INFO" not in p.stderr
    d = check_chain_outputs(out)
    assert d["versions"]["mpi_ranks"] == 1
    shown = run(CLI + ["show", str(out)])
    assert shown.returncode == 0
    assert "small_chain" in shown.stdout and "inverse: converged=True" in shown.stdout
    assert "activate: converged=True" in shown.stdout
    q = run(CLI + ["run", str(s), "--out", str(tmp_path / "q"), "--quiet",
                   "--set", "output.png=false"])
    assert q.returncode == 0 and q.stderr == ""


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_small_scene_end_to_end_mpi(tmp_path):
    s = scene(tmp_path, CHAIN)
    out = tmp_path / "out"
    p = run(["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2"] + CLI
            + ["run", str(s), "--out", str(out)], timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stderr.count("inverse: converged=True") == 1   # progress from rank 0 only
    d = check_chain_outputs(out)
    assert d["versions"]["mpi_ranks"] == 2
    ser = run(CLI + ["run", str(s), "--out", str(tmp_path / "ser"), "-q", "--set",
                     "output.png=false"])
    assert ser.returncode == 0, ser.stderr
    e = json.loads((tmp_path / "ser/summary.json").read_text())
    for k in ("lam_min", "lam_max", "frac_ws_lt_1e-2"):
        assert abs(d["results"]["inverse"]["stats"][k] - e["results"]["inverse"]["stats"][k]) \
            < 1e-6, k
    assert abs(d["results"]["activate"]["distance_to_target"]["rms"]
               - e["results"]["activate"]["distance_to_target"]["rms"]) < 1e-4


def test_family_interrupted_and_resumed(tmp_path):
    s = scene(tmp_path, FAMILY)
    out = tmp_path / "out"
    p1 = run(CLI + ["run", str(s), "--out", str(out), "--stop-after", "2"])
    assert p1.returncode == 3, p1.stderr[-2000:]
    assert "stopped after 2 member(s)" in p1.stderr
    done = sorted(d.name for d in (out / "members").iterdir() if not d.name.startswith("."))
    assert done == ["tau=0.0", "tau=0.25"]
    first = json.loads((out / "summary.json").read_text())
    assert first["status"] == "stopped"
    assert [m.get("status") for m in first["results"]["family"]][2] == "not finished"
    stamps = {n: (out / "members" / n / "summary.json").stat().st_mtime_ns for n in done}
    # a member interrupted half-way leaves only a .partial folder, which does not count
    (out / "members" / ".tau=0.5.partial").mkdir()
    (out / "members" / ".tau=0.5.partial" / "junk").write_text("half-written")
    p2 = run(CLI + ["run", str(s), "--out", str(out)], env=dict(ENV, FEM_MORPH_STOP_AFTER=""))
    assert p2.returncode == FAMILY_EXIT, p2.stderr[-2000:]
    assert "tau=0.0: finished before, skipped" in p2.stderr
    assert "tau=0.25: finished before, skipped" in p2.stderr
    assert len(re.findall(r"\] \d/3 tau", p2.stderr)) == 1   # only τ = 0.5 was solved
    assert "3/3 tau = +0.500: converged=True (not a solution)" in p2.stderr
    for n, t in stamps.items():                              # finished members untouched
        assert (out / "members" / n / "summary.json").stat().st_mtime_ns == t
    last = json.loads((out / "summary.json").read_text())
    assert last["status"] == "finished" and last["converged"] is True
    assert [m["member"] for m in last["results"]["family"]] == [0.0, 0.25, 0.5]
    assert last["solved"] is False and last["steps"]["inverse"]["ok"] == 0
    assert not (out / "members" / ".tau=0.5.partial").exists()
    m = json.loads((out / "members/tau=0.5/summary.json").read_text())
    assert m["path"]["from"] == 0.25                        # continued from the loaded member
    log = (out / "run.log").read_text()
    assert log.count("scene 'small_family'") == 2


def test_family_killed_mid_run_keeps_finished_members(tmp_path):
    """SIGKILL after the first member: the rerun finds it complete and skips it."""
    s = scene(tmp_path, FAMILY.replace("[0.0, 0.25, 0.5]", "[0.0, 0.25]"))
    out = tmp_path / "out"
    proc = subprocess.Popen(CLI + ["run", str(s), "--out", str(out)], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if "] 1/2 " in line:  # the bar after the first member, not "member 1/2 ..."
            proc.kill()
            break
    proc.wait(timeout=60)
    assert proc.returncode != 0, "".join(seen)
    assert (out / "members/tau=0.0/summary.json").exists()
    p2 = run(CLI + ["run", str(s), "--out", str(out)])
    assert p2.returncode == FAMILY_EXIT, p2.stderr[-2000:]
    assert "tau=0.0: finished before, skipped" in p2.stderr


@pytest.mark.parametrize("text,message", [
    ("[material]\nLamda = 0.8\n", "unknown key 'Lamda' (did you mean 'Lambda'?)"),
    ("solve = ['inverse']\n[target]\nkind = 'file'\nfile = 'missing.obj'\n",
     "file 'missing.obj' not found"),
])
def test_bad_scene_exits_1_with_message(tmp_path, text, message, fem_morph_cli):
    s = scene(tmp_path, text)
    p = fem_morph_cli(["run", str(s), "--out", str(tmp_path / "o")])
    assert p.returncode == 1
    assert message in p.stderr and "Traceback" not in p.stderr


def test_bad_data_file_exits_1_with_message(tmp_path, fem_morph_cli):
    (tmp_path / "flip.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 4 3\n")
    s = scene(tmp_path, "solve = ['inverse']\n[target]\nkind = 'file'\nfile = 'flip.obj'\n")
    p = fem_morph_cli(["run", str(s), "--out", str(tmp_path / "o")])
    assert p.returncode == 1
    assert "inconsistent orientation" in p.stderr and "Traceback" not in p.stderr


def test_show_refuses_a_non_run_folder(tmp_path, fem_morph_cli):
    p = fem_morph_cli(["show", str(tmp_path)])
    assert p.returncode == 1 and "no summary.json" in p.stderr


def test_family_progress_names_the_member_and_gives_an_eta(tmp_path):
    """Progress lines (logging, rank 0) label the member being made, "member i/n (Lambda =
    v)", and give an ETA from the members made so far and, on an activation's path bar, from
    the path parameter reached; run.log holds the same lines."""
    out = tmp_path / "fam"
    p = run(CLI + ["run", "cone_angle_family", "--out", str(out), "--set",
                   "domain.n_triangles=120", "--set", "family.values=[0.9, 0.85]", "--set",
                   "output.png=false", "--set", "output.xdmf=false", "--set",
                   "output.positions=none"])
    assert p.returncode == 0, p.stderr[-3000:]
    err = p.stderr
    assert re.search(r"\] member 1/2 \(Lambda = 0\.9\): activate\n", err), err[-3000:]
    assert re.search(r"\] member 2/2 \(Lambda = 0\.85\): activate, ETA \d+ s\n", err), err
    assert re.search(r"\] \d+/100 member 1/2 \(Lambda = 0\.9\): activation t = 0\.\d+: .*, "
                     r"path ETA \d+ s\n", err), err[-3000:]
    assert re.search(r"\] 1/2 Lambda = 0\.9: converged=True, .*, ETA \d+ s\n", err), err
    assert "INFO" not in err
    log = (out / "run.log").read_text()
    assert "member 2/2 (Lambda = 0.85): activate, ETA" in log


def test_progress_goes_through_logging(tmp_path):
    import logging

    from fem_morph.scenes import build

    assert build.format_eta(40.4) == "ETA 40 s"
    assert build.format_eta(200) == "ETA 3 min 20 s"
    assert build.format_eta(7500) == "ETA 2 h 05 min"
    seen = []

    class Keep(logging.Handler):
        def emit(self, record):
            seen.append(record.getMessage())

    logger = logging.getLogger(build.LOGGER)
    h = Keep()
    logger.addHandler(h)
    try:
        from mpi4py import MPI

        pr = build.Progress(MPI.COMM_SELF, 0, tmp_path / "run.log")
        pr.family(3, 0)
        pr.info(pr.member(1, "tau = 0.5") + ": inverse")
        assert pr.eta(0) == "" and pr.eta(3) == ""   # nothing made yet; nothing left
        assert re.fullmatch(r", ETA \d+ s", pr.eta(1))
        pr.end_family()
        pr.info(pr.labelled("done"))
    finally:
        logger.removeHandler(h)
    assert seen == ["member 1/3 (tau = 0.5): inverse", "done"]
    assert (tmp_path / "run.log").read_text().splitlines()[0].endswith(
        "member 1/3 (tau = 0.5): inverse")


def test_an_internal_error_exits_5_with_its_traceback_in_run_log(tmp_path, monkeypatch, capsys):
    """An unexpected exception inside a run (here raised where the scene builds its target:
    a stand-in for a bug) ends with exit 5, a one-line message on stderr pointing at run.log,
    the traceback in run.log, and the folder's summary marked failed, not finished."""
    from fem_morph import cli, targets

    def broken(*args, **kw):
        raise RuntimeError("a fault inside the target's construction")

    monkeypatch.setattr(targets, "from_map", broken)
    out = tmp_path / "out"
    status = cli.main(["run", str(scene(tmp_path, CHAIN)), "--out", str(out), "-q"])
    err = capsys.readouterr().err
    assert status == cli.EXIT_INTERNAL == 5, err
    assert "internal error (RuntimeError" in err and "run.log" in err, err
    assert len(err.strip().splitlines()) == 1, err
    log = (out / "run.log").read_text()
    assert "Traceback" in log and "a fault inside the target's construction" in log
    assert json.loads((out / "summary.json").read_text())["status"] != "finished"
