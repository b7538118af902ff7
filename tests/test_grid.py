"""Neighbour search against brute force, and the force sum against an independent numpy implementation."""
import numpy as np
import pytest

from helpers import engine_for, make_scene, place


def brute_contacts(x, r):
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    touch = d < (r[:, None] + r[None, :])
    np.fill_diagonal(touch, False)
    return {(i, j) for i, j in zip(*np.nonzero(touch))}


def engine_contacts(eng, n, x):
    """The listed pairs that touched at positions x (the start of the last step: the pairs the force passes
    evaluated)."""
    r = eng.radius.to_numpy()[:n]
    out = set()
    for i, j in eng.neighbour_pairs(n):
        d = x[i] - x[j]
        if 0.0 < d @ d < (r[i] + r[j]) ** 2:
            out.add((i, j))
    return out


def random_packing(rng, n, D, H, d_lo, d_hi, on_cells=None):
    """Random centres inside the tube (with overlaps); optionally snap some onto cell faces and corners."""
    r = rng.uniform(d_lo, d_hi, n) / 2
    rho = (D / 2 - r) * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(r, H, n)
    x = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])
    if on_cells is not None:
        cell, origin = on_cells
        k = n // 3
        # put a third of the grains exactly on cell boundaries in one, two or three coordinates
        for a in range(3):
            sel = rng.choice(n, k, replace=False)
            x[sel, a] = origin[a] + np.round((x[sel, a] - origin[a]) / cell[a]) * cell[a]
        # snapping can make two centres coincide; such a pair has no contact normal: move one a little
        _, first = np.unique(x, axis=0, return_index=True)
        dup = np.setdiff1d(np.arange(n), first)
        x[dup, 2] += 1e-4
    return x, r


@pytest.mark.parametrize("seed,poly", [(0, False), (1, False), (2, True)])
def test_contacts_equal_brute_force(ti_f64, seed, poly):
    rng = np.random.default_rng(seed)
    n, D, H = 400, 0.03, 0.03
    if poly:
        scene = make_scene(n=n, D=D, H=0.2, d_min=0.002, d_max=0.006, dt=1e-9)
    else:
        scene = make_scene(n=n, D=D, H=0.2, d=0.004, dt=1e-9)
    model, eng = engine_for(scene, seed)
    x, _ = random_packing(rng, n, D, H, model.radius.min() * 2, model.radius.max() * 2,
                          on_cells=(model.cell, model.origin))
    r = model.radius
    x[:, 0:2] *= np.minimum(1.0, (D / 2 - r) / np.maximum(np.hypot(x[:, 0], x[:, 1]), 1e-30))[:, None]
    place(eng, x)
    eng.set_active_height(H + 0.01)
    eng.step(n, 1e-12, 1)      # bins and finds contacts; dt so small nothing moves
    want = brute_contacts(x, r)
    got = engine_contacts(eng, n, x)     # the step started from x
    assert len(want) > n        # a dense random packing: on average more than two contacts a grain
    assert eng.diagnostics(n)["neighbour_overflow"] == 0
    assert not (got ^ want), sorted(got ^ want)[:10]


def test_contact_forces_equal_numpy_reference(ti_f64):
    """First step from rest: each force is k_n delta n (no damping at v = 0, no tangential spring yet)."""
    rng = np.random.default_rng(5)
    n, D, H = 300, 0.03, 0.03
    scene = make_scene(n=n, D=D, H=0.2, d=0.004, dt=1e-9, grav="false")
    model, eng = engine_for(scene)
    x, r = random_packing(rng, n, D, H, 0.004, 0.004)
    place(eng, x)
    eng.set_active_height(H + 0.01)
    eng.step(n, 1e-15, 1)
    f = eng.forces(n)
    E = 1.0e6
    ref = np.zeros((n, 3))
    dx = x[:, None, :] - x[None, :, :]
    dist = np.linalg.norm(dx, axis=-1)
    np.fill_diagonal(dist, np.inf)
    rs = r[:, None] + r[None, :]
    delta = np.where(dist < rs, rs - dist, 0.0)
    ref += (E * rs * delta / dist)[:, :, None].__mul__(dx).sum(axis=1)
    # walls: side wall pushes toward the axis, base pushes up
    rho = np.hypot(x[:, 0], x[:, 1])
    dw = np.maximum(r + rho - D / 2, 0)
    ref[:, 0] -= E * 2 * r * dw * x[:, 0] / rho
    ref[:, 1] -= E * 2 * r * dw * x[:, 1] / rho
    db = np.maximum(r - x[:, 2], 0)
    ref[:, 2] += E * 2 * r * db
    assert np.abs(f - ref).max() <= 1e-9 * np.abs(ref).max()
    # Newton's third law: the grain-grain forces sum to zero; what is left is the walls' reaction
    walls = np.column_stack([-E * 2 * r * dw * x[:, 0] / rho, -E * 2 * r * dw * x[:, 1] / rho, E * 2 * r * db])
    assert np.abs((f - walls).sum(axis=0)).max() <= 1e-12 * np.abs(f).sum()
