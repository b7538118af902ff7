"""Geometry and states at rest: the engine's contact forces for grains on cell boundaries and touching the wall
or base against an all-pairs reference, grains released against the wall, a 1:3 polydisperse pour whose wall
and base forces balance its weight, columns against the static solution (f32 and f64, near and far from the
origin), and a dense packing left at rest that gains no energy.  Bounds: docs/stability.md; symbols: PHYSICS.md
sections 3-5.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import (DT, G, PACK, assert_sane, elastic_energy, engine_for, frictionless, integrator_slack,
                     make_scene, place, reload)
from taichi_silo.guards import check_timestep, timestep_report
from taichi_silo.model import Model
from taichi_silo.scene import with_overrides


# ====================================================================================== geometry edge cases
def brute_force_contact_forces(model, x):
    """Normal spring forces of every contact by an all-pairs numpy loop (grains at rest: no dashpot, no
    tangential force): the reference for the engine's cell-list search."""
    n = len(x)
    r = model.radius[:n]
    f = np.zeros((n, 3))
    for i in range(n):
        d = x[i] - x
        dist = np.linalg.norm(d, axis=1)
        for j in range(n):
            if j != i and dist[j] < r[i] + r[j]:
                f[i] += model.k_n(r[i] + r[j]) * (r[i] + r[j] - dist[j]) * d[j] / dist[j]
        rho = math.hypot(x[i, 0], x[i, 1])
        if r[i] + rho - model.tube_radius > 0:
            f[i] += model.k_n(2 * r[i]) * (r[i] + rho - model.tube_radius) * np.array(
                [-x[i, 0] / rho, -x[i, 1] / rho, 0.0])
        if r[i] - (x[i, 2] - model.base_z) > 0:
            f[i, 2] += model.k_n(2 * r[i]) * (r[i] - (x[i, 2] - model.base_z))
    return f


def test_grains_on_cell_boundaries_and_touching_the_wall(ti_f64):
    """Grains centred exactly on cell corners with partners across the cell faces in 13 directions at 0.99 d
    (overlapping) or exactly 2 r (touching, no force), grains touching the wall exactly (delta = 0) or by
    1e-9 m, and one exactly touching the base: the engine's forces equal the all-pairs reference."""
    scene = frictionless(n=80, D=0.025, H=0.06, grav=False)
    model, engine = engine_for(scene)
    cell, origin = np.array(model.cell), np.array(model.origin)
    r, R = float(model.radius[0]), model.tube_radius
    dirs = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1), (1, 1, 0), (1, 1, 1),
            (-1, 1, -1), (1, -1, 1), (0, 1, 1), (-1, 0, 1), (1, 1, -1)]
    pts = []

    def free(p, skip=()):
        return math.hypot(p[0], p[1]) + r < R - 1e-6 and p[2] > 2 * r and all(
            np.linalg.norm(p - q) > 2.2 * r for k, q in enumerate(pts) if k not in skip)

    corners = [origin + cell * np.array([i, j, k]) for k in range(1, model.dims[2] - 1)
               for j in range(1, model.dims[1]) for i in range(1, model.dims[0])]
    for c, u in zip(corners[::3], dirs * 10):
        u = np.array(u, float) / np.linalg.norm(u)
        dist = 2 * r if len(pts) % 4 == 0 else 0.99 * 2 * r
        p, q = c, c + dist * u
        if free(p) and free(q):
            pts += [p, q]
    pairs = len(pts) // 2
    for k, gap in enumerate([0.0, -1e-9, 0.0, -1e-9]):   # on the wall, touching / overlapping by 1 nm
        a = 2 * math.pi * k / 4 + 0.3
        p = np.array([(R - r - gap) * math.cos(a), (R - r - gap) * math.sin(a), 0.055])
        if free(p):
            pts.append(p)
    pts.append(np.array([0.0, 0.0, r]))                  # exactly touching the base
    x = np.array(pts)
    n = len(x)
    assert pairs >= 10 and n <= model.capacity
    place(engine, x)
    engine.set_active_height(0.06)
    engine.step(n, DT, 1)
    f = engine.forces(n)
    ref = brute_force_contact_forces(model, x)
    assert np.count_nonzero(np.abs(ref).sum(1)) >= pairs  # the layout has contacts to find
    np.testing.assert_allclose(f, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


def test_grains_touching_the_wall_at_start_settle_inside(ti_f64):
    """A ring of grains exactly touching the wall, at rest, 0.5 mm above the base: they land, come to rest on
    the base and never leave the tube."""
    scene = make_scene(n=12, D=0.025, H=0.1, e=0.5)
    model, engine = engine_for(scene)
    r, R = float(model.radius[0]), model.tube_radius
    a = 2 * math.pi * np.arange(12) / 12
    x = np.column_stack([(R - r) * np.cos(a), (R - r) * np.sin(a), np.full(12, r + 5e-4)])
    place(engine, x)
    d0 = engine.diagnostics(12)
    for _ in range(10):
        engine.step(12, DT, 1000)
        d = assert_sane(engine, model, 12, e_ref=d0["e_kin"] + d0["e_pot"], what="ring on the wall")
    xs = engine.positions(12)
    assert np.all(np.hypot(xs[:, 0], xs[:, 1]) + r <= R + 0.01 * r)
    assert np.allclose(xs[:, 2], r, atol=0.01 * r)       # all on the base
    assert d["e_kin"] < 1e-12


# ========================================================================================== polydispersity
def test_polydisperse_1_to_3_pour_settles_with_forces_that_balance(ti_f64):
    """90 grains of 2 mm and 30 of 6 mm (1:3) poured and settled with the fill protocol: no guard trips
    (history slots, overlap, energy), and over a 0.01 s window the base and wall forces balance the weight to
    the inertia residual dP_z / T exactly: the small-large contacts are found from both sides.  Then 2000 steps
    at 0.9 of the mixture's own dt_stable: E_kin + E_pot + elastic never rises."""
    from taichi_silo.engine import Engine
    from taichi_silo.protocol import FillRun
    scene = make_scene(n=120, batch=120, D=0.03, H=0.2, e=0.3, settle=1e-3, window=0.005)
    scene = with_overrides(scene, grains={"diameter": 0.0, "diameter_min": 0.002, "diameter_max": 0.006},
                           fill={"settle_max_time": 0.25, "pour_height": 0.005})
    model = Model.from_scene(scene)
    n = model.capacity
    model.radius[:] = np.where(np.arange(n) % 4 == 0, 0.003, 0.001)
    model.mass[:] = 2500.0 * 4 / 3 * math.pi * model.radius ** 3
    check_timestep(model, DT, "test.toml")
    engine = Engine(model)
    res = FillRun(scene, engine, model).run()
    assert res.status == "complete", res.reason
    d0 = assert_sane(engine, model, n)
    p0 = float((model.mass * engine.velocities(n)[:, 2]).sum())
    force = 0.0
    for _ in range(1000):
        engine.step(n, DT, 1)
        b, w = engine.wall_forces(n)
        force += b + w
    p1 = float((model.mass * engine.velocities(n)[:, 2]).sum())
    weight = float(model.mass.sum()) * G
    assert force / 1000 - weight == pytest.approx((p1 - p0) / (1000 * DT), abs=1e-9 * weight)
    d = assert_sane(engine, model, n, e_ref=d0["e_kin"] + d0["e_pot"])
    assert d["max_overlap_ratio"] < 0.05
    lv = res.levels[-1]
    assert 0 < lv["m_a_kg"] <= 1.05 * lv["m_t_kg"]
    # the mixture at 0.9 of its own stability limit (small grains against large ones set it): no energy gain
    dt = 0.9 * timestep_report(model, DT)["dt_stable"]
    e0 = d["e_kin"] + d["e_pot"] + elastic_energy(engine, model, n)
    for _ in range(4):
        engine.step(n, dt, 500)
        d = assert_sane(engine, model, n, what="1:3 at 0.9 dt_stable")
        assert d["e_kin"] + d["e_pot"] + elastic_energy(engine, model, n) <= e0 * (1 + 1e-9)


# ================================================================================================= columns
def test_column_10_diameters_tall_matches_the_static_solution(ti_f64):
    """Ten grains stacked on the axis of a tube 1.5 d wide, released touching: at rest, the contact under
    grain j carries the weight of the 10 - j grains above it and itself, delta = (11 - j) m g / k_n, and the base
    carries 10 m g (exact for the linear law)."""
    scene = frictionless(n=10, D=0.006, H=0.1, e=0.05)
    model, engine = engine_for(scene)
    r, m = float(model.radius[0]), float(model.mass[0])
    k = model.k_n(2 * r)
    x = np.column_stack([np.zeros(10), np.zeros(10), r + 2 * r * np.arange(10)])
    place(engine, x)
    d0 = engine.diagnostics(10)
    for _ in range(10):
        engine.step(10, DT, 2500)
        d = assert_sane(engine, model, 10, e_ref=d0["e_kin"] + d0["e_pot"], what="column")
    z = engine.positions(10)[:, 2]
    overlaps = np.concatenate([[r - z[0]], 2 * r - np.diff(z)])
    expected = (10 - np.arange(10)) * m * G / k
    np.testing.assert_allclose(overlaps, expected, rtol=1e-6)
    assert engine.wall_forces(10)[0] == pytest.approx(10 * m * G, rel=1e-6)
    assert d["e_kin"] < 1e-20


def _column_far(z_base):
    """Three grains stacked on the axis of a 4.2 m tall tube whose base is moved to z_base; 0.2 s at rest."""
    scene = frictionless(n=3, D=0.02, H=4.2, e=0.5)
    model, engine = engine_for(scene)
    engine.set_base_z(z_base)
    r, m = float(model.radius[0]), float(model.mass[0])
    k = model.k_n(2 * r)
    place(engine, np.array([[0, 0, z_base + r], [0, 0, z_base + 3 * r], [0, 0, z_base + 5 * r]]))
    engine.set_active_height(z_base + 0.03)
    engine.step(3, DT, 20000)
    z = engine.positions(3)[:, 2].astype(np.float64)
    overlaps = np.concatenate([[r - (z[0] - z_base)], 2 * r - np.diff(z)])
    return overlaps / ((3 - np.arange(3)) * m * G / k), engine.diagnostics(3)["e_kin"]


def test_f32_matches_f64_near_the_origin(ti_f32):
    """f32 near z = 0 (ulp 2e-10 m at z = 4 mm): the static overlaps of a 3-grain column to 1 %."""
    ratio, ek = _column_far(0.0)
    np.testing.assert_allclose(ratio, 1.0, rtol=0.01)
    assert ek < 1e-12


def test_f64_base_far_from_the_origin(ti_f64):
    """The same column with its base at z = 4 m = 1000 d (Engine.set_base_z in a 4.2 m tube): exact in f64."""
    ratio, ek = _column_far(4.0)
    np.testing.assert_allclose(ratio, 1.0, rtol=1e-6)
    assert ek < 1e-20


def test_f32_base_far_from_the_origin(ti_f32):
    """The same column at z = 4 m in f32: positions are f64 in both precisions and contact geometry is formed in
    f64 before the cast (engine.py), so the static overlaps m g / k = 2e-7 m, below ulp_f32(4 m) = 4.8e-7 m,
    are resolved to f32 precision of the overlap itself, as near the origin."""
    ratio, ek = _column_far(4.0)
    np.testing.assert_allclose(ratio, 1.0, rtol=0.05)
    assert ek < 1e-12


# ================================================================================================== at rest
def test_dense_packing_left_at_rest_gains_no_energy(ti_f64, poured):
    """The poured packing left alone for 0.24 s (12,000 steps) after its springs reload and it re-settles
    (6,000 steps: the history is not carried over by set_state; measured E_kin / E_pot 8e-7 after 5,000 steps,
    8e-9 after 6,000, on the packing of the half-list engine, up to 3e-7 in the following 12,000 with an
    earlier engine): the total energy E_kin + E_pot + elastic (normal and tangential springs) never rises
    beyond round-off and the integrator's first-order fluctuation (integrator_slack), the packing stays settled by the scenes' criterion (E_kin / E_pot < 1e-5),
    and no grain moves faster than its kinetic energy allows (a grain rolling or spinning on the base keeps its
    speed: nothing resists rolling or spin about the contact normal)."""
    scene, model, engine = reload(poured)
    n = poured["n"]
    dt = PACK["dt"]
    engine.step(n, dt, 6000)
    d0 = engine.diagnostics(n)
    e_prev = d0["e_kin"] + d0["e_pot"] + elastic_energy(engine, model, n)
    slack_prev = integrator_slack(engine, n, dt)
    x0 = engine.positions(n)
    for _ in range(12):
        engine.step(n, dt, 1000)
        d = assert_sane(engine, model, n, what="at rest")
        e = d["e_kin"] + d["e_pot"] + elastic_energy(engine, model, n)
        slack = integrator_slack(engine, n, dt)
        assert e <= e_prev + slack_prev + slack + 1e-12 * e_prev
        if e < e_prev:
            e_prev, slack_prev = e, slack
        assert d["e_kin"] <= 1e-5 * d["e_pot"]            # it stays settled by the scenes' criterion
    assert np.abs(engine.positions(n) - x0).max() < 0.01 * 2 * float(model.radius[0])
