"""Scenes (validation, building only what is needed, bundled scenes) and a user's own data
(STL/OBJ readers, surface checks, field files, grid sampling)."""
import json
import math
import struct
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from fem_morph import analysis, cli, scenes, userdata
from fem_morph.scenes import build as scene_build, chains as scene_chains, store as scene_store

SMALL = """
[output]
png = false
xdmf = false
lambda_grid = 30
"""


def write_scene(folder, text, name="scene.toml"):
    p = Path(folder) / name
    p.write_text(textwrap.dedent(text))
    return p


def square_mesh(n=3):
    """A flat n×n grid of the unit square in 3D, consistently oriented (counter-clockwise)."""
    xs = np.linspace(0, 1, n + 1)
    P = np.array([[x, y, 0.0] for y in xs for x in xs])
    T = []
    for j in range(n):
        for i in range(n):
            a, b = j * (n + 1) + i, j * (n + 1) + i + 1
            c, d = a + n + 1, b + n + 1
            T += [[a, b, d], [a, d, c]]
    return P, np.array(T)


def write_stl_ascii(path, P, T):
    lines = ["solid test"]
    for t in T:
        lines += ["facet normal 0 0 1", "outer loop"] + \
            [f"vertex {P[i][0]} {P[i][1]} {P[i][2]}" for i in t] + ["endloop", "endfacet"]
    Path(path).write_text("\n".join(lines + ["endsolid test"]) + "\n")


def write_stl_binary(path, P, T):
    with open(path, "wb") as f:
        f.write(b"binary".ljust(80, b"\0") + struct.pack("<I", len(T)))
        for t in T:
            f.write(struct.pack("<12fH", 0, 0, 1, *np.asarray(P[t], float).ravel(), 0))


def write_obj(path, P, T):
    # faces in the v/vt form (a texture coordinate per corner): VTK's reader then gives each
    # corner its own point, which the reader merges back
    Path(path).write_text("# test\n" + "".join(f"v {p[0]} {p[1]} {p[2]}\n" for p in P)
                          + "vt 0 0\n"
                          + "".join(f"f {t[0] + 1}/1 {t[1] + 1}/1 {t[2] + 1}/1\n" for t in T))


# ----------------------------------------------------------------------------- validation
BAD_SCENES = [
    ("colour = 'red'\n", ["unknown key 'colour'", "allowed:", "solve"]),
    ("[material]\nnuu = 0.5\n", ["[material]", "unknown key 'nuu'", "did you mean 'nu'",
                                 "Lambda"]),
    ("[material]\nnu = 'half'\n", ["[material] nu must be a number", "'half'"]),
    ("[domain]\nn_triangles = 1000.5\n", ["[domain] n_triangles must be an integer"]),
    ("solve = ['inverse']\n[target]\nkind = 'cylinder'\n",
     ["[target] kind 'cylinder' is not known", "cone", "twister", "file"]),
    ("solve = ['inverse']\n[target]\nkind = 'file'\nfile = 'nowhere.stl'\n",
     ["[target] file", "'nowhere.stl' not found"]),
    ("solve = ['inverse']\n[target]\nkind = 'file'\nfile = 'scene.toml'\n",
     ["unsupported format '.toml'", ".msh, .stl, .obj"]),
    ("solve = ['inverse']\n[target]\nkind = 'cone'\nparams = {tau = 0.5}\n",
     ["params for kind 'cone'", "unknown key 'tau'", "radius"]),
    ("solve = ['inverse']\n[target]\nkind = 'cone'\n[director]\nname = 'spiral'\n",
     ["[director] name 'spiral' is not known", "azimuthal", "log_spiral"]),
    ("solve = ['inverse']\n[target]\nkind = 'cone'\n[director]\nname = 'cosine'\n"
     "params = {k = 1}\n", ["params for 'cosine'", "unknown key 'k'", "b, c"]),
    ("solve = ['inverse']\n[target]\nkind = 'cone'\n[director]\nname = 'file'\n"
     "file = 'psi.csv'\n", ["[director] file", "'psi.csv' not found"]),
    ("solve = ['activate', 'inverse']\n", ["not a supported chain", "['inverse', 'activate']"]),
    ("solve = ['inverse', 'bake']\n", ["solve step 'bake' is not known", "relax"]),
    ("solve = ['inverse']\n[target]\nkind = 'cone'\n[family]\nparameter = 'a'\nvalues = [0.1]\n",
     ["[family] parameter 'a' is not a family of target 'cone'", "twister: tau"]),
    ("solve = ['revolution']\n", ["needs a [family]"]),
    ("solve = ['inverse']\n", ["needs a [target]", "cone"]),
    ("solve = ['activate']\n[activate]\nlam = 'file'\n", ["lam = 'file' needs lam_file"]),
    ("solve = ['activate']\n[activate]\nlam = 'ramp'\n", ["[activate] lam 'ramp' is not known",
                                                           "Lambda, inverse, file"]),
    ("solve = ['activate']\n[activate]\ncoarse = 'fine'\n", ["[activate] coarse 'fine' is not "
                                                             "known", "auto, none"]),
    ("solve = ['activate']\n[activate]\nthickness_path = 0.001\n",
     ["[activate] thickness_path must be"]),
    ("solve = ['activate']\n[output]\npositions = 'vtk'\n", ["[output] positions 'vtk'",
                                                              "npz, csv, none"]),
    ("solve = ['inverse']\n[target]\nkind = 'cone'\n[inverse]\nmethod = 'bfgs'\n",
     ["[inverse] method 'bfgs' is not known", "lm", "tao"]),
    ("solve = ['activate']\n[domain]\nrim = 0.9\n",
     ["[domain] rim", "needs a design director", "paraboloid, sphere_defect, sphere_smooth"]),
    ("solve = ['activate']\n[director]\nname = 'paraboloid'\n[domain]\nrim = 1.5\n",
     ["[domain] rim must be in (0, 1]"]),
    ("solve = ['activate']\n[domain]\nshape = 'pill'\nmesh_in_metric = true\n",
     ["mesh_in_metric are for shape = 'disk'", "'pill'"]),
    ("solve = ['activate']\n[director]\nname = 'sphere_defect'\nparams = {a = 1}\n",
     ["params for 'sphere_defect'", "unknown key 'a'", "allowed: R"]),
    ("solve = ['activate']\n[activate]\nlam = 'hyperbolic'\nK = 1.0\n",
     ["[activate] K must be < 0"]),
    ("solve = ['activate']\n[activate]\nlam = 'hyperbolic'\nK = -5.0\n",
     ["K = -5: λ = 4/(4 − |K| r²) is defined for r < 2/√|K| = 0.8944", "reaches r = 1",
      "need |K| < 4"]),
    ("solve = ['activate']\n[activate]\nlam = 'revolution'\n",
     ["lam = 'revolution'", "needs [director] name = 'paraboloid'", "'azimuthal'"]),
    ("solve = ['activate']\n[director]\nname = 'paraboloid'\n[activate]\nlam = 'revolution'\n"
     "[revolution]\nprotocol = 'annulus'\n",
     ["protocol (for lam = 'revolution') 'annulus' is not known", "centre, anchor, piecewise"]),
    ("solve = ['activate']\n[activate]\nt_values = [0.5, 0.25, 1.0]\n",
     ["t_values must increase within (0, 1]"]),
    ("solve = ['activate']\n[activate]\nt_values = [0.5]\n", ["t_values must end at 1"]),
    ("solve = ['inverse']\n[target]\nkind = 'cone'\n[activate]\nsheet = 'domain'\n",
     ["sheet = 'domain'", "needs solve = ['inverse', 'activate']"]),
    ("solve = ['activate']\n[activate]\nstart = 'base'\n",
     ["start = 'base'", "for chains after an inverse solve"]),
    ("solve = ['inverse']\n[target]\nkind = 'bent_channel'\n[director]\nname = 'cosine'\n"
     "[activate]\nthickness = 0.0\n", ["[activate] thickness must be > 0"]),
    ("solve = ['activate']\n[activate]\npath_thickness = 0.005\n",
     ["path_thickness (0.005) must exceed the thickness (0.01)"]),
    ("solve = ['activate']\n[activate]\nbranches = 3\n", ["[activate] branches '3' is not "
                                                           "known", "0, 1, 2"]),
    ("solve = ['activate']\n[activate]\npath_thickness = 0.03\nthickness_path = 'none'\n",
     ["path_thickness must be > 0", "needs thickness_path = 'auto'"]),
    ("solve = ['inverse', 'relax', 'activate']\n[target]\nkind = 'cone'\n[activate]\n"
     "lam = 'Lambda'\n", ["activates the inverse's λ", "lam = 'inverse'", "got 'Lambda'"]),
    ("solve = ['activate']\n[activate]\nlam = 'inverse'\n",
     ["lam = 'inverse' needs solve = ['inverse', 'activate']"]),
    ("solve = ['inverse']\n[target]\nkind = 'bent_channel'\n[director]\n"
     "name = 'sphere_smooth'\n", ["kind = 'bent_channel' activates the scene's [director]",
                                  "got 'sphere_smooth'"]),
    ("solve = ['relax']\n[target]\nkind = 'file'\nfile = 'm.stl'\n",
     ["solve = ['relax'] needs an analytic [target]", "['inverse', 'relax', 'activate']"]),
    ("solve = ['inverse', 'activate']\n[target]\nkind = 'twister'\n[inverse]\nshape = 'curvature'\n[activate]\nthickness = 0.01\n",
     ["[inverse] shape 'curvature' is not known", "bbar, lam"]),
    ("solve = ['inverse', 'activate']\n[target]\nkind = 'twister'\n[inverse]\nshape = 'bbar'\n",
     ["[inverse] shape = 'bbar'", "give [activate] thickness"]),
    ("solve = ['inverse']\n[target]\nkind = 'twister'\n[inverse]\nshape = 'bbar'\n"
     "[activate]\nthickness = 0.01\n",
     ["[inverse] shape = 'bbar'", "needs solve = ['inverse', 'activate']", "got ['inverse']"]),
    ("solve = ['inverse', 'relax', 'activate']\n[target]\nkind = 'twister'\n[inverse]\n"
     "shape = 'bbar'\n[activate]\nthickness = 0.01\n",
     ["[inverse] shape = 'bbar'", "needs solve = ['inverse', 'activate']"]),
    ("solve = ['inverse', 'activate']\n[target]\nkind = 'twister'\n[inverse]\nshape = 'bbar'\nunknown = 'director'\n[activate]\nthickness = 0.01\n",
     ["[inverse] shape = 'bbar'", "needs [inverse] unknown = 'lam'", "got 'director'"]),
    ("solve = ['inverse', 'activate']\n[target]\nkind = 'twister'\n[inverse]\nshape = 'bbar'\n[activate]\nthickness = 0.01\nstart = 'base'\n",
     ["[inverse] shape = 'bbar'", "[activate] start = 'flat' and sheet = 'inverse'"]),
    ("solve = ['inverse', 'activate']\n[target]\nkind = 'twister'\n[inverse]\nshape = 'lam'\n[activate]\nthickness = -0.01\n",
     ["[activate] thickness must be > 0"]),
    ("material = 3\n", ["[material] must be a table"]),
    ("solve = ['inverse'\n", ["not valid TOML"]),
]


@pytest.mark.parametrize("text,expected", BAD_SCENES, ids=[t[1][0][:40] for t in BAD_SCENES])
def test_bad_scene_message(tmp_path, text, expected):
    P, T = square_mesh(2)
    write_stl_ascii(tmp_path / "m.stl", P, T)  # an existing mesh file, for the relax case
    p = write_scene(tmp_path, text)
    with pytest.raises(scenes.SceneError) as e:
        scenes.load(p)
    for s in expected:
        assert s in str(e.value), f"{s!r} not in message: {e.value}"


def test_missing_scene_file(tmp_path):
    with pytest.raises(scenes.SceneError, match="scene file not found"):
        scenes.load(tmp_path / "none.toml")


def test_override_and_defaults(tmp_path):
    p = write_scene(tmp_path, "solve = ['inverse']\n[target]\nkind = 'cone'\n")
    s = scenes.load(p, ["domain.n_triangles=500", "material.Lambda=0.9", "director.name=radial"])
    assert (s.domain.n_triangles, s.material.Lambda, s.director.name) == (500, 0.9, "radial")
    assert s.material.nu == 0.5 and s.inverse.pin is False and s.family is None
    with pytest.raises(scenes.SceneError, match="unknown key 'n_tri'"):
        scenes.load(p, ["domain.n_tri=5"])


def test_earlier_step_keys_are_read_as_step(tmp_path):
    """[activate] dt/dt_min/dt_max and [family] dt, the earlier names of the path steps, load
    as step/step_min/step_max (in the file and in an override); both names at once refused."""
    p = write_scene(tmp_path, "solve = ['inverse', 'activate']\n[target]\nkind = 'cone'\n"
                    "[family]\nparameter = 'tau'\nvalues = [0.0, 0.5]\ndt = 0.125\n"
                    "[activate]\ndt = 0.1\ndt_min = 0.01\n")
    s = scenes.load(p, ["activate.dt_max=0.2"])
    assert (s.activate.step, s.activate.step_min, s.activate.step_max) == (0.1, 0.01, 0.2)
    assert s.family.step == 0.125
    assert scenes.load(p, ["activate.step=0.3"]).activate.step == 0.3
    both = write_scene(tmp_path, "solve = ['relax']\n[target]\nkind = 'cone'\n"
                       "[activate]\ndt = 0.1\nstep = 0.2\n", name="both.toml")
    with pytest.raises(scenes.SceneError, match="both 'dt' and 'step'"):
        scenes.load(both)


#: demos that no scene can run yet, with the reason (each is a gap of the scene schema)
LIBRARY_ONLY_DEMOS = {}


def test_bundled_scenes_one_per_figure():
    """Every demo (one per figure of the paper) has a bundled scene that names it, but for the
    demos of LIBRARY_ONLY_DEMOS, which must not have one (the list shrinks as scenes grow)."""
    b = scenes.bundled()
    for name, path in b.items():
        s = scenes.load(path)
        assert s.name == name and s.description
    demos = sorted(p.name for p in (Path(__file__).parents[1] / "demos").glob("*.py"))
    assert len(demos) >= 12
    text = {name: path.read_text() for name, path in b.items()}
    for d in demos:
        named = any(f"demos/{d}" in t for t in text.values())
        assert named != (d in LIBRARY_ONLY_DEMOS), f"bundled scene for {d}: {named}"


def test_shape_key_levers_and_fingerprint(tmp_path):
    """[inverse] shape takes the library's levers; unset, it is left out of the resolved scene
    (a scene without the key keeps the fingerprint it had before the key existed); set, it
    is part of it."""
    from fem_morph import inverse

    assert scenes.SHAPE_LEVERS == inverse.LEVERS
    text = ("solve = ['inverse', 'activate']\n[target]\nkind = 'twister'\n"
            "[activate]\nthickness = 0.01\n")
    p = write_scene(tmp_path, text)
    plain = scenes.resolved(scenes.load(p))
    assert "shape" not in plain["scene"]["inverse"]
    assert scenes.resolved(scenes.load(p, ['inverse.shape=""'])) == plain
    for lever in inverse.LEVERS:
        r = scenes.resolved(scenes.load(p, [f"inverse.shape={lever}"]))
        assert r["scene"]["inverse"]["shape"] == lever
        assert scenes.fingerprint(r) != scenes.fingerprint(plain)
    chain = scenes.chain_description(scenes.load(p, ["inverse.shape=bbar"]))
    assert any("activate: the shape design 'bbar'" in x and "t = 0.01" in x for x in chain)
    with pytest.raises(scenes.SceneError, match="give \\[activate\\] thickness"):
        scenes.load(write_scene(tmp_path, text.replace("[activate]\nthickness = 0.01\n", ""),
                                "no_t.toml"), ["inverse.shape=bbar"])


def test_shape_lever_and_the_scene_values_reach_solve_shape(tmp_path, monkeypatch):
    """The scene's [inverse] shape, [activate] thickness, [material] ν and Γ, and its inverse
    result (as the metric design, ``start``) reach inverse.solve_shape (stopped there by the
    stand-in; the run is recorded as failed in the step that ran it)."""
    from fem_morph import inverse

    seen = {}

    class Stop(Exception):
        pass

    def solve_shape(target, director, nu, thickness, **kw):
        seen.update(kw, nu=nu, thickness=thickness)
        raise Stop("stopped in solve_shape")

    monkeypatch.setattr(inverse, "solve_shape", solve_shape)
    p = write_scene(tmp_path, """
        solve = ["inverse", "activate"]
        [material]
        Gamma = 0.004
        [target]
        kind = "cone"
        [domain]
        n_triangles = 300
        [inverse]
        shape = "lam"
        [activate]
        thickness = 0.02
    """ + SMALL)
    with pytest.raises(Stop):
        scenes.run(scenes.load(p), tmp_path / "a", MPI.COMM_SELF, verbosity=0)
    assert seen["lever"] == "lam" and seen["thickness"] == 0.02 and seen["nu"] == 0.5
    assert seen["Gamma"] == 0.004 and isinstance(seen["start"], inverse.InverseResult)
    d = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert d["status"] == "failed"


# ----------------------------------------------------------------------------- building
def test_inverse_builds_only_what_it_needs(tmp_path):
    """No pin form unless pinned, no shell in an inverse scene, the mesh size asked for."""
    p = write_scene(tmp_path, """
        solve = ["inverse"]
        [target]
        kind = "cone"
        [domain]
        n_triangles = 400
    """ + SMALL)
    out = scenes.run(scenes.load(p), tmp_path / "a", MPI.COMM_SELF, verbosity=0)
    assert out["built"]["pin_form"] is False and "shell" not in out["built"]
    assert abs(out["built"]["target_cells"] / 400 - 1) < 0.15
    assert out["converged"] is True
    lam = out["results"]["inverse"]["stats"]
    assert 0.8 < lam["lam_min"] < 0.86 and lam["frac_ws_lt_1e-2"] > 0.95
    pinned = scenes.run(scenes.load(p, ["inverse.pin=true", "domain.h=0.07"]), tmp_path / "b",
                        MPI.COMM_SELF, verbosity=0)
    assert pinned["built"]["pin_form"] is True
    assert pinned["built"]["target_cells"] != out["built"]["target_cells"]  # h was used
    assert pinned["converged"] is True  # the boundary reached the pin curve (tol 1e-3)
    assert pinned["results"]["inverse"]["stats"]["pin_distance_max"] < 1e-3


def test_revolution_builds_no_finite_elements(tmp_path):
    b = scenes.bundled()["paraboloid_family"]
    out = scenes.run(scenes.load(b, ["family.values=[0.0, 1.0]", "revolution.n_r=60",
                                     "output.lambda_grid=40", "output.png=false"]),
                     tmp_path, MPI.COMM_SELF, verbosity=0)
    assert out["built"]["finite_elements"] is False and "target_cells" not in out["built"]
    m = {d["member"]: d for d in out["results"]["family"]}
    assert m[1.0]["lam_min"] == pytest.approx(0.8, abs=1e-6)   # τ = a: uniform Λ
    assert m[0.0]["lam_max"] == pytest.approx(1.0, abs=1e-6)   # τ = 0: flat, λ = 1
    grid = np.genfromtxt(tmp_path / "members/tau=1.0/lambda_grid.csv", delimiter=",",
                         skip_header=1)
    r = np.hypot(grid[:, 0], grid[:, 1]) / out["built"]["r_max"]
    assert np.all(np.isfinite(grid[r < 1 - 1e-9, 2])) and np.all(np.isnan(grid[r > 1 + 1e-9, 2]))
    assert np.sum(r > 1 + 1e-9) > 0.1 * len(r)


# The bundled inverse scenes at test sizes (300-1 200 cells): converged minima that are not
# solutions (measured: W_s < 0.01 in 97.7 % of the cells for the 300-cell cone and twisters,
# 80 % for the 800-cell twister at τ = 1 of the cookie cutter, 88.6 % for the 1 200-cell
# pinned channel at τ = 1), so they exit 4.
NOT_SOLVED_SMALL = {"quickstart_cone", "twister_family", "fig7_channel_family",
                    "twister_cookie_cutter", "fig7_projector"}


def test_member_folders_keep_exact_values(tmp_path):
    """Distinct member values get distinct folders (the value written exactly: 0.9 and
    0.90001 were one folder, ``tau=+0.9000``), each recording its exact parameters."""
    b = scenes.bundled()["paraboloid_family"]
    out = scenes.run(scenes.load(b, ["family.values=[0.9, 0.90001]", "revolution.n_r=40",
                                     "output.lambda_grid=0", "output.png=false"]),
                     tmp_path / "r", MPI.COMM_SELF, verbosity=0)
    assert sorted(p.name for p in (tmp_path / "r/members").iterdir()) == ["tau=0.9",
                                                                          "tau=0.90001"]
    fam = out["results"]["family"]
    assert [m["parameters"] for m in fam] == [{"tau": 0.9}, {"tau": 0.90001}]
    assert fam[0]["fingerprint"] != fam[1]["fingerprint"]


# every bundled (figure) scene at a small size, through the CLI entry point
SMALL_SETS = {
    "quickstart_cone": ["domain.n_triangles=300"],
    "twister_family": ["domain.n_triangles=300", "family.values=[0.0, 0.25]"],
    "paraboloid_family": ["family.values=[0.0, 0.6, 1.0]", "revolution.n_r=50"],
    "curved_to_curved": ["family.values=[0.5, 1.0]", "revolution.n_r=50"],
    "cone_activation": ["domain.n_triangles=300", "activate.thickness=0.05"],
    "channel": ["domain.n_triangles=400", "activate.thickness=0.05"],
    "fig2a_ellipse": ["domain.n_triangles=400", "activate.thickness=0.05"],
    "fig2a_spiral": ["domain.n_triangles=400", "activate.thickness=0.05"],
    "fig2b_sphere_defect": ["domain.n_triangles=800"],
    "fig2b_sphere_smooth": ["domain.n_triangles=800"],
    "fig2c_hyperbolic": ["domain.n_triangles=700"],
    "fig4b_uniform": ["domain.n_triangles=700"],
    "fig4b_patterned": ["domain.n_triangles=700"],
    "twister_six_lobes": ["domain.n_triangles=700"],
    # (Fig 7's channel at 600 cells ends at a saddle of the Koiter shell, 4 negative
    # directions on ~10 nodes: under-resolved ribs; at 1 200 cells and above it is a minimum)
    "fig7_channel_family": ["domain.n_triangles=1200", "family.values=[0.0, 1.0]"],
    "twister_cookie_cutter": ["domain.n_triangles=800", "family.values=[0.0, 1.0]"],
    "fig7_projector": ["domain.n_triangles=1200", "family.values=[0.0, 1.0]",
                       "output.projector=40"],
    "director_cone": ["domain.n_triangles=1500"],
    "shape_twister": ["domain.n_triangles=1500", "family.values=[0.0, 0.75]"]}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """name → (exit status, run folder) of the bundled scene at its SMALL_SETS size, run once
    per test module."""
    runs = {}

    def run(name):
        if name not in runs:
            out = tmp_path_factory.mktemp("bundled") / name
            args = ["run", name, "--out", str(out), "-q", "--set", "output.png=false",
                    "--set", "output.lambda_grid=20"]
            for s in SMALL_SETS[name]:
                args += ["--set", s]
            runs[name] = (cli.main(args), out)
        return runs[name]

    return run


def _results(out, key):
    return json.loads((out / "summary.json").read_text())["results"][key]


def test_every_bundled_scene_is_run_small():
    # (cone_angle_family: test_forward_family_cone_angles_and_resume runs it)
    assert set(SMALL_SETS) | {"cone_angle_family"} == set(scenes.bundled()), \
        set(scenes.bundled()) ^ set(SMALL_SETS)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SMALL_SETS))
def test_bundled_scene_runs_small(small_run, name):
    """The scene runs and finishes; at these sizes some inverse results are not solutions
    (exit 4: W_s ≥ 0.01 in more than 1 % of the cells; measured: NOT_SOLVED_SMALL), the others
    exit 0; the figure's own checks follow in the tests below."""
    status, out = small_run(name)
    d = json.loads((out / "summary.json").read_text())
    assert d["converged"] is True and d["status"] == "finished", (name, d.get("warnings"))
    assert (d["solved"] is False) == (status == 4), name
    assert status == (4 if name in NOT_SOLVED_SMALL else 0), (name, status)


@pytest.mark.slow
def test_bundled_cone_activation_angle(small_run):
    # 300 cells at t = 0.05: measured 0.53° from arcsin Λ^(1+ν) (the thickness offset of a
    # thick coarse sheet); bound 1°
    act = _results(small_run("cone_activation")[1], "activate")
    assert abs(act["cone_angle_deg"] - act["cone_angle_theory_deg"]) < 1.0


@pytest.mark.slow
def test_bundled_fig2a_both_designs_end_flat(small_run):
    """Fig 2a: the uniform-director ellipse (1/Λ × Λ^ν) and the log-spiral disk both end as
    the flat unit disk (coarse mesh, t = 0.05: measured heights ≤ 0.011, rim radius 1.004); on
    the way the spiral rises into cones (measured peak height 0.176; an ideal cone at λ = 0.9
    has 0.172) while the ellipse stays flat (≤ 0.019, the start perturbation). Tolerances:
    flat < 0.05, rim within 0.02 of 1, peak > 0.08."""
    heights = {}
    for name in ("fig2a_ellipse", "fig2a_spiral"):
        z = np.load(small_run(name)[1] / "positions.npz")
        assert z["t"][-1] == pytest.approx(1.0)
        final = z["positions"][-1] - z["positions"][-1].mean(axis=0)
        assert np.ptp(final[:, 2]) < 0.05, name
        assert abs(np.hypot(final[:, 0], final[:, 1]).max() - 1) < 0.02, name
        heights[name] = max(np.ptp(P[:, 2]) for P in z["positions"])
    assert heights["fig2a_spiral"] > 0.08 and heights["fig2a_ellipse"] < 0.05, heights


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig2b_sphere_defect", "fig2b_sphere_smooth"])
def test_bundled_fig2b_spheres(small_run, name):
    """Fig 2b: both designs are caps of the unit sphere at Λ. The fit's error is mesh error
    (O(h²)); 5 % still catches the hinge lengths measured flat instead of in ā, which made the
    smooth sphere 8 % too large."""
    fit = _results(small_run(name)[1], "activate")["sphere_fit"]
    assert abs(fit["relative_error"]) < 0.05 and fit["rms"] < 0.01, (name, fit)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig4b_uniform", "fig4b_patterned"])
def test_bundled_fig4b_paraboloids(small_run, name):
    """Fig 4b: uniform λ = Λ and the patterned path both end at the design z = ρ²/2 (measured
    a = 0.989 and 0.990 at 700 cells; 3 %: coarse mesh); the patterned path's λ(r, 1) = Λ."""
    fit = _results(small_run(name)[1], "activate")["paraboloid_fit"]
    assert abs(fit["relative_error"]) < 0.03, (name, fit)


@pytest.mark.slow
def test_bundled_fig4b_patterned_is_a_paraboloid_at_every_tau(small_run):
    """The patterned path λ(r, τ) (Problem II) makes z_τ = τρ²/2 at every state on the way,
    not only at τ = 1: the kept states at t = 0.25 and 0.5 fit paraboloids with a = τ
    (measured a = 0.2458, 0.4933, fit RMS 0.0025, 0.0037 at 700 cells; bound 3 % as at τ = 1,
    RMS 0.008). A uniform dial λ = 1 + t(Λ − 1), which ends on the same member, gives
    a = 0.36, 0.56 with RMS 0.015, 0.018 there."""
    z = np.load(small_run("fig4b_patterned")[1] / "positions.npz")
    for tau in (0.25, 0.5):
        k = int(np.flatnonzero(np.isclose(z["t"], tau))[0])
        fit = analysis.paraboloid_fit(z["positions"][k], MPI.COMM_SELF)
        assert abs(fit.params["a"] / tau - 1) < 0.03 and fit.rms < 0.008, (tau, fit)


@pytest.mark.slow
def test_bundled_fig2c_hyperbolic_is_far_from_flat(small_run):
    # at K = −2 the disk is far from flat (measured height 1.70: a saddle at 700 cells)
    rim = _results(small_run("fig2c_hyperbolic")[1], "activate")["rim_modes"]
    assert rim["height"] > 0.5 and rim["lobes"] >= 2, rim


@pytest.mark.slow
def test_bundled_six_lobes_relax_away(small_run):
    # Fig S2: the six-lobe target keeps its six lobes but its relaxation moves far from it
    # (measured RMS 9.9 % of the size at 700 cells, 21 % at 6k; three lobes: 1.6–2.2 %)
    rel = _results(small_run("twister_six_lobes")[1], "relax")
    assert rel["rim_modes"]["lobes"] == 6
    assert rel["distance_to_target"]["rms"] / rel["distance_to_target"]["size"] > 0.05


@pytest.mark.slow
def test_bundled_fig7_channel_family(small_run):
    """Fig 7: the boundary stays on the pill (within the solver's own pin tolerance
    max(1e-3, h_b²), h_b the longest pinned edge). The activation is spatiotemporal (start =
    "base": from the activated channel, λ dialled Λ → λ_τ), measured at 1 200 cells with the
    Koiter shell: RMS activation ↔ relaxation 1.5e-3 (τ = 0) and 1.1e-2 (τ = 1) of the size;
    with the hinge shell from flat 3.2e-2 and 4.6e-2 at 600 cells (another branch; 8.5e-2 at
    τ = 1 and 5k cells). Tolerances 1e-2 and 3e-2 separate them."""
    fam = {m["member"]: m for m in _results(small_run("fig7_channel_family")[1], "family")}
    for m in fam.values():
        st = m["stats"]
        assert st["pin_distance_max"] <= st["pin_tolerance"] and m["check"]["converged"], m["dir"]
    assert fam[0.0]["check"]["rms_activation_to_relaxation"] < 1e-2
    assert fam[1.0]["check"]["rms_activation_to_relaxation"] < 3e-2
    assert abs(fam[0.0]["stats"]["lam_min"] - 0.7) < 0.1 and abs(
        fam[0.0]["stats"]["lam_max"] - 0.7) < 0.1


@pytest.mark.slow
def test_bundled_fig7_projector_frames(small_run):
    """One frame per kept state (the t of positions.npz), 40 × 40, the sheet seen where it is
    and NaN around it; λ seen is the path's λ: at t = 0 the uniform Λ = 0.7 of the activated
    channel everywhere on the sheet (to round-off)."""
    for tau in ("0.0", "1.0"):
        member = small_run("fig7_projector")[1] / "members" / f"tau={tau}"
        pj, pos = np.load(member / "projector.npz"), np.load(member / "positions.npz")
        assert pj["frames"].shape == (len(pos["t"]), 40, 40)
        assert np.array_equal(pj["t"], pos["t"])
        seen = np.isfinite(pj["frames"])
        assert 0.2 < seen.mean() < 0.95, seen.mean()
        assert np.allclose(pj["frames"][0][seen[0]], 0.7, atol=1e-12)


@pytest.mark.slow
def test_bundled_cookie_cutter_coverage(small_run):
    """The τ = 0 disk (the cone) is covered by the cookie and activates onto its target; the
    τ = 1 member loses about half its area (measured 0.0 % and 52.2 % lost at 6k cells, 48.0 %
    covered at 1.5k) and is far from its target (6.5e-2 of the size)."""
    ck = {m["member"]: m["activate"]
          for m in _results(small_run("twister_cookie_cutter")[1], "family")}
    assert ck[0.0]["coverage"] > 0.99 and 0.35 < ck[1.0]["coverage"] < 0.6, ck
    d0 = ck[0.0]["distance_to_target"]
    assert d0["rms"] / d0["target_size"] < 1e-2


@pytest.mark.slow
def test_bundled_twister_activates_onto_its_relaxation(small_run):
    # Fig 6 rows 2–3: the twister's τ = 0 pattern activates onto its relaxation (measured RMS
    # 1.1 % of the size at 400 cells; 0.06 % at 18k)
    tw = {m["member"]: m for m in _results(small_run("twister_family")[1], "family")}
    assert tw[0.0]["check"]["rms_activation_to_relaxation"] < 0.03


@pytest.mark.slow
def test_bundled_director_cone_makes_its_target(small_run):
    """[inverse] unknown = "director" (director_cone at 1.5k cells): the director inverse at
    λ = Λ on the cone is a solution, and the flat sheet with the director it found, activated
    at Λ, lands on the cone (measured RMS 0.80 % of the target's size; 2 %: the activation's
    own mesh and thickness error at this size). The cone case itself (ψ recovered as the
    azimuthal field) is tests/test_director_inverse.py's."""
    dist = _results(small_run("director_cone")[1], "activate")["distance_to_target"]
    assert dist["rms"] / dist["target_size"] < 0.02, dist


@pytest.mark.slow
def test_bundled_shape_twister_lands_on_its_target(small_run):
    """[inverse] shape = "bbar" (shape_twister at 1.5k cells, τ = 0 and 0.75, t = 0.01, λ
    refined by the bilevel design): each member's activation from flat is on the target's side
    (its mirror image ≥ 10 % of the size away: measured 19 % and 31 %), stable, and solved:
    RMS to the target measured 1.0e-3 → 2.8e-4 (the cone) and 1.1e-2 → 7.7e-4 (τ = 0.75; the
    unrefined miss is the nematic ā's residual, docs/shape.md §6; the metric-only design of the
    same inverse lands on the mirror image, 30.6 % from the target at 1.2k cells). Bounds: the
    solved criterion 2e-3, and at τ = 0.75 the refinement's cut ≥ 5× from the state it starts
    at (the design's equilibrium next to the target; measured 13.8×, in two Gauss–Newton steps).
    design.npz is checked independently: the RMS of its aligned activation against its target
    is the summary's; b̄ is the target's second fundamental form: the cone is developable,
    det b̄ ≈ 0 (median |det b̄|/|b̄|² measured 0.022, bound 0.05; the twister's 0.27, bound
    > 0.1); λ is the refined design's (the inverse's λ range, widened by the refinement's
    largest change of log λ)."""
    status, out = small_run("shape_twister")
    fam = {m["member"]: m for m in _results(out, "family")}
    assert set(fam) == {0.0, 0.75}
    for tau in (0.0, 0.75):
        sh = fam[tau]["activate"]["shape"]
        d = sh["distance"]
        assert sh["lever"] == "bbar" and sh["converged"] and sh["stable"], (tau, sh)
        assert d["branch"] == "target" and d["mirror_rms_rel"] > 0.1, (tau, d)
        assert d["rms_rel"] < 2e-3, (tau, d)
        assert sh["solved"] == (d["rms_rel"] <= 2e-3 and fam[tau]["solved"]), (tau, sh)
        z = np.load(out / fam[tau]["dir"] / "design.npz")
        A, T = z["activated_aligned"], z["target"]
        rms = np.sqrt(np.mean(np.sum((A - T) ** 2, axis=1))) / np.ptp(T, axis=0).max()
        assert rms == pytest.approx(d["rms_rel"], rel=1e-9)
        assert len(z["lam"]) == fam[tau]["stats"]["n_cells"] == len(z["bbar"])
        ref = sh["refine"]  # λ is the refined design's: within its largest change of log λ
        assert ref["kept"] and ref["rms_rel_refined"] == d["rms_rel"], (tau, ref)
        lo, hi = fam[tau]["stats"]["lam_min"], fam[tau]["stats"]["lam_max"]
        w = np.exp(ref["max_dlog_lam"]) * (1 + 1e-12)
        assert lo / w <= z["lam"].min() <= lo * w and hi / w <= z["lam"].max() <= hi * w
        B = z["bbar"]
        gauss = np.median(np.abs(B[:, 0] * B[:, 2] - B[:, 1] ** 2)
                          / (B[:, 0] ** 2 + 2 * B[:, 1] ** 2 + B[:, 2] ** 2))
        assert gauss < 0.05 if tau == 0 else gauss > 0.1, (tau, gauss)
        assert (out / fam[tau]["dir"] / "positions.npz").exists()
    ref = fam[0.75]["activate"]["shape"]["refine"]
    assert ref["rms_rel_refined"] < ref["rms_rel_start"] / 5, ref
    assert fam[0.0]["activate"]["shape"]["solved"] is True
    steps = json.loads((out / "summary.json").read_text())["steps"]
    assert steps["shape"]["ok"] == 2 and steps["shape"]["of"] == 2, steps
    table = (out / "family_table.md").read_text()
    assert "shape design" in table and "| bbar |" in table
    shown = scenes.show(out)
    assert "shape design 'bbar' activated from flat" in shown and "step shape: 2 of 2 ok" in shown
    assert "WARNING: the shape design does not reach its target" not in shown


@pytest.mark.mpi
def test_shape_scene_same_distance_on_any_ranks(tmp_path):
    """[inverse] shape = "bbar" (refine = 0: the unrefined design) on the τ = 0.75 twister (800
    cells, t = 0.01, one target) under mpirun: the same design as serial (λ range, largest
    |b̄|: the λ-inverse's Newton tolerances, 1e-6) and each activation converged, stable, on the
    target's side. The distances are not compared: this design's activation from flat has
    several nearby equilibria and round-off picks one (measured 1.06 % and 1.14 % of the size,
    swapping between 1 and 2 ranks with the path tolerance, and once 13.4 % serial) —
    docs/shape.md §4a. (About 25 s of CPU per rank.)"""
    comm = MPI.COMM_WORLD
    folder = Path(comm.bcast(str(tmp_path), root=0))
    p = folder / "s.toml"
    if comm.rank == 0:
        write_scene(folder, 'solve = ["inverse", "activate"]\n[target]\nkind = "twister"\n'
                    'params = {tau = 0.75}\n[domain]\nn_triangles = 800\n[inverse]\n'
                    'shape = "bbar"\nrefine = 0\n[activate]\nthickness = 0.01\n[output]\n'
                    'png = false\n'
                    'xdmf = false\nlambda_grid = 0\n', "s.toml")
    comm.barrier()
    sc = scenes.load(p)
    par = scenes.run(sc, folder / "par", comm, verbosity=0)
    ser = scenes.run(sc, folder / f"ser{comm.rank}", MPI.COMM_SELF, verbosity=0)
    a, b = (r["results"]["activate"]["shape"] for r in (par, ser))
    assert a["converged"] and b["converged"] and a["stable"] and b["stable"]
    assert a["distance"]["branch"] == b["distance"]["branch"] == "target"
    assert math.isclose(a["bbar_max"], b["bbar_max"], rel_tol=1e-6)
    ia, ib = (r["results"]["inverse"] for r in (par, ser))
    for k in ("lam_min", "lam_max"):
        assert math.isclose(ia["stats"][k], ib["stats"][k], rel_tol=1e-6), k


@pytest.mark.slow
def test_forward_family_cone_angles_and_resume(tmp_path, monkeypatch):
    """A family of activations over Λ: each member's cone semi-angle against arcsin Λ^(1+ν),
    never silently off (a member more than 2° off carries a warning, also in summary.json),
    and a rerun skips the finished members."""
    b = scenes.bundled()["cone_angle_family"]
    sets = ["domain.n_triangles=800", "family.values=[0.9, 0.8, 0.7]", "output.png=false",
            "output.xdmf=false"]
    out = tmp_path / "cf"
    with pytest.raises(scenes.StopRequested):
        scenes.run(scenes.load(b, sets), out, MPI.COMM_SELF, verbosity=0, stop_after=1)
    first = (out / "members/Lambda=0.9/summary.json").stat().st_mtime_ns
    d = scenes.run(scenes.load(b, sets), out, MPI.COMM_SELF, verbosity=0)
    assert (out / "members/Lambda=0.9/summary.json").stat().st_mtime_ns == first
    assert "Lambda=0.9: finished before, skipped" in (out / "run.log").read_text()
    members = {m["member"]: m for m in d["results"]["family"]}
    assert sorted(members) == [0.7, 0.8, 0.9]
    for lam, m in members.items():
        theory = math.degrees(math.asin(lam ** 1.5))
        assert m["cone_angle_theory_deg"] == pytest.approx(theory, abs=1e-9)
        off = abs(m["cone_angle_deg"] - theory) > 2.0
        assert off == ("warnings" in m), (lam, m["cone_angle_deg"], theory)
        assert off == any(w.startswith(f"members/Lambda={lam!r}") for w in d["warnings"])
    # all three within the coarse mesh's error (docs/hard-cases.md, with the corrected cone
    # fit: 830 cells, β errors 0.1-0.2° with one path or two)
    for lam, m in members.items():
        assert abs(m["cone_angle_deg"] - math.degrees(math.asin(lam ** 1.5))) < 1.5, lam
    # a member off by more than the tolerance is warned of, in its summary and the run's: with
    # the tolerance lowered to 0.001° the Λ = 0.7 member (one path) is off
    monkeypatch.setitem(analysis.SHAPE_TOL, "cone_deg", 0.001)
    d01 = scenes.run(scenes.load(b, sets + ["activate.branches=1", "family.values=[0.7]"]),
                     tmp_path / "cf01", MPI.COMM_SELF, verbosity=0)
    assert d01["warnings"] and "off arcsin" in d01["warnings"][0]
    assert d01["warnings"][0].startswith("members/Lambda=0.7: ")
    assert "warnings" in d01["results"]["family"][0]
    table = (out / "family_table.md").read_text()
    assert table.count("| members/Lambda=") == 3 and "theory" in table


def test_finished_inverse_family_rerun_builds_nothing(tmp_path):
    """A rerun of a family whose members are all finished solves and builds nothing (Fig 7's
    would otherwise activate its channel again) and still reports every member."""
    sets = ["domain.n_triangles=300", "family.values=[0.0, 0.25]", "solve=['inverse']",
            "output.png=false", "output.xdmf=false"]
    sc = scenes.load(scenes.bundled()["twister_family"], sets)
    first = scenes.run(sc, tmp_path / "f", MPI.COMM_SELF, verbosity=0)
    again = scenes.run(sc, tmp_path / "f", MPI.COMM_SELF, verbosity=0)
    assert "target_cells" in first["built"] and "target_cells" not in again["built"]
    assert [m["member"] for m in again["results"]["family"]] == [0.0, 0.25]
    assert again["converged"] is True
    assert "every member finished before" in (tmp_path / "f/run.log").read_text()


# ----------------------------------------------------------------------------- user meshes
def test_stl_ascii_binary_obj_agree(tmp_path):
    P, T = square_mesh(3)
    write_stl_ascii(tmp_path / "a.stl", P, T)
    write_stl_binary(tmp_path / "b.stl", P, T)
    write_obj(tmp_path / "c.obj", P, T)
    for f in ("a.stl", "b.stl", "c.obj"):
        Q, S = userdata.read_surface(tmp_path / f)
        assert Q.shape == P.shape and S.shape == T.shape, f
        # same triangles up to vertex renumbering
        got = np.sort([tuple(sorted(map(tuple, np.round(Q[s], 6)))) for s in S], axis=0)
        want = np.sort([tuple(sorted(map(tuple, np.round(P[t], 6)))) for t in T], axis=0)
        assert np.array_equal(got, want), f


def test_vtu_and_vtp_read_like_obj(tmp_path):
    # written with pyvista (the VTK that the readers use), read back: the same triangles; a
    # quad cell is refused by name
    import pyvista as pv

    P, T = square_mesh(3)
    cells = np.column_stack([np.full(len(T), 3), T]).ravel()
    pv.UnstructuredGrid(cells, np.full(len(T), 5, np.uint8), P).save(tmp_path / "m.vtu")
    pv.PolyData(P, cells).save(tmp_path / "m.vtp")
    for f in ("m.vtu", "m.vtp"):
        Q, S = userdata.read_surface(tmp_path / f)
        assert np.allclose(Q, P) and np.array_equal(S, T), f
    quad = np.array([4, 0, 1, 5, 4])
    pv.UnstructuredGrid(quad, np.array([9], np.uint8), P).save(tmp_path / "q.vtu")
    with pytest.raises(userdata.UserDataError, match="cell 0 is a vtkQuad.*only triangles"):
        userdata.read_surface(tmp_path / "q.vtu")


def test_surface_checks(tmp_path):
    P, T = square_mesh(2)
    assert userdata.check_surface(P, T)["n_boundary_edges"] == 8
    flipped = T.copy()
    flipped[3] = flipped[3][::-1]
    with pytest.raises(userdata.UserDataError, match="inconsistent orientation.*triangles"):
        userdata.check_surface(P, flipped, "m")
    degenerate = np.vstack([T, [[0, 1, 2]]])  # collinear points on the bottom edge
    with pytest.raises(userdata.UserDataError, match="1 degenerate triangles"):
        userdata.check_surface(P, degenerate, "m")
    P2 = np.vstack([P, [[0.5, 0.5, 1.0]]])
    fin = np.vstack([T, [[0, 4, 9]]])  # a fin on edge (0, 4), which is already interior
    with pytest.raises(userdata.UserDataError, match=r"non-manifold edges.*\[0, 4\]"):
        userdata.check_surface(P2, fin, "m")
    write_obj(tmp_path / "flip.obj", P, flipped)
    with pytest.raises(userdata.UserDataError, match="flip.obj: inconsistent orientation"):
        userdata.read_surface(tmp_path / "flip.obj")


def test_bad_mesh_files(tmp_path):
    (tmp_path / "x.ply").write_text("ply\n")
    with pytest.raises(userdata.UserDataError, match="unsupported mesh format '.ply'.*.stl"):
        userdata.read_surface(tmp_path / "x.ply")
    with pytest.raises(userdata.UserDataError, match="mesh file not found"):
        userdata.read_surface(tmp_path / "none.stl")
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n")
    with pytest.raises(userdata.UserDataError, match=r"bad.obj:4: cannot read 'f 1 2 x'"):
        userdata.read_obj(tmp_path / "bad.obj")
    (tmp_path / "far.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    with pytest.raises(userdata.UserDataError, match="refers to vertex 7 but there are 3"):
        userdata.read_obj(tmp_path / "far.obj")
    (tmp_path / "bad.stl").write_text("hello\n")
    with pytest.raises(userdata.UserDataError, match="not an STL file"):
        userdata.read_stl(tmp_path / "bad.stl")
    (tmp_path / "short.stl").write_text("solid s\nvertex 0 0 0\nvertex 1 0 0\nendsolid\n")
    with pytest.raises(userdata.UserDataError, match="not a whole number of triangles"):
        userdata.read_stl(tmp_path / "short.stl")


def test_bad_field_files(tmp_path):
    np.savetxt(tmp_path / "five.csv", np.ones(5))
    with pytest.raises(userdata.UserDataError, match="has 5 values; the mesh has 8 cells"):
        userdata.load_cell_values(tmp_path / "five.csv", "director", 8)
    (tmp_path / "nan.csv").write_text("1\n2\nnan\n")
    with pytest.raises(userdata.UserDataError, match="1 non-finite values, first at row 2"):
        userdata.load_cell_values(tmp_path / "nan.csv", "director")
    np.save(tmp_path / "neg.npy", np.array([[0, 0, 1.0], [1, 0, -0.5], [0, 1, 1.0]]))
    with pytest.raises(userdata.UserDataError, match="λ must be > 0; got -0.5 at row 1"):
        userdata.load_point_field(tmp_path / "neg.npy", "λ", positive=True)
    np.save(tmp_path / "wide.npy", np.ones((4, 5)))
    with pytest.raises(userdata.UserDataError, match="shape \\(4, 5\\)"):
        userdata.load_cell_values(tmp_path / "wide.npy", "director")
    (tmp_path / "f.txt").write_text("1\n")
    with pytest.raises(userdata.UserDataError, match="unsupported director file format '.txt'"):
        userdata.load_cell_values(tmp_path / "f.txt", "director")


def test_bad_field_in_scene_is_reported(tmp_path):
    P, T = square_mesh(2)
    write_obj(tmp_path / "sq.obj", P, T)
    np.savetxt(tmp_path / "psi.csv", np.ones(3))
    p = write_scene(tmp_path, """
        solve = ["inverse"]
        [target]
        kind = "file"
        file = "sq.obj"
        [director]
        name = "file"
        file = "psi.csv"
    """ + SMALL)
    assert cli.main(["run", str(p), "--out", str(tmp_path / "o"), "-q"]) == 1
    with pytest.raises(userdata.UserDataError, match="psi.csv has 3 values; the mesh has 8"):
        scenes.run(scenes.load(p), tmp_path / "o2", MPI.COMM_SELF, verbosity=0)


def test_point_field_reads_lambda_grid(tmp_path):
    """A lambda_grid.csv from a run is a valid λ file: linear data is reproduced."""
    xs = np.linspace(-1, 1, 11)
    X, Y = np.meshgrid(xs, xs)
    V = np.where(np.hypot(X, Y) <= 1, 1 + 0.1 * X - 0.2 * Y, np.nan)
    scene_build.write_grid(tmp_path, xs, xs, V, "t", "lambda")
    f = userdata.load_point_field(tmp_path / "lambda_grid.csv", "λ", positive=True)
    q = np.array([[0.13, -0.27], [0.5, 0.1]])
    assert np.allclose(f(q), 1 + 0.1 * q[:, 0] - 0.2 * q[:, 1])


def test_locate_and_sample_grid():
    P, T = square_mesh(4)
    tri = P[T][:, :, :2]
    vals = np.arange(len(T), dtype=float)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.2, 1.2, (500, 2))
    idx = userdata.locate(tri, pts)
    inside = np.all((pts >= 0) & (pts <= 1), axis=1)
    assert np.array_equal(idx >= 0, inside)
    for i, p in zip(idx[inside], pts[inside]):  # the found triangle contains the point
        a, b, c = tri[i]
        M = np.column_stack([b - a, c - a])
        l1, l2 = np.linalg.solve(M, p - a)
        assert min(l1, l2, 1 - l1 - l2) > -1e-9
    xs, ys, V = userdata.sample_grid(tri, vals, 9)
    assert V.shape == (9, 9) and np.all(np.isfinite(V))
    assert V[0, 0] == vals[userdata.locate(tri, [[0.0, 0.0]])[0]]


def test_user_mesh_checked_by_simulation(tmp_path):
    """A user's STL target through inverse → relax → activate: the relaxation happens on the
    inverse's flat sheet (a mesh file has no flat reference of its own). The target is the
    Λ = 0.85 cone, an exact isometry of its azimuthal pattern, so relaxation and activation
    both stay on it up to mesh and thickness error (measured at 638 cells: relaxation ↔
    target 9.2e-4, activation ↔ relaxation 1.7e-3 of the size; tolerance 1e-2)."""
    from fem_morph import compat, targets

    tg = targets.cone(0.85, 0.5, n_triangles=600, embed_center=False, comm=MPI.COMM_SELF)
    write_stl_binary(tmp_path / "cone.stl", tg.mesh.geometry.x,
                     compat.cell_geometry_nodes(tg.mesh))
    p = write_scene(tmp_path, 'solve = ["inverse", "relax", "activate"]\n[target]\n'
                    'kind = "file"\nfile = "cone.stl"\n' + SMALL)
    d = scenes.run(scenes.load(p), tmp_path / "out", MPI.COMM_SELF, verbosity=0)
    c = d["results"]["check"]
    assert d["converged"] and c["converged"] and d["built"]["flat_mesh_from_inverse"]
    assert c["rms_relaxation_to_target"] < 1e-2 and c["rms_activation_to_relaxation"] < 1e-2
    assert "simulated: converged=True" in scenes.show(tmp_path / "out")


def test_user_mesh_pinned_onto_an_outline(tmp_path):
    """A user's STL target pinned onto a flat outline (pin_outline, a polygon): the boundary
    reaches it within the solver's tolerance and λ stays near Λ. The target is the Λ = 0.85
    cone over the unit disk, pinned onto the regular 32-gon inscribed in the unit circle
    (64-gon, measured at 638 cells: pin distance 1.4e-3 ≤ tol 1.5e-2, W_s < 0.01 in 99.2 %,
    λ in [0.76, 1.01], the extremes at the rim, where the polygon cuts the disk by up to
    1 − cos(π/64) = 1.2e-3; a 32-gon, 4.8e-3 off the circle, leaves only 93.7 % < 0.01)."""
    from fem_morph import compat, targets

    tg = targets.cone(0.85, 0.5, n_triangles=600, embed_center=False, comm=MPI.COMM_SELF)
    write_stl_binary(tmp_path / "cone.stl", tg.mesh.geometry.x,
                     compat.cell_geometry_nodes(tg.mesh))
    th = np.linspace(0, 2 * np.pi, 65)[:-1]
    np.savetxt(tmp_path / "outline.csv", np.column_stack([np.cos(th), np.sin(th)]),
               delimiter=",", header="x,y", comments="")
    p = write_scene(tmp_path, 'solve = ["inverse"]\n[target]\nkind = "file"\n'
                    'file = "cone.stl"\n[inverse]\npin = true\npin_outline = "outline.csv"\n'
                    + SMALL)
    d = scenes.run(scenes.load(p), tmp_path / "out", MPI.COMM_SELF, verbosity=0)
    st = d["results"]["inverse"]["stats"]
    assert d["converged"] and d["built"]["pin_form"] and "pin_outline" in d["built"]
    assert st["pin_distance_max"] <= st["pin_tolerance"] and st["frac_ws_lt_1e-2"] > 0.98
    lam = np.genfromtxt(tmp_path / "out/lambda_grid.csv", delimiter=",", skip_header=1)[:, 2]
    assert np.median(lam[np.isfinite(lam)]) == pytest.approx(0.85, abs=0.02)
    # what is refused, and how: no outline, an outline without pin, a bad outline, a sheet
    # with two boundaries (an annulus) pinned onto one outline
    for text, msg in (
            ('[inverse]\npin = true\n', "needs pin_outline = 'outline.csv'"),
            ('[inverse]\npin_outline = "outline.csv"\n', "pin_outline is used only with pin"),
            ('[inverse]\npin = true\npin_outline = "bad.csv"\n', "≥ 3 rows of x, y")):
        (tmp_path / "bad.csv").write_text("x,y,z\n0,0,0\n1,0,0\n0,1,0\n")
        q = write_scene(tmp_path, 'solve = ["inverse"]\n[target]\nkind = "file"\n'
                        'file = "cone.stl"\n' + text + SMALL, "q.toml")
        with pytest.raises((scenes.SceneError, userdata.UserDataError), match=msg):
            scenes.run(scenes.load(q), tmp_path / "q", MPI.COMM_SELF, verbosity=0)
    from fem_morph import meshing

    ann = targets.from_map(meshing.Annulus(0.3, 1.0), lambda X: np.column_stack(
        [X, 0 * X[:, 0]]), n_triangles=300, comm=MPI.COMM_SELF)
    write_stl_binary(tmp_path / "ann.stl", ann.mesh.geometry.x,
                     compat.cell_geometry_nodes(ann.mesh))
    q = write_scene(tmp_path, 'solve = ["inverse"]\n[target]\nkind = "file"\nfile = "ann.stl"'
                    '\n[director]\nname = "uniform"\n[inverse]\npin = true\n'
                    'pin_outline = "outline.csv"\n' + SMALL, "q.toml")
    with pytest.raises(scenes.SceneError, match="2 boundary loops"):
        scenes.run(scenes.load(q), tmp_path / "q2", MPI.COMM_SELF, verbosity=0)


@pytest.mark.mpi
def test_user_mesh_inverse_same_on_any_ranks(tmp_path):
    """A user STL (rank-0 data → distributed mesh) solves to the serial answer under MPI."""
    from fem_morph import compat, targets

    comm = MPI.COMM_WORLD
    folder = Path(comm.bcast(str(tmp_path), root=0))
    if comm.rank == 0:
        tg = targets.cone(0.85, 0.5, n_triangles=300, embed_center=False, comm=MPI.COMM_SELF)
        write_stl_binary(folder / "cone.stl", tg.mesh.geometry.x,
                         compat.cell_geometry_nodes(tg.mesh))
    comm.barrier()
    p = folder / "u.toml"
    if comm.rank == 0:
        write_scene(folder, 'solve = ["inverse"]\n[target]\nkind = "file"\nfile = "cone.stl"\n'
                    + SMALL, "u.toml")
    comm.barrier()
    sc = scenes.load(p)
    par = scenes.run(sc, folder / "par", comm, verbosity=0)
    ser = scenes.run(sc, folder / f"ser{comm.rank}", MPI.COMM_SELF, verbosity=0)
    a, b = par["results"]["inverse"]["stats"], ser["results"]["inverse"]["stats"]
    assert a["n_cells"] == b["n_cells"] and par["converged"] and ser["converged"]
    assert math.isclose(a["lam_min"], b["lam_min"], rel_tol=1e-6)
    assert math.isclose(a["lam_max"], b["lam_max"], rel_tol=1e-6)


@pytest.mark.mpi
def test_checked_family_scene_same_on_any_ranks(tmp_path):
    """The twister scene (inverse family, relaxation, activation of each pattern) gives the
    serial answer under MPI: the inverse statistics to 1e-6, the simulated distances to 1e-3
    relative (the shell's Newton iterates differ in the last digits across partitions).
    Fig 7's channel is not used here: its activation from flat is sensitive to those digits
    (600 cells: 61 vs 72 Newton iterations in the first path step, different end states;
    docs/hard-cases.md)."""
    comm = MPI.COMM_WORLD
    folder = Path(comm.bcast(str(tmp_path), root=0))
    sets = ["domain.n_triangles=400", "family.values=[0.0, 0.25]", "output.png=false",
            "output.xdmf=false", "output.lambda_grid=0", "output.positions=none"]
    sc = scenes.load(scenes.bundled()["twister_family"], sets)
    par = scenes.run(sc, folder / "par", comm, verbosity=0)
    ser = scenes.run(sc, folder / f"ser{comm.rank}", MPI.COMM_SELF, verbosity=0)
    assert par["converged"] and ser["converged"]
    for a, b in zip(par["results"]["family"], ser["results"]["family"]):
        assert a["member"] == b["member"]
        for k in ("lam_min", "lam_max", "frac_ws_lt_1e-2"):
            assert math.isclose(a["stats"][k], b["stats"][k], rel_tol=1e-6, abs_tol=1e-9), k
        for k in ("rms_activation_to_relaxation", "rms_relaxation_to_target"):
            assert math.isclose(a["check"][k], b["check"][k], rel_tol=1e-3), k


@pytest.mark.mpi
def test_saved_inverse_state_restores_exactly(tmp_path):
    """A family member's state.npz restores the solver state bit for bit on any number of
    ranks (u per node and s = log λ per cell in the mesh's input numbering): a resumed family
    continues from exactly the state an uninterrupted run had. Two uninterrupted runs under
    mpirun -n 2 are not bit-identical (measured 1e-11 at τ = 0, 800 cells: assembly order), so
    exactness under MPI is checked here, on the restored state itself."""
    comm = MPI.COMM_WORLD
    folder = Path(comm.bcast(str(tmp_path), root=0))
    p = folder / "t.toml"
    if comm.rank == 0:
        write_scene(folder, 'solve = ["inverse"]\n[target]\nkind = "twister"\n'
                    'params = {tau = 0.5}\n[domain]\nn_triangles = 200\n' + SMALL, "t.toml")
    comm.barrier()
    sc = scenes.load(p)
    ctx = scenes.RunContext(sc, folder, comm, scenes.Progress(comm, 0))
    target = scenes.build_target(sc, comm, ctx=ctx)
    prob, _ = scene_chains._make_inverse(ctx, target)
    prob.solve(scene_build.solver_options(sc.inverse))
    solved = prob.w.x.array.copy()
    scene_store.save_state(folder / "a.npz", prob, comm)
    prob.reset()                                      # another state ...
    assert not np.array_equal(prob.w.x.array, solved)
    scene_store.load_state(folder / "a.npz", prob, comm)  # ... and back, exactly
    assert np.array_equal(prob.w.x.array, solved)
    scene_store.save_state(folder / "b.npz", prob, comm)
    if comm.rank == 0:
        a, b = np.load(folder / "a.npz"), np.load(folder / "b.npz")
        assert np.array_equal(a["s"], b["s"]) and np.array_equal(a["u"], b["u"])
    if comm.size > 1:  # the file written on 2 ranks restores the same values on one
        solo = scenes.build_target(sc, MPI.COMM_SELF, ctx=ctx)
        prob1, _ = scene_chains._make_inverse(dataclasses_replace(ctx, comm=MPI.COMM_SELF), solo)
        scene_store.load_state(folder / "a.npz", prob1, MPI.COMM_SELF)
        lam1, _ = prob1.cell_values()
        lam, _ = prob.cell_values()
        o1 = np.asarray(solo.mesh.topology.original_cell_index)[: len(lam1)]
        o = np.asarray(target.mesh.topology.original_cell_index)[: len(lam)]
        by_input = np.full(int(max(o1.max(), o.max())) + 1, np.nan)
        by_input[o1] = lam1
        assert np.array_equal(by_input[o], lam)


def dataclasses_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_a_failed_alternative_is_not_a_failed_step():
    """An inverse solve's failed start or an activation's unchosen path does not make the run
    unconverged: only the steps' own flags count."""
    from fem_morph.scenes import report

    res = {"inverse": {"converged": True, "stats": {"starts": [{"converged": False}]},
                       "minimiser": {"converged": False}},
           "channel": {"converged": True, "branches": {"second": {"converged": False}}},
           "family": [{"dir": "members/tau=0.0", "converged": True,
                       "check": {"converged": True, "activate": {"converged": True}}}]}
    assert report.all_converged(res) is True
    res["family"][0]["check"]["activate"]["converged"] = False
    assert report.all_converged(res) is False
    assert report.all_converged({}) is None


def test_library_readers_solid_header_binary_stl_and_texture_obj(tmp_path):
    """A binary STL whose 80-byte header starts with "solid" (as many exporters write it)
    is read as binary; an OBJ written by VTK itself reads back as the same triangles; userdata
    does not import targets (targets.from_file imports userdata, one direction only)."""
    import ast

    import pyvista as pv

    P, T = square_mesh(3)
    with open(tmp_path / "s.stl", "wb") as f:
        f.write(b"solid exported".ljust(80, b" ") + struct.pack("<I", len(T)))
        for t in T:
            f.write(struct.pack("<12fH", 0, 0, 1, *np.asarray(P[t], float).ravel(), 0))
    cells = np.column_stack([np.full(len(T), 3), T]).ravel()
    pv.PolyData(P, cells).save(tmp_path / "v.obj")
    for f in ("s.stl", "v.obj"):
        Q, S = userdata.read_surface(tmp_path / f)
        assert Q.shape == P.shape and S.shape == T.shape, f
        got = np.sort([tuple(sorted(map(tuple, np.round(Q[s], 6)))) for s in S], axis=0)
        want = np.sort([tuple(sorted(map(tuple, np.round(P[t], 6)))) for t in T], axis=0)
        assert np.array_equal(got, want), f
    src = Path(userdata.__file__).read_text()
    imported = {a.name if isinstance(n, ast.Import) else (n.module or "") + "." + a.name
                for n in ast.walk(ast.parse(src)) if isinstance(n, (ast.Import, ast.ImportFrom))
                for a in n.names}
    assert not any(name.endswith("targets") for name in imported), imported


# ----------------------------------------------------------------------------- meshes/
MESHES = Path(__file__).resolve().parents[1] / "meshes"


@pytest.mark.parametrize("name,domain,values", [
    ("disk", "Disk()", {}),
    ("annulus", "Annulus(r_in=0.3, r_out=1.0)", {"r_in": 0.3, "r_out": 1.0}),
    ("ellipse", "Ellipse(a=0.5, b=1.0)", {"a": 0.5, "b": 1.0}),  # the rotated branch
    ("rectangle", "Rectangle(length=3.0, height=1.0)", {"L": 3.0, "H": 1.0}),
    ("pill", "Pill()", {}),
])
def test_geo_sources_mesh_like_meshing(tmp_path, name, domain, values):
    """meshes/NAME.geo, given the same parameters (set before the file's DefineConstant),
    gives the very mesh fem_morph.meshing builds: the same nodes (to 1e-9, the rounding of
    the comparison) and the same physical groups."""
    import gmsh

    from fem_morph import meshing

    dom = eval(f"meshing.{domain}")
    n = 300
    wrapper = tmp_path / f"{name}_n.geo"
    wrapper.write_text("".join(f"{k} = {v};\n" for k, v in dict(values, N=n).items())
                       + f'Include "{MESHES / (name + ".geo")}";\n')
    meshing._gmsh_init()
    gmsh.option.setNumber("General.Terminal", 0)

    def nodes_and_groups():
        _, xyz, _ = gmsh.model.mesh.getNodes()
        groups = sorted(gmsh.model.getPhysicalGroups())
        gmsh.model.remove()
        return np.sort(np.round(np.asarray(xyz).reshape(-1, 3), 9), axis=0), groups

    gmsh.onelab.clear()
    gmsh.open(str(wrapper))
    gmsh.model.mesh.generate(2)
    A, ga = nodes_and_groups()
    meshing._gmsh_mesh(dom, meshing.h_for_count(dom.area(), n), ())
    B, gb = nodes_and_groups()
    assert ga == gb
    assert A.shape == B.shape and np.allclose(A, B, atol=1e-9), (A.shape, B.shape)


def test_example_user_meshes(tmp_path):
    """meshes/examples: the scene on cone.stl solves for λ ≈ Λ = 0.85 away from the tip;
    cap.msh is the spherical cap of radius 1 (every node on the sphere)."""
    sc = scenes.load(MESHES / "examples" / "cone_stl.toml", ["output.png=false",
                                                             "output.xdmf=false"])
    d = scenes.run(sc, tmp_path / "cone", MPI.COMM_SELF, verbosity=0)
    inv = d["results"]["inverse"]
    assert inv["converged"] and inv["stats"]["frac_ws_lt_1e-2"] > 0.9
    g = np.genfromtxt(tmp_path / "cone" / "lambda_grid.csv", delimiter=",", skip_header=1)
    r = np.hypot(g[:, 0], g[:, 1])
    ring = g[(r > 0.4) & (r < 0.9) & np.isfinite(g[:, 2]), 2]
    # 289 triangles: measured 0.831-0.871 on this ring; 0.03 leaves room for the solver's
    # start choice, a wrong pattern (e.g. λ = 1 of the flat start) is 0.15 off
    assert len(ring) > 500 and np.all(np.abs(ring - 0.85) < 0.03), (ring.min(), ring.max())
    P, T = userdata.read_surface(MESHES / "examples" / "cap.msh")
    assert len(T) > 250
    assert np.allclose(np.linalg.norm(P - [0, 0, 1.0], axis=1), 1.0, atol=1e-9)


def test_scene_target_kinds_are_the_analytic_targets():
    # the schema lists the kinds without importing the numerical library; its analytic kinds
    # and their parameters must be exactly targets.ANALYTIC's (else a scene key is refused
    # or ignored)
    from fem_morph import targets
    analytic = {k: set(v) for k, v in scenes.TARGET_KINDS.items()
                if k not in ("file", "bent_channel")}
    assert analytic == {k: set(v) for k, v in targets.ANALYTIC.items()}


def test_director_inverse_scene_refuses_what_it_cannot_solve():
    with pytest.raises(scenes.SceneError, match="unknown = 'director' solves one target"):
        scenes.load(scenes.bundled()["director_cone"], ["family.values=[0.0, 1.0]"])
    with pytest.raises(scenes.SceneError, match="anisotropic"):
        scenes.load(scenes.bundled()["director_cone"], ["material.nu=-1"])


def test_pin_scale_is_checked_and_reaches_the_pin(tmp_path):
    # [inverse] pin_scale goes to inverse.Pin(scale=); the pinned flat boundary then lies on the
    # scaled curve (the solver's own pin check, stats pin_distance_max ≤ pin_tolerance)
    with pytest.raises(scenes.SceneError, match="pin_scale must be a number > 0"):
        scenes.load(scenes.bundled()["fig7_channel_family"], ["inverse.pin_scale=0"])
    with pytest.raises(scenes.SceneError, match="only with pin = true"):
        scenes.load(scenes.bundled()["quickstart_cone"], ["inverse.pin_scale=1.1"])
    stats = {}
    for scale in (1.0, 1.2):
        p = write_scene(tmp_path, f"""
            solve = ["inverse"]
            [material]
            nu = -1.0
            Lambda = 1.0
            [target]
            kind = "sphere_cap"
            params = {{ radius = 1.0, s_max = 1.0 }}
            [inverse]
            pin = true
            pin_scale = {scale}
            [domain]
            n_triangles = 500
        """ + SMALL)
        out = scenes.run(scenes.load(p), tmp_path / f"ps{scale}", MPI.COMM_SELF, verbosity=0)
        st = stats[scale] = out["results"]["inverse"]["stats"]
        assert st["pin_distance_max"] <= st["pin_tolerance"], st
    # ν = −1 is conformal flattening: the cap onto a disk s times larger has λ divided by s
    # (the conformal map scales; measured −2e-4 and 5e-4 at 500 cells; 3 %: Γ's regulariser
    # and the P1 boundary chords could move it, a pin that ignored the scale gives 20 %)
    for key in ("lam_min", "lam_max"):
        assert abs(stats[1.2][key] * 1.2 / stats[1.0][key] - 1) < 0.03, (key, stats)


def test_petsc_options_reach_the_linear_solves(tmp_path):
    # [inverse] petsc_options: the Newton steps' linear solves are the Krylov method asked for
    # (the summary's minimiser.linear says so), the answer the direct solve's (the same
    # minimum: energies to 1e-8 relative, the Krylov tolerance); a PC PETSc does not have is
    # a scene error (exit 1), not an internal one
    base = """
        solve = ["inverse"]
        [target]
        kind = "cone"
        [domain]
        n_triangles = 400
        [inverse]
    """
    out = {}
    for name, extra in (("direct", ""), ("krylov", 'petsc_options = { ksp_type = "minres", '
                                                   'pc_type = "gamg" }')):
        p = write_scene(tmp_path, base + "        " + extra + "\n" + SMALL, f"{name}.toml")
        out[name] = scenes.run(scenes.load(p), tmp_path / name, MPI.COMM_SELF,
                               verbosity=0)["results"]["inverse"]
    assert out["krylov"]["minimiser"]["linear"]["solver"] == "minres+gamg"
    assert out["krylov"]["minimiser"]["linear"]["iterations"] > 0
    assert out["direct"]["minimiser"]["linear"]["solver"] != "minres+gamg"
    e_d, e_k = out["direct"]["energy"], out["krylov"]["energy"]
    assert abs(e_k - e_d) < 1e-8 * abs(e_d), (e_d, e_k)
    bad = write_scene(tmp_path, base + '        petsc_options = { pc_type = "nosuchpc" }\n'
                      + SMALL, "bad.toml")
    assert cli.main(["run", str(bad), "--out", str(tmp_path / "bad"), "-q"]) == 1
    with pytest.raises(scenes.SceneError, match="string or a number"):
        scenes.load(write_scene(tmp_path, base + "        petsc_options = { ksp_rtol = [1] }\n"
                                + SMALL, "bad2.toml"))
