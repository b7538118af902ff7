"""Bad input gets one clear line and exit code 2, never a traceback: scene files (each kind of mistake), the
command line (unknown scenes, options and values, an --out that cannot be written), and a property-based
test that feeds random and mutated scenes to the loader.
"""
from __future__ import annotations
import re

import copy
import json
import math
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ROOT
from taichi_silo.cli import main
from taichi_silo.scene import SceneError, load_scene, parse_scene

FILE = "bad.toml"

# A valid scene as a dict (smoke-like, every table present); the cases below break one thing at a time.
VALID = {
    "scene": {"description": "a valid scene", "sources": "made up"},
    "silo": {"diameter": 0.025, "height": 0.2, "wall_material": "wall"},
    "grains": {"material": "grain", "diameter": 0.004, "count": 60},
    "materials": {
        "grain": {"density": 1200.0, "youngs_modulus": 5.0e5, "restitution": 0.5, "friction": 0.4},
        "wall": {"density": 1190.0, "youngs_modulus": 3.0e9, "restitution": 0.5, "friction": 0.4},
    },
    "pairs": {"grain_wall": {"friction": 0.3}},
    "contact": {"law": "linear", "stiffness_rule": "E_d"},
    "effects": {"gravity": True, "rotation": True},
    "time": {"dt": 1.0e-5},
    "fill": {"batch_count": 30, "pour_height": 0.01, "settle_min_time": 0.02},
    "output": {"record": False},
}


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def _key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else _value(k)


def to_toml(doc: dict) -> str:
    """A minimal TOML writer: top-level scalars first, then [table] and [table.sub] sections."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]

    def section(prefix, table):
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        subs = {k: v for k, v in table.items() if isinstance(v, dict)}
        lines.append(f"[{prefix}]")
        lines.extend(f"{_key(k)} = {_value(v)}" for k, v in scalars.items())
        for k, v in subs.items():
            section(f"{prefix}.{_key(k)}", v)

    for k, v in doc.items():
        if isinstance(v, dict):
            section(_key(k), v)
    return "\n".join(lines) + "\n"


def with_change(path: str, value=None, delete=False) -> str:
    doc = copy.deepcopy(VALID)
    *parents, last = path.split(".")
    t = doc
    for p in parents:
        t = t.setdefault(p, {})
    if delete:
        del t[last]
    else:
        t[last] = value
    return to_toml(doc)


def scene_error(text: str) -> str:
    with pytest.raises(SceneError) as err:
        parse_scene(text, FILE)
    msg = str(err.value)
    assert "\n" not in msg, msg
    assert msg.startswith(FILE + ":"), msg
    return msg


def test_the_valid_scene_loads():
    s = parse_scene(to_toml(VALID), FILE)
    assert s.grain_count == 60 and s.name == "bad"


# ----------------------------------------------------------------------------------------- scene files
def test_missing_file(tmp_path):
    with pytest.raises(SceneError) as err:
        load_scene(tmp_path / "nope.toml")
    assert str(err.value) == f"{tmp_path / 'nope.toml'}: scene file not found"


def test_a_folder_or_unreadable_bytes(tmp_path):
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(tmp_path)
    p = tmp_path / "latin1.toml"
    p.write_bytes(b"[scene]\ndescription = \"\xe9\"\n")
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(p)


def test_toml_syntax_error():
    msg = scene_error(to_toml(VALID) + "[silo\n")
    assert "TOML syntax error" in msg and "line" in msg


@pytest.mark.parametrize("path, close", [("silo.diamter", "diameter"), ("materials.grain.densty", "density"),
                                         ("fill.batchcount", "batch_count"), ("pairs.grain_wal", "grain_wall"),
                                         ("silos", "silo")])
def test_unknown_key_names_it_and_suggests_the_close_one(path, close):
    value = {} if path in ("pairs.grain_wal", "silos") else 1.0
    msg = scene_error(with_change(path, value))
    name = path.rsplit(".", 1)[-1]
    assert f"unknown key {name!r}" in msg and f"did you mean {close!r}" in msg and "allowed:" in msg


@pytest.mark.parametrize("path, value, want", [
    ("silo.diameter", "wide", "must be a number"),
    ("silo.diameter", True, "must be a number"),
    ("grains.count", 60.5, "must be an integer"),
    ("grains.count", "60", "must be an integer"),
    ("effects.gravity", 1, "must be true or false"),
    ("silo.wall_material", 3, "must be a string"),
    ("time.dt", [1e-5], "must be a number"),
    ("silo", 3, "must be a table"),
    ("scene", 3, "must be a table"),
    ("materials.grain", 2.0, "must be a table"),
    ("materials", "steel", "materials"),
    ("pairs", 1, "must be a table"),
    ("pairs.grain_wall", "x", "must be a table"),
    ("contact.law", "hooke", "allowed linear, hertz"),
    ("contact.stiffness_rule", "E", "allowed E_d, E_r, given"),
    ("time.dt", float("nan"), "must be a finite number"),
    ("silo.height", float("inf"), "must be a finite number"),
])
def test_wrong_type_or_choice(path, value, want):
    msg = scene_error(with_change(path, value))
    assert want in msg
    key = path.split(".")[-1]
    assert key in msg


@pytest.mark.parametrize("path", ["silo.diameter", "silo.height", "silo.wall_material", "grains.material",
                                  "materials.grain.density", "materials.grain.youngs_modulus", "time.dt",
                                  "fill.batch_count"])
def test_missing_required_key(path):
    msg = scene_error(with_change(path, delete=True))
    key = path.split(".")[-1]
    assert f"{key}: missing required key" in msg


def test_missing_table_with_required_keys():
    msg = scene_error(with_change("time", delete=True))
    assert "[time] dt: missing required key" in msg


@pytest.mark.parametrize("path, value, allowed", [
    ("silo.diameter", 0.0, "must be > 0"), ("silo.diameter", -0.025, "must be > 0"),
    ("silo.height", 0.0, "must be > 0"),
    ("grains.diameter", -0.004, "must be >= 0"), ("grains.diameter", 0.0, "give either diameter"),
    ("materials.grain.density", 0.0, "must be > 0"), ("materials.grain.density", -1200.0, "must be > 0"),
    ("materials.wall.youngs_modulus", 0.0, "must be > 0"),
    ("materials.grain.youngs_modulus", -5e5, "must be > 0"),
    ("time.dt", 0.0, "must be > 0"), ("time.dt", -1e-5, "must be > 0"),
    ("grains.count", -5, "must be >= 0"), ("fill.batch_count", 0, "must be > 0"),
    ("materials.grain.restitution", 0.0, "must be in (0, 1]"),
    ("materials.grain.restitution", 1.2, "must be in (0, 1]"),
    ("materials.grain.restitution", -0.5, "must be in (0, 1]"),
    ("materials.wall.restitution", 1.0000001, "must be in (0, 1]"),
    ("pairs.grain_wall.restitution", 1.5, "must be in (0, 1]"),
    ("pairs.grain_wall.restitution", 0.0, "must be in (0, 1]"),
    ("materials.grain.friction", -0.1, "must be >= 0"),
    ("pairs.grain_wall.friction", -0.3, "must be >= 0"),
    ("materials.grain.poisson_ratio", 0.5, "must be in (-1, 0.5)"),
    ("contact.k_t_ratio", 0.0, "must be > 0"),
])
def test_out_of_range_value_names_file_key_value_and_what_is_allowed(path, value, allowed):
    msg = scene_error(with_change(path, value))
    key = path.split(".")[-1]
    assert key in msg and allowed in msg
    assert repr(value) in msg or str(value) in msg


def test_restitution_1_and_friction_0_are_allowed():
    doc = copy.deepcopy(VALID)
    doc["materials"]["grain"].update(restitution=1.0, friction=0.0)
    parse_scene(to_toml(doc), FILE)


def test_grains_wider_than_the_tube():
    msg = scene_error(with_change("grains.diameter", 0.03))
    assert "[grains] diameter = 0.03" in msg and "narrower than the tube" in msg and "0.025" in msg


def test_grains_wider_than_a_cell_cannot_happen():
    """The grid sizes its cells from the largest grain: every cell edge is >= d_max for any scene."""
    from taichi_silo.model import Model
    for d, D, H in [(0.004, 0.025, 0.2), (0.0249, 0.025, 0.2), (0.004, 0.0079, 0.01), (0.0039, 0.05, 0.0041)]:
        doc = copy.deepcopy(VALID)
        doc["grains"].update(diameter=d, count=1)
        doc["silo"].update(diameter=D, height=max(H, 0.2))
        doc["fill"]["batch_count"] = 1
        model = Model.from_scene(parse_scene(to_toml(doc), FILE))
        assert min(model.cell) >= d


def test_a_fill_that_does_not_fit():
    msg = scene_error(with_change("grains.count", 100000))
    assert "[silo] height = 0.2" in msg and "does not fit" in msg and "100000 grains" in msg


def test_a_grid_too_large_to_allocate():
    doc = copy.deepcopy(VALID)
    doc["grains"].update(diameter=1e-6, count=1)
    doc["fill"]["batch_count"] = 1
    msg = scene_error(to_toml(doc))
    assert "[grains] diameter = 1e-06" in msg and "cells" in msg


@pytest.mark.parametrize("effect", ["grain_friction", "wall_friction", "base_friction"])
def test_an_effect_that_needs_another_that_is_off(effect):
    doc = copy.deepcopy(VALID)
    doc["effects"] = {"rotation": False, "grain_friction": False, "wall_friction": False,
                      "base_friction": False}
    parse_scene(to_toml(doc), FILE)                      # all off: fine
    doc["effects"][effect] = True
    msg = scene_error(to_toml(doc))
    assert "[effects] rotation = false" in msg and f"{effect} = true needs rotation" in msg


@pytest.mark.parametrize("change, want", [
    ({"grains": {"material": "grain", "diameter": 0.004, "diameter_min": 0.003, "diameter_max": 0.005,
                 "count": 60}}, "not both"),
    ({"grains": {"material": "grain", "diameter_min": 0.005, "diameter_max": 0.003, "count": 60}},
     "diameter_min = 0.005"),
    ({"grains": {"material": "grain", "diameter": 0.004}}, "give exactly one of count"),
    ({"grains": {"material": "grain", "diameter": 0.004, "count": 5, "fill_mass": 0.1}},
     "give exactly one of count"),
    ({"grains": {"material": "sand", "diameter": 0.004, "count": 5}}, "[grains] material = 'sand': no such"),
    ({"grains": {"material": "", "diameter": 0.004, "count": 5}}, "[grains] material = '': no such"),
    ({"silo": {"diameter": 0.025, "height": 0.2, "wall_material": ""}}, "[silo] wall_material = '': no such"),
    ({"silo": {"diameter": 0.025, "height": 0.2, "wall_material": "wall", "base_material": "glass"}},
     "[silo] base_material = 'glass': no such"),
    ({"contact": {"stiffness_rule": "given"}}, "[contact] k_n = 0.0: must be > 0 when"),
    ({"contact": {"stiffness_rule": "E_d", "k_n": 1000.0}}, "[contact] k_n = 1000.0: used only when"),
    ({"scene": {"name": "../escape"}}, "[scene] name = '../escape'"),
    ({"scene": {"name": ""}}, "[scene] name = ''"),
    ({"fill": {"batch_count": 30, "settle_min_time": 2.0, "settle_max_time": 1.0}},
     "[fill] settle_max_time = 1.0"),
])
def test_cross_field_mistakes(change, want):
    doc = copy.deepcopy(VALID)
    doc.update(change)
    assert want in scene_error(to_toml(doc))


def test_absurd_magnitudes_are_scene_errors_not_crashes():
    for path, value in [("grains.diameter", 1e200), ("silo.diameter", 1e300), ("materials.grain.density", 5e-324),
                        ("materials.grain.youngs_modulus", 5e-324), ("grains.count", 10 ** 30),
                        ("grains.count", 2 ** 70)]:
        scene_error(with_change(path, value))


# ----------------------------------------------------------------------------------------------- the CLI
def run_cli(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def one_line_error(rc, err):
    assert rc == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


@pytest.mark.parametrize("cmd", ["scene", "check"])
def test_cli_unknown_scene_suggests_close_names(capsys, cmd):
    line = one_line_error(*run_cli(capsys, cmd, "smok")[::2])
    assert "unknown scene 'smok'" in line and "did you mean smoke" in line


def test_cli_unknown_scene_without_close_names(capsys):
    line = one_line_error(*run_cli(capsys, "check", "zzzzzzzz")[::2])
    assert "unknown scene 'zzzzzzzz'" in line and "did you mean" not in line and "list" in line


@pytest.mark.parametrize("argv, want", [
    (["scene", "smoke", "--bogus"], "--bogus"),
    (["scene", "smoke", "--precision", "f16"], "f16"),
    (["scene", "smoke", "--arch", "tpu"], "tpu"),
    (["scene", "smoke", "--seed", "abc"], "abc"),
    (["scene", "smoke", "--threads", "0"], "--threads"),
    (["scene", "smoke", "--threads", "-2"], "--threads"),
    (["scene", "smoke", "--record-every", "-1"], "--record-every"),
    (["scene", "smoke", "--record-every", "nan"], "--record-every"),
    (["frobnicate"], "frobnicate"),
    ([], "required"),
    (["check"], "scene"),
])
def test_cli_unknown_options_and_bad_values(capsys, argv, want):
    line = one_line_error(*run_cli(capsys, *argv)[::2])
    assert want in line


def test_cli_out_that_cannot_be_written(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    line = one_line_error(*run_cli(capsys, "scene", "smoke", "--out", str(blocker / "sub"), "--no-record")[::2])
    assert f"--out {blocker / 'sub'}: cannot write there" in line


@pytest.mark.parametrize("cmd", ["scene", "check"])
def test_cli_bad_scene_file_is_one_line(capsys, tmp_path, cmd):
    p = tmp_path / "broken.toml"
    p.write_text(with_change("materials.grain.restitution", 1.5))
    line = one_line_error(*run_cli(capsys, cmd, str(p), *(["--out", str(tmp_path / "o")] if cmd == "scene"
                                                          else []))[::2])
    assert line == f"error: {p}: [materials.grain] restitution = 1.5: must be in (0, 1]"
    p.write_text("[silo\n")
    line = one_line_error(*run_cli(capsys, cmd, str(p))[::2])
    assert str(p) in line and "TOML syntax error" in line
    line = one_line_error(*run_cli(capsys, cmd, str(tmp_path / "missing.toml"))[::2])
    assert "missing.toml: scene file not found" in line


def test_cli_refuses_an_unstable_dt_with_the_numbers(capsys, tmp_path):
    from taichi_silo.guards import timestep_report
    from taichi_silo.model import Model
    ok = load_scene(ROOT / "scenes" / "smoke.toml")
    lim = timestep_report(Model.from_scene(ok), ok.time.dt)["dt_stable"]
    p = tmp_path / "fast.toml"
    p.write_text(re.sub(r"(?m)^dt = .*$", f"dt = {1.1 * lim!r}", (ROOT / "scenes" / "smoke.toml").read_text()))
    line = one_line_error(*run_cli(capsys, "scene", str(p), "--out", str(tmp_path / "o"), "--quiet")[::2])
    assert "above the stability limit" in line and f"{lim:.3g}" in line and "use dt <=" in line
    assert not (tmp_path / "o" / "summary.json").exists()
    rc, out, err = run_cli(capsys, "check", str(p))
    assert rc == 2 and "REFUSED" in out


def test_cli_check_prints_the_report_without_running(capsys):
    from taichi_silo.guards import timestep_report
    from taichi_silo.model import Model
    rc, out, err = run_cli(capsys, "check", "smoke")
    s = load_scene(ROOT / "scenes" / "smoke.toml")
    r = timestep_report(Model.from_scene(s), s.time.dt)
    assert rc == 0
    for key in ("dt_stable", "dt_single_contact", "t_contact"):
        assert f"{r[key]:.3g} s" in out
    assert f"{r['resolution']:.1f} steps" in out


def test_cli_in_a_subprocess_prints_no_traceback(tmp_path):
    res = subprocess.run([sys.executable, "-m", "taichi_silo", "scene", str(tmp_path / "nope.toml")],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip() == f"error: {tmp_path / 'nope.toml'}: scene file not found"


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
