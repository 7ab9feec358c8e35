"""Run every benchmark in this folder (each writes its table under bench-results/; the
speed-against-error figures of docs/img are re-made by the commands their sidecars record).

    .venv/bin/python benchmarks/run_all.py [--quick]

Benchmarks are studies, not tests: they are run on demand, and their figures are ratios
measured within one run (these machines are noisy)."""
import json
import shlex
import subprocess
import sys
from pathlib import Path

here = Path(__file__).resolve().parent
root = here.parent
extra = [a for a in sys.argv[1:] if a == "--quick"]


def runs(script):
    """The argument lists to run ``script`` with: a figure benchmark re-makes each figure
    of docs/img by the command its sidecar records; the others run once."""
    if script.name == "bench_speed_error.py":
        out = []
        for side in sorted((root / "docs" / "img").glob("*_speed_error.png.json")):
            cmd = shlex.split(json.loads(side.read_text())["command"])
            out.append(cmd[2:])  # after "python benchmarks/bench_speed_error.py"
        return out
    return [extra if "--quick" in script.read_text() else []]


failed = []
for script in sorted(here.glob("bench_*.py")):
    for args in runs(script):
        print(f"== {script.name} {' '.join(args)}", flush=True)
        if subprocess.run([sys.executable, str(script), *args], cwd=root).returncode:
            failed.append(f"{script.name} {' '.join(args)}".strip())
if failed:
    sys.exit(f"failed: {', '.join(failed)}")
