"""Benchmark (not a test): what the rerun recording costs a large run.

Contract: ``python benchmarks/bench_recording.py [--grains 20000] [--steps 3000] [--every 25]
[--colour speed|material]`` builds a scene of ``--grains`` grains (the smoke scene's materials in a wider
tube), places them on the fill lattice and lets them fall, stepping the Engine directly in blocks of
``--every`` steps.  The same steps run twice from the same initial state: once without recording, once with
``taichi_silo.record.Recorder`` logging a frame (positions, colours, scalars) after every block to a
temporary .rrd.  It prints one JSON line: wall time of both passes, the overhead (seconds and per cent), the
time spent inside the Recorder per frame (measured directly, so it is robust to a noisy machine), the time
to open and to close the file, the file size, frames, and bytes per frame and per grain-frame.  The .rrd is
deleted unless ``--keep PATH`` is given.  The result goes in docs/recording.md ("Cost").
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("CI", "1")  # rerun analytics off


def build(grains: int, diameter: float, seed: int):
    from taichi_silo.fill import batch_positions, lattice_sites
    from taichi_silo.model import Model
    from taichi_silo.scene import load_scene, with_overrides
    base = load_scene(ROOT / "scenes" / "smoke.toml")
    d = base.grains.diameter
    sites = len(lattice_sites(diameter, d))
    height = 1.1 * d * (grains / sites + 4) + 0.05
    from dataclasses import replace
    scene = with_overrides(base, silo={"diameter": diameter, "height": height}, grains={"count": grains},
                           fill={"batch_count": grains})
    scene = replace(scene, scene=replace(scene.scene, name=f"bench_{grains}"))
    model = Model.from_scene(scene, seed)
    x0 = batch_positions(np.random.default_rng(seed), diameter, d, grains, model.base_z + d)
    return scene, model, x0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--grains", type=int, default=20000)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--every", type=int, default=25, help="steps between frames (default 25)")
    ap.add_argument("--diameter", type=float, default=0.08, help="tube diameter, m (default 0.08)")
    ap.add_argument("--colour", choices=("speed", "material"), default="speed")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--keep", type=Path, default=None, help="keep the recording here")
    a = ap.parse_args(argv)

    from taichi_silo import runtime
    info = runtime.init("cpu", "f64", cpu_threads=a.threads)
    import taichi as ti
    from taichi_silo.engine import Engine
    from taichi_silo.protocol import RunResult
    from taichi_silo.record import Recorder

    scene, model, x0 = build(a.grains, a.diameter, 0)
    n, dt = a.grains, scene.time.dt
    engine = Engine(model)
    v0 = np.zeros_like(x0)
    z_top = float(x0[:, 2].max()) + 2 * float(model.radius.max())

    def reset():
        engine.set_state(x0, v0)
        engine.set_active_height(z_top)

    reset()
    engine.step(n, dt, 5)  # compile outside the timing (the kernels the Recorder reads with, too)
    engine.positions(n), engine.velocities(n), engine.wall_forces(n), engine.diagnostics(n)
    ti.sync()
    blocks = a.steps // a.every

    reset()
    t = time.perf_counter()
    for _ in range(blocks):
        engine.step(n, dt, a.every)
    ti.sync()
    plain = time.perf_counter() - t

    tmp = Path(tempfile.mkdtemp(prefix="bench_recording_"))
    path = a.keep or tmp / "bench.rrd"
    reset()
    run = SimpleNamespace(n=n, sim_time=0.0, step_count=0, dt=dt, engine=engine, result=RunResult())
    t = time.perf_counter()
    rec = Recorder(path, scene, model, every_s=a.every * dt * 0.999, colour=a.colour)
    rec.on_start(run)
    starting = time.perf_counter() - t
    in_rec = 0.0
    for _ in range(blocks):
        engine.step(n, dt, a.every)
        run.step_count += a.every
        run.sim_time = run.step_count * dt
        t1 = time.perf_counter()
        rec.on_steps(run)
        in_rec += time.perf_counter() - t1
    ti.sync()
    t1 = time.perf_counter()
    run.result.status = "complete"
    rec.on_end(run, run.result)           # logs no extra frame: the last block was just logged
    closing = time.perf_counter() - t1
    recorded = time.perf_counter() - t
    size = path.stat().st_size
    out = {"grains": n, "steps": blocks * a.every, "every_steps": a.every, "frames": rec.frames,
           "colour": a.colour, "arch": info.arch, "threads": info.cpu_threads,
           "wall_plain_s": round(plain, 3), "wall_recorded_s": round(recorded, 3),
           "overhead_s": round(recorded - plain, 3), "overhead_pct": round(100 * (recorded - plain) / plain, 1),
           "recorder_s": round(in_rec, 3), "recorder_ms_per_frame": round(1e3 * in_rec / rec.frames, 2),
           "start_s": round(starting, 3), "close_s": round(closing, 3),
           "step_ms": round(1e3 * plain / (blocks * a.every), 3),
           "file_bytes": size, "bytes_per_frame": round(size / rec.frames),
           "bytes_per_grain_frame": round(size / rec.frames / n, 2),
           "mb_per_200_frames_of_50k": round(size / rec.frames / n * 50000 * 200 / 1e6, 1)}
    if not a.keep:
        path.unlink()
        tmp.rmdir()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
