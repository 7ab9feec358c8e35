"""Mutation check of the test suite: plant each listed small bug in a temporary copy of the
tree, run the tests that should catch it, and report the survivors.

    .venv/bin/python scripts/mutate.py              # every mutation, a table on stdout
    .venv/bin/python scripts/mutate.py --only ws_1pt_vertex --json out.json

Each mutation replaces one exact, unique piece of source text. Before the mutations run, each
mutation's tests are run once on the unmutated copy: a set that fails there makes that
mutation's verdict meaningless and is reported as "baseline fails". A mutation is *caught* when
its tests fail (pytest exit 1) and *survives* when they pass; any other pytest exit (a
collection error, say) is reported as such. The list is docs/testing.md's; the copy is made
from the files git tracks, so uncommitted files are left out.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutation:
    name: str
    file: str
    old: str
    new: str
    tests: tuple
    what: str


MUTATIONS = (
    Mutation("ws_1pt_vertex", "fem_morph/inverse/lam.py",
             "        c = P.mean(axis=1)\n        out = np.full(n, np.nan)",
             "        c = P[:, 0]\n        out = np.full(n, np.nan)",
             ("tests/test_inverse.py::test_one_point_ws_is_the_paper_rule",),
             "the one-point W_s with ψ at a vertex instead of the flat centroid"),
    Mutation("lambda_png_field", "fem_morph/plotting.py",
             "Picture(prefix + INVERSE_PNGS[1], np.asarray(result.lam_cells, float)",
             "Picture(prefix + INVERSE_PNGS[1], np.asarray(result.ws_cells, float)",
             ("tests/test_plotting_inverse.py",),
             "lambda_flat.png drawn with the W_s field"),
    Mutation("lambda_path_tau", "fem_morph/revolution/tracking.py",
             "tau = float(tau_start + t * (tau_end - tau_start))",
             "tau = float(tau_start + t**2 * (tau_end - tau_start))",
             ("tests/test_revolution.py",),
             "the λ(r, τ) path at the wrong τ between its ends"),
    Mutation("patterned_dial", "fem_morph/scenes/build.py",
             "        return (lam_path(1.0, centroids), lam_path,\n",
             "        return (lam_path(1.0, centroids), None,\n",
             ("tests/test_scenes.py::test_bundled_fig4b_patterned_is_a_paraboloid_at_every_tau",),
             "the patterned λ(r, τ) path of a scene replaced by the uniform dial to its end"),
    Mutation("pin_verdict", "fem_morph/inverse/strategy.py",
             'if out.stats["pin_distance_max"] > tol:',
             "if False:",
             ("tests/test_inverse.py::test_an_unreached_pin_alone_makes_a_minimum_unsolved",),
             "the pin criterion of the solved verdict removed"),
    Mutation("ws_exponent", "fem_morph/metric.py",
             "return trace + 1 / (detC * lam ** (2 * (1 - nu))) - 3",
             "return trace + 1 / (detC * lam ** (2 * (1 + nu))) - 3",
             ("tests/test_metric.py",),
             "W_s's areal term with λ^(1+ν) for λ^(1−ν)"),
    Mutation("wr_power", "fem_morph/metric.py",
             "return Gamma * (lam**2 + lam ** (-2) - 2)",
             "return Gamma * (lam**2 + lam ** (-1) - 2)",
             ("tests/test_metric.py",),
             "W_r = Γ(λ² + λ⁻¹ − 2)"),
    Mutation("abar_perp", "fem_morph/metric.py",
             "l_par, l_perp = lam**2, lam ** (-2 * nu)",
             "l_par, l_perp = lam**2, lam ** (-nu)",
             ("tests/test_metric.py",),
             "ā's across-director stretch λ^(−ν) for λ^(−2ν)"),
    Mutation("cone_angle", "fem_morph/revolution/closed_forms.py",
             "    m = lam ** (1 + nu)\n",
             "    m = lam ** (1 - nu)\n",
             ("tests/test_revolution.py", "tests/test_targets.py"),
             "the cone's closed form arcsin λ^(1−ν)"),
)


def _copy_tree(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                           check=True).stdout.decode().split("\0")
    for f in filter(None, files):
        src = ROOT / f
        if src.is_file():
            (dest / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / f)


def _pytest(tree: Path, tests, timeout) -> tuple[int, float]:
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1")
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                            "-m", "not unverified", *tests], cwd=tree, env=env,
                           capture_output=True, text=True, timeout=timeout)
        code = p.returncode
    except subprocess.TimeoutExpired:
        code = -1
    return code, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="*", help="mutation names (default: all)")
    ap.add_argument("--json", help="write the results to this file")
    ap.add_argument("--timeout", type=float, default=900, help="seconds per pytest run")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]
    unknown = set(args.only or ()) - {m.name for m in MUTATIONS}
    if unknown:
        ap.error(f"unknown mutation(s) {sorted(unknown)}; known: {[m.name for m in MUTATIONS]}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="fem-morph-mutants-") as d:
        tree = Path(d)
        _copy_tree(tree)
        for m in chosen:
            path = tree / m.file
            text = path.read_text()
            if text.count(m.old) != 1:
                rows.append({"name": m.name, "verdict": "text not found once", "what": m.what})
                continue
            base, _ = _pytest(tree, m.tests, args.timeout)
            if base != 0:
                rows.append({"name": m.name, "verdict": f"baseline fails ({base})",
                             "what": m.what})
                continue
            path.write_text(text.replace(m.old, m.new))
            try:
                code, secs = _pytest(tree, m.tests, args.timeout)
            finally:
                path.write_text(text)
            verdict = {0: "SURVIVES", 1: "caught", -1: "timeout"}.get(code, f"pytest exit {code}")
            rows.append({"name": m.name, "verdict": verdict, "seconds": round(secs, 1),
                         "what": m.what, "tests": list(m.tests)})
            print(f"{m.name:18s} {verdict:10s} {secs:6.1f} s  {m.what}", flush=True)
    survivors = [r["name"] for r in rows if r["verdict"] != "caught"]
    print(f"{len(rows) - len(survivors)} of {len(rows)} caught"
          + (f"; not caught: {', '.join(survivors)}" if survivors else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())
