"""Which measured figures and tables are stale.

    python scripts/stale.py [--root DIR]

A measured figure or table (a PNG, CSV, JSON or markdown table a benchmark wrote) has a
provenance sidecar ``<name>.json`` next to it (benchmarks/provenance.py): the commit that made
it, a hash of the uncommitted changes, the command, and the repository paths it measures. It is
**stale** when a commit after the one that made it changed a path it measures (``git log
<commit>..HEAD -- <paths>``), when that commit is not in the history, or when it was made from
uncommitted changes to a path it measures.

The check lists every stale file it finds, and exits 1 when a file cited from README.md or
docs/*.md (a backquoted path or an image link) is stale or has no sidecar. Files cited from
docs/img/ that a demo draws (pictures, not measurements) are declared in docs/img/ILLUSTRATIONS
with the command that draws them; they are listed, not judged. A cited output under
bench-results/ (not committed) is judged when present, and only named when absent.

A measured table kept in a document, between the lines ``<!-- name -->`` and ``<!-- /name -->``
(each marker alone at the start of its line) in README.md or docs/*.md, has its sidecar in ``docs/tables/<name>.json``
(``provenance.write_block``), with a hash of the block's text: it is judged like a figure, and
is also stale when its text is not the text that was written (edited by hand since). A block
without a sidecar fails the check, unless docs/tables/UNTRACKED lists it (``name command``: a
table made before tables had sidecars, to be re-made by that command); those are listed.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path

EXTS = ("png", "csv", "json", "md", "svg", "gif")
CITE = re.compile(r"(?:`([^`\s]+)`|!\[[^\]]*\]\(([^)\s]+)\))")
MEASURED_DIRS = ("docs/img/", "bench-results/")
BLOCK = re.compile(r"^<!-- ([A-Za-z0-9_.-]+) -->[ \t]*\n(.*?)^<!-- /\1 -->", re.S | re.M)
TABLES = "docs/tables"


def git(root, *args):
    r = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True)
    return r.returncode, r.stdout.strip()


def read_sidecar(path: Path):
    """The sidecar of ``path`` (a dict) or None."""
    side = path.with_name(path.name + ".json")
    if not side.exists():
        return None
    try:
        d = json.loads(side.read_text())
    except ValueError:
        return None
    return d if isinstance(d, dict) and "commit" in d and "measures" in d else None


def staleness(root: Path, side: dict) -> list[str]:
    """Why the file with sidecar ``side`` is stale (empty: current)."""
    commit, measures = side["commit"], side["measures"]
    if not measures:
        return ["its sidecar declares no measured paths"]
    rc, _ = git(root, "cat-file", "-e", f"{commit}^{{commit}}")
    if rc:
        return [f"made at {commit[:12]}, not in this history"]
    why = []
    dirty = side.get("uncommitted_measured", measures if side.get("uncommitted_diff") else [])
    if dirty:
        why.append(f"made from uncommitted changes ({side.get('uncommitted_diff')}) to "
                   + ", ".join(dirty))
    _, log = git(root, "log", "--format=%h %s", f"{commit}..HEAD", "--", *measures)
    for line in log.splitlines():
        _, names = git(root, "show", "--format=", "--name-only", line.split()[0], "--",
                       *measures)
        why.append(f"{line[:90]} (changes {', '.join(names.split())})")
    return why


def cited(root: Path) -> dict[str, list[str]]:
    """Measured-file paths (relative to root) cited from README.md and docs/*.md: {path:
    [citing files]}."""
    out: dict[str, list[str]] = {}
    docs = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    for md in docs:
        if not md.exists():
            continue
        for m in CITE.finditer(md.read_text()):
            ref = (m.group(1) or m.group(2)).split("#")[0]
            if ref.rsplit(".", 1)[-1] not in EXTS or "*" in ref or "<" in ref:
                continue
            if ref.endswith(".json") and Path(ref[:-5]).suffix[1:] in EXTS:
                continue  # a provenance sidecar, cited as such
            cands = [root / ref, md.parent / ref]
            for c in cands:
                try:
                    rel = c.resolve().relative_to(root.resolve()).as_posix()
                except ValueError:
                    continue
                if rel.startswith(MEASURED_DIRS) and (c.exists() or
                                                      rel.startswith("bench-results/")):
                    out.setdefault(rel, []).append(md.relative_to(root).as_posix())
                    break
    return out


def illustrations(root: Path) -> dict[str, str]:
    f = root / "docs" / "img" / "ILLUSTRATIONS"
    out = {}
    if f.exists():
        for line in f.read_text().splitlines():
            if line.strip() and not line.startswith("#"):
                name, _, cmd = line.partition(" ")
                out["docs/img/" + name] = cmd.strip()
    return out


def block_hash(text):
    """Hash of a block's text between its markers (as benchmarks/provenance.py writes it)."""
    return hashlib.sha1(text.strip().encode()).hexdigest()[:12]


def blocks(root: Path) -> dict[str, tuple[str, str]]:
    """Table blocks in README.md and docs/*.md: {name: (document, text between the markers)}."""
    out = {}
    for md in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        if md.exists():
            for m in BLOCK.finditer(md.read_text()):
                out[m.group(1)] = (md.relative_to(root).as_posix(), m.group(2))
    return out


def untracked(root: Path) -> dict[str, str]:
    f = root / TABLES / "UNTRACKED"
    out = {}
    if f.exists():
        for line in f.read_text().splitlines():
            if line.strip() and not line.startswith("#"):
                name, _, cmd = line.partition(" ")
                out[name] = cmd.strip()
    return out


def check_blocks(root: Path, out=print) -> list[str]:
    """Judge every table block; the ones that fail the check, as ``doc#name``."""
    failures = []
    old = untracked(root)
    found = blocks(root)
    for name, (doc, text) in sorted(found.items()):
        where = f"{doc}#{name}"
        side_path = root / TABLES / f"{name}.json"
        side = None
        if side_path.exists():
            try:
                side = json.loads(side_path.read_text())
            except ValueError:
                side = None
            if not (isinstance(side, dict) and "commit" in side and "measures" in side):
                side = None
        if side is None:
            if name in old:
                out(f"untracked table: {where} (made before tables had sidecars; re-make: "
                    f"{old[name]})")
            else:
                out(f"NO PROVENANCE: table {where} (no {TABLES}/{name}.json)")
                failures.append(where)
            continue
        why = staleness(root, side)
        if side.get("doc") != doc:
            why.append(f"its sidecar is of a block in {side.get('doc')}, not {doc}")
        if side.get("block_hash") != block_hash(text):
            why.append("its text is not the text the benchmark wrote (edited since)")
        if why:
            out(f"STALE: table {where}: made at {side['commit'][:12]} by `{side['command']}`")
            for w in why:
                out(f"    {w}")
            failures.append(where)
        else:
            out(f"current: table {where}: made at {side['commit'][:12]}")
    for side_path in sorted((root / TABLES).glob("*.json")) if (root / TABLES).exists() else ():
        if side_path.stem not in found:
            out(f"orphan table sidecar: {side_path.relative_to(root).as_posix()} (no block "
                f"<!-- {side_path.stem} --> in README.md or docs/)")
    return failures


def all_sidecars(root: Path):
    """Every file under docs/ and bench-results/ that has a provenance sidecar."""
    for d in ("docs", "bench-results"):
        for side in sorted((root / d).rglob("*.json")) if (root / d).exists() else ():
            f = side.with_suffix("")
            if f.suffix and f.exists() and read_sidecar(f) is not None:
                yield f.relative_to(root).as_posix()


def check(root: Path, out=print) -> int:
    root = Path(root)
    cites = cited(root)
    pics = illustrations(root)
    failures, stale_any = [], []
    for rel in sorted(set(all_sidecars(root)) | set(cites)):
        path = root / rel
        where = f" (cited from {', '.join(sorted(set(cites[rel])))})" if rel in cites else ""
        if rel in pics:
            continue
        if not path.exists():
            out(f"absent: {rel}{where}: a local output, not judged")
            continue
        side = read_sidecar(path)
        if side is None:
            out(f"NO PROVENANCE: {rel}{where}")
            if rel in cites:
                failures.append(rel)
            continue
        why = staleness(root, side)
        if why:
            stale_any.append(rel)
            out(f"STALE: {rel}{where}: made at {side['commit'][:12]} by `{side['command']}`")
            for w in why:
                out(f"    {w}")
            if rel in cites:
                failures.append(rel)
        else:
            out(f"current: {rel}{where}: made at {side['commit'][:12]}")
    for rel in sorted(pics):
        if rel in cites:
            out(f"illustration: {rel} (drawn by {pics[rel]}; no provenance judged)")
    failures += check_blocks(root, out)
    if failures:
        out(f"{len(failures)} cited figure(s)/table(s) stale or without provenance: "
            + ", ".join(failures) + "; regenerate them (the command in the sidecar) or remove "
            "them and their citations")
        return 1
    return 0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--root", default=str(Path(__file__).resolve().parent.parent))
    a = p.parse_args(argv)
    return check(Path(a.root))


if __name__ == "__main__":
    sys.exit(main())
