"""Run every benchmark in this folder (each writes its table under bench-results/).

    .venv/bin/python benchmarks/run_all.py [--quick]

Benchmarks are studies, not tests: they are run on demand, and their figures are ratios
measured within one run (these machines are noisy)."""
import subprocess
import sys
from pathlib import Path

here = Path(__file__).resolve().parent
extra = [a for a in sys.argv[1:] if a == "--quick"]
failed = []
for script in sorted(here.glob("bench_*.py")):
    print(f"== {script.name}", flush=True)
    args = extra if "--quick" in script.read_text() else []
    if subprocess.run([sys.executable, str(script), *args], cwd=here.parent).returncode:
        failed.append(script.name)
if failed:
    sys.exit(f"failed: {', '.join(failed)}")
