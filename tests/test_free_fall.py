"""fill.free_fall = "closed_form": a poured batch's fall applied in the integrator's closed form.

Checked against the stepped fall itself (an independent path: the engine's own step loop over the same steps),
on the first batch, which falls onto an empty base and so touches nothing on the way."""
import numpy as np
import pytest

from helpers import BASE, engine_for
from taichi_silo.protocol import FillRun
from taichi_silo.scene import parse_scene


def _scene(free_fall, **over):
    text = BASE.format(D=0.03, H=0.3, dline="diameter = 0.004", n=90, rho=1200.0, E=5e5, e=0.5, mu=0.4, mu_w=0.3,
                       mu_b=0.3, rule="E_d", k_n=0.0, gf="true", wf="true", bf="true", rot="true", grav="true",
                       dt=2e-5, batch=45, pour=0.03, settle=1e-4, window=0.01, reading="as_poured")
    return parse_scene(text, "test.toml", {"fill.free_fall": free_fall, **over})


def _poured(free_fall, **over):
    scene = _scene(free_fall, **over)
    model, eng = engine_for(scene)
    run = FillRun(scene, eng, model, seed=3)
    left = run._pour()
    return scene, model, eng, run, left


def test_the_closed_form_fall_is_the_stepped_fall(ti_f64):
    scene, model, eng, run, left = _poured("closed_form")
    k = run.fall_skipped_steps
    assert k > 100                                      # most of the 30 mm gap: about 70 ms at dt = 2e-5
    _, _, eng_s, run_s, left_s = _poured("stepped")
    assert run_s.fall_skipped_steps == 0
    eng_s.step(run_s.n, run_s.dt, k)                    # the same fall, stepped by the engine
    n = run.n
    np.testing.assert_allclose(eng.positions(n), eng_s.positions(n), rtol=0, atol=1e-12)
    np.testing.assert_allclose(eng.velocities(n), eng_s.velocities(n), rtol=0, atol=1e-12)
    assert np.abs(eng_s.spins(n)).max() == 0.0           # the stepped batch touched nothing on the way
    # the settling test waits for the rest of the same fall
    assert left == pytest.approx(left_s - k * run.dt, abs=1e-12)
    # the batch stops half a diameter above the base, within one step's fall
    r = model.radius[:n]
    bottom = float((eng.positions(n)[:, 2] - r).min())
    d = 2 * float(r.max())
    v = float(-eng.velocities(n)[:, 2].max())
    assert 0.5 * d - 1e-12 <= bottom - model.base_z <= 0.5 * d + v * run.dt + 0.04 * 2 * d


@pytest.mark.parametrize("over", [{"effects.air_drag": 1.0}, {"fill.pour_height": 0.001}])
def test_no_closed_form_where_the_fall_is_not_free_or_too_short(ti_f64, over):
    *_, run, _ = _poured("closed_form", **over)
    assert run.fall_skipped_steps == 0


def test_a_fill_with_the_closed_form_fall_settles_and_balances(ti_f64):
    scene = _scene("closed_form")
    model, eng = engine_for(scene)
    run = FillRun(scene, eng, model, seed=3)
    res = run.run()
    assert res.complete, res.reason
    assert run.fall_skipped_steps > 0
    t = res.table()
    assert t["settled"].all()
    g = model.gravity
    np.testing.assert_allclose(t["m_a_kg"] * g + t["wall_force_n"], t["m_t_kg"] * g, rtol=0.02)   # at rest
