"""The CPU lane loop of pass 1 against the scalar loop, in one process on the same settled packing: engines
compiled with engine.LANES = 0 and 4 (or any list), stepped in alternating blocks, ms a step (best and median).

    python benchmarks/ab_lanes.py THREADS N[,N...] [LANES,LANES...] [ROUNDS]
    python benchmarks/ab_lanes.py 2 2000,10000,50000,200000 0,4 5

Needs /tmp/bench_lmp (made by `benchmarks/bench_throughput.py --packings dense`).  The kinetic energies of the
engines after the blocks are compared: the lane loop must give the same bits.
"""
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main():
    import taichi_silo.engine.tuning as E
    from taichi_silo import runtime
    thr = int(sys.argv[1])
    ns = [int(s) for s in sys.argv[2].split(",")]
    variants = [int(s) for s in (sys.argv[3] if len(sys.argv) > 3 else "0,4").split(",")]
    rounds = int(sys.argv[4]) if len(sys.argv) > 4 else 5
    runtime.init("cpu", os.environ.get("PREC", "f64"), cpu_threads=thr)
    import taichi as ti
    import bench_throughput as B
    from taichi_silo.model import Model
    from taichi_silo.scene import parse_scene
    for n in ns:
        D, H = B.SIZES[n]
        scene = parse_scene(B.SCENE.format(D=D, H=H, n=n, E=B.E_YOUNG, skin_line=""), "bench.toml")
        model = Model.from_scene(scene, 1)
        x, v, w, _ = B.initial_state(n, "dense", Path("/tmp/bench_lmp"))
        engs = {}
        for lanes in variants:
            E.LANES = lanes              # frozen into the engine at construction
            from taichi_silo.engine import Engine
            e = Engine(model)
            e.set_state(x, v, w)
            e.set_active_height(float(x[:, 2].max()) + 0.02)
            e.step(n, 1e-5, 20)
            ti.sync()
            engs[lanes] = e
        steps = max(30, int(1.5e6 / n))
        times = {lanes: [] for lanes in variants}
        for _ in range(rounds):
            for lanes in variants:
                t = time.perf_counter()
                engs[lanes].step(n, 1e-5, steps)
                ti.sync()
                times[lanes].append((time.perf_counter() - t) / steps * 1e3)
        ek = {lanes: engs[lanes].diagnostics(n)["e_kin"] for lanes in variants}
        print(f"n {n} threads {thr}: " + "; ".join(
            f"LANES={k}: min {min(b):.3f} med {sorted(b)[len(b) // 2]:.3f} ms/step" for k, b in times.items()),
            "| E_kin equal:", len(set(ek.values())) == 1, flush=True)


if __name__ == "__main__":
    main()
