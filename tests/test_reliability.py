"""The edges of a run: one run per folder (a lock naming its holder), a rerun removes only what
it wrote, truncated input files refused, every check that needs no solve done before any solve
(and by `check`), errors that end every MPI rank with one status, exit statuses as documented."""
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from test_run_store import scene, summary

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "fem_morph.cli"]
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
           FEM_MORPH_STOP_AFTER="", OPENBLAS_NUM_THREADS="1")
MPIRUN = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2"]

# the cheapest scene: λ(r, τ) of the axisymmetric problem, no finite elements (≈ 1 s of work)
REV = """
name = "rev"
solve = ["revolution"]
[material]
Lambda = 0.8
[revolution]
director = "paraboloid"
protocol = "piecewise"
n_r = 100
[family]
parameter = "tau"
values = [0.5, 1.0]
[output]
png = false
lambda_grid = 11
"""

SINGLE = """
name = "single"
solve = ["activate"]
[director]
name = "azimuthal"
[domain]
shape = "disk"
n_triangles = 200
[activate]
thickness = 0.05
[output]
png = false
xdmf = false
lambda_grid = 0
"""


# ----------------------------------------------------------------------------- exit statuses
@pytest.mark.parametrize("argv", [[], ["run"], ["run", "x.toml", "--stop-after", "two"],
                                  ["frobnicate"]])
def test_command_line_errors_exit_1(argv, fem_morph_cli):
    p = fem_morph_cli(argv)
    assert p.returncode == 1, (p.returncode, p.stderr)
    assert "error:" in p.stderr and "Traceback" not in p.stderr


def test_quiet_is_silent_on_a_stop(tmp_path, fem_morph_cli):
    s = scene(tmp_path, REV)
    p = fem_morph_cli(["run", str(s), "--out", str(tmp_path / "o"), "-q", "--stop-after", "1"])
    assert p.returncode == 3, p.stderr
    assert p.stderr == "" and p.stdout == ""


def test_show_on_a_stopped_family_does_not_say_solved(tmp_path, fem_morph_cli):
    s = scene(tmp_path, REV)
    out = tmp_path / "o"
    p = fem_morph_cli(["run", str(s), "--out", str(out), "-q", "--stop-after", "1"])
    assert p.returncode == 3, p.stderr
    assert summary(out)["solved"] is None
    text = fem_morph_cli(["show", str(out)]).stdout
    assert "status: stopped" in text
    assert "solved: True" not in text and "solved: not known (stopped: 1 of 2 members " \
        "finished)" in text, text


def test_show_points_to_partial_folders(tmp_path, fem_morph_cli):
    s = scene(tmp_path, REV)
    out = tmp_path / "o"
    assert fem_morph_cli(["run", str(s), "--out", str(out), "-q", "--stop-after", "1"]).returncode \
        == 3
    (out / "members" / ".tau=1.0.partial").mkdir()          # a member being written, killed
    text = fem_morph_cli(["show", str(out)]).stdout
    assert "members/.tau=1.0.partial" in text and "interrupted" in text, text
    # a first single run killed before its move: only the partial folder beside exists
    (tmp_path / ".first.partial").mkdir()
    (tmp_path / ".first.partial" / "run.log").write_text("started\n")
    p = fem_morph_cli(["show", str(tmp_path / "first")])
    assert p.returncode == 1
    assert str(tmp_path / ".first.partial") in p.stderr, p.stderr


# ----------------------------------------------------------------------------- input files
def _binary_stl(path, n_header, n_data):
    """A strip of ``n_data`` triangles as a binary STL whose header claims ``n_header``."""
    import struct

    with open(path, "wb") as f:
        f.write(b"binary".ljust(80, b"\0") + struct.pack("<I", n_header))
        for i in range(n_data):
            a, b = (i // 2, i % 2), (i // 2 + 1, i % 2)
            c = (i // 2 + (i % 2), 1 - i % 2)
            f.write(struct.pack("<12fH", 0, 0, 1, a[0], a[1], 0, b[0], b[1], 0, c[0], c[1], 0,
                                0))
    return path


@pytest.mark.parametrize("n_header,n_data,extra,message", [
    (431, 10, b"", "header gives 431 triangles (21634 bytes) but the file has 584 bytes"),
    (2, 10, b"", "header gives 2 triangles (184 bytes) but the file has 584 bytes"),
    (10, 10, b"xyz", "3 bytes left over"),
])
def test_binary_stl_size_checked_against_its_header(tmp_path, n_header, n_data, extra, message):
    from fem_morph import userdata

    p = _binary_stl(tmp_path / "s.stl", n_header, n_data)
    with open(p, "ab") as f:
        f.write(extra)
    with pytest.raises(userdata.UserDataError, match="truncated or not an STL file") as e:
        userdata.read_stl(p)
    assert message in str(e.value), str(e.value)
    good = _binary_stl(tmp_path / "g.stl", 10, 10)
    assert userdata.read_stl(good)[1].shape == (10, 3)


def test_truncated_stl_target_exits_1_in_check_and_run(tmp_path, fem_morph_cli):
    _binary_stl(tmp_path / "t.stl", 431, 10)
    s = scene(tmp_path, """
        name = "stl"
        solve = ["inverse"]
        [target]
        kind = "file"
        file = "t.stl"
        [output]
        png = false
        """)
    for cmd in (["check", str(s)], ["run", str(s), "--out", str(tmp_path / "o")]):
        p = fem_morph_cli(cmd)
        assert p.returncode == 1, (cmd, p.returncode, p.stderr[-1500:])
        assert "header gives 431 triangles" in p.stderr


# ----------------------------------------------------------------------------- the lock
def _lock(out):
    return out.parent / f".{out.name}.lock"


def test_second_run_into_a_busy_folder_exits_1_naming_the_holder(tmp_path, fem_morph_cli):
    """Two processes: the second run into the folder of a running family is refused at once
    (exit 1, the holder's pid named) and touches nothing; a lock left by a killed run is
    stale: the next run says so, removes it, resumes the family and releases its own lock."""
    s = scene(tmp_path, REV)
    out = tmp_path / "o"
    many = ["--set", "family.values=[" + ", ".join(f"{0.025 * k:g}" for k in range(1, 41))
            + "]", "--set", "revolution.n_r=400", "--set", "output.lambda_grid=400"]
    a = subprocess.Popen(CLI + ["run", str(s), "--out", str(out), "-q"] + many, cwd=ROOT,
                         env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.time()
        while not _lock(out).exists() and time.time() - t0 < 120 and a.poll() is None:
            time.sleep(0.1)
        assert _lock(out).exists(), a.stderr.read() if a.poll() is not None else "no lock"
        holder = json.loads(_lock(out).read_text())
        assert holder["pid"] == a.pid and holder["host"]
        before = sorted(p.name for p in (out / "members").iterdir()) \
            if (out / "members").exists() else []
        t1 = time.time()
        b = fem_morph_cli(["run", str(s), "--out", str(out)] + many)
        assert a.poll() is None, "the first run ended before the second was refused"
        assert b.returncode == 1, b.stderr[-2000:]
        assert f"pid {a.pid} on host {holder['host']}" in b.stderr and "is in use" in b.stderr
        assert "Traceback" not in b.stderr and time.time() - t1 < 60
        for p in before:  # the refused run removed nothing (members the first one wrote)
            assert (out / "members" / p).exists() or p.startswith(".")
        c = fem_morph_cli(["run", str(s), "--out", str(out), "--set", "domain.n_triangles=9"])
        assert c.returncode == 1 and "is in use" in c.stderr, c.stderr[-2000:]
        # the first run killed after a member is finished (moved out of its .partial folder):
        # the stale-lock rerun below has one to skip
        while a.poll() is None and time.time() - t0 < 120 and not any(
                not q.name.startswith(".") for q in (out / "members").glob("*")):
            time.sleep(0.1)
        assert a.poll() is None, "the first run ended before it was killed"
    finally:
        a.kill()
        a.wait(timeout=60)
    assert _lock(out).exists()                      # a killed run leaves its lock: stale
    d = fem_morph_cli(["run", str(s), "--out", str(out), "--stop-after", "1"] + many)
    assert d.returncode == 3, d.stderr[-2000:]
    assert f"a stale lock of pid {a.pid} on host {holder['host']}" in d.stderr
    assert "(no such process) was removed" in d.stderr
    assert "finished before, skipped" in d.stderr   # the family resumed
    assert not _lock(out).exists()                  # released at the end


def test_a_lock_held_on_another_host_refuses_the_run(tmp_path, fem_morph_cli):
    s = scene(tmp_path, SINGLE)
    out = tmp_path / "o"
    _lock(out).write_text(json.dumps({"host": "node-elsewhere", "pid": 1, "argv": ["x"]}))
    p = fem_morph_cli(["run", str(s), "--out", str(out)])
    assert p.returncode == 1, p.stderr[-2000:]
    assert "pid 1 on host node-elsewhere" in p.stderr and str(_lock(out)) in p.stderr
    assert not out.exists() and not (tmp_path / ".o.partial").exists()
    assert _lock(out).exists()                      # not ours: left alone


# ----------------------------------------------------------------------------- what a rerun removes
def test_a_rerun_keeps_a_run_nested_in_its_folder(tmp_path, fem_morph_cli):
    """run A → nest; run B → nest/inner; run A → nest again: refused (exit 1), inner kept."""
    a = scene(tmp_path, SINGLE, "a.toml")
    b = scene(tmp_path, REV, "b.toml")
    nest = tmp_path / "nest"
    p = fem_morph_cli(["run", str(a), "--out", str(nest), "-q"])
    assert p.returncode == 0, p.stderr[-2000:]
    assert set(json.loads((nest / "manifest.json").read_text())["written"]) >= {
        "manifest.json", "summary.json", "run.log"}
    p = fem_morph_cli(["run", str(b), "--out", str(nest / "inner"), "-q"])
    assert p.returncode == 0, p.stderr[-2000:]
    inner = sorted(q.name for q in (nest / "inner").rglob("*"))
    for extra in ([], ["--overwrite"], ["--set", "activate.thickness=0.06", "--overwrite"]):
        p = fem_morph_cli(["run", str(a), "--out", str(nest), "-q"] + extra)
        assert p.returncode == 1, (extra, p.stderr[-2000:])
        assert "holds inner, which no run into this folder wrote" in p.stderr
        assert sorted(q.name for q in (nest / "inner").rglob("*")) == inner
    shutil.move(str(nest / "inner"), str(tmp_path / "inner"))
    p = fem_morph_cli(["run", str(a), "--out", str(nest), "-q"])
    assert p.returncode == 0, p.stderr[-2000:]


def test_overwrite_of_a_family_leaves_foreign_entries_or_refuses(tmp_path, fem_morph_cli):
    s = scene(tmp_path, REV)
    out = tmp_path / "fam"
    assert fem_morph_cli(["run", str(s), "--out", str(out), "-q"]).returncode == 0
    (out / "notes.txt").write_text("mine")
    (out / "members" / "mine").mkdir()
    p = fem_morph_cli(["run", str(s), "--out", str(out), "-q", "--overwrite", "--set",
                   "revolution.n_r=120"])
    assert p.returncode == 1, p.stderr[-2000:]
    assert "notes.txt, members/mine, which no run" in p.stderr
    assert (out / "notes.txt").read_text() == "mine" and (out / "members" / "mine").is_dir()
    assert (out / "members" / "tau=0.5").is_dir()           # nothing removed


@pytest.mark.parametrize("name", ["", ".", "..", "../escape", "a/b", ".hidden"])
def test_name_cannot_escape_or_equal_the_output_root(tmp_path, name, fem_morph_cli):
    s = scene(tmp_path, REV)
    (tmp_path / "output" / "b").mkdir(parents=True)
    (tmp_path / "output" / "b" / "keep").write_text("x")
    for cmd in ("check", "run"):
        p = fem_morph_cli([cmd, str(s), "--set", f"name={json.dumps(name)}"], cwd=tmp_path)
        assert p.returncode == 1, (cmd, p.stderr[-2000:])
        assert "cannot be a run folder's name" in p.stderr
    assert (tmp_path / "output" / "b" / "keep").exists()
    assert sorted(q.name for q in (tmp_path / "output").iterdir()) == ["b"]
    assert not (tmp_path / "escape").exists()


# ----------------------------------------------------------------------------- before any solve
INV = """
name = "inv"
solve = ["inverse"]
[target]
kind = "cone"
[domain]
n_triangles = 300
[output]
png = false
xdmf = false
"""


@pytest.mark.parametrize("text,setting,message", [
    (INV, "material.Lambda=1.2", "Λ^(1+ν) = 1.315 ≥ 1: it makes no cone"),
    (INV, "target.params.radius=0", "[target] cone: radius must be a finite number > 0; got 0"),
    (INV, "inverse.max_it=0", "[inverse] max_it must be ≥ 1; got 0"),
    (INV, "inverse.gtol=-1", "[inverse] gtol must be > 0; got -1.0"),
    (INV, "output.lambda_grid=100000", "[output] lambda_grid = 100000 needs about"),
    (INV, "material.Lambda=1e300", "[material] Lambda = 1e+300 is out of range"),
    (SINGLE, "domain.radius=-1", "[domain] radius must be > 0 for shape = 'disk'; got -1"),
    (SINGLE, "domain.radius=0", "[domain] radius must be > 0"),
])
def test_check_and_run_refuse_before_any_solve(tmp_path, text, setting, message, fem_morph_cli):
    s = scene(tmp_path, text)
    c = fem_morph_cli(["check", str(s), "--set", setting, "--out", str(tmp_path / "o")])
    assert c.returncode == 1, c.stdout[-1500:] + c.stderr[-1500:]
    assert message in c.stderr, c.stderr
    t0 = time.time()
    r = fem_morph_cli(["run", str(s), "--set", setting, "--out", str(tmp_path / "o")])
    assert r.returncode == 1, r.stderr[-2000:]
    assert message in r.stderr and "Traceback" not in r.stderr
    assert time.time() - t0 < 60
    assert not (tmp_path / "o").exists() and not (tmp_path / ".o.partial").exists()
    assert not (tmp_path / ".o.lock").exists()


def _octahedron_stl(path):
    import struct

    V = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    F = [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)]
    with open(path, "wb") as f:
        f.write(b"closed".ljust(80, b"\0") + struct.pack("<I", len(F)))
        for t in F:
            f.write(struct.pack("<12fH", 0, 0, 0, *[c for i in t for c in V[i]], 0))


def test_a_closed_surface_is_refused_by_check_and_run(tmp_path, fem_morph_cli):
    _octahedron_stl(tmp_path / "closed.stl")
    s = scene(tmp_path, INV.replace('kind = "cone"', 'kind = "file"\nfile = "closed.stl"'))
    for cmd in (["check", str(s)], ["run", str(s), "--out", str(tmp_path / "o")]):
        p = fem_morph_cli(cmd)
        assert p.returncode == 1, (cmd, p.stderr[-1500:])
        assert "a closed surface (no boundary edges)" in p.stderr


def _unwritable_folders(tmp_path):
    """Folders even root cannot write: under /sys, and an immutable one (chattr +i)."""
    out = [Path("/sys/fem-morph-test/out")]
    imm = tmp_path / "immutable"
    imm.mkdir()
    if shutil.which("chattr") and subprocess.run(["chattr", "+i", str(imm)],
                                                 capture_output=True).returncode == 0:
        out += [imm / "out", imm]  # a new folder inside it, and it as the run folder
    return out, imm


def test_an_unwritable_output_folder_exits_1_before_any_solve(tmp_path, fem_morph_cli):
    s = scene(tmp_path, SINGLE)
    folders, imm = _unwritable_folders(tmp_path)
    try:
        for out in folders:
            c = fem_morph_cli(["check", str(s), "--out", str(out)])
            assert c.returncode == 1 and "cannot write into" in c.stderr, c.stderr[-1500:]
            r = fem_morph_cli(["run", str(s), "--out", str(out)])
            assert r.returncode == 1, r.stderr[-2000:]
            assert "cannot write into" in r.stderr and "activat" not in r.stderr
    finally:
        subprocess.run(["chattr", "-i", str(imm)], capture_output=True)


# ----------------------------------------------------------------------------- errors under MPI
needs_mpi = pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")


def mpi_run(args, timeout=120, command=CLI, env=ENV):
    """``command`` (default ``fem-morph``) with ``args`` under ``mpirun -n 2``; a hang is a
    failure (killed after ``timeout``). Returns (exit status, stdout, stderr)."""
    p = subprocess.Popen(MPIRUN + command + args, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, 9)
        p.communicate()
        pytest.fail(f"{' '.join(command + args)} hung under mpirun (killed after {timeout} s)")
    return p.returncode, out, err


@needs_mpi
def test_a_bad_domain_ends_every_rank_under_mpi(tmp_path):
    s = scene(tmp_path, SINGLE)
    t0 = time.time()
    rc, out, err = mpi_run(["run", str(s), "--out", str(tmp_path / "o"), "--set",
                            "domain.radius=-1"])
    assert rc == 1, err[-2000:]
    lines = [ln for ln in err.splitlines() if ln.startswith("fem-morph: error:")]
    assert lines == ["fem-morph: error: [domain] radius must be > 0 for shape = 'disk'; got -1.0"]
    assert time.time() - t0 < 90


@needs_mpi
def test_an_unwritable_output_folder_ends_every_rank_under_mpi(tmp_path):
    s = scene(tmp_path, SINGLE)
    folders, imm = _unwritable_folders(tmp_path)
    try:
        for out in folders:
            rc, _, err = mpi_run(["run", str(s), "--out", str(out)])
            assert rc == 1, err[-2000:]
            lines = [ln for ln in err.splitlines() if ln.startswith("fem-morph: error:")]
            assert len(lines) == 1 and "cannot write into" in lines[0], err[-2000:]
    finally:
        subprocess.run(["chattr", "-i", str(imm)], capture_output=True)


@needs_mpi
def test_a_meshing_error_on_rank_0_is_raised_on_every_rank(tmp_path):
    """gmsh fails on rank 0 only (a disk of radius −1, called past the scene checks): every
    rank raises the same MeshQualityError at once instead of waiting for rank 0's mesh."""
    script = tmp_path / "mesh.py"
    script.write_text(textwrap.dedent("""
        import sys
        from mpi4py import MPI
        from fem_morph import meshing
        try:
            meshing.mesh_domain(meshing.Disk(-1.0), h=0.1)
        except meshing.MeshQualityError as e:  # (a file per rank: stdout lines interleave)
            with open(f"{sys.argv[1]}/rank{MPI.COMM_WORLD.rank}.txt", "w") as f:
                f.write(str(e))
            sys.exit(7)
        print("meshed", flush=True)
        """))
    rc, out, err = mpi_run([str(script), str(tmp_path)], command=[sys.executable])
    msg = "gmsh could not mesh Disk(radius=-1.0, center=(0.0, 0.0)): Disk radius should be " \
        "positive"
    for r in (0, 1):
        assert (tmp_path / f"rank{r}.txt").read_text() == msg, out + err[-2000:]
    assert rc == 7


LONE = """
import sys
from mpi4py import MPI
from fem_morph import cli
from fem_morph.scenes import forward

solve = forward.run_activate


def fail_on_rank_1(*a, **k):  # a rank-local error where the other rank goes on meshing
    if MPI.COMM_WORLD.rank == 1:
        raise RuntimeError("lost on rank 1")
    return solve(*a, **k)


forward.run_activate = fail_on_rank_1
import fem_morph.scenes.chains as chains
chains.run_activate = fail_on_rank_1
sys.exit(cli.main(sys.argv[1:]))
"""


@needs_mpi
def test_an_error_on_one_rank_alone_ends_the_job(tmp_path):
    """An error raised on rank 1 only, inside the run: rank 1 waits a bounded time for the
    others, then ends the job with its status (5, internal) and one line saying why."""
    s = scene(tmp_path, SINGLE)
    script = scene(tmp_path, LONE, "lone.py")
    env = dict(ENV, FEM_MORPH_AGREE_TIMEOUT="3", PYTHONPATH=str(ROOT))
    t0 = time.time()
    rc, out, err = mpi_run([str(script), "run", str(s), "--out", str(tmp_path / "o")],
                           command=[sys.executable], env=env)
    assert rc == 5, err[-3000:]
    lines = [ln for ln in err.splitlines() if ln.startswith("fem-morph: error:")]
    assert len(lines) == 1 and "lost on rank 1" in lines[0] and "rank 1 of 2" in lines[0], err
    assert time.time() - t0 < 90


def test_a_killed_rerun_does_not_make_earlier_outputs_foreign(tmp_path, fem_morph_cli):
    """A family's top-level outputs (lambda_family.png) survive a resume killed after it
    started (its manifest carries what earlier runs wrote): the next run is not refused."""
    s = scene(tmp_path, REV.replace("png = false", "png = true"))
    out = tmp_path / "o"
    many = ["--set", "family.values=[" + ", ".join(f"{0.025 * k:g}" for k in range(1, 41))
            + "]", "--set", "revolution.n_r=400"]
    p = fem_morph_cli(["run", str(s), "--out", str(out), "-q", "--stop-after", "1"] + many)
    assert p.returncode == 3 and (out / "lambda_family.png").exists(), p.stderr[-2000:]
    p = subprocess.Popen(CLI + ["run", str(s), "--out", str(out)] + many, cwd=ROOT, env=ENV,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    for line in p.stderr:
        if "revolution family:" in line:   # after this run's manifest was written
            p.kill()
            break
    p.wait(timeout=60)
    assert p.returncode != 0
    assert json.loads((out / "summary.json").read_text())["status"] == "running"
    assert "lambda_family.png" in json.loads((out / "manifest.json").read_text())["written"]
    q = fem_morph_cli(["run", str(s), "--out", str(out), "-q", "--stop-after", "1"] + many)
    assert q.returncode == 3, q.stderr[-2000:]
