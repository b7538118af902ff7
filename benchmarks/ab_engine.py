"""Time our engine alone on the LAMMPS-settled dense packings of bench_throughput.py: ms per step, wall and CPU.

For before/after pairs of engine versions in one session: run it once per version with that version's package
first on PYTHONPATH (e.g. a `git worktree` of the old commit), alternating, and compare the rows.

    PYTHONPATH=/path/to/old python benchmarks/ab_engine.py --threads 1 --n 2000,10000,50000
    python benchmarks/ab_engine.py --threads 1 --n 2000,10000,50000

Dense needs /tmp/bench_lmp (made by `benchmarks/bench_throughput.py --packings dense`); `--packing loose`
needs nothing.  Steps per block: 3e6 / N, best
of three blocks; the kinetic energy at the end is printed so that a change of physics shows.
"""
import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_throughput as B  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--n", default="2000,10000,50000")
    ap.add_argument("--precision", default="f64")
    ap.add_argument("--skin", default=None, help="[contact] neighbour_skin (fraction of d)")
    ap.add_argument("--lmp-root", default="/tmp/bench_lmp")
    ap.add_argument("--packing", default="dense", choices=("dense", "loose"),
                    help="dense: LAMMPS-settled (needs --lmp-root); loose: the 30 % cloud, made here")
    a = ap.parse_args()
    from taichi_silo import runtime
    runtime.init("cpu", a.precision, cpu_threads=a.threads)
    import taichi as ti
    import taichi_silo
    from taichi_silo.engine import Engine
    from taichi_silo.model import Model
    from taichi_silo.scene import parse_scene
    where = os.path.dirname(taichi_silo.__file__)
    for n in [int(s) for s in a.n.split(",")]:
        D, H = B.SIZES[n]
        skin_line = f"neighbour_skin = {a.skin}" if a.skin else ""
        scene = parse_scene(B.SCENE.format(D=D, H=H, n=n, E=B.E_YOUNG, skin_line=skin_line), "bench.toml")
        model = Model.from_scene(scene, 1)
        x, v, w, _ = B.initial_state(n, a.packing, Path(a.lmp_root))
        e = Engine(model)
        e.set_state(x, v, w)
        e.set_active_height(float(x[:, 2].max()) + 0.02)
        e.step(n, 1e-5, 20)
        ti.sync()
        steps = max(50, int(3e6 / n))
        walls, cpus = [], []
        for _ in range(3):
            t, c = time.perf_counter(), time.process_time()
            e.step(n, 1e-5, steps)
            ti.sync()
            walls.append((time.perf_counter() - t) / steps * 1e3)
            cpus.append((time.process_time() - c) / steps * 1e3)
        st = e.neighbour_stats()
        print(f"{where}: {a.packing} n {n} threads {a.threads} {a.precision}: wall {min(walls):.3f} ms/step, "
              f"CPU {min(cpus):.3f} ms/step, rebuilds {st['neighbour_rebuilds']}, "
              f"E_kin {e.diagnostics(n)['e_kin']:.4e} J", flush=True)


if __name__ == "__main__":
    main()
