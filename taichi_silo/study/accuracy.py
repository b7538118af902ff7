"""The accuracy study: what each cheaper choice costs in error and each finer one in time, for one scene.

``python -m taichi_silo study accuracy SCENE [--axes dt,precision,...] [--seeds 2] [--set KEY=VALUE ...]``

Contract
- Settings: a *reference* (the ``accurate`` quality preset: dt = 0.05 of the stability limit, settle_ratio x0.1,
  averaging window x2; f64; the scene's physics), a *baseline* (the scene as written, = ``balanced``), and for
  each axis its values, each changing that one axis from the baseline:

  ======== ====================================================== =========================================
  axis     value                                                  override(s)
  ======== ====================================================== =========================================
  dt       fraction of the packing stability limit dt_stable      time.dt
  stiffness  factor on the grain's Young's modulus (or k_n)       materials.G.youngs_modulus, time.dt (*)
  law      linear or hertz                                        contact.law, time.dt (*)
  precision  f32 or f64                                           (the run's --precision)
  settle   factor on fill.settle_ratio                            fill.settle_ratio
  window   factor on fill.average_window                          fill.average_window
  skin     [contact] neighbour_skin (only if the scene has it)    contact.neighbour_skin
  grains   factor on the grain diameter, same fill mass           grains.diameter, count, batch_count, time.dt (*)
  quality  a preset of taichi_silo/quality.py                     its overrides
  ======== ====================================================== =========================================

  (*) dt follows the new stability limit at the baseline's fraction of it, so a softer or coarser scene runs
  at the same resolution and the time it saves is the time a user would save.
- Every setting runs with ``--seeds`` seeds (packing noise); each run is one ``scene`` subprocess through
  study/runner.py (resumable: finished runs are not run again; local parallel or Dask).
- Errors, per setting, of the seed mean against the reference's seed mean: fitted M_sat and lambda (relative;
  a fit whose standard error exceeds ``FIT_MAX_REL_ERR`` = 50 % of M_sat is left out and counted in ``note``),
  and M_a at each fill level (rms and max relative difference; the reference curve is interpolated at the
  setting's M_t, so a coarser grain size with other fill levels compares too), and at the last common level
  the error in what the walls carry, ``deficit_err_last`` = dM_a / (M_t - M_a,ref) (``deficit_last_rel`` =
  (M_t - M_a,ref) / M_t says how large that signal is).  The seed spread (sample standard deviation over the
  seeds, relative) of M_sat and of M_a is reported for every setting and drawn as a band, so packing noise is
  not read as discretisation error; ``m_a_beyond_noise`` (last common level) and ``m_sat_beyond_noise`` say
  whether the difference of the seed means exceeds twice its standard error.  Levels that hit
  settle_max_time before the settling criterion are counted in ``note``.
- Verification, per setting, in this process: a head-on collision of two of the scene's grains (its law,
  stiffness, restitution, dt and precision; no gravity or friction) at 4 entry phases within one step; the
  realised restitution against an independent solution of the same law: the clamped closed form for the
  linear law (the contact ends when the force would pull), an RK4 integration with 4000 steps per contact for
  Hertz.  ``verify_err`` is the largest relative error over the phases.  Cached in ``verification.json``.
- Outputs in the study folder: ``accuracy.csv`` (one row per setting), ``levels_error.csv`` (per setting and
  fill level: seed-mean M_t, M_a, its seed spread, the reference's M_a there, the relative error),
  ``runs.csv`` (one row per run),
  ``accuracy.png`` (M_a, M_sat and collision-check error against wall time, Pareto front marked), ``command.txt`` (the command line) and
  ``study.json`` (settings, provenance), ``table.md`` (accuracy.csv as the markdown table of docs/accuracy.md).  Wall times are those of the runs of this study (same machine, same
  call); compare them as ratios.
"""
from __future__ import annotations

import json
import math
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

from .. import quality
from ..scene import SceneError, load_scene, parse_override
from .runner import RunSpec, describe, outcome_row, read_levels, run_all, write_csv

HELP = ("accuracy against time: sweep dt, stiffness, contact law, precision, settling, averaging, skin and grain "
        "size over seeds; errors vs the finest setting, a closed-form check, CSV + Pareto plot")

AXES = ("dt", "stiffness", "law", "precision", "settle", "window", "skin", "grains", "quality")
DEFAULT_VALUES = {
    "dt": (0.05, 0.1, 0.2, 0.4, 0.8),
    "stiffness": (0.3, 0.1),
    "law": ("linear", "hertz"),
    "precision": ("f64", "f32"),
    "settle": (0.1, 10.0, 100.0),
    "window": (2.0, 0.25),
    "skin": (0.0, 0.1, 0.3),
    "grains": (1.25, 1.5),
    "quality": ("fast", "balanced", "accurate"),
}
QUICK_VALUES = {
    "dt": (0.1, 0.8), "stiffness": (0.3,), "law": ("hertz",), "precision": ("f32",), "settle": (10.0,),
    "window": (0.25,), "skin": (0.3,), "grains": (1.5,), "quality": ("fast",),
}
STR_AXES = ("law", "precision", "quality")
FIT_MAX_REL_ERR = 0.5     # a Janssen fit whose M_sat standard error exceeds this fraction is not used for M_sat
CSV_KEYS = ("axis", "value", "role", "seeds", "runs_ok", "status", "dt_s", "dt_fraction", "steps_per_contact",
            "wall_time_s", "time_vs_baseline", "time_vs_reference", "m_sat_kg", "m_sat_spread_rel",
            "m_sat_err_rel", "lambda_m", "lambda_err_rel", "m_a_rms_err_rel", "m_a_max_err_rel",
            "m_a_spread_rel", "m_a_beyond_noise", "m_sat_beyond_noise", "deficit_last_rel", "deficit_err_last",
            "e_input", "e_expected", "e_realised", "verify_err",
            "pareto", "overrides", "precision", "note")


@dataclass
class Setting:
    axis: str
    value: str
    overrides: dict
    precision: str
    role: str = ""                       # reference, baseline or ""
    note: str = ""
    specs: list = field(default_factory=list)


def add_arguments(p):
    p.add_argument("scene", help="a scene name (scenes/NAME.toml) or a path to a .toml file")
    p.add_argument("--axes", default=",".join(AXES), metavar="A,B,...",
                   help=f"axes to sweep (default all: {','.join(AXES)}; skin only where the scene has "
                        "[contact] neighbour_skin)")
    p.add_argument("--values", action="append", default=[], metavar="AXIS=V1,V2,...",
                   help="the values of one axis (repeatable), e.g. --values dt=0.1,0.4 --values grains=1.5; "
                        "defaults: " + "; ".join(f"{a}={','.join(map(str, v))}" for a, v in DEFAULT_VALUES.items()))
    p.add_argument("--quick", action="store_true",
                   help="one or two values per axis (" + "; ".join(f"{a}={','.join(map(str, v))}"
                                                                for a, v in QUICK_VALUES.items()) + ")")
    p.add_argument("--seeds", type=int, default=2, metavar="N", help="seeds 0..N-1 per setting (default 2)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE", dest="overrides",
                   help="override a scene key in every run (a reduced variant: --set grains.count=2000 "
                        "--set fill.batch_count=400)")
    p.add_argument("--reference", default="quality=accurate", metavar="AXIS=VALUE",
                   help="the setting every error is measured against (default quality=accurate: dt 0.05 of the "
                        "stability limit, settle_ratio x0.1, window x2), e.g. --reference dt=0.1")
    p.add_argument("--no-baseline", action="store_true",
                   help="do not run the scene as written (time ratios are then against the reference only)")
    p.add_argument("--no-verify", action="store_true", help="skip the closed-form collision check")
    p.add_argument("--no-plot", action="store_true", help="write the tables only")
    p.add_argument("--dry-run", action="store_true", help="print the settings and their overrides, run nothing")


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


# ---------------------------------------------------------------------------------------------- verification

def clamped_restitution(e: float) -> float:
    """Realised restitution of the linear spring-dashpot whose force may not pull: the contact ends when
    k delta + eta delta' reaches 0 (before delta does).  delta(t) = exp(-zeta t) sin(w_d t) / w_d, w0 = v0 = 1."""
    from ..model import zeta_from_restitution
    z = zeta_from_restitution(e)
    wd = math.sqrt(1 - z * z)

    def ddelta(t):
        return math.exp(-z * t) * (math.cos(wd * t) - z * math.sin(wd * t) / wd)

    def force(t):
        return math.exp(-z * t) * math.sin(wd * t) / wd + 2 * z * ddelta(t)

    lo, hi = 0.5 * math.pi / wd, math.pi / wd
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if force(mid) > 0 else (lo, mid)
    return -ddelta(0.5 * (lo + hi))


def hertz_restitution_rk4(e: float, m_eff: float, r_eff: float, e_star: float, v: float,
                          per_contact: int = 4000) -> float:
    """Realised restitution of the Hertz law with Tsuji damping (no attraction) by RK4 of
    m* delta'' = -max((4/3) E* sqrt(R*) delta^1.5 + 2 sqrt(5/6) zeta sqrt(2 E* sqrt(R* delta) m*) delta', 0)."""
    from ..model import zeta_from_restitution
    z = zeta_from_restitution(e)
    c = 2 * math.sqrt(5 / 6) * z

    def acc(d, u):
        if d <= 0:
            return 0.0
        s_n = 2 * e_star * math.sqrt(r_eff * d)
        f = 4 / 3 * e_star * math.sqrt(r_eff) * d ** 1.5 + c * math.sqrt(s_n * m_eff) * u
        return -max(f, 0.0) / m_eff

    t_h = 2.87 * (m_eff ** 2 / (r_eff * e_star ** 2 * v)) ** 0.2
    h = t_h / per_contact
    d, u = 0.0, v
    for _ in range(50 * per_contact):
        k1d, k1u = u, acc(d, u)
        k2d, k2u = u + 0.5 * h * k1u, acc(d + 0.5 * h * k1d, u + 0.5 * h * k1u)
        k3d, k3u = u + 0.5 * h * k2u, acc(d + 0.5 * h * k2d, u + 0.5 * h * k2u)
        k4d, k4u = u + h * k3u, acc(d + h * k3d, u + h * k3u)
        d += h / 6 * (k1d + 2 * k2d + 2 * k3d + k4d)
        u += h / 6 * (k1u + 2 * k2u + 2 * k3u + k4u)
        if d <= 0 or (u < 0 and acc(d, u) == 0.0):
            break
    return -u / v


def _pair_scene(scene):
    from ..scene import with_overrides
    fx = {"gravity": False, "grain_friction": False, "wall_friction": False, "base_friction": False,
          "rotation": False, "rolling_resistance": False, "attraction_cap": 0.0, "air_drag": 0.0}
    return with_overrides(scene, grains={"count": 2, "fill_mass": 0.0, "diameter": scene.d_mean,
                                         "diameter_min": 0.0, "diameter_max": 0.0}, effects=fx)


def verification_key(scene, precision: str) -> str:
    from dataclasses import asdict
    return json.dumps({"precision": precision, "dt": scene.time.dt, "contact": asdict(scene.contact),
                       "grain": asdict(scene.grain_material), "d": scene.d_mean,
                       "pairs": asdict(scene.pairs.grain_grain),
                       "others": [asdict(m) for k, m in sorted(scene.materials.items())]}, sort_keys=True)


def verify_collision(scene, precision: str, phases: int = 4, threads: int | None = None) -> dict:
    """Head-on collision of two of the scene's grains at the scene's dt and ``precision`` (in this process)."""
    from .. import runtime
    from ..engine import Engine
    from ..model import G, Model
    import numpy as np
    runtime.init("cpu", precision, cpu_threads=threads)
    s = _pair_scene(scene)
    model = Model.from_scene(s, 0)
    e_in = model.pairs["grain_grain"].restitution
    r = float(model.radius[0])
    m = float(model.mass[0])
    m_eff, r_eff = 0.5 * m, 0.5 * r
    v = max(0.1, math.sqrt(2 * G * max(scene.fill.pour_height, r)))      # a pour's impact speed
    dt = scene.time.dt
    if scene.contact.law == "hertz":
        es = model.e_star["grain_grain"]
        expected = hertz_restitution_rk4(e_in, m_eff, r_eff, es, v)
        t_c = 2.87 * (m_eff ** 2 / (r_eff * es ** 2 * v)) ** 0.2
    else:
        expected = clamped_restitution(e_in)
        k = model.k_n(2 * r)
        z = model.pairs["grain_grain"].zeta
        t_c = math.pi / (math.sqrt(k / m_eff) * math.sqrt(1 - z * z))
    engine = Engine(model, sensors=False)
    z0 = 0.5 * scene.silo.height
    errs, reals = [], []
    for ph in range(phases):
        gap = (3.0 + ph / phases) * v * dt                      # the contact starts at a different phase
        x = np.array([[-r - 0.5 * gap, 0.0, z0], [r + 0.5 * gap, 0.0, z0]])
        vel = np.array([[0.5 * v, 0.0, 0.0], [-0.5 * v, 0.0, 0.0]])
        engine.set_state(x, vel)
        engine.set_active_height(z0 + 4 * r)
        engine.step(2, dt, int(math.ceil((gap / v + 2.5 * t_c) / dt)) + 5)
        out = engine.velocities(2)
        e_real = float(out[1, 0] - out[0, 0]) / v
        reals.append(e_real)
        errs.append(abs(e_real - expected) / expected)
    return {"e_input": e_in, "e_expected": expected, "e_realised": float(np.mean(reals)),
            "verify_err": float(max(errs)), "steps_per_contact": t_c / dt, "impact_speed": v}


def verify_all(settings, path, base_ov, root: Path, threads=None, log=print) -> dict:
    cache_p = root / "verification.json"
    try:
        cache = json.loads(cache_p.read_text())
    except (OSError, ValueError):
        cache = {}
    results = {}
    todo = []
    for st in settings:
        sc = load_scene(path, {**base_ov, **st.overrides})
        k = verification_key(sc, st.precision)
        if k not in cache:
            todo.append((k, sc, st.precision))
        results[(st.axis, st.value)] = k
    todo.sort(key=lambda t: t[2])                       # one Taichi start per precision
    seen = set()
    for k, sc, prec in todo:
        if k in seen:
            continue
        seen.add(k)
        cache[k] = verify_collision(sc, prec, threads=threads)
        from ..output import write_atomic
        write_atomic(cache_p, json.dumps(cache, indent=1) + "\n")
    if todo:
        log(f"study accuracy: {len(seen)} collision checks run, results in {cache_p}")
    return {key: cache[k] for key, k in results.items()}


# ---------------------------------------------------------------------------------------------- errors

def _stats(vals):
    import numpy as np
    a = np.array([v for v in vals if v is not None and math.isfinite(v)], float)
    if not len(a):
        return None, None
    return float(a.mean()), (float(a.std(ddof=1)) if len(a) > 1 else 0.0)


def _mean_curve(outs):
    """Seed-mean M_t and M_a per level over the runs that measured that level."""
    import numpy as np
    curves = [read_levels(o.out) for o in outs]
    curves = [[(c["m_t_kg"], c["m_a_kg"]) for c in cur if isinstance(c.get("m_a_kg"), float)] for cur in curves]
    curves = [c for c in curves if c]
    if not curves:
        return None
    n = min(len(c) for c in curves)
    a = np.array([c[:n] for c in curves], float)           # (seeds, levels, 2)
    std = a[:, :, 1].std(axis=0, ddof=1) if len(a) > 1 else np.zeros(n)
    return a[:, :, 0].mean(axis=0), a[:, :, 1].mean(axis=0), std


def aggregate(settings, outcomes: dict, verification: dict) -> list[dict]:
    import numpy as np

    def summary_of(st):
        outs = [outcomes[s.run_id] for s in st.specs if s.run_id in outcomes]
        ok = [o for o in outs if o.status == "complete" and (o.summary.get("fit") or {}).get("m_sat")]
        fits = [o.summary["fit"] for o in ok if o.summary["fit"]["m_sat_err"] <= FIT_MAX_REL_ERR * o.summary["fit"]["m_sat"]]
        m_sat, m_sat_sd = _stats([f["m_sat"] for f in fits])
        lam, _ = _stats([f["lambda_m"] for f in fits])
        wall, _ = _stats([o.summary.get("wall_time_s", o.wall_time_s) for o in outs if o.status != "failed"])
        statuses = sorted({o.status for o in outs}) or ["missing"]
        ts = next((o.summary.get("timestep") for o in outs if o.summary.get("timestep")), {}) or {}
        reasons = sorted({o.summary.get("reason") or o.message for o in outs if o.status != "complete"} - {""})
        if len(fits) < len(ok):
            reasons.append(f"M_sat: {len(ok) - len(fits)} of {len(ok)} fits unconstrained (standard error above "
                           f"{FIT_MAX_REL_ERR:.0%} of M_sat: the fill does not reach saturation), left out")
        unsettled = sum(len(o.summary.get("unsettled_levels") or []) for o in outs)
        if unsettled:
            reasons.append(f"{unsettled} level(s) over {len(outs)} runs hit settle_max_time before the settling "
                           "criterion")
        return {"outs": outs, "ok": ok, "fits": fits, "m_sat": m_sat, "m_sat_sd": m_sat_sd, "lambda": lam, "wall": wall,
                "status": "/".join(statuses), "curve": _mean_curve(ok), "timestep": ts, "reasons": reasons}

    sums = [summary_of(st) for st in settings]
    level_rows = []
    ref = sums[0]
    base = next((s for st, s in zip(settings, sums) if st.role == "baseline"), ref)
    rows = []
    for st, s in zip(settings, sums):
        ts = s["timestep"]
        row = {"axis": st.axis, "value": st.value, "role": st.role, "seeds": len(st.specs), "runs_ok": len(s["ok"]),
               "status": s["status"], "dt_s": ts.get("dt"),
               "dt_fraction": (ts["dt"] / ts["dt_stable"]) if ts.get("dt_stable") else None,
               "wall_time_s": s["wall"], "m_sat_kg": s["m_sat"], "lambda_m": s["lambda"],
               "m_sat_spread_rel": (s["m_sat_sd"] / s["m_sat"]) if s["m_sat"] else None,
               "overrides": ";".join(_overrides_list({}, st.overrides)), "precision": st.precision,
               "note": "; ".join(x for x in [st.note] + s["reasons"] if x)}
        if s["wall"] and base["wall"]:
            row["time_vs_baseline"] = s["wall"] / base["wall"]
        if s["wall"] and ref["wall"]:
            row["time_vs_reference"] = s["wall"] / ref["wall"]
        if s["m_sat"] and ref["m_sat"]:
            row["m_sat_err_rel"] = (s["m_sat"] - ref["m_sat"]) / ref["m_sat"]
            if len(s["fits"]) > 1 and len(ref["fits"]) > 1:
                se = math.hypot(s["m_sat_sd"] / math.sqrt(len(s["fits"])),
                                ref["m_sat_sd"] / math.sqrt(len(ref["fits"])))
                row["m_sat_beyond_noise"] = bool(abs(s["m_sat"] - ref["m_sat"]) > 2 * se)
        if s["lambda"] and ref["lambda"]:
            row["lambda_err_rel"] = (s["lambda"] - ref["lambda"]) / ref["lambda"]
        if s["curve"] is not None and ref["curve"] is not None:
            mt, ma, sd = s["curve"]
            rmt, rma, rsd = ref["curve"]
            inside = (mt >= rmt[0] * (1 - 1e-9)) & (mt <= rmt[-1] * (1 + 1e-9))
            if inside.any():
                d = (ma[inside] - np.interp(mt[inside], rmt, rma)) / np.interp(mt[inside], rmt, rma)
                row["m_a_rms_err_rel"] = float(np.sqrt(np.mean(d * d)))
                row["m_a_max_err_rel"] = float(np.max(np.abs(d)))
            for k in range(len(mt)):
                ok = bool(inside[k])
                m_ref = float(np.interp(mt[k], rmt, rma)) if ok else None
                level_rows.append({"axis": st.axis, "value": st.value, "level": k + 1, "m_t_kg": float(mt[k]),
                                   "m_a_kg": float(ma[k]), "m_a_seed_std_kg": float(sd[k]),
                                   "m_a_ref_kg": m_ref,
                                   "err_rel": (float(ma[k]) - m_ref) / m_ref if ok else None})
            row["m_a_spread_rel"] = float(np.sqrt(np.mean((sd / ma) ** 2)))
            if inside.any():
                k = int(np.nonzero(inside)[0][-1])                 # the last (most loaded) common level
                m_ref = float(np.interp(mt[k], rmt, rma))
                if mt[k] - m_ref > 0:
                    row["deficit_err_last"] = float((ma[k] - m_ref) / (mt[k] - m_ref))
                    row["deficit_last_rel"] = float((mt[k] - m_ref) / mt[k])
                if len(s["ok"]) > 1 and len(ref["ok"]) > 1:
                    rsd_k = float(np.interp(mt[k], rmt, rsd))
                    se = math.hypot(sd[k] / math.sqrt(len(s["ok"])), rsd_k / math.sqrt(len(ref["ok"])))
                    row["m_a_beyond_noise"] = bool(abs(ma[k] - m_ref) > 2 * se)
        v = verification.get((st.axis, st.value))
        if v:
            row.update({k: v[k] for k in ("e_input", "e_expected", "e_realised", "verify_err")})
            row["steps_per_contact"] = v["steps_per_contact"]
        rows.append(row)
    mark_pareto(rows, "m_a_rms_err_rel")
    return rows, level_rows


def mark_pareto(rows, err_key: str):
    """pareto = True for each row no other row beats in both wall time and |error| (the reference included)."""
    pts = [(r["wall_time_s"], abs(r[err_key]), i) for i, r in enumerate(rows)
           if r.get("wall_time_s") and r.get(err_key) is not None]
    for t, e, i in pts:
        rows[i]["pareto"] = not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for t2, e2, _ in pts)


# ---------------------------------------------------------------------------------------------- plot

def plot(rows, path: Path, title: str, command: str = ""):
    import textwrap
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401  (matplotlib.ticker below)
    fig, axs = plt.subplots(1, 3, figsize=(15, 5.6))
    names = ("reference", "baseline") + AXES
    colours = {a: plt.cm.tab20(2 * i % 20 + (i >= 10)) for i, a in enumerate(names)}
    markers = dict(zip(names, "*sovD^<>pPhX"))
    ref = rows[0]
    panels = ((axs[0], "m_a_rms_err_rel", "m_a_spread_rel", "M_a per fill level: rms error (%)"),
              (axs[1], "m_sat_err_rel", "m_sat_spread_rel", "fitted M_sat: |error| (%)"),
              (axs[2], "verify_err", None, "collision check: |e_realised / e_closed form - 1| (%)"))
    for ax, key, band, label in panels:
        pts = [r for r in rows if r.get("wall_time_s") and r.get(key) is not None]
        nonzero = [100 * abs(r[key]) for r in pts if r[key]]
        floor = (min(nonzero) / 3) if nonzero else 1e-3
        noise = ref.get(band) if band else None
        if noise:
            ax.axhspan(floor, 100 * noise, color="0.88", zorder=0)
            ax.text(0.02, 0.02, f"grey: seed spread of the reference ({100 * noise:.2g} %)", transform=ax.transAxes,
                    fontsize=7, color="0.35")
        for r in pts:
            y = max(100 * abs(r[key]), floor)
            ax.scatter(r["wall_time_s"], y, color=colours.get(r["axis"], "k"), marker=markers.get(r["axis"], "o"),
                       s=45, zorder=3)
            ax.annotate(f"{r['value'] if r['axis'] not in ('reference', 'baseline') else r['axis']}",
                        (r["wall_time_s"], y), fontsize=6.5, xytext=(3, 3), textcoords="offset points")
        front = sorted((r["wall_time_s"], max(100 * abs(r[key]), floor)) for r in pts if _front(pts, r, key))
        if front:
            xs, ys = zip(*front)
            ax.step(xs, ys, where="post", color="k", lw=0.8, zorder=2)
            ax.scatter(xs, ys, facecolors="none", edgecolors="k", s=150, zorder=4)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.set_ylim(bottom=floor / 1.5)
        ax.set_xlabel("wall time per run (s, seed mean)")
        ax.set_title(label, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    handles = [plt.Line2D([], [], ls="", marker=markers[a], color=colours[a], label=a) for a in names
               if any(r["axis"] == a for r in rows)]
    handles.append(plt.Line2D([], [], ls="-", marker="o", mfc="none", color="k", label="Pareto front"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle(title + " (errors against the reference row; a point at the bottom edge is 0)", fontsize=10)
    if command:
        fig.text(0.5, 0.065, "\n".join(textwrap.wrap(command, 220)), ha="center", fontsize=6, color="0.3")
    fig.tight_layout(rect=(0, 0.12, 1, 0.95))
    tmp = path.with_name("." + path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def _front(pts, r, key):
    t, e = r["wall_time_s"], abs(r[key])
    return not any((q["wall_time_s"] <= t and abs(q[key]) <= e) and (q["wall_time_s"] < t or abs(q[key]) < e)
                   for q in pts)


# ---------------------------------------------------------------------------------------------- command

def run(args) -> int:
    from ..cli import resolve_scene
    path = resolve_scene(args.scene)
    base_ov = dict(parse_override(i) for i in args.overrides or [])
    base = load_scene(path, base_ov)
    if args.seeds < 1:
        raise SceneError(f"--seeds {args.seeds}: must be >= 1")
    axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    bad = [a for a in axes if a not in AXES]
    if bad:
        raise SceneError(f"--axes {bad[0]!r}: allowed {', '.join(AXES)}")
    values = dict(QUICK_VALUES) if args.quick else {}
    values.update(_parse_values(args.values))
    from ..docs import scene_keys_markdown
    if "skin" in axes and "neighbour_skin" not in scene_keys_markdown():
        print("study accuracy: skin: skipped, this engine has no [contact] neighbour_skin", file=sys.stderr)
        axes.remove("skin")
    root = args.out or Path("out") / f"study_accuracy_{base.name}"
    settings = build_settings(path, base_ov, axes, values, reference=args.reference,
                              baseline=not args.no_baseline)
    specs = attach_specs(settings, str(path), base_ov, args.seeds)
    if args.dry_run:
        for st in settings:
            print(f"{st.axis + '=' + st.value:<22} {st.role or '':<10} {st.precision} "
                  f"{' '.join(_overrides_list({}, st.overrides)) or '(scene as written)'}  {st.note}")
        print(f"{len(settings)} settings x {args.seeds} seeds = {len(specs)} runs")
        return 0
    cmd = "python -m taichi_silo study accuracy " + " ".join(shlex.quote(a) for a in _argv_of(args))
    root.mkdir(parents=True, exist_ok=True)
    from ..output import write_atomic
    write_atomic(root / "command.txt", cmd + "\n")
    print(f"study accuracy: {base.name}: {len(settings)} settings x {args.seeds} seeds = {len(specs)} runs "
          f"-> {root}/", file=sys.stderr)

    def on_done(o, k, n):
        print(f"  [{k}/{n}] {describe(o)}", file=sys.stderr)
    outcomes = run_all(specs, root, jobs=args.jobs, threads=args.threads, scheduler=args.scheduler,
                       on_done=on_done, log=lambda m: print(m, file=sys.stderr))
    by_id = {o.spec.run_id: o for o in outcomes}
    write_csv(root / "runs.csv", [outcome_row(o) for o in outcomes])
    verification = {} if args.no_verify else verify_all(settings, path, base_ov, root, threads=args.threads,
                                                        log=lambda m: print(m, file=sys.stderr))
    rows, level_rows = aggregate(settings, by_id, verification)
    write_csv(root / "accuracy.csv", rows, list(CSV_KEYS))
    write_csv(root / "levels_error.csv", level_rows)
    write_atomic(root / "table.md", table_markdown(rows))
    _write_study_json(root, base, path, base_ov, settings, args, cmd)
    if not args.no_plot:
        plot(rows, root / "accuracy.png", f"{base.name}: error against wall time, {args.seeds} seeds", cmd)
    print(table_text(rows), file=sys.stderr)
    print(f"study accuracy: {root / 'accuracy.csv'}, {root / 'runs.csv'}"
          + ("" if args.no_plot else f", {root / 'accuracy.png'}") + f", {root / 'command.txt'}", file=sys.stderr)
    failed = [o for o in outcomes if o.status == "failed"]
    return 1 if failed else 0


def _argv_of(args) -> list[str]:
    a = [str(args.scene), "--axes", args.axes, "--seeds", str(args.seeds)]
    for v in args.values:
        a += ["--values", v]
    for o in args.overrides:
        a += ["--set", o]
    if args.quick:
        a.append("--quick")
    if args.reference != "quality=accurate":
        a += ["--reference", args.reference]
    if args.no_baseline:
        a.append("--no-baseline")
    if args.out:
        a += ["--out", str(args.out)]
    for opt in ("jobs", "threads", "scheduler"):
        if getattr(args, opt, None):
            a += [f"--{opt}", str(getattr(args, opt))]
    return a


def _write_study_json(root, scene, path, base_ov, settings, args, cmd):
    import platform
    from .. import __version__
    from ..output import git_commit, write_atomic
    doc = {"study": "accuracy", "command": cmd, "scene": scene.name, "scene_path": str(path),
           "base_overrides": base_ov, "seeds": args.seeds, "quality_presets": quality.PRESETS,
           "settings": [{"axis": s.axis, "value": s.value, "role": s.role, "precision": s.precision,
                         "overrides": s.overrides, "runs": [sp.run_id for sp in s.specs]} for s in settings],
           "provenance": {"taichi_silo": __version__, "git_commit": git_commit(),
                          "python": sys.version.split()[0], "platform": platform.platform()}}
    write_atomic(root / "study.json", json.dumps(doc, indent=1, default=str) + "\n")


def _pct(v, signed=True):
    if v is None:
        return "-"
    return f"{100 * v:+.1f}%" if signed else f"{100 * v:.1f}%"


def table_markdown(rows) -> str:
    """accuracy.csv as the markdown table of docs/accuracy.md."""
    head = ("| setting | dt (s) | dt / dt_stable | steps per contact | wall time (s) | x baseline | M_a rms error | "
            "M_a seed spread | wall-share error, last level | M_sat error (spread) | collision check | Pareto |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        name = r["axis"] if r["axis"] in ("baseline",) else f"{r['axis']} = {r['value']}"
        if r.get("role") == "reference":
            name += " (reference)"
        f = lambda k, fmt: (fmt.format(r[k]) if r.get(k) is not None else "-")   # noqa: E731
        lines.append(
            f"| {name} | {f('dt_s', '{:.3g}')} | {f('dt_fraction', '{:.3f}')} | {f('steps_per_contact', '{:.1f}')} | "
            f"{f('wall_time_s', '{:.0f}')} | {f('time_vs_baseline', '{:.2f}')} | "
            f"{_pct(r.get('m_a_rms_err_rel'), False)} | {_pct(r.get('m_a_spread_rel'), False)} | "
            f"{_pct(r.get('deficit_err_last'))} | {_pct(r.get('m_sat_err_rel'))} "
            f"({_pct(r.get('m_sat_spread_rel'), False)}) | {_pct(r.get('verify_err'), False)} | "
            f"{'yes' if r.get('pareto') else ''} |")
    return "\n".join(lines) + "\n"


def table_text(rows) -> str:
    lines = [f"{'setting':<22} {'status':<10} {'time':>7} {'x base':>6} {'M_sat':>8} {'spread':>6} "
             f"{'dM_sat':>7} {'dlambda':>7} {'M_a rms':>7} {'dwall':>7} {'verify':>7}"]
    for r in rows:
        lines.append(f"{r['axis'] + '=' + r['value']:<22} {r['status'][:10]:<10} "
                     f"{(r.get('wall_time_s') or 0):7.1f} {(r.get('time_vs_baseline') or 0):6.2f} "
                     f"{(r.get('m_sat_kg') or 0) * 1e3:7.1f}g {_pct(r.get('m_sat_spread_rel'), False):>6} "
                     f"{_pct(r.get('m_sat_err_rel')):>7} {_pct(r.get('lambda_err_rel')):>7} "
                     f"{_pct(r.get('m_a_rms_err_rel'), False):>7} {_pct(r.get('deficit_err_last')):>7} "
                     f"{_pct(r.get('verify_err'), False):>7}"
                     + (" *" if r.get("pareto") else ""))
    return "\n".join(lines)
