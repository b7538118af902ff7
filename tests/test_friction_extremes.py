"""Friction and rolling resistance at their extremes: mu = 0 and mu = 2 for a grain sliding to rolling and for a
poured packing (energy bounded, forces balancing the weight), and rolling friction far above a real seed's (a
grain stopping at the closed-form time, a packing whose energy stays bounded and that comes to rest).  Bounds:
docs/stability.md and docs/effects.md; symbols: PHYSICS.md sections 3-5.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import (DT, G, PACK, T_SETTLE, assert_sane, elastic_energy, engine_for, integrator_slack, kinetic,
                     make_scene, place, reload, row)


# =============================================================================================== friction
@pytest.mark.parametrize("mu", [0.0, 2.0])
def test_friction_extremes_slip_to_roll(ti_f64, mu):
    """A grain launched along the base at u0 without spin (PHYSICS.md 5.5): with mu = 0 it keeps u0 and never
    spins; with mu = 2 slip ends at t = 2 u0 / (7 mu g) and it rolls at 5 u0 / 7 (omega r = u)."""
    scene = make_scene(n=1, mu=mu, mu_w=mu, mu_b=mu, e=0.5)
    model, engine = engine_for(scene)
    r, m = float(model.radius[0]), float(model.mass[0])
    d_eq = m * G / row(model, "grain-base")["k_n"]
    u0 = 0.2
    place(engine, np.array([[-0.005, 0, r - d_eq]]), np.array([[u0, 0, 0]]))
    engine.step(1, DT, 1000)                             # 10 ms: 14x the slip time at mu = 2
    v, w = engine.velocities(1)[0], engine.spins(1)[0]
    if mu == 0:
        assert v[0] == u0 and np.all(w == 0)
    else:
        assert v[0] == pytest.approx(5 * u0 / 7, rel=1e-4)
        assert w[1] * r == pytest.approx(v[0], rel=1e-4)
    assert kinetic(model, v[None], w[None]) <= 0.5 * m * u0 ** 2


@pytest.mark.parametrize("mu", [0.0, 2.0])
def test_friction_extremes_in_a_packing(ti_f64, poured, mu):
    """The poured packing with mu = 0 or 2 on every contact for 0.04 s: finite, inside, and E_kin + E_pot +
    elastic never above its start by more than round-off and the integrator's first-order fluctuation
    (integrator_slack).  Over the last 0.01 s, mean(F_base + F_wall) - M g = dP_z / T exactly (the
    contact forces between grains cancel pairwise, Newton's third law).  mu = 0: the wall exerts no vertical
    force at any step, so the base carries the whole weight to that inertia residual (PHYSICS.md 5.7); the
    frictionless packing keeps flowing for a long time, so it is not required to settle.  mu = 2: it settles
    to the criterion the packing was poured to (E_kin / E_pot < 1e-4)."""
    scene, model, engine = reload(poured, mu=mu, mu_w=mu, mu_b=mu)
    n = poured["n"]
    engine.step(n, DT, 100)
    d0 = engine.diagnostics(n)
    e0 = d0["e_kin"] + d0["e_pot"] + elastic_energy(engine, model, n)
    slack0 = integrator_slack(engine, n, DT)
    for _ in range(3):
        engine.step(n, DT, 1000)
        d = assert_sane(engine, model, n, what=f"mu = {mu}")
        e = d["e_kin"] + d["e_pot"] + elastic_energy(engine, model, n)
        assert e <= e0 + slack0 + integrator_slack(engine, n, DT) + 1e-12 * e0
    p0 = float((model.mass[:n] * engine.velocities(n)[:, 2]).sum())
    base, wall = [], []
    steps = 1000
    for _ in range(steps):
        engine.step(n, DT, 1)
        b, w = engine.wall_forces(n)
        base.append(b)
        wall.append(w)
    p1 = float((model.mass[:n] * engine.velocities(n)[:, 2]).sum())
    weight = float(model.mass[:n].sum()) * G
    residual = (p1 - p0) / (steps * DT)
    d = assert_sane(engine, model, n, what=f"mu = {mu}")
    assert np.mean(base) + np.mean(wall) - weight == pytest.approx(residual, abs=1e-9 * weight)
    if mu == 0:
        assert np.all(np.array(wall) == 0.0)
    else:
        assert d["e_kin"] / d["e_pot"] < T_SETTLE
        assert np.mean(base) > 0


def rolling_scene(mu_r, **kw):
    """make_scene with rolling resistance on and rolling friction mu_r for every contact type."""
    from taichi_silo.scene import parse_scene
    t = make_scene(**kw).text
    t = t.replace("[materials.wall]\n", f"rolling_friction = {mu_r}\n[materials.wall]\nrolling_friction = {mu_r}\n")
    return parse_scene(t.replace("[effects]\n", "[effects]\nrolling_resistance = true\n"), "roll.toml")


@pytest.mark.parametrize("mu_r", [0.6, 5.0])
def test_rolling_resistance_large_stops_a_grain_at_the_closed_form_time(ti_f64, mu_r):
    """A grain rolling on the base at v0 = 5 cm/s with rolling friction 12x (mu_r = 0.6) and 100x (mu_r = 5)
    Boac's 0.05, mu = 0.5.  The elastic-plastic rolling spring (docs/effects.md) is at its limit while the
    grain rolls, so the torque is the constant mu_r R F_n.  Rolling without slip needs the friction force
    (5/7) mu_r F_n (m v' = F, I w' = -M_r - r F, v' = r w'), so mu_r <= 1.4 mu: mu_r = 0.6 rolls and stops at
    t = 7 v0 / (5 mu_r g).  mu_r = 5 > 1.4 mu: it slides from the start; the spin falls faster than v / r and
    is then held near zero by the spring (mu_r > mu: the rolling torque can cancel the friction torque), so v
    falls at mu g and stops at t = v0 / (mu g).  Before the stop the spin turns back by at most the elastic
    rebound of the springs, the energy (E_kin with rotation, E_pot, normal and rolling springs) never rises by
    more than the tangential spring can hold, and both end at rest."""
    mu, v0 = 0.5, 0.05
    scene = rolling_scene(mu_r, n=1, mu=mu, mu_w=mu, mu_b=mu, e=0.5, D=0.6, H=0.1)
    model, engine = engine_for(scene)
    assert model.pairs["grain_base"].rolling_friction == pytest.approx(mu_r)
    r, m = float(model.radius[0]), float(model.mass[0])
    place(engine, [[-0.2, 0, r - m * G / model.k_n(2 * r)]], [[v0, 0, 0]], [[0, v0 / r, 0]])
    t_stop = 7 * v0 / (5 * mu_r * G) if mu_r <= 1.4 * mu else v0 / (mu * G)
    k = model.k_n(2 * r)

    k_r = model.kt_ratio * k * r ** 2          # the rolling spring on the base, k_t R*^2 with R* = r

    def energy():      # E_kin (with rotation) + E_pot + the normal spring and the rolling spring on the base
        d = engine.diagnostics(1)
        return (d["e_kin"] + d["e_pot"] + 0.5 * k * max(r - engine.positions(1)[0, 2], 0.0) ** 2
                + 0.5 * k_r * float((engine.roll_base.to_numpy()[0] ** 2).sum()))
    # the stuck tangential spring stores at most (mu m g)^2 / (2 k_t) (its force is capped at mu F_n): energy
    # may move into and out of it, no more may appear
    slack = (mu * m * G) ** 2 / (2 * model.kt_ratio * k)
    # the rolling spring stores at most M_max^2 / (2 k_r) = (mu_r m g)^2 / (2 k_t); released, it can turn the
    # grain back by at most the spin that energy (and the tangential spring's) gives its inertia I = 0.4 m r^2
    w_back = math.sqrt(2 * ((mu_r * m * G) ** 2 / (2 * model.kt_ratio * k) + slack) / (0.4 * m * r ** 2))
    e_prev = energy()
    stopped = None
    w_min = 0.0
    for step in range(int(2 * t_stop / DT)):     # the elastic rocking after the stop decays by 2 t_stop
        engine.step(1, DT, 1)
        v, w = engine.velocities(1), engine.spins(1)
        if stopped is None:     # after the stop the stuck tangential spring may rock it by 1e-3 v0 / r
            w_min = min(w_min, w[0, 1])
            assert w[0, 1] >= -w_back, f"spin reversed by more than the elastic rebound at step {step}"
        e = energy()
        assert e <= e_prev + slack, f"energy rose by {e - e_prev:.3g} J at step {step}"
        e_prev = min(e, e_prev)
        if stopped is None and v[0, 0] < 1e-3 * v0:
            stopped = (step + 1) * DT
    print(f"mu_r = {mu_r}: stopped at {stopped:.5g} s (closed form {t_stop:.5g}), least spin {w_min:.3g} rad/s, "
          f"elastic bound {-w_back:.3g} rad/s, v0 / r = {v0 / r:.3g} rad/s")
    assert stopped == pytest.approx(t_stop, rel=0.05)
    assert abs(engine.velocities(1)[0, 0]) < 1e-3 * v0 and abs(engine.spins(1)[0, 1]) * r < 1e-3 * v0
    assert_sane(engine, model, 1)


def test_rolling_resistance_large_in_a_packing_keeps_energy_bounded(ti_f64, poured):
    """The poured packing with mu_r = 1 on every contact for 0.06 s: finite, inside, E_kin + E_pot + elastic
    never above its start (the rolling torque is dissipative: its power -M_r |w_r| <= 0)."""
    scene = rolling_scene(1.0, **PACK)
    model, engine = engine_for(scene)
    n = poured["n"]
    place(engine, poured["x"], poured["v"], poured["w"])
    engine.step(n, DT, 100)
    d0 = engine.diagnostics(n)
    e0 = d0["e_kin"] + d0["e_pot"] + elastic_energy(engine, model, n)
    for _ in range(6):
        engine.step(n, PACK["dt"], 500)
        d = assert_sane(engine, model, n, what="mu_r = 1")
        assert d["e_kin"] + d["e_pot"] + elastic_energy(engine, model, n) <= e0 * (1 + 1e-9)
    assert d["max_overlap_ratio"] < 0.05


def contact_normals(x, r, model):
    """{grain: [unit normals of its contacts]} from positions alone (numpy): grains, side wall, base."""
    out = {i: [] for i in range(len(x))}
    d = x[:, None, :] - x[None, :, :]
    dist = np.linalg.norm(d, axis=-1)
    touch = dist < r[:, None] + r[None, :]
    np.fill_diagonal(touch, False)
    for i, j in zip(*np.nonzero(touch)):
        out[i].append(d[i, j] / dist[i, j])
    rho = np.hypot(x[:, 0], x[:, 1])
    for i in np.nonzero(r + rho > model.tube_radius)[0]:
        out[i].append(-np.array([x[i, 0], x[i, 1], 0.0]) / rho[i])
    for i in np.nonzero(x[:, 2] - model.base_z < r)[0]:
        out[i].append(np.array([0.0, 0.0, 1.0]))
    return out


def test_rolling_resistance_large_lets_a_packing_come_to_rest(ti_f64, poured):
    """The poured packing with mu_r = 1 on every contact for 0.12 s comes to rest: the rolling spring holds the
    torque each contact needs (up to mu_r R* F_n) and its dashpot damps the rocking, so nothing chatters or
    rolls.  What may remain is a grain spinning about the normal of a contact (twist), which no effect of the
    model resists (docs/effects.md): so the translation must stop, and every remaining spin must be a twist
    about one of the grain's contact normals.  A twisting grain may still rock a neighbour through friction, so
    translation and the non-twist part of the spins are bounded, not zero: each below 1e-10 of E_pot, 1e5 below
    the scenes' settling criterion.
    Measured: 8e-31 J and 4e-15 - 5e-14 J (two engines: 2e-12 - 2e-11 of E_pot, one grain rocks at
    1e-5 m/s); the constant-torque model that this replaced kept 3.5e-8 J of chatter (1.6e-5 of
    E_pot)."""
    scene = rolling_scene(1.0, **PACK)
    model, engine = engine_for(scene)
    n = poured["n"]
    place(engine, poured["x"], poured["v"], poured["w"])
    engine.step(n, PACK["dt"], 6000)
    d = assert_sane(engine, model, n, what="mu_r = 1")
    v, w, x, r = engine.velocities(n), engine.spins(n), engine.positions(n), model.radius[:n]
    assert float((0.5 * model.mass[:n] * (v ** 2).sum(1)).sum()) < 1e-10 * d["e_pot"]
    normals = contact_normals(x, r, model)
    inertia = 0.4 * model.mass[:n] * r ** 2
    e_roll = 0.0            # rotational energy of the spins less their largest twist about a contact normal
    for i in range(n):
        rolling = min((np.linalg.norm(w[i] - (w[i] @ c) * c) for c in normals[i]), default=np.linalg.norm(w[i]))
        e_roll += 0.5 * inertia[i] * rolling ** 2
    assert e_roll < 1e-10 * d["e_pot"]
