"""Property-based tests of the scene loader: random and mutated scenes, nudged numbers, random text and random
bytes either load into a scene that satisfies every check the loader promises or raise a one-line SceneError
naming the file; never anything else.
"""
from __future__ import annotations

import copy

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import FILE, VALID, to_toml
from taichi_silo.scene import SceneError, load_scene, parse_scene


# ------------------------------------------------------------------------------- property-based: the loader
PATHS = []


def _collect(d, prefix=""):
    for k, v in d.items():
        PATHS.append(prefix + k)
        if isinstance(v, dict):
            _collect(v, prefix + k + ".")


_collect(VALID)
KEYS = sorted({p.rsplit(".", 1)[-1] for p in PATHS} | {"diameter_min", "diameter_max", "fill_mass", "k_n",
                                                      "settle_max_time", "base_material", "name", "law",
                                                      "grain_grain", "grain_base", "poisson_ratio"})
TABLE_PATHS = [p for p in PATHS if isinstance(eval("VALID" + "".join(f"[{x!r}]" for x in p.split("."))), dict)]

scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2 ** 63), max_value=2 ** 63 - 1),
    st.sampled_from([0, 1, -1, 10 ** 30]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 5e-324, 1e300, 0.5, 1.0, 1.0000001, 0.004, 0.025, 1e-5, 2.0]),
    st.text(max_size=12),
    st.sampled_from(["grain", "wall", "linear", "E_d", "E_r", "given", "hertz", ""]),
    st.lists(st.integers(-3, 3), max_size=3),
)
values = st.one_of(scalars, st.dictionaries(st.sampled_from(KEYS), scalars, max_size=3))


@st.composite
def mutated_scene(draw):
    doc = copy.deepcopy(VALID)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["set", "delete", "add", "scale"]))
        if kind == "add":
            path = draw(st.sampled_from(TABLE_PATHS)) + "." + draw(st.sampled_from(KEYS + ["junk"]))
        else:
            path = draw(st.sampled_from(PATHS))
        *parents, last = path.split(".")
        t = doc
        try:
            for p in parents:
                t = t[p]
        except (KeyError, TypeError):
            continue
        if not isinstance(t, dict):
            continue
        if kind == "delete":
            t.pop(last, None)
        elif kind == "scale" and isinstance(t.get(last), (int, float)) and not isinstance(t.get(last), bool):
            t[last] = type(t[last])(t[last] * draw(st.sampled_from([0, -1, 1e-3, 0.5, 2, 10, 1e6])))
        else:
            t[last] = draw(values)
    return to_toml(doc)


NUMERIC = [p for p in PATHS if isinstance(eval("VALID" + "".join(f"[{x!r}]" for x in p.split("."))), (int, float))
           and not isinstance(eval("VALID" + "".join(f"[{x!r}]" for x in p.split("."))), bool)]


@st.composite
def nudged_scene(draw):
    """A valid scene with a few numbers scaled or booleans flipped: mostly valid, sometimes just not."""
    doc = copy.deepcopy(VALID)
    for _ in range(draw(st.integers(1, 6))):
        path = draw(st.sampled_from(NUMERIC + ["effects.gravity", "effects.rotation", "output.record"]))
        *parents, last = path.split(".")
        t = doc
        for p in parents:
            t = t[p]
        if isinstance(t[last], bool):
            t[last] = not t[last]
        else:
            t[last] = type(t[last])(t[last] * draw(st.floats(0.05, 20)))
    return to_toml(doc)


def check_loader(text: str):
    try:
        scene = parse_scene(text, FILE)
    except SceneError as err:
        msg = str(err)
        assert "\n" not in msg and msg.startswith(FILE + ":"), msg
        return
    # a scene that loads satisfies every check the loader promises
    assert 0 < scene.d_min <= scene.d_max < scene.silo.diameter
    assert scene.time.dt > 0 and scene.silo.height > 0 and scene.fill.batch_count > 0
    assert 1 <= scene.grain_count < 10 ** 8
    for mat in scene.materials.values():
        assert mat.density > 0 and mat.youngs_modulus > 0 and 0 < mat.restitution <= 1 and mat.friction >= 0
    assert scene.grains.material in scene.materials and scene.silo.wall_material in scene.materials
    if not scene.effects.rotation:
        assert not (scene.effects.grain_friction or scene.effects.wall_friction or scene.effects.base_friction)
    if scene.grain_count <= 20000:
        from taichi_silo.guards import timestep_report
        from taichi_silo.model import Model
        model = Model.from_scene(scene)
        assert min(model.cell) >= scene.d_max
        r = timestep_report(model, scene.time.dt)
        assert r["dt_stable"] > 0 and r["t_contact"] > 0


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_scene())
def test_mutated_scenes_load_or_raise_scene_error(text):
    check_loader(text)


@settings(max_examples=200, deadline=None)
@given(nudged_scene())
def test_nudged_scenes_load_or_raise_scene_error(text):
    check_loader(text)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_random_text_loads_or_raises_scene_error(text):
    check_loader(text)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_in_a_file_load_or_raise_scene_error(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("bytes") / "b.toml"
    p.write_bytes(data)
    try:
        load_scene(p)
    except SceneError as err:
        assert "\n" not in str(err)


# ----------------------------------------------------- property-based: every numeric key over the float range
import math  # noqa: E402
from dataclasses import fields as _fields  # noqa: E402

import pytest  # noqa: E402

from conftest import ROOT  # noqa: E402
from taichi_silo.schema import PAIR_NAMES, TABLES, Material, Pair  # noqa: E402

SMOKE = (ROOT / "scenes" / "smoke.toml").read_text()
SMOKE_FILE = "smoke.toml"


def _numeric_keys():
    """(dotted key, dataclass field) of every numeric key of every table, materials and pairs included."""
    out = []
    tables = [(name, cls) for name, cls in TABLES.items()]
    tables += [(f"materials.{m}", Material) for m in ("grain", "wall")]
    tables += [(f"pairs.{p}", Pair) for p in PAIR_NAMES]
    for name, cls in tables:
        for f in _fields(cls):
            want = f.type if isinstance(f.type, str) else f.type.__name__
            if want in ("float", "int"):
                out.append((f"{name}.{f.name}", f))
    return out


NUMERIC_KEYS = _numeric_keys()


def _edges(f):
    """The range bounds of a key and the floats just inside and just outside them."""
    check = f.metadata["check"]
    lo_hi = [float(x) for x in check.range_text.split("[", 1)[-1].split("]")[0].split(",")]
    out = [0.0, -0.0, -1.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1e-300, 1e300, math.inf, -math.inf,
           math.nan, 1.7976931348623157e308]
    for b in lo_hi:
        out += [b, math.nextafter(b, -math.inf), math.nextafter(b, math.inf), b * (1 - 1e-9), b * (1 + 1e-9)]
    return out


def _values(f):
    want = f.type if isinstance(f.type, str) else f.type.__name__
    floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
                       st.sampled_from(_edges(f)))
    if want == "int":
        lo_hi = f.metadata["check"].range_text.split("[", 1)[-1].split("]")[0].split(",")
        lo, hi = int(float(lo_hi[0])), int(float(lo_hi[1]))
        return st.one_of(st.integers(min_value=-(2 ** 63), max_value=2 ** 63 - 1),
                         st.sampled_from([lo, lo - 1, lo + 1, hi, hi - 1, hi + 1, 0, -1]), floats)
    return floats


def test_every_numeric_key_has_a_range():
    for dotted, f in NUMERIC_KEYS:
        assert getattr(f.metadata.get("check"), "range_text", ""), dotted


@pytest.mark.parametrize("dotted", [k for k, _ in NUMERIC_KEYS])
def test_every_numeric_key_over_the_whole_float_range(dotted):
    """Any float (subnormals, infinities, nan, the range bounds and just outside them) set on any numeric key
    of the smoke scene: the scene loads and ``check``'s model and time-step report raise nothing, or the
    loader raises one line naming the key."""
    f = dict(NUMERIC_KEYS)[dotted]
    name = dotted.rsplit(".", 1)[-1]

    @settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(value=_values(f), hertz=st.booleans())
    def run(value, hertz):
        over = {dotted: value}
        if dotted == "contact.k_n":
            over["contact.stiffness_rule"] = "given"
        if hertz:
            over["contact.law"] = "hertz"
        try:
            scene = parse_scene(SMOKE, SMOKE_FILE, overrides=over)
        except SceneError as err:
            msg = str(err)
            assert "\n" not in msg and msg.startswith(SMOKE_FILE + ":"), msg
            assert name in msg, msg
            return
        assert math.isfinite(float(getattr_path(scene, dotted)))
        from taichi_silo.guards import timestep_report
        from taichi_silo.model import Model
        if scene.grain_count > 20000:
            return
        try:
            model = Model.from_scene(scene)
            r = timestep_report(model, scene.time.dt)
        except SceneError as err:
            msg = str(err)
            assert "\n" not in msg and msg.startswith(SMOKE_FILE + ":"), msg
            return
        assert r["dt_stable"] > 0 and r["t_contact"] > 0

    run()


def getattr_path(scene, dotted):
    *tables, last = dotted.split(".")
    node = scene
    for t in tables:
        node = node[t] if isinstance(node, dict) else getattr(node, t)
    return getattr(node, last)


def test_a_derived_quantity_out_of_float_range_is_the_one_line_error():
    """A scene that bypassed the loader's ranges (with_overrides) and gives grains of zero mass: the model
    refuses it with the one-line SceneError naming the keys, not a ZeroDivisionError later."""
    from taichi_silo.model import Model
    from taichi_silo.scene import with_overrides
    scene = with_overrides(parse_scene(SMOKE, SMOKE_FILE), grains={"diameter": 1e-200})
    with pytest.raises(SceneError) as err:
        Model.from_scene(scene)
    msg = str(err.value)
    assert "\n" not in msg and "grain mass" in msg and "diameter = 1e-200" in msg and "density = 1200.0" in msg
