"""Every demo runs top to bottom (small sizes) and writes the files it promises; the quick-start
demo also under mpirun -n 2. A demo that rots fails here."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_demos_static import SCENE_DEMOS

pytestmark = pytest.mark.slow  # every test here runs a demo or a large solve

ROOT = Path(__file__).resolve().parents[1]
DEMOS = sorted(p.name for p in (ROOT / "demos").glob("*.py"))


def _run(cmd, out, timeout=600):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    pngs = list(Path(out).rglob("*.png"))
    assert pngs, f"{cmd[-3]} wrote no PNG"
    assert all(p.stat().st_size > 1000 for p in pngs), "an empty PNG"
    return proc


def _supports_quick(name):
    return "--quick" in (ROOT / "demos" / name).read_text()


def _finished_scenes(out):
    """Names of the scenes whose finished run folders lie under ``out``."""
    names = set()
    for p in Path(out).rglob("summary.json"):
        s = json.loads(p.read_text())
        if s.get("status") == "finished" and isinstance(s.get("scene"), dict):
            names.add(s["scene"].get("name"))
    return names


@pytest.mark.parametrize("name", DEMOS)
def test_demo_runs(name, tmp_path):
    cmd = [sys.executable, f"demos/{name}", "--out", str(tmp_path)]
    if _supports_quick(name):
        cmd.append("--quick")
    _run(cmd, tmp_path)
    expected = SCENE_DEMOS.get(name, set())
    assert expected <= _finished_scenes(tmp_path), f"{name} did not run its scenes {expected}"


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_quickstart_demo_under_mpi(tmp_path):
    cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable,
           "demos/quickstart.py", "--out", str(tmp_path), "--quick"]
    proc = _run(cmd, tmp_path)
    assert "converged=True" in proc.stdout
    assert (tmp_path / "cone_summary.json").exists()
