"""Plot grain-steps/s against N from bench_throughput.py JSON files (needs matplotlib; not a project dependency).

Usage: python benchmarks/plot_throughput.py [--per-cpu] OUT.png RESULT.json [RESULT.json ...]
  --per-cpu  grain-steps per CPU-second (ours: process CPU time; LAMMPS: loop time x its CPU use), the measure
             that other users' load does not distort
"""
import json
import sys
from collections import defaultdict

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

args = sys.argv[1:]
per_cpu = "--per-cpu" in args
args = [a for a in args if a != "--per-cpu"]
out, files = args[0], args[1:]
key = "cpu_grain_steps_per_s" if per_cpu else "grain_steps_per_s"
series = defaultdict(dict)
for f in files:
    d = json.load(open(f))
    lmp = any(r["code"] == "lammps" for r in d["runs"])
    for r in d["runs"]:
        pk = r["packing"]
        if r["code"] == "ours":
            label = f"ours {r['precision']} ({r['threads']} thr), {pk}" + ("" if lmp or pk == "loose" else " lattice")
        else:
            omp = r.get("omp_threads", 1)
            label = f"LAMMPS {r['ranks']} rank" + (f" x {omp} OpenMP" if omp > 1 else "") + f", {pk}"
        if r.get(key):
            series[label][r["n"]] = max(series[label].get(r["n"], 0.0), r[key])
fig, ax = plt.subplots(figsize=(9.5, 4.5))
for label in sorted(series):
    pts = sorted(series[label].items())
    ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-" if "LAMMPS" in label else "s--", label=label)
ax.set_xscale("log"); ax.set_yscale("log")
ax.set_xlabel("grains N"); ax.set_ylabel("grain-steps per CPU-second" if per_cpu else "grain-steps / s")
ax.set_title("taichi_silo vs LAMMPS, one core each, per CPU-second" if per_cpu else
             "taichi_silo vs LAMMPS, 2-core CPU (shared, noisy)")
ax.grid(True, which="both", alpha=0.3); ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
fig.tight_layout(); fig.savefig(out, dpi=110)
print(out)
