"""Scene files: TOML -> frozen, validated dataclasses.

Contract: ``load_scene(path)`` returns a ``Scene`` or raises ``SceneError`` whose message is one line that
names the file, the key and the value and says what is allowed.  The dataclasses below are the schema: each
field carries its unit, default and documentation in ``metadata``, and docs/scenes.md is written from them
(``python -m taichi_silo keys``), so the file format, its validation and its docs cannot drift apart.
Values are SI (m, kg, s, Pa, N/m).  Cross-field checks (grains wider than the tube, a fill that does not
fit, an effect that needs another) live in ``_check_scene``.
"""
from __future__ import annotations

import difflib
import math
import sys
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REQUIRED = MISSING


class SceneError(ValueError):
    """A scene that cannot be run.  ``str(err)`` is the one-line message shown to the user."""


def _positive(v):
    return v > 0, "must be > 0"


def _nonneg(v):
    return v >= 0, "must be >= 0"


def _unit_interval_open_closed(v):
    return 0 < v <= 1, "must be in (0, 1]"


def _fraction(v):
    return 0 < v < 1, "must be in (0, 1)"


def _poisson(v):
    return -1 < v < 0.5, "must be in (-1, 0.5)"


def _skin(v):
    return 0 <= v <= 1, "must be in [0, 1] (a fraction of the largest grain diameter)"


def key(default=REQUIRED, unit="", doc="", check=None, choices=None, kind=None):
    """A schema entry: a dataclass field whose metadata says how to validate and document it."""
    md = {"unit": unit, "doc": doc, "check": check, "choices": choices, "kind": kind}
    if default is REQUIRED:
        return field(metadata=md)
    return field(default=default, metadata=md)


@dataclass(frozen=True)
class SceneInfo:
    name: str = key("", doc="scene name (default: the file name without .toml)")
    description: str = key("", doc="one line shown by `python -m taichi_silo list`")
    sources: str = key("", doc="where the values come from; which are measured and which assumed")


@dataclass(frozen=True)
class Silo:
    diameter: float = key(unit="m", doc="inner diameter of the tube", check=_positive)
    height: float = key(unit="m", doc="height of the tube above the base plate; grains must stay inside",
                        check=_positive)
    wall_material: str = key(doc="material of the side wall (a [materials.NAME] table)")
    base_material: str = key("", doc="material of the base plate (default: wall_material)")


@dataclass(frozen=True)
class Grains:
    material: str = key(doc="grain material (a [materials.NAME] table)")
    diameter: float = key(0.0, unit="m", doc="diameter of monodisperse grains (or give diameter_min and "
                          "diameter_max)", check=_nonneg)
    diameter_min: float = key(0.0, unit="m", doc="smallest diameter of a uniform size distribution",
                              check=_nonneg)
    diameter_max: float = key(0.0, unit="m", doc="largest diameter of a uniform size distribution",
                              check=_nonneg)
    count: int = key(0, doc="number of grains to fill (or give fill_mass)", check=_nonneg)
    fill_mass: float = key(0.0, unit="kg", doc="mass to fill; the count is fill_mass / grain mass, rounded "
                           "up (or give count)", check=_nonneg)


@dataclass(frozen=True)
class Material:
    density: float = key(unit="kg/m^3", doc="particle density (solid, not bulk)", check=_positive)
    youngs_modulus: float = key(unit="Pa", doc="Young's modulus E", check=_positive)
    poisson_ratio: float = key(0.3, doc="Poisson ratio nu (Hertz-Mindlin and E* only)", check=_poisson)
    restitution: float = key(0.5, doc="coefficient of restitution e against a like material",
                             check=_unit_interval_open_closed)
    friction: float = key(0.5, doc="sliding friction coefficient mu against a like material", check=_nonneg)
    rolling_friction: float = key(0.0, doc="rolling friction mu_r (used when rolling_resistance is on)",
                                  check=_nonneg)


@dataclass(frozen=True)
class Pair:
    """Overrides for one contact pair; a value left at -1 comes from the mixing rule."""
    restitution: float = key(-1.0, doc="pair restitution (default: geometric mean of the two materials')")
    friction: float = key(-1.0, doc="pair friction (default: geometric mean of the two materials')")
    rolling_friction: float = key(-1.0, doc="pair rolling friction (default: geometric mean)")


@dataclass(frozen=True)
class Contact:
    law: str = key("linear", doc="normal contact law: linear (spring-dashpot, the study's model) or hertz "
                   "(Hertz-Mindlin with Tsuji damping: stiffness from youngs_modulus and poisson_ratio of both "
                   "materials, E* and G*; stiffness_rule, k_n, k_t_ratio and tangential_damping_ratio are then "
                   "unused)", choices=("linear", "hertz"))
    stiffness_rule: str = key("E_d", doc="how k_n follows from E: E_d (k_n = E*d, d the mean diameter of "
                              "the pair, a wall counts as the grain's own d), E_r (k_n = E*d/2), or given "
                              "(use k_n)", choices=("E_d", "E_r", "given"))
    k_n: float = key(0.0, unit="N/m", doc="normal stiffness when stiffness_rule = given", check=_nonneg)
    k_t_ratio: float = key(2.0 / 7.0, doc="tangential stiffness k_t / k_n (2/7 matches the normal and "
                           "tangential periods of a sphere; the LAMMPS default)", check=_positive)
    tangential_damping_ratio: float = key(0.5, doc="tangential dashpot eta_t / eta_n (LAMMPS default 0.5)",
                                          check=_nonneg)
    neighbour_skin: float = key(0.1, unit="d_max", doc="Verlet-list skin as a fraction of the largest grain "
                                "diameter: each grain lists the grains within r_i + r_j + skin, and the list is "
                                "rebuilt when any grain has moved skin/2 since the last build, so the skin trades "
                                "cost only, never accuracy (0 = rebuild whenever a grain moves; "
                                "docs/performance.md)", check=_skin)


@dataclass(frozen=True)
class Effects:
    """Which physics the engine compiles (docs/effects.md).  Normal contact between grains and with the walls
    is always on; its law is [contact] law.  An effect switched off generates no code and no memory."""
    gravity: bool = key(True, doc="gravity g = 9.81 m/s^2 along -z")
    grain_friction: bool = key(True, doc="tangential spring-dashpot with Coulomb limit and contact history "
                               "between grains (coefficient: [pairs.grain_grain] friction)")
    wall_friction: bool = key(True, doc="tangential friction with history on the side wall (coefficient: "
                              "[pairs.grain_wall] friction); off: the wall friction values are ignored")
    base_friction: bool = key(True, doc="tangential friction with history on the base plate (coefficient: "
                              "[pairs.grain_base] friction)")
    rotation: bool = key(True, doc="grain rotation (needed by any friction and by rolling_resistance; "
                         "allocated only when one of them is on)")
    rolling_resistance: bool = key(False, doc="elastic-plastic rolling resistance (Ai et al. 2011 type C: "
                                   "rolling spring k_t R*^2, limit |M_r| <= mu_r R* F_n; coefficient: "
                                   "rolling_friction); needs rotation")
    attraction_cap: float = key(0.0, unit="N", doc="largest attractive (pulling) normal force a damped contact "
                                "may exert at its end; 0 clamps F_n >= 0 (no attraction)", check=_nonneg)
    air_drag: float = key(0.0, unit="1/s", doc="background drag F = -air_drag m v on every grain (0 = off)",
                          check=_nonneg)


@dataclass(frozen=True)
class Time:
    dt: float = key(unit="s", doc="time step", check=_positive)


@dataclass(frozen=True)
class Fill:
    batch_count: int = key(doc="grains poured per batch (one fill level per batch)", check=_positive)
    pour_height: float = key(0.02, unit="m", doc="gap between the top of the settled column and the lowest "
                             "grain of a new batch", check=_nonneg)
    pour_speed: float = key(0.0, unit="m/s", doc="initial downward speed of poured grains", check=_nonneg)
    settle_ratio: float = key(1e-5, doc="a batch is settled when E_kin / E_pot falls below this",
                              check=_positive)
    settle_min_time: float = key(0.05, unit="s", doc="least simulated time per batch before the settling "
                                 "test is applied (the fall time is added)", check=_nonneg)
    settle_max_time: float = key(3.0, unit="s", doc="most simulated time per batch; a batch that does not "
                                 "settle by then is flagged unsettled in the table", check=_positive)
    average_window: float = key(0.02, unit="s", doc="the base force is averaged over this window after "
                                "settling", check=_positive)
    sample_every: int = key(10, unit="steps", doc="base-force sampling interval inside the window",
                            check=_positive)
    check_every: int = key(200, unit="steps", doc="interval of the settling test and run-time guards",
                           check=_positive)
    base_reading: str = key("as_poured", doc="as_poured: a rigid base read after settling; mobilised: after "
                            "settling, the base is lowered by base_drop at base_drop_speed (as a balance's "
                            "platform sinks), the column settles again, then the base is read (PHYSICS.md "
                            "section 7)", choices=("as_poured", "mobilised"))
    base_drop: float = key(0.0, unit="m", doc="how far the base is lowered per level when mobilised (0 = 5 % of "
                           "the mean grain diameter)", check=_nonneg)
    base_drop_speed: float = key(0.005, unit="m/s", doc="speed at which the base is lowered when mobilised",
                                 check=_positive)


@dataclass(frozen=True)
class Output:
    record: bool = key(True, doc="write a rerun recording NAME.rrd")
    record_every: float = key(0.0, unit="s", doc="simulated time between recorded frames (0 = about 200 frames "
                              "per run; --record-every overrides)", check=_nonneg)


@dataclass(frozen=True)
class Pairs:
    grain_grain: Pair = field(default_factory=Pair)
    grain_wall: Pair = field(default_factory=Pair)
    grain_base: Pair = field(default_factory=Pair)


@dataclass(frozen=True)
class Scene:
    scene: SceneInfo
    silo: Silo
    grains: Grains
    materials: dict
    contact: Contact
    pairs: Pairs
    effects: Effects
    time: Time
    fill: Fill
    output: Output
    path: str = ""
    text: str = ""

    @property
    def name(self) -> str:
        return self.scene.name

    @property
    def d_mean(self) -> float:
        g = self.grains
        return g.diameter if g.diameter > 0 else 0.5 * (g.diameter_min + g.diameter_max)

    @property
    def d_max(self) -> float:
        g = self.grains
        return g.diameter if g.diameter > 0 else g.diameter_max

    @property
    def d_min(self) -> float:
        g = self.grains
        return g.diameter if g.diameter > 0 else g.diameter_min

    @property
    def grain_material(self) -> Material:
        return self.materials[self.grains.material]

    def mean_grain_mass(self) -> float:
        """Mean mass of a grain: for a uniform diameter distribution, <d^3> = (b^4 - a^4) / (4 (b - a))."""
        a, b = self.d_min, self.d_max
        d3 = a ** 3 if b == a else (b ** 4 - a ** 4) / (4 * (b - a))
        return self.grain_material.density * math.pi / 6 * d3

    @property
    def grain_count(self) -> int:
        g = self.grains
        if g.count > 0:
            return g.count
        return int(math.ceil(g.fill_mass / self.mean_grain_mass()))


TABLES = {"scene": SceneInfo, "silo": Silo, "grains": Grains, "contact": Contact, "effects": Effects,
          "time": Time, "fill": Fill, "output": Output}
PAIR_NAMES = tuple(f.name for f in fields(Pairs))


def _fmt(v: Any) -> str:
    return repr(v) if isinstance(v, str) else str(v).lower() if isinstance(v, bool) else str(v)


def _unknown(file: str, where: str, name: str, valid) -> SceneError:
    close = difflib.get_close_matches(name, list(valid), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return SceneError(f"{file}: {where}: unknown key {name!r}{hint}; allowed: {', '.join(valid)}")


def _build(cls, data: Any, file: str, where: str):
    if not isinstance(data, dict):
        raise SceneError(f"{file}: [{where}] = {_fmt(data)}: must be a table")
    valid = [f.name for f in fields(cls)]
    for name in data:
        if name not in valid:
            raise _unknown(file, f"[{where}]", name, valid)
    values = {}
    for f in fields(cls):
        md = f.metadata
        label = f"[{where}] {f.name}"
        if f.name not in data:
            if f.default is MISSING and f.default_factory is MISSING:
                raise SceneError(f"{file}: {label}: missing required key ({md.get('doc', '')})")
            continue
        v = data[f.name]
        want = f.type if isinstance(f.type, str) else f.type.__name__
        if want == "float":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise SceneError(f"{file}: {label} = {_fmt(v)}: must be a number ({md['unit'] or 'no unit'})")
            v = float(v)
            if not math.isfinite(v):
                raise SceneError(f"{file}: {label} = {_fmt(v)}: must be a finite number")
        elif want == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                raise SceneError(f"{file}: {label} = {_fmt(v)}: must be an integer")
        elif want == "bool":
            if not isinstance(v, bool):
                raise SceneError(f"{file}: {label} = {_fmt(v)}: must be true or false")
        elif want == "str":
            if not isinstance(v, str):
                raise SceneError(f"{file}: {label} = {_fmt(v)}: must be a string")
        if md.get("choices") and v not in md["choices"]:
            raise SceneError(f"{file}: {label} = {_fmt(v)}: allowed {', '.join(md['choices'])}")
        if md.get("check"):
            ok, why = md["check"](v)
            if not ok:
                raise SceneError(f"{file}: {label} = {_fmt(v)}: {why}")
        values[f.name] = v
    return cls(**values)


def parse_scene(text: str, file: str = "<scene>", overrides: dict | None = None) -> Scene:
    """Parse and validate scene TOML text; ``file`` names it in error messages.

    ``overrides`` maps dotted keys to values (``{"time.dt": 5e-6, "materials.soybean.friction": 0.3}``), applied
    on top of the file before validation; the scene's ``text`` is then the effective scene as run (TOML), so a
    run's provenance always holds what was simulated."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"{file}: TOML syntax error: {err}") from None
    if overrides:
        data = apply_overrides(data, overrides, file)
        text = (f"# effective scene: {file} with " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in overrides.items())
                + "\n" + dump_toml(data))
    valid = list(TABLES) + ["materials", "pairs"]
    for name in data:
        if name not in valid:
            raise _unknown(file, "top level", name, valid)
    parts = {}
    for name, cls in TABLES.items():
        sub = data.get(name, {})
        if name == "scene" and isinstance(sub, dict) and "name" not in sub:
            sub = dict(sub, name=Path(file).stem)
        try:
            parts[name] = _build(cls, sub, file, name)
        except TypeError as err:  # a missing table with required keys
            raise SceneError(f"{file}: [{name}]: {err}") from None
    mats = data.get("materials", {})
    if not isinstance(mats, dict) or not mats:
        raise SceneError(f"{file}: [materials]: missing; define at least one [materials.NAME] table")
    parts["materials"] = {m: _build(Material, v, file, f"materials.{_name(m)}") for m, v in mats.items()}
    pairs = data.get("pairs", {})
    if not isinstance(pairs, dict):
        raise SceneError(f"{file}: [pairs] = {_fmt(pairs)}: must be a table")
    for name in pairs:
        if name not in PAIR_NAMES:
            raise _unknown(file, "[pairs]", name, PAIR_NAMES)
    parts["pairs"] = Pairs(**{p: _build(Pair, pairs[p], file, f"pairs.{p}") for p in pairs})
    scene = Scene(**parts, path=file, text=text)
    _check_scene(scene, file)
    return scene


def load_scene(path: str | Path, overrides: dict | None = None) -> Scene:
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise SceneError(f"{p}: scene file not found") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as err:
        raise SceneError(f"{p}: cannot read the scene file ({err.__class__.__name__})") from None
    return parse_scene(text, str(p), overrides)


def parse_override(item: str) -> tuple[str, Any]:
    """``"time.dt=5e-6"`` -> ``("time.dt", 5e-06)``: the value is read as a TOML value (number, bool, string,
    array), a bare word as a string (``contact.law=hertz``)."""
    k, sep, raw = item.partition("=")
    k = k.strip()
    if not sep or not k or "." not in k or any(not part for part in k.split(".")):
        raise SceneError(f"--set {item!r}: expected TABLE.KEY=VALUE, e.g. --set time.dt=5e-6 or "
                         f"--set materials.soybean.friction=0.3")
    raw = raw.strip()
    try:
        v = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        v = raw
    return k, v


def apply_overrides(data: dict, overrides: dict, file: str) -> dict:
    """A deep copy of the parsed TOML ``data`` with each dotted key set; the tables along the path must exist
    or be known table names (validation of the key and value follows in ``parse_scene``)."""
    import copy
    out = copy.deepcopy(data)
    for dotted, v in overrides.items():
        *path, last = dotted.split(".")
        node = out
        for i, part in enumerate(path):
            if part not in node:
                top = path[0]
                if i == 0 and top not in list(TABLES) + ["materials", "pairs"]:
                    raise _unknown(file, f"--set {dotted}", top, list(TABLES) + ["materials", "pairs"])
                if i == 1 and top == "materials":
                    raise _unknown(file, f"--set {dotted}", part, list(out.get("materials", {})))
                node[part] = {}
            node = node[part]
            if not isinstance(node, dict):
                raise SceneError(f"{file}: --set {dotted}: {'.'.join(path[:i + 1])} is not a table")
        node[last] = v
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def dump_toml(data: dict, prefix: str = "") -> str:
    """TOML text of nested dicts of scalars (the scene format); ``tomllib.loads(dump_toml(d)) == d``."""
    lines, tables = [], []
    for k, v in data.items():
        (tables if isinstance(v, dict) else lines).append((k, v))
    out = [f"{k} = {_toml_value(v)}" for k, v in lines]
    for k, v in tables:
        name = f"{prefix}.{k}" if prefix else k
        body = dump_toml(v, name)
        has_scalars = any(not isinstance(x, dict) for x in v.values())
        out.append(("\n" if out else "") + (f"[{name}]\n" if has_scalars or not v else "") + body.rstrip("\n"))
    return "\n".join(out) + "\n"


def _check_pair(file: str, name: str, pair: Pair):
    for f in fields(Pair):
        v = getattr(pair, f.name)
        if v == -1.0:
            continue
        if f.name == "restitution" and not 0 < v <= 1:
            raise SceneError(f"{file}: [pairs.{name}] restitution = {v}: must be in (0, 1]")
        if v < 0:
            raise SceneError(f"{file}: [pairs.{name}] {f.name} = {v}: must be >= 0")


MAX_GRID_CELLS = 20_000_000   # (D/d_max)^2 (H/d_max): beyond this the neighbour grid alone needs gigabytes


def _name(name: str) -> str:
    """A user-given name as it can appear in a one-line message."""
    return name if name.isprintable() and name else repr(name)


def _check_scene(s: Scene, file: str):
    name = s.scene.name
    if not name or not name.isprintable() or any(c in name for c in "/\\") or name in (".", ".."):
        raise SceneError(f"{file}: [scene] name = {name!r}: must be a non-empty plain file name (it names the "
                         f"output folder out/NAME/): no '/', '\\', '.' or '..'")
    for role, mat in (("[grains] material", s.grains.material), ("[silo] wall_material", s.silo.wall_material),
                      ("[silo] base_material", s.silo.base_material)):
        if (mat or role != "[silo] base_material") and mat not in s.materials:
            raise SceneError(f"{file}: {role} = {mat!r}: no such material; defined: "
                             f"{', '.join(_name(m) for m in s.materials)}")
    g = s.grains
    mono = g.diameter > 0
    dist = g.diameter_min > 0 or g.diameter_max > 0
    if mono == dist:
        raise SceneError(f"{file}: [grains] diameter = {g.diameter}: give either diameter (> 0) or "
                         f"diameter_min and diameter_max, not both")
    if dist and not 0 < g.diameter_min <= g.diameter_max:
        raise SceneError(f"{file}: [grains] diameter_min = {g.diameter_min}: must be > 0 and <= "
                         f"diameter_max = {g.diameter_max}")
    if (g.count > 0) == (g.fill_mass > 0):
        raise SceneError(f"{file}: [grains] count = {g.count}: give exactly one of count (> 0) or fill_mass (> 0)")
    if s.d_max >= s.silo.diameter:
        raise SceneError(f"{file}: [grains] diameter = {s.d_max}: grains must be narrower than the tube "
                         f"([silo] diameter = {s.silo.diameter})")
    if s.contact.stiffness_rule == "given" and s.contact.k_n <= 0:
        raise SceneError(f"{file}: [contact] k_n = {s.contact.k_n}: must be > 0 when stiffness_rule = 'given'")
    if s.contact.stiffness_rule != "given" and s.contact.k_n != 0:
        raise SceneError(f"{file}: [contact] k_n = {s.contact.k_n}: used only when stiffness_rule = 'given' "
                         f"(here {s.contact.stiffness_rule!r}, which derives k_n from youngs_modulus); remove it "
                         f"or set stiffness_rule = 'given'")
    f = s.fill
    if f.settle_max_time < f.settle_min_time:
        raise SceneError(f"{file}: [fill] settle_max_time = {f.settle_max_time}: must be >= settle_min_time = "
                         f"{f.settle_min_time} (every batch would be cut off before the settling test)")
    # sizes whose grid, grain mass or count cannot be represented: one line, not an overflow deep inside
    D, H, d = s.silo.diameter, s.silo.height, s.d_max
    cells = (D / d) * (D / d) * (H / d)
    if not cells <= MAX_GRID_CELLS:
        raise SceneError(f"{file}: [grains] diameter = {d}: the tube is {D / d:.3g} grain diameters wide and "
                         f"{H / d:.3g} tall, a neighbour grid of {cells:.3g} cells (at most {MAX_GRID_CELLS:.0e}); "
                         f"use larger grains or a smaller tube")
    try:
        mass = s.mean_grain_mass()
        m_min = s.grain_material.density * math.pi / 6 * s.d_min ** 3
        count = s.grain_count
        k_min = (s.contact.k_n if s.contact.stiffness_rule == "given"
                 else s.grain_material.youngs_modulus * s.d_min * (0.5 if s.contact.stiffness_rule == "E_r" else 1))
        column = count * mass / (s.grain_material.density * 0.55 * math.pi * D * D / 4)
    except (ArithmeticError, ValueError):
        mass = m_min = k_min = column = math.nan
        count = 0
    if not (0 < m_min and math.isfinite(mass) and 0 < k_min < math.inf and math.isfinite(column)):
        raise SceneError(f"{file}: [grains] diameter = {d}, [materials.{_name(s.grains.material)}] density = "
                         f"{s.grain_material.density}, youngs_modulus = {s.grain_material.youngs_modulus}: the "
                         f"grain mass ({m_min:.3g} kg) or contact stiffness ({k_min:.3g} N/m) is not a positive "
                         f"finite number; use physical magnitudes (SI units)")
    for p in PAIR_NAMES:
        _check_pair(file, p, getattr(s.pairs, p))
    e = s.effects
    if not e.rotation:
        for name in ("grain_friction", "wall_friction", "base_friction", "rolling_resistance"):
            if getattr(e, name):
                raise SceneError(f"{file}: [effects] rotation = false: {name} = true needs rotation; "
                                 f"switch rotation on or {name} off")
    # the fill must fit: settled column at a random-loose packing fraction plus one batch poured above it
    phi = 0.55
    area = math.pi * s.silo.diameter ** 2 / 4
    column = s.grain_count * s.mean_grain_mass() / (s.grain_material.density * phi * area)
    per_layer = max(1, _lattice_sites(s.silo.diameter, s.d_max))
    batch_layers = math.ceil(s.fill.batch_count / per_layer)
    top = column + s.fill.pour_height + (batch_layers + 1) * 1.1 * s.d_max
    if top > s.silo.height:
        raise SceneError(f"{file}: [silo] height = {s.silo.height}: the fill does not fit: a column of "
                         f"{s.grain_count} grains is about {column:.3f} m tall and the last batch is poured "
                         f"up to {top:.3f} m; make the tube at least that tall or fill less")


def _lattice_sites(diameter: float, d: float) -> int:
    """Number of square-lattice sites (spacing 1.1 d) inside a circle of the tube less one grain radius."""
    from .fill import SPACING, lattice_sites
    if diameter / d > 400:   # the exact count builds a (D/d)^2 mesh: use the area estimate instead
        return int(math.pi * (0.5 * diameter - 0.5 * d) ** 2 / (SPACING * d) ** 2)
    return len(lattice_sites(diameter, d))


def with_overrides(scene: Scene, **tables) -> Scene:
    """A copy of ``scene`` with fields of its tables replaced: ``with_overrides(s, time={"dt": 1e-5})``."""
    parts = {name: replace(getattr(scene, name), **vals) for name, vals in tables.items()}
    return replace(scene, **parts)
