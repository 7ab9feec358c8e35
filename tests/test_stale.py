"""scripts/stale.py on a throw-away git repository: a figure made before a commit that changed a
module it measures is reported stale (and fails the check when cited); one made after it is
current; a cited figure without a sidecar fails; an uncited stale one is listed, not failed. A
table block in a document is judged the same way, and also when its text was edited after it was
written; one without a sidecar fails unless docs/tables/UNTRACKED lists it."""
import importlib.util
import json
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


stale = load("stale", ROOT / "scripts" / "stale.py")
provenance = load("provenance", ROOT / "benchmarks" / "provenance.py")


def git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t",
                           *args], check=True, capture_output=True, text=True).stdout.strip()


def commit(repo, msg):
    git(repo, "add", "-A")
    git(repo, "commit", "-q", "-m", msg)
    return git(repo, "rev-parse", "HEAD")


def figure(repo, name, measures):
    """A figure and its sidecar, made from the repository's current commit."""
    p = repo / "docs" / "img" / name
    p.write_bytes(b"\x89PNG fake")
    provenance.write(p, measures, argv=["benchmarks/bench_x.py", "--n", "1"], root=repo)
    return p


@pytest.fixture
def repo(tmp_path):
    git(tmp_path, "init", "-q")
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "a.py").write_text("A = 1\n")
    (tmp_path / "pkg" / "b.py").write_text("B = 1\n")
    (tmp_path / "docs" / "img").mkdir(parents=True)
    commit(tmp_path, "first")
    return tmp_path


def run(repo):
    lines = []
    rc = stale.check(repo, out=lines.append)
    return rc, "\n".join(lines)


def test_older_figure_of_a_changed_module_is_stale(repo):
    old = figure(repo, "old.png", ["pkg/a.py"])
    c_old = commit(repo, "figure at the first code")
    (repo / "pkg" / "a.py").write_text("A = 2\n")
    commit(repo, "change a")
    figure(repo, "new.png", ["pkg/a.py"])
    figure(repo, "other.png", ["pkg/b.py"])     # b never changed
    commit(repo, "figures at the new code")
    (repo / "docs" / "x.md").write_text("See `docs/img/old.png` and ![](img/new.png), "
                                        "`docs/img/other.png`.\n")
    commit(repo, "doc")
    assert json.loads(old.with_name("old.png.json").read_text())["commit"] == git(
        repo, "rev-parse", c_old + "~1")
    rc, text = run(repo)
    assert "STALE: docs/img/old.png" in text and "change a" in text
    assert "current: docs/img/new.png" in text
    assert "current: docs/img/other.png" in text
    assert rc == 1                               # old.png is cited and stale
    (repo / "docs" / "x.md").write_text("See ![](img/new.png).\n")
    commit(repo, "un-cite the stale one")
    rc, text = run(repo)
    assert "STALE: docs/img/old.png" in text     # still listed
    assert rc == 0                               # but not cited: no failure


def test_a_change_to_an_unmeasured_module_keeps_it_current(repo):
    figure(repo, "f.png", ["pkg/a.py"])
    commit(repo, "figure")
    (repo / "pkg" / "b.py").write_text("B = 2\n")
    commit(repo, "change b")
    (repo / "README.md").write_text("![f](docs/img/f.png)\n")
    commit(repo, "readme")
    rc, text = run(repo)
    assert rc == 0 and "current: docs/img/f.png" in text


def test_cited_figure_without_sidecar_fails(repo):
    (repo / "docs" / "img" / "bare.png").write_bytes(b"x")
    (repo / "README.md").write_text("![bare](docs/img/bare.png)\n")
    commit(repo, "bare")
    rc, text = run(repo)
    assert rc == 1 and "NO PROVENANCE: docs/img/bare.png" in text


def test_uncommitted_changes_and_unknown_commit_are_stale(repo):
    (repo / "pkg" / "a.py").write_text("A = 3\n")          # not committed
    figure(repo, "dirty.png", ["pkg/a.py"])
    side = repo / "docs" / "img" / "dirty.png.json"
    assert json.loads(side.read_text())["uncommitted_diff"]
    d = json.loads(side.read_text())
    d["uncommitted_diff"] = ""
    d["commit"] = "0" * 40
    (repo / "docs" / "img" / "gone.png").write_bytes(b"x")
    (repo / "docs" / "img" / "gone.png.json").write_text(json.dumps(d))
    rc, text = run(repo)
    assert "STALE: docs/img/dirty.png" in text and "uncommitted" in text
    assert "STALE: docs/img/gone.png" in text and "not in this history" in text


def test_uncommitted_changes_elsewhere_keep_it_current(repo):
    (repo / "pkg" / "b.py").write_text("B = 3\n")          # not committed, not measured
    figure(repo, "f.png", ["pkg/a.py"])
    d = json.loads((repo / "docs" / "img" / "f.png.json").read_text())
    assert d["uncommitted_diff"] and d["uncommitted_measured"] == []
    rc, text = run(repo)
    assert "current: docs/img/f.png" in text


def table(repo, doc, name, body, measures):
    """A table block written into ``doc`` with its sidecar, from the current commit."""
    return provenance.write_block(repo / doc, name, body, measures,
                                  argv=["benchmarks/bench_x.py", "--table"], root=repo)


def test_table_block_of_a_changed_module_is_stale_and_a_remade_one_current(repo):
    (repo / "docs" / "t.md").write_text("# T\n\nText before.\n")
    side = table(repo, "docs/t.md", "bench_t", "| a |\n|---|\n| 1 |", ["pkg/a.py"])
    assert side == repo / "docs" / "tables" / "bench_t.json"
    text = (repo / "docs" / "t.md").read_text()
    assert "Text before." in text and "<!-- bench_t -->\n| a |" in text
    d = json.loads(side.read_text())
    assert d["doc"] == "docs/t.md" and d["block"] == "bench_t"
    assert d["command"] == "python benchmarks/bench_x.py --table"
    commit(repo, "table at the first code")
    rc, text = run(repo)
    assert rc == 0 and "current: table docs/t.md#bench_t" in text
    (repo / "pkg" / "a.py").write_text("A = 2\n")
    commit(repo, "change a")
    rc, text = run(repo)
    assert rc == 1 and "STALE: table docs/t.md#bench_t" in text and "change a" in text
    table(repo, "docs/t.md", "bench_t", "| a |\n|---|\n| 2 |", ["pkg/a.py"])  # re-made
    commit(repo, "table at the new code")
    body = (repo / "docs" / "t.md").read_text()
    assert body.count("<!-- bench_t -->") == 1 and "| 2 |" in body and "| 1 |" not in body
    rc, text = run(repo)
    assert rc == 0 and "current: table docs/t.md#bench_t" in text


def test_a_table_edited_by_hand_is_stale(repo):
    (repo / "docs" / "t.md").write_text("# T\n")
    table(repo, "docs/t.md", "bench_t", "| a |\n|---|\n| 1 |", ["pkg/a.py"])
    commit(repo, "table")
    p = repo / "docs" / "t.md"
    p.write_text(p.read_text().replace("| 1 |", "| 1.5 |"))
    commit(repo, "edit a number by hand")
    rc, text = run(repo)
    assert rc == 1 and "STALE: table docs/t.md#bench_t" in text and "edited" in text


def test_a_marker_quoted_inside_a_line_is_not_a_block(repo):
    (repo / "docs" / "t.md").write_text("A block is `<!-- name -->…<!-- /name -->` in a doc.\n")
    commit(repo, "doc quoting the markers")
    rc, text = run(repo)
    assert rc == 0 and "name" not in text


def test_a_table_without_sidecar_fails_unless_listed_as_untracked(repo):
    (repo / "docs" / "t.md").write_text("<!-- bench_old -->\n| a |\n<!-- /bench_old -->\n")
    commit(repo, "bare table")
    rc, text = run(repo)
    assert rc == 1 and "NO PROVENANCE: table docs/t.md#bench_old" in text
    (repo / "docs" / "tables").mkdir()
    (repo / "docs" / "tables" / "UNTRACKED").write_text(
        "# old tables\nbench_old python benchmarks/bench_old.py --doc docs/t.md\n")
    commit(repo, "list it")
    rc, text = run(repo)
    assert rc == 0 and "untracked table: docs/t.md#bench_old" in text


def test_a_table_sidecar_of_another_document_or_dirty_tree_is_stale(repo):
    (repo / "docs" / "t.md").write_text("# T\n")
    (repo / "pkg" / "a.py").write_text("A = 5\n")                 # not committed
    table(repo, "docs/t.md", "bench_t", "| a |", ["pkg/a.py"])
    rc, text = run(repo)
    assert rc == 1 and "uncommitted" in text
    git(repo, "checkout", "pkg/a.py")
    side = repo / "docs" / "tables" / "bench_t.json"
    d = json.loads(side.read_text())
    d.update(uncommitted_diff="", uncommitted_measured=[], doc="docs/other.md")
    side.write_text(json.dumps(d))
    rc, text = run(repo)
    assert rc == 1 and "not docs/t.md" in text
