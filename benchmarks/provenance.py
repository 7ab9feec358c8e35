"""Provenance sidecars for measured figures and tables.

``write(path, measures)`` writes ``<path>.json`` next to the file ``path``: the commit of the
tree that made it, a hash of the uncommitted changes to the tracked files at that moment (empty
when clean) and which of the measured paths they change, the command that made it, the paths it measures (files or folders of the
repository, declared by the benchmark) and the UTC time. ``scripts/stale.py`` reads these
sidecars: a file is stale when a path it measures changed in a commit after the one that made it.

``write_block(doc, name, body, measures)`` does the same for a measured table kept inside a
markdown document: it writes ``body`` between the markers ``<!-- name -->`` and
``<!-- /name -->`` of ``doc`` (appended when absent) and the sidecar ``docs/tables/<name>.json``,
which also records the document and a hash of the block's text (``block_hash``), so that a
block edited by hand after it was made is reported too.

``markdown_table(columns, rows, cells)`` writes the lines of such a table.
"""
from __future__ import annotations

import datetime
import hashlib
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# fem_morph/inverse without the shape design (inverse/shape.py): the shape design calls the
# λ-inverse, which never calls it, so the λ-inverse's and the director inverse's figures do not
# measure it
LAM_INVERSE = sorted(p.relative_to(ROOT).as_posix()
                     for p in (ROOT / "fem_morph" / "inverse").glob("*.py") if p.name != "shape.py")


def markdown_table(columns, rows, cells) -> list:
    """The lines of a markdown table: the header of ``columns``, its separator, then one line
    per row of ``rows`` with the cells ``cells(row)`` (each written by ``str``)."""
    return ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns),
            *("| " + " | ".join(map(str, cells(r))) + " |" for r in rows)]


def _git(*args, root=ROOT):
    r = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True)
    return r.stdout.strip() if r.returncode == 0 else ""


_START: dict = {}


def start(root=ROOT):
    """Record the code state now (done on import, before a benchmark measures anything):
    :func:`write` records it instead of the state at writing time."""
    _START[str(root)] = code_state(root)


def code_state(root=ROOT):
    """(commit, hash of the uncommitted changes to tracked files ("" when clean), the files
    they change)."""
    head = _git("rev-parse", "HEAD", root=root)
    diff = _git("diff", "HEAD", root=root)
    names = _git("diff", "HEAD", "--name-only", root=root).split()
    return (head or "unknown", hashlib.sha1(diff.encode()).hexdigest()[:12] if diff else "",
            names)


def _under(name, paths):
    return any(name == p or name.startswith(p.rstrip("/") + "/") for p in paths)


def command(argv=None):
    """The command line that made the file, as typed from the repository root."""
    argv = sys.argv if argv is None else argv
    script = Path(argv[0]).resolve()
    try:
        script = script.relative_to(ROOT)
    except ValueError:
        pass
    return shlex.join(["python", str(script), *argv[1:]])


def _sidecar(name, measures, argv, root, extra):
    commit, dirty, names = _START.get(str(root)) or code_state(root)
    side = {"file": name, "commit": commit, "uncommitted_diff": dirty,
            "uncommitted_measured": sorted(n for n in names if _under(n, measures)),
            "command": command(argv), "measures": sorted(measures),
            "made": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}
    if extra:
        side.update(extra)
    return side


def write(path, measures, argv=None, root=ROOT, extra=None):
    """Write the sidecar ``<path>.json`` of the figure or table ``path``; ``measures``: the
    repository paths (modules, packages, scripts) whose code the numbers measure."""
    path = Path(path)
    out = path.with_name(path.name + ".json")
    out.write_text(json.dumps(_sidecar(path.name, measures, argv, root, extra), indent=1) + "\n")
    return out


BLOCK_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
TABLES = "docs/tables"


def block_pattern(name=r"[A-Za-z0-9_.-]+"):
    """The regex of a table block: the line ``<!-- name -->``, the text, the line
    ``<!-- /name -->``, each marker at the start of its line (group 1: the name, group 2: the
    text between the markers)."""
    return re.compile(r"^<!-- (" + name + r") -->[ \t]*\n(.*?)^<!-- /\1 -->", re.S | re.M)


def block_hash(text):
    """Hash of a block's text between its markers (surrounding blank space ignored)."""
    return hashlib.sha1(text.strip().encode()).hexdigest()[:12]


def block_sidecar(root, name):
    return Path(root) / TABLES / f"{name}.json"


def write_block(doc, name, body, measures, argv=None, root=ROOT, extra=None):
    """Write the table ``body`` into the block ``name`` of the markdown file ``doc`` (a path
    relative to ``root`` or absolute) and its sidecar ``docs/tables/<name>.json`` (for a document
outside ``root``: ``tables/<name>.json`` beside it)."""
    if not BLOCK_NAME.match(name):
        raise ValueError(f"block name {name!r}: letters, digits, _ . - only")
    root = Path(root)
    doc = Path(doc) if Path(doc).is_absolute() else root / doc
    text = doc.read_text() if doc.exists() else ""
    block = f"<!-- {name} -->\n{body.strip()}\n<!-- /{name} -->"
    new, k = block_pattern(re.escape(name)).subn(lambda m: block, text)
    doc.write_text(new if k else text.rstrip() + ("\n\n" if text.strip() else "") + block + "\n")
    try:
        rel = doc.resolve().relative_to(root.resolve()).as_posix()
        out = block_sidecar(root, name)
    except ValueError:  # a document outside the repository: the sidecar in tables/ beside it
        rel = doc.resolve().as_posix()
        out = doc.parent / "tables" / f"{name}.json"
    side = _sidecar(f"{rel}#{name}", measures, argv, root, extra)
    side.update({"doc": rel, "block": name, "block_hash": block_hash(body)})
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(side, indent=1) + "\n")
    return out


start()  # the state when a benchmark imports this module, before it measures anything
