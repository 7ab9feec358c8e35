"""Scene schema: the sections of a scene file as dataclasses, their validation, and reading a scene
(:func:`load`, :func:`find`, :func:`bundled`)."""
from __future__ import annotations

import dataclasses
import difflib
import inspect
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from .. import directors, userdata
from ..errors import InputError
from ..minimise import METHODS
from ..shell.activation import PATH_STEP, PATH_STEP_MAX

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


FORWARD_FAMILY = {"Lambda": "material", "thickness": "activate", "K": "activate"}


DESIGN_DIRECTORS = {"paraboloid": ("a",), "sphere_defect": ("R",), "sphere_smooth": ("R",)}


ACTIVATE_LAMS = ("auto", "Lambda", "inverse", "file", "hyperbolic", "revolution")


DOMAIN_SHAPES = ("disk", "annulus", "ellipse", "rectangle", "pill")


REV_DIRECTORS = ("paraboloid", "paraboloid_to_paraboloid", "azimuthal")


REV_PROTOCOLS = ("centre", "anchor", "piecewise", "annulus")


POSITIONS_FORMATS = ("npz", "csv", "none")
PROJECTOR_AXES = ("z", "-z", "x", "-x", "y", "-y")
INVERSE_UNKNOWNS = ("lam", "director")
INVERSE_STARTS = ("auto", "reference", "conformal")  # = inverse.START_KINDS
SHAPE_LEVERS = ("bbar", "lam")  # [inverse] shape (= inverse.LEVERS); "" the metric design
SHAPE_WORDS = {"bbar": "the metric design with the target's second fundamental form as a "
                       "programmed curvature b̄",
               "lam": "λ alone, chosen so that the simulated equilibrium is the target"}


STOP_ENV = "FEM_MORPH_STOP_AFTER"


class SceneError(InputError):
    """A scene file that cannot be used: the message names the key/file and what is allowed."""


class SolveFailed(RuntimeError):
    """A solve that the rest of the scene depends on did not converge (e.g. the channel a
    bent_channel family is built from): the run stops with this message (CLI exit status 2)."""


class StopRequested(RuntimeError):
    """The run stopped on request (``stop_after`` members); finished members are on disk."""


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
    step: float = 0.25        # continuation step between members (TOML key `dt` read too)


@dataclass
class InverseSpec:
    unknown: str = "lam"      # lam: λ per cell, the [director] given | director: ψ per cell,
    #                           λ = [material] Lambda (the director inverse, docs/director.md)
    method: str = "auto"
    max_it: int = 100
    gtol: float = 1e-9
    rtol: float = 1e-10
    pin: bool = False         # pin the outer boundary onto the reference domain's curve
    pin_outline: str = ""     # ... or onto this polygon (CSV/NPY of x, y vertices; mesh files)
    pin_stiffness: float = 1e4
    pin_scale: float = 1.0    # the pin curve scaled about the origin (> 1: a larger flat sheet,
    #                           lower λ; docs/director.md)
    quadrature_degree: int = 2
    petsc_options: dict = field(default_factory=dict)  # the Newton steps' linear solve
    #                           (MinimiseOptions.petsc_options; e.g. { ksp_type = "minres" })
    start: str = "auto"       # auto | reference | conformal (inverse.solve(start=...))
    shape: str = ""           # "": the metric design | "bbar": + the target's second fundamental
    #                           form as a programmed curvature | "lam": λ alone, the simulated
    #                           equilibrium closest to the target (inverse.solve_shape); needs
    #                           solve = ["inverse", "activate"] and [activate] thickness
    refine: int = 20          # shape design: Gauss–Newton steps of λ's bilevel refinement
    #                           (= inverse.REFINE_ITERATIONS; 0: the unrefined design)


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
    step: float = PATH_STEP   # the adaptive path step in t, shell.activate's defaults (TOML
    step_min: float = 1e-3    # keys `dt`, `dt_min`, `dt_max` read too: RENAMED_KEYS)
    step_max: float = PATH_STEP_MAX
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
    petsc_options: dict = field(default_factory=dict)  # as [inverse] petsc_options


@dataclass
class RelaxSpec:
    thickness: float = 0.01
    method: str = "auto"
    max_it: int = 200          # the six-lobe twister (Fig S2) relaxes in 84 Koiter iterations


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
    projector: int = 0             # forward runs: λ as a projector sees each state, N × N px
    projector_axis: str = "z"      # ... looking along this lab axis: x | y | z | -x | -y | -z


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

    def resolve(self, name: str, where: str) -> Path:
        """The path of the data file ``name`` (relative names are relative to the scene file's
        folder); a missing file is a SceneError naming ``where`` (e.g. "[target] file")."""
        p = Path(name).expanduser()
        if not p.is_absolute():
            p = Path(self.base_dir) / p
        if not p.exists():
            raise SceneError(f"{where}: file '{name}' not found (looked for {p}; relative names "
                             "are relative to the scene file's folder)")
        return p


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


# Keys of earlier scene files, read as their present names: a step in a path parameter is
# `step` (`dt` is the damped-dynamics time step alone). Giving both names is an error.
RENAMED_KEYS = {"activate": {"dt": "step", "dt_min": "step_min", "dt_max": "step_max"},
                "family": {"dt": "step"}}


def _renamed(data: dict, where: str) -> dict:
    """``data`` with the keys of RENAMED_KEYS under their present names."""
    out = dict(data)
    for sec, names in RENAMED_KEYS.items():
        if not isinstance(out.get(sec), dict):
            continue
        table = dict(out[sec])
        for old, new in names.items():
            if old in table:
                if new in table:
                    raise SceneError(f"{where}: [{sec}] gives both '{old}' and '{new}' ('{old}' "
                                     f"is the earlier name of '{new}'); give '{new}' alone")
                table[new] = table.pop(old)
        out[sec] = table
    return out


def from_dict(data: dict, base_dir=".", where="scene") -> Scene:
    """Validate a parsed scene (a dict as read from TOML) into a :class:`Scene`; keys of
    RENAMED_KEYS are read under their present names."""
    data = _renamed(data, where)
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
    if scene.inverse.shape and "thickness" not in (data.get("activate") or {}):
        raise SceneError(f"{where}: [inverse] shape = '{scene.inverse.shape}' designs the pattern"
                         " for a sheet of one thickness and activates it from flat at that "
                         "thickness: give [activate] thickness (e.g. thickness = 0.01, in units "
                         "of the mesh)")
    return scene


def _check_metric(L, nu, where):
    """Λ whose target metric diag(Λ², Λ^(−2ν)) and its inverse are finite, positive floats
    (Λ = 1e300 would overflow in the first power taken)."""
    try:
        vals = [L**2, L**(-2 * nu), L**(-2), L**(2 * nu), L**(1 + nu)]
    except (OverflowError, ZeroDivisionError):
        vals = [math.inf]
    if not all(math.isfinite(v) and v > 0 for v in vals):
        raise SceneError(f"{where} = {L:g} is out of range: the metric diag(Λ², Λ^(−2ν)) at "
                         f"ν = {nu:g} is not a finite positive number in floating point")


def _validate(s: Scene, where):
    nm = s.name
    if (not nm.strip() or nm in (".", "..") or nm.startswith(".")
            or any(c in nm for c in "/\\\0")):
        raise SceneError(f"{where}: name = {nm!r} cannot be a run folder's name (the default "
                         "--out is output/<name>): give a non-empty name without '/' or '\\' "
                         "that does not start with '.'")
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
    lams = [m.Lambda] + ([float(v) for v in s.family.values] if s.family is not None
                         and s.family.parameter == "Lambda" else [])
    for L in lams:
        _check_metric(L, m.nu, "[material] Lambda" if L == m.Lambda else
                      "[family] values (Lambda)")
    d = s.domain
    _choice(d.shape, DOMAIN_SHAPES, "[domain] shape")
    dims = {"disk": ("radius",), "annulus": ("r_in", "r_out"), "ellipse": ("a", "b"),
            "rectangle": ("length", "height"), "pill": ("length", "height")}[d.shape]
    for k in dims:
        if not getattr(d, k) > 0:
            raise SceneError(f"[domain] {k} must be > 0 for shape = '{d.shape}'; got "
                             f"{getattr(d, k)}")
    if d.shape == "annulus" and not d.r_in < d.r_out:
        raise SceneError(f"[domain] an annulus needs r_in < r_out; got r_in = {d.r_in}, "
                         f"r_out = {d.r_out}")
    if d.shape == "pill" and not d.length > d.height:
        raise SceneError(f"[domain] a pill needs length > height (its width, the diameter of "
                         f"its round ends); got length = {d.length}, height = {d.height}")
    for sec in ("inverse", "activate", "relax"):
        spec = getattr(s, sec)
        if sec in solve and not spec.max_it >= 1:
            raise SceneError(f"[{sec}] max_it must be ≥ 1; got {spec.max_it}")
        for k in ("gtol", "rtol"):
            v = getattr(spec, k, None)
            if sec in solve and v is not None and not v > 0:
                raise SceneError(f"[{sec}] {k} must be > 0; got {v}")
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
            if not s.target.file:
                raise SceneError("[target] kind = 'file' needs file = 'surface.stl' (formats: "
                                 f"{', '.join(userdata.MESH_FORMATS)})")
            p = s.resolve(s.target.file, "[target] file")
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
    _choice(s.inverse.unknown, INVERSE_UNKNOWNS, "[inverse] unknown")
    _choice(s.inverse.start, INVERSE_STARTS, "[inverse] start")
    if s.inverse.shape:
        _choice(s.inverse.shape, SHAPE_LEVERS, "[inverse] shape")
        lead = f"[inverse] shape = '{s.inverse.shape}' (a pattern whose activation from flat is " \
            "the target)"
        if solve != ("inverse", "activate"):
            raise SceneError(f"{lead} is checked by activating it from flat: it needs solve = "
                             f"['inverse', 'activate']; got {list(solve)}")
        if isinstance(s.inverse.refine, bool) or not isinstance(s.inverse.refine, int) \
                or s.inverse.refine < 0:
            raise SceneError(f"[inverse] refine must be a whole number ≥ 0 of Gauss–Newton "
                             f"steps; got {s.inverse.refine!r}")
        if s.inverse.unknown != "lam":
            raise SceneError(f"{lead} designs λ per cell for the scene's [director]: it needs "
                             f"[inverse] unknown = 'lam'; got '{s.inverse.unknown}'")
        if s.activate.start != "flat" or s.activate.sheet != "inverse":
            raise SceneError(f"{lead} is activated from flat on the inverse's flat sheet: it "
                             "needs [activate] start = 'flat' and sheet = 'inverse'; got start = "
                             f"'{s.activate.start}', sheet = '{s.activate.sheet}'")
    if s.inverse.start == "conformal" and s.inverse.unknown == "director":
        raise SceneError("[inverse] start = 'conformal' needs unknown = 'lam'")
    for sec in ("inverse", "activate"):
        for k, v in getattr(s, sec).petsc_options.items():
            if isinstance(v, bool) or not isinstance(v, (str, int, float)):
                raise SceneError(f"[{sec}] petsc_options {k} must be a string or a number; got "
                                 f"{v!r}")
    director_inverse = "inverse" in solve and s.inverse.unknown == "director"
    if director_inverse:
        if s.family is not None:
            raise SceneError("[inverse] unknown = 'director' solves one target; a [family] "
                             "of director inverses is not supported")
        if s.material.Lambda == 1 or s.material.nu == -1:
            raise SceneError("[inverse] unknown = 'director' needs an anisotropic metric: "
                             f"Λ ≠ 1 and ν ≠ −1 (got Λ = {s.material.Lambda:g}, ν = "
                             f"{s.material.nu:g}); with it the director does not matter")
    if ("inverse" in solve or "activate" in solve) and not director_inverse:
        names = sorted(directors.NAMED) + list(DESIGN_DIRECTORS) + ["file"]
        _choice(s.director.name, names, "[director] name")
        if s.director.name == "file":
            if not s.director.file:
                raise SceneError("[director] name = 'file' needs file = 'psi.csv' (.csv/.npy)")
            s.resolve(s.director.file, "[director] file")
        else:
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
    if not (math.isfinite(s.inverse.pin_scale) and s.inverse.pin_scale > 0):
        raise SceneError(f"[inverse] pin_scale must be a number > 0; got {s.inverse.pin_scale}")
    if s.inverse.pin_scale != 1.0 and not s.inverse.pin:
        raise SceneError("[inverse] pin_scale is used only with pin = true")
    if s.inverse.pin_outline:
        if not s.inverse.pin:
            raise SceneError("[inverse] pin_outline is used only with pin = true")
        s.resolve(s.inverse.pin_outline, "[inverse] pin_outline")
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
            s.resolve(a.lam_file, "[activate] lam_file")

    r = s.revolution
    _choice(r.director, REV_DIRECTORS, "[revolution] director")
    _choice(r.protocol, REV_PROTOCOLS, "[revolution] protocol")
    if solve == ("revolution",) and r.director == "azimuthal" and not r.r_max > 0:
        raise SceneError("[revolution] director = 'azimuthal' needs r_max > 0")
    _choice(s.output.positions, POSITIONS_FORMATS, "[output] positions")
    if s.output.lambda_grid < 0 or s.output.lambda_grid == 1:
        raise SceneError(f"[output] lambda_grid must be 0 (off) or ≥ 2; got {s.output.lambda_grid}")
    if s.output.projector < 0 or s.output.projector == 1:
        raise SceneError(f"[output] projector must be 0 (off) or ≥ 2 pixels per side; got "
                         f"{s.output.projector}")
    _choice(s.output.projector_axis, PROJECTOR_AXES, "[output] projector_axis")
    if s.output.projector:
        if "activate" not in solve:
            raise SceneError("[output] projector rasterises the activation path's states: it "
                             f"needs 'activate' in solve; got solve = {list(solve)}")
        if not s.activate.keep_states:
            raise SceneError("[output] projector needs [activate] keep_states = true (its "
                             "frames are the path's states)")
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
        if not f.step > 0:
            raise SceneError(f"[family] step must be > 0; got {f.step}")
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
    data = _renamed(data, str(path))
    for o in overrides:
        keys, value = parse_override(o)
        if len(keys) == 2:
            keys = [keys[0], RENAMED_KEYS.get(keys[0], {}).get(keys[1], keys[1])]
        d = data
        for k in keys[:-1]:
            d = d.setdefault(k, {})
            if not isinstance(d, dict):
                raise SceneError(f"--set {o}: '{k}' is not a table")
        d[keys[-1]] = value
    return from_dict(data, path.resolve().parent, where=str(path))


def bundled() -> dict:
    """Bundled scenes: name → path (fem_morph/scenes/bundled/*.toml)."""
    here = Path(__file__).resolve().parent / "bundled"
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
