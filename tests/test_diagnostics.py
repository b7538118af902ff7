"""Diagnostics of the settled column (taichi_silo/diagnostics.py): wall-friction mobilisation and the force
balance weight = base + wall friction + residual (PHYSICS.md 5.7, 5.8).  CPU backend, f64."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from helpers import engine_for, make_scene, place
from taichi_silo.diagnostics import (COULOMB_FRACTION, PROFILE_COLUMNS, column_diagnostics, mobilisation,
                                     wall_contact_forces)
from taichi_silo.model import G, Model
from taichi_silo.protocol import FillRun
from taichi_silo.scene import with_overrides

DT = 1e-5


def _wall_stack(scene, n=6, steps=1500):
    """A stack of grains on the base against the side wall, gravity tilted by 0.3 g into the wall: contacts
    sliding and sticking while it settles."""
    from taichi_silo.engine import Engine
    model = Model.from_scene(scene)
    model.gravity_dir = (0.3, 0.0, -math.sqrt(1 - 0.09))
    eng = Engine(model)
    d = scene.d_max
    z = 0.5 * d + np.arange(n) * 1.02 * d
    x = np.stack([np.full(n, 0.5 * scene.silo.diameter - 0.5 * d + 1e-6), np.zeros(n), z], 1)
    place(eng, x)
    eng.step(n, scene.time.dt, steps)
    return model, eng


@pytest.mark.parametrize("law", ["linear", "hertz"])
def test_numpy_wall_force_equals_the_engines_next_step(ti_f64, law):
    """The numpy recomputation of the wall contact (same law, independent code) predicts, from the current state
    and stored springs, the vertical wall force the engine exerts at its next step: per grain and summed."""
    scene = with_overrides(make_scene(n=6, mu=0.1, mu_w=0.4, mu_b=0.0, bf=False), contact={"law": law})
    model, eng = _wall_stack(scene)
    n = 6
    for _ in range(5):
        wc = wall_contact_forces(eng, model, n, DT)
        assert len(wc["index"]) >= 3                      # several grains touch the wall
        eng.step(n, DT, 1)
        per_grain = np.zeros(n)
        per_grain[wc["index"]] = wc["force"][:, 2]
        scale = np.abs(wc["force"]).max()
        np.testing.assert_allclose(eng.wall_fz.to_numpy()[:n], per_grain, rtol=0, atol=1e-12 * scale)
        assert eng.wall_forces(n)[1] == pytest.approx(wc["f_t"][:, 2].sum(), rel=1e-10, abs=1e-14 * scale)
        eng.step(n, DT, 37)


def _tilted(mu_w, g_wall, roll=False):
    """One grain, wall friction mu_w, gravity tilted so that a fraction g_wall of g pushes it into the +x wall."""
    from taichi_silo.engine import Engine
    scene = make_scene(n=1, D=0.02, H=0.3, mu=mu_w, mu_w=mu_w, mu_b=mu_w, e=0.5)
    model = Model.from_scene(scene)
    model.gravity_dir = (g_wall, 0.0, -math.sqrt(1 - g_wall ** 2))
    return scene, model, Engine(model)


def test_grain_sliding_down_the_wall_is_at_the_coulomb_limit(ti_f64):
    """Gravity tilted so that sin(a) = 0.2 of g presses a grain into the wall, mu_w = 0.1: the rolling condition
    cot(a) <= 3.5 mu_w fails (4.9 > 0.35), so it slides: |F_t| = mu_w F_n with friction pointing up, and it
    accelerates at g (cos(a) - mu_w sin(a)) (an incline along the wall, PHYSICS.md 5.6)."""
    s_a = 0.2
    c_a = math.sqrt(1 - s_a ** 2)
    scene, model, eng = _tilted(0.1, s_a)
    r, m = float(model.radius[0]), float(model.mass[0])
    delta = m * G * s_a / model.k_n(2 * r)
    place(eng, [[model.tube_radius - r + delta, 0.0, 0.2]])
    eng.set_active_height(0.3)
    eng.step(1, DT, 1000)
    v0 = eng.velocities(1)[0, 2]
    eng.step(1, DT, 1000)
    a = (eng.velocities(1)[0, 2] - v0) / (1000 * DT)
    assert -a == pytest.approx(G * (c_a - 0.1 * s_a), rel=1e-3)
    d = column_diagnostics(eng, model, 1)
    assert d["wall_contacts"] == 1 and d["at_coulomb"] == 1 and d["fraction_at_coulomb"] == 1.0
    assert d["mean_mobilisation"] == pytest.approx(1.0, abs=1e-9)
    wc = wall_contact_forces(eng, model, 1, DT)
    assert wc["f_t"][0, 2] > 0                               # friction holds the grain up
    assert wc["f_n"][0] == pytest.approx(m * G * s_a, rel=1e-3)


def test_grain_resting_on_the_base_against_the_wall_is_not_at_the_limit(ti_f64):
    """The same grain standing on the base, pressed into the wall by 1 % of g: the wall contact carries a normal
    force but almost no tangential load (the base holds the weight), so it is far below the Coulomb limit."""
    scene, model, eng = _tilted(0.3, 0.01)
    r, m = float(model.radius[0]), float(model.mass[0])
    k = model.k_n(2 * r)
    place(eng, [[model.tube_radius - r + m * G * 0.01 / k, 0.0, r - m * G / k]])
    eng.step(1, DT, 3000)
    d = column_diagnostics(eng, model, 1)
    assert d["wall_contacts"] == 1 and d["at_coulomb"] == 0
    assert d["mean_mobilisation"] < 0.1
    assert d["base_share"] == pytest.approx(1.0, rel=1e-3)


def test_mobilisation_threshold():
    ratio, at = mobilisation(np.array([1.0, 1.0, 1.0, 0.0]), np.array([[0.3, 0, 0], [0, 0, 0.297],
                                                                         [0, 0.2969, 0], [0, 0, 0]]), 0.3)
    assert at.tolist() == [True, True, False, False]
    assert ratio[:3] == pytest.approx([1.0, 0.99, 0.98967], rel=1e-4) and np.isnan(ratio[3])
    assert COULOMB_FRACTION == 0.99
    _, none = mobilisation(np.ones(2), np.zeros((2, 3)), 0.0)
    assert not none.any()


def _fill(scene):
    model, eng = engine_for(scene)
    run = FillRun(scene, eng, model)
    res = run.run()
    assert res.complete, res.reason
    return model, eng, res


def test_frictionless_wall_has_no_wall_share_and_the_base_carries_the_weight(ti_f64):
    scene = make_scene(n=80, batch=40, D=0.025, H=0.2, rho=1200.0, E=5e5, e=0.4, mu=0.5, mu_w=0.0, wf="false",
                       dt=2e-5, window=0.01)
    model, eng, res = _fill(scene)
    d = res.diagnostics
    assert d["level"] == 2 and [lv["level"] for lv in res.level_diagnostics] == [1, 2]
    assert d["wall_share"] == 0.0 and d["wall_friction_z_numpy_n"] == 0.0
    assert d["wall_contacts"] > 0 and d["at_coulomb"] == 0
    assert abs(d["residual_n"]) <= d["residual_bound_n"]
    assert d["base_share"] == pytest.approx(1.0, abs=d["residual_bound_n"] / d["weight_n"])


def test_force_balance_residual_of_a_settled_column_is_within_its_bound(ti_f64, tmp_path):
    """A rough narrow column (D = 5 d, mu_w = 0.8): weight = base + wall friction + residual, with
    |residual| = |sum m a_z| <= omega_max sqrt(2 M E_kin) (each mode: |a| <= omega |v|; Cauchy-Schwarz), and
    well below 1 % of the weight; the wall carries part of it; the profile adds up; the outputs hold it."""
    from taichi_silo.output import write_outputs
    scene = make_scene(n=150, batch=50, D=0.02, H=0.25, rho=1000.0, E=5e5, e=0.4, mu=0.5, mu_w=0.8, mu_b=0.5,
                       dt=3e-5, window=0.02)
    model, eng, res = _fill(scene)
    d = res.diagnostics
    w = d["weight_n"]
    assert w == pytest.approx(float(model.mass.sum()) * G)
    assert d["base_force_n"] + d["wall_friction_z_n"] - w == pytest.approx(d["residual_n"], abs=1e-12 * w)
    assert abs(d["residual_n"]) <= d["residual_bound_n"] and abs(d["residual_over_weight"]) < 0.01
    assert 0.01 < d["wall_share"] < 0.95          # the wall carries part of the weight (3.7-30 % measured)
    prof = d["profile"]
    assert sum(p["wall_contacts"] for p in prof) == d["wall_contacts"] > 10
    assert sum(p["at_coulomb"] for p in prof) == d["at_coulomb"]
    assert sum(p["wall_friction_z_n"] for p in prof) == pytest.approx(d["wall_friction_z_numpy_n"], rel=1e-12)
    # the numpy wall friction (next step's force from the current state) is the engine's to the settled noise
    assert d["wall_friction_z_numpy_n"] == pytest.approx(d["wall_friction_z_n"], rel=0.01)
    doc = write_outputs(tmp_path, scene, res, {}, {"dt": scene.time.dt})
    on_disk = json.loads((tmp_path / "summary.json").read_text())["diagnostics"]
    assert on_disk["residual_n"] == doc["diagnostics"]["residual_n"] == d["residual_n"]
    assert len(on_disk["per_level"]) == 3 and "profile" not in on_disk
    lines = (tmp_path / "diagnostics.csv").read_text().strip().splitlines()
    assert lines[0] == ",".join(PROFILE_COLUMNS) and len(lines) == len(prof) + 1
