"""Scenes: one declarative case in a TOML file, built with only what it needs, run to one folder.

A scene names a target (an analytic family with parameters, or a user's surface mesh), a
director (named, with parameters, or per-cell / sampled data from a file), the material (ν, Λ,
Γ), the flat domain and mesh size, what to solve, the solver options and the outputs::

    name = "cone"
    solve = ["inverse", "activate"]      # or "revolution", "inverse", "activate", "relax"
    [material]
    nu = 0.5
    Lambda = 0.85
    [target]
    kind = "cone"                        # cone | twister | paraboloid | sphere_cap | file
    [director]
    name = "azimuthal"
    [domain]
    n_triangles = 2000
    [output]
    lambda_grid = 200

:func:`load` validates a file into a :class:`Scene` (an unknown key, a wrong type, a missing
file or an unknown name is a :class:`SceneError` naming it and listing what is allowed);
:func:`run` executes it and writes ``summary.json``, XDMF, PNGs, ``lambda_grid.csv``/``.png``
and (forward runs) ``positions.npz`` into one folder. Families (``[family] values = [...]``)
write each finished member atomically under ``members/<parameter>=<value>/``; a rerun skips
finished members. See ``docs/scenes.md`` for every key.

Building only what is needed: the target mesh only for "inverse" (and its chain), the pin
penalty only with ``[inverse] pin = true``, the shell only for "activate"/"relax", no
finite-element objects at all for "revolution"; ``summary.json`` lists what was built.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import os
import shutil
import sys
import time
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SOLVE_CHAINS = (("revolution",), ("inverse",), ("activate",), ("relax",), ("inverse", "activate"),
                ("inverse", "relax", "activate"))
TARGET_KINDS = {  # kind -> allowed params (Λ, ν come from [material])
    "cone": ("radius",),
    "twister": ("tau", "lobes", "radius"),
    "paraboloid": ("a", "rho_max", "hole"),
    "sphere_cap": ("radius", "s_max"),
    "bent_channel": ("tau", "c"),
    "file": (),
}
CHECK_TOL = {"cone_deg": 2.0, "relative": 0.05}  # shape checks beyond these are warned of
#   (the cone at 2k–70k cells, t ≤ 0.01, is 0.1–0.6° off; sphere and paraboloid fits ≤ 3.5 %
#   at ≥ 700 cells: docs/shell.md, docs/curvature.md)
FORWARD_FAMILY = {"Lambda": "material", "thickness": "activate", "K": "activate"}
DESIGN_DIRECTORS = {"paraboloid": ("a",), "sphere_defect": ("R",), "sphere_smooth": ("R",)}
ACTIVATE_LAMS = ("auto", "Lambda", "inverse", "file", "hyperbolic", "revolution")
DOMAIN_SHAPES = ("disk", "annulus", "ellipse", "rectangle", "pill")
REV_DIRECTORS = ("paraboloid", "paraboloid_to_paraboloid", "azimuthal")
REV_PROTOCOLS = ("centre", "anchor", "piecewise", "annulus")
POSITIONS_FORMATS = ("npz", "csv", "none")
STOP_ENV = "FEM_MORPH_STOP_AFTER"


class SceneError(ValueError):
    """A scene file that cannot be used: the message names the key/file and what is allowed."""


class SolveFailed(RuntimeError):
    """A solve that the rest of the scene depends on did not converge (e.g. the channel a
    bent_channel family is built from): the run stops with this message (CLI exit status 2)."""


class StopRequested(RuntimeError):
    """The run stopped on request (``stop_after`` members); finished members are on disk."""


# ----------------------------------------------------------------------------- schema
@dataclass
class Material:
    nu: float = 0.5          # ν, the optothermal Poisson ratio
    Lambda: float = 0.85     # Λ, the activation (uniform λ of a forward run, cone Λ)
    Gamma: float = 0.005     # Γ, the inverse problem's regularisation
    nu_outside_range: bool = False  # true: ν outside [−1, ½] is meant (refused otherwise)


@dataclass
class DomainSpec:
    shape: str = "disk"       # flat domain of a forward-only scene (analytic targets bring theirs)
    radius: float = 1.0
    r_in: float = 0.1
    r_out: float = 1.0
    a: float = 1.0
    b: float = 0.5
    length: float = 2.0
    height: float = 1.0
    n_triangles: int | None = 2000
    h: float | None = None
    embed_center: bool = False
    rim: float = 0.0          # > 0: a disk of rim × the design director's radius (r_max, x_max)
    mesh_in_metric: bool = False  # disk triangles equilateral in diag(Λ², Λ^(−2ν))


@dataclass
class TargetSpec:
    kind: str = ""
    params: dict = field(default_factory=dict)
    file: str = ""


@dataclass
class DirectorSpec:
    name: str = "azimuthal"   # directors.by_name names, or "paraboloid" (revolution design)
    params: dict = field(default_factory=dict)
    file: str = ""            # per-cell ψ (one column) or sampled ψ (x, y, ψ), radians


@dataclass
class FamilySpec:
    parameter: str = "tau"
    values: list = field(default_factory=list)
    start: float = 0.0        # the member solved from scratch; the others by continuation
    dt: float = 0.25          # continuation step between members


@dataclass
class InverseSpec:
    method: str = "auto"
    max_it: int = 100
    gtol: float = 1e-9
    rtol: float = 1e-10
    pin: bool = False         # pin the outer boundary onto the reference domain's curve
    pin_outline: str = ""     # ... or onto this polygon (CSV/NPY of x, y vertices; mesh files)
    pin_stiffness: float = 1e4
    quadrature_degree: int = 2


@dataclass
class ActivateSpec:
    thickness: float = 0.01   # t, in units of the mesh
    lam: str = "auto"         # auto: inverse in a chain, else Lambda | Lambda (uniform Λ) |
    #                           inverse (the chain's λ) | file | hyperbolic
    #                           (λ = 4/(4 − |K t| r²)) | revolution (λ(r, τ) of the paraboloids)
    lam_file: str = ""        # per-cell λ (one column) or sampled λ (x, y, λ), e.g. lambda_grid.csv
    K: float = -2.0           # lam = "hyperbolic": the encoded curvature at the end of the path
    t_values: list = field(default_factory=list)  # fixed path parameters (empty: adaptive)
    method: str = "auto"
    max_it: int = 100
    dt: float = 0.25
    dt_min: float = 1e-3
    dt_max: float = 0.5
    perturbation: float = 0.01
    seed: int = 0
    keep_states: bool = True  # every path state in positions.npz (turns mesh sequencing off)
    coarse: str = "auto"      # mesh sequencing: "auto" (above 4000 cells, no kept states) | "none"
    sheet: str = "inverse"    # after an inverse: activate its flat sheet, or "domain": the
    #                           pattern carried onto the [domain] (the cookie cutter, Sec 7.1)
    start: str = "flat"       # after an inverse: "flat" (λ dialled 1 → λ) or "base": from the
    #                           base shape (the [director] activated at uniform Λ on the target's
    #                           reference domain: Fig 7's channel), λ dialled Λ → λ
    thickness_path: str = "auto"  # "auto": path at t = 0.01, then thinned | "none"
    path_thickness: float = 0.0   # > 0: follow the λ path at this thickness, then thin to t
    branches: int = 0         # paths from flat compared (shell.activate): 0 auto, 1, or 2


@dataclass
class RelaxSpec:
    thickness: float = 0.01
    method: str = "auto"
    max_it: int = 50


@dataclass
class RevolutionSpec:
    director: str = "paraboloid"   # paraboloid | paraboloid_to_paraboloid | azimuthal
    a: float = 1.0                 # design paraboloid z = a ρ²/2
    a_i: float = 0.5               # curved → curved: initial and final paraboloids
    a_f: float = 1.0
    r_max: float = 0.0             # azimuthal only: disk radius
    protocol: str = "piecewise"    # centre | anchor | piecewise | annulus
    lam0: float = 1.0              # centre: λ(0, τ)
    r_anchor: float = 0.0          # anchor/piecewise: anchor radius (0: r_max / 4)
    tau_switch: float = 0.55
    eps: float = 0.05              # annulus: inner radius
    n_r: int = 200


@dataclass
class OutputSpec:
    xdmf: bool = True
    png: bool = True
    lambda_grid: int = 200         # grid points along the longer side; 0: no grid
    positions: str = "npz"         # forward runs: npz | csv (one file per step) | none


@dataclass
class Scene:
    name: str = "scene"
    description: str = ""
    solve: list = field(default_factory=lambda: ["inverse"])
    material: Material = field(default_factory=Material)
    domain: DomainSpec = field(default_factory=DomainSpec)
    target: TargetSpec = field(default_factory=TargetSpec)
    director: DirectorSpec = field(default_factory=DirectorSpec)
    family: FamilySpec | None = None
    inverse: InverseSpec = field(default_factory=InverseSpec)
    activate: ActivateSpec = field(default_factory=ActivateSpec)
    relax: RelaxSpec = field(default_factory=RelaxSpec)
    revolution: RevolutionSpec = field(default_factory=RevolutionSpec)
    output: OutputSpec = field(default_factory=OutputSpec)
    base_dir: str = "."               # folder relative file names are resolved against

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("base_dir")
        return {k: v for k, v in d.items() if v is not None}


def _type_name(tp) -> str:
    names = {float: "a number", int: "an integer", bool: "true or false", str: "a string",
             list: "a list", dict: "a table"}
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if args:
        return names.get(args[0], str(args[0]))
    return names.get(tp, str(tp))


def _check_value(value, tp, where):
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    base = args[0] if args else tp
    ok = {float: isinstance(value, (int, float)) and not isinstance(value, bool),
          int: isinstance(value, int) and not isinstance(value, bool),
          bool: isinstance(value, bool), str: isinstance(value, str),
          list: isinstance(value, list), dict: isinstance(value, dict)}.get(base, True)
    if not ok:
        raise SceneError(f"{where} must be {_type_name(tp)}; got {value!r} "
                         f"({type(value).__name__})")
    if base is float:
        value = float(value)
        if not math.isfinite(value):
            raise SceneError(f"{where} must be finite; got {value}")
    return value


def _unknown(key, allowed, where):
    near = difflib.get_close_matches(key, allowed, n=1)
    hint = f" (did you mean '{near[0]}'?)" if near else ""
    return SceneError(f"{where}: unknown key '{key}'{hint}; allowed: {', '.join(allowed)}")


def _section(cls, data, where):
    if not isinstance(data, dict):
        raise SceneError(f"{where} must be a table ([{where.strip('[]')}]); got {data!r}")
    hints = typing.get_type_hints(cls)
    allowed = [f.name for f in dataclasses.fields(cls)]
    kw = {}
    for k, v in data.items():
        if k not in allowed:
            raise _unknown(k, allowed, where)
        kw[k] = _check_value(v, hints[k], f"{where} {k}")
    return cls(**kw)


def _choice(value, allowed, where):
    if value not in allowed:
        names = [str(a) for a in allowed]
        near = difflib.get_close_matches(str(value), names, n=1)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
        raise SceneError(f"{where} '{value}' is not known{hint}; allowed: {', '.join(names)}")


def from_dict(data: dict, base_dir=".", where="scene") -> Scene:
    """Validate a parsed scene (a dict as read from TOML) into a :class:`Scene`."""
    top = {"name": str, "description": str, "solve": list}
    allowed = list(top) + [f.name for f in dataclasses.fields(Scene) if f.name not in top
                           and f.name != "base_dir"]
    kw = {"base_dir": str(base_dir)}
    for k, v in data.items():
        if k not in allowed:
            raise _unknown(k, allowed, where)
        if k in top:
            if k == "solve" and isinstance(v, str):
                v = [v]
            kw[k] = _check_value(v, top[k], f"{where}: {k}")
        else:
            hints = typing.get_type_hints(Scene)
            cls = [a for a in typing.get_args(hints[k]) if a is not type(None)] or [hints[k]]
            kw[k] = _section(cls[0], v, f"[{k}]")
    scene = Scene(**kw)
    _validate(scene, where)
    return scene


def _resolve(scene: Scene, name: str, where: str) -> Path:
    p = Path(name).expanduser()
    if not p.is_absolute():
        p = Path(scene.base_dir) / p
    if not p.exists():
        raise SceneError(f"{where}: file '{name}' not found (looked for {p}; relative names are "
                         "relative to the scene file's folder)")
    return p


def _validate(s: Scene, where):
    solve = tuple(s.solve)
    if solve not in SOLVE_CHAINS:
        for step in solve:
            if step not in {x for c in SOLVE_CHAINS for x in c}:
                _choice(step, sorted({x for c in SOLVE_CHAINS for x in c}), f"{where}: solve step")
        raise SceneError(f"{where}: solve = {list(solve)} is not a supported chain; allowed: "
                         + ", ".join(str(list(c)) for c in SOLVE_CHAINS))
    m = s.material
    if not -1 <= m.nu <= 0.5 and not m.nu_outside_range:
        raise SceneError(f"[material] nu = {m.nu:g} is outside [−1, ½] (gels −1, baromorphs 0, "
                         "LCEs ½); set [material] nu_outside_range = true if that is meant")
    if not m.Lambda > 0:
        raise SceneError(f"[material] Lambda must be > 0; got {m.Lambda}")
    if not m.Gamma >= 0:
        raise SceneError(f"[material] Gamma must be ≥ 0; got {m.Gamma}")
    d = s.domain
    _choice(d.shape, DOMAIN_SHAPES, "[domain] shape")
    if d.h is None and (d.n_triangles is None or d.n_triangles < 2):
        raise SceneError(f"[domain]: give n_triangles ≥ 2 or h > 0 (h wins if both); got "
                         f"n_triangles = {d.n_triangles}")
    if d.h is not None and not d.h > 0:
        raise SceneError(f"[domain] h must be > 0; got {d.h}")
    needs_target = "inverse" in solve or "relax" in solve
    if needs_target:
        if not s.target.kind:
            raise SceneError(f"{where}: solve {list(solve)} needs a [target] with kind; allowed "
                             f"kinds: {', '.join(TARGET_KINDS)}")
        _choice(s.target.kind, list(TARGET_KINDS), "[target] kind")
        for k in s.target.params:
            if k not in TARGET_KINDS[s.target.kind]:
                raise _unknown(k, list(TARGET_KINDS[s.target.kind]) or ["(none)"],
                               f"[target] params for kind '{s.target.kind}'")
            _check_value(s.target.params[k], float, f"[target] params {k}")
        if s.target.kind == "file":
            from . import userdata

            if not s.target.file:
                raise SceneError("[target] kind = 'file' needs file = 'surface.stl' (formats: "
                                 f"{', '.join(userdata.MESH_FORMATS)})")
            p = _resolve(s, s.target.file, "[target] file")
            if p.suffix.lower() not in userdata.MESH_FORMATS:
                raise SceneError(f"[target] file '{s.target.file}': unsupported format "
                                 f"'{p.suffix}'; allowed: {', '.join(userdata.MESH_FORMATS)}")
            if solve == ("relax",):
                raise SceneError("solve = ['relax'] needs an analytic [target] (a map of the "
                                 "flat domain); a mesh file has no flat reference (relax it "
                                 "through solve = ['inverse', 'relax', 'activate'], which "
                                 "relaxes it on the inverse's flat sheet)")
        elif s.target.file:
            raise SceneError(f"[target] file is only for kind = 'file'; got kind "
                             f"'{s.target.kind}'")
        if s.target.kind == "bent_channel":
            if s.director.name in ("file",) + tuple(DESIGN_DIRECTORS):
                raise SceneError("[target] kind = 'bent_channel' activates the scene's [director]"
                                 " on its [domain] first: give a named analytic director (e.g. "
                                 f"'cosine'); got '{s.director.name}'")
            if s.target.params.get("c", 1.5) == 0:
                raise SceneError("[target] params c (ρ_m = c/τ) must be ≠ 0")
    if "inverse" in solve or "activate" in solve:
        from . import directors

        names = sorted(directors.NAMED) + list(DESIGN_DIRECTORS) + ["file"]
        _choice(s.director.name, names, "[director] name")
        if s.director.name == "file":
            if not s.director.file:
                raise SceneError("[director] name = 'file' needs file = 'psi.csv' (.csv/.npy)")
            _resolve(s, s.director.file, "[director] file")
        else:
            import inspect

            fn = directors.NAMED.get(s.director.name)
            allowed = (list(inspect.signature(fn).parameters) if fn
                       else list(DESIGN_DIRECTORS[s.director.name]))
            for k, v in s.director.params.items():
                if k not in allowed:
                    raise _unknown(k, allowed or ["(none)"],
                                   f"[director] params for '{s.director.name}'")
                _check_value(v, float, f"[director] params {k}")
    if s.inverse.pin and s.target.kind == "file" and not s.inverse.pin_outline:
        raise SceneError("[inverse] pin = true with a mesh-file target needs pin_outline = "
                         "'outline.csv' (the flat polygon to pin its boundary onto: x, y "
                         "vertices); only analytic targets have a reference domain of their own")
    if s.inverse.pin_outline:
        if not s.inverse.pin:
            raise SceneError("[inverse] pin_outline is used only with pin = true")
        _resolve(s, s.inverse.pin_outline, "[inverse] pin_outline")
    from .minimise import METHODS

    for sec in ("inverse", "activate", "relax"):
        _choice(getattr(s, sec).method, METHODS, f"[{sec}] method")
    if d.rim < 0 or d.rim > 1:
        raise SceneError(f"[domain] rim must be in (0, 1] (a fraction of the design's radius; "
                         f"0: off); got {d.rim}")
    if d.rim > 0 and s.director.name not in DESIGN_DIRECTORS:
        raise SceneError(f"[domain] rim (a fraction of the director's own radius) needs a "
                         f"design director: {', '.join(DESIGN_DIRECTORS)}; got "
                         f"'{s.director.name}'")
    if (d.rim > 0 or d.mesh_in_metric) and d.shape != "disk":
        raise SceneError(f"[domain] rim and mesh_in_metric are for shape = 'disk'; got "
                         f"'{d.shape}'")
    a = s.activate
    _choice(a.lam, ACTIVATE_LAMS, "[activate] lam")
    for i, v in enumerate(a.t_values):
        v = _check_value(v, float, f"[activate] t_values[{i}]")
        if not 0 < v <= 1 or (i and v <= a.t_values[i - 1]):
            raise SceneError(f"[activate] t_values must increase within (0, 1]; got "
                             f"{a.t_values}")
    if a.t_values and a.t_values[-1] != 1:
        raise SceneError(f"[activate] t_values must end at 1 (the target); got {a.t_values}")
    _choice(a.start, ("flat", "base"), "[activate] start")
    _choice(a.branches, (0, 1, 2), "[activate] branches")
    _choice(a.sheet, ("inverse", "domain"), "[activate] sheet")
    if a.sheet == "domain" and solve != ("inverse", "activate"):
        raise SceneError("[activate] sheet = 'domain' (the inverse's pattern carried onto the "
                         "[domain]) needs solve = ['inverse', 'activate']")
    if a.sheet == "domain" and a.start == "base":
        raise SceneError("[activate] sheet = 'domain' activates from flat (start = 'flat')")
    if a.start == "base" and "activate" in solve:
        if solve[0] != "inverse":
            raise SceneError("[activate] start = 'base' (the uniform-Λ activation of the "
                             "target's reference domain) is for chains after an inverse solve")
        if s.target.kind == "file" or s.director.name == "file":
            raise SceneError("[activate] start = 'base' needs an analytic target and director "
                             "(a reference domain to activate at uniform Λ)")
    if not a.thickness > 0:  # (also the thickness of a bent_channel's or base activation)
        raise SceneError(f"[activate] thickness must be > 0; got {a.thickness}")
    if 0 < a.path_thickness <= a.thickness:
        raise SceneError(f"[activate] path_thickness ({a.path_thickness:g}) must exceed the "
                         f"thickness ({a.thickness:g}): the path is followed there, then "
                         "thinned")
    if a.path_thickness < 0 or (a.path_thickness > 0 and a.thickness_path == "none"):
        raise SceneError(f"[activate] path_thickness must be > 0 (0: the default path) and "
                         f"needs thickness_path = 'auto'; got {a.path_thickness} with "
                         f"thickness_path = '{a.thickness_path}'")
    if a.perturbation == 0 and ("activate" in solve or s.target.kind == "bent_channel"):
        raise SceneError("[activate] perturbation = 0: a sheet activated from flat cannot leave "
                         "the plane (flat is a saddle of its energy); give a small "
                         "perturbation, e.g. 0.01 (its sign picks the side it bends to)")
    if a.lam == "hyperbolic" and not a.K < 0:
        raise SceneError(f"[activate] K must be < 0 for lam = 'hyperbolic'; got {a.K}")
    if a.lam == "hyperbolic" and d.rim == 0:
        R = _domain_extent(d)
        Ks = [a.K] + ([float(v) for v in s.family.values] if s.family is not None
                      and s.family.parameter == "K" else [])
        for K in Ks:
            if K < 0 and abs(K) * R**2 >= 4:
                raise SceneError(f"[activate] K = {K:g}: λ = 4/(4 − |K| r²) is defined for "
                                 f"r < 2/√|K| = {2 / math.sqrt(abs(K)):.4g}, but the [domain] "
                                 f"reaches r = {R:.4g}; need |K| < {4 / R**2:.4g}")
    if a.lam == "revolution":
        if s.director.name != "paraboloid":
            raise SceneError("[activate] lam = 'revolution' (λ(r, τ) of the paraboloid family) "
                             f"needs [director] name = 'paraboloid'; got '{s.director.name}'")
        _choice(s.revolution.protocol, ("centre", "anchor", "piecewise"),
                "[revolution] protocol (for lam = 'revolution')")
    _choice(a.coarse, ("auto", "none"), "[activate] coarse")
    _choice(a.thickness_path, ("auto", "none"), "[activate] thickness_path")
    if "activate" in solve:
        if solve[0] == "inverse" and a.lam not in ("auto", "inverse"):
            raise SceneError(f"solve = {list(solve)} activates the inverse's λ: set [activate] "
                             f"lam = 'inverse' (or leave it out); got '{a.lam}'")
        if a.lam == "inverse" and solve[0] != "inverse":
            raise SceneError("[activate] lam = 'inverse' needs solve = ['inverse', 'activate'] "
                             "or ['inverse', 'relax', 'activate']")
        if a.lam == "file":
            if not a.lam_file:
                raise SceneError("[activate] lam = 'file' needs lam_file = 'lambda.csv'")
            _resolve(s, a.lam_file, "[activate] lam_file")

    r = s.revolution
    _choice(r.director, REV_DIRECTORS, "[revolution] director")
    _choice(r.protocol, REV_PROTOCOLS, "[revolution] protocol")
    if solve == ("revolution",) and r.director == "azimuthal" and not r.r_max > 0:
        raise SceneError("[revolution] director = 'azimuthal' needs r_max > 0")
    _choice(s.output.positions, POSITIONS_FORMATS, "[output] positions")
    if s.output.lambda_grid < 0 or s.output.lambda_grid == 1:
        raise SceneError(f"[output] lambda_grid must be 0 (off) or ≥ 2; got {s.output.lambda_grid}")
    f = s.family
    if f is not None:
        if not f.values:
            raise SceneError("[family] values must list the members, e.g. values = [0.0, 0.5]")
        for i, v in enumerate(f.values):
            _check_value(v, float, f"[family] values[{i}]")
        if solve == ("revolution",):
            if f.parameter != "tau":
                raise SceneError(f"[family] parameter for 'revolution' is 'tau' (z_τ = τρ²/2); "
                                 f"got '{f.parameter}'")
        elif solve[0] == "inverse":
            fam = {"cone": "tau", "twister": "tau", "paraboloid": "a", "sphere_cap": "radius",
                   "bent_channel": "tau"}
            want = fam.get(s.target.kind)
            if want is None or f.parameter != want:
                raise SceneError(f"[family] parameter '{f.parameter}' is not a family of target "
                                 f"'{s.target.kind}'; allowed: " + ", ".join(
                                     f"{k}: {v}" for k, v in fam.items()))
        elif solve == ("activate",):
            if f.parameter not in FORWARD_FAMILY:
                raise SceneError(f"[family] parameter '{f.parameter}' cannot vary in a family of "
                                 f"activations; allowed: {', '.join(FORWARD_FAMILY)}")
            if f.parameter == "K" and s.activate.lam != "hyperbolic":
                raise SceneError("[family] parameter 'K' needs [activate] lam = 'hyperbolic'")
            for i, v in enumerate(f.values):
                if f.parameter == "thickness" and not v > 0:
                    raise SceneError(f"[family] values[{i}]: thickness must be > 0; got {v}")
                if f.parameter == "Lambda" and not v > 0:
                    raise SceneError(f"[family] values[{i}]: Lambda must be > 0; got {v}")
                if f.parameter == "K" and not v < 0:
                    raise SceneError(f"[family] values[{i}]: K must be < 0; got {v}")
        else:
            raise SceneError(f"[family] is supported for solve = ['revolution'], ['activate'] "
                             f"or a chain starting with 'inverse'; got {list(solve)}")
        if not f.dt > 0:
            raise SceneError(f"[family] dt must be > 0; got {f.dt}")
    elif solve == ("revolution",):
        raise SceneError("solve = ['revolution'] needs a [family] with values = [τ, ...]")


def _domain_extent(d: DomainSpec) -> float:
    """The largest distance from the origin of the [domain] shape (all are centred there)."""
    return {"disk": d.radius, "annulus": d.r_out, "ellipse": max(d.a, d.b),
            "rectangle": math.hypot(d.length, d.height) / 2,
            "pill": d.length / 2}[d.shape]


def parse_override(text: str):
    """'section.key=value' (value in TOML syntax, bare words as strings) → (path, value)."""
    if "=" not in text:
        raise SceneError(f"--set needs KEY=VALUE (e.g. domain.n_triangles=1000); got '{text}'")
    key, val = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {val}")["v"]
    except tomllib.TOMLDecodeError:
        value = val
    return key.strip().split("."), value


def load(path, overrides=()) -> Scene:
    """Read and validate a scene file; ``overrides``: 'section.key=value' strings."""
    path = Path(path)
    if not path.exists():
        raise SceneError(f"scene file not found: {path} (bundled scenes: fem-morph list)")
    if path.is_dir():
        raise SceneError(f"{path} is a folder, not a scene file (give a .toml file or a "
                         "bundled scene's name)")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(f"{path}: not a text scene file (not UTF-8: byte {e.start} is "
                         f"0x{e.object[e.start]:02x})") from None
    except OSError as e:
        raise SceneError(f"{path}: cannot read the scene file ({e.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: not valid TOML: {e}") from None
    for o in overrides:
        keys, value = parse_override(o)
        d = data
        for k in keys[:-1]:
            d = d.setdefault(k, {})
            if not isinstance(d, dict):
                raise SceneError(f"--set {o}: '{k}' is not a table")
        d[keys[-1]] = value
    return from_dict(data, path.resolve().parent, where=str(path))


def bundled() -> dict:
    """Bundled scenes: name → path (fem_morph/scenes/*.toml)."""
    here = Path(__file__).resolve().parent / "scenes"
    return {p.stem: p for p in sorted(here.glob("*.toml"))}


def find(name_or_path) -> Path:
    """A scene file path, or the path of a bundled scene of that name."""
    p = Path(name_or_path)
    if p.exists() or p.suffix == ".toml" or len(p.parts) > 1:
        return p
    b = bundled()
    if str(name_or_path) in b:
        return b[str(name_or_path)]
    raise SceneError(f"no scene file '{name_or_path}' and no bundled scene of that name; "
                     f"bundled: {', '.join(b)}")


# ----------------------------------------------------------------------------- progress
class Progress:
    """Progress lines on rank 0 (stderr) and in ``run.log``: level 0 quiet, 1 normal, 2 verbose."""

    def __init__(self, comm, level=1, log_path=None):
        self.comm, self.level, self.log_path, self.t0 = comm, level, log_path, time.perf_counter()

    def _emit(self, msg, level):
        if self.comm.rank != 0:
            return
        line = f"[{time.perf_counter() - self.t0:7.1f} s] {msg}"
        if self.log_path is not None:
            Path(self.log_path).parent.mkdir(parents=True, exist_ok=True)
            with open(self.log_path, "a") as f:
                f.write(line + "\n")
        if self.level >= level:
            print(line, file=sys.stderr, flush=True)

    def info(self, msg):
        self._emit(msg, 1)

    def detail(self, msg):
        self._emit(msg, 2)

    def bar(self, i, n, msg):
        width = 20
        k = int(round(width * i / max(n, 1)))
        self._emit(f"[{'#' * k}{'.' * (width - k)}] {i}/{n} {msg}", 1)


# ----------------------------------------------------------------------------- helpers
def versions(comm) -> dict:
    import dolfinx
    import petsc4py
    from petsc4py import PETSc

    import fem_morph

    v = {"fem_morph": fem_morph.__version__, "dolfinx": dolfinx.__version__,
         "petsc4py": petsc4py.__version__,
         "petsc": ".".join(str(x) for x in PETSc.Sys.getVersion()),
         "numpy": np.__version__, "python": sys.version.split()[0], "mpi_ranks": comm.size}
    try:
        import subprocess

        root = Path(fem_morph.__file__).resolve().parents[1]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=5)
        if out.returncode == 0:
            v["git"] = out.stdout.strip()
    except Exception:
        pass
    return v


def _member_dir(param, value) -> str:
    """A member's folder name: the parameter and its exact value (``repr``: distinct values
    give distinct folders, e.g. ``tau=0.9`` and ``tau=0.90001``)."""
    return f"{param}={float(value)!r}"


def _owned_flat_triangles(mesh, flat_positions):
    from . import compat

    nodes = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
    return np.asarray(flat_positions, float)[nodes]


def _gather_rows(comm, a):
    parts = comm.gather(np.asarray(a), root=0)
    return np.concatenate(parts) if comm.rank == 0 else None


def write_lambda_grid(out, triangles, values, n, comm, title="λ on the flat sheet",
                      label="lambda"):
    """``lambda_grid.csv`` (x, y, λ; NaN outside the sheet) and ``lambda_grid.png`` (a raster)
    from the owned flat triangles (n, 3, 2) and their λ on every rank; rank 0 writes."""
    from .userdata import sample_grid

    tri = _gather_rows(comm, triangles)
    val = _gather_rows(comm, values)
    if comm.rank != 0 or n <= 0:
        return []
    xs, ys, V = sample_grid(tri, val, n)
    return _write_grid(out, xs, ys, V, title, label)


def _write_grid(out, xs, ys, V, title, label):
    from .io import atomic_write_text

    X, Y = np.meshgrid(xs, ys)
    rows = np.column_stack([X.ravel(), Y.ravel(), V.ravel()])
    lines = [f"x,y,{label}"] + [f"{x:.9g},{y:.9g},{v:.9g}" if np.isfinite(v) else
                                f"{x:.9g},{y:.9g},nan" for x, y, v in rows]
    atomic_write_text(Path(out) / "lambda_grid.csv", "\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.8))
    step = xs[1] - xs[0] if len(xs) > 1 else 1.0
    im = ax.imshow(np.ma.masked_invalid(V), origin="lower", cmap="viridis", extent=(
        xs[0] - step / 2, xs[-1] + step / 2, ys[0] - step / 2, ys[-1] + step / 2))
    fig.colorbar(im, ax=ax, label=label)
    ax.set(xlabel="x", ylabel="y", title=f"{title} ({len(xs)}×{len(ys)} grid)")
    fig.tight_layout()
    fig.savefig(Path(out) / "lambda_grid.png", dpi=130)
    plt.close(fig)
    return ["lambda_grid.csv", "lambda_grid.png"]


class _MemberWriter:
    """Write one member's files into ``members/.NAME.partial`` and rename to ``members/NAME``
    when complete (atomic: an interrupted run leaves no half-written member)."""

    def __init__(self, root, name, comm):
        self.final = Path(root) / "members" / name
        self.tmp = Path(root) / "members" / f".{name}.partial"
        self.comm = comm
        if comm.rank == 0:
            if self.tmp.exists():
                shutil.rmtree(self.tmp)
            self.tmp.mkdir(parents=True)
        comm.barrier()

    def commit(self):
        self.comm.barrier()
        if self.comm.rank == 0:
            if self.final.exists():
                shutil.rmtree(self.final)
            os.replace(self.tmp, self.final)
        self.comm.barrier()


def finished(root, name, fingerprint=None) -> bool:
    """A member folder with its ``summary.json`` (and, when ``fingerprint`` is given, made
    with those parameters)."""
    p = Path(root) / "members" / name / "summary.json"
    if not p.exists():
        return False
    if fingerprint is None:
        return True
    return _read_json(p).get("fingerprint") == fingerprint


# ----------------------------------------------------------------------------- run store
MANIFEST = "manifest.json"
_FILE_KEYS = (("target", "file"), ("director", "file"), ("activate", "lam_file"),
              ("inverse", "pin_outline"))


class RunConflict(SceneError):
    """The output folder holds results of another scene (or is not a run folder): the
    message names the differing keys; ``overwrite`` replaces them."""


def _read_json(path) -> dict:
    import json

    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}


def _canonical(x) -> str:
    import json

    from .io import _jsonable

    return json.dumps(_jsonable(x), sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def _sha256_file(path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def resolved(scene: Scene) -> dict:
    """What determines a run's results: the validated scene with every default filled in
    (without name and description), the content hash of every data file it reads, and the
    fem-morph version."""
    import fem_morph

    d = scene.as_dict()
    d.pop("name", None)
    d.pop("description", None)
    inputs = {}
    for sec, key in _FILE_KEYS:
        name = getattr(getattr(scene, sec), key)
        if name:
            p = Path(name).expanduser()
            p = p if p.is_absolute() else Path(scene.base_dir) / p
            if p.is_file():
                inputs[f"{sec}.{key}"] = {"path": str(p.resolve()), "sha256": _sha256_file(p)}
    return {"scene": d, "inputs": inputs, "fem_morph": fem_morph.__version__}


def fingerprint(data) -> str:
    """SHA-256 of the canonical JSON of ``data`` (e.g. :func:`resolved`)."""
    import hashlib

    return hashlib.sha256(_canonical(data).encode()).hexdigest()


def _flatten(d, prefix="") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def differences(old: dict, new: dict) -> list:
    """'key: old → new' for every differing leaf of two :func:`resolved` dicts (inputs by
    their content hash)."""
    def flat(r):
        f = _flatten(r.get("scene", {}))
        f.update({f"{k} (contents)": v.get("sha256") for k, v in r.get("inputs", {}).items()})
        f["fem_morph version"] = r.get("fem_morph")
        return f

    a, b = flat(old), flat(new)
    out = []
    for k in sorted(set(a) | set(b)):
        if _canonical(a.get(k)) != _canonical(b.get(k)):
            if k.endswith("(contents)"):
                out.append(f"{k}: changed")
            else:
                out.append(f"{k}: {a.get(k, '(unset)')!r} → {b.get(k, '(unset)')!r}")
    return out


def _family_base(res: dict) -> dict:
    """The resolved scene of a family without its list of members (a member's fingerprint
    depends on its own value and path, not on the other members)."""
    import copy

    base = copy.deepcopy(res)
    base["scene"].get("family", {}).pop("values", None)
    return base


def member_fingerprint(res: dict, value, path=None) -> str:
    """A family member's fingerprint: the family's resolved scene without its values, the
    member's value and (continuation families) the values its path went through."""
    return fingerprint({"family": _family_base(res), "member": float(value),
                        "path": [float(v) for v in path] if path is not None else None})


def _check_folder(out: Path, res: dict, overwrite: bool, comm) -> dict | None:
    """Refuse a folder that holds another scene's results (RunConflict naming the differing
    keys) unless ``overwrite``; refuse a non-empty folder that is not a run folder, and a
    file. Returns the folder's previous manifest (None if there is none)."""
    err, old = None, None
    if comm.rank == 0:
        old = _read_json(out / MANIFEST) if (out / MANIFEST).exists() else None
        blocked = next((q for q in [out, *out.parents] if q.exists() and not q.is_dir()), None)
        if blocked is not None:
            err = (f"--out {out}: {blocked} is a file, not a folder" if blocked != out else
                   f"--out {out} is a file, not a folder")
        elif out.exists() and old is None:
            left = [p.name for p in out.iterdir() if p.name != "run.log"]
            if left and ((out / "summary.json").exists() or (out / "members").exists()):
                if not overwrite:
                    err = (f"{out} holds results without a manifest (an older fem-morph); pass "
                           "--overwrite to replace them, or choose another --out")
            elif left:
                err = (f"{out} is not empty and is not a fem-morph run folder (it holds "
                       f"{', '.join(sorted(left)[:5])}{', ...' if len(left) > 5 else ''}); "
                       "choose an empty or new folder")
        elif old is not None and old.get("fingerprint") != fingerprint(res) and not overwrite:
            diff = differences(old.get("resolved", {}), res)
            shown = "; ".join(diff[:10]) + (f"; ... ({len(diff)} in all)" if len(diff) > 10
                                             else "")
            err = (f"{out} holds results of another scene ({shown or 'fingerprints differ'}); "
                   "pass --overwrite to replace them (family members made with the same "
                   "parameters are kept), or choose another --out")
    err = comm.bcast(err, root=0)
    if err:
        raise RunConflict(err)
    return comm.bcast(old, root=0)


# ----------------------------------------------------------------------------- building
def _target_map(kind, p, m: Material, ctx=None):
    """(reference domain, R(X)) of an analytic target with params ``p`` (``bent_channel``: the
    run context, whose scene's channel is activated once and cached)."""
    from . import meshing, targets

    if kind == "bent_channel":
        return _flat_domain(ctx.scene), _bent_channel(ctx, p.get("c", 1.5)).map(p.get("tau", 0.0))

    if kind in ("cone", "twister"):
        tau = p.get("tau", 0.0) if kind == "twister" else 0.0
        return (meshing.Disk(p.get("radius", 1.0)),
                targets.twister_map(tau, m.Lambda, m.nu, int(p.get("lobes", 3))))
    if kind == "paraboloid":
        a, hole, rho_max = p.get("a", 1.0), p.get("hole", 0.0), p.get("rho_max", 1.0)
        dom = meshing.Annulus(hole, rho_max) if hole > 0 else meshing.Disk(rho_max)
        return dom, lambda X: np.column_stack([X, 0.5 * a * (X[:, 0]**2 + X[:, 1]**2)])
    if kind == "sphere_cap":
        R, s_max = p.get("radius", 1.0), p.get("s_max", 1.0)

        def Rmap(X):
            s, th = np.hypot(X[:, 0], X[:, 1]), np.arctan2(X[:, 1], X[:, 0])
            rr = R * np.sin(s / R)
            return np.column_stack([rr * np.cos(th), rr * np.sin(th), R * (1 - np.cos(s / R))])

        return meshing.Disk(s_max), Rmap
    raise SceneError(f"target kind '{kind}' has no map")


def _uniform_activation(ctx, key, mesh_of, what):
    """The scene's [director] activated at uniform Λ and [activate] thickness on the mesh
    ``mesh_of()`` builds — once per run (cached under ``key``, timed as ``activate_<key>``,
    its summary in ``results[key]``); a failure stops the run (:class:`SolveFailed`)."""
    from . import shell

    if key not in ctx.cache:
        s = ctx.scene
        step, ctx.step = ctx.step, what
        mesh = mesh_of()
        ctx.progress.info(f"{what}: activating the [director] '{s.director.name}' at uniform "
                          f"Λ = {s.material.Lambda:g}, ν = {s.material.nu:g}")
        t0 = time.perf_counter()
        res = shell.activate(mesh, build_director(s), s.material.nu, s.material.Lambda,
                             s.activate.thickness, **dict(_activate_kw(ctx), keep_states=False))
        ctx.timed(f"activate_{key}", t0)
        ctx.results[key] = res.summary()
        if not res.converged:
            raise SolveFailed(f"the {what} did not activate ({res.reason}); the rest of the "
                              "scene starts from it")
        ctx.cache[key] = res
        ctx.step = step
    return ctx.cache[key]


def _bent_channel(ctx, c):
    """Fig 7: the τ = 0 channel — the scene's [director] on its [domain] at uniform Λ — as a
    :class:`targets.BentChannel` family with ρ_m = c/τ."""
    from . import targets

    if ("bent", c) not in ctx.cache:
        channel = _uniform_activation(ctx, "channel", lambda: _flat_mesh(ctx), "τ = 0 channel")
        ctx.cache[("bent", c)] = targets.BentChannel(channel, ctx.comm, c)
    return ctx.cache[("bent", c)]


def _base_activation(ctx, target):
    """The base shape of a family: the scene's [director] on the target's reference domain
    activated at uniform Λ (for ``bent_channel`` the channel itself), once per run."""
    from . import meshing

    s = ctx.scene
    if s.target.kind == "bent_channel":
        return _bent_channel(ctx, s.target.params.get("c", 1.5)).channel
    return _uniform_activation(ctx, "base", lambda: meshing.mesh_domain(
        target.reference, comm=ctx.comm, **_size_kw(s)), "base shape")


def _from_base_kw(ctx, target, sheet) -> dict:
    """shell.activate options for [activate] start = 'base': from the base shape, λ dialled
    from Λ to the sheet's pattern (:func:`shell.path_from`)."""
    from . import shell

    return shell.path_from(_base_activation(ctx, target), sheet.mesh, sheet.lam,
                           ctx.scene.material.Lambda)


def _size_kw(scene):
    d = scene.domain
    return {"n_triangles": d.n_triangles} if d.h is None else {"n_triangles": None, "h": d.h}


def build_target(scene: Scene, comm, params=None, ctx=None):
    """The target mesh of the scene (analytic: meshed reference domain mapped by R(X))."""
    from . import targets, userdata

    t = scene.target
    if t.kind == "file":
        return userdata.target_from_file(_resolve(scene, t.file, "[target] file"), comm)
    p = dict(t.params, **(params or {}))
    dom, R = _target_map(t.kind, p, scene.material, ctx)
    embed = [(0.0, 0.0)] if scene.domain.embed_center and not getattr(dom, "r_in", 0) else []
    tg = targets.from_map(dom, R, name=t.kind, embed=embed, comm=comm, params=dict(
        p, Lambda=scene.material.Lambda, nu=scene.material.nu), **_size_kw(scene))
    return tg


def build_director(scene: Scene, mesh=None, flat_centroids=None):
    """The scene's director. File data: per-cell values (a mesh-file target, in the file's
    triangle order) or a sampled ψ(x, y) evaluated at ``flat_centroids`` → per-cell values."""
    from . import directors, revolution, userdata

    d, m = scene.director, scene.material
    if d.name == "paraboloid":
        return revolution.paraboloid_director(m.Lambda, m.nu, d.params.get("a", 1.0)).director()
    if d.name == "sphere_defect":
        from . import curvature

        return curvature.sphere_defect_director(d.params.get("R", 1.0), m.Lambda,
                                                m.nu).director()
    if d.name == "sphere_smooth":
        from . import curvature

        return curvature.sphere_smooth_director(d.params.get("R", 1.0), m.Lambda, m.nu)
    if d.name != "file":
        return directors.by_name(d.name, **d.params)
    path = _resolve(scene, d.file, "[director] file")
    table = userdata._load_table(path, "director")
    if table.ndim == 1:
        if mesh is None or scene.target.kind != "file":
            raise SceneError(f"[director] file {d.file}: per-cell ψ (one column) needs a mesh-"
                             "file target (values in its triangle order); for an analytic "
                             "target give columns x, y, psi")
        n_glob = mesh.comm.allreduce(mesh.topology.index_map(2).size_local)
        v = userdata.load_cell_values(path, "director", n_glob)
        from . import compat

        return directors.from_cells(v[mesh.topology.original_cell_index[
            : compat.owned_cells(mesh)]])
    f = userdata.load_point_field(path, "director")
    return directors.from_cells(f(flat_centroids))


def _options(spec):
    from .minimise import MinimiseOptions

    kw = {"method": spec.method, "max_it": spec.max_it}
    for k in ("gtol", "rtol"):
        if hasattr(spec, k):
            kw[k] = getattr(spec, k)
    return MinimiseOptions(**kw)


# ----------------------------------------------------------------------------- running
@dataclass
class RunContext:
    scene: Scene
    out: Path                  # where this run writes (single runs: a temporary folder)
    comm: object
    progress: Progress
    stop_after: int | None = None
    timings: dict = field(default_factory=dict)
    built: dict = field(default_factory=dict)
    results: dict = field(default_factory=dict)
    files: list = field(default_factory=list)
    computed: int = 0
    cache: dict = field(default_factory=dict)   # built once per run (e.g. Fig 7's channel)
    resolved: dict = field(default_factory=dict)
    overwrite: bool = False
    step: str = "setup"        # what the run is doing (named in a failure)
    members: dict = field(default_factory=dict)  # folder name → {fingerprint, parameters}
    replacing: bool = False    # --overwrite over another scene's results

    def timed(self, key, t0):
        self.timings[key] = self.timings.get(key, 0.0) + time.perf_counter() - t0

    def member_done(self):
        self.computed += 1
        if self.stop_after is not None and self.computed >= self.stop_after:
            raise StopRequested(f"stopped after {self.computed} member(s) as requested; rerun "
                                "to resume")

    def add_member(self, name, parameter, value, path=None):
        """Register a family member: its folder, exact parameters and fingerprint."""
        self.members[name] = {
            "fingerprint": member_fingerprint(self.resolved, value, path),
            "parameters": {parameter: float(value)},
            **({"path_values": [float(v) for v in path]} if path is not None else {})}
        return name

    def is_finished(self, name) -> bool:
        """The member's folder is complete and was made with this run's parameters."""
        fp = self.members[name]["fingerprint"] if name in self.members else None
        ok = finished(self.out, name, fp) if self.comm.rank == 0 else None
        return self.comm.bcast(ok, root=0)

    def member_record(self, name) -> dict:
        return dict(self.members[name])


def _prepare_family_folder(ctx):
    """Once a family's members are registered, before it runs: remove leftovers of
    interrupted members (``.NAME.partial``); when ``--overwrite`` replaces another scene's
    results, remove every member not made with this run's parameters (logged)."""
    out, comm = ctx.out, ctx.comm
    if comm.rank == 0:
        members = out / "members"
        if members.exists():
            for p in members.iterdir():
                if p.name.startswith("."):
                    shutil.rmtree(p, ignore_errors=True)
                elif ctx.replacing and not finished(
                        out, p.name, ctx.members.get(p.name, {}).get("fingerprint", "-")):
                    shutil.rmtree(p)
                    ctx.progress.info(f"{p.name}: made with other parameters, removed "
                                      "(--overwrite)")
    comm.barrier()


def _publish(work: Path, out: Path, status: str, comm) -> str | None:
    """Move a single run's temporary folder ``work`` into place at ``out`` (rank 0). A
    finished run replaces the previous folder whole (no stale file survives); a failed run
    keeps the last finished results in ``out/previous/``. Returns where previous results
    went (or None)."""
    note = None
    if comm.rank == 0:
        old = out.parent / f".{out.name}.old"
        if old.exists():
            shutil.rmtree(old)
        if out.exists():
            os.replace(out, old)
            if status != "finished":
                prev = old / "previous" if (old / "previous").is_dir() else (
                    old if _read_json(old / "summary.json").get("status") == "finished"
                    else None)
                if prev is not None:
                    os.replace(prev, work / "previous")
                    note = "previous/"
        os.replace(work, out)
        if old.exists():
            shutil.rmtree(old)
    return comm.bcast(note, root=0)


_API_WORDS = (  # library wording → the scene's
    ("; give a flattening without folds (flat_xy)", " (the target's projection on its best-fit "
     "plane folds: the surface overhangs every plane; a mesh-file target must be a graph over "
     "some plane to start the inverse solve)"),
    ("thickness t must", "[activate] thickness must"),
)


def _scene_message(e) -> str:
    msg = str(e)
    for a, b in _API_WORDS:
        msg = msg.replace(a, b)
    return msg


def _library_input_error(e) -> bool:
    from .metric import MetricInputError
    from .userdata import UserDataError

    return isinstance(e, (SceneError, UserDataError, MetricInputError, ValueError))


def run(scene: Scene, out, comm=None, verbosity=1, stop_after=None, scene_file=None,
        overwrite=False) -> dict:
    """Run a scene into folder ``out``; returns the summary (also in ``out/summary.json``).

    The folder holds ``manifest.json`` (the resolved scene and its fingerprint). A folder
    holding another scene's results is refused (:class:`RunConflict`, the differing keys
    named) unless ``overwrite``. A single run is written into a temporary folder beside
    ``out`` and moved into place when done; a family writes members into ``out/members``
    one by one (a rerun reuses members made with the same parameters). A run that fails
    records ``status: failed``, the error and the step in ``summary.json`` and ``run.log``,
    and re-raises (a library input error as a :class:`SceneError` in the scene's words)."""
    from mpi4py import MPI

    from . import io

    comm = comm or MPI.COMM_WORLD
    out = Path(comm.bcast(str(Path(out).resolve()), root=0))
    if stop_after is None and os.environ.get(STOP_ENV):
        try:
            stop_after = int(os.environ[STOP_ENV])
        except ValueError:
            raise SceneError(f"{STOP_ENV} must be a whole number; got "
                             f"'{os.environ[STOP_ENV]}'") from None
    res_scene = resolved(scene)
    fp = fingerprint(res_scene)
    if comm.rank == 0:  # an interrupted swap: the previous folder is still beside
        old = out.parent / f".{out.name}.old"
        if old.exists() and not out.exists():
            os.replace(old, out)
    comm.barrier()
    previous = _check_folder(out, res_scene, overwrite, comm)
    single = scene.family is None
    work = out.parent / f".{out.name}.partial" if single else out
    replacing = None
    if comm.rank == 0:
        replacing = overwrite and out.is_dir() and (
            previous.get("fingerprint") != fp if previous is not None
            else any(p.name != "run.log" for p in out.iterdir()))
        if replacing and not single:  # another scene's top-level outputs go
            for p in out.iterdir():
                if p.name not in ("members", "run.log"):
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
        if single:
            # the log runs on across reruns, an interrupted one's (left in work) included
            log = None
            if (work / "run.log").is_file():
                log = (work / "run.log").read_text(errors="replace") + \
                    "(the run above was interrupted before it finished)\n"
            elif (out / "run.log").is_file():
                log = (out / "run.log").read_text(errors="replace")
            if work.exists():
                shutil.rmtree(work)
            work.mkdir(parents=True)
            if log is not None:
                (work / "run.log").write_text(log)
        else:
            out.mkdir(parents=True, exist_ok=True)
    replacing = comm.bcast(replacing, root=0)
    ctx = RunContext(scene, work, comm, Progress(comm, verbosity, work / "run.log"), stop_after,
                     resolved=res_scene, overwrite=overwrite, replacing=replacing)
    t_all = time.perf_counter()
    ctx.progress.info(f"scene '{scene.name}': solve {scene.solve} on {comm.size} rank(s) → {out}"
                      f" (fingerprint {fp[:12]})")
    manifest = {"name": scene.name, "fingerprint": fp, "resolved": res_scene,
                "scene_file": str(scene_file) if scene_file else None,
                "kind": "single" if single else "family"}
    summary = {"scene": scene.as_dict(), "scene_file": manifest["scene_file"],
               "versions": versions(comm), "fingerprint": fp, "status": "running"}
    io.write_json(work / MANIFEST, manifest, comm)
    io.write_json(work / "summary.json", summary, comm)  # (a killed run leaves "running")
    status, failure = "finished", None
    try:
        chain = tuple(scene.solve)
        if chain == ("revolution",):
            run_revolution(ctx)
        elif chain[0] == "inverse" and scene.family is not None:
            run_inverse_family(ctx)
        elif chain[0] == "inverse":
            run_inverse(ctx)
        elif chain == ("activate",) and scene.family is not None:
            run_activate_family(ctx)
        elif chain == ("activate",):
            run_activate(ctx)
        elif chain == ("relax",):
            run_relax(ctx)
    except StopRequested as e:
        status = "stopped"
        ctx.progress.info(str(e))
        summary["stop_reason"] = str(e)
    except BaseException as e:  # noqa: B902 (recorded, then raised again)
        status, failure = "failed", e
        known = isinstance(e, SolveFailed) or _library_input_error(e)
        msg = _scene_message(e) if known else f"{type(e).__name__}: {e}"
        summary["error"] = {"step": ctx.step, "message": msg, "type": type(e).__name__}
        ctx.progress.info(f"FAILED in step '{ctx.step}': {msg}")
        if not known and comm.rank == 0:
            import traceback

            with open(work / "run.log", "a") as f:
                f.write(traceback.format_exc())
    finally:
        ctx.timings["total"] = time.perf_counter() - t_all
        converged = _all_converged(ctx.results)
        summary.update(status=status, converged=converged, timings_s=ctx.timings, built=ctx.built,
                       results=ctx.results, files=sorted(set(ctx.files)),
                       warnings=_all_warnings(ctx.results))
        summary.update(_verdict(ctx.results))
        ctx.progress.info(f"{status}: converged={summary['converged']}, solved="
                          f"{summary['solved']}, {ctx.timings['total']:.1f} s; summary in "
                          f"{out / 'summary.json'}")
        if single:
            # where the last finished results go is known before the move: say it first
            prev = None
            if status == "failed" and comm.rank == 0 and out.exists():
                if (out / "previous").is_dir() or _read_json(out / "summary.json").get(
                        "status") == "finished":
                    prev = "previous/"
            summary["previous_results"] = comm.bcast(prev, root=0)
        io.write_json(work / "summary.json", summary, comm)
        comm.barrier()
        if single:
            _publish(work, out, status, comm)
            comm.barrier()
    if status == "stopped":
        raise StopRequested(summary["stop_reason"])
    if failure is not None:
        from .metric import MetricInputError
        from .userdata import UserDataError

        if isinstance(failure, (SceneError, SolveFailed, UserDataError, MetricInputError)) \
                or not _library_input_error(failure):
            raise failure
        raise SceneError(f"{ctx.step}: {_scene_message(failure)}") from failure
    return summary


def inverse_solved(res) -> bool:
    """Whether an inverse result is a solution (``InverseResult.solved``: W_s < 1e-2 in
    ≥ 99 % of the cells and the pin reached); results without that field are judged here by
    the same default criteria."""
    s = getattr(res, "solved", None)
    if s is None:
        return bool(res.converged and res.stats.get("frac_ws_lt_1e-2", 0.0) >= 0.99)
    return bool(s)


def _step_verdict(r: dict) -> str:
    """One step's verdict from its summary: solved / not a solution / converged / not
    converged / skipped."""
    if "skipped" in r:
        return "skipped: " + str(r["skipped"])
    if not r.get("converged"):
        return f"not converged ({r.get('reason')})"
    if "solved" in r:
        return "solved" if r["solved"] else f"not a solution ({r.get('reason')})"
    return "converged"


def _verdict(results: dict) -> dict:
    """``solved`` (every inverse result a solution; None without an inverse step) and
    ``steps``: per step of the chain its verdict (families: counted over the members)."""
    steps, inv = {}, []

    def one(key, r, where=""):
        if not isinstance(r, dict) or not r:
            return
        v = _step_verdict(r)
        steps.setdefault(key, []).append(f"{where}{v}")
        if key == "inverse" and r.get("converged") is not None:
            inv.append(bool(r.get("solved", False)) and bool(r.get("converged")))

    for key in ("inverse", "activate", "relax", "check"):
        if key in results:
            one(key, results[key])
    for m in results.get("family", []):
        if m.get("status") == "not finished":
            steps.setdefault("members", []).append(f"{m['dir']}: not finished")
            continue
        if "stats" in m:
            one("inverse", m, f"{m['dir']}: ")
            for key in ("activate", "check"):
                if key in m:
                    one(key, m[key], f"{m['dir']}: ")
        elif "n_steps" in m or "ok" in m:
            one("activate" if "n_steps" in m else "revolution",
                dict(m, converged=m.get("converged", m.get("ok"))), f"{m['dir']}: ")
    out = {}
    for key, vs in steps.items():
        if len(vs) == 1 and not vs[0].startswith("members/"):
            out[key] = vs[0]
        else:
            good = sum(v.split(": ", 1)[-1] in ("solved", "converged") for v in vs)
            out[key] = {"ok": good, "of": len(vs), "members": vs}
    return {"solved": (all(inv) if inv else None), "steps": out}


def _all_warnings(results) -> list:
    """Every shape-check warning of the run (members prefixed with their folder)."""
    out = []

    def walk(x, where):
        if isinstance(x, dict):
            where = f"{x['dir']}: " if "dir" in x else where
            out.extend(f"{where}{w}" for w in x.get("warnings", []))
            for k, v in x.items():
                if k != "warnings":
                    walk(v, where)
        elif isinstance(x, list):
            for v in x:
                walk(v, where)

    walk(results, "")
    return out


def _all_converged(results):
    flags = []

    def walk(x):
        if isinstance(x, dict):
            if "converged" in x and isinstance(x["converged"], (bool, np.bool_)):
                flags.append(bool(x["converged"]))
            if "ok" in x and isinstance(x["ok"], (bool, np.bool_)):
                flags.append(bool(x["ok"]))
            for k, v in x.items():
                if k not in ("minimiser",):
                    walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    walk(results)
    return all(flags) if flags else None


# -- inverse -------------------------------------------------------------------------------
def _make_inverse(ctx, target):
    from . import inverse

    s = ctx.scene
    t0 = time.perf_counter()
    flat_c = None
    if s.director.name == "file":
        mesh = target.mesh
        X = target.X if target.X is not None else inverse._plane_projection(mesh)
        flat_c = _owned_flat_triangles(mesh, X).mean(axis=1)
    director = build_director(s, target.mesh, flat_c)
    pin = None
    if s.inverse.pin:
        curve = target.reference
        if s.inverse.pin_outline:
            from . import meshing, userdata

            path = _resolve(s, s.inverse.pin_outline, "[inverse] pin_outline")
            curve = meshing.Polygon(userdata.read_outline(path).tolist())
            ctx.built["pin_outline"] = str(path)
        loops = target.params.get("boundary_loops", 1)
        if loops != 1:
            raise SceneError(f"[inverse] pin: the target has {loops} boundary loops; pinning "
                             "onto one outline needs a sheet with a single boundary")
        pin = inverse.Pin(curve, stiffness=s.inverse.pin_stiffness)
    prob = inverse.InverseProblem(target, director, s.material.nu, s.material.Gamma, pin,
                                  s.inverse.quadrature_degree)
    ctx.timed("build_inverse_forms", t0)
    ctx.built.update(inverse_forms=True, pin_form=prob.k_pin is not None,
                     director=director.name)
    return prob, director


def _inverse_outputs(ctx, folder, target, res, label=""):
    """λ and W_s on the target and on the flat sheet: XDMF, PNGs, lambda_grid."""
    from . import io, plotting

    s, comm = ctx.scene, ctx.comm
    mesh = target.mesh
    files = []
    tri = _owned_flat_triangles(mesh, res.flat_positions)
    if s.output.xdmf:
        io.write_xdmf(folder / "target.xdmf", mesh, {"lambda": res.lam_cells, "W_s": res.ws_cells})
        x_saved = mesh.geometry.x.copy()
        mesh.geometry.x[:, :2] = res.flat_positions
        mesh.geometry.x[:, 2] = 0.0
        try:
            io.write_xdmf(folder / "flat.xdmf", mesh, {"lambda": res.lam_cells,
                                                       "W_s": res.ws_cells})
        finally:
            mesh.geometry.x[:] = x_saved
        files += ["target.xdmf", "flat.xdmf"]
    if s.output.png:
        from . import compat

        nodes = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
        z = mesh.geometry.x[nodes][:, :, 2].mean(axis=1)
        plotting.surface_png(folder / "target.png", mesh, z, title=f"target {label}",
                             scalar_name="z")
        flat = np.column_stack([res.flat_positions, np.zeros(len(res.flat_positions))])
        plotting.surface_png(folder / "lambda_flat.png", mesh, res.lam_cells, positions=flat,
                             title=f"lambda(x, y) {label}", scalar_name="lambda", view="xy")
        plotting.surface_png(folder / "ws_flat.png", mesh,
                             np.log10(np.maximum(res.ws_cells, 1e-12)), positions=flat,
                             title=f"log10 W_s {label}", scalar_name="log10 W_s", view="xy",
                             cmap="magma")
        files += ["target.png", "lambda_flat.png", "ws_flat.png"]
    files += write_lambda_grid(folder, tri, res.lam_cells, s.output.lambda_grid, comm,
                               title=f"λ(x, y) {label}")
    return files


def _inverse_summary(res, target):
    out = res.summary()
    out["n_cells"] = res.stats.get("n_cells")
    out["target"] = {"name": target.name, "params": target.params}
    out["solved"] = inverse_solved(res)
    if res.converged and not out["solved"]:
        frac = res.stats.get("frac_ws_lt_1e-2", float("nan"))
        why = res.reason.split("not solved: ", 1)[1] if "not solved: " in res.reason else (
            f"W_s < 0.01 in only {100 * frac:.2f} % of cells (needs 99 %)")
        out.setdefault("warnings", []).append(f"the inverse minimum is not a solution: {why}")
    return out


def _forward_after_inverse(ctx, folder, target, res, director):
    """The rest of the chain after an inverse solve: 'activate' (the λ pattern on its flat
    sheet, compared with the target) or 'relax', 'activate' (shell.check_design); None when
    the chain ends at the inverse or the solve failed (nothing to simulate)."""
    chain = tuple(ctx.scene.solve)
    if len(chain) == 1:
        return None
    if not res.converged:
        ctx.progress.info("inverse did not converge: its pattern is not simulated")
        return {"skipped": "the inverse solve did not converge"}
    if chain == ("inverse", "relax", "activate"):
        return run_check(ctx, folder, target, res, director)
    from .inverse import flat_sheet

    sheet = flat_sheet(target, res, director)
    ctx.built["flat_mesh_from_inverse"] = True
    if ctx.scene.activate.sheet == "domain":
        from .inverse import carry_pattern

        mesh = _flat_mesh(ctx)
        cut = carry_pattern(sheet, mesh, _flat_domain(ctx.scene))
        summ = run_activate(ctx, folder, flat_mesh=mesh, lam=cut.lam,
                            director=build_director(ctx.scene, None, _centroids(mesh)),
                            target_positions=cut.target_of)
        summ["coverage"] = cut.coverage  # of the target's area, by the [domain]
        return summ
    extra = _from_base_kw(ctx, target, sheet) if ctx.scene.activate.start == "base" else {}
    return run_activate(ctx, folder, flat_mesh=sheet.mesh, lam=sheet.lam,
                        director=sheet.director, target_positions=sheet.target_of,
                        extra_kw=extra)


def run_inverse(ctx):
    s, comm = ctx.scene, ctx.comm
    ctx.step = "build target"
    t0 = time.perf_counter()
    target = build_target(s, comm, ctx=ctx)
    ctx.timed("build_target", t0)
    n = comm.allreduce(target.mesh.topology.index_map(2).size_local)
    ctx.built["target_cells"] = n
    ctx.progress.info(f"target '{target.name}': {n} triangles")
    ctx.step = "build inverse forms"
    prob, director = _make_inverse(ctx, target)
    ctx.step = "inverse"
    ctx.progress.info("inverse solve ...")
    t0 = time.perf_counter()
    res = prob.solve(_options(s.inverse))
    ctx.timed("inverse", t0)
    ctx.progress.info(f"inverse: converged={res.converged} ({res.reason}), {res.iterations} "
                      f"iterations, {res.time:.2f} s; W_s<0.01 in "
                      f"{100 * res.stats['frac_ws_lt_1e-2']:.2f} % of cells")
    ctx.results["inverse"] = _inverse_summary(res, target)
    for w in ctx.results["inverse"].get("warnings", []):
        ctx.progress.info(f"WARNING: {w}")
    ctx.step = "inverse outputs"
    t0 = time.perf_counter()
    ctx.files += _inverse_outputs(ctx, ctx.out, target, res)
    ctx.timed("outputs", t0)
    ctx.step = "/".join(s.solve[1:]) or "inverse outputs"
    fwd = _forward_after_inverse(ctx, ctx.out, target, res, director)
    if fwd is not None and tuple(s.solve) == ("inverse", "relax", "activate"):
        ctx.results["check"] = fwd
        ctx.files += fwd.get("files", [])


def _global_node_ids(mesh):
    return np.asarray(mesh.geometry.input_global_indices, np.int64)


# -- inverse family (resumable) ------------------------------------------------------------
def _save_state(path, prob, comm):
    """The solver's state exactly: u per geometry node and s = log λ per cell (the state
    vector's values, not λ: exp/log would not round-trip bit for bit), indexed by the mesh's
    input numbering (independent of the number of ranks)."""
    mesh = prob.mesh
    from . import compat

    n_own_nodes = mesh.geometry.index_map().size_local
    n_own = compat.owned_cells(mesh)
    ids = _gather_rows(comm, _global_node_ids(mesh)[:n_own_nodes])
    U = _gather_rows(comm, prob.node_positions()[:n_own_nodes])
    O = _gather_rows(comm, np.asarray(mesh.topology.original_cell_index[:n_own]))
    s_dofs = prob.W.sub(1).dofmap.list.array.reshape(-1)[:n_own]
    S = _gather_rows(comm, prob.w.x.array[s_dofs].copy())
    if comm.rank == 0:
        u = np.zeros((int(ids.max()) + 1, 2))
        u[ids] = U
        sg = np.zeros(int(O.max()) + 1)
        sg[O] = S
        np.savez(path, u=u, s=sg, lam=np.exp(sg))


def _load_state(path, prob, comm):
    """Restore a state saved by :func:`_save_state` exactly (every rank's owned and ghost
    values)."""
    mesh = prob.mesh
    data = None
    if comm.rank == 0:
        z = np.load(path)
        data = (z["u"], z["s"] if "s" in z.files else np.log(z["lam"]))
    u, sg = comm.bcast(data, root=0)
    xy = u[_global_node_ids(mesh)]
    prob.reset(flat_xy=xy, lam=1.0)
    n_loc = len(mesh.topology.original_cell_index)
    s_dofs = prob.W.sub(1).dofmap.list.array.reshape(-1)[:n_loc]
    prob.w.x.array[s_dofs] = sg[np.asarray(mesh.topology.original_cell_index)]
    prob.w.x.scatter_forward()


def _continuation_paths(values, start) -> dict:
    """value → the values a continuation family passes through from ``start`` to it."""
    paths = {start: [start]}
    for side in (+1, -1):
        chain = [start]
        for v in sorted((x for x in values if side * (x - start) > 0),
                        key=lambda x: abs(x - start)):
            chain = chain + [v]
            paths[v] = chain
    return paths


def run_inverse_family(ctx):
    """An inverse family by continuation from ``[family] start``, outward on each side; each
    member written atomically with its exact solver state, so that a resumed family continues
    from the state an uninterrupted run would have (bit for bit on the same ranks)."""
    from . import targets
    from .minimise import follow_path

    s, comm, fam = ctx.scene, ctx.comm, ctx.scene.family
    values = sorted(set(float(v) for v in fam.values) | {float(fam.start)})
    paths = _continuation_paths(values, float(fam.start))
    names = {v: ctx.add_member(_member_dir(fam.parameter, v), fam.parameter, v, paths[v])
             for v in values}
    _prepare_family_folder(ctx)
    done = {v: ctx.is_finished(names[v]) for v in values}
    if all(done.values()):  # nothing to solve, nothing built
        ctx.progress.info(f"family {fam.parameter} ∈ {values}: every member finished before")
        ctx.results["family"] = _collect_members(ctx.out, [names[v] for v in values],
                                                 ctx.members)
        if comm.rank == 0:
            _family_table(ctx, values, names)
        return
    ctx.step = "build target"
    t0 = time.perf_counter()
    target = build_target(s, comm, {fam.parameter: fam.start}, ctx=ctx)
    ctx.timed("build_target", t0)
    n = comm.allreduce(target.mesh.topology.index_map(2).size_local)
    ctx.built["target_cells"] = n
    ctx.step = "build inverse forms"
    prob, director = _make_inverse(ctx, target)
    base_params = dict(s.target.params)

    def set_member(v):
        _, R = _target_map(s.target.kind, dict(base_params, **{fam.parameter: v}), s.material,
                           ctx)
        targets.remap(target, R, params={fam.parameter: v})

    def member_converged(v):
        ok = _read_json(ctx.out / "members" / names[v] / "summary.json").get("converged") \
            if comm.rank == 0 else None
        return bool(comm.bcast(ok, root=0))

    opt = _options(s.inverse)
    n_total, n_done = len(values), sum(done.values())
    ctx.progress.info(f"family {fam.parameter} ∈ {values}: {n} triangles, {n_done} of "
                      f"{n_total} members already finished")
    i_member = [n_done]
    spent = [0.0]  # time in record(): outputs and simulations, not the inverse solves

    def record(v, res, extra):
        """Write one finished member atomically."""
        from . import io

        t_rec = t0 = time.perf_counter()
        ctx.step = f"{names[v]}: outputs"
        w = _MemberWriter(ctx.out, names[v], comm)
        label = f"{fam.parameter} = {v:+.3f}"
        files = _inverse_outputs(ctx, w.tmp, target, res, label)
        _save_state(w.tmp / "state.npz", prob, comm)
        summ = dict(_inverse_summary(res, target), **extra, member=v, files=files + ["state.npz"],
                    **ctx.member_record(names[v]))
        ctx.timed("outputs", t0)
        ctx.step = f"{names[v]}: {'/'.join(s.solve[1:]) or 'outputs'}"
        fwd = _forward_after_inverse(ctx, w.tmp, target, res, director)  # timed inside
        if fwd is not None:
            summ["check" if len(s.solve) == 3 else "activate"] = fwd
            summ["files"] += fwd.get("files", [])
        t0 = time.perf_counter()
        io.write_json(w.tmp / "summary.json", summ, comm)
        w.commit()
        ctx.timed("outputs", t0)
        spent[0] += time.perf_counter() - t_rec
        i_member[0] += 1
        verdict = "" if summ["solved"] or not res.converged else " (not a solution)"
        ctx.progress.bar(i_member[0], n_total, f"{label}: converged={res.converged}{verdict}, "
                         f"{res.iterations} its, {res.time:.2f} s, W_s<0.01 in "
                         f"{100 * res.stats['frac_ws_lt_1e-2']:.2f} %")
        ctx.member_done()

    start = float(fam.start)
    t0 = time.perf_counter()
    try:
        ctx.step = f"{names[start]}: inverse"
        if done[start]:
            ctx.progress.info(f"{names[start]}: finished before, skipped (state loaded)")
            set_member(start)
            _load_state(ctx.out / "members" / names[start] / "state.npz", prob, comm)
            start_ok = member_converged(start)
        else:
            set_member(start)
            prob.reset()
            res = prob.solve(opt)
            start_ok = res.converged
            record(start, res, {"path": "solved from the reference flattening"})
        start_state = prob.problem.state_vector()
        for side in (+1, -1):
            prob.problem.set_state(start_state)
            set_member(start)
            prev, alive, state_from = start, start_ok, None
            for v in sorted((x for x in values if side * (x - start) > 0),
                            key=lambda x: abs(x - start)):
                if not alive:
                    ctx.progress.info(f"{names[v]}: not reached (an earlier member failed)")
                    continue
                if done[v]:
                    ctx.progress.info(f"{names[v]}: finished before, skipped")
                    prev, state_from = v, v
                    alive = member_converged(v)
                    continue
                if state_from is not None:
                    set_member(state_from)
                    _load_state(ctx.out / "members" / names[state_from] / "state.npz", prob,
                                comm)
                    state_from = None
                ctx.step = f"{names[v]}: inverse"
                ctx.progress.detail(f"continuation {fam.parameter}: {prev:+.4f} → {v:+.4f}")
                t1 = time.perf_counter()
                path = follow_path(prob.problem, set_member, t_end=v, t_start=prev, dt=fam.dt,
                                   dt_max=fam.dt, options=opt)
                ok = bool(path.converged and path.steps and path.steps[-1].result.converged)
                res = prob.result(ok, path.reason, path.iterations, prob.problem.energy())
                res.time = time.perf_counter() - t1
                prob.judge(res)
                record(v, res, {"path": {"from": prev, "steps": [st.t for st in path.steps],
                                         "failed_steps": path.n_failed}})
                alive, prev = res.converged, v
    finally:
        ctx.timings["inverse"] = ctx.timings.get("inverse", 0.0) + (
            time.perf_counter() - t0 - spent[0])
        ctx.results["family"] = _collect_members(ctx.out, [names[v] for v in values],
                                                 ctx.members)
        if comm.rank == 0:  # (a table, not a picture: written whatever [output] png says)
            _family_table(ctx, values, names)


def _collect_members(root, names, members=None):
    """Every member's summary (``members``: folder → record; a member made with other
    parameters counts as not finished)."""
    out = []
    for nm in names:
        p = Path(root) / "members" / nm / "summary.json"
        d = _read_json(p) if p.exists() else {}
        fp = (members or {}).get(nm, {}).get("fingerprint")
        if d and (fp is None or d.get("fingerprint") == fp):
            d.pop("minimiser", None)
            out.append(dict(d, dir=f"members/{nm}"))
        else:
            out.append({"dir": f"members/{nm}", "status": "not finished",
                        **(members or {}).get(nm, {})})
    return out


def _family_table(ctx, values, names):
    """``family_table.md``: per member the inverse solve's convergence and W_s statistics, and
    (chains that simulate the pattern) the activation's distance to the target or to the
    target's bend relaxation, relative to the shape's size."""
    from .io import atomic_write_text

    checked = any("check" in m or "activate" in m for m in ctx.results["family"])
    head = ("| member | converged | iterations | time (s) | W_s<0.01 | W_s<0.001 | max W_s | λ min "
            "| λ max |")
    if any("check" in m for m in ctx.results["family"]):
        head += " simulated | RMS activation↔relaxation | relaxation↔target |"
    elif checked:
        head += " simulated | RMS activation↔target | coverage of the target |"
    rows = [head, "|---" * (head.count("|") - 1) + "|"]
    for m in ctx.results["family"]:
        st = m.get("stats", {})
        if not st:
            rows.append(f"| {m['dir']} | not finished |" + " |" * (head.count("|") - 3))
            continue
        row = (f"| {m['dir']} | {m['converged']} | {m['iterations']} | {m['time_s']:.2f} | "
               f"{100 * st['frac_ws_lt_1e-2']:.2f} % | {100 * st['frac_ws_lt_1e-3']:.2f} % | "
               f"{st['ws_max']:.3g} | {st['lam_min']:.3f} | {st['lam_max']:.3f} |")
        if checked:
            c = m.get("check") or {}
            a = m.get("activate") or {}
            if "rms_activation_to_relaxation" in c:
                row += (f" {c['converged']} | {c['rms_activation_to_relaxation']:.2e} | "
                        f"{c['rms_relaxation_to_target']:.2e} |")
            elif "distance_to_target" in a:
                d = a["distance_to_target"]
                cov = f"coverage {100 * a['coverage']:.1f} %" if "coverage" in a else ""
                row += f" {a['converged']} | {d['rms'] / d['target_size']:.2e} | {cov} |"
            else:
                row += f" {c.get('skipped') or a.get('skipped') or '-'} | | |"
        rows.append(row)
    atomic_write_text(ctx.out / "family_table.md", "\n".join(rows) + "\n")
    ctx.files.append("family_table.md")


# -- forward activation ---------------------------------------------------------------------
def _flat_domain(scene):
    from . import meshing

    d = scene.domain
    if d.rim > 0:
        return meshing.Disk(d.rim * _natural_radius(scene))
    return {"disk": lambda: meshing.Disk(d.radius), "annulus": lambda: meshing.Annulus(d.r_in,
                                                                                      d.r_out),
            "ellipse": lambda: meshing.Ellipse(d.a, d.b),
            "rectangle": lambda: meshing.Rectangle(d.length, d.height),
            "pill": lambda: meshing.Pill(d.length, d.height)}[d.shape]()


def _natural_radius(scene) -> float:
    """The radius of the disk a design director is defined on: r_max of a revolution design,
    x_max of the smooth sphere design ([domain] rim is a fraction of it)."""
    from . import curvature, revolution

    d, m = scene.director, scene.material
    if d.name == "paraboloid":
        return revolution.paraboloid_director(m.Lambda, m.nu, d.params.get("a", 1.0)).r_max
    if d.name == "sphere_defect":
        return curvature.sphere_defect_director(d.params.get("R", 1.0), m.Lambda, m.nu).r_max
    return curvature.sphere_smooth_x_max(d.params.get("R", 1.0), m.Lambda, m.nu)


def _flat_mesh(ctx):
    """The flat sheet of a forward-only scene: [domain] at the asked size; a disk with
    ``mesh_in_metric`` gets triangles equilateral in diag(Λ², Λ^(−2ν)) (meshing.disk_in_metric:
    the hinge bending is isotropic in ā only on those)."""
    from . import meshing

    s, comm = ctx.scene, ctx.comm
    t0 = time.perf_counter()
    dom = _flat_domain(s)
    if s.domain.mesh_in_metric:
        m = s.material
        mesh = meshing.disk_in_metric(dom.radius, m.Lambda**2, m.Lambda**(-2 * m.nu),
                                      comm=comm, **_size_kw(s))
    else:
        embed = ([(0.0, 0.0)] if s.domain.embed_center and isinstance(dom, meshing.Disk)
                 else [])
        mesh = meshing.mesh_domain(dom, embed=embed, comm=comm, **_size_kw(s))
    ctx.timed("build_flat_mesh", t0)
    ctx.built["flat_domain"] = f"{type(dom).__name__}" + (
        f"(radius {dom.radius:.6g})" if isinstance(dom, meshing.Disk) else "")
    return mesh


def _activation_lam(ctx, centroids):
    """(λ per cell or uniform, lam_path or None, a label) of [activate] lam."""
    from . import revolution as rv
    from . import userdata

    s, a = ctx.scene, ctx.scene.activate
    if a.lam == "file":
        path = _resolve(s, a.lam_file, "[activate] lam_file")
        table = userdata._load_table(path, "λ")
        if table.ndim == 1:
            raise SceneError(f"[activate] lam_file {a.lam_file}: give columns x, y, lambda "
                             "(e.g. a lambda_grid.csv); a per-cell column has no mesh to "
                             "belong to here")
        return userdata.load_point_field(path, "λ", positive=True)(centroids), None, "from file"
    if a.lam == "hyperbolic":
        def lam_path(t, xy):  # λ = 4/(4 − |K t| r²): the hyperbolic plane of curvature K t
            if t == 0:
                return np.ones(len(xy))
            return rv.conformal_factor_hyperbolic(np.hypot(xy[:, 0], xy[:, 1]), t * a.K)
        return lam_path(1.0, centroids), lam_path, f"hyperbolic, K = 0 → {a.K:g}"
    if a.lam == "revolution":
        r = s.revolution
        d = rv.paraboloid_director(s.material.Lambda, s.material.nu,
                                   s.director.params.get("a", 1.0))
        tau_end = s.director.params.get("a", 1.0)
        prot = _rev_protocol(r, d, s.material.Lambda)
        lam_path = rv.lambda_path(d, s.material.nu, prot, np.linspace(0, d.r_max, r.n_r),
                                  tau_end=tau_end)
        return (lam_path(1.0, centroids), lam_path,
                f"λ(r, τ) of z_τ = τρ²/2, τ = 0 → {tau_end:g} ({r.protocol} protocol)")
    return s.material.Lambda, None, f"uniform Λ = {s.material.Lambda:g}"


def _activate_kw(ctx, folder_label=""):
    """The options of [activate] for shell.activate, with a progress bar over the path."""
    from . import shell

    a = ctx.scene.activate

    def on_step(t, res):
        ctx.progress.bar(int(round(100 * t)), 100, f"activation{folder_label} t = {t:.3f}: "
                         f"{res.iterations} its ({res.method}), {res.time:.2f} s")

    kw = dict(keep_states=a.keep_states, dt=a.dt, dt_min=a.dt_min, dt_max=a.dt_max,
              coarse=None if a.coarse == "none" else "auto",
              thickness_path=None if a.thickness_path == "none" else (
                  shell.auto_thickness_path(a.thickness, start=a.path_thickness)
                  if a.path_thickness > 0 else "auto"),
              method=a.method, max_it=a.max_it, perturbation=a.perturbation, seed=a.seed,
              branches=a.branches or "auto", on_step=on_step)
    if a.t_values:
        kw["t_values"] = [float(v) for v in a.t_values]
    return kw


def _centroids(mesh):
    from . import compat

    nodes = compat.cell_geometry_nodes(mesh)[: compat.owned_cells(mesh)]
    return mesh.geometry.x[nodes][:, :, :2].mean(axis=1)


def run_activate(ctx, folder=None, flat_mesh=None, lam=None, director=None,
                 target_positions=None, extra_kw=None):
    """Activate a flat sheet ([domain], or the flat sheet of an inverse solution) and write
    the results into ``folder`` (default: the run folder); returns the summary."""
    from . import compat, shell

    s, comm, a = ctx.scene, ctx.comm, ctx.scene.activate
    folder = ctx.out if folder is None else Path(folder)
    if folder == ctx.out:
        ctx.step = "activate"
    if flat_mesh is None:
        flat_mesh = _flat_mesh(ctx)
    n_own = compat.owned_cells(flat_mesh)
    centroids = _centroids(flat_mesh)
    if director is None:
        director = build_director(s, None, centroids)
    lam_path, label = None, "per cell (inverse)"
    if lam is None:
        lam, lam_path, label = _activation_lam(ctx, centroids)
    t0 = time.perf_counter()
    sh = shell.Shell(flat_mesh, a.thickness)
    ctx.timed("build_shell", t0)
    n = comm.allreduce(n_own)
    ctx.built.update(shell=True, shell_cells=n)
    ctx.progress.info(f"activation: {n} triangles, t = {a.thickness}, λ: {label}")
    t0 = time.perf_counter()
    kw = dict(_activate_kw(ctx), lam_path=lam_path)
    kw.update(extra_kw or {})
    res = shell.activate(flat_mesh, director, s.material.nu, lam, a.thickness, shell=sh, **kw)
    ctx.timed("activate", t0)
    summ = res.summary()
    ctx.progress.info(f"activation: converged={res.converged} ({res.reason}), {len(res.steps)} "
                      f"steps, {res.iterations} its, {res.time:.1f} s")
    summ.update(_shape_checks(s, res, director, lam, lam_path, target_positions, comm))
    for w in summ.get("warnings", []):
        ctx.progress.info(f"WARNING: {w}")
    t0 = time.perf_counter()
    lam_cells = np.broadcast_to(np.asarray(lam, float), (n_own,)).copy()
    summ["files"] = _forward_outputs(ctx, folder, sh, res, lam_cells, "activated")
    ctx.timed("outputs", t0)
    if folder == ctx.out:
        ctx.results["activate"] = summ
        ctx.files += summ["files"]
    return summ


def run_activate_family(ctx):
    """A family of activations: one [material] or [activate] value varied (FORWARD_FAMILY),
    each member activated from flat into its own folder, written atomically and skipped on a
    rerun once finished."""
    import copy

    from . import io

    s, comm, fam = ctx.scene, ctx.comm, ctx.scene.family
    values = list(dict.fromkeys(float(v) for v in fam.values))
    names = {v: ctx.add_member(_member_dir(fam.parameter, v), fam.parameter, v)
             for v in values}
    _prepare_family_folder(ctx)
    done = {v: ctx.is_finished(names[v]) for v in values}
    n_done = sum(done.values())
    ctx.progress.info(f"family of activations, {fam.parameter} ∈ {values}: {n_done} of "
                      f"{len(values)} members finished before")
    i = n_done
    try:
        for v in values:
            if done[v]:
                ctx.progress.info(f"{names[v]}: finished before, skipped")
                continue
            ctx.step = f"{names[v]}: activate"
            member = copy.deepcopy(s)
            setattr(getattr(member, FORWARD_FAMILY[fam.parameter]), fam.parameter, v)
            w = _MemberWriter(ctx.out, names[v], comm)
            sub = dataclasses.replace(ctx, scene=member)
            try:
                summ = run_activate(sub, w.tmp)
            finally:
                ctx.step = sub.step
            io.write_json(w.tmp / "summary.json", dict(summ, member=v,
                                                       **ctx.member_record(names[v])), comm)
            w.commit()
            i += 1
            ctx.progress.bar(i, len(values), f"{fam.parameter} = {v:g}: converged="
                             f"{summ['converged']}, {summ['iterations']} its, "
                             f"{summ['time_s']:.1f} s")
            ctx.member_done()
    finally:
        ctx.results["family"] = _collect_members(ctx.out, [names[v] for v in values],
                                                 ctx.members)
        if comm.rank == 0:
            _forward_family_table(ctx)


def _check_line(m) -> str:
    """The shape check of a forward member, in a few words."""
    if m.get("cone_angle_deg") is not None:
        return (f"cone β {m['cone_angle_deg']:.3f}° (theory {m['cone_angle_theory_deg']:.3f}°)")
    for key, q in (("sphere_fit", "radius"), ("paraboloid_fit", "a")):
        if key in m:
            return f"{key} {q} {m[key][q]:.4f} (error {100 * m[key]['relative_error']:+.2f} %)"
    if "rim_modes" in m:
        return f"{m['rim_modes']['lobes']} lobes, height {m['rim_modes']['height']:.3f}"
    return m.get("shape_check_error", "")


def _forward_family_table(ctx):
    from .io import atomic_write_text

    rows = ["| member | converged | steps | iterations | time (s) | check |",
            "|---|---|---|---|---|---|"]
    for m in ctx.results["family"]:
        if "converged" not in m:
            rows.append(f"| {m['dir']} | not finished | | | | |")
            continue
        rows.append(f"| {m['dir']} | {m['converged']} | {m['n_steps']} | {m['iterations']} | "
                    f"{m['time_s']:.1f} | {_check_line(m)} |")
    atomic_write_text(ctx.out / "family_table.md", "\n".join(rows) + "\n")
    ctx.files.append("family_table.md")


def _shape_checks(s, res, director, lam, lam_path, target_positions, comm):
    """What the scene's design predicts, measured on the activated shape: the target (inverse
    chain), the cone angle (azimuthal, uniform λ), the sphere radius (sphere designs), the
    paraboloid (paraboloid design), the rim's lobes (hyperbolic path)."""
    from mpi4py import MPI

    from . import analysis, revolution

    out = {}
    if target_positions is not None:
        Q = target_positions(res.reference)
        out["distance_to_target"] = analysis.distance(res.positions, Q, comm)
        P = np.vstack(comm.allgather(np.asarray(Q)))
        out["distance_to_target"]["target_size"] = float(np.ptp(P, axis=0).max())
    name, uniform = s.director.name, np.ndim(lam) == 0 and lam_path is None
    try:
        if name == "azimuthal" and uniform:
            out["cone_angle_deg"] = math.degrees(analysis.cone_angle(res.positions, comm))
            out["cone_angle_theory_deg"] = math.degrees(float(revolution.cone_angle(
                float(lam), s.material.nu)))
        elif name in ("sphere_defect", "sphere_smooth") and uniform:
            # the defect design's tip (a spindle's apex off λ = Λ) is left out of the fit
            r = np.hypot(res.reference[:, 0], res.reference[:, 1])
            r_disk = comm.allreduce(float(r.max(initial=0.0)), op=MPI.MAX)
            keep = r > 0.3 * r_disk if name == "sphere_defect" else np.ones(len(r), bool)
            fit = analysis.sphere_fit(res.positions[keep], comm)
            R = s.director.params.get("R", 1.0)
            out["sphere_fit"] = {"radius": fit.params["radius"], "rms": fit.rms,
                                 "design_radius": R,
                                 "relative_error": fit.params["radius"] / R - 1}
        elif name == "paraboloid" and (uniform or s.activate.lam == "revolution"):
            fit = analysis.paraboloid_fit(res.positions, comm)
            a = s.director.params.get("a", 1.0)
            out["paraboloid_fit"] = {"a": fit.params["a"], "rms": fit.rms, "design_a": a,
                                     "relative_error": fit.params["a"] / a - 1}
        elif s.activate.lam == "hyperbolic":
            r = np.hypot(res.reference[:, 0], res.reference[:, 1])
            r_disk = comm.allreduce(float(r.max(initial=0.0)), op=MPI.MAX)
            out["rim_modes"] = analysis.rim_modes(res.positions, res.reference, r_disk, comm)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as e:
        # a fit that fails on a shape far from the prediction: report it, do not fail the run
        out["shape_check_error"] = f"{type(e).__name__}: {e}"
    warn = []
    if "shape_check_error" in out:
        warn.append(f"the shape check failed ({out['shape_check_error']})")
    if "cone_angle_deg" in out and abs(out["cone_angle_deg"] - out["cone_angle_theory_deg"]) > \
            CHECK_TOL["cone_deg"]:
        warn.append(f"the cone's semi-angle {out['cone_angle_deg']:.2f}° is "
                    f"{out['cone_angle_deg'] - out['cone_angle_theory_deg']:+.2f}° off "
                    f"arcsin Λ^(1+ν) = {out['cone_angle_theory_deg']:.2f}°")
    for key, q, what in (("sphere_fit", "radius", "sphere radius"),
                         ("paraboloid_fit", "a", "paraboloid's a")):
        if key in out and abs(out[key]["relative_error"]) > CHECK_TOL["relative"]:
            warn.append(f"the fitted {what} {out[key][q]:.4f} is "
                        f"{100 * out[key]['relative_error']:+.1f} % off the design")
    if warn:
        out["warnings"] = [w + ": another branch (a metastable shape) or an under-resolved "
                           "mesh; refine, or change the start (perturbation, seed)" for w in warn]
    return out


def _forward_outputs(ctx, folder, sh, res, lam_cells, stem, positions=True):
    """Final shape (XDMF displacement, PNG), λ grid, and every kept state's positions."""
    import dolfinx

    from . import io, plotting

    s, comm = ctx.scene, ctx.comm
    files = []
    if s.output.xdmf:
        disp = dolfinx.fem.Function(sh.V, name="displacement")
        X3 = np.column_stack([sh.X, np.zeros(len(sh.X))])
        disp.x.array[:] = sh.w.x.array - X3.ravel()
        io.write_xdmf(folder / f"{stem}.xdmf", sh.mesh, {"lambda": lam_cells,
                                                        "W": sh.cell_stretch()},
                      functions=[disp])
        files.append(f"{stem}.xdmf")
    if s.output.png:
        plotting.surface_png(folder / f"{stem}.png", sh.mesh, sh.cell_stretch(),
                             positions=sh.geometry_positions(),
                             title=f"{stem}: {res.reason[:60]}", scalar_name="W")
        files.append(f"{stem}.png")
    from . import compat

    nodes = compat.cell_geometry_nodes(sh.mesh)[: sh.n_cells]
    tri = sh.mesh.geometry.x[nodes][:, :, :2]
    if np.all(np.isfinite(lam_cells)):  # (a bend relaxation programs a metric, not a λ)
        files += write_lambda_grid(folder, tri, lam_cells, s.output.lambda_grid, comm,
                                   title="programmed λ")
    if positions:
        files += _write_positions(ctx, folder, sh, res)
    return files


def _write_positions(ctx, folder, sh, res):
    """Every material point's 3D position at every kept step, nodes sorted by flat (x, y)."""
    fmt = ctx.scene.output.positions
    if fmt == "none":
        return []
    comm = ctx.comm
    states = res.states if res.states else [(res.t_reached, res.positions)]
    imap = sh.V.dofmap.index_map
    g_own = imap.local_range[0] + np.arange(sh.n_nodes)
    g_cells = np.asarray(imap.local_to_global(sh.cell_dofs[: sh.n_cells].ravel())).reshape(-1, 3)
    G = _gather_rows(comm, g_own)
    X = _gather_rows(comm, sh.X[: sh.n_nodes])
    C = _gather_rows(comm, g_cells)
    Ps = [_gather_rows(comm, p) for _, p in states]
    if comm.rank != 0:
        return []
    order = np.lexsort((X[:, 1], X[:, 0]))
    rank_of = np.empty(int(G.max()) + 1, dtype=np.int64)
    rank_of[G[order]] = np.arange(len(order))
    t = np.array([tt for tt, _ in states])
    P = np.stack([p[order] for p in Ps])
    cells = rank_of[C]
    if fmt == "npz":
        import tempfile

        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".npz")
        os.close(fd)
        np.savez(tmp, t=t, reference=X[order], positions=P, cells=cells)
        os.replace(tmp, folder / "positions.npz")
        return ["positions.npz"]
    from .io import atomic_write_text

    names = []
    for k, (tt, Pk) in enumerate(zip(t, P)):
        rows = np.column_stack([X[order], Pk])
        text = "x,y,X,Y,Z\n" + "\n".join(",".join(f"{v:.9g}" for v in r) for r in rows) + "\n"
        nm = f"step{k:03d}_t={tt:.4f}.csv"
        atomic_write_text(folder / "positions" / nm, text)
        names.append(f"positions/{nm}")
    return names


# -- the design checked by simulation (Figs 6–7, rows 2–3) ----------------------------------
def run_check(ctx, folder, target, res, director) -> dict:
    """Relax the target on the flat sheet of an inverse solution and activate its λ pattern
    (shell.check_design), both at [activate] thickness; write both shapes into ``folder``."""
    from . import shell
    from .inverse import flat_sheet

    s, a = ctx.scene, ctx.scene.activate
    t0 = time.perf_counter()
    sheet = flat_sheet(target, res, director)
    ctx.built["flat_mesh_from_inverse"] = True
    ctx.progress.info(f"check: relax the target and activate the λ pattern, t = {a.thickness}")
    kw = _activate_kw(ctx)
    if a.start == "base":
        kw.update(_from_base_kw(ctx, target, sheet))
    check = shell.check_design(sheet, s.material.nu, a.thickness, relax_kw=dict(
        method=s.relax.method, max_it=s.relax.max_it), **kw)
    ctx.built["activation_start"] = a.start
    ctx.timed("check", t0)
    summ = check.summary()
    ctx.built.update(shell=True, shell_cells=check.activated.shell.n_cells_global)
    ctx.progress.info(f"check: relax converged={check.relaxed.converged}, activation "
                      f"converged={check.activated.converged} ({check.activated.reason}); "
                      f"activation ↔ relaxation RMS {summ['rms_activation_to_relaxation']:.2e} "
                      f"of the size {check.size:.3g}")
    t0 = time.perf_counter()
    n_own = check.activated.shell.n_cells
    files = _forward_outputs(ctx, folder, check.relaxed.shell, check.relaxed,
                             np.full(n_own, np.nan), "relaxed", positions=False)
    files += _forward_outputs(ctx, folder, check.activated.shell, check.activated,
                              np.asarray(sheet.lam, float), "activated")
    ctx.timed("outputs", t0)
    summ["files"] = files
    return summ


# -- bend relaxation -----------------------------------------------------------------------
def run_relax(ctx):
    from . import analysis, meshing, shell

    s, comm = ctx.scene, ctx.comm
    ctx.step = "relax"
    dom, R = _target_map(s.target.kind, s.target.params, s.material, ctx)
    t0 = time.perf_counter()
    embed = [(0.0, 0.0)] if s.domain.embed_center and not getattr(dom, "r_in", 0) else []
    flat = meshing.mesh_domain(dom, embed=embed, comm=comm, **_size_kw(s))
    ctx.timed("build_flat_mesh", t0)
    t0 = time.perf_counter()
    sh = shell.Shell(flat, s.relax.thickness)
    ctx.timed("build_shell", t0)
    ctx.built.update(shell=True, shell_cells=sh.n_cells_global)
    ctx.progress.info(f"bend relaxation of target '{s.target.kind}': {sh.n_cells_global} "
                      f"triangles, t = {s.relax.thickness}")
    t0 = time.perf_counter()
    res = shell.relax(flat, R, s.relax.thickness, method=s.relax.method,
                      max_it=s.relax.max_it, shell=sh)
    ctx.timed("relax", t0)
    summ = res.summary()
    summ["distance_to_target"] = analysis.distance(res.positions, R(res.reference), comm,
                                                   allow_reflection=False)
    P = np.vstack(comm.allgather(np.asarray(res.positions)))
    summ["distance_to_target"]["size"] = float(np.ptp(P, axis=0).max())
    if isinstance(dom, meshing.Disk):
        summ["rim_modes"] = analysis.rim_modes(res.positions, res.reference, dom.radius, comm)
    ctx.results["relax"] = summ
    ctx.progress.info(f"relax: converged={res.converged} ({res.reason}); distance to target "
                      f"rms {summ['distance_to_target']['rms']:.3g}")
    t0 = time.perf_counter()
    ctx.files += _forward_outputs(ctx, ctx.out, sh, res, np.full(sh.n_cells, np.nan), "relaxed")
    ctx.timed("outputs", t0)


# -- axisymmetric ODE family ----------------------------------------------------------------
def _rev_setup(s):
    from . import revolution as rv

    r, m = s.revolution, s.material
    z0 = None
    tau0, tau1 = 0.0, 1.0
    if r.director == "paraboloid":
        d = rv.paraboloid_director(m.Lambda, m.nu, r.a)
    elif r.director == "paraboloid_to_paraboloid":
        d = rv.paraboloid_to_paraboloid_director(m.Lambda, m.nu, r.a_i, r.a_f)
        z0, tau0, tau1 = (lambda rho: r.a_i * np.asarray(rho, float)), r.a_i, r.a_f
    else:
        d = rv.azimuthal_director(r.r_max)
    if not math.isfinite(d.r_max):
        raise SceneError(f"[revolution] director '{r.director}' at Λ = {m.Lambda} has r_max = ∞;"
                         " choose a milder Λ")
    r_lo = r.eps if r.protocol == "annulus" else 0.0
    return d, _rev_protocol(r, d, m.Lambda, tau0, tau1), np.linspace(r_lo, d.r_max, r.n_r), z0


def _rev_protocol(r: RevolutionSpec, d, Lambda, tau0=0.0, tau1=1.0):
    """The [revolution] protocol τ → (r_anchor, λ_anchor) for the director ``d``."""
    from . import revolution as rv

    ra = r.r_anchor or d.r_max / 4
    return {"centre": lambda: rv.centre_protocol(r.lam0),
            "anchor": lambda: rv.anchor_protocol(ra, Lambda),
            "piecewise": lambda: rv.piecewise_protocol(ra, Lambda, r.tau_switch),
            "annulus": lambda: rv.annulus_protocol(r.eps, Lambda, tau0, tau1)}[r.protocol]()


def run_revolution(ctx):
    """λ(r, τ) per family member (pure numpy/scipy: no mesh, no forms), each member written
    atomically; the λ pattern on the flat disk as a grid; the rebuilt profile's distance."""
    from . import io
    from . import revolution as rv

    s, comm, fam = ctx.scene, ctx.comm, ctx.scene.family
    t0 = time.perf_counter()
    d, prot, r, z0 = _rev_setup(s)
    ctx.built.update(finite_elements=False, director=d.name, r_max=d.r_max)
    names = {float(v): ctx.add_member(_member_dir("tau", float(v)), "tau", float(v))
             for v in fam.values}
    _prepare_family_folder(ctx)
    n_total = len(names)
    done = {nm: ctx.is_finished(nm) for nm in names.values()}
    n_done = sum(done.values())
    ctx.progress.info(f"revolution family: director '{d.name}', r_max = {d.r_max:.6g}, "
                      f"protocol '{s.revolution.protocol}', {n_total} members ({n_done} "
                      "finished before)")
    i = n_done
    try:
        for tau, nm in names.items():
            if done[nm]:
                ctx.progress.info(f"{nm}: finished before, skipped")
                continue
            ctx.step = f"{nm}: revolution"
            t1 = time.perf_counter()
            ra, la = prot(tau)
            sol = rv.lambda_solution(d, rv.paraboloid_family(tau), s.material.nu, ra, la, r, z0)
            summ = {"member": tau, "r_anchor": ra, "lam_anchor": la, **sol.summary(),
                    **ctx.member_record(nm)}
            if sol.ok:
                P = rv.rebuild_profile(d, sol.lam_at, r, s.material.nu, dlam=sol.dlam_at)
                summ["profile_distance"] = P.distance_to(lambda p: 0.5 * tau * p**2)
                summ["profile"] = P.summary()
            summ["time_s"] = time.perf_counter() - t1
            w = _MemberWriter(ctx.out, nm, comm)
            if comm.rank == 0:
                text = "r,lambda\n" + "".join(f"{a:.12g},{b:.12g}\n" for a, b in zip(r, sol.lam))
                io.atomic_write_text(w.tmp / "lambda_r.csv", text)
                files = ["lambda_r.csv"]
                if s.output.lambda_grid:
                    files += _revolution_grid(w.tmp, r, sol.lam, s.output.lambda_grid, tau)
                summ["files"] = files
            io.write_json(w.tmp / "summary.json", summ, comm)
            w.commit()
            i += 1
            ctx.progress.bar(i, n_total, f"τ = {tau:+.3f}: ok={sol.ok}, λ in "
                             f"[{summ['lam_min']}, {summ['lam_max']}]")
            ctx.member_done()
    finally:
        ctx.timed("revolution", t0)
        ctx.results["family"] = _collect_members(ctx.out, list(names.values()), ctx.members)
        if comm.rank == 0 and s.output.png:
            _revolution_plot(ctx, names)


def _revolution_grid(folder, r, lam, n, tau):
    """λ(r) of one member on the flat disk (x, y) grid: NaN outside r_lo ≤ r ≤ r_max."""
    R = float(r[-1])
    xs = np.linspace(-R, R, n)
    X, Y = np.meshgrid(xs, xs)
    rr = np.hypot(X, Y)
    ok = np.isfinite(lam)
    V = np.interp(rr, r[ok], lam[ok], left=np.nan, right=np.nan) if ok.sum() > 1 else \
        np.full(rr.shape, np.nan)
    V[(rr < r[0]) | (rr > R)] = np.nan
    return _write_grid(folder, xs, xs, V, f"λ(x, y), τ = {tau:+.3f}", "lambda")


def _revolution_plot(ctx, names):
    from . import plotting

    curves = []
    for tau, nm in names.items():
        p = ctx.out / "members" / nm / "lambda_r.csv"
        if p.exists():
            a = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
            curves.append((a[:, 0], a[:, 1], f"τ = {tau:.2f}"))
    if curves:
        plotting.line_plot(ctx.out / "lambda_family.png", curves, xlabel="r", ylabel="λ(r, τ)",
                           title=f"{ctx.scene.name}: λ(r, τ)")
        ctx.files.append("lambda_family.png")


# ----------------------------------------------------------------------------- results
def _simulated_line(c) -> str:
    if not c or "rms_activation_to_relaxation" not in c:
        return ""
    return (f"; simulated: converged={c['converged']}, activation ↔ relaxation RMS "
            f"{c['rms_activation_to_relaxation']:.2e}, relaxation ↔ target "
            f"{c['rms_relaxation_to_target']:.2e} (of the size)")


def chain_description(scene: Scene) -> list:
    """The steps a scene runs, one line each (``fem-morph check``)."""
    s, m, a = scene, scene.material, scene.activate
    size = f"h = {s.domain.h:g}" if s.domain.h is not None else \
        f"{s.domain.n_triangles} triangles"
    lines = []
    chain = tuple(s.solve)
    fam = s.family
    if fam is not None:
        vals = [float(v) for v in fam.values]
        how = (f"by continuation from {fam.parameter} = {fam.start:g} (dt {fam.dt:g})"
               if chain[0] == "inverse" else "each member on its own")
        if chain[0] == "inverse":
            vals = sorted(set(vals) | {float(fam.start)})
        lines.append(f"family: {fam.parameter} ∈ {vals}, {how}; member folders "
                     + ", ".join(f"members/{_member_dir(fam.parameter, v)}" for v in vals))
    for step in chain:
        if step == "revolution":
            r = s.revolution
            lines.append(f"revolution: λ(r, τ) of the '{r.director}' director, protocol "
                         f"'{r.protocol}', {r.n_r} radii (no finite elements)")
        elif step == "inverse":
            t = s.target
            what = f"file {t.file}" if t.kind == "file" else f"{t.kind} {t.params or ''}"
            onto = (f"the outline {s.inverse.pin_outline}" if s.inverse.pin_outline
                    else "the reference domain")
            pin = f", pinned onto {onto}" if s.inverse.pin else ""
            lines.append(f"inverse: λ(x, y) for the target {what.strip()}, director "
                         f"'{s.director.name}', ν = {m.nu:g}, Γ = {m.Gamma:g}, {size}{pin}; "
                         "a solution needs W_s < 0.01 in ≥ 99 % of the cells")
        elif step == "relax":
            lines.append(f"relax: the target's bend relaxation on the flat sheet, t = "
                         f"{a.thickness if chain[0] == 'inverse' else s.relax.thickness:g}")
        elif step == "activate":
            lam = a.lam if a.lam != "auto" else ("inverse" if chain[0] == "inverse"
                                                 else "Lambda")
            sheet = ("the inverse's flat sheet" if a.sheet == "inverse" else "the [domain]") \
                if chain[0] == "inverse" else f"the [domain] {s.domain.shape}, {size}"
            lines.append(f"activate: λ = {lam}{f' (Λ = {m.Lambda:g})' if lam == 'Lambda' else ''}"
                         f" on {sheet}, director '{s.director.name}', ν = {m.nu:g}, t = "
                         f"{a.thickness:g}, from {a.start}")
    return lines


def check_inputs(scene: Scene) -> list:
    """Read and check every data file the scene uses, as a run would (a mesh's degenerate
    triangles, orientation, pieces; a field's values; a pin outline): a UserDataError names
    the first problem. Returns one line per file."""
    from . import userdata

    lines = []
    chain = tuple(scene.solve)
    if scene.target.kind == "file" and ("inverse" in chain or "relax" in chain):
        path = _resolve(scene, scene.target.file, "[target] file")
        P, T = userdata.read_surface(path)
        info = userdata.check_surface(P, T, str(path))
        lines.append(f"[target] file {scene.target.file}: {info['n_triangles']} triangles, "
                     f"{info['n_vertices']} vertices, one piece")
    if scene.director.name == "file":
        path = _resolve(scene, scene.director.file, "[director] file")
        table = userdata._load_table(path, "director")
        what = "per cell" if table.ndim == 1 else "samples x, y, psi"
        if table.ndim == 1:
            userdata.load_cell_values(path, "director")
        else:
            userdata.load_point_field(path, "director")
        lines.append(f"[director] file {scene.director.file}: {len(table)} values ({what})")
    if scene.activate.lam == "file" and "activate" in chain:
        path = _resolve(scene, scene.activate.lam_file, "[activate] lam_file")
        userdata.load_point_field(path, "λ", positive=True)
        lines.append(f"[activate] lam_file {scene.activate.lam_file}: samples x, y, lambda")
    if scene.inverse.pin_outline:
        path = _resolve(scene, scene.inverse.pin_outline, "[inverse] pin_outline")
        lines.append(f"[inverse] pin_outline {scene.inverse.pin_outline}: "
                     f"{len(userdata.read_outline(path))} vertices")
    return lines


def describe(scene: Scene, path=None) -> str:
    """The validated scene, resolved (every default filled in), its fingerprint and the chain
    it would run (``fem-morph check``)."""
    import json

    r = resolved(scene)
    lines = [f"scene '{scene.name}'" + (f" ({path})" if path else "") + ": valid",
             f"fingerprint: {fingerprint(r)} (fem-morph {r['fem_morph']})", "chain:"]
    lines += [f"  {x}" for x in chain_description(scene)]
    for k, v in r["inputs"].items():
        lines.append(f"input {k}: {v['path']} (sha256 {v['sha256'][:12]})")
    lines += [f"checked {x}" for x in check_inputs(scene)]
    lines.append("resolved scene:")
    lines += ["  " + x for x in json.dumps(r["scene"], indent=2, ensure_ascii=False,
                                           sort_keys=True).splitlines()]
    return "\n".join(lines)


def _fmt(x, spec):
    try:
        return format(x, spec)
    except (TypeError, ValueError):
        return str(x)


def _member_line(m) -> str:
    if m.get("status") == "not finished":
        return f"  {m['dir']}: not finished"
    if "stats" in m:
        st = m["stats"]
        verdict = "" if m.get("solved", True) or not m.get("converged") else \
            ", NOT A SOLUTION"
        return (f"  {m['dir']}: converged={m.get('converged')}{verdict}, {m.get('iterations')} "
                f"its, W_s<0.01 in {_fmt(100 * st.get('frac_ws_lt_1e-2', float('nan')), '.2f')} "
                f"%, λ in [{_fmt(st.get('lam_min'), '.3f')}, {_fmt(st.get('lam_max'), '.3f')}]"
                + _simulated_line(m.get("check")))
    if "ok" in m:
        return (f"  {m['dir']}: ok={m['ok']}, λ in [{m.get('lam_min')}, {m.get('lam_max')}], "
                f"profile distance {m.get('profile_distance')}")
    if "n_steps" in m:
        return (f"  {m['dir']}: converged={m.get('converged')}, {m.get('iterations')} its, "
                f"{_fmt(m.get('time_s'), '.1f')} s; {_check_line(m)}")
    return f"  {m['dir']}: {m.get('status')}"


def show(result_dir) -> str:
    """A text summary of a run folder: finished, stopped, failed, or interrupted (a killed
    family: its members are read from ``members/``)."""
    folder = Path(result_dir)
    p, mp = folder / "summary.json", folder / MANIFEST
    if not folder.is_dir():
        raise SceneError(f"{result_dir}: no such folder")
    if not p.exists() and not mp.exists():
        raise SceneError(f"{result_dir}: no summary.json (not a fem-morph run folder, or the "
                         "run has not written it yet)")
    d = _read_json(p) if p.exists() else {}
    man = _read_json(mp) if mp.exists() else {}
    if p.exists() and not d:
        d = {"status": "unreadable summary.json"}
    sc = d.get("scene") or dict(man.get("resolved", {}).get("scene", {}), name=man.get("name"))
    v = d.get("versions", {})
    status = d.get("status", "interrupted (no summary.json)")
    if status == "running":
        status = "running, or interrupted (killed before it could finish)"
    lines = [f"scene: {sc.get('name')}  ({d.get('scene_file') or man.get('scene_file')})",
             f"solve: {sc.get('solve')}   status: {status}   converged: "
             f"{d.get('converged')}   solved: {d.get('solved')}"]
    if man.get("fingerprint"):
        lines.append(f"fingerprint: {man['fingerprint'][:12]}")
    if d.get("error"):
        e = d["error"]
        lines.append(f"FAILED in step '{e.get('step')}': {e.get('message')}")
    if d.get("previous_results"):
        lines.append(f"the last finished results are in {d['previous_results']}")
    if v:
        lines.append(f"versions: fem_morph {v.get('fem_morph')}, dolfinx {v.get('dolfinx')}, "
                     f"petsc {v.get('petsc')}, {v.get('mpi_ranks')} rank(s)"
                     + (f", git {v['git']}" if v.get("git") else ""))
    if d.get("timings_s"):
        lines.append("timings (s): " + ", ".join(
            f"{k} {_fmt(t, '.2f')}" for k, t in d["timings_s"].items() if t is not None))
    if d.get("built"):
        lines.append("built: " + ", ".join(f"{k}={val}" for k, val in d["built"].items()))
    res = d.get("results", {})
    for key in ("inverse", "activate", "relax"):
        if key in res:
            r = res[key]
            line = f"{key}: converged={r.get('converged')} ({r.get('reason')})"
            if "solved" in r:
                line += f", solved={r['solved']}"
            if "iterations" in r:
                line += f", {r['iterations']} iterations"
            if r.get("stats"):
                st = r["stats"]
                line += (f"; {st.get('n_cells')} cells, W_s<0.01 in "
                         f"{_fmt(100 * st.get('frac_ws_lt_1e-2', float('nan')), '.2f')} %, λ in "
                         f"[{_fmt(st.get('lam_min'), '.4f')}, {_fmt(st.get('lam_max'), '.4f')}]")
            for k in ("cone_angle_deg", "cone_angle_theory_deg"):
                if r.get(k) is not None:
                    line += f"; {k} {r[k]:.3f}"
            if r.get("distance_to_target"):
                line += f"; distance to target rms {r['distance_to_target']['rms']:.3g}"
            lines.append(line)
            lines += [f"  WARNING: {w}" for w in r.get("warnings", [])]
    if "check" in res:
        lines.append("check" + _simulated_line(res["check"]))
    family = res.get("family")
    if (folder / "members").is_dir():  # what is on disk now (a killed run's summary lags)
        listed = {m.get("dir"): m for m in family or []}
        for q in sorted((folder / "members").iterdir()):
            key = f"members/{q.name}"
            if q.name.startswith(".") or (key in listed and listed[key].get("status")
                                          != "not finished"):
                continue
            m = _read_json(q / "summary.json")
            if m:
                m.pop("minimiser", None)
                listed[key] = dict(m, dir=key)
        family = list(listed.values())
    for m in family or []:
        lines.append(_member_line(m))
        lines += [f"    WARNING: {w}" for w in m.get("warnings", [])]
    if d.get("warnings"):
        lines.append(f"{len(d['warnings'])} warning(s): see above")
    for key, verdict in (d.get("steps") or {}).items():
        if isinstance(verdict, dict):
            verdict = f"{verdict.get('ok')} of {verdict.get('of')} ok"
        lines.append(f"step {key}: {verdict}")
    lines.append("files: " + ", ".join(d.get("files", [])))
    return "\n".join(lines)
