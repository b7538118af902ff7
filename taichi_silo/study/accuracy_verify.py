"""The accuracy study's verification: a head-on collision of two of the scene's grains against an independent
solution of its contact law (taichi_silo/study/accuracy.py).

Contract
- ``clamped_restitution(e)``: the realised restitution of the linear law whose force may not pull (closed form);
  ``hertz_restitution_rk4(e, m_eff, r_eff, e_star, v)``: that of the Hertz law (RK4, 4000 steps per contact).
- ``verify_collision(scene, precision)`` runs the collision in this process (Taichi on the CPU) at 4 entry
  phases and returns ``e_input``, ``e_expected``, ``e_realised``, ``verify_err`` (the largest relative error),
  ``steps_per_contact`` and ``impact_speed``.
- ``verify_all(settings, path, base_ov, root)`` returns that dict per ``(axis, value)`` of each setting, cached
  in ``root/verification.json`` (written after each check; a setting already there is not run again).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from ..scene import load_scene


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
