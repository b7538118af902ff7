"""Where a cold run's kernel compilation goes: Taichi's scoped profiler, summed over its threads, per stage.

One run of a scene (as the CLI runs it, recording off) in a fresh process with an empty kernel cache, then
``ti.profiler.print_scoped_profiler_info()``; this script sums each named stage over every thread and nesting
level it appears at and prints the stages that matter: Taichi's own IR passes (``compile_to_offloads`` on the
calling thread, ``offload_to_executable`` on the compile workers, both mostly ``full_simplify`` and inside it
``whole_kernel_cse``) and LLVM's (``optimize_module``).  CPU seconds of the profiled scopes, not wall time:
the workers overlap the calling thread.

    python benchmarks/compile_passes.py soybean_50mm --threads 2 --json docs/perf/compile_passes.json
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STAGES = ("compile_kernel", "compile_to_offloads", "offload_to_executable", "full_simplify", "whole_kernel_cse",
          "lower_ast", "optimize_module", "emit_to_module")     # (cfg_optimization: off, runtime.CFG_OPTIMIZATION)
CHILD = r'''
import json, os, sys, time
import taichi as ti
import taichi_silo as ts
from taichi_silo.scene import scene_overrides
scene = ts.load_scene(sys.argv[1], scene_overrides(json.loads(sys.argv[2])) or None)   # as the CLI's --set
t0 = time.perf_counter()
r = ts.run(scene, seed=0, record=False, threads=int(sys.argv[3]) or None)
print("@@", json.dumps(dict(wall=time.perf_counter() - t0, status=r.status, levels=len(r.levels))), flush=True)
ti.profiler.print_scoped_profiler_info()
'''
LINE = re.compile(r"^\s*([0-9.]+)\s+(s|ms|us|ns)\s+(?:[0-9.]+%\s+)?(\S+)\s+\[(\d+) x")
UNIT = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


def parse(text: str) -> dict:
    """{stage: [seconds, calls]} summed over every line that names it (threads and nesting levels)."""
    out: dict = {}
    for raw in text.splitlines():
        m = LINE.match(re.sub(r"\x1b\[[0-9;]*m", "", raw))
        if m:
            sec = float(m.group(1)) * UNIT[m.group(2)]
            s = out.setdefault(m.group(3), [0.0, 0])
            s[0] += sec
            s[1] += int(m.group(4))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="soybean_50mm")
    ap.add_argument("--set", action="append", default=[], dest="sets", help="KEY=VALUE, as the CLI's --set")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, CI="1", TI_OFFLINE_CACHE_FILE_PATH=cache,
                   PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH", "")])))
        p = subprocess.run([sys.executable, "-c", CHILD, a.scene, json.dumps(a.sets), str(a.threads)], env=env,
                           capture_output=True, text=True)
    if p.returncode != 0 or "@@" not in p.stdout:
        raise SystemExit(f"compile_passes: the run of {a.scene} failed (exit {p.returncode}): "
                         f"{(p.stderr.strip().splitlines() or [''])[-1]}")
    run = json.loads(p.stdout.split("@@", 1)[1].splitlines()[0])
    stages = parse(p.stdout)
    total = stages.get("compile_kernel", [0.0, 0])[0]
    print(f"{a.scene} {' '.join(a.sets)}: cold run {run['wall']:.1f} s ({run['status']}, {run['levels']} levels), "
          f"threads {a.threads}")
    print(f"  {'stage':24s} {'CPU s':>8s} {'calls':>7s} {'of compile_kernel':>18s}")
    for name in STAGES:
        sec, calls = stages.get(name, [0.0, 0])
        print(f"  {name:24s} {sec:8.2f} {calls:7d} {sec / total if total else 0:17.0%}")
    if a.json:
        Path(a.json).write_text(json.dumps(dict(scene=a.scene, sets=a.sets, threads=a.threads, run=run,
                                                stages={k: stages.get(k, [0.0, 0]) for k in STAGES}), indent=1)
                                + "\n")


if __name__ == "__main__":
    main()
