"""Impacts and restitution: short CPU runs of fast or overlapping contacts that must stay finite, keep their
energy bounded and end in the physically right state.  A grain hitting the base or a packing at 10x the pour
speed, grains created overlapping by half a radius, and the realised restitution at e = 1 (per collision and over
many) and e = 0.05 (no sticking, no attraction), each against a closed form or an independent RK4 integration of
the clamped spring-dashpot.  Bounds: docs/stability.md; symbols: PHYSICS.md sections 3-5.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import (DT, G, assert_sane, elastic_energy, engine_for, frictionless, kinetic, place, reload,
                     row)
from taichi_silo import guards


def exact_pair_exit(rate0, delta0, k, m_eff, zeta, substeps=4000):
    """Independent reference: the clamped linear spring-dashpot ODE m* d'' = -max(k d + eta d', 0), integrated
    with RK4 at t_c / substeps from overlap ``delta0`` and approach rate ``rate0`` until the overlap ends.
    Returns (separation rate at exit, largest overlap)."""
    eta = 2 * zeta * math.sqrt(m_eff * k)
    h = math.pi / math.sqrt(k / m_eff) / substeps

    def acc(d, u):
        return -max(k * d + eta * u, 0.0) / m_eff

    d, u, d_max = delta0, rate0, delta0
    for _ in range(20 * substeps):
        k1d, k1u = u, acc(d, u)
        k2d, k2u = u + 0.5 * h * k1u, acc(d + 0.5 * h * k1d, u + 0.5 * h * k1u)
        k3d, k3u = u + 0.5 * h * k2u, acc(d + 0.5 * h * k2d, u + 0.5 * h * k2u)
        k4d, k4u = u + h * k3u, acc(d + h * k3d, u + h * k3u)
        d += h * (k1d + 2 * k2d + 2 * k3d + k4d) / 6
        u += h * (k1u + 2 * k2u + 2 * k3u + k4u) / 6
        d_max = max(d_max, d)
        if d < 0:
            return -u, d_max
    raise AssertionError("reference contact did not end")


def random_gas(rng, n, diameter, tube_d, z_lo, z_hi, d_max=None):
    """n non-overlapping centres in the tube between z_lo and z_hi (rejection sampling)."""
    d_max = d_max or diameter
    r_ok = 0.5 * tube_d - 0.5 * d_max
    pts = []
    while len(pts) < n:
        p = np.array([*rng.uniform(-r_ok, r_ok, 2), rng.uniform(z_lo, z_hi)])
        if math.hypot(p[0], p[1]) > r_ok:
            continue
        if all(np.linalg.norm(p - q) > 1.02 * d_max for q in pts):
            pts.append(p)
    return np.array(pts)


# ============================================================================================== impacts
def pour_speed(scene):
    return scene.fill.pour_speed + math.sqrt(2 * G * scene.fill.pour_height)


@pytest.mark.parametrize("e", [1.0, 0.5])
def test_impact_at_10x_the_pour_speed_on_the_base(ti_f64, e):
    """Largest overlap against the closed form of the linear spring-dashpot,
    delta_max = (v / omega_0) exp(-zeta / sqrt(1 - zeta^2) atan(sqrt(1 - zeta^2) / zeta)), and the rebound
    against an independent RK4 integration of the clamped contact; both to the first-order error
    zeta omega_0 dt + (omega_0 dt)^2 of the scheme; the overlap stays below the run-time guard's limit."""
    scene = frictionless(n=1, e=e, grav=False)          # g changes a 4 m/s impact by 1e-4: left out
    model, engine = engine_for(scene)
    v = 10 * pour_speed(scene)
    base = row(model, "grain-base")
    w0, zeta, r = base["omega0"], base["zeta"], float(model.radius[0])
    if zeta > 0:
        q = math.sqrt(1 - zeta ** 2)
        d_closed = v / w0 * math.exp(-zeta / q * math.atan(q / zeta))
    else:
        d_closed = v / w0
    rebound_ref, d_ref = exact_pair_exit(v, 0.0, base["k_n"], base["m_eff"], zeta)
    assert d_ref == pytest.approx(d_closed, rel=1e-4)
    place(engine, np.array([[0.0, 0.0, r + 2 * v * DT]]), np.array([[0.0, 0.0, -v]]))
    e_in = engine.diagnostics(1)["e_kin"]
    d_max = 0.0
    for _ in range(int(3 * base["t_c"] / DT)):
        engine.step(1, DT, 1)
        z = engine.positions(1)[0, 2]
        d_max = max(d_max, r - z)
    tol = zeta * w0 * DT + (w0 * DT) ** 2
    assert d_max == pytest.approx(d_closed, rel=tol)
    assert d_max / r < guards.MAX_OVERLAP
    vz = engine.velocities(1)[0, 2]
    assert vz == pytest.approx(rebound_ref, rel=tol)
    assert vz <= v * (1 + (w0 * DT) ** 2)                 # no energy gained in the impact
    assert_sane(engine, model, 1, e_ref=e_in, slack=2 * (w0 * DT) ** 2)


def test_impact_at_10x_the_pour_speed_into_a_packing(ti_f64, poured):
    """A grain shot down at 10x the pour speed into the poured packing: the state stays finite and inside,
    E_kin + E_pot + elastic energy never exceeds what it started with, and no contact is compressed beyond
    what all that energy could do to one contact alone: 1/2 k delta^2 <= E_available."""
    scene, model, engine = reload(poured, e=0.5)
    n = poured["n"]
    engine.step(n, DT, 300)
    x = engine.positions(n)
    top = int(np.argmax(x[:, 2]))
    v = 10 * pour_speed(scene)
    xs, vs = x.copy(), engine.velocities(n)
    xs[top, 2] += 0.004                                  # lift the top grain clear and fire it down
    vs[top] = [0.0, 0.0, -v]
    place(engine, xs, vs)
    engine.step(n, DT, 50)
    d0 = engine.diagnostics(n)
    e0 = d0["e_kin"] + d0["e_pot"] + elastic_energy(engine, model, n)
    e_avail = e0 - d0["e_pot"] + float(model.mass[:n].sum()) * G * 0.004   # kinetic + elastic + a fall of 1 d
    k = model.k_n(2 * float(model.radius[0]))
    d_bound = math.sqrt(2 * e_avail / k)
    worst = 0.0
    for _ in range(40):
        engine.step(n, DT, 25)
        d = assert_sane(engine, model, n, what="impact into packing")
        assert d["e_kin"] + d["e_pot"] + elastic_energy(engine, model, n) <= e0 * (1 + 1e-6)
        worst = max(worst, d["max_overlap_ratio"] * float(model.radius[0]))
    assert worst <= d_bound
    assert worst / float(model.radius[0]) < guards.MAX_OVERLAP


@pytest.mark.parametrize("e", [1.0, 0.5, 0.05])
def test_grains_created_overlapping_by_half_a_radius(ti_f64, e):
    """Released at rest from delta_0 = r / 2, the pair separates with kinetic energy at most the stored
    1/2 k delta_0^2; semi-implicit Euler conserves v^2 + w^2 x^2 - dt w^2 x v, which bounds the exit energy by
    1/2 k delta_0^2 / (1 - (omega_0 dt)^2).  Momentum stays zero; the speed matches an RK4 reference."""
    scene = frictionless(n=2, e=e, grav=False)
    model, engine = engine_for(scene)
    pair = row(model, "grain-grain")
    r, m = float(model.radius[0]), float(model.mass[0])
    d0 = 0.5 * r
    place(engine, np.array([[-r + d0 / 2, 0.0, 0.1], [r - d0 / 2, 0.0, 0.1]]))
    engine.step(2, DT, int(2 * pair["t_c"] / DT))
    x, v = engine.positions(2), engine.velocities(2)
    assert x[1, 0] - x[0, 0] > 2 * r                      # apart
    assert np.all(np.isfinite(v))
    p = m * v.sum(0)
    assert np.abs(p).max() <= 1e-12 * m * np.abs(v).max()
    w0dt = pair["omega0"] * DT
    u_stored = 0.5 * pair["k_n"] * d0 ** 2
    ke = kinetic(model, v)
    assert ke <= u_stored / (1 - w0dt ** 2)
    rate_ref, _ = exact_pair_exit(0.0, d0, pair["k_n"], pair["m_eff"], pair["zeta"])
    assert v[1, 0] - v[0, 0] == pytest.approx(rate_ref, rel=pair["zeta"] * w0dt + w0dt ** 2)


# ============================================================================================ restitution
def test_restitution_1_per_collision_error_bounded_by_the_invariant(ti_f64):
    """e = 1, head-on pair, the contact starting at every phase of a step: |e_realised - 1| <= (omega_0 dt)^2
    (the invariant of semi-implicit Euler, evaluated at the entry and exit steps)."""
    scene = frictionless(n=2, e=1.0, grav=False)
    model, engine = engine_for(scene)
    pair = row(model, "grain-grain")
    r, v0 = float(model.radius[0]), 0.5
    errs = []
    for phase in np.linspace(0, 1, 8, endpoint=False):
        gap = 2 * v0 * DT * (3 + phase)
        place(engine, np.array([[-r - gap / 2, 0, 0.1], [r + gap / 2, 0, 0.1]]),
              np.array([[v0, 0, 0], [-v0, 0, 0]]))
        engine.step(2, DT, int(2 * pair["t_c"] / DT) + 4)
        v = engine.velocities(2)
        errs.append((v[1, 0] - v[0, 0]) / (2 * v0) - 1)
    assert max(abs(x) for x in errs) <= (pair["omega0"] * DT) ** 2
    assert min(errs) < 0 < max(errs)                     # no sign bias: no systematic gain


def test_restitution_1_energy_bounded_over_many_collisions(ti_f64):
    """30 grains bouncing in the tube with e = 1 and no friction for 0.15 s (hundreds of collisions with each
    other, the wall and the base): E_kin + E_pot + elastic stays within 2 % of its start (per collision the
    error is below (omega_0 dt)^2 ~ 1 % of the energy involved, of either sign)."""
    scene = frictionless(n=30, e=1.0, D=0.025, H=0.3)
    model, engine = engine_for(scene)
    rng = np.random.default_rng(3)
    x = random_gas(rng, 30, 0.004, 0.025, 0.003, 0.05)
    v = rng.normal(0, 0.5, (30, 3))
    place(engine, x, v)
    engine.set_active_height(0.3)
    d = engine.diagnostics(30)
    e0 = d["e_kin"] + d["e_pot"]
    dev = []
    for _ in range(30):
        engine.step(30, DT, 500)
        d = assert_sane(engine, model, 30, what="e = 1 gas")
        dev.append((d["e_kin"] + d["e_pot"] + elastic_energy(engine, model, 30)) / e0 - 1)
    assert max(abs(x) for x in dev) < 0.02
    assert d["e_kin"] > 0.1 * kinetic(model, v)           # still a gas: nothing was damped away


def test_restitution_005_separates_without_sticking_or_attraction(ti_f64):
    """e = 0.05, head-on pair: the grains part (no sticking) at the speed of the RK4 reference of the clamped
    law, and the normal force, clamped at zero, never pulls (no attraction): the relative speed never
    turns back towards approach once they recede."""
    scene = frictionless(n=2, e=0.05, grav=False)
    model, engine = engine_for(scene)
    pair = row(model, "grain-grain")
    r, v0 = float(model.radius[0]), 0.3
    place(engine, np.array([[-r - 1e-6, 0, 0.1], [r + 1e-6, 0, 0.1]]), np.array([[v0, 0, 0], [-v0, 0, 0]]))
    rel = []
    for _ in range(int(3 * pair["t_c"] / DT)):
        engine.step(2, DT, 1)
        v = engine.velocities(2)
        rel.append(v[1, 0] - v[0, 0])
    rel = np.array(rel)
    assert np.all(np.diff(rel) >= -1e-12)                # repulsion only: the relative speed only grows
    ref, _ = exact_pair_exit(2 * v0, 0.0, pair["k_n"], pair["m_eff"], pair["zeta"])
    w0dt = pair["omega0"] * DT
    assert rel[-1] == pytest.approx(ref, rel=pair["zeta"] * w0dt + w0dt ** 2)
    x = engine.positions(2)
    assert x[1, 0] - x[0, 0] > 2 * r


def test_restitution_005_on_the_base_comes_to_rest_at_the_static_overlap(ti_f64):
    """Dropped at the pour speed with e = 0.05: the base never pulls (F_base >= 0 at every step), the grain
    bounces a few times (the clamped law realises e = 0.2 here: the dashpot that would pull at the end of
    the contact is cut off) and ends at the static overlap m g / k_n with the base carrying its weight."""
    scene = frictionless(n=1, e=0.05)
    model, engine = engine_for(scene)
    r, m = float(model.radius[0]), float(model.mass[0])
    k = row(model, "grain-base")["k_n"]
    place(engine, np.array([[0, 0, r + 1e-5]]), np.array([[0, 0, -pour_speed(scene)]]))
    fmin = 0.0
    for _ in range(4000):
        engine.step(1, DT, 1)
        fmin = min(fmin, engine.wall_forces(1)[0])
    assert fmin >= 0.0
    assert r - engine.positions(1)[0, 2] == pytest.approx(m * G / k, rel=1e-6)
    assert engine.wall_forces(1)[0] == pytest.approx(m * G, rel=1e-6)
