"""A/B CPU time per step: pair_once vs full list, same settled packing, alternating blocks, one thread."""
import sys, time, argparse
sys.path.insert(0, "benchmarks")
ap = argparse.ArgumentParser(); ap.add_argument("--n", type=int, default=10000); ap.add_argument("--steps", type=int, default=200)
ap.add_argument("--blocks", type=int, default=4); ap.add_argument("--precision", default="f64"); ap.add_argument("--packing", default="dense")
a = ap.parse_args()
from pathlib import Path
import bench_throughput as B
from taichi_silo import runtime
runtime.init("cpu", a.precision, cpu_threads=1)
import taichi as ti
from taichi_silo.engine import Engine
from taichi_silo.model import Model
from taichi_silo.scene import parse_scene
D, H = B.SIZES[a.n]
scene = parse_scene(B.SCENE.format(D=D, H=H, n=a.n, E=B.E_YOUNG, skin_line=""), "bench.toml")
model = Model.from_scene(scene, 1)
x, v, w, src = B.initial_state(a.n, a.packing, Path("/tmp/bench_lmp"))
print(src)
engs = {}
for po in (False, True):
    e = Engine(model, pair_once=po); e.set_state(x, v, w); e.set_active_height(float(x[:, 2].max()) + 0.02)
    e.step(a.n, 1e-5, 20); ti.sync(); engs[po] = e
t = {False: [], True: []}
for b in range(a.blocks):
    for po in (False, True):
        c0 = time.process_time(); engs[po].step(a.n, 1e-5, a.steps); ti.sync(); t[po].append((time.process_time() - c0) / a.steps * 1e3)
for po in (False, True):
    print("pair_once" if po else "full     ", "ms/step (CPU):", " ".join(f"{v:.3f}" for v in t[po]), "min", f"{min(t[po]):.3f}",
          "rebuilds", engs[po].neighbour_stats()["neighbour_rebuilds"])
print("speed-up (min/min):", f"{min(t[False]) / min(t[True]):.3f}", " median:", f"{sorted(t[False])[len(t[False])//2] / sorted(t[True])[len(t[True])//2]:.3f}")
import numpy as np
print("max |x_full - x_once| after", 20 + a.blocks * a.steps, "steps:", np.abs(engs[False].positions(a.n) - engs[True].positions(a.n)).max())
