"""Provenance sidecars for measured figures and tables.

``write(path, measures)`` writes ``<path>.json`` next to the file ``path``: the commit of the
tree that made it, a hash of the uncommitted changes to the tracked files at that moment (empty
when clean) and which of the measured paths they change, the command that made it, the paths it measures (files or folders of the
repository, declared by the benchmark) and the UTC time. ``scripts/stale.py`` reads these
sidecars: a file is stale when a path it measures changed in a commit after the one that made it.
"""
from __future__ import annotations

import datetime
import hashlib
import json
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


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


def write(path, measures, argv=None, root=ROOT, extra=None):
    """Write the sidecar ``<path>.json`` of the figure or table ``path``; ``measures``: the
    repository paths (modules, packages, scripts) whose code the numbers measure."""
    path = Path(path)
    commit, dirty, names = _START.get(str(root)) or code_state(root)
    side = {"file": path.name, "commit": commit, "uncommitted_diff": dirty,
            "uncommitted_measured": sorted(n for n in names if _under(n, measures)),
            "command": command(argv), "measures": sorted(measures),
            "made": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}
    if extra:
        side.update(extra)
    out = path.with_name(path.name + ".json")
    out.write_text(json.dumps(side, indent=1) + "\n")
    return out


start()  # the state when a benchmark imports this module, before it measures anything
