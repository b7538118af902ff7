"""The CPU lane loop of pass 1 (engine.py ``_pairs_lanes``): the contact law evaluated four contacts at a time in
straight-line code that LLVM packs into SIMD registers.  It is an optimisation, not new physics, so its
reference is the scalar loop (``_pair_one``, the loop every closed-form test verified): the same arithmetic per
pair and the same order of every sum, hence the same bits.

- A polydisperse frictional column with rotation (the lane loop's effects), ids in random order, poured for
  8,000 steps with the lane loop and with the scalar loop: positions, velocities, spins and every pair's
  tangential spring bitwise equal, on two threads (the team loop: threads take ranges of grains as they
  come free) and on one.  On three threads (more than this machine's cores: the team loop's general way of
  taking ranges, one counter for all) the team loop gives the one-thread loop's bits.
- Hertz-Mindlin with a tiny scratch (8 contacts a block): blocks end mid-column and rows longer than half the
  scratch take the scalar path inside the lane loop; still the same bits.
- Where the lane loop does not apply (rolling resistance) the engine says so and uses the scalar loop.
"""
import numpy as np
import pytest

from helpers import make_scene, place

SPACING = 0.0046     # the lattice of test_sort.py: grains of 3-5 mm start in contact and overlapping


def pour(monkeypatch, lanes, law="linear", cap=1024, serial=False, n=400, steps=8000, seed=3):
    from dataclasses import replace
    import taichi_silo.engine.tuning as E
    from taichi_silo.model import Model
    from taichi_silo.scene import parse_scene
    monkeypatch.setattr(E, "LANES", lanes)
    monkeypatch.setattr(E, "LANE_CAP", cap)
    t = make_scene(n=n, D=0.03, H=0.2, d_min=0.003, d_max=0.005, dt=1e-5, e=0.5).text
    scene = parse_scene(t, "lanes.toml")
    scene = replace(scene, contact=replace(scene.contact, law=law, neighbour_skin=0.1))
    from taichi_silo.engine import Engine
    eng = Engine(Model.from_scene(scene, seed))
    eng.serial_below = 1 << 30 if serial else 0       # one thread's loop, or the team loop of both threads
    rng = np.random.default_rng(seed)
    g = np.arange(-0.0115, 0.0116, SPACING)
    pts = np.array([(a, b, c) for c in np.arange(0.0025, 0.2, SPACING) for b in g for a in g
                    if np.hypot(a, b) < 0.0125])[:n]
    assert len(pts) == n
    pts = pts[rng.permutation(n)] + rng.uniform(-1e-4, 1e-4, (n, 3))
    place(eng, pts, rng.uniform(-0.1, 0.1, (n, 3)))
    eng.set_active_height(0.2)
    eng.step(n, 1e-5, steps)
    return eng


def same_bits(a, b, n):
    assert a.lanes and not b.lanes
    for get in ("positions", "velocities", "spins", "forces"):
        assert np.array_equal(getattr(a, get)(n), getattr(b, get)(n)), get
    ha, hb = a.pair_history(n, "spring"), b.pair_history(n, "spring")
    assert len(hb) > 300 and ha.keys() == hb.keys()        # a contact-rich packing
    assert all(np.array_equal(ha[k], hb[k]) for k in hb)
    assert np.array_equal(a.grain_field("spring_wall", n), b.grain_field("spring_wall", n))


@pytest.mark.parametrize("serial", [False, True], ids=["team", "serial"])
def test_lane_loop_gives_the_scalar_loops_bits(ti_f64, monkeypatch, serial):
    n = 400
    a = pour(monkeypatch, 4, serial=serial)
    b = pour(monkeypatch, 0, serial=serial)
    assert a.threads == 2 or serial
    same_bits(a, b, n)
    assert a.diagnostics(n)["nonfinite"] == 0


def test_lane_loop_with_tiny_blocks_and_hertz(ti_f64, monkeypatch):
    n = 400
    a = pour(monkeypatch, 4, law="hertz", cap=8)
    b = pour(monkeypatch, 0, law="hertz")
    owned = a.nl.own_cnt.to_numpy()[:n]
    assert (owned > 4).any() and owned.sum() > 8 * 50        # rows past half the scratch; many blocks
    same_bits(a, b, n)


def test_rolling_resistance_takes_the_scalar_loop(ti_f64):
    from taichi_silo.engine import Engine
    from taichi_silo.model import Model
    from taichi_silo.scene import parse_scene
    t = make_scene(n=50, D=0.03, H=0.1, d_min=0.004, d_max=0.004, dt=1e-5, e=0.5).text
    t = t.replace("[materials.wall]\n", "rolling_friction = 0.1\n[materials.wall]\nrolling_friction = 0.1\n")
    scene = parse_scene(t.replace("[effects]\n", "[effects]\nrolling_resistance = true\n"), "roll.toml")
    assert not Engine(Model.from_scene(scene, 1)).lanes
    assert Engine(Model.from_scene(parse_scene(make_scene(n=50, D=0.03, H=0.1).text, "plain.toml"), 1)).lanes



@pytest.mark.parametrize("ends", [True, False], ids=["two-ends", "one-counter"])
def test_team_loop_gives_the_one_thread_bits_however_threads_take_grains(ti_f64, monkeypatch, ends):
    """The team loop's threads take ranges of grains as they come free (``_take``): two threads from the two
    ends of the id range, more threads in turn from one counter (forced here on two threads, this machine's
    cores): which thread steps a grain changes no bit of the one-thread loop's pour.  The one-thread loop runs
    both passes chunk by chunk (``_fused``), here in chunks of 64 grains, so that the 400 grains span seven."""
    import taichi_silo.engine.tuning as E
    monkeypatch.setattr(E, "TAKE_ENDS", ends)
    a = pour(monkeypatch, 4, serial=False)
    monkeypatch.setattr(E, "FUSE_CHUNK", 64)
    b = pour(monkeypatch, 4, serial=True)
    assert a.threads == 2 and a.serial_below == 0 and a.take_ends == ends
    n = 400
    for get in ("positions", "velocities", "spins", "forces"):
        assert np.array_equal(getattr(a, get)(n), getattr(b, get)(n)), get
    ha, hb = a.pair_history(n, "spring"), b.pair_history(n, "spring")
    assert len(hb) > 300 and ha.keys() == hb.keys() and all(np.array_equal(ha[k], hb[k]) for k in hb)


def test_more_threads_than_cores_are_capped_with_a_note(capsys):
    """Taichi's CPU pool runs at most one worker a core, and the team loop's threads wait for each other: a
    thread more than the cores would never start and its partners would wait for it until the barrier's
    timeout.  runtime.init runs as many threads as there are cores and says so; the engine never plans more."""
    from taichi_silo import devices, runtime
    cores = devices.usable_cpus()
    try:
        info = runtime.init("cpu", "f64", cpu_threads=cores + 1)
        assert info.cpu_threads == cores
        err = capsys.readouterr().err
        cs = "s" if cores > 1 else ""
        assert f"{cores + 1} CPU threads asked for, {cores} usable core{cs}: running {cores}" in err
        a = pour(pytest.MonkeyPatch(), 4, serial=False, steps=300)
        assert a.threads == cores
    finally:
        runtime.init("cpu", "f64")
