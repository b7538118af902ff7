"""The spatial sort (engine.py SORT_FROM / SORT_EVERY), measured: throughput of the benchmark's settled packings
in two grain orders (as LAMMPS wrote them, which is layer by layer, and randomly permuted, as a user's input
may come), each with the sort off and on, interleaved in one process, ``--reps`` rounds.

Usage: python benchmarks/bench_sort.py [--n 10000,50000,200000] [--threads 2] [--reps 2]
       [--markdown docs/perf/r6_sort.md] [--json docs/perf/r6_sort.json]
The settled packings come from bench_throughput's cache (LAMMPS settles them once if missing).
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import bench_throughput as B  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="10000,50000,200000")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--precision", default="f64")
    ap.add_argument("--lmp-root", default=str(Path("/tmp") / "bench_lmp"))
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    a = ap.parse_args(argv)
    from taichi_silo import runtime
    info = runtime.init("cpu", a.precision, cpu_threads=a.threads)
    import taichi as ti
    from taichi_silo.engine import Engine
    from taichi_silo.model import Model
    from taichi_silo.scene import parse_scene
    rows = []
    for n in (int(s) for s in a.n.split(",")):
        D, H = B.SIZES[n]
        scene = parse_scene(B.SCENE.format(D=D, H=H, n=n, E=B.E_YOUNG, skin_line=""), "bench.toml")
        model = Model.from_scene(scene, 1)
        x, v, w, src = B.initial_state(n, "dense", Path(a.lmp_root))
        orders = {"as written": np.arange(n), "random": np.random.default_rng(0).permutation(n)}
        engines = {}
        for sort in (False, True):
            engines[sort] = Engine(model, sensors=False)
            if not sort:
                engines[sort].sort_from = 1 << 30
        steps = 2 * B.DEFAULT_STEPS[n]
        res = {}
        for _ in range(a.reps):
            for oname, p in orders.items():
                for sort, eng in engines.items():
                    eng.set_state(x[p], v[p], w[p])
                    eng.set_active_height(float(x[:, 2].max()) + 0.02)
                    eng.step(n, B.PHYS["dt"], 10)
                    eng.rebuild_neighbours()            # both rebuild kernels compiled before the timing
                    eng.step(n, B.PHYS["dt"], 5)
                    ti.sync()
                    t = time.perf_counter()
                    eng.step(n, B.PHYS["dt"], steps)
                    ti.sync()
                    r = n * steps / (time.perf_counter() - t)
                    res.setdefault((oname, sort), []).append(r)
                    print(f"n={n} order={oname:10s} sort={sort}: {r:.3e} grain-steps/s", flush=True)
        base = np.mean(res[("as written", False)])
        for (oname, sort), rs in res.items():
            rows.append(dict(n=n, order=oname, sort=sort, steps=steps, grain_steps_per_s=rs,
                             mean=float(np.mean(rs)), vs_written_unsorted=float(np.mean(rs) / base), state=src))
    meta = dict(threads=a.threads, precision=a.precision, arch=info.arch, reps=a.reps,
                sort_from=B.__dict__.get("SORT_FROM"), command=" ".join(sys.argv))
    if a.json:
        a.json.write_text(json.dumps(dict(meta=meta, rows=rows), indent=1))
    lines = [f"Settled packings, {a.threads} CPU threads, {a.precision}, {a.reps} interleaved rounds "
             "(grain-steps/s, each round's figure; ratio of the means to 'as written, unsorted').", "",
             "| N | grain order | sort | grain-steps/s | ratio |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['n']} | {r['order']} | {'on' if r['sort'] else 'off'} | "
                     f"{', '.join(f'{g:.3g}' for g in r['grain_steps_per_s'])} | {r['vs_written_unsorted']:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if a.markdown:
        a.markdown.write_text(text)


if __name__ == "__main__":
    main()
