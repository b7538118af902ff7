#!/usr/bin/env bash
# Our side of the throughput benchmark on a GPU (runtime.init("gpu", ...)), N up to 2 million; prints the table.
# No LAMMPS: "dense" is the stacked layers (unsettled) of lammps_ref.stacked_packing, "loose" the 30 % one.
# Budget: under 5 minutes on one recent NVIDIA GPU (steps per N: DEFAULT_STEPS in bench_throughput.py).
# Never yet run on an NVIDIA GPU (none was lent to the sessions that wrote it).  What is checked without one:
# the whole pipeline on Taichi's Vulkan backend on Mesa's software device (GPU_CHECK_ARCH=vulkan, below; its
# numbers are a CPU emulating a GPU, meaningless as speed), the GPU's step path against brute force and the
# CPU's forces there (tests/test_vulkan.py), and the same path on the CPU bit for bit (tests/test_neighbours.py,
# GPU_CHECK_DRY=1).
# If Taichi finds no hardware GPU (--arch gpu skips a software Vulkan device) it runs on the CPU and says so;
# this script then stops (the numbers would be CPU numbers) unless GPU_CHECK_DRY=1 or GPU_CHECK_ARCH is set.
# The engine rebuilds its Verlet list only when a grain has moved skin/2 ([contact] neighbour_skin, default
# 0.1 d); off the CPU a rebuild bins the grains and scans the counts in parallel loops (grid.py BlockScan); the
# table's "steps per list rebuild" says how often.  SKIN=0.3 bash benchmarks/gpu_check.sh tries another skin
# (fewer rebuilds, longer lists).
# Usage: bash benchmarks/gpu_check.sh [N list, default 10000,200000,1000000,2000000] [python]
#        GPU_CHECK_DRY=1 bash benchmarks/gpu_check.sh 2000,10000     (the GPU's step path on the CPU backend)
#        GPU_CHECK_ARCH=vulkan STEPS=100 bash benchmarks/gpu_check.sh 2000   (a backend by name: lavapipe here)
set -euo pipefail
cd "$(dirname "$0")/.."
NS="${1:-10000,200000,1000000,2000000}"
PY="${2:-${PYTHON:-.venv/bin/python}}"
[ -x "$PY" ] || PY=python3
ARCH="${GPU_CHECK_ARCH:-gpu}"
EXTRA=()
if [ "$ARCH" != gpu ]; then
    echo "gpu_check: --arch $ARCH by name (on a software Vulkan device the times measure a CPU, not a GPU)" >&2
elif [ "${GPU_CHECK_DRY:-0}" = 1 ]; then
    ARCH=cpu
    EXTRA=(--kernel-steps)
    echo "gpu_check: dry run on the CPU (GPU_CHECK_DRY=1): the GPU's step path, CPU numbers" >&2
elif "$PY" - <<'PYEOF'
import sys
from taichi_silo import runtime
info = runtime.init("gpu", "f32")
print(f"taichi arch: {info.arch}")
sys.exit(1 if info.fell_back else 0)
PYEOF
then :; else
    echo "gpu_check: no usable GPU backend (Taichi fell back to the CPU or crashed in ti.init); stopping" >&2
    exit 1
fi
OUT="${TMPDIR:-/tmp}/taichi_silo_gpu_check"
mkdir -p "$OUT"
SKIN_ARG=()
[ -n "${SKIN:-}" ] && SKIN_ARG=(--skin "$SKIN")
[ -n "${STEPS:-}" ] && SKIN_ARG+=(--steps "$STEPS")     # measured steps per run (default: by N)
timeout 280 "$PY" benchmarks/bench_throughput.py --arch "$ARCH" --no-lammps --n "$NS" --packings dense,loose \
    --precisions f32,f64 ${SKIN_ARG[@]+"${SKIN_ARG[@]}"} ${EXTRA[@]+"${EXTRA[@]}"} \
    --json "$OUT/gpu.json" --markdown "$OUT/gpu_table.md"
echo "results: $OUT/gpu.json, $OUT/gpu_table.md"
