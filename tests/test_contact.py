"""Verification against closed forms (PHYSICS.md section 5), CPU backend, f64.

Each tolerance follows from the integrator: semi-implicit Euler is first order in dt for positions of a
free particle (offset g t dt / 2), and a contact resolved by N steps carries an O(1/N) phase error.
"""
import math

import numpy as np
import pytest

from helpers import engine_for, make_scene, place
from taichi_silo.model import G, zeta_from_restitution


def clamped_restitution(e: float) -> float:
    """Restitution of the linear spring-dashpot when the contact force may not pull (independent solution).

    delta(t) = (v0 / w_d) exp(-zeta w0 t) sin(w_d t) solves m delta'' = -k delta - eta delta'.  The contact
    ends when the clamped force k delta + eta delta' reaches zero (before delta does); the grains then fly
    apart at -delta'(t*).  Units: v0 = 1, w0 = 1.
    """
    z = zeta_from_restitution(e)
    wd = math.sqrt(1 - z * z)
    eta = 2 * z

    def delta(t):
        return math.exp(-z * t) * math.sin(wd * t) / wd

    def ddelta(t):
        return math.exp(-z * t) * (math.cos(wd * t) - z * math.sin(wd * t) / wd)

    def force(t):
        return delta(t) + eta * ddelta(t)

    lo, hi = math.pi / wd * 0.5, math.pi / wd   # force changes sign once in (T/4, T/2)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if force(mid) > 0:
            lo = mid
        else:
            hi = mid
    return -ddelta(0.5 * (lo + hi))


def test_clamped_restitution_is_above_input():
    # the closed form the tests below rely on: clamping never lowers e, and e = 1 stays 1
    for e in (0.2, 0.5, 0.9):
        assert clamped_restitution(e) > e
    assert clamped_restitution(1.0) == pytest.approx(1.0, abs=1e-12)


def test_free_fall_matches_closed_form(ti_f64):
    dt = 1e-4
    scene = make_scene(n=1, dt=dt, H=2.0)
    _, eng = engine_for(scene)
    z0 = 1.5
    place(eng, [[0.0, 0.0, z0]])
    eng.set_active_height(2.0)
    steps = 3000
    eng.step(1, dt, steps)
    z = eng.positions(1)[0, 2]
    t = steps * dt
    # semi-implicit Euler, exactly: z_n = z0 - g dt^2 n (n + 1) / 2
    assert z == pytest.approx(z0 - G * dt * dt * steps * (steps + 1) / 2, rel=1e-12, abs=1e-12)
    # and the continuous law within the scheme's first-order offset g t dt / 2
    assert abs(z - (z0 - G * t * t / 2)) <= 0.5 * G * t * dt * 1.0001
    assert eng.velocities(1)[0, 2] == pytest.approx(-G * t, rel=1e-12)


def test_grain_resting_on_base_overlap_is_mg_over_kn(ti_f64):
    d, E, rho = 0.004, 1.0e6, 2500.0
    scene = make_scene(n=1, d=d, E=E, rho=rho, e=0.3, dt=2e-5)
    model, eng = engine_for(scene)
    m = rho * math.pi / 6 * d ** 3
    k_n = E * d            # stiffness_rule E_d: a wall counts as the grain's own diameter
    place(eng, [[0.0, 0.0, d / 2]])
    eng.step(1, 2e-5, 20000)
    z = eng.positions(1)[0, 2]
    assert (d / 2 - z) == pytest.approx(m * G / k_n, rel=1e-6)
    base, wall = eng.wall_forces(1)
    assert base == pytest.approx(m * G, rel=1e-6)
    assert wall == 0.0


def _pair_collision(e, v=0.5, d=0.004, E=1.0e6, rho=2500.0, steps_per_contact=200):
    scene = make_scene(n=2, d=d, E=E, rho=rho, e=e, grav="false", gf="false", wf="false", bf="false",
                       rot="false", mu=0.0, mu_w=0.0, mu_b=0.0)
    model, eng = engine_for(scene)
    m = float(model.mass[0])
    k = E * d
    t_c = math.pi * math.sqrt(0.5 * m / k)
    dt = t_c / steps_per_contact
    gap = 0.1 * d
    place(eng, [[-0.5 * d - gap, 0, 0.05], [0.5 * d + gap, 0, 0.05]], [[v, 0, 0], [-v, 0, 0]])
    steps = int((gap / v + 2 * t_c + gap / v) / dt)
    eng.step(2, dt, steps)
    vel = eng.velocities(2)
    return vel, m, v


@pytest.mark.parametrize("e", [0.2, 0.4, 0.6, 0.8, 1.0])
def test_head_on_pair_restitution_and_momentum(ti_f64, e):
    vel, m, v = _pair_collision(e)
    e_real = (vel[1, 0] - vel[0, 0]) / (2 * v)
    # realised e: the clamped (no-attraction) closed form, within the O(1/N) error of N = 200 steps per
    # contact: the contact's start and its clamped end each fall somewhere inside a step (measured: at most
    # 1.7 / N over N = 100 ... 800 and e = 0.2 ... 0.9, not monotonic in N for that reason): bound 2 / N
    assert e_real == pytest.approx(clamped_restitution(e), rel=2 / 200)
    # momentum conserved to round-off (equal masses, gather loop computes each side exactly mirrored)
    assert abs(m * vel[0, 0] + m * vel[1, 0]) <= 1e-14 * m * v
    assert np.abs(vel[:, 1:]).max() == 0.0


@pytest.mark.parametrize("e", [0.2, 0.5, 0.9, 1.0])
def test_grain_on_plate_restitution(ti_f64, e):
    d, E, rho, v = 0.004, 1.0e6, 2500.0, 0.3
    scene = make_scene(n=1, d=d, E=E, rho=rho, e=e, grav="false", gf="false", wf="false", bf="false",
                       rot="false")
    model, eng = engine_for(scene)
    m = float(model.mass[0])
    t_c = math.pi * math.sqrt(m / (E * d))
    dt = t_c / 200
    place(eng, [[0, 0, 0.5 * d + 0.05 * d]], [[0, 0, -v]])
    eng.step(1, dt, int((0.1 * d / v + 2 * t_c) / dt))
    e_real = eng.velocities(1)[0, 2] / v
    assert e_real == pytest.approx(clamped_restitution(e), rel=2 / 200)   # bound as for the pair


def test_wall_contact_pushes_inward_and_reports_no_vertical_force(ti_f64):
    """A grain pressed into the frictionless side wall: force k_n delta toward the axis, no vertical part."""
    d, E = 0.004, 1.0e6
    scene = make_scene(n=1, d=d, E=E, grav="false", wf="false", gf="false", bf="false", rot="false",
                       mu=0.0, mu_w=0.0, mu_b=0.0)
    _, eng = engine_for(scene)
    R = 0.025
    delta = 1e-5
    x = R - d / 2 + delta
    place(eng, [[x / math.sqrt(2), x / math.sqrt(2), 0.05]])
    eng.step(1, 1e-9, 1)
    f = eng.forces(1)[0]
    assert np.linalg.norm(f) == pytest.approx(E * d * delta, rel=1e-6)
    assert f[0] < 0 and f[1] < 0 and f[0] == pytest.approx(f[1], rel=1e-12)
    assert eng.wall_forces(1) == (0.0, 0.0)
