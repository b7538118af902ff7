"""CPU ms/step at 10k dense for effect variants: what the contact law costs against the list iteration."""
import sys, time
sys.path.insert(0, "benchmarks")
from pathlib import Path
import bench_throughput as B
from taichi_silo import runtime
runtime.init("cpu", sys.argv[1] if len(sys.argv) > 1 else "f64", cpu_threads=1)
import taichi as ti
from taichi_silo.engine import Engine
from taichi_silo.model import Model
from taichi_silo.scene import parse_scene
n = int(sys.argv[2]) if len(sys.argv) > 2 else 10000
D, H = B.SIZES[n]
x, v, w, src = B.initial_state(n, "dense", Path("/tmp/bench_lmp"))
variants = {"all": ""} if "--all-only" in sys.argv else {"all": "", "no grain friction": "[effects]\ngrain_friction = false\n",
            "no friction, no rotation": "[effects]\ngrain_friction = false\nwall_friction = false\nbase_friction = false\nrotation = false\n",
            "no sensors": None}
engs = {}
for name, extra in variants.items():
    scene = parse_scene(B.SCENE.format(D=D, H=H, n=n, E=B.E_YOUNG, skin_line="") + (extra or ""), "bench.toml")
    m = Model.from_scene(scene, 1)
    e = Engine(m, sensors=extra is not None); e.set_state(x, v, w); e.set_active_height(float(x[:, 2].max()) + 0.02)
    e.step(n, 1e-5, 20); ti.sync(); engs[name] = e
t = {k: [] for k in engs}
for b in range(3):
    for k, e in engs.items():
        c0 = time.process_time(); e.step(n, 1e-5, 200); ti.sync(); t[k].append((time.process_time() - c0) / 200 * 1e3)
for k in t:
    st = engs[k].neighbour_stats(); d = engs[k].diagnostics(n)
    print(f"{k:28s} ms/step (CPU) min {min(t[k]):.3f}  all " + " ".join(f"{v:.3f}" for v in t[k]), "rebuilds", st["neighbour_rebuilds"], "of", st["steps"], f"E_kin {d['e_kin']:.3g}")
