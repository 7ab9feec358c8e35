"""The demos as literate front ends (read, not run): each uses only the package's public names,
and a demo whose figure is a bundled scene runs that scene through ``fem_morph.scenes``."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMOS = sorted((ROOT / "demos").glob("*.py"))

#: demo → the bundled scenes it loads and runs (the others call the library for figures no
#: single scene computes: multi-panel ODE figures, the paraboloid director inverse, the
#: projector movie of both stages)
SCENE_DEMOS = {
    "quickstart.py": {"quickstart_cone"},
    "cone.py": {"cone_activation"},
    "channel.py": {"channel"},
    "fig2a_flat_targets.py": {"fig2a_spiral", "fig2a_ellipse"},
    "fig2b_spherical.py": {"fig2b_sphere_defect", "fig2b_sphere_smooth"},
    "fig2c_hyperbolic.py": {"fig2c_hyperbolic"},
    "fig4b_paraboloids.py": {"fig4b_uniform", "fig4b_patterned"},
    "twister_family.py": {"twister_family"},
    "twister_extras.py": {"twister_six_lobes"},
    "fig7_channel_family.py": {"fig7_channel_family"},
    "shape_twister.py": {"shape_twister"},
}


def _private_uses(tree):
    """Names starting with one underscore taken from fem_morph: imported or as attributes of
    an imported fem_morph module."""
    modules, bad = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("fem_morph"):
            for a in node.names:
                modules.add(a.asname or a.name)
                if a.name.startswith("_"):
                    bad.append(a.name)
            if any(part.startswith("_") for part in node.module.split(".")):
                bad.append(node.module)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("fem_morph"):
                    modules.add((a.asname or a.name).split(".")[0])
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in modules and node.attr.startswith("_")
                and not node.attr.startswith("__")):
            bad.append(f"{node.value.id}.{node.attr}")
    return bad


@pytest.mark.parametrize("path", DEMOS, ids=lambda p: p.name)
def test_demo_uses_only_public_names(path):
    assert _private_uses(ast.parse(path.read_text())) == []


def test_private_uses_are_found():
    tree = ast.parse("from fem_morph import analysis, revolution as rv\n"
                     "from fem_morph.scenes.chains import _inverse_outputs\n"
                     "analysis._all(1)\nrv._parab_q(1)\n")
    assert sorted(_private_uses(tree)) == ["_inverse_outputs", "analysis._all", "rv._parab_q"]


@pytest.mark.parametrize("demo", sorted(SCENE_DEMOS))
def test_demo_runs_its_bundled_scenes(demo):
    from fem_morph import scenes

    text = (ROOT / "demos" / demo).read_text()
    bundled = scenes.bundled()
    for name in SCENE_DEMOS[demo]:
        assert name in bundled
        assert f'"{name}"' in text, f"{demo} does not load {name}"
        assert f"demos/{demo}" in bundled[name].read_text(), f"{name}.toml does not name {demo}"
    assert "scenes.run(" in text and "scenes.load(scenes.find(" in text


@pytest.mark.parametrize("path", DEMOS, ids=lambda p: p.name)
def test_demo_is_a_literate_script(path):
    """jupytext light: a markdown title cell first, a line naming the figure's physics."""
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# # "), "the first line is the title cell"
    assert any("Sec" in line or "Fig" in line for line in lines[:5])
