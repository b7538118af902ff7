"""The spatial sort (engine.py ``_sort``, SORT_FROM): renumbering the grains into thin-layer cell order, so that
grains close in space are close in memory, changes the memory layout, not the physics.

- A polydisperse frictional column with rolling resistance, its grains listed in random order, sorted six
  times (each moving most grains to other slots and handing many pairs' ownership to the other grain), against
  the same column never sorted: the same trajectory, grain by grain, to round-off (the sums run in another
  order), the same tangential springs and rolling angles per pair.  A wrong history sign on a pair whose owner
  changed, or a radius, mass or spring left behind in its old slot, is off by orders of magnitude more.
- The sort is deterministic: the same pour with parallel loops and with serial loops is bitwise the same.
- After a sort only new grains may be inserted (the fill appends); set_state puts every grain back in its slot.
"""
import numpy as np
import pytest

from helpers import make_scene, place

SPACING = 0.0046     # lattice of the initial state: grains of 3-5 mm start in contact and overlapping


def sorted_pour(sort_from, steps=900, n=400, seed=5):
    from dataclasses import replace
    from taichi_silo.engine import Engine
    from taichi_silo.model import Model
    from taichi_silo.scene import parse_scene
    t = make_scene(n=n, D=0.03, H=0.2, d_min=0.003, d_max=0.005, dt=1e-5, e=0.5).text
    t = t.replace("[materials.wall]\n", "rolling_friction = 0.1\n[materials.wall]\nrolling_friction = 0.1\n")
    scene = parse_scene(t.replace("[effects]\n", "[effects]\nrolling_resistance = true\n"), "sort.toml")
    scene = replace(scene, contact=replace(scene.contact, neighbour_skin=0.1))
    model = Model.from_scene(scene, seed)
    eng = Engine(model)
    eng.sort_from, eng.sort_every = sort_from, 300
    rng = np.random.default_rng(seed)
    g = np.arange(-0.0115, 0.0116, SPACING)
    pts = np.array([(a, b, c) for c in np.arange(0.0025, 0.2, SPACING) for b in g for a in g
                    if np.hypot(a, b) < 0.0125])[:n]
    pts = pts[rng.permutation(n)] + rng.uniform(-1e-4, 1e-4, (n, 3))      # ids in random order in space
    place(eng, pts, rng.uniform(-0.1, 0.1, (n, 3)))
    eng.set_active_height(0.2)
    return model, eng, steps


def rel(p, q):
    return np.abs(p - q).max() / np.abs(q).max()


def history_rel(a, b, n, name):
    ha, hb = a.pair_history(n, name), b.pair_history(n, name)
    assert len(hb) > 300 and ha.keys() == hb.keys()
    return max(np.abs(ha[k] - hb[k]).max() for k in hb) / max(np.abs(h).max() for h in hb.values())


def test_sorted_and_unsorted_pours_agree_grain_by_grain(ti_f64):
    """Two identical pours settle for 15,000 steps unsorted (hundreds of contacts with springs and rolling
    angles); then one is sorted at once and every 200 steps.  Right after the first sort the histories are
    the same bits (a pair whose owner changed has its history negated exactly) and the forces the same to
    round-off; 1,000 steps and several sorts later the grains still agree to 1e-9 relative."""
    n = 400
    _, a, _ = sorted_pour(1 << 30)
    _, b, _ = sorted_pour(1 << 30)
    a.step(n, 1e-5, 15000)
    b.step(n, 1e-5, 15000)
    assert np.array_equal(a.positions(n), b.positions(n))          # deterministic, before any sort
    a.sort_from, a.sort_every = 0, 200
    a.rebuild_neighbours()
    b.rebuild_neighbours()
    a.step(n, 1e-5, 1)
    b.step(n, 1e-5, 1)
    assert a.sorts == 1 and b.sorts == 0
    assert np.mean(a.ident.to_numpy()[:n] != np.arange(n)) > 0.9   # most grains moved to other slots
    assert history_rel(a, b, n, "spring") == 0.0 and history_rel(a, b, n, "roll") == 0.0
    assert rel(a.forces(n), b.forces(n)) < 1e-12
    assert rel(a.velocities(n), b.velocities(n)) < 1e-12 and rel(a.spins(n), b.spins(n)) < 1e-12
    a.step(n, 1e-5, 999)
    b.step(n, 1e-5, 999)
    assert a.sorts >= 4                  # at the first list rebuild 200 steps or more after the last sort
    assert np.abs(a.positions(n) - b.positions(n)).max() < 1e-12          # m
    assert rel(a.velocities(n), b.velocities(n)) < 1e-9 and rel(a.spins(n), b.spins(n)) < 1e-9
    assert history_rel(a, b, n, "spring") < 1e-9 and history_rel(a, b, n, "roll") < 1e-9
    sa, sb = a.grain_field("spring_wall", n), b.grain_field("spring_wall", n)
    assert np.abs(sb).max() > 0 and rel(sa, sb) < 1e-9
    # the per-grain constants moved with their grains: the base and wall forces sum the same
    fa, fb = a.wall_forces(n), b.wall_forces(n)
    assert fa == pytest.approx(fb, rel=1e-9)
    da, db = a.diagnostics(n), b.diagnostics(n)
    assert da["max_overlap_grain"] == db["max_overlap_grain"]          # reported in grain ids
    assert da["e_kin"] == pytest.approx(db["e_kin"], rel=1e-9)


def test_sorted_pour_is_the_same_on_parallel_and_serial_loops(ti_f64):
    """The team loop (a) rebuilds a due list inside its launch while no sort is due and returns to the host for
    the rebuild that sorts; the one-thread loop (b) does every rebuild on the host: the same sorts at the same
    steps, the same bits."""
    n = 400
    _, a, steps = sorted_pour(0, steps=900)
    _, b, _ = sorted_pour(0, steps=900)
    a.serial_below, b.serial_below = 0, n + 1
    host = []
    build = a._build_list
    a._build_list = lambda *args: (host.append(args), build(*args))[1]
    a.step(n, 1e-5, steps)
    b.step(n, 1e-5, steps)
    assert a.sorts >= 3 and a.sorts == b.sorts
    rebuilds = a.neighbour_stats()["neighbour_rebuilds"]
    assert rebuilds == b.neighbour_stats()["neighbour_rebuilds"] and len(host) == a.sorts < rebuilds
    assert np.array_equal(a.ident.to_numpy(), b.ident.to_numpy())
    assert np.array_equal(a.positions(n), b.positions(n)) and np.array_equal(a.spins(n), b.spins(n))


def test_insert_after_a_sort_only_appends_and_set_state_restores_the_slots(ti_f64):
    model, a, _ = sorted_pour(0, n=400)
    a.step(300, 1e-5, 10)                       # the first 300 grains are sorted
    assert a.sorts == 1
    with pytest.raises(ValueError, match="insert new grains from 300 on"):
        a.insert(100, np.zeros((5, 3)), np.zeros((5, 3)))
    a.insert(300, np.full((1, 3), 0.15), np.zeros((1, 3)))      # appending is fine
    x = a.positions(300)
    a.set_state(x, np.zeros_like(x))
    assert np.array_equal(a.ident.to_numpy(), np.arange(a.capacity))
    r = a.radius.to_numpy()
    assert np.array_equal(r[:len(model.radius)], model.radius.astype(r.dtype))
    assert np.all(r[len(model.radius):] == 1.0)     # the size class's padding slots (grid.py size_class)
    assert np.array_equal(a.positions(300), x)
