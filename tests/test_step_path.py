"""The engine's base path and force sampling inside the step loop (schedules.py ``step(base_path=, sample_every=)``).

The fill protocol lowers the base in chunks of ``sample_every`` steps and samples the base force after every
chunk.  Done from the host that is one launch and one read-back a chunk; the engine does both inside its step
loop instead.  Its reference is the host's way: ``set_base_z`` then ``step(chunk)`` then ``wall_forces()``,
chunk by chunk.  Both must give the same bits (samples, positions, velocities, spins) on every schedule: the
team loop of two threads, one thread's loop, and one launch a step (the GPU's path, here on the CPU), with list
rebuilds falling inside the calls, and with buffers so small that a call runs in several pieces.
"""
import numpy as np
import pytest

from helpers import make_scene, place

CHUNK = 10


def column(monkeypatch, schedule, small=False, n=300, seed=5):
    import taichi_silo.engine.schedules as S
    import taichi_silo.engine.tuning as E
    from taichi_silo.engine import Engine
    from taichi_silo.model import Model
    if schedule == "one_launch":
        monkeypatch.setattr(E, "KERNEL_STEPS", True)
    if small:           # a call of 400 steps runs in pieces of 30 (3 path heights, 3 samples a piece)
        monkeypatch.setattr(S, "PATH_CAP", 3)
        monkeypatch.setattr(S, "SAMPLE_CAP", 3)
    scene = make_scene(n=n, D=0.025, H=0.2, d_min=0.003, d_max=0.005, dt=1e-5, e=0.5)
    eng = Engine(Model.from_scene(scene, seed))
    eng.serial_below = 0 if schedule == "team" else 1 << 30
    rng = np.random.default_rng(seed)
    g = np.arange(-0.0095, 0.0096, 0.0046)
    pts = np.array([(a, b, c) for c in np.arange(0.0025, 0.2, 0.0046) for b in g for a in g
                    if np.hypot(a, b) < 0.0105])[:n]
    assert len(pts) == n
    x0 = pts + rng.uniform(-1e-4, 1e-4, (n, 3))
    v0 = rng.uniform(-0.05, 0.05, (n, 3))
    place(eng, x0, v0)
    eng.set_active_height(0.2)
    eng.step(n, 1e-5, 3000)         # fall onto the base and into contact
    return eng, n


def state(eng, n):
    return eng.positions(n).copy(), eng.velocities(n).copy(), eng.spins(n).copy()


@pytest.mark.parametrize("schedule,small", [("team", False), ("serial", True), ("one_launch", False)])
def test_path_and_samples_in_the_loop_give_the_hosts_bits(ti_f64, monkeypatch, schedule, small):
    eng, n = column(monkeypatch, schedule, small)
    x0, v0, w0 = state(eng, n)
    steps, z0, drop = 400, eng.model.base_z, 2e-4
    ends = np.minimum(np.arange(1, steps // CHUNK + 1) * CHUNK, steps)
    path = z0 - drop * ends / steps
    # the host's way: a launch and a read-back a chunk
    place(eng, x0, v0, w0)
    eng.set_base_z(z0)
    ref = []
    for k in range(steps // CHUNK):
        eng.set_base_z(float(path[k]))
        eng.step(n, 1e-5, CHUNK)
        ref.append(eng.wall_forces(n))
    ref = np.array(ref)
    want = state(eng, n)
    builds = eng.diagnostics(n)["neighbour_rebuilds"]
    # inside the step loop
    place(eng, x0, v0, w0)
    eng.set_base_z(z0)
    got = eng.step(n, 1e-5, steps, base_path=path, every=CHUNK, sample_every=CHUNK)
    assert eng.diagnostics(n)["neighbour_rebuilds"] - builds >= 2      # rebuilds fell inside the call
    assert got.shape == (steps // CHUNK, 2)
    assert ref[:, 0].max() > 0.1 * 9.81 * eng.model.mass[:n].sum()      # the base carries the column
    assert np.array_equal(got, ref)
    for a, b, name in zip(state(eng, n), want, ("x", "v", "w")):
        assert np.array_equal(a, b), name
    assert eng.pos64[1] == path[-1]          # the plate stays where the path ended


def test_a_short_path_is_refused(ti_f64, monkeypatch):
    eng, n = column(monkeypatch, "serial", n=40)
    with pytest.raises(ValueError, match="base_path holds 3 heights"):
        eng.step(n, 1e-5, 100, base_path=np.zeros(3), every=CHUNK)


def test_sampling_without_sensors_is_refused(ti_f64):
    from taichi_silo.engine import Engine
    from taichi_silo.model import Model
    eng = Engine(Model.from_scene(make_scene(n=4), 0), sensors=False)
    with pytest.raises(RuntimeError, match="sensors=False"):
        eng.step(4, 1e-5, 20, sample_every=10)
