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


def run(args, timeout=300, env=ENV, cwd=ROOT):
    return subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env=env)


def scene(folder, text, name="scene.toml"):
    p = Path(folder) / name
    p.write_text(textwrap.dedent(text))
    return p


def summary(out):
    return json.loads((Path(out) / "summary.json").read_text())


# ----------------------------------------------------------------------------- exit statuses
@pytest.mark.parametrize("argv", [[], ["run"], ["run", "x.toml", "--stop-after", "two"],
                                  ["frobnicate"]])
def test_command_line_errors_exit_1(argv):
    p = run(CLI + argv, timeout=60)
    assert p.returncode == 1, (p.returncode, p.stderr)
    assert "error:" in p.stderr and "Traceback" not in p.stderr


def test_quiet_is_silent_on_a_stop(tmp_path):
    s = scene(tmp_path, REV)
    p = run(CLI + ["run", str(s), "--out", str(tmp_path / "o"), "-q", "--stop-after", "1"])
    assert p.returncode == 3, p.stderr
    assert p.stderr == "" and p.stdout == ""


def test_show_on_a_stopped_family_does_not_say_solved(tmp_path):
    s = scene(tmp_path, REV)
    out = tmp_path / "o"
    p = run(CLI + ["run", str(s), "--out", str(out), "-q", "--stop-after", "1"])
    assert p.returncode == 3, p.stderr
    assert summary(out)["solved"] is None
    text = run(CLI + ["show", str(out)]).stdout
    assert "status: stopped" in text
    assert "solved: True" not in text and "solved: not known (stopped: 1 of 2 members " \
        "finished)" in text, text


def test_show_points_to_partial_folders(tmp_path):
    s = scene(tmp_path, REV)
    out = tmp_path / "o"
    assert run(CLI + ["run", str(s), "--out", str(out), "-q", "--stop-after", "1"]).returncode \
        == 3
    (out / "members" / ".tau=1.0.partial").mkdir()          # a member being written, killed
    text = run(CLI + ["show", str(out)]).stdout
    assert "members/.tau=1.0.partial" in text and "interrupted" in text, text
    # a first single run killed before its move: only the partial folder beside exists
    (tmp_path / ".first.partial").mkdir()
    (tmp_path / ".first.partial" / "run.log").write_text("started\n")
    p = run(CLI + ["show", str(tmp_path / "first")])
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


def test_truncated_stl_target_exits_1_in_check_and_run(tmp_path):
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
        p = run(CLI + cmd)
        assert p.returncode == 1, (cmd, p.returncode, p.stderr[-1500:])
        assert "header gives 431 triangles" in p.stderr
