"""The bits of a run, as one hash per configuration: refactors that must not change results compare these.

Runs short pours through every schedule and effect family (one thread serial, two threads team with lanes,
spatial sort above 4,096 grains, rolling resistance, Hertz, f32) and prints sha1 of the final positions,
velocities and spins.  Usage: python benchmarks/state_hash.py > hashes.txt, once per commit, then diff.
"""
import hashlib
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

def run(threads, precision, n, hertz=False, rolling=False):
    from taichi_silo import runtime
    runtime.init("cpu", precision, cpu_threads=threads)
    from dataclasses import replace
    from helpers import make_scene
    from helpers import place
    from taichi_silo.engine import Engine
    from taichi_silo.model import Model
    D = 0.03 if n <= 1500 else 0.07
    scene = make_scene(n=n, D=D, H=0.3, d=0.004, dt=1e-5, e=0.5)
    model = Model.from_scene(scene)
    eng = Engine(model)
    rng = np.random.default_rng(3)
    g = np.arange(-D / 2 + 0.0045, D / 2 - 0.0044, 0.0042)
    pts = np.array([(a, b, c) for c in np.arange(0.003, 0.3, 0.0042) for b in g for a in g
                    if np.hypot(a, b) < D / 2 - 0.0025])[:n]
    assert len(pts) == n
    pts += rng.uniform(-1e-4, 1e-4, pts.shape)
    place(eng, pts, rng.uniform(-0.3, 0.3, pts.shape))
    eng.set_active_height(0.3)
    scene = model.scene
    if hertz or rolling:
        if hertz:
            scene = replace(scene, contact=replace(scene.contact, law="hertz"))
        if rolling:
            scene = replace(scene, effects=replace(scene.effects, rolling_resistance=True))
        m2 = Model.from_scene(scene)
        e2 = Engine(m2)
        e2.set_state(eng.positions(n), eng.velocities(n))
        e2.set_active_height(0.2)
        eng = e2
    eng.step(n, 1e-5, 600)
    h = hashlib.sha1()
    for a in (eng.positions(n), eng.velocities(n), eng.spins(n)):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16], eng.sorts


if __name__ == "__main__":
    import subprocess
    if len(sys.argv) > 1:
        name, thr, prec, n, hertz, rolling = sys.argv[1:]
        print(name, *run(int(thr), prec, int(n), hertz == "1", rolling == "1"))
    else:
        for name, thr, prec, n, hertz, rolling in [("serial_f64", 1, "f64", 1500, 0, 0), ("team_f64", 2, "f64", 1500, 0, 0),
                                                   ("team_f32", 2, "f32", 1500, 0, 0), ("sorted_team", 2, "f64", 6000, 0, 0),
                                                   ("sorted_serial", 1, "f64", 6000, 0, 0),
                                                   ("hertz_team", 2, "f64", 1500, 1, 0), ("rolling_team", 2, "f64", 1500, 0, 1)]:
            r = subprocess.run([sys.executable, __file__, name, str(thr), prec, str(n), str(hertz), str(rolling)],
                               capture_output=True, text=True)
            print(r.stdout.strip().splitlines()[-1] if r.returncode == 0 else f"{name} FAILED {r.stderr[-300:]}",
                  flush=True)
