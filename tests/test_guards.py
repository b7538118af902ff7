"""The guards against an unstable run: the time-step guard (the damped single-contact and packing limits, their
closed forms, the refusal of a dt above them with a safe dt, the contact-resolution warning, and how sharp the
limits are, for the linear law and for Hertz-Mindlin), and the run-time guards that stop a run that blows up
anyway with a one-line reason.  Every bound is derived in docs/stability.md; the symbols are those of PHYSICS.md
sections 3-5 (k_n, m_eff, zeta, omega_0 = sqrt(k_n / m_eff), t_c).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import (DT, G, T_SETTLE, assert_sane, elastic_energy, engine_for, frictionless, make_scene, place,
                     reload, row)
from taichi_silo import guards
from taichi_silo.guards import (StepTooLarge, check_timestep, contact_table, damped_step_limit,
                                timestep_report)
from taichi_silo.model import Model, zeta_from_restitution
from taichi_silo.scene import with_overrides


# ======================================================================================== the time-step guard
@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.2155, 0.69, 1.5])
def test_damped_limit_is_the_spectral_radius_one_point(zeta):
    """semi-implicit Euler on x'' = -w^2 x - 2 zeta w x': the amplification matrix has spectral radius 1 at
    the closed-form limit, < 1 just below it and > 1 just above it (checked with numpy, not the formula)."""
    w = 1.0
    lim = damped_step_limit(w, 2 * zeta * w)
    assert lim == pytest.approx(2 * (math.sqrt(1 + zeta ** 2) - zeta))

    def radius(h):
        a = np.array([[1 - 2 * zeta * w * h, -w * w * h], [h * (1 - 2 * zeta * w * h), 1 - w * w * h * h]])
        return max(abs(np.linalg.eigvals(a)))

    assert radius(0.99 * lim) <= 1 + 1e-12
    assert radius(1.01 * lim) > 1 + 1e-6


def test_report_matches_closed_forms_for_equal_spheres():
    scene = make_scene(e=0.5)
    model = Model.from_scene(scene)
    r = timestep_report(model, DT)
    m, k = float(model.mass[0]), model.k_n(2 * float(model.radius[0]))
    zeta = zeta_from_restitution(0.5)
    w_pair = math.sqrt(k / (m / 2))
    # the stiffest single contact is the pair (m* = m/2), not the wall (m* = m)
    assert r["dt_single_contact"] == pytest.approx(2 * (math.sqrt(1 + zeta ** 2) - zeta) / w_pair)
    assert r["t_contact"] == pytest.approx(math.pi / (w_pair * math.sqrt(1 - zeta ** 2)))
    # packing: omega^2 <= Z * 2k/m and gamma <= Z * 2 eta/m (Gershgorin); the strict bound uses Z = 12
    for z, key in ((guards.Z_PACKING, "dt_stable"), (guards.Z_KISSING, "dt_bound")):
        w2 = z * 2 * k / m
        gamma = z * 2 * (2 * zeta * math.sqrt(m / 2 * k)) / m
        assert r[key] == pytest.approx((math.sqrt(gamma ** 2 + 4 * w2) - gamma) / w2)
    # without damping the strict bound is PHYSICS.md's 2 / sqrt(2 Z k / m), Z = 12
    r1 = timestep_report(Model.from_scene(make_scene(e=1.0)), DT)
    assert r1["dt_bound"] == pytest.approx(2 / math.sqrt(2 * 12 * k / m))


def test_stiffest_contact_of_a_1_to_3_mixture_is_small_against_large():
    """k_n = E (r_i + r_j): for a size ratio q the small-large pair has omega^2 = E r_s (1 + q)(1 + q^3) /
    (q^3 m_s), above the small-small 4 E r_s / m_s once q > 2.8; at q = 3 it is 3.7 % higher."""
    scene = with_overrides(make_scene(n=20), grains={"diameter": 0.0, "diameter_min": 0.002,
                                                     "diameter_max": 0.006})
    model = Model.from_scene(scene)
    model.radius[:] = np.where(np.arange(20) % 2 == 0, 0.001, 0.003)
    model.mass[:] = 2500.0 * 4 / 3 * math.pi * model.radius ** 3
    r = timestep_report(model, DT)
    e_mod, ms = 1.0e6, float(model.mass[0])
    w2_ss = e_mod * 0.002 / (ms / 2)
    w2_sl = e_mod * 0.004 / (ms * 27 * ms / (28 * ms))
    assert w2_sl / w2_ss == pytest.approx(28 / 27)
    zeta = zeta_from_restitution(0.5)
    assert r["dt_single_contact"] == pytest.approx(2 * (math.sqrt(1 + zeta ** 2) - zeta) / math.sqrt(w2_sl))
    assert "2 mm and 6 mm" in r["stiffest_contact"]


@pytest.mark.parametrize("e", [1.0, 0.5, 0.05])
def test_dt_above_the_limit_is_refused_with_both_numbers_and_a_safe_dt(e):
    model = Model.from_scene(make_scene(e=e))
    lim = timestep_report(model, DT)["dt_stable"]
    with pytest.raises(StepTooLarge) as err:
        check_timestep(model, 1.1 * lim, "test.toml")
    msg = str(err.value)
    assert "test.toml" in msg and "[time] dt" in msg
    assert f"{1.1 * lim:g}" in msg and f"{lim:.3g}" in msg
    safe = float(msg.rsplit("use dt <= ", 1)[1].split()[0])
    assert 0.99 * lim <= safe <= lim                    # rounded down, never up past the limit
    check_timestep(model, safe, "test.toml")            # the suggested dt is accepted
    check_timestep(model, 0.9 * lim, "test.toml")


def test_poor_contact_resolution_is_a_warning_not_an_error():
    model = Model.from_scene(make_scene(e=0.5))
    r = timestep_report(model, DT)
    coarse = r["t_contact"] / 10
    assert coarse < r["dt_stable"]
    (warning,) = check_timestep(model, coarse, "test.toml")
    assert "10.0 steps" in warning and "fewer than 20" in warning
    assert check_timestep(model, r["t_contact"] / 25, "test.toml") == []


@pytest.mark.parametrize("e", [0.5, 0.05, 1.0])
def test_single_contact_limit_is_sharp(ti_f64, e):
    """A grain resting on the base is a damped oscillator about delta = m g / k_n.  Just below the damped
    limit 2 (sqrt(1 + zeta^2) - zeta) / omega_0 it returns to rest (e < 1) or stays on the invariant ellipse of
    semi-implicit Euler (e = 1: |x| <= x0 / sqrt(1 - (omega_0 dt / 2)^2)); just above it, it does not."""
    scene = frictionless(n=1, e=e)
    model, engine = engine_for(scene)
    base = row(model, "grain-base")
    r = float(model.radius[0])
    d_eq = float(model.mass[0]) * G / base["k_n"]
    x0 = 0.5 * d_eq if e < 1 else 0.01 * d_eq          # e = 1: small enough never to leave the contact
    final, peak = {}, {}
    for f in (0.95, 1.05):
        place(engine, np.array([[0.0, 0.0, r - d_eq - x0]]))
        a = []
        for _ in range(20):
            engine.step(1, f * base["dt_limit"], 50)
            a.append(abs(r - engine.positions(1)[0, 2] - d_eq) / x0)
        final[f], peak[f] = a[-1], max(a)
        assert_sane(engine, model, 1, what=f"{f} x limit")
    if e < 1:
        assert final[0.95] < 1e-6                         # back at rest
        assert final[1.05] > 1e-2                         # still moving after 1000 steps
    else:
        assert peak[0.95] <= 1 / math.sqrt(1 - 0.95 ** 2) + 1e-6
        assert peak[1.05] > 10


@pytest.mark.parametrize("e", [1.0, 0.5, 0.05])
def test_packing_at_09_of_the_limit_is_stable(ti_f64, poured, e):
    """The poured packing at 0.9 dt_stable for 3000 steps: finite, inside, E_kin + E_pot never above its start
    (nothing feeds energy in), and E_kin below the pour's settling criterion (1e-4 E_pot: still at rest)."""
    scene, model, engine = reload(poured, e=e)
    dt = 0.9 * timestep_report(model, DT)["dt_stable"]
    check_timestep(model, dt, "test.toml")
    n = poured["n"]
    engine.step(n, dt, 100)                               # tangential springs reload after set_state
    d0 = engine.diagnostics(n)
    e0 = d0["e_kin"] + d0["e_pot"] + elastic_energy(engine, model, n)
    for _ in range(6):
        engine.step(n, dt, 500)
        d = assert_sane(engine, model, n, what=f"e = {e}")
        assert d["e_kin"] + d["e_pot"] + elastic_energy(engine, model, n) <= e0 * (1 + 1e-9)
    assert d["e_kin"] <= T_SETTLE * d["e_pot"]
    assert d["max_overlap_ratio"] < 0.05                  # still resting, no grain driven into another


@pytest.mark.parametrize("e", [1.0, 0.5, 0.05])
def test_packing_limit_is_within_a_factor_1_8_of_the_onset(ti_f64, poured, e):
    """The other side: at 1.8 dt_stable the same packing never comes to rest (the explicit dashpot and springs
    overshoot, the clamp turns the growth into a chatter of about 1 cm/s): after 3100 steps E_kin is still
    above the criterion the packing was poured to (1e-4 E_pot; measured 3e-4 .. 4e-3 over e and round-off
    realisations), where below the limit it falls under it.
    dt_stable is not a wildly conservative bound.  (Measured onsets, omega_0 dt = 1.15, 0.6, 0.29 for e = 1,
    0.5, 0.05, are 1.2-1.4 dt_stable; docs/stability.md.)"""
    scene, model, engine = reload(poured, e=e)
    dt = 1.8 * timestep_report(model, DT)["dt_stable"]
    n = poured["n"]
    engine.step(n, dt, 3100)
    d = engine.diagnostics(n)
    assert d["e_kin"] > T_SETTLE * d["e_pot"]


# ====================================================================================== run-time guards
HEALTHY = {"e_kin": 1e-6, "e_pot": 1.0, "nonfinite": 0, "nonfinite_grain": 0, "max_overlap_ratio": 0.01,
           "max_overlap_grain": 0, "outside": 0, "outside_grain": 0, "neighbour_overflow": 0, "v_max": 0.1,
           "z_top": 0.05}


@pytest.mark.parametrize("change, what, grain", [
    ({"nonfinite": 3, "nonfinite_grain": 7}, "non-finite position or velocity of grain 7", True),
    ({"e_kin": 0.2}, "kinetic + potential energy grew from 1 J", False),
    ({"max_overlap_ratio": 0.5, "max_overlap_grain": 7}, "grain 7 overlaps a neighbour or wall by 0.50", True),
    ({"outside": 2, "outside_grain": 7}, "grain 7 (2 grains) left the tube", True),
    ({"neighbour_overflow": 1, "neighbour_needed": 900, "neighbour_capacity": 700},
     "900 pairs of grains are within the Verlet cutoff, more than the list holds (700)", False),
])
def test_run_time_guards_say_what_where_and_what_to_change(change, what, grain):
    from types import SimpleNamespace
    from taichi_silo.guards import UnstableRun, check_state
    run = SimpleNamespace(step_count=1234, sim_time=0.5678, dt=1e-5, energy_ref=1.0,
                          engine=SimpleNamespace())
    check_state(run, HEALTHY)                            # a healthy state passes
    with pytest.raises(UnstableRun) as err:
        check_state(run, {**HEALTHY, **change})
    msg = str(err.value)
    assert what in msg and "at step 1234, t = 0.5678 s" in msg
    assert "dt = 1e-05" in msg or "lower dt" in msg      # what to change
    assert "\n" not in msg


def test_a_run_above_the_limit_is_stopped_by_a_guard(ti_f64):
    """Bypassing the refusal (FillRun(dt=...)) at 3x the single-contact limit: the first impacts gain energy
    every step and a run-time guard stops the run with status 'unstable' instead of writing garbage."""
    from taichi_silo.protocol import FillRun
    scene = make_scene(n=20, batch=20, D=0.025, H=0.1)
    model, engine = engine_for(scene)
    dt = 3 * timestep_report(model, DT)["dt_single_contact"]
    res = FillRun(scene, engine, model, dt=dt).run()
    assert res.status == "unstable" and res.levels == []
    assert "at step" in res.reason and "dt" in res.reason


def test_a_level_measured_from_a_broken_state_is_not_kept(ti_f64):
    """Fault injection: a grain's velocity turns NaN inside the averaging window of the first level.  The run
    must stop as unstable without keeping that level (its M_a was measured without that grain)."""
    from taichi_silo.protocol import FillRun
    scene = make_scene(n=20, batch=10, D=0.025, H=0.1)
    model, engine = engine_for(scene)

    class Measuring(FillRun):
        measuring = False

        def _measure(self):
            self.measuring = True
            return super()._measure()

    class Poison:
        done = False

        def on_start(self, run):
            pass

        def on_steps(self, run):
            if run.measuring and not self.done:          # after the window's first piece of steps
                self.done = True
                v = engine.velocities(run.n)
                v[0] = np.nan
                engine.set_state(engine.positions(run.n), v, engine.spins(run.n))

        def on_level(self, run, level):
            pass

        def on_end(self, run, result):
            pass

    res = Measuring(scene, engine, model, observers=[Poison()]).run()
    assert res.status == "unstable" and "non-finite" in res.reason
    assert res.levels == []


# ================================================================================ Hertz-Mindlin time step
def hertz_scene(e=0.5, **kw):
    return with_overrides(make_scene(**{**dict(D=0.025, H=0.2, n=100, batch=100, e=e, dt=2e-5, settle=1e-4,
                                               window=0.005, mu=0.3), **kw}),
                          contact={"law": "hertz"}, fill={"settle_max_time": 0.3})


def test_hertz_bound_is_the_contact_linearised_at_its_largest_overlap(ti_f64):
    """Equal grains: the grain-grain row takes the energy m v^2 (two grains meeting head-on at v, m* = m/2) on
    top of the static load, so W(delta_max) = W(delta_static) + m v^2 with W = (8/15) E* sqrt(R*) delta^(5/2);
    its normal stiffness is Hertz's tangent 2 E* sqrt(R* delta_max), the tangential mode 3.5 * 8 G* sqrt(R*
    delta_max) (contact-point mass m*/3.5 with rotation), damping ratio sqrt(5/6) zeta (Tsuji).  An impact on
    the base at the report's v_max (the engine) overlaps less than the base row's delta_max."""
    scene = hertz_scene()
    model = Model.from_scene(scene)
    rep = timestep_report(model, DT)
    rows = contact_table(model)
    gg = next(r for r in rows if r["contact"].startswith("grain-grain") and r["mode"] == "normal")
    gt = next(r for r in rows if r["contact"].startswith("grain-grain") and r["mode"] == "tangential")
    m, r = float(model.mass[0]), float(model.radius[0])
    es, gs, v = model.e_star["grain_grain"], model.g_star["grain_grain"], rep["v_max_hertz"]
    w = lambda d: 8 / 15 * es * math.sqrt(r / 2) * d ** 2.5
    assert w(gg["delta_max"]) == pytest.approx(w(gg["delta_static"]) + m * v * v, rel=1e-9)
    assert gg["k_n"] == pytest.approx(2 * es * math.sqrt(r / 2 * gg["delta_max"]))
    assert gt["k_n"] == pytest.approx(3.5 * 8 * gs * math.sqrt(r / 2 * gg["delta_max"]))
    assert gg["zeta"] == pytest.approx(math.sqrt(5 / 6) * zeta_from_restitution(0.5))
    assert rep["dt_single_contact"] == gt["dt_limit"] and "tangential" in rep["stiffest_contact"]
    assert v == pytest.approx(math.sqrt(2 * G * rep["fall_height_m"]))
    # the engine's impact at v_max on the base stays inside the bound's overlap
    s1 = hertz_scene(n=1, batch=1, gf=False, wf=False, bf=False, rot=False, grav=False)
    _, engine = engine_for(s1)
    base = next(x for x in rows if x["contact"].startswith("grain-base") and x["mode"] == "normal")
    place(engine, np.array([[0.0, 0.0, r + 1e-6]]), np.array([[0.0, 0.0, -v]]))
    d_max = 0.0
    for _ in range(300):
        engine.step(1, 1e-6, 1)
        d_max = max(d_max, r - engine.positions(1)[0, 2])
    assert 0.5 * base["delta_max"] < d_max < base["delta_max"]


def test_hertz_dt_above_the_limit_is_refused_with_both_numbers_and_a_safe_dt():
    model = Model.from_scene(hertz_scene())
    r = timestep_report(model, DT)
    lim = r["dt_stable"]
    with pytest.raises(StepTooLarge) as err:
        check_timestep(model, 1.1 * lim, "test.toml")
    msg = str(err.value)
    assert f"{1.1 * lim:g}" in msg and f"{lim:.3g}" in msg and "Hertz" in msg and "\n" not in msg
    assert f"Rayleigh step {r['dt_rayleigh']:.3g} s" in msg and f"Hertz time {r['t_hertz']:.3g} s" in msg
    safe = float(msg.rsplit("use dt <= ", 1)[1].split()[0])
    assert 0.99 * lim <= safe <= lim
    check_timestep(model, safe, "test.toml")
    (warning,) = check_timestep(model, r["t_contact"] / 15, "test.toml")      # resolution: a warning
    assert "fastest impact" in warning and "fewer than 20" in warning


def test_hertz_pour_at_09_of_the_limit_is_stable(ti_f64):
    """100 Hertz grains poured at 0.9 dt_stable: no guard trips, the batch settles (E_kin / E_pot < 1e-4), then
    3000 steps at rest: finite, inside, E_kin + E_pot never above its start plus the stored normal elastic
    energy (sum of (8/15) E* sqrt(R*) delta^(5/2), numpy), and E_kin decays."""
    from taichi_silo.protocol import FillRun
    scene = hertz_scene()
    model, engine = engine_for(scene)
    dt = 0.9 * timestep_report(model, DT)["dt_stable"]
    res = FillRun(scene, engine, model, dt=dt).run()
    assert res.status == "complete" and res.levels[-1]["settled"], res.reason
    n = model.capacity

    def hertz_elastic():
        x, rr = engine.positions(n), model.radius[:n]
        dd = np.linalg.norm(x[:, None] - x[None], axis=2)
        iu = np.triu_indices(n, 1)
        delta = np.clip((rr[:, None] + rr[None] - dd)[iu], 0, None)
        r_eff = (rr[:, None] * rr[None] / (rr[:, None] + rr[None]))[iu]
        e = float((8 / 15 * model.e_star["grain_grain"] * np.sqrt(r_eff) * delta ** 2.5).sum())
        d_w = np.clip(rr + np.hypot(x[:, 0], x[:, 1]) - model.tube_radius, 0, None)
        d_b = np.clip(rr - (x[:, 2] - model.base_z), 0, None)
        return e + float((8 / 15 * np.sqrt(rr) * (model.e_star["grain_wall"] * d_w ** 2.5
                                                   + model.e_star["grain_base"] * d_b ** 2.5)).sum())
    d0 = engine.diagnostics(n)
    e0 = d0["e_kin"] + d0["e_pot"] + hertz_elastic()
    for _ in range(6):
        engine.step(n, dt, 500)
        d = assert_sane(engine, model, n, what="Hertz at 0.9")
        assert d["e_kin"] + d["e_pot"] <= e0
    assert d["e_kin"] < d0["e_kin"] and d["max_overlap_ratio"] < 0.05


def test_hertz_limit_is_within_a_factor_5_of_the_onset(ti_f64):
    """The other side (measured, docs/stability.md 1.3): poured at 5 dt_stable (above the normal single-contact
    limit at the impact overlap, 3.75 dt_stable) the batch blows up and a guard stops the run."""
    from taichi_silo.protocol import FillRun
    scene = hertz_scene()
    model, engine = engine_for(scene)
    dt = 5 * timestep_report(model, DT)["dt_stable"]
    res = FillRun(scene, engine, model, dt=dt).run()
    assert res.status == "unstable", res.reason
