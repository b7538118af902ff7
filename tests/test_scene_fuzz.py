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
