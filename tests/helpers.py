"""Small builders shared by the tests: a scene from a few overrides, an engine with grains placed by hand."""
from __future__ import annotations

import numpy as np

from taichi_silo.scene import parse_scene

BASE = """
[silo]
diameter = {D}
height = {H}
wall_material = "wall"
[grains]
material = "grain"
{dline}
count = {n}
[materials.grain]
density = {rho}
youngs_modulus = {E}
restitution = {e}
friction = {mu}
[materials.wall]
density = 1000.0
youngs_modulus = {E}
restitution = {e}
friction = {mu_w}
[pairs.grain_wall]
friction = {mu_w}
restitution = {e}
[pairs.grain_base]
friction = {mu_b}
restitution = {e}
[contact]
stiffness_rule = "{rule}"
k_n = {k_n}
[effects]
grain_friction = {gf}
wall_friction = {wf}
base_friction = {bf}
rotation = {rot}
gravity = {grav}
[time]
dt = {dt}
[fill]
batch_count = {batch}
pour_height = {pour}
settle_ratio = {settle}
settle_min_time = 0.02
average_window = {window}
base_reading = "{reading}"
"""


def make_scene(**kw):
    p = dict(D=0.05, H=0.3, d=0.004, n=10, rho=2500.0, E=1.0e6, e=0.5, mu=0.3, mu_w=0.3, mu_b=0.3,
             rule="E_d", k_n=0.0, gf="true", wf="true", bf="true", rot="true", grav="true", dt=1e-5,
             batch=10, pour=0.01, settle=1e-5, window=0.01, reading="as_poured")
    p.update(kw)
    if "d_min" in p:
        p["dline"] = f"diameter_min = {p['d_min']}\ndiameter_max = {p['d_max']}"
    else:
        p["dline"] = f"diameter = {p['d']}"
    for k in ("gf", "wf", "bf", "rot", "grav"):
        if isinstance(p[k], bool):
            p[k] = "true" if p[k] else "false"
    return parse_scene(BASE.format(**p), "test.toml")


def engine_for(scene, seed=0):
    from taichi_silo.engine import Engine
    from taichi_silo.model import Model
    m = Model.from_scene(scene, seed)
    return m, Engine(m)


def place(engine, x, v=None, w=None):
    x = np.asarray(x, float)
    v = np.zeros_like(x) if v is None else np.asarray(v, float)
    engine.set_state(x, v, w)
    engine.set_active_height(float(x[:, 2].max()) + 0.02)
