"""The accuracy study's plan: which settings it runs and the runs of each (taichi_silo/study/accuracy.py).

Contract
- ``AXES``, ``DEFAULT_VALUES``, ``QUICK_VALUES``, ``STR_AXES``: the axes and their values (--values, --quick).
- ``build_settings(path, base_ov, axes, values, precision, reference, baseline)`` loads the scene (``path`` with
  the overrides ``base_ov``) and returns the ``Setting`` list: the reference first, then the baseline, then each
  axis value that differs from the baseline, each with the scene overrides and precision it means (values the
  scene does not allow are skipped with a line on stderr).  Raises SceneError on a bad --values or --reference.
- ``attach_specs(settings, scene_arg, base_ov, seeds)`` returns the ``RunSpec`` of every setting and seed (one
  spec where settings are the same run) and fills each ``Setting.specs``.
- Writes nothing; runs nothing.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field

from .. import quality
from ..scene import SceneError, load_scene
from .runner import RunSpec


AXES = ("dt", "stiffness", "law", "precision", "settle", "window", "skin", "grains", "fall", "drop", "quality")
DEFAULT_VALUES = {
    "dt": (0.05, 0.1, 0.2, 0.4, 0.8),
    "stiffness": (0.3, 0.1),
    "law": ("linear", "hertz"),
    "precision": ("f64", "f32"),
    "settle": (0.1, 10.0, 100.0),
    "window": (2.0, 0.25),
    "skin": (0.0, 0.1, 0.3),
    "grains": (1.25, 1.5),
    "fall": ("stepped", "closed_form"),
    "drop": (2.0, 0.5),
    "quality": ("fast", "balanced", "accurate"),
}
QUICK_VALUES = {
    "dt": (0.1, 0.8), "stiffness": (0.3,), "law": ("hertz",), "precision": ("f32",), "settle": (10.0,),
    "window": (0.25,), "skin": (0.3,), "grains": (1.5,), "fall": ("closed_form",),
    "drop": (2.0,), "quality": ("fast",),
}
STR_AXES = ("law", "precision", "fall", "quality")


@dataclass
class Setting:
    axis: str
    value: str
    overrides: dict
    precision: str
    role: str = ""                       # reference, baseline or ""
    note: str = ""
    specs: list = field(default_factory=list)


# ---------------------------------------------------------------------------------------------- settings

def _fmt(v) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def _parse_values(items) -> dict:
    out = {}
    for item in items:
        axis, sep, vals = item.partition("=")
        axis = axis.strip()
        if not sep or axis not in AXES or not vals.strip():
            raise SceneError(f"--values {item!r}: expected AXIS=V1,V2,... with AXIS one of {', '.join(AXES)}")
        parts = [v.strip() for v in vals.split(",") if v.strip()]
        if axis in STR_AXES:
            allowed = DEFAULT_VALUES[axis]
            bad = [v for v in parts if v not in allowed]
            if bad:
                raise SceneError(f"--values {axis}={bad[0]}: allowed {', '.join(allowed)}")
            out[axis] = tuple(parts)
        else:
            try:
                nums = tuple(float(v) for v in parts)
            except ValueError:
                raise SceneError(f"--values {item!r}: {axis} values must be numbers") from None
            lo = 0.0 if axis == "skin" else 1e-12
            for v in nums:
                if not (math.isfinite(v) and v >= lo) or (axis == "dt" and v > 1.0):
                    raise SceneError(f"--values {axis}={v:g}: must be " + (
                        "in (0, 1] (a fraction of the stability limit)" if axis == "dt"
                        else "in [0, 1]" if axis == "skin" else "a finite number > 0"))
            out[axis] = nums
    return out


def _dt_stable(scene, seed=0):
    return quality.dt_stable(scene, seed)


def _scene_dt_fraction(scene) -> float:
    return scene.time.dt / _dt_stable(scene)


def _follow_dt(path, base_ov: dict, ov: dict, fraction: float) -> dict:
    """``ov`` plus time.dt at ``fraction`` of the stability limit of the scene with ``ov`` applied."""
    s = load_scene(path, {**base_ov, **ov})
    return {**ov, "time.dt": quality.floor_sig(fraction * _dt_stable(s))}


def build_settings(path, base_ov: dict, axes, values: dict, precision: str = "f64",
                   reference: str = "quality=accurate", baseline: bool = True) -> list[Setting]:
    """The reference first, then the baseline (unless ``baseline`` is false), then each axis value that differs
    from the baseline.  ``reference`` is ``AXIS=VALUE``: that setting is the reference (default: the accurate
    quality preset)."""
    base = load_scene(path, base_ov)
    f0 = _scene_dt_fraction(base)
    r_axis, _, r_val = reference.partition("=")
    if r_axis not in AXES or not r_val:
        raise SceneError(f"--reference {reference!r}: expected AXIS=VALUE with AXIS one of {', '.join(AXES)}")
    r_val = _parse_values([reference])[r_axis][0]
    ref = _setting(path, base_ov, base, f0, r_axis, r_val, precision)
    base_setting = Setting("baseline", "scene", {}, precision, "baseline",
                           f"the scene as written (dt = {f0:.3f} dt_stable)")
    if ref is None:                                   # the reference value is the scene's own
        ref, base_setting = base_setting, None
    ref.role = "reference"
    settings = [ref] + ([base_setting] if baseline and base_setting else [])
    for axis in axes:
        for v in values.get(axis, DEFAULT_VALUES[axis]):
            st = _setting(path, base_ov, base, f0, axis, v, precision)
            if st is not None and not (st.axis == ref.axis and st.value == ref.value):
                settings.append(st)
    return settings


def _setting(path, base_ov, base, f0, axis, v, precision) -> Setting | None:
    """One axis value as a Setting; None where it is the baseline's own value or the scene does not allow it."""
    gmat = base.grains.material
    ov, prec, note = {}, precision, ""
    try:
        if axis == "dt":
            ov = {"time.dt": quality.floor_sig(v * _dt_stable(base))}
            if ov["time.dt"] == base.time.dt:
                return None
        elif axis == "stiffness":
            if v == 1.0:
                return None
            if base.contact.stiffness_rule == "given":
                ov = {"contact.k_n": base.contact.k_n * v}
            else:
                ov = {f"materials.{gmat}.youngs_modulus": float(f"{base.grain_material.youngs_modulus * v:.6g}")}
            ov = _follow_dt(path, base_ov, ov, f0)
        elif axis == "law":
            if v == base.contact.law:
                return None
            ov = _follow_dt(path, base_ov, {"contact.law": v}, f0)
        elif axis == "precision":
            if v == precision:
                return None
            prec = v
        elif axis == "settle":
            if v == 1.0:
                return None
            ov = {"fill.settle_ratio": float(f"{base.fill.settle_ratio * v:.6g}")}
        elif axis == "window":
            if v == 1.0:
                return None
            ov = {"fill.average_window": float(f"{base.fill.average_window * v:.6g}")}
        elif axis == "skin":
            if v == base.contact.neighbour_skin:
                return None
            ov = {"contact.neighbour_skin": v}
        elif axis == "grains":
            if v == 1.0:
                return None
            ov = _follow_dt(path, base_ov, _coarser(base, v), f0)
            note = f"{load_scene(path, {**base_ov, **ov}).grain_count} grains"
        elif axis == "fall":
            if v == base.fill.free_fall:
                return None
            ov = {"fill.free_fall": v}
        elif axis == "drop":
            if v == 1.0:
                return None
            if base.fill.base_reading != "mobilised":
                raise SceneError("the base is lowered only when fill.base_reading = \"mobilised\"")
            ov = {"fill.base_drop_speed": float(f"{base.fill.base_drop_speed * v:.6g}")}
        elif axis == "quality":
            if v == "balanced":
                return None
            ov = quality.preset_overrides(base, v)
        load_scene(path, {**base_ov, **ov})          # the setting must be a valid scene
    except SceneError as err:
        print(f"study accuracy: {axis} = {v}: skipped, the scene does not allow it ({err})", file=sys.stderr)
        return None
    return Setting(axis, _fmt(v), ov, prec, note=note)


def _coarser(scene, s: float) -> dict:
    g = scene.grains
    ov = {}
    if g.diameter > 0:
        ov["grains.diameter"] = float(f"{g.diameter * s:.6g}")
    else:
        ov["grains.diameter_min"] = float(f"{g.diameter_min * s:.6g}")
        ov["grains.diameter_max"] = float(f"{g.diameter_max * s:.6g}")
    if g.count > 0:
        ov["grains.count"] = max(1, round(g.count / s ** 3))
    ov["fill.batch_count"] = max(1, round(scene.fill.batch_count / s ** 3))
    return ov


def _overrides_list(base_ov: dict, ov: dict) -> tuple:
    return tuple(f"{k}={_toml(v)}" for k, v in {**base_ov, **ov}.items())


def _toml(v) -> str:
    from ..scene import _toml_value
    return _toml_value(v)


def attach_specs(settings, scene_arg: str, base_ov: dict, seeds: int) -> list[RunSpec]:
    """RunSpecs for every setting and seed; settings that are the same run share its spec (one run)."""
    by_key, specs = {}, []
    for st in settings:
        for seed in range(seeds):
            spec = RunSpec(scene=scene_arg, seed=seed, precision=st.precision,
                           overrides=_overrides_list(base_ov, st.overrides),
                           label=f"{st.axis}-{st.value}_s{seed}", meta=(("axis", st.axis), ("value", st.value)))
            k = json.dumps(spec.key(), sort_keys=True)
            if k not in by_key:
                by_key[k] = spec
                specs.append(spec)
            st.specs.append(by_key[k])
    return specs
